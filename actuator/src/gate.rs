//! The command gate: what every motor side (the simulated plant, the actuator on real motor
//! controllers) does with the daemon's commands, written once. It accepts or refuses each
//! command ([`CommandCheck`]), keeps the drive in force ([`Drive`]) and expires a TRACK past its
//! validity, trips its own watchdog when valid commands stop, counts what it refused (from this
//! run's daemon, and from publishers that are not), and fills the feedback's fields that speak
//! of commands. It reads no clock and logs nothing: the instants are its caller's, and what it
//! has to say comes back as [`GateEvent`]s for the caller's shell to log.

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use controller::transform::{Torques, WheelSpeeds};
use ipc_types::messages::{ActuatorFeedback, CommandMode, Message, PlantMode, TorqueCommand};
use serde::Serialize;

use crate::command::{CommandCheck, Drive, Refusal};

/// Clock tolerance for a publish time slightly ahead of the gate's clock [ns].
const FUTURE_TOLERANCE_NS: u64 = 1_000_000;
/// Refused samples of other publishers are reported at most this often [ns].
const UNPAIRED_REPORT_NS: u64 = 1_000_000_000;

/// What a gate counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct GateCounts {
    pub commands_accepted: u64,
    pub commands_rejected: u64,
    /// Commands refused because a publisher other than this run's daemon sent them.
    pub commands_from_unpaired: u64,
    pub watchdog_trips: u64,
    /// TRACK commands that ran out of validity while applied (no newer command in time).
    pub track_expiries: u64,
}

/// What a gate has to say, for its caller's shell to log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GateEvent {
    /// A command accepted, at `arrival_ns`.
    Accepted {
        seq: u64,
        publish_ns: u64,
        arrival_ns: u64,
    },
    Refused {
        seq: u64,
        refusal: Refusal,
    },
    /// A valid command after the watchdog had tripped.
    WatchdogReleased,
    /// The TRACK in force ran out of validity: braking.
    Expired {
        valid_until_ns: u64,
    },
    /// No valid command for `silent_ns`: the watchdog brakes.
    WatchdogTripped {
        silent_ns: u64,
    },
    /// Commands refused from publishers that are not this run's daemon, in all.
    Unpaired {
        refused: u64,
    },
}

/// The gate's parameters, from the scenario's `[plant]` (the actuator obeys the same rules).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GateParams {
    pub check: CommandCheck,
    pub watchdog_ns: u64,
    /// The braking law's torque, within the motors' limit: a wheel the motor clipped alone
    /// would bend the path off the arc the controller verified.
    pub brake_limit_nm: f64,
    /// The daemon's control period: a command per pose.
    pub command_period_ns: u64,
}

impl GateParams {
    pub fn of(s: &scenario::Scenario) -> Self {
        let p = &s.plant;
        Self {
            check: CommandCheck {
                max_age_ns: (p.command_max_age_ms * 1e6) as u64,
                future_tolerance_ns: FUTURE_TOLERANCE_NS,
            },
            watchdog_ns: (p.watchdog_timeout_ms * 1e6) as u64,
            brake_limit_nm: p.brake_torque_nm.min(s.actuator.torque_limit_nm),
            command_period_ns: (1e9 / s.timing.control_rate_hz).round() as u64,
        }
    }
}

#[derive(Debug, Clone)]
pub struct CommandGate {
    pub params: GateParams,
    /// Silence before the first command counts from here.
    start_ns: u64,
    drive: Drive,
    /// The last accepted TRACK's publish stamp: only a TRACK orders the TRACKs after it (a
    /// STOP is accepted whatever its stamp, so a bad one must not make every later TRACK look
    /// out of order).
    last_track_publish_ns: u64,
    last_seq: u64,
    last_arrival_ns: u64,
    counts: GateCounts,
    unpaired_reported_ns: u64,
}

impl CommandGate {
    pub fn new(params: GateParams, start_ns: u64) -> Self {
        Self {
            params,
            start_ns,
            drive: Drive::IDLE,
            last_track_publish_ns: 0,
            last_seq: 0,
            last_arrival_ns: 0,
            counts: GateCounts::default(),
            unpaired_reported_ns: 0,
        }
    }

    pub fn drive(&self) -> Drive {
        self.drive
    }

    /// When the next command is expected (a control period after the last valid one), once one
    /// came: a shell may busy-poll around it.
    pub fn next_expected_command_ns(&self) -> Option<u64> {
        (self.last_arrival_ns != 0).then(|| self.last_arrival_ns + self.params.command_period_ns)
    }

    pub fn counts(&self) -> GateCounts {
        self.counts
    }

    /// The motor controller failed: braking is out of its hands until [`CommandGate::recover`].
    /// Commands are still checked and counted meanwhile.
    pub fn fault(&mut self) {
        self.drive = Drive { mode: PlantMode::Fault, ..Drive::IDLE };
    }

    /// The motor controller is back: brake until the daemon commands.
    pub fn recover(&mut self) {
        self.drive = Drive { mode: PlantMode::Brake, ..Drive::IDLE };
    }

    /// A command taken at `now_ns`: checked, counted, and if accepted in force (but while the
    /// motor controller is in fault). Returns its mode if accepted.
    pub fn take(
        &mut self,
        cmd: &TorqueCommand,
        now_ns: u64,
        events: &mut impl FnMut(GateEvent),
    ) -> Option<CommandMode> {
        match self.params.check.check(cmd, self.last_track_publish_ns, now_ns) {
            Ok(mode) => {
                self.counts.commands_accepted += 1;
                if mode == CommandMode::Track {
                    self.last_track_publish_ns = cmd.publish_time_ns;
                }
                (self.last_seq, self.last_arrival_ns) = (cmd.seq, now_ns);
                events(GateEvent::Accepted {
                    seq: cmd.seq,
                    publish_ns: cmd.publish_time_ns,
                    arrival_ns: now_ns,
                });
                match self.drive.mode {
                    PlantMode::Fault => {}
                    PlantMode::Watchdog => {
                        events(GateEvent::WatchdogReleased);
                        self.drive = Drive::of(mode, cmd, self.params.check.max_age_ns);
                    }
                    _ => self.drive = Drive::of(mode, cmd, self.params.check.max_age_ns),
                }
                Some(mode)
            }
            Err(refusal) => {
                self.counts.commands_rejected += 1;
                events(GateEvent::Refused { seq: cmd.seq, refusal });
                None
            }
        }
    }

    /// The drive in force at `now_ns`: a TRACK past its validity brakes (counted once).
    pub fn expire(&mut self, now_ns: u64, events: &mut impl FnMut(GateEvent)) {
        let in_force = self.drive.at(now_ns);
        if in_force != self.drive {
            self.counts.track_expiries += 1;
            events(GateEvent::Expired { valid_until_ns: self.drive.valid_until_ns });
            self.drive = in_force;
        }
    }

    /// The watchdog at `now_ns`: commanded (braking or driving on a command) but without a
    /// valid command for longer than its timeout, the gate brakes on its own. Before the first
    /// command the drive is idle, which already brakes.
    pub fn watchdog(&mut self, now_ns: u64, events: &mut impl FnMut(GateEvent)) {
        let commanded = matches!(self.drive.mode, PlantMode::Track | PlantMode::Brake | PlantMode::Expired);
        let silent_ns = now_ns.saturating_sub(self.last_arrival_ns.max(self.start_ns));
        if commanded && silent_ns > self.params.watchdog_ns {
            self.counts.watchdog_trips += 1;
            events(GateEvent::WatchdogTripped { silent_ns });
            self.drive = Drive { mode: PlantMode::Watchdog, ..Drive::IDLE };
        }
    }

    /// `refused`: the commands the transport refused from other publishers so far. Reported
    /// when the count grew, at most once a second (a rogue at full rate must not flood the
    /// log); counted in full by [`CommandGate::finish_unpaired`].
    pub fn unpaired(&mut self, refused: u64, now_ns: u64, events: &mut impl FnMut(GateEvent)) {
        if refused > self.counts.commands_from_unpaired
            && now_ns > self.unpaired_reported_ns + UNPAIRED_REPORT_NS
        {
            self.unpaired_reported_ns = now_ns;
            self.counts.commands_from_unpaired = refused;
            events(GateEvent::Unpaired { refused });
        }
    }

    /// The final count of commands refused from other publishers.
    pub fn finish_unpaired(&mut self, refused: u64) {
        self.counts.commands_from_unpaired = refused;
    }

    /// A feedback message: the wheels as sampled at `time_ns`, with what the gate knows of the
    /// commands (the drive's mode, the watchdog, the last accepted command, the refusals).
    pub fn feedback(
        &self,
        seq: u64,
        time_ns: u64,
        wheels: WheelSpeeds,
        (v, omega): (f64, f64),
        applied: Torques,
    ) -> ActuatorFeedback {
        ActuatorFeedback {
            layout_version: ActuatorFeedback::LAYOUT_VERSION,
            plant_mode: self.drive.mode as u8,
            watchdog_tripped: (self.drive.mode == PlantMode::Watchdog) as u8,
            seq,
            time_ns,
            last_command_seq: self.last_seq,
            last_command_receive_ns: self.last_arrival_ns,
            commands_rejected: self.counts.commands_rejected,
            wheel_speed_l: wheels.left,
            wheel_speed_r: wheels.right,
            v,
            omega,
            applied_tau_l: applied.left,
            applied_tau_r: applied.right,
            ..Default::default()
        }
    }
}

#[cfg(test)]
mod tests;
