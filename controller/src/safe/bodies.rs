//! Moving bodies in the filter (`docs/bodies.md`): what a body can reach, and how long the
//! robot's brake takes to bring it to rest.
//!
//! A body whose class moves at most `V`, measured at `p` at time `t_m` with an error of at most
//! `e`, is at time `t` inside the disc of centre `p` and radius `e + V (t - t_m)`: its reachable
//! set. It needs no velocity estimate, and a dropout or an occlusion only grows it. The robot's
//! centre keeps that disc, widened by the class's radius and margin, clear at every node of a
//! candidate, each node at its own time, until its brake has the robot at rest: contact can then
//! only happen with the robot at rest (passive safety: Fraichard and Asama 2004; Mitsch,
//! Ghorbal, Vogelbacher and Platzer, IJRR 2017).

use crate::safe::backup::full_torque_stop_time;

/// One body as a candidate is checked against it, at the capture time of the robot's pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reach {
    /// The body's last measured position.
    pub centre: [f64; 2],
    /// The disc's radius at the robot pose's capture [m]: the class's radius, the position
    /// error bound and the class's speed times the measurement's age. Infinite for a body not
    /// seen yet.
    pub radius: f64,
    /// How fast the disc grows [m/s]: the class's speed.
    pub speed: f64,
    /// What the robot keeps from the disc beyond `safe.margin_m` [m] (the class's margin minus
    /// it), so that one required clearance serves obstacles and bodies.
    pub extra_margin: f64,
    /// First seen since the last step (or seen again after it was lost).
    pub new: bool,
}

impl Reach {
    /// The clearance of the robot's centre at `p`, `tau` seconds after the pose's capture,
    /// from the disc grown until then, less the extra margin.
    pub fn clearance(&self, p: [f64; 2], tau: f64) -> f64 {
        (p[0] - self.centre[0]).hypot(p[1] - self.centre[1]) - self.grown(tau) - self.extra_margin
    }

    /// The disc's radius `tau` seconds after the pose's capture [m].
    pub fn grown(&self, tau: f64) -> f64 {
        self.radius + self.speed * tau
    }
}

/// When the robot counts as at rest, and the timing the brake's re-planning has.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rest {
    /// Below this speed of the centre and of `|omega| R` [m/s] (`bodies.rest_speed_mps`).
    pub speed: f64,
    /// The robot's `R` [m].
    pub axle: f64,
    /// The control period [s]: the brake is re-planned at least this often.
    pub period: f64,
}

impl Rest {
    pub fn at_rest(&self, v: f64, omega: f64) -> bool {
        v.abs() <= self.speed && omega.abs() * self.axle <= self.speed
    }

    /// An upper bound of the time [s] the brake (`backup::brake_torques`, re-planned every
    /// period or faster) takes to bring a robot at `(v, omega)` to rest (ours).
    ///
    /// Both speeds decay by one factor `g(t)` (proportional braking). While more than `hold` of
    /// braking remains, the torque stays and `g = 1 - t / t_s`, down to `g_h = hold / t_s`
    /// after `t_s - hold`. Then each re-plan holds `-v / hold` for at most a period `p`: `g`
    /// falls by `1 - p / hold` per re-plan (and, counted here as not at all, in between), so
    /// `g <= g_h exp(-(t - p) / hold)`. At rest once `g <= g_r`, the share of today's speeds
    /// that is rest speed. A re-plan later than a period but within `hold` only brakes harder.
    pub fn time_to_rest(&self, robot: &scenario::Robot, v: f64, omega: f64, limit: f64, hold: f64) -> f64 {
        let fastest = v.abs().max(omega.abs() * self.axle);
        if fastest <= self.speed {
            return 0.0;
        }
        let g_r = self.speed / fastest;
        let t_s = full_torque_stop_time(robot, v, omega, limit).max(hold);
        let g_h = hold / t_s;
        if g_r >= g_h {
            return t_s * (1.0 - g_r);
        }
        (t_s - hold) + self.period + hold * (g_h / g_r).ln()
    }
}
