//! The whole system closed loop through VRPN: `vrpn-sim-server` serves the plant's truth as a
//! VRPN tracker (in Motive's conventions: y up, millimetres, an offset world), the bridge reads
//! it in either connection mode, and the daemon drives the robot on it. What is asserted is what
//! travelled and was counted, and the invariants on the recording; timings are printed.

use std::time::Duration;

use ipc_types::messages::{CommandMode, MocapPose, PlantState, StopReason, TorqueCommand};
use scenario::Scenario;
use system_sim::check::is_acting;
use system_sim::recorded::Messages;
use tests::system::{Harness, Proc, assert_invariants, eventually, report, serial, workspace};

/// The VRPN example on a free port, in the given mode, written to the run directory.
fn scenario(h: &Harness, tcp_only: bool) -> (std::path::PathBuf, Scenario, u16) {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let text = std::fs::read_to_string(workspace().join("scenarios/vrpn-sim.toml")).unwrap();
    let server = format!("{}localhost:{port}", if tcp_only { "tcp://" } else { "" });
    let text = text.replace("\"localhost:3883\"", &format!("{server:?}"));
    let path = h.dir.join("scenario.toml");
    std::fs::write(&path, text).unwrap();
    let s = Scenario::load(&path).unwrap();
    assert_eq!(s.mocap.vrpn.server, server);
    (path, s, port)
}

fn drives_through_vrpn(tcp_only: bool) {
    let _serial = serial();
    let h = Harness::new(if tcp_only { "vrpn-tcp" } else { "vrpn-udp" });
    let (path, s, _) = scenario(&h, tcp_only);
    let (run, summary) = h.supervise(&path, 5);
    for name in ["plant-sim", "vrpn-sim-server", "daemon", "mocap-bridge"] {
        assert_eq!(summary["exit_status"][name]["status"], 0, "{name}: {summary}");
    }
    let vrpn = &summary["pose_source"];
    assert_eq!(summary["mocap_source"], "vrpn");
    assert_eq!(vrpn["connections"], 1, "{vrpn}");
    // Every report the server sent the bridge was published or superseded by a newer one of the
    // same read (a stall leaves a backlog, and a backlog is never fresh), but for those in flight
    // when the bridge stopped first; none was malformed, untracked or out of order.
    let sent = report(&run, "vrpn-sim-server.json")["reports_sent"].as_u64().unwrap();
    let published = vrpn["frames_published"].as_u64().unwrap();
    let accounted = published + vrpn["reports_superseded"].as_u64().unwrap();
    assert!(
        accounted <= sent && sent - accounted < 5,
        "{published} published and {accounted} accounted of {sent}"
    );
    let client = &vrpn["client"];
    assert_eq!((client["malformed"].as_u64(), client["truncated"].as_u64()), (Some(0), Some(0)), "{vrpn}");
    assert_eq!(
        (vrpn["frames_untracked"].as_u64(), vrpn["reports_out_of_order"].as_u64()),
        (Some(0), Some(0))
    );
    // The test server interleaves a decoy sender and an unknown type with each report.
    assert_eq!(client["other_sender"].as_u64(), client["unknown_type"].as_u64(), "{vrpn}");
    assert!(client["other_sender"].as_u64().unwrap() >= published);
    assert_eq!(h.leftovers(), Vec::<String>::new(), "iceoryx2 resources left after a clean stop");
    let messages = Messages::of_recording(&run).unwrap();
    assert!(messages.commands.iter().any(is_acting), "the daemon never acted on a VRPN pose");
    assert_invariants(messages, &run, &s);
    println!(
        "{published} poses in 5 s; receive to publish p50 {} us, p99 {} us; server stamp to receive p50 {} us, p99 {} us; parked {} (figures)",
        vrpn["receive_to_publish"]["p50_us"],
        vrpn["receive_to_publish"]["p99_us"],
        vrpn["server_stamp_to_receive"]["p50_us"],
        vrpn["server_stamp_to_receive"]["p99_us"],
        summary["parked"]
    );
}

/// VRPN's default mode: the server connects back, reports over UDP.
#[test]
fn the_system_drives_through_vrpn_over_udp() {
    drives_through_vrpn(false);
}

#[test]
fn the_system_drives_through_vrpn_over_tcp() {
    drives_through_vrpn(true);
}

fn start_server(h: &Harness, path: &str) -> Proc {
    let log = h.dir.join("vrpn-sim-server.log");
    let _ = std::fs::remove_file(&log);
    let server = h.spawn("vrpn-sim-server", "vrpn-sim-server", &["--scenario", path]);
    eventually("vrpn-sim-server listens", || {
        std::fs::read_to_string(&log).unwrap_or_default().contains("listening on")
    });
    server
}

/// The motion-capture server dies mid-approach: the daemon stops the robot for the missing
/// poses and never tracks while the server is down; the server comes back, the bridge reconnects
/// on its own as a new stream, and the daemon acts again on it.
#[test]
fn a_vrpn_server_that_dies_and_returns_stops_then_resumes_the_robot() {
    let _serial = serial();
    let h = Harness::new("vrpn-restart");
    let (path, s, _) = scenario(&h, false);
    let path = path.to_str().unwrap();
    let dir = h.dir.to_str().unwrap();
    let rec = h.record();
    let mut plant = h.spawn("plant-sim", "plant-sim", &["run", "--scenario", path, "--run-dir", dir]);
    h.wait_ready::<PlantState>();
    let mut server = start_server(&h, path);
    let mut daemon = h.spawn("daemon", "daemon", &["--scenario", path, "--run-dir", dir]);
    h.wait_ready::<TorqueCommand>();
    let mut bridge = h.spawn("mocap-bridge", "mocap-bridge", &["--scenario", path, "--run-dir", dir]);
    h.wait_ready::<MocapPose>();
    h.wait_until_driving(Duration::from_millis(500), 0.05);
    let watch = ipc_types::services::Ipc::in_namespace("test-watch", &h.namespace).unwrap();
    let commands = watch.recording_receiver::<TorqueCommand>().unwrap();
    let killed = ipc_types::clock::monotonic_ns();
    server.signal(libc::SIGKILL);
    server.wait(Duration::from_secs(20));
    eventually("a STOP for the missing poses", || {
        std::iter::from_fn(|| commands.receive().unwrap())
            .any(|c| c.publish_time_ns > killed && c.stop_reason == StopReason::PoseTimeout as u8)
    });
    let returned = ipc_types::clock::monotonic_ns();
    let mut server = start_server(&h, path);
    eventually("the daemon acts on the server's return", || {
        std::iter::from_fn(|| commands.receive().unwrap())
            .any(|c| c.publish_time_ns > returned && is_acting(&c))
    });
    let rec = rec.finish();
    drop((commands, watch));
    for p in [&mut bridge, &mut daemon, &mut server, &mut plant] {
        p.signal(libc::SIGTERM);
        assert!(p.wait(Duration::from_secs(20)).success(), "{} did not stop cleanly", p.name);
    }
    let cmds = rec.commands();
    let before: Vec<&MocapPose> =
        rec.poses.iter().map(|(_, p)| p).filter(|p| p.publish_time_ns < returned).collect();
    let last = before.last().expect("poses before the kill");
    assert!(
        cmds.iter().all(|c| c.mode != CommandMode::Track as u8
            || c.pose_capture_time_ns <= last.capture_time_ns
            || c.pose_capture_time_ns > returned),
        "TRACK on no pose while the server was down"
    );
    // Captured after the server's return: a bridge held up may still publish the dead server's
    // last reports after `returned`, and those are the old stream's.
    let after: Vec<&MocapPose> =
        rec.poses.iter().map(|(_, p)| p).filter(|p| p.capture_time_ns > returned).collect();
    assert_ne!(after[0].stream_id, last.stream_id, "a reconnection must be a new stream");
    assert_eq!(report(&h.dir, "mocap.json")["connections"], 2);
    h.clean_dead_nodes();
    assert_eq!(h.leftovers(), Vec::<String>::new());
    rec.assert_invariants(&h.dir, &s);
}
