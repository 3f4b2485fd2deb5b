//! `system-sim`: the whole system in virtual time.

use std::path::PathBuf;

use clap::{Parser, Subcommand};
use scenario::Scenario;
use system_sim::{bounds::Bounds, check, config::SimConfig, kernel, run_dir, schedule, suite, vopr};

#[derive(Parser)]
#[command(version, about = "The whole system (bridge, daemon, plant) in virtual time, faster than real time")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// One run of the scenario under a fault schedule.
    Run {
        #[arg(long, default_value = "scenarios/paper-experiment.toml")]
        scenario: PathBuf,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Simulated time [s].
        #[arg(long, default_value_t = 30.0)]
        duration: f64,
        /// The schedule (`system_sim::schedule`): e.g. `pause:daemon@1.5+300,dropout@2+50`.
        #[arg(long, default_value = "")]
        faults: String,
        /// Writes the run's directory here (as a real run's: commands.csv, summary.json,
        /// run.mcap, the plots); it must not exist or be empty.
        #[arg(long)]
        run_dir: Option<PathBuf>,
        /// With --run-dir: no plots (faster).
        #[arg(long)]
        no_plots: bool,
    },
    /// The fault suite's table, every fault's bound and simulated reaction; with `--write`,
    /// into that document's table section.
    FaultTable {
        #[arg(long)]
        write: Option<PathBuf>,
    },
    /// Random fault schedules.
    Vopr {
        #[arg(long, default_value = "scenarios/paper-experiment.toml")]
        scenario: PathBuf,
        /// The first seed.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value_t = 1)]
        count: u64,
        /// Only these faults of the seed's schedule (a shrunk failure).
        #[arg(long, value_delimiter = ',')]
        keep: Option<Vec<usize>>,
    },
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Run { scenario, seed, duration, faults, run_dir, no_plots } => {
            let s = Scenario::load(&scenario)?;
            if let Some(dir) = &run_dir {
                let used = std::fs::read_dir(dir).map(|mut d| d.next().is_some()).unwrap_or(false);
                anyhow::ensure!(
                    !used,
                    "--run-dir {}: not empty (its reports would mix with this run's)",
                    dir.display()
                );
            }
            let faults = schedule::parse(&faults)?;
            schedule::check(&faults, s.hardware.interface)?;
            let cfg = SimConfig { seed, duration_ns: (duration * 1e9) as u64, ..SimConfig::default() };
            let started = std::time::Instant::now();
            let trace = kernel::run(&s, &cfg, &faults);
            let took = started.elapsed();
            let b = Bounds::of(&s, &cfg);
            let violations = check::all(&s, &b, &trace);
            println!(
                "{duration} s simulated in {:.1} ms: {} commands, {} poses; digest {:016x}",
                took.as_secs_f64() * 1e3,
                trace.commands.len(),
                trace.poses.len(),
                trace.digest.value()
            );
            for v in &violations {
                println!("VIOLATION {v}");
            }
            if let Some(dir) = &run_dir {
                run_dir::write(dir, &s, &scenario, &cfg, &faults, &trace, &violations, !no_plots)?;
                println!("run directory {}", dir.display());
            }
            anyhow::ensure!(violations.is_empty(), "{} invariants broken", violations.len());
        }
        Command::FaultTable { write } => {
            let table = suite::table().map_err(anyhow::Error::msg)?;
            match write {
                None => print!("{table}"),
                Some(doc) => {
                    let text = std::fs::read_to_string(&doc)
                        .map_err(|e| anyhow::anyhow!("{}: {e}", doc.display()))?;
                    let text = suite::with_table(&text, &table)
                        .map_err(|e| anyhow::anyhow!("{}: {e}", doc.display()))?;
                    std::fs::write(&doc, text)?;
                    println!("{}: {} faults", doc.display(), suite::CASES.len());
                }
            }
        }
        Command::Vopr { scenario, seed, count, keep } => {
            let s = Scenario::load(&scenario)?;
            if let Some(keep) = keep {
                let sched = vopr::Schedule::draw(&s, seed, Some(&keep));
                println!("faults: {}", schedule::to_text(&sched.faults));
                let violations = vopr::judge(&sched);
                for v in &violations {
                    println!("VIOLATION {v}");
                }
                anyhow::ensure!(violations.is_empty(), "{} invariants broken", violations.len());
                return Ok(());
            }
            let started = std::time::Instant::now();
            let failures = vopr::run_many(&s, &scenario.display().to_string(), seed, count);
            println!("{count} schedules in {:.1} s", started.elapsed().as_secs_f64());
            for f in &failures {
                println!("seed {}: {} | {}", f.seed, f.faults, f.command);
                for v in &f.violations {
                    println!("  {v}");
                }
            }
            anyhow::ensure!(failures.is_empty(), "{} schedules failed", failures.len());
        }
    }
    Ok(())
}
