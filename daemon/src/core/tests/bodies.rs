//! The other tracked bodies through the core: one test per way a bodies stream can fail, each
//! reaction exact in the scripted shell's time.

use super::*;
use crate::events::BodyTally;
use controller::ActiveRegion;
use ipc_types::messages::{BodiesFrame, BodySample};
use scenario::{BodyClass, Motion, SimulatedBody};

/// The robot's rig with `n` declared people, in the `safe` mode (the filter that uses bodies).
fn rig_with(n: usize) -> Rig {
    let mut s = scenario();
    for _ in 0..n {
        s.bodies.simulated.push(SimulatedBody {
            class: BodyClass::Person,
            motion: Motion::ConstantVelocity { start_m: [4.0, 4.0], velocity_mps: [0.0, 0.0] },
        });
    }
    Rig::of(s, ControllerKind::Safe)
}

fn rig() -> Rig {
    rig_with(1)
}

/// The person's id: the one after the robot's.
fn person() -> u32 {
    scenario().mocap.body_id + 1
}

/// A frame with one body of `id` at `p`, captured at `capture_ns`.
fn frame(id: u32, p: [f64; 2], capture_ns: u64) -> BodiesFrame {
    let mut f =
        BodiesFrame { layout_version: BodiesFrame::LAYOUT_VERSION, count: 1, frame: 1, ..Default::default() };
    f.bodies[0] =
        BodySample { body_id: id, quality: quality::VALID, capture_time_ns: capture_ns, x: p[0], y: p[1] };
    f
}

fn stop_reason(cmds: &[TorqueCommand]) -> Option<StopReason> {
    cmds.last().and_then(|c| StopReason::from_u8(c.stop_reason))
}

fn refusals(r: &Rig) -> Vec<(Option<u32>, &'static str)> {
    r.io.events
        .iter()
        .filter_map(|e| match e {
            Telemetry::BodiesRefused { body_id, why, .. } => Some((*body_id, *why)),
            _ => None,
        })
        .collect()
}

/// A rig whose person was seen, far away, and which then resumed tracking.
fn seen_and_tracking() -> Rig {
    let mut r = rig();
    r.io.bodies.push_back(frame(person(), [4.0, 4.0], r.io.now));
    resumed(r)
}

#[test]
fn the_robot_stays_stopped_until_every_declared_body_has_been_seen() {
    let mut r = rig();
    for _ in 0..40 {
        assert_eq!(stop_reason(&r.tick(false)), Some(StopReason::WaitingForBodies));
    }
    assert!(r.io.published.iter().all(|c| c.mode == CommandMode::Stop as u8));
    r.io.bodies.push_back(frame(person(), [4.0, 4.0], r.io.now));
    // From the first pose after the body is seen, the usual run of valid poses.
    let resume = scenario().daemon.resume_after_valid_poses;
    for i in 1..resume {
        assert!(!r.acting(), "acted {i} poses after the body was seen");
    }
    assert!(r.acting(), "no TRACK {resume} poses after the body was seen");
    assert_eq!(r.safety().body_tally().bodies_accepted, 1);
}

#[test]
fn a_body_reported_but_not_tracked_is_not_seen() {
    let mut r = rig();
    let mut f = frame(person(), [4.0, 4.0], r.io.now);
    f.bodies[0].quality = 0;
    r.io.bodies.push_back(f);
    for _ in 0..40 {
        assert_eq!(stop_reason(&r.tick(false)), Some(StopReason::WaitingForBodies));
    }
    assert_eq!(r.safety().body_tally(), BodyTally::default(), "an untracked report was taken or refused");
}

#[test]
fn one_body_seen_of_two_declared_keeps_the_robot_stopped() {
    let mut r = rig_with(2);
    r.io.bodies.push_back(frame(person(), [4.0, 4.0], r.io.now));
    for _ in 0..40 {
        assert_eq!(stop_reason(&r.tick(false)), Some(StopReason::WaitingForBodies));
    }
    r.io.bodies.push_back(frame(person() + 1, [-4.0, 4.0], r.io.now));
    assert_eq!(resumed(r).safety().body_tally().bodies_accepted, 2);
}

#[test]
fn a_fault_while_waiting_for_a_body_is_the_reason() {
    let mut r = rig();
    assert_eq!(stop_reason(&r.tick(false)), Some(StopReason::WaitingForBodies));
    // Poses go on, the feedback stops: once it is stale, that is what the STOP says.
    let last_feedback = r.io.now;
    let max_age = (scenario().daemon.feedback_max_age_ms * 1e6) as u64;
    loop {
        r.io.now += FRAME;
        let reason = stop_reason(&r.pose_only(false));
        if r.io.now <= last_feedback + max_age {
            assert_eq!(reason, Some(StopReason::WaitingForBodies));
        } else {
            assert_eq!(reason, Some(StopReason::FeedbackStale));
            break;
        }
    }
    // Feedback again: the body is the reason once more.
    assert_eq!(stop_reason(&r.tick(false)), Some(StopReason::WaitingForBodies));
}

#[test]
fn without_declared_bodies_the_core_never_asks_for_them() {
    let mut r = resumed(Rig::of(scenario(), ControllerKind::Safe));
    assert!(r.acting());
    assert_eq!(r.io.bodies_asked, 0);
}

#[test]
fn a_frame_of_a_wrong_layout_or_count_is_refused_whole() {
    let mut r = rig();
    let good = frame(person(), [4.0, 4.0], r.io.now);
    r.io.bodies.push_back(BodiesFrame { layout_version: 99, ..good });
    r.io.bodies.push_back(BodiesFrame { count: 17, ..good });
    assert_eq!(stop_reason(&r.tick(false)), Some(StopReason::WaitingForBodies));
    assert_eq!(refusals(&r), [(None, "layout"), (None, "count")]);
    let t = r.safety().body_tally();
    assert_eq!((t.bodies_refused, t.bodies_accepted), (2, 0));
}

#[test]
fn a_measurement_not_finite_from_the_future_not_newer_or_undeclared_is_refused() {
    let mut r = rig();
    let tolerance = (scenario().daemon.future_tolerance_ms * 1e6) as u64;
    r.io.now += FRAME;
    let now = r.io.now;
    r.io.bodies.extend([
        frame(person(), [f64::NAN, 4.0], now),
        frame(person(), [4.0, 4.0], now + tolerance + 1),
        frame(person() + 1, [4.0, 4.0], now),
    ]);
    r.fresh_feedback();
    assert_eq!(
        stop_reason(&r.pose_only(false)),
        Some(StopReason::WaitingForBodies),
        "a refused one was taken"
    );
    // Exactly the tolerance after its receipt (at the next frame) is allowed; the same stamp
    // again is not newer.
    let limit = now + FRAME + tolerance;
    r.io.bodies.extend([frame(person(), [4.0, 4.0], limit), frame(person(), [4.0, 4.0], limit)]);
    r.tick(false);
    let p = Some(person());
    assert_eq!(
        refusals(&r),
        [
            (p, "not finite"),
            (p, "from the future"),
            (Some(person() + 1), "not a declared body"),
            (p, "not newer than the last")
        ]
    );
    let t = r.safety().body_tally();
    assert_eq!((t.bodies_refused, t.bodies_accepted), (4, 1));
}

#[test]
fn a_body_faster_than_its_class_is_counted_and_the_robot_brakes() {
    let mut r = seen_and_tracking();
    let before = r.tick(false);
    assert_ne!(before.last().map(|c| c.region), Some(ActiveRegion::Backup.code()), "braking already");
    // 1 m in one frame: far beyond 1.6 m/s plus twice the error bound.
    r.io.now += FRAME;
    r.io.bodies.push_back(frame(person(), [3.0, 4.0], r.io.now));
    r.fresh_feedback();
    let cmds = r.pose_only(false);
    assert_eq!(r.safety().body_tally().body_breaches, 1);
    assert!(r.io.events.iter().any(|e| matches!(e, Telemetry::BodyBreach { .. })));
    let c = cmds.last().expect("a command");
    assert_eq!((c.mode, c.region), (CommandMode::Track as u8, ActiveRegion::Backup.code()), "not the brake");
}

#[test]
fn a_body_unseen_past_its_class_limit_is_lost_at_that_instant_and_never_dropped() {
    let mut r = seen_and_tracking();
    let seen = r.io.now;
    r.io.bodies.push_back(frame(person(), [4.0, 4.0], seen));
    r.tick(false);
    let lost_after = (scenario().bodies.person.lost_after_ms * 1e6) as u64;
    // Each pose is captured at the rig's clock: up to the limit itself the body is not lost.
    while r.io.now + FRAME < seen + lost_after {
        r.tick(false);
        assert_eq!(r.safety().body_tally().bodies_lost, 0, "lost {} ns after it was seen", r.io.now - seen);
    }
    r.io.now = seen + lost_after - FRAME;
    r.tick(false);
    assert_eq!(r.safety().body_tally().bodies_lost, 0, "lost at the limit");
    // A nanosecond past it, it is.
    r.io.now = seen + lost_after + 1 - FRAME;
    r.tick(false);
    let t = r.safety().body_tally();
    assert_eq!((t.bodies_lost, t.bodies_left), (1, 0), "not lost a nanosecond past the limit");
    // Lost in the middle of the volume, it is not forgotten: counted once, and it stays.
    for _ in 0..10 {
        r.tick(false);
    }
    assert_eq!(r.safety().body_tally().bodies_lost, 1);
}

#[test]
fn a_run_with_bodies_replays_from_its_journal_bit_for_bit() {
    let mut r = rig();
    let person = person();
    // A person walking at 1 m/s, then jumping (a breach), every frame numbered.
    for k in 0..120u64 {
        let mut f = frame(person, [4.0 - 0.003 * k as f64, 4.0], r.io.now);
        if k >= 100 {
            f.bodies[0].x -= 1.0;
        }
        f.frame = k + 1;
        r.io.bodies.push_back(f);
        r.tick(false);
    }
    assert_eq!(r.safety().body_tally().body_breaches, 1, "the run has no breach to replay");
    let (journal, given) = (std::mem::take(&mut r.io.journal), std::mem::take(&mut r.io.given));
    assert!(journal.iter().any(|i| matches!(i, Input::Bodies(Some(_)))));
    let replayed = crate::journal::replay(&r.scenario, ControllerKind::Safe, &journal, &given).unwrap();
    assert_eq!(format!("{replayed:?}"), format!("{:?}", r.io.published), "not the same commands");
    // Without its bodies frames the recording does not replay: they were used.
    let without = crate::journal::Recorded { bodies: Default::default(), ..given };
    let e = crate::journal::replay(&r.scenario, ControllerKind::Safe, &journal, &without).unwrap_err();
    assert!(e.to_string().contains("a bodies frame"), "{e}");
}

#[test]
fn the_snapshot_carries_the_bodies_counts() {
    let mut r = seen_and_tracking();
    r.silence(1_000_000_000);
    let last =
        r.io.events
            .iter()
            .rev()
            .find_map(|e| if let Telemetry::Snapshot(s) = e { Some(*s) } else { None })
            .expect("a snapshot");
    assert_eq!(last.bodies, r.safety().body_tally());
    assert_eq!(last.bodies.bodies_accepted, 1);
}
