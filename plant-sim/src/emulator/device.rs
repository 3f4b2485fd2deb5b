//! An ODrive (firmware 0.5.x) as its ASCII protocol shows it, written from the protocol's
//! documentation: two axes with their state machine, errors, torque setpoint, torque limit and
//! watchdog, and the properties a host reads and writes. The physics is the caller's: it gives
//! each axis its encoder and takes the torque the axis produces.

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use std::fmt::Write as _;

use odrive::protocol::{Line, Parsed, Request, encode_reply, parse_request};
use odrive::{axis_error, mode, state};
use serde::Serialize;

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Axis {
    pub current_state: u32,
    pub error: u32,
    pub motor_error: u64,
    pub control_mode: u32,
    pub input_mode: u32,
    /// Motor-side torque limit [N m].
    pub torque_lim: f64,
    /// [turns/s]: stored, not modelled (the firmware reduces the torque beyond it).
    pub vel_limit: f64,
    /// The torque setpoint [N m].
    pub input_torque: f64,
    pub enable_watchdog: bool,
    /// [s]
    pub watchdog_timeout: f64,
    /// When the watchdog was last fed, when an error last disarmed the axis, and when the
    /// watchdog had been fed last before that [ns].
    pub last_feed_ns: u64,
    pub disarmed_at_ns: u64,
    pub fed_before_disarm_ns: u64,
    /// Encoder estimates [turns, turns/s].
    pub pos_estimate: f64,
    pub vel_estimate: f64,
}

impl Default for Axis {
    fn default() -> Self {
        Self {
            current_state: state::IDLE,
            error: 0,
            motor_error: 0,
            control_mode: 3, // position control, the firmware's default
            input_mode: mode::INPUT_PASSTHROUGH,
            torque_lim: f64::INFINITY,
            vel_limit: 2.0,
            input_torque: 0.0,
            enable_watchdog: false,
            watchdog_timeout: 0.0,
            last_feed_ns: 0,
            disarmed_at_ns: 0,
            fed_before_disarm_ns: 0,
            pos_estimate: 0.0,
            vel_estimate: 0.0,
        }
    }
}

impl Axis {
    /// The torque the motor produces: the setpoint within the limit, in closed-loop torque
    /// control only (an idle axis is limp).
    pub fn torque(&self) -> f64 {
        if self.current_state == state::CLOSED_LOOP_CONTROL && self.control_mode == mode::TORQUE_CONTROL {
            self.input_torque.clamp(-self.torque_lim, self.torque_lim)
        } else {
            0.0
        }
    }

    fn feed(&mut self, now_ns: u64) {
        self.last_feed_ns = now_ns;
    }

    /// An error disarms the axis, as the firmware does.
    pub fn fail(&mut self, error: u32, now_ns: u64) {
        self.error |= error;
        self.current_state = state::IDLE;
        self.disarmed_at_ns = now_ns;
        self.fed_before_disarm_ns = self.last_feed_ns;
    }
}

/// What the device counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct DeviceCounters {
    pub lines: u64,
    /// Lines with a wrong checksum, ignored.
    pub bad_checksum: u64,
    pub torque_commands: u64,
    pub feedback_requests: u64,
    pub refused: u64,
    pub watchdog_expiries: u64,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Device {
    pub axes: [Axis; 2],
    pub counters: DeviceCounters,
}

const FW_VERSION: (u32, u32, u32) = (0, 5, 6);

impl Device {
    /// One request line received at `now_ns`; `reply` gets each answer line.
    pub fn handle(&mut self, line: &[u8], now_ns: u64, mut reply: impl FnMut(Line)) {
        self.counters.lines += 1;
        let Some((parsed, with_checksum)) = parse_request(line) else {
            self.counters.bad_checksum += 1;
            return;
        };
        let mut answer = |text: &str| reply(encode_reply(text, with_checksum));
        let req = match parsed {
            Parsed::Invalid(why) => {
                self.counters.refused += 1;
                return answer(why);
            }
            Parsed::Request(r) => r,
        };
        let axis_of = |a: u8| (a as usize) < self.axes.len();
        match req {
            Request::Torque { axis, nm } if axis_of(axis) => {
                self.counters.torque_commands += 1;
                let a = &mut self.axes[axis as usize];
                a.control_mode = mode::TORQUE_CONTROL;
                a.input_torque = nm as f64;
                a.feed(now_ns);
            }
            Request::FeedWatchdog { axis } if axis_of(axis) => self.axes[axis as usize].feed(now_ns),
            Request::Feedback { axis } if axis_of(axis) => {
                self.counters.feedback_requests += 1;
                let a = &self.axes[axis as usize];
                let mut text = Line::default();
                // The firmware's `%f %f`: six decimals, as f32.
                let _ = write!(text, "{:.6} {:.6}", a.pos_estimate as f32, a.vel_estimate as f32);
                answer(text.text());
            }
            Request::Torque { axis, .. } | Request::FeedWatchdog { axis } | Request::Feedback { axis } => {
                self.counters.refused += 1;
                let mut text = Line::default();
                let _ = write!(text, "invalid motor {axis}");
                answer(text.text());
            }
            Request::Read(name) => match self.get(name) {
                Some(value) => {
                    // The firmware answers from a 10-byte buffer: 9 characters at most.
                    let text = value.text();
                    answer(&text[..text.len().min(9)]);
                }
                None => {
                    self.counters.refused += 1;
                    answer("invalid property");
                }
            },
            Request::Write(name, value) => {
                if !self.set(name, value, now_ns) {
                    self.counters.refused += 1;
                    answer("invalid property");
                }
            }
            Request::ClearErrors => {
                for a in &mut self.axes {
                    a.error = 0;
                    a.motor_error = 0;
                }
            }
        }
    }

    /// Disarms every armed axis whose watchdog has not been fed within its timeout.
    pub fn check_watchdogs(&mut self, now_ns: u64) {
        for a in &mut self.axes {
            let limit_ns = (a.watchdog_timeout * 1e9) as u64;
            let armed = a.current_state == state::CLOSED_LOOP_CONTROL;
            if armed && a.enable_watchdog && now_ns.saturating_sub(a.last_feed_ns) > limit_ns {
                self.counters.watchdog_expiries += 1;
                a.fail(axis_error::WATCHDOG_TIMER_EXPIRED, now_ns);
            }
        }
    }

    fn split(name: &str) -> Option<(usize, &str)> {
        let rest = name.strip_prefix("axis")?;
        let (n, path) = rest.split_once('.')?;
        let n: usize = n.parse().ok().filter(|&n| n < 2)?;
        Some((n, path))
    }

    fn get(&self, name: &str) -> Option<Line> {
        let mut out = Line::default();
        let _ = match name {
            "fw_version_major" => write!(out, "{}", FW_VERSION.0),
            "fw_version_minor" => write!(out, "{}", FW_VERSION.1),
            "fw_version_revision" => write!(out, "{}", FW_VERSION.2),
            "vbus_voltage" => write!(out, "{:.6}", 24.0f32),
            _ => {
                let (n, path) = Self::split(name)?;
                let a = &self.axes[n];
                match path {
                    "error" => write!(out, "{}", a.error),
                    "current_state" => write!(out, "{}", a.current_state),
                    "motor.error" => write!(out, "{}", a.motor_error),
                    "encoder.error" | "controller.error" => write!(out, "0"),
                    "controller.config.control_mode" => write!(out, "{}", a.control_mode),
                    "controller.config.input_mode" => write!(out, "{}", a.input_mode),
                    "motor.config.torque_lim" => write!(out, "{:.6}", a.torque_lim as f32),
                    "controller.config.vel_limit" => write!(out, "{:.6}", a.vel_limit as f32),
                    "controller.input_torque" => write!(out, "{:.6}", a.input_torque as f32),
                    "config.watchdog_timeout" => write!(out, "{:.6}", a.watchdog_timeout as f32),
                    "config.enable_watchdog" => write!(out, "{}", a.enable_watchdog as u8),
                    _ => return None,
                }
            }
        };
        Some(out)
    }

    fn set(&mut self, name: &str, value: &str, now_ns: u64) -> bool {
        let Some((n, path)) = Self::split(name) else { return false };
        let Ok(x) = value.parse::<f64>() else { return false };
        let a = &mut self.axes[n];
        match path {
            "error" => a.error = x as u32,
            "motor.error" => a.motor_error = x as u64,
            "controller.config.control_mode" => a.control_mode = x as u32,
            "controller.config.input_mode" => a.input_mode = x as u32,
            "motor.config.torque_lim" => a.torque_lim = x,
            "controller.config.vel_limit" => a.vel_limit = x,
            "controller.input_torque" => a.input_torque = x,
            "config.watchdog_timeout" => a.watchdog_timeout = x,
            "config.enable_watchdog" => {
                a.enable_watchdog = x != 0.0;
                a.feed(now_ns);
            }
            "requested_state" => match x as u32 {
                state::IDLE => a.current_state = state::IDLE,
                // The firmware refuses closed loop while an error stands.
                state::CLOSED_LOOP_CONTROL if a.error == 0 => {
                    a.current_state = state::CLOSED_LOOP_CONTROL;
                    a.feed(now_ns);
                }
                _ => a.fail(axis_error::INVALID_STATE, now_ns),
            },
            _ => return false,
        }
        true
    }
}

#[cfg(test)]
mod tests;
