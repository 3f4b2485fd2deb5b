//! The robot side: its dynamics (eq:6, eq:kinetics), the offline simulator that closes the loop
//! with the controller in one process, plots of the runs, and the plant that stands in for the
//! motor drivers ([`core`], the logic; [`realtime`], its shell), or the robot behind an emulated
//! ODrive.

pub mod core;
pub mod crowd;
pub mod dynamics;
pub mod emulator;
pub mod montecarlo;
pub mod offline;
pub mod plot;
pub mod realtime;
