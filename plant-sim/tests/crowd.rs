//! A fixed sample of every moving-bodies cell (seed 2; `docs/bodies.md` has the full table): no
//! contact and no class margin entered while the robot moves, in every cell within the
//! assumptions; the cells whose people break their declared speed are seen to (breaches) and
//! reported. A body far away changes nothing.

use plant_sim::crowd::{Crowd, Sight};
use plant_sim::montecarlo::{DURATION_S, crowd, crowd_report};
use plant_sim::offline::simulate_with;
use scenario::{BodyClass, ControllerKind, Motion, Scenario, SimulatedBody};

const SEED: u64 = 2;
const RUNS: u64 = 4;

fn base() -> Scenario {
    Scenario::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper-sim.toml")).unwrap()
}

#[test]
fn no_contact_while_moving_in_any_cell_within_the_assumptions() {
    let cells = crowd::cells();
    let outcomes = crowd::run(&base(), SEED, RUNS, &cells);
    let summaries = crowd_report::summarize(&outcomes);
    println!("{}", crowd_report::markdown(&summaries, SEED));
    assert_eq!(summaries.len(), cells.len());
    for (cell, summary) in cells.iter().zip(&summaries) {
        assert_eq!(summary.runs, RUNS as usize);
        if cell.within_assumptions() {
            let bad: Vec<_> = outcomes
                .iter()
                .filter(|o| o.cell == summary.cell && (o.at_fault || o.in_margin_moving))
                .collect();
            assert!(bad.is_empty(), "{}: {bad:#?}", summary.cell);
            assert_eq!(summary.breaches, 0, "{}: a breach within the declared speed", summary.cell);
        } else {
            assert!(summary.breaches > 0, "{}: faster than declared, and not one breach", summary.cell);
        }
    }
}

#[test]
fn a_body_far_away_changes_nothing() {
    let s = crowd::draw_cell(&base(), SEED, &crowd::cells()[0], 0);
    let mut alone = s.clone();
    alone.bodies.simulated.clear();
    let mut far = alone.clone();
    let motion = Motion::ConstantVelocity { start_m: [40.0, 40.0], velocity_mps: [0.0, 0.0] };
    far.bodies.simulated.push(SimulatedBody { class: BodyClass::Person, motion });
    let mut crowd = Crowd::new(&far, 1, Sight::default(), 1.0);
    let (with, _) = simulate_with(&far, ControllerKind::Safe, DURATION_S, crowd.as_mut());
    let (without, _) = simulate_with(&alone, ControllerKind::Safe, DURATION_S, None);
    // Compared as text: the hold law's NaN diagnostics are not equal to themselves.
    assert_eq!(with.len(), without.len());
    let first = with.iter().zip(&without).position(|(a, b)| format!("{a:?}") != format!("{b:?}"));
    assert_eq!(first, None, "the runs part at tick {first:?}");
    assert_eq!(crowd.unwrap().tally.passive, 0);
}
