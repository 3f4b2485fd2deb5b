//! The whole system closed loop through VRPN: `vrpn-sim-server` serves the plant's truth as a
//! VRPN tracker (in Motive's conventions: y up, millimetres, an offset world), the bridge reads
//! it in either connection mode, and the daemon parks the robot. Bounds come from the configured
//! deadlines; misses must be explained by the machine's stalls.

use std::time::{Duration, Instant};

use ipc_types::messages::{CommandMode, MocapPose, PlantState, TorqueCommand};
use scenario::Scenario;
use tests::faults::{Bounds, check_reaction, commands, first_acting_after, first_stop_after};
use tests::held::{explained_run, first_judged, judged, parked_unless_held, run_parked_unless_held};
use tests::system::{Harness, Proc, report, serial, workspace};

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

fn parks_through_vrpn(tcp_only: bool) {
    let _serial = serial();
    let test = if tcp_only { "vrpn over tcp" } else { "vrpn over udp" };
    first_judged(test, |attempt| {
        let h = Harness::new(&format!("{}-{attempt}", if tcp_only { "vrpn-tcp" } else { "vrpn-udp" }));
        let (path, s, _) = scenario(&h, tcp_only);
        let (run, summary) = h.supervise(&path, 10);
        assert!(
            summary["min_obstacle_clearance_m"].as_f64().unwrap() > 0.0,
            "touched the obstacle: {summary}"
        );
        // The simulated server's own late frames too, explained by a stall or not at all.
        let explained = explained_run(test, &run, &s, &summary);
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
        assert!(
            !explained || published as f64 > 10.0 * s.timing.control_rate_hz * 0.9,
            "{published} poses in 10 s"
        );
        let client = &vrpn["client"];
        assert_eq!(
            (client["malformed"].as_u64(), client["truncated"].as_u64()),
            (Some(0), Some(0)),
            "{vrpn}"
        );
        assert_eq!(
            (vrpn["frames_untracked"].as_u64(), vrpn["reports_out_of_order"].as_u64()),
            (Some(0), Some(0))
        );
        // The test server interleaves a decoy sender and an unknown type with each report.
        assert_eq!(client["other_sender"].as_u64(), client["unknown_type"].as_u64(), "{vrpn}");
        assert!(client["other_sender"].as_u64().unwrap() >= published);
        println!(
            "receive to publish p50 {} us, p99 {} us; server stamp to receive p50 {} us, p99 {} us",
            vrpn["receive_to_publish"]["p50_us"],
            vrpn["receive_to_publish"]["p99_us"],
            vrpn["server_stamp_to_receive"]["p50_us"],
            vrpn["server_stamp_to_receive"]["p99_us"]
        );
        assert_eq!(h.leftovers(), Vec::<String>::new(), "iceoryx2 resources left after a clean stop");
        if !explained || !run_parked_unless_held(test, &run, &s, &summary) {
            return None;
        }
        Some(())
    });
}

/// VRPN's default mode: the server connects back, reports over UDP.
#[test]
fn the_system_parks_through_vrpn_over_udp() {
    parks_through_vrpn(false);
}

#[test]
fn the_system_parks_through_vrpn_over_tcp() {
    parks_through_vrpn(true);
}

fn start_server(h: &Harness, path: &str) -> Proc {
    let log = h.dir.join("vrpn-sim-server.log");
    let _ = std::fs::remove_file(&log);
    let server = h.spawn("vrpn-sim-server", "vrpn-sim-server", &["--scenario", path]);
    let start = Instant::now();
    while !std::fs::read_to_string(&log).unwrap_or_default().contains("listening on") {
        assert!(start.elapsed() < Duration::from_secs(20), "vrpn-sim-server never listened");
        std::thread::sleep(Duration::from_millis(10));
    }
    server
}

/// The motion-capture server dies mid-approach: the daemon stops the robot within the pose
/// deadline of the last pose; the server comes back, the bridge reconnects on its own as a new
/// stream, the daemon resumes after its run of valid poses, and the robot parks.
#[test]
fn a_vrpn_server_that_dies_and_returns_stops_then_resumes_the_robot() {
    let _serial = serial();
    first_judged("vrpn server returned", |attempt| {
        let h = Harness::new(&format!("vrpn-restart-{attempt}"));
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
        h.wait_until_driving(Duration::from_secs(2), 0.1); // mid-approach
        server.signal(libc::SIGKILL);
        server.wait(Duration::from_secs(5));
        std::thread::sleep(Duration::from_millis(1500));
        let returned = ipc_types::clock::monotonic_ns();
        let mut server = start_server(&h, path);
        std::thread::sleep(Duration::from_secs(8));
        let rec = rec.finish();
        for p in [&mut bridge, &mut daemon, &mut server, &mut plant] {
            p.signal(libc::SIGTERM);
            assert!(p.wait(Duration::from_secs(10)).success(), "{} did not stop cleanly", p.name);
        }

        // The stop: within the pose deadline (plus a frame) of the last pose before the kill.
        let cmds = commands(&rec);
        // A held run is checked for what needs no stall probe, and run again.
        let judged = judged("vrpn server returned", &rec.stalls);
        let before: Vec<&MocapPose> =
            rec.poses.iter().map(|(_, p)| p).filter(|p| p.publish_time_ns < returned).collect();
        let last = before.last().expect("poses before the kill");
        let stop = first_stop_after(&cmds, last.publish_time_ns).expect("no STOP after the server died");
        let frame_ns = (1e9 / s.timing.control_rate_hz) as u64;
        let bound = (s.daemon.pose_deadline_ms * 1e6) as u64 + frame_ns;
        check_reaction(
            "STOP after the last VRPN pose",
            last.capture_time_ns,
            stop.publish_time_ns,
            bound,
            &rec.stalls,
        );
        assert!(
            cmds.iter().all(|c| c.mode != CommandMode::Track as u8
                || c.publish_time_ns <= stop.publish_time_ns
                || c.publish_time_ns > returned),
            "TRACK while the server was down"
        );
        // The return: a new stream, and the robot driven again, then parked.
        let after: Vec<&MocapPose> =
            rec.poses.iter().map(|(_, p)| p).filter(|p| p.publish_time_ns > returned).collect();
        assert!(!after.is_empty(), "no poses after the server returned");
        assert_ne!(after[0].stream_id, last.stream_id, "a reconnection must be a new stream");
        assert!(first_acting_after(&cmds, returned).is_some(), "the daemon never resumed");
        let mocap = report(&h.dir, "mocap.json");
        assert_eq!(mocap["connections"], 2, "{mocap}");
        let plant = report(&h.dir, "plant.json");
        assert!(plant["min_obstacle_clearance_m"].as_f64().unwrap() > 0.0, "{plant}");
        h.clean_dead_nodes();
        assert_eq!(h.leftovers(), Vec::<String>::new());
        let rho = plant["final_rho_m"].as_f64().unwrap();
        if !judged
            || !parked_unless_held(
                "vrpn server returned",
                &h.dir,
                &Bounds::of(&s),
                &rec.stalls,
                rho,
                returned,
            )
        {
            return None;
        }
        Some(())
    });
}
