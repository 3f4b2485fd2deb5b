//! The whole system on an emulated ODrive: the actuator process drives `plant-sim
//! odrive-emulator` over a pseudo-terminal with the ASCII protocol, and the emulator integrates
//! the robot from the torques its axes produce. One test per failure mode of the device; each
//! asserts what a pause of the machine cannot change (the daemon stops and never tracks on a
//! faulty device, what the device and the actuator counted and did, what is left behind, the
//! invariants on the recording).

use std::path::PathBuf;
use std::time::Duration;

use ipc_types::messages::{CommandMode, TorqueCommand};
use scenario::Scenario;
use system_sim::check::is_acting;
use system_sim::recorded::Messages;
use tests::odrive_system::OdriveSystem;
use tests::system::{Harness, Recording, assert_invariants, eventually, report, serial, workspace};

/// The emulated-ODrive example with `extra` TOML appended, in the run directory.
fn scenario(h: &Harness, extra: &str) -> (PathBuf, Scenario) {
    let base = std::fs::read_to_string(workspace().join("scenarios/odrive-emulated.toml")).unwrap();
    let path = h.dir.join("scenario.toml");
    std::fs::write(&path, format!("{base}\n{extra}\n")).unwrap();
    let s = Scenario::load(&path).unwrap();
    (path, s)
}

/// The emulated axes at the end: idle, no torque set, no watchdog armed (a clean stop).
fn assert_axes_idle(odrive: &serde_json::Value) {
    for (i, a) in odrive["axes"].as_array().unwrap().iter().enumerate() {
        assert_eq!(a["current_state"], odrive::state::IDLE, "axis{i}: {a}");
        assert_eq!(a["input_torque"], 0.0, "axis{i}: {a}");
    }
}

#[test]
fn the_system_drives_on_the_emulated_odrive_and_leaves_its_axes_idle() {
    let _serial = serial();
    let h = Harness::new("odrive-drive");
    let (path, s) = scenario(&h, "");
    let (run, summary) = h.supervise(&path, 5);
    for name in ["odrive-emulator", "actuator", "daemon", "mocap-bridge"] {
        assert_eq!(summary["exit_status"][name]["status"], 0, "{name}: {summary}");
    }
    let actuator = report(&run, "actuator.json");
    assert_eq!(actuator["deactivated"], true, "{actuator}");
    // The ODrive's watchdog fires only when the host went silent longer than its timeout (a
    // pause of the machine that long can make it): each firing is an axis fault, re-armed.
    assert_eq!(
        actuator["faults_axis"], actuator["rearms"],
        "every axis fault a watchdog's, re-armed: {actuator}"
    );
    // The feedback of a faulted device is refused; without a fault none is.
    assert!(
        summary["feedback_rejected"] == 0 || actuator["faults_axis"].as_u64() > Some(0),
        "feedback refused with no device fault: {summary}"
    );
    assert_eq!(actuator["faults_unreachable"], 0, "{actuator}");
    let plant = report(&run, "plant.json");
    let odrive = &plant["odrive"];
    assert_axes_idle(odrive);
    for a in odrive["axes"].as_array().unwrap() {
        assert_eq!((a["error"].as_u64(), a["enable_watchdog"].as_bool()), (Some(0), Some(false)), "{a}");
        assert!(a["vel_limit"].as_f64().unwrap() > s.max_wheel_speed_radps() / std::f64::consts::TAU, "{a}");
    }
    assert_eq!(odrive["counters"]["bad_checksum"], 0, "{odrive}");
    // Every torque the actuator wrote reached the device, every reply the device sent was read
    // (but for the link's own losses, counted on both sides).
    let link = &actuator["hardware"]["link"];
    assert_eq!(link["requests"], odrive["counters"]["lines"], "{link} {odrive}");
    assert_eq!(link["bad_checksum"], 0, "{link}");
    println!(
        "command to written p50 {} us, p99 {} us; feedback requested to published p50 {} us, p99 {} us; parked {} (figures)",
        actuator["command_to_written"]["p50_us"],
        actuator["command_to_written"]["p99_us"],
        actuator["request_to_published"]["p50_us"],
        actuator["request_to_published"]["p99_us"],
        summary["parked"]
    );
    assert_eq!(h.leftovers(), Vec::<String>::new(), "iceoryx2 resources left after a clean stop");
    assert!(!h.dir.join("run/odrive.pty").exists(), "the emulator's link is removed at its exit");
    let messages = Messages::of_recording(&run).unwrap();
    assert!(messages.commands.iter().any(is_acting), "the daemon never acted");
    assert_invariants(messages, &run, &s);
}

/// A run with an emulated ODrive fault, started once the robot is being driven (the emulator's
/// schedule waits for its SIGUSR1); `until` holds before the system is stopped.
struct Faulted {
    h: Harness,
    s: Scenario,
    rec: Recording,
    /// When the fault was started, on the test's clock.
    started: u64,
}

/// What the emulator logs when its watchdog disarms an axis.
const WATCHDOG_FIRED: &str = "the ODrive's watchdog disarmed an axis";

fn with_fault(name: &str, fault: &str, until: impl Fn(&Watch, &Harness, u64) -> bool) -> Faulted {
    let h = Harness::new(name);
    let (path, s) = scenario(&h, &format!("[[faults]]\n{fault}"));
    let rec = h.record();
    let system = OdriveSystem::start(&h, &path, true);
    h.wait_until_driving(Duration::from_millis(500), 0.05);
    let mut watch = Watch::new(&h);
    let started = ipc_types::clock::monotonic_ns();
    system.emulator.signal(libc::SIGUSR1);
    eventually(name, || {
        watch.drain();
        until(&watch, &h, started)
    });
    let rec = rec.finish();
    drop(watch);
    system.stop_cleanly();
    Faulted { h, s, rec, started }
}

/// The daemon's commands as they come.
struct Watch {
    _ipc: ipc_types::services::Ipc,
    commands: ipc_types::services::Receiver<TorqueCommand>,
    seen: Vec<TorqueCommand>,
}

impl Watch {
    fn new(h: &Harness) -> Self {
        let ipc = ipc_types::services::Ipc::in_namespace("test-watch", &h.namespace).unwrap();
        let commands = ipc.recording_receiver::<TorqueCommand>().unwrap();
        Self { _ipc: ipc, commands, seen: Vec::new() }
    }

    fn drain(&mut self) {
        while let Some(c) = self.commands.receive().unwrap() {
            self.seen.push(c);
        }
    }

    /// The first STOP published after `t`.
    fn stop_after(&self, t: u64) -> Option<&TorqueCommand> {
        self.seen.iter().find(|c| c.publish_time_ns > t && c.mode == CommandMode::Stop as u8)
    }

    /// A STOP after `t`, then an acting command after the later of it and `and_after`.
    fn stopped_then_acting(&self, t: u64, and_after: u64) -> bool {
        self.stop_after(t).is_some_and(|s| {
            let from = s.publish_time_ns.max(and_after);
            self.seen.iter().any(|c| c.publish_time_ns > from && is_acting(c))
        })
    }
}

/// No TRACK after the first STOP the fault caused: the device is faulty for good.
fn never_tracked_after_the_stop(f: &Faulted) {
    let cmds = f.rec.commands();
    let stop = cmds
        .iter()
        .find(|c| c.publish_time_ns > f.started && c.mode == CommandMode::Stop as u8)
        .expect("no STOP after the fault");
    assert!(
        cmds.iter().all(|c| c.publish_time_ns <= stop.publish_time_ns || c.mode != CommandMode::Track as u8),
        "TRACK after the device failed"
    );
}

#[test]
fn an_unplugged_odrive_makes_the_daemon_stop_and_its_watchdog_disarm_the_axes() {
    let _serial = serial();
    // Until the daemon stopped and the ODrive's watchdog disarmed both axes (the emulator logs
    // each).
    let f = with_fault("odrive-unplug", "kind = \"odrive-unplug\"\nat_s = 0.0", |w, h, t| {
        w.stop_after(t).is_some() && h.log("odrive-emulator").matches(WATCHDOG_FIRED).count() >= 2
    });
    let h = &f.h;
    never_tracked_after_the_stop(&f);
    let plant = report(&h.dir, "plant.json");
    let odrive = &plant["odrive"];
    // Both axes, once (a pause of the machine over the watchdog's timeout before the unplug
    // may have tripped them before too).
    assert!(odrive["counters"]["watchdog_expiries"].as_u64().unwrap() >= 2, "{odrive}");
    for a in odrive["axes"].as_array().unwrap() {
        assert_eq!(a["error"], odrive::axis_error::WATCHDOG_TIMER_EXPIRED, "{a}");
        let (fed, disarmed) =
            (a["fed_before_disarm_ns"].as_u64().unwrap(), a["disarmed_at_ns"].as_u64().unwrap());
        println!("axis disarmed {:.3} ms after its last feed (figure)", (disarmed - fed) as f64 * 1e-6);
    }
    let actuator = report(&h.dir, "actuator.json");
    assert_eq!(actuator["faults_unreachable"], 1, "{actuator}");
    assert!(actuator["reopens"].as_u64().unwrap() >= 1, "{actuator}");
    assert!(actuator["fault_at_end"].as_str().unwrap().contains("cannot be reached"), "{actuator}");
    assert!(h.log("actuator").contains("motor controller fault"), "the fault is logged");
    h.clean_dead_nodes();
    assert_eq!(h.leftovers(), Vec::<String>::new());
    f.rec.assert_invariants(&h.dir, &f.s);
}

/// A window of bad replies (garbled or late): the feedback is lost, the daemon stops; after it
/// the replies are good again and the daemon acts again. No bad reply is taken for a
/// measurement: the link counts them, no fault is declared but the watchdog trip a machine
/// stall over the ODrive's watchdog causes (counted, printed, re-armed).
fn bad_replies_stop_then_resume(name: &str, fault: &str) {
    let _serial = serial();
    let window_ns = 300_000_000;
    let f = with_fault(name, fault, |w, _, t| w.stopped_then_acting(t, t + window_ns));
    let h = &f.h;
    let actuator = report(&h.dir, "actuator.json");
    let link = &actuator["hardware"]["link"];
    let losses =
        ["timeouts", "bad_checksum", "malformed"].map(|k| link[k].as_u64().unwrap()).iter().sum::<u64>();
    assert!(losses > 0, "{link}");
    assert!(actuator["feedback_lost"].as_u64().unwrap() > 0, "{actuator}");
    // A machine stall longer than the ODrive's watchdog trips it (an axis fault, re-armed);
    // no other fault is declared: none is unreachable, and any in force at the end is the
    // watchdog's own bit alone.
    assert_eq!(actuator["faults_unreachable"], 0, "{actuator}");
    let watchdog_only = format!("error = {:#x},", odrive::axis_error::WATCHDOG_TIMER_EXPIRED);
    let at_end = actuator["fault_at_end"].as_str();
    assert!(at_end.is_none_or(|why| why.contains(&watchdog_only)), "{actuator}");
    println!("axis faults (watchdog trips a stall caused): {}", actuator["faults_axis"]);
    assert_axes_idle(&report(&h.dir, "plant.json")["odrive"]);
    h.clean_dead_nodes();
    assert_eq!(h.leftovers(), Vec::<String>::new());
    f.rec.assert_invariants(&h.dir, &f.s);
}

#[test]
fn garbled_replies_stop_the_robot_until_they_are_good_again() {
    bad_replies_stop_then_resume(
        "odrive-garbage",
        "kind = \"odrive-garbage\"\nat_s = 0.0\nduration_ms = 300.0",
    );
}

#[test]
fn a_slow_odrive_stops_the_robot_until_it_answers_in_time() {
    bad_replies_stop_then_resume(
        "odrive-slow",
        "kind = \"odrive-slow\"\nat_s = 0.0\nduration_ms = 300.0\noffset_ms = 5.0",
    );
}

#[test]
fn an_odrive_axis_error_stops_the_robot_and_is_latched() {
    let _serial = serial();
    // Until the daemon stopped and the actuator latched the fault (it logs the bits).
    let f = with_fault("odrive-error", "kind = \"odrive-error\"\nat_s = 0.0", |w, h, t| {
        w.stop_after(t).is_some() && h.log("actuator").contains("axis0.error = 0x40")
    });
    let h = &f.h;
    never_tracked_after_the_stop(&f);
    let actuator = report(&h.dir, "actuator.json");
    // The motor error, and any watchdog trip a machine stall caused before it (re-armed).
    let count = |k: &str| actuator[k].as_u64().unwrap() as i64;
    let (faults, rearms) = (count("faults_axis"), count("rearms"));
    assert!(faults >= 1 && faults - 1 <= rearms, "{actuator}");
    let why = actuator["fault_at_end"].as_str().unwrap();
    assert!(why.contains("axis0.error = 0x40") && why.contains("motor.error = 0x1"), "{why}");
    assert!(h.log("actuator").contains("axis0.error = 0x40"), "the fault is logged with its bits");
    // Both axes disarmed: the failed one by the device, the other by the actuator.
    let plant = report(&h.dir, "plant.json");
    let odrive = &plant["odrive"];
    assert_axes_idle(odrive);
    assert_eq!(odrive["axes"][0]["error"], odrive::axis_error::MOTOR_FAILED, "{odrive}");
    h.clean_dead_nodes();
    assert_eq!(h.leftovers(), Vec::<String>::new());
    f.rec.assert_invariants(&h.dir, &f.s);
}

/// The actuator frozen for five ODrive watchdog timeouts (far past any pause of the machine):
/// the device disarms both axes on its own, the daemon stops on the feedback's silence; thawed,
/// the actuator finds the watchdog's error, re-arms once, and the robot is driven again.
#[test]
fn a_silent_host_trips_the_odrive_watchdog_and_is_rearmed() {
    let _serial = serial();
    let h = Harness::new("odrive-watchdog");
    let (path, s) = scenario(&h, "");
    let rec = h.record();
    let system = OdriveSystem::start(&h, &path, false);
    h.wait_until_driving(Duration::from_millis(500), 0.05);
    let mut watch = Watch::new(&h);
    let frozen = ipc_types::clock::monotonic_ns();
    system.actuator.signal(libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(5 * s.hardware.odrive.watchdog_timeout_ms as u64));
    let thawed = ipc_types::clock::monotonic_ns();
    system.actuator.signal(libc::SIGCONT);
    eventually("stopped, then acting again after the re-arm", || {
        watch.drain();
        watch.stopped_then_acting(frozen, thawed)
            && h.log("odrive-emulator").matches(WATCHDOG_FIRED).count() >= 2
    });
    let rec = rec.finish();
    drop(watch);
    system.stop_cleanly();
    let plant = report(&h.dir, "plant.json");
    let odrive = &plant["odrive"];
    // Both axes at least once (a pause of the machine over the watchdog's timeout elsewhere in
    // the run trips them too), and every trip found and re-armed.
    assert!(odrive["counters"]["watchdog_expiries"].as_u64().unwrap() >= 2, "{odrive}");
    let actuator = report(&h.dir, "actuator.json");
    assert!(actuator["rearms"].as_u64().unwrap() >= 1, "{actuator}");
    assert_eq!(actuator["faults_axis"], actuator["rearms"], "{actuator}");
    assert_axes_idle(odrive);
    h.clean_dead_nodes();
    assert_eq!(h.leftovers(), Vec::<String>::new());
    rec.assert_invariants(&h.dir, &s);
}
