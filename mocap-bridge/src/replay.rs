//! The replay source: a recorded pose file played back at its recorded timing (or faster or
//! slower), once or over and over, with the live sources' semantics: each pose goes through the
//! frame conventions and the outlet, each playback is a stream of its own.
//!
//! The file: CSV with the header `time,frame,x,y,z,qx,qy,qz,qw` (`[mocap.replay]`). It is read
//! and checked whole before the first pose goes out; an error names the file and the line.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};

use ipc_types::clock::{monotonic_ns, sleep_until_ns};
use ipc_types::messages::{MocapPose, quality};
use ipc_types::services::Sender;
use serde::{Deserialize, Serialize};

use crate::bridge::{end_stream, new_stream_id, send_pending};
use crate::frame::to_scenario;
use crate::outlet::Outlet;
use crate::source::RawPose;
use ipc_types::latency::{Latency, LatencySummary};

pub const COLUMNS: [&str; 9] = ["time", "frame", "x", "y", "z", "qx", "qy", "qz", "qw"];
/// Stream ids kept in the summary.
const STREAMS_KEPT: usize = 1000;
/// The longest sleep between checks of `shutdown` (a recording may pause for minutes).
const CHECK_NS: u64 = 50_000_000;

/// One recorded pose.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
pub struct Record {
    /// [s], increasing.
    pub time: f64,
    pub frame: u64,
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub qx: f64,
    pub qy: f64,
    pub qz: f64,
    pub qw: f64,
}

/// Reads and checks a pose file: the header, every value a number, times and frames increasing.
pub fn load(path: &Path) -> anyhow::Result<Vec<Record>> {
    let at = |line: u64| format!("{} line {line}", path.display());
    let mut r = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_path(path)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let header: Vec<String> = r.headers()?.iter().map(str::to_owned).collect();
    anyhow::ensure!(
        header == COLUMNS,
        "{}: the header must be {}, got {}",
        at(1),
        COLUMNS.join(","),
        header.join(",")
    );
    let mut out: Vec<Record> = Vec::new();
    for row in r.deserialize() {
        let line = out.len() as u64 + 2;
        let rec: Record = row.map_err(|e| anyhow::anyhow!("{}: {e}", at(line)))?;
        let values = [rec.time, rec.x, rec.y, rec.z, rec.qx, rec.qy, rec.qz, rec.qw];
        anyhow::ensure!(values.iter().all(|v| v.is_finite()), "{}: a value is not finite", at(line));
        if let Some(last) = out.last() {
            anyhow::ensure!(
                rec.time > last.time,
                "{}: time {} does not increase (last {})",
                at(line),
                rec.time,
                last.time
            );
            anyhow::ensure!(
                rec.frame > last.frame,
                "{}: frame {} does not increase (last {})",
                at(line),
                rec.frame,
                last.frame
            );
        }
        out.push(rec);
    }
    anyhow::ensure!(!out.is_empty(), "{}: no poses", path.display());
    Ok(out)
}

/// The replay's record, written to `mocap.json`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct ReplaySummary {
    pub file: String,
    pub records: usize,
    /// Playbacks started (each a stream).
    pub plays: u64,
    /// The first playbacks' stream ids.
    pub stream_ids: Vec<u64>,
    pub frames_published: u64,
    /// Records that give no pose (published as not tracked).
    pub frames_untracked: u64,
    /// How late each pose went out against its scheduled instant.
    pub lateness: LatencySummary,
}

/// Plays `records` until the end (or forever with `repeat`) or `shutdown`.
pub fn run(
    records: &[Record],
    config: &scenario::Mocap,
    outlet: &mut Outlet,
    poses: &Sender<MocapPose>,
    shutdown: &AtomicBool,
) -> anyhow::Result<ReplaySummary> {
    let r = &config.replay;
    let mut summary =
        ReplaySummary { file: r.file.display().to_string(), records: records.len(), ..Default::default() };
    let mut lateness = Latency::default();
    'plays: while !shutdown.load(Ordering::Relaxed) {
        if summary.plays > 0 {
            // Ended cleanly, and a new stream: a replay starting over.
            end_stream(outlet, poses);
            outlet.new_stream(new_stream_id());
        }
        summary.plays += 1;
        if summary.stream_ids.len() < STREAMS_KEPT {
            summary.stream_ids.push(outlet.stream_id());
        }
        let start = monotonic_ns() + CHECK_NS;
        let t0 = records[0].time;
        for rec in records {
            let due = start + ((rec.time - t0) / r.rate * 1e9).round() as u64;
            while monotonic_ns() < due {
                if shutdown.load(Ordering::Relaxed) {
                    break 'plays;
                }
                sleep_until_ns(due.min(monotonic_ns() + CHECK_NS));
            }
            lateness.record_ns(monotonic_ns() - due);
            let (pose, q) =
                match to_scenario(&config.frame, [rec.x, rec.y, rec.z], [rec.qx, rec.qy, rec.qz, rec.qw]) {
                    Ok(p) => (p, quality::VALID),
                    Err(_) => {
                        summary.frames_untracked += 1;
                        (RawPose { x: 0.0, y: 0.0, z: 0.0, yaw: 0.0 }, 0)
                    }
                };
            outlet.publish(rec.frame, due, pose, q, monotonic_ns());
            send_pending(outlet, poses)?;
        }
        if !r.repeat {
            break;
        }
    }
    end_stream(outlet, poses);
    summary.frames_published = outlet.published;
    summary.lateness = lateness.summary();
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file(text: &str) -> tempfile_path::Path {
        tempfile_path::Path::with(text)
    }

    /// A file in the temporary directory, removed when dropped.
    mod tempfile_path {
        pub struct Path(pub std::path::PathBuf);
        impl Path {
            pub fn with(text: &str) -> Self {
                static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
                let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let p = std::env::temp_dir().join(format!("replay-test-{}-{n}.csv", std::process::id()));
                std::fs::write(&p, text).unwrap();
                Self(p)
            }
        }
        impl Drop for Path {
            fn drop(&mut self) {
                let _ = std::fs::remove_file(&self.0);
            }
        }
    }

    const HEADER: &str = "time,frame,x,y,z,qx,qy,qz,qw\n";

    #[test]
    fn a_good_file_loads() {
        let f = file(&format!("{HEADER}0.0,10,1,2,0,0,0,0,1\n0.003, 11, 1.001, 2, 0, 0, 0, 0, 1\n"));
        let r = load(&f.0).unwrap();
        assert_eq!(r.len(), 2);
        assert_eq!((r[1].frame, r[1].x), (11, 1.001));
    }

    #[test]
    fn bad_files_name_the_line() {
        for (text, want) in [
            ("time,frame,x,y\n0,1,2,3\n", "line 1: the header must be"),
            (
                &format!("{HEADER}0,1,1,2,0,0,0,0,1\n0,2,1,2,0,0,0,0,1\n") as &str,
                "line 3: time 0 does not increase",
            ),
            (&format!("{HEADER}0,1,1,2,0,0,0,0,1\n1,1,1,2,0,0,0,0,1\n"), "line 3: frame 1 does not increase"),
            (&format!("{HEADER}0,1,abc,2,0,0,0,0,1\n"), "line 2"),
            (&format!("{HEADER}0,1,NaN,2,0,0,0,0,1\n"), "line 2: a value is not finite"),
            (HEADER, "no poses"),
        ] {
            let f = file(text);
            let e = load(&f.0).unwrap_err().to_string();
            assert!(e.contains(want) && e.contains(&f.0.display().to_string()), "{e}");
        }
    }
}
