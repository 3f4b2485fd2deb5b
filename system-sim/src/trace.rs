//! What a simulated run leaves: every message that travelled, what each process said, when each
//! process started, paused and died, and the run's digest. The checks ([`crate::check`]) and
//! the run directory ([`crate::run_dir`]) are made from it.

use actuator::gate::GateEvent;
use daemon::events::{Snapshot, Telemetry};
use ipc_types::messages::{ActuatorFeedback, MocapPose, PlantState, TorqueCommand};
use mocap_bridge::core::BridgeSummary;
use mocap_bridge::faults::Record;
use plant_sim::core::PlantSummary;

use crate::digest::Digest;
use crate::schedule::Process;

/// What happened to a process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Life {
    Started,
    Paused,
    Resumed,
    /// SIGKILL: gone without a word.
    Killed,
    /// SIGTERM: gone its own way out (the daemon's STOP, the bridge's end of stream).
    Terminated,
}

/// One run of the bridge (a restart is another).
#[derive(Debug, Clone, PartialEq)]
pub struct BridgeRun {
    /// Its stream's start (frame 0's capture) and id.
    pub start_ns: u64,
    pub stream_id: u64,
    /// The frames its fault schedule touched.
    pub touched: Vec<Record>,
    pub summary: BridgeSummary,
}

/// A span of an ODrive's torque while its actuator did not run (paused or dead): the last
/// torques it was given (zero: coasting), until a newer write, its watchdog's disarm, the
/// actuator's return, or the run's end.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Held {
    pub from_ns: u64,
    pub to_ns: u64,
    /// When the drive's watchdog was last fed (its last write) before the span ended.
    pub fed_ns: u64,
    /// Its axes in closed loop (a disarmed drive applies no torque: the robot coasts).
    pub armed: bool,
    pub torques: controller::transform::Torques,
    /// The validity of the TRACK that wrote them (`None`: braking).
    pub valid_until_ns: Option<u64>,
}

/// The digest's channels.
pub mod channel {
    pub const POSE: u8 = 1;
    pub const COMMAND: u8 = 2;
    pub const FEEDBACK: u8 = 3;
    pub const TRUTH: u8 = 4;
    pub const LIE: u8 = 5;
}

#[derive(Debug, Clone, Default)]
pub struct Trace {
    pub digest: Digest,
    /// Every pose the bridge published, in order.
    pub poses: Vec<MocapPose>,
    /// Every command the daemon published, in order.
    pub commands: Vec<TorqueCommand>,
    /// Commands a lying writer sent in the daemon's name.
    pub lies: Vec<TorqueCommand>,
    /// Every wheel feedback and true state the plant published, in order.
    pub feedback: Vec<ActuatorFeedback>,
    pub truth: Vec<PlantState>,
    /// The robot while no plant ran (it coasts), a tick at a time.
    pub coasting: Vec<PlantState>,
    /// The feedback the daemon took: when, and its stamp.
    pub feedback_taken: Vec<(u64, u64)>,
    /// Where what the daemon took is not known (a real daemon killed before its journal was
    /// written out): `[from, to)`.
    pub takes_unknown: Vec<(u64, u64)>,
    /// What the daemon's core said, in order (its status snapshots kept apart).
    pub daemon_events: Vec<Telemetry>,
    pub daemon_snapshots: Vec<Snapshot>,
    /// The last snapshot of each of the daemon's runs.
    pub daemon_ends: Vec<Snapshot>,
    /// What the plant's gate said, with the instant.
    pub gate_events: Vec<(u64, GateEvent)>,
    /// Where the plant applied a TRACK's torques: `[from, to)` and the validity the gate held it
    /// to.
    pub track_segments: Vec<(u64, u64, u64)>,
    pub plant_ends: Vec<PlantSummary>,
    /// With an ODrive: the torque it held with no actuator running, what the actuator said
    /// beyond its gate (faults, re-arms), and each of its runs' counts.
    pub held: Vec<Held>,
    pub actuator_events: Vec<(u64, String)>,
    pub actuator_ends: Vec<actuator::run::ActuatorSummary>,
    /// With an ODrive: the robot and its drive at the run's end, as the emulator reports them.
    pub odrive_end: Option<plant_sim::emulator::EmulatorSummary>,
    pub bridge_runs: Vec<BridgeRun>,
    pub life: Vec<(u64, Process, Life)>,
    /// What each link counted, by topic.
    pub links: Vec<(&'static str, crate::link::LinkCounts)>,
    /// The last instant of the run.
    pub end_ns: u64,
}

impl Trace {
    /// The process's life events in order.
    pub fn life_of(&self, p: Process) -> impl Iterator<Item = (u64, Life)> + '_ {
        self.life.iter().filter(move |(_, q, _)| *q == p).map(|(t, _, l)| (*t, *l))
    }

    /// The process behind the commands: the actuator (the run had an ODrive), or the plant.
    pub fn motors(&self) -> Process {
        if self.odrive_end.is_some() { Process::Actuator } else { Process::Plant }
    }

    /// Whether `p` ran (started, not paused, not dead) at `t_ns`.
    pub fn running_at(&self, p: Process, t_ns: u64) -> bool {
        let mut running = false;
        for (t, l) in self.life_of(p) {
            if t > t_ns {
                break;
            }
            running = matches!(l, Life::Started | Life::Resumed);
        }
        running
    }
}
