//! What the machine, not the system, decided: a run or a fault window where the machine's own
//! stalls (a real-time stall probe beside the run saw them) held the daemon, so a test counts it
//! and does not judge it, and what a test does when the machine held every attempt.

use std::io::Write;
use std::path::{Path, PathBuf};

use daemon::telemetry::{MissWindow, read_misses};
use ipc_types::messages::{StopReason, TorqueCommand};
use scenario::Scenario;
use stall_probe::Report;

use crate::faults::{Bounds, is_acting, report};

/// How many pose deadlines the daemon in `dir` missed that a stall of the machine explains: a
/// run where the machine held the system this often tested the machine, not the system
/// ([`HELD_MISSES`]).
pub fn held_misses(dir: &Path, b: &Bounds, stalls: &Report) -> usize {
    let misses = read_misses(dir).expect("reading the daemon's missed deadlines");
    misses.iter().filter(|m| held_by_the_machine(m, b, stalls)).count()
}

/// Whether a stall of the machine explains a missed pose deadline, by a probe at real-time
/// priority only: only a probe above every thread of the system tells the machine's stalls from
/// the system's own delays (a daemon hogging a CPU would delay a probe below it).
pub fn held_by_the_machine(m: &MissWindow, b: &Bounds, stalls: &Report) -> bool {
    stalls.fifo_applied && stalls.explains_gap(m.since_ns, m.detected_ns, b.frame_ns)
}

/// Whether the machine kept the daemon stopped through all of `[from_ns, to_ns]` (a single
/// instant if they are equal): every instant lies in a pose deadline miss that a stall explains
/// (a probe at real-time priority only), from the last pose it took to a recovery's length after
/// it noticed, since the STOP such a miss causes lasts that long. Where it did, the machine, not
/// the fault, decided what the daemon did.
pub fn held_through(misses: &[MissWindow], b: &Bounds, stalls: &Report, from_ns: u64, to_ns: u64) -> bool {
    let recovery_ns = b.recovery_ns();
    let mut held: Vec<(u64, u64)> = misses
        .iter()
        .filter(|m| held_by_the_machine(m, b, stalls))
        .map(|m| (m.since_ns, m.detected_ns + recovery_ns))
        .collect();
    held.sort_unstable();
    // Sweep: how far from `from_ns` the held stretches reach without a gap.
    let mut reached = None;
    for (since, until) in held {
        let cursor = reached.unwrap_or(from_ns);
        if since > cursor {
            break;
        }
        if until > cursor {
            reached = Some(until);
        }
    }
    reached.is_some_and(|r| r > to_ns)
}

/// Whether the machine kept a daemon that never acted before `until_ns` from doing so: it could
/// act a recovery after its first pose, and the machine held it from then on ([`held_through`]).
pub fn held_before(
    cmds: &[TorqueCommand],
    misses: &[MissWindow],
    b: &Bounds,
    stalls: &Report,
    until_ns: u64,
) -> bool {
    let first_pose = cmds.iter().find(|c| c.pose_frame != 0).map_or(0, |c| c.publish_time_ns);
    let from = first_pose + b.recovery_ns();
    from >= until_ns || held_through(misses, b, stalls, from, until_ns)
}

/// Whether the machine kept a daemon that never acted again after `from_ns` from doing so: it
/// could act a recovery later, and the machine held it from then to its last command
/// ([`held_through`]).
pub fn held_after(
    cmds: &[TorqueCommand],
    misses: &[MissWindow],
    b: &Bounds,
    stalls: &Report,
    from_ns: u64,
) -> bool {
    let end = cmds.last().map_or(0, |c| c.publish_time_ns);
    held_through(misses, b, stalls, (from_ns + b.recovery_ns()).min(end), end)
}

/// A feedback fault from the last fresh feedback (`fresh_ns`) to `end_ns`, met without a
/// feedback-stale STOP: a STOP keeps its first cause (daemon `enter_stop`), and with stale
/// feedback a valid pose only restarts its recovery, while with fresh feedback it turns the STOP
/// into Recovering. So the daemon must have been in a pose timeout the machine explains, noticed
/// by its first wake-up once the feedback went stale, and every command from it to the fault's
/// end kept it. That timeout's first STOP, if so.
pub fn kept_by_a_held_pose_timeout(
    cmds: &[TorqueCommand],
    misses: &[MissWindow],
    b: &Bounds,
    stalls: &Report,
    fresh_ns: u64,
    end_ns: u64,
) -> Option<TorqueCommand> {
    let stale_at = fresh_ns + b.feedback_max_age_ns;
    let woke = cmds.iter().position(|c| c.publish_time_ns > stale_at)?;
    // The stretch of pose-timeout STOPs the daemon's first wake-up after the staleness was in,
    // from its first command, and the miss that began it.
    let first = cmds[..=woke]
        .iter()
        .rposition(|c| c.stop_reason != StopReason::PoseTimeout as u8)
        .map_or(0, |i| i + 1);
    let began = cmds.get(first).filter(|_| first <= woke)?;
    let timed_out = misses.iter().rev().find(|m| m.detected_ns <= began.publish_time_ns)?;
    let kept = cmds[first..]
        .iter()
        .take_while(|c| c.publish_time_ns < end_ns)
        .all(|c| c.stop_reason == StopReason::PoseTimeout as u8)
        && held_by_the_machine(timed_out, b, stalls);
    kept.then_some(*began)
}

/// For a result row: how many fault windows the machine held the daemon through, if any.
pub fn held_note(held_windows: usize) -> String {
    match held_windows {
        0 => String::new(),
        n => format!(" ({n} window(s) held by the machine, not judged)"),
    }
}

/// Deadline misses explained by the machine's stalls from which a fault run is repeated: a
/// quiet run has none to a few, and a machine that held the daemon 99 times in 4 s (seen in
/// CI) kept it from ever tracking, so a fault had nothing to interrupt.
pub const HELD_MISSES: usize = 10;

/// The share of a run the machine may stand still (the stall probe's union over CPUs) for the
/// run to be judged on what needs the probe's explanations: a miss or late frame "explained",
/// a reaction held to its bound plus the stalls inside it, a robot parked in a fixed time.
/// Measured here (2026-12-21) in runs where the machine stood still 35 % to 80 % of the time
/// (quiet: under 1 %): the bridge and the VRPN server woke up to 7.9 ms late while the probe,
/// above them on both CPUs, saw nothing, in 3 of 4 runs of the main job. There the probe's
/// explanations are not evidence either way. At 3.8 % a 10.6 ms late frame was short of its
/// explanation by 0.08 ms.
pub const HELD_FRACTION: f64 = 0.02;

/// Whether the probe (at real-time priority) saw the machine stand still for [`HELD_FRACTION`]
/// or more of the run: then the run is not judged on the probe's explanations, only on what
/// holds whatever the machine did, and is run again ([`first_judged`]).
pub fn held_run(stalls: &Report) -> bool {
    stalls.fifo_applied && stalls.stalled_fraction() >= HELD_FRACTION
}

/// [`held_run`], with a line saying so; true if the run is judged.
pub fn judged(test: &str, stalls: &Report) -> bool {
    let held = held_run(stalls);
    if held {
        println!(
            "{test}: the machine stood still {:.0} % of the run: not judged on its stalls, run again",
            100.0 * stalls.stalled_fraction()
        );
    }
    !held
}

/// Attempts at a run: one the machine held ([`held_run`], [`HELD_MISSES`], every fault window
/// held) is run again; if it held each, the test is not judged ([`inconclusive`],
/// [`first_judged`]).
pub const RUN_ATTEMPTS: usize = 4;

/// What a result row's outcome starts with when the machine held the daemon through every fault
/// window of every attempt.
pub const INCONCLUSIVE: &str = "INCONCLUSIVE";

/// Where a test names what the machine kept it from judging, a file per test: `.ci/run` lists
/// them after the tests, so a green run that judged less says so.
pub fn unjudged_dir() -> PathBuf {
    crate::system::workspace().join("target/unjudged")
}

/// Names `why` the machine kept `test` from judging what it checks ([`unjudged_dir`]).
pub fn record_unjudged(test: &str, why: &str) {
    println!("{test}: NOT JUDGED: {why}");
    let slug: String = test.chars().map(|c| if c.is_ascii_alphanumeric() { c } else { '-' }).collect();
    std::fs::create_dir_all(unjudged_dir()).expect("creating the unjudged-tests directory");
    // Appended: several checks of one name (a reaction's, say) may each be named.
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(unjudged_dir().join(slug))
        .expect("naming an unjudged test");
    writeln!(file, "{test}: {why}").expect("naming an unjudged test");
}

/// A fault the machine never let the test judge: every attempt passed the test's checks that hold
/// whatever the machine did (never acting on a faulty pose, say), and in each the machine's
/// stalls, not the fault, decided when the daemon stopped. The test does not fail (a red CI for
/// the machine's pauses tests nothing), but its row says so, unmeasured, and it is named
/// ([`record_unjudged`]).
pub fn inconclusive(fault: &str, attempts: usize) {
    let why = format!(
        "the machine held the daemon in each of {attempts} attempts (through every fault window, {HELD_MISSES} or more missed deadlines, or standing still {:.0} % of the run or more)",
        100.0 * HELD_FRACTION
    );
    record_unjudged(fault, &why);
    report(fault, None, &[], &format!("{INCONCLUSIVE}: {why}; not judged"));
}

/// `attempt` (given its number, from 1) until it returns Some, at most [`RUN_ATTEMPTS`] times: None
/// means the machine decided that attempt. None if it decided every one, and the test is named
/// ([`record_unjudged`]).
pub fn first_judged<T>(test: &str, mut attempt: impl FnMut(usize) -> Option<T>) -> Option<T> {
    let judged = (1..=RUN_ATTEMPTS).find_map(&mut attempt);
    if judged.is_none() {
        record_unjudged(test, &format!("the machine decided each of {RUN_ATTEMPTS} attempts"));
    }
    judged
}

/// Whether the daemon was acting at `t_ns`, so what a test did then is what stopped it. If a
/// stall of the machine had stopped it first, the attempt is the machine's (false): every cause of
/// the STOPs since its last acting command (each one that is not a recovery) is one a pause makes,
/// and the probe saw the machine stand still for it ([`explained_stop`]). Any other STOP there
/// fails the test.
pub fn acting_at(cmds: &[TorqueCommand], b: &Bounds, stalls: &Report, t_ns: u64, test: &str) -> bool {
    let before: Vec<&TorqueCommand> = cmds.iter().filter(|c| c.publish_time_ns < t_ns).collect();
    let Some(last_acting) = before.iter().rposition(|c| is_acting(c)) else {
        panic!("{test}: the daemon never acted before the fault");
    };
    let stopped = &before[last_acting + 1..];
    let Some(first) = stopped.first() else {
        return true;
    };
    // Each new cause in the stretch, the first included: a recovery may be cut short by another
    // pause.
    let mut causes = stopped.iter().enumerate().filter(|&(i, c)| {
        c.stop_reason != StopReason::Recovering as u8
            && (i == 0 || stopped[i - 1].stop_reason != c.stop_reason)
    });
    assert!(
        causes.clone().count() > 0 && causes.all(|(_, c)| explained_stop(c, b, stalls)),
        "{test}: stopped when the fault came ({first:?}, then {:?}), and no stall of the machine explains it",
        stopped.last()
    );
    println!("{test}: a stall of the machine had stopped the daemon when the fault came: run again");
    false
}

/// Whether a stall seen by a real-time probe explains a STOP: its cause is a silence a pause of
/// the machine makes (no pose for the pose deadline, no feedback for its maximum age, poses that
/// aged past their maximum in the queue: the stalls explain that silence before it), or a step
/// over its budget (the stalls explain the step's lateness).
pub fn explained_stop(stop: &TorqueCommand, b: &Bounds, stalls: &Report) -> bool {
    let at = stop.publish_time_ns;
    let silence = |ns: u64| stalls.explains_gap(at.saturating_sub(ns), at, b.frame_ns);
    stalls.fifo_applied
        && match StopReason::from_u8(stop.stop_reason) {
            Some(StopReason::PoseTimeout) => silence(b.pose_deadline_ns),
            Some(StopReason::FeedbackStale) => silence(b.feedback_max_age_ns),
            // Poses refused for their age only: they waited that long in the queue.
            Some(StopReason::TooManyRejections) => silence(b.pose_max_age_ns),
            Some(StopReason::ComputeOverrun) => {
                stalls.explains_late_wakeup(stop.pose_receive_time_ns + b.compute_budget_ns, at)
            }
            _ => false,
        }
}

/// Whether the robot parked by the end of a run (`final_rho_m` from `plant.json` or
/// `summary.json`). If not, the run is the machine's where it stood still too much of it
/// ([`judged`]); otherwise the machine must have held the daemon after `after_ns` (a fault's
/// end, or 0) so often that the rest of the run tested the machine: a stall (real-time probe)
/// explains [`HELD_MISSES`] or more of the pose deadline misses after it (windows, not
/// periods: one long pause is one miss), and every one of them. Then the attempt is the
/// machine's (false), to be run again ([`first_judged`]); otherwise the test fails. Each such
/// miss stops the robot and costs it a recovery and a new approach; in a fixed-length run that
/// can use up the time it had to park (seen: 41 misses, 16 STOPs, rho 8 cm at the end).
pub fn parked_unless_held(
    name: &str,
    dir: &Path,
    b: &Bounds,
    stalls: &Report,
    final_rho_m: f64,
    after_ns: u64,
) -> bool {
    if final_rho_m < 0.05 {
        return true;
    }
    if !judged(name, stalls) {
        return false;
    }
    let after: Vec<_> = read_misses(dir).unwrap().into_iter().filter(|m| m.since_ns > after_ns).collect();
    let held = after.iter().filter(|m| held_by_the_machine(m, b, stalls)).count();
    assert!(
        held >= HELD_MISSES && held == after.len(),
        "{name}: not parked (rho {final_rho_m:.3} m), and the machine did not hold it: {held} of {} misses after the fault explained",
        after.len()
    );
    println!(
        "{name}: not parked (rho {final_rho_m:.3} m), the machine held the daemon {held} times: run again"
    );
    false
}

/// [`parked_unless_held`] for a supervised run: its run directory, the scenario it ran and its
/// `summary.json`.
pub fn run_parked_unless_held(name: &str, run_dir: &Path, s: &Scenario, summary: &serde_json::Value) -> bool {
    let rho = summary["final_rho_m"].as_f64().unwrap_or(f64::INFINITY);
    parked_unless_held(name, run_dir, &Bounds::of(s), &run_stalls(run_dir), rho, 0)
}

/// The stall probe's report of a supervised run.
pub fn run_stalls(run_dir: &Path) -> Report {
    Report::read(&run_dir.join(stall_probe::REPORT_FILE)).expect("the run's stall report")
}

/// A supervised run's missed deadlines, refused poses and late frames (its `summary.json`) are
/// each explained by a stall, on a run the probe's explanations can judge ([`judged`]). False
/// (the run not judged, to be run again) on one they cannot, or where every unexplained late
/// frame or miss began within [`STALL_TAIL_NS`] of the end of a recorded stall: the probe's
/// blind spot measured here, a thread woken 2 to 4 ms after a stall had ended while the probe
/// ran on time (seen in 10 of 14 unexplained wake-ups, at 0.4 % standing still too). One that
/// no stall came near fails the test.
pub fn explained_run(test: &str, run_dir: &Path, s: &Scenario, summary: &serde_json::Value) -> bool {
    let stalls = run_stalls(run_dir);
    if !judged(test, &stalls) {
        return false;
    }
    assert_eq!(summary["rejected_poses_unexplained"], 0, "{test}: rejected_poses_unexplained: {summary}");
    let unexplained = ["deadline_misses_unexplained", "frames_skipped_late_unexplained"];
    if unexplained.iter().all(|k| summary[*k] == 0) {
        return true;
    }
    // Where each began: a miss from its last pose, a late wake-up from when it was due.
    let mut begins: Vec<u64> = read_misses(run_dir)
        .unwrap()
        .iter()
        .filter(|m| !stalls.explains_gap(m.since_ns, m.detected_ns, Bounds::of(s).frame_ns))
        .map(|m| m.since_ns)
        .collect();
    let mocap = crate::system::report(run_dir, "mocap.json");
    let paced = if summary["mocap_source"] == "vrpn" {
        crate::system::report(run_dir, "vrpn-sim-server.json")["pacing"].clone()
    } else {
        mocap
    };
    for w in paced["late_wakeups"].as_array().into_iter().flatten() {
        let (due, woke) = (w["due_ns"].as_u64().unwrap(), w["woke_ns"].as_u64().unwrap());
        if !stalls.explains_late_wakeup(due, woke) {
            begins.push(due);
        }
    }
    assert!(
        !begins.is_empty() && begins.iter().all(|&t| just_after_a_stall(&stalls, t)),
        "{test}: misses or late frames no stall explains or came near ({begins:?}): {summary}"
    );
    println!("{test}: {} unexplained, each just after a recorded stall: run again", begins.len());
    false
}

/// How long after a recorded stall a thread may still be held without the probe seeing it
/// ([`explained_run`]).
pub const STALL_TAIL_NS: u64 = 5_000_000;

/// Whether `t_ns` lies inside a recorded stall or within [`STALL_TAIL_NS`] after its end.
pub fn just_after_a_stall(stalls: &Report, t_ns: u64) -> bool {
    stalls.stalls.iter().any(|s| s.from_ns <= t_ns && t_ns <= s.to_ns + STALL_TAIL_NS)
}

/// A test that waited in vain for the robot to be driven: only a machine that stood still too
/// much of the run ([`held_run`]) excuses it (the attempt is then run again).
pub fn not_driven(test: &str, stalls: &Report) {
    assert!(
        held_run(stalls),
        "{test}: the robot was never driven, and the machine stood still only {:.1} % of the run",
        100.0 * stalls.stalled_fraction()
    );
    println!(
        "{test}: never driven, the machine stood still {:.0} % of the run: run again",
        100.0 * stalls.stalled_fraction()
    );
}
