//! A real run as a trace: what its recording (`run.mcap`) and the daemon's files hold, so that
//! the invariants that hold whatever the machine does ([`crate::check::stall_proof`]) judge real
//! runs too, and the daemon's journal replays against the same messages.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};
use daemon::events::{Input, Telemetry};
use daemon::journal;
use daemon::runtime::{bodies_id, feedback_id, pose_id};
use ipc_types::messages::{
    ActuatorFeedback, BodiesFrame, MocapPose, PlantState, RejectReason, TorqueCommand,
};
use recording::read::Recording;

use crate::trace::Trace;

/// The messages a real run left: from its recording (`run.mcap`), or from a test's own
/// subscriber.
#[derive(Debug, Clone, Default)]
pub struct Messages {
    pub poses: Vec<MocapPose>,
    pub commands: Vec<TorqueCommand>,
    pub feedback: Vec<ActuatorFeedback>,
    pub truth: Vec<PlantState>,
    pub bodies: Vec<BodiesFrame>,
}

impl Messages {
    /// Every message the recording in `run_dir` holds.
    pub fn of_recording(run_dir: &Path) -> Result<Self> {
        use recording::channels::{schema_name, topic};
        let rec = Recording::open(&run_dir.join(recording::channels::FILE))?;
        // A recording made before `BodiesFrame` holds its bodies in another layout: they are
        // left out (a journal that took bodies then cannot be replayed, and says so).
        let bodies_now = rec
            .channels
            .get(&topic::<BodiesFrame>())
            .is_none_or(|c| c.schema_name == schema_name::<BodiesFrame>());
        Ok(Self {
            poses: all(&rec)?,
            commands: all(&rec)?,
            feedback: all(&rec)?,
            truth: all(&rec)?,
            bodies: if bodies_now { all(&rec)? } else { Vec::new() },
        })
    }
}

/// Every message of `T`'s channel, in file order.
fn all<T: recording::channels::Recorded + serde::de::DeserializeOwned>(rec: &Recording) -> Result<Vec<T>> {
    Ok(rec.messages::<T>()?.into_iter().map(|(_, m)| m).collect())
}

/// The trace of a real run: its messages, the wheel feedback the daemon took (its journal) and
/// the poses it refused (`rejections.csv`), from the run directory of each of its lives.
pub fn trace(messages: Messages, daemon_dirs: &[&Path]) -> Result<Trace> {
    let Messages { poses, mut commands, feedback, truth, .. } = messages;
    commands.sort_by_key(|c| c.publish_time_ns);
    let mut trace = Trace {
        poses,
        feedback,
        truth,
        end_ns: commands.last().map_or(0, |c| c.publish_time_ns),
        commands,
        ..Trace::default()
    };
    let mut lives: Vec<(u64, u64, bool)> = Vec::new();
    for dir in daemon_dirs {
        let inputs = journal::read(&dir.join(journal::FILE))?;
        let clock = |i: &Input| if let Input::Clock(t) = i { Some(*t) } else { None };
        let first = inputs.iter().find_map(clock).unwrap_or(0);
        let last = inputs.iter().rev().find_map(clock).unwrap_or(0);
        lives.push((first, last, inputs.contains(&Input::Shutdown)));
        trace.feedback_taken.extend(inputs.iter().filter_map(|i| {
            if let Input::Feedback(Some(t)) = i { Some((t.at_ns, t.id.stamp_ns)) } else { None }
        }));
        for r in daemon::telemetry::read_rejections(dir)? {
            let reason = RejectReason::ALL.iter().copied().find(|x| x.name() == r.reason);
            let reason = reason.with_context(|| format!("rejections.csv: no reason `{}`", r.reason))?;
            trace.daemon_events.push(Telemetry::Rejected {
                frame: r.frame,
                reason,
                capture_ns: r.capture_ns,
                at_ns: r.at_ns,
            });
        }
    }
    trace.feedback_taken.sort_unstable();
    // A life whose journal does not end in its shutdown (the daemon killed) is unknown from its
    // last entry to the next life's first (or the run's end).
    lives.sort_unstable();
    for (i, &(_, last, shut_down)) in lives.iter().enumerate() {
        if !shut_down {
            let next = lives.get(i + 1).map_or(u64::MAX, |l| l.0);
            trace.takes_unknown.push((last, next));
        }
    }
    trace.daemon_events.sort_by_key(|e| if let Telemetry::Rejected { at_ns, .. } = e { *at_ns } else { 0 });
    Ok(trace)
}

/// The daemon of a real run replayed: the journal in `run_dir` given back to a new core with the
/// poses and feedback of `messages`. Returns the commands it published; the shell's own last STOP
/// (sent on its way out past the core, numbered 0) is none of them.
pub fn replay(
    messages: &Messages,
    run_dir: &Path,
    scenario: &scenario::Scenario,
) -> Result<Vec<TorqueCommand>> {
    let poses: BTreeMap<_, MocapPose> = messages.poses.iter().map(|p| (pose_id(p), *p)).collect();
    let feedback: BTreeMap<_, ActuatorFeedback> =
        messages.feedback.iter().map(|f| (feedback_id(f), *f)).collect();
    let bodies = messages.bodies.iter().map(|f| (bodies_id(f), *f)).collect();
    let inputs = journal::read(&run_dir.join(journal::FILE))?;
    let recorded = journal::Recorded { poses, feedback, bodies };
    journal::replay(scenario, scenario.daemon.controller, &inputs, &recorded)
}
