//! The messages. Every one is `#[repr(C)]`, `Copy`, fixed size, without pointers, with explicit
//! padding, and carries `layout_version` (also part of its iceoryx2 type name, so a process built
//! against another layout cannot even open the service). Times are `CLOCK_MONOTONIC` ns
//! ([`crate::clock`]); lengths in m, angles in rad, torques in N m.
//!
//! The layout tests (`tests/layout.rs`) pin size, alignment and every field offset. Each message
//! also serializes to JSON with its JSON Schema (the recorder's channels), field for field;
//! padding is left out, and the `u8` codes keep their numbers (plotting tools plot numbers only).

use iceoryx2::prelude::ZeroCopySend;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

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

/// A `u8` on the wire with named values: the enum, `ALL` (in wire order), `from_u8` (`None`
/// for a value no variant has) and `name` (for logs and tools).
macro_rules! wire_enum {
    ($(#[$m:meta])* pub enum $name:ident { $($(#[$vm:meta])* $variant:ident = $value:literal => $text:literal,)* }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq)]
        #[repr(u8)]
        pub enum $name {
            $($(#[$vm])* $variant = $value,)*
        }

        impl $name {
            pub const ALL: &[$name] = &[$($name::$variant),*];

            pub fn from_u8(v: u8) -> Option<Self> {
                Self::ALL.iter().copied().find(|x| *x as u8 == v)
            }

            pub fn name(self) -> &'static str {
                match self {
                    $($name::$variant => $text,)*
                }
            }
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
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, JsonSchema)]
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
    #[serde(skip)]
    pub _reserved: u32,
}
message!(MocapPose, version 1, topic "robot/mocap/pose", buffer 8, history 0);

/// Bodies one frame can carry: the scenario's `MAX_BODIES` (the daemon asserts they agree).
pub const BODIES_PER_FRAME: usize = 16;

/// One body's measurement in a [`BodiesFrame`].
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, JsonSchema)]
#[repr(C)]
#[type_name("robot::BodySample.v1")]
pub struct BodySample {
    /// The id the scenario gives the body (`[[mocap.vrpn.others]]`'s `body_id`; a simulated
    /// body's, `Scenario::declared_bodies`).
    pub body_id: u32,
    /// [`quality`] bits: without `VALID`, the body was reported but not tracked (no position).
    pub quality: u32,
    /// When the cameras captured it.
    pub capture_time_ns: u64,
    pub x: f64,
    pub y: f64,
}

/// The other tracked bodies (people, robots, objects) of one motion-capture frame: mocap-bridge
/// -> daemon. Every body the frame saw travels in one message, so that a short hiccup of the
/// transport loses the frame whole, never some of its bodies; a body not in `bodies[..count]`
/// has no news in this frame. Its own topic, so the daemon's pose stream holds the robot only.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, JsonSchema)]
#[repr(C)]
#[type_name("robot::BodiesFrame.v1")]
pub struct BodiesFrame {
    pub layout_version: u32,
    /// Entries of `bodies` in use.
    pub count: u32,
    /// The stream of the robot's poses these frames belong to.
    pub stream_id: u64,
    /// +1 per bodies frame of the stream.
    pub frame: u64,
    /// When the bridge published it.
    pub publish_time_ns: u64,
    pub bodies: [BodySample; BODIES_PER_FRAME],
}
message!(BodiesFrame, version 1, topic "robot/mocap/bodies", buffer 8, history 0);

impl BodiesFrame {
    /// The entries in use (none if `count` is out of range: the receiver refuses such a frame).
    pub fn samples(&self) -> &[BodySample] {
        self.bodies.get(..self.count as usize).unwrap_or(&[])
    }
}

wire_enum! {
    /// What the daemon asks of the motors.
    pub enum CommandMode {
        /// Apply `tau_l`, `tau_r`.
        Track = 0 => "TRACK",
        /// Brake to rest with the motor driver's own law (a fault or no valid data).
        Stop = 1 => "STOP",
        /// Parked at the goal: brake and hold.
        Hold = 2 => "HOLD",
    }
}

wire_enum! {
    /// Why the daemon is in STOP.
    pub enum StopReason {
        None = 0 => "none",
        /// No pose received yet.
        WaitingForPoses = 1 => "waiting-for-poses",
        /// No fresh pose within the pose deadline.
        PoseTimeout = 2 => "pose-timeout",
        /// Too many rejected poses in a row.
        TooManyRejections = 3 => "too-many-rejections",
        /// The control step took longer than its budget.
        ComputeOverrun = 4 => "compute-overrun",
        /// Wheel feedback missing or too old.
        FeedbackStale = 5 => "feedback-stale",
        /// The controller produced a non-finite command.
        InvalidOutput = 6 => "invalid-output",
        /// No input satisfies every constraint (contradicting obstacles).
        QpInfeasible = 7 => "qp-infeasible",
        /// The daemon is shutting down.
        Shutdown = 8 => "shutdown",
        /// The pose source ended its stream cleanly.
        SourceEnded = 9 => "source-ended",
        /// Faults cleared; waiting for the configured run of valid poses.
        Recovering = 10 => "recovering",
        /// The pose stream reset its numbering without a new stream id: stopped until the
        /// source restarts with a new one (an operator must look).
        StreamUntrusted = 11 => "stream-untrusted",
        /// A declared body (`[bodies]`, `[[mocap.vrpn.others]]`) has not been seen yet: the
        /// filter cannot know where it is.
        WaitingForBodies = 12 => "waiting-for-bodies",
    }
}

/// One wheel-torque command (daemon -> plant).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, JsonSchema)]
#[repr(C)]
#[type_name("robot::TorqueCommand.v3")]
pub struct TorqueCommand {
    pub layout_version: u32,
    /// [`CommandMode`].
    pub mode: u8,
    /// The controller's active region (`ActiveRegion::code`), 255 when none ran.
    pub region: u8,
    /// [`StopReason`] when `mode` is STOP.
    pub stop_reason: u8,
    #[serde(skip)]
    pub _pad: u8,
    /// +1 per command this daemon run published (a STOP replacing an overrun command takes its
    /// number), from 1; 0 for the STOP sent on the way out whatever the path.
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
    /// A TRACK command's torques may be applied until this instant and no later: the capture
    /// of its pose plus the daemon's `pose_max_age_ms`. The plant brakes when it passes, so a
    /// torque never rests on a pose older than that, whatever happens to the commands after it.
    pub valid_until_ns: u64,
    pub tau_l: f64,
    pub tau_r: f64,
    /// CBF value of the critical obstacle (NaN without obstacles).
    pub h: f64,
    /// CLF value `V` (NaN in the hold law and in STOP).
    pub v_lyap: f64,
}
message!(TorqueCommand, version 3, topic "robot/daemon/command", buffer 8, history 0);

wire_enum! {
    /// What the plant's motors are doing.
    pub enum PlantMode {
        /// No command accepted yet: braking.
        Idle = 0 => "idle",
        /// Applying commanded torques.
        Track = 1 => "track",
        /// Braking on a STOP or HOLD command.
        Brake = 2 => "brake",
        /// Braking because no valid command arrived within the watchdog timeout.
        Watchdog = 3 => "watchdog",
        /// Braking because the TRACK command in force passed its `valid_until_ns`.
        Expired = 4 => "expired",
        /// The motor controller reported an error or cannot be reached: its axes are idled (or
        /// out of reach). The daemon refuses such feedback, and stops once it goes stale.
        Fault = 5 => "fault",
    }
}

/// Wheel state as the motor drivers report it (plant -> daemon).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, JsonSchema)]
#[repr(C)]
#[type_name("robot::ActuatorFeedback.v1")]
pub struct ActuatorFeedback {
    pub layout_version: u32,
    /// [`PlantMode`].
    pub plant_mode: u8,
    /// 1 while the command watchdog has tripped.
    pub watchdog_tripped: u8,
    #[serde(skip)]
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
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, JsonSchema)]
#[repr(C)]
#[type_name("robot::PlantState.v1")]
pub struct PlantState {
    pub layout_version: u32,
    #[serde(skip)]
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
pub const REJECT_REASONS: usize = RejectReason::ALL.len();

wire_enum! {
    /// Why a pose was refused.
    pub enum RejectReason {
        /// Wrong layout version.
        Layout = 0 => "layout",
        /// The mocap system flagged the frame as not tracked.
        NotTracked = 1 => "not-tracked",
        NonFinite = 2 => "non-finite",
        /// Older than the maximum age on arrival.
        TooOld = 3 => "too-old",
        /// Captured in the future by more than the clock tolerance.
        FromTheFuture = 4 => "from-the-future",
        /// Frame number not above the last accepted one (or the stream reset its numbering).
        OutOfOrder = 5 => "out-of-order",
        /// Same frame number as the last accepted one.
        Repeated = 6 => "repeated",
        /// Capture time not after the last accepted one.
        TimeWentBackwards = 7 => "time-went-backwards",
        /// Position or heading changed faster than the robot can move.
        Jump = 8 => "jump",
        /// Frame number ahead of the last by more than the time between them allows.
        FrameJump = 9 => "frame-jump",
        /// From a stream that reset its numbering without a new stream id: never trusted again.
        UntrustedStream = 10 => "untrusted-stream",
    }
}

/// The daemon's health, published at a low rate.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize, JsonSchema)]
#[repr(C)]
#[type_name("robot::DaemonStatus.v3")]
pub struct DaemonStatus {
    pub layout_version: u32,
    /// Current [`CommandMode`].
    pub mode: u8,
    /// [`StopReason`] of the current or last STOP.
    pub stop_reason: u8,
    #[serde(skip)]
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
    /// Body measurements taken, and refused (not finite, from the future, not newer, an
    /// unknown body, or a whole frame of a wrong layout or count).
    pub bodies_accepted: u64,
    pub bodies_refused: u64,
    /// Measurements outside the disc the body's declared speed allows.
    pub body_breaches: u64,
    /// Bodies gone unseen past their class's `lost_after_ms` in the volume, and at its edge
    /// moving out (left).
    pub bodies_lost: u64,
    pub bodies_left: u64,
    /// Steps that braked for a body first seen (or seen again) in the way of the robot's brake.
    pub bodies_appeared_close: u64,
}
message!(DaemonStatus, version 3, topic "robot/daemon/status", buffer 4, history 1);
