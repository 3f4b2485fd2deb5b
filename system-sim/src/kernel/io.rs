//! The cores' I/O in the kernel: their clocks, and the links they take from and publish to.

use rand::Rng;
use rand::rngs::StdRng;

use actuator::core::{ActuatorEvent, ActuatorIo};
use daemon::core::{DaemonIo, TransportCounts};
use daemon::events::Telemetry;
use ipc_types::messages::{ActuatorFeedback, BodiesFrame, Message, MocapPose, PlantState, TorqueCommand};
use mocap_bridge::core::BridgeIo;
use plant_sim::core::{PlantEvent, PlantIo};

use crate::config::SimConfig;
use crate::link::{Disturbance, Link};
use crate::schedule::{Kind, LinkName, SimFault};
use crate::trace::{Trace, channel};

/// The link of topic `T` with the schedule's disturbances of it.
pub(super) fn link<T: Message>(cfg: &SimConfig, faults: &[SimFault], name: LinkName) -> Link<T> {
    let mut l = Link::new(T::QOS.buffer, T::QOS.history, cfg.delay(name));
    for f in faults {
        let (extra_delay_ns, loss) = match f.kind {
            Kind::LinkDelay(n) if n == name => ((f.value * 1e6) as u64, 0.0),
            Kind::LinkLoss(n) if n == name => (0, f.value),
            _ => continue,
        };
        let t0 = cfg.start_ns;
        l.disturb(Disturbance { from_ns: t0 + f.at_ns, to_ns: t0 + f.end_ns(), extra_delay_ns, loss });
    }
    l
}

pub(super) struct BridgeSim<'k> {
    /// On the bridge's clock.
    pub(super) now: u64,
    pub(super) offset: i64,
    pub(super) truth: &'k mut Link<PlantState>,
    pub(super) poses: &'k mut Link<MocapPose>,
    pub(super) rng: &'k mut StdRng,
    pub(super) trace: &'k mut Trace,
}

impl BridgeIo for BridgeSim<'_> {
    fn now_ns(&mut self) -> u64 {
        self.now
    }
    fn next_truth(&mut self) -> Option<PlantState> {
        self.truth.take()
    }
    fn publish(&mut self, pose: &MocapPose) {
        let world = (self.now as i64 - self.offset) as u64;
        self.poses.send(world, *pose, self.rng);
        self.trace.digest.add(channel::POSE, world, pose);
        self.trace.poses.push(*pose);
    }
}

pub(super) struct DaemonSim<'k> {
    pub(super) now: u64,
    /// When this wake-up began.
    pub(super) woke: u64,
    pub(super) cfg: &'k SimConfig,
    pub(super) faults: &'k [SimFault],
    pub(super) poses: &'k mut Link<MocapPose>,
    pub(super) feedback: &'k mut Link<ActuatorFeedback>,
    pub(super) commands: &'k mut Link<TorqueCommand>,
    pub(super) rng: &'k mut StdRng,
    pub(super) trace: &'k mut Trace,
}

impl DaemonIo for DaemonSim<'_> {
    fn now_ns(&mut self) -> u64 {
        self.now
    }
    fn next_pose(&mut self) -> Option<(MocapPose, u64)> {
        self.poses.take().map(|p| (p, self.now))
    }
    fn next_feedback(&mut self) -> Option<(ActuatorFeedback, u64)> {
        let f = self.feedback.take()?;
        self.trace.feedback_taken.push((self.now, f.time_ns));
        Some((f, self.now))
    }
    /// No simulated bridge measures bodies yet (`docs/bodies.md`, "not built"): a scenario that
    /// declares some stops the robot here as it does in the real processes.
    fn next_bodies(&mut self) -> Option<(BodiesFrame, u64)> {
        None
    }
    fn publish(&mut self, cmd: &TorqueCommand) {
        self.commands.send(self.now, *cmd, self.rng);
        self.trace.digest.add(channel::COMMAND, self.now, cmd);
        self.trace.commands.push(*cmd);
    }
    fn telemetry(&mut self, event: Telemetry) {
        match event {
            Telemetry::Snapshot(s) => self.trace.daemon_snapshots.push(s),
            e => self.trace.daemon_events.push(e),
        }
    }
    /// The step's compute time: the configured time, a drawn jitter, and what a `compute`
    /// fault of the schedule adds to this step.
    fn after_step(&mut self, step: u64) {
        let c = self.cfg;
        let jitter = if c.compute_jitter_ns > 0 { self.rng.random_range(0..=c.compute_jitter_ns) } else { 0 };
        let extra: u64 = self
            .faults
            .iter()
            .filter(|f| {
                f.kind == Kind::Compute
                    && (c.start_ns + f.at_ns..c.start_ns + f.end_ns()).contains(&self.woke)
                    && step % f.every == 0
            })
            .map(|f| (f.value * 1e3) as u64)
            .sum();
        self.now += c.compute_ns + jitter + extra;
    }
    fn transport_counts(&self) -> TransportCounts {
        TransportCounts::default()
    }
}

/// The I/O of the process behind the commands: the plant's core, or the actuator's.
pub(super) struct MotorsSim<'k> {
    pub(super) now: u64,
    pub(super) commands: &'k mut Link<TorqueCommand>,
    pub(super) truth: &'k mut Link<PlantState>,
    pub(super) feedback: &'k mut Link<ActuatorFeedback>,
    pub(super) rng: &'k mut StdRng,
    pub(super) trace: &'k mut Trace,
}

impl MotorsSim<'_> {
    fn send_feedback(&mut self, f: &ActuatorFeedback) {
        self.feedback.send(self.now, *f, self.rng);
        self.trace.digest.add(channel::FEEDBACK, self.now, f);
        self.trace.feedback.push(*f);
    }
}

impl PlantIo for MotorsSim<'_> {
    fn now_ns(&mut self) -> u64 {
        self.now
    }
    fn next_command(&mut self) -> Option<TorqueCommand> {
        self.commands.take()
    }
    fn commands_from_unpaired(&self) -> u64 {
        0
    }
    fn truth(&mut self, s: &PlantState) {
        self.truth.send(self.now, *s, self.rng);
        self.trace.digest.add(channel::TRUTH, self.now, s);
        self.trace.truth.push(*s);
    }
    fn feedback(&mut self, f: &ActuatorFeedback) {
        self.send_feedback(f);
    }
    fn event(&mut self, e: PlantEvent) {
        match e {
            PlantEvent::Gate(g) => self.trace.gate_events.push((self.now, g)),
            PlantEvent::Integrated { from_ns, to_ns, drive } => {
                if drive.mode == ipc_types::messages::PlantMode::Track && to_ns > from_ns {
                    self.trace.track_segments.push((from_ns, to_ns, drive.valid_until_ns));
                }
            }
        }
    }
}

impl ActuatorIo for MotorsSim<'_> {
    fn now_ns(&mut self) -> u64 {
        self.now
    }
    fn next_command(&mut self) -> Option<TorqueCommand> {
        self.commands.take()
    }
    fn commands_from_unpaired(&self) -> u64 {
        0
    }
    fn feedback(&mut self, f: &ActuatorFeedback) {
        self.send_feedback(f);
    }
    fn event(&mut self, e: ActuatorEvent<'_>) {
        match e {
            ActuatorEvent::Gate(g) => self.trace.gate_events.push((self.now, g)),
            e => self.trace.actuator_events.push((self.now, format!("{e:?}"))),
        }
    }
}
