//! `mocap-bridge --scenario FILE [--run-dir DIR]`: publishes the robot pose at the capture rate.

use std::path::PathBuf;

use clap::Parser;
use ipc_types::messages::PlantState;
use ipc_types::services::Ipc;
use mocap_bridge::bridge::{self, Pacing};
use mocap_bridge::source::SimSource;
use scenario::{MocapSource, Scenario};

#[derive(Parser)]
#[command(version, about = "Publishes the robot pose at the motion-capture rate")]
struct Cli {
    #[arg(long)]
    scenario: PathBuf,
    /// Where to write mocap.json.
    #[arg(long)]
    run_dir: Option<PathBuf>,
    /// Overrides `mocap.spin_before_due_us` of the scenario.
    #[arg(long)]
    spin_before_due_us: Option<f64>,
}

fn main() -> anyhow::Result<()> {
    let process = ipc_types::process::Process::start();
    let cli = Cli::parse();
    let mut scenario = Scenario::load(&cli.scenario)?;
    if let Some(spin) = cli.spin_before_due_us {
        anyhow::ensure!(spin.is_finite() && spin >= 0.0, "--spin-before-due-us must be >= 0, got {spin}");
        scenario.mocap.spin_before_due_us = spin;
    }
    let ipc = Ipc::new("mocap-bridge")?;
    let poses = ipc.sender()?;
    let m = &scenario.mocap;
    let mut source = match m.source {
        MocapSource::Sim => SimSource::new(ipc.receiver_from::<PlantState>("plant-sim")?, m),
    };
    let pacing = Pacing {
        rate_hz: scenario.timing.control_rate_hz,
        latency_ns: (m.latency_ms * 1e6).round() as u64,
        body_id: m.body_id,
        spin_ns: (m.spin_before_due_us * 1e3) as u64,
    };
    tracing::info!(rate_hz = scenario.timing.control_rate_hz, source = ?m.source, "mocap bridge publishing");
    if !scenario.faults.is_empty() {
        tracing::warn!(
            faults = scenario.faults.len(),
            "FAULT INJECTION: the pose stream follows the scenario's fault schedule"
        );
    }
    let rt = scenario.realtime.for_process(scenario::RtProcess::MocapBridge);
    ipc_types::process::apply_realtime(
        "mocap-bridge",
        rt.fifo_priority,
        &rt.cpus,
        rt.mlockall,
        cli.run_dir.as_deref(),
    );
    let (summary, touched) = bridge::run(&mut source, &poses, &pacing, &scenario.faults, &process.shutdown)?;
    tracing::info!(?summary, "mocap bridge stopped");
    if let Some(dir) = &cli.run_dir {
        std::fs::write(dir.join("mocap.json"), serde_json::to_string_pretty(&summary)?)?;
        if !touched.is_empty() {
            let mut csv = String::from("frame,kind,capture_ns,scheduled_ns,published\n");
            for r in &touched {
                csv.push_str(&format!(
                    "{},{},{},{},{}\n",
                    r.frame,
                    r.kind.name(),
                    r.capture_ns,
                    r.scheduled_ns,
                    r.published
                ));
            }
            std::fs::write(dir.join("faults.csv"), csv)?;
        }
    }
    Ok(())
}
