//! From traces to the numbers of the report.

use serde::Serialize;

use super::{RunData, Trace};

/// A latency distribution in microseconds (HDR histogram, 3 significant digits).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize, Default)]
pub struct Stats {
    pub count: u64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

impl Stats {
    pub fn of(values_ns: impl IntoIterator<Item = u64>) -> Stats {
        let mut h =
            hdrhistogram::Histogram::<u64>::new_with_bounds(1, 3_600_000_000_000, 3).expect("valid bounds");
        for v in values_ns {
            h.saturating_record(v.max(1));
        }
        if h.is_empty() {
            return Stats::default();
        }
        let us = |ns: u64| ns as f64 * 1e-3;
        Stats {
            count: h.len(),
            p50: us(h.value_at_quantile(0.5)),
            p90: us(h.value_at_quantile(0.9)),
            p99: us(h.value_at_quantile(0.99)),
            p999: us(h.value_at_quantile(0.999)),
            max: us(h.max()),
        }
    }
}

/// The four hops, named as in the system (for a baseline: source, relay, forward, sink).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Default)]
pub struct Hops {
    /// Mocap capture to bridge publish (the source's wake-up and send).
    pub capture_to_bridge_publish: Stats,
    /// Bridge publish to daemon receive (transport and the daemon's wake-up).
    pub bridge_publish_to_daemon_receive: Stats,
    /// Daemon receive to command publish (the control step).
    pub daemon_compute: Stats,
    /// Command publish to plant receive, where it is applied.
    pub command_publish_to_plant_receive: Stats,
}

impl Hops {
    pub fn as_array(&self) -> [(&'static str, Stats); 4] {
        [
            ("capture_to_bridge_publish", self.capture_to_bridge_publish),
            ("bridge_publish_to_daemon_receive", self.bridge_publish_to_daemon_receive),
            ("daemon_compute", self.daemon_compute),
            ("command_publish_to_plant_receive", self.command_publish_to_plant_receive),
        ]
    }
}

/// End to end (capture to applied) and per hop.
pub fn latencies(traces: &[Trace]) -> (Stats, Hops) {
    let d = |f: fn(&Trace) -> (u64, u64)| {
        Stats::of(traces.iter().map(|t| f(t)).map(|(a, b)| b.saturating_sub(a)))
    };
    (
        d(|t| (t.capture_ns, t.sink_receive_ns)),
        Hops {
            capture_to_bridge_publish: d(|t| (t.capture_ns, t.source_publish_ns)),
            bridge_publish_to_daemon_receive: d(|t| (t.source_publish_ns, t.relay_receive_ns)),
            daemon_compute: d(|t| (t.relay_receive_ns, t.relay_publish_ns)),
            command_publish_to_plant_receive: d(|t| (t.relay_publish_ns, t.sink_receive_ns)),
        },
    )
}

/// The publisher's period error: the interval between consecutive frames' publications minus
/// the nominal period, as a magnitude, and as a series `(t [s], error [us])` for plotting.
pub fn period_error(traces: &[Trace], rate_hz: f64) -> (Stats, Vec<(f64, f64)>) {
    let mut by_frame: Vec<&Trace> = traces.iter().collect();
    by_frame.sort_by_key(|t| t.frame);
    let period = 1e9 / rate_hz;
    let t0 = by_frame.first().map_or(0, |t| t.source_publish_ns);
    let series: Vec<(f64, f64)> = by_frame
        .windows(2)
        .filter(|w| w[1].frame == w[0].frame + 1)
        .map(|w| {
            let err = (w[1].source_publish_ns as f64 - w[0].source_publish_ns as f64) - period;
            ((w[1].source_publish_ns - t0) as f64 * 1e-9, err * 1e-3)
        })
        .collect();
    (Stats::of(series.iter().map(|(_, e)| (e.abs() * 1e3) as u64)), series)
}

/// Frames sent that never reached the relay (the daemon), plus those the source could not send
/// on time.
pub fn frames_lost(run: &RunData) -> u64 {
    run.frames_sent.saturating_sub(run.frames_delivered) + run.frames_late
}

/// Model name, cores and kernel of this machine.
pub fn machine() -> serde_json::Value {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpuinfo
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split(':').nth(1))
        .unwrap_or("?");
    serde_json::json!({
        "cores": std::thread::available_parallelism().map_or(0, |n| n.get()),
        "kernel": std::fs::read_to_string("/proc/sys/kernel/osrelease").unwrap_or_default().trim(),
        "cpu_model": model.trim(),
    })
}
