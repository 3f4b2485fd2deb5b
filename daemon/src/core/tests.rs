//! The core driven through a scripted shell: every wake-up goes through [`DaemonCore::wake`],
//! in its one order, with the clock and the samples the test sets.

use std::collections::VecDeque;

use super::*;
use crate::events::{Input, Taken, Telemetry};
use crate::runtime::{bodies_id, feedback_id, pose_id};
use ipc_types::messages::{ActuatorFeedback, CommandMode, Message, StopReason, quality};

const FRAME: u64 = 3_030_303;
const T0: u64 = 10_000_000_000;

fn scenario() -> scenario::Scenario {
    scenario::Scenario::load(concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper-experiment.toml"))
        .unwrap()
}

/// A shell whose clock and queues the test sets.
#[derive(Default)]
struct Script {
    now: u64,
    poses: VecDeque<MocapPose>,
    feedback: VecDeque<ActuatorFeedback>,
    bodies: VecDeque<BodiesFrame>,
    /// Times the core asked for a bodies frame.
    bodies_asked: u64,
    published: Vec<TorqueCommand>,
    events: Vec<Telemetry>,
    /// Added to the clock after each control step: its compute time.
    step_ns: u64,
    /// What the core was given, as the real shell journals it, and the samples by their names:
    /// what a replay needs.
    journal: Vec<Input>,
    given: crate::journal::Recorded,
}

impl Script {
    /// A sample handed to the core now (or none left): journalled as the real shell does, and
    /// kept by its name for a replay.
    fn taken<T: Copy>(
        &mut self,
        sample: Option<T>,
        id: fn(&T) -> crate::events::SampleId,
        input: fn(Option<Taken>) -> Input,
        given: fn(
            &mut crate::journal::Recorded,
        ) -> &mut std::collections::BTreeMap<crate::events::SampleId, T>,
    ) -> Option<(T, u64)> {
        self.journal.push(input(sample.as_ref().map(|s| Taken { id: id(s), at_ns: self.now })));
        let s = sample?;
        given(&mut self.given).insert(id(&s), s);
        Some((s, self.now))
    }
}

impl DaemonIo for Script {
    fn now_ns(&mut self) -> u64 {
        self.journal.push(Input::Clock(self.now));
        self.now
    }
    fn next_pose(&mut self) -> Option<(MocapPose, u64)> {
        let p = self.poses.pop_front();
        self.taken(p, pose_id, Input::Pose, |g| &mut g.poses)
    }
    fn next_feedback(&mut self) -> Option<(ActuatorFeedback, u64)> {
        let f = self.feedback.pop_front();
        self.taken(f, feedback_id, Input::Feedback, |g| &mut g.feedback)
    }
    fn next_bodies(&mut self) -> Option<(BodiesFrame, u64)> {
        self.bodies_asked += 1;
        let b = self.bodies.pop_front();
        self.taken(b, bodies_id, Input::Bodies, |g| &mut g.bodies)
    }
    fn publish(&mut self, cmd: &TorqueCommand) {
        self.published.push(*cmd);
    }
    fn telemetry(&mut self, event: Telemetry) {
        self.events.push(event);
    }
    fn after_step(&mut self, _step: u64) {
        self.now += self.step_ns;
    }
    fn transport_counts(&self) -> TransportCounts {
        TransportCounts::default()
    }
}

struct Rig {
    core: DaemonCore,
    io: Script,
    frame: u64,
    scenario: scenario::Scenario,
}

impl Rig {
    fn new() -> Self {
        Self::with(scenario())
    }

    fn with(s: scenario::Scenario) -> Self {
        Self::of(s, ControllerKind::ClfCbfQp)
    }

    fn of(s: scenario::Scenario, kind: ControllerKind) -> Self {
        Self {
            core: DaemonCore::new(&s, kind),
            io: Script { now: T0, ..Default::default() },
            frame: 0,
            scenario: s,
        }
    }

    fn safety(&self) -> &SafetyLoop {
        self.core.safety()
    }

    /// One frame: fresh feedback and a pose (valid unless `bad`), taken in one wake-up.
    fn tick(&mut self, bad: bool) -> Vec<TorqueCommand> {
        self.io.now += FRAME;
        self.fresh_feedback();
        self.pose_only(bad)
    }

    /// A frame's pose without new feedback.
    fn pose_only(&mut self, bad: bool) -> Vec<TorqueCommand> {
        let pose = self.next_pose(self.io.now, bad);
        self.wake_up(&[pose])
    }

    /// The stream's next frame, captured at `capture_ns`.
    fn next_pose(&mut self, capture_ns: u64, bad: bool) -> MocapPose {
        self.frame += 1;
        MocapPose {
            layout_version: MocapPose::LAYOUT_VERSION,
            stream_id: 1,
            frame: self.frame,
            capture_time_ns: capture_ns,
            x: if bad { f64::NAN } else { -1.0 },
            y: 1.0,
            quality: quality::VALID,
            ..Default::default()
        }
    }

    /// Wheel feedback stamped now, taken at the next wake-up.
    fn fresh_feedback(&mut self) {
        self.io.feedback.push_back(ActuatorFeedback {
            layout_version: ActuatorFeedback::LAYOUT_VERSION,
            time_ns: self.io.now,
            ..Default::default()
        });
    }

    fn transitions(&self) -> usize {
        self.io.events.iter().filter(|e| matches!(e, Telemetry::Transition { .. })).count()
    }

    /// One wake-up of the core with `poses` waiting; the commands it published.
    fn wake_up(&mut self, poses: &[MocapPose]) -> Vec<TorqueCommand> {
        self.io.poses.extend(poses.iter().copied());
        let before = self.io.published.len();
        self.io.journal.push(Input::Wake);
        self.core.wake(&mut self.io);
        self.io.published[before..].to_vec()
    }

    /// Time passes with nothing arriving.
    fn silence(&mut self, ns: u64) -> Vec<TorqueCommand> {
        self.io.now += ns;
        self.wake_up(&[])
    }

    fn acting(&mut self) -> bool {
        let cmds = self.tick(false);
        cmds.iter().any(|c| c.mode == CommandMode::Track as u8)
    }
}

fn resumed_rig() -> Rig {
    resumed(Rig::new())
}

fn resumed(mut r: Rig) -> Rig {
    for _ in 0..40 {
        r.tick(false);
    }
    assert_eq!(r.safety().mode(), CommandMode::Track);
    r
}

#[test]
fn starts_stopped_and_tracks_after_the_run_of_valid_poses() {
    let mut r = Rig::new();
    let resume = scenario().daemon.resume_after_valid_poses;
    for i in 1..resume {
        assert!(!r.acting(), "acted after {i} poses");
    }
    assert!(r.acting(), "no TRACK after {resume} valid poses");
}

#[test]
fn missing_poses_stop_at_the_deadline_and_repeat() {
    let mut r = resumed_rig();
    assert!(r.silence(9_000_000).is_empty(), "STOP before the deadline");
    let stop = r.silence(1_100_000);
    assert_eq!(stop.len(), 1);
    assert_eq!(stop[0].stop_reason, StopReason::PoseTimeout as u8);
    assert_eq!(r.safety().counters().deadline_misses, 1);
    let repeated = r.silence(10_000_000);
    assert_eq!(repeated.first().map(|c| c.mode), Some(CommandMode::Stop as u8), "STOP not repeated");
}

#[test]
fn rejected_poses_stop_after_the_configured_run() {
    // With the default 10 ms deadline the pose timeout comes first (three frames); a longer
    // deadline lets the run of rejections decide.
    let mut s = scenario();
    s.daemon.pose_deadline_ms = 100.0;
    let mut r = resumed(Rig::with(s));
    let max = scenario().daemon.max_consecutive_rejections;
    for _ in 1..max {
        assert!(r.tick(true).is_empty(), "a rejected pose produced a command");
    }
    let stop = r.tick(true);
    assert_eq!(stop[0].stop_reason, StopReason::TooManyRejections as u8);
    assert_eq!(r.safety().counters().poses_rejected, max as u64);
}

#[test]
fn stale_feedback_stops_by_its_own_deadline() {
    let mut r = resumed_rig();
    // Feedback stops while poses go on: the STOP comes when the feedback expires, between
    // two poses, not at the next one.
    let last_fb = r.io.now;
    let max_age = (scenario().daemon.feedback_max_age_ms * 1e6) as u64;
    while r.io.now + FRAME <= last_fb + max_age {
        r.io.now += FRAME;
        assert!(r.pose_only(false).iter().all(|c| c.mode == CommandMode::Track as u8));
    }
    assert_eq!(r.core.next_wakeup_ns(), last_fb + max_age + 1);
    let stop = r.silence(last_fb + max_age + 1 - r.io.now);
    assert_eq!(stop[0].stop_reason, StopReason::FeedbackStale as u8);
}

#[test]
fn an_overrun_replaces_the_command_by_stop() {
    let mut r = resumed_rig();
    // One step takes a nanosecond over the budget (the shell's compute time shows between the
    // step and its seal).
    let budget = (scenario().daemon.compute_budget_us * 1e3) as u64;
    r.io.step_ns = budget + 1;
    let cmds = r.tick(false);
    r.io.step_ns = 0;
    let replaced = cmds.iter().find(|c| c.stop_reason == StopReason::ComputeOverrun as u8).expect("no STOP");
    assert_eq!(replaced.mode, CommandMode::Stop as u8);
    assert_eq!(replaced.compute_ns, budget + 1);
    assert_eq!(replaced.pose_frame, r.frame, "the STOP answers the pose of the command it replaces");
    let numbers: Vec<u64> = r.io.published.iter().map(|c| c.seq).collect();
    assert!(numbers.windows(2).all(|w| w[1] == w[0] + 1), "commands numbered +1 per published one");
    assert!(cmds.iter().all(|c| c.mode == CommandMode::Stop as u8), "a late command went out: {cmds:?}");
    assert_eq!(r.safety().counters().overruns, 1);
    // A fault like any other: the mode is STOP, it counts as a stop, and leaving it needs
    // the run of valid poses.
    assert_eq!(r.safety().mode(), CommandMode::Stop);
    assert_eq!(r.safety().counters().stop_events, 1);
    for i in 1..scenario().daemon.resume_after_valid_poses {
        assert!(!r.acting(), "acted {i} poses after an overrun");
    }
    assert!(r.acting());
}

#[test]
fn a_step_just_inside_the_budget_is_published() {
    let mut r = resumed_rig();
    r.io.step_ns = (scenario().daemon.compute_budget_us * 1e3) as u64;
    let cmds = r.tick(false);
    assert_eq!(cmds.len(), 1);
    assert_eq!(cmds[0].mode, CommandMode::Track as u8);
    assert_eq!(r.safety().counters().overruns, 0);
}

#[test]
fn bad_wheel_feedback_is_refused_counted_and_never_used() {
    let mut r = resumed_rig();
    let good = ActuatorFeedback {
        layout_version: ActuatorFeedback::LAYOUT_VERSION,
        time_ns: r.io.now,
        ..Default::default()
    };
    let bad = [
        ActuatorFeedback { wheel_speed_l: f64::NAN, ..good },
        ActuatorFeedback { wheel_speed_r: 1e4, ..good },
        ActuatorFeedback { time_ns: r.io.now + 50_000_000, ..good },
        ActuatorFeedback { time_ns: r.io.now - 1, ..good },
        ActuatorFeedback { layout_version: 99, ..good },
    ];
    r.io.feedback.extend(bad);
    r.wake_up(&[]);
    assert_eq!(r.safety().counters().feedback_rejected, bad.len() as u64);
    // Only bad feedback from here on: it goes stale and the daemon stops.
    let max_age = (scenario().daemon.feedback_max_age_ms * 1e6) as u64;
    let end = r.io.now + max_age + 2 * FRAME;
    while r.io.now < end {
        r.io.now += FRAME;
        r.io.feedback.push_back(ActuatorFeedback { wheel_speed_l: f64::INFINITY, time_ns: r.io.now, ..good });
        r.pose_only(false);
    }
    assert_eq!(r.safety().mode(), CommandMode::Stop);
    assert_eq!(r.safety().stop_reason(), StopReason::FeedbackStale);
}

#[test]
fn a_pose_that_waited_in_a_queue_does_not_push_the_deadline_forward() {
    let mut r = resumed_rig();
    // Captured one frame after the last, received 5 ms after its capture (still inside the
    // last pose's deadline, so no miss yet).
    r.io.now += FRAME;
    let capture = r.io.now;
    r.io.now += 5_000_000;
    r.fresh_feedback();
    let p = r.next_pose(capture, false);
    r.wake_up(&[p]);
    let deadline = capture + (scenario().daemon.pose_deadline_ms * 1e6) as u64;
    assert!(r.core.next_wakeup_ns() <= deadline);
    let stop = r.silence(deadline - r.io.now);
    assert_eq!(stop.first().map(|c| c.stop_reason), Some(StopReason::PoseTimeout as u8));
}

#[test]
fn a_daemon_woken_past_its_deadline_stops_before_acting_on_its_queue() {
    let mut r = resumed_rig();
    // Held up for 100 ms (SIGSTOP, a paused machine); meanwhile poses queued up, the newest
    // captured just now, and feedback is fresh.
    r.io.now += 100_000_000;
    r.fresh_feedback();
    let queued: Vec<MocapPose> = (0..3).rev().map(|k| r.next_pose(r.io.now - k * FRAME, false)).collect();
    let cmds = r.wake_up(&queued);
    assert!(cmds.iter().all(|c| c.mode == CommandMode::Stop as u8), "acted at once: {cmds:?}");
    assert_eq!(cmds[0].stop_reason, StopReason::PoseTimeout as u8);
    assert!(r.safety().counters().deadline_misses >= 9, "{:?}", r.safety().counters());
    assert!(
        r.io.events.iter().any(|e| matches!(e, Telemetry::DeadlineMiss { periods, .. } if *periods >= 9))
    );
    for i in 2..scenario().daemon.resume_after_valid_poses {
        assert!(!r.acting(), "acted {i} poses after the stall");
    }
    assert!(r.acting());
}

#[test]
fn a_stop_entered_in_the_control_step_is_published_once() {
    let mut r = Rig::new();
    assert_eq!(r.silence(0).len(), 1, "the first wake-up sends the initial STOP");
    // A pose without any wheel feedback: the control step stops (feedback stale).
    r.io.now += FRAME;
    let cmds = r.pose_only(false);
    assert_eq!(cmds.len(), 1, "{cmds:?}");
    assert_eq!(cmds[0].stop_reason, StopReason::FeedbackStale as u8);
}

#[test]
fn one_outage_is_one_transition_and_recovering_is_the_reason_while_it_clears() {
    let mut r = resumed_rig();
    let before = r.transitions();
    // 200 ms of rejected frames: the deadline and the run of rejections both fire, again
    // and again; the reason stays that of the first.
    for _ in 0..66 {
        r.tick(true);
    }
    assert_eq!(r.transitions() - before, 1, "{:?}", &r.io.events[before..]);
    assert_eq!(r.safety().stop_reason(), StopReason::PoseTimeout);
    r.tick(false);
    assert_eq!(r.safety().stop_reason(), StopReason::Recovering);
    assert_eq!(r.safety().mode(), CommandMode::Stop);
}

#[test]
fn end_of_stream_stops_at_once_without_a_deadline_miss() {
    let mut r = resumed_rig();
    let end = MocapPose {
        layout_version: MocapPose::LAYOUT_VERSION,
        quality: quality::END_OF_STREAM,
        ..Default::default()
    };
    let stop = r.wake_up(&[end]);
    assert_eq!(stop.len(), 1);
    assert_eq!(stop[0].stop_reason, StopReason::SourceEnded as u8);
    r.silence(100_000_000);
    assert_eq!(r.safety().counters().deadline_misses, 0);
}

#[test]
fn the_status_snapshot_comes_at_its_rate() {
    let mut r = Rig::new();
    let snapshots = |r: &Rig| r.io.events.iter().filter(|e| matches!(e, Telemetry::Snapshot(_))).count();
    r.silence(0);
    assert_eq!(snapshots(&r), 1, "the first wake-up sends one");
    let period = (1e9 / scenario().daemon.status_rate_hz) as u64;
    r.silence(period - 1);
    assert_eq!(snapshots(&r), 1);
    r.silence(1);
    assert_eq!(snapshots(&r), 2);
}

#[test]
fn shutdown_publishes_a_stop_and_the_last_snapshot() {
    let mut r = resumed_rig();
    let published = r.core.published();
    let last = r.core.shutdown(&mut r.io);
    let stop = r.io.published.last().unwrap();
    assert_eq!(stop.mode, CommandMode::Stop as u8);
    assert_eq!(stop.stop_reason, StopReason::Shutdown as u8);
    assert_eq!(last.commands_published, published + 1);
    assert_eq!(r.io.events.last(), Some(&Telemetry::Snapshot(last)));
}

/// Found by the random schedules (seed 622, `term:mocap-bridge`): the bridge's last frame and its
/// end-of-stream frame taken in one wake-up made the last frame count towards the next stream's
/// run, which then acted after 32 valid poses instead of 33.
#[test]
fn a_pose_taken_with_its_streams_end_does_not_count_towards_the_next_stream() {
    let mut r = resumed_rig();
    r.io.now += FRAME;
    r.fresh_feedback();
    let last = r.next_pose(r.io.now, false);
    let end = MocapPose { quality: quality::END_OF_STREAM, ..last };
    let cmds = r.wake_up(&[last, end]);
    assert!(cmds.iter().all(|c| c.stop_reason == StopReason::SourceEnded as u8), "{cmds:?}");
    // A new stream: the whole run of valid poses again.
    r.frame = 0;
    let resume = scenario().daemon.resume_after_valid_poses;
    for i in 1..resume {
        let mut p = r.next_pose(r.io.now + FRAME, false);
        r.io.now += FRAME;
        r.fresh_feedback();
        p.stream_id = 2;
        let cmds = r.wake_up(&[p]);
        assert!(cmds.iter().all(|c| c.mode == CommandMode::Stop as u8), "acted after {i} poses");
    }
    let mut p = r.next_pose(r.io.now + FRAME, false);
    r.io.now += FRAME;
    r.fresh_feedback();
    p.stream_id = 2;
    assert!(r.wake_up(&[p]).iter().any(|c| c.mode == CommandMode::Track as u8));
}

mod bodies;
