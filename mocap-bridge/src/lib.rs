//! The motion-capture bridge: poses from a source (simulated, a VRPN server, a recording),
//! through the frame conventions, published as [`ipc_types::messages::MocapPose`] by one
//! [`outlet::Outlet`].
//!
//! - [`bridge`]: the paced loop of the simulated source (absolute deadlines).
//! - [`live`]: the VRPN source, event-driven; [`clock_map`] puts the server's stamps on our clock.
//! - [`replay`]: a recorded pose file.
//! - [`frame`]: mocap frame to scenario frame, and back.
//! - [`faults`]: the scenario's fault schedule, applied in the outlet.

pub mod bridge;
pub mod clock_map;
pub mod faults;
pub mod frame;
pub mod live;
pub mod outlet;
pub mod replay;
pub mod source;
