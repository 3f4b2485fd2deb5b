//! The Foxglove well-known messages that make its 3D panel show the run: the obstacles as discs
//! and the goal (`/scene`), the measured and the true pose side by side (`/robot/pose/measured`,
//! `/robot/pose/truth`, and the frames `robot_measured` and `robot` on `/tf`), and the recent
//! true path (`/robot/path`). All in the frame `world`, the scenario's plane, z up.

use std::collections::VecDeque;

use foxglove::Channel;
use foxglove::messages::{
    ArrowPrimitive, Color, CylinderPrimitive, FrameTransform, Pose, PoseInFrame, PosesInFrame, Quaternion,
    SceneEntity, SceneUpdate, Timestamp, Vector3,
};
use ipc_types::messages::{MocapPose, PlantState, quality};
use scenario::Scenario;

pub const WORLD: &str = "world";
/// The frame of the robot's true pose.
pub const ROBOT: &str = "robot";
/// The frame of the pose the motion capture measured.
pub const ROBOT_MEASURED: &str = "robot_measured";
/// How often the scene and the path are sent again [ns], so a live viewer that connects late
/// sees them within this.
const STATIC_PERIOD_NS: u64 = 1_000_000_000;
/// The path keeps one true pose per this interval [ns].
const PATH_STEP_NS: u64 = 100_000_000;
/// The obstacles' drawn height [m]: discs on the floor.
const DISC_HEIGHT_M: f64 = 0.02;

pub struct Scene {
    scene: Channel<SceneUpdate>,
    tf: Channel<FrameTransform>,
    measured: Channel<PoseInFrame>,
    truth: Channel<PoseInFrame>,
    path: Channel<PosesInFrame>,
    entities: Vec<SceneEntity>,
    truth_step_ns: u64,
    next_truth_ns: u64,
    next_path_ns: u64,
    next_static_ns: u64,
    path_len: usize,
    path_points: VecDeque<Pose>,
    /// Messages logged.
    pub logged: u64,
}

impl Scene {
    pub fn new(scenario: &Scenario) -> Self {
        let r = &scenario.recorder;
        let obstacles = scenario.obstacles.iter().enumerate().map(|(i, o)| SceneEntity {
            frame_id: WORLD.into(),
            id: format!("obstacle-{i}"),
            cylinders: vec![CylinderPrimitive {
                pose: Some(planar(o.x_m, o.y_m, DISC_HEIGHT_M / 2.0, 0.0)),
                size: Some(Vector3 { x: 2.0 * o.radius_m, y: 2.0 * o.radius_m, z: DISC_HEIGHT_M }),
                bottom_scale: 1.0,
                top_scale: 1.0,
                color: Some(Color { r: 0.84, g: 0.15, b: 0.16, a: 0.5 }),
            }],
            ..Default::default()
        });
        let g = &scenario.goal;
        let goal = SceneEntity {
            frame_id: WORLD.into(),
            id: "goal".into(),
            arrows: vec![ArrowPrimitive {
                pose: Some(planar(g.x_m, g.y_m, 0.0, g.theta_rad)),
                shaft_length: 0.1,
                shaft_diameter: 0.01,
                head_length: 0.04,
                head_diameter: 0.03,
                color: Some(Color { r: 0.17, g: 0.63, b: 0.17, a: 1.0 }),
            }],
            ..Default::default()
        };
        Self {
            scene: Channel::new("/scene"),
            tf: Channel::new("/tf"),
            measured: Channel::new("/robot/pose/measured"),
            truth: Channel::new("/robot/pose/truth"),
            path: Channel::new("/robot/path"),
            entities: obstacles.chain([goal]).collect(),
            truth_step_ns: (1e9 / r.scene_rate_hz) as u64,
            next_truth_ns: 0,
            next_path_ns: 0,
            next_static_ns: 0,
            path_len: (r.path_window_s * 1e9 / PATH_STEP_NS as f64).ceil() as usize,
            path_points: VecDeque::new(),
            logged: 0,
        }
    }

    /// A measured pose: its pose and frame, when it carries one.
    pub fn measured(&mut self, p: &MocapPose, unix_ns: u64) {
        if p.quality & quality::VALID == 0 || ![p.x, p.y, p.yaw].iter().all(|v| v.is_finite()) {
            return;
        }
        self.pose(ROBOT_MEASURED, planar(p.x, p.y, 0.0, p.yaw), unix_ns, true);
    }

    /// A true state, at the scene rate; one per path step joins the path.
    pub fn truth(&mut self, s: &PlantState, unix_ns: u64) {
        if s.time_ns < self.next_truth_ns || ![s.x, s.y, s.theta].iter().all(|v| v.is_finite()) {
            return;
        }
        self.next_truth_ns = s.time_ns + self.truth_step_ns;
        let pose = planar(s.x, s.y, 0.0, s.theta);
        if s.time_ns >= self.next_path_ns {
            self.next_path_ns = s.time_ns + PATH_STEP_NS;
            if self.path_points.len() == self.path_len {
                self.path_points.pop_front();
            }
            self.path_points.push_back(pose);
        }
        self.pose(ROBOT, pose, unix_ns, false);
    }

    fn pose(&mut self, frame: &str, pose: Pose, unix_ns: u64, measured: bool) {
        let timestamp = Some(timestamp(unix_ns));
        self.tf.log_with_time(
            &FrameTransform {
                timestamp,
                parent_frame_id: WORLD.into(),
                child_frame_id: frame.into(),
                translation: pose.position,
                rotation: pose.orientation,
            },
            unix_ns,
        );
        let channel = if measured { &self.measured } else { &self.truth };
        channel.log_with_time(&PoseInFrame { timestamp, frame_id: WORLD.into(), pose: Some(pose) }, unix_ns);
        self.logged += 2;
    }

    /// The scene and the path, at start and then every second.
    pub fn statics(&mut self, now_ns: u64, unix_ns: u64) {
        if now_ns < self.next_static_ns {
            return;
        }
        self.next_static_ns = now_ns + STATIC_PERIOD_NS;
        let timestamp = Some(timestamp(unix_ns));
        let entities = self.entities.iter().cloned().map(|e| SceneEntity { timestamp, ..e }).collect();
        self.scene.log_with_time(&SceneUpdate { deletions: vec![], entities }, unix_ns);
        let poses = self.path_points.iter().copied().collect();
        self.path.log_with_time(&PosesInFrame { timestamp, frame_id: WORLD.into(), poses }, unix_ns);
        self.logged += 2;
    }
}

/// A pose in the plane at height `z`, turned by `yaw` about z.
fn planar(x: f64, y: f64, z: f64, yaw: f64) -> Pose {
    Pose {
        position: Some(Vector3 { x, y, z }),
        orientation: Some(Quaternion { x: 0.0, y: 0.0, z: (yaw / 2.0).sin(), w: (yaw / 2.0).cos() }),
    }
}

fn timestamp(unix_ns: u64) -> Timestamp {
    Timestamp::new((unix_ns / 1_000_000_000) as u32, (unix_ns % 1_000_000_000) as u32)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_planar_pose_turns_about_z_by_its_yaw() {
        let q = planar(1.0, 2.0, 0.0, 0.8).orientation.unwrap();
        // The quaternion rotates the x axis to (cos yaw, sin yaw).
        let (x, y) = (1.0 - 2.0 * q.z * q.z, 2.0 * q.w * q.z);
        assert!((x - 0.8f64.cos()).abs() < 1e-12 && (y - 0.8f64.sin()).abs() < 1e-12);
        assert!(((q.z * q.z + q.w * q.w) - 1.0).abs() < 1e-12);
    }
}
