//! The hardware side of the daemon's commands.
//!
//! - [`command`]: whether to obey a command and what it asks of the motors; the simulated plant
//!   and the actuator process share these rules, so the daemon cannot tell them apart.
//! - [`gate`]: those rules in force: acceptance, expiry, the watchdog, the counts and the
//!   feedback's command fields, one gate for the plant and the actuator;
//! - [`hardware`]: the motor-controller interface the actuator's loop drives.
//! - [`odrive`]: that interface for an ODrive over its ASCII protocol.
//! - [`core`]: the actuator's logic, commands to a motor controller and its wheels back, free of
//!   clock and transport; [`run`]: its shell, the actuator process's loop.

pub mod command;
pub mod core;
pub mod gate;
pub mod gate_log;
pub mod hardware;
pub mod odrive;
pub mod run;
