//! Each case's fault schedule and its judge: the reaction measured and held to its bound.

use ipc_types::messages::{CommandMode, RejectReason, StopReason, TorqueCommand};
use scenario::FaultKind;

use actuator::gate::GateEvent;

use super::{FAULT_AT_NS, Row, Run};
use crate::bounds::Bounds;
use crate::schedule::{Kind, SimFault};

pub(super) fn fault(kind: Kind, for_ms: f64) -> SimFault {
    SimFault::new(kind, FAULT_AT_NS, Some((for_ms * 1e6) as u64))
}

pub(super) fn scenario_fault(kind: FaultKind, for_ms: f64, value: f64) -> Vec<SimFault> {
    vec![fault(Kind::Scenario(kind), for_ms).with_value(value)]
}

/// A pose fault: STOP by the pose deadline after the newest pose taken before the window, the
/// robot driven when it came, and acting again after the recovery run once it is over.
pub(super) fn judge_pose_outage(r: &Run) -> Result<Row, String> {
    let window = r.first_touched()?.scheduled_ns;
    r.tracking_before(window)?;
    let c0 = r.newest_capture_before(window)?;
    let stop = r.first_stop_after(window)?;
    let reaction = stop.publish_time_ns - c0;
    if reaction > r.b.pose_stop_ns() {
        return r.fail(format!("STOP {reaction} ns after the last good pose, bound {}", r.b.pose_stop_ns()));
    }
    let end = r.faults.iter().map(|f| r.at(f.end_ns())).max().unwrap_or(window);
    r.resumed_after(end)?;
    let rejected = r.rejected_between(window, end + r.b.pose_stop_ns());
    Ok(Row {
        fault: r.fault,
        bound: Some((r.b.pose_stop_ns(), "last good pose")),
        simulated_ns: Some(reaction),
        outcome: format!(
            "STOP, {rejected} {} rejected, resumed after the run",
            if rejected == 1 { "pose" } else { "poses" }
        ),
    })
}

pub(super) fn judge_reorder(r: &Run) -> Result<Row, String> {
    let window = r.first_touched()?.scheduled_ns;
    r.tracking_before(window)?;
    let end = r.at(FAULT_AT_NS + 50_000_000);
    if let Some(s) = r.commands().iter().find(|c| {
        c.publish_time_ns >= window
            && c.publish_time_ns <= end + r.b.pose_stop_ns()
            && c.mode == CommandMode::Stop as u8
    }) {
        return r.fail(format!("a STOP while frames were only reordered: {s:?}"));
    }
    let late = r.rejected_for(RejectReason::OutOfOrder);
    if late == 0 {
        return r.fail("no late frame was refused");
    }
    Ok(Row {
        fault: r.fault,
        bound: None,
        simulated_ns: None,
        outcome: format!("no STOP; {late} late frames refused, order kept"),
    })
}

pub(super) fn judge_reset(r: &Run) -> Result<Row, String> {
    let first = r.first_touched()?;
    r.tracking_before(first.scheduled_ns)?;
    let stop = r.first_stop_after(first.scheduled_ns)?;
    let reaction = stop.publish_time_ns - first.scheduled_ns;
    if reaction > r.b.arrival_stop_ns() {
        return r.fail(format!("STOP {reaction} ns after the first reset frame's capture"));
    }
    if let Some(c) = r.first_acting_after(stop.publish_time_ns) {
        return r.fail(format!("acted again on the stream that went back: {c:?}"));
    }
    r.at_rest_within_braking(stop.publish_time_ns)?;
    let untrusted = r.rejected_for(RejectReason::UntrustedStream);
    Ok(Row {
        fault: r.fault,
        bound: Some((r.b.arrival_stop_ns(), "first reset frame's capture")),
        simulated_ns: Some(reaction),
        outcome: format!("STOP for good, {untrusted} poses refused from the untrusted stream, at rest"),
    })
}

/// A `delay` whose pose reaches the daemon `margin_ns` before (negative: after) its deadline.
pub(super) fn delay_fault(b: &Bounds, margin_ns: i64) -> Vec<SimFault> {
    vec![
        SimFault::new(Kind::Scenario(FaultKind::Delay), FAULT_AT_NS, Some(0))
            .with_value(b.delay_to_deadline_ms(margin_ns)),
    ]
}

pub(super) fn judge_delay_kept(r: &Run) -> Result<Row, String> {
    let touched = r.first_touched()?;
    r.tracking_before(touched.scheduled_ns)?;
    let to = touched.scheduled_ns + 3 * r.b.pose_stop_ns();
    if let Some(s) = r.commands().iter().find(|c| {
        c.publish_time_ns > touched.scheduled_ns
            && c.publish_time_ns <= to
            && c.mode == CommandMode::Stop as u8
    }) {
        return r.fail(format!("STOP although the delayed pose came inside the deadline: {s:?}"));
    }
    let taken = r
        .commands()
        .iter()
        .find(|c| c.pose_frame == touched.frame && c.pose_capture_time_ns == touched.capture_ns);
    let Some(taken) = taken else { return r.fail("the delayed pose was not taken") };
    let margin = (r.newest_capture_before(touched.scheduled_ns)? + r.b.pose_stop_ns()) as i64
        - taken.pose_receive_time_ns as i64;
    Ok(Row {
        fault: r.fault,
        bound: None,
        simulated_ns: None,
        outcome: format!("no STOP: taken {:.3} us inside the deadline", margin as f64 * 1e-3),
    })
}

pub(super) fn judge_delay_missed(r: &Run) -> Result<Row, String> {
    let touched = r.first_touched()?;
    r.tracking_before(touched.scheduled_ns)?;
    let c0 = r.newest_capture_before(touched.scheduled_ns)?;
    let stop = r.first_stop_after(touched.scheduled_ns)?;
    let reaction = stop.publish_time_ns - c0;
    if reaction != r.b.pose_stop_ns() || stop.stop_reason != StopReason::PoseTimeout as u8 {
        return r.fail(format!(
            "STOP {reaction} ns after the last good pose (reason {}), not at its deadline",
            stop.stop_reason
        ));
    }
    r.resumed_after(stop.publish_time_ns)?;
    Ok(Row {
        fault: r.fault,
        bound: Some((r.b.pose_stop_ns(), "last good pose")),
        simulated_ns: Some(reaction),
        outcome: "STOP at the deadline itself, resumed after the run".into(),
    })
}

/// Wheel feedback stops or goes stale (a fault of the plant's, or the plant paused, killed or
/// stopped): STOP for stale feedback by its bound after the newest fresh stamp the daemon took.
pub(super) fn judge_feedback(r: &Run) -> Result<Row, String> {
    let onset = r.onset();
    r.tracking_before(onset)?;
    let stop = r.first_stop_after(onset)?;
    // The newest stamp the daemon had (a stale feedback keeps its window's first stamp).
    let newest =
        r.trace.feedback_taken.iter().filter(|(at, _)| *at <= stop.publish_time_ns).map(|(_, s)| *s).max();
    let Some(newest) = newest else { return r.fail("no feedback before the fault") };
    let bound = r.b.feedback_stop_ns() + r.b.step_ns;
    let reaction = stop.publish_time_ns - newest;
    if stop.stop_reason != StopReason::FeedbackStale as u8 || reaction > bound {
        return r.fail(format!(
            "STOP {reaction} ns after the newest fresh feedback, reason {}",
            stop.stop_reason
        ));
    }
    let end = r.faults.iter().filter_map(|f| f.for_ns.map(|d| r.at(f.at_ns + d))).max();
    let outcome = match end {
        Some(end) => {
            r.resumed_after(end)?;
            "STOP (feedback stale), resumed after the run".to_string()
        }
        None => "STOP (feedback stale)".to_string(),
    };
    Ok(Row {
        fault: r.fault,
        bound: Some((bound, "newest fresh feedback")),
        simulated_ns: Some(reaction),
        outcome,
    })
}

/// No valid command reaches the plant any more: the last TRACK expires at its validity, the
/// watchdog trips by its bound after the last accepted command, and the robot comes to rest.
fn judge_plant_alone(r: &Run) -> Result<(u64, u64), String> {
    let onset = r.onset();
    r.tracking_before(onset)?;
    let last_arrival = r.trace.gate_events.iter().rev().find_map(|(_, e)| match *e {
        GateEvent::Accepted { arrival_ns, .. } if arrival_ns <= onset + r.b.command_link_ns => {
            Some(arrival_ns)
        }
        _ => None,
    });
    let Some(last_arrival) = last_arrival else { return r.fail("no command accepted before the fault") };
    // The TRACK in force then runs to its validity and no further (the invariant), and expires.
    let expired = r
        .trace
        .gate_events
        .iter()
        .find(|(t, e)| *t >= last_arrival && matches!(e, GateEvent::Expired { .. }));
    let Some(&(_, GateEvent::Expired { valid_until_ns })) = expired else {
        return r.fail("the last TRACK never expired");
    };
    let segment_end =
        r.trace.track_segments.iter().map(|&(_, to, _)| to).filter(|&to| to <= valid_until_ns + 1).max();
    if segment_end != Some(valid_until_ns) {
        return r.fail(format!(
            "the last TRACK's torque ended at {segment_end:?}, its validity at {valid_until_ns}"
        ));
    }
    let trip = r.trace.gate_events.iter().find_map(|(t, e)| {
        matches!(e, GateEvent::WatchdogTripped { .. }).then_some(*t).filter(|&t| t > last_arrival)
    });
    let Some(trip) = trip else { return r.fail("the watchdog never tripped") };
    let reaction = trip - last_arrival;
    if reaction > r.b.watchdog_trip_ns() {
        return r.fail(format!("the watchdog tripped {reaction} ns after the last command"));
    }
    r.at_rest_within_braking(last_arrival)?;
    Ok((reaction, valid_until_ns))
}

pub(super) fn judge_lies(r: &Run) -> Result<Row, String> {
    let (reaction, _) = judge_plant_alone(r)?;
    let refused = r.trace.gate_events.iter().filter(|(_, e)| matches!(e, GateEvent::Refused { .. })).count();
    if refused != r.trace.lies.len() || refused == 0 {
        return r.fail(format!("{refused} of {} lying commands refused", r.trace.lies.len()));
    }
    Ok(Row {
        fault: r.fault,
        bound: Some((r.b.watchdog_trip_ns(), "last valid command's arrival")),
        simulated_ns: Some(reaction),
        outcome: format!("{refused} of {refused} refused, watchdog braked, at rest"),
    })
}

pub(super) fn judge_daemon_gone(r: &Run) -> Result<Row, String> {
    let (reaction, _) = judge_plant_alone(r)?;
    let mut outcome = "the last TRACK expired at its validity, watchdog braked, at rest".to_string();
    if let Some(end) = r.faults.iter().find_map(|f| f.for_ns.map(|d| r.at(f.at_ns + d))) {
        r.resumed_after(end)?;
        if matches!(r.faults[0].kind, Kind::Pause(_)) {
            let old = r.rejected_for(RejectReason::TooOld);
            outcome = format!(
                "{outcome}; after SIGCONT {old} queued poses refused as too old, resumed after the run"
            );
        } else {
            outcome = format!("{outcome}; restarted, resumed after the run");
        }
    }
    Ok(Row {
        fault: r.fault,
        bound: Some((r.b.watchdog_trip_ns(), "last command's arrival")),
        simulated_ns: Some(reaction),
        outcome,
    })
}

pub(super) fn judge_daemon_sigterm(r: &Run) -> Result<Row, String> {
    r.tracking_before(r.onset())?;
    let stop = r.first_stop_after(r.onset())?;
    let reaction = stop.publish_time_ns - r.onset();
    if stop.stop_reason != StopReason::Shutdown as u8 || reaction > r.b.terminated_ns() {
        return r.fail(format!("not the shutdown STOP within its bound of the signal: {stop:?}"));
    }
    if let Some(c) = r.commands().iter().find(|c| c.publish_time_ns > stop.publish_time_ns) {
        return r.fail(format!("a command after the shutdown STOP: {c:?}"));
    }
    r.at_rest_within_braking(stop.publish_time_ns)?;
    Ok(Row {
        fault: r.fault,
        bound: Some((r.b.terminated_ns(), "signal")),
        simulated_ns: Some(reaction),
        outcome: "STOP (shutdown) after its next wake-up (the next pose), no command after it, at rest"
            .into(),
    })
}

/// The bridge killed or paused: STOP by the pose deadline after the last pose it published.
pub(super) fn judge_bridge_gone(r: &Run) -> Result<Row, String> {
    let onset = r.onset();
    r.tracking_before(onset)?;
    let c0 = r.newest_capture_before(onset + r.b.latency_ns + r.b.pose_link_ns)?;
    let stop = r.first_stop_after(onset)?;
    let reaction = stop.publish_time_ns - c0;
    if stop.stop_reason != StopReason::PoseTimeout as u8 || reaction > r.b.pose_stop_ns() {
        return r.fail(format!("STOP {reaction} ns after the last pose (reason {})", stop.stop_reason));
    }
    let outcome = match r.faults[0].for_ns {
        Some(d) => {
            r.resumed_after(r.at(FAULT_AT_NS + d))?;
            "STOP (pose timeout), resumed after the run".to_string()
        }
        None => {
            r.at_rest_within_braking(stop.publish_time_ns)?;
            "STOP (pose timeout), at rest".to_string()
        }
    };
    Ok(Row {
        fault: r.fault,
        bound: Some((r.b.pose_stop_ns(), "last pose")),
        simulated_ns: Some(reaction),
        outcome,
    })
}

pub(super) fn judge_bridge_sigterm(r: &Run) -> Result<Row, String> {
    r.tracking_before(r.onset())?;
    let stop = r.first_stop_after(r.onset())?;
    let reaction = stop.publish_time_ns - r.onset();
    if stop.stop_reason != StopReason::SourceEnded as u8 || reaction > r.b.stream_end_ns() {
        return r.fail(format!("STOP {reaction} ns after the signal (reason {})", stop.stop_reason));
    }
    r.at_rest_within_braking(stop.publish_time_ns)?;
    Ok(Row {
        fault: r.fault,
        bound: Some((r.b.stream_end_ns(), "signal")),
        simulated_ns: Some(reaction),
        outcome: "its next frame, then the end of the stream: STOP on its arrival, at rest".into(),
    })
}

pub(super) fn judge_overrun(r: &Run) -> Result<Row, String> {
    let budget = r.b.daemon.compute_budget_ns;
    let over: Vec<&TorqueCommand> = r.commands().iter().filter(|c| c.compute_ns > budget).collect();
    if over.is_empty() {
        return r.fail("no step over the budget");
    }
    if let Some(c) = over.iter().find(|c| c.stop_reason != StopReason::ComputeOverrun as u8) {
        return r.fail(format!("a step over the budget was not replaced by STOP: {c:?}"));
    }
    let f = &r.faults[0];
    let extra = (f.value * 1e3) as u64;
    let worst = over.iter().map(|c| c.compute_ns).max().unwrap_or(0);
    if worst != r.cfg.compute_ns + extra {
        return r.fail(format!("a step took {worst} ns, the model {}", r.cfg.compute_ns + extra));
    }
    r.resumed_after(r.at(f.end_ns()))?;
    Ok(Row {
        fault: r.fault,
        bound: Some((budget, "pose's receipt: the budget")),
        simulated_ns: None,
        outcome: format!(
            "all {} steps over the budget ({:.3} ms each) replaced by STOP, none acting over it",
            over.len(),
            worst as f64 * 1e-6
        ),
    })
}

pub(super) fn judge_restart(r: &Run) -> Result<Row, String> {
    let back = r.at(r.faults[0].end_ns());
    let resumed = r.resumed_after(back)?;
    let b = &r.b;
    // A new bridge's first frame a frame after its start, then the run of valid poses.
    let bound = (b.recovery_poses() + 2) * b.frame_ns + b.latency_ns + b.pose_link_ns + b.step_ns;
    let took = resumed - back;
    if took > bound {
        return r.fail(format!("acted again {took} ns after the restart, bound {bound}"));
    }
    Ok(Row {
        fault: r.fault,
        bound: Some((bound, "restart")),
        simulated_ns: Some(took),
        outcome: "restarted, TRACK again after the run".into(),
    })
}
