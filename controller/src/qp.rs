//! The gamma-m QP (eq:QP, eq:QP1):
//!
//! ```text
//! min 1/2 (|ubar|^2 + m |delta|^2)
//! s.t. gamma_f(a1) + b1 (ubar + delta) <= 0        (CLF row, softened by the slack delta)
//!      a2_i + b2_i ubar <= 0,  i = 1..N              (one CBF row per obstacle)
//! ```
//!
//! With one CBF row the minimiser is Theorem 1's closed form ([`closed_form`]). With several, the
//! closed form does not apply and [`active_set`] solves the same QP exactly by enumerating the
//! linearly independent active sets of at most three rows (the decision variable `(ubar, delta)`
//! lives in R^4, and the CBF rows only span the two dimensions of `ubar`, so the rows of any
//! optimal active set contain an independent subset of at most three that carries the
//! multipliers), checking the KKT conditions of each. The cost is strictly convex, so the KKT
//! point, when one exists, is the unique minimiser.
//!
//! A row whose `b` is zero cannot be influenced by the input (paper, Remark after Prop. 2): it
//! is either satisfied, and then inactive, or infeasible; an infeasible row is dropped and
//! reported, because no input can change it. Several CBF rows can also contradict each other
//! (obstacles on both sides); then no KKT point exists, and that too is reported.

use scenario::MAX_OBSTACLES;

/// One linear constraint `a + b . x <= 0`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Row {
    pub a: f64,
    pub b: [f64; 2],
}

impl Row {
    fn is_finite(&self) -> bool {
        self.a.is_finite() && self.b.iter().all(|x| x.is_finite())
    }
}

/// What a QP with a non-finite coefficient returns: no input, reported infeasible. Every test in
/// the solvers is a comparison, which NaN fails silently (a NaN `b` with a finite partner would
/// pass `n > 0` on the partner alone), so such input never reaches them.
const NON_FINITE: QpSolution = QpSolution {
    ubar: [f64::NAN; 2],
    delta: [f64::NAN; 2],
    region: Region::Unconstrained,
    infeasible: true,
    binding_cbf: None,
};

/// Which constraints are active at the minimiser: the regions of Theorem 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Region {
    /// Neither row active (`Omega^{clf-bar}_{cbf-bar}`): `ubar = 0`.
    Unconstrained = 0,
    /// Only the CLF row (`Omega^{clf}_{cbf-bar}`).
    Clf = 1,
    /// Only CBF rows (`Omega^{clf-bar}_{cbf}`).
    Cbf = 2,
    /// Both (`Omega^{clf}_{cbf}`).
    ClfCbf = 3,
}

/// The minimiser and what produced it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QpSolution {
    pub ubar: [f64; 2],
    pub delta: [f64; 2],
    pub region: Region,
    /// No input satisfies every row: a row with `b = 0` and `a > 0` was dropped, or (several CBF
    /// rows) the rows contradict each other and the point returned is the least-violating
    /// candidate. The caller must not act on it as if it were safe.
    pub infeasible: bool,
    /// Index of the CBF row with the largest multiplier, if any CBF row is active.
    pub binding_cbf: Option<usize>,
}

/// `gamma_f(s) = gamma s` for `s >= 0`, `s` otherwise (eq:QP).
pub fn gamma_f(s: f64, gamma: f64) -> f64 {
    if s >= 0.0 { gamma * s } else { s }
}

fn dot(a: [f64; 2], b: [f64; 2]) -> f64 {
    a[0] * b[0] + a[1] * b[1]
}

/// Builds the solution from the multipliers `lambda_1` (CLF) and `lambda_2` (one CBF row).
fn from_multipliers(clf: Row, l1: f64, cbf: Row, l2: f64, m: f64, infeasible: bool) -> QpSolution {
    let ubar = [-l1 * clf.b[0] - l2 * cbf.b[0], -l1 * clf.b[1] - l2 * cbf.b[1]];
    let delta = [-l1 * clf.b[0] / m, -l1 * clf.b[1] / m];
    let region = match (l1 > 0.0, l2 > 0.0) {
        (false, false) => Region::Unconstrained,
        (true, false) => Region::Clf,
        (false, true) => Region::Cbf,
        (true, true) => Region::ClfCbf,
    };
    QpSolution { ubar, delta, region, infeasible, binding_cbf: (l2 > 0.0).then_some(0) }
}

/// Theorem 1 (eq:QPcontrol). `clf.a` is `gamma_f(a1)`; `cbf` is the one CBF row, if any.
pub fn closed_form(clf: Row, cbf: Option<Row>, m: f64) -> QpSolution {
    if !clf.is_finite() || cbf.is_some_and(|r| !r.is_finite()) {
        return NON_FINITE;
    }
    let k = 1.0 + 1.0 / m;
    let cbf_present = cbf.is_some();
    let cbf = cbf.unwrap_or_default();
    let (a1, b1, a2, b2) = (clf.a, clf.b, cbf.a, cbf.b);
    let (n1, n2, c) = (dot(b1, b1), dot(b2, b2), dot(b1, b2));
    // Rows the input can influence; the others are satisfied or infeasible whatever we do.
    let has1 = n1 > 0.0;
    let has2 = cbf_present && n2 > 0.0;
    let infeasible = (!has1 && a1 > 0.0) || (cbf_present && !has2 && a2 > 0.0);
    let solution = |l1, l2| from_multipliers(clf, l1, cbf, l2, m, infeasible);

    let clf_wants = has1 && a1 > 0.0;
    let cbf_wants = has2 && a2 > 0.0;
    if !clf_wants && !cbf_wants {
        return solution(0.0, 0.0);
    }
    // Omega^{clf}_{cbf-bar}: u = -(m/(m+1)) a1bar b1 / |b1|^2 if it keeps the CBF row satisfied.
    if clf_wants {
        let l1 = a1 / (k * n1);
        if !has2 || a2 - l1 * c <= 0.0 {
            return solution(l1, 0.0);
        }
    }
    // Omega^{clf-bar}_{cbf}: u = -a2 b2 / |b2|^2 if it keeps the CLF row satisfied.
    if cbf_wants {
        let l2 = a2 / n2;
        if !has1 || a1 - l2 * c <= 0.0 {
            return solution(0.0, l2);
        }
    }
    // Omega^{clf}_{cbf}: u = -mu1 b1 - mu2 b2. The determinant is >= |b1|^2 |b2|^2 / m > 0.
    let d = k * n1 * n2 - c * c;
    let mu1 = (n2 * a1 - c * a2) / d;
    let mu2 = (k * n1 * a2 - c * a1) / d;
    // The four regions partition the state space; rounding at a region boundary can leave a
    // multiplier a few ulps below zero, where clamping is the continuous choice.
    solution(mu1.max(0.0), mu2.max(0.0))
}

/// Rows of the general problem: index 0 is the CLF row, 1..=N the CBF rows.
const MAX_ROWS: usize = MAX_OBSTACLES + 1;

/// The gamma-m QP with any number of CBF rows (up to `MAX_OBSTACLES`), solved exactly by
/// active-set enumeration (see the module documentation). `clf.a` is `gamma_f(a1)`.
pub fn active_set(clf: Row, cbf: &[Row], m: f64) -> QpSolution {
    assert!(cbf.len() <= MAX_OBSTACLES, "at most {MAX_OBSTACLES} CBF rows");
    if !clf.is_finite() || cbf.iter().any(|r| !r.is_finite()) {
        return NON_FINITE;
    }
    let n = cbf.len() + 1;
    let mut rows = [Row::default(); MAX_ROWS];
    rows[0] = clf;
    rows[1..n].copy_from_slice(cbf);

    // M = R H^-1 R' with H = diag(1, 1, m, m): the CLF row is (b1, b1), a CBF row (b2, 0).
    let mut gram = [[0.0; MAX_ROWS]; MAX_ROWS];
    for i in 0..n {
        for j in 0..n {
            gram[i][j] = dot(rows[i].b, rows[j].b);
        }
    }
    gram[0][0] *= 1.0 + 1.0 / m;

    let mut usable = [0usize; MAX_ROWS];
    let mut n_usable = 0;
    let mut infeasible = false;
    for (i, row) in rows[..n].iter().enumerate() {
        if dot(row.b, row.b) > 0.0 {
            usable[n_usable] = i;
            n_usable += 1;
        } else if row.a > 0.0 {
            infeasible = true;
        }
    }
    let usable = &usable[..n_usable];

    let mut best: Option<(f64, [usize; 3], usize, [f64; 3])> = None;
    let mut consider = |set: [usize; 3], size: usize| -> bool {
        let Some(lambda) = solve_active(&gram, &rows, set, size) else { return false };
        let violation = kkt_violation(&rows, usable, size, lambda, primal(&rows, set, size, lambda, m));
        if best.is_none_or(|(v, ..)| violation < v) {
            best = Some((violation, set, size, lambda));
        }
        violation == 0.0
    };
    'search: {
        if consider([0; 3], 0) {
            break 'search;
        }
        for (ia, &a) in usable.iter().enumerate() {
            if consider([a, 0, 0], 1) {
                break 'search;
            }
            for (ib, &b) in usable.iter().enumerate().skip(ia + 1) {
                if consider([a, b, 0], 2) {
                    break 'search;
                }
                for &c in usable.iter().skip(ib + 1) {
                    if consider([a, b, c], 3) {
                        break 'search;
                    }
                }
            }
        }
    }
    let (violation, set, size, lambda) = best.expect("the empty active set always has a solution");
    // A feasible problem has a KKT point, and the enumeration finds it: failing that, the CBF
    // rows contradict each other.
    let infeasible = infeasible || violation > 0.0;
    let lambda = lambda.map(|l| l.max(0.0));
    let (ubar, delta) = primal(&rows, set, size, lambda, m);
    let mut clf_active = false;
    let mut binding: Option<(usize, f64)> = None;
    for (&row, &l) in set[..size].iter().zip(&lambda[..size]) {
        if row == 0 {
            clf_active = l > 0.0;
        } else if l > 0.0 && binding.is_none_or(|(_, lb)| l > lb) {
            binding = Some((row - 1, l));
        }
    }
    let region = match (clf_active, binding.is_some()) {
        (false, false) => Region::Unconstrained,
        (true, false) => Region::Clf,
        (false, true) => Region::Cbf,
        (true, true) => Region::ClfCbf,
    };
    QpSolution { ubar, delta, region, infeasible, binding_cbf: binding.map(|(i, _)| i) }
}

/// Multipliers that make the rows of `set` hold with equality: with `w = -H^-1 sum_j lambda_j r_j`,
/// row `i` reads `a_i - (M lambda)_i = 0`, so `M_S lambda_S = a_S`. Returns `None` when the rows of
/// the set are (numerically) dependent.
fn solve_active(
    gram: &[[f64; MAX_ROWS]; MAX_ROWS],
    rows: &[Row; MAX_ROWS],
    set: [usize; 3],
    size: usize,
) -> Option<[f64; 3]> {
    let mut mat = [[0.0; 4]; 3];
    let mut scale: f64 = 0.0;
    for r in 0..size {
        for c in 0..size {
            mat[r][c] = gram[set[r]][set[c]];
            scale = scale.max(mat[r][c].abs());
        }
        mat[r][3] = rows[set[r]].a;
    }
    // Gaussian elimination with partial pivoting on the augmented 3x4 system.
    for col in 0..size {
        let pivot = (col..size).max_by(|&i, &j| mat[i][col].abs().total_cmp(&mat[j][col].abs()))?;
        if mat[pivot][col].abs() <= 1e-12 * scale {
            return None;
        }
        mat.swap(col, pivot);
        for r in col + 1..size {
            let f = mat[r][col] / mat[col][col];
            for c in col..4 {
                mat[r][c] -= f * mat[col][c];
            }
        }
    }
    let mut lambda = [0.0; 3];
    for r in (0..size).rev() {
        let mut acc = mat[r][3];
        for c in r + 1..size {
            acc -= mat[r][c] * lambda[c];
        }
        lambda[r] = acc / mat[r][r];
    }
    Some(lambda)
}

/// The primal point `w = (ubar, delta) = -H^-1 sum_j lambda_j r_j` of a candidate.
fn primal(
    rows: &[Row; MAX_ROWS],
    set: [usize; 3],
    size: usize,
    lambda: [f64; 3],
    m: f64,
) -> ([f64; 2], [f64; 2]) {
    let mut ubar = [0.0; 2];
    let mut delta = [0.0; 2];
    for (&row, &l) in set[..size].iter().zip(&lambda[..size]) {
        let b = rows[row].b;
        ubar[0] -= l * b[0];
        ubar[1] -= l * b[1];
        if row == 0 {
            delta = [-l * b[0] / m, -l * b[1] / m];
        }
    }
    (ubar, delta)
}

/// How far a candidate is from satisfying the KKT conditions: its most negative multiplier
/// (relative to the largest), and its largest row violation evaluated at the primal point
/// (relative to the size of the row's terms, so that ill-conditioned multipliers, whose errors
/// cancel in `w`, do not count). Exactly zero when the candidate is optimal up to rounding.
fn kkt_violation(
    rows: &[Row; MAX_ROWS],
    usable: &[usize],
    size: usize,
    lambda: [f64; 3],
    (ubar, delta): ([f64; 2], [f64; 2]),
) -> f64 {
    const TOL: f64 = 1e-9;
    let lambda_scale = lambda[..size].iter().fold(0.0f64, |s, l| s.max(l.abs()));
    let mut worst: f64 = 0.0;
    for &l in &lambda[..size] {
        if l < -TOL * lambda_scale {
            worst = worst.max(-l / lambda_scale);
        }
    }
    for &k in usable {
        // The CLF row acts on ubar + delta, the CBF rows on ubar.
        let x = if k == 0 { [ubar[0] + delta[0], ubar[1] + delta[1]] } else { ubar };
        let (a, b) = (rows[k].a, rows[k].b);
        let value = a + b[0] * x[0] + b[1] * x[1];
        let size_of_terms = a.abs() + (b[0] * x[0]).abs() + (b[1] * x[1]).abs();
        if value > TOL * size_of_terms {
            worst = worst.max(value / size_of_terms);
        }
    }
    worst
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_non_finite_coefficient_is_infeasible_whatever_its_partner() {
        let good = Row { a: 0.5, b: [1.0, 0.0] };
        for bad in [
            Row { a: f64::NAN, ..good },
            Row { b: [f64::NAN, 1.0], ..good },
            Row { b: [0.0, f64::INFINITY], ..good },
        ] {
            for s in [
                closed_form(bad, Some(good), 1.0),
                closed_form(good, Some(bad), 1.0),
                active_set(good, &[good, bad], 1.0),
            ] {
                assert!(s.infeasible, "{bad:?} gave {s:?}");
                assert!(!s.ubar.iter().any(|u| u.is_finite()), "{bad:?} gave an input: {s:?}");
            }
        }
    }
}
