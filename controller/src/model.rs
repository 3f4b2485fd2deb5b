//! The robot's motion, eq:6 driven by eq:kinetics, and the RK4 step both the plant and the `safe`
//! mode's predictions integrate it with.

use crate::transform::{Torques, accelerations_from_torques};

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

    /// The state derivative of eq:6 with accelerations `(v_dot, omega_dot)`.
    pub fn derivative(&self, v_dot: f64, omega_dot: f64) -> State {
        let (sin_t, cos_t) = self.theta.sin_cos();
        State { x: self.v * cos_t, y: self.v * sin_t, theta: self.omega, v: v_dot, omega: omega_dot }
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

/// One classical RK4 step of length `h` of `s_dot = f(s)`.
pub fn rk4(s: &State, h: f64, f: impl Fn(&State) -> State) -> State {
    let k1 = f(s);
    let k2 = f(&s.axpy(0.5 * h, &k1));
    let k3 = f(&s.axpy(0.5 * h, &k2));
    let k4 = f(&s.axpy(h, &k3));
    let sum = State {
        x: k1.x + 2.0 * k2.x + 2.0 * k3.x + k4.x,
        y: k1.y + 2.0 * k2.y + 2.0 * k3.y + k4.y,
        theta: k1.theta + 2.0 * k2.theta + 2.0 * k3.theta + k4.theta,
        v: k1.v + 2.0 * k2.v + 2.0 * k3.v + k4.v,
        omega: k1.omega + 2.0 * k2.omega + 2.0 * k3.omega + k4.omega,
    };
    s.axpy(h / 6.0, &sum)
}

/// The ideal robot under held wheel torques (no friction, no dead zone): the model the `safe`
/// mode predicts with.
pub fn rigid_body(robot: &scenario::Robot, torques: Torques) -> impl Fn(&State) -> State + use<> {
    let (v_dot, omega_dot) = accelerations_from_torques(robot, torques);
    move |s: &State| s.derivative(v_dot, omega_dot)
}
