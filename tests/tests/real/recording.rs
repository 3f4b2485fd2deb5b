//! The recording of every supervised run (`run.mcap`), read by an independent reader: the `mcap`
//! package from PyPI with `jsonschema` and `mcap-protobuf-support` (`recording/check_mcap.py`),
//! against what each process reports having published. A recorder killed mid-run leaves a file
//! that reads up to the kill and a loop that did not notice; the live view serves the same
//! channels to a Foxglove WebSocket client written from the protocol (`recording/live_client.py`).
//!
//! Needs a Python with those packages: `MCAP_READER_PYTHON=/path/to/python` (`.ci/run` makes the
//! virtual environment). Without it the tests say they skipped, and fail under CI (`CI` set).

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use ipc_types::clock::monotonic_ns;
use scenario::Scenario;
use serde_json::Value;
use system_sim::recorded::Messages;
use tests::supervised::Supervised;
use tests::system::{Harness, bins, report, serial, workspace};

fn python() -> Option<String> {
    let python = std::env::var("MCAP_READER_PYTHON").ok();
    if python.is_none() {
        assert!(std::env::var_os("CI").is_none(), "CI must set MCAP_READER_PYTHON (see .ci/run)");
        eprintln!("SKIPPED: MCAP_READER_PYTHON is not set (a Python with mcap, jsonschema, websockets)");
    }
    python
}

/// Runs one of the test's Python scripts; its stdout is a JSON object.
fn script(python: &str, name: &str, args: &[&str]) -> Value {
    let path = workspace().join("tests/recording").join(name);
    // `timeout`: a reader that hangs fails the test instead of holding it.
    let out = Command::new("timeout").arg("60").arg(python).arg(&path).args(args).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{name}: {text}{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{name} printed no JSON ({e}): {text}"))
}

fn check_mcap(python: &str, run: &Path) -> Value {
    let report = script(python, "check_mcap.py", &[run.join("run.mcap").to_str().unwrap()]);
    println!("check_mcap: {report}");
    report
}

fn count(r: &Value, topic: &str, field: &str) -> u64 {
    r["channels"][topic][field]
        .as_u64()
        .unwrap_or_else(|| panic!("{topic} {field}: {}", r["channels"][topic]))
}

/// Every channel has a schema, and every message read validates against it.
fn assert_all_valid(r: &Value) {
    for (topic, c) in r["channels"].as_object().unwrap() {
        assert!(c["schema"].is_string(), "{topic} has no schema: {c}");
        assert_eq!(c["invalid"], 0, "{topic}: {c}");
        assert_eq!(c["not_at_stamp"], 0, "{topic}: log and publish time are the message's stamp: {c}");
    }
    for topic in ["/scene", "/tf", "/robot/pose/measured", "/robot/pose/truth", "/robot/path"] {
        assert!(count(r, topic, "count") > 0, "no {topic} for the 3D panel");
    }
}

/// A supervised run of the experiment scenario leaves `run.mcap` holding, per channel, every
/// message the processes report having published, each valid against its channel's schema and
/// logged under its own stamp; its CSV export has a row per message; and the plots from it.
#[test]
fn a_supervised_run_is_recorded_whole() {
    let Some(python) = python() else { return };
    let _serial = serial();
    {
        let h = Harness::new("record-whole");
        let path = workspace().join("scenarios/paper-experiment.toml");
        let (run, summary) = h.supervise(&path, 5);
        assert_eq!(summary["exit_status"]["recorder"]["status"], 0, "{summary}");
        assert_eq!(summary["recording"]["seq_gaps"], 0, "the run's summary shows the recording: {summary}");

        let r = check_mcap(&python, &run);
        assert!(r["error"].is_null(), "a finished file reads to its end: {}", r["error"]);
        assert_all_valid(&r);
        let recorder = report(&run, "recorder.json");
        let (daemon, mocap, plant) =
            (report(&run, "daemon.json"), report(&run, "mocap.json"), report(&run, "plant.json"));
        for (topic, c) in recorder["channels"].as_object().unwrap() {
            // The recorder counted what it wrote, lost and refused; at the default rate it loses
            // nothing, and only this run's processes publish.
            let zero = Value::from(0);
            assert_eq!(
                (&c["seq_gaps"], &c["buffer_full"], &c["unpaired"]),
                (&zero, &zero, &zero),
                "{topic}: {c}"
            );
            let read = r["channels"][topic]["count"].as_u64().unwrap_or(0);
            assert_eq!(
                c["recorded"].as_u64().unwrap(),
                read,
                "{topic}: the recorder's count against the file's"
            );
        }
        // Poses: every frame the bridge published, and the end-of-stream frame at its stop.
        let poses = "/robot/mocap/pose";
        assert_eq!(count(&r, poses, "end_of_stream"), 1);
        assert_eq!(count(&r, poses, "count") - 1, mocap["frames_published"].as_u64().unwrap());
        // Commands: every one numbered 1.. that the daemon counts, and the seq-0 STOP it sends on
        // its way out whatever the path (`StopOnExit`).
        let commands = "/robot/daemon/command";
        assert_eq!(count(&r, commands, "seq_nonzero"), daemon["commands_published"].as_u64().unwrap());
        assert_eq!(count(&r, commands, "seq_zero"), 1);
        let status = "/robot/daemon/status";
        assert_eq!(count(&r, status, "count"), daemon["status_published"].as_u64().unwrap());
        assert_eq!(r["channels"][status]["seq_ones_to_n"], true);
        // The plant: a true state per tick, a feedback per tick, numbered from 1 without a gap.
        for (topic, published) in
            [("/robot/plant/truth", "ticks"), ("/robot/plant/feedback", "feedback_published")]
        {
            assert_eq!(count(&r, topic, "count"), plant[published].as_u64().unwrap(), "{topic}");
            assert_eq!(r["channels"][topic]["seq_ones_to_n"], true, "{topic}");
        }

        // The export: one CSV per JSON channel with a row per message.
        let csv = h.dir.join("csv");
        let out = Command::new(bins().join("robot-tool"))
            .args(["export", run.join("run.mcap").to_str().unwrap(), "--out-dir", csv.to_str().unwrap()])
            .output()
            .unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        for topic in [poses, commands, status, "/robot/plant/truth", "/robot/plant/feedback"] {
            let file = csv.join(format!("{}.csv", topic.trim_start_matches('/').replace('/', "_")));
            let text = std::fs::read_to_string(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
            let header = text.lines().next().unwrap();
            assert!(header.starts_with("log_time_ns,layout_version,"), "{header}");
            assert_eq!(text.lines().count() as u64 - 1, count(&r, topic, "count"), "{topic}");
        }
        // The supervisor rendered the figures from the recording.
        for png in ["path.png", "polar.png", "diagnostics-safe.png", "timeline.png", "latency.png"] {
            let len = std::fs::metadata(run.join(png)).map_or(0, |m| m.len());
            assert!(len > 10_000, "{png}: {len} bytes");
        }
        assert_eq!(h.leftovers(), Vec::<String>::new());
        tests::system::assert_invariants(
            Messages::of_recording(&run).unwrap(),
            &run,
            &Scenario::load(&path).unwrap(),
        );
    }
}

/// The recorder killed (SIGKILL) while the robot drives: the run goes on, the other processes
/// exit 0, and the file reads, with an independent reader and with ours, up to the kill and no
/// further (how much before it is a figure: a pause of the recorder lengthens it).
#[test]
fn a_killed_recorder_leaves_a_readable_file_and_an_unharmed_loop() {
    let Some(python) = python() else { return };
    let _serial = serial();
    {
        let h = Harness::new("record-killed");
        // A flush interval well below the time a 1 MiB chunk takes to fill (about a second): the
        // file then ends about a flush interval before the kill (printed below, a figure).
        let scenario = h.scenario_with("[recorder]\nflush_interval_ms = 200\n");
        let flush_ns = (scenario::Scenario::load(&scenario).unwrap().recorder.flush_interval_ms * 1e6) as u64;
        let mut sup = Supervised::start(&h, &scenario, 4, &[]);
        sup.wait_ready();
        h.wait_until_driving(Duration::from_millis(500), 0.05);
        let recorder = sup.pid_of("recorder");
        let killed_ns = monotonic_ns();
        // SAFETY: kill(2) on a process the supervisor started for this test.
        assert_eq!(unsafe { libc::kill(recorder, libc::SIGKILL) }, 0);
        let status = sup.wait(Duration::from_secs(90));
        assert!(!status.success(), "a recorder killed is a failed process: the run's status says so");
        let summary = report(&sup.run, "summary.json");
        assert_eq!(summary["exit_status"]["recorder"]["status"], 128 + libc::SIGKILL, "{summary}");
        for name in ["plant-sim", "daemon", "mocap-bridge"] {
            assert_eq!(summary["exit_status"][name]["status"], 0, "{name}: {summary}");
        }
        assert!(sup.output().contains("recorder is optional: the run goes on"), "{}", sup.output());

        let r = check_mcap(&python, &sup.run);
        assert!(r["error"].is_string(), "a killed recorder's file has no end");
        assert_all_valid(&r);
        let offset: i128 = {
            let text = std::fs::read(sup.run.join("run.mcap")).unwrap();
            let ours = recording::read::Recording::open(&sup.run.join("run.mcap")).unwrap();
            assert!(ours.truncated.is_some(), "our reader sees the cut too");
            assert_eq!(
                ours.channels["/robot/plant/truth"].messages.len() as u64,
                count(&r, "/robot/plant/truth", "count"),
                "both readers read the same messages ({} bytes)",
                text.len()
            );
            ours.metadata["clock"]["unix_minus_monotonic_ns"].parse().unwrap()
        };
        let last_ns = (count(&r, "/robot/plant/truth", "last_log_time") as i128 - offset) as u64;
        assert!(count(&r, "/robot/plant/truth", "count") > 0, "the recorder's flushes reached the file");
        assert!(last_ns <= killed_ns, "nothing is written after the kill");
        // The open chunk is lost: about a flush interval (a figure: a pause of the recorder
        // before the kill lengthens it).
        let lost_ms = (killed_ns - last_ns) as f64 * 1e-6;
        println!(
            "RECORDER-KILL: the file ends {lost_ms:.1} ms before the kill (flush every {} ms)",
            flush_ns / 1_000_000
        );
        // The figures came from what the file holds.
        assert!(sup.run.join("path.png").exists(), "{}", sup.output());
        drop(sup);
        assert_eq!(h.leftovers(), Vec::<String>::new());
    }
}

/// `--live`: the recorder serves every channel on a Foxglove WebSocket; a client subscribes
/// and gets the true state at the plant's rate and the scene, while the file is still written
/// whole.
#[test]
fn the_live_view_serves_every_channel() {
    let Some(python) = python() else { return };
    let _serial = serial();
    let h = Harness::new("record-live");
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let scenario = h.scenario_with(&format!("[recorder]\nlive_port = {port}\n"));
    let mut sup = Supervised::start(&h, &scenario, 5, &["--live"]);
    sup.wait_ready();
    let url = format!("ws://127.0.0.1:{port}");
    let seconds = 2.0;
    let live =
        script(&python, "live_client.py", &[&url, &seconds.to_string(), "/robot/plant/truth", "/scene"]);
    println!("live: {live}");
    assert_eq!(live["subprotocol"], "foxglove.sdk.v1");
    let r = {
        assert!(sup.wait(Duration::from_secs(60)).success());
        check_mcap(&python, &sup.run)
    };
    // The live view advertises exactly the file's channels, with the same schemas.
    let advertised = live["channels"].as_object().unwrap();
    for (topic, c) in r["channels"].as_object().unwrap() {
        assert_eq!(advertised[topic]["schemaName"], c["schema"], "{topic}");
        assert_eq!(advertised[topic]["encoding"], c["message_encoding"], "{topic}");
    }
    let truth = live["received"]["/robot/plant/truth"].as_f64().unwrap();
    let rate = scenario::Scenario::load(&scenario).unwrap().plant.rate_hz;
    println!("live: {truth} true states in {seconds} s at {rate} Hz (a figure)");
    assert!(truth > 0.0, "no true state served live");
    assert!(live["last"]["/robot/plant/truth"]["x"].is_f64(), "{live}");
    assert!(live["received"]["/scene"].as_u64().unwrap() >= 1, "the scene is sent every second: {live}");
    assert!(r["error"].is_null());
    assert_all_valid(&r);
    drop(sup);
    assert_eq!(h.leftovers(), Vec::<String>::new());
}

/// A recorder that cannot start (its live view's port is taken) is optional: the supervisor
/// says so, the run goes on with every other process exiting 0, and the run's status shows the
/// failure.
#[test]
fn a_recorder_that_cannot_start_does_not_stop_the_run() {
    let _serial = serial();
    {
        let h = Harness::new("record-nostart");
        let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = taken.local_addr().unwrap().port();
        let scenario = h.scenario_with(&format!("[recorder]\nlive = true\nlive_port = {port}\n"));
        let mut sup = Supervised::start(&h, &scenario, 3, &[]);
        let status = sup.wait(Duration::from_secs(90));
        assert!(!status.success(), "a process that failed makes the run's status non-zero");
        assert!(
            sup.output().contains("recorder is optional: the run goes on without it"),
            "{}",
            sup.output()
        );
        let log = std::fs::read_to_string(sup.run.join("recorder.log")).unwrap();
        assert!(
            log.contains("recorder.live_port") && log.contains("scenario.toml"),
            "the error names the key and the file: {log}"
        );
        let summary = report(&sup.run, "summary.json");
        assert_ne!(summary["exit_status"]["recorder"]["status"], 0, "{summary}");
        for name in ["plant-sim", "daemon", "mocap-bridge"] {
            assert_eq!(summary["exit_status"][name]["status"], 0, "{name}: {summary}");
        }
        drop(sup);
        drop(taken);
        assert_eq!(h.leftovers(), Vec::<String>::new());
    }
}
