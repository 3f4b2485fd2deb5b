//! `plant-sim offline ...`: closed-loop simulation without transport.

use std::path::PathBuf;

use anyhow::Context;
use clap::{Parser, Subcommand};
use daemon::controller::ControllerKind;
use plant_sim::offline;
use scenario::Scenario;

#[derive(Parser)]
#[command(version, about = "The robot: offline closed-loop simulation, plots, real-time plant")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Runs one controller on a scenario, far faster than real time.
    Offline {
        #[arg(long)]
        scenario: PathBuf,
        /// nominal, clf-qp or clf-cbf-qp.
        #[arg(long, default_value = "clf-cbf-qp")]
        controller: ControllerKind,
        /// Simulated time [s].
        #[arg(long, default_value_t = 30.0)]
        duration: f64,
        /// Writes one row per control tick.
        #[arg(long)]
        csv: Option<PathBuf>,
    },
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Offline { scenario, controller, duration, csv } => {
            let s = Scenario::load(&scenario)?;
            let records = offline::simulate(&s, controller, duration);
            if let Some(path) = csv {
                offline::write_csv(&path, &records).with_context(|| format!("writing {}", path.display()))?;
            }
            print!("{}", offline::summarize(&s, controller, &records).to_text());
        }
    }
    Ok(())
}
