//! `mocap-bridge --scenario FILE [--run-dir DIR]`: publishes the robot pose from the scenario's
//! source (`mocap.source`).

use std::path::PathBuf;

use clap::Parser;
use ipc_types::clock::monotonic_ns;
use ipc_types::messages::PlantState;
use ipc_types::nodes;
use ipc_types::services::Ipc;
use mocap_bridge::bridge::{self, BridgeSummary, Pacing};
use mocap_bridge::live::Live;
use mocap_bridge::outlet::Outlet;
use mocap_bridge::replay;
use mocap_bridge::source::SimSource;
use scenario::{MocapSource, Scenario};

#[derive(Parser)]
#[command(version, about = "Publishes the robot pose from the scenario's pose source")]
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
    let m = &scenario.mocap;
    // A bad recording is refused before the bridge reports ready.
    let records = match m.source {
        MocapSource::Replay => replay::load(&m.replay.file)?,
        _ => Vec::new(),
    };
    let ipc = Ipc::new(nodes::MOCAP_BRIDGE)?;
    let poses = ipc.sender()?;
    // Opening a subscription takes milliseconds: done before the stream's start is set.
    let mut sim = match m.source {
        MocapSource::Sim => Some(SimSource::new(ipc.receiver_from::<PlantState>(nodes::PLANT_SIM)?, m)),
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
    let pacing = Pacing::of(&scenario);
    let start = monotonic_ns() + pacing.frame_ns();
    let mut outlet = Outlet::new(poses, m.body_id, &scenario.faults, start);
    let shutdown = &process.shutdown;
    let report = match m.source {
        MocapSource::Sim => {
            let source = sim.as_mut().expect("opened above for the simulated source");
            let pacing = bridge::run(source, &mut outlet, &pacing, start, shutdown)?;
            outlet.end();
            serde_json::to_value(BridgeSummary {
                stream_id: outlet.stream_id(),
                frames_published: outlet.published,
                frames_without_pose: outlet.without_pose,
                pacing,
                fault_windows_ns: outlet.fault_windows_ns(),
            })?
        }
        MocapSource::Vrpn => {
            let (summary, done) = Live::new(m, outlet, ipc.sender()?).run(shutdown)?;
            outlet = done;
            serde_json::to_value(summary)?
        }
        MocapSource::Replay => serde_json::to_value(replay::run(&records, m, &mut outlet, shutdown)?)?,
    };
    tracing::info!(%report, "mocap bridge stopped");
    if let Some(dir) = &cli.run_dir {
        std::fs::write(dir.join("mocap.json"), serde_json::to_string_pretty(&report)?)?;
        let touched = outlet.fault_log();
        if !touched.is_empty() {
            let mut csv = String::from("frame,kind,capture_ns,scheduled_ns,published\n");
            for r in touched {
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
