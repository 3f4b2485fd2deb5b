//! What the daemon's core says: its counters, the events it hands to telemetry, the snapshot of
//! its state, and the journal of what its shell gave it ([`Input`]).

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use ipc_types::messages::{CommandMode, REJECT_REASONS, RejectReason, StopReason, TorqueCommand};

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
    /// Wheel feedback refused: wrong layout, non-finite, out of range, from the future or not
    /// newer than the last.
    pub feedback_rejected: u64,
    /// Commands with a torque beyond the actuator's limit (the motors will saturate, and the
    /// barrier condition the controller computed no longer holds as computed).
    pub saturated_commands: u64,
    /// `safe`: commands the filter limited with its braking backup, and commands for which not
    /// even braking passed its check (the brake was sent).
    pub backup_commands: u64,
    pub backup_infeasible: u64,
}

/// What the daemon counts of the other tracked bodies (`docs/bodies.md`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct BodyTally {
    pub bodies_accepted: u64,
    /// Measurements refused (not finite, from the future, not newer than the body's last, of
    /// an undeclared body) and whole frames refused (a wrong layout or count).
    pub bodies_refused: u64,
    /// Measurements outside the disc the body's declared speed allows: the robot braked.
    pub body_breaches: u64,
    /// Bodies gone unseen past their class's `lost_after_ms` inside the volume (their discs
    /// keep growing), and at its edge moving out (they left).
    pub bodies_lost: u64,
    pub bodies_left: u64,
    /// Steps that braked for a body first seen (or seen again) in the way of the brake.
    pub bodies_appeared_close: u64,
}

/// What the core tells its telemetry thread. `Copy`, so handing it over never allocates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Telemetry {
    Command(TorqueCommand),
    Rejected {
        frame: u64,
        reason: RejectReason,
        capture_ns: u64,
        at_ns: u64,
    },
    FeedbackRejected {
        seq: u64,
        why: &'static str,
        at_ns: u64,
    },
    Transition {
        from: CommandMode,
        to: CommandMode,
        reason: StopReason,
        at_ns: u64,
    },
    /// No pose was accepted between `since_ns` (the capture of the last accepted pose, or the
    /// previous missed deadline) and `detected_ns`: `periods` pose deadlines passed.
    DeadlineMiss {
        since_ns: u64,
        detected_ns: u64,
        periods: u64,
    },
    /// A bodies frame refused whole (`body_id` none), or `count` of its measurements, the
    /// first of them `body_id`'s: one event per frame, however many bodies it carries.
    BodiesRefused {
        frame: u64,
        body_id: Option<u32>,
        why: &'static str,
        count: u32,
        at_ns: u64,
    },
    /// `count` bodies of a frame measured outside the disc their declared speed allows, the
    /// farthest `excess_m` outside (`body_id`'s).
    BodyBreach {
        body_id: u32,
        excess_m: f64,
        count: u32,
        at_ns: u64,
    },
    /// The loop's counters, sent at the status rate.
    Snapshot(Snapshot),
    /// What the shell gave the core (sent by the shell, never by the core): the journal a replay
    /// feeds back to reproduce a run's commands.
    Input(Input),
}

/// The loop's state for the status message and the run summary.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Snapshot {
    #[serde(flatten)]
    pub counters: Counters,
    #[serde(flatten)]
    pub bodies: BodyTally,
    pub commands_published: u64,
    pub telemetry_dropped: u64,
    /// Samples refused because a publisher other than this run's bridge (or plant) sent them.
    pub poses_from_unpaired: u64,
    pub feedback_from_unpaired: u64,
    pub bodies_from_unpaired: u64,
    #[serde(skip)]
    pub mode: u8,
    #[serde(skip)]
    pub stop_reason: u8,
    #[serde(skip)]
    pub at_ns: u64,
}

/// One answer the core got from its shell, in the order it asked ([`crate::core::DaemonIo`]),
/// and where each wake-up began: what the real process journals (`inputs.bin` in its run
/// directory, [`crate::journal`]). Given back in order with the messages the run recorded, they
/// make the core publish the same commands again, bit for bit.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Input {
    /// [`crate::core::DaemonCore::wake`] begins.
    Wake,
    /// [`crate::core::DaemonCore::shutdown`] begins.
    Shutdown,
    /// A clock reading.
    Clock(u64),
    /// A pose taken, or none left.
    Pose(Option<Taken>),
    /// A wheel feedback taken, or none left.
    Feedback(Option<Taken>),
    /// A bodies frame taken, or none left (asked only where the scenario declares bodies).
    Bodies(Option<Taken>),
}

/// A sample the core took: named as its recording names it (a pose by its frame and publish
/// stamp, a feedback by its number and stamp), and when it was taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Taken {
    pub id: SampleId,
    pub at_ns: u64,
}

/// A sample's name in a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct SampleId {
    pub number: u64,
    pub stamp_ns: u64,
}
