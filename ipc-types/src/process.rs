//! Process setup shared by the three processes.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use tracing_appender::non_blocking::WorkerGuard;

/// What every process sets up first: logging, the shutdown flag, precise timers. Keep it alive
/// until exit (it owns the log writer).
pub struct Process {
    /// Set by SIGINT or SIGTERM.
    pub shutdown: Arc<AtomicBool>,
    _log: WorkerGuard,
}

impl Process {
    pub fn start() -> Self {
        let log = init_logging();
        precise_timers();
        let shutdown = shutdown_flag();
        stop_with_parent();
        Self { shutdown, _log: log }
    }

    pub fn shutdown_requested(&self) -> bool {
        self.shutdown.load(Ordering::Relaxed)
    }
}

/// Logs with `tracing` to stderr (the supervisor sends each process's stderr to its own file),
/// filtered by `RUST_LOG` (default `info`). The writer is non-blocking: a log call hands the
/// line to a background thread and never waits on I/O. iceoryx2's own log goes through the same
/// filter, at warning level and above. Keep the guard alive until exit, or lines are lost.
fn init_logging() -> WorkerGuard {
    let (writer, guard) = tracing_appender::non_blocking(std::io::stderr());
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(writer).with_ansi(false).init();
    iceoryx2::prelude::set_log_level(iceoryx2::prelude::LogLevel::Warn);
    guard
}

/// Set by SIGINT or SIGTERM. The loops check it at every wake-up (they wake at least every pose
/// deadline or integrator tick), then stop cleanly.
fn shutdown_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let setter = flag.clone();
    ctrlc::set_handler(move || setter.store(true, Ordering::SeqCst))
        .expect("installing the SIGINT/SIGTERM handler");
    flag
}

/// `--run-dir`'s check, at start-up (a command-line value parser): a directory this process can
/// write into, or an error that names the path (a run must not go to its end and then fail to
/// write its reports).
pub fn run_dir(arg: &str) -> Result<std::path::PathBuf, String> {
    use std::os::unix::ffi::OsStrExt;
    let path = std::path::PathBuf::from(arg);
    match std::fs::metadata(&path) {
        Err(e) => return Err(format!("{}: {e}", path.display())),
        Ok(m) if !m.is_dir() => return Err(format!("{}: not a directory", path.display())),
        Ok(_) => {}
    }
    let c = std::ffi::CString::new(path.as_os_str().as_bytes())
        .map_err(|e| format!("{}: {e}", path.display()))?;
    // SAFETY: a valid NUL-terminated path; access(2) only reads it.
    if unsafe { libc::access(c.as_ptr(), libc::W_OK | libc::X_OK) } != 0 {
        return Err(format!("{}: not writable: {}", path.display(), std::io::Error::last_os_error()));
    }
    Ok(path)
}

/// A file a process writes at its end (`--out`, `--record-arrivals`): checked at start-up like
/// [`run_dir`], in its directory.
pub fn out_file(arg: &str) -> Result<std::path::PathBuf, String> {
    let path = std::path::PathBuf::from(arg);
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
    run_dir(&dir.to_string_lossy()).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(path)
}

/// Environment variable the supervisor (and the test harness) set for the processes it starts.
pub const STOP_WITH_PARENT_ENV: &str = "ROBOT_STOP_WITH_PARENT";

/// Under a supervisor ([`STOP_WITH_PARENT_ENV`] set): SIGTERM when the process that started this
/// one dies (a supervisor killed with SIGKILL runs no trap), so the process stops cleanly, the
/// daemon sending STOP first, instead of running on unsupervised. Already orphaned at start:
/// stop at once. Started by hand, a process is left alone (a shell's `setsid` or `nohup` would
/// otherwise stop it).
fn stop_with_parent() {
    if std::env::var_os(STOP_WITH_PARENT_ENV).is_none() {
        return;
    }
    // SAFETY: plain prctl and getppid.
    unsafe {
        let parent = libc::getppid();
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM as libc::c_ulong);
        if libc::getppid() != parent {
            libc::raise(libc::SIGTERM);
        }
    }
}

/// Timer slack of 1 ns for this process: by default Linux may delay a timed wake-up by up to
/// 50 us to batch timers, which the 330 Hz and 1 kHz deadlines would see as jitter.
fn precise_timers() {
    // SAFETY: plain prctl on the calling thread (inherited by threads it creates later).
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
}

/// What a process asked of the scheduler and what it got, as written to the run directory
/// (`realtime-<process>.json`) and logged.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RealtimeReport {
    pub applied: Vec<String>,
    pub refused: Vec<String>,
}

impl RealtimeReport {
    fn json(&self) -> String {
        let list = |v: &[String]| v.iter().map(|s| format!("{s:?}")).collect::<Vec<_>>().join(", ");
        format!("{{ \"applied\": [{}], \"refused\": [{}] }}\n", list(&self.applied), list(&self.refused))
    }
}

/// Applies real-time settings to the calling thread (SCHED_FIFO priority, 0: none; CPU
/// affinity, empty: none) and `mlockall` to the process. Threads the caller creates afterwards
/// inherit the policy, so helper threads call [`normal_scheduling`] first. Each setting that is
/// refused (not permitted, no such CPU) is logged and reported, not fatal: the system runs
/// without it. With `run_dir`, the report goes to `realtime-<process>.json` there.
pub fn apply_realtime(
    process: &str,
    sched_fifo_priority: u8,
    cpus: &[usize],
    lock_memory: bool,
    run_dir: Option<&std::path::Path>,
) -> RealtimeReport {
    let mut r = RealtimeReport::default();
    if !cpus.is_empty() {
        // SAFETY: cpu_set_t is plain data, initialised by CPU_ZERO/CPU_SET before use; the
        // scenario keeps CPU numbers below CPU_SETSIZE.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_ZERO(&mut set);
            for &c in cpus {
                libc::CPU_SET(c, &mut set);
            }
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        match rc {
            0 => r.applied.push(format!("cpu_affinity {cpus:?}")),
            _ => r.refused.push(format!("cpu_affinity {cpus:?}: {}", std::io::Error::last_os_error())),
        }
    }
    if sched_fifo_priority > 0 {
        let param = libc::sched_param { sched_priority: sched_fifo_priority as i32 };
        // SAFETY: valid pointer to an initialised sched_param; pid 0 is the calling thread.
        match unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } {
            0 => r.applied.push(format!("SCHED_FIFO {sched_fifo_priority}")),
            _ => r.refused.push(format!(
                "SCHED_FIFO {sched_fifo_priority}: {} (needs root, CAP_SYS_NICE or an rtprio limit)",
                std::io::Error::last_os_error()
            )),
        }
    }
    if lock_memory {
        // SAFETY: plain syscall.
        match unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } {
            0 => r.applied.push("mlockall".into()),
            _ => r.refused.push(format!(
                "mlockall: {} (needs root, CAP_IPC_LOCK or a memlock limit)",
                std::io::Error::last_os_error()
            )),
        }
    }
    for refused in &r.refused {
        tracing::warn!("real-time setting not applied: {refused}");
    }
    tracing::info!(applied = ?r.applied, "real-time profile");
    if let Some(dir) = run_dir {
        let path = dir.join(format!("realtime-{process}.json"));
        if let Err(e) = std::fs::write(&path, r.json()) {
            tracing::warn!("writing {}: {e}", path.display());
        }
    }
    r
}

/// Puts the calling thread back on the normal scheduler: a helper thread (telemetry) of a
/// process whose real-time thread runs SCHED_FIFO must not compete with it.
pub fn normal_scheduling() {
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: valid pointer; pid 0 is the calling thread. Failing leaves the inherited policy.
    unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) };
}
