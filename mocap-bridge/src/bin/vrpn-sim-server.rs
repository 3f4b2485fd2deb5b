//! `vrpn-sim-server --scenario FILE [--run-dir DIR]`: a stand-in for a lab's motion capture. It
//! serves the plant's truth, through the simulated source's noise model and paced like it, as
//! the VRPN tracker `mocap.vrpn.tracker` on `mocap.vrpn.server`'s port, in the frame
//! conventions of `[mocap.frame]` (their inverse: the bridge must undo them). The in-repo test
//! server does the protocol. Prints `listening on PORT` once it takes clients.

use std::path::PathBuf;

use clap::Parser;
use std::sync::atomic::Ordering;

use ipc_types::clock::{monotonic_ns, realtime_ns, sleep_then_spin_until_ns};
use ipc_types::messages::PlantState;
use ipc_types::nodes;
use ipc_types::services::Ipc;
use mocap_bridge::frame::to_mocap;
use mocap_bridge::pacing::{Pacer, Pacing, PacingSummary};
use mocap_bridge::source::{RawPose, SimSource};
use scenario::{MocapFrame, Scenario};
use serde::Serialize;
use vrpn::server::{BodyReport, TestServer};
use vrpn::tracker::PosQuat;

#[derive(Parser)]
struct Cli {
    #[arg(long)]
    scenario: PathBuf,
    /// Where to write vrpn-sim-server.json.
    #[arg(long, value_parser = ipc_types::process::run_dir)]
    run_dir: Option<PathBuf>,
}

struct VrpnSink {
    server: TestServer,
    /// `CLOCK_REALTIME - CLOCK_MONOTONIC` at start [ns].
    wall_minus_mono: i128,
    frame: MocapFrame,
    sensor: i32,
    sent: u64,
    clients: (usize, usize),
}

impl VrpnSink {
    /// The frame captured at `capture_ns`, if the source had a pose for it.
    fn frame(&mut self, capture_ns: u64, pose: Option<RawPose>) {
        self.server.service();
        if self.server.peers() != self.clients {
            self.clients = self.server.peers();
            tracing::info!(clients = self.clients.0, udp = self.clients.1, "VRPN clients changed");
        }
        let Some(p) = pose else { return };
        let (pos, quat) = to_mocap(&self.frame, p);
        let report = BodyReport { body: 0, pose: PosQuat { sensor: self.sensor, pos, quat }, velocity: None };
        // Stamped with the capture instant on the wall clock, as a mocap system stamps its frames.
        let stamp_ns = (capture_ns as i128 + self.wall_minus_mono) as u64;
        if self.server.send(stamp_ns / 1000, &[report]) > 0 {
            self.sent += 1;
        }
    }
}

#[derive(Serialize)]
struct Summary {
    /// Reports that reached a client.
    reports_sent: u64,
    clients_accepted: u64,
    pacing: PacingSummary,
}

fn main() -> anyhow::Result<()> {
    let process = ipc_types::process::Process::start();
    let cli = Cli::parse();
    let scenario = Scenario::load(&cli.scenario)?;
    let m = &scenario.mocap;
    let endpoint = vrpn::client::Server::parse(&m.vrpn.server).map_err(anyhow::Error::msg)?;
    let server = TestServer::bind("127.0.0.1", endpoint.port, &[m.vrpn.tracker.as_str()])?;
    let ipc = Ipc::new(nodes::VRPN_SIM_SERVER)?;
    let truth = ipc.receiver_from::<PlantState>(nodes::PLANT_SIM)?;
    let mut source = SimSource::new(m);
    println!("listening on {}", server.port());
    let wall_minus_mono = realtime_ns() as i128 - monotonic_ns() as i128;
    let mut sink =
        VrpnSink { server, wall_minus_mono, frame: m.frame, sensor: m.vrpn.sensor, sent: 0, clients: (0, 0) };
    // It stands in for the mocap system the bridge reads: it runs at the bridge's priority, so
    // that its late frames are the machine's stalls, not the system's own load.
    let rt = scenario.realtime.for_process(scenario::RtProcess::MocapBridge);
    ipc_types::process::apply_realtime(
        "vrpn-sim-server",
        rt.fifo_priority,
        &rt.cpus,
        rt.mlockall,
        cli.run_dir.as_deref(),
    );
    let pacing = Pacing::of(&scenario);
    let start = monotonic_ns() + pacing.frame_ns();
    let spin_ns = pacing.spin_ns;
    let mut pacer = Pacer::new(pacing, start);
    while !process.shutdown.load(Ordering::Relaxed) {
        sleep_then_spin_until_ns(pacer.next_due_ns(), spin_ns);
        while let Some(s) = truth.receive()? {
            source.truth(s);
        }
        if let Some((_, capture)) = pacer.take(monotonic_ns()) {
            sink.frame(capture, source.capture(capture));
        }
    }
    let summary =
        Summary { reports_sent: sink.sent, clients_accepted: sink.server.accepted, pacing: pacer.summary() };
    if let Some(dir) = &cli.run_dir {
        std::fs::write(dir.join("vrpn-sim-server.json"), serde_json::to_string_pretty(&summary)?)?;
    }
    Ok(())
}
