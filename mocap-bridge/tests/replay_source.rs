//! The replay source: a pose file in a lab's conventions (y up, millimetres, an offset world)
//! comes out as the poses it was made from, at the recorded timing scaled by the rate, each
//! playback a stream of its own.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use ipc_types::messages::{MocapPose, quality};
use ipc_types::nodes::MOCAP_BRIDGE as BRIDGE;
use ipc_types::services::Ipc;
use mocap_bridge::frame::to_mocap;
use mocap_bridge::outlet::Outlet;
use mocap_bridge::replay;
use mocap_bridge::source::RawPose;
use scenario::{Mocap, MocapFrame, MocapSource, Replay, UpAxis};

fn truth(i: usize) -> RawPose {
    let t = i as f64 / 330.0;
    RawPose { x: t.cos() - 1.0, y: t.sin(), z: 0.1, yaw: t + std::f64::consts::FRAC_PI_2 }
}

#[test]
fn a_recording_plays_back_as_the_poses_it_was_made_from_at_its_timing() {
    let frame = MocapFrame {
        up_axis: UpAxis::Y,
        unit_m: 0.001,
        heading_offset_rad: 0.1,
        axle_offset_m: [0.03, -0.01],
        world_x_m: 0.2,
        world_y_m: 0.4,
        world_yaw_rad: -1.0,
    };
    let dir = std::env::temp_dir().join(format!("replay-source-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("poses.csv");
    let mut csv = String::from("time,frame,x,y,z,qx,qy,qz,qw\n");
    let records = 60;
    for i in 0..records {
        let (p, q) = to_mocap(&frame, truth(i));
        // A recording's own clock and frame numbers; every tenth frame was dropped.
        let n = 1000 + i + i / 10;
        csv.push_str(&format!(
            "{},{n},{},{},{},{},{},{},{}\n",
            12.5 + n as f64 / 330.0,
            p[0],
            p[1],
            p[2],
            q[0],
            q[1],
            q[2],
            q[3]
        ));
    }
    std::fs::write(&file, csv).unwrap();
    let config = Mocap {
        source: MocapSource::Replay,
        replay: Replay { file: file.clone(), rate: 2.0, repeat: true },
        frame,
        ..Default::default()
    };
    let loaded = replay::load(&file).unwrap();
    assert_eq!(loaded.len(), records);

    let namespace = format!("t{}-replay", std::process::id());
    let ipc = Ipc::in_namespace("test", &namespace).unwrap();
    // The recorder's deep buffer: a machine pause of this thread loses nothing (it would take
    // falling 256 poses, 0.39 s of this playback, behind).
    let poses = ipc.recording_receiver_from::<MocapPose>(BRIDGE).unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let player = {
        let (stop, namespace) = (stop.clone(), namespace.clone());
        std::thread::spawn(move || {
            let ipc = Ipc::in_namespace(BRIDGE, &namespace).unwrap();
            let mut outlet = Outlet::new(1, &[], 0, 1);
            replay::run(&loaded, &config, &mut outlet, &ipc.sender().unwrap(), &stop).unwrap()
        })
    };
    let mut got = Vec::new();
    let until = Instant::now() + Duration::from_secs(20);
    // Two playbacks and the start of a third.
    while got.iter().filter(|p: &&MocapPose| p.quality & quality::END_OF_STREAM != 0).count() < 2
        && Instant::now() < until
    {
        while let Some(p) = poses.receive().unwrap() {
            got.push(p);
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    stop.store(true, Ordering::Relaxed);
    let summary = player.join().unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
    // Nothing of the namespace may stay in /dev/shm: the test's own node goes first.
    drop((poses, ipc));
    let config = ipc_types::services::config_for(&namespace).unwrap();
    assert!(
        ipc_types::services::remove_namespace_if_empty(&config).unwrap(),
        "a node of {namespace} is left"
    );

    assert!(summary.plays >= 3 && summary.frames_untracked == 0, "{summary:?}");
    let ends: Vec<usize> = got
        .iter()
        .enumerate()
        .filter(|(_, p)| p.quality & quality::END_OF_STREAM != 0)
        .map(|(i, _)| i)
        .collect();
    let first: Vec<&MocapPose> = got[..ends[0]].iter().collect();
    let second: Vec<&MocapPose> = got[ends[0] + 1..ends[1]].iter().collect();
    for play in [&first, &second] {
        // Every record, each the recorded frame number and the pose the file was made from.
        assert_eq!(play.len(), records);
        for p in play.iter() {
            let i = (0..records).find(|i| (1000 + i + i / 10) as u64 == p.frame).expect("a recorded frame");
            let t = truth(i);
            let err = (p.x - t.x).abs() + (p.y - t.y).abs() + (p.z - t.z).abs();
            let yaw_err = (p.yaw - t.yaw).sin().abs();
            assert!(err < 1e-9 && yaw_err < 1e-9 && p.quality == quality::VALID, "{p:?} vs {t:?}");
        }
        // At the recorded timing, twice as fast: capture times step by half the recorded step.
        for w in play.windows(2) {
            let recorded_ns = (w[1].frame - w[0].frame) as f64 / 330.0 * 1e9;
            let replayed_ns = (w[1].capture_time_ns - w[0].capture_time_ns) as f64;
            assert!((replayed_ns - recorded_ns / 2.0).abs() <= 2.0, "{replayed_ns} vs {recorded_ns}");
        }
    }
    assert_ne!(first[0].stream_id, second[0].stream_id, "each playback is its own stream");
    assert_eq!(got[ends[0]].stream_id, first[0].stream_id);
}
