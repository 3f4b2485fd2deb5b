//! The plant's core: the simulated robot behind the command gate, with no clock, transport or
//! log of its own. The real process ([`crate::realtime`]) and the simulation kernel
//! (`system-sim`) call the very same [`PlantCore::wake`] with a [`PlantIo`].
//!
//! It applies each command the instant it arrives (integrating up to that instant with the
//! torque in force, then switching), brakes on STOP and HOLD, brakes on its own when no valid
//! command arrives within its watchdog timeout, and at every tick (`plant.rate_hz`, on absolute
//! instants from its start) publishes the true state and the wheel feedback. The scenario's
//! feedback faults are carried out here, their windows counted from the plant's start.

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use controller::safe::backup::brake_torques;
use controller::transform::{Torques, wheel_speeds};
use ipc_types::latency::Latency;
use ipc_types::messages::{ActuatorFeedback, PlantMode, PlantState, TorqueCommand};
use scenario::{FaultKind, Scenario};
use serde::Serialize;

use actuator::command::Drive;
use actuator::gate::{CommandGate, GateEvent, GateParams};

use crate::dynamics::{FinalPose, Plant, State, clearance};

/// The run's outcome, written to `plant.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlantSummary {
    #[serde(flatten)]
    pub end: FinalPose,
    /// Least distance of the robot's centre to any obstacle boundary over the run [m]; negative
    /// means it went inside.
    pub min_obstacle_clearance_m: f64,
    pub commands_accepted: u64,
    pub commands_rejected: u64,
    /// Commands refused because a publisher other than this run's daemon sent them.
    pub commands_from_unpaired: u64,
    pub watchdog_trips: u64,
    /// TRACK commands that ran out of validity while applied (no newer command in time).
    pub track_expiries: u64,
    /// The feedback faults of the schedule, as absolute `CLOCK_MONOTONIC` windows [ns].
    pub feedback_fault_windows_ns: Vec<(u64, u64)>,
    /// Integrator ticks that started later than one tick period behind schedule.
    pub late_ticks: u64,
    /// How late ticks started against their schedule [us]: p50, p99, max.
    pub tick_lateness_p50_us: f64,
    pub tick_lateness_p99_us: f64,
    pub tick_lateness_max_us: f64,
    /// Integrator ticks, each publishing one true state.
    pub ticks: u64,
    /// Feedback messages sent: one per tick but during a `feedback-stop` fault.
    pub feedback_published: u64,
}

impl Default for PlantSummary {
    fn default() -> Self {
        Self {
            end: FinalPose::default(),
            min_obstacle_clearance_m: f64::INFINITY,
            commands_accepted: 0,
            commands_rejected: 0,
            commands_from_unpaired: 0,
            watchdog_trips: 0,
            track_expiries: 0,
            feedback_fault_windows_ns: Vec::new(),
            late_ticks: 0,
            tick_lateness_p50_us: 0.0,
            tick_lateness_p99_us: 0.0,
            tick_lateness_max_us: 0.0,
            ticks: 0,
            feedback_published: 0,
        }
    }
}

/// What the core asks of its shell.
pub trait PlantIo {
    /// Now, on this process's clock [ns].
    fn now_ns(&mut self) -> u64;
    /// The next waiting command of this run's daemon, if any.
    fn next_command(&mut self) -> Option<TorqueCommand>;
    /// Commands the transport refused from other publishers so far.
    fn commands_from_unpaired(&self) -> u64;
    fn truth(&mut self, s: &PlantState);
    fn feedback(&mut self, f: &ActuatorFeedback);
    /// What happened, for the shell to log or check.
    fn event(&mut self, e: PlantEvent);
}

/// What the plant has to say.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlantEvent {
    Gate(GateEvent),
    /// The robot was integrated over `[from_ns, to_ns)` under `drive` (its torques recomputed
    /// at `from_ns` for the braking law): what a checker holds the validity of commands to.
    Integrated {
        from_ns: u64,
        to_ns: u64,
        drive: Drive,
    },
}

/// The plant's tick [ns].
pub fn tick_ns(scenario: &Scenario) -> u64 {
    (1e9 / scenario.plant.rate_hz).round() as u64
}

pub struct PlantCore {
    plant: Plant,
    obstacles: Vec<scenario::Obstacle>,
    goal: scenario::Pose,
    gate: CommandGate,
    tick_ns: u64,
    max_substep_s: f64,
    start_ns: u64,
    /// The next tick is the `k`-th after the start.
    k: u64,
    state: State,
    state_ns: u64,
    applied: Torques,
    /// The schedule's feedback faults, `(start, end, kind)` absolute [ns].
    feedback_faults: Vec<(u64, u64, FaultKind)>,
    summary: PlantSummary,
    lateness: Latency,
}

impl PlantCore {
    /// A plant started at `start_ns` with the robot in `initial`.
    pub fn new(scenario: &Scenario, start_ns: u64, initial: State) -> Self {
        let plant = Plant::new(scenario);
        let feedback_faults: Vec<(u64, u64, FaultKind)> = scenario
            .faults
            .iter()
            .filter(|f| f.kind.site() == scenario::FaultSite::Plant)
            .flat_map(|f| f.windows().map(move |(a, b)| (start_ns + a, start_ns + b, f.kind)))
            .collect();
        let tick_ns = tick_ns(scenario);
        let gate = CommandGate::new(GateParams::of(scenario), start_ns);
        let mut core = Self {
            plant,
            obstacles: scenario.obstacles.clone(),
            goal: scenario.goal,
            gate,
            tick_ns,
            max_substep_s: scenario.timing.max_substep_s,
            start_ns,
            k: 1,
            state: initial,
            state_ns: start_ns,
            applied: Torques::default(),
            summary: PlantSummary {
                feedback_fault_windows_ns: feedback_faults.iter().map(|&(a, b, _)| (a, b)).collect(),
                ..PlantSummary::default()
            },
            feedback_faults,
            lateness: Latency::default(),
        };
        core.applied = core.torques();
        core
    }

    /// The next tick.
    pub fn next_wakeup_ns(&self) -> u64 {
        self.start_ns + self.k * self.tick_ns
    }

    /// When the next command is expected, once one came ([`CommandGate::next_expected_command_ns`]).
    pub fn next_expected_input_ns(&self) -> Option<u64> {
        self.gate.next_expected_command_ns()
    }

    /// The robot now, and the instant it holds for.
    pub fn state(&self) -> (State, u64) {
        (self.state, self.state_ns)
    }

    pub fn drive(&self) -> Drive {
        self.gate.drive()
    }

    /// The schedule's feedback-fault windows, absolute [ns].
    pub fn feedback_windows(&self) -> &[(u64, u64)] {
        &self.summary.feedback_fault_windows_ns
    }

    /// Every waiting command applied at its arrival, then the tick if it is due.
    pub fn wake(&mut self, io: &mut impl PlantIo) {
        while let Some(cmd) = io.next_command() {
            let arrival = io.now_ns();
            // Up to the arrival with the old torque, then switch.
            self.advance_to(arrival, io);
            self.gate.take(&cmd, arrival, &mut |e| io.event(PlantEvent::Gate(e)));
            self.gate.expire(arrival, &mut |e| io.event(PlantEvent::Gate(e)));
            self.applied = self.torques();
        }
        let now = io.now_ns();
        self.gate.unpaired(io.commands_from_unpaired(), now, &mut |e| io.event(PlantEvent::Gate(e)));
        let tick_at = self.next_wakeup_ns();
        if now < tick_at {
            return;
        }
        // The tick: integrate to its instant (or to now, if the process was held up: no
        // catching up in a burst), check the watchdog, publish.
        self.lateness.record_ns(now - tick_at);
        if now > tick_at + self.tick_ns {
            self.summary.late_ticks += 1;
            self.k = (now - self.start_ns) / self.tick_ns;
        }
        let at = self.start_ns + self.k * self.tick_ns;
        self.advance_to(at, io);
        self.k += 1;
        self.summary.ticks += 1;

        let t = self.state_ns;
        self.gate.expire(t, &mut |e| io.event(PlantEvent::Gate(e)));
        self.gate.watchdog(t, &mut |e| io.event(PlantEvent::Gate(e)));
        self.applied = self.torques();

        let s = self.state;
        self.summary.min_obstacle_clearance_m =
            self.summary.min_obstacle_clearance_m.min(clearance(&self.obstacles, &s));
        io.truth(&crate::dynamics::truth(self.summary.ticks, t, &s));
        let fault = self.feedback_faults.iter().find(|(a, b, _)| (*a..*b).contains(&t));
        if matches!(fault, Some((_, _, FaultKind::FeedbackStop))) {
            return;
        }
        let stamped = fault.map_or(t, |(a, _, _)| *a);
        let wheels = wheel_speeds(&self.plant.robot, s.v, s.omega);
        io.feedback(&self.gate.feedback(self.summary.ticks, stamped, wheels, (s.v, s.omega), self.applied));
        self.summary.feedback_published += 1;
    }

    /// The run's record: the counters, the tick lateness, where the robot ended.
    pub fn summary(&mut self, commands_from_unpaired: u64) -> PlantSummary {
        self.gate.finish_unpaired(commands_from_unpaired);
        let c = self.gate.counts();
        let l = self.lateness.summary();
        PlantSummary {
            end: FinalPose::of(&self.goal, &self.state),
            commands_accepted: c.commands_accepted,
            commands_rejected: c.commands_rejected,
            commands_from_unpaired: c.commands_from_unpaired,
            watchdog_trips: c.watchdog_trips,
            track_expiries: c.track_expiries,
            tick_lateness_p50_us: l.p50_us,
            tick_lateness_p99_us: l.p99_us,
            tick_lateness_max_us: l.max_us,
            ..self.summary.clone()
        }
    }

    /// The torque the motors aim for now: the command in TRACK, else the braking law at the
    /// current velocities over one tick, within the motors' limit.
    fn torques(&self) -> Torques {
        let s = &self.state;
        let limit = self.gate.params.brake_limit_nm;
        let tick_s = self.tick_ns as f64 * 1e-9;
        self.plant.applied(
            self.gate.drive().torques(|| brake_torques(&self.plant.robot, s.v, s.omega, limit, tick_s)),
        )
    }

    /// Integrates up to `to` a tick at a time, the torques recomputed at each step as the motor
    /// drivers would (the braking law follows the speed, or a long gap would overshoot), and a
    /// TRACK that expires on the way switched to braking at its expiry instant (a process held
    /// up must not apply it past that).
    fn advance_to(&mut self, to: u64, io: &mut impl PlantIo) {
        while self.state_ns < to {
            let mut step_end = to.min(self.state_ns + self.tick_ns);
            let drive = self.gate.drive();
            if drive.mode == PlantMode::Track && drive.valid_until_ns < step_end {
                step_end = drive.valid_until_ns.max(self.state_ns);
            }
            let dt = (step_end - self.state_ns) as f64 * 1e-9;
            io.event(PlantEvent::Integrated { from_ns: self.state_ns, to_ns: step_end, drive });
            self.state = self.plant.advance(&self.state, self.applied, dt, self.max_substep_s);
            self.state_ns = step_end;
            self.gate.expire(self.state_ns + 1, &mut |e| io.event(PlantEvent::Gate(e)));
            self.applied = self.torques();
        }
    }
}
