//! The discrete-event loop: the bridge's, daemon's and plant's cores in one thread, in virtual
//! nanoseconds, over links that behave as iceoryx2 does here ([`crate::link`]).
//!
//! Each instant, in this order: the schedule's actions due (a pause, a death, a start), the
//! samples that arrive (an arrival wakes the process that blocks on that topic: the daemon on
//! poses, the plant on commands), then every process whose wake-up is due, in a fixed order
//! (bridge, daemon, plant), then a lying writer if one is at work. A process is due when its
//! core's next wake-up has come or an arrival woke it, and it is not still busy with its last
//! wake-up (the daemon's control steps take time: [`crate::config::SimConfig::compute_ns`]).
//! A paused process runs nothing while its buffers fill and overflow as they would; a dead one
//! has no buffers; a started one gets its topics' history. While the plant is dead the robot
//! coasts (no motor torque). Everything random comes from one generator seeded by the run's
//! seed, so a run is a function of (binary, scenario, schedule, configuration).

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use controller::transform::Torques;
use daemon::core::{DaemonCore, DaemonIo, TransportCounts};
use daemon::events::Telemetry;
use ipc_types::messages::{ActuatorFeedback, CommandMode, Message, MocapPose, PlantState, TorqueCommand};
use mocap_bridge::core::{BridgeCore, BridgeIo};
use plant_sim::core::{PlantCore, PlantEvent, PlantIo};
use plant_sim::dynamics::{Plant, State};
use scenario::{FaultSite, Scenario};

use crate::config::SimConfig;
use crate::link::{Disturbance, Link};
use crate::schedule::{Kind, LinkName, Process, SimFault};
use crate::trace::{BridgeRun, Life, Trace, channel};

/// A command mode no command has.
const NO_MODE: u8 = 7;

/// At most this many wake-ups at one instant: more is a core that never lets time pass.
const WAKES_PER_INSTANT: u32 = 10_000;

/// Runs `scenario` under `faults` for the configured time; returns what happened.
pub fn run(scenario: &Scenario, cfg: &SimConfig, faults: &[SimFault]) -> Trace {
    let mut k = Kernel::new(scenario, cfg, faults);
    k.run();
    k.trace
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Action {
    Start(Process),
    Pause(Process),
    Resume(Process),
    Kill(Process),
    Terminate(Process),
    LieStart,
    LieEnd,
}

/// One process: its core while it lives.
struct Slot<C> {
    core: Option<C>,
    paused: bool,
    /// Busy with its last wake-up until here.
    busy_until: u64,
    /// An arrival on the topic it blocks on woke it.
    notified: bool,
}

impl<C> Slot<C> {
    fn empty() -> Self {
        Self { core: None, paused: false, busy_until: 0, notified: false }
    }

    /// When it runs next (its core's wake-up `next` on the world's clock), given `now`.
    fn due(&self, next: impl FnOnce(&C) -> u64, now: u64) -> u64 {
        match &self.core {
            Some(c) if !self.paused => {
                let at = if self.notified { now } else { next(c) };
                at.max(self.busy_until).max(now)
            }
            _ => u64::MAX,
        }
    }
}

/// A writer in the daemon's name that sends what no daemon would.
struct Liar {
    next_ns: u64,
    seq: u64,
}

struct Kernel<'a> {
    scenario: &'a Scenario,
    cfg: &'a SimConfig,
    faults: &'a [SimFault],
    now: u64,
    rng: StdRng,
    pose: Link<MocapPose>,
    command: Link<TorqueCommand>,
    feedback: Link<ActuatorFeedback>,
    truth: Link<PlantState>,
    bridge: Slot<BridgeCore>,
    daemon: Slot<DaemonCore>,
    plant: Slot<PlantCore>,
    /// The robot while no plant integrates it.
    coast: (State, u64),
    physics: Plant,
    liar: Option<Liar>,
    actions: Vec<(u64, Action)>,
    next_action: usize,
    frame_ns: u64,
    trace: Trace,
}

impl<'a> Kernel<'a> {
    fn new(scenario: &'a Scenario, cfg: &'a SimConfig, faults: &'a [SimFault]) -> Self {
        let t0 = cfg.start_ns;
        let mut actions: Vec<(u64, Action)> =
            [Process::Plant, Process::Daemon, Process::Bridge].map(|p| (t0, Action::Start(p))).into();
        for f in faults {
            let (at, end) = (t0 + f.at_ns, f.for_ns.map(|d| t0 + f.at_ns + d));
            match f.kind {
                Kind::Pause(p) => {
                    actions.push((at, Action::Pause(p)));
                    actions.push((end.expect("a pause has a length"), Action::Resume(p)));
                }
                Kind::Kill(p) | Kind::Terminate(p) => {
                    let a =
                        if matches!(f.kind, Kind::Kill(_)) { Action::Kill(p) } else { Action::Terminate(p) };
                    actions.push((at, a));
                    if let Some(e) = end {
                        actions.push((e, Action::Start(p)));
                    }
                }
                Kind::Lie => {
                    actions.push((at, Action::Kill(Process::Daemon)));
                    actions.push((at, Action::LieStart));
                    let e = end.expect("a lie has a length");
                    actions.push((e, Action::LieEnd));
                    actions.push((e, Action::Start(Process::Daemon)));
                }
                Kind::Scenario(_) | Kind::LinkDelay(_) | Kind::LinkLoss(_) | Kind::Compute => {}
            }
        }
        // Stable: actions at one instant keep the schedule's order.
        actions.sort_by_key(|(t, _)| *t);
        Self {
            scenario,
            cfg,
            faults,
            now: t0,
            rng: StdRng::seed_from_u64(cfg.seed),
            pose: link(cfg, faults, LinkName::Pose),
            command: link(cfg, faults, LinkName::Command),
            feedback: link(cfg, faults, LinkName::Feedback),
            truth: link(cfg, faults, LinkName::Truth),
            bridge: Slot::empty(),
            daemon: Slot::empty(),
            plant: Slot::empty(),
            coast: (State::from_initial(&scenario.initial), t0),
            physics: Plant::new(scenario),
            liar: None,
            actions,
            next_action: 0,
            frame_ns: (1e9 / scenario.timing.control_rate_hz) as u64,
            trace: Trace::default(),
        }
    }

    fn run(&mut self) {
        let end = self.cfg.end_ns();
        let mut at_instant = 0;
        loop {
            let t = self.next_instant();
            if t > end {
                break;
            }
            at_instant = if t == self.now { at_instant + 1 } else { 0 };
            assert!(at_instant < WAKES_PER_INSTANT, "no progress at {t} ns: a core keeps asking to run now");
            self.now = t;
            self.apply_actions();
            self.arrivals();
            self.wake_due();
            self.lie_due();
        }
        self.now = end;
        self.finish();
    }

    fn bridge_offset(&self) -> i64 {
        self.cfg.bridge_clock_offset_ns
    }

    fn next_instant(&self) -> u64 {
        let now = self.now;
        let action = self.actions.get(self.next_action).map_or(u64::MAX, |(t, _)| *t);
        let arrivals = [
            self.pose.next_arrival_ns(),
            self.command.next_arrival_ns(),
            self.feedback.next_arrival_ns(),
            self.truth.next_arrival_ns(),
        ]
        .into_iter()
        .flatten()
        .min()
        .unwrap_or(u64::MAX);
        let offset = self.bridge_offset();
        let bridge = self.bridge.due(|c| (c.next_wakeup_ns() as i64 - offset) as u64, now);
        let daemon = self.daemon.due(DaemonCore::next_wakeup_ns, now);
        let plant = self.plant.due(PlantCore::next_wakeup_ns, now);
        let liar = self.liar.as_ref().map_or(u64::MAX, |l| l.next_ns);
        [action, arrivals, bridge, daemon, plant, liar].into_iter().min().expect("six candidates")
    }

    fn apply_actions(&mut self) {
        while let Some(&(t, a)) = self.actions.get(self.next_action) {
            if t > self.now {
                break;
            }
            self.next_action += 1;
            match a {
                Action::Start(p) => self.start(p),
                Action::Pause(p) => self.set_paused(p, true),
                Action::Resume(p) => self.set_paused(p, false),
                Action::Kill(p) => self.stop(p, Life::Killed),
                Action::Terminate(p) => self.stop(p, Life::Terminated),
                Action::LieStart => self.liar = Some(Liar { next_ns: self.now, seq: 0 }),
                Action::LieEnd => self.liar = None,
            }
        }
    }

    fn arrivals(&mut self) {
        let now = self.now;
        if self.pose.arrive(now) {
            self.daemon.notified = true;
        }
        if self.command.arrive(now) {
            self.plant.notified = true;
        }
        self.feedback.arrive(now);
        self.truth.arrive(now);
    }

    fn wake_due(&mut self) {
        let now = self.now;
        let offset = self.bridge_offset();
        if self.bridge.due(|c| (c.next_wakeup_ns() as i64 - offset) as u64, now) == now {
            self.wake_bridge();
        }
        if self.daemon.due(DaemonCore::next_wakeup_ns, now) == now {
            self.wake_daemon(false);
        }
        if self.plant.due(PlantCore::next_wakeup_ns, now) == now {
            self.wake_plant();
        }
    }

    fn wake_bridge(&mut self) {
        let offset = self.bridge_offset();
        let Some(core) = self.bridge.core.as_mut() else { return };
        self.bridge.notified = false;
        let mut io = BridgeSim {
            now: (self.now as i64 + offset) as u64,
            offset,
            truth: &mut self.truth,
            poses: &mut self.pose,
            rng: &mut self.rng,
            trace: &mut self.trace,
        };
        core.wake(&mut io);
        self.bridge.busy_until = self.now;
    }

    /// One wake-up of the daemon, or with `shutdown` its way out.
    fn wake_daemon(&mut self, shutdown: bool) {
        let Some(core) = self.daemon.core.as_mut() else { return };
        self.daemon.notified = false;
        let mut io = DaemonSim {
            now: self.now,
            woke: self.now,
            cfg: self.cfg,
            faults: self.faults,
            poses: &mut self.pose,
            feedback: &mut self.feedback,
            commands: &mut self.command,
            rng: &mut self.rng,
            trace: &mut self.trace,
        };
        if shutdown {
            let last = core.shutdown(&mut io);
            self.trace.daemon_ends.push(last);
        } else {
            core.wake(&mut io);
            self.daemon.busy_until = io.now;
        }
    }

    fn wake_plant(&mut self) {
        let Some(core) = self.plant.core.as_mut() else { return };
        self.plant.notified = false;
        let mut io = PlantSim {
            now: self.now,
            commands: &mut self.command,
            truth: &mut self.truth,
            feedback: &mut self.feedback,
            rng: &mut self.rng,
            trace: &mut self.trace,
        };
        core.wake(&mut io);
        self.plant.busy_until = self.now;
    }

    fn lie_due(&mut self) {
        let Some(l) = self.liar.as_mut().filter(|l| l.next_ns == self.now) else { return };
        l.seq += 1;
        let now = self.now;
        let pose_max_age_ns = (self.scenario.daemon.pose_max_age_ms * 1e6) as u64;
        // In turn: a TRACK with a torque that is no number, and a mode that does not exist.
        let (mode, tau) = if l.seq % 2 == 1 { (CommandMode::Track as u8, f64::NAN) } else { (NO_MODE, 0.05) };
        let lie = TorqueCommand {
            layout_version: TorqueCommand::LAYOUT_VERSION,
            mode,
            seq: l.seq,
            publish_time_ns: now,
            valid_until_ns: now + pose_max_age_ns,
            tau_l: tau,
            tau_r: tau,
            ..Default::default()
        };
        l.next_ns = now + self.frame_ns;
        self.command.send(now, lie, &mut self.rng);
        self.trace.digest.add(channel::LIE, now, &lie);
        self.trace.lies.push(lie);
    }

    /// This incarnation's scenario: the file's own faults, and the schedule's of `site` put at
    /// their instants after `start_ns` (those already begun are this process's past).
    fn incarnation(&self, site: FaultSite, start_ns: u64) -> Scenario {
        let mut s = self.scenario.clone();
        let t0 = self.cfg.start_ns;
        s.faults.extend(
            self.faults
                .iter()
                .filter(|f| matches!(f.kind, Kind::Scenario(k) if k.site() == site))
                .filter_map(|f| SimFault { at_ns: t0 + f.at_ns, ..*f }.scenario_fault(start_ns)),
        );
        s
    }

    fn start(&mut self, p: Process) {
        let now = self.now;
        match p {
            Process::Bridge => {
                if self.bridge.core.is_some() {
                    return;
                }
                let start = (now as i64 + self.bridge_offset()) as u64 + self.frame_ns;
                let s = self.incarnation(FaultSite::MocapBridge, start);
                let stream_id = self.rng.random();
                self.truth.subscribe();
                self.bridge = Slot { core: Some(BridgeCore::new(&s, start, stream_id)), ..Slot::empty() };
            }
            Process::Daemon => {
                if self.daemon.core.is_some() {
                    return;
                }
                self.pose.subscribe();
                self.feedback.subscribe();
                let core = DaemonCore::new(self.scenario, self.scenario.daemon.controller);
                self.daemon = Slot { core: Some(core), ..Slot::empty() };
            }
            Process::Plant => {
                if self.plant.core.is_some() {
                    return;
                }
                let s = self.incarnation(FaultSite::Plant, now);
                let state = self.coasted_to(now);
                self.command.subscribe();
                self.plant = Slot { core: Some(PlantCore::new(&s, now, state)), ..Slot::empty() };
            }
        }
        self.trace.life.push((now, p, Life::Started));
    }

    fn set_paused(&mut self, p: Process, paused: bool) {
        let alive = match p {
            Process::Bridge => {
                std::mem::replace(&mut self.bridge.paused, paused) != paused && self.bridge.core.is_some()
            }
            Process::Daemon => {
                std::mem::replace(&mut self.daemon.paused, paused) != paused && self.daemon.core.is_some()
            }
            Process::Plant => {
                std::mem::replace(&mut self.plant.paused, paused) != paused && self.plant.core.is_some()
            }
        };
        if alive {
            self.trace.life.push((self.now, p, if paused { Life::Paused } else { Life::Resumed }));
        }
    }

    /// A process's end: with `Terminated` its own way out first (SIGTERM), with `Killed` none.
    fn stop(&mut self, p: Process, how: Life) {
        let now = self.now;
        let graceful = how == Life::Terminated;
        match p {
            Process::Bridge => {
                if self.bridge.core.is_none() {
                    return;
                }
                if graceful {
                    // Woken by the signal, paused or not: SIGTERM ends a stopped process too
                    // only once it runs; a paused bridge is resumed by the supervisor's SIGCONT.
                    let offset = self.bridge_offset();
                    let core = self.bridge.core.as_mut().expect("alive");
                    let mut io = BridgeSim {
                        now: (now as i64 + offset) as u64,
                        offset,
                        truth: &mut self.truth,
                        poses: &mut self.pose,
                        rng: &mut self.rng,
                        trace: &mut self.trace,
                    };
                    core.end(&mut io);
                }
                let core = self.bridge.core.take().expect("alive");
                self.record_bridge_run(&core);
                self.truth.unsubscribe();
                self.bridge = Slot::empty();
            }
            Process::Daemon => {
                if self.daemon.core.is_none() {
                    return;
                }
                if graceful {
                    self.wake_daemon(true);
                }
                self.daemon = Slot::empty();
                self.pose.unsubscribe();
                self.feedback.unsubscribe();
            }
            Process::Plant => {
                if self.plant.core.is_none() {
                    return;
                }
                let mut core = self.plant.core.take().expect("alive");
                self.coast = core.state();
                self.trace.plant_ends.push(core.summary(0));
                self.command.unsubscribe();
                self.plant = Slot::empty();
            }
        }
        self.trace.life.push((now, p, how));
    }

    fn record_bridge_run(&mut self, core: &BridgeCore) {
        let summary = core.summary();
        self.trace.bridge_runs.push(BridgeRun {
            start_ns: core.start_ns(),
            stream_id: summary.stream_id,
            touched: core.outlet().fault_log().to_vec(),
            summary,
        });
    }

    /// The robot at `t_ns` with no torque since the plant died, its path kept a tick at a time
    /// ([`Trace::coasting`]).
    fn coasted_to(&mut self, t_ns: u64) -> State {
        let tick_ns = (1e9 / self.scenario.plant.rate_hz).round() as u64;
        let (mut state, mut at) = self.coast;
        while at < t_ns {
            let to = t_ns.min(at + tick_ns);
            let dt = (to - at) as f64 * 1e-9;
            state = self.physics.advance(&state, Torques::default(), dt, self.scenario.timing.max_substep_s);
            at = to;
            self.trace.coasting.push(plant_sim::dynamics::truth(0, at, &state));
        }
        self.coast = (state, at);
        state
    }

    /// The run's end: the daemon's, the bridge's and the plant's own ways out (SIGTERM), as
    /// the supervisor stops them.
    fn finish(&mut self) {
        for p in [Process::Bridge, Process::Daemon, Process::Plant] {
            self.set_paused(p, false);
            self.stop(p, Life::Terminated);
        }
        self.coasted_to(self.now);
        self.trace.end_ns = self.now;
        self.trace.links = vec![
            (LinkName::Pose.name(), self.pose.counts),
            (LinkName::Command.name(), self.command.counts),
            (LinkName::Feedback.name(), self.feedback.counts),
            (LinkName::Truth.name(), self.truth.counts),
        ];
    }
}

/// The link of topic `T` with the schedule's disturbances of it.
fn link<T: Message>(cfg: &SimConfig, faults: &[SimFault], name: LinkName) -> Link<T> {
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

struct BridgeSim<'k> {
    /// On the bridge's clock.
    now: u64,
    offset: i64,
    truth: &'k mut Link<PlantState>,
    poses: &'k mut Link<MocapPose>,
    rng: &'k mut StdRng,
    trace: &'k mut Trace,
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

struct DaemonSim<'k> {
    now: u64,
    /// When this wake-up began.
    woke: u64,
    cfg: &'k SimConfig,
    faults: &'k [SimFault],
    poses: &'k mut Link<MocapPose>,
    feedback: &'k mut Link<ActuatorFeedback>,
    commands: &'k mut Link<TorqueCommand>,
    rng: &'k mut StdRng,
    trace: &'k mut Trace,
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

struct PlantSim<'k> {
    now: u64,
    commands: &'k mut Link<TorqueCommand>,
    truth: &'k mut Link<PlantState>,
    feedback: &'k mut Link<ActuatorFeedback>,
    rng: &'k mut StdRng,
    trace: &'k mut Trace,
}

impl PlantIo for PlantSim<'_> {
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
        self.feedback.send(self.now, *f, self.rng);
        self.trace.digest.add(channel::FEEDBACK, self.now, f);
        self.trace.feedback.push(*f);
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
