//! The bridge's core for the simulated source: the pacing, the source's noise model and the
//! outlet, with no clock, transport, randomness of the operating system or log of its own. The
//! real process ([`crate::bridge`]) and the simulation kernel (`system-sim`) call the very same
//! [`BridgeCore::wake`] with a [`BridgeIo`].

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use ipc_types::messages::{MocapPose, PlantState, quality};
use scenario::Scenario;

use crate::outlet::Outlet;
use crate::pacing::{Pacer, Pacing, PacingSummary};
use crate::source::SimSource;

/// What the core asks of its shell.
pub trait BridgeIo {
    /// Now, on this process's clock [ns].
    fn now_ns(&mut self) -> u64;
    /// The plant's next waiting true state, if any.
    fn next_truth(&mut self) -> Option<PlantState>;
    fn publish(&mut self, pose: &MocapPose);
}

/// The simulated source's record, written to `mocap.json`.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct BridgeSummary {
    pub stream_id: u64,
    pub frames_published: u64,
    /// Frames the source had no pose for (simulated losses, not tracked).
    pub frames_without_pose: u64,
    #[serde(flatten)]
    pub pacing: PacingSummary,
    /// The pose faults of the schedule, as absolute `CLOCK_MONOTONIC` windows [ns].
    pub fault_windows_ns: Vec<(u64, u64)>,
}

pub struct BridgeCore {
    pacer: Pacer,
    source: SimSource,
    outlet: Outlet,
}

impl BridgeCore {
    /// A stream named `stream_id` whose frame 0 is captured at `start_ns`; the scenario's pose
    /// faults count from there.
    pub fn new(scenario: &Scenario, start_ns: u64, stream_id: u64) -> Self {
        let m = &scenario.mocap;
        Self {
            pacer: Pacer::new(Pacing::of(scenario), start_ns),
            source: SimSource::new(m),
            outlet: Outlet::new(m.body_id, &scenario.faults, start_ns, stream_id),
        }
    }

    /// The next frame's instant, or an earlier release of a held-back frame.
    pub fn next_wakeup_ns(&self) -> u64 {
        let due = self.pacer.next_due_ns();
        self.outlet.next_release_ns().map_or(due, |r| r.min(due))
    }

    /// When it next reads its input, the plant's truth: at its next frame (the truth is sampled
    /// then, not taken as it comes).
    pub fn next_expected_input_ns(&self) -> u64 {
        self.pacer.next_due_ns()
    }

    pub fn outlet(&self) -> &Outlet {
        &self.outlet
    }

    pub fn pacing(&self) -> &Pacing {
        self.pacer.pacing()
    }

    /// The stream's start: frame 0's capture instant.
    pub fn start_ns(&self) -> u64 {
        self.pacer.start_ns()
    }

    /// The truth that came, the frame due now (if one is), and every frame due to leave.
    pub fn wake(&mut self, io: &mut impl BridgeIo) {
        let now = io.now_ns();
        while let Some(s) = io.next_truth() {
            self.source.truth(s);
        }
        if let Some((frame, capture)) = self.pacer.take(now) {
            match self.source.capture(capture) {
                Some(p) => self.outlet.publish(frame, capture, p, quality::VALID, now),
                None => self.outlet.without_pose += 1,
            }
        }
        self.outlet.release(now, &mut |p| io.publish(p));
    }

    /// The way out: what is still held back is dropped (the bridge stops now), and the stream
    /// is ended.
    pub fn end(&mut self, io: &mut impl BridgeIo) {
        let now = io.now_ns();
        if let Some(end) = self.outlet.end(now) {
            io.publish(&end);
        }
    }

    pub fn summary(&self) -> BridgeSummary {
        BridgeSummary {
            stream_id: self.outlet.stream_id(),
            frames_published: self.outlet.published,
            frames_without_pose: self.outlet.without_pose,
            pacing: self.pacer.summary(),
            fault_windows_ns: self.outlet.fault_windows_ns(),
        }
    }
}
