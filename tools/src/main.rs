//! `robot-tool`: small commands around the running system.

mod echo;
mod nodes;
mod summary;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(version, about = "Look at what travels, wait for readiness, clean up, summarise a run")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Prints every message of a topic as it arrives (like `ros2 topic echo`).
    Echo {
        /// pose, command, feedback, truth or status (or the full service name).
        topic: String,
        /// Stop after this many messages.
        #[arg(long)]
        count: Option<u64>,
        /// Print only every n-th message.
        #[arg(long, default_value_t = 1)]
        every: u64,
    },
    /// Lists the services and nodes of the namespace.
    List,
    /// Waits until a topic has its publisher (a process is ready when its own writer is up).
    WaitReady {
        topic: String,
        #[arg(long, default_value_t = 20.0)]
        timeout: f64,
    },
    /// Removes what dead processes left behind, through iceoryx2's dead-node API.
    Cleanup,
    /// Fails if any node or service of the namespace remains (after a clean stop there is none).
    Leftovers,
    /// Validates a scenario and prints the supervisor's policies, one `key value` per line.
    Policies {
        #[arg(long)]
        scenario: PathBuf,
    },
    /// Writes one CSV per channel of a recording (`run.mcap`), for spreadsheets and pandas.
    Export {
        /// The recording.
        mcap: PathBuf,
        /// Directory for the CSV files; created if missing.
        #[arg(long)]
        out_dir: PathBuf,
    },
    /// Combines the processes' reports in a run directory into summary.json.
    Summary {
        #[arg(long)]
        run_dir: PathBuf,
        /// The run's scenario (its deadlines decide which misses a stall explains).
        #[arg(long)]
        scenario: PathBuf,
        /// `name=status[:restarts]` per process, e.g. `daemon=0 plant-sim=0 mocap-bridge=143:1`.
        #[arg(long = "exit", num_args = 1..)]
        exits: Vec<String>,
    },
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Echo { topic, count, every } => echo::run(&topic, count, every),
        Command::List => nodes::list(),
        Command::WaitReady { topic, timeout } => {
            let ipc = ipc_types::services::Ipc::new(&format!("robot-tool-{}", std::process::id()))?;
            let start = Instant::now();
            while echo::publishers(&ipc, &topic)? == 0 {
                if start.elapsed() > Duration::from_secs_f64(timeout) {
                    anyhow::bail!("{topic} has no publisher after {timeout} s");
                }
                std::thread::sleep(Duration::from_millis(10));
            }
            Ok(())
        }
        Command::Cleanup => nodes::cleanup(),
        Command::Leftovers => nodes::leftovers(),
        Command::Policies { scenario } => {
            let s = scenario::Scenario::load(&scenario)?.supervisor;
            println!("mocap-bridge {}", s.restart_mocap_bridge.name());
            println!("daemon {}", s.restart_daemon.name());
            // The actuator and the ODrive emulator stand where the plant does.
            for name in ["plant-sim", "actuator", "odrive-emulator"] {
                println!("{name} {}", s.restart_plant.name());
            }
            println!("max_restarts {}", s.max_restarts);
            println!("ready_timeout_s {}", s.ready_timeout_s);
            let full = scenario::Scenario::load(&scenario)?;
            let probe = full.realtime.for_process(scenario::RtProcess::StallProbe);
            println!("stall_probe_priority {}", probe.fifo_priority);
            let sim_server =
                full.mocap.source == scenario::MocapSource::Vrpn && full.mocap.vrpn.simulated_server;
            println!("vrpn_sim_server {}", sim_server as u8);
            // Who stands behind the commands: the simulated plant, or the actuator process on an
            // ODrive (emulated or real).
            let hardware = match (full.hardware.interface, full.hardware.odrive.emulated) {
                (scenario::Interface::Sim, _) => "sim",
                (scenario::Interface::Odrive, true) => "odrive-emulated",
                (scenario::Interface::Odrive, false) => "odrive",
            };
            println!("hardware {hardware}");
            // The recorder is never on the safety path: its death does not stop the run.
            println!("recorder_enabled {}", full.recorder.enabled as u8);
            println!("recorder optional");
            Ok(())
        }
        Command::Export { mcap, out_dir } => {
            let recording = recording::read::Recording::open(&mcap)?;
            if let Some(why) = &recording.truncated {
                eprintln!("{}: the file ends early ({why}); exporting what it holds", mcap.display());
            }
            for file in recording::export::to_csv(&recording, &out_dir)? {
                println!("{}", file.display());
            }
            Ok(())
        }
        Command::Summary { run_dir, scenario, exits } => summary::run(&run_dir, &scenario, &exits),
    }
}
