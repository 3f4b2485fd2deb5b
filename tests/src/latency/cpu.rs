//! CPU time of a process from `/proc/<pid>/stat`.

/// User plus system time of `pid` in seconds.
pub fn cpu_seconds(pid: u32) -> Option<f64> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // The command name (field 2) may hold spaces; fields after its closing parenthesis are plain.
    let rest = &stat[stat.rfind(')')? + 2..];
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // utime and stime are fields 14 and 15 of the whole line, 12 and 13 after the name.
    let ticks: f64 = fields.get(11)?.parse::<f64>().ok()? + fields.get(12)?.parse::<f64>().ok()?;
    // SAFETY: sysconf has no preconditions.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
    Some(ticks / hz)
}

/// Samples several processes at the start and the end of a window.
pub struct CpuWindow {
    start: Vec<(String, u32, f64)>,
    started: std::time::Instant,
}

impl CpuWindow {
    pub fn start(processes: &[(String, u32)]) -> Self {
        let start = processes.iter().map(|(n, p)| (n.clone(), *p, cpu_seconds(*p).unwrap_or(0.0))).collect();
        Self { start, started: std::time::Instant::now() }
    }

    /// % of one core per process since `start`.
    pub fn finish(&self) -> Vec<(String, f64)> {
        let wall = self.started.elapsed().as_secs_f64();
        self.start
            .iter()
            .map(|(n, p, s0)| (n.clone(), cpu_seconds(*p).map_or(f64::NAN, |s1| 100.0 * (s1 - s0) / wall)))
            .collect()
    }
}
