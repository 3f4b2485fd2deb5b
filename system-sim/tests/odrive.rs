//! The system with its wheels behind an ODrive, in virtual time: the actuator's core driving
//! the emulator's device model and robot.

use system_sim::suite::odrive_scenario;
use system_sim::{bounds::Bounds, check, config::SimConfig, kernel, schedule, vopr};

/// With no fault, the robot parks behind the ODrive as behind the simulated plant, every
/// invariant holds, and a seed replays to the bit.
#[test]
fn the_odrive_system_parks_and_replays_bit_for_bit() {
    let s = odrive_scenario();
    let cfg = SimConfig { duration_ns: 20_000_000_000, ..SimConfig::default() };
    let a = kernel::run(&s, &cfg, &[]);
    assert_eq!(check::all(&s, &Bounds::of(&s, &cfg), &a), vec![]);
    let end = a.odrive_end.as_ref().expect("the ODrive's report");
    assert!(end.end.final_rho_m < plant_sim::montecarlo::PARKED_M, "{:?}", end.end);
    assert_eq!(end.odrive.counters.watchdog_expiries, 0);
    assert!(a.held.iter().all(|h| h.to_ns == h.from_ns || h.torques == Default::default()));
    let b = kernel::run(&s, &cfg, &[]);
    assert_eq!(a.digest, b.digest);
}

/// An actuator killed at speed: the ODrive cannot brake without its host, the robot coasts,
/// and here into an obstacle before the actuator is back. Reported (the motion held), not
/// judged as the safe mode's, and not hidden: VOPR found it (`docs/simulation.md`).
#[test]
fn an_actuator_killed_at_speed_lets_the_robot_coast_and_it_is_reported() {
    let s = vopr::Schedule::draw(&odrive_scenario(), 104411, Some(&[0]));
    assert_eq!(schedule::to_text(&s.faults), "kill:actuator@1.4877201580000001+432", "the generator changed");
    let trace = kernel::run(&s.scenario, &s.cfg, &s.faults);
    assert_eq!(vopr::judge(&s), vec![]);
    let c = check::clearance(&s.scenario, &trace);
    assert!(c.held_m < -0.05, "{c:?}");
    assert!(c.driven_m > 0.0, "{c:?}");
    // The drive held zero torque (the TRACK in force asked for none) until the actuator came
    // back: a coast.
    let from = s.cfg.start_ns + s.faults[0].at_ns;
    let held: Vec<_> = trace.held.iter().filter(|h| h.from_ns >= from && h.to_ns > h.from_ns).collect();
    assert!(!held.is_empty() && held.iter().all(|h| h.torques == Default::default()), "{held:?}");
    assert_eq!(held.last().map(|h| h.to_ns), Some(from + 432_000_000));
}

/// With an ODrive even a run with no fault, the pose exact and no delay, is not the safe mode's
/// own model: the device rounds the wheel speeds and the torques. VOPR found this one 6 um
/// inside the margin; the obstacles are judged at their boundary with an ODrive.
#[test]
fn the_odrives_rounding_eats_into_the_margin_not_the_obstacle() {
    let seed = 4259414380645800043;
    let s = vopr::Schedule::draw(&odrive_scenario(), seed, Some(&[]));
    assert!(s.faults.is_empty() && s.cfg.compute_ns == 0 && s.scenario.mocap.position_noise_m == 0.0);
    assert_eq!(vopr::judge(&s), vec![]);
    let trace = kernel::run(&s.scenario, &s.cfg, &s.faults);
    let c = check::clearance(&s.scenario, &trace);
    assert!(c.driven_m > 0.0 && c.driven_m < s.scenario.safe.margin_m - 1e-6, "{c:?}");
}
