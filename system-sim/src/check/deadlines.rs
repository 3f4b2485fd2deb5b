//! The invariants on time: the pose and feedback deadlines, the plant's watchdog, the recovery
//! run before the daemon acts again.

use actuator::gate::GateEvent;
use daemon::events::Telemetry;
use ipc_types::messages::{StopReason, TorqueCommand};

use super::{Violation, accepted, fail, is_acting, is_stop};
use crate::bounds::Bounds;
use crate::schedule::Process;
use crate::trace::{Life, Trace};

/// The daemon's state of life at `t`: running, paused (and when it runs again), or dead.
pub(super) fn daemon_runs_again(trace: &Trace, t: u64) -> Option<u64> {
    let mut state = None;
    let mut resumed = None;
    for (at, l) in trace.life_of(Process::Daemon) {
        if at <= t {
            state = Some(l);
            resumed = None;
        } else if state == Some(Life::Paused) && l == Life::Resumed && resumed.is_none() {
            resumed = Some(at);
        }
    }
    match state {
        Some(Life::Started | Life::Resumed) => Some(t),
        Some(Life::Paused) => resumed,
        _ => None,
    }
}

/// The last command published at or before `t`.
fn last_command_by(trace: &Trace, t: u64) -> Option<&TorqueCommand> {
    let i = trace.commands.partition_point(|c| c.publish_time_ns <= t);
    i.checked_sub(1).map(|i| &trace.commands[i])
}

/// Whether the daemon had stopped the robot by a deadline at `t`: its last command is a STOP
/// by then, or by the instant it runs again if a pause held it, or once the control step it
/// was in at that instant has published (a step taken before the deadline ends after it, and
/// its deadlines are checked right after). None if the daemon died meanwhile: a new one starts
/// stopped.
fn stopped_by(trace: &Trace, since: u64, t: u64) -> Option<(u64, bool)> {
    let runs = daemon_runs_again(trace, t)?;
    if trace.life_of(Process::Daemon).any(|(at, l)| at > since && at <= runs && l == Life::Started) {
        return None;
    }
    let at = trace
        .commands
        .iter()
        .find(|c| c.publish_time_ns > runs && c.pose_receive_time_ns != 0 && c.pose_receive_time_ns <= runs)
        .map_or(runs, |c| c.publish_time_ns);
    Some((at, last_command_by(trace, at).is_none_or(is_stop)))
}

pub(super) fn pose_deadline(b: &Bounds, trace: &Trace, v: &mut Vec<Violation>) {
    // The newest pose capture any command names, as it grows (each is a pose the daemon
    // accepted); a deadline falls where no newer one was taken within the deadline.
    let mut newest = 0u64;
    let check = |newest: u64, taken: u64, v: &mut Vec<Violation>| {
        let deadline = newest + b.pose_stop_ns();
        if newest == 0 || deadline > taken {
            return;
        }
        if let Some((at, false)) = stopped_by(trace, newest, deadline) {
            let what =
                format!("no STOP once the newest accepted pose (captured {newest} ns) was a deadline old");
            fail(v, "pose deadline", at, what);
        }
    };
    for c in &trace.commands {
        if c.pose_capture_time_ns > newest {
            check(newest, c.pose_receive_time_ns, v);
            newest = c.pose_capture_time_ns;
        }
    }
    check(newest, trace.end_ns, v);
}

pub(super) fn feedback_deadline(b: &Bounds, trace: &Trace, v: &mut Vec<Violation>) {
    let mut newest = 0u64;
    let check = |newest: u64, until: u64, v: &mut Vec<Violation>| {
        let deadline = newest + b.feedback_stop_ns();
        if newest == 0 || deadline > until {
            return;
        }
        if let Some((at, false)) = stopped_by(trace, newest, deadline) {
            fail(v, "feedback deadline", at, format!("acting on wheel feedback stamped {newest} ns"));
        }
    };
    for (at, stamp) in super::fit_feedback_taken(trace) {
        if stamp > newest {
            check(newest, at, v);
            newest = stamp;
        }
    }
    check(newest, trace.end_ns, v);
}

pub(super) fn watchdog(b: &Bounds, trace: &Trace, v: &mut Vec<Violation>) {
    let w = b.gate.watchdog_ns;
    let arrivals: Vec<u64> = accepted(trace).iter().map(|(t, _)| *t).collect();
    let trips: Vec<(u64, u64)> = trace
        .gate_events
        .iter()
        .filter_map(|(t, e)| match *e {
            GateEvent::WatchdogTripped { silent_ns } => Some((*t, silent_ns)),
            _ => None,
        })
        .collect();
    for &(t, silent) in &trips {
        if silent <= w {
            fail(v, "watchdog", t, format!("tripped after {silent} ns of silence"));
        }
    }
    // Every silence longer than the timeout and a tick, while the plant lived, trips it in time.
    let lives: Vec<(u64, u64)> = motors_lives(trace);
    for (i, &a) in arrivals.iter().enumerate() {
        let next = arrivals.get(i + 1).copied().unwrap_or(u64::MAX);
        let Some(&(_, life_end)) = lives.iter().find(|(s, e)| *s <= a && a < *e) else { continue };
        let limit = a + b.watchdog_trip_ns();
        if next > limit && life_end > limit && !trips.iter().any(|&(t, _)| t > a + w && t <= limit) {
            fail(v, "watchdog", limit, format!("no trip after the command that arrived at {a} ns"));
        }
    }
}

/// The lives of the process behind the commands: `[start, end)` of each run of it (a pause is
/// part of a life: the gate's watchdog runs at the tick after it, judged by the silence the
/// pause made).
fn motors_lives(trace: &Trace) -> Vec<(u64, u64)> {
    let mut lives = Vec::new();
    let mut start = None;
    for (t, l) in trace.life_of(trace.motors()) {
        match l {
            Life::Started => start = Some(t),
            Life::Killed | Life::Terminated => {
                if let Some(s) = start.take() {
                    lives.push((s, t));
                }
            }
            Life::Paused | Life::Resumed => {}
        }
    }
    if let Some(s) = start {
        lives.push((s, trace.end_ns));
    }
    // A pause delays the tick that trips: a paused plant is judged only where it ran.
    let pauses: Vec<(u64, u64)> = paused_spans(trace, trace.motors());
    lives
        .into_iter()
        .flat_map(|(s, e)| {
            let mut out = vec![(s, e)];
            for &(ps, pe) in &pauses {
                out = out
                    .into_iter()
                    .flat_map(|(a, z)| if pe <= a || ps >= z { vec![(a, z)] } else { vec![(a, ps), (pe, z)] })
                    .filter(|(a, z)| a < z)
                    .collect();
            }
            out
        })
        .collect()
}

fn paused_spans(trace: &Trace, p: Process) -> Vec<(u64, u64)> {
    let mut spans = Vec::new();
    let mut from = None;
    for (t, l) in trace.life_of(p) {
        match l {
            Life::Paused => from = Some(t),
            _ => {
                if let Some(f) = from.take() {
                    spans.push((f, t));
                }
            }
        }
    }
    spans
}

pub(super) fn recovery(b: &Bounds, trace: &Trace, v: &mut Vec<Violation>) {
    // An acting command after a STOP comes right after the run of valid poses, each answered by
    // a recovering STOP (a refused pose restarts the run, and a gap ends it in a pose timeout).
    let need = b.recovery_poses().saturating_sub(1) as usize;
    for (i, c) in trace.commands.iter().enumerate() {
        if !is_acting(c) || i == 0 || is_acting(&trace.commands[i - 1]) {
            continue;
        }
        let answered = trace.commands[..i]
            .iter()
            .rev()
            .take_while(|p| p.stop_reason == StopReason::Recovering as u8 && p.pose_receive_time_ns != 0)
            .count();
        if answered < need {
            fail(
                v,
                "recovery",
                c.publish_time_ns,
                format!("acted after {answered} recovering STOPs of {need}"),
            );
            continue;
        }
        // A refused pose gets no command of its own, so the STOPs alone would not show it: none
        // may fall inside the run (after the first of its STOPs, up to the acting pose's taking).
        if need == 0 {
            continue;
        }
        let first = trace.commands[i - need].publish_time_ns;
        let refused = trace.daemon_events.iter().find_map(|e| match *e {
            // Up to the acting pose's taking: a pose refused while its step ran is taken after
            // the decision (VOPR found one refused at the very instant the command went out).
            Telemetry::Rejected { frame, at_ns, .. } if at_ns > first && at_ns <= c.pose_receive_time_ns => {
                Some(frame)
            }
            _ => None,
        });
        if let Some(frame) = refused {
            let what = format!("acted with frame {frame} refused inside its run of {need} recovering STOPs");
            fail(v, "recovery", c.publish_time_ns, what);
        }
    }
}
