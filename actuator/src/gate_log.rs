//! What the plant's and the actuator's shells log of their command gate's events: the gate is
//! a core and logs nothing itself.

use crate::gate::GateEvent;

/// Logs one of a gate's events (the shells' logs never block their loop).
pub fn log(e: &GateEvent) {
    match *e {
        GateEvent::Accepted { .. } => {}
        GateEvent::Refused { seq, refusal } => tracing::warn!(?refusal, seq, "command refused"),
        GateEvent::WatchdogReleased => tracing::warn!("valid commands again: watchdog released"),
        GateEvent::Expired { valid_until_ns } => tracing::warn!(valid_until_ns, "TRACK expired: braking"),
        GateEvent::WatchdogTripped { silent_ns } => {
            tracing::warn!(silent_ms = silent_ns as f64 * 1e-6, "no valid command: watchdog brakes")
        }
        GateEvent::Unpaired { refused } => {
            tracing::warn!(refused, "command from a publisher that is not this run's daemon refused")
        }
    }
}
