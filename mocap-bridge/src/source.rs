//! The simulated source: asked for the pose at a capture instant, it answers from the plant's
//! ground truth (handed to it by its shell as it arrives) through a motion-capture noise model.

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use ipc_types::messages::PlantState;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};

/// A pose as a motion-capture system reports it: world frame, yaw in (-pi, pi].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawPose {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw: f64,
}

/// The plant's ground truth seen through a motion-capture noise model: Gaussian position and
/// yaw noise, and independently lost frames, all from a seeded generator.
pub struct SimSource {
    latest: Option<PlantState>,
    rng: StdRng,
    position_noise: Normal<f64>,
    yaw_noise: Normal<f64>,
    drop_probability: f64,
    max_truth_age_s: f64,
}

impl SimSource {
    pub fn new(m: &scenario::Mocap) -> Self {
        Self {
            latest: None,
            rng: StdRng::seed_from_u64(m.seed),
            position_noise: Normal::new(0.0, m.position_noise_m).expect("validated: finite, >= 0"),
            yaw_noise: Normal::new(0.0, m.yaw_noise_rad).expect("validated: finite, >= 0"),
            drop_probability: m.drop_probability,
            max_truth_age_s: m.max_truth_age_ms * 1e-3,
        }
    }

    /// The plant's newest true state.
    pub fn truth(&mut self, s: PlantState) {
        self.latest = Some(s);
    }

    /// The pose captured at `capture_ns`, or `None` if this frame has none (lost, no truth yet,
    /// or a truth too old to carry forward).
    pub fn capture(&mut self, capture_ns: u64) -> Option<RawPose> {
        let s = self.latest?;
        if rand::Rng::random_bool(&mut self.rng, self.drop_probability) {
            return None;
        }
        // The truth is sampled at the plant's rate; carry it to the capture instant along the
        // unicycle (midpoint heading: second order in the sub-millisecond gap).
        let dt = (capture_ns as f64 - s.time_ns as f64) * 1e-9;
        if dt > self.max_truth_age_s {
            // The plant stood still (a machine stall held it up, or it died): a real camera would
            // see where the robot is, this one only knows where it was, and carrying that forward
            // at constant speed across a long stall in which the robot braked fakes a jump.
            return None;
        }
        let heading = s.theta + 0.5 * s.omega * dt;
        let x = s.x + s.v * heading.cos() * dt + self.position_noise.sample(&mut self.rng);
        let y = s.y + s.v * heading.sin() * dt + self.position_noise.sample(&mut self.rng);
        let theta = s.theta + s.omega * dt + self.yaw_noise.sample(&mut self.rng);
        // Reported like a mocap system: the heading on the circle, not unwrapped.
        Some(RawPose { x, y, z: 0.0, yaw: theta.sin().atan2(theta.cos()) })
    }
}
