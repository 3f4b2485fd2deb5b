//! The system under measurement: the three real processes, closed loop, with the plant keeping
//! every command's arrival and the daemon every command's timestamps.

use std::path::Path;
use std::time::Duration;

use super::cpu::CpuWindow;
use super::{RunData, Trace};
use crate::system::{Harness, report};

/// Runs plant-sim, daemon (with `wait_strategy`) and mocap-bridge (busy-waiting `bridge_spin_us`
/// before each frame) for `duration` on `scenario`; with `record`, the recorder beside them
/// (started first, stopped last, as the supervisor does), whose `recorder.json` comes back too.
pub fn run(
    h: &Harness,
    scenario: &Path,
    wait_strategy: &str,
    bridge_spin_us: f64,
    duration: Duration,
    record: bool,
) -> anyhow::Result<(RunData, Option<serde_json::Value>)> {
    let mut recorder = record.then(|| {
        let args = ["--scenario", scenario.to_str().unwrap(), "--run-dir", h.dir.to_str().unwrap()];
        h.spawn("recorder", "recorder", &args)
    });
    if recorder.is_some() {
        h.wait_for_log("recorder", "recording to");
    }
    let arrivals = h.dir.join("arrivals.csv");
    let sys = h.start_system_with(
        scenario,
        &["--record-arrivals", arrivals.to_str().unwrap()],
        &["--wait-strategy", wait_strategy],
        &["--spin-before-due-us", &bridge_spin_us.to_string()],
    );
    let mut pids = vec![
        ("mocap-bridge".to_string(), sys.bridge.pid().unwrap_or(0) as u32),
        ("daemon".to_string(), sys.daemon.pid().unwrap_or(0) as u32),
        ("plant-sim".to_string(), sys.plant.pid().unwrap_or(0) as u32),
    ];
    pids.extend(recorder.as_ref().map(|r| ("recorder".to_string(), r.pid().unwrap_or(0) as u32)));
    let cpu = CpuWindow::start(&pids);
    std::thread::sleep(duration);
    let cpu_percent = cpu.finish();
    let statuses = sys.stop();
    anyhow::ensure!(statuses.iter().all(|s| s.success()), "a process failed: {statuses:?}");
    let recorded = match recorder.as_mut() {
        Some(r) => {
            r.signal(libc::SIGTERM);
            anyhow::ensure!(
                r.wait(Duration::from_secs(10)).success(),
                "the recorder failed: {}",
                h.log("recorder")
            );
            Some(report(&h.dir, "recorder.json"))
        }
        None => None,
    };

    let mocap = report(&h.dir, "mocap.json");
    let daemon = report(&h.dir, "daemon.json");
    let delivered = ["poses_accepted", "poses_rejected"].iter().filter_map(|k| daemon[k].as_u64()).sum();
    let arrived = read_arrivals(&arrivals)?;
    let traces = read_commands(&h.dir.join("commands.csv"), &arrived)?;
    let data = RunData {
        traces,
        frames_sent: mocap["frames_published"].as_u64().unwrap_or(0),
        frames_delivered: delivered,
        frames_late: mocap["frames_skipped_late"].as_u64().unwrap_or(0),
        cpu_percent,
    };
    Ok((data, recorded))
}

/// `seq -> arrival` at the plant.
fn read_arrivals(path: &Path) -> anyhow::Result<std::collections::HashMap<u64, u64>> {
    let mut r = csv::Reader::from_path(path)?;
    let mut map = std::collections::HashMap::new();
    for row in r.records() {
        let row = row?;
        map.insert(row[0].parse()?, row[2].parse()?);
    }
    Ok(map)
}

/// One trace per command computed from a pose and applied by the plant.
fn read_commands(path: &Path, arrived: &std::collections::HashMap<u64, u64>) -> anyhow::Result<Vec<Trace>> {
    let mut r = csv::Reader::from_path(path)?;
    let headers = r.headers()?.clone();
    let col = |name: &str| {
        headers.iter().position(|h| h == name).ok_or_else(|| anyhow::anyhow!("no column {name}"))
    };
    let (seq, frame, capture, published, received, command) = (
        col("seq")?,
        col("pose_frame")?,
        col("pose_capture_time_ns")?,
        col("pose_publish_time_ns")?,
        col("pose_receive_time_ns")?,
        col("publish_time_ns")?,
    );
    let mut traces = Vec::new();
    for row in r.records() {
        let row = row?;
        let get = |i: usize| row[i].parse::<u64>();
        if get(received)? == 0 {
            continue; // a STOP from a timer, not from a pose
        }
        if let Some(&arrival) = arrived.get(&get(seq)?) {
            traces.push(Trace {
                frame: get(frame)?,
                capture_ns: get(capture)?,
                source_publish_ns: get(published)?,
                relay_receive_ns: get(received)?,
                relay_publish_ns: get(command)?,
                sink_receive_ns: arrival,
            });
        }
    }
    Ok(traces)
}
