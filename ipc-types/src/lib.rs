//! What travels between mocap-bridge, daemon and plant-sim, and how.
//!
//! - [`messages`]: the fixed-layout `#[repr(C)]` messages, each with a layout version;
//! - [`clock`]: `CLOCK_MONOTONIC` nanoseconds, the one clock all timestamps use on a host;
//! - [`latency`]: latency distributions recorded without allocating;
//! - [`nodes`]: each process's node name, the writer identity receivers pair to (the
//!   `node-names` crate, which the scenario uses without the transport);
//! - [`services`]: the service names and QoS, built by one function every process uses, and the
//!   typed sender/receiver pairs (data plus wake-up event) over iceoryx2;
//! - [`process`]: what every process of the system sets up the same way (logging that never
//!   blocks the caller, the shutdown signal, optional real-time scheduling).

pub mod clock;
pub mod latency;
pub mod messages;
pub use node_names as nodes;
pub mod process;
pub mod services;
