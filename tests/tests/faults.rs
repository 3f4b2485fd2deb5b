//! The fault-injection suite: every failure of every process and stream, injected into the real
//! three processes running closed loop, must end in a safe stop within its bound (computed from
//! the configured deadlines), never act on an invalid pose, and recover only after the
//! configured run of valid poses. Timing-sensitive faults are repeated; each test prints a
//! `FAULT-RESULT` line with its bound and the worst measured reaction (docs/faults.md).

use std::collections::HashMap;
use std::time::{Duration, Instant};

use daemon::telemetry::{read_misses, read_rejections};
use ipc_types::clock::monotonic_ns;
use ipc_types::messages::{ActuatorFeedback, CommandMode, Message, PlantMode, StopReason, TorqueCommand};
use ipc_types::nodes;
use ipc_types::services::Ipc;
use scenario::Scenario;
use tests::faults::*;
use tests::system::{Harness, Recording, System, bins, report as read_report, serial, supervisor, workspace};

const REPEATS: u32 = 3;

/// A run with a fault schedule, recorded.
struct Run {
    _h: Harness,
    s: Scenario,
    b: Bounds,
    rec: Recording,
    cmds: Vec<TorqueCommand>,
    touched: Vec<Touched>,
    daemon: serde_json::Value,
}

/// A run with a fault schedule, repeated (at most [`RUN_ATTEMPTS`] times) while the machine's own
/// stalls made the daemon miss [`HELD_MISSES`] pose deadlines or more (misses no stall explains
/// never cause a repeat), or while it held the daemon through every fault window (`judge`
/// returns None), or while it stood still for [`HELD_FRACTION`] of the run or more (where the
/// probe's explanations are no evidence). `always` holds whatever the machine did (never acting
/// on a faulty pose, say): every attempt must pass it, a repeated one too. `judge` is the test's
/// own checks, with what they measured; it fails the test on anything the machine does not
/// explain. None when every attempt was held: the result row says the fault went unjudged
/// ([`inconclusive`]).
fn run_with<R>(
    name: &str,
    faults: &str,
    seconds: f64,
    daemon_args: &[&str],
    always: impl Fn(&Run),
    judge: impl Fn(&Run) -> Option<R>,
) -> Option<(Run, R)> {
    for _ in 0..RUN_ATTEMPTS {
        let run = run_once(name, faults, seconds, daemon_args);
        always(&run);
        if !judged(name, &run.rec.stalls) {
            continue;
        }
        let held = held_misses(&run._h.dir, &run.b, &run.rec.stalls);
        if held >= HELD_MISSES {
            println!("{name}: the machine's stalls made the daemon miss {held} pose deadlines: run again");
            continue;
        }
        match judge(&run) {
            Some(measured) => return Some((run, measured)),
            None => println!("{name}: the machine held the daemon through every fault window"),
        }
    }
    inconclusive(name, RUN_ATTEMPTS);
    None
}

fn run_once(name: &str, faults: &str, seconds: f64, daemon_args: &[&str]) -> Run {
    let h = Harness::new(name);
    let path = h.scenario_with(faults);
    let s = Scenario::load(&path).unwrap();
    let rec = h.record();
    let sys = h.start_system_with(&path, &[], daemon_args, &[]);
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let rec = rec.finish();
    let statuses = sys.stop();
    // Beside the processes' reports, for a run directory kept by a failure.
    rec.stalls.write(&h.dir.join(stall_probe::REPORT_FILE)).expect("writing the stall report");
    assert!(
        statuses.iter().all(|s| s.success()),
        "{name}: a process failed {statuses:?}\n{}",
        h.log("daemon")
    );
    let cmds = commands(&rec);
    let touched = touched_frames(&h.dir);
    let daemon = read_report(&h.dir, "daemon.json");
    Run { b: Bounds::of(&s), s, rec, cmds, touched, daemon, _h: h }
}

/// `kind` three times, one second apart, from 0.8 s after the bridge started.
fn repeated(kind: &str, duration_ms: f64, extra: &str) -> String {
    format!(
        "[[faults]]\nkind = \"{kind}\"\nat_s = 0.8\nduration_ms = {duration_ms}\ncount = {REPEATS}\nrepeat_every_s = 1.0\n{extra}"
    )
}

/// Acting commands (TRACK/HOLD) computed from a pose the fault touched. With `original_allowed`
/// (a frozen stream repeats a real frame), the original's one command is not counted.
fn acted_on_touched(run: &Run, original_allowed: bool) -> usize {
    let mut per_key: HashMap<(u64, u64), usize> = HashMap::new();
    for c in run.cmds.iter().filter(|c| is_acting(c)) {
        *per_key.entry((c.pose_frame, c.pose_capture_time_ns)).or_default() += 1;
    }
    let mut keys: Vec<(u64, u64)> =
        run.touched.iter().filter(|t| t.published).map(|t| (t.frame, t.capture_ns)).collect();
    keys.sort_unstable();
    keys.dedup();
    keys.iter().map(|k| per_key.get(k).copied().unwrap_or(0).saturating_sub(original_allowed as usize)).sum()
}

/// Acting again (`resumed`) only after the configured run of valid poses: the recovering STOPs
/// that answered poses right before it, since the last STOP of any other cause (a rejected pose
/// restarts the run without a command, so the run may be longer, never shorter).
fn check_recovery(run: &Run, name: &str, resumed: &TorqueCommand) {
    let recovering = run
        .cmds
        .iter()
        .rev()
        .skip_while(|c| c.publish_time_ns >= resumed.publish_time_ns)
        .take_while(|c| c.mode == CommandMode::Stop as u8 && c.stop_reason == StopReason::Recovering as u8)
        .filter(|c| c.pose_frame != 0)
        .count() as u64;
    assert!(
        recovering + 1 >= run.b.resume_after_valid_poses,
        "{name}: resumed after {} valid poses, needs {}",
        recovering + 1,
        run.b.resume_after_valid_poses
    );
}

/// Per window: STOP within the bound after the last good pose, and acting again only after the
/// configured run of valid poses, counted as the STOP (recovering) commands the daemon answered
/// valid poses with; when every touched frame was invalid (`touched_invalid`), also counted in
/// frame numbers past the last touched frame. A window the machine held the daemon through (it
/// never tracked before the fault, or never resumed after it, and the machine kept it stopped
/// all the while it should have: [`held_through`]) is counted, not judged. Returns the
/// reactions and that count, or None if the machine held every window.
fn check_stops_and_recovery(run: &Run, name: &str, touched_invalid: bool) -> Option<(Vec<u64>, usize)> {
    let wins = touched_windows(run, name);
    let misses = read_misses(&run._h.dir).unwrap();
    let mut reactions = Vec::new();
    let mut held_windows = 0;
    for w in &wins {
        let first = w.first().unwrap();
        let Some(last_good) = last_acted_capture_before(&run.cmds, first.scheduled_ns) else {
            let held = held_before(&run.cmds, &misses, &run.b, &run.rec.stalls, first.scheduled_ns);
            assert!(held, "{name}: no good pose before the fault");
            held_windows += 1;
            continue;
        };
        let stop = first_stop_after(&run.cmds, last_good).expect("no STOP after the fault");
        if stop.publish_time_ns < first.scheduled_ns
            && !acting_at(&run.cmds, &run.b, &run.rec.stalls, first.scheduled_ns, name)
        {
            // Already stopped by a stall of the machine when the fault came: there is no
            // reaction to the fault to measure here.
            held_windows += 1;
            continue;
        }
        let reaction = check_reaction(
            &format!("{name}: STOP after the last good pose"),
            last_good,
            stop.publish_time_ns,
            run.b.invalid_pose_stop_ns(),
            &run.rec.stalls,
        );
        reactions.push(reaction);
        let Some(resumed) = first_acting_after(&run.cmds, stop.publish_time_ns) else {
            // It would have resumed a recovery after the fault's last frame, unless held to the end.
            let last = w.last().unwrap().scheduled_ns;
            let held = held_after(&run.cmds, &misses, &run.b, &run.rec.stalls, last);
            assert!(held, "{name}: never resumed after the fault");
            held_windows += 1;
            continue;
        };
        check_recovery(run, name, &resumed);
        if touched_invalid {
            let last_touched = w.iter().map(|t| t.frame).max().unwrap();
            let clean_run = resumed.pose_frame.checked_sub(last_touched).unwrap_or_else(|| {
                panic!(
                    "{name}: resumed on frame {}, before the fault's last {last_touched}",
                    resumed.pose_frame
                )
            });
            assert!(
                clean_run >= run.b.resume_after_valid_poses,
                "{name}: resumed after {clean_run} clean frames, needs {}",
                run.b.resume_after_valid_poses
            );
        }
    }
    (held_windows < wins.len()).then_some((reactions, held_windows))
}

/// The touched frames of each scheduled fault window. A window may go untouched only when the
/// machine stood still through it (the bridge, woken late, skipped its frames).
fn touched_windows(run: &Run, name: &str) -> Vec<Vec<Touched>> {
    let mocap = read_report(&run._h.dir, "mocap.json");
    let scheduled: Vec<(u64, u64)> = serde_json::from_value(mocap["fault_windows_ns"].clone()).unwrap();
    assert_eq!(scheduled.len(), REPEATS as usize, "{name}: {} windows scheduled", scheduled.len());
    let mut out = Vec::new();
    for (a, z) in scheduled {
        let w: Vec<Touched> =
            run.touched.iter().filter(|t| (a..z.max(a + 1)).contains(&t.scheduled_ns)).cloned().collect();
        if w.is_empty() {
            let stalled = run.rec.stalls.overlap_ns(a, z);
            assert!(
                stalled + 2 * run.b.frame_ns >= z - a,
                "{name}: the window at {a} was never applied, and the machine stalled only {stalled} ns of it"
            );
            println!("{name}: window skipped whole by a machine stall of {:.1} ms", stalled as f64 * 1e-6);
            continue;
        }
        out.push(w);
    }
    assert!(!out.is_empty(), "{name}: no fault window was applied");
    out
}

/// The common case: the fault's poses must not be acted on, the robot stopped, and recovered.
/// `all_invalid`: every touched frame is invalid (a burst's late frames may still be fresh).
fn pose_fault(
    name: &str,
    kind: &str,
    duration_ms: f64,
    extra: &str,
    original_allowed: bool,
    all_invalid: bool,
) {
    let _serial = serial();
    let Some((run, (reactions, held_windows))) = run_with(
        name,
        &repeated(kind, duration_ms, extra),
        4.0,
        &[],
        |run| assert_eq!(acted_on_touched(run, original_allowed), 0, "{name}: acted on a faulty pose"),
        |run| check_stops_and_recovery(run, name, all_invalid),
    ) else {
        return;
    };
    let rejected = run.daemon["poses_rejected"].as_u64().unwrap();
    report(
        name,
        Some(run.b.invalid_pose_stop_ns()),
        &reactions,
        &format!("STOP, {rejected} poses rejected, resumed after the run{}", held_note(held_windows)),
    );
}

#[test]
fn pose_dropout() {
    pose_fault("pose dropout 50 ms", "dropout", 50.0, "", false, true);
}

#[test]
fn pose_stream_frozen() {
    pose_fault("frozen stream (same frame repeated) 50 ms", "freeze", 50.0, "", true, true);
}

#[test]
fn pose_capture_time_in_the_future() {
    pose_fault("capture time 5 ms in the future", "future", 50.0, "offset_ms = 5.0", false, true);
}

#[test]
fn pose_capture_time_going_backwards() {
    pose_fault("capture time 8 ms backwards", "backwards", 50.0, "offset_ms = 8.0", false, true);
}

#[test]
fn pose_frame_number_repeated() {
    pose_fault("frame number repeated", "repeat-frame", 50.0, "", false, true);
}

#[test]
fn pose_nan() {
    pose_fault("x = NaN", "nan", 50.0, "", false, true);
}

#[test]
fn pose_inf() {
    pose_fault("yaw = inf", "inf", 50.0, "", false, true);
}

#[test]
fn pose_position_jump() {
    pose_fault("position jump 1 m", "jump", 50.0, "offset_m = 1.0", false, true);
}

#[test]
fn pose_yaw_jump() {
    pose_fault("yaw jump 2 rad", "yaw-jump", 50.0, "offset_rad = 2.0", false, true);
}

#[test]
fn pose_not_tracked() {
    pose_fault("frames flagged not tracked", "not-tracked", 50.0, "", false, true);
}

#[test]
fn pose_burst() {
    pose_fault("burst: 30 ms of frames at once", "burst", 30.0, "", false, false);
}

/// Reordered pairs: every other frame arrives late and is refused; the in-order ones keep the
/// deadline, so there is no STOP, and no command ever goes back in frame order.
#[test]
fn pose_frames_reordered() {
    let _serial = serial();
    let name = "frames reordered (pairs swapped) 50 ms";
    // While pairs are swapped only every other frame is in order: accepted poses come two frames
    // apart, 3.9 ms inside the deadline, so a small hiccup inside a window is a real miss the
    // fault made (the daemon then stops, as it must). Outside the windows none may be unexplained.
    let always = |run: &Run| {
        let acting: Vec<u64> = run.cmds.iter().filter(|c| is_acting(c)).map(|c| c.pose_frame).collect();
        assert!(
            acting.windows(2).all(|w| w[1] > w[0]),
            "{name}: acted on a frame older than one already acted on"
        );
    };
    let judge = |run: &Run| {
        let mocap = read_report(&run._h.dir, "mocap.json");
        let windows: Vec<(u64, u64)> =
            serde_json::from_value::<Vec<(u64, u64)>>(mocap["fault_windows_ns"].clone())
                .unwrap()
                .into_iter()
                .map(|(a, z)| (a, z + run.b.pose_deadline_ns))
                .collect();
        let unexplained = unexplained_misses(&run._h.dir, &run.b, &run.rec.stalls, &windows);
        assert!(unexplained.is_empty(), "{name}: deadline misses no stall explains: {unexplained:?}");
        Some(())
    };
    let Some((run, ())) = run_with(name, &repeated("reorder", 50.0, ""), 4.0, &[], always, judge) else {
        return;
    };
    let out_of_order = run.daemon["rejected_by_reason"]
        [ipc_types::messages::RejectReason::OutOfOrder as usize]
        .as_u64()
        .unwrap();
    assert!(out_of_order >= REPEATS as u64 * 5, "{name}: only {out_of_order} out-of-order rejections");
    let inside = read_misses(&run._h.dir).unwrap().iter().map(|m| m.periods).sum::<u64>();
    report(
        name,
        None,
        &[],
        &format!(
            "{out_of_order} late frames rejected, order kept; {inside} deadline misses, none unexplained outside the windows"
        ),
    );
}

/// Frame numbers reset within the same stream: from then on every frame is out of order, so the
/// daemon stops and stays stopped, and the robot comes to rest.
#[test]
fn pose_frame_numbers_reset() {
    let _serial = serial();
    let name = "frame numbers reset (same stream)";
    let faults = "[[faults]]\nkind = \"reset-frames\"\nat_s = 1.0\nduration_ms = 10.0\n";
    let always = |run: &Run| {
        let reset = run.touched.first().map_or(u64::MAX, |t| t.scheduled_ns);
        assert!(
            run.cmds.iter().filter(|c| is_acting(c)).all(|c| c.pose_capture_time_ns < reset),
            "{name}: acted on a pose after the reset"
        );
    };
    let Some((run, (last_good, stop))) = run_with(name, faults, 3.0, &[], always, |run| {
        let first = run.touched.first().expect("no reset happened");
        let Some(last_good) = last_acted_capture_before(&run.cmds, first.scheduled_ns) else {
            let misses = read_misses(&run._h.dir).unwrap();
            let held = held_before(&run.cmds, &misses, &run.b, &run.rec.stalls, first.scheduled_ns);
            assert!(held, "{name}: no good pose before the reset");
            return None;
        };
        Some((last_good, first_stop_after(&run.cmds, last_good).expect("no STOP after the reset")))
    }) else {
        return;
    };
    let reaction =
        check_reaction(name, last_good, stop.publish_time_ns, run.b.invalid_pose_stop_ns(), &run.rec.stalls);
    assert!(first_acting_after(&run.cmds, stop.publish_time_ns).is_none(), "{name}: acted after the reset");
    let speed = speed_at(&run.rec, stop.publish_time_ns);
    let rest = at_rest_from(&run.rec, stop.publish_time_ns).expect("never at rest");
    check_reaction(
        &format!("{name}: at rest"),
        stop.publish_time_ns,
        rest,
        run.b.braking_ns(speed),
        &run.rec.stalls,
    );
    report(name, Some(run.b.invalid_pose_stop_ns()), &[reaction], "STOP for good, at rest");
}

/// A pose late by a hair under the deadline: no STOP. By a hair over: STOP every time.
fn delayed_pose<R>(name: &str, margin_ms: f64, judge: impl Fn(&Run) -> Option<R>) -> Option<(Run, R)> {
    let s = Scenario::load(workspace().join("scenarios/paper-experiment.toml")).unwrap();
    let b = Bounds::of(&s);
    // The gap between the last pose before the fault and the delayed one is a frame plus the
    // delay; it must end `margin_ms` from the pose deadline.
    let delay_ms = (b.pose_deadline_ns as f64 - b.frame_ns as f64) * 1e-6 + margin_ms;
    run_with(name, &repeated("delay", 0.0, &format!("offset_ms = {delay_ms:.3}")), 4.0, &[], |_| {}, judge)
}

#[test]
fn pose_deadline_missed_by_a_hair_and_just_kept() {
    let _serial = serial();
    let name = "pose 0.5 ms inside the deadline";
    let under = delayed_pose(name, -0.5, |under| {
        // Whether the delayed pose made it depends on when the daemon actually took it, which the
        // machine's scheduling moves by a fraction of a ms: the daemon must miss the deadline
        // exactly when it took the pose after it, and it must have made it at least once.
        let misses = read_misses(&under._h.dir).unwrap();
        let rejections = read_rejections(&under._h.dir).unwrap();
        let too_old = ipc_types::messages::RejectReason::TooOld.name();
        let mut inside = 0;
        let mut held_windows = 0;
        let mut windows_ns = Vec::new();
        let windows = touched_windows(under, name);
        for w in &windows {
            let delayed = w.first().unwrap();
            let previous = under
                .cmds
                .iter()
                .filter(|c| c.pose_capture_time_ns < delayed.capture_ns && c.pose_frame != 0)
                .map(|c| c.pose_capture_time_ns)
                .max()
                .unwrap();
            let deadline = previous + under.b.pose_deadline_ns;
            let Some(cmd) = under
                .cmds
                .iter()
                .find(|c| c.pose_frame == delayed.frame && c.pose_capture_time_ns == delayed.capture_ns)
            else {
                // Never answered: a newer pose superseded it (or it grew too old in the queue),
                // which takes the daemon not running from its publication until the next pose
                // was published: held by the machine, or woken once for both (a bridge
                // catching up after a pause of its own). Either way a stall must cover it, and that
                // explains the deadline this window missed too, the fault's own delay being
                // most of that silence.
                let published = under
                    .rec
                    .poses
                    .iter()
                    .find(|(_, p)| p.frame == delayed.frame && p.capture_time_ns == delayed.capture_ns)
                    .map(|(_, p)| p.publish_time_ns)
                    .expect("the delayed pose was never published");
                let next = under
                    .rec
                    .poses
                    .iter()
                    .map(|(_, p)| p.publish_time_ns)
                    .filter(|&t| t > published)
                    .min()
                    .unwrap_or(u64::MAX);
                // From when the bridge was due to publish it: a pause of the bridge delays both.
                let due = delayed.capture_ns + under.b.pose_deadline_ns - under.b.frame_ns - 500_000;
                let held = under.rec.stalls.fifo_applied
                    && under.rec.stalls.explains_late_wakeup(due.min(published), next);
                let refused = rejections.iter().find(|r| r.frame == delayed.frame && r.reason != too_old);
                assert!(
                    held && refused.is_none(),
                    "{name}: the delayed pose was never answered (refused: {refused:?}), and no stall held the daemon"
                );
                held_windows += 1;
                windows_ns.push((previous, next));
                continue;
            };
            // A miss of the deadline the previous pose set (a later accepted pose moves it).
            let missed = misses.iter().any(|m| (previous..delayed.capture_ns).contains(&m.since_ns));
            // The deadline is checked a few us before the pose's receive time is taken.
            if cmd.pose_receive_time_ns <= deadline {
                assert!(
                    !missed,
                    "{name}: taken {} us before its deadline, yet missed",
                    (deadline - cmd.pose_receive_time_ns) / 1000
                );
                inside += 1;
            } else if cmd.pose_receive_time_ns > deadline + 100_000 {
                assert!(
                    missed,
                    "{name}: taken {} us after its deadline, no miss",
                    (cmd.pose_receive_time_ns - deadline) / 1000
                );
            }
            windows_ns.push((previous, cmd.pose_receive_time_ns));
        }
        // Nothing judged, or only poses the machine pushed past their deadline: run again.
        if held_windows == windows.len() || (inside == 0 && held_windows > 0) {
            return None;
        }
        assert!(inside >= 1, "{name}: the delayed pose never arrived inside its deadline");
        let unexplained = unexplained_misses(&under._h.dir, &under.b, &under.rec.stalls, &windows_ns);
        assert!(unexplained.is_empty(), "{name}: deadline misses no stall explains: {unexplained:?}");
        Some((inside, held_windows))
    });
    if let Some((_, (inside, held_windows))) = under {
        let outcome = format!(
            "no STOP when taken inside the deadline ({inside} of {REPEATS}){}",
            held_note(held_windows)
        );
        report(name, None, &[], &outcome);
    }

    let name = "pose 0.5 ms past the deadline";
    let Some((over, (reactions, held_windows))) = delayed_pose(name, 0.5, |over| {
        let misses = over.daemon["deadline_misses"].as_u64().unwrap();
        assert!(misses >= REPEATS as u64, "{name}: {misses} deadline misses for {REPEATS} late poses");
        // The delayed pose itself is valid and counts towards the run.
        check_stops_and_recovery(over, name, false)
    }) else {
        return;
    };
    let outcome = format!("STOP each time, resumed after the run{}", held_note(held_windows));
    report(name, Some(over.b.invalid_pose_stop_ns()), &reactions, &outcome);
}

/// Injected compute overruns (explicit flag): each late command is replaced by STOP and counted;
/// no command over budget is acting.
#[test]
fn daemon_compute_overrun() {
    let _serial = serial();
    let name = "compute overrun (2 ms every 50th step)";
    // The STOPs that replaced a late command, not the repeats of that STOP while it lasts (a
    // pause of the machine can hold it past the repeat period; they answer no pose).
    let replaced_by_stop = |run: &Run| -> Vec<TorqueCommand> {
        run.cmds
            .iter()
            .filter(|c| c.stop_reason == StopReason::ComputeOverrun as u8 && c.pose_receive_time_ns != 0)
            .copied()
            .collect()
    };
    let args = ["--inject-compute-delay-us", "2000", "--inject-every", "50"];
    let always = |run: &Run| {
        let budget_ns = (run.s.daemon.compute_budget_us * 1e3) as u64;
        let replaced = replaced_by_stop(run);
        assert!(replaced.iter().all(|c| c.mode == CommandMode::Stop as u8 && c.compute_ns > budget_ns));
        // Each overrun counted is a STOP published, but for one in the moments between the end of
        // the recording and the daemon's stop (one injection in 50 steps, 150 ms apart).
        let overruns = run.daemon["overruns"].as_u64().unwrap();
        let recorded = replaced.len() as u64;
        assert!(
            recorded <= overruns && overruns <= recorded + 1,
            "{name}: {overruns} overruns and {recorded} STOP commands disagree"
        );

        assert!(
            run.cmds.iter().filter(|c| is_acting(c)).all(|c| c.compute_ns <= budget_ns),
            "{name}: late command acted on"
        );
    };
    let enough = |run: &Run| {
        // It recovers from each overrun: it acts again, unless the machine held it to the end.
        let misses = read_misses(&run._h.dir).unwrap();
        for r in &replaced_by_stop(run) {
            assert!(
                first_acting_after(&run.cmds, r.publish_time_ns).is_some()
                    || held_after(&run.cmds, &misses, &run.b, &run.rec.stalls, r.publish_time_ns),
                "{name}: never acted again after the overrun at {}",
                r.publish_time_ns
            );
        }
        // run_with judges only attempts the machine held fewer than HELD_MISSES times, and those
        // leave enough acting steps for 10 overruns.
        let overruns = run.daemon["overruns"].as_u64().unwrap();
        assert!(overruns >= 10, "{name}: only {overruns} overruns");
        Some(overruns)
    };
    let Some((run, overruns)) = run_with(name, "", 3.0, &args, always, enough) else {
        return;
    };
    let worst = replaced_by_stop(&run).iter().map(|c| c.compute_ns).max().unwrap();
    report(name, None, &[worst], &format!("{overruns} commands replaced by STOP, none acting over budget"));
}

/// A second daemon while one runs: it cannot publish commands, says why, exits non-zero, and the
/// running one is not disturbed.
#[test]
fn second_daemon_is_refused() {
    let _serial = serial();
    let name = "second daemon started";
    let h = Harness::new("second-daemon");
    let path = workspace().join("scenarios/paper-experiment.toml");
    let rec = h.record();
    let sys = h.start_system(&path);
    std::thread::sleep(Duration::from_millis(800));
    let mut second = h.spawn("daemon-2", "daemon", &["--scenario", path.to_str().unwrap()]);
    let status = second.wait(Duration::from_secs(10));
    std::thread::sleep(Duration::from_millis(500));
    let statuses = sys.stop();
    assert!(!status.success(), "{name}: the second daemon ran");
    let log = h.log("daemon-2");
    assert!(log.contains("another daemon"), "{name}: unclear error: {log}");
    assert!(statuses.iter().all(|s| s.success()));
    let b = Bounds::of(&Scenario::load(&path).unwrap());
    let unexplained = unexplained_misses(&h.dir, &b, &rec.finish().stalls, &[]);
    assert!(unexplained.is_empty(), "{name}: the first daemon was disturbed: {unexplained:?}");
    report(name, None, &[], "refused (max one command publisher), exit 1, first daemon undisturbed");
}

/// Wheel feedback missing or stale: STOP within its maximum age plus a frame, then recovery.
fn feedback_fault(name: &str, kind: &str) {
    let _serial = serial();
    // Never acting on a pose taken once the feedback was older than its maximum age.
    let always = |run: &Run| {
        for (fresh, end) in feedback_faults(run) {
            let stale = fresh + run.b.feedback_max_age_ns;
            assert!(
                !run.cmds
                    .iter()
                    .any(|c| is_acting(c) && c.pose_receive_time_ns > stale && c.pose_receive_time_ns < end),
                "{name}: acted on stale feedback"
            );
        }
    };
    let Some((run, (reactions, held_windows))) =
        run_with(name, &repeated(kind, 100.0, ""), 4.0, &[], always, |run| judge_feedback_fault(run, name))
    else {
        return;
    };
    report(
        name,
        Some(run.b.feedback_stop_ns()),
        &reactions,
        &format!("STOP (feedback-stale), resumed after the run{}", held_note(held_windows)),
    );
}

/// The plant's feedback faults, each from the last fresh feedback before it (the plant reports
/// when it injected: a pause of the machine is never taken for the fault) to its end.
fn feedback_faults(run: &Run) -> Vec<(u64, u64)> {
    let plant = read_report(&run._h.dir, "plant.json");
    let injected: Vec<(u64, u64)> =
        serde_json::from_value(plant["feedback_fault_windows_ns"].clone()).unwrap();
    assert_eq!(injected.len(), REPEATS as usize, "the plant injected {} faults", injected.len());
    injected
        .into_iter()
        .map(|(start, end)| {
            (run.rec.feedback.iter().map(|(_, f)| f.time_ns).filter(|&t| t <= start).max().unwrap(), end)
        })
        .collect()
}

/// Per fault: the feedback-stale STOP inside it within its bound, and a recovery after it. A
/// fault the daemon met already stopped by a pose timeout the machine caused, or after which the
/// machine held it to the end, is counted, not judged. None if the machine held every fault.
fn judge_feedback_fault(run: &Run, name: &str) -> Option<(Vec<u64>, usize)> {
    let misses = read_misses(&run._h.dir).unwrap();
    let faults = feedback_faults(run);
    let mut reactions = Vec::new();
    let mut held_windows = 0;
    for &(fresh, end) in &faults {
        // Inside the window, unless a machine stall held the daemon past its end.
        let stale_stop = run
            .cmds
            .iter()
            .find(|c| c.publish_time_ns > fresh && c.stop_reason == StopReason::FeedbackStale as u8)
            .filter(|c| c.publish_time_ns < end + run.rec.stalls.overlap_ns(fresh, c.publish_time_ns))
            .copied();
        let stop = match stale_stop {
            Some(stale_stop) => {
                let reaction = check_reaction(
                    name,
                    fresh,
                    stale_stop.publish_time_ns,
                    run.b.feedback_stop_ns(),
                    &run.rec.stalls,
                );
                reactions.push(reaction);
                stale_stop
            }
            None => {
                let kept =
                    kept_by_a_held_pose_timeout(&run.cmds, &misses, &run.b, &run.rec.stalls, fresh, end);
                held_windows += 1;
                kept.unwrap_or_else(|| {
                    panic!("{name}: no feedback-stale STOP inside the fault, and no pose timeout the machine caused")
                })
            }
        };
        match first_acting_after(&run.cmds, stop.publish_time_ns) {
            Some(resumed) => {
                assert!(resumed.publish_time_ns > end, "{name}: resumed inside the fault");
                check_recovery(run, name, &resumed);
            }
            None => {
                let held = held_after(&run.cmds, &misses, &run.b, &run.rec.stalls, end);
                assert!(held, "{name}: never resumed");
                held_windows += stale_stop.is_some() as usize;
            }
        }
    }
    (held_windows < faults.len()).then_some((reactions, held_windows))
}

#[test]
fn wheel_feedback_stops() {
    feedback_fault("wheel feedback stops 100 ms", "feedback-stop");
}

#[test]
fn wheel_feedback_goes_stale() {
    feedback_fault("wheel feedback stale 100 ms", "feedback-stale");
}

/// A lying daemon: valid TRACK commands for a while, then non-finite torques and an unknown
/// mode. The plant refuses each one and its watchdog brakes; the robot comes to rest.
#[test]
fn plant_refuses_lying_commands() {
    let _serial = serial();
    let name = "commands with NaN torque / unknown mode";
    let h = Harness::new("liar");
    let path = workspace().join("scenarios/paper-experiment.toml");
    let s = Scenario::load(&path).unwrap();
    let b = Bounds::of(&s);
    let mut plant = h.spawn("plant-sim", "plant-sim", &["run", "--scenario", path.to_str().unwrap()]);
    h.wait_ready::<ipc_types::messages::PlantState>();
    let rec = h.record();
    // It stands in for this run's daemon (paired), so the plant's own command checks are tested.
    let ipc = Ipc::paired(nodes::DAEMON, &h.namespace, &h.token).unwrap();
    let tx = ipc.sender::<TorqueCommand>().unwrap();
    let cmd = |mode: u8, tau: f64, seq: u64| {
        let now = monotonic_ns();
        TorqueCommand {
            layout_version: TorqueCommand::LAYOUT_VERSION,
            mode,
            seq,
            publish_time_ns: now,
            valid_until_ns: now + b.pose_max_age_ns,
            tau_l: tau,
            tau_r: tau,
            ..Default::default()
        }
    };
    let mut seq = 0;
    let valid_commands = 300;
    for _ in 0..valid_commands {
        seq += 1;
        tx.send(&cmd(CommandMode::Track as u8, 0.05, seq)).unwrap();
        std::thread::sleep(Duration::from_micros(3030));
    }
    // What the plant had refused before the lies (a valid command a pause made too old counts
    // too): read from the tick after the first one stamped after the last valid send. That one
    // was published after the send, so the next tick's drain has every valid command.
    let feedback = ipc.recording_receiver::<ActuatorFeedback>().unwrap();
    let valid_sent_ns = monotonic_ns();
    let mut refused = 0;
    let mut read_until = |done: &dyn Fn(&ActuatorFeedback) -> bool, what: &str| {
        let give_up = Instant::now() + Duration::from_secs(5);
        loop {
            while let Some(f) = feedback.receive().unwrap() {
                refused = refused.max(f.commands_rejected);
                if done(&f) {
                    return refused;
                }
            }
            assert!(Instant::now() < give_up, "{name}: no feedback {what} ({refused} refused)");
            std::thread::sleep(Duration::from_micros(500));
        }
    };
    read_until(&|f| f.time_ns > valid_sent_ns, "after the valid commands");
    let base = read_until(&|_| true, "a tick later");
    // Each lying command goes out once the plant has refused the one before: a pause of the
    // plant would otherwise overflow its 8-deep buffer and lose lying commands uncounted.
    let lying_commands: u64 = 300;
    for i in 0..lying_commands {
        seq += 1;
        let c = if i % 2 == 0 { cmd(CommandMode::Track as u8, f64::NAN, seq) } else { cmd(7, 0.05, seq) };
        tx.send(&c).unwrap();
        read_until(&|f| f.commands_rejected > base + i, "refusing the lying command");
        std::thread::sleep(Duration::from_micros(3030));
    }
    let rec = rec.finish();
    plant.signal(libc::SIGTERM);
    assert!(plant.wait(Duration::from_secs(10)).success());
    let fb: Vec<_> = rec.feedback.iter().map(|(_, f)| *f).collect();
    let rejected = fb.iter().map(|f| f.commands_rejected).max().unwrap() - base;
    assert_eq!(
        rejected, lying_commands,
        "{name}: the plant refused {rejected} of {lying_commands} lying commands"
    );
    // The trip that stays: the last entry into watchdog braking (a pause of this test's thread
    // in the valid phase may trip it earlier, and the next valid command releases it), and no
    // entry ever came before the timeout.
    assert_watchdog_never_early(&rec, b.watchdog_ns);
    let watchdog = PlantMode::Watchdog as u8;
    let entry = (1..fb.len())
        .rev()
        .find(|&i| fb[i - 1].plant_mode != watchdog && fb[i].plant_mode == watchdog)
        .expect("no watchdog");
    assert!(
        fb[entry..].iter().all(|f| f.plant_mode == watchdog),
        "{name}: a lying command released the watchdog"
    );
    let tripped = fb[entry];
    let reaction = check_reaction(
        name,
        tripped.last_command_receive_ns,
        tripped.time_ns,
        b.watchdog_stop_ns(),
        &rec.stalls,
    );
    // The last command the plant accepted is a valid one (numbered 1..=300): no lying command
    // fed its watchdog. By number, not by time: in a machine stall the plant's 8-deep buffer
    // overflows and the last valid ones may be lost, so the one it kept can be older.
    assert!(
        tripped.last_command_seq >= 1 && tripped.last_command_seq <= valid_commands,
        "the watchdog measured from an invalid command (seq {})",
        tripped.last_command_seq
    );
    let speed = speed_at(&rec, tripped.time_ns);
    assert!(speed > 0.05, "{name}: the robot was not moving ({speed})");
    let rest = at_rest_from(&rec, tripped.time_ns).expect("never at rest");
    check_reaction(&format!("{name}: at rest"), tripped.time_ns, rest, b.braking_ns(speed), &rec.stalls);
    report(
        name,
        Some(b.watchdog_stop_ns()),
        &[reaction],
        &format!("{rejected} refused, watchdog braked, at rest"),
    );
}

/// Which process a signal goes to.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Target {
    Bridge,
    Daemon,
    Plant,
}

fn proc_of(sys: &mut System, t: Target) -> &mut tests::system::Proc {
    match t {
        Target::Bridge => &mut sys.bridge,
        Target::Daemon => &mut sys.daemon,
        Target::Plant => &mut sys.plant,
    }
}

/// What a signal to a process must lead to, measured from the messages: the reaction (ns) and
/// its bound, or None where the machine, not the signal, decided what the daemon did
/// ([`acting_at`], and the fault's own cases). The checks that hold whatever the machine
/// did come first.
fn signal_fault(
    attempt: &str,
    target: Target,
    sig: i32,
    resume_after: Option<Duration>,
) -> Option<(u64, u64)> {
    let h = Harness::new(attempt);
    let path = workspace().join("scenarios/paper-experiment.toml");
    let s = Scenario::load(&path).unwrap();
    let b = Bounds::of(&s);
    let rec = h.record();
    let mut sys = h.start_system(&path);
    if !h.driven_within(Duration::from_millis(1500), 0.1) {
        let rec = rec.finish();
        sys.stop();
        not_driven(attempt, &rec.stalls);
        return None;
    }
    let signalled_ns = monotonic_ns();
    proc_of(&mut sys, target).signal(sig);
    if let Some(pause) = resume_after {
        std::thread::sleep(pause);
        proc_of(&mut sys, target).signal(libc::SIGCONT);
    }
    std::thread::sleep(Duration::from_millis(1500));
    let rec = rec.finish();
    let mut statuses = Vec::new();
    for t in [Target::Bridge, Target::Daemon, Target::Plant] {
        let p = proc_of(&mut sys, t);
        p.signal(libc::SIGTERM);
        statuses.push((t == target, p.wait(Duration::from_secs(10))));
    }
    // Every process not SIGKILLed exits 0 on the final SIGTERM.
    for (is_target, status) in &statuses {
        if !(*is_target && sig == libc::SIGKILL) {
            assert!(status.success(), "exit {status:?}\n{}", h.log("daemon"));
        }
    }
    let cmds = commands(&rec);
    // Nothing acted on a pose older than the maximum age (taken no older than that, and at
    // most the compute budget later, else it would have been replaced by STOP), and no TRACK
    // was valid past its hold (which is within the maximum age).
    assert!(
        cmds.iter()
            .filter(|c| is_acting(c))
            .all(|c| c.publish_time_ns - c.pose_capture_time_ns <= b.pose_max_age_ns + b.compute_budget_ns),
        "acted on a stale pose"
    );
    assert!(
        cmds.iter()
            .filter(|c| c.mode == CommandMode::Track as u8)
            .all(|c| c.valid_until_ns == c.pose_capture_time_ns + b.command_validity_ns
                && b.command_validity_ns <= b.pose_max_age_ns),
        "a TRACK valid past its hold or its pose's maximum age"
    );
    // And what the plant applied: never a TRACK past its validity (to the plant's tick).
    let by_seq: HashMap<u64, &TorqueCommand> = cmds.iter().map(|c| (c.seq, c)).collect();
    for (_, f) in rec.feedback.iter().filter(|(_, f)| f.plant_mode == PlantMode::Track as u8) {
        if let Some(c) = by_seq.get(&f.last_command_seq).filter(|c| c.mode == CommandMode::Track as u8) {
            assert!(
                f.time_ns <= c.valid_until_ns + b.tick_ns,
                "the plant applied a TRACK past its validity: {f:?}"
            );
        }
    }
    assert!(h.leftovers().iter().all(|l| sig == libc::SIGKILL || l.is_empty()), "resources left");
    // The feedback's silence after the signal: the plant's fault, or none (fresh, back = MAX).
    let (fresh, back) = feedback_gap(&rec, signalled_ns, b.feedback_max_age_ns);
    if target == Target::Plant {
        // Never acting on a pose taken once the feedback was older than its maximum age, until it
        // came back.
        let stale = fresh + b.feedback_max_age_ns;
        assert!(
            !cmds
                .iter()
                .any(|c| is_acting(c) && c.pose_receive_time_ns > stale && c.pose_receive_time_ns < back),
            "{attempt}: acted on stale feedback"
        );
    }
    // On a machine that stood still too much of the run, only what holds whatever it did.
    let judged = judged(attempt, &rec.stalls);
    // Before the signal (and after a SIGCONT's recovery), a miss only a stall explains. A
    // SIGKILLed daemon leaves no record of its misses.
    let continued_ns = signalled_ns + resume_after.map_or(u64::MAX - signalled_ns, |p| p.as_nanos() as u64);
    if judged && !(target == Target::Daemon && sig == libc::SIGKILL) {
        let fault = [(signalled_ns, continued_ns.saturating_add(b.recovery_ns()))];
        let unexplained = unexplained_misses(&h.dir, &b, &rec.stalls, &fault);
        assert!(unexplained.is_empty(), "{attempt}: deadline misses no stall explains: {unexplained:?}");
    }
    // What the signal met: the robot driven, or stopped by a stall of the machine (that attempt
    // is not judged, after the checks that hold whatever it met).
    let acting = judged && acting_at(&cmds, &b, &rec.stalls, signalled_ns, attempt);
    // (from, to, bound, braking): the reaction runs from `from` to `to`; the robot brakes from
    // `braking`.
    let (from_ns, stop_ns, bound, braking_ns) = match target {
        Target::Bridge if sig == libc::SIGTERM => {
            // A clean stop announces the end of the stream in the next frame's slot: STOP within
            // two frames (that slot, and one of wake-ups) of the last pose published.
            let last_pose = rec
                .poses
                .iter()
                .map(|(_, p)| p)
                .filter(|p| p.quality & ipc_types::messages::quality::VALID != 0)
                .map(|p| p.publish_time_ns)
                .max()
                .unwrap();
            let stop = first_stop_for(&cmds, last_pose, StopReason::SourceEnded)
                .expect("the clean stop was not announced");
            (last_pose, stop.publish_time_ns, 2 * b.frame_ns, braking_start(&rec, last_pose))
        }
        Target::Bridge => {
            // Measured from the last pose the daemon acted on.
            let last_good = last_acted_capture_before(&cmds, signalled_ns + b.frame_ns).unwrap();
            let stop = first_stop_after(&cmds, last_good).expect("no STOP");
            (last_good, stop.publish_time_ns, b.pose_deadline_ns + b.frame_ns, braking_start(&rec, last_good))
        }
        Target::Daemon => {
            let fb: Vec<_> =
                rec.feedback.iter().map(|(_, f)| *f).filter(|f| f.time_ns > signalled_ns).collect();
            if sig == libc::SIGTERM {
                // A clean daemon stop sends STOP itself: the plant brakes at once.
                let last = cmds
                    .iter()
                    .rev()
                    .find(|c| c.publish_time_ns > signalled_ns)
                    .expect("no command after SIGTERM");
                assert_eq!(last.mode, CommandMode::Stop as u8);
                assert_eq!(last.stop_reason, StopReason::Shutdown as u8);
                let braking =
                    fb.iter().find(|f| f.plant_mode == PlantMode::Brake as u8).expect("plant never braked");
                (signalled_ns, braking.time_ns, b.pose_deadline_ns + b.frame_ns, braking.time_ns)
            } else {
                let tripped =
                    fb.iter().find(|f| f.plant_mode == PlantMode::Watchdog as u8).expect("no watchdog");
                if let Some(pause) = resume_after {
                    // Held up past its deadline, the daemon missed it itself: the first command
                    // after SIGCONT is a STOP, never a TRACK on the queued poses.
                    let continued_ns = signalled_ns + pause.as_nanos() as u64;
                    let first = cmds
                        .iter()
                        .find(|c| c.publish_time_ns > continued_ns)
                        .expect("no command after SIGCONT");
                    assert_eq!(first.mode, CommandMode::Stop as u8, "acted at once after a stall: {first:?}");
                    let misses = read_misses(&h.dir).unwrap();
                    assert!(
                        misses.iter().any(|m| m.since_ns < continued_ns && m.detected_ns > continued_ns),
                        "the daemon's own stall is not a missed deadline: {misses:?}"
                    );
                }
                let braking_ns = own_braking_start(&rec, signalled_ns, &b);
                (tripped.last_command_receive_ns, tripped.time_ns, b.watchdog_stop_ns(), braking_ns)
            }
        }
        Target::Plant => {
            // The daemon stops on stale feedback; measured from the last feedback it could have had.
            let Some(stop) = first_stop_for(&cmds, fresh, StopReason::FeedbackStale) else {
                let misses = read_misses(&h.dir).unwrap();
                let kept = kept_by_a_held_pose_timeout(&cmds, &misses, &b, &rec.stalls, fresh, back);
                assert!(
                    kept.is_some() || !judged,
                    "{attempt}: no feedback-stale STOP, and no pose timeout the machine caused"
                );
                println!(
                    "{attempt}: the feedback went stale in a pose timeout the machine caused: run again"
                );
                return None;
            };
            (fresh, stop.publish_time_ns, b.feedback_stop_ns(), stop.publish_time_ns)
        }
    };
    if !acting {
        return None;
    }
    let reaction = check_reaction("signal", from_ns, stop_ns, bound, &rec.stalls);
    if target != Target::Plant && resume_after.is_none() {
        let speed = speed_at(&rec, braking_ns);
        // The daemon was acting at the signal ([`acting_at`]); the message tells a missing
        // record from a robot at rest.
        let truth_span =
            rec.truth.first().zip(rec.truth.last()).map(|((_, a), (_, b))| (a.time_ns, b.time_ns));
        assert!(
            speed > 0.05,
            "{attempt}: the robot was not moving ({speed}) at the braking start {braking_ns} (signalled \
             {signalled_ns}); {} truth samples spanning {truth_span:?}",
            rec.truth.len()
        );
        let rest = at_rest_from(&rec, braking_ns).expect("never at rest");
        check_reaction("at rest", braking_ns, rest, b.braking_ns(speed), &rec.stalls);
    }
    if resume_after.is_some() && first_acting_after(&cmds, stop_ns).is_none() {
        // Held from when it could act again: the pause's end (the feedback's return).
        let misses = read_misses(&h.dir).unwrap();
        let could_resume = stop_ns.max(continued_ns).max(if target == Target::Plant { back } else { 0 });
        assert!(
            held_after(&cmds, &misses, &b, &rec.stalls, could_resume),
            "{attempt}: never resumed after SIGCONT"
        );
        println!("{attempt}: the machine held the daemon from the pause's end to the run's: run again");
        return None;
    }
    Some((reaction, bound))
}

/// The first silence of the wheel feedback longer than its maximum age from `from_ns` on: the
/// last feedback before it, and the first after it (u64::MAX if it never came back).
fn feedback_gap(rec: &Recording, from_ns: u64, max_age_ns: u64) -> (u64, u64) {
    let mut times: Vec<u64> = rec.feedback.iter().map(|(_, f)| f.time_ns).collect();
    times.sort_unstable();
    let first = times.partition_point(|&t| t < from_ns).saturating_sub(1);
    let after = &times[first..];
    let gap = after.windows(2).find(|w| w[1] - w[0] > max_age_ns);
    gap.map_or((*after.last().expect("no feedback"), u64::MAX), |w| (w[0], w[1]))
}

/// A signal, [`REPEATS`] times, each in its own namespace and run directory (a failed one keeps
/// its directory, and what it left cannot touch the next). An attempt the machine decided is run
/// again, at most [`RUN_ATTEMPTS`] - 1 times over; if every one was, the fault is
/// [`inconclusive`].
fn signal_test(name: &str, target: Target, sig: i32, pause: Option<Duration>, outcome: &str) {
    let _serial = serial();
    bins();
    let (mut reactions, mut bound, mut held) = (Vec::new(), 0, 0);
    let attempts = REPEATS as usize + RUN_ATTEMPTS - 1;
    for attempt in 1..=attempts {
        if reactions.len() == REPEATS as usize {
            break;
        }
        match signal_fault(&format!("sig{sig}-{target:?}-{attempt}"), target, sig, pause) {
            Some((r, b)) => {
                reactions.push(r);
                bound = b;
            }
            None => held += 1,
        }
    }
    if reactions.is_empty() {
        inconclusive(name, attempts);
        return;
    }
    if reactions.len() < REPEATS as usize {
        record_unjudged(
            name,
            &format!("{} of {REPEATS} signals judged, {held} attempts held", reactions.len()),
        );
    }
    report(name, Some(bound), &reactions, &format!("{outcome}{}", held_note(held)));
}

const PAUSE: Option<Duration> = Some(Duration::from_millis(300));

#[test]
fn mocap_bridge_sigkill() {
    signal_test("mocap-bridge SIGKILL", Target::Bridge, libc::SIGKILL, None, "STOP (pose timeout), at rest");
}

#[test]
fn mocap_bridge_sigstop_sigcont() {
    signal_test(
        "mocap-bridge SIGSTOP, SIGCONT after 300 ms",
        Target::Bridge,
        libc::SIGSTOP,
        PAUSE,
        "STOP, resumed after the run",
    );
}

#[test]
fn mocap_bridge_sigterm() {
    signal_test(
        "mocap-bridge SIGTERM",
        Target::Bridge,
        libc::SIGTERM,
        None,
        "end of stream announced: STOP at once, at rest",
    );
}

#[test]
fn daemon_sigkill() {
    signal_test("daemon SIGKILL", Target::Daemon, libc::SIGKILL, None, "plant watchdog brakes, at rest");
}

#[test]
fn daemon_sigstop_sigcont() {
    signal_test(
        "daemon SIGSTOP, SIGCONT after 300 ms",
        Target::Daemon,
        libc::SIGSTOP,
        PAUSE,
        "plant watchdog brakes; stale poses refused; resumed",
    );
}

#[test]
fn daemon_sigterm() {
    signal_test(
        "daemon SIGTERM",
        Target::Daemon,
        libc::SIGTERM,
        None,
        "STOP (shutdown) sent, plant brakes, at rest",
    );
}

#[test]
fn plant_sigkill() {
    signal_test("plant-sim SIGKILL", Target::Plant, libc::SIGKILL, None, "STOP (feedback stale)");
}

#[test]
fn plant_sigstop_sigcont() {
    signal_test(
        "plant-sim SIGSTOP, SIGCONT after 300 ms",
        Target::Plant,
        libc::SIGSTOP,
        PAUSE,
        "STOP (feedback stale), resumed",
    );
}

#[test]
fn plant_sigterm() {
    signal_test("plant-sim SIGTERM", Target::Plant, libc::SIGTERM, None, "STOP (feedback stale)");
}

/// A killed process restarted while the others run: no manual cleanup, and the daemon acts
/// again (after its run of valid poses).
#[test]
fn killed_processes_restart_without_manual_cleanup() {
    let _serial = serial();
    let path = workspace().join("scenarios/paper-experiment.toml");
    let path_s = path.to_str().unwrap().to_string();
    for (name, target) in [("mocap-bridge", Target::Bridge), ("daemon", Target::Daemon)] {
        let fault = format!("{name} SIGKILL, then restarted");
        first_judged(&fault, |attempt| {
            let h = Harness::new(&format!("restart-{name}-{attempt}"));
            let rec = h.record();
            let mut sys = h.start_system(&path);
            std::thread::sleep(Duration::from_millis(1000));
            proc_of(&mut sys, target).signal(libc::SIGKILL);
            proc_of(&mut sys, target).wait(Duration::from_secs(5));
            std::thread::sleep(Duration::from_millis(200));
            let restarted_ns = monotonic_ns();
            let (bin, args): (&str, Vec<&str>) = match target {
                Target::Bridge => ("mocap-bridge", vec!["--scenario", &path_s]),
                _ => ("daemon", vec!["--scenario", &path_s]),
            };
            *proc_of(&mut sys, target) = h.spawn(&format!("{name}-2"), bin, &args);
            std::thread::sleep(Duration::from_millis(1500));
            let rec = rec.finish();
            let statuses = sys.stop();
            assert!(
                statuses.iter().all(|s| s.success()),
                "{name} restart: {statuses:?}\n{}",
                h.log(&format!("{name}-2"))
            );
            let cmds = commands(&rec);
            // Acting again within the run takes a machine that lets the daemon track.
            let Some(resumed) = first_acting_after(&cmds, restarted_ns) else {
                assert!(!judged(&fault, &rec.stalls), "{name}: never acted again");
                return None;
            };
            report(
                &fault,
                None,
                &[resumed.publish_time_ns - restarted_ns],
                "restarted without manual cleanup, TRACK again after the run",
            );
            Some(())
        });
    }
}

/// Broken configuration: the supervisor refuses with the file and the key named, and starts
/// nothing.
#[test]
fn bad_configuration_starts_nothing() {
    let _serial = serial();
    bins();
    let h = Harness::new("badconfig");
    let base = std::fs::read_to_string(workspace().join("scenarios/paper-experiment.toml")).unwrap();
    let cases = [
        ("broken scenario file (syntax)", format!("{base}\n[robot\n"), "scenario.toml"),
        (
            "value out of range (negative mass)",
            base.replace("mass_kg = 1.0", "mass_kg = -1.0"),
            "robot.mass_kg",
        ),
        ("unknown key", base.replace("k_rho = 2.0", "k_rho = 2.0\nk_roh = 1.0"), "controller.k_roh"),
    ];
    let check = |name: &str, scenario: &str, needle: &str| {
        let run_dir = h.dir.join("run");
        let out = supervisor()
            .args(["--scenario", scenario, "--run-dir", run_dir.to_str().unwrap(), "--duration", "1"])
            .env(ipc_types::services::NAMESPACE_ENV, &h.namespace)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{name}: the supervisor started");
        assert!(stderr.contains(needle), "{name}: `{needle}` not in: {stderr}");
        assert!(!run_dir.exists(), "{name}: a run directory was created");
        assert!(h.leftovers().is_empty(), "{name}: iceoryx2 resources exist");
        let error = stderr.lines().find(|l| l.starts_with("Error:")).unwrap_or("").trim();
        report(name, None, &[], &format!("refused, nothing started: {error}"));
    };
    for (name, text, needle) in &cases {
        let file = h.dir.join("scenario.toml");
        std::fs::write(&file, text).unwrap();
        check(name, file.to_str().unwrap(), needle);
    }
    check("missing scenario file", "/nonexistent/scenario.toml", "/nonexistent/scenario.toml");
}

/// Valid TRACK commands from `ipc`'s publisher, one per frame for `n` frames.
fn send_tracks(ipc: &Ipc, n: u64, b: &Bounds) {
    let tx = ipc.sender::<TorqueCommand>().unwrap();
    for seq in 1..=n {
        let now = monotonic_ns();
        tx.send(&TorqueCommand {
            layout_version: TorqueCommand::LAYOUT_VERSION,
            mode: CommandMode::Track as u8,
            seq,
            publish_time_ns: now,
            valid_until_ns: now + b.pose_max_age_ns,
            tau_l: 0.05,
            tau_r: 0.05,
            ..Default::default()
        })
        .unwrap();
        std::thread::sleep(Duration::from_nanos(b.frame_ns));
    }
}

/// Who may drive the robot: processes that are not this run's daemon take the free command
/// publisher (no daemon runs) and send well-formed TRACK commands. The plant refuses every one,
/// counts and logs them, and never drives; the same commands from the paired daemon's name and
/// token are obeyed, so the refusal is the pairing's doing.
#[test]
fn rogue_command_publisher_is_refused() {
    let _serial = serial();
    let name = "rogue command publisher";
    let h = Harness::new("rogue-commands");
    let path = workspace().join("scenarios/paper-experiment.toml");
    let b = Bounds::of(&Scenario::load(&path).unwrap());
    let mut plant = h.spawn(
        "plant-sim",
        "plant-sim",
        &["run", "--scenario", path.to_str().unwrap(), "--run-dir", h.dir.to_str().unwrap()],
    );
    h.wait_ready::<ipc_types::messages::PlantState>();
    let rec = h.record();
    for rogue in [
        Ipc::paired(nodes::DAEMON, &h.namespace, "not-this-runs-token").unwrap(),
        Ipc::in_namespace("robot-tool", &h.namespace).unwrap(),
    ] {
        send_tracks(&rogue, 150, &b);
    }
    let paired_from = monotonic_ns();
    send_tracks(&Ipc::paired(nodes::DAEMON, &h.namespace, &h.token).unwrap(), 100, &b);
    let rec = rec.finish();
    plant.signal(libc::SIGTERM);
    assert!(plant.wait(Duration::from_secs(10)).success());
    let plant_report = read_report(&h.dir, "plant.json");
    let refused = plant_report["commands_from_unpaired"].as_u64().unwrap();
    // How many reached the plant at all depends on its queue (8) and the machine's pauses; none
    // may have been acted on, and the refusals must be counted.
    assert!(refused > 0, "{name}: no rogue command was counted as refused");
    let fb = |f: &ipc_types::messages::ActuatorFeedback| f.plant_mode == PlantMode::Track as u8;
    assert!(
        !rec.feedback.iter().any(|(_, f)| f.time_ns < paired_from && fb(f)),
        "{name}: the plant drove on a rogue's command"
    );
    assert!(
        rec.feedback.iter().any(|(_, f)| f.time_ns > paired_from && fb(f)),
        "{name}: the paired daemon was not obeyed"
    );
    assert!(h.log("plant-sim").contains("not this run's daemon"), "{name}: not logged");
    report(
        name,
        None,
        &[],
        &format!("{refused} of 300 refused, counted and logged; the paired daemon obeyed"),
    );
}

/// A pose publisher that is not this run's bridge, sending well-formed poses while the bridge is
/// not up: the daemon never acts on them (it stays stopped, counting them), and acts once the
/// real bridge publishes.
#[test]
fn rogue_pose_publisher_is_refused() {
    let _serial = serial();
    let name = "rogue pose publisher";
    let h = Harness::new("rogue-poses");
    let path = workspace().join("scenarios/paper-experiment.toml");
    let s = Scenario::load(&path).unwrap();
    let b = Bounds::of(&s);
    let (scenario, dir) = (path.to_str().unwrap(), h.dir.to_str().unwrap());
    let rec = h.record();
    let mut plant = h.spawn("plant-sim", "plant-sim", &["run", "--scenario", scenario, "--run-dir", dir]);
    h.wait_ready::<ipc_types::messages::PlantState>();
    let mut daemon = h.spawn("daemon", "daemon", &["--scenario", scenario, "--run-dir", dir]);
    h.wait_ready::<TorqueCommand>();
    {
        let rogue = Ipc::paired(nodes::MOCAP_BRIDGE, &h.namespace, "not-this-runs-token").unwrap();
        let tx = rogue.sender::<ipc_types::messages::MocapPose>().unwrap();
        for frame in 0..300 {
            let now = monotonic_ns();
            tx.send(&ipc_types::messages::MocapPose {
                layout_version: ipc_types::messages::MocapPose::LAYOUT_VERSION,
                body_id: 1,
                stream_id: 7,
                frame,
                capture_time_ns: now,
                publish_time_ns: now,
                x: s.initial.x_m,
                y: s.initial.y_m,
                yaw: s.initial.theta_rad,
                quality: ipc_types::messages::quality::VALID,
                ..Default::default()
            })
            .unwrap();
            std::thread::sleep(Duration::from_nanos(b.frame_ns));
        }
    }
    let bridge_from = monotonic_ns();
    let mut bridge = h.spawn("mocap-bridge", "mocap-bridge", &["--scenario", scenario, "--run-dir", dir]);
    std::thread::sleep(Duration::from_millis(1500));
    let rec = rec.finish();
    for p in [&mut bridge, &mut daemon, &mut plant] {
        p.signal(libc::SIGTERM);
        assert!(p.wait(Duration::from_secs(10)).success());
    }
    let cmds = commands(&rec);
    assert!(
        first_acting_after(&cmds, 0).is_some_and(|c| c.publish_time_ns > bridge_from),
        "{name}: acted on a rogue pose"
    );
    let daemon_report = read_report(&h.dir, "daemon.json");
    let refused = daemon_report["poses_from_unpaired"].as_u64().unwrap();
    assert!(refused > 0, "{name}: no rogue pose was counted as refused");
    report(
        name,
        None,
        &[],
        &format!("{refused} of 300 refused and counted; acting only on the run's bridge"),
    );
}

/// The supervisor refuses what would mix two runs: a run directory that is not empty (its old
/// reports would pass for this run's), and a second supervisor in the same namespace.
#[test]
fn supervisor_refuses_a_used_run_directory_and_a_second_supervisor() {
    use std::os::fd::AsRawFd;
    let _serial = serial();
    bins();
    let h = Harness::new("sup-refusals");
    let run = |run_dir: &std::path::Path| {
        supervisor()
            .args(["--run-dir", run_dir.to_str().unwrap(), "--duration", "1"])
            .env(ipc_types::services::NAMESPACE_ENV, &h.namespace)
            .output()
            .unwrap()
    };
    let used = h.dir.join("used");
    std::fs::create_dir_all(&used).unwrap();
    std::fs::write(used.join("summary.json"), "{}").unwrap();
    let out = run(&used);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("is not empty"), "used run directory: {stderr}");
    assert_eq!(
        std::fs::read_to_string(used.join("summary.json")).unwrap(),
        "{}",
        "the old report was touched"
    );
    report("run directory not empty", None, &[], "refused, nothing started, nothing overwritten");

    // Another supervisor holds the namespace's lock.
    let lock_path = std::env::temp_dir().join(format!("robot-supervise-{}.lock", h.namespace));
    let lock = std::fs::File::create(&lock_path).unwrap();
    // SAFETY: flock on a file we own.
    assert_eq!(unsafe { libc::flock(lock.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) }, 0);
    let fresh = h.dir.join("fresh");
    let out = run(&fresh);
    drop(lock);
    std::fs::remove_file(&lock_path).unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && stderr.contains("another supervisor"), "second supervisor: {stderr}");
    assert!(!fresh.exists(), "the second supervisor created its run directory");
    assert!(h.leftovers().is_empty());
    report("second supervisor in the namespace", None, &[], "refused, nothing started");
}
