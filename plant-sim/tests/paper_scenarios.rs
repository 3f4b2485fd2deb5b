//! The closed loop against the paper's claims, on its two scenarios.

use controller::ControllerKind;
use plant_sim::offline::{Record, Summary, simulate, summarize};
use scenario::Scenario;

fn load(name: &str) -> Scenario {
    Scenario::load(format!("{}/../scenarios/{name}", env!("CARGO_MANIFEST_DIR"))).unwrap()
}

fn run(s: &Scenario, kind: ControllerKind, duration: f64) -> (Vec<Record>, Summary) {
    let records = simulate(s, kind, duration);
    let summary = summarize(s, kind, &records);
    println!("{}", summary.to_text());
    (records, summary)
}

/// Section 4.2: CLF-CBF-QP parks past the obstacle and never enters it; without the CBF row,
/// both other controllers drive through it.
#[test]
fn experiment_scenario_clf_cbf_qp_parks_and_stays_clear() {
    let s = load("paper-experiment.toml");
    let (records, summary) = run(&s, ControllerKind::ClfCbfQp, 30.0);
    let t5 = summary.t_reach_5cm_s.expect("never came within 5 cm");
    assert!(t5 < 8.0, "reached 5 cm only at {t5} s");
    let radius = s.obstacles[0].radius_m;
    assert!(
        summary.min_center_distance_m[0] >= radius,
        "came within {} m of the centre",
        summary.min_center_distance_m[0]
    );
    assert!(records.iter().all(|r| r.h0 > 0.0), "h0 went negative");
    assert!(summary.final_rho < s.controller.arrival_radius_m, "final rho {}", summary.final_rho);
    let final_speed = records.last().map(|r| r.v.abs() + r.omega.abs()).unwrap();
    assert!(final_speed < 1e-6, "still moving at the end: {final_speed}");
}

#[test]
fn experiment_scenario_nominal_and_clf_qp_enter_the_obstacle() {
    let s = load("paper-experiment.toml");
    for kind in [ControllerKind::Nominal, ControllerKind::ClfQp] {
        let (_, summary) = run(&s, kind, 30.0);
        assert!(summary.min_clearance_m[0] < 0.0, "{kind} stayed out of the obstacle");
        assert!(summary.t_reach_5cm_s.is_some(), "{kind} did not park");
    }
}

#[test]
fn simulation_scenario_nominal_and_clf_qp_enter_the_obstacle() {
    let s = load("paper-sim.toml");
    for kind in [ControllerKind::Nominal, ControllerKind::ClfQp] {
        let (_, summary) = run(&s, kind, 30.0);
        assert!(summary.min_clearance_m[0] < 0.0, "{kind} stayed out of the obstacle");
    }
}

fn max_state_difference(a: &[Record], b: &[Record], until: f64) -> f64 {
    a.iter()
        .zip(b)
        .take_while(|(r, _)| r.t <= until)
        .map(|(r, q)| {
            [(r.x - q.x), (r.y - q.y), (r.theta - q.theta), (r.v - q.v), (r.omega - q.omega)]
                .iter()
                .fold(0.0f64, |m, d| m.max(d.abs()))
        })
        .fold(0.0, f64::max)
}

/// The deterministic part of the simulation scenario (the note: the run turns chaotic after
/// about 5 s): for the first 4 s the trajectory is the converged solution of the sampled loop
/// (a ten times finer integrator agrees), it does not depend on 1e-12 changes of the start, and
/// it approaches the obstacle under the CBF without touching it.
#[test]
fn simulation_scenario_clf_cbf_qp_first_four_seconds_are_deterministic() {
    let s = load("paper-sim.toml");
    let reference = simulate(&s, ControllerKind::ClfCbfQp, 4.0);

    let mut fine = s.clone();
    fine.timing.max_substep_s /= 10.0;
    let d = max_state_difference(&reference, &simulate(&fine, ControllerKind::ClfCbfQp, 4.0), 4.0);
    assert!(d < 1e-9, "integrator not converged: {d:e}");

    let mut nudged = s.clone();
    nudged.initial.x_m += 1e-12;
    let d = max_state_difference(&reference, &simulate(&nudged, ControllerKind::ClfCbfQp, 4.0), 4.0);
    assert!(d < 1e-9, "a 1e-12 change of the start moved the first 4 s by {d:e}");

    assert!(reference.iter().all(|r| r.h0 > 0.0 && r.clearance > 0.0), "touched the obstacle before 4 s");
    let cbf_ticks = reference.iter().filter(|r| r.region.contains("cbf")).count();
    assert!(cbf_ticks > reference.len() / 2, "the CBF row was active on only {cbf_ticks} ticks");
    let at_4s = reference.last().unwrap();
    assert!(
        at_4s.clearance < 0.05 && at_4s.v.abs() < 0.05,
        "not braking against the obstacle at 4 s: {at_4s:?}"
    );
}

/// What comes after 4 s is reported as statistics over starts 1e-12 apart: the loop leaks a few
/// cm into the obstacle, chatters along it and escapes at times that differ by seconds.
#[test]
fn simulation_scenario_clf_cbf_qp_after_four_seconds_statistically() {
    let s = load("paper-sim.toml");
    let mut park_times = Vec::new();
    let mut clearances = Vec::new();
    for k in 0..12 {
        let mut nudged = s.clone();
        nudged.initial.x_m += k as f64 * 1e-12;
        let records = simulate(&nudged, ControllerKind::ClfCbfQp, 30.0);
        let summary = summarize(&nudged, ControllerKind::ClfCbfQp, &records);
        park_times.push(summary.t_reach_5cm_s.unwrap_or(f64::INFINITY));
        clearances.push(summary.min_clearance_m[0]);
    }
    let (t_min, t_max) = park_times.iter().fold((f64::INFINITY, 0.0f64), |(a, b), &t| (a.min(t), b.max(t)));
    let (c_min, c_max) =
        clearances.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), &c| (a.min(c), b.max(c)));
    println!(
        "12 starts 1e-12 apart: reach 5 cm in [{t_min:.2}, {t_max:.2}] s; min clearance in [{c_min:.4}, {c_max:.4}] m"
    );
    println!("park times {park_times:.2?}");
    assert!(t_max < 30.0, "a run did not park within 30 s");
    assert!(t_max - t_min > 1.0, "no sensitivity to the start: the run is not chaotic as documented");
    // The sampled loop leaks into the obstacle by a few cm, never drives through it as the
    // nominal law does (about 0.2 m deep).
    assert!(c_max < 0.0 && c_min > -0.06, "leak outside the documented few cm: [{c_min}, {c_max}]");
}

/// The `safe` mode on both of the paper's scenarios: parks, never inside the margin, never above
/// its torque limit. On the simulation scenario, where the paper's law comes to rest on the
/// boundary, it goes around the obstacle.
#[test]
fn safe_mode_parks_on_both_paper_scenarios_with_clearance() {
    for name in ["paper-sim.toml", "paper-experiment.toml"] {
        let s = load(name);
        let (records, summary) = run(&s, ControllerKind::Safe, 30.0);
        let t5 = summary.t_reach_5cm_s.unwrap_or_else(|| panic!("{name}: never came within 5 cm"));
        assert!(t5 < 10.0, "{name}: reached 5 cm only at {t5} s");
        assert!(summary.final_rho < s.controller.arrival_radius_m, "{name}: final rho {}", summary.final_rho);
        let least = summary.min_clearance_m[0];
        assert!(least >= s.safe.margin_m - 1e-6, "{name}: clearance {least} inside the margin");
        let limit = s.safe.torque_limit_nm.min(s.actuator.torque_limit_nm);
        assert!(
            records.iter().all(|r| r.tau_l.abs() <= limit && r.tau_r.abs() <= limit),
            "{name}: over {limit} N m"
        );
        assert!(
            records.iter().any(|r| r.region == controller::ActiveRegion::Around.name()),
            "{name}: never went around the obstacle"
        );
    }
}
