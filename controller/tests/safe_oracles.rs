//! The `safe` mode's parts against independent oracles: the braking arc against the sampled brake
//! integrated finely, the held-interval check against a fine integration of the held period, and
//! the torque box on random states.

use controller::model::{State, rigid_body, rk4};
use controller::safe::backup::{BrakeArc, brake_torques};
use controller::safe::filter::Filter;
use controller::transform::{Torques, accelerations_from_torques};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

const PERIOD: f64 = 1.0 / 330.0;
/// The longest a command is held: the period plus the default `safe.hold_allowance_ms`.
const HOLD: f64 = PERIOD + 3e-3;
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

/// Holds `torques` for `duration` in `FINE` RK4 steps per period, calling `visit` at every point.
fn fine_hold(s: &State, torques: Torques, duration: f64, mut visit: impl FnMut(&State)) -> State {
    let f = rigid_body(&robot(), torques);
    let n = (FINE as f64 * duration / PERIOD).ceil() as usize;
    let h = duration / n as f64;
    let mut x = *s;
    for _ in 0..n {
        x = rk4(&x, h, &f);
        visit(&x);
    }
    x
}

fn fine_period(s: &State, torques: Torques, visit: impl FnMut(&State)) -> State {
    fine_hold(s, torques, PERIOD, visit)
}

/// The sampled brake from `s`, re-planned every period, until (nearly) at rest; every fine point
/// visited. Returns the end and the distance driven.
fn fine_brake(s: &State, limit: f64, mut visit: impl FnMut(&State)) -> (State, f64) {
    let mut x = *s;
    let mut driven = 0.0;
    for _ in 0..10_000 {
        if x.v.abs() < 1e-12 && x.omega.abs() < 1e-12 {
            break;
        }
        let tau = brake_torques(&robot(), x.v, x.omega, limit, HOLD);
        let mut last = x;
        x = fine_period(&x, tau, |p| {
            driven += (p.x - last.x).hypot(p.y - last.y);
            last = *p;
            visit(p);
        });
    }
    (x, driven)
}

/// The claim the backup rests on: proportional deceleration keeps `omega / v`, and the torques
/// that produce it are constant over the manoeuvre.
#[test]
fn proportional_braking_keeps_the_curvature() {
    let mut rng = StdRng::seed_from_u64(1);
    for _ in 0..200 {
        let s = random_state(&mut rng);
        let limit = rng.random_range(0.2..1.0);
        let tau = brake_torques(&robot(), s.v, s.omega, limit, HOLD);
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

/// The closed-form arc covers the sampled brake: every point it drives lies on the arc, it drives
/// no farther than the arc is long (and not much less), and the arc's distance to a point is
/// never more than the brake's.
#[test]
fn brake_arc_covers_the_sampled_brake() {
    let mut rng = StdRng::seed_from_u64(2);
    let mut worst_surplus: f64 = 0.0;
    for case in 0..300 {
        let s = random_state(&mut rng);
        let limit = rng.random_range(0.2..1.0);
        let arc = BrakeArc::new(&robot(), &s, limit, HOLD);
        let points: Vec<[f64; 2]> =
            (0..8).map(|_| [s.x + rng.random_range(-0.5..0.5), s.y + rng.random_range(-0.5..0.5)]).collect();
        let mut nearest: Vec<f64> = points.iter().map(|p| (s.x - p[0]).hypot(s.y - p[1])).collect();
        let mut off_arc: f64 = 0.0;
        let (_, driven) = fine_brake(&s, limit, |x| {
            off_arc = off_arc.max(arc.distance_to([x.x, x.y]));
            for (n, p) in nearest.iter_mut().zip(&points) {
                *n = n.min((x.x - p[0]).hypot(x.y - p[1]));
            }
        });
        assert!(off_arc < 1e-9, "case {case}: the brake leaves the arc by {off_arc} m");
        assert!(driven <= arc.length() + 1e-9, "case {case}: drove {driven} m, arc {} m", arc.length());
        worst_surplus = worst_surplus.max(arc.length() - driven);
        for (n, p) in nearest.iter().zip(&points) {
            let d = arc.distance_to(*p);
            assert!(d <= n + 1e-9, "case {case}: arc {d}, sampled {n}");
        }
    }
    // The bound's surplus is the tail `v_h hold`: a few millimetres at most.
    assert!(worst_surplus < 5e-3, "the arc is {worst_surplus} m longer than the brake drives");
}

fn scenario_with(obstacles: Vec<scenario::Obstacle>, limit: f64) -> scenario::Scenario {
    let text =
        std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper-sim.toml")).unwrap();
    let mut s = scenario::Scenario::parse(&text, std::path::Path::new("paper-sim.toml")).unwrap();
    s.obstacles = obstacles;
    s.actuator.torque_limit_nm = limit;
    s.safe.torque_limit_nm = limit;
    s.plant.brake_torque_nm = limit;
    s
}

/// The check's clearance is a lower bound of the true one (the hold, then braking from the end
/// of the period and from the end of the hold), and a tight one.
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
        let predicted = filter.predict(&s, tau, false);
        let mut truth = disc.clearance([s.x, s.y]);
        let after = fine_hold(&s, tau, HOLD, |x| truth = truth.min(disc.clearance([x.x, x.y])));
        // Braking from the end of the period (the next step's fallback) and from the end of the
        // hold (the plant's own brake).
        let end_of_period = fine_period(&s, tau, |_| {});
        fine_brake(&end_of_period, limit, |x| truth = truth.min(disc.clearance([x.x, x.y])));
        fine_brake(&after, limit, |x| truth = truth.min(disc.clearance([x.x, x.y])));
        assert!(
            predicted.clearance <= truth + 1e-9,
            "case {case}: predicted {} > true {truth}",
            predicted.clearance
        );
        worst_slack = worst_slack.max(truth - predicted.clearance);
        let end = predicted.end_of_period;
        assert!(
            (end.x - end_of_period.x).hypot(end.y - end_of_period.y) < 1e-9,
            "case {case}: end of period off"
        );
    }
    // It gives up the chord bounds and the arc's tail surplus (`v_h hold`).
    assert!(worst_slack < 5e-3, "the bound gives up {worst_slack} m");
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
        let out = filter.filter(&s, nominal, f64::INFINITY, false);
        assert!(out.torques.max_abs() <= limit, "{:?} over {limit}", out.torques);
        assert!((0.0..=1.0).contains(&out.blend));
    }
}
