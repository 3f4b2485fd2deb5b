//! `daemon --scenario FILE [--run-dir DIR]`: the safety controller process.

use std::path::PathBuf;
use std::time::Duration;

use clap::Parser;
use daemon::runtime::{self, Options};
use ipc_types::messages::StopReason;
use scenario::Scenario;

#[derive(Parser)]
#[command(version, about = "The safety controller: one command for every fresh pose, STOP on any fault")]
struct Cli {
    #[arg(long)]
    scenario: PathBuf,
    /// Where to write commands.csv and daemon.json.
    #[arg(long, value_parser = ipc_types::process::run_dir)]
    run_dir: Option<PathBuf>,
    /// Fault injection: delay every `--inject-every`-th control step by this many microseconds.
    #[arg(long)]
    inject_compute_delay_us: Option<u64>,
    #[arg(long, default_value_t = 1)]
    inject_every: u64,
    /// Fault injection: panic in the real-time loop after this many control steps.
    #[arg(long)]
    inject_panic_after_steps: Option<u64>,
    /// Overrides `daemon.wait_strategy` of the scenario: block or spin-then-block.
    #[arg(long)]
    wait_strategy: Option<scenario::WaitStrategy>,
}

fn main() -> anyhow::Result<()> {
    let process = ipc_types::process::Process::start();
    let cli = Cli::parse();
    let mut scenario = Scenario::load(&cli.scenario)?;
    if let Some(w) = cli.wait_strategy {
        scenario.daemon.wait_strategy = w;
    }
    let kind = scenario.daemon.controller;
    // The loop runs on this thread; the telemetry thread goes back to the normal scheduler.
    let rt = scenario.realtime.for_process(scenario::RtProcess::Daemon);
    ipc_types::process::apply_realtime(
        "daemon",
        rt.fifo_priority,
        &rt.cpus,
        rt.mlockall,
        cli.run_dir.as_deref(),
    );
    let opts = Options {
        run_dir: cli.run_dir.clone(),
        inject_compute_delay: cli.inject_compute_delay_us.map(Duration::from_micros),
        inject_every: cli.inject_every,
        inject_panic_after: cli.inject_panic_after_steps,
    };
    if opts.inject_compute_delay.is_some() {
        tracing::warn!(?opts.inject_compute_delay, every = opts.inject_every, "FAULT INJECTION: compute delay");
    }
    tracing::info!(controller = %kind, scenario = %cli.scenario.display(), "daemon starting");
    let summary = runtime::run(&scenario, kind, &opts, &process.shutdown)?;
    tracing::info!(?summary, "daemon stopped");
    if let Some(dir) = &cli.run_dir {
        let mut report = serde_json::to_value(summary)?;
        // The reason of the last STOP: a stream that stayed untrusted shows here.
        report["final_stop_reason"] =
            StopReason::from_u8(summary.last.stop_reason).map_or("?", StopReason::name).into();
        std::fs::write(dir.join("daemon.json"), serde_json::to_string_pretty(&report)?)?;
    }
    Ok(())
}
