//! eq:transform: accelerations `(u_v, u_omega)` to wheel torques and back, and wheel speeds.

/// Wheel torques [N m], in the paper's sign convention (eq:kinetics: `tau_l - tau_r` turns the
/// robot towards positive `omega`).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Torques {
    pub left: f64,
    pub right: f64,
}

impl Torques {
    pub fn max_abs(&self) -> f64 {
        self.left.abs().max(self.right.abs())
    }

    pub fn is_finite(&self) -> bool {
        self.left.is_finite() && self.right.is_finite()
    }

    /// Scales both torques by one factor so that neither exceeds `limit`: the direction in
    /// `(u_v, u_omega)` is kept, only its size shrinks.
    pub fn scaled_within(self, limit: f64) -> Self {
        let peak = self.max_abs();
        if peak <= limit {
            return self;
        }
        let s = limit / peak;
        // The clamp only removes rounding: the larger torque is `limit` to an ulp.
        Self { left: (self.left * s).clamp(-limit, limit), right: (self.right * s).clamp(-limit, limit) }
    }
}

/// eq:transform: `[tau_l, tau_r] = (r/2) [[m, I/(2R)], [m, -I/(2R)]] [u_v, u_omega]`, which makes
/// eq:kinetics read `v_dot = u_v`, `omega_dot = u_omega` (eq:dynamics).
pub fn torques_from_accelerations(robot: &scenario::Robot, u_v: f64, u_omega: f64) -> Torques {
    let half_r = 0.5 * robot.wheel_radius_m;
    let lin = robot.mass_kg * u_v;
    let rot = robot.inertia_kg_m2 / (2.0 * robot.axle_length_m) * u_omega;
    Torques { left: half_r * (lin + rot), right: half_r * (lin - rot) }
}

/// Wheel angular speeds [rad/s].
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelSpeeds {
    pub left: f64,
    pub right: f64,
}

/// The wheel speeds of body velocities. By power balance with eq:kinetics (`tau_l phi_l +
/// tau_r phi_r = F v + M omega`): `phi_l = (v + 2R omega)/r`, `phi_r = (v - 2R omega)/r`.
pub fn wheel_speeds(robot: &scenario::Robot, v: f64, omega: f64) -> WheelSpeeds {
    let (r, two_r) = (robot.wheel_radius_m, 2.0 * robot.axle_length_m);
    WheelSpeeds { left: (v + two_r * omega) / r, right: (v - two_r * omega) / r }
}

/// `(v, omega)` from wheel speeds: the inverse of [`wheel_speeds`], how the daemon estimates the
/// body velocities from the motor drivers' feedback.
pub fn body_velocity(robot: &scenario::Robot, w: WheelSpeeds) -> (f64, f64) {
    let (r, two_r) = (robot.wheel_radius_m, 2.0 * robot.axle_length_m);
    (0.5 * r * (w.left + w.right), r * (w.left - w.right) / (2.0 * two_r))
}

/// eq:kinetics: `m v_dot = (tau_l + tau_r)/r`, `I omega_dot = 2R (tau_l - tau_r)/r`, the inverse
/// of [`torques_from_accelerations`].
pub fn accelerations_from_torques(robot: &scenario::Robot, wheel: Torques) -> (f64, f64) {
    let v_dot = (wheel.left + wheel.right) / (robot.wheel_radius_m * robot.mass_kg);
    let omega_dot =
        2.0 * robot.axle_length_m * (wheel.left - wheel.right) / (robot.wheel_radius_m * robot.inertia_kg_m2);
    (v_dot, omega_dot)
}
