//! The messages. Every one is `#[repr(C)]`, `Copy`, fixed size, without pointers, with explicit
//! padding, and carries `layout_version` (also part of its iceoryx2 type name, so a process built
//! against another layout cannot even open the service). Times are `CLOCK_MONOTONIC` ns
//! ([`crate::clock`]); lengths in m, angles in rad, torques in N m.
//!
//! The layout tests (`tests/layout.rs`) pin size, alignment and every field offset.

use iceoryx2::prelude::ZeroCopySend;

use crate::services::Qos;

/// A message type with its identity on the wire.
pub trait Message: ZeroCopySend + Copy + std::fmt::Debug + Default + 'static {
    /// Bumped whenever a field changes; a receiver rejects any other value.
    const LAYOUT_VERSION: u32;
    /// The topic it travels on (see [`crate::services`]).
    const TOPIC: &'static str;
    /// Its quality of service, the same for every process that opens the topic.
    const QOS: Qos;
}

/// Declares a type's topic and QoS: buffer depth and history (see [`crate::services`] for why).
#[macro_export]
macro_rules! message {
    ($t:ty, version $version:expr, topic $topic:expr, buffer $buffer:expr, history $history:expr) => {
        impl $crate::messages::Message for $t {
            const LAYOUT_VERSION: u32 = $version;
            const TOPIC: &'static str = $topic;
            const QOS: $crate::services::Qos = $crate::services::Qos::new($buffer, $history);
        }
    };
}

/// Bits of [`MocapPose::quality`].
pub mod quality {
    /// The motion-capture system tracked the body in this frame.
    pub const VALID: u32 = 1;
    /// The source is shutting down cleanly: no more frames follow (not a fault).
    pub const END_OF_STREAM: u32 = 2;
}

/// One motion-capture frame of one rigid body (mocap-bridge -> daemon).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("robot::MocapPose.v1")]
pub struct MocapPose {
    pub layout_version: u32,
    pub body_id: u32,
    /// Random per run of the source: frame numbers restart with a new stream.
    pub stream_id: u64,
    /// The motion-capture frame number, +1 per frame of the stream.
    pub frame: u64,
    /// When the cameras captured the frame.
    pub capture_time_ns: u64,
    /// When the bridge published it.
    pub publish_time_ns: u64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
    /// Heading in (-pi, pi].
    pub yaw: f64,
    /// [`quality`] bits.
    pub quality: u32,
    pub _reserved: u32,
}
message!(MocapPose, version 1, topic "robot/mocap/pose", buffer 8, history 0);

/// What the daemon asks of the motors.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum CommandMode {
    /// Apply `tau_l`, `tau_r`.
    Track = 0,
    /// Brake to rest with the motor driver's own law (a fault or no valid data).
    Stop = 1,
    /// Parked at the goal: brake and hold.
    Hold = 2,
}

impl TryFrom<u8> for CommandMode {
    type Error = u8;
    fn try_from(v: u8) -> Result<Self, u8> {
        match v {
            0 => Ok(Self::Track),
            1 => Ok(Self::Stop),
            2 => Ok(Self::Hold),
            other => Err(other),
        }
    }
}

/// Why the daemon is in STOP.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum StopReason {
    None = 0,
    /// No pose received yet.
    WaitingForPoses = 1,
    /// No fresh pose within the pose deadline.
    PoseTimeout = 2,
    /// Too many rejected poses in a row.
    TooManyRejections = 3,
    /// The control step took longer than its budget.
    ComputeOverrun = 4,
    /// Wheel feedback missing or too old.
    FeedbackStale = 5,
    /// The controller produced a non-finite command.
    InvalidOutput = 6,
    /// No input satisfies every constraint (contradicting obstacles).
    QpInfeasible = 7,
    /// The daemon is shutting down.
    Shutdown = 8,
    /// The pose source ended its stream cleanly.
    SourceEnded = 9,
    /// Faults cleared; waiting for the configured run of valid poses.
    Recovering = 10,
}

impl StopReason {
    pub const ALL: [StopReason; 11] = [
        Self::None,
        Self::WaitingForPoses,
        Self::PoseTimeout,
        Self::TooManyRejections,
        Self::ComputeOverrun,
        Self::FeedbackStale,
        Self::InvalidOutput,
        Self::QpInfeasible,
        Self::Shutdown,
        Self::SourceEnded,
        Self::Recovering,
    ];

    pub fn from_u8(v: u8) -> Option<Self> {
        Self::ALL.get(v as usize).copied()
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::None => "none",
            Self::WaitingForPoses => "waiting-for-poses",
            Self::PoseTimeout => "pose-timeout",
            Self::TooManyRejections => "too-many-rejections",
            Self::ComputeOverrun => "compute-overrun",
            Self::FeedbackStale => "feedback-stale",
            Self::InvalidOutput => "invalid-output",
            Self::QpInfeasible => "qp-infeasible",
            Self::Shutdown => "shutdown",
            Self::SourceEnded => "source-ended",
            Self::Recovering => "recovering",
        }
    }
}

/// One wheel-torque command (daemon -> plant).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("robot::TorqueCommand.v2")]
pub struct TorqueCommand {
    pub layout_version: u32,
    /// [`CommandMode`].
    pub mode: u8,
    /// The controller's active region (`ActiveRegion::code`), 255 when none ran.
    pub region: u8,
    /// [`StopReason`] when `mode` is STOP.
    pub stop_reason: u8,
    pub _pad: u8,
    /// +1 per command of this daemon run.
    pub seq: u64,
    /// The pose frame the command was computed from (0: none).
    pub pose_frame: u64,
    /// That pose's capture time.
    pub pose_capture_time_ns: u64,
    /// When the bridge published that pose.
    pub pose_publish_time_ns: u64,
    /// When the daemon took the pose from its subscriber.
    pub pose_receive_time_ns: u64,
    /// Receive to publish, i.e. the daemon's compute time for this command.
    pub compute_ns: u64,
    pub publish_time_ns: u64,
    pub tau_l: f64,
    pub tau_r: f64,
    /// CBF value of the critical obstacle (NaN without obstacles).
    pub h: f64,
    /// CLF value `V` (NaN in the hold law and in STOP).
    pub v_lyap: f64,
}
message!(TorqueCommand, version 2, topic "robot/daemon/command", buffer 8, history 0);

/// What the plant's motors are doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum PlantMode {
    /// No command accepted yet: braking.
    Idle = 0,
    /// Applying commanded torques.
    Track = 1,
    /// Braking on a STOP or HOLD command.
    Brake = 2,
    /// Braking because no valid command arrived within the watchdog timeout.
    Watchdog = 3,
}

impl PlantMode {
    pub fn from_u8(v: u8) -> Option<Self> {
        [Self::Idle, Self::Track, Self::Brake, Self::Watchdog].get(v as usize).copied()
    }
}

/// Wheel state as the motor drivers report it (plant -> daemon).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("robot::ActuatorFeedback.v1")]
pub struct ActuatorFeedback {
    pub layout_version: u32,
    /// [`PlantMode`].
    pub plant_mode: u8,
    /// 1 while the command watchdog has tripped.
    pub watchdog_tripped: u8,
    pub _pad: [u8; 2],
    pub seq: u64,
    /// When the wheel speeds were sampled.
    pub time_ns: u64,
    /// The last command the plant accepted, and when it arrived.
    pub last_command_seq: u64,
    pub last_command_receive_ns: u64,
    /// Commands refused (unknown mode, non-finite torque, bad layout, out of order).
    pub commands_rejected: u64,
    /// Wheel angular speeds [rad/s].
    pub wheel_speed_l: f64,
    pub wheel_speed_r: f64,
    /// The body velocities they imply.
    pub v: f64,
    pub omega: f64,
    /// Torques the motors produce now.
    pub applied_tau_l: f64,
    pub applied_tau_r: f64,
}
message!(ActuatorFeedback, version 1, topic "robot/plant/feedback", buffer 4, history 1);

/// The simulated robot's true state (plant -> simulated mocap source, evaluation).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("robot::PlantState.v1")]
pub struct PlantState {
    pub layout_version: u32,
    pub _pad: u32,
    pub seq: u64,
    /// The instant the state holds for.
    pub time_ns: u64,
    pub x: f64,
    pub y: f64,
    /// Continuous (not wrapped).
    pub theta: f64,
    pub v: f64,
    pub omega: f64,
}
message!(PlantState, version 1, topic "robot/plant/truth", buffer 4, history 1);

/// Number of [`RejectReason`]s, the length of [`DaemonStatus::rejected_by_reason`].
pub const REJECT_REASONS: usize = 9;

/// Why a pose was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum RejectReason {
    /// Wrong layout version.
    Layout = 0,
    /// The mocap system flagged the frame as not tracked.
    NotTracked = 1,
    NonFinite = 2,
    /// Older than the maximum age on arrival.
    TooOld = 3,
    /// Captured in the future by more than the clock tolerance.
    FromTheFuture = 4,
    /// Frame number not above the last accepted one.
    OutOfOrder = 5,
    /// Same frame number as the last accepted one.
    Repeated = 6,
    /// Capture time not after the last accepted one.
    TimeWentBackwards = 7,
    /// Position or heading changed faster than the robot can move.
    Jump = 8,
}

impl RejectReason {
    pub const ALL: [RejectReason; REJECT_REASONS] = [
        Self::Layout,
        Self::NotTracked,
        Self::NonFinite,
        Self::TooOld,
        Self::FromTheFuture,
        Self::OutOfOrder,
        Self::Repeated,
        Self::TimeWentBackwards,
        Self::Jump,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Self::Layout => "layout",
            Self::NotTracked => "not-tracked",
            Self::NonFinite => "non-finite",
            Self::TooOld => "too-old",
            Self::FromTheFuture => "from-the-future",
            Self::OutOfOrder => "out-of-order",
            Self::Repeated => "repeated",
            Self::TimeWentBackwards => "time-went-backwards",
            Self::Jump => "jump",
        }
    }
}

/// The daemon's health, published at a low rate.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("robot::DaemonStatus.v1")]
pub struct DaemonStatus {
    pub layout_version: u32,
    /// Current [`CommandMode`].
    pub mode: u8,
    /// [`StopReason`] of the current or last STOP.
    pub stop_reason: u8,
    pub _pad: [u8; 2],
    pub seq: u64,
    pub time_ns: u64,
    pub poses_accepted: u64,
    pub poses_rejected: u64,
    pub rejected_by_reason: [u64; REJECT_REASONS],
    /// Pose deadlines missed while poses were expected.
    pub deadline_misses: u64,
    /// Commands replaced by STOP because the step exceeded its budget.
    pub overruns: u64,
    /// Transitions into STOP.
    pub stop_events: u64,
    pub commands_published: u64,
    /// Telemetry records the real-time loop could not hand over (channel full).
    pub telemetry_dropped: u64,
    /// Compute time (receive to publish) over the last status period: p50, p99, max [ns].
    pub compute_p50_ns: u64,
    pub compute_p99_ns: u64,
    pub compute_max_ns: u64,
}
message!(DaemonStatus, version 1, topic "robot/daemon/status", buffer 4, history 1);
