//! The real processes, closed loop in real time. Bounds come from the configured deadlines.

use std::time::Duration;

use ipc_types::messages::{CommandMode, PlantMode};
use scenario::Scenario;
use tests::faults::{
    Bounds, assert_watchdog_never_early, at_rest_from, braking_start, check_reaction, commands,
    first_stop_after, own_braking_start, speed_at,
};
use tests::held::{explained_run, first_judged, just_after_a_stall, run_parked_unless_held};
use tests::system::{Harness, bins, report, serial, supervisor, workspace};

fn experiment() -> (std::path::PathBuf, Scenario) {
    let path = workspace().join("scenarios/paper-experiment.toml");
    let s = Scenario::load(&path).unwrap();
    (path, s)
}

fn ms(ns: u64) -> f64 {
    ns as f64 * 1e-6
}

/// The main job: `./supervise.sh` on the experiment scenario parks the robot in real time
/// (unless the machine's stalls held it in every attempt: [`run_parked_unless_held`]) without touching the
/// obstacle, misses no deadline that no stall explains, and every process exits 0 on SIGTERM,
/// leaving nothing behind in iceoryx2.
#[test]
fn main_job_parks_without_deadline_misses_and_stops_cleanly() {
    let _serial = serial();
    first_judged("main job", |attempt| {
        let (_, s) = experiment();
        let h = Harness::new(&format!("mainjob-{attempt}"));
        bins();
        let out = supervisor()
            .args(["--duration", "12", "--run-dir", h.dir.to_str().unwrap()])
            .env(ipc_types::services::NAMESPACE_ENV, &h.namespace)
            .output()
            .expect("running supervise.sh");
        let stdout = String::from_utf8_lossy(&out.stdout);
        println!("{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "supervise.sh failed");

        let summary = report(&h.dir, "summary.json");
        assert!(
            summary["min_obstacle_clearance_m"].as_f64().unwrap() > 0.0,
            "touched the obstacle: {summary}"
        );
        // The VM pauses for several ms a few times a minute: a miss, a refused pose (one that
        // waited past its maximum age in a queue) or a late frame is allowed only where the stall
        // probe saw the machine stand still long enough to explain it.
        let explained = explained_run("main job", &h.dir, &s, &summary);
        assert!(
            summary["stall_probe"]["wakeups"].as_u64().unwrap() > 10_000,
            "no stall probe ran: {summary}"
        );
        // Where the machine permits it (root here), the probe runs above every thread of the system,
        // so the stalls it reports are the machine's, not the system's own delays.
        // SAFETY: plain getter.
        if unsafe { libc::geteuid() } == 0 {
            assert_eq!(summary["stall_probe"]["fifo_applied"], true, "{summary}");
        }
        // A step over budget (replaced by STOP) only where the machine stood still inside it.
        let stalls = stall_probe::Report::read(&h.dir.join(stall_probe::REPORT_FILE)).unwrap();
        let budget_ns = (s.daemon.compute_budget_us * 1e3) as u64;
        let text = std::fs::read_to_string(h.dir.join("commands.csv")).unwrap();
        let mut near_a_stall = 0;
        for row in text.lines().skip(1).filter(|l| explained && l.contains(",compute-overrun,")) {
            let f: Vec<u64> = row.split(',').map(|x| x.parse().unwrap_or(0)).collect();
            let (published, received) = (f[0], f[8]);
            if !stalls.explains_late_wakeup(received + budget_ns, published) {
                // The probe's blind spot just after a stall ([`explained_run`]): run again.
                assert!(just_after_a_stall(&stalls, received), "a compute overrun no stall explains: {row}");
                near_a_stall += 1;
            }
        }
        let published = summary["commands_published"].as_u64().unwrap();
        assert!(
            !explained || published > 12 * s.timing.control_rate_hz as u64 * 9 / 10,
            "{published} commands"
        );
        for name in ["plant-sim", "daemon", "mocap-bridge"] {
            assert_eq!(summary["exit_status"][name]["status"], 0, "{name}: {summary}");
        }
        assert_eq!(h.leftovers(), Vec::<String>::new(), "iceoryx2 resources left after a clean stop");
        if near_a_stall > 0 {
            println!(
                "main job: {near_a_stall} compute overruns unexplained, each just after a stall: run again"
            );
        }
        if !explained || near_a_stall > 0 || !run_parked_unless_held("main job", &h.dir, &s, &summary) {
            return None;
        }
        Some(())
    });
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
    h.wait_until_driving(Duration::from_secs(2), 0.1); // mid-approach, moving fast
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
    let reaction = check_reaction(
        "STOP after the last pose's capture",
        last_pose.capture_time_ns,
        stop_ns,
        bound,
        &rec.stalls,
    );
    println!("STOP {:.3} ms after the last pose's capture (bound {:.3} ms)", ms(reaction), ms(bound));
    assert!(
        rec.commands.iter().all(|(_, c)| c.publish_time_ns <= stop_ns || c.mode != CommandMode::Track as u8),
        "TRACK commands after the pose source died"
    );

    // The robot brakes from the STOP, or from its last TRACK's expiry if that came first.
    let braking = braking_start(&rec, last_pose.capture_time_ns);
    if braking > stop_ns {
        check_reaction(
            "braking on the STOP",
            stop_ns,
            braking,
            2 * (1e9 / s.plant.rate_hz) as u64,
            &rec.stalls,
        );
    }
    let speed = speed_at(&rec, braking);
    assert!(speed > 0.05, "the robot was not moving when the bridge died ({speed}): the test proves nothing");
    let rest = at_rest_from(&rec, braking).expect("the plant never came to rest");
    let bound = Bounds::of(&s).braking_ns(speed);
    println!(
        "at rest {:.1} ms after braking from {speed:.3} (bound {:.1} ms)",
        ms(rest - braking),
        ms(bound)
    );
    check_reaction("at rest", braking, rest, bound, &rec.stalls);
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
    h.wait_until_driving(Duration::from_secs(2), 0.1);
    let killed_ns = ipc_types::clock::monotonic_ns();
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
        // After the kill: a pause of the daemon before it may trip the watchdog for a while.
        .find(|f| f.time_ns > killed_ns && f.plant_mode == PlantMode::Watchdog as u8)
        .expect("the watchdog never tripped");
    let silent = check_reaction(
        "watchdog",
        tripped.last_command_receive_ns,
        tripped.time_ns,
        (s.plant.watchdog_timeout_ms * 1e6) as u64 + 2 * (1e9 / s.plant.rate_hz) as u64,
        &rec.stalls,
    );
    let tick_ns = (1e9 / s.plant.rate_hz) as u64;
    let bound = (s.plant.watchdog_timeout_ms * 1e6) as u64 + 2 * tick_ns;
    println!("watchdog braked {:.3} ms after the last command (bound {:.3} ms)", ms(silent), ms(bound));
    assert!(silent >= (s.plant.watchdog_timeout_ms * 1e6) as u64, "tripped early");
    // Nor did any trip before the kill (a pause of the daemon may cause one) come early.
    assert_watchdog_never_early(&rec, (s.plant.watchdog_timeout_ms * 1e6) as u64);

    // The last TRACK expired before the watchdog tripped: the robot brakes from there.
    let b = Bounds::of(&s);
    let braking = own_braking_start(&rec, tripped.last_command_receive_ns, &b);
    let speed = speed_at(&rec, braking);
    assert!(speed > 0.05, "the robot was not moving when the daemon died ({speed})");
    let rest = at_rest_from(&rec, braking).expect("the plant never came to rest");
    check_reaction("at rest", braking, rest, b.braking_ns(speed), &rec.stalls);
}

/// The pids the supervisor reported for its processes ("<name> ready (pid N)").
fn supervised_pids(out: &str) -> Vec<i32> {
    out.lines().filter_map(|l| l.split("(pid ").nth(1)?.trim_end_matches(')').parse().ok()).collect()
}

fn alive(pid: i32) -> bool {
    // SAFETY: signal 0 only checks that the process exists.
    unsafe { libc::kill(pid, 0) == 0 }
}

/// The last command the daemon published, from its `commands.csv`: (mode, stop reason).
fn last_command(dir: &std::path::Path) -> (String, String) {
    let text = std::fs::read_to_string(dir.join("commands.csv")).expect("commands.csv");
    let f: Vec<String> = text.lines().last().unwrap().split(',').map(String::from).collect();
    (f[2].clone(), f[3].clone())
}

/// Ctrl-C in a terminal signals the supervisor's whole process group, once or twice in a row:
/// the processes are still stopped in order (the daemon's last command a STOP on shutdown), the
/// run is summarised, and nothing is left running or in shared memory.
#[test]
fn ctrl_c_to_the_process_group_stops_every_process_with_a_stop() {
    use std::os::unix::process::CommandExt;
    let _serial = serial();
    bins();
    for presses in [1, 2] {
        let h = Harness::new(&format!("ctrlc{presses}"));
        let run_dir = h.dir.join("run");
        let out_path = h.dir.join("supervise.out");
        let out = std::fs::File::create(&out_path).unwrap();
        let mut sup = supervisor();
        // As a terminal's shell starts it: SIGINT at its default (a test runner started in the
        // background may hand it down ignored, and a shell cannot trap a signal ignored at entry).
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            sup.pre_exec(|| {
                libc::signal(libc::SIGINT, libc::SIG_DFL);
                Ok(())
            })
        };
        let mut sup = sup
            .args(["--run-dir", run_dir.to_str().unwrap()])
            .env(ipc_types::services::NAMESPACE_ENV, &h.namespace)
            .process_group(0)
            .stdout(out.try_clone().unwrap())
            .stderr(out)
            .spawn()
            .unwrap();
        let pgid = sup.id() as i32;
        // If an assertion below fails, the supervisor still gets its SIGTERM: its EXIT trap
        // stops the processes it started (they run in sessions of their own).
        let _stop_on_failure = StopOnDrop(pgid);
        let start = std::time::Instant::now();
        while !std::fs::read_to_string(&out_path).unwrap().contains("all processes ready") {
            assert!(start.elapsed() < Duration::from_secs(60), "never ready");
            std::thread::sleep(Duration::from_millis(50));
        }
        std::thread::sleep(Duration::from_millis(1500)); // driving
        for _ in 0..presses {
            // SAFETY: kill(2) on the process group of our own child, as a terminal's Ctrl-C.
            unsafe { libc::kill(-pgid, libc::SIGINT) };
            std::thread::sleep(Duration::from_millis(30));
        }
        let status = loop {
            if let Some(s) = sup.try_wait().unwrap() {
                break s;
            }
            assert!(start.elapsed() < Duration::from_secs(90), "the supervisor did not exit");
            std::thread::sleep(Duration::from_millis(20));
        };
        let text = std::fs::read_to_string(&out_path).unwrap();
        println!("{text}");
        let pids = supervised_pids(&text);
        assert_eq!(pids.len(), 5, "the recorder, the three processes and the stall probe: {text}");
        assert!(pids.iter().all(|&p| !alive(p)), "{presses} Ctrl-C: processes left running: {pids:?}");
        assert!(status.success(), "{presses} Ctrl-C: supervise.sh {status:?}");
        assert_eq!(last_command(&run_dir), ("STOP".into(), "shutdown".into()), "{presses} Ctrl-C");
        let summary = report(&run_dir, "summary.json");
        for name in ["plant-sim", "daemon", "mocap-bridge"] {
            assert_eq!(summary["exit_status"][name]["status"], 0, "{name}: {summary}");
        }
        assert_eq!(h.leftovers(), Vec::<String>::new());
    }
}

/// The daemon's loop dying (a panic) still sends STOP on its way out: the plant brakes at once
/// on it, long before its watchdog would.
#[test]
fn a_panicking_daemon_sends_stop_on_its_way_out() {
    let _serial = serial();
    let (path, s) = experiment();
    let h = Harness::new("panic");
    let rec = h.record();
    let mut sys = h.start_system_with(&path, &[], &["--inject-panic-after-steps", "300"], &[]);
    let status = sys.daemon.wait(Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(300));
    let rec = rec.finish();
    let statuses = sys.stop();
    assert_eq!(status.code(), Some(101), "the daemon did not panic by itself: {status:?}");
    assert!(h.log("daemon").contains("FAULT INJECTION: panic"), "{}", h.log("daemon"));
    assert!(statuses[0].success() && statuses[2].success(), "{statuses:?}");
    let cmds = commands(&rec);
    let last = cmds.last().expect("no commands");
    assert_eq!(last.mode, CommandMode::Stop as u8, "the last command before the panic: {last:?}");
    assert!(
        cmds[cmds.len().saturating_sub(10)..].iter().any(|c| c.mode == CommandMode::Track as u8),
        "the daemon was not driving when it died"
    );
    // The plant braked on that STOP, not by its watchdog (its last TRACK may expire first, if
    // a pause delays the STOP past the TRACK's hold).
    let after: Vec<_> =
        rec.feedback.iter().map(|(_, f)| f).filter(|f| f.time_ns >= last.publish_time_ns).collect();
    let braked = after
        .iter()
        .position(|f| f.plant_mode == PlantMode::Brake as u8)
        .expect("the plant never braked on the STOP");
    assert!(
        after[..braked].iter().all(|f| f.plant_mode != PlantMode::Watchdog as u8),
        "the watchdog tripped before the STOP was applied: {:?}",
        &after[..=braked]
    );
    let braked = after[braked];
    let tick = (1e9 / s.plant.rate_hz) as u64;
    check_reaction("brake after the exit STOP", last.publish_time_ns, braked.time_ns, 2 * tick, &rec.stalls);
}

/// A daemon whose telemetry cannot be written (its command log on a full disk) loses its
/// telemetry thread: it must not drive on unseen, but stop the robot and exit with an error.
#[test]
fn a_daemon_that_loses_its_telemetry_stops_and_exits() {
    let _serial = serial();
    let (path, _) = experiment();
    let h = Harness::new("telemetry-dead");
    std::os::unix::fs::symlink("/dev/full", h.dir.join("commands.csv")).unwrap();
    let rec = h.record();
    let mut sys = h.start_system(&path);
    let status = sys.daemon.wait(Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(300));
    let rec = rec.finish();
    sys.stop();
    assert_eq!(status.code(), Some(1), "the daemon did not exit by itself on an error: {status:?}");
    assert!(h.log("daemon").contains("telemetry"), "{}", h.log("daemon"));
    let last = *commands(&rec).last().expect("no commands");
    assert_eq!(last.mode, CommandMode::Stop as u8, "{last:?}");
}

/// Sends SIGTERM to a supervisor and reaps it (waiting up to 15 s) when dropped, unless it is
/// gone already.
struct StopOnDrop(i32);

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        // SAFETY: kill(2) with signal 0 (a probe) and SIGTERM on our own child's pid.
        if unsafe { libc::kill(self.0, 0) } != 0 {
            return;
        }
        unsafe { libc::kill(self.0, libc::SIGTERM) };
        let start = std::time::Instant::now();
        // SAFETY: waitpid(2) on our own child, without blocking.
        while unsafe { libc::waitpid(self.0, std::ptr::null_mut(), libc::WNOHANG) } == 0
            && start.elapsed() < Duration::from_secs(15)
        {
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}
