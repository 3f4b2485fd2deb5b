//! The filter: accept the nominal torques only if holding them for one control period and then
//! braking keeps the robot out of every obstacle; otherwise the largest verified blend of nominal
//! and braking torques (gatekeeper, Agrawal, Chen and Panagou, T-RO 2024; the backup set of Chen,
//! Jankovic, Santillo and Ames, CDC 2021).
//!
//! Why braking is always a verified candidate: the brake held for a period from `x_k` and then
//! the brake from `x_{k+1}` is the brake's own sampled path from `x_k`, which the previous step
//! verified as the backup of the command it accepted. By induction every accepted command keeps
//! a verified way to stop, so the robot never enters the margin (under the model's assumptions,
//! `docs/safety.md`). The blend of two torques inside the box stays inside it.

use scenario::{MAX_BODIES, MAX_OBSTACLES};

use crate::model::{State, rigid_body, rk4};
use crate::safe::backup::{BrakeArc, brake_torques};
use crate::safe::bodies::{Reach, Rest};
use crate::transform::{Torques, accelerations_from_torques, torques_from_accelerations};

/// Allowance for rounding in the comparison with the required clearance [m].
pub const ROUNDING_M: f64 = 1e-9;

/// How far a path with `|p''| <= |v_dot| + |v| |omega|` leaves its chord over a step `h`.
fn chord_gap(h: f64, v_dot: f64, v: f64, omega: f64) -> f64 {
    h * h / 8.0 * (v_dot.abs() + v * omega)
}

/// An obstacle as the filter sees it: a disc the robot's centre must stay out of.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Disc {
    pub centre: [f64; 2],
    pub radius: f64,
}

impl Disc {
    /// Distance from `p` to the boundary; negative inside.
    pub fn clearance(&self, p: [f64; 2]) -> f64 {
        (p[0] - self.centre[0]).hypot(p[1] - self.centre[1]) - self.radius
    }

    /// The least clearance of the segment `a -> b`, and where along it (0 to 1) it is reached.
    pub fn segment_clearance(&self, a: [f64; 2], b: [f64; 2]) -> (f64, f64) {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len2 = dx * dx + dy * dy;
        let (cx, cy) = (self.centre[0] - a[0], self.centre[1] - a[1]);
        let t = if len2 > 0.0 { ((cx * dx + cy * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
        ((cx - t * dx).hypot(cy - t * dy) - self.radius, t)
    }
}

/// What bounds a clearance.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Nearest {
    Obstacle(usize),
    Body(usize),
}

/// The check of one candidate: the hold, then the brake to rest.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// A lower bound of the clearance over the hold and the braking paths after it [m]; from a
    /// body, less its extra margin.
    pub clearance: f64,
    /// What bounds it.
    pub nearest: Option<Nearest>,
    /// The least clearance from the obstacles alone, and from the bodies alone (less their
    /// extra margins) [m]; infinite with none.
    pub obstacles_clearance: f64,
    pub bodies_clearance: f64,
    /// The candidate speeds the robot up past `safe.max_speed_mps`: the speed others assume of
    /// it is a limit the filter enforces.
    pub too_fast: bool,
    pub end_of_period: State,
}

impl Prediction {
    /// The obstacle that bounds the clearance, if one does.
    pub fn obstacle(&self) -> Option<usize> {
        match self.nearest {
            Some(Nearest::Obstacle(i)) => Some(i),
            _ => None,
        }
    }
}

/// What the filter made of the nominal torques.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Filtered {
    pub torques: Torques,
    /// Share of the nominal torques in the command: 1 when accepted, 0 when braking.
    pub blend: f64,
    /// The check of the command sent.
    pub prediction: Prediction,
    /// The obstacle that made the nominal fail, if it did.
    pub limited_by: Option<usize>,
    /// Not even braking passes the check (the state was already beyond what the previous command
    /// guaranteed: a disturbance or a start in motion, a body that came closer than it may);
    /// the brake is sent anyway.
    pub infeasible: bool,
    /// A body first seen this step is in the way of the robot's brake.
    pub appeared_close: bool,
}

#[derive(Debug, Clone)]
pub struct Filter {
    robot: scenario::Robot,
    discs: [Disc; MAX_OBSTACLES],
    n_discs: usize,
    /// Per-wheel torque limit the filter plans with [N m].
    pub limit: f64,
    period: f64,
    /// The longest a command is held [s]: the period plus the allowance after which the plant
    /// brakes on its own (the command's `valid_until`).
    hold: f64,
    margin: f64,
    substeps: u32,
    bisections: u32,
    max_speed: f64,
    rest: Rest,
    reaches: [Reach; MAX_BODIES],
    n_reaches: usize,
}

impl Filter {
    pub fn new(scenario: &scenario::Scenario) -> Self {
        let mut discs = [Disc::default(); MAX_OBSTACLES];
        for (d, o) in discs.iter_mut().zip(&scenario.obstacles) {
            *d = Disc { centre: [o.x_m, o.y_m], radius: o.radius_m };
        }
        let s = &scenario.safe;
        Self {
            robot: scenario.robot,
            discs,
            n_discs: scenario.obstacles.len(),
            limit: s.torque_limit_nm.min(scenario.actuator.torque_limit_nm),
            period: 1.0 / scenario.timing.control_rate_hz,
            hold: scenario.safe.hold_s(scenario.timing.control_rate_hz),
            margin: s.margin_m,
            substeps: s.held_substeps,
            bisections: s.blend_bisections,
            max_speed: s.max_speed_mps,
            rest: Rest {
                speed: scenario.bodies.rest_speed_mps,
                axle: scenario.robot.axle_length_m,
                period: 1.0 / scenario.timing.control_rate_hz,
            },
            reaches: [Reach { centre: [0.0; 2], radius: 0.0, speed: 0.0, extra_margin: 0.0, new: false };
                MAX_BODIES],
            n_reaches: 0,
        }
    }

    /// The bodies the next steps keep clear of (at most [`MAX_BODIES`]; the rest are ignored,
    /// which the tracker that fills them never asks for).
    pub fn set_bodies(&mut self, reaches: &[Reach]) {
        self.n_reaches = reaches.len().min(MAX_BODIES);
        self.reaches[..self.n_reaches].copy_from_slice(&reaches[..self.n_reaches]);
    }

    pub fn bodies(&self) -> &[Reach] {
        &self.reaches[..self.n_reaches]
    }

    pub fn discs(&self) -> &[Disc] {
        &self.discs[..self.n_discs]
    }

    /// Least clearance of the segment `a -> b` ending `tau_b` after the pose's capture, and
    /// what sets it. Bodies count unless the robot rests at both ends of a brake (`moving`
    /// false): under a held torque the speeds are linear in time, so it rests all along.
    fn segment_clearance(&self, a: &State, b: &State, tau_b: f64, moving: bool) -> Lowest {
        let (pa, pb) = ([a.x, a.y], [b.x, b.y]);
        let obstacles = self
            .discs()
            .iter()
            .enumerate()
            .map(|(i, d)| (d.segment_clearance(pa, pb).0, Nearest::Obstacle(i)));
        // The disc at the segment's end contains it at every earlier time.
        let bodies = self.bodies().iter().enumerate().filter(|_| moving).map(|(i, r)| {
            let d = Disc { centre: r.centre, radius: r.grown(tau_b) + r.extra_margin };
            (d.segment_clearance(pa, pb).0, Nearest::Body(i))
        });
        Lowest::of(obstacles.chain(bodies))
    }

    /// Holds `torques` from `s` for the period and on to the end of the hold (RK4 substeps), and
    /// brakes to rest from every substep node: from the end of the period is where the next step's
    /// brake starts, from the end of the hold where the plant's own brake starts if no command
    /// follows, and from the nodes between where a late pose, a STOP or the watchdog start it.
    ///
    /// Over a substep of length `h` the path leaves the chord between its nodes by at most
    /// `h^2 / 8 max|p''|`, with `|p''| <= |v_dot| + |v| |omega|`; the chords' clearance minus that
    /// bounds the clearance over the whole hold.
    ///
    /// Against a body each node is checked at its own time: a segment against the disc grown
    /// to its end, a brake's arc against the disc grown until the brake has the robot at rest.
    /// `braking`: the candidate is the brake, and where it has the robot at rest no body
    /// counts (a contact there is passive); every other candidate keeps clear of them at
    /// every node, slow or not.
    pub fn predict(&self, s: &State, torques: Torques, braking: bool) -> Prediction {
        let (v_dot, _) = accelerations_from_torques(&self.robot, torques);
        let f = rigid_body(&self.robot, torques);
        let mut lowest = Lowest::NONE;
        let moving = |a: &State| !braking || !self.rest.at_rest(a.v, a.omega);
        let mut too_fast = false;
        let mut tau = 0.0;
        let mut state = *s;
        let mut end_of_period = *s;
        let extension = self.hold - self.period;
        let more = (self.substeps as f64 * extension / self.period).ceil() as u32;
        for (part, (duration, n)) in [(self.period, self.substeps), (extension, more)].into_iter().enumerate()
        {
            if n == 0 {
                continue;
            }
            let h = duration / n as f64;
            // |v| and |omega| are linear in time under a held torque: largest at a node.
            let (mut fastest, mut fastest_turn) = (state.v.abs(), state.omega.abs());
            let mut chords = Lowest::NONE;
            for _ in 0..n {
                let next = rk4(&state, h, &f);
                tau += h;
                chords
                    .merge(self.segment_clearance(&state, &next, tau, moving(&state) || moving(&next)), 0.0);
                too_fast |= next.v.abs() > self.max_speed && next.v.abs() > s.v.abs();
                fastest = fastest.max(next.v.abs());
                fastest_turn = fastest_turn.max(next.omega.abs());
                state = next;
                // A brake may start at any node: the next pose captured late, a STOP, the
                // plant's watchdog.
                lowest.merge(self.brake_clearance(&state, h, tau, moving(&state), lowest.clearance), 0.0);
            }
            lowest.merge(chords, chord_gap(h, v_dot, fastest, fastest_turn));
            if part == 0 {
                end_of_period = state;
            }
        }
        Prediction {
            clearance: lowest.clearance,
            nearest: lowest.nearest,
            obstacles_clearance: lowest.obstacles,
            bodies_clearance: lowest.bodies,
            too_fast,
            end_of_period,
        }
    }

    /// The clearance of the brake's arc from `s`. The arc is exact; the next step's check of
    /// braking from here sees it through chords of length `h`, so it gives up twice their gap:
    /// what is verified now, passes then.
    ///
    /// A body's disc is grown to `tau` (the node's time after the pose's capture) plus the
    /// brake's time to rest: it holds every time the robot is on the arc. `moving`: bodies
    /// count.
    ///
    /// `lowest`: the least clearance the candidate's check has found so far. A body whose
    /// clearance is certainly above it and above what a body must keep changes neither the
    /// check's least clearance (nor what sets it) nor whether the bodies' is kept: its exact
    /// distance to the arc (the costly part) is not computed. The arc lies within its length of
    /// its start, so the distance from the start less that length bounds it from below.
    fn brake_clearance(&self, s: &State, h: f64, tau: f64, moving: bool, lowest: f64) -> Lowest {
        let arc = BrakeArc::new(&self.robot, s, self.limit, self.hold);
        let brake = brake_torques(&self.robot, s.v, s.omega, self.limit, self.hold);
        let (brake_v_dot, _) = accelerations_from_torques(&self.robot, brake);
        let allowance = 2.0 * chord_gap(h, brake_v_dot, s.v.abs(), s.omega.abs());
        let mut out = Lowest::of(
            self.discs()
                .iter()
                .enumerate()
                .map(|(i, d)| (arc.distance_to(d.centre) - d.radius - allowance, Nearest::Obstacle(i))),
        );
        let checked = if moving { self.bodies() } else { &[] };
        if checked.is_empty() {
            // The time to rest only where a body needs it: no cost without bodies.
            return out;
        }
        let at_rest = tau + self.rest.time_to_rest(&self.robot, s.v, s.omega, self.limit, self.hold);
        // Rounding in the bound stays far below this.
        let matters = lowest.min(out.clearance).max(self.keeps()) + ROUNDING_M;
        let bodies = checked.iter().enumerate().filter_map(|(i, r)| {
            let from_start = (s.x - r.centre[0]).hypot(s.y - r.centre[1]) - arc.length();
            let certainly_above = from_start - r.grown(at_rest) - r.extra_margin - allowance > matters;
            (!certainly_above).then(|| {
                (arc.distance_to(r.centre) - r.grown(at_rest) - r.extra_margin - allowance, Nearest::Body(i))
            })
        });
        out.merge(Lowest::of(bodies), 0.0);
        out
    }

    /// What every candidate keeps from a body: the whole margin (see [`Filter::filter`]).
    fn keeps(&self) -> f64 {
        self.margin - ROUNDING_M
    }

    /// What a candidate must keep: the margin, or, if the robot was pushed inside it (a
    /// disturbance, rounding), no less than the last command guaranteed, so that braking stays
    /// verified.
    ///
    /// [`ROUNDING_M`] below that: a robot resting on the margin computes its own clearance a few
    /// ulps differently from one tick to the next, and would otherwise be refused even a turn in
    /// place. Pressed against the margin for an hour at 330 Hz, that gives up 1.2 mm.
    ///
    /// Never below half the margin: in the real system measurement noise moves the robot's
    /// apparent clearance from tick to tick, and a guarantee that followed each unlucky sample
    /// down would erode without limit.  The price: a robot measured closer than that (5 mm of
    /// disturbance or noise, five sigma of the pose's) passes nothing but braking, and stays at
    /// rest until an operator moves it (counted as `backup_infeasible`).
    fn required(&self, guaranteed: f64) -> f64 {
        self.margin.min(guaranteed.max(0.5 * self.margin)) - ROUNDING_M
    }

    /// The command for state `s` given the nominal torques (scaled into the torque box first).
    ///
    /// Candidates, best first: the nominal; then the largest share of it blended with a verified
    /// fallback. The fallback is the nominal's turn with braking along the path (a robot at rest
    /// against the margin may still turn away) if that passes, else braking.
    ///
    /// `guaranteed` is the clearance the previous command's prediction guaranteed (infinite after
    /// a reset).
    ///
    /// `brake_now`: send the brake whatever the nominal (a body broke its declared speed).
    pub fn filter(&self, s: &State, nominal: Torques, guaranteed: f64, brake_now: bool) -> Filtered {
        let required = self.required(guaranteed);
        // From a body every candidate keeps the whole margin: a guarantee that followed the
        // noise of each new measurement down (as `required` may) would let the robot move in
        // closer than the class's margin.
        let keeps = self.keeps();
        let safe =
            |p: &Prediction| p.obstacles_clearance >= required && p.bodies_clearance >= keeps && !p.too_fast;
        let brake = brake_torques(&self.robot, s.v, s.omega, self.limit, self.hold);
        let appeared_close = self.appeared_close(s, keeps);
        if !nominal.is_finite() || brake_now || appeared_close {
            // Nothing to blend: a non-finite share of anything is not a torque.
            let p = self.predict(s, brake, true);
            return Filtered {
                torques: brake.scaled_within(self.limit),
                blend: 0.0,
                prediction: p,
                limited_by: p.obstacle(),
                infeasible: !safe(&p),
                appeared_close,
            };
        }
        let nominal = nominal.scaled_within(self.limit);
        let first = self.predict(s, nominal, false);
        if safe(&first) {
            return Filtered {
                torques: nominal,
                blend: 1.0,
                prediction: first,
                limited_by: None,
                infeasible: false,
                appeared_close,
            };
        }
        let (brake_v_dot, _) = accelerations_from_torques(&self.robot, brake);
        let (_, turn) = accelerations_from_torques(&self.robot, nominal);
        let turning = torques_from_accelerations(&self.robot, brake_v_dot, turn).scaled_within(self.limit);
        let mut fallback = (turning, self.predict(s, turning, false));
        if !safe(&fallback.1) {
            fallback = (brake, self.predict(s, brake, true));
        }
        let infeasible = !safe(&fallback.1);
        let base = fallback.0;
        let blend = |share: f64| Torques {
            left: share * nominal.left + (1.0 - share) * base.left,
            right: share * nominal.right + (1.0 - share) * base.right,
        };
        let mut best = (0.0, fallback.1);
        if !infeasible {
            // Bisection between a verified share (lo) and a failed one (hi).
            let (mut lo, mut hi) = (0.0, 1.0);
            for _ in 0..self.bisections {
                let mid = 0.5 * (lo + hi);
                let p = self.predict(s, blend(mid), false);
                if safe(&p) {
                    lo = mid;
                    best = (mid, p);
                } else {
                    hi = mid;
                }
            }
        }
        Filtered {
            torques: blend(best.0).scaled_within(self.limit),
            blend: best.0,
            prediction: best.1,
            limited_by: first.obstacle(),
            infeasible,
            appeared_close,
        }
    }

    /// A body first seen now whose disc is in the way of the robot's brake from `s`, within
    /// `required` (counted: the robot brakes).
    fn appeared_close(&self, s: &State, required: f64) -> bool {
        if self.rest.at_rest(s.v, s.omega) {
            return false;
        }
        let arc = BrakeArc::new(&self.robot, s, self.limit, self.hold);
        let at_rest = self.rest.time_to_rest(&self.robot, s.v, s.omega, self.limit, self.hold);
        self.bodies()
            .iter()
            .any(|r| r.new && arc.distance_to(r.centre) - r.grown(at_rest) - r.extra_margin < required)
    }
}

/// The least of some clearances, what sets it, and the least of the bodies' alone.
#[derive(Debug, Clone, Copy)]
struct Lowest {
    clearance: f64,
    nearest: Option<Nearest>,
    obstacles: f64,
    bodies: f64,
}

impl Lowest {
    const NONE: Self =
        Self { clearance: f64::INFINITY, nearest: None, obstacles: f64::INFINITY, bodies: f64::INFINITY };

    fn of(clearances: impl Iterator<Item = (f64, Nearest)>) -> Self {
        let mut l = Self::NONE;
        for (c, n) in clearances {
            let (obstacles, bodies) = match n {
                Nearest::Obstacle(_) => (c, f64::INFINITY),
                Nearest::Body(_) => (f64::INFINITY, c),
            };
            l.merge(Self { clearance: c, nearest: Some(n), obstacles, bodies }, 0.0);
        }
        l
    }

    /// Takes in `other` less `gap`.
    fn merge(&mut self, other: Self, gap: f64) {
        if other.clearance - gap < self.clearance {
            (self.clearance, self.nearest) = (other.clearance - gap, other.nearest);
        }
        self.obstacles = self.obstacles.min(other.obstacles - gap);
        self.bodies = self.bodies.min(other.bodies - gap);
    }
}
