//! The invariants every run is held to, whatever its faults, judged from its trace alone: what
//! travelled, when, and what the plant did with it. Each holds exactly, in any overlap of
//! faults:
//! - **validity**: no TRACK torque is applied past its command's `valid_until`, nor past the
//!   plant's maximum command age, and no command promises more than its pose allows; no lying
//!   command is ever obeyed;
//! - **provenance**: every acting command (TRACK, HOLD) names a pose the bridge published,
//!   tracked and finite, neither too old nor from the future when taken, not from a stream the
//!   daemon found untrusted in its life, newer (in time, and in frame within its stream)
//!   than every pose acted on before and within reach of it at the daemon's speed limits, and
//!   taken with fresh wheel feedback. These are the rules by which a pose is valid, judged from
//!   the poses themselves: a fault that makes a pose invalid breaks one of them.
//! - **pose deadline**: once the newest pose the daemon accepted is a pose deadline old, the
//!   daemon's last command is a STOP (at that instant if it runs, at the instant it runs again
//!   if it was paused);
//! - **feedback deadline**: likewise once its newest wheel feedback is too old while it acted;
//! - **watchdog**: the plant's watchdog trips exactly when valid commands have been missing for
//!   its timeout (at the tick after, never before);
//! - **recovery**: the daemon acts after a STOP only once it answered the configured run of
//!   valid poses with recovering STOPs;
//! - **obstacles** (`safe` mode): the robot never enters an obstacle while it moves under the
//!   plant's control, nor its margin where the pose is measured without noise (the margin is
//!   what absorbs the noise: `docs/safety.md`); coasting with no plant, an ODrive holding its
//!   last torque past its plan with no actuator running (until its own watchdog), and the
//!   braking out of either, is reported, not judged (nothing verified that motion), and from
//!   where such motion left it the robot goes no deeper;
//! - **the end**: the last command of a run whose daemon lives at its end is STOP.

use actuator::gate::GateEvent;
use ipc_types::messages::{CommandMode, PlantMode, TorqueCommand};
use scenario::{ControllerKind, Scenario};

use crate::bounds::Bounds;
use crate::trace::Trace;

mod commands;
mod deadlines;
mod obstacles;

use commands::{feedback_in_force, promises, provenance, validity};
use deadlines::{daemon_runs_again, feedback_deadline, pose_deadline, recovery, watchdog};
use obstacles::obstacles;
pub use obstacles::{clearance, unverified_windows};

/// One broken invariant: which, when, and what happened.
#[derive(Debug, Clone, PartialEq)]
pub struct Violation {
    pub invariant: &'static str,
    pub at_ns: u64,
    pub what: String,
}

impl std::fmt::Display for Violation {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} at {:.6} s: {}", self.invariant, self.at_ns as f64 * 1e-9, self.what)
    }
}

pub fn is_acting(c: &TorqueCommand) -> bool {
    c.mode == CommandMode::Track as u8 || c.mode == CommandMode::Hold as u8
}

fn is_stop(c: &TorqueCommand) -> bool {
    c.mode == CommandMode::Stop as u8
}

/// The wheel feedback the daemon took that was fit to act on, judged from the messages
/// themselves (not from a motor controller in fault, every field finite): (taken at, its
/// stamp), in the order taken. A sample the daemon took and refused is no fresh feedback. One
/// whose message the trace does not hold (a real recording that lost it) is judged by the
/// daemon's journal alone, as before: a gap in the recording must not fail a correct daemon.
fn fit_feedback_taken(trace: &Trace) -> Vec<(u64, u64)> {
    let fit: std::collections::BTreeMap<u64, bool> = trace
        .feedback
        .iter()
        .map(|f| {
            let values = [f.wheel_speed_l, f.wheel_speed_r, f.v, f.omega, f.applied_tau_l, f.applied_tau_r];
            (f.time_ns, f.plant_mode != PlantMode::Fault as u8 && values.iter().all(|x| x.is_finite()))
        })
        .collect();
    trace.feedback_taken.iter().copied().filter(|(_, stamp)| fit.get(stamp) != Some(&false)).collect()
}

/// What the run's robot did that a report shows: the least clearance while the plant (or the
/// actuator) drove it, while it coasted with no plant, and while an ODrive held its last torque
/// with no actuator running (then coasted once its watchdog disarmed it), each up to the rest
/// that followed.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Clearance {
    pub driven_m: f64,
    pub coasting_m: f64,
    pub held_m: f64,
}

/// Every invariant of the module's documentation on `trace`.
pub fn all(s: &Scenario, b: &Bounds, trace: &Trace) -> Vec<Violation> {
    let mut v = stall_proof(s, b, trace);
    validity(s, trace, &mut v);
    pose_deadline(b, trace, &mut v);
    feedback_deadline(b, trace, &mut v);
    watchdog(b, trace, &mut v);
    if s.daemon.controller == ControllerKind::Safe {
        obstacles(s, b, trace, &mut v);
    }
    v
}

/// The invariants that hold whatever the machine does, judged by the processes' own stamps: a
/// real run's recording must pass them too ([`crate::recorded`]). What the daemon acted on
/// (provenance), how it resumed (recovery), what its commands promise, that the plant applied
/// no TRACK past its validity by its feedback, and the last command.
pub fn stall_proof(s: &Scenario, b: &Bounds, trace: &Trace) -> Vec<Violation> {
    let mut v = Vec::new();
    provenance(s, b, trace, &mut v);
    recovery(b, trace, &mut v);
    promises(b, trace, &mut v);
    feedback_in_force(trace, &mut v);
    the_end(trace, &mut v);
    v
}

fn fail(v: &mut Vec<Violation>, invariant: &'static str, at_ns: u64, what: String) {
    v.push(Violation { invariant, at_ns, what });
}

/// The commands the plant accepted, by (number, publish stamp): the daemon's and the lies.
fn accepted(trace: &Trace) -> Vec<(u64, (u64, u64))> {
    trace
        .gate_events
        .iter()
        .filter_map(|(_, e)| match *e {
            GateEvent::Accepted { seq, publish_ns, arrival_ns } => Some((arrival_ns, (seq, publish_ns))),
            _ => None,
        })
        .collect()
}

fn the_end(trace: &Trace, v: &mut Vec<Violation>) {
    if daemon_runs_again(trace, trace.end_ns.saturating_sub(1)).is_some()
        && trace.commands.last().is_some_and(|c| !is_stop(c))
    {
        fail(v, "the end", trace.end_ns, "the run's last command is not a STOP".into());
    }
}
