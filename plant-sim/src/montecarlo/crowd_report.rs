//! The moving-bodies Monte Carlo's table: per cell, contacts by fault, margins, parking against
//! the static baseline, freezing, brake fallbacks and the step's compute time.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;

use super::crowd::CrowdOutcome;

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CellSummary {
    pub cell: String,
    pub runs: usize,
    pub at_fault: usize,
    pub passive: usize,
    pub in_margin_moving: usize,
    pub parked_pct: f64,
    /// Median time to park over the runs that parked, with people and without [s].
    pub t_park_p50_s: Option<f64>,
    pub baseline_t_park_p50_s: Option<f64>,
    pub frozen: usize,
    /// Runs with at least one tick at which not even braking passed the check.
    pub brake_fallback_runs: usize,
    pub breaches: u64,
    pub lost: u64,
    /// The largest of the runs' 99th percentiles of the step's wall time [us].
    pub step_p99_max_us: f64,
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    (!v.is_empty()).then(|| v[v.len() / 2])
}

/// One summary per cell, in the order the cells first appear.
pub fn summarize(outcomes: &[CrowdOutcome]) -> Vec<CellSummary> {
    let mut names: Vec<&str> = Vec::new();
    for o in outcomes {
        if !names.contains(&o.cell.as_str()) {
            names.push(&o.cell);
        }
    }
    names
        .into_iter()
        .map(|name| {
            let runs: Vec<&CrowdOutcome> = outcomes.iter().filter(|o| o.cell == name).collect();
            let count = |f: fn(&CrowdOutcome) -> bool| runs.iter().filter(|o| f(o)).count();
            CellSummary {
                cell: name.to_string(),
                runs: runs.len(),
                at_fault: count(|o| o.at_fault),
                passive: count(|o| o.passive),
                in_margin_moving: count(|o| o.in_margin_moving),
                parked_pct: 100.0 * count(|o| o.parked) as f64 / runs.len() as f64,
                t_park_p50_s: median(runs.iter().filter_map(|o| o.t_park_s).collect()),
                baseline_t_park_p50_s: median(runs.iter().filter_map(|o| o.baseline_t_park_s).collect()),
                frozen: count(|o| o.frozen),
                brake_fallback_runs: count(|o| o.brake_fallback_ticks > 0),
                breaches: runs.iter().map(|o| o.breaches).sum(),
                lost: runs.iter().map(|o| o.lost).sum(),
                step_p99_max_us: runs.iter().map(|o| o.step_p99_ns).max().unwrap_or(0) as f64 * 1e-3,
            }
        })
        .collect()
}

pub fn markdown(summaries: &[CellSummary], seed: u64) -> String {
    let mut s = String::new();
    let _ = writeln!(s, "Moving bodies, `safe` mode, seed {seed}\n");
    let _ = writeln!(
        s,
        "| cell | runs | at fault | passive | in margin moving | parked | t park p50 (alone) [s] | frozen | brake fallback | breaches | lost | step p99 max [us] |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|---|---|---|---|");
    let t = |o: Option<f64>| o.map_or("-".to_string(), |t| format!("{t:.2}"));
    for c in summaries {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {:.1}% | {} ({}) | {} | {} | {} | {} | {:.1} |",
            c.cell,
            c.runs,
            c.at_fault,
            c.passive,
            c.in_margin_moving,
            c.parked_pct,
            t(c.t_park_p50_s),
            t(c.baseline_t_park_p50_s),
            c.frozen,
            c.brake_fallback_runs,
            c.breaches,
            c.lost,
            c.step_p99_max_us
        );
    }
    s
}

/// `runs.csv`, `summary.json` and `summary.md` in `out`.
pub fn write(out: &Path, outcomes: &[CrowdOutcome], summaries: &[CellSummary], seed: u64) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let path = out.join("runs.csv");
    let mut w = csv::Writer::from_path(&path).with_context(|| format!("writing {}", path.display()))?;
    for o in outcomes {
        w.serialize(o)?;
    }
    w.flush()?;
    let path = out.join("summary.json");
    let json = serde_json::json!({ "seed": seed, "cells": summaries });
    std::fs::write(&path, serde_json::to_string_pretty(&json)?)
        .with_context(|| format!("writing {}", path.display()))?;
    let path = out.join("summary.md");
    std::fs::write(&path, markdown(summaries, seed)).with_context(|| format!("writing {}", path.display()))
}
