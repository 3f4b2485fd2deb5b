//! The `[mocap]` section and its sub-sections: where poses come from (simulated, a VRPN server, a
//! recording) and how a motion-capture frame maps to the scenario's.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::error::{Check, duration, finite, non_negative, positive, require, short_duration};

/// Where the poses come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum MocapSource {
    /// The plant's ground truth with a motion-capture noise model.
    Sim,
    /// A VRPN server (VICON Tracker, OptiTrack Motive, Qualisys QTM): `[mocap.vrpn]`.
    Vrpn,
    /// A recorded pose file: `[mocap.replay]`.
    Replay,
}

/// The motion-capture bridge. The simulated source publishes at `timing.control_rate_hz`; VRPN
/// and replay publish each report as it comes (set `timing.control_rate_hz` to the stream's
/// frame rate: the daemon's frame checks use it).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Mocap {
    pub source: MocapSource,
    /// Rigid-body id stamped on every pose of the robot.
    pub body_id: u32,
    /// Simulated source: standard deviation of the position noise, per axis [m] (a VICON: about
    /// 1 mm).
    pub position_noise_m: f64,
    /// Simulated source: standard deviation of the yaw noise [rad].
    pub yaw_noise_rad: f64,
    /// Simulated source: capture to publish latency [ms].
    pub latency_ms: f64,
    /// Simulated source: probability that a frame is lost.
    pub drop_probability: f64,
    /// Seed of the noise and drop generator (runs are reproducible).
    pub seed: u64,
    /// Simulated source: busy-wait this long [us] before each frame's deadline instead of
    /// sleeping through it: trades CPU for a steadier 330 Hz (see docs/benchmarks.md).
    pub spin_before_due_us: f64,
    /// Simulated source: the plant's truth is carried forward to a capture for at most this long
    /// [ms]; older (the plant stalled or died), the frame has no pose. Longer than
    /// `daemon.feedback_max_age_ms`, so a dead plant shows as stale feedback first, as dead motor
    /// drivers would; short enough that a robot braking meanwhile stays within the daemon's jump
    /// allowance of the constant-speed carry.
    pub max_truth_age_ms: f64,
    pub vrpn: Vrpn,
    pub replay: Replay,
    pub frame: MocapFrame,
}

impl Default for Mocap {
    fn default() -> Self {
        Self {
            source: MocapSource::Sim,
            body_id: 1,
            position_noise_m: 0.001,
            yaw_noise_rad: 0.002,
            latency_ms: 0.0,
            drop_probability: 0.0,
            seed: 1,
            spin_before_due_us: 300.0,
            max_truth_age_ms: 25.0,
            vrpn: Vrpn::default(),
            replay: Replay::default(),
            frame: MocapFrame::default(),
        }
    }
}

impl Mocap {
    pub(crate) fn validate(&self, s: &str) -> Check {
        non_negative(s, "position_noise_m", self.position_noise_m)?;
        non_negative(s, "yaw_noise_rad", self.yaw_noise_rad)?;
        short_duration(s, "latency_ms", self.latency_ms, 1e6)?;
        short_duration(s, "spin_before_due_us", self.spin_before_due_us, 1e3)?;
        duration(s, "max_truth_age_ms", self.max_truth_age_ms, 1e6)?;
        require((0.0..1.0).contains(&self.drop_probability), s, "drop_probability", || {
            format!("must be in [0, 1), got {}", self.drop_probability)
        })?;
        self.frame.validate(&format!("{s}.frame"))?;
        match self.source {
            MocapSource::Sim => Ok(()),
            MocapSource::Vrpn => self.vrpn.validate(&format!("{s}.vrpn"), self.body_id),
            MocapSource::Replay => self.replay.validate(&format!("{s}.replay")),
        }
    }
}

/// Another rigid body the VRPN server tracks (an obstacle, a person's marker set): published on
/// its own topic (`robot/mocap/bodies`), not used by the controller yet.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackedBody {
    /// Its tracker (sender) name on the server.
    pub tracker: String,
    /// Its sensor number (0 for VICON Tracker objects and Motive rigid bodies).
    #[serde(default)]
    pub sensor: i32,
    /// The id stamped on its poses; unique, and not the robot's.
    pub body_id: u32,
    /// What it is: the limits the `safe` filter assumes of it (`[bodies.<class>]`).
    pub class: crate::BodyClass,
}

/// A VRPN server to read the robot's pose from.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Vrpn {
    /// `host[:port]` (VRPN's default mode: the server connects back, reports come over UDP) or
    /// `tcp://host[:port]` (everything over one TCP connection); the port defaults to 3883.
    pub server: String,
    /// The robot's tracker (sender) name: the VICON Tracker object, Motive or QTM rigid body.
    pub tracker: String,
    /// The robot's sensor number within that tracker (0 for a rigid body of those systems).
    pub sensor: i32,
    /// Other bodies to publish.
    pub others: Vec<TrackedBody>,
    /// How long one connection attempt may take [ms].
    pub connect_timeout_ms: f64,
    /// The first wait before connecting again after a failure [ms]; it doubles per failure up
    /// to `reconnect_max_ms`, and starts over once a connection delivers.
    pub reconnect_min_ms: f64,
    pub reconnect_max_ms: f64,
    /// A connection on which the robot has not reported for this long is dropped and made anew
    /// [ms] (a server that stopped without closing). The daemon has stopped long before.
    pub silence_reconnect_ms: f64,
    /// The server's clock is mapped onto ours by the smallest offset seen, which may rise only
    /// this fast [parts per million of elapsed time]: how far two clocks can drift apart. A
    /// delay that grows faster shows as the poses' age (VRPN carries no clock sync; docs/vrpn.md).
    pub clock_drift_ppm: f64,
    /// The robot's pose repeated bit for bit this many times in a row is published as not
    /// tracked: real measurements always carry noise, and some servers repeat the last pose of
    /// a body they lost. 0: never.
    pub max_identical_reports: u32,
    /// The supervisor also starts `vrpn-sim-server`, which serves the plant's truth (through the
    /// simulated source's noise model, in this section's frame conventions) as `tracker` on the
    /// server's port: the whole system runs through VRPN without a lab.
    pub simulated_server: bool,
}

impl Default for Vrpn {
    fn default() -> Self {
        Self {
            server: "localhost:3883".into(),
            tracker: "Robot".into(),
            sensor: 0,
            others: Vec::new(),
            connect_timeout_ms: 2000.0,
            reconnect_min_ms: 100.0,
            reconnect_max_ms: 5000.0,
            silence_reconnect_ms: 1000.0,
            clock_drift_ppm: 200.0,
            max_identical_reports: 10,
            simulated_server: false,
        }
    }
}

impl Vrpn {
    fn validate(&self, s: &str, robot_id: u32) -> Check {
        let server = vrpn::client::Server::parse(&self.server).map_err(|e| (format!("{s}.server"), e))?;
        require(!self.tracker.is_empty(), s, "tracker", || "must name the robot's tracker".into())?;
        require(self.others.len() <= crate::MAX_BODIES, s, "others", || {
            format!("at most {} bodies are supported, got {}", crate::MAX_BODIES, self.others.len())
        })?;
        for (i, b) in self.others.iter().enumerate() {
            let key = format!("others[{i}]");
            require(!b.tracker.is_empty(), s, &format!("{key}.tracker"), || "must not be empty".into())?;
            let clash = b.body_id == robot_id || self.others[..i].iter().any(|o| o.body_id == b.body_id);
            require(!clash, s, &format!("{key}.body_id"), || {
                format!("{} is already used (by mocap.body_id or another body)", b.body_id)
            })?;
            // The bridge gives each (tracker, sensor) one role: a second one would never be
            // matched, and the daemon would wait for that body forever.
            let same = |t: &str, n: i32| t == b.tracker && n == b.sensor;
            let taken = same(&self.tracker, self.sensor)
                || self.others[..i].iter().any(|o| same(&o.tracker, o.sensor));
            require(!taken, s, &format!("{key}.tracker"), || {
                format!("{} sensor {} is already tracked (as the robot or another body)", b.tracker, b.sensor)
            })?;
        }
        duration(s, "connect_timeout_ms", self.connect_timeout_ms, 1e6)?;
        require(self.connect_timeout_ms <= 60_000.0, s, "connect_timeout_ms", || {
            format!("must be at most 60000, got {}", self.connect_timeout_ms)
        })?;
        duration(s, "reconnect_min_ms", self.reconnect_min_ms, 1e6)?;
        duration(s, "reconnect_max_ms", self.reconnect_max_ms, 1e6)?;
        require(self.reconnect_max_ms >= self.reconnect_min_ms, s, "reconnect_max_ms", || {
            format!("must be >= reconnect_min_ms ({}), got {}", self.reconnect_min_ms, self.reconnect_max_ms)
        })?;
        duration(s, "silence_reconnect_ms", self.silence_reconnect_ms, 1e6)?;
        require(
            self.clock_drift_ppm.is_finite() && (0.0..=10_000.0).contains(&self.clock_drift_ppm),
            s,
            "clock_drift_ppm",
            || format!("must be in [0, 10000], got {}", self.clock_drift_ppm),
        )?;
        let local = ["localhost", "127.0.0.1", "::1"].contains(&server.host.as_str());
        require(!self.simulated_server || local, s, "simulated_server", || {
            format!("serves on this machine: server must be localhost, got {}", server.host)
        })
    }
}

/// A recorded pose file to play back.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Replay {
    /// CSV with the header `time,frame,x,y,z,qx,qy,qz,qw`: time in seconds (any origin,
    /// increasing), the source's frame number, position in the stream's units and the
    /// orientation quaternion, in the mocap frame (`[mocap.frame]` applies). Relative paths are
    /// from the working directory (the repository's root under `./supervise.sh`).
    pub file: PathBuf,
    /// Playback speed: 1 is the recorded timing, 2 twice as fast.
    pub rate: f64,
    /// At the end, start again as a new stream (a new `stream_id`: the jump back to the start
    /// is a restart of the source, not a jump of the robot).
    pub repeat: bool,
}

impl Default for Replay {
    fn default() -> Self {
        Self { file: PathBuf::new(), rate: 1.0, repeat: false }
    }
}

impl Replay {
    fn validate(&self, s: &str) -> Check {
        require(self.file.is_file(), s, "file", || {
            format!("{} is not a readable file", self.file.display())
        })?;
        require(self.rate.is_finite() && (0.01..=100.0).contains(&self.rate), s, "rate", || {
            format!("must be in [0.01, 100], got {}", self.rate)
        })
    }
}

/// Which motion-capture axis points up.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum UpAxis {
    /// VICON, Qualisys, and Motive with Streaming > Up Axis set to Z.
    Z,
    /// Motive's default.
    Y,
}

/// How a motion-capture pose becomes the robot's planar pose in the scenario's frame (VRPN and
/// replay sources; the simulated VRPN server applies the inverse). `docs/vrpn.md` shows how to
/// check each on a lab's system with a known motion.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MocapFrame {
    pub up_axis: UpAxis,
    /// Metres per position unit of the stream (1 for VRPN's metres; 0.001 for millimetres).
    pub unit_m: f64,
    /// The robot's forward direction in the rigid body's frame [rad]: 0 along the body's x axis,
    /// positive turning counterclockwise seen from above (about the up axis).
    pub heading_offset_rad: f64,
    /// The axle centre (the controller's point) from the rigid body's origin, in the robot's
    /// frame: forward, left [m].
    pub axle_offset_m: [f64; 2],
    /// The mocap world in the scenario frame: scenario = R(world_yaw) mocap + (world_x, world_y)
    /// [m, rad].
    pub world_x_m: f64,
    pub world_y_m: f64,
    pub world_yaw_rad: f64,
}

impl Default for MocapFrame {
    fn default() -> Self {
        Self {
            up_axis: UpAxis::Z,
            unit_m: 1.0,
            heading_offset_rad: 0.0,
            axle_offset_m: [0.0, 0.0],
            world_x_m: 0.0,
            world_y_m: 0.0,
            world_yaw_rad: 0.0,
        }
    }
}

impl MocapFrame {
    fn validate(&self, s: &str) -> Check {
        positive(s, "unit_m", self.unit_m)?;
        finite(s, "heading_offset_rad", self.heading_offset_rad)?;
        finite(s, "axle_offset_m[0]", self.axle_offset_m[0])?;
        finite(s, "axle_offset_m[1]", self.axle_offset_m[1])?;
        finite(s, "world_x_m", self.world_x_m)?;
        finite(s, "world_y_m", self.world_y_m)?;
        finite(s, "world_yaw_rad", self.world_yaw_rad)
    }
}
