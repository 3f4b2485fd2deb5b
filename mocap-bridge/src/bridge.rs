//! The publishing loop: frame `n` is captured at `start + n / rate` (absolute deadlines: no
//! drift) and published `latency` later.

use std::sync::atomic::{AtomicBool, Ordering};

use ipc_types::clock::{monotonic_ns, sleep_then_spin_until_ns, sleep_until_ns};
use ipc_types::messages::{Message, MocapPose, quality};
use ipc_types::services::Sender;
use serde::Serialize;

use scenario::Fault;

use crate::faults::{Injector, Record};
use crate::source::PoseSource;

/// The stream's record, written to `mocap.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct BridgeSummary {
    pub stream_id: u64,
    pub frames_published: u64,
    /// Frames the source had no pose for (simulated losses, not tracked).
    pub frames_without_pose: u64,
    /// Frames skipped because the bridge woke more than a frame late (e.g. it was stopped).
    pub frames_skipped_late: u64,
    /// How late publications were against their deadline [us]: p50, p99, max.
    pub lateness_p50_us: f64,
    pub lateness_p99_us: f64,
    pub lateness_max_us: f64,
    /// The wake-ups that skipped frames, to be set against the machine's stalls (the first
    /// [`LATE_WAKEUPS_KEPT`]; the count above has them all).
    pub late_wakeups: Vec<LateWakeup>,
    /// The pose faults of the schedule, as absolute `CLOCK_MONOTONIC` windows [ns].
    pub fault_windows_ns: Vec<(u64, u64)>,
}

/// A wake-up more than a frame late: frames were skipped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LateWakeup {
    pub due_ns: u64,
    pub woke_ns: u64,
    pub frames_skipped: u64,
}

/// How many late wake-ups a summary keeps (preallocated: the loop never allocates).
pub const LATE_WAKEUPS_KEPT: usize = 10_000;

pub struct Pacing {
    pub rate_hz: f64,
    pub latency_ns: u64,
    pub body_id: u32,
    /// Busy-wait this long before each deadline instead of sleeping through it.
    pub spin_ns: u64,
}

impl Pacing {
    /// Capture instant of frame `n` after `start`: computed from `n`, never accumulated, so the
    /// stream does not drift even though 1/330 s is not a whole number of nanoseconds.
    fn capture_ns(&self, start: u64, n: u64) -> u64 {
        start + (n as f64 * 1e9 / self.rate_hz).round() as u64
    }
}

/// Publishes until `shutdown`, then sends an end-of-stream frame so the daemon knows the silence
/// that follows is not a fault. `faults` (pose faults of the scenario's schedule; empty in
/// production) are applied on the way out; the frames they touched are returned.
pub fn run(
    source: &mut dyn PoseSource,
    poses: &Sender<MocapPose>,
    pacing: &Pacing,
    faults: &[Fault],
    shutdown: &AtomicBool,
) -> anyhow::Result<(BridgeSummary, Vec<Record>)> {
    // A random stream id per run (from the OS entropy source): frame numbers restart, and the
    // daemon must know they may.
    let stream_id: u64 = rand::random();
    let mut summary = BridgeSummary {
        stream_id,
        late_wakeups: Vec::with_capacity(LATE_WAKEUPS_KEPT),
        ..Default::default()
    };
    let mut lateness = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
    let frame_ns = (1e9 / pacing.rate_hz) as u64;
    let start = monotonic_ns() + frame_ns;
    let mut injector = Injector::new(faults, start);
    summary.fault_windows_ns = injector.windows_ns();
    let mut frame: u64 = 0;
    let mut last_capture = 0;
    while !shutdown.load(Ordering::Relaxed) {
        let capture = pacing.capture_ns(start, frame);
        let due = capture + pacing.latency_ns;
        sleep_then_spin_until_ns(due, pacing.spin_ns);
        let now = monotonic_ns();
        if now > due + frame_ns {
            // Woken more than a frame late: those frames were never captured in time.
            let behind = (now - due) / frame_ns;
            summary.frames_skipped_late += behind;
            if summary.late_wakeups.len() < LATE_WAKEUPS_KEPT {
                summary.late_wakeups.push(LateWakeup { due_ns: due, woke_ns: now, frames_skipped: behind });
            }
            frame += behind;
            continue;
        }
        lateness.saturating_record((now - due).max(1));
        last_capture = capture;
        match source.capture(capture)? {
            Some(p) => {
                let pose = MocapPose {
                    layout_version: MocapPose::LAYOUT_VERSION,
                    body_id: pacing.body_id,
                    stream_id,
                    frame,
                    capture_time_ns: capture,
                    x: p.x,
                    y: p.y,
                    z: p.z,
                    yaw: p.yaw,
                    quality: quality::VALID,
                    ..Default::default()
                };
                let (out, not_before) = injector.apply(pose);
                sleep_until_ns(not_before);
                for p in out {
                    poses.send(&MocapPose { publish_time_ns: monotonic_ns(), ..*p })?;
                    summary.frames_published += 1;
                }
            }
            None => summary.frames_without_pose += 1,
        }
        frame += 1;
    }
    poses.send(&MocapPose {
        layout_version: MocapPose::LAYOUT_VERSION,
        body_id: pacing.body_id,
        stream_id,
        frame,
        capture_time_ns: last_capture,
        publish_time_ns: monotonic_ns(),
        quality: quality::END_OF_STREAM,
        ..Default::default()
    })?;
    let us = |ns: u64| ns as f64 * 1e-3;
    summary.lateness_p50_us = us(lateness.value_at_quantile(0.5));
    summary.lateness_p99_us = us(lateness.value_at_quantile(0.99));
    summary.lateness_max_us = us(lateness.max());
    Ok((summary, injector.log().to_vec()))
}
