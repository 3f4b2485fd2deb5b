//! Seeded randomized scenarios, run offline in parallel: how often each controller parks,
//! penetrates an obstacle or gets stuck at a boundary (issue 9's distribution).
//!
//! Scenario `i` draws from its own generator seeded by `(seed, i)`, so a result does not depend
//! on the number of threads or on which other scenarios run.

pub mod crowd;
pub mod crowd_report;
pub mod plot;
pub mod report;

use std::f64::consts::PI;

use controller::ActiveRegion;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use scenario::{ControllerKind, InitialState, Obstacle, Pose, Scenario};
use serde::Serialize;

use crate::offline::{Record, simulate_timed};

/// Parked: within this distance of the goal at the end [m].
pub const PARKED_M: f64 = 0.05;
/// Stuck: the position stays within this [m] ...
pub const STUCK_WITHIN_M: f64 = 0.005;
/// ... for this long [s] while farther than [`PARKED_M`] from the goal.
pub const STUCK_FOR_S: f64 = 2.0;
/// Simulated time per scenario [s].
pub const DURATION_S: f64 = 30.0;

/// Scenario `index` of the family: goal at the origin; start at rest 1.5 to 4 m out at any
/// bearing and heading; 1 to 3 obstacles of radius 0.15 to 0.4 m, the first one in the way (at
/// 0.3 to 0.7 of the way, up to 0.3 m aside), the others near the way (0.1 to 0.9 of it, up to
/// 1 m aside); start and goal at least radius + 0.2 m from every centre; per-wheel torque limit
/// 0.2 to 1.0 N m. The robot, gains and rates are `base`'s.
pub fn draw(base: &Scenario, seed: u64, index: u64) -> Scenario {
    let mut rng = StdRng::seed_from_u64(seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    let distance = rng.random_range(1.5..4.0);
    let bearing: f64 = rng.random_range(-PI..PI);
    let start = [distance * bearing.cos(), distance * bearing.sin()];
    let heading = rng.random_range(-PI..PI);
    let count = rng.random_range(1..=3);
    let mut obstacles = Vec::with_capacity(count);
    while obstacles.len() < count {
        let (along, aside) = if obstacles.is_empty() {
            (rng.random_range(0.3..0.7), rng.random_range(-0.3..0.3))
        } else {
            (rng.random_range(0.1..0.9), rng.random_range(-1.0..1.0))
        };
        let radius = rng.random_range(0.15..0.4);
        // `along` of the way from the start to the goal, `aside` to its left.
        let (ux, uy) = (-start[0] / distance, -start[1] / distance);
        let centre =
            [start[0] + along * distance * ux - aside * uy, start[1] + along * distance * uy + aside * ux];
        let far = |p: [f64; 2]| (p[0] - centre[0]).hypot(p[1] - centre[1]) >= radius + 0.2;
        if far(start) && far([0.0, 0.0]) {
            obstacles.push(Obstacle { x_m: centre[0], y_m: centre[1], radius_m: radius, gain: 40.0 });
        }
    }
    let mut s = base.clone();
    s.description = format!("montecarlo seed {seed} #{index}");
    s.goal = Pose { x_m: 0.0, y_m: 0.0, theta_rad: 0.0 };
    s.initial =
        InitialState { x_m: start[0], y_m: start[1], theta_rad: heading, v_mps: 0.0, omega_radps: 0.0 };
    s.obstacles = obstacles;
    // The motors' limit, which the safe mode plans with and the plant's own brake uses.
    let limit = rng.random_range(0.2..1.0);
    s.actuator.torque_limit_nm = limit;
    s.safe.torque_limit_nm = limit;
    s.plant.brake_torque_nm = limit;
    s
}

/// One (scenario, controller): a CSV row.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Outcome {
    pub index: u64,
    pub controller: String,
    pub start_x: f64,
    pub start_y: f64,
    pub start_theta: f64,
    pub obstacles: usize,
    pub torque_limit_nm: f64,
    pub parked: bool,
    pub final_rho: f64,
    /// Least distance from the robot's centre to an obstacle boundary [m]; negative inside.
    pub min_clearance_m: f64,
    pub penetration_m: f64,
    /// The robot came closer to a boundary than the `safe` mode's margin (`safe.margin_m`).
    pub entered_margin: bool,
    pub stuck: bool,
    pub t_5cm_s: Option<f64>,
    /// Largest commanded wheel torque [N m].
    pub peak_torque_nm: f64,
    /// Ticks whose command the motors clipped to their limit.
    pub clipped_ticks: usize,
    /// `safe`: ticks the backup limited the command, and ticks not even braking passed the check.
    pub backup_ticks: usize,
    pub infeasible_ticks: usize,
    /// This run's median and 99th percentile of the per-step compute time [ns].
    pub step_p50_ns: u32,
    pub step_p99_ns: u32,
}

/// The metrics of one run.
pub fn outcome(
    s: &Scenario,
    kind: ControllerKind,
    index: u64,
    records: &[Record],
    step_ns: &[u32],
) -> Outcome {
    let last = records.last().expect("a run has ticks");
    let min_clearance = records.iter().map(|r| r.clearance).fold(f64::INFINITY, f64::min);
    let limit = s.actuator.torque_limit_nm;
    let mut sorted = step_ns.to_vec();
    sorted.sort_unstable();
    Outcome {
        index,
        controller: kind.name().to_string(),
        start_x: s.initial.x_m,
        start_y: s.initial.y_m,
        start_theta: s.initial.theta_rad,
        obstacles: s.obstacles.len(),
        torque_limit_nm: limit,
        parked: last.rho < PARKED_M,
        final_rho: last.rho,
        min_clearance_m: min_clearance,
        penetration_m: (-min_clearance).max(0.0),
        entered_margin: min_clearance < s.safe.margin_m - 1e-6,
        stuck: stuck(records, s.timing.control_rate_hz),
        t_5cm_s: records.iter().find(|r| r.rho < PARKED_M).map(|r| r.t),
        peak_torque_nm: records.iter().map(|r| r.tau_l.abs().max(r.tau_r.abs())).fold(0.0, f64::max),
        clipped_ticks: records.iter().filter(|r| r.applied_l != r.tau_l || r.applied_r != r.tau_r).count(),
        backup_ticks: records.iter().filter(|r| r.region == ActiveRegion::Backup.name()).count(),
        infeasible_ticks: records.iter().filter(|r| r.backup_infeasible).count(),
        step_p50_ns: sorted[sorted.len() / 2],
        step_p99_ns: sorted[(sorted.len() * 99 / 100).min(sorted.len() - 1)],
    }
}

/// Stuck: some window of [`STUCK_FOR_S`] in which the position stays within [`STUCK_WITHIN_M`]
/// of where it began while the robot is farther than [`PARKED_M`] from the goal. Position, not
/// velocity: at a boundary `v` flips sign from tick to tick while the robot stays put.
pub fn stuck(records: &[Record], rate_hz: f64) -> bool {
    let window = (STUCK_FOR_S * rate_hz).round() as usize;
    // Every tick starts a window; a moving robot leaves it within a few ticks.
    (0..records.len().saturating_sub(window)).any(|i| {
        let (x0, y0) = (records[i].x, records[i].y);
        records[i..=i + window]
            .iter()
            .all(|r| r.rho > PARKED_M && (r.x - x0).hypot(r.y - y0) <= STUCK_WITHIN_M)
    })
}

/// The controllers of `outcomes`, in the order they first appear.
pub fn controllers(outcomes: &[Outcome]) -> Vec<&str> {
    let mut names: Vec<&str> = Vec::new();
    for o in outcomes {
        if !names.contains(&o.controller.as_str()) {
            names.push(&o.controller);
        }
    }
    names
}

/// Runs scenarios `0..n` with every controller, in parallel on all cores.
pub fn run(base: &Scenario, seed: u64, n: u64, controllers: &[ControllerKind]) -> Vec<Outcome> {
    let mut jobs: Vec<(u64, ControllerKind)> =
        (0..n).flat_map(|i| controllers.iter().map(move |&k| (i, k))).collect();
    jobs.sort_by_key(|&(i, k)| (i, k.name()));
    jobs.par_iter()
        .map(|&(i, kind)| {
            let s = draw(base, seed, i);
            let (records, step_ns) = simulate_timed(&s, kind, DURATION_S);
            outcome(&s, kind, i, &records, &step_ns)
        })
        .collect()
}
