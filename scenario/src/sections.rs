//! The sections of a scenario file. Doc comments are the parameters' descriptions; `default_*`
//! functions are their defaults; `validate` states what is accepted.

use serde::Deserialize;

use crate::ControllerKind;

use crate::error::{
    Check, at_least, duration, finite, non_negative, positive, positive_or_inf, rate, require, short_duration,
};

/// The robot's physical parameters (paper, eq:kinetics; Section 4.1 measured them).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Robot {
    /// Mass `m` [kg].
    pub mass_kg: f64,
    /// Yaw inertia `I` [kg m^2].
    pub inertia_kg_m2: f64,
    /// Wheel radius `r` [m].
    pub wheel_radius_m: f64,
    /// The paper's "wheel axle length" `R` [m] as it enters eq:kinetics and eq:transform.
    pub axle_length_m: f64,
}

impl Robot {
    pub(crate) fn validate(&self, s: &str) -> Check {
        positive(s, "mass_kg", self.mass_kg)?;
        positive(s, "inertia_kg_m2", self.inertia_kg_m2)?;
        positive(s, "wheel_radius_m", self.wheel_radius_m)?;
        positive(s, "axle_length_m", self.axle_length_m)
    }
}

/// Gains of the nominal law, the CLF, the CBF and the gamma-m QP (paper, Prop. 1-3, Theorem 1),
/// plus the arrival hold law the paper leaves open. Defaults are the paper's values.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Controller {
    /// `k_rho` > 0: distance gain of the nominal law (Prop. 1).
    pub k_rho: f64,
    /// `k_alpha` > 0: heading gain of the nominal law.
    pub k_alpha: f64,
    /// `lambda` >= 1: bearing weight in `omega*` and `W1`.
    pub lambda: f64,
    /// `k_z` > 0: gain of the `z` error dynamics (eq:17) and weight in `U`.
    pub k_z: f64,
    /// `k_omega` > 0: gain of the `omega~` error dynamics (eq:17) and weight in `U`.
    pub k_omega: f64,
    /// `mu` > 0: weight of the kinematic part of the CLF (eq:V).
    pub mu: f64,
    /// `epsilon` > 0: scale of the class-K term of the CLF row (eq:QP1); the paper's simulation uses
    /// `mu / 2`.
    pub epsilon: f64,
    /// `m` >= 1: slack weight of the gamma-m QP.
    pub m: f64,
    /// `gamma` >= 1: gain of `gamma_f` on the CLF row. `gamma m / (m + 1) = 1` gives asymptotic
    /// stability (Theorem 1).
    pub gamma: f64,
    /// Slope of the linear class-K function `alpha_h(s) = alpha_h_gain * s` of the CBF row.
    pub alpha_h_gain: f64,
    /// `l_v` > 0: kinetic-energy weight on `v^2` in `h` (eq:h16).
    pub l_v: f64,
    /// `l_omega` > 0: weight on `omega^2` in `h`.
    pub l_omega: f64,
    /// Below this distance to the goal [m] the controller hands over to the hold law (polar
    /// coordinates are singular at `rho = 0`).
    pub arrival_radius_m: f64,
    /// The hold law hands back to the QP only beyond this distance [m] (hysteresis).
    pub hold_exit_radius_m: f64,
    /// Rate [1/s] of the hold law `u_v = -k v`, `u_omega = -k omega`.
    pub hold_gain_per_s: f64,
}

impl Default for Controller {
    fn default() -> Self {
        Self {
            k_rho: 2.0,
            k_alpha: 2.0,
            lambda: 3.0,
            k_z: 4.0,
            k_omega: 4.0,
            mu: 0.05,
            epsilon: 0.025,
            m: 1.0,
            gamma: 2.0,
            alpha_h_gain: 2.0,
            l_v: 1.0,
            l_omega: 1.0,
            arrival_radius_m: 0.003,
            hold_exit_radius_m: 0.01,
            hold_gain_per_s: 10.0,
        }
    }
}

impl Controller {
    pub(crate) fn validate(&self, s: &str) -> Check {
        positive(s, "k_rho", self.k_rho)?;
        positive(s, "k_alpha", self.k_alpha)?;
        at_least(s, "lambda", self.lambda, 1.0)?;
        positive(s, "k_z", self.k_z)?;
        positive(s, "k_omega", self.k_omega)?;
        positive(s, "mu", self.mu)?;
        positive(s, "epsilon", self.epsilon)?;
        // The CLF row's class-K term needs mu W Wdot to dominate: with epsilon >= mu the row is
        // infeasible where b1 = 0 (the note on the CLF row).
        require(self.epsilon < self.mu, s, "epsilon", || {
            format!("must be < mu ({}), got {}", self.mu, self.epsilon)
        })?;
        at_least(s, "m", self.m, 1.0)?;
        at_least(s, "gamma", self.gamma, 1.0)?;
        positive(s, "alpha_h_gain", self.alpha_h_gain)?;
        positive(s, "l_v", self.l_v)?;
        positive(s, "l_omega", self.l_omega)?;
        positive(s, "arrival_radius_m", self.arrival_radius_m)?;
        positive(s, "hold_exit_radius_m", self.hold_exit_radius_m)?;
        require(self.hold_exit_radius_m >= self.arrival_radius_m, s, "hold_exit_radius_m", || {
            format!(
                "must be >= arrival_radius_m ({}), got {}",
                self.arrival_radius_m, self.hold_exit_radius_m
            )
        })?;
        positive(s, "hold_gain_per_s", self.hold_gain_per_s)
    }
}

/// A planar pose in the world frame.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pose {
    pub x_m: f64,
    pub y_m: f64,
    pub theta_rad: f64,
}

impl Pose {
    pub(crate) fn validate(&self, s: &str) -> Check {
        finite(s, "x_m", self.x_m)?;
        finite(s, "y_m", self.y_m)?;
        finite(s, "theta_rad", self.theta_rad)
    }
}

/// A circular obstacle: `h0 = gain ((x - x_m)^2 + (y - y_m)^2 - radius_m^2)` in the world frame
/// (the paper's scenarios use `gain = 40`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Obstacle {
    pub x_m: f64,
    pub y_m: f64,
    /// Radius of the disc the robot's centre must stay out of [m].
    pub radius_m: f64,
    /// Scale of `h0` [1/m^2 in the units of `h`].
    #[serde(default = "default_obstacle_gain")]
    pub gain: f64,
}

fn default_obstacle_gain() -> f64 {
    40.0
}

impl Obstacle {
    pub(crate) fn validate(&self, s: &str) -> Check {
        finite(s, "x_m", self.x_m)?;
        finite(s, "y_m", self.y_m)?;
        positive(s, "radius_m", self.radius_m)?;
        positive(s, "gain", self.gain)
    }
}

/// The robot's state at `t = 0` (world frame).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialState {
    pub x_m: f64,
    pub y_m: f64,
    pub theta_rad: f64,
    #[serde(default)]
    pub v_mps: f64,
    #[serde(default)]
    pub omega_radps: f64,
}

impl InitialState {
    pub(crate) fn validate(&self, s: &str) -> Check {
        finite(s, "x_m", self.x_m)?;
        finite(s, "y_m", self.y_m)?;
        finite(s, "theta_rad", self.theta_rad)?;
        finite(s, "v_mps", self.v_mps)?;
        finite(s, "omega_radps", self.omega_radps)
    }
}

/// Rates of the control loop and of the simulator's integrator.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Timing {
    /// Control (and motion-capture) rate [Hz]; the paper's VICON streams at 330 Hz.
    pub control_rate_hz: f64,
    /// Longest RK4 substep of the simulator [s].
    pub max_substep_s: f64,
}

impl Default for Timing {
    fn default() -> Self {
        Self { control_rate_hz: 330.0, max_substep_s: 1e-3 }
    }
}

impl Timing {
    pub(crate) fn validate(&self, s: &str) -> Check {
        rate(s, "control_rate_hz", self.control_rate_hz)?;
        positive(s, "max_substep_s", self.max_substep_s)?;
        require(self.max_substep_s <= 0.1, s, "max_substep_s", || {
            format!("must be <= 0.1 s for a meaningful integration, got {}", self.max_substep_s)
        })
    }
}

/// What the motors do with a torque command. The default limit, 0.5 N m per wheel, fits the
/// paper's 1 kg robot on 3 cm wheels (the experiment peaks at 0.29 N m); the paper's idealised
/// simulation sets `inf` to reproduce its equations, which the real-time plant refuses (a real
/// motor has a limit). The offline summary reports when the limit bites.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Actuator {
    /// Saturation of each wheel torque [N m]; `inf` for none.
    pub torque_limit_nm: f64,
    /// Commands with `|tau|` at or below this are not applied (motor dead zone) [N m].
    pub dead_zone_nm: f64,
    /// Viscous friction at each wheel, `tau_f = -c phi_dot` [N m s/rad].
    pub viscous_friction_nms: f64,
}

impl Default for Actuator {
    fn default() -> Self {
        Self { torque_limit_nm: 0.5, dead_zone_nm: 0.0, viscous_friction_nms: 0.0 }
    }
}

impl Actuator {
    pub(crate) fn validate(&self, s: &str) -> Check {
        positive_or_inf(s, "torque_limit_nm", self.torque_limit_nm)?;
        non_negative(s, "dead_zone_nm", self.dead_zone_nm)?;
        non_negative(s, "viscous_friction_nms", self.viscous_friction_nms)
    }
}

/// The real-time plant (plant-sim standing in for the motor drivers).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Plant {
    /// Integrator and publishing rate [Hz], paced by absolute deadlines.
    pub rate_hz: f64,
    /// No valid command for this long [ms] and the plant brakes on its own. Three missed
    /// control periods plus the daemon's pose deadline would still be well inside it.
    pub watchdog_timeout_ms: f64,
    /// Wheel torque [N m] of the braking law on STOP, HOLD and watchdog: proportional
    /// deceleration of `v` and `omega` with the larger wheel at this torque, which stops on a
    /// circular arc (`controller::safe::backup`).
    pub brake_torque_nm: f64,
    /// A command published longer ago than this [ms] when it arrives is refused.
    pub command_max_age_ms: f64,
}

impl Default for Plant {
    fn default() -> Self {
        Self { rate_hz: 1000.0, watchdog_timeout_ms: 50.0, brake_torque_nm: 0.5, command_max_age_ms: 20.0 }
    }
}

impl Plant {
    pub(crate) fn validate(&self, s: &str) -> Check {
        rate(s, "rate_hz", self.rate_hz)?;
        require(self.rate_hz <= 20_000.0, s, "rate_hz", || {
            format!("must be <= 20000, got {}", self.rate_hz)
        })?;
        duration(s, "watchdog_timeout_ms", self.watchdog_timeout_ms, 1e6)?;
        positive(s, "brake_torque_nm", self.brake_torque_nm)?;
        duration(s, "command_max_age_ms", self.command_max_age_ms, 1e6)
    }
}

/// How the daemon waits for the next pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaitStrategy {
    /// Block in the WaitSet until the pose event (cheapest in CPU).
    Block,
    /// Busy-poll the subscriber in a window around the expected arrival, block otherwise.
    SpinThenBlock,
}

impl std::str::FromStr for WaitStrategy {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "block" => Ok(Self::Block),
            "spin-then-block" => Ok(Self::SpinThenBlock),
            other => Err(format!("unknown wait strategy `{other}` (expected block or spin-then-block)")),
        }
    }
}

/// The processes of the system, as the real-time profile names them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RtProcess {
    MocapBridge,
    Daemon,
    Plant,
    StallProbe,
}

/// The real-time profile, applied by each process to its real-time thread only (telemetry and
/// logging threads keep the normal scheduler) where the machine permits it (root, or
/// CAP_SYS_NICE and CAP_IPC_LOCK); what is refused is reported, never fatal. On by default.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Realtime {
    /// Apply the profile at all.
    pub enabled: bool,
    /// SCHED_FIFO priorities (1-99; 0 leaves that process on the normal scheduler). The pose
    /// source runs above the daemon, which runs above the plant: a late pose delays everything.
    pub mocap_bridge_priority: u8,
    pub daemon_priority: u8,
    pub plant_priority: u8,
    /// The stall probe sits above them all, so the stalls it sees are only what no thread of
    /// the system could have avoided (a paused machine, the kernel).
    pub stall_probe_priority: u8,
    /// Lock every page of each process in memory (no page faults in the loops).
    pub mlockall: bool,
    /// CPUs per process (empty: any).
    pub mocap_bridge_cpus: Vec<usize>,
    pub daemon_cpus: Vec<usize>,
    pub plant_cpus: Vec<usize>,
}

impl Default for Realtime {
    fn default() -> Self {
        Self {
            enabled: true,
            mocap_bridge_priority: 80,
            daemon_priority: 70,
            plant_priority: 60,
            stall_probe_priority: 90,
            mlockall: true,
            mocap_bridge_cpus: Vec::new(),
            daemon_cpus: Vec::new(),
            plant_cpus: Vec::new(),
        }
    }
}

/// What one process asks of the scheduler.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RtSettings {
    pub fifo_priority: u8,
    pub cpus: Vec<usize>,
    pub mlockall: bool,
}

impl Realtime {
    /// The settings of `process` (nothing when the profile is off, but for the stall probe: the
    /// instrument keeps its priority, or a run without the profile would blame every ordinary
    /// preemption on the machine).
    pub fn for_process(&self, process: RtProcess) -> RtSettings {
        if !self.enabled && process != RtProcess::StallProbe {
            return RtSettings::default();
        }
        let (fifo_priority, cpus) = match process {
            RtProcess::MocapBridge => (self.mocap_bridge_priority, self.mocap_bridge_cpus.clone()),
            RtProcess::Daemon => (self.daemon_priority, self.daemon_cpus.clone()),
            RtProcess::Plant => (self.plant_priority, self.plant_cpus.clone()),
            RtProcess::StallProbe => (self.stall_probe_priority, Vec::new()),
        };
        RtSettings { fifo_priority, cpus, mlockall: self.mlockall }
    }

    pub(crate) fn validate(&self, s: &str) -> Check {
        for (key, p) in [
            ("mocap_bridge_priority", self.mocap_bridge_priority),
            ("daemon_priority", self.daemon_priority),
            ("plant_priority", self.plant_priority),
            ("stall_probe_priority", self.stall_probe_priority),
        ] {
            require(p <= 99, s, key, || format!("must be 0 (normal scheduler) or 1-99, got {p}"))?;
        }
        for (key, cpus) in [
            ("mocap_bridge_cpus", &self.mocap_bridge_cpus),
            ("daemon_cpus", &self.daemon_cpus),
            ("plant_cpus", &self.plant_cpus),
        ] {
            // The kernel's CPU set has 1024 entries; a larger index is no CPU of any machine.
            require(cpus.iter().all(|&c| c < 1024), s, key, || {
                format!("CPU numbers must be < 1024, got {cpus:?}")
            })?;
        }
        Ok(())
    }
}

/// The safety daemon: deadlines, validation limits and fallbacks.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Daemon {
    /// `safe` (the default), or one of the paper's `nominal`, `clf-qp`, `clf-cbf-qp`.
    pub controller: ControllerKind,
    /// No fresh pose for this long [ms] (about three frames at 330 Hz) and the daemon publishes
    /// STOP, then again every `stop_repeat_ms` while it lasts.
    pub pose_deadline_ms: f64,
    /// Period of repeated STOP commands while a fault lasts [ms].
    pub stop_repeat_ms: f64,
    /// A pose captured longer ago than this when it arrives is refused [ms].
    pub pose_max_age_ms: f64,
    /// A capture time ahead of the daemon's clock by more than this is refused [ms].
    pub future_tolerance_ms: f64,
    /// Fastest the robot can move [m/s]; a faster jump between poses is refused.
    pub max_speed_mps: f64,
    /// Fastest it can turn [rad/s].
    pub max_yaw_rate_radps: f64,
    /// Allowance on top of the speed limits for measurement noise [m] and [rad].
    pub jump_margin_m: f64,
    pub jump_margin_rad: f64,
    /// This many rejected poses in a row and the daemon stops.
    pub max_consecutive_rejections: u32,
    /// Leaving STOP needs this many consecutive valid poses (33 = 100 ms at 330 Hz).
    pub resume_after_valid_poses: u32,
    /// Wheel feedback older than this [ms] stops the robot.
    pub feedback_max_age_ms: f64,
    /// A control step longer than this [us] (pose received to command ready) is replaced by STOP.
    pub compute_budget_us: f64,
    /// Rate of the status message [Hz].
    pub status_rate_hz: f64,
    /// Capacity of the bounded telemetry channel out of the real-time loop.
    pub telemetry_capacity: usize,
    pub wait_strategy: WaitStrategy,
    /// Spin-then-block: poll from this long [us] before the expected arrival of the next pose.
    pub spin_window_us: f64,
}

impl Default for Daemon {
    fn default() -> Self {
        Self {
            controller: ControllerKind::Safe,
            pose_deadline_ms: 10.0,
            stop_repeat_ms: 10.0,
            pose_max_age_ms: 20.0,
            future_tolerance_ms: 1.0,
            max_speed_mps: 3.0,
            max_yaw_rate_radps: 20.0,
            jump_margin_m: 0.01,
            jump_margin_rad: 0.1,
            max_consecutive_rejections: 5,
            resume_after_valid_poses: 33,
            feedback_max_age_ms: 20.0,
            compute_budget_us: 1000.0,
            status_rate_hz: 10.0,
            telemetry_capacity: 4096,
            wait_strategy: WaitStrategy::Block,
            spin_window_us: 200.0,
        }
    }
}

impl Daemon {
    pub(crate) fn validate(&self, s: &str) -> Check {
        duration(s, "pose_deadline_ms", self.pose_deadline_ms, 1e6)?;
        duration(s, "stop_repeat_ms", self.stop_repeat_ms, 1e6)?;
        duration(s, "pose_max_age_ms", self.pose_max_age_ms, 1e6)?;
        short_duration(s, "future_tolerance_ms", self.future_tolerance_ms, 1e6)?;
        positive(s, "max_speed_mps", self.max_speed_mps)?;
        positive(s, "max_yaw_rate_radps", self.max_yaw_rate_radps)?;
        non_negative(s, "jump_margin_m", self.jump_margin_m)?;
        non_negative(s, "jump_margin_rad", self.jump_margin_rad)?;
        require(self.max_consecutive_rejections >= 1, s, "max_consecutive_rejections", || {
            "must be >= 1".into()
        })?;
        require(self.resume_after_valid_poses >= 1, s, "resume_after_valid_poses", || "must be >= 1".into())?;
        duration(s, "feedback_max_age_ms", self.feedback_max_age_ms, 1e6)?;
        duration(s, "compute_budget_us", self.compute_budget_us, 1e3)?;
        rate(s, "status_rate_hz", self.status_rate_hz)?;
        require(self.telemetry_capacity >= 16, s, "telemetry_capacity", || {
            format!("must be >= 16, got {}", self.telemetry_capacity)
        })?;
        short_duration(s, "spin_window_us", self.spin_window_us, 1e3)
    }
}

/// What the supervisor does when a process exits on its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Leave it down (and stop the run if it was the daemon or the plant).
    Never,
    /// Restart it after a non-zero exit or a signal.
    OnFailure,
}

impl RestartPolicy {
    pub fn name(self) -> &'static str {
        match self {
            Self::Never => "never",
            Self::OnFailure => "on-failure",
        }
    }
}

/// The supervisor's policies.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Supervisor {
    pub restart_mocap_bridge: RestartPolicy,
    /// A safety controller that dies is a finding, not something to hide: never restart it
    /// silently.
    pub restart_daemon: RestartPolicy,
    pub restart_plant: RestartPolicy,
    /// Restarts allowed per process per run.
    pub max_restarts: u32,
    /// How long a process may take to become ready (its services exist) [s].
    pub ready_timeout_s: f64,
}

impl Default for Supervisor {
    fn default() -> Self {
        Self {
            restart_mocap_bridge: RestartPolicy::OnFailure,
            restart_daemon: RestartPolicy::Never,
            restart_plant: RestartPolicy::Never,
            max_restarts: 3,
            ready_timeout_s: 20.0,
        }
    }
}

impl Supervisor {
    pub(crate) fn validate(&self, s: &str) -> Check {
        positive(s, "ready_timeout_s", self.ready_timeout_s)
    }
}

/// What a scheduled fault does. Pose faults are carried out by the mocap-bridge, feedback faults
/// by plant-sim, ODrive faults by its emulator ([`FaultKind::site`]); nothing changes unless a
/// fault is configured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FaultKind {
    /// Frames in the window are not published.
    Dropout,
    /// The last frame before the window is published again, unchanged, instead of each frame.
    Freeze,
    /// Capture times are `offset_ms` in the future.
    Future,
    /// Capture times are `offset_ms` before the last clean frame's: time goes backwards.
    Backwards,
    /// Fresh poses under the frame number of the last frame before the window.
    RepeatFrame,
    /// Each pair of consecutive frames is published in reverse order.
    Reorder,
    /// Frame numbers restart at 0 (same stream) and go on from there: a stream that went back.
    ResetFrames,
    /// x is NaN.
    Nan,
    /// yaw is infinite.
    Inf,
    /// The position is shifted by `offset_m`.
    Jump,
    /// The heading is shifted by `offset_rad`.
    YawJump,
    /// Frames of the window are held back and published all at once at its end.
    Burst,
    /// The first frame of the window is published `offset_ms` late; frames due meanwhile are lost.
    Delay,
    /// Frames are flagged as not tracked.
    NotTracked,
    /// plant-sim publishes no wheel feedback in the window.
    FeedbackStop,
    /// plant-sim's wheel feedback keeps the timestamp of the window's start.
    FeedbackStale,
    /// The emulated ODrive's serial device disappears at `at_s` (as an unplugged USB cable):
    /// the pseudo-terminal is closed for good.
    OdriveUnplug,
    /// The emulated ODrive answers with garbled bytes in the window (wrong checksums, broken and
    /// partial lines).
    OdriveGarbage,
    /// The emulated ODrive answers `offset_ms` late in the window.
    OdriveSlow,
    /// The emulated ODrive's left axis fails at `at_s` (motor error, the axis disarmed).
    OdriveError,
}

/// Which process carries out a fault.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultSite {
    MocapBridge,
    /// The simulated plant (`plant-sim run`).
    Plant,
    /// The ODrive emulator (`plant-sim odrive-emulator`).
    OdriveEmulator,
}

impl FaultKind {
    /// Every kind, in the order of their declaration.
    pub const ALL: [FaultKind; 20] = [
        Self::Dropout,
        Self::Freeze,
        Self::Future,
        Self::Backwards,
        Self::RepeatFrame,
        Self::Reorder,
        Self::ResetFrames,
        Self::Nan,
        Self::Inf,
        Self::Jump,
        Self::YawJump,
        Self::Burst,
        Self::Delay,
        Self::NotTracked,
        Self::FeedbackStop,
        Self::FeedbackStale,
        Self::OdriveUnplug,
        Self::OdriveGarbage,
        Self::OdriveSlow,
        Self::OdriveError,
    ];

    pub fn site(self) -> FaultSite {
        match self {
            Self::FeedbackStop | Self::FeedbackStale => FaultSite::Plant,
            Self::OdriveUnplug | Self::OdriveGarbage | Self::OdriveSlow | Self::OdriveError => {
                FaultSite::OdriveEmulator
            }
            _ => FaultSite::MocapBridge,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Self::Dropout => "dropout",
            Self::Freeze => "freeze",
            Self::Future => "future",
            Self::Backwards => "backwards",
            Self::RepeatFrame => "repeat-frame",
            Self::Reorder => "reorder",
            Self::ResetFrames => "reset-frames",
            Self::Nan => "nan",
            Self::Inf => "inf",
            Self::Jump => "jump",
            Self::YawJump => "yaw-jump",
            Self::Burst => "burst",
            Self::Delay => "delay",
            Self::NotTracked => "not-tracked",
            Self::FeedbackStop => "feedback-stop",
            Self::FeedbackStale => "feedback-stale",
            Self::OdriveUnplug => "odrive-unplug",
            Self::OdriveGarbage => "odrive-garbage",
            Self::OdriveSlow => "odrive-slow",
            Self::OdriveError => "odrive-error",
        }
    }
}

/// A scheduled fault: `count` windows of `duration_ms`, the first `at_s` after the process
/// started, then one every `repeat_every_s`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fault {
    pub kind: FaultKind,
    pub at_s: f64,
    #[serde(default)]
    pub duration_ms: f64,
    /// Time shift of `future`, `backwards` and `delay` [ms].
    #[serde(default)]
    pub offset_ms: f64,
    /// Position shift of `jump` [m].
    #[serde(default)]
    pub offset_m: f64,
    /// Heading shift of `yaw-jump` [rad].
    #[serde(default)]
    pub offset_rad: f64,
    #[serde(default = "one")]
    pub count: u32,
    #[serde(default)]
    pub repeat_every_s: f64,
}

fn one() -> u32 {
    1
}

impl Fault {
    /// The windows `[start, end)` in ns after the process's start.
    pub fn windows(&self) -> impl Iterator<Item = (u64, u64)> + '_ {
        (0..self.count).map(move |i| {
            let start = ((self.at_s + i as f64 * self.repeat_every_s) * 1e9) as u64;
            (start, start + (self.duration_ms * 1e6) as u64)
        })
    }

    /// The rules of [`Fault`]'s keys, for a fault that comes from elsewhere than a scenario
    /// file (a simulation's schedule): the key named is `fault.<key>`.
    pub fn check(&self) -> Result<(), (String, String)> {
        self.validate("fault")
    }

    pub(crate) fn validate(&self, s: &str) -> Check {
        non_negative(s, "at_s", self.at_s)?;
        non_negative(s, "duration_ms", self.duration_ms)?;
        require(self.count >= 1, s, "count", || "must be >= 1".into())?;
        if self.count > 1 {
            require(self.repeat_every_s * 1e3 > self.duration_ms, s, "repeat_every_s", || {
                format!("must exceed the window ({} ms) when count > 1", self.duration_ms)
            })?;
        }
        match self.kind {
            FaultKind::Future | FaultKind::Backwards | FaultKind::Delay | FaultKind::OdriveSlow => {
                positive(s, "offset_ms", self.offset_ms)
            }
            FaultKind::Jump => {
                require(self.offset_m.is_finite() && self.offset_m != 0.0, s, "offset_m", || {
                    format!("a jump needs a finite, non-zero offset_m, got {}", self.offset_m)
                })
            }
            FaultKind::YawJump => {
                require(self.offset_rad.is_finite() && self.offset_rad != 0.0, s, "offset_rad", || {
                    format!("a yaw jump needs a finite, non-zero offset_rad, got {}", self.offset_rad)
                })
            }
            _ => Ok(()),
        }
    }
}
