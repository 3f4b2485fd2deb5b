//! The daemon's shell: the real-time loop around [`DaemonCore`], in one thread. It waits, reads
//! `CLOCK_MONOTONIC`, and moves samples between the core and iceoryx2; the decisions are the
//! core's. It does not allocate, lock, block on I/O or log: what the core says goes to the
//! telemetry thread through a bounded channel, and what does not fit is counted as dropped.
//!
//! It blocks on the pose listener until the next pose or the core's next deadline (the pose
//! deadline, or the next repeated STOP), whichever comes first ([`Receiver::wait_until`]; why
//! not an iceoryx2 WaitSet is measured there).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use crossbeam_channel::TrySendError;
use ipc_types::clock::{monotonic_ns, spin_then_block};
use ipc_types::messages::{
    ActuatorFeedback, BodiesFrame, CommandMode, Message, MocapPose, StopReason, TorqueCommand,
};
use ipc_types::nodes;
use ipc_types::services::{Ipc, IpcError, Receiver, Sender};
use scenario::{Scenario, WaitStrategy};

use crate::core::{DaemonCore, DaemonIo, TransportCounts};
use crate::events::{Input, SampleId, Snapshot, Taken, Telemetry};
use crate::telemetry;
use controller::ControllerKind;

/// Options from the command line.
#[derive(Debug, Clone, Default)]
pub struct Options {
    pub run_dir: Option<PathBuf>,
    /// Fault injection, only with the explicit `--inject-compute-delay-us` flag: every
    /// `inject_every`-th control step is delayed by this much.
    pub inject_compute_delay: Option<Duration>,
    pub inject_every: u64,
    /// Fault injection, only with the explicit `--inject-panic-after-steps` flag: the loop
    /// panics after this many control steps (the exit path must still brake the robot).
    pub inject_panic_after: Option<u64>,
}

/// Runs until `shutdown` is set; returns the final counters.
pub fn run(
    scenario: &Scenario,
    kind: ControllerKind,
    opts: &Options,
    shutdown: &AtomicBool,
) -> anyhow::Result<RunSummary> {
    run_observed(scenario, kind, opts, shutdown, &mut |_| {})
}

/// How a run of the loop ended: its last snapshot, and what the telemetry thread published.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct RunSummary {
    #[serde(flatten)]
    pub last: Snapshot,
    /// Status messages sent (`robot/daemon/status`).
    pub status_published: u64,
}

/// [`run`], calling `after_cycle(commands_published)` on the loop's thread at the end of every
/// wake-up (the allocation test counts there).
pub fn run_observed(
    scenario: &Scenario,
    kind: ControllerKind,
    opts: &Options,
    shutdown: &AtomicBool,
    after_cycle: &mut dyn FnMut(u64),
) -> anyhow::Result<RunSummary> {
    let ipc = Ipc::new(nodes::DAEMON)?;
    let commands = ipc.sender::<TorqueCommand>().context("is another daemon running?")?;
    // From here on, every way out of this function brakes the robot first.
    let _stop_on_exit = StopOnExit(&commands);
    // Paired: only this run's bridge and plant are listened to (ipc_types::services).
    let poses = ipc.receiver_from::<MocapPose>(nodes::MOCAP_BRIDGE)?;
    let feedback = ipc.receiver_from::<ActuatorFeedback>(scenario.hardware.interface.feedback_node())?;
    let bodies = ipc.receiver_from::<BodiesFrame>(nodes::MOCAP_BRIDGE)?;

    let d = &scenario.daemon;
    let (tx, rx) = crossbeam_channel::bounded(d.telemetry_capacity);
    let telemetry =
        telemetry::spawn(rx, opts.run_dir.clone(), Duration::from_secs_f64(1.0 / d.status_rate_hz))?;

    let mut core = DaemonCore::new(scenario, kind);
    let mut shell = Shell {
        poses: &poses,
        feedback: &feedback,
        bodies: &bodies,
        commands: &commands,
        tx,
        dropped: 0,
        disconnected: false,
        error: None,
        journal: opts.run_dir.is_some(),
        opts,
    };
    let result = run_loop(&mut core, &mut shell, scenario, shutdown, after_cycle);
    drop(shell);
    let telemetry = telemetry.join().map_err(|_| anyhow::anyhow!("the telemetry thread panicked"))?;
    let last = result?;
    Ok(RunSummary { last, status_published: telemetry? })
}

/// Sends a best-effort STOP when dropped: an error returned by `?` or a panic unwinding out of
/// the loop still tells the plant to brake (the clean exit has sent its own STOP before; one
/// more is harmless). The plant never refuses a STOP for its age or order.
struct StopOnExit<'a>(&'a Sender<TorqueCommand>);

impl Drop for StopOnExit<'_> {
    fn drop(&mut self) {
        let stop = TorqueCommand {
            layout_version: TorqueCommand::LAYOUT_VERSION,
            mode: CommandMode::Stop as u8,
            stop_reason: StopReason::Shutdown as u8,
            region: crate::safety::NO_REGION,
            publish_time_ns: monotonic_ns(),
            h: f64::NAN,
            v_lyap: f64::NAN,
            ..Default::default()
        };
        let _ = self.0.send(&stop);
    }
}

/// The core's [`DaemonIo`] in the real process: `CLOCK_MONOTONIC`, iceoryx2, and the telemetry
/// channel, which never blocks (what does not fit is counted; a telemetry thread that is gone is
/// noticed, and the loop then stops: nobody would see what it does). A transport error is kept
/// and ends the loop after the wake-up.
struct Shell<'a> {
    poses: &'a Receiver<MocapPose>,
    feedback: &'a Receiver<ActuatorFeedback>,
    bodies: &'a Receiver<BodiesFrame>,
    commands: &'a Sender<TorqueCommand>,
    tx: crossbeam_channel::Sender<Telemetry>,
    dropped: u64,
    disconnected: bool,
    error: Option<IpcError>,
    /// Journal every input (with a run directory to write it to).
    journal: bool,
    opts: &'a Options,
}

impl Shell<'_> {
    fn send(&mut self, e: Telemetry) {
        match self.tx.try_send(e) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => self.dropped += 1,
            Err(TrySendError::Disconnected(_)) => self.disconnected = true,
        }
    }

    fn journal(&mut self, input: Input) {
        if self.journal {
            self.send(Telemetry::Input(input));
        }
    }

    /// The next sample of `from`, stamped as taken; a receive error is kept and ends the loop.
    fn take<T: Message>(&mut self, from: fn(&Self) -> &Receiver<T>) -> Option<(T, u64)> {
        match from(self).receive() {
            Ok(Some(sample)) => Some((sample, monotonic_ns())),
            Ok(None) => None,
            Err(e) => {
                self.error.get_or_insert(e);
                None
            }
        }
    }
}

impl DaemonIo for Shell<'_> {
    fn now_ns(&mut self) -> u64 {
        let now = monotonic_ns();
        self.journal(Input::Clock(now));
        now
    }

    fn next_pose(&mut self) -> Option<(MocapPose, u64)> {
        let taken = self.take(|s| s.poses);
        self.journal(Input::Pose(taken.map(|(p, at_ns)| Taken { id: pose_id(&p), at_ns })));
        taken
    }

    fn next_feedback(&mut self) -> Option<(ActuatorFeedback, u64)> {
        let taken = self.take(|s| s.feedback);
        self.journal(Input::Feedback(taken.map(|(f, at_ns)| Taken { id: feedback_id(&f), at_ns })));
        taken
    }

    fn next_bodies(&mut self) -> Option<(BodiesFrame, u64)> {
        let taken = self.take(|s| s.bodies);
        self.journal(Input::Bodies(taken.map(|(f, at_ns)| Taken { id: bodies_id(&f), at_ns })));
        taken
    }

    fn publish(&mut self, cmd: &TorqueCommand) {
        if let Err(e) = self.commands.send(cmd) {
            self.error.get_or_insert(e);
        }
    }

    fn telemetry(&mut self, event: Telemetry) {
        self.send(event);
    }

    fn after_step(&mut self, step: u64) {
        let o = self.opts;
        if o.inject_panic_after == Some(step) {
            panic!("FAULT INJECTION: panic after {step} control steps");
        }
        if let Some(delay) = o.inject_compute_delay.filter(|_| step % o.inject_every.max(1) == 0) {
            let until = monotonic_ns() + delay.as_nanos() as u64;
            while monotonic_ns() < until {
                std::hint::spin_loop();
            }
        }
    }

    fn transport_counts(&self) -> TransportCounts {
        TransportCounts {
            poses_from_unpaired: self.poses.refused(),
            feedback_from_unpaired: self.feedback.refused(),
            bodies_from_unpaired: self.bodies.refused(),
            telemetry_dropped: self.dropped,
        }
    }
}

/// A pose's name in a recording: its frame and publish stamp.
pub fn pose_id(p: &MocapPose) -> SampleId {
    SampleId { number: p.frame, stamp_ns: p.publish_time_ns }
}

/// A bodies frame's name in a recording: its frame and publish stamp.
pub fn bodies_id(f: &BodiesFrame) -> SampleId {
    SampleId { number: f.frame, stamp_ns: f.publish_time_ns }
}

/// A feedback's name in a recording: its number and stamp.
pub fn feedback_id(f: &ActuatorFeedback) -> SampleId {
    SampleId { number: f.seq, stamp_ns: f.time_ns }
}

fn run_loop(
    core: &mut DaemonCore,
    shell: &mut Shell,
    scenario: &Scenario,
    shutdown: &AtomicBool,
    after_cycle: &mut dyn FnMut(u64),
) -> anyhow::Result<Snapshot> {
    let d = &scenario.daemon;
    let spin_window_ns = (d.spin_window_us * 1e3) as u64;
    while !shutdown.load(Ordering::Relaxed) {
        if shell.disconnected {
            anyhow::bail!("the telemetry thread is gone: stopping");
        }
        let wake_ns = core.next_wakeup_ns();
        // Spin-then-block: busy-poll the subscriber in a window around the next pose's expected
        // arrival, so it is picked up without a scheduler wake-up; block otherwise.
        match core.next_expected_input_ns().filter(|_| d.wait_strategy == WaitStrategy::SpinThenBlock) {
            Some(expected_ns) => {
                spin_then_block(
                    |t| shell.poses.wait_until(t),
                    || shell.poses.has_samples(),
                    expected_ns.saturating_sub(spin_window_ns),
                    expected_ns + spin_window_ns,
                    wake_ns,
                )?;
                shell.poses.drain_events();
            }
            None => {
                shell.poses.wait_until(wake_ns)?;
            }
        }
        shell.journal(Input::Wake);
        core.wake(shell);
        if let Some(e) = shell.error.take() {
            return Err(e.into());
        }
        after_cycle(core.published());
    }
    shell.journal(Input::Shutdown);
    let last = core.shutdown(shell);
    match shell.error.take() {
        Some(e) => Err(e.into()),
        None => Ok(last),
    }
}
