//! `fault-bench --repeats 20 --json FILE`: the real system's reaction to each fault, repeated,
//! beside the bound the virtual-time suite holds the same reaction to exactly
//! (`system_sim::bounds`), with the stall probe's view of the machine over the benchmark.
//! Figures, not assertions: what a real process takes is the machine's as much as the code's
//! (docs/faults.md, docs/benchmarks.md).

use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;
use ipc_types::clock::monotonic_ns;
use ipc_types::messages::{CommandMode, PlantMode, StopReason, TorqueCommand};
use serde_json::json;
use system_sim::bounds::Bounds;
use system_sim::config::SimConfig;
use tests::system::{Harness, Proc, Recording, System, bins, experiment, report};

#[derive(Parser)]
#[command(
    about = "The real system's reaction to each fault, repeated, beside its exact bound in virtual time"
)]
struct Cli {
    /// How often each fault is injected.
    #[arg(long, default_value_t = 20)]
    repeats: u32,
    /// Only the faults whose name contains this.
    #[arg(long)]
    only: Option<String>,
    #[arg(long)]
    json: Option<PathBuf>,
}

/// One fault's reactions [ns], and the bound the virtual-time suite holds them to.
struct Row {
    fault: &'static str,
    from: &'static str,
    bound_ns: u64,
    reactions: Vec<u64>,
}

const EVERY_S: f64 = 0.6;
const FIRST_S: f64 = 1.0;

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let (_, s) = experiment();
    let b = Bounds::of(&s, &SimConfig::default());
    bins();
    let probe_priority = s.realtime.for_process(scenario::RtProcess::StallProbe).fifo_priority;
    let probe = stall_probe::Probe::start(stall_probe::Config {
        fifo_priority: probe_priority,
        ..Default::default()
    });
    type Bench = fn(&Bounds, u32) -> Row;
    let benches: [(&str, Bench); 5] = [
        ("pose dropout", dropout),
        ("wheel feedback stops", feedback_stops),
        ("mocap-bridge SIGSTOP", bridge_stopped),
        ("daemon SIGSTOP", daemon_stopped),
        ("plant-sim SIGSTOP", plant_stopped),
    ];
    let mut rows = Vec::new();
    for (name, bench) in benches {
        if cli.only.as_ref().is_some_and(|o| !name.contains(o.as_str())) {
            continue;
        }
        eprintln!("{name}: {} times", cli.repeats);
        rows.push(bench(&b, cli.repeats));
    }
    let stalls = probe.finish();
    let ms = |ns: u64| ns as f64 * 1e-6;
    println!(
        "| fault | bound in virtual time [ms] | real p50 [ms] | real p99 [ms] | real max [ms] | n | over the bound |"
    );
    println!("|---|---|---|---|---|---|---|");
    let mut out = Vec::new();
    for r in &rows {
        let mut v = r.reactions.clone();
        v.sort_unstable();
        let q = |p: f64| v.get(((v.len() as f64 - 1.0) * p).round() as usize).copied().unwrap_or(0);
        let over = v.iter().filter(|&&x| x > r.bound_ns).count();
        println!(
            "| {} | {:.3} (from the {}) | {:.3} | {:.3} | {:.3} | {} | {over} |",
            r.fault,
            ms(r.bound_ns),
            r.from,
            ms(q(0.5)),
            ms(q(0.99)),
            ms(v.last().copied().unwrap_or(0)),
            v.len()
        );
        out.push(json!({
            "fault": r.fault, "from": r.from, "bound_ms": ms(r.bound_ns), "n": v.len(),
            "p50_ms": ms(q(0.5)), "p99_ms": ms(q(0.99)), "max_ms": ms(v.last().copied().unwrap_or(0)), "over_bound": over,
        }));
    }
    let machine = json!({
        "wakeups": stalls.wakeups,
        "fifo_applied": stalls.fifo_applied,
        "worst_wakeup_latency_us": stalls.worst_latency_us,
        "stalls_over_1ms": stalls.stalls.len() as u64 + stalls.stalls_not_kept,
        "stalled_fraction": stalls.stalled_fraction(),
    });
    println!("machine over the benchmark (stall probe): {machine}");
    if let Some(path) = cli.json {
        std::fs::write(&path, serde_json::to_string_pretty(&json!({ "rows": out, "machine": machine }))?)?;
        eprintln!("wrote {}", path.display());
    }
    Ok(())
}

/// A run of the experiment scenario with `faults` appended, recorded for `seconds`.
fn recorded(
    name: &str,
    faults: &str,
    seconds: f64,
    during: impl FnOnce(&Harness, &System),
) -> (Harness, Recording) {
    let h = Harness::new(name);
    let path = h.scenario_with(faults);
    let rec = h.record();
    let sys = h.start_system(&path);
    h.wait_until_driving(Duration::from_millis(500), 0.05);
    during(&h, &sys);
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let rec = rec.finish();
    sys.stop();
    (h, rec)
}

/// `kind` `n` times, `EVERY_S` apart from `FIRST_S` after the process started.
fn scheduled(kind: &str, duration_ms: f64, n: u32) -> String {
    format!(
        "[[faults]]\nkind = \"{kind}\"\nat_s = {FIRST_S}\nduration_ms = {duration_ms}\ncount = {n}\nrepeat_every_s = {EVERY_S}\n"
    )
}

/// The capture of the newest pose the daemon took before `t` (named by a command).
fn newest_capture_before(cmds: &[TorqueCommand], t: u64) -> Option<u64> {
    cmds.iter()
        .filter(|c| c.pose_receive_time_ns != 0 && c.pose_receive_time_ns < t)
        .map(|c| c.pose_capture_time_ns)
        .max()
}

fn first_stop_after(cmds: &[TorqueCommand], t: u64) -> Option<&TorqueCommand> {
    cmds.iter().find(|c| c.publish_time_ns > t && c.mode == CommandMode::Stop as u8)
}

/// Whether the daemon was acting right before `t` (the fault met a driven robot).
fn acting_before(cmds: &[TorqueCommand], t: u64) -> bool {
    cmds.iter().rev().find(|c| c.publish_time_ns < t).is_some_and(|c| c.mode == CommandMode::Track as u8)
}

fn dropout(b: &Bounds, n: u32) -> Row {
    let seconds = FIRST_S + n as f64 * EVERY_S;
    let (h, rec) = recorded("bench-dropout", &scheduled("dropout", 50.0, n), seconds, |_, _| {});
    let cmds = rec.commands();
    let windows = report(&h.dir, "mocap.json")["fault_windows_ns"].clone();
    let reactions = windows
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|w| {
            let start = w[0].as_u64()?;
            let c0 = newest_capture_before(&cmds, start)?;
            acting_before(&cmds, start).then_some(())?;
            first_stop_after(&cmds, start).map(|stop| stop.publish_time_ns - c0)
        })
        .collect();
    Row { fault: "pose dropout 50 ms", from: "last good pose", bound_ns: b.pose_stop_ns(), reactions }
}

/// The STOP for stale feedback after each silence of the wheel feedback from `starts`: from the
/// newest stamp taken before it.
fn feedback_reactions(rec: &Recording, starts: &[u64], b: &Bounds) -> Vec<u64> {
    let cmds = rec.commands();
    let mut stamps: Vec<u64> = rec.feedback.iter().map(|(_, f)| f.time_ns).collect();
    stamps.sort_unstable();
    starts
        .iter()
        .filter(|&&t| acting_before(&cmds, t))
        .filter_map(|&t| {
            let stop = cmds.iter().find(|c| {
                c.publish_time_ns > t
                    && c.mode == CommandMode::Stop as u8
                    && c.stop_reason == StopReason::FeedbackStale as u8
            })?;
            let newest = stamps
                .iter()
                .copied()
                .filter(|&x| x < stop.publish_time_ns - b.daemon.feedback_max_age_ns)
                .max()?;
            Some(stop.publish_time_ns - newest)
        })
        .collect()
}

fn feedback_stops(b: &Bounds, n: u32) -> Row {
    let seconds = FIRST_S + n as f64 * EVERY_S;
    let (h, rec) = recorded("bench-feedback", &scheduled("feedback-stop", 100.0, n), seconds, |_, _| {});
    let windows = report(&h.dir, "plant.json")["feedback_fault_windows_ns"].clone();
    let starts: Vec<u64> = windows.as_array().into_iter().flatten().filter_map(|w| w[0].as_u64()).collect();
    let reactions = feedback_reactions(&rec, &starts, b);
    Row {
        fault: "wheel feedback stops 100 ms",
        from: "newest fresh feedback",
        bound_ns: b.feedback_stop_ns() + b.step_ns,
        reactions,
    }
}

/// The process `which` picks stopped for `pause` and continued, `n` times, the robot driven before each; the
/// instants of the SIGSTOPs.
fn paused_n(h: &Harness, sys: &System, which: fn(&System) -> &Proc, n: u32, pause: Duration) -> Vec<u64> {
    let p = which(sys);
    let mut at = Vec::new();
    for _ in 0..n {
        h.wait_until_driving(Duration::from_millis(200), 0.02);
        at.push(monotonic_ns());
        p.signal(libc::SIGSTOP);
        std::thread::sleep(pause);
        p.signal(libc::SIGCONT);
    }
    at
}

fn bridge_stopped(b: &Bounds, n: u32) -> Row {
    let mut at = Vec::new();
    let (_, rec) = recorded("bench-bridge", "", 0.2, |h, sys| {
        at = paused_n(h, sys, |s| &s.bridge, n, Duration::from_millis(100))
    });
    let cmds = rec.commands();
    let reactions = at
        .iter()
        .filter(|&&t| acting_before(&cmds, t))
        .filter_map(|&t| {
            let c0 = newest_capture_before(&cmds, t + b.frame_ns)?;
            let stop = cmds
                .iter()
                .find(|c| c.publish_time_ns > t && c.stop_reason == StopReason::PoseTimeout as u8)?;
            Some(stop.publish_time_ns - c0)
        })
        .collect();
    Row { fault: "mocap-bridge SIGSTOP 100 ms", from: "last pose", bound_ns: b.pose_stop_ns(), reactions }
}

fn daemon_stopped(b: &Bounds, n: u32) -> Row {
    let mut at = Vec::new();
    let (_, rec) = recorded("bench-daemon", "", 0.2, |h, sys| {
        at = paused_n(h, sys, |s| &s.daemon, n, Duration::from_millis(150))
    });
    let feedback: Vec<_> = rec.feedback.iter().map(|(_, f)| *f).collect();
    let reactions = at
        .iter()
        .filter_map(|&t| {
            let trip =
                feedback.iter().find(|f| f.time_ns > t && f.plant_mode == PlantMode::Watchdog as u8)?;
            Some(trip.time_ns - trip.last_command_receive_ns)
        })
        .collect();
    Row {
        fault: "daemon SIGSTOP 150 ms: the plant's watchdog",
        from: "last command's arrival",
        bound_ns: b.watchdog_trip_ns(),
        reactions,
    }
}

fn plant_stopped(b: &Bounds, n: u32) -> Row {
    let mut at = Vec::new();
    let (_, rec) = recorded("bench-plant", "", 0.2, |h, sys| {
        at = paused_n(h, sys, |s| &s.plant, n, Duration::from_millis(100))
    });
    let reactions = feedback_reactions(&rec, &at, b);
    Row {
        fault: "plant-sim SIGSTOP 100 ms",
        from: "newest fresh feedback",
        bound_ns: b.feedback_stop_ns() + b.step_ns,
        reactions,
    }
}
