//! Shared pieces of the oracles, system tests and benchmarks.

pub mod counting_alloc;
pub mod latency;
pub mod odrive_system;
pub mod qp_oracle;
pub mod supervised;
pub mod system;
