//! The telemetry thread: everything the real-time loop must not do itself. It logs transitions
//! and rejections, writes the run directory's files ([`RunFiles`]: every command to
//! `commands.csv`, the missed deadlines, the rejected poses, the journal of the core's inputs),
//! and publishes the status message with the loop's counters and compute-time percentiles.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam_channel::{Receiver, RecvTimeoutError};
use ipc_types::clock::monotonic_ns;
use ipc_types::messages::{CommandMode, DaemonStatus, Message, StopReason, TorqueCommand};
use ipc_types::nodes;
use ipc_types::services::Ipc;

use crate::events::{Snapshot, Telemetry};

/// Every published command, one row each.
pub const COMMANDS_FILE: &str = "commands.csv";
/// Header of [`COMMANDS_FILE`].
pub const CSV_HEADER: &str = "publish_time_ns,seq,mode,stop_reason,region,pose_frame,pose_capture_time_ns,\
pose_publish_time_ns,pose_receive_time_ns,compute_ns,tau_l,tau_r,h,V";

/// `deadline_misses.csv`: every missed pose deadline, to be set against the machine's stalls.
pub const MISSES_FILE: &str = "deadline_misses.csv";
const MISSES_HEADER: &str = "since_ns,detected_ns,periods";

/// One row of [`MISSES_FILE`]: no pose was accepted from `since_ns` to `detected_ns`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MissWindow {
    pub since_ns: u64,
    pub detected_ns: u64,
    pub periods: u64,
}

/// `rejections.csv`: every rejected pose, to be set against the machine's stalls.
pub const REJECTIONS_FILE: &str = "rejections.csv";
const REJECTIONS_HEADER: &str = "frame,reason,capture_ns,at_ns";

/// One row of [`REJECTIONS_FILE`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rejection {
    pub frame: u64,
    pub reason: String,
    pub capture_ns: u64,
    pub at_ns: u64,
}

/// The rows of a CSV file the telemetry thread wrote in `run_dir` (none if it wrote no file),
/// each split into its fields.
fn read_rows(run_dir: &std::path::Path, file: &str, fields: usize) -> anyhow::Result<Vec<Vec<String>>> {
    let path = run_dir.join(file);
    let Ok(text) = std::fs::read_to_string(&path) else { return Ok(Vec::new()) };
    let mut out = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<String> = line.split(',').map(String::from).collect();
        anyhow::ensure!(f.len() == fields, "{}: line {}: expected {fields} fields", path.display(), i + 1);
        out.push(f);
    }
    Ok(out)
}

fn number(f: &str) -> anyhow::Result<u64> {
    f.parse().map_err(|e| anyhow::anyhow!("`{f}`: {e}"))
}

/// The missed deadlines a daemon recorded in `run_dir`.
pub fn read_misses(run_dir: &std::path::Path) -> anyhow::Result<Vec<MissWindow>> {
    read_rows(run_dir, MISSES_FILE, 3)?
        .iter()
        .map(|f| {
            Ok(MissWindow { since_ns: number(&f[0])?, detected_ns: number(&f[1])?, periods: number(&f[2])? })
        })
        .collect()
}

/// The rejected poses a daemon recorded in `run_dir`.
pub fn read_rejections(run_dir: &std::path::Path) -> anyhow::Result<Vec<Rejection>> {
    read_rows(run_dir, REJECTIONS_FILE, 4)?
        .iter()
        .map(|f| {
            Ok(Rejection {
                frame: number(&f[0])?,
                reason: f[1].clone(),
                capture_ns: number(&f[2])?,
                at_ns: number(&f[3])?,
            })
        })
        .collect()
}

/// A CSV file in `dir` with its header line written.
fn csv_file(dir: &Path, file: &str, header: &str) -> std::io::Result<BufWriter<File>> {
    let mut w = BufWriter::new(File::create(dir.join(file))?);
    writeln!(w, "{header}")?;
    Ok(w)
}

/// The daemon's files in a run directory, written from what its core says: `commands.csv`,
/// [`MISSES_FILE`], [`REJECTIONS_FILE`] and the journal ([`crate::journal::FILE`]). The real
/// process's telemetry thread and the simulation write them alike.
pub struct RunFiles {
    commands: BufWriter<File>,
    misses: BufWriter<File>,
    rejections: BufWriter<File>,
    journal: Option<BufWriter<File>>,
}

impl RunFiles {
    /// The files in `dir`; the journal only `with_journal` (a real process's: a simulation
    /// gives its core nothing a replay would need).
    pub fn create(dir: &Path, with_journal: bool) -> std::io::Result<Self> {
        let journal = with_journal.then(|| File::create(dir.join(crate::journal::FILE)).map(BufWriter::new));
        Ok(Self {
            commands: csv_file(dir, COMMANDS_FILE, CSV_HEADER)?,
            misses: csv_file(dir, MISSES_FILE, MISSES_HEADER)?,
            rejections: csv_file(dir, REJECTIONS_FILE, REJECTIONS_HEADER)?,
            journal: journal.transpose()?,
        })
    }

    /// Writes what `e` adds to the files, if anything.
    pub fn record(&mut self, e: &Telemetry) -> std::io::Result<()> {
        match *e {
            Telemetry::Command(c) => write_row(&mut self.commands, &c),
            Telemetry::Rejected { frame, reason, capture_ns, at_ns } => {
                writeln!(self.rejections, "{frame},{},{capture_ns},{at_ns}", reason.name())
            }
            Telemetry::DeadlineMiss { since_ns, detected_ns, periods } => {
                writeln!(self.misses, "{since_ns},{detected_ns},{periods}")
            }
            Telemetry::Input(input) => match self.journal.as_mut() {
                Some(j) => crate::journal::write(j, &input),
                None => Ok(()),
            },
            Telemetry::FeedbackRejected { .. }
            | Telemetry::Transition { .. }
            | Telemetry::BodiesRefused { .. }
            | Telemetry::BodyBreach { .. }
            | Telemetry::Snapshot(_) => Ok(()),
        }
    }

    /// Writes out what is buffered (a process killed later loses only what came after).
    pub fn flush(&mut self) -> std::io::Result<()> {
        for w in [&mut self.commands, &mut self.misses, &mut self.rejections]
            .into_iter()
            .chain(self.journal.as_mut())
        {
            w.flush()?;
        }
        Ok(())
    }

    pub fn finish(self) -> std::io::Result<()> {
        for mut w in [self.commands, self.misses, self.rejections].into_iter().chain(self.journal) {
            w.flush()?;
        }
        Ok(())
    }
}

fn mode_name(m: u8) -> &'static str {
    CommandMode::from_u8(m).map_or("?", CommandMode::name)
}

/// Runs until the channel is closed (the loop ended); returns how many status messages it sent.
pub fn spawn(
    rx: Receiver<Telemetry>,
    run_dir: Option<PathBuf>,
    status_period: Duration,
) -> std::io::Result<JoinHandle<anyhow::Result<u64>>> {
    std::thread::Builder::new().name("telemetry".into()).spawn(move || run(rx, run_dir, status_period))
}

fn run(rx: Receiver<Telemetry>, run_dir: Option<PathBuf>, status_period: Duration) -> anyhow::Result<u64> {
    ipc_types::process::normal_scheduling();
    // Ports cannot move between threads: this thread has its own node for the status.
    let ipc = Ipc::new(nodes::DAEMON_TELEMETRY)?;
    let status = ipc.sender::<DaemonStatus>()?;
    let mut files = run_dir.as_deref().map(|d| RunFiles::create(d, true)).transpose()?;
    let mut compute_ns: Vec<u64> = Vec::with_capacity(4096);
    let mut seq = 0;
    let mut unpaired_logged = 0;
    loop {
        let e = match rx.recv_timeout(status_period) {
            Ok(e) => e,
            Err(RecvTimeoutError::Timeout) => continue,
            Err(RecvTimeoutError::Disconnected) => break,
        };
        if let Some(f) = files.as_mut() {
            f.record(&e)?;
        }
        match e {
            Telemetry::Command(c) => compute_ns.push(c.compute_ns),
            Telemetry::Rejected { frame, reason, at_ns, .. } => {
                tracing::warn!(frame, reason = reason.name(), at_ns, "pose rejected");
            }
            Telemetry::FeedbackRejected { seq, why, at_ns } => {
                tracing::warn!(seq, why, at_ns, "wheel feedback rejected");
            }
            Telemetry::BodiesRefused { frame, body_id: None, why, at_ns, .. } => {
                tracing::warn!(frame, why, at_ns, "bodies frame refused");
            }
            Telemetry::BodiesRefused { frame, body_id: Some(first), why, count, at_ns } => {
                tracing::warn!(frame, count, first, why, at_ns, "body measurements refused");
            }
            Telemetry::BodyBreach { body_id, excess_m, count, at_ns } => {
                tracing::warn!(
                    count,
                    body_id,
                    excess_m,
                    at_ns,
                    "bodies moved faster than their class allows: braking"
                );
            }
            Telemetry::Transition { from, to, reason, at_ns } => {
                tracing::info!(
                    from = mode_name(from as u8),
                    to = mode_name(to as u8),
                    reason = reason.name(),
                    at_ns,
                    "mode"
                );
            }
            Telemetry::DeadlineMiss { since_ns, detected_ns, periods } => {
                tracing::warn!(
                    silent_ms = (detected_ns - since_ns) as f64 * 1e-6,
                    periods,
                    "pose deadline missed"
                );
            }
            Telemetry::Snapshot(s) => {
                // At the status rate: a daemon killed loses at most a status period of its files.
                if let Some(f) = files.as_mut() {
                    f.flush()?;
                }
                let unpaired = s.poses_from_unpaired + s.feedback_from_unpaired + s.bodies_from_unpaired;
                if unpaired > unpaired_logged {
                    tracing::warn!(
                        poses = s.poses_from_unpaired,
                        feedback = s.feedback_from_unpaired,
                        bodies = s.bodies_from_unpaired,
                        "samples from a publisher that is not this run's bridge or plant refused"
                    );
                    unpaired_logged = unpaired;
                }
                seq += 1;
                status.send(&status_message(&s, seq, &mut compute_ns, monotonic_ns()))?;
            }
            Telemetry::Input(_) => {}
        }
    }
    if let Some(f) = files {
        f.finish()?;
    }
    Ok(seq)
}

fn write_row(w: &mut impl Write, c: &TorqueCommand) -> std::io::Result<()> {
    let reason = StopReason::from_u8(c.stop_reason).map_or("?", StopReason::name);
    writeln!(
        w,
        "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
        c.publish_time_ns,
        c.seq,
        mode_name(c.mode),
        reason,
        c.region,
        c.pose_frame,
        c.pose_capture_time_ns,
        c.pose_publish_time_ns,
        c.pose_receive_time_ns,
        c.compute_ns,
        c.tau_l,
        c.tau_r,
        c.h,
        c.v_lyap
    )
}

/// The status message number `seq`, sent at `time_ns`; compute-time percentiles over the
/// commands since the last status (`compute_ns`, emptied).
pub fn status_message(s: &Snapshot, seq: u64, compute_ns: &mut Vec<u64>, time_ns: u64) -> DaemonStatus {
    compute_ns.sort_unstable();
    let pct =
        |p: f64| compute_ns.get(((compute_ns.len() as f64 - 1.0) * p).round() as usize).copied().unwrap_or(0);
    let msg = DaemonStatus {
        layout_version: DaemonStatus::LAYOUT_VERSION,
        mode: s.mode,
        stop_reason: s.stop_reason,
        seq,
        time_ns,
        poses_accepted: s.counters.poses_accepted,
        poses_rejected: s.counters.poses_rejected,
        rejected_by_reason: s.counters.rejected_by_reason,
        deadline_misses: s.counters.deadline_misses,
        overruns: s.counters.overruns,
        stop_events: s.counters.stop_events,
        commands_published: s.commands_published,
        telemetry_dropped: s.telemetry_dropped,
        compute_p50_ns: pct(0.5),
        compute_p99_ns: pct(0.99),
        compute_max_ns: compute_ns.last().copied().unwrap_or(0),
        bodies_accepted: s.bodies.bodies_accepted,
        bodies_refused: s.bodies.bodies_refused,
        body_breaches: s.bodies.body_breaches,
        bodies_lost: s.bodies.bodies_lost,
        bodies_left: s.bodies.bodies_left,
        bodies_appeared_close: s.bodies.bodies_appeared_close,
        ..Default::default()
    };
    compute_ns.clear();
    msg
}
