//! The actuator process's shell: the motors armed, [`ActuatorCore`] run against the wall
//! clock over iceoryx2 until shutdown, the robot braked to rest and the motors disarmed on
//! every way out.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use controller::safe::backup::brake_torques;
use controller::transform::{Torques, body_velocity};
use ipc_types::clock::monotonic_ns;
use ipc_types::latency::LatencySummary;
use ipc_types::messages::{ActuatorFeedback, TorqueCommand};
use ipc_types::nodes;
use ipc_types::services::{Ipc, IpcError, Receiver, Sender};
use scenario::Scenario;
use serde::Serialize;

use crate::core::{ActuatorCore, ActuatorCounts, ActuatorEvent, ActuatorIo};
use crate::hardware::{CycleError, MotorController};

/// The run's record, written to `actuator.json`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ActuatorSummary {
    pub commands_accepted: u64,
    pub commands_rejected: u64,
    pub commands_from_unpaired: u64,
    pub watchdog_trips: u64,
    pub track_expiries: u64,
    #[serde(flatten)]
    pub counts: ActuatorCounts,
    /// A command's publish (by the daemon) to its arrival here.
    pub publish_to_arrival: LatencySummary,
    /// A command's arrival to its torques written to the link.
    pub command_to_written: LatencySummary,
    /// One read of the wheels: two feedback requests and one health check, each a round trip
    /// over the link.
    pub read: LatencySummary,
    /// The feedback request sent to the feedback published (both wheels and a health check).
    pub request_to_published: LatencySummary,
    pub hardware: serde_json::Value,
    /// The motors were disarmed with zero torque on the way out.
    pub deactivated: bool,
}

impl ActuatorSummary {
    /// What `core` counted and measured; `commands_from_unpaired`: what the transport refused.
    pub fn record(&mut self, core: &ActuatorCore, commands_from_unpaired: u64) {
        let g = core.gate().counts();
        let l = &core.latencies;
        (self.commands_accepted, self.commands_rejected, self.watchdog_trips, self.track_expiries) =
            (g.commands_accepted, g.commands_rejected, g.watchdog_trips, g.track_expiries);
        self.commands_from_unpaired = commands_from_unpaired;
        self.counts = core.counts.clone();
        self.publish_to_arrival = l.publish_to_arrival.summary();
        self.command_to_written = l.command_to_written.summary();
        self.read = l.read.summary();
        self.request_to_published = l.request_to_published.summary();
    }
}

/// Runs until `shutdown`; the motors are armed first and disarmed on every way out.
pub fn run(
    scenario: &Scenario,
    hardware: &mut dyn MotorController,
    run_dir: Option<&Path>,
    shutdown: &AtomicBool,
) -> anyhow::Result<ActuatorSummary> {
    if let Err(e) = hardware.activate() {
        // Whatever the start-up armed before it failed is disarmed again.
        let _ = hardware.deactivate();
        anyhow::bail!("starting the motor controller: {e}");
    }
    tracing::info!("motors armed");
    let mut summary = ActuatorSummary::default();
    let result = Armed { hardware: &mut *hardware, summary: &mut summary }.run(scenario, shutdown);
    summary.hardware = hardware.report();
    let out = result.map(|()| summary);
    if let (Ok(summary), Some(dir)) = (&out, run_dir) {
        std::fs::write(dir.join("actuator.json"), serde_json::to_string_pretty(summary)?)?;
    }
    out
}

/// The motors while armed: dropping it (every way out, a panic too) disarms them.
struct Armed<'a> {
    hardware: &'a mut dyn MotorController,
    summary: &'a mut ActuatorSummary,
}

impl Drop for Armed<'_> {
    fn drop(&mut self) {
        match self.hardware.deactivate() {
            Ok(()) => {
                self.summary.deactivated = true;
                tracing::info!("motors disarmed with zero torque");
            }
            Err(e) => {
                tracing::error!("disarming the motors failed: {e} (the ODrive's watchdog disarms them)")
            }
        }
    }
}

impl Armed<'_> {
    /// The loop. Its publisher appears only now, with the motors armed: the supervisor takes it
    /// for the actuator's readiness.
    fn run(&mut self, scenario: &Scenario, shutdown: &AtomicBool) -> anyhow::Result<()> {
        let ipc = Ipc::new(scenario::Interface::Odrive.feedback_node())?;
        let mut shell = Shell {
            feedback: ipc.sender::<ActuatorFeedback>()?,
            // Paired: only this run's daemon is obeyed (ipc_types::services).
            commands: ipc.receiver_from::<TorqueCommand>(nodes::DAEMON)?,
            error: None,
        };
        let mut core = ActuatorCore::new(scenario, monotonic_ns());
        while !shutdown.load(Ordering::Relaxed) {
            shell.commands.wait_until(core.next_wakeup_ns())?;
            core.wake(&mut shell, &mut *self.hardware);
            if let Some(e) = shell.error.take() {
                return Err(e.into());
            }
        }
        if !core.in_fault() {
            let (limit, hold_s) = core.brake();
            brake_to_rest(&mut *self.hardware, &scenario.robot, limit, hold_s, core.read_cap_ns());
        }
        let w = core.wheels();
        tracing::info!(wheel_l = w.left, wheel_r = w.right, "actuator stopping");
        self.summary.record(&core, shell.commands.refused());
        Ok(())
    }
}

/// The core's [`ActuatorIo`] in the real process; a transport error is kept and ends the loop.
struct Shell {
    feedback: Sender<ActuatorFeedback>,
    commands: Receiver<TorqueCommand>,
    error: Option<IpcError>,
}

impl ActuatorIo for Shell {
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

    fn feedback(&mut self, f: &ActuatorFeedback) {
        if let Err(e) = self.feedback.send(f) {
            self.error.get_or_insert(e);
        }
    }

    fn event(&mut self, e: ActuatorEvent<'_>) {
        match e {
            ActuatorEvent::Gate(g) => crate::gate_log::log(&g),
            ActuatorEvent::Fault(why) => tracing::error!("motor controller fault: {why}: STOP"),
            ActuatorEvent::RearmFailed(e) => tracing::error!("re-arming failed: {e}"),
            ActuatorEvent::StillUnreachable(e) => {
                tracing::warn!("the motor controller is still unreachable: {e}")
            }
            ActuatorEvent::Recovered(f) => {
                tracing::warn!(?f, "motor controller back: braking until the daemon commands")
            }
        }
    }
}

/// On the way out, the robot is braked to rest (bounded) before the motors are disarmed: an
/// ODrive disarmed while the robot moves lets it coast.
fn brake_to_rest(
    hardware: &mut dyn MotorController,
    robot: &scenario::Robot,
    limit: f64,
    hold_s: f64,
    cycle_ns: u64,
) {
    let budget = std::time::Duration::from_nanos(cycle_ns);
    let start = monotonic_ns();
    while monotonic_ns() < start + MAX_BRAKE_NS {
        let w = match hardware.read(budget) {
            Ok(w) => w,
            // Unseen wheels get no torque (a brake held on a guess reverses the robot).
            Err(e) => {
                if hardware.write(Torques { left: 0.0, right: 0.0 }).is_err()
                    || matches!(e, CycleError::Fault(_))
                {
                    return;
                }
                continue;
            }
        };
        if w.left.abs().max(w.right.abs()) < AT_REST_RAD_S {
            return;
        }
        let (v, omega) = body_velocity(robot, w);
        if hardware.write(brake_torques(robot, v, omega, limit, hold_s)).is_err() {
            return;
        }
        std::thread::sleep(budget);
    }
    tracing::warn!("not at rest within {} s of braking: disarming anyway", MAX_BRAKE_NS as f64 * 1e-9);
}

/// Wheels slower than this [rad/s] are at rest (about 1.5 mm/s at the rim of a 3 cm wheel).
const AT_REST_RAD_S: f64 = 0.05;
/// The longest brake on the way out: well beyond a stop from the safe mode's top speed.
const MAX_BRAKE_NS: u64 = 2_000_000_000;
