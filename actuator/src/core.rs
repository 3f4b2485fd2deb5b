//! The actuator's core: the daemon's commands to a [`MotorController`], its wheels back as
//! [`ActuatorFeedback`], behind the same gate as the simulated plant ([`crate::gate`]). No
//! clock, transport or log of its own: the real process ([`crate::run`]) gives it
//! `CLOCK_MONOTONIC`, iceoryx2 and an ODrive, a simulation its own.
//!
//! A cycle writes the torques of the drive in force and reads the wheels; it runs on every
//! command, when a TRACK expires (it brakes at that instant), and otherwise every
//! `idle_cycle_ms` (braking, feeding the controller's watchdog, reporting the wheels). A fault
//! of the controller turns the drive to `Fault`: the feedback says so (the daemon refuses it and
//! stops), a watchdog-only fault is re-armed, a lost link is reopened, any other fault is latched.

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use controller::safe::backup::brake_torques;
use controller::transform::{Torques, WheelSpeeds, accelerations_from_torques, body_velocity};
use ipc_types::latency::Latency;
use ipc_types::messages::{ActuatorFeedback, PlantMode, TorqueCommand};
use scenario::Scenario;

use crate::gate::{CommandGate, GateEvent, GateParams};
use crate::hardware::{CycleError, Fault, MotorController};

/// What the core asks of its shell.
pub trait ActuatorIo {
    /// Now, on this process's clock [ns].
    fn now_ns(&mut self) -> u64;
    /// The next waiting command of this run's daemon, if any.
    fn next_command(&mut self) -> Option<TorqueCommand>;
    /// Commands the transport refused from other publishers so far.
    fn commands_from_unpaired(&self) -> u64;
    fn feedback(&mut self, f: &ActuatorFeedback);
    /// What happened, for the shell to log.
    fn event(&mut self, e: ActuatorEvent<'_>);
}

/// What the actuator has to say.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ActuatorEvent<'a> {
    Gate(GateEvent),
    /// The motor controller failed: `why` (its own explanation). STOP.
    Fault(&'a str),
    RearmFailed(&'a str),
    StillUnreachable(&'a str),
    /// Back after `Fault`: braking until the daemon commands.
    Recovered(Fault),
}

/// What the actuator counted.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ActuatorCounts {
    pub cycles: u64,
    /// Cycles whose reply was lost or garbled: no feedback published.
    pub feedback_lost: u64,
    pub feedback_published: u64,
    /// Faults of the motor controller, by kind.
    pub faults_unreachable: u64,
    pub faults_axis: u64,
    pub rearms: u64,
    pub reopens: u64,
    /// The fault in force at the end, if any.
    pub fault_at_end: Option<String>,
}

/// The latencies the actuator measures.
#[derive(Default)]
pub struct ActuatorLatencies {
    /// A command's publish (by the daemon) to its arrival here.
    pub publish_to_arrival: Latency,
    /// A command's arrival to its torques written to the link.
    pub command_to_written: Latency,
    /// One read of the wheels.
    pub read: Latency,
    /// The feedback request sent to the feedback published.
    pub request_to_published: Latency,
}

pub struct ActuatorCore {
    gate: CommandGate,
    robot: scenario::Robot,
    torque_limit_nm: f64,
    idle_ns: u64,
    reopen_ns: u64,
    reply_ns: u64,
    /// The longest read of a cycle: the braking law's hold (the one the safe mode verifies its
    /// arcs with) less a write's reply timeout, at most an idle cycle; torques are then written
    /// at least every hold.
    read_cap_ns: u64,
    hold_s: f64,
    rearm_after_watchdog: bool,
    fault: Option<Fault>,
    wheels: WheelSpeeds,
    velocity: Velocity,
    /// After a fault the speed is unknown (the robot coasted unseen): no braking on a guess
    /// until the wheels are read again.
    known: bool,
    last_read_ns: u64,
    applied: Torques,
    next_cycle_ns: u64,
    next_reopen_ns: u64,
    pub counts: ActuatorCounts,
    pub latencies: ActuatorLatencies,
}

impl ActuatorCore {
    pub fn new(scenario: &Scenario, start_ns: u64) -> Self {
        let o = &scenario.hardware.odrive;
        let hold_s = scenario.safe.hold_s(scenario.timing.control_rate_hz);
        let idle_ns = (o.idle_cycle_ms * 1e6) as u64;
        let reply_ns = (o.reply_timeout_ms * 1e6) as u64;
        Self {
            gate: CommandGate::new(GateParams::of(scenario), start_ns),
            robot: scenario.robot,
            torque_limit_nm: scenario.actuator.torque_limit_nm,
            idle_ns,
            reopen_ns: (o.reopen_ms * 1e6) as u64,
            reply_ns,
            read_cap_ns: ((hold_s * 1e9) as u64).saturating_sub(reply_ns).min(idle_ns),
            hold_s,
            rearm_after_watchdog: o.rearm_after_watchdog,
            fault: None,
            wheels: WheelSpeeds { left: 0.0, right: 0.0 },
            velocity: Velocity { v: 0.0, omega: 0.0, at_ns: start_ns },
            known: true,
            last_read_ns: start_ns,
            applied: Torques { left: 0.0, right: 0.0 },
            next_cycle_ns: start_ns,
            next_reopen_ns: 0,
            counts: ActuatorCounts::default(),
            latencies: ActuatorLatencies::default(),
        }
    }

    /// The next idle cycle, or the TRACK's expiry if that comes first.
    pub fn next_wakeup_ns(&self) -> u64 {
        let d = self.gate.drive();
        let expiry = if d.mode == PlantMode::Track { d.valid_until_ns + 1 } else { u64::MAX };
        self.next_cycle_ns.min(expiry)
    }

    /// When the next command is expected, once one came ([`CommandGate::next_expected_command_ns`]).
    pub fn next_expected_input_ns(&self) -> Option<u64> {
        self.gate.next_expected_command_ns()
    }

    pub fn gate(&self) -> &CommandGate {
        &self.gate
    }

    /// The motor controller is in fault (no feedback of the wheels to brake on).
    pub fn in_fault(&self) -> bool {
        self.fault.is_some()
    }

    pub fn wheels(&self) -> WheelSpeeds {
        self.wheels
    }

    /// The braking law's parameters: its torque limit and hold.
    pub fn brake(&self) -> (f64, f64) {
        (self.gate.params.brake_limit_nm, self.hold_s)
    }

    /// The longest read of a cycle.
    pub fn read_cap_ns(&self) -> u64 {
        self.read_cap_ns
    }

    /// Every waiting command taken, then a cycle if one is due (a command, the TRACK's expiry,
    /// or the idle cycle's time).
    pub fn wake(&mut self, io: &mut impl ActuatorIo, hw: &mut dyn MotorController) {
        let mut arrival = None;
        while let Some(cmd) = io.next_command() {
            let now = io.now_ns();
            if self.gate.take(&cmd, now, &mut |e| io.event(ActuatorEvent::Gate(e))).is_some() {
                self.latencies.publish_to_arrival.record_ns(now.saturating_sub(cmd.publish_time_ns));
                arrival = Some(now);
            }
        }
        let now = io.now_ns();
        self.gate.unpaired(io.commands_from_unpaired(), now, &mut |e| io.event(ActuatorEvent::Gate(e)));
        let before = self.gate.drive();
        self.gate.expire(now, &mut |e| io.event(ActuatorEvent::Gate(e)));
        if arrival.is_none() && now < self.next_cycle_ns && self.gate.drive() == before {
            return;
        }
        self.gate.watchdog(now, &mut |e| io.event(ActuatorEvent::Gate(e)));
        self.next_cycle_ns = now + self.idle_ns;
        self.counts.cycles += 1;
        self.recover(now, io, hw);
        let result = self.cycle(now, arrival, io, hw);
        // A device that has not answered for a reopen interval is as good as gone (its errors
        // go unread): opened anew, it is checked from the start.
        let result = match result {
            Err(CycleError::Lost) if now.saturating_sub(self.last_read_ns) > self.reopen_ns => {
                Err(CycleError::Fault(Fault::Unreachable))
            }
            r => r,
        };
        let sampled_ns = match result {
            Ok((w, requested)) => {
                (self.wheels, self.known, self.last_read_ns) = (w, true, requested);
                let (v, omega) = body_velocity(&self.robot, w);
                self.velocity = Velocity { v, omega, at_ns: requested };
                requested
            }
            Err(CycleError::Lost) => {
                self.counts.feedback_lost += 1;
                return;
            }
            Err(CycleError::Fault(f)) => {
                self.enter_fault(f, io, hw);
                io.now_ns()
            }
        };
        if self.fault.is_none() {
            self.counts.fault_at_end = None;
        }
        let vo = body_velocity(&self.robot, self.wheels);
        io.feedback(&self.gate.feedback(self.counts.cycles, sampled_ns, self.wheels, vo, self.applied));
        self.counts.feedback_published += 1;
        if self.fault.is_none() {
            let published = io.now_ns();
            self.latencies.request_to_published.record_ns(published - sampled_ns);
        }
    }

    /// A fault: re-arm a watchdog-only one, reopen a lost link, latch the rest.
    fn recover(&mut self, now: u64, io: &mut impl ActuatorIo, hw: &mut dyn MotorController) {
        let Some(f) = self.fault.filter(|_| now >= self.next_reopen_ns) else { return };
        let recovered = match f {
            Fault::Axis { .. }
                if self.rearm_after_watchdog
                    && f.is_watchdog_only(odrive::axis_error::WATCHDOG_TIMER_EXPIRED) =>
            {
                self.next_reopen_ns = now + self.reopen_ns;
                self.counts.rearms += 1;
                hw.rearm().map_err(|e| io.event(ActuatorEvent::RearmFailed(&e))).is_ok()
            }
            Fault::Unreachable => {
                self.next_reopen_ns = now + self.reopen_ns;
                self.counts.reopens += 1;
                let back = hw.reopen().and_then(|()| hw.activate());
                back.map_err(|e| io.event(ActuatorEvent::StillUnreachable(&e))).is_ok()
            }
            _ => false,
        };
        if recovered {
            io.event(ActuatorEvent::Recovered(f));
            self.fault = None;
            self.last_read_ns = now;
            self.gate.recover();
        }
    }

    /// Writes the torques in force and reads the wheels: the wheels and when they were asked.
    fn cycle(
        &mut self,
        now: u64,
        arrival: Option<u64>,
        io: &mut impl ActuatorIo,
        hw: &mut dyn MotorController,
    ) -> Result<(WheelSpeeds, u64), CycleError> {
        if let Some(f) = self.fault {
            return Err(CycleError::Fault(f));
        }
        let drive = self.gate.drive();
        // The braking law needs the speeds: measured, or while the wheels are not seen (replies
        // lost), carried forward from the last reading (or the last carried value) under the
        // torques applied since. Braking on the last measured speed alone would keep
        // decelerating a robot at rest and drive it backwards.
        self.velocity = self.velocity.advance(&self.robot, self.applied, now, drive.mode != PlantMode::Track);
        let (v, omega) = (self.velocity.v, self.velocity.omega);
        let (limit, hold_s) = self.brake();
        let zero = Torques { left: 0.0, right: 0.0 };
        let torques = drive
            .torques(|| if self.known { brake_torques(&self.robot, v, omega, limit, hold_s) } else { zero });
        let l = self.torque_limit_nm;
        let torques = Torques { left: torques.left.clamp(-l, l), right: torques.right.clamp(-l, l) };
        hw.write(torques)?;
        self.applied = torques;
        if let Some(a) = arrival {
            let written = io.now_ns();
            self.latencies.command_to_written.record_ns(written - a);
        }
        let requested = io.now_ns();
        // A read ends by the TRACK's expiry, so that the brake is not held off.
        let until = if drive.mode == PlantMode::Track { drive.valid_until_ns } else { u64::MAX };
        let budget = until.saturating_sub(requested).min(self.read_cap_ns);
        if budget < self.reply_ns {
            // Too little time for a reply: read in the expiry's cycle instead.
            return Err(CycleError::Lost);
        }
        let wheels = hw.read(std::time::Duration::from_nanos(budget));
        let read = io.now_ns();
        self.latencies.read.record_ns(read - requested);
        wheels.map(|w| (w, requested))
    }

    fn enter_fault(&mut self, f: Fault, io: &mut impl ActuatorIo, hw: &mut dyn MotorController) {
        if self.fault.is_none() {
            match f {
                Fault::Unreachable => self.counts.faults_unreachable += 1,
                Fault::Axis { .. } => self.counts.faults_axis += 1,
            }
            // Off the fast path: the fault ends tracking anyway. Zero torque first (best
            // effort: the link may be gone), then the why.
            let _ = hw.write(Torques { left: 0.0, right: 0.0 });
            let why = hw.explain(f);
            io.event(ActuatorEvent::Fault(&why));
            if !matches!(f, Fault::Unreachable) {
                let _ = hw.deactivate();
            }
            self.counts.fault_at_end = Some(why);
            // A watchdog-only fault is re-armed and a lost device reopened at once, then every
            // reopen interval; the speed is unknown until read again.
            self.next_reopen_ns = 0;
            self.known = false;
        }
        self.fault = Some(f);
        self.gate.fault();
        self.applied = Torques { left: 0.0, right: 0.0 };
    }
}

/// The robot's body velocity as last measured, or carried forward from there.
#[derive(Debug, Clone, Copy)]
struct Velocity {
    v: f64,
    omega: f64,
    at_ns: u64,
}

impl Velocity {
    /// Carried forward to `now_ns` under the wheel torques `applied` (eq:kinetics). Braking
    /// ends at rest: a speed that would change sign stops at zero.
    fn advance(self, robot: &scenario::Robot, applied: Torques, now_ns: u64, braking: bool) -> Self {
        let dt = now_ns.saturating_sub(self.at_ns) as f64 * 1e-9;
        let (v_dot, omega_dot) = accelerations_from_torques(robot, applied);
        let step = |x: f64, x_dot: f64| {
            let next = x + x_dot * dt;
            if braking && next * x <= 0.0 { 0.0 } else { next }
        };
        Self { v: step(self.v, v_dot), omega: step(self.omega, omega_dot), at_ns: now_ns }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_velocity_carried_forward_under_the_brake_comes_to_rest_and_stays() {
        let robot =
            scenario::Robot { mass_kg: 1.0, inertia_kg_m2: 0.025, wheel_radius_m: 0.03, axle_length_m: 0.15 };
        let mut x = Velocity { v: 0.4, omega: -1.0, at_ns: 0 };
        let period_ns = 5_000_000;
        for k in 1..=400 {
            let brake = brake_torques(&robot, x.v, x.omega, 0.5, period_ns as f64 * 1e-9);
            let before = x;
            x = x.advance(&robot, brake, k * period_ns, true);
            assert!(
                x.v.abs() <= before.v.abs() && x.omega.abs() <= before.omega.abs(),
                "{before:?} -> {x:?}"
            );
            assert!(x.v * 0.4 >= 0.0 && -x.omega >= 0.0, "never reversed: {x:?}");
        }
        assert!(x.v.abs() < 1e-6 && x.omega.abs() < 1e-6, "at rest after 2 s: {x:?}");
        // The last measured speed alone, braked on for the same time, reverses the robot.
        let stale = brake_torques(&robot, 0.4, -1.0, 0.5, period_ns as f64 * 1e-9);
        let (v_dot, _) = accelerations_from_torques(&robot, stale);
        assert!(0.4 + v_dot * 2.0 < -1.0, "the bug this guards against");
    }
}
