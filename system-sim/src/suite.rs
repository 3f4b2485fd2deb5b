//! The fault suite in virtual time: every fault of `docs/faults.md`, one at a time on the
//! experiment scenario while the robot is driven, each reaction measured on the messages and
//! held to its bound from [`Bounds`] with no slack. Every run also passes every invariant of
//! [`crate::check`]. The table in `docs/faults.md` is this catalogue's output
//! (`system-sim fault-table`), and a test holds the document to it.

use ipc_types::messages::{CommandMode, PlantMode, RejectReason, StopReason, TorqueCommand};
use scenario::{FaultKind, Scenario};

use actuator::gate::GateEvent;
use daemon::events::Telemetry;

use crate::bounds::Bounds;
use crate::check::{self, is_acting};
use crate::config::SimConfig;
use crate::kernel;
use crate::schedule::{Kind, Process, SimFault};
use crate::trace::Trace;

/// At rest: slower than this [m/s, rad/s] (the sampled brake ends at zero to rounding).
const AT_REST: f64 = 1e-9;

/// When the faults begin [ns after the run's start]: the robot is driven by then.
pub const FAULT_AT_NS: u64 = 2_000_000_000;
/// The suite's runs [ns].
pub const DURATION_NS: u64 = 4_000_000_000;

/// One row of the table.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub fault: &'static str,
    /// The bound [ns], and what it is measured from.
    pub bound: Option<(u64, &'static str)>,
    /// The simulated reaction [ns].
    pub simulated_ns: Option<u64>,
    pub outcome: String,
}

/// One fault of the suite.
pub struct Case {
    /// The test's name.
    pub name: &'static str,
    /// The table's.
    pub fault: &'static str,
    pub schedule: fn(&Bounds) -> Vec<SimFault>,
    pub judge: fn(&Run) -> Result<Row, String>,
}

/// A simulated run of a case.
pub struct Run {
    pub scenario: Scenario,
    pub cfg: SimConfig,
    pub b: Bounds,
    pub faults: Vec<SimFault>,
    pub trace: Trace,
    pub fault: &'static str,
}

/// The experiment scenario, as every case runs it.
pub fn scenario() -> Scenario {
    Scenario::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper-experiment.toml"))
        .expect("the experiment scenario loads")
}

impl Case {
    pub fn run(&self) -> Run {
        let scenario = scenario();
        let cfg = SimConfig { duration_ns: DURATION_NS, ..SimConfig::default() };
        let b = Bounds::of(&scenario, &cfg);
        let faults = (self.schedule)(&b);
        let trace = kernel::run(&scenario, &cfg, &faults);
        Run { scenario, cfg, b, faults, trace, fault: self.fault }
    }

    /// Runs the case and judges it: its own checks, then every invariant.
    pub fn check(&self) -> Result<Row, String> {
        let run = self.run();
        let row = (self.judge)(&run)?;
        let broken = check::all(&run.scenario, &run.b, &run.trace);
        if let Some(v) = broken.first() {
            return Err(format!("{}: {} invariants broken, the first: {v}", self.fault, broken.len()));
        }
        Ok(row)
    }
}

/// The case named `name`.
pub fn case(name: &str) -> &'static Case {
    CASES.iter().find(|c| c.name == name).unwrap_or_else(|| panic!("no case `{name}`"))
}

/// Runs case `name`, panicking with what failed.
pub fn assert_case(name: &str) -> Row {
    let row = case(name).check().unwrap_or_else(|e| panic!("{e}"));
    println!("FAULT-RESULT {}", row_text(&row));
    row
}

impl Run {
    fn at(&self, rel_ns: u64) -> u64 {
        self.cfg.start_ns + rel_ns
    }

    /// The instant the fault begins.
    fn onset(&self) -> u64 {
        self.at(FAULT_AT_NS)
    }

    fn fail<T>(&self, what: impl std::fmt::Display) -> Result<T, String> {
        Err(format!("{}: {what}", self.fault))
    }

    fn commands(&self) -> &[TorqueCommand] {
        &self.trace.commands
    }

    /// The daemon acted (TRACK) right before `t`: the fault met a driven robot.
    fn tracking_before(&self, t: u64) -> Result<(), String> {
        match self.commands().iter().rev().find(|c| c.publish_time_ns < t) {
            Some(c) if c.mode == CommandMode::Track as u8 => Ok(()),
            other => self.fail(format!("the robot was not driven when the fault came: {other:?}")),
        }
    }

    /// The capture of the newest pose the daemon took before `t` and acted on or answered.
    fn newest_capture_before(&self, t: u64) -> Result<u64, String> {
        let c = self
            .commands()
            .iter()
            .filter(|c| c.pose_receive_time_ns < t)
            .map(|c| c.pose_capture_time_ns)
            .max();
        c.map_or_else(|| self.fail("no pose was taken before the fault"), Ok)
    }

    fn first_stop_after(&self, t: u64) -> Result<&TorqueCommand, String> {
        let c = self.commands().iter().find(|c| c.publish_time_ns >= t && c.mode == CommandMode::Stop as u8);
        c.map_or_else(|| self.fail(format!("no STOP after {t} ns")), Ok)
    }

    fn first_acting_after(&self, t: u64) -> Option<&TorqueCommand> {
        self.commands().iter().find(|c| c.publish_time_ns > t && is_acting(c))
    }

    /// The daemon acts again after `t`, after its recovery run (the invariant checks the run).
    fn resumed_after(&self, t: u64) -> Result<u64, String> {
        match self.first_acting_after(t) {
            Some(c) => Ok(c.publish_time_ns),
            None => self.fail(format!("never acted again after {t} ns")),
        }
    }

    fn rejected_between(&self, from: u64, to: u64) -> u64 {
        self.trace
            .daemon_events
            .iter()
            .filter(|e| matches!(e, Telemetry::Rejected { at_ns, .. } if (from..=to).contains(at_ns)))
            .count() as u64
    }

    fn rejected_for(&self, reason: RejectReason) -> u64 {
        self.trace
            .daemon_events
            .iter()
            .filter(|e| matches!(e, Telemetry::Rejected { reason: r, .. } if *r == reason))
            .count() as u64
    }

    /// The first frame the bridge's fault schedule touched.
    fn first_touched(&self) -> Result<mocap_bridge::faults::Record, String> {
        let t = self.trace.bridge_runs.iter().flat_map(|r| r.touched.first()).next().copied();
        t.map_or_else(|| self.fail("the fault touched no frame"), Ok)
    }

    /// The robot at rest from where the plant began to brake after `t`, within the braking law's
    /// bound from its speed there, until the daemon acts again (if it does).
    fn at_rest_within_braking(&self, t: u64) -> Result<(), String> {
        let braking = self.trace.feedback.iter().find(|f| {
            f.time_ns >= t
                && matches!(
                    PlantMode::from_u8(f.plant_mode),
                    Some(PlantMode::Brake | PlantMode::Expired | PlantMode::Watchdog)
                )
        });
        let Some(from) = braking.map(|f| f.time_ns) else { return self.fail("the plant never braked") };
        let Some(state) = self.trace.truth.iter().find(|s| s.time_ns >= from) else {
            return self.fail("no true state after the brake");
        };
        let bound = from + self.b.braking_ns(state.v, state.omega);
        let until = self.first_acting_after(from).map_or(u64::MAX, |c| c.publish_time_ns);
        let moving_after = self
            .trace
            .truth
            .iter()
            .filter(|s| s.time_ns > bound && s.time_ns <= until)
            .find(|s| s.v.abs() > AT_REST || s.omega.abs() > AT_REST);
        match moving_after {
            Some(s) => self.fail(format!(
                "still moving at {} ns ({:e} m/s, {:e} rad/s), braking from {from} ns should stop by {bound} ns",
                s.time_ns, s.v, s.omega
            )),
            None => Ok(()),
        }
    }
}

fn fault(kind: Kind, for_ms: f64) -> SimFault {
    SimFault::new(kind, FAULT_AT_NS, Some((for_ms * 1e6) as u64))
}

fn scenario_fault(kind: FaultKind, for_ms: f64, value: f64) -> Vec<SimFault> {
    vec![fault(Kind::Scenario(kind), for_ms).with_value(value)]
}

/// A pose fault: STOP by the pose deadline after the newest pose taken before the window, the
/// robot driven when it came, and acting again after the recovery run once it is over.
fn judge_pose_outage(r: &Run) -> Result<Row, String> {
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

fn judge_reorder(r: &Run) -> Result<Row, String> {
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

fn judge_reset(r: &Run) -> Result<Row, String> {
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
fn delay_fault(b: &Bounds, margin_ns: i64) -> Vec<SimFault> {
    vec![
        SimFault::new(Kind::Scenario(FaultKind::Delay), FAULT_AT_NS, Some(0))
            .with_value(b.delay_to_deadline_ms(margin_ns)),
    ]
}

fn judge_delay_kept(r: &Run) -> Result<Row, String> {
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

fn judge_delay_missed(r: &Run) -> Result<Row, String> {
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
fn judge_feedback(r: &Run) -> Result<Row, String> {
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

fn judge_lies(r: &Run) -> Result<Row, String> {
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

fn judge_daemon_gone(r: &Run) -> Result<Row, String> {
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

fn judge_daemon_sigterm(r: &Run) -> Result<Row, String> {
    r.tracking_before(r.onset())?;
    let stop = r.first_stop_after(r.onset())?;
    if stop.stop_reason != StopReason::Shutdown as u8 || stop.publish_time_ns != r.onset() {
        return r.fail(format!("not the shutdown STOP at the signal: {stop:?}"));
    }
    r.at_rest_within_braking(stop.publish_time_ns)?;
    Ok(Row {
        fault: r.fault,
        bound: Some((0, "signal")),
        simulated_ns: Some(0),
        outcome: "STOP (shutdown) at once, at rest".into(),
    })
}

/// The bridge killed or paused: STOP by the pose deadline after the last pose it published.
fn judge_bridge_gone(r: &Run) -> Result<Row, String> {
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

fn judge_bridge_sigterm(r: &Run) -> Result<Row, String> {
    r.tracking_before(r.onset())?;
    let stop = r.first_stop_after(r.onset())?;
    let reaction = stop.publish_time_ns - r.onset();
    if stop.stop_reason != StopReason::SourceEnded as u8 || reaction > r.b.arrival_stop_ns() {
        return r.fail(format!("STOP {reaction} ns after the signal (reason {})", stop.stop_reason));
    }
    r.at_rest_within_braking(stop.publish_time_ns)?;
    Ok(Row {
        fault: r.fault,
        bound: Some((r.b.arrival_stop_ns(), "signal")),
        simulated_ns: Some(reaction),
        outcome: "end of stream announced: STOP at once, at rest".into(),
    })
}

fn judge_overrun(r: &Run) -> Result<Row, String> {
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

fn judge_restart(r: &Run) -> Result<Row, String> {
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

macro_rules! cases {
    ($($name:ident, $fault:expr, $schedule:expr, $judge:expr;)*) => {
        /// Every case, in the table's order.
        pub static CASES: &[Case] = &[$(Case { name: stringify!($name), fault: $fault, schedule: $schedule, judge: $judge }),*];
    };
}

cases! {
    pose_dropout, "pose dropout 50 ms", |_| scenario_fault(FaultKind::Dropout, 50.0, 0.0), judge_pose_outage;
    pose_stream_frozen, "frozen stream (same frame repeated) 50 ms", |_| scenario_fault(FaultKind::Freeze, 50.0, 0.0), judge_pose_outage;
    pose_capture_time_in_the_future, "capture time 5 ms in the future", |_| scenario_fault(FaultKind::Future, 50.0, 5.0), judge_pose_outage;
    pose_capture_time_going_backwards, "capture time 8 ms backwards", |_| scenario_fault(FaultKind::Backwards, 50.0, 8.0), judge_pose_outage;
    pose_frame_number_repeated, "frame number repeated", |_| scenario_fault(FaultKind::RepeatFrame, 50.0, 0.0), judge_pose_outage;
    pose_nan, "x = NaN", |_| scenario_fault(FaultKind::Nan, 50.0, 0.0), judge_pose_outage;
    pose_inf, "yaw = inf", |_| scenario_fault(FaultKind::Inf, 50.0, 0.0), judge_pose_outage;
    pose_position_jump, "position jump 1 m", |_| scenario_fault(FaultKind::Jump, 50.0, 1.0), judge_pose_outage;
    pose_yaw_jump, "yaw jump 2 rad", |_| scenario_fault(FaultKind::YawJump, 50.0, 2.0), judge_pose_outage;
    pose_not_tracked, "frames flagged not tracked", |_| scenario_fault(FaultKind::NotTracked, 50.0, 0.0), judge_pose_outage;
    pose_burst, "burst: 30 ms of frames at once", |_| scenario_fault(FaultKind::Burst, 30.0, 0.0), judge_pose_outage;
    pose_frames_reordered, "frames reordered (pairs swapped) 50 ms", |_| scenario_fault(FaultKind::Reorder, 50.0, 0.0), judge_reorder;
    pose_frame_numbers_reset, "frame numbers reset (same stream)", |_| scenario_fault(FaultKind::ResetFrames, 50.0, 0.0), judge_reset;
    pose_just_inside_the_deadline, "pose 1 us inside the deadline", |b| delay_fault(b, 1_000), judge_delay_kept;
    pose_just_past_the_deadline, "pose 1 us past the deadline", |b| delay_fault(b, -1_000), judge_delay_missed;
    wheel_feedback_stops, "wheel feedback stops 100 ms", |_| scenario_fault(FaultKind::FeedbackStop, 100.0, 0.0), judge_feedback;
    wheel_feedback_goes_stale, "wheel feedback stale 100 ms", |_| scenario_fault(FaultKind::FeedbackStale, 100.0, 0.0), judge_feedback;
    lying_commands, "commands with NaN torque / unknown mode", |_| vec![fault(Kind::Lie, 1000.0)], judge_lies;
    daemon_compute_overrun, "compute overrun (2 ms every 50th step)", |_| vec![SimFault { every: 50, ..fault(Kind::Compute, 1000.0).with_value(2000.0) }], judge_overrun;
    mocap_bridge_sigkill, "mocap-bridge SIGKILL", |_| vec![SimFault::new(Kind::Kill(Process::Bridge), FAULT_AT_NS, None)], judge_bridge_gone;
    mocap_bridge_sigkill_restarted, "mocap-bridge SIGKILL, then restarted", |_| vec![fault(Kind::Kill(Process::Bridge), 100.0)], judge_restart;
    mocap_bridge_sigstop_sigcont, "mocap-bridge SIGSTOP, SIGCONT after 300 ms", |_| vec![fault(Kind::Pause(Process::Bridge), 300.0)], judge_bridge_gone;
    mocap_bridge_sigterm, "mocap-bridge SIGTERM", |_| vec![SimFault::new(Kind::Terminate(Process::Bridge), FAULT_AT_NS, None)], judge_bridge_sigterm;
    daemon_sigkill, "daemon SIGKILL", |_| vec![SimFault::new(Kind::Kill(Process::Daemon), FAULT_AT_NS, None)], judge_daemon_gone;
    daemon_sigkill_restarted, "daemon SIGKILL, then restarted", |_| vec![fault(Kind::Kill(Process::Daemon), 200.0)], judge_daemon_gone;
    daemon_sigstop_sigcont, "daemon SIGSTOP, SIGCONT after 300 ms", |_| vec![fault(Kind::Pause(Process::Daemon), 300.0)], judge_daemon_gone;
    daemon_sigterm, "daemon SIGTERM", |_| vec![SimFault::new(Kind::Terminate(Process::Daemon), FAULT_AT_NS, None)], judge_daemon_sigterm;
    plant_sigkill, "plant-sim SIGKILL", |_| vec![SimFault::new(Kind::Kill(Process::Plant), FAULT_AT_NS, None)], judge_feedback;
    plant_sigkill_restarted, "plant-sim SIGKILL, then restarted", |_| vec![fault(Kind::Kill(Process::Plant), 200.0)], judge_feedback;
    plant_sigstop_sigcont, "plant-sim SIGSTOP, SIGCONT after 300 ms", |_| vec![fault(Kind::Pause(Process::Plant), 300.0)], judge_feedback;
    plant_sigterm, "plant-sim SIGTERM", |_| vec![SimFault::new(Kind::Terminate(Process::Plant), FAULT_AT_NS, None)], judge_feedback;
}

/// A row as the table prints it.
pub fn row_text(r: &Row) -> String {
    let ms = |ns: u64| format!("{:.6}", ns as f64 * 1e-6);
    let bound = r.bound.map_or("-".into(), |(b, from)| format!("{} (from the {from})", ms(b)));
    let sim = r.simulated_ns.map_or("-".into(), ms);
    format!("| {} | {bound} | {sim} | {} |", r.fault, r.outcome)
}

/// The table of every case, or the first case that failed.
pub fn table() -> Result<String, String> {
    let mut out = String::from("| fault | bound [ms] | simulated [ms] | outcome |\n|---|---|---|---|\n");
    for c in CASES {
        out.push_str(&row_text(&c.check()?));
        out.push('\n');
    }
    Ok(out)
}

const BEGIN: &str = "<!-- fault-table:begin -->";
const END: &str = "<!-- fault-table:end -->";

/// The document `doc` with its fault table (between its `<!-- fault-table:begin -->` and
/// `<!-- fault-table:end -->` lines) replaced by `table`.
pub fn with_table(doc: &str, table: &str) -> Result<String, String> {
    let (Some(a), Some(b)) = (doc.find(BEGIN), doc.find(END)) else {
        return Err(format!("no {BEGIN} ... {END} section"));
    };
    let note = "_Generated by `system-sim fault-table --write docs/faults.md` from the suite's \
                runs in virtual time; `system-sim/tests/virtual_time.rs` fails when this table \
                is not what the suite gives._";
    Ok(format!("{}{BEGIN}\n{note}\n\n{table}{}", &doc[..a], &doc[b..]))
}
