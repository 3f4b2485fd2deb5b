//! Random fault schedules, in the manner of TigerBeetle's VOPR: a seed draws a scenario (start,
//! goal, 0-3 obstacles, torque limit, the pose's noise or none), a model (link delays, compute
//! time) and a schedule that
//! mixes every fault in any order and overlap during a fault phase; a quiet phase follows. Every
//! invariant ([`crate::check`]) is judged on the run, and liveness after the quiet phase: the
//! daemon acts again after the last fault ends, and acts when the run ends (unless a fault left
//! the stream untrusted for good). How soon it acts again is the single-fault suite's to bound
//! exactly; here, several faults may each delay it (a jump accepted once it became possible
//! makes the true poses look like a jump back; a pose queued in a pause may pass the future
//! tolerance and move the frame-jump reference), so the quiet phase gives it half a second. A failing schedule is shrunk to the fewest faults that still
//! fail, and printed with the command that replays it.

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

use daemon::events::Telemetry;
use ipc_types::messages::RejectReason;
use scenario::{FaultKind, Scenario};

use crate::bounds::Bounds;
use crate::check::{self, Violation, is_acting};
use crate::config::SimConfig;
use crate::kernel;
use crate::link::Delay;
use crate::schedule::{Kind, LinkName, Process, SimFault, to_text};
use crate::trace::{Life, Trace};

/// Simulated time of a schedule [ns]: faults begin in the first two seconds and last at most half
/// a second; the rest is quiet.
pub const DURATION_NS: u64 = 3_500_000_000;
/// Liveness is judged when the faults ended at least this long before the run's end.
const QUIET_NS: u64 = 500_000_000;
const FAULTS_FROM_NS: u64 = 300_000_000;
const FAULTS_UNTIL_NS: u64 = 2_000_000_000;

/// One drawn schedule: everything a run needs.
#[derive(Debug, Clone)]
pub struct Schedule {
    pub seed: u64,
    pub scenario: Scenario,
    pub cfg: SimConfig,
    pub faults: Vec<SimFault>,
}

impl Schedule {
    /// The schedule of `seed` on `base` (the robot, gains and rates), with only the faults
    /// numbered in `keep` if given (a shrunk schedule).
    pub fn draw(base: &Scenario, seed: u64, keep: Option<&[usize]>) -> Self {
        let mut rng = StdRng::seed_from_u64(seed);
        let mut scenario = plant_sim::montecarlo::draw(base, seed, 0);
        if rng.random_bool(0.25) {
            scenario.obstacles.clear();
        }
        scenario.mocap.seed = seed;
        // A quarter of the schedules run the safe mode's own model: the pose measured exactly,
        // taken and acted on at once. There the margin is an invariant too
        // ([`crate::check`]); elsewhere noise and latency eat into it by design.
        let ideal = rng.random_bool(0.25);
        if ideal {
            scenario.mocap.position_noise_m = 0.0;
            scenario.mocap.yaw_noise_rad = 0.0;
        }
        scenario.description = format!("vopr seed {seed}");
        let delay = |rng: &mut StdRng| {
            let lo = rng.random_range(10_000..100_000);
            Delay::Uniform(lo, lo + rng.random_range(0..900_000))
        };
        let mut cfg = SimConfig {
            duration_ns: DURATION_NS,
            seed,
            delays: [delay(&mut rng), delay(&mut rng), delay(&mut rng), delay(&mut rng)],
            compute_ns: rng.random_range(2_000..100_000),
            compute_jitter_ns: rng.random_range(0..50_000),
            ..SimConfig::default()
        };
        if ideal {
            (cfg.delays, cfg.compute_ns, cfg.compute_jitter_ns) = ([Delay::Fixed(0); 4], 0, 0);
        }
        let n = rng.random_range(1..=6);
        let processes = Process::of(base.hardware.interface);
        let mut faults: Vec<SimFault> = (0..n).map(|_| draw_fault(&mut rng, ideal, processes)).collect();
        if let Some(keep) = keep {
            faults =
                faults.into_iter().enumerate().filter(|(i, _)| keep.contains(i)).map(|(_, f)| f).collect();
        }
        Self { seed, scenario, cfg, faults }
    }

    /// What replays it, drawn on the scenario file `base`.
    pub fn command(&self, base: &str, keep: Option<&[usize]>) -> String {
        let keep = keep.map_or(String::new(), |k| {
            format!(" --keep {}", k.iter().map(|i| i.to_string()).collect::<Vec<_>>().join(","))
        });
        format!("cargo run --release -p system-sim -- vopr --scenario {base} --seed {}{keep}", self.seed)
    }
}

/// One fault; in the ideal model none that slows a link or a step.
fn draw_fault(rng: &mut StdRng, ideal: bool, processes: [Process; 3]) -> SimFault {
    let at_ns = rng.random_range(FAULTS_FROM_NS..FAULTS_UNTIL_NS);
    let ms = |rng: &mut StdRng, lo: u64, hi: u64| rng.random_range(lo..=hi) * 1_000_000;
    let process = |rng: &mut StdRng| processes[rng.random_range(0..processes.len())];
    let link = |rng: &mut StdRng| LinkName::ALL[rng.random_range(0..LinkName::ALL.len())];
    let kinds = if ideal { [0, 1, 2, 3, 4, 7].as_slice() } else { [0, 1, 2, 3, 4, 5, 6, 7].as_slice() };
    match kinds[rng.random_range(0..kinds.len())] {
        0 | 1 => {
            let kinds: Vec<FaultKind> = FaultKind::ALL
                .into_iter()
                .filter(|k| match k.site() {
                    scenario::FaultSite::MocapBridge => true,
                    // The feedback faults are the simulated plant's.
                    scenario::FaultSite::Plant => processes.contains(&Process::Plant),
                    scenario::FaultSite::OdriveEmulator => false,
                })
                .collect();
            let kind = kinds[rng.random_range(0..kinds.len())];
            let value = match kind {
                FaultKind::Future | FaultKind::Backwards => rng.random_range(1.0..20.0),
                FaultKind::Delay => rng.random_range(1.0..30.0),
                FaultKind::Jump => rng.random_range(0.05..2.0),
                FaultKind::YawJump => rng.random_range(0.3..3.0),
                _ => 0.0,
            };
            SimFault::new(Kind::Scenario(kind), at_ns, Some(ms(rng, 5, 200))).with_value(value)
        }
        2 => SimFault::new(Kind::Pause(process(rng)), at_ns, Some(ms(rng, 0, 300))),
        3 => SimFault::new(Kind::Kill(process(rng)), at_ns, Some(ms(rng, 20, 500))),
        4 => {
            // The actuator's SIGTERM is not modelled (`schedule::check`): a kill instead.
            let kind = match process(rng) {
                Process::Actuator => Kind::Kill(Process::Actuator),
                p => Kind::Terminate(p),
            };
            SimFault::new(kind, at_ns, Some(ms(rng, 20, 500)))
        }
        5 => {
            let l = link(rng);
            if rng.random_bool(0.5) {
                SimFault::new(Kind::LinkDelay(l), at_ns, Some(ms(rng, 10, 500)))
                    .with_value(rng.random_range(0.1..8.0))
            } else {
                SimFault::new(Kind::LinkLoss(l), at_ns, Some(ms(rng, 10, 500)))
                    .with_value(rng.random_range(0.05..1.0))
            }
        }
        6 => SimFault {
            every: rng.random_range(1..=100),
            ..SimFault::new(Kind::Compute, at_ns, Some(ms(rng, 10, 500)))
                .with_value(rng.random_range(100.0..3000.0))
        },
        _ => SimFault::new(Kind::Lie, at_ns, Some(ms(rng, 10, 300))),
    }
}

/// When the last fault of `faults` is over (a process back, a window closed) [ns after start].
fn faults_end_ns(faults: &[SimFault]) -> u64 {
    faults
        .iter()
        .map(|f| match f.kind {
            Kind::Scenario(FaultKind::Delay) => f.at_ns + (f.value * 1e6) as u64,
            _ => f.end_ns(),
        })
        .max()
        .unwrap_or(0)
}

/// A frame reset leaves the stream untrusted until the bridge restarts: after the last time the
/// daemon found it so, did a bridge start?
fn untrusted_for_good(trace: &Trace) -> bool {
    let found = trace.daemon_events.iter().rev().find_map(|e| match *e {
        Telemetry::Rejected { reason: RejectReason::UntrustedStream, at_ns, .. } => Some(at_ns),
        _ => None,
    });
    found.is_some_and(|t| !trace.life_of(Process::Bridge).any(|(at, l)| at > t && l == Life::Started))
}

/// Runs the schedule; every invariant broken, liveness included.
pub fn judge(s: &Schedule) -> Vec<Violation> {
    let trace = kernel::run(&s.scenario, &s.cfg, &s.faults);
    let mut v = check::all(&s.scenario, &Bounds::of(&s.scenario, &s.cfg), &trace);
    let from = s.cfg.start_ns + faults_end_ns(&s.faults);
    if !untrusted_for_good(&trace) && from + QUIET_NS <= trace.end_ns {
        let acting_after = trace.commands.iter().any(|c| is_acting(c) && c.publish_time_ns > from);
        // The last command but the shutdown's STOP.
        let at_end = trace.commands.iter().rev().nth(1).is_some_and(is_acting);
        if !(acting_after && at_end) {
            let what =
                format!("acting again after the faults ended: {acting_after}; acting at the end: {at_end}");
            v.push(Violation { invariant: "liveness", at_ns: trace.end_ns, what });
        }
    }
    v
}

/// The fewest faults of a failing schedule that still fail (one at a time, greedily): their
/// indices in the drawn schedule.
pub fn shrink(base: &Scenario, seed: u64) -> Vec<usize> {
    let full = Schedule::draw(base, seed, None);
    let mut keep: Vec<usize> = (0..full.faults.len()).collect();
    let mut i = 0;
    while i < keep.len() {
        let mut fewer = keep.clone();
        fewer.remove(i);
        if !judge(&Schedule::draw(base, seed, Some(&fewer))).is_empty() {
            keep = fewer;
        } else {
            i += 1;
        }
    }
    keep
}

/// A failure: the seed, the shrunk schedule, what broke, and how to replay it.
#[derive(Debug, Clone)]
pub struct Failure {
    pub seed: u64,
    pub keep: Vec<usize>,
    pub faults: String,
    pub violations: Vec<Violation>,
    pub command: String,
}

/// Runs `count` schedules from `first_seed` on all cores, drawn on `base` (from the file
/// `base_file`, for the replay's command); the failures, shrunk.
pub fn run_many(base: &Scenario, base_file: &str, first_seed: u64, count: u64) -> Vec<Failure> {
    let failed: Vec<u64> = (0..count)
        .into_par_iter()
        .map(|i| first_seed.wrapping_add(i))
        .filter(|&seed| !judge(&Schedule::draw(base, seed, None)).is_empty())
        .collect();
    failed
        .into_iter()
        .map(|seed| {
            let keep = shrink(base, seed);
            let s = Schedule::draw(base, seed, Some(&keep));
            Failure {
                seed,
                faults: to_text(&s.faults),
                violations: judge(&s),
                command: s.command(base_file, Some(&keep)),
                keep,
            }
        })
        .collect()
}
