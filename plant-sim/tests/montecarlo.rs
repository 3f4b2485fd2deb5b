//! A fixed sample of the Monte Carlo family (seed 2, scenarios 0 to 99; the mode's parameters
//! were tuned on seed 1, so this sample is out of it): the `safe` mode never
//! enters an obstacle, never asks for more torque than the motors have, and parks; the paper's
//! law, on the same scenarios, does not.

use plant_sim::montecarlo::{self, report};
use scenario::{ControllerKind, Scenario};

const SEED: u64 = 2;

#[test]
fn safe_mode_on_a_fixed_sample_of_100_scenarios() {
    let base = Scenario::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper-sim.toml")).unwrap();
    let outcomes = montecarlo::run(&base, SEED, 100, &[ControllerKind::ClfCbfQp, ControllerKind::Safe]);
    let summaries = report::summarize(&outcomes);
    println!("{}", report::markdown(&summaries, SEED));
    let by = |k: ControllerKind| summaries.iter().find(|s| s.controller == k.name()).unwrap();
    let safe: Vec<_> = outcomes.iter().filter(|o| o.controller == ControllerKind::Safe.name()).collect();
    assert_eq!(safe.len(), 100);
    for o in &safe {
        assert!(
            o.min_clearance_m >= 0.0,
            "scenario {} entered an obstacle: {} m",
            o.index,
            o.min_clearance_m
        );
        assert!(
            o.peak_torque_nm <= o.torque_limit_nm,
            "scenario {}: {} N m over {}",
            o.index,
            o.peak_torque_nm,
            o.torque_limit_nm
        );
        assert_eq!(o.clipped_ticks, 0, "scenario {}", o.index);
        assert!(!o.stuck, "scenario {} stuck at a boundary", o.index);
    }
    // The goal is 99% parked over 1,000 scenarios (docs/safety.md gives the measured share); on this
    // sample of 100 it parks every one.
    assert!(by(ControllerKind::Safe).parked_pct >= 99.0, "parked {}%", by(ControllerKind::Safe).parked_pct);
    // The comparison is real: the paper's law penetrates and gets stuck on these scenarios.
    let paper = by(ControllerKind::ClfCbfQp);
    assert!(paper.penetrated_pct >= 5.0 && paper.stuck_pct >= 5.0, "{paper:?}");
}
