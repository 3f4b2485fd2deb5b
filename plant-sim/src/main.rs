//! `plant-sim offline ...`: closed-loop simulation without transport; `plant-sim plot ...`: its
//! figures; `plant-sim run ...`: the real-time plant.

use std::path::PathBuf;
use std::str::FromStr;

use anyhow::Context;
use clap::{Parser, Subcommand};
use controller::ControllerKind;
use plant_sim::{montecarlo, offline, plot};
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
        /// safe, nominal, clf-qp or clf-cbf-qp.
        #[arg(long, default_value = "safe")]
        controller: ControllerKind,
        /// Simulated time [s].
        #[arg(long, default_value_t = 30.0)]
        duration: f64,
        /// Writes one row per control tick.
        #[arg(long)]
        csv: Option<PathBuf>,
    },
    /// The real-time plant: integrates the robot against the clock, applies commands on arrival,
    /// publishes ground truth and wheel feedback, brakes on its own when commands stop.
    Run {
        #[arg(long)]
        scenario: PathBuf,
        /// Where to write plant.json.
        #[arg(long, value_parser = ipc_types::process::run_dir)]
        run_dir: Option<PathBuf>,
        /// Writes every accepted command's arrival time here at exit (for latency measurements).
        #[arg(long, value_parser = ipc_types::process::out_file)]
        record_arrivals: Option<PathBuf>,
    },
    /// The robot behind an emulated ODrive: answers the ASCII protocol on a pseudo-terminal
    /// (linked at `--link`), integrates the robot from the axes' torques, publishes its truth.
    OdriveEmulator {
        #[arg(long)]
        scenario: PathBuf,
        /// Where the pseudo-terminal's device appears (a symbolic link, removed at exit).
        #[arg(long)]
        link: PathBuf,
        /// Where to write plant.json.
        #[arg(long, value_parser = ipc_types::process::run_dir)]
        run_dir: Option<PathBuf>,
        /// The scenario's ODrive faults start at the first SIGUSR1 instead of at start-up.
        #[arg(long)]
        faults_on_signal: bool,
    },
    /// Seeded randomized scenarios, offline on all cores: one CSV row per (scenario, controller),
    /// the summary table (markdown, JSON) and its figures.
    Montecarlo {
        /// Gives the robot, the gains and the rates; the start, goal, obstacles and torque limit
        /// are drawn.
        #[arg(long, default_value = "scenarios/paper-sim.toml")]
        scenario: PathBuf,
        #[arg(long, default_value_t = 1000)]
        n: u64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "clf-cbf-qp,safe")]
        controllers: Vec<ControllerKind>,
        #[arg(long)]
        out: PathBuf,
        /// Instead: simulates scenario INDEX with each controller, writes `<controller>.csv` and
        /// renders its figures into `--out`.
        #[arg(long)]
        replay: Option<u64>,
    },
    /// The `safe` mode among moving people: every cell of `montecarlo::crowd::cells` (each
    /// behaviour at each declared speed, the ways of seeing them, one cell faster than
    /// declared), writes `runs.csv`, `summary.md` and `summary.json` into `--out`.
    Crowd {
        /// Gives the robot, the gains and the rates, as for `montecarlo`.
        #[arg(long, default_value = "scenarios/paper-sim.toml")]
        scenario: PathBuf,
        /// Runs per cell.
        #[arg(long, default_value_t = 100)]
        n: u64,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
    },
    /// Renders the paper's figures (path, polar coordinates, diagnostics) as PNGs.
    Plot {
        /// Also needed with --from-csv: it gives the obstacles, the start and the goal (a
        /// recording carries its own).
        #[arg(long, required_unless_present = "from_mcap")]
        scenario: Option<PathBuf>,
        /// all, or one controller.
        #[arg(long, default_value = "all")]
        controller: Controllers,
        /// Simulated time [s].
        #[arg(long, default_value_t = 30.0)]
        duration: f64,
        /// Plots this run, written by `offline --csv`, instead of simulating.
        #[arg(long, conflicts_with_all = ["controller", "duration"])]
        from_csv: Option<PathBuf>,
        /// Plots a recorded real-time run (`run.mcap`): the same figures from its true state and
        /// commands, plus the daemon over time (`timeline.png`) and each hop's latency
        /// (`latency.png`).
        #[arg(long, conflicts_with_all = ["scenario", "controller", "duration", "from_csv"])]
        from_mcap: Option<PathBuf>,
        /// Directory for the PNGs; created if missing.
        #[arg(long)]
        out_dir: PathBuf,
    },
}

/// The controllers to simulate for `plot`: one, or `all` of them.
#[derive(Clone)]
struct Controllers(Vec<ControllerKind>);

impl FromStr for Controllers {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s == "all" {
            return Ok(Self(ControllerKind::ALL.to_vec()));
        }
        s.parse()
            .map(|k| Self(vec![k]))
            .map_err(|_| format!("unknown controller `{s}` (expected all, {})", ControllerKind::expected()))
    }
}

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Run { scenario, run_dir, record_arrivals } => {
            let process = ipc_types::process::Process::start();
            let s = Scenario::load(&scenario)?;
            anyhow::ensure!(
                s.actuator.torque_limit_nm.is_finite(),
                "{}: actuator.torque_limit_nm is inf: the real-time plant stands in for real motors, \
                 which have a torque limit; set a finite one",
                scenario.display()
            );
            let rt = s.realtime.for_process(scenario::RtProcess::Plant);
            ipc_types::process::apply_realtime(
                "plant-sim",
                rt.fifo_priority,
                &rt.cpus,
                rt.mlockall,
                run_dir.as_deref(),
            );
            let summary =
                plant_sim::realtime::run(&s, run_dir.as_ref(), record_arrivals.as_ref(), &process.shutdown)?;
            tracing::info!(?summary, "plant stopped");
        }
        Command::OdriveEmulator { scenario, link, run_dir, faults_on_signal } => {
            let process = ipc_types::process::Process::start();
            let s = Scenario::load(&scenario)?;
            let rt = s.realtime.for_process(scenario::RtProcess::Plant);
            ipc_types::process::apply_realtime(
                "odrive-emulator",
                rt.fifo_priority,
                &rt.cpus,
                rt.mlockall,
                run_dir.as_deref(),
            );
            let summary =
                plant_sim::emulator::run(&s, &link, run_dir.as_deref(), faults_on_signal, &process.shutdown)?;
            tracing::info!(odrive = ?summary.odrive, "emulator stopped");
        }
        Command::Offline { scenario, controller, duration, csv } => {
            let s = Scenario::load(&scenario)?;
            let records = offline::simulate(&s, controller, duration);
            if let Some(path) = csv {
                offline::write_csv(&path, &records).with_context(|| format!("writing {}", path.display()))?;
            }
            print!("{}", offline::summarize(&s, controller, &records).to_text());
        }
        Command::Crowd { scenario, n, seed, out } => {
            let base = Scenario::load(&scenario)?;
            let outcomes = montecarlo::crowd::run(&base, seed, n, &montecarlo::crowd::cells());
            let summaries = montecarlo::crowd_report::summarize(&outcomes);
            montecarlo::crowd_report::write(&out, &outcomes, &summaries, seed)?;
            print!("{}", montecarlo::crowd_report::markdown(&summaries, seed));
        }
        Command::Montecarlo { scenario, n, seed, controllers, out, replay } => {
            let base = Scenario::load(&scenario)?;
            if let Some(index) = replay {
                let s = montecarlo::draw(&base, seed, index);
                let runs: Vec<plot::Run> = controllers
                    .iter()
                    .map(|&k| (k.name().to_string(), offline::simulate(&s, k, montecarlo::DURATION_S)))
                    .collect();
                std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
                for (label, records) in &runs {
                    offline::write_csv(&out.join(format!("{label}.csv")), records)?;
                    println!(
                        "{label}:\n{}",
                        offline::summarize(&s, label.parse().expect("a controller"), records).to_text()
                    );
                }
                for file in plot::render_all(&s, &runs, &out)? {
                    println!("{}", file.display());
                }
                return Ok(());
            }
            let outcomes = montecarlo::run(&base, seed, n, &controllers);
            let summaries = montecarlo::report::summarize(&outcomes);
            montecarlo::report::write(&out, &outcomes, &summaries, seed)?;
            montecarlo::plot::render(&outcomes, &out)?;
            print!("{}", montecarlo::report::markdown(&summaries, seed));
        }
        Command::Plot { from_mcap: Some(path), out_dir, .. } => {
            let recording = recording::read::Recording::open(&path)?;
            if let Some(why) = &recording.truncated {
                eprintln!("{}: the file ends early ({why}); plotting what it holds", path.display());
            }
            for file in plot::recorded::render(&recording, &out_dir)? {
                println!("{}", file.display());
            }
        }
        Command::Plot { scenario, controller, duration, from_csv, out_dir, from_mcap: None } => {
            let s = Scenario::load(scenario.context("--scenario is required")?)?;
            let runs = match from_csv {
                Some(path) => {
                    let records =
                        offline::read_csv(&path).with_context(|| format!("reading {}", path.display()))?;
                    let label = path
                        .file_name()
                        .map_or_else(|| path.display().to_string(), |n| n.to_string_lossy().into_owned());
                    vec![(label, records)]
                }
                None => controller
                    .0
                    .into_iter()
                    .map(|k| (k.name().to_string(), offline::simulate(&s, k, duration)))
                    .collect(),
            };
            for file in plot::render_all(&s, &runs, &out_dir)? {
                println!("{}", file.display());
            }
        }
    }
    Ok(())
}
