//! `plant-sim odrive-emulator`: the robot behind an emulated ODrive. It answers the ASCII
//! protocol on a pseudo-terminal ([`device`], [`pty`]), integrates the robot from the torques
//! its axes produce (the same model as the simulated plant), feeds the axes' encoders from the
//! wheels, and publishes the true state as the plant does, so the mocap-bridge's simulated
//! source sees the robot. The scenario's `odrive-*` faults are carried out here.

pub mod device;
pub mod pty;
pub mod robot;
mod signal;

use std::collections::VecDeque;
use std::fmt::Write as _;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use ipc_types::clock::monotonic_ns;
use ipc_types::messages::PlantState;
use ipc_types::nodes;
use ipc_types::services::Ipc;
use odrive::protocol::{DEVICE_LINE_ENDS, Line, LineReader};
use scenario::{FaultKind, FaultSite, Scenario};
use serde::Serialize;

use crate::dynamics::{FinalPose, State};
use device::Device;
use pty::Pty;
use robot::OdriveRobot;

/// The run's outcome, written to `plant.json` (the fields the run summary reads are the
/// simulated plant's).
#[derive(Debug, Clone, Serialize)]
pub struct EmulatorSummary {
    #[serde(flatten)]
    pub end: FinalPose,
    pub min_obstacle_clearance_m: f64,
    pub ticks: u64,
    pub replies_sent: u64,
    /// Replies the pty could not take, or beyond the queue: lost, as on a congested link.
    pub replies_dropped: u64,
    /// When the device was unplugged (`odrive-unplug`) [ns, CLOCK_MONOTONIC].
    pub unplugged_at_ns: Option<u64>,
    /// The scheduled faults' windows [ns, CLOCK_MONOTONIC] (none if they never started).
    pub fault_windows_ns: Vec<(u64, u64, &'static str)>,
    /// The device at the end: its axes' states, errors, setpoints, and its counters.
    pub odrive: Device,
}

/// Replies waiting for their time (the device's reply delay).
const QUEUE: usize = 256;

pub fn run(
    scenario: &Scenario,
    link: &Path,
    run_dir: Option<&Path>,
    faults_on_signal: bool,
    shutdown: &AtomicBool,
) -> anyhow::Result<EmulatorSummary> {
    let o = &scenario.hardware.odrive;
    let ipc = Ipc::new(nodes::PLANT_SIM)?;
    let truth = ipc.sender::<PlantState>()?;
    let mut pty = Some(Pty::open()?);
    pty.as_ref().expect("just opened").link(link)?;
    tracing::info!(
        link = %link.display(),
        device = %pty.as_ref().expect("open").slave_path.display(),
        "serving an ODrive (firmware 0.5) on a pseudo-terminal"
    );
    let tick_ns = crate::core::tick_ns(scenario);
    let reply_ns = (o.emulated_reply_us * 1e3) as u64;
    let start_ns = monotonic_ns();
    // The fault schedule, relative to its start: the emulator's own start, or with
    // `faults_on_signal` the first SIGUSR1 (a test starts it once the robot is being driven).
    let faults: Vec<(u64, u64, FaultKind)> = scenario
        .faults
        .iter()
        .filter(|f| f.kind.site() == FaultSite::OdriveEmulator)
        .flat_map(|f| f.windows().map(move |(a, b)| (a, b, f.kind)))
        .collect();
    if !faults.is_empty() {
        tracing::warn!(
            windows = faults.len(),
            faults_on_signal,
            "FAULT INJECTION: the emulated ODrive follows the fault schedule"
        );
    }
    if faults_on_signal {
        signal::arm_on_sigusr1()?;
    }
    let mut faults_from: Option<u64> = (!faults_on_signal).then_some(start_ns);
    let slow_ns = scenario
        .faults
        .iter()
        .find(|f| f.kind == FaultKind::OdriveSlow)
        .map_or(0, |f| (f.offset_ms * 1e6) as u64);
    let mut robot = OdriveRobot::new(scenario, start_ns, State::from_initial(&scenario.initial));
    let mut summary = EmulatorSummary {
        end: FinalPose::default(),
        min_obstacle_clearance_m: f64::INFINITY,
        ticks: 0,
        replies_sent: 0,
        replies_dropped: 0,
        unplugged_at_ns: None,
        fault_windows_ns: Vec::new(),
        odrive: Device::default(),
    };
    let mut queue: VecDeque<(u64, Line)> = VecDeque::with_capacity(QUEUE);
    let mut reader = LineReader::new(DEVICE_LINE_ENDS);
    let mut buf = [0u8; 512];
    let mut garbled = 0u64;
    let mut k = 1u64;
    robot.advance_to(start_ns + 1);

    while !shutdown.load(Ordering::Relaxed) {
        let tick_at = start_ns + k * tick_ns;
        let due = queue.front().map_or(u64::MAX, |(t, _)| *t);
        let now = monotonic_ns();
        let wait = tick_at.min(due).saturating_sub(now);
        let n = match &pty {
            Some(p) => p.read(&mut buf, wait)?,
            None => {
                std::thread::sleep(std::time::Duration::from_nanos(wait));
                0
            }
        };
        let now = monotonic_ns();
        if faults_from.is_none() && signal::fired() {
            tracing::warn!("SIGUSR1: the fault schedule starts");
            faults_from = Some(now);
        }
        let in_fault = |kind: FaultKind| {
            faults_from.is_some_and(|t0| {
                faults.iter().any(|&(a, b, k)| k == kind && (t0 + a..t0 + b).contains(&now))
            })
        };
        let begun = |kind: FaultKind| {
            faults_from.is_some_and(|t0| faults.iter().any(|&(a, _, k)| k == kind && now >= t0 + a))
        };
        if n > 0 {
            // Up to the request with the old torques, then the request takes effect.
            robot.advance_to(now);
            let slow = if in_fault(FaultKind::OdriveSlow) { slow_ns } else { 0 };
            let garbage = in_fault(FaultKind::OdriveGarbage);
            let dropped = &mut summary.replies_dropped;
            let device = &mut robot.device;
            reader.push(&buf[..n], |line| {
                device.handle(line, now, |mut reply| {
                    if garbage {
                        garble(&mut reply, garbled);
                        garbled += 1;
                    }
                    if queue.len() < QUEUE {
                        queue.push_back((now + reply_ns + slow, reply));
                    } else {
                        *dropped += 1;
                    }
                });
            });
        }
        while let Some((t, reply)) = queue.front() {
            if *t > now {
                break;
            }
            if let Some(p) = &pty {
                if p.write(reply.bytes())? == reply.bytes().len() {
                    summary.replies_sent += 1;
                } else {
                    summary.replies_dropped += 1;
                }
            }
            queue.pop_front();
        }
        if begun(FaultKind::OdriveUnplug) && pty.is_some() {
            pty = None;
            let _ = std::fs::remove_file(link);
            summary.unplugged_at_ns = Some(now);
            tracing::warn!("FAULT INJECTION: the ODrive's serial device is unplugged");
        }
        if begun(FaultKind::OdriveError) {
            let a = &mut robot.device.axes[o.axis_left as usize];
            if a.error & odrive::axis_error::MOTOR_FAILED == 0 {
                tracing::warn!("FAULT INJECTION: the left axis fails (motor error)");
                a.motor_error = 0x1; // MOTOR_ERROR_PHASE_RESISTANCE_OUT_OF_RANGE
                a.fail(odrive::axis_error::MOTOR_FAILED, now);
            }
        }
        if now < tick_at {
            continue;
        }
        if now > tick_at + tick_ns {
            k = (now - start_ns) / tick_ns; // held up: no catching up in a burst
        }
        let (truth_now, disarmed) = robot.tick(start_ns + k * tick_ns);
        k += 1;
        for _ in 0..disarmed {
            tracing::warn!("the ODrive's watchdog disarmed an axis (its host was silent too long)");
        }
        truth.send(&truth_now)?;
    }
    summary.end = FinalPose::of(&scenario.goal, &robot.state().0);
    summary.ticks = robot.ticks();
    summary.min_obstacle_clearance_m = robot.min_obstacle_clearance_m;
    summary.odrive = robot.device;
    if let Some(t0) = faults_from {
        summary.fault_windows_ns = faults.iter().map(|&(a, b, k)| (t0 + a, t0 + b, k.name())).collect();
    }
    let _ = std::fs::remove_file(link);
    if let Some(dir) = run_dir {
        std::fs::write(dir.join("plant.json"), serde_json::to_string_pretty(&summary)?)?;
    }
    Ok(summary)
}

/// A garbled reply, in turn: its first byte flipped (the checksum no longer matches), or cut
/// short before its checksum and ended there (a partial line). A host that checks checksums
/// catches both every time; one that does not would take the cut line's number.
fn garble(reply: &mut Line, n: u64) {
    let text = reply.text().trim_end();
    let body = text.split('*').next().unwrap_or("");
    let mut out = Line::default();
    let _ = if n.is_multiple_of(2) {
        let mut bytes = text.as_bytes().to_vec();
        bytes[0] ^= 0x10;
        write!(out, "{}\r\n", String::from_utf8_lossy(&bytes))
    } else {
        write!(out, "{}\r\n", &body[..body.len() / 2])
    };
    *reply = out;
}
