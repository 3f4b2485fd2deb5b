//! The robot: kinematics eq:6 and kinetics eq:kinetics driven by wheel torques, integrated with
//! RK4, and the actuator between the command and the wheels.

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

pub use controller::model::State;
use controller::model::rk4;
use controller::transform::{Torques, accelerations_from_torques, wheel_speeds};

/// The robot and its motors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plant {
    pub robot: scenario::Robot,
    pub actuator: scenario::Actuator,
}

impl Plant {
    pub fn new(scenario: &scenario::Scenario) -> Self {
        Self { robot: scenario.robot, actuator: scenario.actuator }
    }

    /// The torque the motors produce for a command: nothing inside the dead zone, then saturation.
    pub fn applied(&self, command: Torques) -> Torques {
        let a = &self.actuator;
        let one = |tau: f64| {
            if tau.abs() <= a.dead_zone_nm { 0.0 } else { tau.clamp(-a.torque_limit_nm, a.torque_limit_nm) }
        };
        Torques { left: one(command.left), right: one(command.right) }
    }

    /// eq:kinetics.
    pub fn accelerations(&self, wheel: Torques) -> (f64, f64) {
        accelerations_from_torques(&self.robot, wheel)
    }

    /// The state derivative under motor torques `applied` (viscous friction acts on top).
    pub fn derivative(&self, s: &State, applied: Torques) -> State {
        let c = self.actuator.viscous_friction_nms;
        let wheel = if c > 0.0 {
            let w = wheel_speeds(&self.robot, s.v, s.omega);
            Torques { left: applied.left - c * w.left, right: applied.right - c * w.right }
        } else {
            applied
        };
        let (v_dot, omega_dot) = self.accelerations(wheel);
        s.derivative(v_dot, omega_dot)
    }

    /// One classical RK4 step of length `h` with the torque held constant.
    pub fn rk4(&self, s: &State, applied: Torques, h: f64) -> State {
        rk4(s, h, |x| self.derivative(x, applied))
    }

    /// Integrates over `duration` with the torque held (zero-order hold), in equal RK4 substeps of
    /// at most `max_substep`.
    pub fn advance(&self, s: &State, applied: Torques, duration: f64, max_substep: f64) -> State {
        self.advance_visiting(s, applied, duration, max_substep, |_, _| {})
    }

    /// [`Plant::advance`], calling `visit(h, state)` after each substep of length `h`.
    pub fn advance_visiting(
        &self,
        s: &State,
        applied: Torques,
        duration: f64,
        max_substep: f64,
        mut visit: impl FnMut(f64, &State),
    ) -> State {
        if duration <= 0.0 {
            return *s;
        }
        let n = (duration / max_substep).ceil().max(1.0) as u64;
        let h = duration / n as f64;
        (0..n).fold(*s, |state, _| {
            let next = self.rk4(&state, applied, h);
            visit(h, &next);
            next
        })
    }
}

/// Where the robot ended, as `plant.json` reports it (the run summary reads these fields).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct FinalPose {
    pub final_x: f64,
    pub final_y: f64,
    pub final_theta: f64,
    pub final_v: f64,
    pub final_omega: f64,
    /// Distance to the goal at the end [m].
    pub final_rho_m: f64,
}

impl FinalPose {
    pub fn of(goal: &scenario::Pose, s: &State) -> Self {
        let g = goal;
        Self {
            final_x: s.x,
            final_y: s.y,
            final_theta: s.theta,
            final_v: s.v,
            final_omega: s.omega,
            final_rho_m: (s.x - g.x_m).hypot(s.y - g.y_m),
        }
    }
}

/// The least distance of the robot's centre to any obstacle boundary [m]; negative inside one.
pub fn clearance(obstacles: &[scenario::Obstacle], s: &State) -> f64 {
    obstacles.iter().map(|o| (s.x - o.x_m).hypot(s.y - o.y_m) - o.radius_m).fold(f64::INFINITY, f64::min)
}

/// The robot's true state as it travels to the simulated motion capture.
pub fn truth(seq: u64, time_ns: u64, s: &State) -> ipc_types::messages::PlantState {
    use ipc_types::messages::{Message, PlantState};
    PlantState {
        layout_version: PlantState::LAYOUT_VERSION,
        seq,
        time_ns,
        x: s.x,
        y: s.y,
        theta: s.theta,
        v: s.v,
        omega: s.omega,
        ..Default::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use controller::transform::{body_velocity, torques_from_accelerations};

    fn plant() -> Plant {
        let robot =
            scenario::Robot { mass_kg: 1.0, inertia_kg_m2: 0.025, wheel_radius_m: 0.03, axle_length_m: 0.15 };
        Plant { robot, actuator: scenario::Actuator::default() }
    }

    /// eq:transform followed by eq:kinetics is the identity (eq:dynamics), to rounding of the
    /// larger of the two inputs.
    #[test]
    fn torque_transform_and_kinetics_round_trip() {
        let p = plant();
        for (u_v, u_omega) in [(1.0, 0.0), (0.0, 1.0), (-0.37, 2.5), (12.0, -7.0), (1e-9, 3e4)] {
            let (v_dot, omega_dot) = p.accelerations(torques_from_accelerations(&p.robot, u_v, u_omega));
            let size = u_v.abs() + u_omega.abs();
            assert!((v_dot - u_v).abs() <= 1e-15 * size, "u_v {u_v}: {v_dot}");
            assert!((omega_dot - u_omega).abs() <= 1e-15 * size, "u_omega {u_omega}: {omega_dot}");
        }
    }

    #[test]
    fn wheel_speeds_round_trip_and_balance_power() {
        let p = plant();
        let (v, omega) = (0.4, -1.3);
        let w = wheel_speeds(&p.robot, v, omega);
        let (v2, omega2) = body_velocity(&p.robot, w);
        assert!((v - v2).abs() < 1e-15 && (omega - omega2).abs() < 1e-15);
        // Power into the wheels equals the power of the body force and moment.
        let tau = Torques { left: 0.2, right: -0.05 };
        let (v_dot, omega_dot) = p.accelerations(tau);
        let body = p.robot.mass_kg * v_dot * v + p.robot.inertia_kg_m2 * omega_dot * omega;
        assert!((tau.left * w.left + tau.right * w.right - body).abs() < 1e-12);
    }

    /// Constant torques, no turning: uniformly accelerated straight line, which RK4 integrates
    /// exactly (the solution is a quadratic in t).
    #[test]
    fn rk4_is_exact_for_uniform_acceleration() {
        let p = plant();
        let s0 = State { x: 1.0, y: -2.0, theta: 0.3, v: 0.5, omega: 0.0 };
        let tau = torques_from_accelerations(&p.robot, 0.8, 0.0);
        let s = p.advance(&s0, tau, 2.0, 1e-3);
        let d = 0.5 * 2.0 + 0.5 * 0.8 * 4.0;
        assert!((s.x - (1.0 + d * 0.3f64.cos())).abs() < 1e-12);
        assert!((s.y - (-2.0 + d * 0.3f64.sin())).abs() < 1e-12);
        assert!((s.v - 2.1).abs() < 1e-12);
    }

    /// Zero torque with v, omega constant: a circle of radius v/omega, to RK4's accuracy.
    #[test]
    fn rk4_follows_a_circle() {
        let p = plant();
        let s0 = State { x: 0.0, y: 0.0, theta: 0.0, v: 1.0, omega: 1.0 };
        let s = p.advance(&s0, Torques::default(), std::f64::consts::TAU, 1e-3);
        assert!(s.x.abs() < 1e-10 && s.y.abs() < 1e-10, "{s:?}");
    }

    #[test]
    fn actuator_applies_dead_zone_then_saturation() {
        let mut p = plant();
        p.actuator.dead_zone_nm = 0.01;
        p.actuator.torque_limit_nm = 0.5;
        let out = p.applied(Torques { left: 0.005, right: -2.0 });
        assert_eq!(out, Torques { left: 0.0, right: -0.5 });
    }
}
