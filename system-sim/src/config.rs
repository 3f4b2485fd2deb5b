//! The simulation's model of what lies outside the cores: how long each link takes, how long
//! the daemon's control step takes, a source's clock offset, and the run's length and seed.
//! Each parameter is declared once here with its default.

use crate::link::Delay;
use crate::schedule::LinkName;

/// Link delay of every topic by default [ns]: iceoryx2's delivery and the subscriber's wake-up,
/// about what `latency-bench` measures at the median on this machine (`docs/benchmarks.md`).
pub const LINK_DELAY_NS: u64 = 50_000;
/// The daemon's control step by default [ns] (pose taken to command sealed: validation, the
/// controller, the filter), about the benchmark's median.
pub const COMPUTE_NS: u64 = 10_000;

#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// The run's first instant [ns]: virtual time starts here, away from 0, which the processes
    /// take for "never".
    pub start_ns: u64,
    pub duration_ns: u64,
    /// Seeds the kernel's generator (link delays drawn, stream ids, compute jitter); the
    /// scenario's `mocap.seed` seeds the simulated source's noise.
    pub seed: u64,
    /// Per link, in [`LinkName::ALL`]'s order.
    pub delays: [Delay; 4],
    /// Every control step of the daemon takes this long, plus up to `compute_jitter_ns` drawn.
    pub compute_ns: u64,
    pub compute_jitter_ns: u64,
    /// The bridge's clock against the others' [ns]: a source with a clock of its own (a mocap
    /// system) stamps its frames this much ahead.
    pub bridge_clock_offset_ns: i64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            start_ns: 1_000_000_000,
            duration_ns: 30_000_000_000,
            seed: 1,
            delays: [Delay::Fixed(LINK_DELAY_NS); 4],
            compute_ns: COMPUTE_NS,
            compute_jitter_ns: 0,
            bridge_clock_offset_ns: 0,
        }
    }
}

impl SimConfig {
    pub fn delay(&self, link: LinkName) -> Delay {
        self.delays[LinkName::ALL.iter().position(|l| *l == link).expect("every link is in ALL")]
    }

    pub fn end_ns(&self) -> u64 {
        self.start_ns + self.duration_ns
    }
}
