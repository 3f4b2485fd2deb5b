//! The recorder's loop: drain every topic, write the 3D views, flush the file's open chunk every
//! `flush_interval_ms`, and on shutdown drain what is left, finish the file and write
//! `recorder.json`.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use foxglove::{McapCompression, McapWriteOptions, McapWriter, WebSocketServer};
use ipc_types::clock::{monotonic_ns, realtime_ns, sleep_until_ns};
use ipc_types::messages::{
    ActuatorFeedback, BodiesFrame, DaemonStatus, MocapPose, PlantState, TorqueCommand,
};
use ipc_types::nodes;
use ipc_types::services::Ipc;
use recording::channels::{CLOCK_METADATA, SCENARIO_METADATA, topic};
use scenario::Scenario;
use serde::Serialize;

use crate::scene::Scene;
use crate::tap::{Tap, TapCounts};

/// The file in the run directory.

/// The loop's period [ns]: at 1 kHz on the fastest topic the deep subscriptions hold 128 such
/// periods, so the recorder may be descheduled for a quarter second before it loses anything.
const PERIOD_NS: u64 = 2_000_000;
/// Chunks close at this size (lz4: measured here under 0.5 us per write at p99, no stall at a
/// chunk's close, unlike zstd's 9 ms) or at the flush interval, whichever comes first.
const CHUNK_BYTES: u64 = 1 << 20;

/// What the recorder did, written to `RUN_DIR/recorder.json`.
#[derive(Debug, Default, Serialize)]
pub struct RecorderSummary {
    pub file: String,
    pub channels: BTreeMap<String, TapCounts>,
    /// Messages of the 3D views.
    pub scene_messages: u64,
    pub flushes: u64,
    /// The longest pass over all topics [us] (serializing and writing included).
    pub drain_max_us: f64,
    /// The live view's address, when it ran.
    pub live: Option<String>,
    pub bytes: u64,
}

struct Taps {
    pose: Tap<MocapPose>,
    bodies: Tap<BodiesFrame>,
    command: Tap<TorqueCommand>,
    feedback: Tap<ActuatorFeedback>,
    truth: Tap<PlantState>,
    status: Tap<DaemonStatus>,
}

impl Taps {
    /// Each topic from the node that writes it in this run (the nodes' names are the ones their
    /// processes give `Ipc::new`; the plant and the ODrive emulator both write the truth as
    /// `plant-sim`).
    fn new(ipc: &Ipc, scenario: &Scenario) -> Result<Self> {
        Ok(Self {
            pose: Tap::new(ipc, nodes::MOCAP_BRIDGE)?,
            bodies: Tap::new(ipc, nodes::MOCAP_BRIDGE)?,
            command: Tap::new(ipc, nodes::DAEMON)?,
            feedback: Tap::new(ipc, scenario.hardware.interface.feedback_node())?,
            truth: Tap::new(ipc, nodes::PLANT_SIM)?,
            status: Tap::new(ipc, nodes::DAEMON_TELEMETRY)?,
        })
    }

    /// One pass over every topic; returns how many messages it wrote.
    fn drain(&mut self, clock: &Clock, scene: &mut Scene) -> Result<usize> {
        let unix = |t| clock.unix_ns(t);
        Ok(self.pose.drain(unix, |p| scene.measured(p, clock.unix_ns(p.publish_time_ns)))?
            + self.bodies.drain(unix, |_| {})?
            + self.command.drain(unix, |_| {})?
            + self.feedback.drain(unix, |_| {})?
            + self.truth.drain(unix, |s| scene.truth(s, clock.unix_ns(s.time_ns)))?
            + self.status.drain(unix, |_| {})?)
    }

    fn counts(&self) -> BTreeMap<String, TapCounts> {
        BTreeMap::from([
            (topic::<MocapPose>(), self.pose.counts.clone()),
            (topic::<BodiesFrame>(), self.bodies.counts.clone()),
            (topic::<TorqueCommand>(), self.command.counts.clone()),
            (topic::<ActuatorFeedback>(), self.feedback.counts.clone()),
            (topic::<PlantState>(), self.truth.counts.clone()),
            (topic::<DaemonStatus>(), self.status.counts.clone()),
        ])
    }
}

/// Monotonic stamps to wall-clock log times, by one offset taken at start (viewers show dates;
/// the payloads keep the monotonic stamps the processes compare).
struct Clock {
    unix_minus_monotonic_ns: i128,
}

impl Clock {
    fn now() -> Self {
        Self { unix_minus_monotonic_ns: realtime_ns() as i128 - monotonic_ns() as i128 }
    }

    /// Saturating: a garbage stamp maps to the end of the range, never wraps.
    fn unix_ns(&self, monotonic: u64) -> u64 {
        (monotonic as i128 + self.unix_minus_monotonic_ns).clamp(0, u64::MAX as i128) as u64
    }
}

pub fn run(
    scenario: &Scenario,
    scenario_path: &Path,
    run_dir: &Path,
    live: bool,
    shutdown: impl Fn() -> bool,
) -> Result<RecorderSummary> {
    let ipc = Ipc::new(nodes::RECORDER)?;
    let file = run_dir.join(recording::channels::FILE);
    let options =
        McapWriteOptions::new().compression(Some(McapCompression::Lz4)).chunk_size(Some(CHUNK_BYTES));
    let writer = McapWriter::with_options(options)
        .create_new_buffered_file(&file)
        .with_context(|| format!("creating {}", file.display()))?;
    let clock = Clock::now();
    let toml = std::fs::read_to_string(scenario_path)
        .with_context(|| format!("reading {}", scenario_path.display()))?;
    writer.write_metadata(
        SCENARIO_METADATA,
        BTreeMap::from([("toml".into(), toml), ("path".into(), scenario_path.display().to_string())]),
    )?;
    writer.write_metadata(
        CLOCK_METADATA,
        BTreeMap::from([("unix_minus_monotonic_ns".into(), clock.unix_minus_monotonic_ns.to_string())]),
    )?;
    let mut taps = Taps::new(&ipc, scenario)?;
    let mut scene = Scene::new(scenario);
    let r = &scenario.recorder;
    let server = if live {
        let handle = WebSocketServer::new()
            .name("robot")
            .bind(r.live_host.clone(), r.live_port)
            .start_blocking()
            .with_context(|| {
                format!(
                    "{}: recorder.live_host, recorder.live_port: cannot serve the live view on {}:{}",
                    scenario_path.display(),
                    r.live_host,
                    r.live_port
                )
            })?;
        tracing::info!(host = %r.live_host, port = handle.port(), "live view: connect Foxglove to ws://{}:{}", r.live_host, handle.port());
        Some(handle)
    } else {
        None
    };
    // The supervisor's readiness check reads this line; stdout, so no log filter hides it.
    println!("recording to {}", file.display());

    let mut summary = RecorderSummary {
        file: file.display().to_string(),
        live: server.as_ref().map(|s| format!("ws://{}:{}", r.live_host, s.port())),
        ..Default::default()
    };
    let flush_ns = (r.flush_interval_ms * 1e6) as u64;
    let mut next_flush = monotonic_ns() + flush_ns;
    let mut next = monotonic_ns();
    loop {
        // Read the flag first: a pass that starts after the request drains what the processes
        // sent before they stopped.
        let stopping = shutdown();
        let started = monotonic_ns();
        taps.drain(&clock, &mut scene)?;
        scene.statics(started, clock.unix_ns(started));
        summary.drain_max_us = summary.drain_max_us.max((monotonic_ns() - started) as f64 * 1e-3);
        if stopping {
            break;
        }
        if started >= next_flush {
            writer.flush().context("writing the recording")?;
            summary.flushes += 1;
            next_flush = started + flush_ns;
        }
        next = (next + PERIOD_NS).max(monotonic_ns());
        sleep_until_ns(next);
    }
    if let Some(server) = server {
        server.stop().wait_blocking();
    }
    writer.close().context("finishing the recording")?;
    summary.channels = taps.counts();
    summary.scene_messages = scene.logged;
    summary.bytes = std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0);
    Ok(summary)
}
