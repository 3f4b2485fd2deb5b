//! A simulated run's directory, as a real run leaves it: the daemon's files (`commands.csv`,
//! the missed deadlines, the rejected poses), each process's report (`daemon.json`,
//! `plant.json`, `mocap.json`; with an ODrive `actuator.json` and `actuator-events.txt`), the
//! frames the faults touched (`faults.csv`), `summary.json`, the recording (`run.mcap`, through
//! the `recording` crate: Foxglove, the CSV export and the plots read it as a real one) and the
//! plots rendered from it.

use std::path::Path;

use anyhow::{Context, Result};
use daemon::telemetry::{RunFiles, status_message};
use ipc_types::messages::StopReason;
use recording::read::Recording;
use recording::write::Writer;
use scenario::Scenario;
use serde_json::json;

use crate::check::{self, Violation};
use crate::config::SimConfig;
use crate::schedule::{SimFault, to_text};
use crate::trace::Trace;

/// The recording's clock: virtual nanoseconds are shown as nanoseconds since the Unix epoch.
const UNIX_MINUS_VIRTUAL_NS: i128 = 0;

/// Writes the run's directory `dir` (it must not exist or be empty). `plots`: render them too.
#[allow(clippy::too_many_arguments)]
pub fn write(
    dir: &Path,
    scenario: &Scenario,
    scenario_path: &Path,
    cfg: &SimConfig,
    faults: &[SimFault],
    trace: &Trace,
    violations: &[Violation],
    plots: bool,
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut files =
        RunFiles::create(dir, false).with_context(|| format!("writing into {}", dir.display()))?;
    for e in &trace.daemon_events {
        files.record(e)?;
    }
    files.finish()?;
    let json = |name: &str, v: serde_json::Value| -> Result<()> {
        std::fs::write(dir.join(name), serde_json::to_string_pretty(&v)?)
            .with_context(|| format!("writing {name}"))
    };
    let last = trace.daemon_ends.last().copied().unwrap_or_default();
    let mut daemon = serde_json::to_value(last)?;
    daemon["status_published"] = json!(trace.daemon_snapshots.len());
    daemon["final_stop_reason"] = json!(StopReason::from_u8(last.stop_reason).map_or("?", StopReason::name));
    json("daemon.json", daemon.clone())?;
    // The plant's report, or the ODrive emulator's and the actuator's.
    let plant = match &trace.odrive_end {
        Some(e) => serde_json::to_value(e)?,
        None => trace.plant_ends.last().map(serde_json::to_value).transpose()?.unwrap_or_default(),
    };
    json("plant.json", plant.clone())?;
    let actuator = trace.actuator_ends.last().map(serde_json::to_value).transpose()?;
    if let Some(a) = &actuator {
        json("actuator.json", a.clone())?;
        // What its shell would log beyond the gate: faults, re-arms, a failed start.
        let log: String =
            trace.actuator_events.iter().map(|(t, e)| format!("{:.9} {e}\n", *t as f64 * 1e-9)).collect();
        std::fs::write(dir.join("actuator-events.txt"), log).context("writing actuator-events.txt")?;
    }
    // The counts of the gate the daemon's commands met: the plant's or the actuator's.
    let gate = actuator.as_ref().unwrap_or(&plant);
    let mocap =
        trace.bridge_runs.last().map(|r| serde_json::to_value(&r.summary)).transpose()?.unwrap_or_default();
    json("mocap.json", mocap.clone())?;
    let touched: Vec<_> = trace.bridge_runs.iter().flat_map(|r| r.touched.iter().copied()).collect();
    if !touched.is_empty() {
        mocap_bridge::bridge::write_fault_log(&dir.join("faults.csv"), &touched)?;
    }
    let clearance = check::clearance(scenario, trace);
    let final_rho = plant["final_rho_m"].as_f64();
    json(
        "summary.json",
        json!({
            "simulated": true,
            "seed": cfg.seed,
            "duration_s": cfg.duration_ns as f64 * 1e-9,
            "faults": to_text(faults),
            "digest": format!("{:016x}", trace.digest.value()),
            "parked": final_rho.is_some_and(|r| r < plant_sim::montecarlo::PARKED_M),
            "final_rho_m": final_rho,
            "min_obstacle_clearance_m": clearance.driven_m,
            "min_clearance_coasting_m": clearance.coasting_m,
            "min_clearance_held_m": clearance.held_m,
            "deadline_misses": daemon["deadline_misses"],
            "stop_events": daemon["stop_events"],
            "rejected_poses": daemon["poses_rejected"],
            "overruns": daemon["overruns"],
            "commands_published": trace.commands.len(),
            "poses_accepted": daemon["poses_accepted"],
            "plant_watchdog_trips": gate["watchdog_trips"],
            "plant_commands_rejected": gate["commands_rejected"],
            "frames_published": trace.poses.len(),
            "frames_skipped_late": mocap["frames_skipped_late"],
            "daemon_final_stop_reason": daemon["final_stop_reason"],
            "links": trace.links.iter().map(|(name, c)| (name.to_string(), json!(c))).collect::<serde_json::Map<_, _>>(),
            "invariants_broken": violations.iter().map(|v| v.to_string()).collect::<Vec<_>>(),
        }),
    )?;
    let mcap = dir.join(recording::channels::FILE);
    record(&mcap, scenario_path, trace)?;
    if plots {
        plant_sim::plot::recorded::render(&Recording::open(&mcap)?, dir)?;
    }
    Ok(())
}

/// Every message that travelled into `path`, the daemon's status at its rate among them.
fn record(path: &Path, scenario_path: &Path, trace: &Trace) -> Result<()> {
    let toml = std::fs::read_to_string(scenario_path)
        .with_context(|| format!("reading {}", scenario_path.display()))?;
    let mut w = Writer::create(path, &toml, &scenario_path.display().to_string(), UNIX_MINUS_VIRTUAL_NS)?;
    for p in &trace.poses {
        w.add(p)?;
    }
    for c in &trace.commands {
        w.add(c)?;
    }
    for f in &trace.feedback {
        w.add(f)?;
    }
    for s in &trace.truth {
        w.add(s)?;
    }
    // The status as the telemetry thread sends it: compute times since the last one.
    let mut compute = Vec::new();
    let mut next = 0;
    for (seq, s) in trace.daemon_snapshots.iter().enumerate() {
        while let Some(c) = trace.commands.get(next).filter(|c| c.publish_time_ns <= s.at_ns) {
            compute.push(c.compute_ns);
            next += 1;
        }
        w.add(&status_message(s, seq as u64 + 1, &mut compute, s.at_ns))?;
    }
    w.finish()
}
