//! The nominal side of the `safe` mode: the paper's CLF law when the way to the goal is clear,
//! and a circulating law around the obstacle in the way when it is not.
//!
//! A barrier filter alone parks on the obstacle's boundary when the nominal law pulls straight
//! through it (Reis, Aguiar and Tabuada, L-CSS 2021); for a given safe set the boundary
//! equilibria do not depend on the barrier (Chen, Mestres, Cortes and Dall'Anese, 2024), so the
//! fix belongs to the nominal law. Blocked: the segment to the goal passes within
//! `block_entry_m` of a boundary, or the filter keeps limiting the paper's law for
//! `blocked_after_s`. Past it: the segment passes that obstacle's boundary by more than
//! `block_exit_m`; then the next obstacle in the way, if any, is gone around in turn. The side is
//! chosen once, on entry, and kept (hysteresis). Where the circles of two obstacles overlap the
//! law follows the outer boundary of their union, on the same side.

use std::f64::consts::{FRAC_PI_2, PI};

use crate::math::wrap_to_pi;
use crate::model::State;
use crate::safe::filter::Disc;

/// Which way the nominal law goes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Route {
    /// The paper's CLF law.
    Direct,
    /// Around `obstacle`, counter-clockwise (`side = 1`) or clockwise (`-1`).
    Around { obstacle: usize, side: f64 },
}

#[derive(Debug, Clone)]
pub struct Router {
    params: scenario::Safe,
    period: f64,
    route: Route,
    /// Consecutive ticks the filter limited the paper's law.
    limited_ticks: u32,
}

impl Router {
    pub fn new(scenario: &scenario::Scenario) -> Self {
        Self {
            params: scenario.safe,
            period: 1.0 / scenario.timing.control_rate_hz,
            route: Route::Direct,
            limited_ticks: 0,
        }
    }

    pub fn reset(&mut self) {
        self.route = Route::Direct;
        self.limited_ticks = 0;
    }

    pub fn route(&self) -> Route {
        self.route
    }

    /// Updates the route at position `p`; `limited_by` is the obstacle that made the filter limit
    /// the previous command, if it did.
    pub fn update(
        &mut self,
        p: [f64; 2],
        goal: [f64; 2],
        discs: &[Disc],
        limited_by: Option<usize>,
    ) -> Route {
        let q = &self.params;
        self.route = match self.route {
            Route::Direct => {
                self.limited_ticks = if limited_by.is_some() { self.limited_ticks + 1 } else { 0 };
                let stuck =
                    (self.limited_ticks as f64 * self.period >= q.blocked_after_s).then_some(limited_by);
                self.enter(
                    p,
                    goal,
                    discs,
                    first_blocking(p, goal, discs, q.block_entry_m).or(stuck.flatten()),
                )
            }
            Route::Around { obstacle, side } => {
                if passes(p, goal, &discs[obstacle]) > q.block_exit_m {
                    // Past this one; whatever blocks the way now is gone around in turn, on the
                    // same side: choosing afresh sends a robot back and forth along a wall.
                    match first_blocking(p, goal, discs, q.block_entry_m) {
                        Some(next) => Route::Around { obstacle: next, side },
                        None => Route::Direct,
                    }
                } else {
                    // Follow whichever circle the robot is deepest inside, on the same side: the
                    // outer boundary of overlapping circles.
                    let deepest = discs
                        .iter()
                        .enumerate()
                        .map(|(i, d)| (d.clearance(p) - q.circle_offset_m, i))
                        .fold((0.0, obstacle), |a, b| if b.0 < a.0 { b } else { a });
                    Route::Around { obstacle: deepest.1, side }
                }
            }
        };
        if self.route != Route::Direct {
            self.limited_ticks = 0;
        }
        self.route
    }

    /// Around `blocking`, on the side the way to the goal passes it; direct if
    /// nothing blocks.
    fn enter(&self, p: [f64; 2], goal: [f64; 2], discs: &[Disc], blocking: Option<usize>) -> Route {
        match blocking {
            Some(i) => Route::Around { obstacle: i, side: side_towards(p, goal, discs[i].centre) },
            None => Route::Direct,
        }
    }

    /// The circulating law: steer to the circle `circle_offset_m` outside the disc, along it on
    /// `side`, at up to `max_speed_mps`. Returns `(u_v, u_omega)`.
    pub fn around(&self, s: &State, discs: &[Disc], obstacle: usize, side: f64) -> (f64, f64) {
        let q = &self.params;
        let disc = &discs[obstacle];
        let (ex, ey) = (s.x - disc.centre[0], s.y - disc.centre[1]);
        let d = ex.hypot(ey);
        let phi = ey.atan2(ex);
        let circle = disc.radius + q.circle_offset_m;
        let (heading, turn_rate) = if let Some(out) = self.union_exit(s, discs) {
            // Inside the circles of two or more obstacles (a gap narrower than two offsets): out
            // of their overlap first, along the sum of their outward pushes, to the outer
            // boundary of the union, which the law then follows.
            (out, 0.0)
        } else if d >= circle {
            // Along the tangent from the robot to the circle: straight, no feed-forward turn.
            (phi + PI - side * (circle / d).asin(), 0.0)
        } else {
            // Inside: tangential on the circle, turning outward to radial `circle_approach_m` in.
            let outward = ((circle - d) / q.circle_approach_m).min(1.0);
            (phi + side * FRAC_PI_2 * (1.0 - outward), side * s.v / circle)
        };
        let error = wrap_to_pi(heading - s.theta);
        let v_target = q.max_speed_mps * error.cos().max(0.0);
        let omega_target = q.heading_gain_per_s * error + turn_rate;
        (q.speed_gain_per_s * (v_target - s.v), q.yaw_rate_gain_per_s * (omega_target - s.omega))
    }

    /// The heading out of the overlap of two or more circles, if the robot is inside more than one.
    fn union_exit(&self, s: &State, discs: &[Disc]) -> Option<f64> {
        let (mut inside, mut px, mut py) = (0, 0.0, 0.0);
        for d in discs {
            let (ex, ey) = (s.x - d.centre[0], s.y - d.centre[1]);
            let r = ex.hypot(ey);
            let depth = d.radius + self.params.circle_offset_m - r;
            if depth > 0.0 && r > 0.0 {
                inside += 1;
                px += depth * ex / r;
                py += depth * ey / r;
            }
        }
        (inside >= 2 && (px != 0.0 || py != 0.0)).then(|| py.atan2(px))
    }

    /// Keeps the paper's law below `max_speed_mps`: its `v* = k_rho cos(alpha) rho` asks for
    /// 8 m/s at 4 m.
    pub fn speed_governed(&self, v: f64, u_v: f64) -> f64 {
        let q = &self.params;
        u_v.clamp(q.speed_gain_per_s * (-q.max_speed_mps - v), q.speed_gain_per_s * (q.max_speed_mps - v))
    }
}

/// How far the segment `p -> goal` passes from the disc's boundary.
fn passes(p: [f64; 2], goal: [f64; 2], disc: &Disc) -> f64 {
    disc.segment_clearance(p, goal).0
}

/// The first obstacle (nearest along the way) whose boundary the segment `p -> goal` passes
/// within `within` of.
fn first_blocking(p: [f64; 2], goal: [f64; 2], discs: &[Disc], within: f64) -> Option<usize> {
    discs
        .iter()
        .enumerate()
        .filter_map(|(i, disc)| {
            let (miss, t) = disc.segment_clearance(p, goal);
            (miss < within).then_some((t, i))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
        .map(|(_, i)| i)
}

/// Counter-clockwise (1) when the obstacle lies left of the way to the goal: the robot passes it
/// on its right, keeping it on the left.
fn side_towards(p: [f64; 2], goal: [f64; 2], centre: [f64; 2]) -> f64 {
    let cross = (goal[0] - p[0]) * (centre[1] - p[1]) - (goal[1] - p[1]) * (centre[0] - p[0]);
    if cross >= 0.0 { 1.0 } else { -1.0 }
}
