//! `summary.json` of a run: the processes' own reports plus their exit statuses.

use std::path::Path;

use ipc_types::messages::{RejectReason, StopReason};
use serde_json::{Value, json};

fn read(run_dir: &Path, name: &str) -> Value {
    std::fs::read_to_string(run_dir.join(name))
        .ok()
        .and_then(|t| serde_json::from_str(&t).ok())
        .unwrap_or(Value::Null)
}

/// `name=status[:restarts]` as JSON; the status as the shell reports it (128 + n: signal n).
fn exit_entry(spec: &str) -> anyhow::Result<(String, Value)> {
    let (name, rest) = spec.split_once('=').ok_or_else(|| anyhow::anyhow!("`{spec}` is not name=status"))?;
    let (status, restarts) = rest.split_once(':').unwrap_or((rest, "0"));
    let status: i64 = status.parse()?;
    let meaning = match status {
        0 => "exited cleanly".to_string(),
        s if s > 128 => format!("killed by signal {}", s - 128),
        s => format!("failed with status {s}"),
    };
    Ok((
        name.to_string(),
        json!({ "status": status, "meaning": meaning, "restarts": restarts.parse::<u64>()? }),
    ))
}

/// The run's deadline misses, rejected poses and skipped frames, each explained by a stall the
/// probe saw or not (a probe that did not run explains nothing). What the daemon counted but did
/// not record (a record lost, a file missing) is unexplained: the totals come from its counters.
fn against_stalls(
    run_dir: &Path,
    scenario: &scenario::Scenario,
    daemon: &Value,
    mocap: &Value,
) -> anyhow::Result<Value> {
    let stalls = stall_probe::Report::read(&run_dir.join(stall_probe::REPORT_FILE)).ok();
    let frame_ns = (1e9 / scenario.timing.control_rate_hz) as u64;
    let explains = |from: u64, to: u64| stalls.as_ref().is_some_and(|r| r.explains_gap(from, to, frame_ns));
    let misses: u64 = daemon::telemetry::read_misses(run_dir)?
        .iter()
        .filter(|m| explains(m.since_ns, m.detected_ns))
        .map(|m| m.periods)
        .sum();
    // Only a pose that waited too long in a queue can be refused while nothing is wrong.
    let rejections = daemon::telemetry::read_rejections(run_dir)?
        .iter()
        .filter(|r| r.reason == RejectReason::TooOld.name() && explains(r.capture_ns, r.at_ns))
        .count() as u64;
    let mut skipped = 0;
    for w in mocap["late_wakeups"].as_array().into_iter().flatten() {
        let (due, woke) = (w["due_ns"].as_u64().unwrap_or(0), w["woke_ns"].as_u64().unwrap_or(0));
        if stalls.as_ref().is_some_and(|r| r.explains_late_wakeup(due, woke)) {
            skipped += w["frames_skipped"].as_u64().unwrap_or(0);
        }
    }
    let unexplained = |total: &Value, explained: u64| total.as_u64().map(|t| t.saturating_sub(explained));
    let probe = stalls.as_ref().map_or(Value::Null, |r| {
        json!({
            "wakeups": r.wakeups,
            "fifo_applied": r.fifo_applied,
            // Below real-time priority the probe also sees the system's own delays as stalls.
            "explanations_reliable": r.fifo_applied,
            "latency_p50_us": r.latency_p50_us,
            "latency_p99_us": r.latency_p99_us,
            "worst_latency_us": r.worst_latency_us,
            "stalls_over_threshold": r.stalls.len() as u64 + r.stalls_not_kept,
            "threshold_us": r.config.threshold_ns / 1000,
            "stalls": r.stalls,
        })
    });
    Ok(json!({
        "deadline_misses_explained": misses,
        "deadline_misses_unexplained": unexplained(&daemon["deadline_misses"], misses),
        "rejected_poses_explained": rejections,
        "rejected_poses_unexplained": unexplained(&daemon["poses_rejected"], rejections),
        "frames_skipped_late_explained": skipped,
        "frames_skipped_late_unexplained": unexplained(&mocap["frames_skipped_late"], skipped),
        "stall_probe": probe,
    }))
}

pub fn run(run_dir: &Path, scenario: &Path, exits: &[String]) -> anyhow::Result<()> {
    let scenario = scenario::Scenario::load(scenario)?;
    let plant = read(run_dir, "plant.json");
    let daemon = read(run_dir, "daemon.json");
    let mocap = read(run_dir, "mocap.json");
    // A paced source's record: the bridge's own, or with the simulated VRPN server, the server's
    // (its late frames are the poses the daemon missed).
    let sim_server = read(run_dir, "vrpn-sim-server.json");
    let paced = if sim_server.is_null() { &mocap } else { &sim_server["pacing"] };
    let explained = against_stalls(run_dir, &scenario, &daemon, paced)?;
    let mut exit_status = serde_json::Map::new();
    for spec in exits {
        let (name, entry) = exit_entry(spec)?;
        exit_status.insert(name, entry);
    }
    let final_rho = plant["final_rho_m"].as_f64();
    let mut summary = json!({
        "parked": final_rho.is_some_and(|r| r < 0.05),
        "final_rho_m": final_rho,
        "min_obstacle_clearance_m": plant["min_obstacle_clearance_m"],
        "deadline_misses": daemon["deadline_misses"],
        "stop_events": daemon["stop_events"],
        "rejected_poses": daemon["poses_rejected"],
        "overruns": daemon["overruns"],
        "commands_published": daemon["commands_published"],
        "telemetry_dropped": daemon["telemetry_dropped"],
        "poses_accepted": daemon["poses_accepted"],
        "plant_watchdog_trips": plant["watchdog_trips"],
        "plant_commands_rejected": plant["commands_rejected"],
        "frames_published": mocap["frames_published"],
        "frames_skipped_late": paced["frames_skipped_late"],
        "mocap_source": scenario.mocap.source,
        // VRPN and replay: their counters and latencies as the bridge wrote them.
        "pose_source": if scenario.mocap.source == scenario::MocapSource::Sim { Value::Null } else { mocap.clone() },
        "exit_status": exit_status,
        "final_pose": { "x": plant["final_x"], "y": plant["final_y"], "theta": plant["final_theta"] },
        "plant_track_expiries": plant["track_expiries"],
        "saturated_commands": daemon["saturated_commands"],
        "backup_commands": daemon["backup_commands"],
        "backup_infeasible": daemon["backup_infeasible"],
        "feedback_rejected": daemon["feedback_rejected"],
        "daemon_final_stop_reason": daemon["final_stop_reason"],
        // The other tracked bodies, as the daemon counted them (`docs/bodies.md`).
        "bodies": daemon.as_object().map(|d| {
            d.iter().filter(|(k, _)| k.starts_with("bod")).map(|(k, v)| (k.clone(), v.clone())).collect::<serde_json::Map<_, _>>()
        }),
        "realtime": {
            "daemon": read(run_dir, "realtime-daemon.json"),
            "plant-sim": read(run_dir, "realtime-plant-sim.json"),
            "mocap-bridge": read(run_dir, "realtime-mocap-bridge.json"),
            "vrpn-sim-server": read(run_dir, "realtime-vrpn-sim-server.json"),
        },
    });
    if let (Some(s), Some(e)) = (summary.as_object_mut(), explained.as_object()) {
        s.extend(e.clone());
    }
    summary["recording"] = recording(&read(run_dir, "recorder.json"));
    std::fs::write(run_dir.join("summary.json"), serde_json::to_string_pretty(&summary)?)?;

    let f = |v: &Value| v.as_f64().map_or("n/a".to_string(), |x| format!("{x:.4}"));
    let n = |v: &Value| v.as_u64().map_or("n/a".to_string(), |x| x.to_string());
    println!("run {}:", run_dir.display());
    println!(
        "  parked: {} (final rho {} m), min obstacle clearance {} m",
        summary["parked"],
        f(&summary["final_rho_m"]),
        f(&summary["min_obstacle_clearance_m"])
    );
    println!(
        "  daemon: {} commands, {} deadline misses ({} not explained by a machine stall), {} stops, {} rejected poses, {} overruns",
        n(&summary["commands_published"]),
        n(&summary["deadline_misses"]),
        n(&summary["deadline_misses_unexplained"]),
        n(&summary["stop_events"]),
        n(&summary["rejected_poses"]),
        n(&summary["overruns"])
    );
    println!(
        "  machine: worst wake-up {} us, {} stalls over {} us; bridge skipped {} frames late ({} unexplained)",
        f(&summary["stall_probe"]["worst_latency_us"]),
        n(&summary["stall_probe"]["stalls_over_threshold"]),
        n(&summary["stall_probe"]["threshold_us"]),
        n(&summary["frames_skipped_late"]),
        n(&summary["frames_skipped_late_unexplained"])
    );
    let refused: Vec<String> = ["daemon", "plant-sim", "mocap-bridge"]
        .iter()
        .flat_map(|p| summary["realtime"][*p]["refused"].as_array().cloned().unwrap_or_default())
        .filter_map(|v| v.as_str().map(String::from))
        .collect();
    let probe_fifo = summary["stall_probe"]["fifo_applied"].as_bool().unwrap_or(false);
    if refused.is_empty() {
        println!("  real-time profile: applied (stall probe SCHED_FIFO: {probe_fifo})");
    } else {
        println!("  real-time profile: NOT fully applied: {}", refused.join("; "));
    }
    if summary["daemon_final_stop_reason"] == StopReason::WaitingForBodies.name() {
        println!(
            "  WARNING: a declared body (docs/bodies.md) was never seen: the robot stood stopped waiting for it"
        );
    }
    if summary["daemon_final_stop_reason"] == StopReason::StreamUntrusted.name() {
        println!(
            "  WARNING: the pose stream reset its numbering and stayed untrusted: the robot stood stopped"
        );
    }
    let r = &summary["recording"];
    if !r.is_null() {
        println!(
            "  recording: {} messages in {} bytes; lost {} (sequence gaps), {} full buffers, {} refused from unpaired publishers",
            n(&r["recorded"]),
            n(&r["bytes"]),
            n(&r["seq_gaps"]),
            n(&r["buffer_full"]),
            n(&r["unpaired"])
        );
    }
    for (name, e) in &exit_status {
        println!("  {name}: {} (restarts {})", e["meaning"].as_str().unwrap_or(""), e["restarts"]);
    }
    Ok(())
}

/// The recorder's counts over every channel (`recorder.json`), so a lossy recording shows in the
/// run's summary; null without a recorder (or when it died before writing them).
fn recording(recorder: &Value) -> Value {
    let Some(channels) = recorder["channels"].as_object() else { return Value::Null };
    let total = |key: &str| channels.values().filter_map(|c| c[key].as_u64()).sum::<u64>();
    json!({
        "file": recorder["file"],
        "bytes": recorder["bytes"],
        "recorded": total("recorded"),
        "seq_gaps": total("seq_gaps"),
        "buffer_full": total("buffer_full"),
        "unpaired": total("unpaired"),
    })
}
