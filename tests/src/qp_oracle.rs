//! The gamma-m QP handed to a general interior-point solver (Clarabel), as an oracle for the
//! closed form of Theorem 1 and for the controller's active-set method.
//!
//! An interior-point method stops at a duality gap, which leaves the primal solution accurate
//! to about the square root of the gap (1e-6 here): not enough to compare at 1e-8. So, as OSQP's
//! "polish" step does, the oracle takes the active set Clarabel converged to, solves that set's
//! full KKT system `[H R'; R 0] [w; lambda] = [0; -a]` by SVD, and keeps the polished point only
//! if it satisfies every KKT condition (primal feasibility, non-negative multipliers).

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT};
use controller::qp::Row;
use nalgebra::{DMatrix, DVector};

/// The minimiser, polished and KKT-checked.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OracleSolution {
    pub ubar: [f64; 2],
    pub delta: [f64; 2],
}

const ZERO: OracleSolution = OracleSolution { ubar: [0.0; 2], delta: [0.0; 2] };

/// Solves `min 1/2(|u|^2 + m|delta|^2)` s.t. `clf.a + clf.b (u + delta) <= 0` and
/// `a_i + b_i u <= 0`. Rows whose `b` is zero are left out (no input changes them). Each row is
/// normalised to unit length before it is handed to the solver. `None` when no point passes the
/// KKT check: the problem is infeasible, or Clarabel's iterate did not reveal the active set.
pub fn solve(clf: Row, cbf: &[Row], m: f64) -> Option<OracleSolution> {
    let mut a_rows: Vec<[f64; 4]> = Vec::new();
    let mut rhs: Vec<f64> = Vec::new();
    let mut push = |coeffs: [f64; 4], a: f64| {
        let norm = coeffs.iter().map(|c| c * c).sum::<f64>().sqrt();
        if norm > 0.0 {
            a_rows.push(coeffs.map(|c| c / norm));
            rhs.push(-a / norm);
        }
    };
    push([clf.b[0], clf.b[1], clf.b[0], clf.b[1]], clf.a);
    for row in cbf {
        push([row.b[0], row.b[1], 0.0, 0.0], row.a);
    }
    // The minimiser is positively homogeneous in the right-hand side. Rows violated at `w = 0`
    // (negative right-hand side) set the size of the solution, since each needs `|w| >= -rhs`:
    // scale the problem so that the largest of them is 1, where the solver's absolute tolerances
    // mean something, and scale back. With none, `w = 0` is feasible and the minimiser.
    let scale = rhs.iter().fold(0.0f64, |m, c| m.max(-c));
    if scale == 0.0 {
        return Some(ZERO);
    }
    let rhs: Vec<f64> = rhs.iter().map(|c| c / scale).collect();

    let p = CscMatrix::from(&[
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, m, 0.0],
        [0.0, 0.0, 0.0, m],
    ]);
    let a = CscMatrix::from(&a_rows);
    let cones = [NonnegativeConeT(a_rows.len())];
    let settings =
        DefaultSettingsBuilder::default().verbose(false).max_iter(200).build().expect("valid settings");
    let mut solver = DefaultSolver::new(&p, &[0.0; 4], &a, &rhs, &cones, settings).ok()?;
    solver.solve();

    // Candidate active sets read off the interior-point iterate: rows whose multiplier exceeds
    // their slack, rows with a small slack, rows with a non-small multiplier. The first whose
    // polished point passes the KKT check is the unique minimiser (the cost is strictly convex),
    // so a wrong candidate can only be rejected, never accepted.
    let (z, slack) = (&solver.solution.z, &solver.solution.s);
    let n = a_rows.len();
    let candidates: [Vec<usize>; 3] = [
        (0..n).filter(|&i| z[i] > slack[i]).collect(),
        (0..n).filter(|&i| slack[i] < 1e-7).collect(),
        (0..n).filter(|&i| z[i] > 1e-7).collect(),
    ];
    let w = candidates.iter().find_map(|active| polish(&a_rows, &rhs, m, active))?;
    Some(OracleSolution { ubar: [w[0] * scale, w[1] * scale], delta: [w[2] * scale, w[3] * scale] })
}

/// Solves the KKT system of the active rows and returns the point if it is optimal.
fn polish(rows: &[[f64; 4]], rhs: &[f64], m: f64, active: &[usize]) -> Option<[f64; 4]> {
    let n = 4 + active.len();
    let mut kkt = DMatrix::<f64>::zeros(n, n);
    let mut b = DVector::<f64>::zeros(n);
    for (i, h) in [1.0, 1.0, m, m].into_iter().enumerate() {
        kkt[(i, i)] = h;
    }
    for (k, &row) in active.iter().enumerate() {
        for j in 0..4 {
            kkt[(4 + k, j)] = rows[row][j];
            kkt[(j, 4 + k)] = rows[row][j];
        }
        b[4 + k] = rhs[row];
    }
    let sol = kkt.svd(true, true).solve(&b, 1e-14).ok()?;
    let w = [sol[0], sol[1], sol[2], sol[3]];
    let tol = 1e-11 * (1.0 + w.iter().map(|x| x.abs()).sum::<f64>());
    let feasible =
        rows.iter().zip(rhs).all(|(r, &c)| r.iter().zip(&w).map(|(a, b)| a * b).sum::<f64>() <= c + tol);
    let dual_ok = (0..active.len()).all(|k| sol[4 + k] >= -tol);
    (feasible && dual_ok).then_some(w)
}
