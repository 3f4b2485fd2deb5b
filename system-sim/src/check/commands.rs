//! The invariants on what the daemon's commands rest on and promise: validity, provenance, the
//! feedback a command was taken with.

use std::collections::{BTreeMap, BTreeSet};

use daemon::events::Telemetry;
use ipc_types::messages::{CommandMode, MocapPose, PlantMode, RejectReason, TorqueCommand, quality};
use scenario::Scenario;

use super::{Violation, accepted, fail, is_acting};
use crate::bounds::Bounds;
use crate::schedule::Process;
use crate::trace::{Life, Trace};

pub(super) fn validity(s: &Scenario, trace: &Trace, v: &mut Vec<Violation>) {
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
    // A segment is `[from, to)`. The plant integrates up to `valid_until` and brakes from it
    // on; the actuator's gate expires a TRACK once `now > valid_until` and brakes then, so its
    // segment takes in the command's last instant, at which the command is still valid.
    let last = u64::from(trace.motors() == Process::Actuator);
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
        } else if to > c.valid_until_ns + last || to > c.publish_time_ns + max_age + last {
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
pub(super) fn promises(b: &Bounds, trace: &Trace, v: &mut Vec<Violation>) {
    for c in trace.commands.iter().filter(|c| c.mode == CommandMode::Track as u8) {
        if c.valid_until_ns > c.pose_capture_time_ns + b.command_validity_ns {
            fail(v, "validity", c.publish_time_ns, format!("command {} valid past its pose's hold", c.seq));
        }
    }
}

/// The plant's feedback says TRACK only while the command it names is valid (its stamp is the
/// plant's own clock).
pub(super) fn feedback_in_force(trace: &Trace, v: &mut Vec<Violation>) {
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

pub(super) fn provenance(s: &Scenario, b: &Bounds, trace: &Trace, v: &mut Vec<Violation>) {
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
    let taken = super::fit_feedback_taken(trace);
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
        while let Some(&(_, stamp)) = taken.get(fb_next).filter(|(t, _)| *t <= r) {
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
