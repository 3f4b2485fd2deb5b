//! The safety controller.
//!
//! The control law lives in the `controller` crate (pure math, no transport, no simulation).
//!
//! - [`validation`] and [`safety`]: which poses to trust, when to stop and when to resume;
//!   [`bodies`]: the other tracked bodies, for the `safe` filter;
//! - [`core`]: one wake-up of the daemon in its one order, free of clock and transport, and
//!   [`events`], what it says;
//! - [`runtime`]: the shell, the real-time loop over iceoryx2 around the core, and
//!   [`telemetry`], the thread that does what the loop must not (logging, files, status);
//! - [`journal`]: what the shell gave the core, and its replay.

pub mod bodies;
pub mod core;
pub mod events;
pub mod journal;
pub mod runtime;
pub mod safety;
pub mod telemetry;
pub mod validation;
