//! The actuator process's loop: the daemon's commands to a [`MotorController`], its wheels back
//! as [`ActuatorFeedback`], under the same rules as the simulated plant (`crate::command`).
//!
//! A cycle writes the torques of the drive in force and reads the wheels; it runs on every
//! command, when a TRACK expires (it brakes at that instant), and otherwise every
//! `idle_cycle_ms` (braking, feeding the controller's watchdog, reporting the wheels). A fault
//! of the controller turns the drive to `Fault`: the feedback says so (the daemon refuses it and
//! stops), a watchdog-only fault is re-armed, a lost link is reopened, any other fault is latched.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use controller::safe::backup::brake_torques;
use controller::transform::{Torques, WheelSpeeds, accelerations_from_torques, body_velocity};
use ipc_types::clock::monotonic_ns;
use ipc_types::latency::{Latency, LatencySummary};
use ipc_types::messages::{ActuatorFeedback, CommandMode, Message, PlantMode, TorqueCommand};
use ipc_types::nodes;
use ipc_types::services::Ipc;
use scenario::Scenario;
use serde::Serialize;

use crate::command::{CommandCheck, Drive};
use crate::hardware::{CycleError, Fault, MotorController};

/// The run's record, written to `actuator.json`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ActuatorSummary {
    pub commands_accepted: u64,
    pub commands_rejected: u64,
    pub commands_from_unpaired: u64,
    pub watchdog_trips: u64,
    pub track_expiries: u64,
    pub cycles: u64,
    /// Cycles whose reply was lost or garbled: no feedback published.
    pub feedback_lost: u64,
    pub feedback_published: u64,
    /// Faults of the motor controller, by kind.
    pub faults_unreachable: u64,
    pub faults_axis: u64,
    pub rearms: u64,
    pub reopens: u64,
    /// The fault in force at the end, if any.
    pub fault_at_end: Option<String>,
    /// A command's publish (by the daemon) to its arrival here.
    pub publish_to_arrival: LatencySummary,
    /// A command's arrival to its torques written to the link.
    pub command_to_written: LatencySummary,
    /// One read of the wheels: two feedback requests and one health check, each a round trip
    /// over the link.
    pub read: LatencySummary,
    /// The feedback request sent to the feedback published (both wheels and a health check).
    pub request_to_published: LatencySummary,
    pub hardware: serde_json::Value,
    /// The motors were disarmed with zero torque on the way out.
    pub deactivated: bool,
}

/// Runs until `shutdown`; the motors are armed first and disarmed on every way out.
pub fn run(
    scenario: &Scenario,
    hardware: &mut dyn MotorController,
    run_dir: Option<&Path>,
    shutdown: &AtomicBool,
) -> anyhow::Result<ActuatorSummary> {
    if let Err(e) = hardware.activate() {
        // Whatever the start-up armed before it failed is disarmed again.
        let _ = hardware.deactivate();
        anyhow::bail!("starting the motor controller: {e}");
    }
    tracing::info!("motors armed");
    let mut summary = ActuatorSummary::default();
    let result = Armed { hardware: &mut *hardware, summary: &mut summary }.run(scenario, shutdown);
    summary.hardware = hardware.report();
    let out = result.map(|()| summary);
    if let (Ok(summary), Some(dir)) = (&out, run_dir) {
        std::fs::write(dir.join("actuator.json"), serde_json::to_string_pretty(summary)?)?;
    }
    out
}

/// The motors while armed: dropping it (every way out, a panic too) disarms them.
struct Armed<'a> {
    hardware: &'a mut dyn MotorController,
    summary: &'a mut ActuatorSummary,
}

impl Drop for Armed<'_> {
    fn drop(&mut self) {
        match self.hardware.deactivate() {
            Ok(()) => {
                self.summary.deactivated = true;
                tracing::info!("motors disarmed with zero torque");
            }
            Err(e) => {
                tracing::error!("disarming the motors failed: {e} (the ODrive's watchdog disarms them)")
            }
        }
    }
}

impl Armed<'_> {
    /// The loop. Its publisher appears only now, with the motors armed: the supervisor takes it
    /// for the actuator's readiness.
    fn run(&mut self, scenario: &Scenario, shutdown: &AtomicBool) -> anyhow::Result<()> {
        let ipc = Ipc::new(scenario::Interface::Odrive.feedback_node())?;
        let feedback = ipc.sender::<ActuatorFeedback>()?;
        // Paired: only this run's daemon is obeyed (ipc_types::services).
        let commands = ipc.receiver_from::<TorqueCommand>(nodes::DAEMON)?;
        let p = &scenario.plant;
        let o = &scenario.hardware.odrive;
        let robot = scenario.robot;
        let check =
            CommandCheck { max_age_ns: (p.command_max_age_ms * 1e6) as u64, future_tolerance_ns: 1_000_000 };
        let watchdog_ns = (p.watchdog_timeout_ms * 1e6) as u64;
        let idle_ns = (o.idle_cycle_ms * 1e6) as u64;
        let reopen_ns = (o.reopen_ms * 1e6) as u64;
        let limit = scenario.actuator.torque_limit_nm;
        let brake_limit = p.brake_torque_nm.min(limit);
        let s = &mut *self.summary;
        let (mut to_written, mut to_published) = (Latency::default(), Latency::default());
        let (mut to_arrival, mut read) = (Latency::default(), Latency::default());
        let mut drive = Drive::IDLE;
        let mut fault: Option<Fault> = None;
        let mut wheels = WheelSpeeds { left: 0.0, right: 0.0 };
        let mut velocity = Velocity { v: 0.0, omega: 0.0, at_ns: monotonic_ns() };
        // After a fault the speed is unknown (the robot coasted unseen): no braking on a guess
        // until the wheels are read again.
        let mut known = true;
        let mut last_read_ns = monotonic_ns();
        // The braking law's hold is the one the safe mode verifies its arcs with; torques are
        // written at least that often: a cycle starts every idle cycle at the latest, and its
        // write (bounded by the reply timeout) and read (bounded by its budget) end within it.
        let hold_s = scenario.safe.hold_s(scenario.timing.control_rate_hz);
        let reply_ns = (o.reply_timeout_ms * 1e6) as u64;
        let read_cap_ns = ((hold_s * 1e9) as u64).saturating_sub(reply_ns).min(idle_ns);
        let mut applied = Torques { left: 0.0, right: 0.0 };
        let start_ns = monotonic_ns();
        let (mut last_accepted_publish_ns, mut last_arrival_ns, mut last_seq) = (0u64, 0u64, 0u64);
        let mut next_cycle_ns = start_ns;
        let mut next_reopen_ns = 0u64;
        let mut unpaired_logged_ns = 0u64;
        while !shutdown.load(Ordering::Relaxed) {
            let expiry = if drive.mode == PlantMode::Track { drive.valid_until_ns + 1 } else { u64::MAX };
            commands.wait_until(next_cycle_ns.min(expiry))?;
            let mut arrival = None;
            while let Some(cmd) = commands.receive()? {
                let now = monotonic_ns();
                match check.check(&cmd, last_accepted_publish_ns, now) {
                    Ok(mode) => {
                        s.commands_accepted += 1;
                        if mode == CommandMode::Track {
                            last_accepted_publish_ns = cmd.publish_time_ns;
                        }
                        (last_arrival_ns, last_seq) = (now, cmd.seq);
                        to_arrival.record_ns(now.saturating_sub(cmd.publish_time_ns));
                        if drive.mode == PlantMode::Watchdog {
                            tracing::warn!("valid commands again: watchdog released");
                        }
                        if drive.mode != PlantMode::Fault {
                            drive = Drive::of(mode, &cmd, check.max_age_ns);
                        }
                        arrival = Some(now);
                    }
                    Err(refusal) => {
                        s.commands_rejected += 1;
                        tracing::warn!(?refusal, seq = cmd.seq, "command refused");
                    }
                }
            }
            if commands.refused() > s.commands_from_unpaired
                && monotonic_ns() > unpaired_logged_ns + 1_000_000_000
            {
                unpaired_logged_ns = monotonic_ns();
                s.commands_from_unpaired = commands.refused();
                tracing::warn!(refused = s.commands_from_unpaired, "command from another publisher refused");
            }
            let now = monotonic_ns();
            let before = drive;
            drive = drive.expire(now, &mut s.track_expiries);
            if arrival.is_none() && now < next_cycle_ns && drive == before {
                continue;
            }
            let commanded = matches!(drive.mode, PlantMode::Track | PlantMode::Brake | PlantMode::Expired);
            if commanded && now.saturating_sub(last_arrival_ns.max(start_ns)) > watchdog_ns {
                s.watchdog_trips += 1;
                tracing::warn!("no valid command: watchdog brakes");
                drive = Drive { mode: PlantMode::Watchdog, ..Drive::IDLE };
            }
            next_cycle_ns = now + idle_ns;
            s.cycles += 1;

            // A fault: re-arm a watchdog-only one, reopen a lost link, latch the rest.
            if let Some(f) = fault.filter(|_| now >= next_reopen_ns) {
                let recovered = match f {
                    Fault::Axis { .. }
                        if o.rearm_after_watchdog
                            && f.is_watchdog_only(odrive::axis_error::WATCHDOG_TIMER_EXPIRED) =>
                    {
                        next_reopen_ns = now + reopen_ns;
                        s.rearms += 1;
                        self.hardware.rearm().map_err(|e| tracing::error!("re-arming failed: {e}")).is_ok()
                    }
                    Fault::Unreachable => {
                        next_reopen_ns = now + reopen_ns;
                        s.reopens += 1;
                        let back = self.hardware.reopen().and_then(|()| self.hardware.activate());
                        back.map_err(|e| tracing::warn!("the motor controller is still unreachable: {e}"))
                            .is_ok()
                    }
                    _ => false,
                };
                if recovered {
                    tracing::warn!(?f, "motor controller back: braking until the daemon commands");
                    fault = None;
                    last_read_ns = now;
                    drive = Drive { mode: PlantMode::Brake, ..Drive::IDLE };
                }
            }
            let result = if let Some(f) = fault {
                Err(CycleError::Fault(f))
            } else {
                // The braking law needs the speeds: measured, or while the wheels are not seen
                // (replies lost), carried forward under the torques applied since. Braking on
                // the last measured speed alone would keep decelerating a robot at rest and
                // drive it backwards.
                // Carried to now from the last reading (or, while the wheels are not seen, from
                // the last carried value) under the torques applied since.
                velocity = velocity.advance(&robot, applied, now, drive.mode != PlantMode::Track);
                let (v, omega) = (velocity.v, velocity.omega);
                let zero = Torques { left: 0.0, right: 0.0 };
                let brake =
                    || if known { brake_torques(&robot, v, omega, brake_limit, hold_s) } else { zero };
                let torques = drive.torques(brake);
                let torques = Torques {
                    left: torques.left.clamp(-limit, limit),
                    right: torques.right.clamp(-limit, limit),
                };
                self.hardware.write(torques).and_then(|()| {
                    applied = torques;
                    if let Some(a) = arrival {
                        to_written.record_ns(monotonic_ns() - a);
                    }
                    let requested = monotonic_ns();
                    // A read ends by the TRACK's expiry, so that the brake is not held off.
                    let until = if drive.mode == PlantMode::Track { drive.valid_until_ns } else { u64::MAX };
                    let budget = until.saturating_sub(requested).min(read_cap_ns);
                    if budget < reply_ns {
                        // Too little time for a reply: read in the expiry's cycle instead.
                        return Err(CycleError::Lost);
                    }
                    let wheels = self.hardware.read(std::time::Duration::from_nanos(budget));
                    read.record_ns(monotonic_ns() - requested);
                    wheels.map(|w| (w, requested))
                })
            };
            // A device that has not answered for a reopen interval is as good as gone (its errors
            // go unread): opened anew, it is checked from the start.
            let result = match result {
                Err(CycleError::Lost) if now.saturating_sub(last_read_ns) > reopen_ns => {
                    Err(CycleError::Fault(Fault::Unreachable))
                }
                r => r,
            };
            let sampled_ns = match result {
                Ok((w, requested)) => {
                    (wheels, known, last_read_ns) = (w, true, requested);
                    let (v, omega) = body_velocity(&robot, w);
                    velocity = Velocity { v, omega, at_ns: requested };
                    requested
                }
                Err(CycleError::Lost) => {
                    s.feedback_lost += 1;
                    continue;
                }
                Err(CycleError::Fault(f)) => {
                    if fault.is_none() {
                        match f {
                            Fault::Unreachable => s.faults_unreachable += 1,
                            Fault::Axis { .. } => s.faults_axis += 1,
                        }
                        // Off the fast path: the fault ends tracking anyway.
                        // Zero torque first (best effort: the link may be gone), then the why.
                        let _ = self.hardware.write(Torques { left: 0.0, right: 0.0 });
                        let why = self.hardware.explain(f);
                        tracing::error!("motor controller fault: {why}: STOP");
                        s.fault_at_end = Some(why);
                        if !matches!(f, Fault::Unreachable) {
                            let _ = self.hardware.deactivate();
                        }
                        // A watchdog-only fault is re-armed and a lost device reopened at once,
                        // then every reopen interval; the speed is unknown until read again.
                        next_reopen_ns = 0;
                        known = false;
                    }
                    fault = Some(f);
                    drive = Drive { mode: PlantMode::Fault, ..Drive::IDLE };
                    applied = Torques { left: 0.0, right: 0.0 };
                    monotonic_ns()
                }
            };
            if fault.is_none() {
                s.fault_at_end = None;
            }
            let (v, omega) = body_velocity(&robot, wheels);
            feedback.send(&ActuatorFeedback {
                layout_version: ActuatorFeedback::LAYOUT_VERSION,
                plant_mode: drive.mode as u8,
                watchdog_tripped: (drive.mode == PlantMode::Watchdog) as u8,
                seq: s.cycles,
                time_ns: sampled_ns,
                last_command_seq: last_seq,
                last_command_receive_ns: last_arrival_ns,
                commands_rejected: s.commands_rejected,
                wheel_speed_l: wheels.left,
                wheel_speed_r: wheels.right,
                v,
                omega,
                applied_tau_l: applied.left,
                applied_tau_r: applied.right,
                ..Default::default()
            })?;
            s.feedback_published += 1;
            if fault.is_none() {
                to_published.record_ns(monotonic_ns() - sampled_ns);
            }
        }
        if fault.is_none() {
            brake_to_rest(&mut *self.hardware, &robot, brake_limit, hold_s, read_cap_ns);
        }
        tracing::info!(wheel_l = wheels.left, wheel_r = wheels.right, "actuator stopping");
        s.commands_from_unpaired = commands.refused();
        s.publish_to_arrival = to_arrival.summary();
        s.command_to_written = to_written.summary();
        s.read = read.summary();
        s.request_to_published = to_published.summary();
        Ok(())
    }
}

/// On the way out, the robot is braked to rest (bounded) before the motors are disarmed: an
/// ODrive disarmed while the robot moves lets it coast.
fn brake_to_rest(
    hardware: &mut dyn MotorController,
    robot: &scenario::Robot,
    limit: f64,
    hold_s: f64,
    cycle_ns: u64,
) {
    let budget = std::time::Duration::from_nanos(cycle_ns);
    let start = monotonic_ns();
    while monotonic_ns() < start + MAX_BRAKE_NS {
        let w = match hardware.read(budget) {
            Ok(w) => w,
            // Unseen wheels get no torque (a brake held on a guess reverses the robot).
            Err(e) => {
                if hardware.write(Torques { left: 0.0, right: 0.0 }).is_err()
                    || matches!(e, CycleError::Fault(_))
                {
                    return;
                }
                continue;
            }
        };
        if w.left.abs().max(w.right.abs()) < AT_REST_RAD_S {
            return;
        }
        let (v, omega) = body_velocity(robot, w);
        if hardware.write(brake_torques(robot, v, omega, limit, hold_s)).is_err() {
            return;
        }
        std::thread::sleep(budget);
    }
    tracing::warn!("not at rest within {} s of braking: disarming anyway", MAX_BRAKE_NS as f64 * 1e-9);
}

/// Wheels slower than this [rad/s] are at rest (about 1.5 mm/s at the rim of a 3 cm wheel).
const AT_REST_RAD_S: f64 = 0.05;
/// The longest brake on the way out: well beyond a stop from the safe mode's top speed.
const MAX_BRAKE_NS: u64 = 2_000_000_000;

/// The robot's body velocity as last measured, or carried forward from there.
#[derive(Debug, Clone, Copy)]
struct Velocity {
    v: f64,
    omega: f64,
    at_ns: u64,
}

impl Velocity {
    /// Carried forward to `now_ns` under the wheel torques `applied` (eq:kinetics). Braking
    /// ends at rest: a speed that would change sign stops at zero.
    fn advance(self, robot: &scenario::Robot, applied: Torques, now_ns: u64, braking: bool) -> Self {
        let dt = now_ns.saturating_sub(self.at_ns) as f64 * 1e-9;
        let (v_dot, omega_dot) = accelerations_from_torques(robot, applied);
        let step = |x: f64, x_dot: f64| {
            let next = x + x_dot * dt;
            if braking && next * x <= 0.0 { 0.0 } else { next }
        };
        Self { v: step(self.v, v_dot), omega: step(self.omega, omega_dot), at_ns: now_ns }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_velocity_carried_forward_under_the_brake_comes_to_rest_and_stays() {
        let robot =
            scenario::Robot { mass_kg: 1.0, inertia_kg_m2: 0.025, wheel_radius_m: 0.03, axle_length_m: 0.15 };
        let mut x = Velocity { v: 0.4, omega: -1.0, at_ns: 0 };
        let period_ns = 5_000_000;
        for k in 1..=400 {
            let brake = brake_torques(&robot, x.v, x.omega, 0.5, period_ns as f64 * 1e-9);
            let before = x;
            x = x.advance(&robot, brake, k * period_ns, true);
            assert!(
                x.v.abs() <= before.v.abs() && x.omega.abs() <= before.omega.abs(),
                "{before:?} -> {x:?}"
            );
            assert!(x.v * 0.4 >= 0.0 && -x.omega >= 0.0, "never reversed: {x:?}");
        }
        assert!(x.v.abs() < 1e-6 && x.omega.abs() < 1e-6, "at rest after 2 s: {x:?}");
        // The last measured speed alone, braked on for the same time, reverses the robot.
        let stale = brake_torques(&robot, 0.4, -1.0, 0.5, period_ns as f64 * 1e-9);
        let (v_dot, _) = accelerations_from_torques(&robot, stale);
        assert!(0.4 + v_dot * 2.0 < -1.0, "the bug this guards against");
    }
}
