//! The fault suite in virtual time: every fault of `docs/faults.md`, one at a time on the
//! experiment scenario while the robot is driven, each reaction measured on the messages and
//! held to its bound from [`Bounds`] with no slack. Every run also passes every invariant of
//! [`crate::check`]. The table in `docs/faults.md` is this catalogue's output
//! (`system-sim fault-table`), and a test holds the document to it.

use scenario::{FaultKind, Scenario};

use crate::bounds::Bounds;
use crate::check;
use crate::config::SimConfig;
use crate::kernel;
use crate::schedule::{Kind, Process, SimFault};
use crate::trace::Trace;

mod drive;
mod judges;
mod measure;

use drive::judge_actuator_gone;
use judges::{
    delay_fault, fault, judge_bridge_gone, judge_bridge_sigterm, judge_daemon_gone, judge_daemon_sigterm,
    judge_delay_kept, judge_delay_missed, judge_feedback, judge_lies, judge_overrun, judge_pose_outage,
    judge_reorder, judge_reset, judge_restart, scenario_fault,
};

/// At rest: slower than this [m/s, rad/s] (the sampled brake ends at zero to rounding).
const AT_REST: f64 = 1e-9;

/// When the faults begin [ns after the run's start]: the robot is driven by then.
pub const FAULT_AT_NS: u64 = 2_000_000_000;
/// A SIGTERM lands this long after [`FAULT_AT_NS`]: just after the daemon took the pose of that
/// instant, so that its next wake-up is the next pose's, a frame later (the worst case of
/// [`crate::bounds::Bounds::terminated_ns`]), and the bridge's next frame is as far as it gets.
pub const SIGTERM_AT_NS: u64 = FAULT_AT_NS + 100_000;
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

/// The experiment with its wheels behind an ODrive, as the cases of the actuator run it.
pub fn odrive_scenario() -> Scenario {
    Scenario::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/odrive-emulated.toml"))
        .expect("the ODrive scenario loads")
}

impl Case {
    pub fn run(&self) -> Run {
        let cfg = SimConfig { duration_ns: DURATION_NS, ..SimConfig::default() };
        // A case whose schedule names the actuator runs with an ODrive (the bounds the schedule
        // is made from are the same: the ODrive scenario is the experiment's).
        let faults = (self.schedule)(&Bounds::of(&scenario(), &cfg));
        let actuator = faults
            .iter()
            .any(|f| matches!(f.kind, Kind::Pause(Process::Actuator) | Kind::Kill(Process::Actuator)));
        let scenario = if actuator { odrive_scenario() } else { scenario() };
        let b = Bounds::of(&scenario, &cfg);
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
    mocap_bridge_sigterm, "mocap-bridge SIGTERM", |_| vec![SimFault::new(Kind::Terminate(Process::Bridge), SIGTERM_AT_NS, None)], judge_bridge_sigterm;
    daemon_sigkill, "daemon SIGKILL", |_| vec![SimFault::new(Kind::Kill(Process::Daemon), FAULT_AT_NS, None)], judge_daemon_gone;
    daemon_sigkill_restarted, "daemon SIGKILL, then restarted", |_| vec![fault(Kind::Kill(Process::Daemon), 200.0)], judge_daemon_gone;
    daemon_sigstop_sigcont, "daemon SIGSTOP, SIGCONT after 300 ms", |_| vec![fault(Kind::Pause(Process::Daemon), 300.0)], judge_daemon_gone;
    daemon_sigterm, "daemon SIGTERM", |_| vec![SimFault::new(Kind::Terminate(Process::Daemon), SIGTERM_AT_NS, None)], judge_daemon_sigterm;
    plant_sigkill, "plant-sim SIGKILL", |_| vec![SimFault::new(Kind::Kill(Process::Plant), FAULT_AT_NS, None)], judge_feedback;
    plant_sigkill_restarted, "plant-sim SIGKILL, then restarted", |_| vec![fault(Kind::Kill(Process::Plant), 200.0)], judge_feedback;
    plant_sigstop_sigcont, "plant-sim SIGSTOP, SIGCONT after 300 ms", |_| vec![fault(Kind::Pause(Process::Plant), 300.0)], judge_feedback;
    plant_sigterm, "plant-sim SIGTERM", |_| vec![SimFault::new(Kind::Terminate(Process::Plant), SIGTERM_AT_NS, None)], judge_feedback;
    actuator_sigkill, "actuator SIGKILL (ODrive)", |_| vec![SimFault::new(Kind::Kill(Process::Actuator), FAULT_AT_NS, None)], judge_actuator_gone;
    actuator_sigkill_restarted, "actuator SIGKILL, then restarted (ODrive)", |_| vec![fault(Kind::Kill(Process::Actuator), 200.0)], judge_actuator_gone;
    actuator_sigstop_sigcont, "actuator SIGSTOP, SIGCONT after 300 ms (ODrive)", |_| vec![fault(Kind::Pause(Process::Actuator), 300.0)], judge_actuator_gone;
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
