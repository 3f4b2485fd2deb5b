//! Simulated moving bodies (`docs/bodies.md`): the scripts that move them, their measurement as
//! the bridge makes it (bounded noise, latency, dropped frames, occlusions), and the contacts a
//! run had, split by fault: with the robot moving (at fault) or at rest (passive).

use std::collections::VecDeque;

use controller::Controller;
use controller::model::State;
use controller::safe::backup::BrakeArc;
use controller::safe::bodies::{Reach, Rest};
use controller::safe::filter::ROUNDING_M;
use controller::safe::tracker::Tracker;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};
use scenario::{CaptureVolume, ClassLimits, MAX_BODIES, Motion, Scenario, SimulatedBody};

/// One body moving on its script.
#[derive(Debug, Clone)]
pub struct Script {
    motion: Motion,
    /// The script's speeds times this (1 in a scenario; the Monte Carlo's cell that breaks the
    /// declared speed on purpose sets more).
    scale: f64,
    p: [f64; 2],
    heading: f64,
    turn: f64,
    until_change: f64,
    waypoint: usize,
    rng: StdRng,
}

impl Script {
    pub fn new(motion: &Motion, scale: f64) -> Self {
        let (p, seed) = match motion {
            Motion::ConstantVelocity { start_m, .. } | Motion::Pursuer { start_m, .. } => (*start_m, 0),
            Motion::Waypoints { points_m, .. } => (points_m[0], 0),
            Motion::RandomWalk { start_m, seed, .. } => (*start_m, *seed),
        };
        Self {
            motion: motion.clone(),
            scale,
            p,
            heading: 0.0,
            turn: 0.0,
            until_change: 0.0,
            waypoint: 0,
            rng: StdRng::seed_from_u64(seed),
        }
    }

    pub fn position(&self) -> [f64; 2] {
        self.p
    }

    /// Moves the body over `h` seconds; a pursuer heads for `target`.
    pub fn advance(&mut self, h: f64, target: [f64; 2], volume: &CaptureVolume) {
        let towards = |p: &mut [f64; 2], q: [f64; 2], step: f64| -> bool {
            let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
            let d = dx.hypot(dy);
            if d <= step {
                *p = q;
                return true;
            }
            *p = [p[0] + step * dx / d, p[1] + step * dy / d];
            false
        };
        match &self.motion {
            Motion::ConstantVelocity { velocity_mps: [vx, vy], .. } => {
                self.p = [self.p[0] + self.scale * vx * h, self.p[1] + self.scale * vy * h];
            }
            Motion::Waypoints { points_m, speed_mps, cyclic } => {
                if self.waypoint < points_m.len()
                    && towards(&mut self.p, points_m[self.waypoint], self.scale * speed_mps * h)
                {
                    self.waypoint += 1;
                    if *cyclic && self.waypoint == points_m.len() {
                        self.waypoint = 0;
                    }
                }
            }
            Motion::RandomWalk { speed_mps, max_turn_radps, change_s, .. } => {
                self.until_change -= h;
                if self.until_change <= 0.0 {
                    self.until_change += change_s;
                    self.turn = self.rng.random_range(-1.0..=1.0) * max_turn_radps;
                }
                if !volume.contains(self.p) {
                    // Back towards the middle of the volume.
                    let mid =
                        [0.5 * (volume.x_min_m + volume.x_max_m), 0.5 * (volume.y_min_m + volume.y_max_m)];
                    self.heading = (mid[1] - self.p[1]).atan2(mid[0] - self.p[0]);
                }
                self.heading += self.turn * h;
                let step = self.scale * speed_mps * h;
                self.p = [self.p[0] + step * self.heading.cos(), self.p[1] + step * self.heading.sin()];
            }
            Motion::Pursuer { speed_mps, .. } => {
                towards(&mut self.p, target, self.scale * speed_mps * h);
            }
        }
    }
}

/// How the bodies are seen: what the Monte Carlo varies beyond the scenario's noise.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Sight {
    /// Whole control ticks between a body's capture and its arrival at the filter.
    pub latency_ticks: u32,
    /// Share of frames lost, independently per body and frame.
    pub drop_share: f64,
    /// Windows `[from, to)` [s] in which one body is not seen at all: `(body, from, to)`.
    pub occlusions: Vec<(usize, f64, f64)>,
}

/// What happened between the robot and the bodies, over the fine substeps of a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tally {
    /// Substeps with the robot inside a body's disc (class radius) while moving: at fault.
    pub at_fault: u64,
    /// Substeps in contact with the robot at rest: passive.
    pub passive: u64,
    /// Substeps within a class's margin of a body while moving.
    pub in_margin_moving: u64,
    /// Least gap to a disc's boundary while moving, and at any time [m].
    pub min_gap_moving_m: f64,
    pub min_gap_m: f64,
    pub first_at_fault_s: Option<f64>,
}

/// The simulated bodies of a run, the bridge's view of them and the filter's tracker.
#[derive(Debug, Clone)]
pub struct Crowd {
    scripts: Vec<(Script, ClassLimits)>,
    pub tracker: Tracker,
    sight: Sight,
    noise: Normal<f64>,
    bound: f64,
    rng: StdRng,
    /// Truths by capture time, for the latency.
    past: VecDeque<(u64, [[f64; 2]; MAX_BODIES])>,
    volume: CaptureVolume,
    rest: Rest,
    robot: scenario::Robot,
    limit: f64,
    hold: f64,
    t: f64,
    pub tally: Tally,
}

impl Crowd {
    /// The scenario's simulated bodies (none: no crowd), with `sight` and speeds times `scale`.
    pub fn new(s: &Scenario, seed: u64, sight: Sight, scale: f64) -> Option<Self> {
        let bodies: &[SimulatedBody] = &s.bodies.simulated;
        if bodies.is_empty() {
            return None;
        }
        let classes: Vec<_> = bodies.iter().map(|b| b.class).collect();
        let b = &s.bodies;
        Some(Self {
            scripts: bodies.iter().map(|x| (Script::new(&x.motion, scale), *b.limits(x.class))).collect(),
            tracker: Tracker::new(s, &classes),
            sight,
            noise: Normal::new(0.0, b.noise_sigma_m).expect("validated: finite, >= 0"),
            bound: b.position_error_m,
            rng: StdRng::seed_from_u64(seed),
            past: VecDeque::new(),
            volume: b.volume,
            rest: Rest {
                speed: b.rest_speed_mps,
                axle: s.robot.axle_length_m,
                period: 1.0 / s.timing.control_rate_hz,
            },
            robot: s.robot,
            limit: s.safe.torque_limit_nm.min(s.actuator.torque_limit_nm),
            hold: s.safe.hold_s(s.timing.control_rate_hz),
            t: 0.0,
            tally: Tally {
                at_fault: 0,
                passive: 0,
                in_margin_moving: 0,
                min_gap_moving_m: f64::INFINITY,
                min_gap_m: f64::INFINITY,
                first_at_fault_s: None,
            },
        })
    }

    /// A position error inside the bound: the Gaussian noise truncated (drawn again past it), so
    /// that the bound the filter grows each disc by is true.
    fn error(&mut self) -> [f64; 2] {
        loop {
            let e = [self.noise.sample(&mut self.rng), self.noise.sample(&mut self.rng)];
            if e[0].hypot(e[1]) <= self.bound {
                return e;
            }
        }
    }

    /// At the control tick `t_ns`: the bodies captured `latency_ticks` ago reach the tracker
    /// (unless dropped or occluded), and the controller gets the reachable discs.
    pub fn perceive(&mut self, t_ns: u64, controller: &mut Controller) {
        let mut truth = [[0.0; 2]; MAX_BODIES];
        for (slot, (script, _)) in truth.iter_mut().zip(&self.scripts) {
            *slot = script.position();
        }
        self.past.push_back((t_ns, truth));
        if self.past.len() > self.sight.latency_ticks as usize {
            let (captured_ns, truth) = self.past.pop_front().expect("not empty");
            let at = captured_ns as f64 * 1e-9;
            for (i, p) in truth.iter().enumerate().take(self.scripts.len()) {
                let occluded =
                    self.sight.occlusions.iter().any(|&(b, from, to)| b == i && (from..to).contains(&at));
                if occluded || self.rng.random_bool(self.sight.drop_share) {
                    continue;
                }
                let e = self.error();
                self.tracker.observe(i, [p[0] + e[0], p[1] + e[1]], captured_ns, t_ns);
            }
        }
        let mut reaches =
            [Reach { centre: [0.0; 2], radius: 0.0, speed: 0.0, extra_margin: 0.0, new: false }; MAX_BODIES];
        let (n, breach) = self.tracker.reaches(t_ns, &mut reaches);
        controller.set_bodies(&reaches[..n], breach);
    }

    /// Moves the bodies over a substep `h` that brought the robot to `robot`, and counts the
    /// contacts.
    pub fn advance(&mut self, h: f64, robot: &State) {
        self.t += h;
        let target = BrakeArc::new(&self.robot, robot, self.limit, self.hold).end();
        let moving = !self.rest.at_rest(robot.v, robot.omega);
        let t = &mut self.tally;
        for (script, limits) in &mut self.scripts {
            script.advance(h, target, &self.volume);
            let p = script.position();
            let gap = (robot.x - p[0]).hypot(robot.y - p[1]) - limits.radius_m;
            t.min_gap_m = t.min_gap_m.min(gap);
            if moving {
                t.min_gap_moving_m = t.min_gap_moving_m.min(gap);
                t.in_margin_moving += u64::from(gap < limits.margin_m - ROUNDING_M);
            }
            if gap < 0.0 {
                if moving {
                    t.at_fault += 1;
                    t.first_at_fault_s.get_or_insert(self.t);
                } else {
                    t.passive += 1;
                }
            }
        }
    }
}
