//! `actuator --scenario FILE`: the daemon's commands to real motor controllers
//! (`[hardware.odrive]`), their wheels back as feedback.

use std::path::PathBuf;

use actuator::odrive::OdriveController;
use clap::Parser;
use odrive::link::SerialLink;
use scenario::Scenario;

#[derive(Parser)]
#[command(version, about = "Drives the wheels' motor controllers from the daemon's commands")]
struct Cli {
    #[arg(long)]
    scenario: PathBuf,
    /// Where to write actuator.json.
    #[arg(long, value_parser = ipc_types::process::run_dir)]
    run_dir: Option<PathBuf>,
    /// The serial device, instead of hardware.odrive.device.
    #[arg(long)]
    device: Option<String>,
}

fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    let process = ipc_types::process::Process::start();
    let s = Scenario::load(&cli.scenario)?;
    anyhow::ensure!(
        s.hardware.interface == scenario::Interface::Odrive,
        "{}: hardware.interface is not odrive: the simulated plant stands in for the motors",
        cli.scenario.display()
    );
    let rt = s.realtime.for_process(scenario::RtProcess::Plant);
    ipc_types::process::apply_realtime(
        "actuator",
        rt.fifo_priority,
        &rt.cpus,
        rt.mlockall,
        cli.run_dir.as_deref(),
    );
    let o = s.hardware.odrive.clone();
    let device = cli.device.unwrap_or_else(|| o.device.clone());
    let baud = o.baud_rate;
    let write_timeout = std::time::Duration::from_secs_f64(o.reply_timeout_ms * 1e-3);
    let open = Box::new(move || {
        SerialLink::open(&device, baud, write_timeout).map_err(|e| format!("opening {device}: {e}"))
    });
    let mut hardware = OdriveController::new(&o, s.actuator.torque_limit_nm, s.max_wheel_speed_radps(), open);
    let summary = actuator::run::run(&s, &mut hardware, cli.run_dir.as_deref(), &process.shutdown)?;
    tracing::info!(?summary, "actuator stopped");
    Ok(())
}
