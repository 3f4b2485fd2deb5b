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
//!   checks) on the states of its own 10 s run on the same scenario.
//!
//! Run: `cargo bench -p bench --bench control_step`.

use std::hint::black_box;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT};
use controller::qp::{self, Row};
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
}

criterion_group!(benches, bench);
criterion_main!(benches);
