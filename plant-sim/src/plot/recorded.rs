//! The figures of a recorded real-time run (`run.mcap`): the offline simulator's figures from the
//! true state and the daemon's commands, the daemon's modes and counters over time
//! (`timeline.png`) and the latency of each hop over time (`latency.png`).
//!
//! One record per command the daemon published: the true state then (the latest at or before
//! it), the command's torques, CBF and CLF values and region, the torques the motors produced
//! then. The polar coordinates are the true pose's ([`controller::PolarObserver`]); what only the
//! controller knows (`u`, `a1`, `a2`, `h0`) is not in a recording and stays empty.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use controller::{ActiveRegion, PolarObserver};
use ipc_types::messages::{
    ActuatorFeedback, CommandMode, DaemonStatus, MocapPose, PlantMode, PlantState, StopReason, TorqueCommand,
};
use recording::channels::topic;
use recording::read::{Recording, integer, number};
use scenario::Scenario;
use serde_json::Value;

use super::{
    Line, Panel, Scale, TAB_BLUE, TAB_GREEN, TAB_ORANGE, TAB_PURPLE, TAB_RED, figure, render_all, stack,
    steps,
};
use crate::dynamics::{State, clearance};
use crate::offline::Record;

/// Every figure of `recording` into `out_dir`; the scenario is the one the recording carries.
pub fn render(recording: &Recording, out_dir: &Path) -> Result<Vec<PathBuf>> {
    let scenario = Scenario::parse(recording.scenario_toml()?, &recording.path)
        .with_context(|| format!("the scenario recorded in {}", recording.path.display()))?;
    let run = Recorded::read(recording)?;
    let records = run.records(&scenario);
    if records.is_empty() {
        bail!("{}: no commands and true states to plot", recording.path.display());
    }
    let mut files =
        render_all(&scenario, &[(scenario.daemon.controller.name().to_string(), records)], out_dir)?;
    files.push(run.timeline_figure(&scenario, out_dir)?);
    files.push(run.latency_figure(&scenario, out_dir)?);
    Ok(files)
}

/// The messages a figure needs, by channel.
struct Recorded {
    truth: Vec<Value>,
    commands: Vec<Value>,
    feedback: Vec<Value>,
    status: Vec<Value>,
    poses: Vec<Value>,
    /// The time axis's zero [monotonic ns]: the first command or true state.
    t0: u64,
}

impl Recorded {
    fn read(recording: &Recording) -> Result<Self> {
        let values = |topic: String| -> Result<Vec<Value>> {
            Ok(recording.json(&topic)?.into_iter().map(|(_, v)| v).collect())
        };
        // By stamp: the file holds them in arrival order, and a stale-feedback fault stamps
        // feedback in the past (the pairing below looks up the latest at or before a command).
        let by_stamp = |mut v: Vec<Value>, stamp: &str| {
            v.sort_by_key(|m| integer(m, stamp));
            v
        };
        let truth = by_stamp(values(topic::<PlantState>())?, "time_ns");
        let commands = values(topic::<TorqueCommand>())?;
        let t0 = [
            truth.first().map(|s| integer(s, "time_ns")),
            commands.first().map(|c| integer(c, "publish_time_ns")),
        ]
        .into_iter()
        .flatten()
        .min()
        .unwrap_or(0);
        Ok(Self {
            truth,
            commands,
            feedback: by_stamp(values(topic::<ActuatorFeedback>())?, "time_ns"),
            status: values(topic::<DaemonStatus>())?,
            poses: values(topic::<MocapPose>())?,
            t0,
        })
    }

    /// Seconds since the start of the run.
    fn t(&self, ns: u64) -> f64 {
        (ns as f64 - self.t0 as f64) * 1e-9
    }

    fn records(&self, scenario: &Scenario) -> Vec<Record> {
        let truth_times: Vec<u64> = self.truth.iter().map(|s| integer(s, "time_ns")).collect();
        let feedback_times: Vec<u64> = self.feedback.iter().map(|f| integer(f, "time_ns")).collect();
        // The latest message at or before `t`.
        let latest = |times: &[u64], t: u64| times.partition_point(|&x| x <= t).checked_sub(1);
        let mut polar = PolarObserver::default();
        let nan = f64::NAN;
        let mut records = Vec::with_capacity(self.commands.len());
        for c in &self.commands {
            let at = integer(c, "publish_time_ns");
            let Some(i) = latest(&truth_times, at) else { continue };
            let s = &self.truth[i];
            let state = State {
                x: number(s, "x"),
                y: number(s, "y"),
                theta: number(s, "theta"),
                v: number(s, "v"),
                omega: number(s, "omega"),
            };
            let (rho, alpha, psi) = polar.update(&scenario.goal, state.x, state.y, state.theta);
            let applied = latest(&feedback_times, at).map(|j| &self.feedback[j]);
            let region = ActiveRegion::ALL.iter().find(|r| r.code() as u64 == integer(c, "region"));
            records.push(Record {
                t: self.t(at),
                x: state.x,
                y: state.y,
                theta: state.theta,
                v: state.v,
                omega: state.omega,
                tau_l: number(c, "tau_l"),
                tau_r: number(c, "tau_r"),
                applied_l: applied.map_or(nan, |f| number(f, "applied_tau_l")),
                applied_r: applied.map_or(nan, |f| number(f, "applied_tau_r")),
                u_v: nan,
                u_omega: nan,
                rho,
                alpha,
                psi,
                h0: nan,
                h: number(c, "h"),
                clearance: clearance(&scenario.obstacles, &state),
                v_lyap: number(c, "v_lyap"),
                a1: nan,
                a2: nan,
                region: region.map_or_else(String::new, |r| r.name().to_string()),
                blend: nan,
                predicted_clearance: nan,
                backup_infeasible: false,
            });
        }
        records
    }

    /// `timeline.png`: the daemon's mode and stop reason, the motors' mode, and the daemon's
    /// counters over time.
    fn timeline_figure(&self, scenario: &Scenario, out_dir: &Path) -> Result<PathBuf> {
        let file = out_dir.join("timeline.png");
        let modes: Vec<&str> = CommandMode::ALL.iter().map(|m| m.name()).collect();
        let reasons: Vec<&str> = StopReason::ALL.iter().map(|m| m.name()).collect();
        let plant_modes: Vec<&str> = PlantMode::ALL.iter().map(|m| m.name()).collect();
        // A code field of `messages` as a step over its named levels.
        let levels = |y_desc, names, color, messages: &[Value], stamp: &str, field: &str| Panel {
            y_desc,
            lines: vec![Line {
                label: field.to_string(),
                color,
                points: steps(messages.iter().map(|m| (self.t(integer(m, stamp)), integer(m, field) as f64))),
            }],
            scale: Scale::Levels(names),
            reference: None,
            legend: false,
        };
        let counter = |name: &str, color| Line {
            label: name.to_string(),
            color,
            points: self
                .status
                .iter()
                .map(|s| (self.t(integer(s, "time_ns")), integer(s, name) as f64))
                .collect(),
        };
        let panels = [
            levels("daemon mode", &modes, TAB_BLUE, &self.commands, "publish_time_ns", "mode"),
            levels("stop reason", &reasons, TAB_RED, &self.commands, "publish_time_ns", "stop_reason"),
            levels("motors", &plant_modes, TAB_PURPLE, &self.feedback, "time_ns", "plant_mode"),
            Panel {
                y_desc: "count",
                lines: vec![
                    counter("poses_rejected", TAB_ORANGE),
                    counter("deadline_misses", TAB_RED),
                    counter("overruns", TAB_PURPLE),
                    counter("stop_events", TAB_BLUE),
                    counter("telemetry_dropped", TAB_GREEN),
                ],
                scale: Scale::Linear,
                reference: Some(0.0),
                legend: true,
            },
        ];
        let t = self.span()?;
        figure(&file, (900, 1200), "Daemon over time", scenario, |body| stack(body, t, &panels))?;
        Ok(file)
    }

    /// `latency.png`: each hop's latency against the time it happened [us, log scale].
    fn latency_figure(&self, scenario: &Scenario, out_dir: &Path) -> Result<PathBuf> {
        let file = out_dir.join("latency.png");
        let us =
            |from: u64, to: u64| if to >= from && from > 0 { (to - from) as f64 * 1e-3 } else { f64::NAN };
        let capture_to_publish = self
            .poses
            .iter()
            .map(|p| {
                let published = integer(p, "publish_time_ns");
                (self.t(published), us(integer(p, "capture_time_ns"), published))
            })
            .collect();
        let to_daemon = self
            .commands
            .iter()
            .map(|c| {
                let received = integer(c, "pose_receive_time_ns");
                (self.t(received), us(integer(c, "pose_publish_time_ns"), received))
            })
            .collect();
        let compute = self
            .commands
            .iter()
            .map(|c| (self.t(integer(c, "publish_time_ns")), integer(c, "compute_ns") as f64 * 1e-3));
        // The plant reports when the last command it accepted arrived: once per command.
        let published: HashMap<u64, u64> =
            self.commands.iter().map(|c| (integer(c, "seq"), integer(c, "publish_time_ns"))).collect();
        let mut seen = 0;
        let mut to_plant = Vec::new();
        for f in &self.feedback {
            let seq = integer(f, "last_command_seq");
            if seq == seen {
                continue;
            }
            seen = seq;
            let arrived = integer(f, "last_command_receive_ns");
            if let Some(&sent) = published.get(&seq) {
                to_plant.push((self.t(arrived), us(sent, arrived)));
            }
        }
        let line = |label: &str, color, points| Line { label: label.into(), color, points };
        let panels = [
            Panel {
                y_desc: "pose [us]",
                lines: vec![
                    line("capture -> bridge publish", TAB_BLUE, capture_to_publish),
                    line("bridge -> daemon", TAB_ORANGE, to_daemon),
                ],
                scale: Scale::Log,
                reference: None,
                legend: true,
            },
            Panel {
                y_desc: "command [us]",
                lines: vec![
                    line("daemon compute", TAB_GREEN, compute.collect()),
                    line("daemon -> motors", TAB_RED, to_plant),
                ],
                scale: Scale::Log,
                reference: None,
                legend: true,
            },
        ];
        let t = self.span()?;
        figure(&file, (900, 700), "Latency of each hop", scenario, |body| stack(body, t, &panels))?;
        Ok(file)
    }

    fn span(&self) -> Result<std::ops::Range<f64>> {
        let end = self
            .truth
            .last()
            .map(|s| integer(s, "time_ns"))
            .into_iter()
            .chain(self.commands.last().map(|c| integer(c, "publish_time_ns")))
            .max()
            .context("an empty recording")?;
        let t1 = self.t(end);
        Ok(0.0..if t1 > 0.0 { t1 } else { 1.0 })
    }
}

#[cfg(test)]
mod tests {
    use controller::ControllerKind;

    use super::*;

    /// The polar coordinates the figures of a recording show are the ones the controller works
    /// with: on an offline run of the paper's law (exact state), the observer on the poses
    /// gives the controller's own `rho`, `alpha`, `psi` at every tick before it holds.
    #[test]
    fn the_observers_polar_coordinates_are_the_controllers() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/paper-experiment.toml");
        let s = Scenario::load(path).unwrap();
        let records = crate::offline::simulate(&s, ControllerKind::ClfCbfQp, 10.0);
        let mut polar = PolarObserver::default();
        let mut compared = 0;
        for r in records.iter().take_while(|r| r.region != ActiveRegion::Hold.name()) {
            let (rho, alpha, psi) = polar.update(&s.goal, r.x, r.y, r.theta);
            for (name, ours, theirs) in [("rho", rho, r.rho), ("alpha", alpha, r.alpha), ("psi", psi, r.psi)]
            {
                assert!((ours - theirs).abs() < 1e-12, "t {}: {name} {ours} against {theirs}", r.t);
            }
            compared += 1;
        }
        assert!(compared > 1000, "{compared} ticks before the hold");
    }
}
