//! What the fault tests measure from the recorded messages, and the bounds they hold it to,
//! computed from the scenario's configured deadlines.

use std::path::Path;

use daemon::telemetry::{MissWindow, read_misses};
use ipc_types::messages::{ActuatorFeedback, CommandMode, PlantMode, PlantState, TorqueCommand};
use scenario::Scenario;
use stall_probe::Report;

pub use crate::held::*;
use crate::system::Recording;

/// The configured deadlines, in ns.
#[derive(Debug, Clone, Copy)]
pub struct Bounds {
    pub pose_deadline_ns: u64,
    pub frame_ns: u64,
    pub resume_after_valid_poses: u64,
    pub max_consecutive_rejections: u64,
    pub feedback_max_age_ns: u64,
    pub pose_max_age_ns: u64,
    /// How long a TRACK stays valid after its pose's capture: the `safe` mode's hold (a period
    /// plus `safe.hold_allowance_ms`), or `pose_max_age_ms` for the paper's modes.
    pub command_validity_ns: u64,
    pub compute_budget_ns: u64,
    pub watchdog_ns: u64,
    pub tick_ns: u64,
    /// Seconds of braking per unit of `max(|v|, |omega|)` with the larger wheel at the plant's
    /// brake torque: `(r / 2)(m + I / 2R) / tau_b` bounds `max|tau(v, omega)| / tau_b`.
    pub brake_s_per_speed: f64,
}

impl Bounds {
    pub fn of(s: &Scenario) -> Self {
        let ms = |v: f64| (v * 1e6) as u64;
        Self {
            pose_deadline_ns: ms(s.daemon.pose_deadline_ms),
            frame_ns: (1e9 / s.timing.control_rate_hz) as u64,
            resume_after_valid_poses: s.daemon.resume_after_valid_poses as u64,
            max_consecutive_rejections: s.daemon.max_consecutive_rejections as u64,
            feedback_max_age_ns: ms(s.daemon.feedback_max_age_ms),
            pose_max_age_ns: ms(s.daemon.pose_max_age_ms),
            command_validity_ns: match s.daemon.controller {
                scenario::ControllerKind::Safe => (s.safe.hold_s(s.timing.control_rate_hz) * 1e9) as u64,
                _ => ms(s.daemon.pose_max_age_ms),
            },
            compute_budget_ns: (s.daemon.compute_budget_us * 1e3) as u64,
            watchdog_ns: ms(s.plant.watchdog_timeout_ms),
            tick_ns: (1e9 / s.plant.rate_hz) as u64,
            brake_s_per_speed: 0.5
                * s.robot.wheel_radius_m
                * (s.robot.mass_kg + s.robot.inertia_kg_m2 / (2.0 * s.robot.axle_length_m))
                / s.plant.brake_torque_nm.min(s.actuator.torque_limit_nm),
        }
    }

    /// How long a STOP lasts after its cause ends, at most: the run of valid poses that ends it
    /// (and two frames of jitter), after the pose deadline that noticed it.
    pub fn recovery_ns(&self) -> u64 {
        (self.resume_after_valid_poses + 2) * self.frame_ns + self.pose_deadline_ns
    }

    /// Invalid or missing poses: the pose deadline or the run of rejections, whichever ends
    /// first, plus one frame, after the last good pose's capture.
    pub fn invalid_pose_stop_ns(&self) -> u64 {
        self.pose_deadline_ns.min(self.max_consecutive_rejections * self.frame_ns) + self.frame_ns
    }

    /// Stale wheel feedback: its maximum age plus one frame (the next pose finds it), after the
    /// last fresh feedback.
    pub fn feedback_stop_ns(&self) -> u64 {
        self.feedback_max_age_ns + self.frame_ns
    }

    /// The plant's watchdog: its timeout, checked at each tick, plus a tick of scheduling.
    pub fn watchdog_stop_ns(&self) -> u64 {
        self.watchdog_ns + 2 * self.tick_ns
    }

    /// The braking law (proportional deceleration, the larger wheel at the brake torque) stops
    /// from `speed = max(|v|, |omega|)` within `brake_s_per_speed * speed`, plus a tick for the
    /// last, plus 0.1 s for the detection and the threshold crossing.
    pub fn braking_ns(&self, speed: f64) -> u64 {
        ((self.brake_s_per_speed * speed + 0.1) * 1e9) as u64 + self.tick_ns
    }
}

/// A reaction from `from_ns` to `to_ns`, held to `bound_ns`: a reaction may be late by no more
/// than the machine stood still in between (a stall holds every process up by its length), plus
/// what the probe cannot see there ([`Report::blind_ns`], the rule the run summary's explanations
/// use too: a pause below its threshold, and a period before each stall it recorded).
/// Returns the reaction. On a run the machine stood still too much of ([`held_run`]) the
/// probe's stalls are no evidence: a reaction over its bound there is named, not judged
/// ([`record_unjudged`]), and the test's other checks still run.
pub fn check_reaction(what: &str, from_ns: u64, to_ns: u64, bound_ns: u64, stalls: &Report) -> u64 {
    let reaction = to_ns.saturating_sub(from_ns);
    if held_run(stalls) {
        if reaction > bound_ns {
            let why = format!(
                "{:.3} ms, over its bound of {:.3} ms, on a machine that stood still {:.0} % of the run",
                reaction as f64 * 1e-6,
                bound_ns as f64 * 1e-6,
                100.0 * stalls.stalled_fraction()
            );
            record_unjudged(what, &why);
        }
        return reaction;
    }
    let stalled = stalls.overlap_ns(from_ns, to_ns);
    let blind = stalls.blind_ns(from_ns, to_ns);
    let allowance = stalled + blind;
    let ms = |ns: u64| ns as f64 * 1e-6;
    assert!(
        reaction <= bound_ns + allowance,
        "{what}: {:.3} ms, bound {:.3} ms + {:.3} ms of machine stalls in between + {:.3} ms the probe cannot see",
        ms(reaction),
        ms(bound_ns),
        ms(stalled),
        ms(blind)
    );
    if reaction > bound_ns {
        // Only a probe above every thread of the system tells the machine's stalls from the
        // system's own delays: without it, no allowance.
        assert!(
            stalls.fifo_applied,
            "{what}: over its bound, and the stall probe did not run at real-time priority"
        );
        println!(
            "{what}: {:.3} ms, over the bound by less than the {:.3} ms the machine stalled (+ {:.3} ms unseen)",
            ms(reaction),
            ms(stalled),
            ms(blind)
        );
    }
    reaction
}

/// The deadlines the daemon in `dir` missed that no stall of the machine explains, outside the
/// windows `[from, to]` of `injected` (where the fault itself is the explanation).
pub fn unexplained_misses(
    dir: &Path,
    b: &Bounds,
    stalls: &Report,
    injected: &[(u64, u64)],
) -> Vec<MissWindow> {
    let misses = read_misses(dir).expect("reading the daemon's missed deadlines");
    // Every miss the daemon counted must be on record: a lost record would hide one.
    let counted = crate::system::report(dir, "daemon.json")["deadline_misses"].as_u64().unwrap();
    assert_eq!(misses.iter().map(|m| m.periods).sum::<u64>(), counted, "missed deadlines not all on record");
    misses
        .into_iter()
        .filter(|m| !injected.iter().any(|&(a, z)| m.since_ns < z && m.detected_ns > a))
        .filter(|m| !stalls.explains_gap(m.since_ns, m.detected_ns, b.frame_ns))
        .collect()
}

/// A frame the bridge's fault injector touched (`faults.csv`).
#[derive(Debug, Clone, PartialEq)]
pub struct Touched {
    pub frame: u64,
    pub kind: String,
    /// As published.
    pub capture_ns: u64,
    /// On the stream's schedule (before a time-shifting fault).
    pub scheduled_ns: u64,
    pub published: bool,
}

pub fn touched_frames(dir: &Path) -> Vec<Touched> {
    let Ok(mut r) = csv::Reader::from_path(dir.join("faults.csv")) else { return Vec::new() };
    r.records()
        .map(|row| {
            let row = row.expect("faults.csv row");
            Touched {
                frame: row[0].parse().unwrap(),
                kind: row[1].to_string(),
                capture_ns: row[2].parse().unwrap(),
                scheduled_ns: row[3].parse().unwrap(),
                published: &row[4] == "true",
            }
        })
        .collect()
}

pub fn is_acting(c: &TorqueCommand) -> bool {
    c.mode == CommandMode::Track as u8 || c.mode == CommandMode::Hold as u8
}

/// Commands in publish order.
pub fn commands(rec: &Recording) -> Vec<TorqueCommand> {
    let mut v: Vec<TorqueCommand> = rec.commands.iter().map(|(_, c)| *c).collect();
    v.sort_by_key(|c| c.publish_time_ns);
    v
}

pub fn first_stop_after(cmds: &[TorqueCommand], t_ns: u64) -> Option<TorqueCommand> {
    cmds.iter().find(|c| c.publish_time_ns > t_ns && c.mode == CommandMode::Stop as u8).copied()
}

/// The first STOP for `reason` after `t_ns`: the daemon may already have been stopped for
/// another reason (recovering from a stall of the machine) when the fault came.
pub fn first_stop_for(
    cmds: &[TorqueCommand],
    t_ns: u64,
    reason: ipc_types::messages::StopReason,
) -> Option<TorqueCommand> {
    cmds.iter()
        .find(|c| {
            c.publish_time_ns > t_ns && c.mode == CommandMode::Stop as u8 && c.stop_reason == reason as u8
        })
        .copied()
}

pub fn first_acting_after(cmds: &[TorqueCommand], t_ns: u64) -> Option<TorqueCommand> {
    cmds.iter().find(|c| c.publish_time_ns > t_ns && is_acting(c)).copied()
}

/// The last pose captured before `t_ns` that the daemon acted on.
pub fn last_acted_capture_before(cmds: &[TorqueCommand], t_ns: u64) -> Option<u64> {
    cmds.iter()
        .filter(|c| is_acting(c) && c.pose_capture_time_ns < t_ns)
        .map(|c| c.pose_capture_time_ns)
        .max()
}

/// Where the plant began to brake on its own after `after_ns` (its TRACK expired, or its
/// watchdog tripped), and, if it was the expiry, a check that it came within a tick of the last
/// TRACK's validity. A `safe` command is valid for its hold only, so it expires long before the
/// watchdog trips.
pub fn own_braking_start(rec: &Recording, after_ns: u64, b: &Bounds) -> u64 {
    let braking = first_feedback_in(rec, after_ns, &[PlantMode::Expired, PlantMode::Watchdog])
        .expect("the plant never braked on its own");
    if braking.plant_mode == PlantMode::Expired as u8 {
        let last_valid = rec
            .commands
            .iter()
            .map(|(_, c)| c)
            .filter(|c| c.mode == CommandMode::Track as u8)
            .map(|c| c.valid_until_ns)
            .max()
            .expect("no TRACK");
        check_reaction("expiry", last_valid, braking.time_ns, b.tick_ns, &rec.stalls);
    }
    braking.time_ns
}

/// Every entry of the plant into watchdog braking came after at least `watchdog_ns` without a
/// command it accepted (a machine pause only lengthens the silence: this holds whatever the
/// machine did). For runs without feedback faults, which stamp feedback with an old time.
pub fn assert_watchdog_never_early(rec: &Recording, watchdog_ns: u64) {
    let watchdog = PlantMode::Watchdog as u8;
    for w in rec.feedback.windows(2) {
        let (before, f) = (&w[0].1, &w[1].1);
        if before.plant_mode != watchdog && f.plant_mode == watchdog {
            assert!(
                f.time_ns.saturating_sub(f.last_command_receive_ns) >= watchdog_ns,
                "the watchdog tripped early: {f:?}"
            );
        }
    }
}

/// Where the plant began to brake after `after_ns`, on a STOP or on its own. After the pose
/// stream ends, a `safe` TRACK (valid for its hold) expires before the daemon's STOP comes, and
/// the robot brakes from there: its speed at the STOP may already be nearly 0.
pub fn braking_start(rec: &Recording, after_ns: u64) -> u64 {
    first_feedback_in(rec, after_ns, &[PlantMode::Brake, PlantMode::Expired, PlantMode::Watchdog])
        .expect("the plant never braked")
        .time_ns
}

/// The plant's first feedback after `after_ns` in one of `modes`.
fn first_feedback_in<'a>(
    rec: &'a Recording,
    after_ns: u64,
    modes: &[PlantMode],
) -> Option<&'a ActuatorFeedback> {
    rec.feedback
        .iter()
        .map(|(_, f)| f)
        .find(|f| f.time_ns > after_ns && modes.iter().any(|m| f.plant_mode == *m as u8))
}

/// Speed (max of |v|, |omega|) at the last truth sample before `t_ns`.
pub fn speed_at(rec: &Recording, t_ns: u64) -> f64 {
    rec.truth.iter().rev().find(|(_, t)| t.time_ns <= t_ns).map_or(0.0, |(_, t)| t.v.abs().max(t.omega.abs()))
}

/// After `from_ns`, the first instant from which the plant stays at rest (|v| and |omega| below
/// 1e-3 for the rest of the recording).
pub fn at_rest_from(rec: &Recording, from_ns: u64) -> Option<u64> {
    let moving = |t: &PlantState| t.v.abs() > 1e-3 || t.omega.abs() > 1e-3;
    let after: Vec<&PlantState> = rec.truth.iter().map(|(_, t)| t).filter(|t| t.time_ns >= from_ns).collect();
    match after.iter().rposition(|t| moving(t)) {
        None => after.first().map(|t| t.time_ns),
        Some(i) => after.get(i + 1).map(|t| t.time_ns),
    }
}

/// Where [`report`] leaves its rows: `robot-tool fault-table` renders them into docs/faults.md.
pub fn results_dir() -> std::path::PathBuf {
    crate::system::workspace().join("target/fault-results")
}

/// One stamp per run of the suite (its process): the table is made from the newest run's rows
/// only, so a test that failed cannot leave an older passing row standing.
fn run_stamp() -> u64 {
    static STAMP: std::sync::OnceLock<u64> = std::sync::OnceLock::new();
    *STAMP.get_or_init(|| {
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs())
    })
}

/// One line of a fault table, printed (`FAULT-RESULT ...`): the bound and the worst of the
/// measured reactions over the repeats.
pub fn result_row(fault: &str, bound_ns: Option<u64>, measured_ns: &[u64], outcome: &str) -> String {
    let ms = |ns: u64| format!("{:.3}", ns as f64 * 1e-6);
    let worst = measured_ns.iter().max().map_or("-".into(), |&w| ms(w));
    let row = format!(
        "| {fault} | {} | {worst} | {} | {outcome} |",
        bound_ns.map_or("-".into(), ms),
        measured_ns.len()
    );
    println!("FAULT-RESULT {row}");
    row
}

/// [`result_row`], also written as a row file for `robot-tool fault-table`.
pub fn report(fault: &str, bound_ns: Option<u64>, measured_ns: &[u64], outcome: &str) {
    let row = result_row(fault, bound_ns, measured_ns, outcome);
    let slug: String = fault.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '-' }).collect();
    let dir = results_dir();
    std::fs::create_dir_all(&dir).expect("creating the fault results directory");
    std::fs::write(dir.join(format!("{slug}.row")), format!("{}\t{row}\n", run_stamp()))
        .expect("writing a fault result");
}
