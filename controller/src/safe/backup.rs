//! The backup manoeuvre: braking with constant wheel torques that decelerate `v` and `omega` in
//! proportion, so that both reach zero at the same instant.
//!
//! With `(u_v, u_omega) = -(v, omega) / T_s` held, `v(t) = v0 g(t)` and `omega(t) = omega0 g(t)`
//! with one `g` (eq:dynamics: `v_dot = u_v`, `omega_dot = u_omega`), so the curvature
//! `omega / v` is constant and the robot stops on an exact circular arc (a segment if
//! `omega0 = 0`, a point if `v0 = 0`). The torques are linear in `(v, omega)` (eq:transform), so
//! they are constant too: a zero-order hold reproduces the braking exactly. `T_s` is the shortest
//! stopping time with no wheel above the torque limit, and never shorter than `hold`, the longest
//! a command may be held (the control period plus the allowance after which the plant brakes on
//! its own), so that a brake held that long never reverses the robot.
//!
//! Re-planned from the state it reached, every control period or every plant tick (both at most
//! `hold`), the brake keeps the same torque while more than `hold` of braking remains, then
//! decelerates at `|v| / hold` at most: the path stays on the same arc and its length is at most
//! `|v| T_s / 2 + v_h hold` (`v_h = min(|v|, hold |v| / T_s)`, the speed at which the second phase
//! begins; the tail decays geometrically and covers less than `v_h hold`). [`BrakeArc`] is that
//! arc, and the bound shrinks by at least the distance driven in a period, so the arc from the
//! next state lies on this one.

use crate::math::wrap_to_pi;
use crate::model::State;
use crate::transform::{Torques, torques_from_accelerations};

/// Time [s] to stop from `(v, omega)` with proportional deceleration and the larger wheel torque
/// at `limit`.
pub fn full_torque_stop_time(robot: &scenario::Robot, v: f64, omega: f64, limit: f64) -> f64 {
    torques_from_accelerations(robot, v, omega).max_abs() / limit
}

/// The braking law: the torques to hold for at most `hold` [s]. The `safe` mode's backup, STOP,
/// HOLD and the plant's watchdog all brake with it, so the path the filter verifies is the path
/// every fallback drives. Zero torque is not a stop: an undamped robot coasts.
pub fn brake_torques(robot: &scenario::Robot, v: f64, omega: f64, limit: f64, hold: f64) -> Torques {
    let t_s = full_torque_stop_time(robot, v, omega, limit).max(hold);
    torques_from_accelerations(robot, -v / t_s, -omega / t_s)
}

/// The path the sampled brake drives from a state until the robot is at rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BrakeArc {
    start: [f64; 2],
    theta: f64,
    /// Signed curvature `omega / v`: the heading turns by `kappa ds` along a signed distance `ds`.
    kappa: f64,
    /// Signed distance along the heading to the stop (negative when reversing).
    length: f64,
}

impl BrakeArc {
    pub fn new(robot: &scenario::Robot, s: &State, limit: f64, hold: f64) -> Self {
        let t_s = full_torque_stop_time(robot, s.v, s.omega, limit);
        let speed = s.v.abs();
        let v_h = if t_s > hold { speed * hold / t_s } else { speed };
        let distance = 0.5 * speed * t_s.max(0.0) + v_h * hold;
        let kappa = if s.v != 0.0 { s.omega / s.v } else { 0.0 };
        Self { start: [s.x, s.y], theta: s.theta, kappa, length: distance.copysign(s.v) }
    }

    /// The length of the path [m] (an upper bound of the distance the brake drives).
    pub fn length(&self) -> f64 {
        self.length.abs()
    }

    /// Where the robot comes to rest, at the latest.
    pub fn end(&self) -> [f64; 2] {
        let (s0, c0) = self.theta.sin_cos();
        let turn = self.kappa * self.length;
        if turn.abs() < STRAIGHT_BELOW_RAD {
            return [self.start[0] + self.length * c0, self.start[1] + self.length * s0];
        }
        let (s1, c1) = (self.theta + turn).sin_cos();
        [self.start[0] + (s1 - s0) / self.kappa, self.start[1] + (c0 - c1) / self.kappa]
    }

    /// Least distance from the path to the point `c`.
    pub fn distance_to(&self, c: [f64; 2]) -> f64 {
        let (s0, c0) = self.theta.sin_cos();
        let turn = self.kappa * self.length;
        if turn.abs() < STRAIGHT_BELOW_RAD {
            // A segment from `start` along the heading; the sagitta of the true arc is below
            // length * turn / 8 < 1e-9 m.
            let t = (c[0] - self.start[0]) * c0 + (c[1] - self.start[1]) * s0;
            let t = t.clamp(self.length.min(0.0), self.length.max(0.0));
            return (self.start[0] + t * c0 - c[0]).hypot(self.start[1] + t * s0 - c[1]);
        }
        // The circle of curvature: centre `start + (-sin theta, cos theta) / kappa`; along the
        // path the angle of `p - centre` grows by `kappa ds`.
        let centre = [self.start[0] - s0 / self.kappa, self.start[1] + c0 / self.kappa];
        let radius = 1.0 / self.kappa.abs();
        let (dx, dy) = (c[0] - centre[0], c[1] - centre[1]);
        let on_circle = (dx.hypot(dy) - radius).abs();
        if turn.abs() >= std::f64::consts::TAU {
            return on_circle;
        }
        let phi_start = (self.start[1] - centre[1]).atan2(self.start[0] - centre[0]);
        // How far past the start, in the direction of travel, the closest circle point lies.
        let ahead = (wrap_to_pi((dy.atan2(dx) - phi_start) * turn.signum()) + std::f64::consts::TAU)
            % std::f64::consts::TAU;
        if ahead <= turn.abs() {
            on_circle
        } else {
            let e = self.end();
            (self.start[0] - c[0]).hypot(self.start[1] - c[1]).min((e[0] - c[0]).hypot(e[1] - c[1]))
        }
    }
}

/// Below this total turn the arc is treated as a segment.
const STRAIGHT_BELOW_RAD: f64 = 1e-9;
