//! The plant in real time: the robot integrated against the wall clock, standing in for the
//! motor drivers. It applies each command the instant it arrives (integrating up to that
//! instant, then switching), brakes on STOP and HOLD, and brakes on its own when no valid
//! command arrives within its watchdog timeout: a dead, frozen or lying daemon leaves the robot
//! at rest.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

use controller::safe::backup::brake_torques;
use controller::transform::wheel_speeds;
use ipc_types::clock::monotonic_ns;
use ipc_types::messages::{ActuatorFeedback, CommandMode, Message, PlantMode, PlantState, TorqueCommand};
use ipc_types::nodes;
use ipc_types::services::Ipc;
use scenario::{FaultKind, Scenario};
use serde::Serialize;

use actuator::command::{CommandCheck, Drive};

use crate::dynamics::{FinalPose, Plant, State, clearance};

/// The run's outcome, written to `plant.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlantSummary {
    #[serde(flatten)]
    pub end: FinalPose,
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
    /// Integrator ticks, each publishing one true state.
    pub ticks: u64,
    /// Feedback messages sent: one per tick but during a `feedback-stop` fault.
    pub feedback_published: u64,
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
    let ipc = Ipc::new(nodes::PLANT_SIM)?;
    let truth = ipc.sender::<PlantState>()?;
    let feedback = ipc.sender::<ActuatorFeedback>()?;
    // Paired: only this run's daemon is obeyed (ipc_types::services).
    let commands = ipc.receiver_from::<TorqueCommand>(nodes::DAEMON)?;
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
        .filter(|f| f.kind.site() == scenario::FaultSite::Plant)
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
        end: FinalPose::default(),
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
        feedback_published: 0,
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
                drive = drive.expire(state_ns + 1, &mut summary.track_expiries);
                applied = plant.applied(drive.torques(|| brake_now(&state)));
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
            drive = drive.expire(arrival, &mut summary.track_expiries);
            applied = plant.applied(drive.torques(|| brake_now(&state)));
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

        drive = drive.expire(state_ns, &mut summary.track_expiries);
        let silent_for = state_ns.saturating_sub(last_accepted_arrival_ns.max(start_ns));
        // Before the first command the plant is idle, which already brakes.
        let commanded = matches!(drive.mode, PlantMode::Track | PlantMode::Brake | PlantMode::Expired);
        if commanded && silent_for > watchdog_ns {
            summary.watchdog_trips += 1;
            tracing::warn!(silent_ms = silent_for as f64 * 1e-6, "no valid command: watchdog brakes");
            drive = Drive { mode: PlantMode::Watchdog, ..Drive::IDLE };
        }
        applied = plant.applied(drive.torques(|| brake_now(&state)));

        summary.min_obstacle_clearance_m = summary.min_obstacle_clearance_m.min(clearance(scenario, &state));
        let wheels = wheel_speeds(&plant.robot, state.v, state.omega);
        truth.send(&crate::dynamics::truth(summary.ticks, state_ns, &state))?;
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
        summary.feedback_published += 1;
    }

    summary.commands_from_unpaired = commands.refused();
    summary.tick_lateness_p50_us = lateness.value_at_quantile(0.5) as f64 * 1e-3;
    summary.tick_lateness_p99_us = lateness.value_at_quantile(0.99) as f64 * 1e-3;
    summary.tick_lateness_max_us = lateness.max() as f64 * 1e-3;
    summary.end = FinalPose::of(scenario, &state);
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
