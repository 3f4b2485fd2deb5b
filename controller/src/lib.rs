//! The paper's control law, knowing nothing of transport or simulation: a measured state in,
//! wheel torques and diagnostics out.
//!
//! Three controllers share one code path: the nominal law (eq:16), the CLF-QP (the gamma-m QP
//! without CBF rows) and the CLF-CBF-QP (Theorem 1, one CBF row per obstacle). Around them sit
//! what the paper leaves open (`../shared/notes/controller.md`): the goal frame, continuous
//! angles, and a hold law below the arrival radius where polar coordinates are singular.
//! [`Controller::step`] does not allocate.

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

pub mod cbf;
pub mod clf;
pub mod math;
pub mod model;
mod polar;
pub mod qp;
pub mod safe;
pub mod transform;

pub use scenario::ControllerKind;
use scenario::{MAX_OBSTACLES, Scenario};

use cbf::{Barrier, BarrierTerms};
use clf::ClfParams;
use model::State;
pub use polar::PolarObserver;
use polar::PolarTracker;
use qp::{Region, Row};
use safe::SafeMode;
use safe::route::Route;
use transform::{Torques, accelerations_from_torques, torques_from_accelerations};

/// What produced the command: the hold law, the nominal law, a region of Theorem 1, or in the
/// `safe` mode the route its nominal took and whether the backup limited it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ActiveRegion {
    Hold,
    Nominal,
    Qp(Region),
    /// `safe`: the paper's CLF law, accepted by the filter.
    Direct,
    /// `safe`: the circulating law, accepted by the filter.
    Around,
    /// `safe`: the filter blended in (or sent only) the braking backup.
    Backup,
}

impl ActiveRegion {
    pub const ALL: [ActiveRegion; 9] = [
        Self::Hold,
        Self::Nominal,
        Self::Qp(Region::Unconstrained),
        Self::Qp(Region::Clf),
        Self::Qp(Region::Cbf),
        Self::Qp(Region::ClfCbf),
        Self::Direct,
        Self::Around,
        Self::Backup,
    ];

    /// A stable small code, for fixed-layout messages.
    pub fn code(self) -> u8 {
        match self {
            Self::Qp(r) => r as u8,
            Self::Nominal => 4,
            Self::Hold => 5,
            Self::Direct => 6,
            Self::Around => 7,
            Self::Backup => 8,
        }
    }

    pub const fn name(self) -> &'static str {
        match self {
            Self::Hold => "hold",
            Self::Nominal => "nominal",
            Self::Qp(Region::Unconstrained) => "none",
            Self::Qp(Region::Clf) => "clf",
            Self::Qp(Region::Cbf) => "cbf",
            Self::Qp(Region::ClfCbf) => "clf-cbf",
            Self::Direct => "direct",
            Self::Around => "around",
            Self::Backup => "backup",
        }
    }
}

/// The state the controller acts on, in the world frame. `theta` may be on any branch.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub v: f64,
    pub omega: f64,
}

/// Everything worth recording about one step. CLF fields are NaN while the hold law runs (polar
/// coordinates are undefined at the goal).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Diagnostics {
    pub rho: f64,
    pub alpha: f64,
    pub psi: f64,
    /// `V` (eq:V).
    pub v_lyap: f64,
    /// `h` and `h0` of the critical obstacle (the binding one, else the one with the least `h`).
    pub h: f64,
    pub h0: f64,
    /// Least distance from the robot's centre to an obstacle boundary [m]; negative inside.
    pub clearance: f64,
    pub a1: f64,
    pub b1: [f64; 2],
    pub a2: f64,
    pub b2: [f64; 2],
    pub ubar: [f64; 2],
    pub delta: [f64; 2],
    pub region: ActiveRegion,
    /// A QP row could not be satisfied by any input (it was dropped).
    pub qp_infeasible: bool,
    /// Index of the critical obstacle.
    pub critical_obstacle: Option<usize>,
    /// `safe`: share of the nominal torques in the command (1 when accepted, 0 when braking);
    /// 1 in the paper's modes.
    pub blend: f64,
    /// `safe`: lower bound of the clearance over the held period and the braking path after it
    /// [m]; NaN in the paper's modes.
    pub predicted_clearance: f64,
    /// `safe`: not even braking passed the check (the brake was sent).
    pub backup_infeasible: bool,
    /// `safe`: a body first seen this step was in the way of the brake (the brake was sent).
    pub body_appeared_close: bool,
}

/// The command of one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Output {
    pub torques: Torques,
    pub u_v: f64,
    pub u_omega: f64,
    pub diag: Diagnostics,
}

/// The controller with its small memory (angle branches, hold state).
#[derive(Debug, Clone)]
pub struct Controller {
    kind: ControllerKind,
    gains: scenario::Controller,
    robot: scenario::Robot,
    goal: scenario::Pose,
    clf: ClfParams,
    barriers: [Barrier; MAX_OBSTACLES],
    n_barriers: usize,
    polar: PolarTracker,
    holding: bool,
    /// The `safe` mode's filter and route, when it runs.
    safe: Option<SafeMode>,
}

impl Controller {
    pub fn new(kind: ControllerKind, scenario: &Scenario) -> Self {
        let gains = scenario.controller;
        let placeholder =
            Barrier { center: [0.0; 2], radius: 0.0, gain: 0.0, l_v: 0.0, l_omega: 0.0, alpha_h_gain: 0.0 };
        let mut barriers = [placeholder; MAX_OBSTACLES];
        for (slot, o) in barriers.iter_mut().zip(&scenario.obstacles) {
            *slot = Barrier::new(o, &gains);
        }
        Self {
            kind,
            gains,
            robot: scenario.robot,
            goal: scenario.goal,
            clf: ClfParams::new(&gains),
            barriers,
            n_barriers: scenario.obstacles.len(),
            polar: PolarTracker::default(),
            holding: false,
            safe: (kind == ControllerKind::Safe).then(|| SafeMode::new(scenario)),
        }
    }

    pub fn kind(&self) -> ControllerKind {
        self.kind
    }

    pub fn clf_params(&self) -> &ClfParams {
        &self.clf
    }

    pub fn barriers(&self) -> &[Barrier] {
        &self.barriers[..self.n_barriers]
    }

    /// The moving bodies the next step keeps clear of (`safe` only; the paper's modes see
    /// none); `brake`: one of them broke its declared speed, brake whatever the nominal.
    pub fn set_bodies(&mut self, reaches: &[safe::bodies::Reach], brake: bool) {
        if let Some(safe) = &mut self.safe {
            safe.set_bodies(reaches, brake);
        }
    }

    /// Forgets the angle branches and the hold state (after an estimator reset or a stop).
    pub fn reset(&mut self) {
        self.polar = PolarTracker::default();
        self.holding = false;
        if let Some(safe) = &mut self.safe {
            safe.reset();
        }
    }

    /// One control step.
    pub fn step(&mut self, m: &Measurement) -> Output {
        let (xg, yg) = polar::goal_frame(&self.goal, m.x, m.y);
        let rho = xg.hypot(yg);

        if self.holding && rho > self.gains.hold_exit_radius_m {
            self.holding = false;
            self.polar = PolarTracker::default();
        } else if !self.holding && rho < self.gains.arrival_radius_m {
            self.holding = true;
        }

        let mut rows = [Row::default(); MAX_OBSTACLES];
        let mut barrier_terms = [None; MAX_OBSTACLES];
        let mut least_h: Option<usize> = None;
        let mut clearance = f64::INFINITY;
        for (i, b) in self.barriers().iter().enumerate() {
            let t = b.terms(m.x, m.y, m.theta, m.v, m.omega, rho);
            rows[i] = t.row;
            clearance = clearance.min(t.clearance);
            if least_h.is_none_or(|j| barrier_terms[j].is_some_and(|l: BarrierTerms| t.h < l.h)) {
                least_h = Some(i);
            }
            barrier_terms[i] = Some(t);
        }

        let mut law = if self.holding {
            self.hold_law(m)
        } else if self.safe.is_some() {
            self.safe_nominal(m, xg, yg, rho)
        } else {
            self.polar_law(m, xg, yg, rho, &rows[..self.n_barriers])
        };
        let mut torques = torques_from_accelerations(&self.robot, law.u_v, law.u_omega);
        let (mut blend, mut predicted_clearance, mut backup_infeasible) = (1.0, f64::NAN, false);
        let mut body_appeared_close = false;
        if let Some(safe) = &mut self.safe {
            let state = State { x: m.x, y: m.y, theta: m.theta, v: m.v, omega: m.omega };
            let f = safe.filter(&state, torques);
            torques = f.torques;
            (law.u_v, law.u_omega) = accelerations_from_torques(&self.robot, torques);
            (blend, predicted_clearance, backup_infeasible) = (f.blend, f.prediction.clearance, f.infeasible);
            body_appeared_close = f.appeared_close;
            if f.blend < 1.0 {
                law.region = ActiveRegion::Backup;
            }
        }
        let critical_obstacle = law.binding.or(least_h);
        let critical = critical_obstacle.and_then(|i| barrier_terms[i]);
        let nan = f64::NAN;
        Output {
            torques,
            u_v: law.u_v,
            u_omega: law.u_omega,
            diag: Diagnostics {
                rho,
                alpha: law.alpha,
                psi: law.psi,
                v_lyap: law.v_lyap,
                h: critical.map_or(nan, |t| t.h),
                h0: critical.map_or(nan, |t| t.h0),
                clearance,
                a1: law.a1,
                b1: law.b1,
                a2: critical.map_or(nan, |t| t.row.a),
                b2: critical.map_or([nan; 2], |t| t.row.b),
                ubar: law.ubar,
                delta: law.delta,
                region: law.region,
                qp_infeasible: law.infeasible,
                critical_obstacle,
                blend,
                predicted_clearance,
                backup_infeasible,
                body_appeared_close,
            },
        }
    }

    /// The `safe` mode's nominal: the paper's CLF law (speed-governed) while the way is clear,
    /// the circulating law around what blocks it.
    fn safe_nominal(&mut self, m: &Measurement, xg: f64, yg: f64, rho: f64) -> Law {
        let safe = self.safe.as_mut().expect("safe mode");
        match safe.route([m.x, m.y], [self.goal.x_m, self.goal.y_m]) {
            Route::Direct => {
                let mut law = self.polar_law(m, xg, yg, rho, &[]);
                let safe = self.safe.as_ref().expect("safe mode");
                law.u_v = safe.router.speed_governed(m.v, law.u_v);
                law.region = ActiveRegion::Direct;
                law
            }
            Route::Around { obstacle, side } => {
                // Leaving the paper's law: its angle branches restart when it resumes.
                self.polar = PolarTracker::default();
                let state = State { x: m.x, y: m.y, theta: m.theta, v: m.v, omega: m.omega };
                let (u_v, u_omega) = safe.router.around(&state, safe.filter.discs(), obstacle, side);
                Law::without_clf(u_v, u_omega, ActiveRegion::Around)
            }
        }
    }

    /// Below the arrival radius: brake `v` and `omega` to zero (the note, "Where the paper is
    /// silent").
    fn hold_law(&self, m: &Measurement) -> Law {
        let k = self.gains.hold_gain_per_s;
        Law::without_clf(-k * m.v, -k * m.omega, ActiveRegion::Hold)
    }

    /// The paper's laws in polar coordinates: nominal, CLF-QP or CLF-CBF-QP.
    fn polar_law(&mut self, m: &Measurement, xg: f64, yg: f64, rho: f64, rows: &[Row]) -> Law {
        let (alpha, psi) = self.polar.update(xg, yg, m.theta - self.goal.theta_rad);
        let clf = self.clf.terms(rho, alpha, psi, m.v, m.omega);
        let clf_row = Row { a: qp::gamma_f(clf.a1, self.gains.gamma), b: clf.b1 };
        let solution = match self.kind {
            ControllerKind::Nominal => None,
            ControllerKind::ClfQp | ControllerKind::Safe => {
                Some(qp::closed_form(clf_row, None, self.gains.m))
            }
            ControllerKind::ClfCbfQp if rows.len() <= 1 => {
                Some(qp::closed_form(clf_row, rows.first().copied(), self.gains.m))
            }
            ControllerKind::ClfCbfQp => Some(qp::active_set(clf_row, rows, self.gains.m)),
        };
        let (ubar, delta, region, infeasible, binding) = match solution {
            None => (clf.nominal_ubar(&self.clf), [0.0; 2], ActiveRegion::Nominal, false, None),
            Some(s) => (s.ubar, s.delta, ActiveRegion::Qp(s.region), s.infeasible, s.binding_cbf),
        };
        Law {
            u_v: rho * ubar[0],
            u_omega: ubar[1],
            ubar,
            delta,
            region,
            infeasible,
            binding,
            alpha,
            psi,
            v_lyap: clf.value,
            a1: clf.a1,
            b1: clf.b1,
        }
    }
}

/// The output of one of the laws, before torques and barrier diagnostics are attached.
struct Law {
    u_v: f64,
    u_omega: f64,
    ubar: [f64; 2],
    delta: [f64; 2],
    region: ActiveRegion,
    infeasible: bool,
    binding: Option<usize>,
    alpha: f64,
    psi: f64,
    v_lyap: f64,
    a1: f64,
    b1: [f64; 2],
}

impl Law {
    /// A law that ran neither the CLF nor the QP: its CLF diagnostics are NaN.
    fn without_clf(u_v: f64, u_omega: f64, region: ActiveRegion) -> Self {
        let nan = f64::NAN;
        Self {
            u_v,
            u_omega,
            ubar: [nan; 2],
            delta: [0.0; 2],
            region,
            infeasible: false,
            binding: None,
            alpha: nan,
            psi: nan,
            v_lyap: nan,
            a1: nan,
            b1: [nan; 2],
        }
    }
}
