//! The motion-capture bridge: takes frames from a [`source::PoseSource`] at the capture rate,
//! paced by absolute deadlines, and publishes them as [`ipc_types::messages::MocapPose`].

pub mod bridge;
pub mod faults;
pub mod source;
