//! `summary.json` of a run: the processes' own reports plus their exit statuses.

use std::path::Path;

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

pub fn run(run_dir: &Path, exits: &[String]) -> anyhow::Result<()> {
    let plant = read(run_dir, "plant.json");
    let daemon = read(run_dir, "daemon.json");
    let mocap = read(run_dir, "mocap.json");
    let mut exit_status = serde_json::Map::new();
    for spec in exits {
        let (name, entry) = exit_entry(spec)?;
        exit_status.insert(name, entry);
    }
    let final_rho = plant["final_rho_m"].as_f64();
    let summary = json!({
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
        "frames_skipped_late": mocap["frames_skipped_late"],
        "exit_status": exit_status,
        "final_pose": { "x": plant["final_x"], "y": plant["final_y"], "theta": plant["final_theta"] },
    });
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
        "  daemon: {} commands, {} deadline misses, {} stops, {} rejected poses, {} overruns",
        n(&summary["commands_published"]),
        n(&summary["deadline_misses"]),
        n(&summary["stop_events"]),
        n(&summary["rejected_poses"]),
        n(&summary["overruns"])
    );
    for (name, e) in &exit_status {
        println!("  {name}: {} (restarts {})", e["meaning"].as_str().unwrap_or(""), e["restarts"]);
    }
    Ok(())
}
