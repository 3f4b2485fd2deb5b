//! The judge of the faults that leave an ODrive without its actuator.

use actuator::gate::GateEvent;
use ipc_types::messages::CommandMode;

use super::judges::judge_feedback;
use super::{Row, Run};
use crate::check;

/// The actuator killed or paused with an ODrive: the daemon stops on the stale feedback (as
/// with the plant: [`judge_feedback`]), and the drive holds the torques of the last command
/// written before the fault (as the device stores them: f32) until its own watchdog disarms
/// it, past its timeout after that write and by its next tick; then the robot coasts until the
/// actuator runs again. That motion is reported with its clearance; once the actuator is back
/// the robot rests and is judged again.
pub(super) fn judge_actuator_gone(r: &Run) -> Result<Row, String> {
    let stopped = judge_feedback(r)?;
    let onset = r.onset();
    let Some(h) = r.trace.held.iter().find(|h| h.from_ns >= onset && h.armed) else {
        return r.fail("the drive was not armed when its actuator went");
    };
    if h.from_ns != onset || h.fed_ns >= onset {
        return r
            .fail(format!("held from {} ns, last fed {} ns, the fault at {onset} ns", h.from_ns, h.fed_ns));
    }
    // The command in force at the last write: the last accepted before it.
    let last = r.trace.gate_events.iter().rev().find_map(|(t, e)| match *e {
        GateEvent::Accepted { seq, publish_ns, .. } if *t <= h.fed_ns => Some((seq, publish_ns)),
        _ => None,
    });
    let c = last.and_then(|(seq, at)| r.commands().iter().find(|c| (c.seq, c.publish_time_ns) == (seq, at)));
    let Some(c) = c.filter(|c| c.mode == CommandMode::Track as u8) else {
        return r.fail(format!("no TRACK in force at the last write: {last:?}"));
    };
    // As the device stores a wheel's torque (its motor's, f32 on the wire, within its limit) and
    // the wheel gets it back.
    let (limit, o) = (r.scenario.actuator.torque_limit_nm, &r.scenario.hardware.odrive);
    let [(_, sign_l), (_, sign_r)] = o.wheels();
    let stored = |nm: f64, sign: f64| {
        let motor = (sign * nm.clamp(-limit, limit) / o.gear_ratio) as f32 as f64;
        sign * motor.clamp(-limit / o.gear_ratio, limit / o.gear_ratio) * o.gear_ratio
    };
    let want = (stored(c.tau_l, sign_l), stored(c.tau_r, sign_r));
    if (h.torques.left, h.torques.right) != want || want == (0.0, 0.0) {
        return r.fail(format!(
            "the drive held {:?}, command {} asked for {} {}",
            h.torques, c.seq, c.tau_l, c.tau_r
        ));
    }
    let held = h.to_ns - h.fed_ns;
    if held <= r.b.drive_watchdog_ns || held > r.b.drive_hold_ns() {
        return r.fail(format!("the drive held its torque {held} ns after the last write"));
    }
    let back = r.faults.iter().filter_map(|f| f.for_ns.map(|d| r.at(f.at_ns + d))).max();
    let until = back.unwrap_or(u64::MAX);
    if let Some(g) = r.trace.held.iter().find(|g| g.from_ns >= h.to_ns && g.from_ns < until && g.armed) {
        return r.fail(format!("armed again after the watchdog disarmed the drive: {g:?}"));
    }
    if back.is_some() {
        if let Some(w) = check::unverified_windows(&r.scenario, &r.trace).iter().find(|w| w.1.is_none()) {
            return r.fail(format!("the actuator came back, the robot never rested after {} ns", w.0));
        }
    }
    let clearance = check::clearance(&r.scenario, &r.trace).held_m;
    let rearmed: u64 = r.trace.actuator_ends.iter().map(|a| a.counts.rearms).sum();
    let rearmed = if rearmed > 0 { ", then re-armed it" } else { "" };
    Ok(Row {
        fault: r.fault,
        bound: Some((r.b.drive_hold_ns(), "last write")),
        simulated_ns: Some(held),
        outcome: format!(
            "the ODrive held the last TRACK's torque until its watchdog, the robot coasted (least clearance {clearance:.3} m){rearmed}; {}",
            stopped.outcome
        ),
    })
}
