//! The processes' lives in the kernel: each incarnation's scenario, start, pause, death, and
//! the robot coasting while no plant drives it.

use rand::Rng;

use actuator::core::ActuatorCore;
use actuator::hardware::MotorController;
use actuator::run::ActuatorSummary;
use controller::transform::Torques;
use daemon::core::DaemonCore;
use mocap_bridge::core::BridgeCore;
use plant_sim::core::PlantCore;
use plant_sim::dynamics::State;
use scenario::{FaultSite, Scenario};

use super::{BridgeSim, Kernel, Signals, Slot, Wired};
use crate::schedule::{Kind, LinkName, Process, SimFault};
use crate::trace::{BridgeRun, Life};

impl Kernel<'_> {
    /// This incarnation's scenario: the file's own faults, and the schedule's of `site` put at
    /// their instants after `start_ns` (those already begun are this process's past).
    pub(super) fn incarnation(&self, site: FaultSite, start_ns: u64) -> Scenario {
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

    pub(super) fn start(&mut self, p: Process) {
        let (alive, signals) = self.signals(p);
        if alive {
            signals.restart = signals.terminating;
            return;
        }
        let now = self.now;
        match p {
            Process::Bridge => {
                let start = (now as i64 + self.bridge_offset()) as u64 + self.frame_ns;
                let s = self.incarnation(FaultSite::MocapBridge, start);
                let stream_id = self.rng.random();
                self.truth.subscribe();
                self.bridge = Slot { core: Some(BridgeCore::new(&s, start, stream_id)), ..Slot::empty() };
            }
            Process::Daemon => {
                self.pose.subscribe();
                self.feedback.subscribe();
                let core = DaemonCore::new(self.scenario, self.scenario.daemon.controller);
                self.daemon = Slot { core: Some(core), ..Slot::empty() };
            }
            Process::Plant => {
                let s = self.incarnation(FaultSite::Plant, now);
                let state = self.coasted_to(now);
                self.command.subscribe();
                self.plant = Slot { core: Some(PlantCore::new(&s, now, state)), ..Slot::empty() };
            }
            Process::Actuator => {
                let Some(drive) = self.drive.as_mut() else { return };
                // What a new process writes is no TRACK until its gate says so.
                drive.written(actuator::command::Drive::IDLE);
                // As its shell: the motors armed first (a dead host's watchdog error cleared),
                // then its transport (the supervisor takes its publisher for its readiness).
                let armed = self.wired_now().activate();
                self.trace.life.push((now, p, Life::Started));
                if let Err(e) = armed {
                    // Its shell exits on this before its loop.
                    self.trace.actuator_events.push((now, format!("activation failed: {e}")));
                    self.trace.life.push((now, p, Life::Terminated));
                    return;
                }
                self.command.subscribe();
                self.actuator = Slot { core: Some(ActuatorCore::new(self.scenario, now)), ..Slot::empty() };
                self.observe_drive();
                return;
            }
        }
        self.trace.life.push((now, p, Life::Started));
    }

    /// Whether `p` lives, and what the schedule did to it.
    fn signals(&mut self, p: Process) -> (bool, &mut Signals) {
        match p {
            Process::Bridge => (self.bridge.core.is_some(), &mut self.bridge.signals),
            Process::Daemon => (self.daemon.core.is_some(), &mut self.daemon.signals),
            Process::Plant => (self.plant.core.is_some(), &mut self.plant.signals),
            Process::Actuator => (self.actuator.core.is_some(), &mut self.actuator.signals),
        }
    }

    pub(super) fn set_paused(&mut self, p: Process, paused: bool) {
        let (alive, signals) = self.signals(p);
        if std::mem::replace(&mut signals.paused, paused) != paused && alive {
            self.trace.life.push((self.now, p, if paused { Life::Paused } else { Life::Resumed }));
            self.observe_drive();
        }
    }

    /// SIGTERM: the flag its shell checks after each wake-up.
    pub(super) fn terminate(&mut self, p: Process) {
        let (alive, signals) = self.signals(p);
        signals.terminating = alive;
    }

    /// A process that got SIGTERM ends, its wake-up done.
    pub(super) fn end_if_terminating(&mut self, p: Process) {
        let (_, &mut Signals { terminating, restart, .. }) = self.signals(p);
        if terminating {
            self.stop(p, Life::Terminated);
            if restart {
                // The supervisor sees the exit, then starts it: the next nanosecond.
                let at = self.trace.life.last().map_or(self.now, |(t, _, _)| *t) + 1;
                let i = self.actions.partition_point(|(t, _)| *t <= at);
                self.actions.insert(i.max(self.next_action), (at, super::Action::Start(p)));
            }
        }
    }

    /// A process's end: with `Terminated` its own way out first (SIGTERM), with `Killed` none.
    pub(super) fn stop(&mut self, p: Process, how: Life) {
        let now = self.now;
        // It is gone once its last wake-up and its way out are done.
        let mut ended = now;
        let graceful = how == Life::Terminated;
        match p {
            Process::Bridge => {
                if self.bridge.core.is_none() {
                    return;
                }
                if graceful {
                    // After its last wake-up (a SIGTERM in the run), or at the run's end (the
                    // supervisor's SIGTERM, with the SIGCONT that wakes a stopped process).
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
                    ended = now.max(self.daemon.busy_until);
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
            Process::Actuator => {
                let Some(core) = self.actuator.core.take() else { return };
                let mut end = ActuatorSummary::default();
                end.record(&core, 0);
                if let Some(drive) = self.drive.as_mut() {
                    drive.written(actuator::command::Drive::IDLE);
                }
                let mut hw = self.wired_now();
                end.hardware = hw.report();
                // The run's end (the actuator's own SIGTERM is not modelled): disarmed.
                end.deactivated = graceful && hw.deactivate().is_ok();
                self.trace.actuator_ends.push(end);
                self.command.unsubscribe();
                self.actuator = Slot::empty();
                self.trace.life.push((ended, p, how));
                self.observe_drive();
                return;
            }
        }
        self.trace.life.push((ended, p, how));
    }

    /// The ODrive as a motor controller now.
    pub(super) fn wired_now(&mut self) -> Wired<'_> {
        let drive = self.drive.as_mut().expect("an actuator has an ODrive");
        Wired::of(&mut drive.robot, self.now, self.scenario)
    }

    pub(super) fn record_bridge_run(&mut self, core: &BridgeCore) {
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
    pub(super) fn coasted_to(&mut self, t_ns: u64) -> State {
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
    pub(super) fn finish(&mut self) {
        for p in Process::of(self.scenario.hardware.interface) {
            self.set_paused(p, false);
            self.stop(p, Life::Terminated);
        }
        match self.drive.as_mut() {
            Some(d) => {
                d.close(self.now, &mut self.trace);
                self.trace.odrive_end = Some(d.summary(self.scenario));
            }
            None => {
                self.coasted_to(self.now);
            }
        }
        // In time order (a daemon's end is stamped after its last step; stable for one instant).
        self.trace.life.sort_by_key(|(t, _, _)| *t);
        self.trace.end_ns = self.now;
        self.trace.links = vec![
            (LinkName::Pose.name(), self.pose.counts),
            (LinkName::Command.name(), self.command.counts),
            (LinkName::Feedback.name(), self.feedback.counts),
            (LinkName::Truth.name(), self.truth.counts),
        ];
    }
}
