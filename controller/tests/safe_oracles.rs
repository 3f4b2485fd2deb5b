//! The `safe` mode's parts against independent oracles: the braking arc against the sampled brake
//! integrated finely, the held-interval check against a fine integration of the held period, and
//! the torque box on random states.

use controller::model::{State, rigid_body, rk4};
use controller::safe::backup::{BrakeArc, brake_torques, full_torque_stop_time};
use controller::safe::filter::Filter;
use controller::transform::{Torques, accelerations_from_torques};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const PERIOD: f64 = 1.0 / 330.0;
/// The oracle's integration step: 1/1000 of a control period.
const FINE: usize = 1000;

fn robot() -> scenario::Robot {
    scenario::Robot { mass_kg: 1.0, inertia_kg_m2: 0.025, wheel_radius_m: 0.03, axle_length_m: 0.15 }
}

fn random_state(rng: &mut StdRng) -> State {
    State {
        x: rng.random_range(-1.0..1.0),
        y: rng.random_range(-1.0..1.0),
        theta: rng.random_range(-10.0..10.0),
        v: rng.random_range(-1.5..1.5),
        omega: rng.random_range(-6.0..6.0),
    }
}

/// Holds `torques` for one period in `FINE` RK4 steps, calling `visit` at every point.
fn fine_period(s: &State, torques: Torques, mut visit: impl FnMut(&State)) -> State {
    let f = rigid_body(&robot(), torques);
    let h = PERIOD / FINE as f64;
    let mut x = *s;
    for _ in 0..FINE {
        x = rk4(&x, h, &f);
        visit(&x);
    }
    x
}

/// The sampled brake from `s` until rest, every fine point visited.
fn fine_brake(s: &State, limit: f64, mut visit: impl FnMut(&State)) -> State {
    let mut x = *s;
    for _ in 0..100_000 {
        if x.v == 0.0 && x.omega == 0.0 {
            break;
        }
        let tau = brake_torques(&robot(), x.v, x.omega, limit, PERIOD);
        let before = x;
        x = fine_period(&x, tau, &mut visit);
        // At rest after a period that stopped it: snap the rounding residue.
        if full_torque_stop_time(&robot(), before.v, before.omega, limit) <= PERIOD {
            (x.v, x.omega) = (0.0, 0.0);
        }
    }
    x
}

/// The claim the backup rests on: proportional deceleration keeps `omega / v`, and the torques
/// that produce it are constant over the manoeuvre.
#[test]
fn proportional_braking_keeps_the_curvature() {
    let mut rng = StdRng::seed_from_u64(1);
    for _ in 0..200 {
        let s = random_state(&mut rng);
        let limit = rng.random_range(0.2..1.0);
        let tau = brake_torques(&robot(), s.v, s.omega, limit, PERIOD);
        assert!(tau.max_abs() <= limit * (1.0 + 1e-12), "{tau:?} over {limit}");
        let kappa = s.omega / s.v;
        fine_period(&s, tau, |x| {
            if x.v.abs() > 1e-6 {
                assert!(
                    (x.omega / x.v - kappa).abs() <= 1e-9 * (1.0 + kappa.abs()),
                    "{} vs {kappa}",
                    x.omega / x.v
                );
            }
        });
        let (v_dot, omega_dot) = accelerations_from_torques(&robot(), tau);
        assert!((v_dot * s.omega - omega_dot * s.v).abs() < 1e-9 * (1.0 + v_dot.abs() + omega_dot.abs()));
    }
}

/// The closed-form arc: where the sampled brake stops and how close it passes to points.
#[test]
fn brake_arc_matches_the_sampled_brake() {
    let mut rng = StdRng::seed_from_u64(2);
    for case in 0..300 {
        let s = random_state(&mut rng);
        let limit = rng.random_range(0.2..1.0);
        let arc = BrakeArc::new(&robot(), &s, limit, PERIOD);
        let points: Vec<[f64; 2]> =
            (0..8).map(|_| [s.x + rng.random_range(-0.5..0.5), s.y + rng.random_range(-0.5..0.5)]).collect();
        let mut nearest = vec![(s.x - points[0][0]).hypot(s.y - points[0][1]); points.len()];
        for (n, p) in nearest.iter_mut().zip(&points) {
            *n = (s.x - p[0]).hypot(s.y - p[1]);
        }
        let end = fine_brake(&s, limit, |x| {
            for (n, p) in nearest.iter_mut().zip(&points) {
                *n = n.min((x.x - p[0]).hypot(x.y - p[1]));
            }
        });
        let e = arc.end();
        assert!(
            (e[0] - end.x).hypot(e[1] - end.y) < 1e-9,
            "case {case}: arc ends at {e:?}, brake at {end:?}"
        );
        for (n, p) in nearest.iter().zip(&points) {
            // The fine points are at most |v| h / 2 ~ 2 um apart from the path between them.
            let d = arc.distance_to(*p);
            assert!(d <= n + 1e-12 && d >= n - 5e-6, "case {case}: arc {d}, sampled {n}");
        }
    }
}

fn scenario_with(obstacles: Vec<scenario::Obstacle>, limit: f64) -> scenario::Scenario {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper-sim.toml")).unwrap();
    let mut s = scenario::Scenario::parse(&text, std::path::Path::new("paper-sim.toml")).unwrap();
    s.obstacles = obstacles;
    s.actuator.torque_limit_nm = limit;
    s
}

/// The check's clearance is a lower bound of the true one (held period, then the brake), and a
/// tight one.
#[test]
fn held_interval_check_bounds_the_fine_integration() {
    let mut rng = StdRng::seed_from_u64(3);
    let mut worst_slack: f64 = 0.0;
    for case in 0..300 {
        let s = random_state(&mut rng);
        let obstacle = scenario::Obstacle {
            x_m: s.x + rng.random_range(-0.8..0.8),
            y_m: s.y + rng.random_range(-0.8..0.8),
            radius_m: rng.random_range(0.05..0.3),
            gain: 40.0,
        };
        let limit = rng.random_range(0.2..1.0);
        let scenario = scenario_with(vec![obstacle], limit);
        let filter = Filter::new(&scenario);
        let disc = filter.discs()[0];
        let tau = Torques { left: rng.random_range(-limit..limit), right: rng.random_range(-limit..limit) };
        let predicted = filter.predict(&s, tau);
        let mut truth = disc.clearance([s.x, s.y]);
        let after = fine_period(&s, tau, |x| truth = truth.min(disc.clearance([x.x, x.y])));
        fine_brake(&after, limit, |x| truth = truth.min(disc.clearance([x.x, x.y])));
        assert!(
            predicted.clearance <= truth + 1e-9,
            "case {case}: predicted {} > true {truth}",
            predicted.clearance
        );
        worst_slack = worst_slack.max(truth - predicted.clearance);
        let end = predicted.end_of_period;
        assert!((end.x - after.x).hypot(end.y - after.y) < 1e-9, "case {case}: end of period off");
    }
    assert!(worst_slack < 1e-4, "the bound gives up {worst_slack} m");
}

/// Whatever the nominal asks, the command stays in the torque box.
#[test]
fn commands_stay_in_the_torque_box() {
    let mut rng = StdRng::seed_from_u64(4);
    for _ in 0..2000 {
        let s = random_state(&mut rng);
        let limit = rng.random_range(0.2..1.0);
        let obstacle = scenario::Obstacle { x_m: s.x + 0.5, y_m: s.y, radius_m: 0.2, gain: 40.0 };
        let filter = Filter::new(&scenario_with(vec![obstacle], limit));
        let nominal = Torques { left: rng.random_range(-50.0..50.0), right: rng.random_range(-50.0..50.0) };
        let out = filter.filter(&s, nominal, f64::INFINITY);
        assert!(out.torques.max_abs() <= limit, "{:?} over {limit}", out.torques);
        assert!((0.0..=1.0).contains(&out.blend));
    }
}
