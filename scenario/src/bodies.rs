//! Moving bodies the `safe` filter keeps clear of (`docs/bodies.md`): people, other robots and
//! objects, as far as they carry markers. A body's class says how fast it may move, how far the
//! robot keeps from it and how old its pose may get; the guarantee rests on those declarations.
//! Simulated bodies move on a script the plant runs.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer};

use crate::error::{Check, duration, finite, non_negative, positive, require};

/// At most this many bodies in a scenario (the filter keeps them in a fixed array).
pub const MAX_BODIES: usize = 16;

/// What a tracked body is. The names are declared here once.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum BodyClass {
    Person,
    Robot,
    Object,
}

impl BodyClass {
    pub const ALL: [BodyClass; 3] = [Self::Person, Self::Robot, Self::Object];

    pub fn name(self) -> &'static str {
        match self {
            Self::Person => "person",
            Self::Robot => "robot",
            Self::Object => "object",
        }
    }
}

impl fmt::Display for BodyClass {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for BodyClass {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL.into_iter().find(|k| k.name() == s).ok_or_else(|| {
            let names: Vec<&str> = Self::ALL.iter().map(|k| k.name()).collect();
            format!("unknown body class `{s}` (expected one of {})", names.join(", "))
        })
    }
}

impl<'de> Deserialize<'de> for BodyClass {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        String::deserialize(d)?.parse().map_err(serde::de::Error::custom)
    }
}

/// What the filter assumes of every body of one class.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClassLimits {
    /// Radius of the disc the robot's centre must stay out of [m]: the body's size plus the
    /// robot's, as an obstacle's `radius_m`.
    pub radius_m: f64,
    /// The fastest the body may move [m/s]. Everything the filter guarantees rests on it (ISO
    /// 13855 takes 1.6 m/s for a walking person).
    pub max_speed_mps: f64,
    /// Distance [m] the robot keeps from the disc's boundary while it moves, in place of
    /// `safe.margin_m` (a person needs more room than a wall).
    pub margin_m: f64,
    /// A body not seen for this long is lost [ms]: counted and logged. Its disc keeps growing,
    /// unless it was last seen at the edge of the capture volume moving out (it has left).
    pub lost_after_ms: f64,
}

impl ClassLimits {
    fn validate(&self, s: &str) -> Check {
        positive(s, "radius_m", self.radius_m)?;
        positive(s, "max_speed_mps", self.max_speed_mps)?;
        non_negative(s, "margin_m", self.margin_m)?;
        duration(s, "lost_after_ms", self.lost_after_ms, 1e6)
    }
}

/// The region the motion capture sees [m], in the world frame.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CaptureVolume {
    pub x_min_m: f64,
    pub x_max_m: f64,
    pub y_min_m: f64,
    pub y_max_m: f64,
    /// A body lost within this distance of the boundary, its last step pointing out, has left
    /// the volume [m].
    pub edge_m: f64,
}

impl Default for CaptureVolume {
    fn default() -> Self {
        Self { x_min_m: -5.0, x_max_m: 5.0, y_min_m: -5.0, y_max_m: 5.0, edge_m: 0.3 }
    }
}

impl CaptureVolume {
    fn validate(&self, s: &str) -> Check {
        for (key, v) in [("x_min_m", self.x_min_m), ("x_max_m", self.x_max_m)] {
            finite(s, key, v)?;
        }
        for (key, v) in [("y_min_m", self.y_min_m), ("y_max_m", self.y_max_m)] {
            finite(s, key, v)?;
        }
        require(self.x_max_m > self.x_min_m, s, "x_max_m", || {
            format!("must be > x_min_m ({}), got {}", self.x_min_m, self.x_max_m)
        })?;
        require(self.y_max_m > self.y_min_m, s, "y_max_m", || {
            format!("must be > y_min_m ({}), got {}", self.y_min_m, self.y_max_m)
        })?;
        non_negative(s, "edge_m", self.edge_m)
    }

    /// Whether `p` lies within `edge_m` of the boundary (inside or out) and the body's last
    /// move `step` took it more than `noise` [m] towards that boundary (a body standing at the
    /// edge, its measurements jittering, is not leaving).
    pub fn leaving(&self, p: [f64; 2], step: [f64; 2], noise: f64) -> bool {
        let e = self.edge_m;
        (p[0] <= self.x_min_m + e && step[0] < -noise)
            || (p[0] >= self.x_max_m - e && step[0] > noise)
            || (p[1] <= self.y_min_m + e && step[1] < -noise)
            || (p[1] >= self.y_max_m - e && step[1] > noise)
    }

    pub fn contains(&self, p: [f64; 2]) -> bool {
        (self.x_min_m..=self.x_max_m).contains(&p[0]) && (self.y_min_m..=self.y_max_m).contains(&p[1])
    }
}

/// How a simulated body moves.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, tag = "motion", rename_all = "kebab-case")]
pub enum Motion {
    /// From `start_m` at a constant velocity `velocity_mps`.
    ConstantVelocity { start_m: [f64; 2], velocity_mps: [f64; 2] },
    /// Through `points_m` in turn at `speed_mps`, then at rest on the last (or round again if
    /// `cyclic`).
    Waypoints {
        points_m: Vec<[f64; 2]>,
        speed_mps: f64,
        #[serde(default)]
        cyclic: bool,
    },
    /// At `speed_mps` from `start_m`, turning at a random rate up to `max_turn_radps` that is
    /// drawn anew every `change_s` [s] from the scenario's seed, turned back at the capture
    /// volume's boundary: a bounded random walk.
    RandomWalk { start_m: [f64; 2], speed_mps: f64, max_turn_radps: f64, change_s: f64, seed: u64 },
    /// From `start_m` at `speed_mps` towards where the robot would come to rest if it braked now.
    Pursuer { start_m: [f64; 2], speed_mps: f64 },
}

impl Motion {
    /// The fastest the script moves the body [m/s].
    pub fn speed_mps(&self) -> f64 {
        match self {
            Motion::ConstantVelocity { velocity_mps: [vx, vy], .. } => vx.hypot(*vy),
            Motion::Waypoints { speed_mps, .. }
            | Motion::RandomWalk { speed_mps, .. }
            | Motion::Pursuer { speed_mps, .. } => *speed_mps,
        }
    }

    /// The key that sets [`Motion::speed_mps`].
    fn speed_key(&self) -> &'static str {
        match self {
            Motion::ConstantVelocity { .. } => "velocity_mps",
            _ => "speed_mps",
        }
    }

    fn validate(&self, s: &str) -> Check {
        let point = |key: &str, p: [f64; 2]| {
            finite(s, &format!("{key}[0]"), p[0])?;
            finite(s, &format!("{key}[1]"), p[1])
        };
        match self {
            Motion::ConstantVelocity { start_m, velocity_mps } => {
                point("start_m", *start_m)?;
                point("velocity_mps", *velocity_mps)
            }
            Motion::Waypoints { points_m, speed_mps, .. } => {
                require(!points_m.is_empty(), s, "points_m", || "must name at least one point".into())?;
                for (i, p) in points_m.iter().enumerate() {
                    point(&format!("points_m[{i}]"), *p)?;
                }
                non_negative(s, "speed_mps", *speed_mps)
            }
            Motion::RandomWalk { start_m, speed_mps, max_turn_radps, change_s, .. } => {
                point("start_m", *start_m)?;
                non_negative(s, "speed_mps", *speed_mps)?;
                non_negative(s, "max_turn_radps", *max_turn_radps)?;
                duration(s, "change_s", *change_s, 1e9)
            }
            Motion::Pursuer { start_m, speed_mps } => {
                point("start_m", *start_m)?;
                non_negative(s, "speed_mps", *speed_mps)
            }
        }
    }
}

/// A body the plant moves and the bridge measures. (Unknown keys are refused by [`Motion`]:
/// serde cannot deny them on a struct with a flattened part.)
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct SimulatedBody {
    pub class: BodyClass,
    #[serde(flatten)]
    pub motion: Motion,
}

/// A body the motion capture reports: its id on the wire and its class.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DeclaredBody {
    pub body_id: u32,
    pub class: BodyClass,
}

/// `[bodies]`: the classes' limits, the capture volume and the simulated bodies.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Bodies {
    pub person: ClassLimits,
    pub robot: ClassLimits,
    pub object: ClassLimits,
    pub volume: CaptureVolume,
    /// Bound of the error of a body's measured position [m]; the simulated noise is truncated
    /// there, so the bound the filter grows each disc by is true.
    pub position_error_m: f64,
    /// Standard deviation of the simulated noise on a body's position, before truncation [m].
    pub noise_sigma_m: f64,
    /// The robot is at rest when its centre moves slower than this and `|omega|` times
    /// `robot.axle_length_m` is below it too [m/s]: a contact then is passive, not the robot's
    /// fault. The filter keeps the robot clear of every body until its brake gets it there.
    pub rest_speed_mps: f64,
    pub simulated: Vec<SimulatedBody>,
}

impl Default for Bodies {
    fn default() -> Self {
        Self {
            person: ClassLimits { radius_m: 0.45, max_speed_mps: 1.6, margin_m: 0.3, lost_after_ms: 500.0 },
            robot: ClassLimits { radius_m: 0.4, max_speed_mps: 1.0, margin_m: 0.05, lost_after_ms: 200.0 },
            object: ClassLimits { radius_m: 0.35, max_speed_mps: 0.5, margin_m: 0.05, lost_after_ms: 500.0 },
            volume: CaptureVolume::default(),
            position_error_m: 0.002,
            noise_sigma_m: 0.0005,
            rest_speed_mps: 0.01,
            simulated: Vec::new(),
        }
    }
}

impl Bodies {
    pub fn limits(&self, class: BodyClass) -> &ClassLimits {
        match class {
            BodyClass::Person => &self.person,
            BodyClass::Robot => &self.robot,
            BodyClass::Object => &self.object,
        }
    }

    pub(crate) fn validate(&self, s: &str) -> Check {
        for class in BodyClass::ALL {
            self.limits(class).validate(&format!("{s}.{class}"))?;
        }
        self.volume.validate(&format!("{s}.volume"))?;
        non_negative(s, "position_error_m", self.position_error_m)?;
        non_negative(s, "noise_sigma_m", self.noise_sigma_m)?;
        positive(s, "rest_speed_mps", self.rest_speed_mps)?;
        require(self.simulated.len() <= MAX_BODIES, s, "simulated", || {
            format!("at most {MAX_BODIES} bodies are supported, got {}", self.simulated.len())
        })?;
        for (i, b) in self.simulated.iter().enumerate() {
            let key = format!("{s}.simulated[{i}]");
            b.motion.validate(&key)?;
            let (speed, limit) = (b.motion.speed_mps(), self.limits(b.class).max_speed_mps);
            // A script faster than its class is how the Monte Carlo breaks the assumption on
            // purpose; a scenario file must say so by declaring a faster class.
            require(speed <= limit, &key, b.motion.speed_key(), || {
                format!(
                    "{speed} m/s is faster than its class allows (bodies.{}.max_speed_mps = {limit})",
                    b.class
                )
            })?;
        }
        Ok(())
    }
}
