//! The motion-capture bridge: poses from a source (simulated, a VRPN server, a recording),
//! through the frame conventions, published as [`ipc_types::messages::MocapPose`] by one
//! [`outlet::Outlet`].
//!
//! - [`core`]: the simulated source's bridge, free of clock and transport: [`pacing`] (absolute
//!   deadlines), [`source`] (the noise model) and [`outlet`]; [`bridge`]: their shell.
//! - [`live`]: the VRPN source, event-driven; [`clock_map`] puts the server's stamps on our clock.
//! - [`replay`]: a recorded pose file.
//! - [`frame`]: mocap frame to scenario frame, and back.
//! - [`faults`]: the scenario's fault schedule, applied in the outlet.

pub mod bridge;
pub mod clock_map;
pub mod core;
pub mod faults;
pub mod frame;
pub mod live;
pub mod outlet;
pub mod pacing;
pub mod replay;
pub mod source;
