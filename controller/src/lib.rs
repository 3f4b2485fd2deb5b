//! The paper's control law, knowing nothing of transport or simulation: a measured state in,
//! wheel torques and diagnostics out.
//!
//! Three controllers share one code path: the nominal law (eq:16), the CLF-QP (the gamma-m QP
//! without CBF rows) and the CLF-CBF-QP (Theorem 1, one CBF row per obstacle). Around them sit
//! what the paper leaves open (`../shared/notes/controller.md`): the goal frame, continuous
//! angles, and a hold law below the arrival radius where polar coordinates are singular.
//! [`Controller::step`] does not allocate.

pub mod cbf;
pub mod clf;
pub mod math;
mod polar;
pub mod qp;
pub mod transform;

use std::fmt;
use std::str::FromStr;

use scenario::{MAX_OBSTACLES, Scenario};

use cbf::{Barrier, BarrierTerms};
use clf::ClfParams;
use polar::PolarTracker;
use qp::{Region, Row};
use transform::{Torques, torques_from_accelerations};

/// Which of the paper's three controllers runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ControllerKind {
    /// eq:16, no QP.
    Nominal,
    /// The gamma-m QP with the CLF row only.
    ClfQp,
    /// The gamma-m QP with the CLF row and one CBF row per obstacle.
    ClfCbfQp,
}

impl ControllerKind {
    pub const ALL: [ControllerKind; 3] = [Self::Nominal, Self::ClfQp, Self::ClfCbfQp];

    pub fn name(self) -> &'static str {
        match self {
            Self::Nominal => "nominal",
            Self::ClfQp => "clf-qp",
            Self::ClfCbfQp => "clf-cbf-qp",
        }
    }
}

impl fmt::Display for ControllerKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for ControllerKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| format!("unknown controller `{s}` (expected nominal, clf-qp or clf-cbf-qp)"))
    }
}

/// What produced the command: the hold law, the nominal law, or a region of Theorem 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ActiveRegion {
    Hold,
    Nominal,
    Qp(Region),
}

impl ActiveRegion {
    /// A stable small code, for fixed-layout messages.
    pub fn code(self) -> u8 {
        match self {
            Self::Qp(r) => r as u8,
            Self::Nominal => 4,
            Self::Hold => 5,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Hold => "hold",
            Self::Nominal => "nominal",
            Self::Qp(Region::Unconstrained) => "none",
            Self::Qp(Region::Clf) => "clf",
            Self::Qp(Region::Cbf) => "cbf",
            Self::Qp(Region::ClfCbf) => "clf-cbf",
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

    /// Forgets the angle branches and the hold state (after an estimator reset or a stop).
    pub fn reset(&mut self) {
        self.polar = PolarTracker::default();
        self.holding = false;
    }

    /// One control step.
    pub fn step(&mut self, m: &Measurement) -> Output {
        // Goal frame: subtract the goal position, rotate by -theta_g (the note, "State, frames").
        let (sin_g, cos_g) = self.goal.theta_rad.sin_cos();
        let (dx, dy) = (m.x - self.goal.x_m, m.y - self.goal.y_m);
        let (xg, yg) = (cos_g * dx + sin_g * dy, -sin_g * dx + cos_g * dy);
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

        let law = if self.holding {
            self.hold_law(m)
        } else {
            self.polar_law(m, xg, yg, rho, &rows[..self.n_barriers])
        };
        let critical_obstacle = law.binding.or(least_h);
        let critical = critical_obstacle.and_then(|i| barrier_terms[i]);
        let nan = f64::NAN;
        Output {
            torques: torques_from_accelerations(&self.robot, law.u_v, law.u_omega),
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
            },
        }
    }

    /// Below the arrival radius: brake `v` and `omega` to zero (the note, "Where the paper is
    /// silent").
    fn hold_law(&self, m: &Measurement) -> Law {
        let k = self.gains.hold_gain_per_s;
        let nan = f64::NAN;
        Law {
            u_v: -k * m.v,
            u_omega: -k * m.omega,
            ubar: [nan; 2],
            delta: [0.0; 2],
            region: ActiveRegion::Hold,
            infeasible: false,
            binding: None,
            alpha: nan,
            psi: nan,
            v_lyap: nan,
            a1: nan,
            b1: [nan; 2],
        }
    }

    /// The paper's laws in polar coordinates: nominal, CLF-QP or CLF-CBF-QP.
    fn polar_law(&mut self, m: &Measurement, xg: f64, yg: f64, rho: f64, rows: &[Row]) -> Law {
        let (alpha, psi) = self.polar.update(xg, yg, m.theta - self.goal.theta_rad);
        let clf = self.clf.terms(rho, alpha, psi, m.v, m.omega);
        let clf_row = Row { a: qp::gamma_f(clf.a1, self.gains.gamma), b: clf.b1 };
        let solution = match self.kind {
            ControllerKind::Nominal => None,
            ControllerKind::ClfQp => Some(qp::closed_form(clf_row, None, self.gains.m)),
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
