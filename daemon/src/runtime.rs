//! The real-time loop: wait for a pose, validate, control, publish, in one thread. It does not
//! allocate, lock, block on I/O or log: everything it has to say goes to the telemetry thread
//! through a bounded channel, and what does not fit is counted as dropped.
//!
//! It blocks on the pose listener until the next pose or its next deadline (the pose deadline,
//! or the next repeated STOP), whichever comes first ([`Receiver::wait_until`]; why not an
//! iceoryx2 WaitSet is measured there).

use std::cell::Cell;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::Context;
use crossbeam_channel::TrySendError;
use ipc_types::clock::{monotonic_ns, spin_then_block};
use ipc_types::messages::{ActuatorFeedback, CommandMode, Message, MocapPose, StopReason, TorqueCommand};
use ipc_types::nodes;
use ipc_types::services::{Ipc, Receiver, Sender};
use scenario::{Scenario, WaitStrategy};

use crate::safety::{SafetyLoop, Snapshot, Telemetry};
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

    let d = &scenario.daemon;
    let (tx, rx) = crossbeam_channel::bounded(d.telemetry_capacity);
    let telemetry =
        telemetry::spawn(rx, opts.run_dir.clone(), Duration::from_secs_f64(1.0 / d.status_rate_hz))?;

    let mut core = SafetyLoop::new(scenario, kind);
    let ports = Ports { commands: &commands, poses: &poses, feedback: &feedback };
    let mut sink = Sink { tx, dropped: 0, disconnected: false };
    let result = run_loop(&mut core, &ports, scenario, opts, shutdown, &mut sink, after_cycle);
    drop(sink);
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

struct Ports<'a> {
    commands: &'a Sender<TorqueCommand>,
    poses: &'a Receiver<MocapPose>,
    feedback: &'a Receiver<ActuatorFeedback>,
}

/// The loop's end of the telemetry channel: never blocks; what does not fit is counted, and a
/// telemetry thread that is gone is noticed (the loop then stops: nobody would see what it does).
struct Sink {
    tx: crossbeam_channel::Sender<Telemetry>,
    dropped: u64,
    disconnected: bool,
}

impl Sink {
    fn send(&mut self, e: Telemetry) {
        match self.tx.try_send(e) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) => self.dropped += 1,
            Err(TrySendError::Disconnected(_)) => self.disconnected = true,
        }
    }
}

fn run_loop(
    core: &mut SafetyLoop,
    ports: &Ports,
    scenario: &Scenario,
    opts: &Options,
    shutdown: &AtomicBool,
    sink: &mut Sink,
    after_cycle: &mut dyn FnMut(u64),
) -> anyhow::Result<Snapshot> {
    let d = &scenario.daemon;
    let frame_ns = (1e9 / scenario.timing.control_rate_hz) as u64;
    let spin_window_ns = (d.spin_window_us * 1e3) as u64;
    let status_period_ns = (1e9 / d.status_rate_hz) as u64;

    let published = Cell::new(0u64);
    let mut steps = 0u64;
    let mut next_status_ns = monotonic_ns();
    let mut last_pose_ns = 0u64;

    let publish = |core: &mut SafetyLoop, cmd: TorqueCommand, sink: &mut Sink| -> anyhow::Result<()> {
        let cmd = core.seal(cmd, monotonic_ns(), &mut |e| sink.send(e));
        ports.commands.send(&cmd)?;
        published.set(published.get() + 1);
        sink.send(Telemetry::Command(cmd));
        Ok(())
    };

    while !shutdown.load(Ordering::Relaxed) {
        if sink.disconnected {
            anyhow::bail!("the telemetry thread is gone: stopping");
        }
        let wake_ns = core.next_wakeup_ns().min(next_status_ns);
        // Spin-then-block: busy-poll the subscriber in a window around the next pose's expected
        // arrival, so it is picked up without a scheduler wake-up; block otherwise.
        if d.wait_strategy == WaitStrategy::SpinThenBlock && last_pose_ns != 0 {
            let expected_ns = last_pose_ns + frame_ns;
            spin_then_block(
                |t| ports.poses.wait_until(t),
                || ports.poses.has_samples(),
                expected_ns.saturating_sub(spin_window_ns),
                expected_ns + spin_window_ns,
                wake_ns,
            )?;
            ports.poses.drain_events();
        } else {
            ports.poses.wait_until(wake_ns)?;
        }
        // Deadlines first, against the state before this wake-up: a daemon woken late (held
        // up, or the machine paused) has missed the deadline itself, whatever waits in its queue.
        if let Some(cmd) = core.timers(monotonic_ns(), &mut |e| sink.send(e)) {
            publish(core, cmd, sink)?;
        }

        // Poses first: their receive time is taken before anything else delays it.
        while let Some(pose) = ports.poses.receive()? {
            let received = monotonic_ns();
            last_pose_ns = received;
            core.pose(&pose, received, &mut |e| sink.send(e));
        }
        while let Some(fb) = ports.feedback.receive()? {
            core.feedback(fb, monotonic_ns(), &mut |e| sink.send(e));
        }
        if let Some(cmd) = core.control(&mut |e| sink.send(e)) {
            steps += 1;
            if opts.inject_panic_after == Some(steps) {
                panic!("FAULT INJECTION: panic after {steps} control steps");
            }
            if let Some(delay) = opts.inject_compute_delay.filter(|_| steps % opts.inject_every.max(1) == 0) {
                let until = monotonic_ns() + delay.as_nanos() as u64;
                while monotonic_ns() < until {
                    std::hint::spin_loop();
                }
            }
            publish(core, cmd, sink)?;
        }
        if let Some(cmd) = core.timers(monotonic_ns(), &mut |e| sink.send(e)) {
            publish(core, cmd, sink)?;
        }
        let now = monotonic_ns();
        if now >= next_status_ns {
            next_status_ns = now + status_period_ns;
            let s = snapshot(core, ports, published.get(), sink.dropped, now);
            sink.send(Telemetry::Snapshot(s));
        }
        after_cycle(published.get());
    }
    let cmd = core.shutdown(monotonic_ns(), &mut |e| sink.send(e));
    publish(core, cmd, sink)?;
    let last = snapshot(core, ports, published.get(), sink.dropped, monotonic_ns());
    sink.send(Telemetry::Snapshot(last));
    Ok(last)
}

fn snapshot(core: &SafetyLoop, ports: &Ports, published: u64, dropped: u64, at_ns: u64) -> Snapshot {
    Snapshot {
        counters: *core.counters(),
        commands_published: published,
        telemetry_dropped: dropped,
        poses_from_unpaired: ports.poses.refused(),
        feedback_from_unpaired: ports.feedback.refused(),
        mode: core.mode() as u8,
        stop_reason: core.stop_reason() as u8,
        at_ns,
    }
}
