//! `mocap-bridge --scenario FILE [--run-dir DIR]`: publishes the robot pose from the scenario's
//! source (`mocap.source`).

use std::path::PathBuf;

use clap::Parser;
use ipc_types::clock::monotonic_ns;
use ipc_types::messages::PlantState;
use ipc_types::nodes;
use ipc_types::services::Ipc;
use mocap_bridge::bridge::{self, new_stream_id};
use mocap_bridge::core::BridgeCore;
use mocap_bridge::live::Live;
use mocap_bridge::outlet::Outlet;
use mocap_bridge::pacing::Pacing;
use mocap_bridge::replay;
use scenario::{MocapSource, Scenario};

#[derive(Parser)]
#[command(version, about = "Publishes the robot pose from the scenario's pose source")]
struct Cli {
    #[arg(long)]
    scenario: PathBuf,
    /// Where to write mocap.json.
    #[arg(long, value_parser = ipc_types::process::run_dir)]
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
    let m = &scenario.mocap;
    // A bad recording is refused before the bridge reports ready.
    let records = match m.source {
        MocapSource::Replay => replay::load(&m.replay.file)?,
        _ => Vec::new(),
    };
    let ipc = Ipc::new(nodes::MOCAP_BRIDGE)?;
    let poses = ipc.sender()?;
    // Opening a subscription takes milliseconds: done before the stream's start is set.
    let truth = match m.source {
        MocapSource::Sim => Some(ipc.receiver_from::<PlantState>(nodes::PLANT_SIM)?),
        _ => None,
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
    // The stream starts after the real-time setup (mlockall can take milliseconds) and right
    // before the loop: its first frame must not be due before the loop runs.
    let start = monotonic_ns() + Pacing::of(&scenario).frame_ns();
    let shutdown = &process.shutdown;
    let (report, fault_log) = match m.source {
        MocapSource::Sim => {
            let truth = truth.as_ref().expect("opened above for the simulated source");
            let mut core = BridgeCore::new(&scenario, start, new_stream_id());
            bridge::run(&mut core, &poses, truth, shutdown)?;
            (serde_json::to_value(core.summary())?, core.outlet().fault_log().to_vec())
        }
        MocapSource::Vrpn => {
            let outlet = Outlet::new(m.body_id, &scenario.faults, start, new_stream_id());
            let (summary, outlet) = Live::new(m, outlet, poses, ipc.sender()?).run(shutdown)?;
            (serde_json::to_value(summary)?, outlet.fault_log().to_vec())
        }
        MocapSource::Replay => {
            let mut outlet = Outlet::new(m.body_id, &scenario.faults, start, new_stream_id());
            let summary = replay::run(&records, m, &mut outlet, &poses, shutdown)?;
            (serde_json::to_value(summary)?, outlet.fault_log().to_vec())
        }
    };
    tracing::info!(%report, "mocap bridge stopped");
    if let Some(dir) = &cli.run_dir {
        std::fs::write(dir.join("mocap.json"), serde_json::to_string_pretty(&report)?)?;
        if !fault_log.is_empty() {
            mocap_bridge::bridge::write_fault_log(&dir.join("faults.csv"), &fault_log)?;
        }
    }
    Ok(())
}
