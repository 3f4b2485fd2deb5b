//! The daemon's core: one wake-up of the safety controller, in its one order, with no clock,
//! transport, thread or log of its own. The real process ([`crate::runtime`]) and the
//! simulation kernel (`system-sim`) call the very same [`DaemonCore::wake`]; each gives it a
//! [`DaemonIo`]: the clock to read, the samples waiting, and where commands and telemetry go.
//!
//! The order of a wake-up, written here once:
//! 1. deadlines, against the state before this wake-up: a daemon woken late (held up, or the
//!    machine paused) has missed the deadline itself, whatever waits in its queue;
//! 2. every waiting pose, each stamped as it is taken (before anything else delays it);
//! 3. every waiting frame of the other bodies, where the scenario declares some;
//! 4. every waiting wheel feedback;
//! 5. the control step for the newest accepted pose, its compute time, its command sealed and
//!    published;
//! 6. deadlines again (a STOP the step asked for, or one due meanwhile);
//! 7. the status snapshot, at its rate.

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use ipc_types::messages::{ActuatorFeedback, BodiesFrame, MocapPose, TorqueCommand};
use scenario::Scenario;

use crate::events::{Snapshot, Telemetry};
use crate::safety::SafetyLoop;
use controller::ControllerKind;

/// What the core asks of its shell. Nothing here may block, allocate or log on the real-time
/// path: the real shell reads `CLOCK_MONOTONIC` and iceoryx2, the simulation its virtual
/// clock and links.
pub trait DaemonIo {
    /// Now, on this process's clock [ns].
    fn now_ns(&mut self) -> u64;
    /// The next waiting pose of this run's bridge and the instant it was taken, if any.
    fn next_pose(&mut self) -> Option<(MocapPose, u64)>;
    /// The next waiting wheel feedback of this run's plant or actuator and the instant it was
    /// taken, if any.
    fn next_feedback(&mut self) -> Option<(ActuatorFeedback, u64)>;
    /// The next waiting frame of the other tracked bodies of this run's bridge and the instant
    /// it was taken, if any.
    fn next_bodies(&mut self) -> Option<(BodiesFrame, u64)>;
    /// Publishes a sealed command.
    fn publish(&mut self, cmd: &TorqueCommand);
    /// Hands an event to telemetry.
    fn telemetry(&mut self, event: Telemetry);
    /// After control step number `step`, before its command is sealed: where the step's compute
    /// time shows. The real shell injects a delay or a panic here when asked to; the simulation
    /// advances the daemon's clock by its compute-time model.
    fn after_step(&mut self, step: u64);
    /// What the transport counted for the snapshot: samples refused from publishers other than
    /// this run's (poses, feedback), and telemetry events that found the channel full.
    fn transport_counts(&self) -> TransportCounts;
}

/// What the shell's transport counts, for the snapshot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TransportCounts {
    pub poses_from_unpaired: u64,
    pub feedback_from_unpaired: u64,
    pub bodies_from_unpaired: u64,
    pub telemetry_dropped: u64,
}

pub struct DaemonCore {
    safety: SafetyLoop,
    frame_ns: u64,
    status_period_ns: u64,
    /// The next status snapshot is due here (0: at the first wake-up).
    next_status_ns: u64,
    /// When the last pose was taken (0: none yet).
    last_pose_ns: u64,
    steps: u64,
    published: u64,
}

impl DaemonCore {
    pub fn new(scenario: &Scenario, kind: ControllerKind) -> Self {
        Self {
            safety: SafetyLoop::new(scenario, kind),
            frame_ns: (1e9 / scenario.timing.control_rate_hz) as u64,
            status_period_ns: (1e9 / scenario.daemon.status_rate_hz) as u64,
            next_status_ns: 0,
            last_pose_ns: 0,
            steps: 0,
            published: 0,
        }
    }

    /// The decision logic, for its state and counters.
    pub fn safety(&self) -> &SafetyLoop {
        &self.safety
    }

    /// When the core must wake up at the latest, whatever arrives.
    pub fn next_wakeup_ns(&self) -> u64 {
        self.safety.next_wakeup_ns().min(self.next_status_ns)
    }

    /// When the next pose is expected (a frame after the last was taken), once one came: a
    /// shell may busy-poll around it.
    pub fn next_expected_input_ns(&self) -> Option<u64> {
        (self.last_pose_ns != 0).then(|| self.last_pose_ns + self.frame_ns)
    }

    /// Commands published so far.
    pub fn published(&self) -> u64 {
        self.published
    }

    /// One wake-up, in the order of the module's documentation.
    pub fn wake(&mut self, io: &mut impl DaemonIo) {
        let now = io.now_ns();
        if let Some(cmd) = self.safety.timers(now, &mut |e| io.telemetry(e)) {
            self.publish(cmd, io);
        }
        while let Some((pose, received)) = io.next_pose() {
            self.last_pose_ns = received;
            self.safety.pose(&pose, received, &mut |e| io.telemetry(e));
        }
        if self.safety.takes_bodies() {
            while let Some((frame, received)) = io.next_bodies() {
                self.safety.bodies(&frame, received, &mut |e| io.telemetry(e));
            }
        }
        while let Some((fb, received)) = io.next_feedback() {
            self.safety.feedback(fb, received, &mut |e| io.telemetry(e));
        }
        if let Some(cmd) = self.safety.control(&mut |e| io.telemetry(e)) {
            self.steps += 1;
            io.after_step(self.steps);
            self.publish(cmd, io);
        }
        let now = io.now_ns();
        if let Some(cmd) = self.safety.timers(now, &mut |e| io.telemetry(e)) {
            self.publish(cmd, io);
        }
        if now >= self.next_status_ns {
            self.next_status_ns = now + self.status_period_ns;
            let s = self.snapshot(io, now);
            io.telemetry(Telemetry::Snapshot(s));
        }
    }

    /// The way out: the shutdown STOP published, and the last snapshot (also sent).
    pub fn shutdown(&mut self, io: &mut impl DaemonIo) -> Snapshot {
        let now = io.now_ns();
        let cmd = self.safety.shutdown(now, &mut |e| io.telemetry(e));
        self.publish(cmd, io);
        let now = io.now_ns();
        let last = self.snapshot(io, now);
        io.telemetry(Telemetry::Snapshot(last));
        last
    }

    fn publish(&mut self, cmd: TorqueCommand, io: &mut impl DaemonIo) {
        let now = io.now_ns();
        let cmd = self.safety.seal(cmd, now, &mut |e| io.telemetry(e));
        io.publish(&cmd);
        self.published += 1;
        io.telemetry(Telemetry::Command(cmd));
    }

    fn snapshot(&self, io: &impl DaemonIo, at_ns: u64) -> Snapshot {
        let t = io.transport_counts();
        Snapshot {
            counters: *self.safety.counters(),
            bodies: self.safety.body_tally(),
            commands_published: self.published,
            telemetry_dropped: t.telemetry_dropped,
            poses_from_unpaired: t.poses_from_unpaired,
            feedback_from_unpaired: t.feedback_from_unpaired,
            bodies_from_unpaired: t.bodies_from_unpaired,
            mode: self.safety.mode() as u8,
            stop_reason: self.safety.stop_reason() as u8,
            at_ns,
        }
    }
}

#[cfg(test)]
mod tests;
