//! What the system refuses, counted exactly: a second daemon, a broken configuration or run
//! directory, publishers that are not this run's, a second supervisor. Nothing here depends on
//! timing: each asserts what was refused, counted, logged and left untouched.

use std::time::Duration;

use ipc_types::clock::monotonic_ns;
use ipc_types::messages::{CommandMode, Message, PlantMode, TorqueCommand};
use ipc_types::nodes;
use ipc_types::services::Ipc;
use scenario::Scenario;
use system_sim::check::is_acting;
use tests::system::{Harness, bins, report as read_report, serial, supervisor, workspace};

fn frame_ns(s: &Scenario) -> u64 {
    (1e9 / s.timing.control_rate_hz) as u64
}

#[test]
fn second_daemon_is_refused() {
    let _serial = serial();
    let name = "second daemon started";
    let h = Harness::new("second-daemon");
    let path = workspace().join("scenarios/paper-experiment.toml");
    let rec = h.record();
    let sys = h.start_system(&path);
    let mut second = h.spawn("daemon-2", "daemon", &["--scenario", path.to_str().unwrap()]);
    let status = second.wait(Duration::from_secs(60));
    let rec = rec.finish();
    let statuses = sys.stop();
    assert_eq!(status.code(), Some(1), "{name}: the second daemon ran: {status:?}");
    let log = h.log("daemon-2");
    assert!(log.contains("another daemon"), "{name}: unclear error: {log}");
    assert!(statuses.iter().all(|s| s.success()), "{statuses:?}");
    // Every command came from the first daemon: numbered +1 from its first STOP, none lost.
    let cmds = rec.commands();
    assert!(cmds.windows(2).all(|w| w[1].seq == w[0].seq + 1), "{name}: commands of another writer");
    rec.assert_invariants(&h.dir, &Scenario::load(&path).unwrap());
}

/// Broken configuration: the supervisor refuses with the file and the key named, and starts
/// nothing.
#[test]
fn bad_configuration_starts_nothing() {
    let _serial = serial();
    bins();
    let h = Harness::new("badconfig");
    let base = std::fs::read_to_string(workspace().join("scenarios/paper-experiment.toml")).unwrap();
    let cases = [
        ("broken scenario file (syntax)", format!("{base}\n[robot\n"), "scenario.toml"),
        (
            "value out of range (negative mass)",
            base.replace("mass_kg = 1.0", "mass_kg = -1.0"),
            "robot.mass_kg",
        ),
        ("unknown key", base.replace("k_rho = 2.0", "k_rho = 2.0\nk_roh = 1.0"), "controller.k_roh"),
    ];
    let check = |name: &str, scenario: &str, needle: &str| {
        let run_dir = h.dir.join("run");
        let out = supervisor()
            .args(["--scenario", scenario, "--run-dir", run_dir.to_str().unwrap(), "--duration", "1"])
            .env(ipc_types::services::NAMESPACE_ENV, &h.namespace)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{name}: the supervisor started");
        assert!(stderr.contains(needle), "{name}: `{needle}` not in: {stderr}");
        assert!(!run_dir.exists(), "{name}: a run directory was created");
        assert!(h.leftovers().is_empty(), "{name}: iceoryx2 resources exist");
        let error = stderr.lines().find(|l| l.starts_with("Error:")).unwrap_or("").trim();
        println!("{name}: refused, nothing started: {error}");
    };
    for (name, text, needle) in &cases {
        let file = h.dir.join("scenario.toml");
        std::fs::write(&file, text).unwrap();
        check(name, file.to_str().unwrap(), needle);
    }
    check("missing scenario file", "/nonexistent/scenario.toml", "/nonexistent/scenario.toml");
}

/// A process given a run directory it cannot write refuses at once, naming the path, and
/// starts nothing (it does not run to its end and then fail to write its reports).
#[test]
fn a_run_directory_that_cannot_be_written_is_refused_at_start() {
    let _serial = serial();
    let bins = bins();
    let h = Harness::new("bad-run-dir");
    let scenario = workspace().join("scenarios/paper-experiment.toml");
    let file = h.dir.join("a-file");
    std::fs::write(&file, "").unwrap();
    for dir in ["/nonexistent/run", file.to_str().unwrap()] {
        for (bin, sub) in
            [("daemon", None), ("mocap-bridge", None), ("plant-sim", Some("run")), ("recorder", None)]
        {
            let mut c = std::process::Command::new(bins.join(bin));
            c.args(sub).args(["--scenario", scenario.to_str().unwrap(), "--run-dir", dir]);
            let out = c.env(ipc_types::services::NAMESPACE_ENV, &h.namespace).output().unwrap();
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert_eq!(out.status.code(), Some(2), "{bin} --run-dir {dir}: {stderr}");
            assert!(
                stderr.contains("--run-dir") && stderr.contains(dir),
                "{bin}: the path is not named: {stderr}"
            );
        }
    }
    assert!(h.leftovers().is_empty(), "a refused process created iceoryx2 resources");
}

/// Valid TRACK commands from `ipc`'s publisher, one per frame for `n` frames.
fn send_tracks(ipc: &Ipc, n: u64, s: &Scenario) {
    let tx = ipc.sender::<TorqueCommand>().unwrap();
    for seq in 1..=n {
        let now = monotonic_ns();
        tx.send(&TorqueCommand {
            layout_version: TorqueCommand::LAYOUT_VERSION,
            mode: CommandMode::Track as u8,
            seq,
            publish_time_ns: now,
            valid_until_ns: now + (s.daemon.pose_max_age_ms * 1e6) as u64,
            tau_l: 0.05,
            tau_r: 0.05,
            ..Default::default()
        })
        .unwrap();
        std::thread::sleep(Duration::from_nanos(frame_ns(s)));
    }
}

/// Who may drive the robot: processes that are not this run's daemon take the free command
/// publisher (no daemon runs) and send well-formed TRACK commands. The plant refuses every one,
/// counts and logs them, and never drives; the same commands from the paired daemon's name and
/// token are obeyed, so the refusal is the pairing's doing.
#[test]
fn rogue_command_publisher_is_refused() {
    let _serial = serial();
    let name = "rogue command publisher";
    let h = Harness::new("rogue-commands");
    let path = workspace().join("scenarios/paper-experiment.toml");
    let s = Scenario::load(&path).unwrap();
    let mut plant = h.spawn(
        "plant-sim",
        "plant-sim",
        &["run", "--scenario", path.to_str().unwrap(), "--run-dir", h.dir.to_str().unwrap()],
    );
    h.wait_ready::<ipc_types::messages::PlantState>();
    let rec = h.record();
    for rogue in [
        Ipc::paired(nodes::DAEMON, &h.namespace, "not-this-runs-token").unwrap(),
        Ipc::in_namespace("robot-tool", &h.namespace).unwrap(),
    ] {
        send_tracks(&rogue, 150, &s);
    }
    let paired_from = monotonic_ns();
    send_tracks(&Ipc::paired(nodes::DAEMON, &h.namespace, &h.token).unwrap(), 100, &s);
    let rec = rec.finish();
    plant.signal(libc::SIGTERM);
    assert!(plant.wait(Duration::from_secs(10)).success());
    let plant_report = read_report(&h.dir, "plant.json");
    let refused = plant_report["commands_from_unpaired"].as_u64().unwrap();
    // How many reached the plant at all depends on its queue (8) and the machine's pauses; none
    // may have been acted on, and the refusals must be counted.
    assert!(refused > 0, "{name}: no rogue command was counted as refused");
    let fb = |f: &ipc_types::messages::ActuatorFeedback| f.plant_mode == PlantMode::Track as u8;
    assert!(
        !rec.feedback.iter().any(|(_, f)| f.time_ns < paired_from && fb(f)),
        "{name}: the plant drove on a rogue's command"
    );
    assert!(
        rec.feedback.iter().any(|(_, f)| f.time_ns > paired_from && fb(f)),
        "{name}: the paired daemon was not obeyed"
    );
    assert!(h.log("plant-sim").contains("not this run's daemon"), "{name}: not logged");
    println!("{name}: {refused} of 300 refused, counted and logged; the paired daemon obeyed");
}

/// A pose publisher that is not this run's bridge, sending well-formed poses while the bridge is
/// not up: the daemon never acts on them (it stays stopped, counting them), and acts once the
/// real bridge publishes.
#[test]
fn rogue_pose_publisher_is_refused() {
    let _serial = serial();
    let name = "rogue pose publisher";
    let h = Harness::new("rogue-poses");
    let path = workspace().join("scenarios/paper-experiment.toml");
    let s = Scenario::load(&path).unwrap();
    let (scenario, dir) = (path.to_str().unwrap(), h.dir.to_str().unwrap());
    let rec = h.record();
    let mut plant = h.spawn("plant-sim", "plant-sim", &["run", "--scenario", scenario, "--run-dir", dir]);
    h.wait_ready::<ipc_types::messages::PlantState>();
    let mut daemon = h.spawn("daemon", "daemon", &["--scenario", scenario, "--run-dir", dir]);
    h.wait_ready::<TorqueCommand>();
    {
        let rogue = Ipc::paired(nodes::MOCAP_BRIDGE, &h.namespace, "not-this-runs-token").unwrap();
        let tx = rogue.sender::<ipc_types::messages::MocapPose>().unwrap();
        for frame in 0..300 {
            let now = monotonic_ns();
            tx.send(&ipc_types::messages::MocapPose {
                layout_version: ipc_types::messages::MocapPose::LAYOUT_VERSION,
                body_id: 1,
                stream_id: 7,
                frame,
                capture_time_ns: now,
                publish_time_ns: now,
                x: s.initial.x_m,
                y: s.initial.y_m,
                yaw: s.initial.theta_rad,
                quality: ipc_types::messages::quality::VALID,
                ..Default::default()
            })
            .unwrap();
            std::thread::sleep(Duration::from_nanos(frame_ns(&s)));
        }
    }
    let bridge_from = monotonic_ns();
    let mut bridge = h.spawn("mocap-bridge", "mocap-bridge", &["--scenario", scenario, "--run-dir", dir]);
    let watch = Ipc::in_namespace("test-acting", &h.namespace).unwrap();
    let commands = watch.recording_receiver::<TorqueCommand>().unwrap();
    tests::system::eventually("the daemon acts on the run's bridge", || {
        std::iter::from_fn(|| commands.receive().unwrap()).any(|c| is_acting(&c))
    });
    let rec = rec.finish();
    for p in [&mut bridge, &mut daemon, &mut plant] {
        p.signal(libc::SIGTERM);
        assert!(p.wait(Duration::from_secs(10)).success());
    }
    let cmds = rec.commands();
    assert!(
        cmds.iter().filter(|c| is_acting(c)).all(|c| c.publish_time_ns > bridge_from),
        "{name}: acted on a rogue pose"
    );
    let daemon_report = read_report(&h.dir, "daemon.json");
    let refused = daemon_report["poses_from_unpaired"].as_u64().unwrap();
    assert!(refused > 0, "{name}: no rogue pose was counted as refused");
    rec.assert_invariants(&h.dir, &s);
    println!("{name}: {refused} of 300 refused and counted; acting only on the run's bridge");
}

/// The supervisor refuses what would mix two runs: a run directory that is not empty (its old
/// reports would pass for this run's), and a second supervisor in the same namespace.
#[test]
fn supervisor_refuses_a_used_run_directory_and_a_second_supervisor() {
    use std::os::fd::AsRawFd;
    let _serial = serial();
    bins();
    let h = Harness::new("sup-refusals");
    let run = |run_dir: &std::path::Path| {
        supervisor()
            .args(["--run-dir", run_dir.to_str().unwrap(), "--duration", "1"])
            .env(ipc_types::services::NAMESPACE_ENV, &h.namespace)
            .output()
            .unwrap()
    };
    let used = h.dir.join("used");
    std::fs::create_dir_all(&used).unwrap();
    std::fs::write(used.join("summary.json"), "{}").unwrap();
    let out = run(&used);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("is not empty"), "used run directory: {stderr}");
    assert_eq!(
        std::fs::read_to_string(used.join("summary.json")).unwrap(),
        "{}",
        "the old report was touched"
    );

    // Another supervisor holds the namespace's lock.
    let lock_path = std::env::temp_dir().join(format!("robot-supervise-{}.lock", h.namespace));
    let lock = std::fs::File::create(&lock_path).unwrap();
    // SAFETY: flock on a file we own.
    assert_eq!(unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) }, 0);
    let fresh = h.dir.join("fresh");
    let out = run(&fresh);
    drop(lock);
    std::fs::remove_file(&lock_path).unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("another supervisor"), "second supervisor: {stderr}");
    assert!(!fresh.exists(), "the second supervisor created its run directory");
    assert!(h.leftovers().is_empty());
}
