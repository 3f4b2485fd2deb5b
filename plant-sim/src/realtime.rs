//! The plant in real time: the robot integrated against the wall clock, standing in for the
//! motor drivers. It applies each command the instant it arrives (integrating up to that
//! instant, then switching), brakes on STOP and HOLD, and brakes on its own when no valid
//! command arrives within its watchdog timeout: a dead, frozen or lying daemon leaves the robot
//! at rest.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use controller::safe::backup::brake_torques;
use controller::transform::{Torques, wheel_speeds};
use ipc_types::clock::monotonic_ns;
use ipc_types::messages::{ActuatorFeedback, CommandMode, Message, PlantMode, PlantState, TorqueCommand};
use ipc_types::services::Ipc;
use scenario::{FaultKind, Scenario};
use serde::Serialize;

use crate::dynamics::{Plant, State};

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

/// The run's outcome, written to `plant.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlantSummary {
    pub final_x: f64,
    pub final_y: f64,
    pub final_theta: f64,
    pub final_v: f64,
    pub final_omega: f64,
    /// Distance to the goal at the end [m].
    pub final_rho_m: f64,
    /// Least distance of the robot's centre to any obstacle boundary over the run [m]; negative
    /// means it went inside.
    pub min_obstacle_clearance_m: f64,
    pub commands_accepted: u64,
    pub commands_rejected: u64,
    /// Commands refused because a publisher other than this run's daemon sent them.
    pub commands_from_unpaired: u64,
    pub watchdog_trips: u64,
    /// TRACK commands that ran out of validity while applied (no newer command in time).
    pub track_expiries: u64,
    /// The feedback faults of the schedule, as absolute `CLOCK_MONOTONIC` windows [ns].
    pub feedback_fault_windows_ns: Vec<(u64, u64)>,
    /// Integrator ticks that started later than one tick period behind schedule.
    pub late_ticks: u64,
    /// How late ticks started against their schedule [us]: p50, p99, max.
    pub tick_lateness_p50_us: f64,
    pub tick_lateness_p99_us: f64,
    pub tick_lateness_max_us: f64,
    pub ticks: u64,
}

/// Capacity of the arrival record: about 50 minutes of commands at 330 Hz.
const ARRIVALS_CAPACITY: usize = 1 << 20;

/// Runs until `shutdown` is set. With `arrivals`, every accepted command's arrival is kept in
/// memory (preallocated, no I/O in the loop) and written there as CSV at exit: the latency
/// benchmark's "command applied" instant.
pub fn run(
    scenario: &Scenario,
    run_dir: Option<&PathBuf>,
    arrivals: Option<&PathBuf>,
    shutdown: &AtomicBool,
) -> anyhow::Result<PlantSummary> {
    let ipc = Ipc::new("plant-sim")?;
    let truth = ipc.sender::<PlantState>()?;
    let feedback = ipc.sender::<ActuatorFeedback>()?;
    // Paired: only this run's daemon is obeyed (ipc_types::services).
    let commands = ipc.receiver_from::<TorqueCommand>("daemon")?;
    let p = &scenario.plant;
    let plant = Plant::new(scenario);
    let check =
        CommandCheck { max_age_ns: (p.command_max_age_ms * 1e6) as u64, future_tolerance_ns: 1_000_000 };
    let watchdog_ns = (p.watchdog_timeout_ms * 1e6) as u64;
    let tick_ns = (1e9 / p.rate_hz).round() as u64;
    let max_substep = scenario.timing.max_substep_s;
    // The braking law at the current velocities, planned within the motors' limit: a wheel the
    // motor clipped alone would bend the path off the arc the controller verified.
    let brake_limit = p.brake_torque_nm.min(scenario.actuator.torque_limit_nm);
    let brake_now = |s: &State| brake_torques(&plant.robot, s.v, s.omega, brake_limit, tick_ns as f64 * 1e-9);

    let start_ns = monotonic_ns();
    // Feedback faults of the schedule (empty in production): `(start, end, kind)` absolute.
    let feedback_faults: Vec<(u64, u64, FaultKind)> = scenario
        .faults
        .iter()
        .filter(|f| f.kind.is_plant_fault())
        .flat_map(|f| f.windows().map(move |(a, b)| (start_ns + a, start_ns + b, f.kind)))
        .collect();
    if !feedback_faults.is_empty() {
        tracing::warn!(
            windows = feedback_faults.len(),
            "FAULT INJECTION: wheel feedback follows the fault schedule"
        );
    }
    let mut state = State::from_initial(&scenario.initial);
    let mut state_ns = start_ns;
    let mut drive = Drive::IDLE;
    let mut applied = plant.applied(brake_now(&state));
    let mut last_accepted_publish_ns = 0u64;
    let mut last_accepted_arrival_ns = 0u64;
    let mut last_command_seq = 0u64;
    let mut summary = PlantSummary {
        final_x: 0.0,
        final_y: 0.0,
        final_theta: 0.0,
        final_v: 0.0,
        final_omega: 0.0,
        final_rho_m: 0.0,
        min_obstacle_clearance_m: f64::INFINITY,
        commands_accepted: 0,
        commands_rejected: 0,
        commands_from_unpaired: 0,
        watchdog_trips: 0,
        track_expiries: 0,
        feedback_fault_windows_ns: feedback_faults.iter().map(|&(a, b, _)| (a, b)).collect(),
        late_ticks: 0,
        tick_lateness_p50_us: 0.0,
        tick_lateness_p99_us: 0.0,
        tick_lateness_max_us: 0.0,
        ticks: 0,
    };
    let mut lateness = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)?;
    let mut arrival_log: Vec<(u64, u64, u64)> =
        Vec::with_capacity(if arrivals.is_some() { ARRIVALS_CAPACITY } else { 0 });
    let mut k: u64 = 1;
    let mut unpaired_logged_ns = 0u64;
    tracing::info!(rate_hz = p.rate_hz, watchdog_ms = p.watchdog_timeout_ms, "plant running");

    // Integrates up to `$to` a tick at a time, the torques recomputed at each step as the motor
    // drivers would (the braking law follows the speed, or a long gap would overshoot), and a
    // TRACK that expires on the way switched to braking at its expiry instant (a process held
    // up must not apply it past that).
    macro_rules! advance_to {
        ($to:expr) => {{
            let to: u64 = $to;
            while state_ns < to {
                let mut step_end = to.min(state_ns + tick_ns);
                if drive.mode == PlantMode::Track && drive.valid_until_ns < step_end {
                    step_end = drive.valid_until_ns.max(state_ns);
                }
                state = plant.advance(&state, applied, (step_end - state_ns) as f64 * 1e-9, max_substep);
                state_ns = step_end;
                drive = expire(drive, state_ns + 1, &mut summary);
                applied = plant.applied(drive_torques(&drive, &state, &brake_now));
            }
        }};
    }
    while !shutdown.load(Ordering::Relaxed) {
        let tick_at = start_ns + k * tick_ns;
        commands.wait_until(tick_at)?;

        while let Some(cmd) = commands.receive()? {
            let arrival = monotonic_ns();
            // Up to the arrival with the old torque, then switch.
            advance_to!(arrival);
            match check.check(&cmd, last_accepted_publish_ns, arrival) {
                Ok(mode) => {
                    summary.commands_accepted += 1;
                    // Only a TRACK orders the TRACKs after it: a STOP is accepted whatever its
                    // stamp, so a bad one must not make every later TRACK look out of order.
                    if mode == CommandMode::Track {
                        last_accepted_publish_ns = cmd.publish_time_ns;
                    }
                    last_accepted_arrival_ns = arrival;
                    last_command_seq = cmd.seq;
                    if arrival_log.len() < arrival_log.capacity() {
                        arrival_log.push((cmd.seq, cmd.publish_time_ns, arrival));
                    }
                    if drive.mode == PlantMode::Watchdog {
                        tracing::warn!("valid commands again: watchdog released");
                    }
                    drive = Drive::of(mode, &cmd, check.max_age_ns);
                }
                Err(refusal) => {
                    summary.commands_rejected += 1;
                    tracing::warn!(?refusal, seq = cmd.seq, "command refused");
                }
            }
            drive = expire(drive, arrival, &mut summary);
            applied = plant.applied(drive_torques(&drive, &state, &brake_now));
        }

        // Logged at most once a second: a rogue at full rate must not flood the log.
        if commands.refused() > summary.commands_from_unpaired
            && monotonic_ns() > unpaired_logged_ns + 1_000_000_000
        {
            unpaired_logged_ns = monotonic_ns();
            summary.commands_from_unpaired = commands.refused();
            tracing::warn!(
                refused = summary.commands_from_unpaired,
                "command from a publisher that is not this run's daemon refused"
            );
        }
        let now = monotonic_ns();
        if now < tick_at {
            continue;
        }
        // The tick: integrate to its instant (or to now, if the process was held up), check the
        // watchdog, publish.
        lateness.saturating_record((now - tick_at).max(1));
        if now > tick_at + tick_ns {
            summary.late_ticks += 1;
            k = (now - start_ns) / tick_ns;
        }
        let at = start_ns + k * tick_ns;
        advance_to!(at);
        k += 1;
        summary.ticks += 1;

        drive = expire(drive, state_ns, &mut summary);
        let silent_for = state_ns.saturating_sub(last_accepted_arrival_ns.max(start_ns));
        // Before the first command the plant is idle, which already brakes.
        let commanded = matches!(drive.mode, PlantMode::Track | PlantMode::Brake | PlantMode::Expired);
        if commanded && silent_for > watchdog_ns {
            summary.watchdog_trips += 1;
            tracing::warn!(silent_ms = silent_for as f64 * 1e-6, "no valid command: watchdog brakes");
            drive = Drive { mode: PlantMode::Watchdog, ..Drive::IDLE };
        }
        applied = plant.applied(drive_torques(&drive, &state, &brake_now));

        for o in &scenario.obstacles {
            let clearance = (state.x - o.x_m).hypot(state.y - o.y_m) - o.radius_m;
            summary.min_obstacle_clearance_m = summary.min_obstacle_clearance_m.min(clearance);
        }
        let wheels = wheel_speeds(&plant.robot, state.v, state.omega);
        truth.send(&PlantState {
            layout_version: PlantState::LAYOUT_VERSION,
            seq: summary.ticks,
            time_ns: state_ns,
            x: state.x,
            y: state.y,
            theta: state.theta,
            v: state.v,
            omega: state.omega,
            ..Default::default()
        })?;
        let fault = feedback_faults.iter().find(|(a, b, _)| (*a..*b).contains(&state_ns));
        if matches!(fault, Some((_, _, FaultKind::FeedbackStop))) {
            continue;
        }
        let stamped = fault.map_or(state_ns, |(a, _, _)| *a);
        feedback.send(&ActuatorFeedback {
            layout_version: ActuatorFeedback::LAYOUT_VERSION,
            plant_mode: drive.mode as u8,
            watchdog_tripped: (drive.mode == PlantMode::Watchdog) as u8,
            seq: summary.ticks,
            time_ns: stamped,
            last_command_seq,
            last_command_receive_ns: last_accepted_arrival_ns,
            commands_rejected: summary.commands_rejected,
            wheel_speed_l: wheels.left,
            wheel_speed_r: wheels.right,
            v: state.v,
            omega: state.omega,
            applied_tau_l: applied.left,
            applied_tau_r: applied.right,
            ..Default::default()
        })?;
    }

    summary.commands_from_unpaired = commands.refused();
    summary.tick_lateness_p50_us = lateness.value_at_quantile(0.5) as f64 * 1e-3;
    summary.tick_lateness_p99_us = lateness.value_at_quantile(0.99) as f64 * 1e-3;
    summary.tick_lateness_max_us = lateness.max() as f64 * 1e-3;
    let g = &scenario.goal;
    summary.final_x = state.x;
    summary.final_y = state.y;
    summary.final_theta = state.theta;
    summary.final_v = state.v;
    summary.final_omega = state.omega;
    summary.final_rho_m = (state.x - g.x_m).hypot(state.y - g.y_m);
    if let Some(dir) = run_dir {
        std::fs::write(dir.join("plant.json"), serde_json::to_string_pretty(&summary)?)?;
    }
    if let Some(path) = arrivals {
        let mut text = String::from("seq,publish_time_ns,arrival_ns\n");
        for (seq, published, arrived) in &arrival_log {
            text.push_str(&format!("{seq},{published},{arrived}\n"));
        }
        std::fs::write(path, text)?;
    }
    Ok(summary)
}

/// `drive` at `now_ns`, counting and logging a TRACK that has just run out of validity.
fn expire(drive: Drive, now_ns: u64, summary: &mut PlantSummary) -> Drive {
    let in_force = drive.at(now_ns);
    if in_force != drive {
        summary.track_expiries += 1;
        tracing::warn!(valid_until_ns = drive.valid_until_ns, "TRACK expired: braking");
    }
    in_force
}

/// The torque the motor drivers aim for: the command in TRACK, the braking law otherwise.
fn drive_torques(drive: &Drive, state: &State, brake_now: &impl Fn(&State) -> Torques) -> Torques {
    match drive.mode {
        PlantMode::Track => drive.torques,
        PlantMode::Idle | PlantMode::Brake | PlantMode::Watchdog | PlantMode::Expired => brake_now(state),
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
        assert_eq!(
            drive_torques(&after, &State::default(), &|_| Torques { left: -1.0, right: -1.0 }).left,
            -1.0
        );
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
