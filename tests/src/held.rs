//! What the machine, not the system, decided: a run or a fault window where the machine's own
//! stalls (a real-time stall probe beside the run saw them) held the daemon, so a test counts it
//! and does not judge it, and what a test does when the machine held every attempt.

use std::path::{Path, PathBuf};

use daemon::telemetry::{MissWindow, read_misses};
use ipc_types::messages::{StopReason, TorqueCommand};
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
    let woke = cmds.iter().find(|c| c.publish_time_ns > stale_at).map_or(u64::MAX, |c| c.publish_time_ns);
    let timed_out = misses.iter().rev().find(|m| m.detected_ns <= woke)?;
    let after: Vec<&TorqueCommand> = cmds
        .iter()
        .filter(|c| c.publish_time_ns >= timed_out.detected_ns && c.publish_time_ns < end_ns)
        .collect();
    let kept = after.iter().any(|c| c.publish_time_ns > stale_at)
        && after.iter().all(|c| c.stop_reason == StopReason::PoseTimeout as u8)
        && held_by_the_machine(timed_out, b, stalls);
    kept.then(|| **after.first().unwrap())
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

/// Attempts at a fault run: the last is judged whatever the machine did; if the machine held
/// the daemon through every fault window of each, the fault is [`inconclusive`].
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
    std::fs::write(unjudged_dir().join(slug), format!("{test}: {why}\n")).expect("naming an unjudged test");
}

/// A fault the machine never let the test judge: every attempt passed the test's checks that hold
/// whatever the machine did (never acting on a faulty pose, say), and in each the machine's
/// stalls, not the fault, decided when the daemon stopped. The test does not fail (a red CI for
/// the machine's pauses tests nothing), but its row says so, unmeasured, and it is named
/// ([`record_unjudged`]).
pub fn inconclusive(fault: &str, attempts: usize) {
    let why = format!("the machine held the daemon through every fault window in {attempts} attempts");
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
/// stall of the machine had stopped it first (a pose timeout, a compute overrun, or the recovery
/// after one, since its last acting command, with a stall seen by a real-time probe in between),
/// the attempt is the machine's (false); any other STOP there fails the test.
pub fn acting_at(cmds: &[TorqueCommand], stalls: &Report, t_ns: u64, test: &str) -> bool {
    let before: Vec<&TorqueCommand> = cmds.iter().filter(|c| c.publish_time_ns < t_ns).collect();
    let Some(last_acting) = before.iter().rposition(|c| is_acting(c)) else {
        panic!("{test}: the daemon never acted before the fault");
    };
    let stopped = &before[last_acting + 1..];
    if stopped.is_empty() {
        return true;
    }
    let timing = [StopReason::PoseTimeout, StopReason::ComputeOverrun, StopReason::Recovering];
    let from_ns = before[last_acting].publish_time_ns;
    assert!(
        stopped.iter().all(|c| timing.iter().any(|&r| c.stop_reason == r as u8))
            && stalls.fifo_applied
            && stalls.overlap_ns(from_ns, t_ns) > 0,
        "{test}: stopped when the fault came ({:?}), and no stall of the machine explains it",
        stopped.last()
    );
    println!("{test}: a stall of the machine had stopped the daemon when the fault came: run again");
    false
}

/// A supervised run parked (its `summary.json`), unless the machine held it so often that the run
/// tested the machine: its stalls explain [`HELD_MISSES`] or more missed pose deadlines, by a
/// probe at real-time priority, and none is unexplained. Each such miss stops the robot and
/// costs it a recovery and a new approach; in a fixed-length run that can use up the time it had
/// to park (seen: 41 misses, 16 STOPs, rho 8 cm at the end). Safety (clearance, unexplained
/// misses) is each test's own check and holds whatever the machine did.
pub fn assert_parked_unless_held(name: &str, summary: &serde_json::Value) {
    if summary["parked"] == true {
        return;
    }
    let explained = summary["deadline_misses_explained"].as_u64().unwrap_or(0);
    let held = summary["stall_probe"]["fifo_applied"] == true
        && summary["deadline_misses_unexplained"] == 0
        && explained >= HELD_MISSES as u64;
    assert!(
        held,
        "{name}: not parked (rho {} m), and the machine did not hold it ({explained} misses explained): {summary}",
        summary["final_rho_m"]
    );
    let why = format!(
        "not parked (rho {} m): the machine's stalls explain {explained} missed pose deadlines",
        summary["final_rho_m"]
    );
    record_unjudged(name, &why);
}

/// A run's plant (its `plant.json`) parked by the end, unless the machine held the daemon after
/// `after_ns` (a fault's end) so often that the rest of the run tested the machine: its stalls
/// explain [`HELD_MISSES`] or more of the pose deadlines missed after it, and every one of them.
pub fn assert_parked_after_unless_held(
    name: &str,
    dir: &Path,
    b: &Bounds,
    stalls: &Report,
    plant: &serde_json::Value,
    after_ns: u64,
) {
    if plant["final_rho_m"].as_f64().unwrap() < 0.05 {
        return;
    }
    let after: Vec<_> = read_misses(dir).unwrap().into_iter().filter(|m| m.since_ns > after_ns).collect();
    assert!(
        after.len() >= HELD_MISSES && after.iter().all(|m| held_by_the_machine(m, b, stalls)),
        "{name}: not parked, and the machine did not hold it: {after:?} {plant}"
    );
    let why =
        format!("not parked: {} pose deadlines missed after the fault, each in a machine stall", after.len());
    record_unjudged(name, &why);
}
