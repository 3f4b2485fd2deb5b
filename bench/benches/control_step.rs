//! One control step (CLF-CBF-QP) against a general QP solver on the same states.
//!
//! The states are recorded from the offline simulator on the experiment scenario (every tick of
//! a 10 s run: approach, CBF active, parking, hold). Three timings per state:
//! - `controller_step`: the whole step (goal frame, angles, CLF and CBF terms, Theorem 1,
//!   torques);
//! - `closed_form_qp`: Theorem 1 alone, on the QP rows the step built;
//! - `clarabel_qp`: Clarabel solving the same QP from scratch (setup and solve), as a general
//!   solver would be used in the loop;
//! - `safe_step`: the `safe` mode's whole step (route, nominal, filter with its held-interval
//!   checks) on the states of its own 10 s run on the same scenario;
//! - `safe_step_10_bodies`: the same with ten people around the path (`ten_people`), their
//!   discs handed over before every step as the daemon does.
//!
//! After criterion's figures (means over whole runs), each `safe` variant is timed step by
//! step, and its p50, p99 and max printed: the goal for the step with ten bodies is a p99 of
//! 10 us (`docs/bodies.md`).
//!
//! Run: `cargo bench -p bench --bench control_step`.

use std::hint::black_box;
use std::time::Instant;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT};
use controller::qp::{self, Row};
use controller::safe::bodies::Reach;
use controller::{ActiveRegion, Controller, ControllerKind, Measurement};
use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use scenario::Scenario;

struct Recorded {
    scenario: Scenario,
    states: Vec<Measurement>,
    safe_states: Vec<Measurement>,
    /// The QP of each state that ran one (not the hold law): CLF row with gamma_f, CBF row.
    qps: Vec<(Row, Row)>,
}

fn record() -> Recorded {
    let scenario =
        Scenario::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper-experiment.toml")).unwrap();
    let states_of = |kind| -> Vec<Measurement> {
        plant_sim::offline::simulate(&scenario, kind, 10.0)
            .iter()
            .map(|r| Measurement { x: r.x, y: r.y, theta: r.theta, v: r.v, omega: r.omega })
            .collect()
    };
    let states = states_of(ControllerKind::ClfCbfQp);
    let safe_states = states_of(ControllerKind::Safe);
    let mut controller = Controller::new(ControllerKind::ClfCbfQp, &scenario);
    let qps = states
        .iter()
        .filter_map(|m| {
            let d = controller.step(m).diag;
            (d.region != ActiveRegion::Hold).then(|| {
                (Row { a: qp::gamma_f(d.a1, scenario.controller.gamma), b: d.b1 }, Row { a: d.a2, b: d.b2 })
            })
        })
        .collect();
    Recorded { scenario, states, safe_states, qps }
}

fn clarabel_solve(clf: Row, cbf: Row, m: f64) -> [f64; 4] {
    let p = CscMatrix::from(&[
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, m, 0.0],
        [0.0, 0.0, 0.0, m],
    ]);
    let a = CscMatrix::from(&[[clf.b[0], clf.b[1], clf.b[0], clf.b[1]], [cbf.b[0], cbf.b[1], 0.0, 0.0]]);
    let b = [-clf.a, -cbf.a];
    let settings = DefaultSettingsBuilder::default().verbose(false).build().unwrap();
    let mut solver = DefaultSolver::new(&p, &[0.0; 4], &a, &b, &[NonnegativeConeT(2)], settings).unwrap();
    solver.solve();
    let x = &solver.solution.x;
    [x[0], x[1], x[2], x[3]]
}

/// Ten people on a ring of 2.5 m around the middle of the path, each last seen 20 ms before the
/// pose: none blocks the way, so every one is checked at every node of every candidate.
fn ten_people(s: &Scenario) -> Vec<Reach> {
    let person = &s.bodies.person;
    let age_s = 0.02;
    (0..10)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 10.0;
            Reach {
                centre: [-0.5 + 2.5 * a.cos(), 0.7 + 2.5 * a.sin()],
                radius: person.radius_m + s.bodies.position_error_m + person.max_speed_mps * age_s,
                speed: person.max_speed_mps,
                extra_margin: person.margin_m - s.safe.margin_m,
                new: false,
            }
        })
        .collect()
}

/// One run over `states`, each step timed alone [ns], `bodies` handed over before each.
fn step_times(s: &Scenario, states: &[Measurement], bodies: &[Reach], out: &mut Vec<u64>) {
    let mut controller = Controller::new(ControllerKind::Safe, s);
    for m in states {
        let t = Instant::now();
        if !bodies.is_empty() {
            controller.set_bodies(bodies, false);
        }
        black_box(controller.step(black_box(m)));
        out.push(t.elapsed().as_nanos() as u64);
    }
}

fn print_percentiles(name: &str, s: &Scenario, states: &[Measurement], bodies: &[Reach]) {
    let mut ns = Vec::with_capacity(states.len() * 200);
    for _ in 0..200 {
        step_times(s, states, bodies, &mut ns);
    }
    ns.sort_unstable();
    let at = |p: f64| ns[((ns.len() - 1) as f64 * p).round() as usize] as f64 * 1e-3;
    println!(
        "{name}: {} steps timed one by one: p50 {:.2} us, p99 {:.2} us, max {:.1} us",
        ns.len(),
        at(0.5),
        at(0.99),
        at(1.0)
    );
}

fn bench(c: &mut Criterion) {
    let rec = record();
    let m = rec.scenario.controller.m;
    let mut group = c.benchmark_group("control_step");

    group.throughput(Throughput::Elements(rec.states.len() as u64));
    group.bench_function("controller_step", |b| {
        b.iter(|| {
            let mut controller = Controller::new(ControllerKind::ClfCbfQp, &rec.scenario);
            for s in &rec.states {
                black_box(controller.step(black_box(s)));
            }
        })
    });

    group.throughput(Throughput::Elements(rec.safe_states.len() as u64));
    group.bench_function("safe_step", |b| {
        b.iter(|| {
            let mut controller = Controller::new(ControllerKind::Safe, &rec.scenario);
            for s in &rec.safe_states {
                black_box(controller.step(black_box(s)));
            }
        })
    });

    let people = ten_people(&rec.scenario);
    group.bench_function("safe_step_10_bodies", |b| {
        b.iter(|| {
            let mut controller = Controller::new(ControllerKind::Safe, &rec.scenario);
            for s in &rec.safe_states {
                controller.set_bodies(&people, false);
                black_box(controller.step(black_box(s)));
            }
        })
    });

    group.throughput(Throughput::Elements(rec.qps.len() as u64));
    group.bench_function("closed_form_qp", |b| {
        b.iter(|| {
            for &(clf, cbf) in &rec.qps {
                black_box(qp::closed_form(black_box(clf), Some(black_box(cbf)), m));
            }
        })
    });
    group.sample_size(10);
    group.bench_function("clarabel_qp", |b| {
        b.iter(|| {
            for &(clf, cbf) in &rec.qps {
                black_box(clarabel_solve(black_box(clf), black_box(cbf), m));
            }
        })
    });
    group.finish();

    print_percentiles("safe_step", &rec.scenario, &rec.safe_states, &[]);
    print_percentiles("safe_step_10_bodies", &rec.scenario, &rec.safe_states, &people);
}

criterion_group!(benches, bench);
criterion_main!(benches);
