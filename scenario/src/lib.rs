//! The scenario file.
//!
//! One TOML file describes a run: the robot, the controller's gains, the goal, the obstacles, the
//! initial state and the rates. Every parameter is declared here once, with its type, its default
//! (or none, when a run without it would be meaningless), its meaning in a doc comment, and its
//! validation in the section's `validate`. Unknown keys are errors: a misspelt gain must not be
//! replaced silently by its default.
//!
//! Symbols follow the paper (`../shared/seed`, "Further Results on Safety-Critical Stabilization of
//! Force-Controlled Nonholonomic Mobile Robots").

mod bodies;
mod error;
mod hardware;
mod kind;
mod mocap;
mod recorder;
mod safe;
mod sections;

pub use bodies::*;
pub use error::ConfigError;
pub use hardware::*;
pub use kind::ControllerKind;
pub use mocap::*;
pub use recorder::Recorder;
pub use safe::Safe;
pub use sections::*;

use std::path::{Path, PathBuf};

use serde::Deserialize;

/// A whole run, as read from one scenario file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Free text shown in summaries.
    #[serde(default)]
    pub description: String,
    pub robot: Robot,
    #[serde(default)]
    pub controller: Controller,
    /// The `safe` mode's own parameters (the paper's gains above serve its nominal law too).
    #[serde(default)]
    pub safe: Safe,
    pub goal: Pose,
    /// Circular obstacles, one CBF row each.
    #[serde(default)]
    pub obstacles: Vec<Obstacle>,
    /// Moving bodies: their classes' limits, the capture volume, the simulated ones.
    #[serde(default)]
    pub bodies: Bodies,
    pub initial: InitialState,
    #[serde(default)]
    pub timing: Timing,
    #[serde(default)]
    pub actuator: Actuator,
    #[serde(default)]
    pub plant: Plant,
    #[serde(default)]
    pub hardware: Hardware,
    #[serde(default)]
    pub daemon: Daemon,
    #[serde(default)]
    pub mocap: Mocap,
    #[serde(default)]
    pub supervisor: Supervisor,
    #[serde(default)]
    pub recorder: Recorder,
    #[serde(default)]
    pub realtime: Realtime,
    /// Fault injection schedule (empty in production).
    #[serde(default)]
    pub faults: Vec<Fault>,
}

impl Scenario {
    /// Reads, parses and validates a scenario file. Every error names the file and the key.
    pub fn load(path: impl AsRef<Path>) -> Result<Self, ConfigError> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { file: path.to_path_buf(), source })?;
        Self::parse(&text, path)
    }

    /// Parses and validates scenario text; `file` is only used in error messages.
    pub fn parse(text: &str, file: &Path) -> Result<Self, ConfigError> {
        let file: PathBuf = file.to_path_buf();
        let deserializer = toml::Deserializer::parse(text).map_err(|e| ConfigError::Parse {
            file: file.clone(),
            key: String::new(),
            message: e.to_string(),
        })?;
        let scenario: Scenario =
            serde_path_to_error::deserialize(deserializer).map_err(|e| ConfigError::Parse {
                file: file.clone(),
                // A key missing at the top level has the path "."
                key: Some(e.path().to_string()).filter(|p| p != ".").unwrap_or_default(),
                message: e.inner().to_string(),
            })?;
        scenario.validate().map_err(|(key, reason)| ConfigError::Invalid { file, key, reason })?;
        Ok(scenario)
    }

    fn validate(&self) -> Result<(), (String, String)> {
        self.robot.validate("robot")?;
        self.controller.validate("controller")?;
        self.safe.validate("safe")?;
        self.goal.validate("goal")?;
        if self.obstacles.len() > MAX_OBSTACLES {
            return Err((
                "obstacles".into(),
                format!("at most {MAX_OBSTACLES} obstacles are supported, got {}", self.obstacles.len()),
            ));
        }
        for (i, obstacle) in self.obstacles.iter().enumerate() {
            obstacle.validate(&format!("obstacles[{i}]"))?;
        }
        self.bodies.validate("bodies")?;
        self.initial.validate("initial")?;
        self.timing.validate("timing")?;
        self.actuator.validate("actuator")?;
        self.plant.validate("plant")?;
        self.hardware.validate("hardware")?;
        self.daemon.validate("daemon")?;
        self.mocap.validate("mocap")?;
        self.supervisor.validate("supervisor")?;
        self.recorder.validate("recorder")?;
        self.realtime.validate("realtime")?;
        for (i, fault) in self.faults.iter().enumerate() {
            fault.validate(&format!("faults[{i}]"))?;
        }
        self.cross_check()
    }

    /// The fastest wheel speed the daemon's limits allow [rad/s]: faster feedback is a sensor
    /// fault, and an ODrive is told to govern its motors well below what lies beyond.
    pub fn max_wheel_speed_radps(&self) -> f64 {
        (self.daemon.max_speed_mps + self.daemon.max_yaw_rate_radps * self.robot.axle_length_m)
            / self.robot.wheel_radius_m
    }

    /// The bodies the motion capture reports besides the robot, in the order the daemon's
    /// tracker keeps them: `[[mocap.vrpn.others]]` for VRPN, `[[bodies.simulated]]` for the
    /// simulated source (the ids after the robot's, in order), none for a replay.
    pub fn declared_bodies(&self) -> Vec<DeclaredBody> {
        match self.mocap.source {
            MocapSource::Vrpn => self
                .mocap
                .vrpn
                .others
                .iter()
                .map(|o| DeclaredBody { body_id: o.body_id, class: o.class })
                .collect(),
            MocapSource::Sim => (1..)
                .zip(&self.bodies.simulated)
                .map(|(i, b)| DeclaredBody { body_id: self.mocap.body_id.wrapping_add(i), class: b.class })
                .collect(),
            MocapSource::Replay => Vec::new(),
        }
    }

    /// Relations between sections: each error names the key to change.
    fn cross_check(&self) -> Result<(), (String, String)> {
        let fail = |key: &str, reason: String| Err((key.to_string(), reason));
        if self.recorder.scene_rate_hz > self.plant.rate_hz {
            return fail(
                "recorder.scene_rate_hz",
                format!(
                    "must be at most plant.rate_hz ({}), got {}",
                    self.plant.rate_hz, self.recorder.scene_rate_hz
                ),
            );
        }
        for (what, key, x, y) in [
            ("start", "initial", self.initial.x_m, self.initial.y_m),
            ("goal", "goal", self.goal.x_m, self.goal.y_m),
        ] {
            if let Some((i, o)) =
                self.obstacles.iter().enumerate().find(|(_, o)| (x - o.x_m).hypot(y - o.y_m) <= o.radius_m)
            {
                return fail(
                    key,
                    format!("the {what} ({x}, {y}) is inside obstacles[{i}] (radius {} m)", o.radius_m),
                );
            }
        }
        let d = &self.daemon;
        if d.controller != ControllerKind::Safe && !self.declared_bodies().is_empty() {
            // Only the `safe` filter keeps clear of bodies: another law would drive past them.
            return fail(
                "daemon.controller",
                format!(
                    "must be \"safe\" where the motion capture reports other bodies ({} declared), got \"{}\"",
                    self.declared_bodies().len(),
                    d.controller
                ),
            );
        }
        // The daemon refuses poses that imply a faster robot than daemon.max_speed_mps.
        if self.safe.max_speed_mps >= d.max_speed_mps {
            return fail(
                "safe.max_speed_mps",
                format!(
                    "must be below daemon.max_speed_mps ({}), which refuses poses of a faster robot, got {}",
                    d.max_speed_mps, self.safe.max_speed_mps
                ),
            );
        }
        if d.controller == ControllerKind::Safe {
            // The filter verifies braking with its own torque limit; every fallback below it must
            // brake at least as hard, and apply the small torques at the end of a stop.
            let planned = self.safe.torque_limit_nm.min(self.actuator.torque_limit_nm);
            let braking = self.plant.brake_torque_nm.min(self.actuator.torque_limit_nm);
            if braking < planned {
                return fail(
                    "plant.brake_torque_nm",
                    format!(
                        "the safe mode plans with {planned} N m per wheel (safe.torque_limit_nm, actuator.torque_limit_nm) \
                         and the plant must brake at least as hard, got {}",
                        self.plant.brake_torque_nm
                    ),
                );
            }
            let hold_ms = self.safe.hold_s(self.timing.control_rate_hz) * 1e3;
            if hold_ms > d.pose_max_age_ms {
                return fail(
                    "safe.hold_allowance_ms",
                    format!(
                        "a command's hold ({hold_ms:.3} ms: a period plus this) must end within daemon.pose_max_age_ms ({}), got {}",
                        d.pose_max_age_ms, self.safe.hold_allowance_ms
                    ),
                );
            }
            if self.plant.brake_torque_nm > self.actuator.torque_limit_nm {
                return fail(
                    "plant.brake_torque_nm",
                    format!(
                        "the safe mode's brake must be within actuator.torque_limit_nm ({}): a wheel the motor \
                         clips alone leaves the verified arc, got {}",
                        self.actuator.torque_limit_nm, self.plant.brake_torque_nm
                    ),
                );
            }
            if 1.0 / self.plant.rate_hz > hold_ms * 1e-3 {
                return fail(
                    "plant.rate_hz",
                    format!(
                        "the plant's tick must not exceed the safe mode's hold ({hold_ms:.3} ms), got {} Hz",
                        self.plant.rate_hz
                    ),
                );
            }
            if self.actuator.viscous_friction_nms > 0.0 {
                return fail(
                    "actuator.viscous_friction_nms",
                    format!(
                        "friction bends the safe mode's braking off its verified arc; it needs 0, got {}",
                        self.actuator.viscous_friction_nms
                    ),
                );
            }
            for (what, key, x, y) in [
                ("start", "initial", self.initial.x_m, self.initial.y_m),
                ("goal", "goal", self.goal.x_m, self.goal.y_m),
            ] {
                let near = |o: &&Obstacle| (x - o.x_m).hypot(y - o.y_m) < o.radius_m + self.safe.margin_m;
                if let Some((i, o)) = self.obstacles.iter().enumerate().find(|(_, o)| near(o)) {
                    return fail(
                        key,
                        format!(
                            "the {what} ({x}, {y}) is within safe.margin_m ({} m) of obstacles[{i}] (radius {} m): \
                             the safe mode would not move",
                            self.safe.margin_m, o.radius_m
                        ),
                    );
                }
            }
            if self.actuator.dead_zone_nm > 0.0 {
                return fail(
                    "actuator.dead_zone_nm",
                    format!(
                        "the safe mode's braking ends with torques a dead zone drops; it needs 0, got {}",
                        self.actuator.dead_zone_nm
                    ),
                );
            }
        }
        let frame_ms = 1e3 / self.timing.control_rate_hz;
        // A pose arrives a frame (plus the source's latency) after the last: a deadline shorter
        // than that is missed by every pose.
        if d.pose_deadline_ms <= frame_ms + self.mocap.latency_ms {
            return fail(
                "daemon.pose_deadline_ms",
                format!(
                    "must exceed a frame ({frame_ms:.3} ms) plus mocap.latency_ms ({}), got {}",
                    self.mocap.latency_ms, d.pose_deadline_ms
                ),
            );
        }
        if d.pose_max_age_ms <= frame_ms + self.mocap.latency_ms {
            return fail(
                "daemon.pose_max_age_ms",
                format!(
                    "must exceed a frame ({frame_ms:.3} ms) plus mocap.latency_ms ({}): every pose would be too old, got {}",
                    self.mocap.latency_ms, d.pose_max_age_ms
                ),
            );
        }
        // A reconnected VRPN stream must find the daemon stopped, so that it resumes only after
        // its run of valid poses: the bridge waits at least this long before reconnecting.
        if self.mocap.source == MocapSource::Vrpn && self.mocap.vrpn.reconnect_min_ms <= d.pose_deadline_ms {
            return fail(
                "mocap.vrpn.reconnect_min_ms",
                format!(
                    "must exceed daemon.pose_deadline_ms ({}): a reconnection faster than the deadline would skip the daemon's recovery, got {}",
                    d.pose_deadline_ms, self.mocap.vrpn.reconnect_min_ms
                ),
            );
        }
        if self.mocap.max_truth_age_ms <= d.feedback_max_age_ms {
            return fail(
                "mocap.max_truth_age_ms",
                format!(
                    "must exceed daemon.feedback_max_age_ms ({}): a dead plant must show as stale feedback first, got {}",
                    d.feedback_max_age_ms, self.mocap.max_truth_age_ms
                ),
            );
        }
        if d.feedback_max_age_ms <= 1e3 / self.plant.rate_hz {
            return fail(
                "daemon.feedback_max_age_ms",
                format!(
                    "must exceed the plant's tick ({} ms), got {}",
                    1e3 / self.plant.rate_hz,
                    d.feedback_max_age_ms
                ),
            );
        }
        let emulated = self.hardware.interface == Interface::Odrive && self.hardware.odrive.emulated;
        for (i, f) in self.faults.iter().enumerate() {
            let (site, ok) = match f.kind.site() {
                FaultSite::Plant => (
                    "the simulated plant (hardware.interface = \"sim\")",
                    self.hardware.interface == Interface::Sim,
                ),
                FaultSite::OdriveEmulator => ("the ODrive emulator (hardware.odrive.emulated)", emulated),
                FaultSite::MocapBridge => ("the mocap-bridge", true),
            };
            if !ok {
                return fail(
                    &format!("faults[{i}].kind"),
                    format!("{} is carried out by {site}, which this scenario does not run", f.kind.name()),
                );
            }
        }
        if self.hardware.interface == Interface::Odrive {
            let o = &self.hardware.odrive;
            if self.mocap.source == MocapSource::Sim && !o.emulated {
                return fail(
                    "mocap.source",
                    "the simulated source reads the simulated robot's truth; real motors need real poses \
                     (vrpn or replay), or set hardware.odrive.emulated"
                        .into(),
                );
            }
            // The ODrive's watchdog measures the actuator's silence: a working actuator writes at
            // least every idle cycle plus a read's budget (another idle cycle).
            if o.watchdog_timeout_ms <= 2.0 * o.idle_cycle_ms || o.watchdog_timeout_ms > 1000.0 {
                return fail(
                    "hardware.odrive.watchdog_timeout_ms",
                    format!(
                        "must exceed two idle cycles ({} ms: a working actuator's longest silence) and be at most \
                         1000 (it bounds how long a dead host's last torque stays applied), got {}",
                        2.0 * o.idle_cycle_ms,
                        o.watchdog_timeout_ms
                    ),
                );
            }
            // Torques are written at least every safe-mode hold (the gap its arcs assume): an idle
            // cycle within it, and a write's timeout plus at least one reply's inside it.
            let hold_ms = self.safe.hold_s(self.timing.control_rate_hz) * 1e3;
            if o.idle_cycle_ms > hold_ms || hold_ms - o.reply_timeout_ms < o.reply_timeout_ms {
                return fail(
                    "hardware.odrive.idle_cycle_ms",
                    format!(
                        "must be at most the safe mode's hold ({hold_ms:.3} ms), which must also hold two reply timeouts \
                         (hardware.odrive.reply_timeout_ms = {}), got {}",
                        o.reply_timeout_ms, o.idle_cycle_ms
                    ),
                );
            }
            if o.reopen_ms <= d.feedback_max_age_ms {
                return fail(
                    "hardware.odrive.reopen_ms",
                    format!(
                        "must exceed daemon.feedback_max_age_ms ({}): a device silent that long is taken for gone, got {}",
                        d.feedback_max_age_ms, o.reopen_ms
                    ),
                );
            }
            // About 100 bytes a cycle go out (two torques, three queries), 10 bits each on a UART.
            let cycle_ms = 1e3 / self.timing.control_rate_hz;
            let line_ms = 100.0 * 10.0 / o.baud_rate as f64 * 1e3;
            if line_ms > cycle_ms / 2.0 {
                return fail(
                    "hardware.odrive.baud_rate",
                    format!(
                        "a cycle's 100 bytes take {line_ms:.2} ms on the line, more than half a control period ({cycle_ms:.2} ms), got {}",
                        o.baud_rate
                    ),
                );
            }
            let cycle_ms = o.idle_cycle_ms + 2.0 * o.reply_timeout_ms;
            if cycle_ms >= d.feedback_max_age_ms {
                return fail(
                    "hardware.odrive.idle_cycle_ms",
                    format!(
                        "with two replies' timeouts ({cycle_ms} ms) it must stay below daemon.feedback_max_age_ms ({}), got {}",
                        d.feedback_max_age_ms, o.idle_cycle_ms
                    ),
                );
            }
        }
        // The plant's watchdog is the last line of defence: it must not fire while the daemon
        // does its job (a command every frame, a STOP every stop_repeat_ms while stopped, and
        // at worst a pose deadline of silence before the STOP).
        let busiest_gap_ms = d.stop_repeat_ms.max(d.pose_deadline_ms + frame_ms);
        if self.plant.watchdog_timeout_ms <= busiest_gap_ms {
            return fail(
                "plant.watchdog_timeout_ms",
                format!(
                    "must exceed the longest silence of a working daemon ({busiest_gap_ms:.3} ms: daemon.stop_repeat_ms, \
                     or daemon.pose_deadline_ms plus a frame), got {}",
                    self.plant.watchdog_timeout_ms
                ),
            );
        }
        Ok(())
    }
}

/// Upper bound on obstacles, so that the controller's per-step QP works in fixed-size arrays.
pub const MAX_OBSTACLES: usize = 8;

#[cfg(test)]
mod tests;
