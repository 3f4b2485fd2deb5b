//! `./supervise.sh` running in the background of a test that acts on the run while it lasts
//! (kills a process, connects a viewer). Dropped, it stops the supervisor (SIGTERM: its EXIT
//! trap stops what it started) and reaps it, so a failed assertion leaves nothing running.

use std::path::{Path, PathBuf};
use std::process::{Child, ExitStatus};
use std::time::{Duration, Instant};

use ipc_types::services::NAMESPACE_ENV;

use crate::system::{Harness, supervisor};

pub struct Supervised {
    child: Child,
    out: PathBuf,
    /// The run directory.
    pub run: PathBuf,
}

impl Supervised {
    /// `./supervise.sh --scenario SCENARIO --duration SECONDS --run-dir DIR/run EXTRA...` in the
    /// harness's namespace, its output to `DIR/supervise.out`.
    pub fn start(h: &Harness, scenario: &Path, seconds: u32, extra: &[&str]) -> Self {
        let run = h.dir.join("run");
        let out = h.dir.join("supervise.out");
        let file = std::fs::File::create(&out).unwrap();
        let child = supervisor()
            .args(["--scenario", scenario.to_str().unwrap(), "--duration", &seconds.to_string()])
            .args(["--run-dir", run.to_str().unwrap()])
            .args(extra)
            .env(NAMESPACE_ENV, &h.namespace)
            .stdout(file.try_clone().unwrap())
            .stderr(file)
            .spawn()
            .expect("starting supervise.sh");
        Self { child, out, run }
    }

    /// What the supervisor printed so far.
    pub fn output(&self) -> String {
        std::fs::read_to_string(&self.out).unwrap_or_default()
    }

    /// Waits until every process is ready.
    pub fn wait_ready(&self) {
        let start = Instant::now();
        while !self.output().contains("all processes ready") {
            assert!(start.elapsed() < Duration::from_secs(60), "never ready:\n{}", self.output());
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// The pid the supervisor reported for process `name` ("`name` ready (pid N)").
    pub fn pid_of(&self, name: &str) -> i32 {
        let prefix = format!("] {name} ready (pid ");
        let text = self.output();
        let line =
            text.lines().find_map(|l| l.split(&prefix).nth(1)).unwrap_or_else(|| panic!("no pid of {name}"));
        line.trim_end_matches(')').parse().unwrap()
    }

    /// Waits for the supervisor to end, and prints its output.
    pub fn wait(&mut self, timeout: Duration) -> ExitStatus {
        let start = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            assert!(start.elapsed() < timeout, "the supervisor did not exit:\n{}", self.output());
            std::thread::sleep(Duration::from_millis(50));
        };
        println!("{}", self.output());
        status
    }
}

impl Drop for Supervised {
    fn drop(&mut self) {
        if self.child.try_wait().ok().flatten().is_some() {
            return;
        }
        // SAFETY: kill(2) on our own child's pid.
        unsafe { libc::kill(self.child.id() as i32, libc::SIGTERM) };
        let start = Instant::now();
        while self.child.try_wait().ok().flatten().is_none() && start.elapsed() < Duration::from_secs(20) {
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}
