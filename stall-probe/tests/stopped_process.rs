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

    // Every CPU's probe thread saw the stop, each as one stall (not in pieces). When the stop
    // took effect on a thread is the scheduler's business: on a busy machine the signal reaches
    // a thread pinned to another CPU more than a period after kill(2) returned (seen under a
    // busy loop per core). So the stop is judged from when the first thread missed a deadline
    // after it, and that delay is reported, not asserted.
    let during: Vec<_> =
        report.stalls.iter().filter(|s| s.from_ns < continued_ns && s.to_ns > stopped_ns).collect();
    let cpus: std::collections::BTreeSet<usize> = report.stalls.iter().map(|s| s.cpu).collect();
    let seen = format!("{during:?} (stopped {stopped_ns} to {continued_ns})");
    assert!(!during.is_empty() && during.len() <= cpus.len(), "the stop is not one stall per CPU: {seen}");
    // No thread runs before SIGCONT: every stall of the stop lasts until after it.
    assert!(during.iter().all(|s| s.to_ns >= continued_ns), "{seen}");
    let begun = during.iter().map(|s| s.from_ns).min().expect("not empty").max(stopped_ns);
    println!("the stop took effect {} us after kill(2) returned", (begun - stopped_ns) / 1000);
    let stop = continued_ns - begun;
    assert!(report.overlap_ns(begun, continued_ns) + 1_000_000 >= stop, "{seen}");
    assert!(report.explains_gap(begun, continued_ns, 1_000_000), "{seen}");
    assert!(
        !report.explains_gap(begun - 100_000_000, continued_ns, 1_000_000),
        "a longer gap needs a longer stall: {seen}"
    );
    assert!(report.worst_latency_us * 1e3 + 1e6 >= stop as f64, "{seen}");
}
