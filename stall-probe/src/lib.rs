//! The machine's own stalls, measured beside a run. One thread per CPU, pinned to it, sleeps to
//! absolute 1 ms deadlines (as `cyclictest -S` does) and records every wake-up later than a
//! threshold: on these VMs the machine, or one of its virtual CPUs, pauses for several ms a few
//! times a minute, and a deadline miss of the system is explained only when such a stall
//! overlaps it. One thread per CPU, because a virtual CPU can be paused while the other runs.
//!
//! A stall is kept as the interval from the deadline the probe missed to its late wake-up: the
//! machine (or that CPU) certainly stood still for all of it, so the interval is a lower bound of
//! the pause (which may have begun up to a period earlier). The probe cannot see a pause shorter
//! than its threshold, nor one inside its own sleep that ends before its deadline.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use ipc_types::clock::{monotonic_ns, sleep_until_ns};
use serde::{Deserialize, Serialize};

/// File name of the probe's report in a run directory.
pub const REPORT_FILE: &str = "stalls.json";

/// How many stalls a report keeps (about an hour of the stalls seen here); more are counted.
const MAX_STALLS: usize = 10_000;

/// An interval in which the probe could not run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Stall {
    /// The deadline the probe missed.
    pub from_ns: u64,
    /// The late wake-up.
    pub to_ns: u64,
    /// How late that wake-up was against its deadline.
    pub late_ns: u64,
    /// The CPU the probe thread that saw it is pinned to.
    pub cpu: usize,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// Sleep period: the resolution of what the probe sees.
    pub period_ns: u64,
    /// A wake-up this late or later is a stall.
    pub threshold_ns: u64,
    /// SCHED_FIFO priority of the probe's thread (0: the default policy). Above every real-time
    /// thread, its stalls are only what no user thread could avoid (a paused VM, the kernel).
    pub fifo_priority: u8,
}

impl Default for Config {
    fn default() -> Self {
        Self { period_ns: 1_000_000, threshold_ns: 1_000_000, fifo_priority: 0 }
    }
}

/// What the probe saw.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Report {
    pub config: Config,
    /// Whether the SCHED_FIFO priority was applied (false: refused or not asked for).
    pub fifo_applied: bool,
    pub from_ns: u64,
    pub to_ns: u64,
    pub wakeups: u64,
    pub latency_p50_us: f64,
    pub latency_p99_us: f64,
    pub worst_latency_us: f64,
    pub stalls: Vec<Stall>,
    /// Stalls past [`MAX_STALLS`], counted only.
    pub stalls_not_kept: u64,
}

impl Report {
    /// Total stall time overlapping `[from_ns, to_ns]`.
    pub fn overlap_ns(&self, from_ns: u64, to_ns: u64) -> u64 {
        overlap_ns(&self.stalls, from_ns, to_ns)
    }

    /// The share of the probe's watch the machine stood still (the union over CPUs): under 1 %
    /// on a quiet machine, 35 % to 80 % in the held runs measured here (2026-12-21).
    pub fn stalled_fraction(&self) -> f64 {
        let span = self.to_ns.saturating_sub(self.from_ns);
        if span == 0 { 0.0 } else { self.overlap_ns(self.from_ns, self.to_ns) as f64 / span as f64 }
    }

    /// Whether the probe watched all of `[from_ns, to_ns]` (outside it, nothing is known).
    pub fn covers(&self, from_ns: u64, to_ns: u64) -> bool {
        self.from_ns <= from_ns && to_ns <= self.to_ns
    }

    pub fn write(&self, path: &Path) -> anyhow::Result<()> {
        std::fs::write(path, serde_json::to_string_pretty(self)?)?;
        Ok(())
    }

    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path)?;
        Ok(serde_json::from_str(&text)?)
    }
}

impl Report {
    /// Whether the stalls explain a gap from `from_ns` to `to_ns` in a stream of period
    /// `period_ns` (no sample taken, or a wake-up that late): without stalls a sample comes every
    /// period, so the machine must have stood still for all of the gap but two periods (the
    /// sample's own spacing and one of jitter), less the probe's blind spots (see
    /// [`Report::blind_ns`]), and for some time in any case.
    pub fn explains_gap(&self, from_ns: u64, to_ns: u64, period_ns: u64) -> bool {
        let needed = to_ns
            .saturating_sub(from_ns)
            .saturating_sub(2 * period_ns)
            .saturating_sub(self.blind_ns(from_ns, to_ns))
            .max(1);
        self.overlap_ns(from_ns, to_ns) >= needed
    }

    /// Whether the stalls explain a wake-up due at `due_ns` that came only at `woke_ns`: the
    /// machine must have stood still for all of it but the probe's blind spots.
    pub fn explains_late_wakeup(&self, due_ns: u64, woke_ns: u64) -> bool {
        let needed = woke_ns.saturating_sub(due_ns).saturating_sub(self.blind_ns(due_ns, woke_ns)).max(1);
        self.overlap_ns(due_ns, woke_ns) >= needed
    }

    /// What the probe cannot see inside `[from_ns, to_ns]`: a stall is recorded from the
    /// deadline its thread missed, so one that began while the thread slept shows up to a period
    /// late, once per record; and a pause shorter than the threshold is not recorded at all (one
    /// more period). Measured here: an 11.2 ms late wake-up of the bridge inside two records of
    /// 8.4 and 1.6 ms on one CPU, 0.6 ms apart.
    pub fn blind_ns(&self, from_ns: u64, to_ns: u64) -> u64 {
        let records = self.stalls.iter().filter(|s| s.from_ns < to_ns && s.to_ns > from_ns).count() as u64;
        self.config.period_ns * (1 + records)
    }
}

/// The time inside `[from_ns, to_ns]` covered by any of `stalls` (their union: a pause of the
/// whole machine, seen on every CPU, counts once).
pub fn overlap_ns(stalls: &[Stall], from_ns: u64, to_ns: u64) -> u64 {
    let mut clipped: Vec<(u64, u64)> =
        stalls.iter().map(|s| (s.from_ns.max(from_ns), s.to_ns.min(to_ns))).filter(|(a, z)| a < z).collect();
    clipped.sort_unstable();
    let (mut total, mut reach) = (0, from_ns);
    for (a, z) in clipped {
        let a = a.max(reach);
        if z > a {
            total += z - a;
            reach = z;
        }
    }
    total
}

/// The CPUs this process may run on.
fn cpus() -> Vec<usize> {
    // SAFETY: cpu_set_t is plain data, filled by sched_getaffinity.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        if libc::sched_getaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &mut set) != 0 {
            return vec![0];
        }
        (0..libc::CPU_SETSIZE as usize).filter(|&c| libc::CPU_ISSET(c, &set)).collect()
    }
}

fn pin_to(cpu: usize) -> bool {
    // SAFETY: as above; applies to the calling thread only.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
    }
}

/// The probe on every CPU of the process until `stop` is set: one pinned thread each, their
/// reports merged (stalls in time order).
pub fn run(config: Config, stop: &AtomicBool) -> Report {
    let reports: Vec<Report> = std::thread::scope(|scope| {
        let threads: Vec<_> = cpus()
            .into_iter()
            .map(|cpu| {
                std::thread::Builder::new()
                    .name(format!("stall-probe-{cpu}"))
                    .spawn_scoped(scope, move || run_on(cpu, config, stop))
                    .expect("spawning a stall probe thread")
            })
            .collect();
        threads.into_iter().map(|t| t.join().expect("a stall probe thread panicked")).collect()
    });
    merge(config, reports)
}

fn merge(config: Config, reports: Vec<Report>) -> Report {
    let mut out = Report { config, fifo_applied: true, from_ns: 0, to_ns: u64::MAX, ..Default::default() };
    for r in reports {
        out.fifo_applied &= r.fifo_applied;
        out.from_ns = out.from_ns.max(r.from_ns);
        out.to_ns = out.to_ns.min(r.to_ns);
        out.wakeups += r.wakeups;
        out.latency_p50_us = out.latency_p50_us.max(r.latency_p50_us);
        out.latency_p99_us = out.latency_p99_us.max(r.latency_p99_us);
        out.worst_latency_us = out.worst_latency_us.max(r.worst_latency_us);
        out.stalls.extend(r.stalls);
        out.stalls_not_kept += r.stalls_not_kept;
    }
    out.stalls.sort_by_key(|s| s.from_ns);
    out
}

/// One CPU's probe loop.
fn run_on(cpu: usize, config: Config, stop: &AtomicBool) -> Report {
    pin_to(cpu);
    let fifo_applied = config.fifo_priority > 0 && set_fifo(config.fifo_priority);
    let mut hist = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3).expect("bounds");
    let mut stalls = Vec::with_capacity(MAX_STALLS);
    let mut not_kept = 0;
    let start = monotonic_ns();
    let mut due = start + config.period_ns;
    let mut wakeups = 0;
    while !stop.load(Ordering::Relaxed) {
        sleep_until_ns(due);
        let woke = monotonic_ns();
        let late = woke - due;
        wakeups += 1;
        hist.saturating_record(late.max(1));
        if late >= config.threshold_ns {
            if stalls.len() < MAX_STALLS {
                stalls.push(Stall { from_ns: due, to_ns: woke, late_ns: late, cpu });
            } else {
                not_kept += 1;
            }
        }
        // The next deadline after now: a long stall is one stall, not a burst of late wake-ups.
        due += config.period_ns * ((woke - due) / config.period_ns + 1);
    }
    let us = |ns: u64| ns as f64 * 1e-3;
    Report {
        config,
        fifo_applied,
        from_ns: start,
        to_ns: monotonic_ns(),
        wakeups,
        latency_p50_us: us(hist.value_at_quantile(0.5)),
        latency_p99_us: us(hist.value_at_quantile(0.99)),
        worst_latency_us: us(hist.max()),
        stalls,
        stalls_not_kept: not_kept,
    }
}

/// SCHED_FIFO for the calling thread only (Linux applies `sched_setscheduler(0, ..)` to the
/// calling thread).
fn set_fifo(priority: u8) -> bool {
    let param = libc::sched_param { sched_priority: priority as i32 };
    // SAFETY: a valid, initialised sched_param.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) == 0 }
}

/// The probe on a thread of its own.
pub struct Probe {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<Report>,
}

impl Probe {
    pub fn start(config: Config) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let handle = std::thread::Builder::new()
            .name("stall-probe".into())
            .spawn(move || run(config, &flag))
            .expect("spawning the stall probe");
        Self { stop, handle }
    }

    pub fn finish(self) -> Report {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.join().expect("the stall probe panicked")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stall(from_ns: u64, to_ns: u64) -> Stall {
        Stall { from_ns, to_ns, late_ns: to_ns - from_ns, cpu: 0 }
    }

    #[test]
    fn overlap_counts_only_the_part_inside_the_window() {
        let stalls = [stall(10, 20), stall(30, 40), stall(100, 200), stall(150, 170), stall(190, 210)];
        assert_eq!(overlap_ns(&stalls, 0, 5), 0);
        assert_eq!(overlap_ns(&stalls, 15, 35), 5 + 5);
        assert_eq!(overlap_ns(&stalls, 0, 1000), 10 + 10 + 110, "overlapping stalls count once");
        assert_eq!(overlap_ns(&stalls, 150, 160), 10);
    }

    /// The bridge's late wake-ups of a main-job run (ns relative to the first): explained by
    /// records with short gaps between them, not by a single stall far from them.
    #[test]
    fn late_wakeups_allow_a_period_per_record_and_one_more() {
        let report = |stalls: Vec<Stall>| Report {
            config: Config::default(),
            fifo_applied: true,
            from_ns: 0,
            to_ns: u64::MAX,
            wakeups: 0,
            latency_p50_us: 0.0,
            latency_p99_us: 0.0,
            worst_latency_us: 0.0,
            stalls,
            stalls_not_kept: 0,
        };
        let r = report(vec![stall(575_179, 8_986_756), stall(9_575_179, 11_139_559)]);
        assert!(r.explains_late_wakeup(0, 11_240_624), "11.2 ms late inside 8.4 + 1.6 ms of stalls");
        assert!(!r.explains_late_wakeup(0, 16_000_000), "5 ms past the last stall is not the machine's");
        assert!(!report(vec![]).explains_late_wakeup(0, 1_500_000), "no stall, no explanation");
        assert_eq!(r.blind_ns(0, 11_240_624), 3 * Config::default().period_ns);
    }

    #[test]
    fn a_short_run_reports_its_wakeups() {
        let probe = Probe::start(Config::default());
        // Long enough that a machine pause at the start leaves it more than 5 wake-ups.
        std::thread::sleep(std::time::Duration::from_millis(200));
        let r = probe.finish();
        assert!(r.wakeups > 5, "{r:?}");
        assert!(r.latency_p50_us <= r.worst_latency_us);
        assert!(r.covers(r.from_ns + 1, r.to_ns - 1) && !r.covers(r.from_ns - 1, r.to_ns));
    }
}
