//! The iceoryx2 node of each process, named once. A process's publishers are named after its
//! node and the run's token, and a pairing receiver (`ipc_types::services::Ipc::receiver_from`)
//! names the writer it trusts by the same constant, so the two can never drift apart.

pub const MOCAP_BRIDGE: &str = "mocap-bridge";
pub const DAEMON: &str = "daemon";
/// The daemon's telemetry thread: a node of its own, so status never shares the loop's ports.
pub const DAEMON_TELEMETRY: &str = "daemon-telemetry";
/// The simulated plant, and the ODrive emulator standing in for the motors' far side.
pub const PLANT_SIM: &str = "plant-sim";
/// The real motors' driver.
pub const ACTUATOR: &str = "actuator";
pub const RECORDER: &str = "recorder";
pub const VRPN_SIM_SERVER: &str = "vrpn-sim-server";
