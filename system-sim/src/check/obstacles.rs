//! The obstacles' invariant (`safe` mode), and the clearance a report shows.

use ipc_types::messages::PlantState;
use scenario::Scenario;

use super::{Clearance, Violation, fail};
use crate::bounds::Bounds;
use crate::schedule::Process;
use crate::trace::{Life, Trace};

/// Slower than this [m/s, rad/s] is at rest: the simulated plant brakes to zero; an ODrive's
/// actuator only as far as its encoder replies show (six decimals of turns/s: about 2e-7 m/s
/// and 1.3e-6 rad/s on these robots), so behind an ODrive a robot slower than 1e-5 is at rest.
fn at_rest(trace: &Trace) -> f64 {
    if trace.motors() == Process::Actuator { 1e-5 } else { 1e-9 }
}

/// Whether a true state moves faster than `rest`.
fn moving(t: &PlantState, rest: f64) -> bool {
    t.v.abs() > rest || t.omega.abs() > rest
}

fn clearance_of(s: &Scenario, t: &PlantState) -> f64 {
    s.obstacles.iter().map(|o| (t.x - o.x_m).hypot(t.y - o.y_m) - o.radius_m).fold(f64::INFINITY, f64::min)
}

/// Where the robot's motion stops being the safe mode's: the plant's deaths (the robot coasts
/// with no torque), or with an ODrive each instant its actuator did not run when the safe
/// mode's plan needed it to: past the validity of the TRACK in force, or past the braking
/// law's hold after the last write if it was braking or idle (the actuator re-plans its brake
/// at least that often).
fn unverified_from(s: &Scenario, trace: &Trace) -> Vec<u64> {
    let hold_ns = (s.safe.hold_s(s.timing.control_rate_hz) * 1e9) as u64;
    let mut from: Vec<u64> = match trace.motors() {
        Process::Actuator => trace
            .held
            .iter()
            .filter_map(|h| {
                let plan_end = h.valid_until_ns.map_or(h.fed_ns + hold_ns, |valid| valid + 1);
                (h.to_ns > plan_end).then_some(h.from_ns.max(plan_end))
            })
            .collect(),
        p => trace
            .life_of(p)
            .filter(|(_, l)| matches!(l, Life::Killed | Life::Terminated))
            .map(|(t, _)| t)
            .collect(),
    };
    from.retain(|&t| t < trace.end_ns);
    from.sort_unstable();
    from
}

/// The true states the safe mode answers for, and those it does not: from each instant of
/// [`unverified_from`] until the robot first rests again, its motion is a coast's or a held
/// torque's, which nothing verified. The driven states come with where the last such motion
/// left the robot (its clearance at rest), if one did.
struct Split<'a> {
    driven: Vec<(&'a PlantState, f64)>,
    unverified: Vec<&'a PlantState>,
    /// Each window of unverified motion: from, and the rest that ended it (`None`: none did).
    windows: Vec<(u64, Option<u64>)>,
}

fn split_unverified<'a>(s: &Scenario, trace: &'a Trace) -> Split<'a> {
    let starts = unverified_from(s, trace);
    let rest = at_rest(trace);
    let mut driven = Vec::new();
    let mut unverified: Vec<&PlantState> = trace.coasting.iter().collect();
    let mut windows: Vec<(u64, Option<u64>)> = Vec::new();
    let mut after_start = false;
    let mut left_at = f64::INFINITY;
    let mut next_start = starts.iter().peekable();
    for t in &trace.truth {
        while let Some(&&d) = next_start.peek().filter(|&&&d| d <= t.time_ns) {
            next_start.next();
            if !after_start {
                windows.push((d, None));
            }
            after_start = true;
        }
        if after_start && !moving(t, rest) {
            after_start = false;
            left_at = clearance_of(s, t);
            if let Some(w) = windows.last_mut() {
                w.1 = Some(t.time_ns);
            }
        } else if left_at.is_finite() && !moving(t, rest) {
            // At rest it may still creep below the threshold: where it crept is where it is left.
            left_at = left_at.min(clearance_of(s, t));
        }
        if after_start {
            unverified.push(t)
        } else {
            driven.push((t, left_at));
        }
    }
    Split { driven, unverified, windows }
}

/// The windows of motion nothing verified (a coast, a drive's held torque): from, and the rest
/// that ended each (`None`: the robot never rested again, so nothing after it is judged).
pub fn unverified_windows(s: &Scenario, trace: &Trace) -> Vec<(u64, Option<u64>)> {
    split_unverified(s, trace).windows
}

/// The least clearance to any obstacle's boundary over `states` that move, and where.
fn least_clearance<'a>(s: &Scenario, rest: f64, states: impl Iterator<Item = &'a PlantState>) -> (f64, u64) {
    states
        .filter(|t| moving(t, rest))
        .map(|t| (clearance_of(s, t), t.time_ns))
        .fold((f64::INFINITY, 0), |a, b| if b.0 < a.0 { b } else { a })
}

/// The least clearance while driven, and in the motion nothing verified: while coasting with
/// no plant, or while an ODrive held its torque with no actuator (and the coast after its
/// watchdog), then braking out of it.
pub fn clearance(s: &Scenario, trace: &Trace) -> Clearance {
    let Split { driven, unverified, .. } = split_unverified(s, trace);
    let rest = at_rest(trace);
    let unverified = least_clearance(s, rest, unverified.into_iter()).0;
    let odrive = trace.motors() == Process::Actuator;
    Clearance {
        driven_m: least_clearance(s, rest, driven.into_iter().map(|(t, _)| t)).0,
        coasting_m: if odrive { f64::INFINITY } else { unverified },
        held_m: if odrive { unverified } else { f64::INFINITY },
    }
}

/// The driven robot stays `floor` clear of every obstacle while it moves, or no closer than a
/// coast left it (the safe mode takes it from there, never deeper, to the filter's rounding
/// allowance per step: VOPR found a robot that set off 1e-12 m deeper). The floor is the margin in
/// the safe mode's own model (the pose exact, acted on at once: [`Bounds::instant`]), less the
/// filter's rounding allowance per step (`docs/safety.md`); elsewhere the boundary itself, as
/// noise and latency eat into the margin by design. An ODrive is never that model: the actuator
/// reads the wheels once a cycle, right after each command's write, so the speed the daemon
/// filters on is up to a control period old (the plant's, a tick). VOPR found a run with no
/// fault 6 um inside the margin, and as deep with the replies at full precision.
pub(super) fn obstacles(s: &Scenario, b: &Bounds, trace: &Trace, v: &mut Vec<Violation>) {
    let exact = s.mocap.position_noise_m == 0.0
        && s.mocap.yaw_noise_rad == 0.0
        && b.instant()
        && trace.motors() == Process::Plant;
    let steps = trace.commands.len() as f64;
    let rounding = controller::safe::filter::ROUNDING_M * steps;
    let floor = if exact { s.safe.margin_m - rounding } else { 0.0 };
    let (driven, rest) = (split_unverified(s, trace).driven, at_rest(trace));
    let worst = driven
        .into_iter()
        .filter(|(t, _)| moving(t, rest))
        .map(|(t, left_at)| (clearance_of(s, t), floor.min(left_at - rounding), t.time_ns))
        .filter(|(c, allowed, _)| c < allowed)
        .min_by(|a, b| a.0.total_cmp(&b.0));
    if let Some((c, allowed, at)) = worst {
        fail(
            v,
            "obstacles",
            at,
            format!("the moving robot came {c:.9} m from an obstacle (allowed {allowed:.9} m)"),
        );
    }
}
