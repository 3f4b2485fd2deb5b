//! The obstacles' invariant (`safe` mode), and the clearance a report shows.

use ipc_types::messages::PlantState;
use scenario::Scenario;

use super::{Clearance, Violation, fail};
use crate::bounds::Bounds;
use crate::schedule::Process;
use crate::trace::{Life, Trace};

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
pub(super) fn obstacles(s: &Scenario, b: &Bounds, trace: &Trace, v: &mut Vec<Violation>) {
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
