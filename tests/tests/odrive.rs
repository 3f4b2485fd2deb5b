//! The whole system on an emulated ODrive: the actuator process drives `plant-sim
//! odrive-emulator` over a pseudo-terminal with the ASCII protocol, and the emulator integrates
//! the robot from the torques its axes produce. One test per failure mode of the device; each
//! STOP is held to a bound derived from the configured deadlines, late only by the machine's
//! measured stalls.

use std::path::PathBuf;
use std::time::Duration;

use ipc_types::messages::{ActuatorFeedback, PlantMode, TorqueCommand};
use scenario::Scenario;
use tests::faults::{Bounds, check_reaction, commands, first_acting_after, first_stop_after, result_row};
use tests::held::{
    acting_at, explained_run, first_judged, judged, not_driven, parked_unless_held, run_parked_unless_held,
};
use tests::odrive_system::OdriveSystem;
use tests::system::{Harness, Recording, report, serial, workspace};

/// The emulated-ODrive example with `extra` TOML appended, in the run directory.
fn scenario(h: &Harness, extra: &str) -> (PathBuf, Scenario) {
    let base = std::fs::read_to_string(workspace().join("scenarios/odrive-emulated.toml")).unwrap();
    let path = h.dir.join("scenario.toml");
    std::fs::write(&path, format!("{base}\n{extra}\n")).unwrap();
    let s = Scenario::load(&path).unwrap();
    (path, s)
}

/// The last feedback not marked as a fault, published before `before_ns`.
fn last_good_feedback(rec: &Recording, before_ns: u64) -> ActuatorFeedback {
    rec.feedback
        .iter()
        .map(|(_, f)| *f)
        .rfind(|f| f.plant_mode != PlantMode::Fault as u8 && f.time_ns < before_ns)
        .expect("good feedback before the fault")
}

/// The daemon's STOP for feedback that ended (lost, garbled or marked as a fault) at the last
/// good one: within its maximum age plus a frame.
fn check_stop_after(
    rec: &Recording,
    cmds: &[TorqueCommand],
    last_good: &ActuatorFeedback,
    b: &Bounds,
) -> TorqueCommand {
    let stop = first_stop_after(cmds, last_good.time_ns).expect("no STOP after the feedback ended");
    check_reaction(
        "STOP after the last good feedback",
        last_good.time_ns,
        stop.publish_time_ns,
        b.feedback_stop_ns(),
        &rec.stalls,
    );
    stop
}

/// One actuator cycle at the slowest (no command: the idle cycle) with its replies' timeouts.
fn cycle_ns(s: &Scenario) -> u64 {
    let o = &s.hardware.odrive;
    ((o.idle_cycle_ms + 3.0 * o.reply_timeout_ms) * 1e6) as u64
}

/// The emulated axes at the end: idle, no torque set, no watchdog armed (a clean stop).
fn assert_axes_idle(odrive: &serde_json::Value) {
    for (i, a) in odrive["axes"].as_array().unwrap().iter().enumerate() {
        assert_eq!(a["current_state"], odrive::state::IDLE, "axis{i}: {a}");
        assert_eq!(a["input_torque"], 0.0, "axis{i}: {a}");
    }
}

#[test]
fn the_system_parks_on_the_emulated_odrive_and_leaves_its_axes_idle() {
    let _serial = serial();
    first_judged("odrive park", |attempt| {
        let h = Harness::new(&format!("odrive-park-{attempt}"));
        let (path, s) = scenario(&h, "");
        let (run, summary) = h.supervise(&path, 12);
        assert!(
            summary["min_obstacle_clearance_m"].as_f64().unwrap() > 0.0,
            "touched the obstacle: {summary}"
        );
        let explained = explained_run("odrive park", &run, &s, &summary);
        assert_eq!(summary["feedback_rejected"], 0, "{summary}");
        for name in ["odrive-emulator", "actuator", "daemon", "mocap-bridge"] {
            assert_eq!(summary["exit_status"][name]["status"], 0, "{name}: {summary}");
        }
        let actuator = report(&run, "actuator.json");
        assert_eq!(actuator["deactivated"], true, "{actuator}");
        // The ODrive's watchdog fires only when the host went silent longer than its timeout: on
        // these VMs, only in a machine stall that long (less the two idle cycles a working
        // actuator may be silent) between the axis's last feed and its disarm (on a run the
        // probe's stalls can judge). Each firing is an axis fault, re-armed.
        let o = &s.hardware.odrive;
        let plant = report(&run, "plant.json");
        let stalls =
            stall_probe::Report::read(&run.join(stall_probe::REPORT_FILE)).expect("the run's stalls");
        for a in plant["odrive"]["axes"].as_array().unwrap() {
            let (fed, disarmed) =
                (a["fed_before_disarm_ns"].as_u64().unwrap(), a["disarmed_at_ns"].as_u64().unwrap());
            if explained && disarmed > 0 {
                let stalled_ms = stalls.overlap_ns(fed, disarmed) as f64 * 1e-6;
                assert!(
                    stalled_ms >= o.watchdog_timeout_ms - 2.0 * o.idle_cycle_ms,
                    "an axis disarmed {} ms after its last feed, with only {stalled_ms} ms of machine stall in between: {a}",
                    (disarmed - fed) as f64 * 1e-6
                );
            }
        }
        assert_eq!(
            actuator["faults_axis"], actuator["rearms"],
            "every axis fault a watchdog's, re-armed: {actuator}"
        );
        assert_eq!(actuator["faults_unreachable"], 0, "{actuator}");
        let odrive = &plant["odrive"];
        assert_axes_idle(odrive);
        for a in odrive["axes"].as_array().unwrap() {
            assert_eq!((a["error"].as_u64(), a["enable_watchdog"].as_bool()), (Some(0), Some(false)), "{a}");
            assert!(
                a["vel_limit"].as_f64().unwrap() > s.max_wheel_speed_radps() / std::f64::consts::TAU,
                "{a}"
            );
        }
        assert_eq!(odrive["counters"]["bad_checksum"], 0, "{odrive}");
        // Every torque the actuator wrote reached the device, every reply the device sent was read
        // (but for the link's own losses, counted on both sides).
        let link = &actuator["hardware"]["link"];
        assert_eq!(link["requests"], odrive["counters"]["lines"], "{link} {odrive}");
        assert_eq!(link["bad_checksum"], 0, "{link}");
        println!(
            "command to written p50 {} us, p99 {} us; feedback requested to published p50 {} us, p99 {} us",
            actuator["command_to_written"]["p50_us"],
            actuator["command_to_written"]["p99_us"],
            actuator["request_to_published"]["p50_us"],
            actuator["request_to_published"]["p99_us"]
        );
        assert_eq!(h.leftovers(), Vec::<String>::new(), "iceoryx2 resources left after a clean stop");
        assert!(!h.dir.join("run/odrive.pty").exists(), "the emulator's link is removed at its exit");
        if !explained || !run_parked_unless_held("odrive park", &run, &s, &summary) {
            return None;
        }
        Some(())
    });
}

/// A fault of the emulated ODrive, started once the robot is being driven; `observe` more
/// seconds after it, then the system stopped. None if the robot was never driven, on a machine
/// that stood still too much of the run ([`not_driven`]).
fn with_fault(name: &str, fault: &str, observe_s: f64) -> Option<(Harness, Scenario, Recording)> {
    let h = Harness::new(name);
    let (path, s) = scenario(&h, &format!("[[faults]]\n{fault}"));
    let rec = h.record();
    let system = OdriveSystem::start(&h, &path, true);
    if !h.driven_within(Duration::from_secs(2), 0.1) {
        let rec = rec.finish();
        system.stop_cleanly();
        not_driven(name, &rec.stalls);
        return None;
    }
    system.emulator.signal(libc::SIGUSR1);
    std::thread::sleep(Duration::from_secs_f64(observe_s));
    let rec = rec.finish();
    system.stop_cleanly();
    Some((h, s, rec))
}

fn window(plant: &serde_json::Value) -> (u64, u64) {
    let w = &plant["fault_windows_ns"][0];
    (w[0].as_u64().expect("the fault started"), w[1].as_u64().unwrap())
}

#[test]
fn an_unplugged_odrive_makes_the_daemon_stop_and_its_watchdog_disarm_the_axes() {
    let _serial = serial();
    let test = "ODrive unplugged";
    first_judged(test, |attempt| {
        let (h, s, rec) =
            with_fault(&format!("odrive-unplug-{attempt}"), "kind = \"odrive-unplug\"\nat_s = 0.0", 1.5)?;
        let b = Bounds::of(&s);
        let plant = report(&h.dir, "plant.json");
        let t0 = plant["unplugged_at_ns"].as_u64().expect("unplugged");
        let cmds = commands(&rec);
        // On a held run, only the checks that need no stall probe are judged.
        let judged = judged(test, &rec.stalls);
        // Judged only if the fault met the robot driven (after every check below).
        let acting = judged && acting_at(&cmds, &b, &rec.stalls, t0, test);
        // The actuator's next cycle fails on the closed device: no good feedback after it.
        let last_good = last_good_feedback(&rec, u64::MAX);
        check_reaction(
            "the actuator notices the unplug",
            t0,
            last_good.time_ns.max(t0),
            cycle_ns(&s),
            &rec.stalls,
        );
        let stop = check_stop_after(&rec, &cmds, &last_good, &b);
        let bound = cycle_ns(&s) + b.feedback_stop_ns();
        let reaction = check_reaction("STOP after the unplug", t0, stop.publish_time_ns, bound, &rec.stalls);
        assert!(first_acting_after(&cmds, stop.publish_time_ns).is_none(), "TRACK with the ODrive unplugged");
        // The device side: nothing reaches it any more, and its watchdog disarms both axes.
        let odrive = &plant["odrive"];
        assert_eq!(odrive["counters"]["watchdog_expiries"], 2, "{odrive}");
        let watchdog_ns = (s.hardware.odrive.watchdog_timeout_ms * 1e6) as u64;
        let tick_ns = (1e9 / s.plant.rate_hz) as u64;
        let mut disarms = Vec::new();
        for a in odrive["axes"].as_array().unwrap() {
            assert_eq!(a["error"], odrive::axis_error::WATCHDOG_TIMER_EXPIRED, "{a}");
            let (fed, disarmed) =
                (a["fed_before_disarm_ns"].as_u64().unwrap(), a["disarmed_at_ns"].as_u64().unwrap());
            let bound = watchdog_ns + tick_ns;
            disarms.push(check_reaction("the ODrive's watchdog disarms", fed, disarmed, bound, &rec.stalls));
        }
        let actuator = report(&h.dir, "actuator.json");
        assert_eq!(actuator["faults_unreachable"], 1, "{actuator}");
        assert!(actuator["reopens"].as_u64().unwrap() >= 1, "{actuator}");
        assert!(actuator["fault_at_end"].as_str().unwrap().contains("cannot be reached"), "{actuator}");
        assert!(h.log("actuator").contains("motor controller fault"), "the fault is logged");
        h.clean_dead_nodes();
        assert_eq!(h.leftovers(), Vec::<String>::new());
        if !acting {
            return None;
        }
        let why = "STOP (fault feedback refused, then stale); reopened every 500 ms, in vain";
        result_row("ODrive unplugged (pty closed)", Some(bound), &[reaction], why);
        let why = "both axes disarmed (limp), counted from the last command";
        result_row("ODrive unplugged: its watchdog", Some(watchdog_ns + tick_ns), &disarms, why);
        Some(())
    });
}

/// A window of bad replies (garbled or late): the feedback is lost from the window's start, the
/// daemon stops; after it the replies are good again, the daemon resumes and the robot parks.
fn bad_replies_stop_then_resume(name: &str, fault: &str, what: &str) {
    let _serial = serial();
    let test = what;
    first_judged(test, |attempt| {
        let (h, s, rec) = with_fault(&format!("{name}-{attempt}"), fault, 9.0)?;
        let b = Bounds::of(&s);
        let plant = report(&h.dir, "plant.json");
        let (t0, t1) = window(&plant);
        let cmds = commands(&rec);
        // On a held run, only the checks that need no stall probe are judged.
        let judged = judged(test, &rec.stalls);
        // Judged only if the fault met the robot driven (after every check below).
        let acting = judged && acting_at(&cmds, &b, &rec.stalls, t0, test);
        // Replies to requests that reached the device before the window are good; none to one
        // that reached it inside is (a cycle's slack at each end: the request's stamp is taken
        // before it travels).
        let cycle = cycle_ns(&s);
        let inside: Vec<u64> = rec
            .feedback
            .iter()
            .map(|(_, f)| f.time_ns)
            .filter(|&t| t > t0 + cycle && t + cycle + rec.stalls.overlap_ns(t, t1) < t1)
            .collect();
        assert!(inside.is_empty(), "feedback published from inside the window: {} samples", inside.len());
        let last_good = last_good_feedback(&rec, t0 + cycle);
        let stop = check_stop_after(&rec, &cmds, &last_good, &b);
        assert!(stop.publish_time_ns < t1, "the STOP came after the window");
        let bound = cycle + b.feedback_stop_ns();
        let reaction =
            check_reaction("STOP after the window began", t0, stop.publish_time_ns, bound, &rec.stalls);
        assert!(first_acting_after(&cmds, t1).is_some(), "the daemon never resumed");
        let actuator = report(&h.dir, "actuator.json");
        let link = &actuator["hardware"]["link"];
        let losses =
            ["timeouts", "bad_checksum", "malformed"].map(|k| link[k].as_u64().unwrap()).iter().sum::<u64>();
        assert!(losses > 0, "{link}");
        assert!(actuator["feedback_lost"].as_u64().unwrap() > 0, "{actuator}");
        assert_eq!(
            (actuator["faults_axis"].as_u64(), actuator["faults_unreachable"].as_u64()),
            (Some(0), Some(0))
        );
        assert!(plant["min_obstacle_clearance_m"].as_f64().unwrap() > 0.0, "{plant}");
        assert_axes_idle(&plant["odrive"]);
        h.clean_dead_nodes();
        assert_eq!(h.leftovers(), Vec::<String>::new());
        let rho = plant["final_rho_m"].as_f64().unwrap();
        if !acting || !parked_unless_held(name, &h.dir, &b, &rec.stalls, rho, t1) {
            return None;
        }
        result_row(
            what,
            Some(bound),
            &[reaction],
            "STOP (feedback lost, stale); resumed after the window, parked",
        );
        Some(())
    });
}

#[test]
fn garbled_replies_stop_the_robot_until_they_are_good_again() {
    bad_replies_stop_then_resume(
        "odrive-garbage",
        "kind = \"odrive-garbage\"\nat_s = 0.0\nduration_ms = 300.0",
        "ODrive replies garbled or cut, 300 ms",
    );
}

#[test]
fn a_slow_odrive_stops_the_robot_until_it_answers_in_time() {
    bad_replies_stop_then_resume(
        "odrive-slow",
        "kind = \"odrive-slow\"\nat_s = 0.0\nduration_ms = 300.0\noffset_ms = 5.0",
        "ODrive replies 5 ms late, 300 ms",
    );
}

#[test]
fn an_odrive_axis_error_stops_the_robot_and_is_latched() {
    let _serial = serial();
    let test = "ODrive axis error";
    first_judged(test, |attempt| {
        let (h, s, rec) =
            with_fault(&format!("odrive-error-{attempt}"), "kind = \"odrive-error\"\nat_s = 0.0", 1.5)?;
        let b = Bounds::of(&s);
        let plant = report(&h.dir, "plant.json");
        let (t0, _) = window(&plant);
        let cmds = commands(&rec);
        // On a held run, only the checks that need no stall probe are judged.
        let judged = judged(test, &rec.stalls);
        // Judged only if the fault met the robot driven (after every check below).
        let acting = judged && acting_at(&cmds, &b, &rec.stalls, t0, test);
        // The error bits are read for each wheel every fourth cycle.
        let last_good = last_good_feedback(&rec, u64::MAX);
        check_reaction(
            "the actuator reads the error",
            t0,
            last_good.time_ns.max(t0),
            4 * cycle_ns(&s),
            &rec.stalls,
        );
        let stop = check_stop_after(&rec, &cmds, &last_good, &b);
        let bound = 4 * cycle_ns(&s) + b.feedback_stop_ns();
        let reaction =
            check_reaction("STOP after the axis error", t0, stop.publish_time_ns, bound, &rec.stalls);
        assert!(first_acting_after(&cmds, stop.publish_time_ns).is_none(), "TRACK after an axis error");
        let actuator = report(&h.dir, "actuator.json");
        assert_eq!(actuator["faults_axis"], 1, "{actuator}");
        let why = actuator["fault_at_end"].as_str().unwrap();
        assert!(why.contains("axis0.error = 0x40") && why.contains("motor.error = 0x1"), "{why}");
        assert!(h.log("actuator").contains("axis0.error = 0x40"), "the fault is logged with its bits");
        // Both axes disarmed: the failed one by the device, the other by the actuator.
        let odrive = &plant["odrive"];
        assert_axes_idle(odrive);
        assert_eq!(odrive["axes"][0]["error"], odrive::axis_error::MOTOR_FAILED, "{odrive}");
        h.clean_dead_nodes();
        assert_eq!(h.leftovers(), Vec::<String>::new());
        if !acting {
            return None;
        }
        let why = "STOP; both axes disarmed; latched, its bits logged";
        result_row("ODrive axis error (motor failed)", Some(bound), &[reaction], why);
        Some(())
    });
}

/// The actuator frozen longer than the ODrive's watchdog: the device disarms both axes on its
/// own, the daemon stops on the feedback's silence; thawed, the actuator finds the watchdog's
/// error, re-arms, and the robot is driven again and parks.
#[test]
fn a_silent_host_trips_the_odrive_watchdog_and_is_rearmed() {
    let _serial = serial();
    let test = "actuator SIGSTOP for two watchdog timeouts";
    first_judged(test, |attempt| {
        let h = Harness::new(&format!("odrive-watchdog-{attempt}"));
        let (path, s) = scenario(&h, "");
        let b = Bounds::of(&s);
        let rec = h.record();
        let system = OdriveSystem::start(&h, &path, false);
        if !h.driven_within(Duration::from_secs(2), 0.1) {
            let rec = rec.finish();
            system.stop_cleanly();
            not_driven(test, &rec.stalls);
            return None;
        }
        system.actuator.signal(libc::SIGSTOP);
        let frozen = ipc_types::clock::monotonic_ns();
        std::thread::sleep(Duration::from_millis(2 * s.hardware.odrive.watchdog_timeout_ms as u64));
        system.actuator.signal(libc::SIGCONT);
        let thawed = ipc_types::clock::monotonic_ns();
        std::thread::sleep(Duration::from_secs(9));
        let rec = rec.finish();
        system.stop_cleanly();

        let cmds = commands(&rec);
        // On a held run, only the checks that need no stall probe are judged.
        let judged = judged(test, &rec.stalls);
        // Judged only if the fault met the robot driven (after every check below).
        let acting = judged && acting_at(&cmds, &b, &rec.stalls, frozen, test);
        let last_good = last_good_feedback(&rec, thawed);
        let stop = check_stop_after(&rec, &cmds, &last_good, &b);
        assert!(first_acting_after(&cmds, thawed).is_some(), "the daemon never resumed");
        let plant = report(&h.dir, "plant.json");
        let odrive = &plant["odrive"];
        assert_eq!(odrive["counters"]["watchdog_expiries"], 2, "{odrive}");
        let watchdog_ns =
            (s.hardware.odrive.watchdog_timeout_ms * 1e6) as u64 + (1e9 / s.plant.rate_hz) as u64;
        let disarms: Vec<u64> = odrive["axes"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| {
                let (fed, disarmed) =
                    (a["fed_before_disarm_ns"].as_u64().unwrap(), a["disarmed_at_ns"].as_u64().unwrap());
                assert!(
                    frozen < disarmed && disarmed < thawed,
                    "disarmed while the actuator was frozen: {a}"
                );
                check_reaction("the ODrive's watchdog disarms", fed, disarmed, watchdog_ns, &rec.stalls)
            })
            .collect();
        let actuator = report(&h.dir, "actuator.json");
        assert_eq!(
            (actuator["faults_axis"].as_u64(), actuator["rearms"].as_u64()),
            (Some(1), Some(1)),
            "{actuator}"
        );
        assert_axes_idle(odrive);
        h.clean_dead_nodes();
        assert_eq!(h.leftovers(), Vec::<String>::new());
        let rho = plant["final_rho_m"].as_f64().unwrap();
        if !acting || !parked_unless_held("re-arm", &h.dir, &b, &rec.stalls, rho, thawed) {
            return None;
        }
        let why = "both axes disarmed; re-armed once the actuator ran again, parked";
        result_row(
            "actuator SIGSTOP for two watchdog timeouts: the ODrive's watchdog",
            Some(watchdog_ns),
            &disarms,
            why,
        );
        let why = "STOP (feedback stale); resumed after the re-arm";
        let reaction = stop.publish_time_ns - last_good.time_ns;
        result_row(
            "actuator SIGSTOP for two watchdog timeouts: the daemon",
            Some(b.feedback_stop_ns()),
            &[reaction],
            why,
        );
        Some(())
    });
}
