//! The daemon's decision logic, free of transport: which poses to trust, when to stop, when to
//! resume, and the command for every fresh pose. The real-time loop ([`crate::runtime`]) feeds
//! it samples and clock readings and publishes what it returns; tests drive it directly.
//!
//! Modes: TRACK (the controller's torques), HOLD (parked: the plant brakes and holds) and STOP
//! (brake; a fault or no trustworthy data). STOP is entered at once on any fault and left only
//! after `resume_after_valid_poses` consecutive cycles with a valid pose and fresh feedback.

use ipc_types::messages::{
    ActuatorFeedback, CommandMode, Message, MocapPose, REJECT_REASONS, RejectReason, StopReason,
    TorqueCommand, quality,
};

use crate::controller::transform::{WheelSpeeds, body_velocity};
use crate::controller::{ActiveRegion, Controller, ControllerKind, Measurement};
use crate::validation::{Limits, PoseValidator, ms_to_ns};

/// Region code of a command no controller step produced.
pub const NO_REGION: u8 = 255;

/// The daemon's timing and fallback parameters, in nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Params {
    pub pose_deadline_ns: u64,
    pub stop_repeat_ns: u64,
    pub feedback_max_age_ns: u64,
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
            compute_budget_ns: (d.compute_budget_us * 1e3).round() as u64,
            max_consecutive_rejections: d.max_consecutive_rejections,
            resume_after_valid_poses: d.resume_after_valid_poses,
        }
    }
}

/// What the daemon counts (published in its status, written to its summary).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Counters {
    pub poses_accepted: u64,
    pub poses_rejected: u64,
    pub rejected_by_reason: [u64; REJECT_REASONS],
    /// Accepted poses overtaken by a newer one before the loop got to them.
    pub poses_superseded: u64,
    pub deadline_misses: u64,
    pub overruns: u64,
    pub stop_events: u64,
    pub feedback_stale: u64,
}

/// What the loop tells its telemetry thread. `Copy`, so handing it over never allocates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Telemetry {
    Command(TorqueCommand),
    Rejected {
        frame: u64,
        reason: RejectReason,
        at_ns: u64,
    },
    Transition {
        from: CommandMode,
        to: CommandMode,
        reason: StopReason,
        at_ns: u64,
    },
    /// The loop's counters, sent at the status rate.
    Snapshot(Snapshot),
}

/// The loop's state for the status message and the run summary.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Snapshot {
    #[serde(flatten)]
    pub counters: Counters,
    pub commands_published: u64,
    pub telemetry_dropped: u64,
    #[serde(skip)]
    pub mode: u8,
    #[serde(skip)]
    pub stop_reason: u8,
    #[serde(skip)]
    pub at_ns: u64,
}

pub struct SafetyLoop {
    p: Params,
    robot: scenario::Robot,
    controller: Controller,
    validator: PoseValidator,
    mode: CommandMode,
    reason: StopReason,
    /// Poses are expected: from the first accepted pose until the source ends its stream.
    streaming: bool,
    /// The next instant at which a missing pose counts as a missed deadline.
    deadline_ns: u64,
    /// The newest accepted pose not yet controlled on, and when it was received.
    fresh: Option<(MocapPose, u64)>,
    feedback: Option<ActuatorFeedback>,
    valid_run: u32,
    consecutive_rejections: u32,
    /// A STOP must go out now (a fault was detected outside a control step).
    stop_now: bool,
    last_publish_ns: u64,
    seq: u64,
    counters: Counters,
}

impl SafetyLoop {
    pub fn new(scenario: &scenario::Scenario, kind: ControllerKind) -> Self {
        Self {
            p: Params::new(&scenario.daemon),
            robot: scenario.robot,
            controller: Controller::new(kind, scenario),
            validator: PoseValidator::new(Limits::new(&scenario.daemon)),
            mode: CommandMode::Stop,
            reason: StopReason::WaitingForPoses,
            streaming: false,
            deadline_ns: 0,
            fresh: None,
            feedback: None,
            valid_run: 0,
            consecutive_rejections: 0,
            stop_now: true,
            last_publish_ns: 0,
            seq: 0,
            counters: Counters::default(),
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

    /// The latest wheel feedback.
    pub fn feedback(&mut self, fb: ActuatorFeedback) {
        if fb.layout_version == ActuatorFeedback::LAYOUT_VERSION {
            self.feedback = Some(fb);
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
                sink(Telemetry::Rejected { frame: pose.frame, reason, at_ns: received_ns });
                if self.consecutive_rejections >= self.p.max_consecutive_rejections {
                    self.enter_stop(StopReason::TooManyRejections, received_ns, sink);
                }
            }
            Ok(()) => {
                self.counters.poses_accepted += 1;
                self.consecutive_rejections = 0;
                self.streaming = true;
                self.deadline_ns = received_ns + self.p.pose_deadline_ns;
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
            f.time_ns <= received + self.p.feedback_max_age_ns
                && received.saturating_sub(f.time_ns) <= self.p.feedback_max_age_ns
        }) else {
            self.counters.feedback_stale += 1;
            self.enter_stop(StopReason::FeedbackStale, received, sink);
            return Some(self.stop_command(self.reason, Some((&pose, received))));
        };
        self.valid_run = self.valid_run.saturating_add(1);
        if self.mode == CommandMode::Stop {
            if !self.streaming {
                return Some(self.stop_command(self.reason, Some((&pose, received))));
            }
            if self.valid_run < self.p.resume_after_valid_poses {
                return Some(self.stop_command(StopReason::Recovering, Some((&pose, received))));
            }
            // Fresh start for the controller: the robot may have moved while stopped, so the
            // angle branches are chosen anew (the note: reset of the estimator).
            self.controller.reset();
        }

        let (v, omega) =
            body_velocity(&self.robot, WheelSpeeds { left: fb.wheel_speed_l, right: fb.wheel_speed_r });
        let out = self.controller.step(&Measurement { x: pose.x, y: pose.y, theta: pose.yaw, v, omega });
        if !out.torques.is_finite() {
            self.enter_stop(StopReason::InvalidOutput, received, sink);
            return Some(self.stop_command(self.reason, Some((&pose, received))));
        }
        if out.diag.qp_infeasible {
            self.enter_stop(StopReason::QpInfeasible, received, sink);
            return Some(self.stop_command(self.reason, Some((&pose, received))));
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
            tau_l: out.torques.left,
            tau_r: out.torques.right,
            h: out.diag.h,
            v_lyap: out.diag.v_lyap,
            ..Default::default()
        })
    }

    /// Stamps a command just before it is published: its publish time, and the compute time
    /// since its pose was received. A step over budget is replaced by STOP and counted (the late
    /// command is not sent: acting on it would act on an old pose).
    pub fn seal(&mut self, mut cmd: TorqueCommand, now_ns: u64) -> TorqueCommand {
        if cmd.pose_receive_time_ns != 0 {
            cmd.compute_ns = now_ns.saturating_sub(cmd.pose_receive_time_ns);
            if cmd.compute_ns > self.p.compute_budget_ns && cmd.mode != CommandMode::Stop as u8 {
                self.counters.overruns += 1;
                cmd.mode = CommandMode::Stop as u8;
                cmd.stop_reason = StopReason::ComputeOverrun as u8;
                cmd.tau_l = 0.0;
                cmd.tau_r = 0.0;
            }
        }
        cmd.publish_time_ns = now_ns;
        self.last_publish_ns = now_ns;
        cmd
    }

    /// Deadlines: a missing pose stops the robot, and STOP is repeated while it lasts. Returns
    /// the STOP to publish now, if any.
    pub fn timers(&mut self, now_ns: u64, sink: &mut impl FnMut(Telemetry)) -> Option<TorqueCommand> {
        if self.streaming && now_ns >= self.deadline_ns {
            // Count every deadline period that passed without a valid pose.
            let periods = (now_ns - self.deadline_ns) / self.p.pose_deadline_ns + 1;
            self.counters.deadline_misses += periods;
            self.deadline_ns += periods * self.p.pose_deadline_ns;
            self.valid_run = 0;
            self.enter_stop(StopReason::PoseTimeout, now_ns, sink);
        }
        let repeat_due =
            self.mode == CommandMode::Stop && now_ns >= self.last_publish_ns + self.p.stop_repeat_ns;
        if std::mem::take(&mut self.stop_now) || repeat_due {
            return Some(self.stop_command(self.reason, None));
        }
        None
    }

    /// When the loop must wake up at the latest, whatever arrives.
    pub fn next_wakeup_ns(&self) -> u64 {
        let mut t = u64::MAX;
        if self.streaming {
            t = t.min(self.deadline_ns);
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

    fn enter_stop(&mut self, reason: StopReason, at_ns: u64, sink: &mut impl FnMut(Telemetry)) {
        self.valid_run = 0;
        self.stop_now = true;
        if self.mode != CommandMode::Stop {
            self.counters.stop_events += 1;
        }
        if self.mode != CommandMode::Stop || self.reason != reason {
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
