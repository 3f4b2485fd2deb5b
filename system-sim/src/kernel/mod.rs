//! The discrete-event loop: the bridge's, daemon's and plant's cores in one thread, in virtual
//! nanoseconds, over links that behave as iceoryx2 does here ([`crate::link`]). Where the
//! scenario's wheels are behind an ODrive, the actuator's core takes the plant's place, driving
//! the emulator's device model and robot ([`odrive`]).
//!
//! Each instant, in this order: the schedule's actions due (a pause, a death, a start), the
//! samples that arrive (an arrival wakes the process that blocks on that topic: the daemon on
//! poses, the plant or the actuator on commands), then every process whose wake-up is due, in
//! a fixed order (the ODrive's tick, bridge, daemon, plant or actuator), then a lying writer if
//! one is at work. A process is due when its core's next wake-up has come or an arrival woke
//! it, and it is not still busy with its last wake-up (the daemon's control steps take time:
//! [`crate::config::SimConfig::compute_ns`]).
//! SIGTERM sets a process's flag; it takes its own way out after its next wake-up, as each
//! shell checks the flag once per loop (a paused one only once it is resumed).
//! A paused process runs nothing while its buffers fill and overflow as they would; a dead one
//! has no buffers; a started one gets its topics' history. While the plant is dead the robot
//! coasts (no motor torque); an ODrive keeps its last torque until its own watchdog.
//! Everything random comes from one generator seeded by the run's
//! seed, so a run is a function of (binary, scenario, schedule, configuration).

use rand::SeedableRng;
use rand::rngs::StdRng;

use actuator::core::ActuatorCore;
use daemon::core::DaemonCore;
use ipc_types::messages::{ActuatorFeedback, CommandMode, Message, MocapPose, PlantState, TorqueCommand};
use mocap_bridge::core::BridgeCore;
use plant_sim::core::PlantCore;
use plant_sim::dynamics::{Plant, State};
use scenario::Scenario;

use crate::config::SimConfig;
use crate::link::Link;
use crate::schedule::{Kind, LinkName, Process, SimFault};
use crate::trace::{Life, Trace, channel};

mod io;
mod lives;
mod odrive;

use io::{BridgeSim, DaemonSim, MotorsSim, link};
use odrive::{OdriveSim, Wired};

/// A command mode no command has.
const NO_MODE: u8 = 7;

/// At most this many wake-ups at one instant: more is a core that never lets time pass.
const WAKES_PER_INSTANT: u32 = 10_000;

/// Runs `scenario` under `faults` for the configured time; returns what happened.
/// The schedule must be one the scenario's system takes ([`crate::schedule::check`]).
pub fn run(scenario: &Scenario, cfg: &SimConfig, faults: &[SimFault]) -> Trace {
    if let Err(e) = crate::schedule::check(faults, scenario.hardware.interface) {
        panic!("{e}");
    }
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
    signals: Signals,
    /// Busy with its last wake-up until here.
    busy_until: u64,
    /// An arrival on the topic it blocks on woke it.
    notified: bool,
}

/// What the schedule did to a process that its core does not know.
#[derive(Default)]
struct Signals {
    paused: bool,
    /// SIGTERM came: it ends after its next wake-up (each shell checks its flag once per loop).
    terminating: bool,
    /// Its restart came while it was still on its way out: it starts again once it ended.
    restart: bool,
}

impl<C> Slot<C> {
    fn empty() -> Self {
        Self { core: None, signals: Signals::default(), busy_until: 0, notified: false }
    }

    /// When it runs next (its core's wake-up `next` on the world's clock), given `now`.
    fn due(&self, next: impl FnOnce(&C) -> u64, now: u64) -> u64 {
        match &self.core {
            Some(c) if !self.signals.paused => {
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
    actuator: Slot<ActuatorCore>,
    /// With an ODrive: the robot and its drive, whatever the actuator does.
    drive: Option<OdriveSim>,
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
        let interface = scenario.hardware.interface;
        let mut actions: Vec<(u64, Action)> =
            Process::of(interface).into_iter().rev().map(|p| (t0, Action::Start(p))).collect();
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
            actuator: Slot::empty(),
            drive: (interface == scenario::Interface::Odrive).then(|| OdriveSim::new(scenario, t0)),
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
        let actuator = self.actuator.due(ActuatorCore::next_wakeup_ns, now);
        let drive = self.drive.as_ref().map_or(u64::MAX, OdriveSim::next_tick_ns);
        let liar = self.liar.as_ref().map_or(u64::MAX, |l| l.next_ns);
        [action, arrivals, bridge, daemon, plant, actuator, drive, liar]
            .into_iter()
            .min()
            .expect("candidates")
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
                Action::Terminate(p) => self.terminate(p),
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
            // The one of the two this system has.
            self.plant.notified = true;
            self.actuator.notified = true;
        }
        self.feedback.arrive(now);
        self.truth.arrive(now);
    }

    fn wake_due(&mut self) {
        let now = self.now;
        // The hardware first: its tick (the drive's watchdog) judges the feeds before now.
        if self.drive.as_ref().is_some_and(|d| d.next_tick_ns() == now) {
            self.tick_drive();
        }
        let offset = self.bridge_offset();
        if self.bridge.due(|c| (c.next_wakeup_ns() as i64 - offset) as u64, now) == now {
            self.wake_bridge();
            self.end_if_terminating(Process::Bridge);
        }
        if self.daemon.due(DaemonCore::next_wakeup_ns, now) == now {
            self.wake_daemon(false);
            self.end_if_terminating(Process::Daemon);
        }
        if self.plant.due(PlantCore::next_wakeup_ns, now) == now {
            self.wake_plant();
            self.end_if_terminating(Process::Plant);
        }
        if self.actuator.due(ActuatorCore::next_wakeup_ns, now) == now {
            self.wake_actuator();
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
        // The way out follows the wake-up it came after.
        let now = if shutdown { self.now.max(self.daemon.busy_until) } else { self.now };
        let mut io = DaemonSim {
            now,
            woke: now,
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

    /// The links and trace of the process behind the commands, now.
    pub(super) fn motors_io(&mut self) -> MotorsSim<'_> {
        MotorsSim {
            now: self.now,
            commands: &mut self.command,
            truth: &mut self.truth,
            feedback: &mut self.feedback,
            rng: &mut self.rng,
            trace: &mut self.trace,
        }
    }

    fn wake_plant(&mut self) {
        let Some(mut core) = self.plant.core.take() else { return };
        self.plant.notified = false;
        core.wake(&mut self.motors_io());
        self.plant.core = Some(core);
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
}
