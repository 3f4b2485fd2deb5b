//! The safety controller.
//!
//! The control law lives in the `controller` crate (pure math, no transport, no simulation).
//!
//! - [`validation`] and [`safety`]: which poses to trust, when to stop and when to resume;
//! - [`runtime`]: the real-time loop over iceoryx2, and [`telemetry`], the thread that does what
//!   the loop must not (logging, files, status).

pub mod runtime;
pub mod safety;
pub mod telemetry;
pub mod validation;
