//! The VRPN source of the bridge against the in-repo test server, in one process (its own
//! iceoryx2 namespace): poses flow as reports arrive, every broken connection (garbage, a
//! disconnect, a server gone silent) becomes a new stream, and no pose is invented.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ipc_types::messages::{BodiesFrame, MocapPose, quality};
use ipc_types::nodes::MOCAP_BRIDGE as BRIDGE;
use ipc_types::services::Ipc;
use mocap_bridge::live::{Live, VrpnSummary};
use mocap_bridge::outlet::Outlet;
use scenario::{Mocap, MocapSource, TrackedBody, Vrpn};
use vrpn::server::{BodyReport, Fault, TestServer};
use vrpn::tracker::PosQuat;

/// The bridge's VRPN source on its own thread, in `namespace`, until `stop`.
fn spawn_bridge(config: &Mocap, namespace: &str, stop: &Arc<AtomicBool>) -> JoinHandle<VrpnSummary> {
    let (stop, config, namespace) = (stop.clone(), config.clone(), namespace.to_owned());
    std::thread::spawn(move || {
        let ipc = Ipc::in_namespace(BRIDGE, &namespace).unwrap();
        let outlet = Outlet::new(1, &[], 0, 1);
        Live::new(&config, outlet, ipc.sender().unwrap(), ipc.sender().unwrap()).run(&stop).unwrap().0
    })
}

fn reports(n: usize) -> Vec<BodyReport> {
    let yaw = (n as f64 * 0.01).sin();
    let q = [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()];
    let robot = PosQuat { sensor: 0, pos: [n as f64 * 1e-3, 0.5, 0.0], quat: q };
    // Standing still, with a measurement's noise (an exact repeat would read as a frozen server).
    let noise = (n % 7) as f64 * 1e-6;
    let obstacle = PosQuat { sensor: 0, pos: [-1.0 + noise, 2.0, 0.0], quat: [0.0, 0.0, 0.0, 1.0] };
    let person = PosQuat { sensor: 0, pos: [1.0 + noise, -2.0, 0.0], quat: [0.0, 0.0, 0.0, 1.0] };
    vec![
        BodyReport { body: 0, pose: robot, velocity: None },
        BodyReport { body: 1, pose: obstacle, velocity: None },
        BodyReport { body: 2, pose: person, velocity: None },
    ]
}

#[test]
fn every_broken_connection_is_a_new_stream_and_no_pose_is_invented() {
    let namespace = format!("t{}-vrpn-source", std::process::id());
    let mut server = TestServer::bind("127.0.0.1", 0, &["Robot", "Obstacle", "Person"]).unwrap();
    let port = server.port();
    let config = Mocap {
        source: MocapSource::Vrpn,
        vrpn: Vrpn {
            server: format!("127.0.0.1:{port}"),
            others: vec![
                TrackedBody {
                    tracker: "Obstacle".into(),
                    sensor: 0,
                    body_id: 7,
                    class: scenario::BodyClass::Object,
                },
                TrackedBody {
                    tracker: "Person".into(),
                    sensor: 0,
                    body_id: 8,
                    class: scenario::BodyClass::Person,
                },
            ],
            reconnect_min_ms: 20.0, // below the daemon's deadline: allowed here, no daemon runs
            silence_reconnect_ms: 300.0,
            ..Default::default()
        },
        ..Default::default()
    };
    // Subscribed before anything is published (the topics keep no history), with the recorder's
    // deep buffer: a machine pause of this thread loses nothing, so every count below is exact.
    let ipc = Ipc::in_namespace("test", &namespace).unwrap();
    let poses = ipc.recording_receiver_from::<MocapPose>(BRIDGE).unwrap();
    let bodies = ipc.recording_receiver_from::<BodiesFrame>(BRIDGE).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let sent = Arc::new(AtomicUsize::new(0));
    // The script, in sends made while a client is connected: garbage at 100, a disconnect at
    // 250, 600 ms of silence at 400, the end at 600.
    let serving = {
        let (stop, sent) = (stop.clone(), sent.clone());
        std::thread::spawn(move || {
            let give_up = Instant::now() + Duration::from_secs(30);
            let mut n = 0;
            while n < 600 && Instant::now() < give_up && !stop.load(Ordering::Relaxed) {
                server.service();
                if server.peers().0 > 0 {
                    match n {
                        100 => server.inject(Fault::Garbage),
                        250 => server.inject(Fault::Disconnect),
                        400 => std::thread::sleep(Duration::from_millis(600)),
                        _ => {}
                    }
                    server.send(1_000_000 + n as u64 * 3030, &reports(n));
                    n += 1;
                    sent.store(n, Ordering::Relaxed);
                }
                std::thread::sleep(Duration::from_micros(3030));
            }
            server.accepted
        })
    };
    let bridge = spawn_bridge(&config, &namespace, &stop);
    let (mut got, mut others, mut frames, mut both) = (Vec::new(), 0, 0, 0);
    let until = Instant::now() + Duration::from_secs(30);
    while sent.load(Ordering::Relaxed) < 600 && Instant::now() < until {
        while let Some(p) = poses.receive().unwrap() {
            got.push(p);
        }
        while let Some(f) = bodies.receive().unwrap() {
            // Each body at most once per frame (a read), each where it stands, the frames
            // numbered within the stream.
            let ids: Vec<u32> = f.samples().iter().map(|b| b.body_id).collect();
            assert!(matches!(ids[..], [7] | [8] | [7, 8]), "{f:?}");
            for b in f.samples() {
                let (x, y) = if b.body_id == 7 { (-1.0, 2.0) } else { (1.0, -2.0) };
                assert!((b.x - x).abs() < 1e-5 && b.y == y && b.quality == quality::VALID, "{b:?}");
                assert!(b.capture_time_ns <= f.publish_time_ns && f.frame >= 1, "{f:?}");
            }
            others += u64::from(f.count);
            frames += 1;
            both += u64::from(f.count == 2);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    std::thread::sleep(Duration::from_millis(100));
    while let Some(p) = poses.receive().unwrap() {
        got.push(p);
    }
    stop.store(true, Ordering::Relaxed);
    let accepted = serving.join().unwrap();
    let summary = bridge.join().unwrap();
    while let Some(p) = poses.receive().unwrap() {
        got.push(p);
    }
    while let Some(f) = bodies.receive().unwrap() {
        frames += 1;
        others += u64::from(f.count);
    }

    // Four connections: the first, after the garbage, after the disconnect, after the silence
    // (a machine pause of the server thread over 300 ms would add a silence and a fifth).
    assert!(summary.connections >= 4 && summary.silence_reconnects >= 1, "{summary:?}");
    assert_eq!(summary.connections, accepted, "{summary:?}");
    let mut streams: Vec<u64> = Vec::new();
    for p in got.iter().filter(|p| p.quality == quality::VALID) {
        if streams.last() != Some(&p.stream_id) {
            assert!(!streams.contains(&p.stream_id), "a stream came back");
            streams.push(p.stream_id);
        }
    }
    assert_eq!(streams, summary.stream_ids);
    // Only the bridge's own stop ends a stream: its last frame, and nothing before it.
    let ends: Vec<&MocapPose> = got.iter().filter(|p| p.quality & quality::END_OF_STREAM != 0).collect();
    assert_eq!(ends.len(), 1);
    assert_eq!(ends[0].stream_id, *streams.last().unwrap());
    // Every pose is a report that was sent (report n at x = n mm), once, in order.
    let valid: Vec<&MocapPose> = got.iter().filter(|p| p.quality == quality::VALID).collect();
    let xs: Vec<f64> = valid.iter().map(|p| p.x).collect();
    assert!(xs.windows(2).all(|w| w[1] > w[0]), "a report twice or out of order");
    for p in &valid {
        let n = (p.x * 1e3).round();
        assert!((0.0..600.0).contains(&n) && (n * 1e-3 - p.x).abs() < 1e-12 && p.y == 0.5, "{p:?}");
        assert!(p.capture_time_ns <= p.publish_time_ns);
    }
    // Within a stream, frames count the poses published, from 1: the bridge may not invent or
    // repeat one. A report it skipped is one a newer report of the same read superseded (a
    // bridge thread held up reads several at once) or one that came out of order: every gap in
    // the reports within a stream is counted as such.
    let mut skipped = 0;
    for s in &streams {
        let ours: Vec<&&MocapPose> = valid.iter().filter(|p| p.stream_id == *s).collect();
        let frames: Vec<u64> = ours.iter().map(|p| p.frame).collect();
        assert_eq!(
            frames,
            (1..=frames.len() as u64).collect::<Vec<_>>(),
            "stream {s}: frames do not count poses"
        );
        skipped += ours.windows(2).map(|w| ((w[1].x - w[0].x) * 1e3).round() as u64 - 1).sum::<u64>();
    }
    assert!(
        skipped <= summary.reports_superseded + summary.reports_out_of_order,
        "{skipped} skipped: {summary:?}"
    );
    // Reports lost are those sent while no connection was up: at most a reconnect's worth each
    // time; the rest arrived, published or superseded.
    let arrived = valid.len() as u64 + summary.reports_superseded;
    assert!(arrived >= 500, "{arrived} of 600 reports");
    // All published, and the end frame.
    assert_eq!(got.len() as u64, summary.frames_published + 1, "{summary:?}");
    // The server sends all three bodies at once: a read with the robot's report has both
    // others too, bar a TCP read that splits a send (only while a connection starts).
    assert!(
        2 * both >= valid.len() as u64,
        "{both} of {frames} frames carry both bodies, {} poses",
        valid.len()
    );
    assert_eq!((summary.bodies_published, summary.bodies_frames_published), (others, frames), "{summary:?}");
    assert_eq!((summary.client.malformed, summary.frames_untracked), (0, 0), "{summary:?}");
    // Nothing of the namespace may stay in /dev/shm: the test's own node goes first.
    drop((poses, bodies, ipc));
    let config = ipc_types::services::config_for(&namespace).unwrap();
    assert!(
        ipc_types::services::remove_namespace_if_empty(&config).unwrap(),
        "a node of {namespace} is left"
    );
}

fn robot(n: usize) -> BodyReport {
    BodyReport { body: 0, pose: reports(n)[0].pose, velocity: None }
}

/// A backlog arriving in one read is not published as fresh: only its newest report goes out;
/// and a server that repeats the last pose bit for bit is, after `max_identical_reports`, a lost
/// body.
#[test]
fn a_backlog_publishes_only_its_newest_and_a_frozen_server_is_not_tracked() {
    let namespace = format!("t{}-vrpn-backlog", std::process::id());
    let mut server = TestServer::bind("127.0.0.1", 0, &["Robot", "Obstacle"]).unwrap();
    let config = Mocap {
        source: MocapSource::Vrpn,
        vrpn: Vrpn { server: format!("tcp://127.0.0.1:{}", server.port()), ..Default::default() },
        ..Default::default()
    };
    let ipc = Ipc::in_namespace("test", &namespace).unwrap();
    let poses = ipc.recording_receiver_from::<MocapPose>(BRIDGE).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let bridge = spawn_bridge(&config, &namespace, &stop);
    let give_up = Instant::now() + Duration::from_secs(20);
    while server.peers().0 == 0 || server.accepted == 0 {
        assert!(Instant::now() < give_up, "the bridge never connected");
        server.service();
        std::thread::sleep(Duration::from_millis(5));
    }
    std::thread::sleep(Duration::from_millis(50));
    server.service(); // the client's cookie
    // Reports 0..9, 3 ms apart, in one write; then 9 identical copies of report 20 and 6 more.
    server.decoys = false;
    // Each write goes out once the bridge has published the one before, so one read meets one
    // write however late the bridge's thread runs (a machine pause would otherwise merge two
    // writes into a backlog of its own).
    let mut got = Vec::new();
    let published = |got: &mut Vec<MocapPose>, n: usize| {
        let until = Instant::now() + Duration::from_secs(10);
        while got.len() < n {
            assert!(Instant::now() < until, "the bridge published {} of {n} frames", got.len());
            while let Some(p) = poses.receive().unwrap() {
                got.push(p);
            }
            std::thread::sleep(Duration::from_micros(200));
        }
    };
    server.send_spaced(1_000_000, 3030, &(0..10).map(robot).collect::<Vec<_>>());
    let mut t = 1_000_000 + 10 * 3030;
    for n in 1..=25 {
        published(&mut got, n);
        server.send(t, &[robot(20)]);
        t += 3030;
    }
    published(&mut got, 26);
    stop.store(true, Ordering::Relaxed);
    let summary = bridge.join().unwrap();
    while let Some(p) = poses.receive().unwrap() {
        got.push(p);
    }
    // Nothing of the namespace may stay in /dev/shm: the test's own node goes first.
    drop((poses, ipc));
    let config = ipc_types::services::config_for(&namespace).unwrap();
    assert!(
        ipc_types::services::remove_namespace_if_empty(&config).unwrap(),
        "a node of {namespace} is left"
    );

    let valid: Vec<&MocapPose> = got.iter().filter(|p| p.quality == quality::VALID).collect();
    assert!(!valid.is_empty(), "no pose: {summary:?}");
    assert_eq!(valid[0].x, 9.0 * 1e-3, "the first pose out is the backlog's newest: {:?}", valid[0]);
    assert!(summary.reports_superseded >= 9, "{summary:?}");
    // Report 20 once, then as itself while it could still be a robot standing still, then not
    // tracked: 10 identical in a row make it a lost body.
    assert_eq!((summary.frames_published, summary.frames_frozen), (26, 15), "{summary:?}");
    assert_eq!(got.len() as u64, summary.frames_published + 1, "all published, and the end frame");
    let (end, got) = got.split_last().unwrap();
    assert_eq!(end.quality, quality::END_OF_STREAM, "the bridge's stop ends the stream: {end:?}");
    let repeats: Vec<u32> = got.iter().filter(|p| p.frame > 1).map(|p| p.quality).collect();
    let lost_at = repeats.iter().position(|q| *q == 0).expect("never untracked");
    assert!(lost_at <= 10 && repeats[lost_at..].iter().all(|q| *q == 0), "{repeats:?}");
}
