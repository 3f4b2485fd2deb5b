//! The Monte Carlo with moving bodies (`docs/bodies.md`): cells of one behaviour and one
//! declared speed, each run a scenario of the static family ([`super::draw`]) with 1 to 5
//! people added, run by the `safe` mode and once more without the people (the baseline time to
//! park). Contacts are split by fault: with the robot moving (at fault) or at rest (passive).

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use scenario::{BodyClass, ControllerKind, Motion, Scenario, SimulatedBody};
use serde::Serialize;

use super::{DURATION_S, PARKED_M, draw, stuck};
use crate::crowd::{Crowd, Sight};
use crate::offline::simulate_with;

/// How a cell's bodies move. The names are declared here once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Behaviour {
    /// Standing on the way (declared as fast as the cell's speed all the same).
    Standing,
    /// Across the robot's way and on, at a random point of it.
    Crossing,
    /// In a straight line through the middle of the way.
    Straight,
    /// Round four random points near the way.
    Waypoints,
    /// A bounded random walk.
    RandomWalk,
    /// Towards where the robot would come to rest if it braked now.
    Pursuer,
}

impl Behaviour {
    pub const ALL: [Behaviour; 6] =
        [Self::Standing, Self::Crossing, Self::Straight, Self::Waypoints, Self::RandomWalk, Self::Pursuer];

    pub fn name(self) -> &'static str {
        match self {
            Self::Standing => "standing",
            Self::Crossing => "crossing",
            Self::Straight => "straight",
            Self::Waypoints => "waypoints",
            Self::RandomWalk => "random-walk",
            Self::Pursuer => "pursuer",
        }
    }
}

/// One cell of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct Cell {
    pub behaviour: Behaviour,
    /// The declared speed of the people, which the scripts keep [m/s] ...
    pub speed_mps: f64,
    /// ... times this (above 1: the cell that breaks the assumption).
    pub scale: f64,
    pub sight: Sight,
    /// The noise's standard deviation and bound [m].
    pub noise_m: (f64, f64),
}

impl Cell {
    pub fn name(&self) -> String {
        let mut name = format!("{} V={}", self.behaviour.name(), self.speed_mps);
        let s = &self.sight;
        if s.latency_ticks > 0 {
            name += &format!(" latency={}ticks", s.latency_ticks);
        }
        if s.drop_share > 0.0 {
            name += &format!(" drops={}%", 100.0 * s.drop_share);
        }
        if let Some(&(_, from, to)) = s.occlusions.first() {
            name += &format!(" occluded={:.1}s", to - from);
        }
        if self.noise_m != DEFAULT_NOISE_M {
            name += &format!(" noise={}mm", 1e3 * self.noise_m.0);
        }
        if self.scale != 1.0 {
            name += &format!(" true speed x{}", self.scale);
        }
        name
    }

    /// Within the filter's assumptions: every body keeps its declared speed.
    pub fn within_assumptions(&self) -> bool {
        self.scale <= 1.0
    }
}

/// The bodies' noise by default: 0.5 mm sigma, bounded at 2 mm.
pub const DEFAULT_NOISE_M: (f64, f64) = (0.0005, 0.002);

/// The table: every behaviour at 0.25, 0.5, 1 and 1.6 m/s; crossing people at 1 m/s seen with
/// 20 ms of latency, 1% of frames lost, a 100 ms and a 3 s occlusion, and 2 mm of noise; and
/// cells whose people move faster than declared (1.2 times: a pursuer and crossing people at 1
/// m/s; 3 times: crossing people declared at 0.5 m/s).
pub fn cells() -> Vec<Cell> {
    let cell = |behaviour, speed_mps| Cell {
        behaviour,
        speed_mps,
        scale: 1.0,
        sight: Sight::default(),
        noise_m: DEFAULT_NOISE_M,
    };
    let mut cells: Vec<Cell> =
        Behaviour::ALL.into_iter().flat_map(|b| [0.25, 0.5, 1.0, 1.6].map(|v| cell(b, v))).collect();
    let crossing = cell(Behaviour::Crossing, 1.0);
    let seen = |sight: Sight| Cell { sight, ..crossing.clone() };
    cells.push(seen(Sight { latency_ticks: 7, ..Sight::default() }));
    cells.push(seen(Sight { drop_share: 0.01, ..Sight::default() }));
    cells.push(seen(Sight { occlusions: vec![(0, 1.0, 1.1)], ..Sight::default() }));
    cells.push(seen(Sight { occlusions: vec![(0, 1.0, 4.0)], ..Sight::default() }));
    cells.push(Cell { noise_m: (0.002, 0.008), ..crossing.clone() });
    // Faster than declared: what carries the guarantee is the declaration.
    cells.push(Cell { scale: 1.2, ..cell(Behaviour::Pursuer, 1.0) });
    cells.push(Cell { scale: 1.2, ..crossing.clone() });
    cells.push(Cell { scale: 3.0, ..cell(Behaviour::Crossing, 0.5) });
    cells
}

/// Run `index` of `cell`: the static family's scenario `index`, 1 to 5 people of the cell's
/// behaviour, none starting within 1 m of the robot's start or the goal.
pub fn draw_cell(base: &Scenario, seed: u64, cell: &Cell, index: u64) -> Scenario {
    let mut s = draw(base, seed, index);
    let mut rng = StdRng::seed_from_u64(seed ^ index.wrapping_mul(0xD1B5_4A32_D192_ED03) ^ 0x20);
    let start = [s.initial.x_m, s.initial.y_m];
    let (speed, count) = (cell.speed_mps, rng.random_range(1..=5));
    s.bodies.person.max_speed_mps = speed;
    (s.bodies.noise_sigma_m, s.bodies.position_error_m) = cell.noise_m;
    s.bodies.volume = scenario::CaptureVolume {
        x_min_m: -6.0,
        x_max_m: 6.0,
        y_min_m: -6.0,
        y_max_m: 6.0,
        ..s.bodies.volume
    };
    let clear = s.bodies.person.radius_m + s.bodies.person.margin_m + 1.0;
    let far = |p: [f64; 2]| p[0].hypot(p[1]) > clear && (p[0] - start[0]).hypot(p[1] - start[1]) > clear;
    // Along the way from the start to the goal (the origin) at `f`, `aside` to its left.
    let way = |f: f64, aside: f64| {
        let d = start[0].hypot(start[1]);
        let (ux, uy) = (-start[0] / d, -start[1] / d);
        [start[0] * (1.0 - f) - aside * uy, start[1] * (1.0 - f) + aside * ux]
    };
    while s.bodies.simulated.len() < count {
        let motion = match cell.behaviour {
            Behaviour::Standing => {
                let on_way = way(rng.random_range(0.3..0.7), rng.random_range(-0.3..0.3));
                // A way too short to stand on that far from both ends: beside its middle.
                let at = if far(on_way) { on_way } else { way(0.5, clear + 0.1) };
                Motion::Waypoints { points_m: vec![at], speed_mps: 0.0, cyclic: false }
            }
            Behaviour::Crossing => {
                let (f, side) = (rng.random_range(0.2..0.8), if rng.random_bool(0.5) { 1.0 } else { -1.0 });
                let points_m = vec![way(f, side * rng.random_range(1.5..4.0)), way(f, -side * 5.0)];
                Motion::Waypoints { points_m, speed_mps: speed, cyclic: false }
            }
            Behaviour::Straight => {
                let (a, through) = (rng.random_range(-3.2..3.2f64), way(0.5, rng.random_range(-1.0..1.0)));
                let from = [through[0] + 3.0 * a.cos(), through[1] + 3.0 * a.sin()];
                let d = (through[0] - from[0]).hypot(through[1] - from[1]);
                let velocity_mps = [speed * (through[0] - from[0]) / d, speed * (through[1] - from[1]) / d];
                Motion::ConstantVelocity { start_m: from, velocity_mps }
            }
            Behaviour::Waypoints => {
                let mut point = || way(rng.random_range(-0.2..1.2), rng.random_range(-2.0..2.0));
                let points_m = vec![point(), point(), point(), point()];
                Motion::Waypoints { points_m, speed_mps: speed, cyclic: true }
            }
            Behaviour::RandomWalk => Motion::RandomWalk {
                start_m: way(rng.random_range(0.0..1.0), rng.random_range(-2.5..2.5)),
                speed_mps: speed,
                max_turn_radps: 1.0,
                change_s: 1.0,
                seed: rng.random(),
            },
            Behaviour::Pursuer => {
                let a = rng.random_range(-3.2..3.2f64);
                let r = rng.random_range(2.5..4.0);
                Motion::Pursuer {
                    start_m: [start[0] + r * a.cos(), start[1] + r * a.sin()],
                    speed_mps: speed,
                }
            }
        };
        if far(crate::crowd::Script::new(&motion, 1.0).position()) {
            s.bodies.simulated.push(SimulatedBody { class: BodyClass::Person, motion });
        }
    }
    s.description = format!("{} with {count} people ({})", s.description, cell.name());
    s
}

/// One run: a CSV row.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CrowdOutcome {
    pub cell: String,
    pub index: u64,
    pub people: usize,
    /// The robot touched a person while moving / at rest / came within the class's margin of
    /// one while moving.
    pub at_fault: bool,
    pub passive: bool,
    pub in_margin_moving: bool,
    pub min_gap_moving_m: f64,
    pub first_at_fault_s: Option<f64>,
    pub parked: bool,
    pub t_park_s: Option<f64>,
    /// The same scenario without the people.
    pub baseline_t_park_s: Option<f64>,
    /// Not parked and stuck (`super::stuck`): frozen by the people or the filter.
    pub frozen: bool,
    /// Ticks at which not even braking passed the check (the brake was sent).
    pub brake_fallback_ticks: usize,
    pub breaches: u64,
    pub lost: u64,
    pub step_p99_ns: u32,
}

/// Runs `0..n` of every cell, in parallel on all cores.
pub fn run(base: &Scenario, seed: u64, n: u64, cells: &[Cell]) -> Vec<CrowdOutcome> {
    let jobs: Vec<(usize, u64)> = (0..cells.len()).flat_map(|c| (0..n).map(move |i| (c, i))).collect();
    jobs.par_iter().map(|&(c, i)| run_one(base, seed, &cells[c], i)).collect()
}

fn run_one(base: &Scenario, seed: u64, cell: &Cell, index: u64) -> CrowdOutcome {
    let s = draw_cell(base, seed, cell, index);
    let kind = ControllerKind::Safe;
    let mut crowd = Crowd::new(&s, seed ^ index, cell.sight.clone(), cell.scale).expect("people");
    let (records, step_ns) = simulate_with(&s, kind, DURATION_S, Some(&mut crowd));
    let mut alone = s.clone();
    alone.bodies.simulated.clear();
    let (baseline, _) = simulate_with(&alone, kind, DURATION_S, None);
    let t_park = |r: &[crate::offline::Record]| r.iter().find(|r| r.rho < PARKED_M).map(|r| r.t);
    let last = records.last().expect("a run has ticks");
    let parked = last.rho < PARKED_M;
    let mut sorted = step_ns;
    sorted.sort_unstable();
    let t = &crowd.tally;
    CrowdOutcome {
        cell: cell.name(),
        index,
        people: s.bodies.simulated.len(),
        at_fault: t.at_fault > 0,
        passive: t.passive > 0,
        in_margin_moving: t.in_margin_moving > 0,
        min_gap_moving_m: t.min_gap_moving_m,
        first_at_fault_s: t.first_at_fault_s,
        parked,
        t_park_s: t_park(&records),
        baseline_t_park_s: t_park(&baseline),
        frozen: !parked && stuck(&records, s.timing.control_rate_hz),
        brake_fallback_ticks: records.iter().filter(|r| r.backup_infeasible).count(),
        breaches: crowd.tracker.counts.breaches,
        lost: crowd.tracker.counts.lost,
        step_p99_ns: sorted[(sorted.len() * 99 / 100).min(sorted.len() - 1)],
    }
}
