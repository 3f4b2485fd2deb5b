//! Every bound a fault is held to, derived in one place from the scenario (through the very
//! parameters the processes take from it: the daemon's [`Params`], the gate's [`GateParams`],
//! the bridge's [`Pacing`]) and from the simulation's model of links and compute time. The
//! tests call these and never restate a number; in virtual time each bound is exact.

use actuator::gate::GateParams;
use controller::safe::backup::full_torque_stop_time;
use daemon::safety::{Params, command_validity_ns};
use mocap_bridge::pacing::Pacing;
use scenario::{Interface, Scenario};

use crate::config::SimConfig;
use crate::schedule::LinkName;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    pub daemon: Params,
    pub gate: GateParams,
    /// The control (and pose) period [ns].
    pub frame_ns: u64,
    /// The simulated source's latency, capture to publish [ns].
    pub latency_ns: u64,
    pub tick_ns: u64,
    /// How often the gate's watchdog is checked: at each tick of the plant, or each cycle of
    /// the actuator (on every command, else every `idle_cycle_ms`).
    pub gate_cycle_ns: u64,
    /// With an ODrive: its own watchdog's timeout [ns].
    pub drive_watchdog_ns: u64,
    /// A TRACK's validity after its pose's capture [ns].
    pub command_validity_ns: u64,
    /// The longest each link takes [ns].
    pub pose_link_ns: u64,
    pub command_link_ns: u64,
    pub feedback_link_ns: u64,
    /// The longest control step [ns], without a `compute` fault.
    pub step_ns: u64,
    robot: scenario::Robot,
}

impl Bounds {
    pub fn of(s: &Scenario, cfg: &SimConfig) -> Self {
        let pacing = Pacing::of(s);
        Self {
            daemon: Params::new(&s.daemon),
            gate: GateParams::of(s),
            frame_ns: pacing.frame_ns(),
            latency_ns: pacing.latency_ns,
            tick_ns: plant_sim::core::tick_ns(s),
            gate_cycle_ns: match s.hardware.interface {
                Interface::Sim => plant_sim::core::tick_ns(s),
                Interface::Odrive => (s.hardware.odrive.idle_cycle_ms * 1e6) as u64,
            },
            drive_watchdog_ns: (s.hardware.odrive.watchdog_timeout_ms * 1e6) as u64,
            command_validity_ns: command_validity_ns(s, s.daemon.controller),
            pose_link_ns: cfg.delay(LinkName::Pose).max_ns(),
            command_link_ns: cfg.delay(LinkName::Command).max_ns(),
            feedback_link_ns: cfg.delay(LinkName::Feedback).max_ns(),
            step_ns: cfg.compute_ns + cfg.compute_jitter_ns,
            robot: s.robot,
        }
    }

    /// Whether the run is the safe mode's own model in time: every link and step instant (the
    /// pose acted on the instant it is captured, its command applied the instant it is sent).
    pub fn instant(&self) -> bool {
        self.latency_ns == 0
            && self.pose_link_ns == 0
            && self.command_link_ns == 0
            && self.feedback_link_ns == 0
            && self.step_ns == 0
    }

    /// Poses stop, or every pose is refused: STOP at the latest this long after the capture of
    /// the last pose the daemon accepted (its pose deadline; a run of refused poses can only
    /// bring it earlier).
    pub fn pose_stop_ns(&self) -> u64 {
        self.daemon.pose_deadline_ns
    }

    /// The wheel feedback stops or goes stale: STOP at the latest this long after the stamp of
    /// the newest fresh feedback (its maximum age, and the nanosecond after which it is too old).
    pub fn feedback_stop_ns(&self) -> u64 {
        self.daemon.feedback_max_age_ns + 1
    }

    /// A pose that starts the daemon's STOP on arrival (a reset numbering, the end of the
    /// stream): at the latest this long after its capture, the source's latency and the link.
    pub fn arrival_stop_ns(&self) -> u64 {
        self.latency_ns + self.pose_link_ns
    }

    /// SIGTERM while the poses flow: a process ends after its next wake-up (its shell checks
    /// the flag once per loop), which comes with the next frame at the latest: a frame after the
    /// signal (to the nanosecond's rounding of the frame instants), and that step. The daemon's
    /// shutdown STOP comes at most this long after the signal.
    pub fn terminated_ns(&self) -> u64 {
        self.frame_ns + 1 + self.step_ns
    }

    /// The bridge's SIGTERM: its next frame, then the end of the stream, which stops the daemon
    /// on arrival (a step later at most, if the frame before it is being taken).
    pub fn stream_end_ns(&self) -> u64 {
        self.frame_ns + 1 + self.arrival_stop_ns() + self.step_ns
    }

    /// No valid command reaches the plant (or the actuator): its watchdog trips at the latest
    /// this long after the last one's arrival (its timeout, at the first tick or cycle after).
    pub fn watchdog_trip_ns(&self) -> u64 {
        self.gate.watchdog_ns + self.gate_cycle_ns
    }

    /// An ODrive whose actuator stopped writing holds the last torque at most this long after
    /// the last write (each feeds its watchdog): its timeout, at its first tick after.
    pub fn drive_hold_ns(&self) -> u64 {
        self.drive_watchdog_ns + self.tick_ns
    }

    /// The valid poses (each answered with a recovering STOP but the last) before the daemon acts
    /// again after any fault.
    pub fn recovery_poses(&self) -> u64 {
        self.daemon.resume_after_valid_poses as u64
    }

    /// The braking law stops the robot from `(v, omega)` within this [ns]: the time at the
    /// larger wheel's torque limit, plus a tick for the last step (re-planned every tick, it
    /// decelerates linearly: [`controller::safe::backup`]).
    pub fn braking_ns(&self, v: f64, omega: f64) -> u64 {
        (full_torque_stop_time(&self.robot, v, omega, self.gate.brake_limit_nm) * 1e9).ceil() as u64
            + self.tick_ns
    }

    /// The delay of a `delay` fault whose pose reaches the daemon `margin_ns` before (negative:
    /// after) its pose deadline: the frame before it set the deadline, a frame before its
    /// capture; it is published the delay after its capture (longer than the source's latency)
    /// and crosses the link. Exact to the nanosecond's rounding of the frame instants.
    pub fn delay_to_deadline_ms(&self, margin_ns: i64) -> f64 {
        let after_capture = self.daemon.pose_deadline_ns as i64 - self.frame_ns as i64 - margin_ns;
        (after_capture - self.pose_link_ns as i64) as f64 * 1e-6
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The bounds of the experiment scenario, written out by hand from its file
    /// (`scenarios/paper-experiment.toml`) and the simulation's default model, so that a bug in
    /// the functions the processes and [`Bounds::of`] share cannot cancel out in the suite.
    #[test]
    fn the_experiment_scenarios_bounds_are_the_ones_its_file_gives() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/paper-experiment.toml");
        let b = Bounds::of(&Scenario::load(path).unwrap(), &SimConfig::default());
        // pose_deadline_ms = 10
        assert_eq!(b.pose_stop_ns(), 10_000_000);
        // feedback_max_age_ms = 20, and the nanosecond after which it is too old
        assert_eq!(b.feedback_stop_ns(), 20_000_001);
        // watchdog_timeout_ms = 50, at the next tick of the plant's rate_hz = 1000
        assert_eq!(b.watchdog_trip_ns(), 51_000_000);
        // resume_after_valid_poses = 33
        assert_eq!(b.recovery_poses(), 33);
        // max_consecutive_rejections = 5
        assert_eq!(b.daemon.max_consecutive_rejections, 5);
        // safe mode: a period of control_rate_hz = 330 plus hold_allowance_ms = 3, truncated
        assert_eq!(b.command_validity_ns, 3_030_303 + 3_000_000);
        // 1/330 s, truncated to the nanosecond
        assert_eq!(b.frame_ns, 3_030_303);
        // mocap latency_ms = 0, and the pose link's 50 us
        assert_eq!(b.arrival_stop_ns(), 50_000);
        // a control step of 10 us, no jitter
        assert_eq!(b.step_ns, 10_000);
        // SIGTERM: the next frame, and its step (and the link, for the end of the stream)
        assert_eq!(b.terminated_ns(), 3_030_304 + 10_000);
        assert_eq!(b.stream_end_ns(), 3_030_304 + 50_000 + 10_000);
    }

    /// The same with the wheels behind an ODrive (`scenarios/odrive-emulated.toml`).
    #[test]
    fn the_odrive_scenarios_bounds_are_the_ones_its_file_gives() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../scenarios/odrive-emulated.toml");
        let b = Bounds::of(&Scenario::load(path).unwrap(), &SimConfig::default());
        // the actuator's gate: watchdog_timeout_ms = 50 (the plant's), checked every cycle of
        // idle_cycle_ms = 5 at the latest
        assert_eq!(b.watchdog_trip_ns(), 55_000_000);
        // the ODrive's watchdog_timeout_ms = 100, at the next tick of plant.rate_hz = 1000
        assert_eq!(b.drive_hold_ns(), 101_000_000);
        assert_eq!(b.feedback_stop_ns(), 20_000_001);
    }
}
