//! The Monte Carlo results: one CSV row per (scenario, controller), and per controller the
//! summary table (markdown and JSON).

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use serde::Serialize;

use super::Outcome;

/// The table's numbers for one controller.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub controller: String,
    pub scenarios: usize,
    pub parked_pct: f64,
    pub penetrated_pct: f64,
    /// Penetration depth over the runs that penetrated [m] (0 when none did).
    pub depth_p50_m: f64,
    pub depth_p90_m: f64,
    pub depth_max_m: f64,
    /// Runs that came closer to a boundary than the `safe` margin (1e-6 m of rounding allowed).
    pub entered_margin_pct: f64,
    pub stuck_pct: f64,
    /// Time to 5 cm over the runs that got there [s].
    pub t_5cm_p50_s: Option<f64>,
    pub t_5cm_p90_s: Option<f64>,
    /// Runs whose commands stayed within the motors' torque limit (none clipped).
    pub within_limits_pct: f64,
    pub peak_torque_p50_nm: f64,
    pub peak_torque_max_nm: f64,
    /// Runs in which the backup limited at least one command, and runs in which braking itself
    /// failed the check at least once.
    pub backup_used_pct: f64,
    pub backup_infeasible_pct: f64,
    /// Per-step compute time: median over the runs of each run's median and of each run's 99th
    /// percentile [us] (wall time, so a step the machine paused shows in the tail).
    pub step_p50_us: f64,
    pub step_p99_us: f64,
}

/// The `q` quantile (nearest rank) of `values`; `None` when empty.
fn quantile(values: &mut [f64], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(f64::total_cmp);
    let rank = ((q * values.len() as f64).ceil() as usize).clamp(1, values.len());
    Some(values[rank - 1])
}

fn pct(part: usize, whole: usize) -> f64 {
    100.0 * part as f64 / whole.max(1) as f64
}

/// One summary per controller, in the order they first appear.
pub fn summarize(outcomes: &[Outcome]) -> Vec<Summary> {
    super::controllers(outcomes)
        .into_iter()
        .map(|name| {
            let runs: Vec<&Outcome> = outcomes.iter().filter(|o| o.controller == name).collect();
            let n = runs.len();
            let count = |f: &dyn Fn(&Outcome) -> bool| runs.iter().filter(|o| f(o)).count();
            let mut depths: Vec<f64> =
                runs.iter().filter(|o| o.penetration_m > 0.0).map(|o| o.penetration_m).collect();
            let mut times: Vec<f64> = runs.iter().filter_map(|o| o.t_5cm_s).collect();
            let mut peaks: Vec<f64> = runs.iter().map(|o| o.peak_torque_nm).collect();
            let mut steps: Vec<f64> = runs.iter().map(|o| o.step_p50_ns as f64 / 1e3).collect();
            let mut tails: Vec<f64> = runs.iter().map(|o| o.step_p99_ns as f64 / 1e3).collect();
            Summary {
                controller: name.to_string(),
                scenarios: n,
                parked_pct: pct(count(&|o| o.parked), n),
                penetrated_pct: pct(count(&|o| o.penetration_m > 0.0), n),
                depth_p50_m: quantile(&mut depths, 0.5).unwrap_or(0.0),
                depth_p90_m: quantile(&mut depths, 0.9).unwrap_or(0.0),
                depth_max_m: quantile(&mut depths, 1.0).unwrap_or(0.0),
                entered_margin_pct: pct(count(&|o| o.entered_margin), n),
                stuck_pct: pct(count(&|o| o.stuck), n),
                t_5cm_p50_s: quantile(&mut times, 0.5),
                t_5cm_p90_s: quantile(&mut times, 0.9),
                within_limits_pct: pct(count(&|o| o.clipped_ticks == 0), n),
                peak_torque_p50_nm: quantile(&mut peaks, 0.5).unwrap_or(0.0),
                peak_torque_max_nm: quantile(&mut peaks, 1.0).unwrap_or(0.0),
                backup_used_pct: pct(count(&|o| o.backup_ticks > 0), n),
                backup_infeasible_pct: pct(count(&|o| o.infeasible_ticks > 0), n),
                step_p50_us: quantile(&mut steps, 0.5).unwrap_or(0.0),
                step_p99_us: quantile(&mut tails, 0.5).unwrap_or(0.0),
            }
        })
        .collect()
}

/// The summary as a markdown table, one column per controller.
pub fn markdown(summaries: &[Summary], seed: u64) -> String {
    let mut s = String::new();
    let n = summaries.first().map_or(0, |x| x.scenarios);
    let _ = writeln!(s, "{n} scenarios, seed {seed}, 330 Hz zero-order hold, 30 s each.\n");
    let _ = write!(s, "| metric |");
    for x in summaries {
        let _ = write!(s, " {} |", x.controller);
    }
    let _ = write!(s, "\n|---|");
    for _ in summaries {
        let _ = write!(s, "---|");
    }
    s.push('\n');
    let opt = |v: Option<f64>| v.map_or("-".to_string(), |t| format!("{t:.2} s"));
    let rows: [(&str, &dyn Fn(&Summary) -> String); 13] = [
        ("parked (rho < 5 cm at 30 s)", &|x| format!("{:.1}%", x.parked_pct)),
        ("any penetration", &|x| format!("{:.1}%", x.penetrated_pct)),
        ("depth p50 / p90 / max", &|x| {
            format!("{:.3} / {:.3} / {:.3} m", x.depth_p50_m, x.depth_p90_m, x.depth_max_m)
        }),
        ("inside the safe mode's margin", &|x| format!("{:.1}%", x.entered_margin_pct)),
        ("stuck at a boundary (5 mm for 2 s)", &|x| format!("{:.1}%", x.stuck_pct)),
        ("time to 5 cm p50", &|x| opt(x.t_5cm_p50_s)),
        ("time to 5 cm p90", &|x| opt(x.t_5cm_p90_s)),
        ("commands within the torque limit", &|x| format!("{:.1}% of runs", x.within_limits_pct)),
        ("peak torque p50 / max", &|x| {
            format!("{:.2} / {:.2} N m", x.peak_torque_p50_nm, x.peak_torque_max_nm)
        }),
        ("backup limited a command", &|x| format!("{:.1}% of runs", x.backup_used_pct)),
        ("braking failed the check", &|x| format!("{:.1}% of runs", x.backup_infeasible_pct)),
        ("compute per step p50 / p99 (median over runs)", &|x| {
            format!("{:.2} / {:.2} us", x.step_p50_us, x.step_p99_us)
        }),
        ("scenarios", &|x| x.scenarios.to_string()),
    ];
    for (label, f) in rows {
        let _ = write!(s, "| {label} |");
        for x in summaries {
            let _ = write!(s, " {} |", f(x));
        }
        s.push('\n');
    }
    s
}

/// Writes `runs.csv`, `summary.json` and `summary.md` into `dir`.
pub fn write(dir: &Path, outcomes: &[Outcome], summaries: &[Summary], seed: u64) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join("runs.csv");
    let mut w = csv::Writer::from_path(&path).with_context(|| format!("writing {}", path.display()))?;
    for o in outcomes {
        w.serialize(o)?;
    }
    w.flush()?;
    let path = dir.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(summaries)?)
        .with_context(|| format!("writing {}", path.display()))?;
    let path = dir.join("summary.md");
    std::fs::write(&path, markdown(summaries, seed)).with_context(|| format!("writing {}", path.display()))
}
