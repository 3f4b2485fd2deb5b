//! The real processes, closed loop in real time. Bounds come from the configured deadlines.

use std::process::Command;
use std::time::Duration;

use ipc_types::messages::{CommandMode, PlantMode};
use scenario::Scenario;
use tests::faults::{Bounds, at_rest_from, commands, first_stop_after};
use tests::system::{Harness, bins, report, serial, workspace};

fn experiment() -> (std::path::PathBuf, Scenario) {
    let path = workspace().join("scenarios/paper-experiment.toml");
    let s = Scenario::load(&path).unwrap();
    (path, s)
}

fn ms(ns: u64) -> f64 {
    ns as f64 * 1e-6
}

/// The main job: `./supervise.sh` on the experiment scenario parks the robot in real time
/// without touching the obstacle, misses no deadline, and every process exits 0 on SIGTERM,
/// leaving nothing behind in iceoryx2.
#[test]
fn main_job_parks_without_deadline_misses_and_stops_cleanly() {
    let _serial = serial();
    let (_, s) = experiment();
    let h = Harness::new("mainjob");
    bins();
    let out = Command::new(workspace().join("supervise.sh"))
        .args(["--duration", "12", "--run-dir", h.dir.to_str().unwrap()])
        .env(ipc_types::services::NAMESPACE_ENV, &h.namespace)
        .output()
        .expect("running supervise.sh");
    let stdout = String::from_utf8_lossy(&out.stdout);
    println!("{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "supervise.sh failed");

    let summary = report(&h.dir, "summary.json");
    assert_eq!(summary["parked"], true, "{summary}");
    assert!(summary["final_rho_m"].as_f64().unwrap() < 0.05);
    assert!(summary["min_obstacle_clearance_m"].as_f64().unwrap() > 0.0, "touched the obstacle: {summary}");
    assert_eq!(summary["deadline_misses"], 0, "{summary}");
    assert_eq!(summary["overruns"], 0, "{summary}");
    assert_eq!(summary["rejected_poses"], 0, "{summary}");
    assert!(summary["commands_published"].as_u64().unwrap() > 12 * s.timing.control_rate_hz as u64 * 9 / 10);
    for name in ["plant-sim", "daemon", "mocap-bridge"] {
        assert_eq!(summary["exit_status"][name]["status"], 0, "{name}: {summary}");
    }
    assert_eq!(h.leftovers(), Vec::<String>::new(), "iceoryx2 resources left after a clean stop");
}

/// Killing the pose source mid-run: the daemon publishes STOP within the pose deadline plus one
/// frame of the last pose, and the plant comes to rest within the braking bound.
#[test]
fn killing_the_mocap_bridge_stops_the_robot_within_the_pose_deadline() {
    let _serial = serial();
    let (path, s) = experiment();
    let h = Harness::new("killbridge");
    let rec = h.record();
    let mut sys = h.start_system(&path);
    std::thread::sleep(Duration::from_secs(2)); // mid-approach, moving fast
    sys.bridge.signal(libc::SIGKILL);
    sys.bridge.wait(Duration::from_secs(5));
    std::thread::sleep(Duration::from_secs(2));
    let rec = rec.finish();
    let statuses = sys.stop();
    assert!(statuses[1].success() && statuses[2].success(), "daemon and plant must survive: {statuses:?}");

    let (_, last_pose) = *rec.poses.last().expect("no poses recorded");
    let stop_ns = first_stop_after(&commands(&rec), last_pose.publish_time_ns)
        .expect("no STOP after the fault")
        .publish_time_ns;
    let frame_ns = (1e9 / s.timing.control_rate_hz) as u64;
    let bound = (s.daemon.pose_deadline_ms * 1e6) as u64 + frame_ns;
    let reaction = stop_ns - last_pose.capture_time_ns;
    println!("STOP {:.3} ms after the last pose's capture (bound {:.3} ms)", ms(reaction), ms(bound));
    assert!(reaction <= bound, "STOP after {:.3} ms, bound {:.3} ms", ms(reaction), ms(bound));
    assert!(
        rec.commands.iter().all(|(_, c)| c.publish_time_ns <= stop_ns || c.mode != CommandMode::Track as u8),
        "TRACK commands after the pose source died"
    );

    let speed =
        rec.truth.iter().rev().find(|(_, t)| t.time_ns <= stop_ns).map(|(_, t)| t.v.abs().max(t.omega.abs()));
    let speed = speed.expect("no truth before the STOP");
    assert!(speed > 0.05, "the robot was not moving when the bridge died ({speed}): the test proves nothing");
    let rest = at_rest_from(&rec, stop_ns).expect("the plant never came to rest");
    let bound = Bounds::of(&s).braking_ns(speed);
    println!("at rest {:.1} ms after STOP from {speed:.3} (bound {:.1} ms)", ms(rest - stop_ns), ms(bound));
    assert!(rest - stop_ns <= bound);
}

/// Killing the daemon mid-run: the plant's watchdog brakes within its timeout (checked at the
/// plant's tick, plus one tick of scheduling allowance) and the robot comes to rest.
#[test]
fn killing_the_daemon_trips_the_plant_watchdog_within_its_timeout() {
    let _serial = serial();
    let (path, s) = experiment();
    let h = Harness::new("killdaemon");
    let rec = h.record();
    let mut sys = h.start_system(&path);
    std::thread::sleep(Duration::from_secs(2));
    sys.daemon.signal(libc::SIGKILL);
    sys.daemon.wait(Duration::from_secs(5));
    std::thread::sleep(Duration::from_secs(2));
    let rec = rec.finish();
    sys.bridge.signal(libc::SIGTERM);
    assert!(sys.bridge.wait(Duration::from_secs(10)).success());
    sys.plant.signal(libc::SIGTERM);
    assert!(sys.plant.wait(Duration::from_secs(10)).success());

    let tripped = rec
        .feedback
        .iter()
        .map(|(_, f)| f)
        .find(|f| f.plant_mode == PlantMode::Watchdog as u8)
        .expect("the watchdog never tripped");
    let silent = tripped.time_ns - tripped.last_command_receive_ns;
    let tick_ns = (1e9 / s.plant.rate_hz) as u64;
    let bound = (s.plant.watchdog_timeout_ms * 1e6) as u64 + 2 * tick_ns;
    println!("watchdog braked {:.3} ms after the last command (bound {:.3} ms)", ms(silent), ms(bound));
    assert!(silent >= (s.plant.watchdog_timeout_ms * 1e6) as u64, "tripped early");
    assert!(silent <= bound, "tripped after {:.3} ms", ms(silent));

    let speed = rec
        .truth
        .iter()
        .rev()
        .find(|(_, t)| t.time_ns <= tripped.time_ns)
        .map(|(_, t)| t.v.abs().max(t.omega.abs()))
        .unwrap();
    assert!(speed > 0.05, "the robot was not moving when the daemon died ({speed})");
    let rest = at_rest_from(&rec, tripped.time_ns).expect("the plant never came to rest");
    assert!(rest - tripped.time_ns <= Bounds::of(&s).braking_ns(speed));
}
