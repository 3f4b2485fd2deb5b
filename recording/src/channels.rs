//! One channel per topic: the topic's name with a leading `/` (the convention of Foxglove and
//! PlotJuggler), JSON messages, and the message type's JSON Schema as the channel's schema.

use ipc_types::messages::{
    ActuatorFeedback, BodiesFrame, DaemonStatus, Message, MocapPose, PlantState, TorqueCommand,
};
use schemars::JsonSchema;
use serde::Serialize;

/// A recording's name in its run directory.
pub const FILE: &str = "run.mcap";

/// The message encoding of every channel of the system's own messages.
pub const JSON: &str = "json";
/// The schema encoding of those channels.
pub const JSON_SCHEMA: &str = "jsonschema";
/// The metadata record that holds the run's scenario (key `toml`: the file's text, `path`:
/// where it was read).
pub const SCENARIO_METADATA: &str = "scenario";
/// The metadata record of the recording's clock (key `unix_minus_monotonic_ns`): log times are
/// the messages' own `CLOCK_MONOTONIC` stamps plus this offset, so tools show wall-clock time;
/// the payloads keep the monotonic stamps.
pub const CLOCK_METADATA: &str = "clock";

/// A message the recorder writes as it travels.
pub trait Recorded: Message + Serialize + JsonSchema {
    /// The instant the message speaks for (its publish or sample stamp): its log and publish
    /// time in the recording.
    fn stamp_ns(&self) -> u64;
    /// Its publisher's number, +1 per message, where it has one: a gap is a message the
    /// recorder lost. `None` for poses, whose frame numbers also skip frames never published.
    fn seq(&self) -> Option<u64>;
}

/// The channel's topic in a recording.
pub fn topic<T: Message>() -> String {
    format!("/{}", T::TOPIC)
}

/// The name of a message type's schema, `robot.<Type>`.
pub fn schema_name<T: JsonSchema>() -> String {
    format!("robot.{}", T::schema_name())
}

impl Recorded for MocapPose {
    fn stamp_ns(&self) -> u64 {
        self.publish_time_ns
    }
    fn seq(&self) -> Option<u64> {
        None
    }
}

impl Recorded for BodiesFrame {
    fn stamp_ns(&self) -> u64 {
        self.publish_time_ns
    }
    fn seq(&self) -> Option<u64> {
        None
    }
}

impl Recorded for TorqueCommand {
    fn stamp_ns(&self) -> u64 {
        self.publish_time_ns
    }
    fn seq(&self) -> Option<u64> {
        Some(self.seq)
    }
}

impl Recorded for ActuatorFeedback {
    fn stamp_ns(&self) -> u64 {
        self.time_ns
    }
    fn seq(&self) -> Option<u64> {
        Some(self.seq)
    }
}

impl Recorded for PlantState {
    fn stamp_ns(&self) -> u64 {
        self.time_ns
    }
    fn seq(&self) -> Option<u64> {
        Some(self.seq)
    }
}

impl Recorded for DaemonStatus {
    fn stamp_ns(&self) -> u64 {
        self.time_ns
    }
    fn seq(&self) -> Option<u64> {
        Some(self.seq)
    }
}
