//! Moving bodies in the `safe` filter against independent oracles: the time-to-rest bound against
//! the re-planned brake integrated finely, the filter's verdicts against a fine integration of
//! the robot and the body, and one test per way a body's measurement can go wrong.

use controller::model::{State, rigid_body, rk4};
use controller::safe::backup::brake_torques;
use controller::safe::bodies::{Reach, Rest};
use controller::safe::filter::Filter;
use controller::safe::tracker::{Refusal, Seen, Tracker};
use controller::transform::Torques;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use scenario::{BodyClass, MAX_BODIES, Scenario};

const PERIOD: f64 = 1.0 / 330.0;
const HOLD: f64 = PERIOD + 3e-3;
const MS: u64 = 1_000_000;

fn scenario() -> Scenario {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper-sim.toml");
    let mut s = Scenario::load(path).unwrap();
    s.obstacles.clear();
    s
}

fn rest(s: &Scenario) -> Rest {
    Rest { speed: s.bodies.rest_speed_mps, axle: s.robot.axle_length_m, period: PERIOD }
}

/// The brake re-planned every `every` seconds (a period, a plant tick, faster), integrated in
/// 200 RK4 steps per re-plan: the first time the robot is at rest.
fn fine_time_to_rest(s: &Scenario, x0: State, limit: f64, every: f64) -> f64 {
    let r = rest(s);
    let (mut x, mut t) = (x0, 0.0);
    let h = every / 200.0;
    while !r.at_rest(x.v, x.omega) {
        let f = rigid_body(&s.robot, brake_torques(&s.robot, x.v, x.omega, limit, HOLD));
        for _ in 0..200 {
            x = rk4(&x, h, &f);
            t += h;
            if r.at_rest(x.v, x.omega) {
                return t;
            }
        }
        assert!(t < 60.0, "the brake never brought {x0:?} to rest");
    }
    t
}

#[test]
fn the_time_to_rest_bounds_the_replanned_brake() {
    let s = scenario();
    let r = rest(&s);
    let mut rng = StdRng::seed_from_u64(20);
    let mut slack_max: f64 = 0.0;
    for _ in 0..300 {
        let x0 = State {
            x: 0.0,
            y: 0.0,
            theta: 0.0,
            v: rng.random_range(-1.5..1.5),
            omega: rng.random_range(-6.0..6.0),
        };
        let limit = rng.random_range(0.2..1.0);
        let bound = r.time_to_rest(&s.robot, x0.v, x0.omega, limit, HOLD);
        for every in [PERIOD, 1e-3, PERIOD / 10.0] {
            let t = fine_time_to_rest(&s, x0, limit, every);
            assert!(
                t <= bound,
                "{x0:?} limit {limit}: at rest after {t} s, bound {bound} s (re-plan {every})"
            );
            slack_max = slack_max.max(bound - t);
        }
    }
    // Not vacuous: the bound is within two holds of the re-planned brake.
    assert!(slack_max < 2.0 * HOLD, "the bound is {slack_max} s loose");
}

fn reach(centre: [f64; 2], radius: f64, speed: f64) -> Reach {
    Reach { centre, radius, speed, extra_margin: 0.0, new: false }
}

#[test]
fn a_robot_at_rest_stays_at_rest_while_a_body_covers_it() {
    let s = scenario();
    let mut filter = Filter::new(&s);
    filter.set_bodies(&[reach([0.3, 0.0], 0.45, 1.6)]);
    let at_rest = State::default();
    let forward = Torques { left: 0.2, right: 0.2 };
    let out = filter.filter(&at_rest, forward, f64::INFINITY, false);
    assert_eq!((out.torques.left, out.torques.right), (0.0, 0.0), "{out:?}");
    assert!(!out.infeasible, "resting is always verified: {out:?}");
    // Away from it, the same robot may go.
    filter.set_bodies(&[reach([3.0, 0.0], 0.45, 1.6)]);
    assert_eq!(filter.filter(&at_rest, forward, f64::INFINITY, false).blend, 1.0);
}

#[test]
fn a_body_not_seen_yet_holds_the_robot_at_rest() {
    let s = scenario();
    let mut tracker = Tracker::new(&s, &[BodyClass::Person]);
    let mut out = [reach([0.0; 2], 0.0, 0.0); MAX_BODIES];
    let (n, _) = tracker.reaches(0, &mut out);
    assert!(!tracker.all_seen());
    let mut filter = Filter::new(&s);
    filter.set_bodies(&out[..n]);
    let out = filter.filter(&State::default(), Torques { left: 0.2, right: 0.2 }, f64::INFINITY, false);
    assert_eq!(out.blend, 0.0);
    assert_eq!((out.torques.left, out.torques.right), (0.0, 0.0));
}

#[test]
fn the_filter_enforces_the_speed_cap() {
    let s = scenario();
    let filter = Filter::new(&s);
    let fast = State { v: s.safe.max_speed_mps, ..State::default() };
    let out = filter.filter(&fast, Torques { left: 1.0, right: 1.0 }, f64::INFINITY, false);
    assert!(out.blend < 1.0 && !out.prediction.too_fast, "{out:?}");
}

/// The closed loop against a body walking straight at the robot's path, integrated finely: while
/// the robot moves (faster than rest), its centre never comes within the class's radius and
/// margin of the body's true position. The filter sees the body through the tracker at 330 Hz
/// with bounded noise.
#[test]
fn no_contact_while_moving_with_a_person_crossing() {
    let s = scenario();
    let limits = *s.bodies.limits(BodyClass::Person);
    let e = s.bodies.position_error_m;
    let mut rng = StdRng::seed_from_u64(7);
    let mut passive = 0;
    for case in 0..40 {
        let mut tracker = Tracker::new(&s, &[BodyClass::Person]);
        let mut filter = Filter::new(&s);
        let speed = rng.random_range(0.2..limits.max_speed_mps);
        let cross_at = rng.random_range(0.3..1.5);
        // The person walks along y from below, across the robot's line (y = 0).
        let start = [cross_at, -rng.random_range(1.0..2.5)];
        let body = |t: f64| [start[0], start[1] + speed * t];
        let mut x = State::default();
        let mut guaranteed = f64::INFINITY;
        let mut reaches = [reach([0.0; 2], 0.0, 0.0); MAX_BODIES];
        for k in 0..(3.0 / PERIOD) as u64 {
            let t_ns = k * 1_000_000_000 / 330;
            let t = t_ns as f64 * 1e-9;
            let p = body(t);
            // Within the error bound in norm.
            let a = e / 2f64.sqrt();
            let noisy = [p[0] + rng.random_range(-a..a), p[1] + rng.random_range(-a..a)];
            assert_eq!(tracker.observe(0, noisy, t_ns, t_ns), Seen::Accepted);
            let (n, breach) = tracker.reaches(t_ns, &mut reaches);
            filter.set_bodies(&reaches[..n]);
            let nominal = Torques { left: 0.15, right: 0.15 };
            let out = filter.filter(&x, nominal, guaranteed, breach);
            guaranteed = out.prediction.obstacles_clearance;
            let f = rigid_body(&s.robot, out.torques);
            let h = PERIOD / 100.0;
            for i in 1..=100 {
                x = rk4(&x, h, &f);
                let q = body(t + i as f64 * h);
                let gap = (x.x - q[0]).hypot(x.y - q[1]) - limits.radius_m;
                if gap < limits.margin_m {
                    let r = rest(&s);
                    assert!(
                        r.at_rest(x.v, x.omega),
                        "case {case}: within {gap} m of the person while moving at {} m/s",
                        x.v
                    );
                    passive += 1;
                }
            }
        }
    }
    // The person walks into a waiting robot in some cases: contact is passive there.
    println!("fine points inside the margin, robot at rest: {passive}");
}

#[test]
fn a_body_faster_than_declared_is_a_breach() {
    let s = scenario();
    let v = s.bodies.person.max_speed_mps;
    let e = s.bodies.position_error_m;
    let mut t = Tracker::new(&s, &[BodyClass::Person]);
    assert_eq!(t.observe(0, [0.0, 0.0], 0, 0), Seen::Accepted);
    // 10 ms at exactly the declared speed plus both errors: allowed to the last bit.
    let edge = v * 0.01 + 2.0 * e;
    assert_eq!(t.observe(0, [edge, 0.0], 10 * MS, 10 * MS), Seen::Accepted);
    let Seen::Breach { excess_m } = t.observe(0, [edge + v * 0.01 + 2.0 * e + 1e-3, 0.0], 20 * MS, 20 * MS)
    else {
        panic!("not a breach")
    };
    // 1 mm outside the last one's disc; against the first (the anchor) the two errors count
    // once, not twice.
    assert!((excess_m - (2.0 * e + 1e-3)).abs() < 1e-12, "{excess_m}");
    let mut out = [reach([0.0; 2], 0.0, 0.0); MAX_BODIES];
    assert!(t.reaches(20 * MS, &mut out).1, "the breach asks to brake");
    assert!(!t.reaches(20 * MS, &mut out).1, "once");
    assert_eq!((t.counts.accepted, t.counts.breaches), (3, 1));
}

#[test]
fn bad_measurements_are_refused_and_counted() {
    let s = scenario();
    let mut t = Tracker::new(&s, &[BodyClass::Robot]);
    assert_eq!(t.observe(0, [f64::NAN, 0.0], 0, 0), Seen::Refused(Refusal::NotFinite));
    assert_eq!(t.observe(0, [0.0, 0.0], 5, 4), Seen::Refused(Refusal::FromTheFuture));
    assert_eq!(t.observe(1, [0.0, 0.0], 0, 0), Seen::Refused(Refusal::UnknownBody));
    assert_eq!(t.observe(0, [0.0, 0.0], 5, 5), Seen::Accepted);
    assert_eq!(t.observe(0, [0.0, 0.0], 5, 6), Seen::Refused(Refusal::NotNewer));
    assert_eq!(t.observe(0, [0.0, 0.0], 4, 6), Seen::Refused(Refusal::NotNewer));
    assert_eq!((t.counts.accepted, t.counts.refused), (1, 5));
}

#[test]
fn a_lost_body_keeps_growing_in_the_middle_and_leaves_at_the_edge() {
    let s = scenario();
    let lost_ns = (s.bodies.person.lost_after_ms * 1e6) as u64;
    let e = s.bodies.position_error_m;
    let mut t = Tracker::new(&s, &[BodyClass::Person, BodyClass::Person, BodyClass::Person]);
    let x_edge = s.bodies.volume.x_max_m - 0.1;
    // Body 0 stands in the middle, body 1 walks out through the edge at 1 m/s, body 2 stands
    // at the edge, its measurements jittering by the whole error bound towards the outside.
    for k in 0..=2u64 {
        let at = k * 100 * MS;
        t.observe(0, [0.0, 1.0], at, at);
        t.observe(1, [x_edge - 0.2 + 0.1 * k as f64, 0.0], at, at);
        t.observe(2, [x_edge + if k % 2 == 1 { 2.0 * e } else { 0.0 }, 1.0], at, at);
    }
    let last = 200 * MS;
    let mut out = [reach([0.0; 2], 0.0, 0.0); MAX_BODIES];
    assert_eq!(t.reaches(last + lost_ns, &mut out).0, 3, "not lost at exactly lost_after_ms");
    assert_eq!((t.counts.lost, t.counts.left), (0, 0));
    let (n, _) = t.reaches(last + lost_ns + 1, &mut out);
    assert_eq!(n, 2, "the body walking out has left, the one standing at the edge has not");
    assert_eq!((t.counts.lost, t.counts.left), (2, 1));
    let grown = s.bodies.person.radius_m + e + 1.6 * (lost_ns + 1) as f64 * 1e-9;
    assert_eq!(out[0].centre, [0.0, 1.0]);
    assert!((out[0].radius - grown).abs() < 1e-12, "{} vs {grown}", out[0].radius);
    // Seen again: new, and no longer lost.
    let again = last + lost_ns + 2;
    t.observe(0, [0.0, 1.0], again, again);
    t.reaches(again, &mut out);
    assert!(out[0].new);
    t.reaches(again + 1, &mut out);
    assert!(!out[0].new);
}

#[test]
fn a_body_captured_after_the_pose_grows_by_the_difference_too() {
    let s = scenario();
    let mut t = Tracker::new(&s, &[BodyClass::Robot]);
    t.observe(0, [1.0, 1.0], 10 * MS, 10 * MS);
    let mut out = [reach([0.0; 2], 0.0, 0.0); MAX_BODIES];
    t.reaches(4 * MS, &mut out);
    let want = s.bodies.robot.radius_m + s.bodies.position_error_m + s.bodies.robot.max_speed_mps * 0.006;
    assert!((out[0].radius - want).abs() < 1e-12, "{} vs {want}", out[0].radius);
}

#[test]
fn a_body_appearing_in_the_way_of_the_brake_makes_the_robot_brake() {
    let s = scenario();
    let mut filter = Filter::new(&s);
    let moving = State { v: 0.5, ..State::default() };
    let nominal = Torques { left: 0.0, right: 0.0 };
    let mut body = reach([0.5, 0.0], 0.45, 1.6);
    body.new = true;
    filter.set_bodies(&[body]);
    let out = filter.filter(&moving, nominal, f64::INFINITY, false);
    assert!(out.appeared_close && out.blend == 0.0, "{out:?}");
    let brake = brake_torques(&s.robot, 0.5, 0.0, filter.limit, HOLD);
    assert_eq!((out.torques.left, out.torques.right), (brake.left, brake.right));
    // Far away it is just a new body.
    body.centre = [5.0, 0.0];
    filter.set_bodies(&[body]);
    assert!(!filter.filter(&moving, nominal, f64::INFINITY, false).appeared_close);
}
