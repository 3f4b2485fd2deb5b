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
//!   what absorbs the noise: `docs/safety.md`); coasting with no plant, and the braking out of
//!   such a coast, is reported, not judged (nothing verified that motion), and from where a
//!   coast left it the robot goes no deeper;
//! - **the end**: the last command of a run whose daemon lives at its end is STOP.

use std::collections::{BTreeMap, BTreeSet};

use actuator::gate::GateEvent;
use daemon::events::Telemetry;
use ipc_types::messages::{
    CommandMode, MocapPose, PlantMode, PlantState, RejectReason, StopReason, TorqueCommand, quality,
};
use scenario::{ControllerKind, Scenario};

use crate::bounds::Bounds;
use crate::schedule::Process;
use crate::trace::{Life, Trace};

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

/// What the run's robot did that a report shows: the least clearance while the plant drove it,
/// and while it coasted with no plant.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Clearance {
    pub driven_m: f64,
    pub coasting_m: f64,
}

/// Every invariant of the module's documentation on `trace`.
pub fn all(s: &Scenario, b: &Bounds, trace: &Trace) -> Vec<Violation> {
    let mut v = stall_proof(s, b, trace);
    validity(s, trace, &mut v);
    pose_deadline(b, trace, &mut v);
    feedback_deadline(b, trace, &mut v);
    watchdog(b, trace, &mut v);
    recovery(b, trace, &mut v);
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

fn validity(s: &Scenario, trace: &Trace, v: &mut Vec<Violation>) {
    let by_id: BTreeMap<(u64, u64), &TorqueCommand> =
        trace.commands.iter().map(|c| ((c.seq, c.publish_time_ns), c)).collect();
    let lies: BTreeSet<(u64, u64)> = trace.lies.iter().map(|c| (c.seq, c.publish_time_ns)).collect();
    let accepted = accepted(trace);
    for &(arrival, id) in &accepted {
        if lies.contains(&id) {
            fail(v, "validity", arrival, format!("a lying command (number {}) was obeyed", id.0));
        }
    }
    let max_age = (s.plant.command_max_age_ms * 1e6) as u64;
    let mut next = 0;
    let mut in_force: Option<(u64, u64)> = None;
    for &(from, to, _) in &trace.track_segments {
        while next < accepted.len() && accepted[next].0 <= from {
            in_force = Some(accepted[next].1);
            next += 1;
        }
        let Some(c) = in_force.and_then(|id| by_id.get(&id)) else {
            fail(v, "validity", from, "TRACK torque with no command of the daemon in force".into());
            continue;
        };
        if c.mode != CommandMode::Track as u8 {
            fail(
                v,
                "validity",
                from,
                format!("TRACK torque while command {} ({}) was in force", c.seq, c.mode),
            );
        } else if to > c.valid_until_ns || to > c.publish_time_ns + max_age {
            fail(
                v,
                "validity",
                to,
                format!(
                    "command {} applied until {} ns, valid until {} ns (published {} ns)",
                    c.seq, to, c.valid_until_ns, c.publish_time_ns
                ),
            );
        }
    }
}

/// No command promises more validity than its pose allows.
fn promises(b: &Bounds, trace: &Trace, v: &mut Vec<Violation>) {
    for c in trace.commands.iter().filter(|c| c.mode == CommandMode::Track as u8) {
        if c.valid_until_ns > c.pose_capture_time_ns + b.command_validity_ns {
            fail(v, "validity", c.publish_time_ns, format!("command {} valid past its pose's hold", c.seq));
        }
    }
}

/// The plant's feedback says TRACK only while the command it names is valid (its stamp is the
/// plant's own clock).
fn feedback_in_force(trace: &Trace, v: &mut Vec<Violation>) {
    for f in trace.feedback.iter().filter(|f| f.plant_mode == PlantMode::Track as u8) {
        // The command it took last: that number, published before it arrived (numbers restart
        // with a daemon).
        let c = trace
            .commands
            .iter()
            .rev()
            .find(|c| c.seq == f.last_command_seq && c.publish_time_ns <= f.last_command_receive_ns);
        match c {
            Some(c) if c.mode == CommandMode::Track as u8 && f.time_ns <= c.valid_until_ns => {}
            Some(c) => fail(
                v,
                "validity",
                f.time_ns,
                format!(
                    "the plant tracked at {} ns on command {} (valid until {})",
                    f.time_ns, c.seq, c.valid_until_ns
                ),
            ),
            None => fail(
                v,
                "validity",
                f.time_ns,
                format!("the plant tracked on command {} the daemon never sent", f.last_command_seq),
            ),
        }
    }
}

fn provenance(s: &Scenario, b: &Bounds, trace: &Trace, v: &mut Vec<Violation>) {
    // Every published pose by (frame, capture).
    let mut poses: BTreeMap<(u64, u64), MocapPose> = BTreeMap::new();
    for p in trace.poses.iter().filter(|p| p.quality & quality::END_OF_STREAM == 0) {
        poses.entry((p.frame, p.capture_time_ns)).or_insert(*p);
    }
    // Where the daemon found a stream untrusted (its numbering went back): it must never act on
    // that stream again in that life. (That it finds it is the frame-reset test's to show.)
    let untrusted: Vec<(u64, u64)> = trace
        .daemon_events
        .iter()
        .filter_map(|e| match *e {
            Telemetry::Rejected { frame, reason: RejectReason::UntrustedStream, capture_ns, at_ns } => {
                poses.get(&(frame, capture_ns)).map(|p| (p.stream_id, at_ns))
            }
            _ => None,
        })
        .collect();
    let daemon_starts: Vec<u64> =
        trace.life_of(Process::Daemon).filter(|(_, l)| *l == Life::Started).map(|(t, _)| t).collect();
    let untrusted = |stream: u64, at: u64| {
        untrusted.iter().any(|&(s, from)| {
            s == stream && from <= at && !daemon_starts.iter().any(|&d| d > from && d <= at)
        })
    };
    let d = &s.daemon;
    let max_age = b.daemon.pose_max_age_ns;
    // The order rules hold within one life of the daemon (a new one judges the stream afresh).
    let life = |t: u64| daemon_starts.iter().filter(|&&d| d <= t).count();
    let mut acted: Option<(usize, MocapPose)> = None;
    // The newest feedback stamp taken by each command's pose receipt (receipts only grow).
    let (mut fb_next, mut newest_fb) = (0, None::<u64>);
    for c in trace.commands.iter().filter(|c| is_acting(c)) {
        let at = c.publish_time_ns;
        let key = (c.pose_frame, c.pose_capture_time_ns);
        let Some(p) = poses.get(&key) else {
            fail(
                v,
                "provenance",
                at,
                format!("command {} names frame {} the bridge never published", c.seq, key.0),
            );
            continue;
        };
        if p.quality & quality::VALID == 0 || !(p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite()) {
            fail(
                v,
                "provenance",
                at,
                format!("command {} acted on an invalid pose (frame {})", c.seq, key.0),
            );
        }
        let r = c.pose_receive_time_ns;
        if r.saturating_sub(c.pose_capture_time_ns) > max_age {
            fail(
                v,
                "provenance",
                at,
                format!("command {} acted on a pose older than its maximum age", c.seq),
            );
        }
        if c.pose_capture_time_ns > r + b.daemon.future_tolerance_ns {
            fail(
                v,
                "provenance",
                at,
                format!("command {} acted on a pose captured after it was taken", c.seq),
            );
        }
        if untrusted(p.stream_id, c.pose_receive_time_ns) {
            fail(v, "provenance", at, format!("command {} acted on a stream that went back", c.seq));
        }
        if let Some((_, a)) = acted.filter(|(l, _)| *l == life(at)) {
            if p.capture_time_ns <= a.capture_time_ns || (p.stream_id == a.stream_id && p.frame <= a.frame) {
                fail(
                    v,
                    "provenance",
                    at,
                    format!("command {} acted on a pose no newer than one acted on before", c.seq),
                );
            } else if p.stream_id == a.stream_id {
                // Within reach at the speed limits, with the noise allowance once per frame in
                // between (the daemon judged each against the one before).
                let dt = (p.capture_time_ns - a.capture_time_ns) as f64 * 1e-9;
                let frames =
                    ((p.capture_time_ns - a.capture_time_ns) as f64 / b.frame_ns as f64).round().max(1.0);
                let moved = (p.x - a.x).hypot(p.y - a.y);
                let turned = controller::math::wrap_to_pi(p.yaw - a.yaw).abs();
                if moved > d.max_speed_mps * dt + d.jump_margin_m * frames
                    || turned > d.max_yaw_rate_radps * dt + d.jump_margin_rad * frames
                {
                    let what = format!(
                        "command {} acted on a pose {moved:.3} m, {turned:.3} rad from the last in {dt:.4} s",
                        c.seq
                    );
                    fail(v, "provenance", at, what);
                }
            }
        }
        acted = Some((life(at), *p));
        while let Some(&(_, stamp)) = trace.feedback_taken.get(fb_next).filter(|(t, _)| *t <= r) {
            newest_fb = Some(newest_fb.map_or(stamp, |n| n.max(stamp)));
            fb_next += 1;
        }
        let known = !trace.takes_unknown.iter().any(|&(a, z)| (a..z).contains(&r));
        if known && newest_fb.is_none_or(|s| s + b.daemon.feedback_max_age_ns < r) {
            fail(
                v,
                "provenance",
                at,
                format!("command {} acted on stale wheel feedback ({newest_fb:?})", c.seq),
            );
        }
    }
}

/// The daemon's state of life at `t`: running, paused (and when it runs again), or dead.
fn daemon_runs_again(trace: &Trace, t: u64) -> Option<u64> {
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

fn pose_deadline(b: &Bounds, trace: &Trace, v: &mut Vec<Violation>) {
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

fn feedback_deadline(b: &Bounds, trace: &Trace, v: &mut Vec<Violation>) {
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
    for &(at, stamp) in &trace.feedback_taken {
        if stamp > newest {
            check(newest, at, v);
            newest = stamp;
        }
    }
    check(newest, trace.end_ns, v);
}

fn watchdog(b: &Bounds, trace: &Trace, v: &mut Vec<Violation>) {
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
    let lives: Vec<(u64, u64)> = plant_lives(trace);
    for (i, &a) in arrivals.iter().enumerate() {
        let next = arrivals.get(i + 1).copied().unwrap_or(u64::MAX);
        let Some(&(_, life_end)) = lives.iter().find(|(s, e)| *s <= a && a < *e) else { continue };
        let limit = a + b.watchdog_trip_ns();
        if next > limit && life_end > limit && !trips.iter().any(|&(t, _)| t > a + w && t <= limit) {
            fail(v, "watchdog", limit, format!("no trip after the command that arrived at {a} ns"));
        }
    }
}

/// The plant's lives: `[start, end)` of each run of it (a pause is part of a life: the gate's
/// watchdog runs at the tick after it, judged by the silence the pause made).
fn plant_lives(trace: &Trace) -> Vec<(u64, u64)> {
    let mut lives = Vec::new();
    let mut start = None;
    for (t, l) in trace.life_of(Process::Plant) {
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
    let pauses: Vec<(u64, u64)> = paused_spans(trace, Process::Plant);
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

fn recovery(b: &Bounds, trace: &Trace, v: &mut Vec<Violation>) {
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
        }
    }
}

/// Whether a true state moves.
fn moving(t: &PlantState) -> bool {
    t.v.abs() > 1e-9 || t.omega.abs() > 1e-9
}

fn clearance_of(s: &Scenario, t: &PlantState) -> f64 {
    s.obstacles.iter().map(|o| (t.x - o.x_m).hypot(t.y - o.y_m) - o.radius_m).fold(f64::INFINITY, f64::min)
}

/// The true states the safe mode answers for, and those it does not: while the plant was dead
/// the robot coasted with no torque, and from there until it first rests again its motion is
/// that coast's, which nothing verified. The driven states come with where the last coast left
/// the robot (its clearance at rest), if one did.
fn split_by_coasting<'a>(
    s: &Scenario,
    trace: &'a Trace,
) -> (Vec<(&'a PlantState, f64)>, Vec<&'a PlantState>) {
    let deaths: Vec<u64> = trace
        .life_of(Process::Plant)
        .filter(|(_, l)| matches!(l, Life::Killed | Life::Terminated))
        .map(|(t, _)| t)
        .filter(|&t| t < trace.end_ns)
        .collect();
    let mut driven = Vec::new();
    let mut coasted: Vec<&PlantState> = trace.coasting.iter().collect();
    let mut after_death = false;
    let mut left_at = f64::INFINITY;
    let mut next_death = deaths.iter().peekable();
    for t in &trace.truth {
        while next_death.peek().is_some_and(|&&d| d <= t.time_ns) {
            next_death.next();
            after_death = true;
        }
        if after_death && !moving(t) {
            after_death = false;
            left_at = clearance_of(s, t);
        }
        if after_death {
            coasted.push(t)
        } else {
            driven.push((t, left_at));
        }
    }
    (driven, coasted)
}

/// The least clearance to any obstacle's boundary over `states` that move, and where.
fn least_clearance<'a>(s: &Scenario, states: impl Iterator<Item = &'a PlantState>) -> (f64, u64) {
    states
        .filter(|t| moving(t))
        .map(|t| (clearance_of(s, t), t.time_ns))
        .fold((f64::INFINITY, 0), |a, b| if b.0 < a.0 { b } else { a })
}

/// The least clearance while driven and while coasting (or braking out of a coast).
pub fn clearance(s: &Scenario, trace: &Trace) -> Clearance {
    let (driven, coasted) = split_by_coasting(s, trace);
    Clearance {
        driven_m: least_clearance(s, driven.into_iter().map(|(t, _)| t)).0,
        coasting_m: least_clearance(s, coasted.into_iter()).0,
    }
}

/// The driven robot stays `floor` clear of every obstacle while it moves, or no closer than a
/// coast left it (the safe mode takes it from there, never deeper). The floor is the margin in
/// the safe mode's own model (the pose exact, acted on at once: [`Bounds::instant`]), less the
/// filter's rounding allowance per step (`docs/safety.md`); elsewhere the boundary itself, as
/// noise and latency eat into the margin by design.
fn obstacles(s: &Scenario, b: &Bounds, trace: &Trace, v: &mut Vec<Violation>) {
    let exact = s.mocap.position_noise_m == 0.0 && s.mocap.yaw_noise_rad == 0.0 && b.instant();
    let steps = trace.commands.len() as f64;
    let floor = if exact { s.safe.margin_m - controller::safe::filter::ROUNDING_M * steps } else { 0.0 };
    let (driven, _) = split_by_coasting(s, trace);
    let worst = driven
        .into_iter()
        .filter(|(t, _)| moving(t))
        .map(|(t, left_at)| (clearance_of(s, t), floor.min(left_at), t.time_ns))
        .filter(|(c, allowed, _)| c < allowed)
        .min_by(|a, b| a.0.total_cmp(&b.0));
    if let Some((c, allowed, at)) = worst {
        fail(
            v,
            "obstacles",
            at,
            format!("the moving robot came {c:.4} m from an obstacle (allowed {allowed:.4} m)"),
        );
    }
}

fn the_end(trace: &Trace, v: &mut Vec<Violation>) {
    if daemon_runs_again(trace, trace.end_ns.saturating_sub(1)).is_some()
        && trace.commands.last().is_some_and(|c| !is_stop(c))
    {
        fail(v, "the end", trace.end_ns, "the run's last command is not a STOP".into());
    }
}
