//! The zeroing CBF of Prop. 2 for circular obstacles, `h = h0(x, y) - l_v v^2 - l_omega omega^2`,
//! and its row of eq:QP1. Evaluated in the world frame (the barrier is frame-invariant).

use crate::qp::Row;

/// One obstacle's barrier: `h0 = gain ((x - cx)^2 + (y - cy)^2 - radius^2)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Barrier {
    pub center: [f64; 2],
    pub radius: f64,
    pub gain: f64,
    pub l_v: f64,
    pub l_omega: f64,
    /// Slope of `alpha_h(s) = alpha_h_gain s`.
    pub alpha_h_gain: f64,
}

/// The barrier's values at one state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BarrierTerms {
    pub h0: f64,
    pub h: f64,
    /// Distance of the robot's centre from the obstacle's boundary [m]; negative inside.
    pub clearance: f64,
    /// The CBF row `a2 + b2 ubar <= 0`.
    pub row: Row,
}

impl Barrier {
    pub fn new(o: &scenario::Obstacle, g: &scenario::Controller) -> Self {
        Self {
            center: [o.x_m, o.y_m],
            radius: o.radius_m,
            gain: o.gain,
            l_v: g.l_v,
            l_omega: g.l_omega,
            alpha_h_gain: g.alpha_h_gain,
        }
    }

    pub fn h0(&self, x: f64, y: f64) -> f64 {
        let (dx, dy) = (x - self.center[0], y - self.center[1]);
        self.gain * (dx * dx + dy * dy - self.radius * self.radius)
    }

    /// `h` of eq:h16.
    pub fn h(&self, x: f64, y: f64, v: f64, omega: f64) -> f64 {
        self.h0(x, y) - self.l_v * v * v - self.l_omega * omega * omega
    }

    /// `dh / d(x, y, theta, v, omega)`.
    pub fn gradient(&self, x: f64, y: f64, v: f64, omega: f64) -> [f64; 5] {
        let (dx, dy) = (x - self.center[0], y - self.center[1]);
        [2.0 * self.gain * dx, 2.0 * self.gain * dy, 0.0, -2.0 * self.l_v * v, -2.0 * self.l_omega * omega]
    }

    /// The CBF row at world pose `(x, y, theta)`, velocities `(v, omega)` and goal distance `rho`:
    /// `a2 = -L_f2 h - alpha_h(h)`, `b2 = -L_g2 h = [2 l_v v rho, 2 l_omega omega]` (the `rho`
    /// because the decision variable is `u_v / rho`, `g2 = diag(rho, 1)`).
    pub fn terms(&self, x: f64, y: f64, theta: f64, v: f64, omega: f64, rho: f64) -> BarrierTerms {
        let g = self.gradient(x, y, v, omega);
        let (sin_t, cos_t) = theta.sin_cos();
        let lf_h = g[0] * v * cos_t + g[1] * v * sin_t;
        let h0 = self.h0(x, y);
        let h = h0 - self.l_v * v * v - self.l_omega * omega * omega;
        let clearance = (x - self.center[0]).hypot(y - self.center[1]) - self.radius;
        BarrierTerms {
            h0,
            h,
            clearance,
            row: Row {
                a: -lf_h - self.alpha_h_gain * h,
                b: [2.0 * self.l_v * v * rho, 2.0 * self.l_omega * omega],
            },
        }
    }
}
