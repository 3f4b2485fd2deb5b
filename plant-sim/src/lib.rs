//! The robot side: its dynamics (eq:6, eq:kinetics), the offline simulator that closes the loop
//! with the controller in one process, and plots of the runs.

pub mod dynamics;
pub mod offline;
pub mod plot;
