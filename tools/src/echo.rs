//! Prints a topic live.

use ipc_types::clock::monotonic_ns;
use ipc_types::messages::{
    ActuatorFeedback, CommandMode, DaemonStatus, Message, MocapPose, PlantMode, PlantState, StopReason,
    TorqueCommand,
};
use ipc_types::services::Ipc;

/// The service name of a short topic name (or of a full one).
pub fn service_of(topic: &str) -> anyhow::Result<&'static str> {
    let all = [
        ("pose", MocapPose::TOPIC),
        ("command", TorqueCommand::TOPIC),
        ("feedback", ActuatorFeedback::TOPIC),
        ("truth", PlantState::TOPIC),
        ("status", DaemonStatus::TOPIC),
    ];
    all.iter().find(|(short, full)| *short == topic || *full == topic).map(|(_, full)| *full).ok_or_else(
        || anyhow::anyhow!("unknown topic `{topic}`: one of pose, command, feedback, truth, status"),
    )
}

/// How many publishers a topic (short or full name) has now: 1 once its writer is up.
pub fn publishers(ipc: &Ipc, topic: &str) -> anyhow::Result<usize> {
    Ok(match service_of(topic)? {
        MocapPose::TOPIC => ipc.publishers::<MocapPose>()?,
        TorqueCommand::TOPIC => ipc.publishers::<TorqueCommand>()?,
        ActuatorFeedback::TOPIC => ipc.publishers::<ActuatorFeedback>()?,
        PlantState::TOPIC => ipc.publishers::<PlantState>()?,
        _ => ipc.publishers::<DaemonStatus>()?,
    })
}

/// One line per message, for a terminal.
trait Line {
    fn line(&self) -> String;
}

impl Line for MocapPose {
    fn line(&self) -> String {
        format!(
            "frame {} stream {:x} capture {} publish {} (+{} us) x {:.4} y {:.4} yaw {:.4} quality {}",
            self.frame,
            self.stream_id,
            self.capture_time_ns,
            self.publish_time_ns,
            self.publish_time_ns.saturating_sub(self.capture_time_ns) / 1000,
            self.x,
            self.y,
            self.yaw,
            self.quality
        )
    }
}

impl Line for TorqueCommand {
    fn line(&self) -> String {
        let mode = CommandMode::from_u8(self.mode).map_or("?", CommandMode::name);
        let reason = StopReason::from_u8(self.stop_reason).map_or("?", StopReason::name);
        format!(
            "seq {} {mode} ({reason}) frame {} tau_l {:+.5} tau_r {:+.5} region {} h {:.4} V {:.3e} compute {} us age {} us",
            self.seq,
            self.pose_frame,
            self.tau_l,
            self.tau_r,
            self.region,
            self.h,
            self.v_lyap,
            self.compute_ns / 1000,
            self.publish_time_ns.saturating_sub(self.pose_capture_time_ns) / 1000
        )
    }
}

impl Line for ActuatorFeedback {
    fn line(&self) -> String {
        let mode = PlantMode::from_u8(self.plant_mode).map_or("?", PlantMode::name);
        format!(
            "seq {} {mode} wheels {:+.3} {:+.3} rad/s v {:+.4} omega {:+.4} applied {:+.5} {:+.5} last cmd {} rejected {}",
            self.seq,
            self.wheel_speed_l,
            self.wheel_speed_r,
            self.v,
            self.omega,
            self.applied_tau_l,
            self.applied_tau_r,
            self.last_command_seq,
            self.commands_rejected
        )
    }
}

impl Line for PlantState {
    fn line(&self) -> String {
        format!(
            "seq {} t {} x {:.4} y {:.4} theta {:.4} v {:+.4} omega {:+.4}",
            self.seq, self.time_ns, self.x, self.y, self.theta, self.v, self.omega
        )
    }
}

impl Line for DaemonStatus {
    fn line(&self) -> String {
        let mode = CommandMode::from_u8(self.mode).map_or("?", CommandMode::name);
        let reason = StopReason::from_u8(self.stop_reason).map_or("?", StopReason::name);
        format!(
            "{mode} ({reason}) poses {} rejected {} deadline misses {} overruns {} stops {} commands {} dropped {} compute p50 {} p99 {} max {} us",
            self.poses_accepted,
            self.poses_rejected,
            self.deadline_misses,
            self.overruns,
            self.stop_events,
            self.commands_published,
            self.telemetry_dropped,
            self.compute_p50_ns / 1000,
            self.compute_p99_ns / 1000,
            self.compute_max_ns / 1000
        )
    }
}

fn echo<T: Message + Line>(count: Option<u64>, every: u64) -> anyhow::Result<()> {
    let process = ipc_types::process::Process::start();
    let ipc = Ipc::new("robot-tool-echo")?;
    let rx = ipc.receiver::<T>()?;
    let mut seen = 0u64;
    while !process.shutdown_requested() && count.is_none_or(|c| seen < c) {
        rx.wait_until(monotonic_ns() + 100_000_000)?;
        while let Some(msg) = rx.receive()? {
            if seen % every.max(1) == 0 {
                println!("{}", msg.line());
            }
            seen += 1;
        }
    }
    Ok(())
}

pub fn run(topic: &str, count: Option<u64>, every: u64) -> anyhow::Result<()> {
    match service_of(topic)? {
        t if t == MocapPose::TOPIC => echo::<MocapPose>(count, every),
        t if t == TorqueCommand::TOPIC => echo::<TorqueCommand>(count, every),
        t if t == ActuatorFeedback::TOPIC => echo::<ActuatorFeedback>(count, every),
        t if t == PlantState::TOPIC => echo::<PlantState>(count, every),
        _ => echo::<DaemonStatus>(count, every),
    }
}
