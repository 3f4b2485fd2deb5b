//! Theorem 1's closed form and the multi-obstacle active-set method against a general QP solver.

use controller::qp::{self, QpSolution, Region, Row};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use tests::qp_oracle::{self, OracleSolution};

/// A magnitude spread over six decades, with a random sign.
fn signed_magnitude(rng: &mut StdRng) -> f64 {
    let m = 10f64.powf(rng.random_range(-3.0..3.0));
    if rng.random_bool(0.5) { m } else { -m }
}

fn random_vector(rng: &mut StdRng) -> [f64; 2] {
    let scale = 10f64.powf(rng.random_range(-2.0..2.0));
    [scale * rng.random_range(-1.0..1.0), scale * rng.random_range(-1.0..1.0)]
}

/// One QP instance: the CLF row (with `gamma_f` applied), the CBF rows and the slack weight.
struct Instance {
    clf: Row,
    cbf: Vec<Row>,
    m: f64,
}

fn random_instance(rng: &mut StdRng, n_cbf: usize) -> Instance {
    let gamma = rng.random_range(1.0..3.0);
    let clf = Row { a: qp::gamma_f(signed_magnitude(rng), gamma), b: random_vector(rng) };
    let cbf = (0..n_cbf).map(|_| Row { a: signed_magnitude(rng), b: random_vector(rng) }).collect();
    Instance { clf, cbf, m: rng.random_range(1.0..10.0) }
}

/// The degenerate instances Theorem 1 has to get right, cycling through the kinds.
fn degenerate_instance(rng: &mut StdRng, kind: usize) -> Instance {
    let mut i = random_instance(rng, 1);
    let k = 1.0 + 1.0 / i.m;
    let (b1, b2) = (i.clf.b, i.cbf[0].b);
    let n1 = b1[0] * b1[0] + b1[1] * b1[1];
    let n2 = b2[0] * b2[0] + b2[1] * b2[1];
    let c = b1[0] * b2[0] + b1[1] * b2[1];
    match kind {
        // b1 = 0: the CLF row cannot be influenced (a CLF has a1 < 0 there).
        0 => i.clf = Row { a: -i.clf.a.abs(), b: [0.0; 2] },
        // b2 = 0: the robot at rest, the CBF row cannot be influenced (safe: a2 <= 0).
        1 => i.cbf[0] = Row { a: -i.cbf[0].a.abs(), b: [0.0; 2] },
        // Boundary between Omega^{clf}_{cbf-bar} and Omega^{clf}_{cbf}.
        2 => {
            i.clf.a = i.clf.a.abs();
            i.cbf[0].a = c * i.clf.a / (k * n1);
        }
        // Boundary between Omega^{clf-bar}_{cbf} and Omega^{clf}_{cbf}.
        3 => {
            i.cbf[0].a = i.cbf[0].a.abs();
            i.clf.a = c * i.cbf[0].a / n2;
        }
        // a1 = 0 or a2 = 0 exactly.
        4 => i.clf.a = 0.0,
        5 => i.cbf[0].a = 0.0,
        // Parallel and anti-parallel rows.
        6 => i.cbf[0].b = [-2.5 * b1[0], -2.5 * b1[1]],
        7 => i.cbf[0].b = [0.3 * b1[0], 0.3 * b1[1]],
        // Both rows at zero input influence.
        _ => {
            i.clf = Row { a: -i.clf.a.abs(), b: [0.0; 2] };
            i.cbf[0] = Row { a: -i.cbf[0].a.abs(), b: [0.0; 2] };
        }
    }
    i
}

/// Distance between two solutions, relative to their size (absolute below size 1).
fn discrepancy(s: &QpSolution, o: &OracleSolution) -> f64 {
    let d = (s.ubar[0] - o.ubar[0]).abs()
        + (s.ubar[1] - o.ubar[1]).abs()
        + (s.delta[0] - o.delta[0]).abs()
        + (s.delta[1] - o.delta[1]).abs();
    let size = o.ubar[0].abs() + o.ubar[1].abs() + o.delta[0].abs() + o.delta[1].abs();
    d / size.max(1.0)
}

fn check_closed_form(i: &Instance, what: &str) -> f64 {
    let s = qp::closed_form(i.clf, i.cbf.first().copied(), i.m);
    let o = qp_oracle::solve(i.clf, &i.cbf, i.m).unwrap_or_else(|| panic!("{what}: the oracle failed"));
    let d = discrepancy(&s, &o);
    assert!(
        d < 1e-8,
        "{what}: closed form {s:?} vs oracle {o:?} (discrepancy {d:.2e}) for clf {:?} cbf {:?} m {}",
        i.clf,
        i.cbf,
        i.m
    );
    assert!(!s.infeasible, "{what}: a feasible instance was reported infeasible");
    d
}

#[test]
fn closed_form_equals_general_solver_on_random_instances() {
    let mut rng = StdRng::seed_from_u64(10);
    let mut worst: f64 = 0.0;
    let mut regions = std::collections::HashMap::new();
    for n in 0..10_000 {
        let i = random_instance(&mut rng, 1);
        worst = worst.max(check_closed_form(&i, &format!("random instance {n}")));
        *regions.entry(qp::closed_form(i.clf, i.cbf.first().copied(), i.m).region).or_insert(0) += 1;
    }
    println!("worst relative discrepancy {worst:.2e}; regions {regions:?}");
    for r in [Region::Unconstrained, Region::Clf, Region::Cbf, Region::ClfCbf] {
        assert!(regions.get(&r).copied().unwrap_or(0) > 500, "region {r:?} barely exercised: {regions:?}");
    }
}

#[test]
fn closed_form_equals_general_solver_on_degenerate_instances() {
    let mut rng = StdRng::seed_from_u64(11);
    let mut worst: f64 = 0.0;
    for n in 0..9 * 500 {
        let i = degenerate_instance(&mut rng, n % 9);
        worst = worst.max(check_closed_form(&i, &format!("degenerate instance {n} (kind {})", n % 9)));
    }
    println!("worst relative discrepancy on degenerate instances {worst:.2e}");
}

#[test]
fn closed_form_without_cbf_row_is_the_min_norm_clf_controller() {
    let mut rng = StdRng::seed_from_u64(12);
    for n in 0..2000 {
        let i = random_instance(&mut rng, 0);
        check_closed_form(&i, &format!("CLF-only instance {n}"));
    }
}

/// A CBF row with `b2 = 0` and `a2 > 0` (at rest inside the unsafe set) cannot be satisfied:
/// it is dropped and reported; the rest is solved exactly.
#[test]
fn uninfluenceable_violated_row_is_dropped_and_reported() {
    let mut rng = StdRng::seed_from_u64(13);
    for _ in 0..500 {
        let mut i = random_instance(&mut rng, 1);
        i.cbf[0] = Row { a: i.cbf[0].a.abs(), b: [0.0; 2] };
        let s = qp::closed_form(i.clf, Some(i.cbf[0]), i.m);
        assert!(s.infeasible);
        let o = qp_oracle::solve(i.clf, &[], i.m).unwrap();
        assert!(discrepancy(&s, &o) < 1e-8);
    }
}

#[test]
fn active_set_equals_closed_form_with_one_row() {
    let mut rng = StdRng::seed_from_u64(14);
    for n in 0..10_000 {
        let i = if n % 2 == 0 { random_instance(&mut rng, 1) } else { degenerate_instance(&mut rng, n % 9) };
        let c = qp::closed_form(i.clf, Some(i.cbf[0]), i.m);
        let a = qp::active_set(i.clf, &i.cbf, i.m);
        let scale = c.ubar.iter().chain(&c.delta).fold(1.0f64, |m, x| m.max(x.abs()));
        for (x, y) in c.ubar.iter().chain(&c.delta).zip(a.ubar.iter().chain(&a.delta)) {
            assert!((x - y).abs() < 1e-9 * scale, "instance {n}: closed form {c:?} vs active set {a:?}");
        }
    }
}

/// An independent proof that CBF rows `a_i + b_i u <= 0` (u in R^2) have no common solution: by
/// Helly's theorem some three of them (or two, or one) already have none, and by Farkas' lemma
/// that shows as `y >= 0` with `sum y_i b_i = 0` and `sum y_i a_i > 0`. For three vectors in
/// the plane, `y = (det(b_j, b_k), det(b_k, b_i), det(b_i, b_j))` spans the null space.
fn certified_infeasible(rows: &[Row]) -> bool {
    let det = |p: [f64; 2], q: [f64; 2]| p[0] * q[1] - p[1] * q[0];
    let certifies = |y: [f64; 3], r: [&Row; 3]| {
        let s = if y.iter().all(|&v| v >= 0.0) {
            1.0
        } else if y.iter().all(|&v| v <= 0.0) {
            -1.0
        } else {
            return false;
        };
        let gap: f64 = (0..3).map(|t| s * y[t] * r[t].a).sum();
        let size: f64 = (0..3).map(|t| (y[t] * r[t].a).abs()).sum();
        y.iter().any(|&v| v != 0.0) && gap > 1e-9 * size
    };
    let n = rows.len();
    for i in 0..n {
        for j in i..n {
            for k in j..n {
                let (a, b, c) = (&rows[i], &rows[j], &rows[k]);
                let y = [det(b.b, c.b), det(c.b, a.b), det(a.b, b.b)];
                if certifies(y, [a, b, c]) {
                    return true;
                }
                // Two anti-parallel rows: y = (|b_j|, |b_i|).
                let anti = det(a.b, b.b).abs()
                    <= 1e-12 * (a.b[0].abs() + a.b[1].abs()) * (b.b[0].abs() + b.b[1].abs())
                    && a.b[0] * b.b[0] + a.b[1] * b.b[1] < 0.0;
                if anti && certifies([b.b[0].hypot(b.b[1]), a.b[0].hypot(a.b[1]), 0.0], [a, b, c]) {
                    return true;
                }
            }
        }
    }
    false
}

/// How far a candidate violates the rows, relative to each row's terms.
fn violation(i: &Instance, s: &QpSolution) -> f64 {
    let (u, d) = (s.ubar, s.delta);
    let row = |r: &Row, x: [f64; 2]| {
        let terms = r.a.abs() + (r.b[0] * x[0]).abs() + (r.b[1] * x[1]).abs();
        (r.a + r.b[0] * x[0] + r.b[1] * x[1]) / terms.max(f64::MIN_POSITIVE)
    };
    i.cbf.iter().fold(row(&i.clf, [u[0] + d[0], u[1] + d[1]]), |v, r| v.max(row(r, u)))
}

/// Several CBF rows. Where the method reports the rows contradictory, an independent Farkas
/// certificate must confirm it; otherwise its point must be feasible and equal Clarabel's.
#[test]
fn active_set_equals_general_solver_with_many_rows() {
    let mut rng = StdRng::seed_from_u64(15);
    let (mut compared, mut infeasible) = (0, 0);
    let mut worst: f64 = 0.0;
    for n in 0..4000 {
        let rows = 2 + n % (scenario::MAX_OBSTACLES - 1);
        let i = random_instance(&mut rng, rows);
        let s = qp::active_set(i.clf, &i.cbf, i.m);
        if s.infeasible {
            assert!(certified_infeasible(&i.cbf), "instance {n}: reported infeasible without a certificate");
            infeasible += 1;
            continue;
        }
        assert!(violation(&i, &s) < 1e-9, "instance {n}: active-set point violates a row");
        let o = qp_oracle::solve(i.clf, &i.cbf, i.m).unwrap_or_else(|| panic!("instance {n}: oracle failed"));
        let d = discrepancy(&s, &o);
        worst = worst.max(d);
        assert!(d < 1e-8, "instance {n} ({rows} rows): active set {s:?} vs oracle {o:?}");
        compared += 1;
    }
    println!(
        "multi-row instances: {compared} compared (worst {worst:.2e}), {infeasible} certified infeasible"
    );
    assert!(compared > 1000 && infeasible > 100, "too few instances of a kind to mean anything");
}
