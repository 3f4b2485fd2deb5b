//! The robot behind an ODrive, with no clock of its own: the [`Device`] and the wheels it
//! drives, integrated from the torques its axes produce (the simulated plant's model) with the
//! axes' encoders fed from the wheels. The emulator's shell gives it `CLOCK_MONOTONIC` and a
//! pseudo-terminal; the simulation kernel (`system-sim`) its virtual time and the actuator's
//! core in-process.

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use std::f64::consts::TAU;

use controller::transform::{Torques, wheel_speeds};
use ipc_types::messages::PlantState;
use scenario::Scenario;

use super::device::Device;
use crate::dynamics::{Plant, State, clearance};

pub struct OdriveRobot {
    pub device: Device,
    plant: Plant,
    obstacles: Vec<scenario::Obstacle>,
    /// (axis, sign) of the left and right wheel.
    wheels: [(u8, f64); 2],
    gear_ratio: f64,
    max_substep_s: f64,
    state: State,
    state_ns: u64,
    ticks: u64,
    /// Least distance of the robot's centre to any obstacle boundary at a tick [m].
    pub min_obstacle_clearance_m: f64,
}

impl OdriveRobot {
    /// The robot in `initial` at `start_ns`, its ODrive idle as powered up.
    pub fn new(scenario: &Scenario, start_ns: u64, initial: State) -> Self {
        let o = &scenario.hardware.odrive;
        Self {
            device: Device::default(),
            plant: Plant::new(scenario),
            obstacles: scenario.obstacles.clone(),
            wheels: o.wheels(),
            gear_ratio: o.gear_ratio,
            max_substep_s: scenario.timing.max_substep_s,
            state: initial,
            state_ns: start_ns,
            ticks: 0,
            min_obstacle_clearance_m: f64::INFINITY,
        }
    }

    /// The wheel torques the axes produce now.
    pub fn wheel_torques(&self) -> Torques {
        let t = |(axis, sign): (u8, f64)| sign * self.device.axes[axis as usize].torque() * self.gear_ratio;
        Torques { left: t(self.wheels[0]), right: t(self.wheels[1]) }
    }

    /// Integrated up to `to_ns` under the axes' torques, the encoders following the wheels. A
    /// request that changes the torques takes effect after this (up to it, the old ones).
    pub fn advance_to(&mut self, to_ns: u64) {
        if to_ns <= self.state_ns {
            return;
        }
        let dt = (to_ns - self.state_ns) as f64 * 1e-9;
        let applied = self.plant.applied(self.wheel_torques());
        self.state = self.plant.advance(&self.state, applied, dt, self.max_substep_s);
        self.state_ns = to_ns;
        let w = wheel_speeds(&self.plant.robot, self.state.v, self.state.omega);
        for ((axis, sign), speed) in self.wheels.iter().zip([w.left, w.right]) {
            let a = &mut self.device.axes[*axis as usize];
            a.vel_estimate = sign * speed * self.gear_ratio / TAU;
            a.pos_estimate += a.vel_estimate * dt;
        }
    }

    /// A tick at `at_ns`: integrated to it, the axes' watchdogs checked; the true state to
    /// publish, and how many axes the watchdogs disarmed.
    pub fn tick(&mut self, at_ns: u64) -> (PlantState, u64) {
        self.advance_to(at_ns);
        self.ticks += 1;
        let expired = self.device.counters.watchdog_expiries;
        self.device.check_watchdogs(self.state_ns);
        self.min_obstacle_clearance_m =
            self.min_obstacle_clearance_m.min(clearance(&self.obstacles, &self.state));
        let truth = crate::dynamics::truth(self.ticks, self.state_ns, &self.state);
        (truth, self.device.counters.watchdog_expiries - expired)
    }

    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    pub fn state(&self) -> (State, u64) {
        (self.state, self.state_ns)
    }
}
