//! The `[hardware]` section: what stands behind the command and feedback messages, the
//! simulated plant or real motor controllers, and how to reach them.

use serde::{Deserialize, Serialize};

use crate::error::{Check, duration, positive, require, short_duration};

/// The hardware interface: who receives the daemon's commands and reports the wheels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Interface {
    /// `plant-sim run`: the robot simulated in real time.
    Sim,
    /// The `actuator` process driving ODrive controllers over their ASCII protocol:
    /// `[hardware.odrive]`.
    Odrive,
}

impl Interface {
    /// The process (iceoryx2 node) that publishes the wheel feedback: the daemon listens to it
    /// only.
    pub fn feedback_node(self) -> &'static str {
        match self {
            Interface::Sim => node_names::PLANT_SIM,
            Interface::Odrive => node_names::ACTUATOR,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Hardware {
    pub interface: Interface,
    pub odrive: Odrive,
}

impl Default for Hardware {
    fn default() -> Self {
        Self { interface: Interface::Sim, odrive: Odrive::default() }
    }
}

impl Hardware {
    pub(crate) fn validate(&self, s: &str) -> Check {
        self.odrive.validate(&format!("{s}.odrive"))
    }
}

/// An ODrive (firmware 0.5.x) with one wheel motor on each axis, over USB or UART. The wheel
/// torque limit is `actuator.torque_limit_nm`; the ODrive is also told its motor-side share
/// (`axis.motor.config.torque_lim`) as a limit of its own.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Odrive {
    /// The serial device: `/dev/ttyACM0` for USB, a UART adapter's `/dev/ttyUSB0`. Overridden by
    /// the actuator's `--device` (the supervisor passes the emulator's).
    pub device: String,
    /// Baud rate of a UART link (USB ignores it). A cycle sends about 100 bytes, which must take
    /// at most half a control period: at 330 Hz, above 660000 baud (921600).
    pub baud_rate: u32,
    /// The axis (0 or 1) of each wheel.
    pub axis_left: u8,
    pub axis_right: u8,
    /// +1 when the motor's positive direction drives its wheel forward, -1 otherwise (mirrored
    /// motors: one of the two is usually -1).
    pub sign_left: i8,
    pub sign_right: i8,
    /// Motor turns per wheel turn (1 for direct drive).
    pub gear_ratio: f64,
    /// A reply not complete within this [ms] is a timeout: the cycle's feedback is lost and the
    /// link resynchronised.
    pub reply_timeout_ms: f64,
    /// The ODrive's own watchdog (`axis.config.watchdog_timeout`) [ms]: a host that goes quiet
    /// this long has its axes disarmed by the ODrive. Until then the ODrive holds the last torque
    /// it was given, so this bounds how long a dead or stalled host's last TRACK stays applied:
    /// as short as the host's worst stall allows (100 ms covers these VMs' pauses; a real-time
    /// host can go to 20-50 ms).
    pub watchdog_timeout_ms: f64,
    /// With no command for this long [ms] the actuator runs a cycle on its own (brakes, feeds the
    /// watchdog, reads the wheels).
    pub idle_cycle_ms: f64,
    /// After a link failure, the device is opened again this often [ms].
    pub reopen_ms: f64,
    /// An axis error that is only the watchdog's (the host was silent too long, e.g. stalled) is
    /// cleared and the axes re-armed at once, braking (the robot coasts while disarmed); any
    /// other error is latched until the actuator is restarted.
    pub rearm_after_watchdog: bool,
    /// The supervisor also starts `plant-sim odrive-emulator`, which answers the protocol on a
    /// pseudo-terminal and integrates the robot from the torques it receives: the whole system
    /// runs through real serial I/O without a motor.
    pub emulated: bool,
    /// Emulator only: how long it takes to answer a request [us] (a real ODrive over USB: a
    /// few hundred).
    pub emulated_reply_us: f64,
}

impl Default for Odrive {
    fn default() -> Self {
        Self {
            device: "/dev/ttyACM0".into(),
            baud_rate: 921_600,
            axis_left: 0,
            axis_right: 1,
            sign_left: 1,
            sign_right: -1,
            gear_ratio: 1.0,
            reply_timeout_ms: 2.0,
            watchdog_timeout_ms: 100.0,
            idle_cycle_ms: 5.0,
            reopen_ms: 500.0,
            rearm_after_watchdog: true,
            emulated: false,
            emulated_reply_us: 50.0,
        }
    }
}

impl Odrive {
    fn validate(&self, s: &str) -> Check {
        require(!self.device.is_empty(), s, "device", || "must name the serial device".into())?;
        require(self.baud_rate > 0, s, "baud_rate", || "must be positive".into())?;
        for (key, axis) in [("axis_left", self.axis_left), ("axis_right", self.axis_right)] {
            require(axis <= 1, s, key, || format!("an ODrive has axes 0 and 1, got {axis}"))?;
        }
        require(self.axis_left != self.axis_right, s, "axis_right", || {
            format!("must differ from axis_left ({})", self.axis_left)
        })?;
        for (key, sign) in [("sign_left", self.sign_left), ("sign_right", self.sign_right)] {
            require(sign == 1 || sign == -1, s, key, || format!("must be 1 or -1, got {sign}"))?;
        }
        positive(s, "gear_ratio", self.gear_ratio)?;
        require(
            self.reply_timeout_ms > 0.0 && self.reply_timeout_ms <= 100.0,
            s,
            "reply_timeout_ms",
            || format!("must be in (0, 100], got {}", self.reply_timeout_ms),
        )?;
        duration(s, "watchdog_timeout_ms", self.watchdog_timeout_ms, 1e6)?;
        duration(s, "idle_cycle_ms", self.idle_cycle_ms, 1e6)?;
        duration(s, "reopen_ms", self.reopen_ms, 1e6)?;
        short_duration(s, "emulated_reply_us", self.emulated_reply_us, 1e3)
    }

    /// The wheel's sign and axis.
    pub fn wheels(&self) -> [(u8, f64); 2] {
        [(self.axis_left, self.sign_left as f64), (self.axis_right, self.sign_right as f64)]
    }

    /// Each wheel's torque `[left, right]` [N m], clamped to `limit_nm`, as its axis's motor
    /// torque request: through the wheel's sign and the gear, in the f32 the wire carries.
    pub fn motor_torques(&self, wheel_nm: [f64; 2], limit_nm: f64) -> [(u8, f32); 2] {
        let motor = |(axis, sign): (u8, f64), nm: f64| {
            (axis, (sign * nm.clamp(-limit_nm, limit_nm) / self.gear_ratio) as f32)
        };
        let [l, r] = self.wheels();
        [motor(l, wheel_nm[0]), motor(r, wheel_nm[1])]
    }
}
