//! The whole system in virtual time. The bridge's, daemon's and plant's own cores (the code
//! their processes run) in one discrete-event loop ([`kernel`]), over links that behave as
//! iceoryx2 does here ([`link`]), with the faults of a schedule ([`schedule`]) that only a
//! simulation can place exactly: a process paused, killed or restarted at a nanosecond, a link
//! slowed, a control step lengthened. A run is deterministic ([`digest`]); what it leaves
//! ([`trace`]) is what the checks judge ([`check`]), against bounds derived from the scenario
//! ([`bounds`]); [`suite`] holds each fault to its bound, [`vopr`] draws random schedules by
//! the thousand.

pub mod bounds;
pub mod check;
pub mod config;
pub mod digest;
pub mod kernel;
pub mod link;
pub mod recorded;
pub mod run_dir;
pub mod schedule;
pub mod suite;
pub mod trace;
pub mod vopr;
