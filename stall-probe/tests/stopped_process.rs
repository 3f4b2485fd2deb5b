//! A stopped probe process is what a paused machine looks like to it: the stop must come out as
//! one stall that covers it.

use std::process::Command;
use std::time::Duration;

use stall_probe::Report;

#[test]
fn a_sigstopped_probe_reports_the_stop_as_one_stall() {
    let dir = std::env::temp_dir().join(format!("stall-probe-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("stalls.json");
    let mut child = Command::new(env!("CARGO_BIN_EXE_stall-probe"))
        .args(["--out", out.to_str().unwrap(), "--threshold-us", "20000"])
        .spawn()
        .unwrap();
    let pid = child.id() as i32;
    std::thread::sleep(Duration::from_millis(200));
    // SAFETY: plain kill(2) on our own child.
    unsafe { libc::kill(pid, libc::SIGSTOP) };
    // Read after the stop: were this thread held before it, the stall would start later.
    let stopped_ns = ipc_types::clock::monotonic_ns();
    std::thread::sleep(Duration::from_millis(60));
    let continued_ns = ipc_types::clock::monotonic_ns();
    unsafe { libc::kill(pid, libc::SIGCONT) };
    std::thread::sleep(Duration::from_millis(100));
    unsafe { libc::kill(pid, libc::SIGTERM) };
    assert!(child.wait().unwrap().success());
    let report = Report::read(&out).unwrap();
    std::fs::remove_dir_all(&dir).unwrap();

    // A stall starts at the deadline the probe missed: up to a period (1 ms) after the stop.
    let covering: Vec<_> = report
        .stalls
        .iter()
        .filter(|s| s.from_ns <= stopped_ns + 1_000_000 && s.to_ns >= continued_ns)
        .collect();
    // Every CPU's probe thread saw it, each as one stall.
    let cpus: std::collections::BTreeSet<usize> = report.stalls.iter().map(|s| s.cpu).collect();
    assert!(
        !covering.is_empty() && covering.len() <= cpus.len(),
        "the stop is not one stall per CPU: {:?}",
        report.stalls
    );
    assert!(covering.iter().all(|s| s.late_ns >= 50_000_000), "{covering:?}");
    assert!(report.overlap_ns(stopped_ns, continued_ns) + 1_000_000 >= continued_ns - stopped_ns);
    assert!(report.explains_gap(stopped_ns, continued_ns, 1_000_000));
    assert!(
        !report.explains_gap(stopped_ns - 100_000_000, continued_ns, 1_000_000),
        "a longer gap needs a longer stall"
    );
    assert!(report.worst_latency_us >= 50_000.0);
}
