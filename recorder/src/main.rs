//! `recorder --scenario F --run-dir D [--live]`: records every topic to `D/run.mcap` until
//! SIGTERM or Ctrl-C, then finishes the file and writes `D/recorder.json`.

use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;

#[derive(Parser)]
#[command(
    version,
    about = "Records every topic of the running system to RUN_DIR/run.mcap (and serves it live)"
)]
struct Args {
    #[arg(long)]
    scenario: PathBuf,
    #[arg(long, value_parser = ipc_types::process::run_dir)]
    run_dir: PathBuf,
    /// Serve the channels on a Foxglove WebSocket (also `recorder.live` in the scenario).
    #[arg(long)]
    live: bool,
}

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    let process = ipc_types::process::Process::start();
    let scenario = scenario::Scenario::load(&args.scenario)?;
    let live = args.live || scenario.recorder.live;
    let summary =
        recorder::run::run(&scenario, &args.scenario, &args.run_dir, live, || process.shutdown_requested())?;
    let out = args.run_dir.join("recorder.json");
    std::fs::write(&out, serde_json::to_string_pretty(&summary)? + "\n")
        .with_context(|| format!("writing {}", out.display()))?;
    tracing::info!(recorded = ?summary.channels.values().map(|c| c.recorded).sum::<u64>(), bytes = summary.bytes, "recording finished");
    Ok(())
}
