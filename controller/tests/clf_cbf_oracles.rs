//! The CLF and CBF against independent oracles: finite differences for gradients and time
//! derivatives, a general Lyapunov solve for `P`, and the paper's decrease claim for eq:16.

use controller::cbf::Barrier;
use controller::clf::ClfParams;
use nalgebra::{Matrix2, Matrix4, Vector4};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const SAMPLES: usize = 5000;

fn params() -> ClfParams {
    ClfParams::new(&scenario::Controller::default())
}

fn barrier() -> Barrier {
    let obstacle = scenario::Obstacle { x_m: -0.6, y_m: 0.4, radius_m: 0.2, gain: 40.0 };
    Barrier::new(&obstacle, &scenario::Controller::default())
}

/// A state `(x, y, theta, v, omega)` in the goal frame, away from the goal and from the branch
/// cut of `psi` (positive x axis), where a finite-difference step could jump branches.
fn random_state(rng: &mut StdRng) -> [f64; 5] {
    loop {
        let s = [
            rng.random_range(-4.0..4.0),
            rng.random_range(-4.0..4.0),
            rng.random_range(-3.5..3.5),
            rng.random_range(-2.0..2.0),
            rng.random_range(-2.0..2.0),
        ];
        let rho = f64::hypot(s[0], s[1]);
        if rho > 0.05 && !(s[0] > 0.0 && s[1].abs() < 1e-3) {
            return s;
        }
    }
}

/// `chi = (rho, alpha, psi, z, omega~)` of a goal-frame state, on the principal branches.
fn chi_of(p: &ClfParams, s: [f64; 5]) -> [f64; 5] {
    let [x, y, theta, v, omega] = s;
    let rho = x.hypot(y);
    let psi = (-y).atan2(-x);
    let alpha = psi - theta;
    let (v_star, omega_star) = p.targets(rho, alpha, psi);
    [rho, alpha, psi, (v - v_star) / rho, omega - omega_star]
}

/// Central difference of `f` along `direction`, step `h`.
fn directional<F: Fn([f64; 5]) -> f64>(f: F, at: [f64; 5], direction: [f64; 5], h: f64) -> f64 {
    let shifted = |sign: f64| std::array::from_fn(|i| at[i] + sign * h * direction[i]);
    (f(shifted(1.0)) - f(shifted(-1.0))) / (2.0 * h)
}

fn unit(i: usize) -> [f64; 5] {
    std::array::from_fn(|j| if i == j { 1.0 } else { 0.0 })
}

#[test]
fn clf_gradient_matches_central_differences() {
    let p = params();
    let mut rng = StdRng::seed_from_u64(1);
    let mut worst: f64 = 0.0;
    for _ in 0..SAMPLES {
        let chi = chi_of(&p, random_state(&mut rng));
        let g = p.gradient(chi);
        let scale = g.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        for i in 0..5 {
            let h = 1e-6 * chi[i].abs().max(1.0);
            let fd = directional(|c| p.value(c), chi, unit(i), h);
            let err = (g[i] - fd).abs() / scale;
            worst = worst.max(err);
            assert!(err < 1e-6, "dV/dchi[{i}] at {chi:?}: analytic {} vs fd {fd}", g[i]);
        }
    }
    println!("worst relative gradient error of V: {worst:.2e}");
}

#[test]
fn barrier_gradient_matches_central_differences() {
    let b = barrier();
    let mut rng = StdRng::seed_from_u64(2);
    for _ in 0..SAMPLES {
        let s = random_state(&mut rng);
        let g = b.gradient(s[0], s[1], s[3], s[4]);
        for i in 0..5 {
            let fd = directional(|s| b.h(s[0], s[1], s[3], s[4]), s, unit(i), 1e-6);
            assert!((g[i] - fd).abs() < 1e-6 * (1.0 + g[i].abs()), "dh/ds[{i}]: {} vs {fd}", g[i]);
        }
    }
}

/// `(x, y, theta, v, omega)_dot` under `ubar = (u_v / rho, u_omega)`.
fn flow(s: [f64; 5], ubar: [f64; 2]) -> [f64; 5] {
    let rho = s[0].hypot(s[1]);
    [s[3] * s[2].cos(), s[3] * s[2].sin(), s[4], rho * ubar[0], ubar[1]]
}

/// The CLF row is the exact time derivative: `Vdot = L_f1 V + L_g1 V ubar` along the robot's
/// own dynamics, which checks `v*_dot`, `omega*_dot` (with the sinc derivative) and the drift.
#[test]
fn clf_row_is_the_time_derivative_of_v() {
    let p = params();
    let mut rng = StdRng::seed_from_u64(3);
    for _ in 0..SAMPLES {
        let s = random_state(&mut rng);
        let ubar = [rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0)];
        let chi = chi_of(&p, s);
        let t = p.terms(chi[0], chi[1], chi[2], s[3], s[4]);
        let analytic = t.lf_v + t.b1[0] * ubar[0] + t.b1[1] * ubar[1];
        let fd = directional(|s| p.value(chi_of(&p, s)), s, flow(s, ubar), 1e-6);
        let scale = 1.0 + t.lf_v.abs() + t.b1[0].abs() + t.b1[1].abs();
        assert!((analytic - fd).abs() < 1e-5 * scale, "Vdot at {s:?}: {analytic} vs {fd}");
        // V itself agrees between the two evaluations.
        assert!((t.value - p.value(chi)).abs() <= 1e-12 * t.value.max(1.0));
    }
}

/// The CBF row is the exact time derivative: `hdot = -a2 - alpha_h(h) - b2 ubar`.
#[test]
fn cbf_row_is_the_time_derivative_of_h() {
    let b = barrier();
    let mut rng = StdRng::seed_from_u64(4);
    for _ in 0..SAMPLES {
        let s = random_state(&mut rng);
        let ubar = [rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0)];
        let rho = s[0].hypot(s[1]);
        let t = b.terms(s[0], s[1], s[2], s[3], s[4], rho);
        let analytic = -t.row.a - b.alpha_h_gain * t.h - t.row.b[0] * ubar[0] - t.row.b[1] * ubar[1];
        let fd = directional(|s| b.h(s[0], s[1], s[3], s[4]), s, flow(s, ubar), 1e-6);
        assert!((analytic - fd).abs() < 1e-5 * (1.0 + analytic.abs()), "hdot at {s:?}: {analytic} vs {fd}");
    }
}

#[test]
fn p_solves_the_lyapunov_equation() {
    for (k_rho, k_alpha, lambda) in [(2.0, 2.0, 3.0), (0.5, 3.0, 1.0), (4.0, 0.7, 7.5)] {
        let g = scenario::Controller { k_rho, k_alpha, lambda, ..Default::default() };
        let p = ClfParams::new(&g);
        let a = Matrix2::from_fn(|i, j| p.a_matrix()[i][j]);
        let pm = Matrix2::from_fn(|i, j| p.p[i][j]);
        let residual = a.transpose() * pm + pm * a + Matrix2::identity();
        assert!(residual.abs().max() < 1e-12, "A'P + PA + I = {residual}");

        // Independent solve of A'P + PA = -I in vec form: (I kron A' + A' kron I) vec(P) = -vec(I).
        let at = a.transpose();
        let kron = Matrix4::from_fn(|r, c| {
            let (i, k) = (r / 2, r % 2);
            let (j, l) = (c / 2, c % 2);
            (if i == j { at[(k, l)] } else { 0.0 }) + (if k == l { at[(i, j)] } else { 0.0 })
        });
        let vec_p = kron.lu().solve(&-Vector4::new(1.0, 0.0, 0.0, 1.0)).expect("A is Hurwitz");
        let general = Matrix2::new(vec_p[0], vec_p[1], vec_p[2], vec_p[3]).transpose();
        assert!((general - pm).abs().max() < 1e-12, "closed form {pm} vs general {general}");

        // det(P) from the paper's appendix, and lambda_M(P) against a symmetric eigensolver.
        let det =
            (k_alpha.powi(2) + k_rho.powi(2) * lambda.powi(2) + 2.0 * k_rho.powi(2) * lambda + k_rho.powi(2))
                / (4.0 * k_alpha.powi(2) * k_rho.powi(2) * lambda);
        assert!((pm.determinant() - det).abs() < 1e-12 * det);
        let lambda_max = pm.symmetric_eigen().eigenvalues.max();
        let c_q = 16.0 / std::f64::consts::PI.powi(2)
            * (k_rho * k_rho / k_alpha)
            * lambda
            * lambda
            * lambda_max.powi(2);
        assert!((p.c_q - c_q).abs() < 1e-12 * c_q);
    }
}

/// Prop. 1: along the nominal law the CLF row holds, `a1 + b1 ubar_nom <= 0`, i.e. the nominal
/// law decreases `V` at least as fast as the class-K term demands.
#[test]
fn nominal_law_satisfies_the_clf_decrease_condition() {
    let p = params();
    let mut rng = StdRng::seed_from_u64(5);
    let mut worst = f64::NEG_INFINITY;
    for _ in 0..SAMPLES * 4 {
        let s = random_state(&mut rng);
        let chi = chi_of(&p, s);
        let t = p.terms(chi[0], chi[1], chi[2], s[3], s[4]);
        let u = t.nominal_ubar(&p);
        let decrease = t.a1 + t.b1[0] * u[0] + t.b1[1] * u[1];
        worst = worst.max(decrease);
        assert!(decrease <= 0.0, "a1 + b1 u_nom = {decrease} > 0 at {s:?}");
    }
    println!("largest a1 + b1 u_nom over the samples: {worst:.3e}");
}
