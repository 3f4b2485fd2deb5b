//! Continuous polar angles. The CLF lives on `alpha, psi` in R, not on the circle (the note,
//! "State, frames, angles"): each new sample is unwrapped against the previous one.

use crate::math::wrap_to_pi;

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct PolarTracker {
    /// Previous `(theta, psi)`, both unwrapped; `None` before the first sample.
    previous: Option<(f64, f64)>,
}

impl PolarTracker {
    /// `(alpha, psi)` for a pose in the goal frame; `theta` may be on any branch.
    ///
    /// On the first sample `psi = atan2(-y, -x)` and `theta` takes the branch that puts
    /// `alpha = psi - theta` in `(-pi, pi]`; afterwards both move by the wrapped increment.
    pub(crate) fn update(&mut self, x: f64, y: f64, theta: f64) -> (f64, f64) {
        let psi_raw = (-y).atan2(-x);
        let (theta, psi) = match self.previous {
            None => (psi_raw - wrap_to_pi(psi_raw - theta), psi_raw),
            Some((theta_prev, psi_prev)) => {
                (theta_prev + wrap_to_pi(theta - theta_prev), psi_prev + wrap_to_pi(psi_raw - psi_prev))
            }
        };
        self.previous = Some((theta, psi));
        (psi - theta, psi)
    }
}

/// A position in the goal frame: the goal subtracted, turned by `-theta_g` (the note, "State,
/// frames").
pub(crate) fn goal_frame(goal: &scenario::Pose, x: f64, y: f64) -> (f64, f64) {
    let (sin_g, cos_g) = goal.theta_rad.sin_cos();
    let (dx, dy) = (x - goal.x_m, y - goal.y_m);
    (cos_g * dx + sin_g * dy, -sin_g * dx + cos_g * dy)
}

/// The paper's polar coordinates `(rho, alpha, psi)` of a sequence of world poses, with the
/// angles continuous as the controller keeps them: for whoever watches a run (the plots of a
/// recording), never for control.
#[derive(Debug, Clone, Copy, Default)]
pub struct PolarObserver {
    tracker: PolarTracker,
}

impl PolarObserver {
    pub fn update(&mut self, goal: &scenario::Pose, x: f64, y: f64, theta: f64) -> (f64, f64, f64) {
        let (xg, yg) = goal_frame(goal, x, y);
        let (alpha, psi) = self.tracker.update(xg, yg, theta - goal.theta_rad);
        (xg.hypot(yg), alpha, psi)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn first_sample_puts_alpha_in_the_principal_branch() {
        for theta in [-7.0, -3.0, 0.0, 2.9, 3.2, 9.0] {
            let (alpha, psi) = PolarTracker::default().update(-1.0, 0.5, theta);
            assert!(alpha > -PI && alpha <= PI, "theta {theta}: alpha {alpha}");
            assert_eq!(psi, (-0.5f64).atan2(1.0));
        }
    }

    #[test]
    fn crossing_the_branch_cut_keeps_psi_and_theta_continuous() {
        // Circle the goal once, counter-clockwise, with the heading wrapped as a mocap gives it.
        let mut tracker = PolarTracker::default();
        let mut last = None;
        for i in 0..=400 {
            let phi = i as f64 / 400.0 * 2.0 * PI; // position angle
            let heading = wrap_to_pi(phi + PI / 2.0);
            let (alpha, psi) = tracker.update(phi.cos(), phi.sin(), heading);
            if let Some((a0, p0)) = last {
                assert!(f64::abs(alpha - a0) < 0.1 && f64::abs(psi - p0) < 0.1, "jump at step {i}");
            }
            last = Some((alpha, psi));
        }
        let (_, psi) = last.unwrap();
        // psi = atan2(-y, -x) = phi - pi advanced by a full turn.
        assert!((psi - (PI)).abs() < 1e-9, "psi {psi}");
    }
}
