//! The robot: kinematics eq:6 and kinetics eq:kinetics driven by wheel torques, integrated with
//! RK4, and the actuator between the command and the wheels.

use daemon::controller::transform::Torques;

/// `(x, y, theta, v, omega)` in the world frame; `theta` is continuous (not wrapped).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct State {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub v: f64,
    pub omega: f64,
}

impl State {
    pub fn from_initial(i: &scenario::InitialState) -> Self {
        Self { x: i.x_m, y: i.y_m, theta: i.theta_rad, v: i.v_mps, omega: i.omega_radps }
    }

    fn axpy(&self, h: f64, d: &State) -> State {
        State {
            x: self.x + h * d.x,
            y: self.y + h * d.y,
            theta: self.theta + h * d.theta,
            v: self.v + h * d.v,
            omega: self.omega + h * d.omega,
        }
    }
}

/// Wheel angular speeds [rad/s]. By power balance with eq:kinetics (`tau_l phi_l + tau_r phi_r =
/// F v + M omega`): `phi_l = (v + 2R omega)/r`, `phi_r = (v - 2R omega)/r`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct WheelSpeeds {
    pub left: f64,
    pub right: f64,
}

/// The robot and its motors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plant {
    pub robot: scenario::Robot,
    pub actuator: scenario::Actuator,
}

impl Plant {
    pub fn new(scenario: &scenario::Scenario) -> Self {
        Self { robot: scenario.robot, actuator: scenario.actuator }
    }

    /// The torque the motors produce for a command: nothing inside the dead zone, then saturation.
    pub fn applied(&self, command: Torques) -> Torques {
        let a = &self.actuator;
        let one = |tau: f64| {
            if tau.abs() <= a.dead_zone_nm { 0.0 } else { tau.clamp(-a.torque_limit_nm, a.torque_limit_nm) }
        };
        Torques { left: one(command.left), right: one(command.right) }
    }

    pub fn wheel_speeds(&self, v: f64, omega: f64) -> WheelSpeeds {
        let (r, two_r) = (self.robot.wheel_radius_m, 2.0 * self.robot.axle_length_m);
        WheelSpeeds { left: (v + two_r * omega) / r, right: (v - two_r * omega) / r }
    }

    /// `(v, omega)` from wheel speeds: the inverse of [`Plant::wheel_speeds`].
    pub fn body_velocity(&self, w: WheelSpeeds) -> (f64, f64) {
        let (r, two_r) = (self.robot.wheel_radius_m, 2.0 * self.robot.axle_length_m);
        (0.5 * r * (w.left + w.right), r * (w.left - w.right) / (2.0 * two_r))
    }

    /// eq:kinetics: `m v_dot = (tau_l + tau_r)/r`, `I omega_dot = 2R (tau_l - tau_r)/r`.
    pub fn accelerations(&self, wheel: Torques) -> (f64, f64) {
        let rb = &self.robot;
        let v_dot = (wheel.left + wheel.right) / (rb.wheel_radius_m * rb.mass_kg);
        let omega_dot =
            2.0 * rb.axle_length_m * (wheel.left - wheel.right) / (rb.wheel_radius_m * rb.inertia_kg_m2);
        (v_dot, omega_dot)
    }

    /// The state derivative under motor torques `applied` (viscous friction acts on top).
    pub fn derivative(&self, s: &State, applied: Torques) -> State {
        let c = self.actuator.viscous_friction_nms;
        let wheel = if c > 0.0 {
            let w = self.wheel_speeds(s.v, s.omega);
            Torques { left: applied.left - c * w.left, right: applied.right - c * w.right }
        } else {
            applied
        };
        let (v_dot, omega_dot) = self.accelerations(wheel);
        let (sin_t, cos_t) = s.theta.sin_cos();
        State { x: s.v * cos_t, y: s.v * sin_t, theta: s.omega, v: v_dot, omega: omega_dot }
    }

    /// One classical RK4 step of length `h` with the torque held constant.
    pub fn rk4(&self, s: &State, applied: Torques, h: f64) -> State {
        let k1 = self.derivative(s, applied);
        let k2 = self.derivative(&s.axpy(0.5 * h, &k1), applied);
        let k3 = self.derivative(&s.axpy(0.5 * h, &k2), applied);
        let k4 = self.derivative(&s.axpy(h, &k3), applied);
        State {
            x: s.x + h / 6.0 * (k1.x + 2.0 * k2.x + 2.0 * k3.x + k4.x),
            y: s.y + h / 6.0 * (k1.y + 2.0 * k2.y + 2.0 * k3.y + k4.y),
            theta: s.theta + h / 6.0 * (k1.theta + 2.0 * k2.theta + 2.0 * k3.theta + k4.theta),
            v: s.v + h / 6.0 * (k1.v + 2.0 * k2.v + 2.0 * k3.v + k4.v),
            omega: s.omega + h / 6.0 * (k1.omega + 2.0 * k2.omega + 2.0 * k3.omega + k4.omega),
        }
    }

    /// Integrates over `duration` with the torque held (zero-order hold), in equal RK4 substeps of
    /// at most `max_substep`.
    pub fn advance(&self, s: &State, applied: Torques, duration: f64, max_substep: f64) -> State {
        if duration <= 0.0 {
            return *s;
        }
        let n = (duration / max_substep).ceil().max(1.0) as u64;
        let h = duration / n as f64;
        (0..n).fold(*s, |state, _| self.rk4(&state, applied, h))
    }
}
