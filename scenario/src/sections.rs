//! The sections of a scenario file. Doc comments are the parameters' descriptions; `default_*`
//! functions are their defaults; `validate` states what is accepted.

use serde::Deserialize;

use crate::error::{Check, at_least, finite, non_negative, positive, positive_or_inf, require};

/// The robot's physical parameters (paper, eq:kinetics; Section 4.1 measured them).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Robot {
    /// Mass `m` [kg].
    pub mass_kg: f64,
    /// Yaw inertia `I` [kg m^2].
    pub inertia_kg_m2: f64,
    /// Wheel radius `r` [m].
    pub wheel_radius_m: f64,
    /// The paper's "wheel axle length" `R` [m] as it enters eq:kinetics and eq:transform.
    pub axle_length_m: f64,
}

impl Robot {
    pub(crate) fn validate(&self, s: &str) -> Check {
        positive(s, "mass_kg", self.mass_kg)?;
        positive(s, "inertia_kg_m2", self.inertia_kg_m2)?;
        positive(s, "wheel_radius_m", self.wheel_radius_m)?;
        positive(s, "axle_length_m", self.axle_length_m)
    }
}

/// Gains of the nominal law, the CLF, the CBF and the gamma-m QP (paper, Prop. 1-3, Theorem 1),
/// plus the arrival hold law the paper leaves open. Defaults are the paper's values.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Controller {
    /// `k_rho` > 0: distance gain of the nominal law (Prop. 1).
    pub k_rho: f64,
    /// `k_alpha` > 0: heading gain of the nominal law.
    pub k_alpha: f64,
    /// `lambda` >= 1: bearing weight in `omega*` and `W1`.
    pub lambda: f64,
    /// `k_z` > 0: gain of the `z` error dynamics (eq:17) and weight in `U`.
    pub k_z: f64,
    /// `k_omega` > 0: gain of the `omega~` error dynamics (eq:17) and weight in `U`.
    pub k_omega: f64,
    /// `mu` > 0: weight of the kinematic part of the CLF (eq:V).
    pub mu: f64,
    /// `epsilon` > 0: scale of the class-K term of the CLF row (eq:QP1); the paper's simulation uses
    /// `mu / 2`.
    pub epsilon: f64,
    /// `m` >= 1: slack weight of the gamma-m QP.
    pub m: f64,
    /// `gamma` >= 1: gain of `gamma_f` on the CLF row. `gamma m / (m + 1) = 1` gives asymptotic
    /// stability (Theorem 1).
    pub gamma: f64,
    /// Slope of the linear class-K function `alpha_h(s) = alpha_h_gain * s` of the CBF row.
    pub alpha_h_gain: f64,
    /// `l_v` > 0: kinetic-energy weight on `v^2` in `h` (eq:h16).
    pub l_v: f64,
    /// `l_omega` > 0: weight on `omega^2` in `h`.
    pub l_omega: f64,
    /// Below this distance to the goal [m] the controller hands over to the hold law (polar
    /// coordinates are singular at `rho = 0`).
    pub arrival_radius_m: f64,
    /// The hold law hands back to the QP only beyond this distance [m] (hysteresis).
    pub hold_exit_radius_m: f64,
    /// Rate [1/s] of the hold law `u_v = -k v`, `u_omega = -k omega`.
    pub hold_gain_per_s: f64,
}

impl Default for Controller {
    fn default() -> Self {
        Self {
            k_rho: 2.0,
            k_alpha: 2.0,
            lambda: 3.0,
            k_z: 4.0,
            k_omega: 4.0,
            mu: 0.05,
            epsilon: 0.025,
            m: 1.0,
            gamma: 2.0,
            alpha_h_gain: 2.0,
            l_v: 1.0,
            l_omega: 1.0,
            arrival_radius_m: 0.003,
            hold_exit_radius_m: 0.01,
            hold_gain_per_s: 10.0,
        }
    }
}

impl Controller {
    pub(crate) fn validate(&self, s: &str) -> Check {
        positive(s, "k_rho", self.k_rho)?;
        positive(s, "k_alpha", self.k_alpha)?;
        at_least(s, "lambda", self.lambda, 1.0)?;
        positive(s, "k_z", self.k_z)?;
        positive(s, "k_omega", self.k_omega)?;
        positive(s, "mu", self.mu)?;
        positive(s, "epsilon", self.epsilon)?;
        at_least(s, "m", self.m, 1.0)?;
        at_least(s, "gamma", self.gamma, 1.0)?;
        positive(s, "alpha_h_gain", self.alpha_h_gain)?;
        positive(s, "l_v", self.l_v)?;
        positive(s, "l_omega", self.l_omega)?;
        positive(s, "arrival_radius_m", self.arrival_radius_m)?;
        positive(s, "hold_exit_radius_m", self.hold_exit_radius_m)?;
        require(self.hold_exit_radius_m >= self.arrival_radius_m, s, "hold_exit_radius_m", || {
            format!(
                "must be >= arrival_radius_m ({}), got {}",
                self.arrival_radius_m, self.hold_exit_radius_m
            )
        })?;
        positive(s, "hold_gain_per_s", self.hold_gain_per_s)
    }
}

/// A planar pose in the world frame.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    pub x_m: f64,
    pub y_m: f64,
    pub theta_rad: f64,
}

impl Pose {
    pub(crate) fn validate(&self, s: &str) -> Check {
        finite(s, "x_m", self.x_m)?;
        finite(s, "y_m", self.y_m)?;
        finite(s, "theta_rad", self.theta_rad)
    }
}

/// A circular obstacle: `h0 = gain ((x - x_m)^2 + (y - y_m)^2 - radius_m^2)` in the world frame
/// (the paper's scenarios use `gain = 40`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    pub x_m: f64,
    pub y_m: f64,
    /// Radius of the disc the robot's centre must stay out of [m].
    pub radius_m: f64,
    /// Scale of `h0` [1/m^2 in the units of `h`].
    #[serde(default = "default_obstacle_gain")]
    pub gain: f64,
}

fn default_obstacle_gain() -> f64 {
    40.0
}

impl Obstacle {
    pub(crate) fn validate(&self, s: &str) -> Check {
        finite(s, "x_m", self.x_m)?;
        finite(s, "y_m", self.y_m)?;
        positive(s, "radius_m", self.radius_m)?;
        positive(s, "gain", self.gain)
    }
}

/// The robot's state at `t = 0` (world frame).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialState {
    pub x_m: f64,
    pub y_m: f64,
    pub theta_rad: f64,
    #[serde(default)]
    pub v_mps: f64,
    #[serde(default)]
    pub omega_radps: f64,
}

impl InitialState {
    pub(crate) fn validate(&self, s: &str) -> Check {
        finite(s, "x_m", self.x_m)?;
        finite(s, "y_m", self.y_m)?;
        finite(s, "theta_rad", self.theta_rad)?;
        finite(s, "v_mps", self.v_mps)?;
        finite(s, "omega_radps", self.omega_radps)
    }
}

/// Rates of the control loop and of the simulator's integrator.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Timing {
    /// Control (and motion-capture) rate [Hz]; the paper's VICON streams at 330 Hz.
    pub control_rate_hz: f64,
    /// Longest RK4 substep of the simulator [s].
    pub max_substep_s: f64,
}

impl Default for Timing {
    fn default() -> Self {
        Self { control_rate_hz: 330.0, max_substep_s: 1e-3 }
    }
}

impl Timing {
    pub(crate) fn validate(&self, s: &str) -> Check {
        positive(s, "control_rate_hz", self.control_rate_hz)?;
        positive(s, "max_substep_s", self.max_substep_s)?;
        require(self.max_substep_s <= 0.1, s, "max_substep_s", || {
            format!("must be <= 0.1 s for a meaningful integration, got {}", self.max_substep_s)
        })
    }
}

/// What the motors do with a torque command. The paper's simulation has no limits; these are off
/// by default and the offline summary reports when they bite.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Actuator {
    /// Saturation of each wheel torque [N m]; `inf` for none.
    pub torque_limit_nm: f64,
    /// Commands with `|tau|` at or below this are not applied (motor dead zone) [N m].
    pub dead_zone_nm: f64,
    /// Viscous friction at each wheel, `tau_f = -c phi_dot` [N m s/rad].
    pub viscous_friction_nms: f64,
}

impl Default for Actuator {
    fn default() -> Self {
        Self { torque_limit_nm: f64::INFINITY, dead_zone_nm: 0.0, viscous_friction_nms: 0.0 }
    }
}

impl Actuator {
    pub(crate) fn validate(&self, s: &str) -> Check {
        positive_or_inf(s, "torque_limit_nm", self.torque_limit_nm)?;
        non_negative(s, "dead_zone_nm", self.dead_zone_nm)?;
        non_negative(s, "viscous_friction_nms", self.viscous_friction_nms)
    }
}
