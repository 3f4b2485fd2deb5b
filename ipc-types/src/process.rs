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
        Self { shutdown: shutdown_flag(), _log: log }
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

/// Timer slack of 1 ns for this process: by default Linux may delay a timed wake-up by up to
/// 50 us to batch timers, which the 330 Hz and 1 kHz deadlines would see as jitter.
fn precise_timers() {
    // SAFETY: plain prctl on the calling thread (inherited by threads it creates later).
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong) };
}

/// Optional real-time settings: SCHED_FIFO priority (0: off), CPU affinity (empty: off),
/// mlockall. Each that is refused (not permitted, no such CPU) is reported and skipped, not
/// fatal: the system runs without it.
pub fn apply_realtime(sched_fifo_priority: u8, cpus: &[usize], lock_memory: bool) -> Vec<String> {
    let mut refused = Vec::new();
    if !cpus.is_empty() {
        // SAFETY: cpu_set_t is plain data, initialised by CPU_ZERO/CPU_SET before use.
        let rc = unsafe {
            let mut set: libc::cpu_set_t = std::mem::zeroed();
            libc::CPU_ZERO(&mut set);
            for &c in cpus {
                libc::CPU_SET(c, &mut set);
            }
            libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set)
        };
        if rc != 0 {
            refused.push(format!("cpu_affinity {cpus:?}: {}", std::io::Error::last_os_error()));
        }
    }
    if sched_fifo_priority > 0 {
        let param = libc::sched_param { sched_priority: sched_fifo_priority as i32 };
        // SAFETY: valid pointer to an initialised sched_param.
        if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } != 0 {
            refused.push(format!(
                "sched_fifo_priority {sched_fifo_priority}: {} (needs CAP_SYS_NICE or an rtprio limit)",
                std::io::Error::last_os_error()
            ));
        }
    }
    // SAFETY: plain syscall.
    if lock_memory && unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        refused.push(format!(
            "mlockall: {} (needs CAP_IPC_LOCK or a memlock limit)",
            std::io::Error::last_os_error()
        ));
    }
    refused
}
