//! What a case's run shows, measured on its messages: the judges' vocabulary.

use ipc_types::messages::{CommandMode, PlantMode, RejectReason, TorqueCommand};

use daemon::events::Telemetry;

use super::{AT_REST, Run};
use crate::check::is_acting;

impl Run {
    pub(super) fn at(&self, rel_ns: u64) -> u64 {
        self.cfg.start_ns + rel_ns
    }

    /// The instant the fault begins.
    /// The instant the (first) fault begins.
    pub(super) fn onset(&self) -> u64 {
        self.at(self.faults[0].at_ns)
    }

    pub(super) fn fail<T>(&self, what: impl std::fmt::Display) -> Result<T, String> {
        Err(format!("{}: {what}", self.fault))
    }

    pub(super) fn commands(&self) -> &[TorqueCommand] {
        &self.trace.commands
    }

    /// The daemon acted (TRACK) right before `t`: the fault met a driven robot.
    pub(super) fn tracking_before(&self, t: u64) -> Result<(), String> {
        match self.commands().iter().rev().find(|c| c.publish_time_ns < t) {
            Some(c) if c.mode == CommandMode::Track as u8 => Ok(()),
            other => self.fail(format!("the robot was not driven when the fault came: {other:?}")),
        }
    }

    /// The capture of the newest pose the daemon took before `t` and acted on or answered.
    pub(super) fn newest_capture_before(&self, t: u64) -> Result<u64, String> {
        let c = self
            .commands()
            .iter()
            .filter(|c| c.pose_receive_time_ns < t)
            .map(|c| c.pose_capture_time_ns)
            .max();
        c.map_or_else(|| self.fail("no pose was taken before the fault"), Ok)
    }

    pub(super) fn first_stop_after(&self, t: u64) -> Result<&TorqueCommand, String> {
        let c = self.commands().iter().find(|c| c.publish_time_ns >= t && c.mode == CommandMode::Stop as u8);
        c.map_or_else(|| self.fail(format!("no STOP after {t} ns")), Ok)
    }

    pub(super) fn first_acting_after(&self, t: u64) -> Option<&TorqueCommand> {
        self.commands().iter().find(|c| c.publish_time_ns > t && is_acting(c))
    }

    /// The daemon acts again after `t`, after its recovery run (the invariant checks the run).
    pub(super) fn resumed_after(&self, t: u64) -> Result<u64, String> {
        match self.first_acting_after(t) {
            Some(c) => Ok(c.publish_time_ns),
            None => self.fail(format!("never acted again after {t} ns")),
        }
    }

    pub(super) fn rejected_between(&self, from: u64, to: u64) -> u64 {
        self.trace
            .daemon_events
            .iter()
            .filter(|e| matches!(e, Telemetry::Rejected { at_ns, .. } if (from..=to).contains(at_ns)))
            .count() as u64
    }

    pub(super) fn rejected_for(&self, reason: RejectReason) -> u64 {
        self.trace
            .daemon_events
            .iter()
            .filter(|e| matches!(e, Telemetry::Rejected { reason: r, .. } if *r == reason))
            .count() as u64
    }

    /// The first frame the bridge's fault schedule touched.
    pub(super) fn first_touched(&self) -> Result<mocap_bridge::faults::Record, String> {
        let t = self.trace.bridge_runs.iter().flat_map(|r| r.touched.first()).next().copied();
        t.map_or_else(|| self.fail("the fault touched no frame"), Ok)
    }

    /// The robot at rest from where the plant began to brake after `t`, within the braking law's
    /// bound from its speed there, until the daemon acts again (if it does).
    pub(super) fn at_rest_within_braking(&self, t: u64) -> Result<(), String> {
        let braking = self.trace.feedback.iter().find(|f| {
            f.time_ns >= t
                && matches!(
                    PlantMode::from_u8(f.plant_mode),
                    Some(PlantMode::Brake | PlantMode::Expired | PlantMode::Watchdog)
                )
        });
        let Some(from) = braking.map(|f| f.time_ns) else { return self.fail("the plant never braked") };
        let Some(state) = self.trace.truth.iter().find(|s| s.time_ns >= from) else {
            return self.fail("no true state after the brake");
        };
        let bound = from + self.b.braking_ns(state.v, state.omega);
        let until = self.first_acting_after(from).map_or(u64::MAX, |c| c.publish_time_ns);
        let moving_after = self
            .trace
            .truth
            .iter()
            .filter(|s| s.time_ns > bound && s.time_ns <= until)
            .find(|s| s.v.abs() > AT_REST || s.omega.abs() > AT_REST);
        match moving_after {
            Some(s) => self.fail(format!(
                "still moving at {} ns ({:e} m/s, {:e} rad/s), braking from {from} ns should stop by {bound} ns",
                s.time_ns, s.v, s.omega
            )),
            None => Ok(()),
        }
    }
}
