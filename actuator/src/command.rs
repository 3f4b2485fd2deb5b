//! What a command asks of the motors, and whether to obey it: the rules the simulated plant and
//! the real actuator share, so the daemon cannot tell them apart.

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use controller::transform::Torques;
use ipc_types::messages::{CommandMode, Message, PlantMode, TorqueCommand};

/// What the motors do until the next command or tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Drive {
    pub mode: PlantMode,
    /// Commanded torques (TRACK only).
    pub torques: Torques,
    /// Until when the TRACK torques may be applied (the command's `valid_until_ns`).
    pub valid_until_ns: u64,
}

impl Drive {
    pub const IDLE: Drive =
        Drive { mode: PlantMode::Idle, torques: Torques { left: 0.0, right: 0.0 }, valid_until_ns: 0 };

    /// What an accepted command asks for. A TRACK is valid until its own `valid_until_ns`, and
    /// never longer than `max_age_ns` after it was published, whatever it claims.
    pub fn of(mode: CommandMode, cmd: &TorqueCommand, max_age_ns: u64) -> Self {
        match mode {
            CommandMode::Track => Drive {
                mode: PlantMode::Track,
                torques: Torques { left: cmd.tau_l, right: cmd.tau_r },
                valid_until_ns: cmd.valid_until_ns.min(cmd.publish_time_ns.saturating_add(max_age_ns)),
            },
            CommandMode::Stop | CommandMode::Hold => Drive { mode: PlantMode::Brake, ..Self::IDLE },
        }
    }

    /// The torque the motors aim for: the command in TRACK, the braking law otherwise.
    pub fn torques(&self, brake: impl FnOnce() -> Torques) -> Torques {
        match self.mode {
            PlantMode::Track => self.torques,
            PlantMode::Idle
            | PlantMode::Brake
            | PlantMode::Watchdog
            | PlantMode::Expired
            | PlantMode::Fault => brake(),
        }
    }

    /// The drive in force at `now_ns`: a TRACK past its validity brakes, whatever follows it.
    pub fn at(self, now_ns: u64) -> Self {
        if self.mode == PlantMode::Track && now_ns > self.valid_until_ns {
            Drive { mode: PlantMode::Expired, ..Self::IDLE }
        } else {
            self
        }
    }
}

/// Accepts or refuses a command on arrival.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandCheck {
    pub max_age_ns: u64,
    /// Clock tolerance for a publish time slightly ahead of the plant's clock.
    pub future_tolerance_ns: u64,
}

/// Why a command was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    Layout,
    UnknownMode(u8),
    NonFiniteTorque,
    TooOld,
    FromTheFuture,
    /// Published no later than the last accepted command.
    OutOfOrder,
    /// A TRACK whose validity ended before it arrived.
    Expired,
}

impl CommandCheck {
    /// Checks a command on arrival. Any well-formed STOP or HOLD is accepted, however old or out
    /// of order: braking is always safe, and refusing it would leave an older TRACK in force.
    /// Only TRACK is held to age, order and its validity window.
    pub fn check(
        &self,
        cmd: &TorqueCommand,
        last_publish_ns: u64,
        now_ns: u64,
    ) -> Result<CommandMode, Refusal> {
        if cmd.layout_version != TorqueCommand::LAYOUT_VERSION {
            return Err(Refusal::Layout);
        }
        let mode = CommandMode::from_u8(cmd.mode).ok_or(Refusal::UnknownMode(cmd.mode))?;
        if mode != CommandMode::Track {
            return Ok(mode);
        }
        if !(cmd.tau_l.is_finite() && cmd.tau_r.is_finite()) {
            return Err(Refusal::NonFiniteTorque);
        }
        if cmd.publish_time_ns > now_ns + self.future_tolerance_ns {
            return Err(Refusal::FromTheFuture);
        }
        if now_ns.saturating_sub(cmd.publish_time_ns) > self.max_age_ns {
            return Err(Refusal::TooOld);
        }
        // Publish times, not sequence numbers: a restarted daemon counts from 1 again.
        if cmd.publish_time_ns <= last_publish_ns {
            return Err(Refusal::OutOfOrder);
        }
        if now_ns > cmd.valid_until_ns {
            return Err(Refusal::Expired);
        }
        Ok(mode)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NOW: u64 = 5_000_000_000;

    fn check() -> CommandCheck {
        CommandCheck { max_age_ns: 20_000_000, future_tolerance_ns: 1_000_000 }
    }

    fn cmd(mode: u8, tau: f64, publish: u64) -> TorqueCommand {
        TorqueCommand {
            layout_version: TorqueCommand::LAYOUT_VERSION,
            mode,
            publish_time_ns: publish,
            valid_until_ns: publish + 20_000_000,
            tau_l: tau,
            tau_r: tau,
            ..Default::default()
        }
    }

    #[test]
    fn a_braking_command_is_never_refused_for_age_or_order() {
        for mode in [CommandMode::Stop, CommandMode::Hold] {
            let m = mode as u8;
            assert_eq!(check().check(&cmd(m, 0.0, NOW - 1_000_000_000), 0, NOW), Ok(mode));
            assert_eq!(check().check(&cmd(m, 0.0, NOW - 10), NOW - 5, NOW), Ok(mode));
            assert_eq!(check().check(&cmd(m, 0.0, NOW + 1_000_000_000), 0, NOW), Ok(mode));
        }
    }

    #[test]
    fn an_expired_track_is_refused_on_arrival() {
        let mut c = cmd(0, 0.1, NOW - 1000);
        c.valid_until_ns = NOW - 1;
        assert_eq!(check().check(&c, 0, NOW), Err(Refusal::Expired));
    }

    #[test]
    fn a_track_expires_while_applied() {
        let c = cmd(0, 0.1, NOW);
        let d = Drive::of(CommandMode::Track, &c, u64::MAX);
        assert_eq!(d.at(c.valid_until_ns), d, "still valid at its last instant");
        let after = d.at(c.valid_until_ns + 1);
        assert_eq!(after.mode, PlantMode::Expired);
        assert_eq!(after.torques(|| Torques { left: -1.0, right: -1.0 }).left, -1.0);
        assert_eq!(d.torques(|| unreachable!("TRACK applies its own torques")), c_torques(&c));
        // Braking never expires.
        let stop = Drive::of(CommandMode::Stop, &c, u64::MAX);
        // A validity claimed past the plant's maximum age is cut to it.
        let forever = TorqueCommand { valid_until_ns: u64::MAX, ..c };
        assert_eq!(
            Drive::of(CommandMode::Track, &forever, 20_000_000).valid_until_ns,
            c.publish_time_ns + 20_000_000
        );
        assert_eq!(stop.at(u64::MAX), stop);
    }

    fn c_torques(c: &TorqueCommand) -> Torques {
        Torques { left: c.tau_l, right: c.tau_r }
    }

    #[test]
    fn a_fresh_track_command_is_accepted() {
        assert_eq!(check().check(&cmd(0, 0.1, NOW - 1000), 0, NOW), Ok(CommandMode::Track));
    }

    #[test]
    fn unknown_mode_is_refused() {
        assert_eq!(check().check(&cmd(7, 0.1, NOW), 0, NOW), Err(Refusal::UnknownMode(7)));
    }

    #[test]
    fn non_finite_torque_is_refused_in_track_but_stop_needs_none() {
        assert_eq!(check().check(&cmd(0, f64::NAN, NOW), 0, NOW), Err(Refusal::NonFiniteTorque));
        assert_eq!(check().check(&cmd(0, f64::INFINITY, NOW), 0, NOW), Err(Refusal::NonFiniteTorque));
        assert_eq!(check().check(&cmd(1, f64::NAN, NOW), 0, NOW), Ok(CommandMode::Stop));
    }

    #[test]
    fn old_future_and_out_of_order_commands_are_refused() {
        assert_eq!(check().check(&cmd(0, 0.0, NOW - 20_000_001), 0, NOW), Err(Refusal::TooOld));
        assert_eq!(check().check(&cmd(0, 0.0, NOW + 1_000_001), 0, NOW), Err(Refusal::FromTheFuture));
        assert_eq!(check().check(&cmd(0, 0.0, NOW - 10), NOW - 10, NOW), Err(Refusal::OutOfOrder));
    }

    #[test]
    fn wrong_layout_is_refused() {
        let mut c = cmd(0, 0.0, NOW);
        c.layout_version = TorqueCommand::LAYOUT_VERSION + 1;
        assert_eq!(check().check(&c, 0, NOW), Err(Refusal::Layout));
    }
}
