//! The daemon's decision logic, free of transport: which poses to trust, when to stop, when to
//! resume, and the command for every fresh pose. The core ([`crate::core`]) calls it in the
//! one order of a wake-up, with the samples and clock readings its shell gives it.
//!
//! Modes: TRACK (the controller's torques), HOLD (parked: the plant brakes and holds) and STOP
//! (brake; a fault or no trustworthy data). STOP is entered at once on any fault and left only
//! after `resume_after_valid_poses` consecutive cycles with a valid pose and fresh feedback.

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use ipc_types::messages::{
    ActuatorFeedback, BodiesFrame, CommandMode, Message, MocapPose, PlantMode, RejectReason, StopReason,
    TorqueCommand, quality,
};

use crate::bodies::BodyIntake;
use crate::events::{BodyTally, Counters, Telemetry};
use crate::validation::{Limits, PoseValidator, ms_to_ns};
use controller::transform::{WheelSpeeds, body_velocity};
use controller::{ActiveRegion, Controller, ControllerKind, Measurement};

/// Region code of a command no controller step produced.
pub const NO_REGION: u8 = 255;

/// The daemon's timing and fallback parameters, in nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    pub pose_deadline_ns: u64,
    pub stop_repeat_ns: u64,
    pub feedback_max_age_ns: u64,
    pub pose_max_age_ns: u64,
    pub future_tolerance_ns: u64,
    pub compute_budget_ns: u64,
    pub max_consecutive_rejections: u32,
    pub resume_after_valid_poses: u32,
}

impl Params {
    pub fn new(d: &scenario::Daemon) -> Self {
        Self {
            pose_deadline_ns: ms_to_ns(d.pose_deadline_ms),
            stop_repeat_ns: ms_to_ns(d.stop_repeat_ms),
            feedback_max_age_ns: ms_to_ns(d.feedback_max_age_ms),
            pose_max_age_ns: ms_to_ns(d.pose_max_age_ms),
            future_tolerance_ns: ms_to_ns(d.future_tolerance_ms),
            compute_budget_ns: (d.compute_budget_us * 1e3).round() as u64,
            max_consecutive_rejections: d.max_consecutive_rejections,
            resume_after_valid_poses: d.resume_after_valid_poses,
        }
    }
}

/// How long after its pose's capture a TRACK of `kind` stays valid [ns]: a `safe` command for
/// its hold only (the period plus `safe.hold_allowance_ms`), the paper's for `pose_max_age_ms`.
pub fn command_validity_ns(scenario: &scenario::Scenario, kind: ControllerKind) -> u64 {
    match kind {
        ControllerKind::Safe => (scenario.safe.hold_s(scenario.timing.control_rate_hz) * 1e9) as u64,
        _ => ms_to_ns(scenario.daemon.pose_max_age_ms),
    }
}

pub struct SafetyLoop {
    p: Params,
    robot: scenario::Robot,
    torque_limit_nm: f64,
    /// Fastest wheel speed the robot's limits allow [rad/s]: faster feedback is a sensor fault.
    max_wheel_speed: f64,
    controller: Controller,
    validator: PoseValidator,
    mode: CommandMode,
    reason: StopReason,
    /// Poses are expected: from the first accepted pose until the source ends its stream.
    streaming: bool,
    /// The next instant at which a missing pose counts as a missed deadline: the pose deadline
    /// after the capture of the last accepted pose (capture, not receive: a pose that waited in
    /// a queue, or a daemon that was itself held up, must not push it forward).
    deadline_ns: u64,
    /// The newest accepted pose not yet controlled on, and when it was received.
    fresh: Option<(MocapPose, u64)>,
    feedback: Option<ActuatorFeedback>,
    /// The other tracked bodies: their discs for the `safe` filter.
    bodies: BodyIntake,
    valid_run: u32,
    consecutive_rejections: u32,
    /// A STOP must go out now (a fault was detected outside a control step).
    stop_now: bool,
    last_publish_ns: u64,
    seq: u64,
    counters: Counters,
    /// How long after its pose's capture a TRACK command stays valid. A `safe` command is verified
    /// for its hold only (the period plus `safe.hold_allowance_ms`): it expires there and the
    /// plant brakes with the law the filter verified. The paper's modes keep `pose_max_age_ms`.
    command_validity_ns: u64,
}

impl SafetyLoop {
    pub fn new(scenario: &scenario::Scenario, kind: ControllerKind) -> Self {
        Self {
            p: Params::new(&scenario.daemon),
            robot: scenario.robot,
            torque_limit_nm: scenario.actuator.torque_limit_nm,
            max_wheel_speed: scenario.max_wheel_speed_radps(),
            controller: Controller::new(kind, scenario),
            validator: PoseValidator::new(Limits::new(&scenario.daemon, scenario.timing.control_rate_hz)),
            mode: CommandMode::Stop,
            reason: StopReason::WaitingForPoses,
            streaming: false,
            deadline_ns: 0,
            fresh: None,
            feedback: None,
            bodies: BodyIntake::new(scenario),
            valid_run: 0,
            consecutive_rejections: 0,
            stop_now: true,
            last_publish_ns: 0,
            seq: 0,
            counters: Counters::default(),
            command_validity_ns: command_validity_ns(scenario, kind),
        }
    }

    pub fn mode(&self) -> CommandMode {
        self.mode
    }

    pub fn stop_reason(&self) -> StopReason {
        self.reason
    }

    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    pub fn body_tally(&self) -> BodyTally {
        self.bodies.tally()
    }

    /// The scenario declares other bodies: their frames are to be taken.
    pub fn takes_bodies(&self) -> bool {
        self.bodies.declared()
    }

    /// A bodies frame, taken at `received_ns`.
    pub fn bodies(&mut self, f: &BodiesFrame, received_ns: u64, sink: &mut impl FnMut(Telemetry)) {
        self.bodies.frame(f, received_ns, sink);
    }

    /// Wheel feedback, taken at `now_ns`: checked like a pose, and kept only if it passes (a
    /// refused sample is counted and logged, and the feedback goes stale if no good one follows).
    pub fn feedback(&mut self, fb: ActuatorFeedback, now_ns: u64, sink: &mut impl FnMut(Telemetry)) {
        let finite = [fb.wheel_speed_l, fb.wheel_speed_r, fb.v, fb.omega, fb.applied_tau_l, fb.applied_tau_r]
            .iter()
            .all(|x| x.is_finite());
        let why = if fb.layout_version != ActuatorFeedback::LAYOUT_VERSION {
            Some("layout")
        } else if fb.plant_mode == PlantMode::Fault as u8 {
            Some("motor controller fault")
        } else if !finite {
            Some("non-finite")
        } else if fb.wheel_speed_l.abs().max(fb.wheel_speed_r.abs()) > self.max_wheel_speed {
            Some("wheel speed out of range")
        } else if fb.time_ns > now_ns + self.p.future_tolerance_ns {
            Some("from the future")
        } else if self.feedback.is_some_and(|last| fb.time_ns < last.time_ns) {
            Some("older than the last")
        } else {
            None
        };
        match why {
            None => self.feedback = Some(fb),
            Some(why) => {
                self.counters.feedback_rejected += 1;
                sink(Telemetry::FeedbackRejected { seq: fb.seq, why, at_ns: now_ns });
            }
        }
    }

    /// One pose sample, taken from the subscriber at `received_ns`.
    pub fn pose(&mut self, pose: &MocapPose, received_ns: u64, sink: &mut impl FnMut(Telemetry)) {
        if pose.quality & quality::END_OF_STREAM != 0 {
            self.streaming = false;
            self.enter_stop(StopReason::SourceEnded, received_ns, sink);
            return;
        }
        match self.validator.check(pose, received_ns) {
            Err(reason) => {
                self.counters.poses_rejected += 1;
                self.counters.rejected_by_reason[reason as usize] += 1;
                self.consecutive_rejections += 1;
                self.valid_run = 0;
                sink(Telemetry::Rejected {
                    frame: pose.frame,
                    reason,
                    capture_ns: pose.capture_time_ns,
                    at_ns: received_ns,
                });
                if reason == RejectReason::UntrustedStream {
                    // Not a passing fault: it stays until the source restarts, so say so (once:
                    // the STOP is then repeated at its own period).
                    if self.mode != CommandMode::Stop || self.reason != StopReason::StreamUntrusted {
                        self.enter_stop(StopReason::StreamUntrusted, received_ns, sink);
                    }
                } else if self.consecutive_rejections >= self.p.max_consecutive_rejections {
                    self.enter_stop(StopReason::TooManyRejections, received_ns, sink);
                }
            }
            Ok(()) => {
                self.counters.poses_accepted += 1;
                self.consecutive_rejections = 0;
                // Taken after the deadline (the loop was held up between its deadline check and
                // this pose): a miss of its own, like any other.
                self.miss_deadline(received_ns, sink);
                self.streaming = true;
                // From this pose's capture; never back before a deadline already missed (the
                // queue of a held-up daemon would count the same silence once per pose).
                self.deadline_ns = self.deadline_ns.max(pose.capture_time_ns + self.p.pose_deadline_ns);
                if self.fresh.replace((*pose, received_ns)).is_some() {
                    self.counters.poses_superseded += 1;
                }
            }
        }
    }

    /// The command for the newest accepted pose, if one arrived since the last call.
    pub fn control(&mut self, sink: &mut impl FnMut(Telemetry)) -> Option<TorqueCommand> {
        let (pose, received) = self.fresh.take()?;
        let Some(fb) = self.feedback.filter(|f| {
            f.time_ns <= received + self.p.feedback_max_age_ns && received <= self.feedback_deadline_ns(f)
        }) else {
            self.counters.feedback_stale += 1;
            self.enter_stop(StopReason::FeedbackStale, received, sink);
            return Some(self.stop_command(self.reason, Some((&pose, received))));
        };
        if self.mode == CommandMode::Stop && !self.streaming {
            // A pose taken just before its stream's end (in the same wake-up): answered with the
            // STOP, and not counted towards the next stream's run of valid poses.
            return Some(self.stop_command(self.reason, Some((&pose, received))));
        }
        if !self.bodies.all_seen() {
            // Where an unseen body is, nothing can say: the robot stays stopped. The pose and
            // the feedback are good here (as for `Recovering`), so the body is the reason now.
            self.valid_run = 0;
            self.transition(CommandMode::Stop, StopReason::WaitingForBodies, received, sink);
            return Some(self.stop_command(StopReason::WaitingForBodies, Some((&pose, received))));
        }
        self.valid_run = self.valid_run.saturating_add(1);
        if self.mode == CommandMode::Stop {
            if self.valid_run < self.p.resume_after_valid_poses {
                self.transition(CommandMode::Stop, StopReason::Recovering, received, sink);
                return Some(self.stop_command(StopReason::Recovering, Some((&pose, received))));
            }
            // Fresh start for the controller: the robot may have moved while stopped, so the
            // angle branches are chosen anew (the note: reset of the estimator).
            self.controller.reset();
        }

        let (v, omega) =
            body_velocity(&self.robot, WheelSpeeds { left: fb.wheel_speed_l, right: fb.wheel_speed_r });
        if self.bodies.declared() {
            // The discs as they may have grown by the pose's capture (`docs/bodies.md`).
            self.bodies.hand_over(pose.capture_time_ns, &mut self.controller);
        }
        let out = self.controller.step(&Measurement { x: pose.x, y: pose.y, theta: pose.yaw, v, omega });
        if !out.torques.is_finite() {
            self.enter_stop(StopReason::InvalidOutput, received, sink);
            return Some(self.stop_command(self.reason, Some((&pose, received))));
        }
        if out.diag.qp_infeasible {
            self.enter_stop(StopReason::QpInfeasible, received, sink);
            return Some(self.stop_command(self.reason, Some((&pose, received))));
        }
        if out.torques.left.abs().max(out.torques.right.abs()) > self.torque_limit_nm {
            self.counters.saturated_commands += 1;
        }
        if out.diag.region == ActiveRegion::Backup {
            self.counters.backup_commands += 1;
        }
        if out.diag.backup_infeasible {
            self.counters.backup_infeasible += 1;
        }
        if out.diag.body_appeared_close {
            self.bodies.appeared_close();
        }
        let mode = if out.diag.region == ActiveRegion::Hold { CommandMode::Hold } else { CommandMode::Track };
        self.transition(mode, StopReason::None, received, sink);
        self.seq += 1;
        Some(TorqueCommand {
            layout_version: TorqueCommand::LAYOUT_VERSION,
            mode: mode as u8,
            region: out.diag.region.code(),
            stop_reason: StopReason::None as u8,
            seq: self.seq,
            pose_frame: pose.frame,
            pose_capture_time_ns: pose.capture_time_ns,
            pose_publish_time_ns: pose.publish_time_ns,
            pose_receive_time_ns: received,
            valid_until_ns: pose.capture_time_ns + self.command_validity_ns,
            tau_l: out.torques.left,
            tau_r: out.torques.right,
            h: out.diag.h,
            v_lyap: out.diag.v_lyap,
            ..Default::default()
        })
    }

    /// Stamps a command just before it is published: its publish time, and the compute time
    /// since its pose was received. A step over budget is a fault like any other: the command
    /// is replaced by STOP (acting on it would act on an old pose), counted, and leaving that
    /// STOP needs the run of valid poses.
    pub fn seal(
        &mut self,
        mut cmd: TorqueCommand,
        now_ns: u64,
        sink: &mut impl FnMut(Telemetry),
    ) -> TorqueCommand {
        if cmd.pose_receive_time_ns != 0 {
            cmd.compute_ns = now_ns.saturating_sub(cmd.pose_receive_time_ns);
            if cmd.compute_ns > self.p.compute_budget_ns && cmd.mode != CommandMode::Stop as u8 {
                self.counters.overruns += 1;
                self.enter_stop(StopReason::ComputeOverrun, now_ns, sink);
                cmd = TorqueCommand { compute_ns: cmd.compute_ns, ..self.stop_command_for(&cmd) };
            }
        }
        if cmd.mode == CommandMode::Stop as u8 {
            // This STOP is the one a fault asked for: no second one in the same wake-up.
            self.stop_now = false;
        }
        cmd.publish_time_ns = now_ns;
        self.last_publish_ns = now_ns;
        cmd
    }

    /// Deadlines: a missing pose stops the robot, and STOP is repeated while it lasts. Returns
    /// the STOP to publish now, if any.
    pub fn timers(&mut self, now_ns: u64, sink: &mut impl FnMut(Telemetry)) -> Option<TorqueCommand> {
        self.miss_deadline(now_ns, sink);
        // Feedback going stale stops the robot when it happens, not at the next pose.
        if self.mode != CommandMode::Stop
            && self.feedback.is_some_and(|f| now_ns > self.feedback_deadline_ns(&f))
        {
            self.counters.feedback_stale += 1;
            self.enter_stop(StopReason::FeedbackStale, now_ns, sink);
        }
        let repeat_due =
            self.mode == CommandMode::Stop && now_ns >= self.last_publish_ns + self.p.stop_repeat_ns;
        if std::mem::take(&mut self.stop_now) || repeat_due {
            return Some(self.stop_command(self.reason, None));
        }
        None
    }

    /// A missed pose deadline, if `now_ns` is past it: every deadline period that passed without
    /// a valid pose is counted and recorded, and the robot stops.
    fn miss_deadline(&mut self, now_ns: u64, sink: &mut impl FnMut(Telemetry)) {
        if !(self.streaming && now_ns >= self.deadline_ns) {
            return;
        }
        let periods = (now_ns - self.deadline_ns) / self.p.pose_deadline_ns + 1;
        self.counters.deadline_misses += periods;
        let since_ns = self.deadline_ns - self.p.pose_deadline_ns;
        sink(Telemetry::DeadlineMiss { since_ns, detected_ns: now_ns, periods });
        self.deadline_ns += periods * self.p.pose_deadline_ns;
        self.enter_stop(StopReason::PoseTimeout, now_ns, sink);
    }

    /// Until when the latest feedback counts as fresh.
    fn feedback_deadline_ns(&self, f: &ActuatorFeedback) -> u64 {
        f.time_ns + self.p.feedback_max_age_ns
    }

    /// When the loop must wake up at the latest, whatever arrives.
    pub fn next_wakeup_ns(&self) -> u64 {
        let mut t = u64::MAX;
        if self.streaming {
            t = t.min(self.deadline_ns);
        }
        if let Some(f) = self.feedback.filter(|_| self.mode != CommandMode::Stop) {
            t = t.min(self.feedback_deadline_ns(&f) + 1);
        }
        if self.mode == CommandMode::Stop || self.stop_now {
            t = t.min(self.last_publish_ns + self.p.stop_repeat_ns);
        }
        t
    }

    /// The command on shutdown.
    pub fn shutdown(&mut self, now_ns: u64, sink: &mut impl FnMut(Telemetry)) -> TorqueCommand {
        self.enter_stop(StopReason::Shutdown, now_ns, sink);
        self.stop_command(StopReason::Shutdown, None)
    }

    /// The STOP that replaces `cmd`, for the same pose and with its number: `cmd` is never
    /// published, so the numbers stay +1 per published command (a recorder counts a gap as a
    /// lost command).
    fn stop_command_for(&mut self, cmd: &TorqueCommand) -> TorqueCommand {
        let stop = self.stop_command(self.reason, None);
        self.seq = cmd.seq;
        TorqueCommand {
            seq: cmd.seq,
            pose_frame: cmd.pose_frame,
            pose_capture_time_ns: cmd.pose_capture_time_ns,
            pose_publish_time_ns: cmd.pose_publish_time_ns,
            pose_receive_time_ns: cmd.pose_receive_time_ns,
            ..stop
        }
    }

    fn stop_command(&mut self, reason: StopReason, pose: Option<(&MocapPose, u64)>) -> TorqueCommand {
        self.seq += 1;
        let (frame, capture, published, received) =
            pose.map_or((0, 0, 0, 0), |(p, r)| (p.frame, p.capture_time_ns, p.publish_time_ns, r));
        TorqueCommand {
            layout_version: TorqueCommand::LAYOUT_VERSION,
            mode: CommandMode::Stop as u8,
            region: NO_REGION,
            stop_reason: reason as u8,
            seq: self.seq,
            pose_frame: frame,
            pose_capture_time_ns: capture,
            pose_publish_time_ns: published,
            pose_receive_time_ns: received,
            h: f64::NAN,
            v_lyap: f64::NAN,
            ..Default::default()
        }
    }

    /// STOP for `reason`. While already stopped for a fault, that fault stays the reason (a
    /// second symptom of the same outage does not flap the reason once per frame); a fault
    /// during recovery, the end of the stream and shutdown do replace it.
    fn enter_stop(&mut self, reason: StopReason, at_ns: u64, sink: &mut impl FnMut(Telemetry)) {
        self.valid_run = 0;
        self.stop_now = true;
        if self.mode != CommandMode::Stop {
            self.counters.stop_events += 1;
        }
        let replaces = self.mode != CommandMode::Stop
            || matches!(
                self.reason,
                StopReason::Recovering | StopReason::WaitingForPoses | StopReason::WaitingForBodies
            )
            || matches!(reason, StopReason::SourceEnded | StopReason::Shutdown | StopReason::StreamUntrusted);
        if replaces {
            self.transition(CommandMode::Stop, reason, at_ns, sink);
        }
    }

    fn transition(
        &mut self,
        to: CommandMode,
        reason: StopReason,
        at_ns: u64,
        sink: &mut impl FnMut(Telemetry),
    ) {
        if self.mode != to || self.reason != reason {
            sink(Telemetry::Transition { from: self.mode, to, reason, at_ns });
            self.mode = to;
            self.reason = reason;
        }
    }
}
