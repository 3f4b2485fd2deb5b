//! The plant's shell: [`PlantCore`] against the wall clock, standing in for the motor drivers.
//! It blocks on the command listener until a command or the next tick, reads
//! `CLOCK_MONOTONIC`, and moves messages between the core and iceoryx2: a dead, frozen or lying
//! daemon leaves the robot at rest because the core's gate says so, not this loop.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use ipc_types::clock::monotonic_ns;
use ipc_types::messages::{ActuatorFeedback, PlantState, TorqueCommand};
use ipc_types::nodes;
use ipc_types::services::{Ipc, IpcError, Receiver, Sender};
use scenario::Scenario;

use actuator::gate::GateEvent;

use crate::core::{PlantCore, PlantEvent, PlantIo, PlantSummary};
use crate::dynamics::State;

/// Capacity of the arrival record: about 50 minutes of commands at 330 Hz.
const ARRIVALS_CAPACITY: usize = 1 << 20;

/// Runs until `shutdown` is set. With `arrivals`, every accepted command's arrival is kept in
/// memory (preallocated, no I/O in the loop) and written there as CSV at exit: the latency
/// benchmark's "command applied" instant.
pub fn run(
    scenario: &Scenario,
    run_dir: Option<&PathBuf>,
    arrivals: Option<&PathBuf>,
    shutdown: &AtomicBool,
) -> anyhow::Result<PlantSummary> {
    let ipc = Ipc::new(nodes::PLANT_SIM)?;
    let mut shell = Shell {
        truth: ipc.sender::<PlantState>()?,
        feedback: ipc.sender::<ActuatorFeedback>()?,
        // Paired: only this run's daemon is obeyed (ipc_types::services).
        commands: ipc.receiver_from::<TorqueCommand>(nodes::DAEMON)?,
        arrivals: Vec::with_capacity(if arrivals.is_some() { ARRIVALS_CAPACITY } else { 0 }),
        error: None,
    };
    let mut core = PlantCore::new(scenario, monotonic_ns(), State::from_initial(&scenario.initial));
    if !core.feedback_windows().is_empty() {
        tracing::warn!(
            windows = core.feedback_windows().len(),
            "FAULT INJECTION: wheel feedback follows the fault schedule"
        );
    }
    let p = &scenario.plant;
    tracing::info!(rate_hz = p.rate_hz, watchdog_ms = p.watchdog_timeout_ms, "plant running");
    while !shutdown.load(Ordering::Relaxed) {
        shell.commands.wait_until(core.next_wakeup_ns())?;
        core.wake(&mut shell);
        if let Some(e) = shell.error.take() {
            return Err(e.into());
        }
    }
    let summary = core.summary(shell.commands.refused());
    if let Some(dir) = run_dir {
        std::fs::write(dir.join("plant.json"), serde_json::to_string_pretty(&summary)?)?;
    }
    if let Some(path) = arrivals {
        let mut text = String::from("seq,publish_time_ns,arrival_ns\n");
        for (seq, published, arrived) in &shell.arrivals {
            text.push_str(&format!("{seq},{published},{arrived}\n"));
        }
        std::fs::write(path, text)?;
    }
    Ok(summary)
}

/// The core's [`PlantIo`] in the real process; a transport error is kept and ends the loop.
struct Shell {
    truth: Sender<PlantState>,
    feedback: Sender<ActuatorFeedback>,
    commands: Receiver<TorqueCommand>,
    /// Accepted commands: number, publish stamp, arrival (preallocated; full, it stops).
    arrivals: Vec<(u64, u64, u64)>,
    error: Option<IpcError>,
}

impl PlantIo for Shell {
    fn now_ns(&mut self) -> u64 {
        monotonic_ns()
    }

    fn next_command(&mut self) -> Option<TorqueCommand> {
        self.commands.receive().unwrap_or_else(|e| {
            self.error.get_or_insert(e);
            None
        })
    }

    fn commands_from_unpaired(&self) -> u64 {
        self.commands.refused()
    }

    fn truth(&mut self, s: &PlantState) {
        if let Err(e) = self.truth.send(s) {
            self.error.get_or_insert(e);
        }
    }

    fn feedback(&mut self, f: &ActuatorFeedback) {
        if let Err(e) = self.feedback.send(f) {
            self.error.get_or_insert(e);
        }
    }

    fn event(&mut self, e: PlantEvent) {
        match e {
            PlantEvent::Gate(GateEvent::Accepted { seq, publish_ns, arrival_ns }) => {
                if self.arrivals.len() < self.arrivals.capacity() {
                    self.arrivals.push((seq, publish_ns, arrival_ns));
                }
            }
            PlantEvent::Gate(g) => actuator::gate_log::log(&g),
            PlantEvent::Integrated { .. } => {}
        }
    }
}
