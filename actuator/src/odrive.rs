//! [`MotorController`] for an ODrive (firmware 0.5.x) over its ASCII protocol: one axis per
//! wheel, torque control, the ODrive's own watchdog armed.

use std::f64::consts::TAU;
use std::time::{Duration, Instant};

use controller::transform::{Torques, WheelSpeeds};
use odrive::host::{Host, HostCounters, HostError};
use odrive::link::Link;
use odrive::protocol::Request;
use odrive::{axis_error, mode, state};

use crate::hardware::{CycleError, Fault, MotorController, SetupError};

/// Opens the link (again).
pub type Opener<L> = Box<dyn FnMut() -> Result<L, String>>;

/// How long a reply may take while the actuator first starts (the cycle's own `reply_timeout_ms`
/// is for the real-time loop and for a reopen inside it): an ODrive at 115200 baud answers in
/// about a millisecond, and a silent link still fails start-up in about a second (the first
/// read, retried, with its owed replies given up).
const START_UP_REPLY_TIMEOUT: Duration = Duration::from_millis(100);

pub struct OdriveController<L> {
    host: Option<Host<L>>,
    open: Opener<L>,
    config: scenario::Odrive,
    /// Wheel torque limit [N m]; the ODrive gets its motor-side share.
    torque_limit_nm: f64,
    max_wheel_speed: f64,
    /// Which health check the next read makes: (axis error, axis state) per wheel in turn.
    health_turn: usize,
    /// Links opened (the first one and every reopen).
    pub opens: u64,
    /// The counts of the links closed before this one.
    closed_links: HostCounters,
}

/// Property names are `axis<N>.<path>`; built once per use at start-up (not real-time).
fn prop(axis: u8, path: &str) -> String {
    format!("axis{axis}.{path}")
}

/// Health checks per wheel, one per read: the error bits, then the state.
const HEALTH_CHECKS: usize = 2;
/// The health properties of each axis (0, 1): its error bits and its state.
pub const HEALTH: [[&str; HEALTH_CHECKS]; 2] =
    [["axis0.error", "axis0.current_state"], ["axis1.error", "axis1.current_state"]];

impl<L: Link> OdriveController<L> {
    /// `max_wheel_speed`: [rad/s] the ODrive governs each motor at 1.5 times this
    /// (`controller.config.vel_limit`, which in torque control reduces the torque beyond it).
    pub fn new(
        config: &scenario::Odrive,
        torque_limit_nm: f64,
        max_wheel_speed: f64,
        open: Opener<L>,
    ) -> Self {
        Self {
            host: None,
            open,
            config: config.clone(),
            torque_limit_nm,
            max_wheel_speed,
            health_turn: 0,
            opens: 0,
            closed_links: HostCounters::default(),
        }
    }

    fn connect(&mut self) -> Result<&mut Host<L>, SetupError> {
        if self.host.is_none() {
            let link = (self.open)()?;
            self.opens += 1;
            let timeout = Duration::from_secs_f64(self.config.reply_timeout_ms * 1e-3);
            // Always checksummed: without, a garbled reply would be taken as a measurement.
            self.host = Some(Host::new(link, true, timeout));
        }
        Ok(self.host.as_mut().expect("just connected"))
    }

    /// Reads a property, retrying a lost reply (start-up is not real-time: a reply garbled once
    /// must not fail it).
    fn read<T: std::str::FromStr>(&mut self, property: &str) -> Result<T, SetupError> {
        let host = self.connect()?;
        let mut last = None;
        for _ in 0..3 {
            match host.read::<T>(property) {
                Ok(v) => return Ok(v),
                Err(e) if e.is_link() => return Err(format!("reading {property}: {e}")),
                Err(e) => last = Some(e),
            }
        }
        Err(format!("reading {property}: {}", last.expect("three attempts")))
    }

    /// The firmware checked, a dead host's watchdog error cleared, both axes armed.
    fn start_up(&mut self) -> Result<(), SetupError> {
        let major: u32 = self.read("fw_version_major")?;
        let minor: u32 = self.read("fw_version_minor")?;
        if (major, minor) != (0, 5) {
            // 0.4 took current in amperes on `c`; 0.6 changed the ASCII properties.
            return Err(format!("firmware {major}.{minor}: this driver speaks firmware 0.5.x"));
        }
        // A watchdog error is left by a host that died (that is what the watchdog is for).
        self.clear_watchdog_errors()?;
        self.arm()
    }

    /// Writes a property and reads it back: the ODrive answers a bad write only sometimes.
    fn write(&mut self, property: &str, value: f64) -> Result<(), SetupError> {
        let text = format!("{value}");
        let host = self.connect()?;
        host.send(&[Request::Write(property, &text)]).map_err(|e| format!("writing {property}: {e}"))?;
        let back: f64 = self.read(property)?;
        let close = (back - value).abs() <= 1e-6 * value.abs().max(1.0);
        if close { Ok(()) } else { Err(format!("wrote {property} = {value}, the ODrive reads back {back}")) }
    }

    fn send(&mut self, reqs: &[Request]) -> Result<(), SetupError> {
        self.connect()?.send(reqs).map_err(|e| format!("sending {reqs:?}: {e}"))
    }

    /// Clears the errors if every axis has none but the watchdog's; any other error anywhere
    /// refuses (`sc` clears every axis at once: it must not erase another axis's fault).
    fn clear_watchdog_errors(&mut self) -> Result<(), SetupError> {
        let mut any = false;
        for (axis, _) in self.config.wheels() {
            let error: u32 = self.read(&prop(axis, "error"))?;
            let mut parts = 0u64;
            for part in ["motor.error", "encoder.error", "controller.error"] {
                parts |= self.read::<u64>(&prop(axis, part))?;
            }
            if (error & !axis_error::WATCHDOG_TIMER_EXPIRED) != 0 || parts != 0 {
                return Err(self.explain(Fault::Axis { axis, error, state: 0 }));
            }
            any |= error != 0;
        }
        if any {
            tracing::warn!("the ODrive's watchdog error (and no other) cleared");
            self.send(&[Request::ClearErrors])?;
        }
        Ok(())
    }

    /// Torque control, the motor-side torque limit and the watchdog configured, then closed
    /// loop with zero torque; waits until both axes are in it.
    fn arm(&mut self) -> Result<(), SetupError> {
        let motor_limit = self.torque_limit_nm / self.config.gear_ratio;
        let watchdog_s = self.config.watchdog_timeout_ms * 1e-3;
        let motor_vel_limit = 1.5 * self.max_wheel_speed * self.config.gear_ratio / TAU;
        for (axis, _) in self.config.wheels() {
            self.write(&prop(axis, "controller.config.control_mode"), mode::TORQUE_CONTROL as f64)?;
            self.write(&prop(axis, "controller.config.input_mode"), mode::INPUT_PASSTHROUGH as f64)?;
            self.write(&prop(axis, "motor.config.torque_lim"), motor_limit)?;
            self.write(&prop(axis, "controller.config.vel_limit"), motor_vel_limit)?;
            self.send(&[Request::Torque { axis, nm: 0.0 }])?;
            self.write(&prop(axis, "config.watchdog_timeout"), watchdog_s)?;
            // Fed just before it is enabled, so it starts from a fresh feed.
            self.send(&[Request::FeedWatchdog { axis }])?;
            self.write(&prop(axis, "config.enable_watchdog"), 1.0)?;
            self.send(&[Request::Write(
                &prop(axis, "requested_state"),
                &state::CLOSED_LOOP_CONTROL.to_string(),
            )])?;
        }
        self.wait_for_state(state::CLOSED_LOOP_CONTROL, Duration::from_secs(3))
    }

    /// Waits until both axes report `wanted`, feeding their watchdogs meanwhile; an axis error
    /// on the way fails.
    fn wait_for_state(&mut self, wanted: u32, within: Duration) -> Result<(), SetupError> {
        let start = Instant::now();
        loop {
            let mut all = true;
            for (axis, _) in self.config.wheels() {
                self.send(&[Request::FeedWatchdog { axis }])?;
                // Arming fails on an error; disarming goes on (idle is what an error leaves).
                let error: u32 = self.read(&prop(axis, "error"))?;
                if error != 0 && wanted == state::CLOSED_LOOP_CONTROL {
                    return Err(self.explain(Fault::Axis { axis, error, state: 0 }));
                }
                all &= self.read::<u32>(&prop(axis, "current_state"))? == wanted;
            }
            if all {
                return Ok(());
            }
            if start.elapsed() > within {
                return Err(format!("the axes did not reach state {wanted} within {within:?}"));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Closes the link, keeping its counts.
    fn close(&mut self) {
        if let Some(h) = self.host.take() {
            self.closed_links.add(&h.counters());
        }
    }

    /// [`MotorController::read`]'s work: `f` per wheel, then one health check.
    fn read_within(&mut self) -> Result<WheelSpeeds, CycleError> {
        let gear = self.config.gear_ratio;
        let wheels = self.config.wheels();
        let Some(host) = self.host.as_mut() else { return Err(CycleError::Fault(Fault::Unreachable)) };
        let mut speeds = [0.0; 2];
        let mut failed = None;
        for (i, (axis, sign)) in wheels.iter().enumerate() {
            match host.feedback(*axis) {
                Ok((_, vel)) => speeds[i] = sign * vel as f64 * TAU / gear,
                Err(e) => {
                    failed = Some(e);
                    break;
                }
            }
        }
        // One health check per cycle, in turn: a wheel's error bits, then its state.
        let turn = self.health_turn;
        self.health_turn = (turn + 1) % (HEALTH_CHECKS * wheels.len());
        let (axis, _) = wheels[turn / HEALTH_CHECKS];
        if failed.is_none() {
            let [error_property, state_property] = HEALTH[axis as usize];
            let error_turn = turn.is_multiple_of(HEALTH_CHECKS);
            let property = if error_turn { error_property } else { state_property };
            match host.read::<u32>(property) {
                Ok(0) if error_turn => {}
                Ok(state::CLOSED_LOOP_CONTROL) if !error_turn => {}
                Ok(_) => {
                    // Something looks wrong: both read again, to confirm it (a reply taken for
                    // another's must not disarm the robot) and to tell a watchdog's disarm from
                    // a failure.
                    match (host.read::<u32>(error_property), host.read::<u32>(state_property)) {
                        (Ok(0), Ok(state::CLOSED_LOOP_CONTROL)) => return Err(CycleError::Lost),
                        (Ok(error), Ok(state)) => {
                            return Err(CycleError::Fault(Fault::Axis { axis, error, state }));
                        }
                        (Err(e), _) | (_, Err(e)) => failed = Some(e),
                    }
                }
                Err(e) => failed = Some(e),
            }
        }
        match failed {
            Some(e) => Err(self.cycle_error(e)),
            None => Ok(WheelSpeeds { left: speeds[0], right: speeds[1] }),
        }
    }

    fn cycle_error(&mut self, e: HostError) -> CycleError {
        if e.is_link() {
            self.close();
            CycleError::Fault(Fault::Unreachable)
        } else {
            CycleError::Lost
        }
    }
}

impl<L: Link> MotorController for OdriveController<L> {
    fn activate(&mut self) -> Result<(), SetupError> {
        // The first start-up is not real-time: a reply may take a paused machine's while (seen:
        // three replies each later than the cycle's 2 ms on a VM that stood still half the
        // time). A reopen inside the loop keeps the cycle's timeout, so a silent device cannot
        // hold the loop for long.
        let cycle = Duration::from_secs_f64(self.config.reply_timeout_ms * 1e-3);
        let first = self.opens <= 1;
        let host = self.connect()?;
        if first {
            host.set_reply_timeout(START_UP_REPLY_TIMEOUT);
        }
        let armed = self.start_up();
        if let Some(host) = self.host.as_mut() {
            host.set_reply_timeout(cycle);
        }
        armed
    }

    fn write(&mut self, torques: Torques) -> Result<(), CycleError> {
        let reqs = self
            .config
            .motor_torques([torques.left, torques.right], self.torque_limit_nm)
            .map(|(axis, nm)| Request::Torque { axis, nm });
        let Some(host) = self.host.as_mut() else { return Err(CycleError::Fault(Fault::Unreachable)) };
        host.send(&reqs).map_err(|e| self.cycle_error(e))
    }

    fn read(&mut self, budget: Duration) -> Result<WheelSpeeds, CycleError> {
        let Some(host) = self.host.as_mut() else { return Err(CycleError::Fault(Fault::Unreachable)) };
        host.set_deadline(Some(Instant::now() + budget));
        let result = self.read_within();
        if let Some(host) = self.host.as_mut() {
            host.set_deadline(None);
        }
        result
    }

    fn rearm(&mut self) -> Result<(), SetupError> {
        self.clear_watchdog_errors()?;
        self.arm()
    }

    fn deactivate(&mut self) -> Result<(), SetupError> {
        for (axis, _) in self.config.wheels() {
            self.send(&[Request::Torque { axis, nm: 0.0 }])?;
            self.send(&[Request::Write(&prop(axis, "requested_state"), &state::IDLE.to_string())])?;
        }
        self.wait_for_state(state::IDLE, Duration::from_secs(1))?;
        // Idle axes need no watchdog; left on, it would flag an error for the next start.
        for (axis, _) in self.config.wheels() {
            self.write(&prop(axis, "config.enable_watchdog"), 0.0)?;
        }
        Ok(())
    }

    fn reopen(&mut self) -> Result<(), SetupError> {
        self.close();
        self.connect().map(|_| ())
    }

    fn explain(&mut self, fault: Fault) -> String {
        match fault {
            Fault::Unreachable => "the ODrive cannot be reached (link failed)".into(),
            Fault::Axis { axis, error: 0, state } => {
                format!("axis{axis} left closed-loop control (state {state})")
            }
            Fault::Axis { axis, error, .. } => {
                let mut text = format!("axis{axis}.error = {error:#x}");
                for part in ["motor.error", "encoder.error", "controller.error"] {
                    match self.read::<u64>(&prop(axis, part)) {
                        Ok(v) => text.push_str(&format!(", {part} = {v:#x}")),
                        Err(e) => text.push_str(&format!(", {part} unreadable ({e})")),
                    }
                }
                text
            }
        }
    }

    fn report(&self) -> serde_json::Value {
        let mut counters = self.closed_links;
        if let Some(h) = &self.host {
            counters.add(&h.counters());
        }
        serde_json::json!({ "link": counters, "opens": self.opens })
    }
}
