//! The safety controller: the control law (`controller`, pure math) and, around it, the
//! real-time loop that feeds it poses and publishes its commands.

pub mod controller;
