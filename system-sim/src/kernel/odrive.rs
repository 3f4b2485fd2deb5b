//! The ODrive in the kernel (`hardware.interface = "odrive"`): the actuator's core, the process
//! behind the commands, drives the emulator's robot and device model ([`OdriveRobot`])
//! in-process through [`Wired`], a [`MotorController`] that speaks the device's ASCII protocol
//! at the instant of each call. The robot and its ODrive are hardware: they run whatever the
//! actuator does, ticking at the plant's rate (the encoders, the drive's watchdog, the true
//! state). An ODrive whose actuator died or stalled holds the last torque it was given until
//! its own watchdog disarms it, and then the robot coasts (`docs/odrive.md`): each span of
//! torque the drive held while its actuator did not run is in the trace ([`Held`]), for the
//! checks to report.
//!
//! Left out: the serial link takes no time (the emulator answers in `emulated_reply_us`), no
//! reply is lost or garbled and the device is never unplugged (the `odrive-*` faults run on the
//! real processes only), and the actuator's SIGTERM (its shell brakes to rest, then disarms) is
//! refused by [`crate::schedule::check`].

use actuator::hardware::{CycleError, Fault, MotorController, SetupError};
use actuator::odrive::HEALTH;
use controller::transform::{Torques, WheelSpeeds};
use ipc_types::messages::PlantMode;
use odrive::protocol::{Line, Request, encode_request, parse_feedback, reply_text};
use odrive::{axis_error, mode, state};
use plant_sim::dynamics::FinalPose;
use plant_sim::emulator::EmulatorSummary;
use plant_sim::emulator::robot::OdriveRobot;
use scenario::Scenario;

use super::Kernel;
use crate::trace::{Held, Trace, channel};

impl Kernel<'_> {
    pub(super) fn tick_drive(&mut self) {
        let Some(drive) = self.drive.as_mut() else { return };
        let truth = drive.tick();
        self.truth.send(self.now, truth, &mut self.rng);
        self.trace.digest.add(channel::TRUTH, self.now, &truth);
        self.trace.truth.push(truth);
        self.observe_drive();
    }

    /// The drive's span checked after anything that may change what it applies or whether its
    /// actuator runs.
    pub(super) fn observe_drive(&mut self) {
        let runs = self.actuator.core.is_some() && !self.actuator.signals.paused;
        if let Some(d) = self.drive.as_mut() {
            d.observe(self.now, runs, &mut self.trace);
        }
    }

    pub(super) fn wake_actuator(&mut self) {
        if self.actuator.core.is_none() || self.drive.is_none() {
            return;
        }
        // Out of the kernel while they run: the core gets the kernel's links, the drive's robot.
        let (mut core, mut drive) =
            (self.actuator.core.take().expect("alive"), self.drive.take().expect("an ODrive"));
        self.actuator.notified = false;
        let mut hw = Wired::of(&mut drive.robot, self.now, self.scenario);
        core.wake(&mut self.motors_io(), &mut hw);
        drive.written(core.gate().drive());
        (self.actuator.core, self.drive) = (Some(core), Some(drive));
        self.actuator.busy_until = self.now;
        self.observe_drive();
    }
}

/// The robot and its ODrive, ticking from the run's start.
pub(super) struct OdriveSim {
    pub(super) robot: OdriveRobot,
    start_ns: u64,
    tick_ns: u64,
    /// The next tick is the `k`-th.
    k: u64,
    /// What the drive applies since when: a span ends when any of it changes.
    span: Span,
    /// The validity of the TRACK the actuator wrote last (`None`: it wrote braking or zero).
    written_track: Option<u64>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Span {
    from_ns: u64,
    torques: Torques,
    /// Torque requests the device took so far: a new write starts a new span.
    writes: u64,
    track: Option<u64>,
    /// Every wheel's axis in closed loop.
    armed: bool,
    actuator_runs: bool,
    /// When the drive's watchdog was last fed as the span began (no write feeds it within).
    fed_ns: u64,
}

impl OdriveSim {
    pub(super) fn new(scenario: &Scenario, start_ns: u64) -> Self {
        let initial = plant_sim::dynamics::State::from_initial(&scenario.initial);
        let robot = OdriveRobot::new(scenario, start_ns, initial);
        let span = Span {
            from_ns: start_ns,
            torques: Torques::default(),
            writes: 0,
            track: None,
            armed: false,
            actuator_runs: false,
            fed_ns: 0,
        };
        Self { robot, start_ns, tick_ns: plant_sim::core::tick_ns(scenario), k: 1, span, written_track: None }
    }

    pub(super) fn next_tick_ns(&self) -> u64 {
        self.start_ns + self.k * self.tick_ns
    }

    /// The tick due now: the true state to publish.
    pub(super) fn tick(&mut self) -> ipc_types::messages::PlantState {
        let at = self.next_tick_ns();
        self.k += 1;
        self.robot.tick(at).0
    }

    /// The robot and its drive now, as the emulator reports them (nothing of a serial link).
    pub(super) fn summary(&self, scenario: &Scenario) -> EmulatorSummary {
        EmulatorSummary {
            end: FinalPose::of(&scenario.goal, &self.robot.state().0),
            min_obstacle_clearance_m: self.robot.min_obstacle_clearance_m,
            ticks: self.robot.ticks(),
            replies_sent: 0,
            replies_dropped: 0,
            unplugged_at_ns: None,
            fault_windows_ns: Vec::new(),
            odrive: self.robot.device.clone(),
        }
    }

    /// After the actuator wrote with `drive` in force (its gate's, after the wake-up).
    pub(super) fn written(&mut self, drive: actuator::command::Drive) {
        self.written_track = (drive.mode == PlantMode::Track).then_some(drive.valid_until_ns);
    }

    /// The span in force ends at `now` if what the drive applies or whether its actuator runs
    /// changed: a TRACK's torque applied while the actuator ran is a track segment (the
    /// validity check's), any torque held while it did not is a [`Held`] span.
    pub(super) fn observe(&mut self, now: u64, actuator_runs: bool, trace: &mut Trace) {
        let writes = self.robot.device.counters.torque_commands;
        let torques = self.robot.wheel_torques();
        let track = if writes == self.span.writes { self.span.track } else { self.written_track };
        let armed =
            self.robot.device.axes.iter().all(|a| a.current_state == odrive::state::CLOSED_LOOP_CONTROL);
        let fed_ns = self.robot.device.axes.iter().map(|a| a.last_feed_ns).max().unwrap_or(0);
        let next = Span { from_ns: now, torques, writes, track, armed, actuator_runs, fed_ns };
        if next == (Span { from_ns: now, ..self.span }) {
            return;
        }
        self.close(now, trace);
        self.span = next;
    }

    /// The span in force, ended at `now` (the run's end).
    pub(super) fn close(&mut self, now: u64, trace: &mut Trace) {
        let s = self.span;
        if now > s.from_ns {
            match (s.actuator_runs, s.track) {
                (true, Some(valid_until)) => trace.track_segments.push((s.from_ns, now, valid_until)),
                (true, None) => {}
                // Zero torque too: the robot coasts, with nobody to brake it.
                (false, valid_until_ns) => trace.held.push(Held {
                    from_ns: s.from_ns,
                    to_ns: now,
                    fed_ns: s.fed_ns,
                    armed: s.armed,
                    torques: s.torques,
                    valid_until_ns,
                }),
            }
        }
        self.span.from_ns = now;
    }
}

/// The ODrive as the actuator's [`MotorController`] at the instant `now`: every call a request
/// line to the device model, answered at once.
pub(super) struct Wired<'k> {
    robot: &'k mut OdriveRobot,
    now: u64,
    config: &'k scenario::Odrive,
    /// Wheel torque limit [N m].
    torque_limit_nm: f64,
}

impl<'k> Wired<'k> {
    /// The ODrive behind `robot`'s wheels at `now`, as `scenario` configures it.
    pub(super) fn of(robot: &'k mut OdriveRobot, now: u64, scenario: &'k Scenario) -> Self {
        let (config, torque_limit_nm) = (&scenario.hardware.odrive, scenario.actuator.torque_limit_nm);
        Self { robot, now, config, torque_limit_nm }
    }

    /// One request; its reply's text, if it has one.
    fn ask(&mut self, r: &Request) -> Option<String> {
        let mut line = Line::default();
        encode_request(r, true, &mut line).expect("a request fits a line");
        let mut reply = None;
        self.robot.advance_to(self.now);
        // Lines as each side's reader gives them: without their line ends.
        fn body(b: &[u8]) -> &[u8] {
            &b[..b.iter().rposition(|c| !b"\r\n".contains(c)).map_or(0, |i| i + 1)]
        }
        self.robot.device.handle(body(line.bytes()), self.now, |l| {
            reply = reply_text(body(l.bytes()), true).ok().map(str::to_string);
        });
        reply
    }

    fn get(&mut self, property: &str) -> Result<f64, SetupError> {
        let text =
            self.ask(&Request::Read(property)).ok_or_else(|| format!("reading {property}: no reply"))?;
        text.parse().map_err(|_| format!("reading {property}: `{text}`"))
    }

    fn set(&mut self, axis: u8, path: &str, value: f64) {
        self.ask(&Request::Write(&format!("axis{axis}.{path}"), &value.to_string()));
    }

    /// The error and state of each wheel's axis (the driver's health checks, all in one
    /// cycle): the first that is not armed and error-free is a fault, an unread one a lost reply.
    fn health(&mut self) -> Result<(), CycleError> {
        for (axis, _) in self.config.wheels() {
            let [error, st] = HEALTH[axis as usize].map(|p| self.get(p).map(|x| x as u32));
            let (error, st) = (error.map_err(|_| CycleError::Lost)?, st.map_err(|_| CycleError::Lost)?);
            if error != 0 || st != state::CLOSED_LOOP_CONTROL {
                return Err(CycleError::Fault(Fault::Axis { axis, error, state: st }));
            }
        }
        Ok(())
    }

    /// As the driver: a watchdog-only error cleared (any other refuses), torque control, the
    /// motor-side limit and the watchdog configured, closed loop with zero torque.
    fn arm(&mut self) -> Result<(), SetupError> {
        for (axis, _) in self.config.wheels() {
            let error = self.get(HEALTH[axis as usize][0])? as u32;
            if error & !axis_error::WATCHDOG_TIMER_EXPIRED != 0 {
                return Err(format!("axis{axis}.error = {error:#x}"));
            }
        }
        self.ask(&Request::ClearErrors);
        for (axis, _) in self.config.wheels() {
            self.set(axis, "controller.config.control_mode", mode::TORQUE_CONTROL as f64);
            self.set(axis, "controller.config.input_mode", mode::INPUT_PASSTHROUGH as f64);
            self.set(axis, "motor.config.torque_lim", self.torque_limit_nm / self.config.gear_ratio);
            self.ask(&Request::Torque { axis, nm: 0.0 });
            self.set(axis, "config.watchdog_timeout", self.config.watchdog_timeout_ms * 1e-3);
            self.ask(&Request::FeedWatchdog { axis });
            self.set(axis, "config.enable_watchdog", 1.0);
            self.set(axis, "requested_state", state::CLOSED_LOOP_CONTROL as f64);
        }
        match self.health() {
            Err(CycleError::Fault(f)) => Err(self.explain(f)),
            Err(CycleError::Lost) => Err("the axes' health unread".into()),
            Ok(()) => Ok(()),
        }
    }
}

impl MotorController for Wired<'_> {
    fn activate(&mut self) -> Result<(), SetupError> {
        self.arm()
    }

    fn write(&mut self, torques: Torques) -> Result<(), CycleError> {
        for (axis, nm) in self.config.motor_torques([torques.left, torques.right], self.torque_limit_nm) {
            self.ask(&Request::Torque { axis, nm });
        }
        Ok(())
    }

    fn read(&mut self, _budget: std::time::Duration) -> Result<WheelSpeeds, CycleError> {
        let mut speeds = [0.0; 2];
        for (i, (axis, sign)) in self.config.wheels().into_iter().enumerate() {
            let text = self.ask(&Request::Feedback { axis }).ok_or(CycleError::Lost)?;
            let (_, vel) = parse_feedback(&text).map_err(|_| CycleError::Lost)?;
            speeds[i] = sign * vel as f64 * std::f64::consts::TAU / self.config.gear_ratio;
        }
        self.health()?;
        Ok(WheelSpeeds { left: speeds[0], right: speeds[1] })
    }

    fn rearm(&mut self) -> Result<(), SetupError> {
        self.arm()
    }

    fn deactivate(&mut self) -> Result<(), SetupError> {
        for (axis, _) in self.config.wheels() {
            self.ask(&Request::Torque { axis, nm: 0.0 });
            self.set(axis, "requested_state", state::IDLE as f64);
            self.set(axis, "config.enable_watchdog", 0.0);
        }
        Ok(())
    }

    fn reopen(&mut self) -> Result<(), SetupError> {
        Ok(())
    }

    fn explain(&mut self, fault: Fault) -> String {
        match fault {
            Fault::Unreachable => "the ODrive cannot be reached".into(),
            Fault::Axis { axis, error, state } => format!("axis{axis}.error = {error:#x}, state {state}"),
        }
    }

    fn report(&self) -> serde_json::Value {
        serde_json::json!({ "device": self.robot.device.counters })
    }
}
