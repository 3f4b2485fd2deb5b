//! The `safe` mode's parameters (`docs/safety.md`): the torque box it plans in, the margin its
//! backup keeps, and its circulating nominal law.

use serde::Deserialize;

use crate::error::{Check, non_negative, positive, require};

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Safe {
    /// Per-wheel torque [N m] the mode plans with; it uses the smaller of this and
    /// `actuator.torque_limit_nm`, so its commands are never clipped by the motors.
    pub torque_limit_nm: f64,
    /// Distance [m] the predicted path keeps from every obstacle boundary: room for measurement
    /// noise, the command's transport latency and model error (the offline loop needs none).
    pub margin_m: f64,
    /// A command is held at most one control period plus this [ms]: the daemon sets its
    /// `valid_until` there, the plant brakes on its own after it, and the filter checks the
    /// command over the whole hold. Covers the command's transport latency and jitter.
    pub hold_allowance_ms: f64,
    /// RK4 substeps of the check of the held interval (one control period under the candidate).
    pub held_substeps: u32,
    /// Bisection steps on the blend of nominal and braking torques when the nominal fails the
    /// check (resolution `2^-n`).
    pub blend_bisections: u32,
    /// Speed the nominal law never asks to exceed [m/s].
    pub max_speed_mps: f64,
    /// Rate [1/s] at which the nominal law brings the speed to its limit or to the circulation speed.
    pub speed_gain_per_s: f64,
    /// Heading gain [1/s] of the circulating law.
    pub heading_gain_per_s: f64,
    /// Yaw-rate tracking gain [1/s] of the circulating law.
    pub yaw_rate_gain_per_s: f64,
    /// The way to the goal is blocked when the straight segment to it passes within this distance
    /// [m] of an obstacle's boundary: the law starts to circulate.
    pub block_entry_m: f64,
    /// The way is clear again when the segment passes every boundary by more than this [m]
    /// (hysteresis: larger than `block_entry_m`).
    pub block_exit_m: f64,
    /// The circulating law goes around an obstacle on the circle this far [m] outside its boundary.
    pub circle_offset_m: f64,
    /// Inside that circle the law steers outward, fully radially this far [m] inside it.
    pub circle_approach_m: f64,
    /// While the way looks clear, the backup limiting the command this long [s] means the paper's
    /// law is heading into an obstacle: circulate around it.
    pub blocked_after_s: f64,
}

impl Default for Safe {
    fn default() -> Self {
        Self {
            torque_limit_nm: 1.0,
            margin_m: 0.01,
            hold_allowance_ms: 3.0,
            held_substeps: 4,
            blend_bisections: 4,
            max_speed_mps: 1.0,
            speed_gain_per_s: 4.0,
            heading_gain_per_s: 4.0,
            yaw_rate_gain_per_s: 20.0,
            block_entry_m: 0.1,
            block_exit_m: 0.12,
            circle_offset_m: 0.15,
            circle_approach_m: 0.1,
            blocked_after_s: 0.1,
        }
    }
}

impl Safe {
    /// The longest a command is held [s] at the control rate `rate_hz`.
    pub fn hold_s(&self, rate_hz: f64) -> f64 {
        1.0 / rate_hz + self.hold_allowance_ms * 1e-3
    }

    pub(crate) fn validate(&self, s: &str) -> Check {
        positive(s, "torque_limit_nm", self.torque_limit_nm)?;
        non_negative(s, "margin_m", self.margin_m)?;
        non_negative(s, "hold_allowance_ms", self.hold_allowance_ms)?;
        require(self.hold_allowance_ms <= 100.0, s, "hold_allowance_ms", || {
            format!("must be at most 100 ms, got {}", self.hold_allowance_ms)
        })?;
        require((1..=64).contains(&self.held_substeps), s, "held_substeps", || {
            format!("must be 1 to 64, got {}", self.held_substeps)
        })?;
        require(self.blend_bisections <= 16, s, "blend_bisections", || {
            format!("must be at most 16, got {}", self.blend_bisections)
        })?;
        positive(s, "max_speed_mps", self.max_speed_mps)?;
        positive(s, "speed_gain_per_s", self.speed_gain_per_s)?;
        positive(s, "heading_gain_per_s", self.heading_gain_per_s)?;
        positive(s, "yaw_rate_gain_per_s", self.yaw_rate_gain_per_s)?;
        positive(s, "block_entry_m", self.block_entry_m)?;
        // The circulating law must not steer into the margin, and leaving it must not re-enter it.
        require(self.block_entry_m > self.margin_m, s, "block_entry_m", || {
            format!("must exceed margin_m ({}), got {}", self.margin_m, self.block_entry_m)
        })?;
        require(self.block_exit_m > self.block_entry_m, s, "block_exit_m", || {
            format!("must exceed block_entry_m ({}), got {}", self.block_entry_m, self.block_exit_m)
        })?;
        require(self.circle_offset_m > self.block_exit_m, s, "circle_offset_m", || {
            format!("must exceed block_exit_m ({}), got {}", self.block_exit_m, self.circle_offset_m)
        })?;
        positive(s, "circle_approach_m", self.circle_approach_m)?;
        positive(s, "blocked_after_s", self.blocked_after_s)
    }
}
