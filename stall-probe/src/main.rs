//! `stall-probe --out FILE`: measures the machine's stalls until SIGINT or SIGTERM, then writes
//! its report (JSON) to FILE.

use std::path::PathBuf;

use clap::Parser;
use stall_probe::{Config, run};

#[derive(Parser)]
#[command(version, about = "Records the machine's own stalls (late wake-ups) beside a run")]
struct Cli {
    #[arg(long, value_parser = ipc_types::process::out_file)]
    out: PathBuf,
    /// Sleep period [us].
    #[arg(long, default_value_t = 1000)]
    period_us: u64,
    /// A wake-up this late is a stall [us].
    #[arg(long, default_value_t = 1000)]
    threshold_us: u64,
    /// SCHED_FIFO priority (0: the default policy); refused without the permission.
    #[arg(long, default_value_t = 0)]
    fifo_priority: u8,
}

fn main() -> anyhow::Result<()> {
    let process = ipc_types::process::Process::start();
    let cli = Cli::parse();
    let config = Config {
        period_ns: cli.period_us * 1000,
        threshold_ns: cli.threshold_us * 1000,
        fifo_priority: cli.fifo_priority,
    };
    if cli.fifo_priority > 0 {
        // At real-time priority the probe also keeps its pages: a page fault of its own under
        // memory pressure would pass for a stall of the machine.
        // SAFETY: plain syscall.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
            tracing::warn!("mlockall refused: {}", std::io::Error::last_os_error());
        }
    }
    let report = run(config, &process.shutdown);
    if cli.fifo_priority > 0 && !report.fifo_applied {
        tracing::warn!(priority = cli.fifo_priority, "SCHED_FIFO refused: the probe ran at normal priority");
    }
    tracing::info!(
        wakeups = report.wakeups,
        worst_us = report.worst_latency_us,
        stalls = report.stalls.len(),
        "stall probe stopped"
    );
    report.write(&cli.out)
}
