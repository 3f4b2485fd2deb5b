//! The offline simulator: the controller and the robot in one loop, as fast as the CPU allows.
//!
//! Control ticks fall at exactly `t_k = k / rate`; the command computed at a tick is held until
//! the next (zero-order hold) and the integration is split at every tick, in RK4 substeps of at
//! most `timing.max_substep_s`.

use std::fmt::Write as _;

use controller::{Controller, ControllerKind, Measurement};
use scenario::Scenario;
use serde::{Deserialize, Serialize};

use crate::crowd::{Crowd, Sight};
use crate::dynamics::{Plant, State};

/// One control tick: the state at the tick (before the new command), the command and the
/// diagnostics computed at it. This is a CSV row.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Record {
    pub t: f64,
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub v: f64,
    pub omega: f64,
    /// Commanded wheel torques [N m].
    pub tau_l: f64,
    pub tau_r: f64,
    /// Torques the motors produced (after dead zone and saturation).
    pub applied_l: f64,
    pub applied_r: f64,
    pub u_v: f64,
    pub u_omega: f64,
    pub rho: f64,
    pub alpha: f64,
    pub psi: f64,
    pub h0: f64,
    pub h: f64,
    /// Least distance to an obstacle boundary [m]; negative inside.
    pub clearance: f64,
    #[serde(rename = "V")]
    pub v_lyap: f64,
    pub a1: f64,
    pub a2: f64,
    pub region: String,
    /// `safe`: share of the nominal torques in the command (1 in the paper's modes).
    pub blend: f64,
    /// `safe`: the clearance the command's check guarantees over its period and the brake after it.
    pub predicted_clearance: f64,
    /// `safe`: not even braking passed the filter's check at this tick.
    pub backup_infeasible: bool,
}

/// Runs `kind` on `scenario` for `duration` seconds; one record per control tick, including the
/// tick at `t = 0` and the last tick at or before `duration`.
pub fn simulate(scenario: &Scenario, kind: ControllerKind, duration: f64) -> Vec<Record> {
    simulate_timed(scenario, kind, duration).0
}

/// [`simulate`], and the wall time of each control step [ns]. The scenario's simulated bodies,
/// if any, move and are seen with its noise (seed 0).
pub fn simulate_timed(scenario: &Scenario, kind: ControllerKind, duration: f64) -> (Vec<Record>, Vec<u32>) {
    let mut crowd = Crowd::new(scenario, 0, Sight::default(), 1.0);
    simulate_with(scenario, kind, duration, crowd.as_mut())
}

/// [`simulate_timed`] with the bodies of `crowd`, which keeps the tally of their contacts.
pub fn simulate_with(
    scenario: &Scenario,
    kind: ControllerKind,
    duration: f64,
    mut crowd: Option<&mut Crowd>,
) -> (Vec<Record>, Vec<u32>) {
    let mut controller = Controller::new(kind, scenario);
    let plant = Plant::new(scenario);
    let rate = scenario.timing.control_rate_hz;
    let ticks = (duration * rate + 1e-9).floor() as u64;
    let mut state = State::from_initial(&scenario.initial);
    let mut records = Vec::with_capacity(ticks as usize + 1);
    let mut step_ns = Vec::with_capacity(ticks as usize + 1);
    for k in 0..=ticks {
        let t = k as f64 / rate;
        let measurement =
            Measurement { x: state.x, y: state.y, theta: state.theta, v: state.v, omega: state.omega };
        if let Some(c) = crowd.as_deref_mut() {
            c.perceive((k as f64 * 1e9 / rate).round() as u64, &mut controller);
        }
        let started = std::time::Instant::now();
        let out = controller.step(&measurement);
        step_ns.push(started.elapsed().as_nanos().min(u32::MAX as u128) as u32);
        let applied = plant.applied(out.torques);
        let d = &out.diag;
        records.push(Record {
            t,
            x: state.x,
            y: state.y,
            theta: state.theta,
            v: state.v,
            omega: state.omega,
            tau_l: out.torques.left,
            tau_r: out.torques.right,
            applied_l: applied.left,
            applied_r: applied.right,
            u_v: out.u_v,
            u_omega: out.u_omega,
            rho: d.rho,
            alpha: d.alpha,
            psi: d.psi,
            h0: d.h0,
            h: d.h,
            clearance: d.clearance,
            v_lyap: d.v_lyap,
            a1: d.a1,
            a2: d.a2,
            region: d.region.name().to_string(),
            blend: d.blend,
            predicted_clearance: d.predicted_clearance,
            backup_infeasible: d.backup_infeasible,
        });
        let next = (k + 1) as f64 / rate;
        let max_substep = scenario.timing.max_substep_s;
        state = match crowd.as_deref_mut() {
            Some(c) => plant.advance_visiting(&state, applied, next - t, max_substep, |h, s| c.advance(h, s)),
            None => plant.advance(&state, applied, next - t, max_substep),
        };
    }
    (records, step_ns)
}

/// The numbers a person wants from a run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub controller: String,
    pub duration_s: f64,
    /// First time the robot came within 5 cm / 1 cm of the goal.
    pub t_reach_5cm_s: Option<f64>,
    pub t_reach_1cm_s: Option<f64>,
    pub final_x: f64,
    pub final_y: f64,
    pub final_theta: f64,
    pub final_rho: f64,
    /// Per obstacle: least distance of the robot's centre to its boundary [m] (negative: inside).
    pub min_clearance_m: Vec<f64>,
    /// Least distance to the obstacle's centre [m], per obstacle.
    pub min_center_distance_m: Vec<f64>,
    pub min_h0: f64,
    pub peak_tau_l: f64,
    pub peak_tau_r: f64,
    /// Ticks where the actuator changed the command (saturation or dead zone).
    pub actuator_limited_ticks: usize,
    /// Share of ticks per active region, in order of first appearance.
    pub region_shares: Vec<(String, f64)>,
}

pub fn summarize(scenario: &Scenario, kind: ControllerKind, records: &[Record]) -> Summary {
    let last = records.last().expect("a run has at least one tick");
    let reach = |r: f64| records.iter().find(|rec| rec.rho < r).map(|rec| rec.t);
    let mut min_center = vec![f64::INFINITY; scenario.obstacles.len()];
    for rec in records {
        for (m, o) in min_center.iter_mut().zip(&scenario.obstacles) {
            *m = m.min((rec.x - o.x_m).hypot(rec.y - o.y_m));
        }
    }
    let min_clearance = min_center.iter().zip(&scenario.obstacles).map(|(d, o)| d - o.radius_m).collect();
    let mut shares: Vec<(String, f64)> = Vec::new();
    for rec in records {
        match shares.iter_mut().find(|(name, _)| *name == rec.region) {
            Some((_, n)) => *n += 1.0,
            None => shares.push((rec.region.clone(), 1.0)),
        }
    }
    for (_, n) in &mut shares {
        *n /= records.len() as f64;
    }
    Summary {
        controller: kind.name().to_string(),
        duration_s: last.t,
        t_reach_5cm_s: reach(0.05),
        t_reach_1cm_s: reach(0.01),
        final_x: last.x,
        final_y: last.y,
        final_theta: last.theta,
        final_rho: last.rho,
        min_clearance_m: min_clearance,
        min_center_distance_m: min_center,
        min_h0: records.iter().map(|r| r.h0).fold(f64::INFINITY, f64::min),
        peak_tau_l: records.iter().map(|r| r.tau_l.abs()).fold(0.0, f64::max),
        peak_tau_r: records.iter().map(|r| r.tau_r.abs()).fold(0.0, f64::max),
        actuator_limited_ticks: records
            .iter()
            .filter(|r| r.applied_l != r.tau_l || r.applied_r != r.tau_r)
            .count(),
        region_shares: shares,
    }
}

impl Summary {
    /// A few lines for a terminal.
    pub fn to_text(&self) -> String {
        let t = |o: Option<f64>| o.map_or("never".to_string(), |t| format!("{t:.3} s"));
        let mut s = String::new();
        let _ = writeln!(s, "controller {} over {:.2} s", self.controller, self.duration_s);
        let _ = writeln!(s, "  reached 5 cm: {}   1 cm: {}", t(self.t_reach_5cm_s), t(self.t_reach_1cm_s));
        let _ = writeln!(
            s,
            "  final pose: x {:.4} m, y {:.4} m, theta {:.4} rad (rho {:.4} m)",
            self.final_x, self.final_y, self.final_theta, self.final_rho
        );
        for (i, (c, d)) in self.min_clearance_m.iter().zip(&self.min_center_distance_m).enumerate() {
            let verdict = if *c < 0.0 { "ENTERED" } else { "clear" };
            let _ = writeln!(
                s,
                "  obstacle {i}: min clearance {c:.4} m, min centre distance {d:.4} m ({verdict})"
            );
        }
        let _ = writeln!(s, "  min h0 {:.4}", self.min_h0);
        let _ =
            writeln!(s, "  peak torque: left {:.4} N m, right {:.4} N m", self.peak_tau_l, self.peak_tau_r);
        if self.actuator_limited_ticks > 0 {
            let _ = writeln!(s, "  actuator limits bit on {} ticks", self.actuator_limited_ticks);
        }
        let shares: Vec<String> =
            self.region_shares.iter().map(|(n, f)| format!("{n} {:.1}%", 100.0 * f)).collect();
        let _ = writeln!(s, "  regions: {}", shares.join(", "));
        s
    }
}

/// Writes records as CSV with a header.
pub fn write_csv(path: &std::path::Path, records: &[Record]) -> anyhow::Result<()> {
    let mut w = csv::Writer::from_path(path)?;
    for r in records {
        w.serialize(r)?;
    }
    w.flush()?;
    Ok(())
}

/// Reads records written by [`write_csv`].
pub fn read_csv(path: &std::path::Path) -> anyhow::Result<Vec<Record>> {
    let mut r = csv::Reader::from_path(path)?;
    Ok(r.deserialize().collect::<Result<_, _>>()?)
}
