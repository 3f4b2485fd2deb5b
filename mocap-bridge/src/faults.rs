//! Fault injection into the pose stream, from the scenario's `[[faults]]` schedule. Without a
//! schedule every frame passes through untouched.

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use ipc_types::messages::{MocapPose, quality};
use scenario::{Fault, FaultKind};

/// A frame a fault touched: what the test harness checks commands against.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Record {
    pub frame: u64,
    pub kind: FaultKind,
    /// The capture time as published (shifted by `future`/`backwards`).
    pub capture_ns: u64,
    /// The frame's own capture time, on the stream's schedule.
    pub scheduled_ns: u64,
    /// False when the fault withheld the frame.
    pub published: bool,
}

/// Applies the pose faults of a schedule to the outgoing frames.
pub struct Injector {
    /// `(start, end, fault)` in ns after the stream's start, and whether a frame fell in it yet.
    windows: Vec<(u64, u64, Fault)>,
    started: Vec<bool>,
    start_ns: u64,
    /// The last frame that left untouched.
    last_clean: Option<MocapPose>,
    /// Frames held back (burst, reorder).
    held: Vec<MocapPose>,
    /// First frame number of a reset, from which numbering restarts at 0 for good.
    reset_from: Option<u64>,
    out: Vec<MocapPose>,
    log: Vec<Record>,
}

impl Injector {
    /// The schedule's windows as absolute `CLOCK_MONOTONIC` times, for the run's report: a test
    /// tells from them which frames the fault was meant to touch.
    pub fn windows_ns(&self) -> Vec<(u64, u64)> {
        self.windows.iter().map(|(a, b, _)| (self.start_ns + a, self.start_ns + b)).collect()
    }

    pub fn new(faults: &[Fault], start_ns: u64) -> Self {
        // A delay lasts as long as the frame is held back.
        let windows: Vec<_> = faults
            .iter()
            .filter(|f| f.kind.site() == scenario::FaultSite::MocapBridge)
            .flat_map(|f| {
                f.windows().map(move |(a, b)| {
                    (a, if f.kind == FaultKind::Delay { a + (f.offset_ms * 1e6) as u64 } else { b }, *f)
                })
            })
            .collect();
        // Buffers sized once, so applying faults does not allocate; without faults, nothing
        // is held or logged and one outgoing frame is all there is.
        let scheduled = !windows.is_empty();
        let room = |n: usize| if scheduled { n } else { 0 };
        Self {
            started: vec![false; windows.len()],
            windows,
            start_ns,
            last_clean: None,
            held: Vec::with_capacity(room(1024)),
            reset_from: None,
            out: Vec::with_capacity(room(1024).max(1)),
            log: Vec::with_capacity(room(1 << 16)),
        }
    }

    pub fn log(&self) -> &[Record] {
        &self.log
    }

    /// The frames to publish for `pose` (none, itself, a substitute, or held frames released),
    /// and the earliest time to publish them.
    pub fn apply(&mut self, pose: MocapPose) -> (&[MocapPose], u64) {
        self.out.clear();
        let rel = pose.capture_time_ns.saturating_sub(self.start_ns);
        let active = self.windows.iter().position(|(a, b, _)| rel >= *a && rel < *b);
        let first_in_window = active.is_some_and(|i| !std::mem::replace(&mut self.started[i], true));
        let mut not_before = 0;
        let mut p = pose;
        if let Some(from) = self.reset_from {
            p.frame = p.frame.saturating_sub(from);
        }
        match active.map(|i| self.windows[i].2) {
            None => {
                // Frames held in a window that has ended go out first, in order.
                self.out.append(&mut self.held);
                if self.reset_from.is_some() {
                    self.record(&p, pose.capture_time_ns, FaultKind::ResetFrames, true);
                } else {
                    self.last_clean = Some(pose);
                }
                self.out.push(p);
            }
            Some(f) => {
                let published = match f.kind {
                    FaultKind::Dropout => false,
                    FaultKind::Freeze => {
                        p = self.last_clean.unwrap_or(pose);
                        true
                    }
                    FaultKind::Future => {
                        p.capture_time_ns += (f.offset_ms * 1e6) as u64;
                        true
                    }
                    FaultKind::Backwards => {
                        // Before the last clean frame: time goes back, every frame of the window.
                        let reference = self.last_clean.map_or(pose.capture_time_ns, |c| c.capture_time_ns);
                        p.capture_time_ns = reference.saturating_sub((f.offset_ms * 1e6) as u64);
                        true
                    }
                    FaultKind::RepeatFrame => {
                        p.frame = self.last_clean.map_or(p.frame, |c| c.frame);
                        true
                    }
                    FaultKind::Reorder => {
                        if self.held.is_empty() {
                            self.held.push(p);
                        } else {
                            self.out.push(p);
                            self.out.append(&mut self.held);
                        }
                        self.record(&p, pose.capture_time_ns, f.kind, true);
                        return (&self.out, 0);
                    }
                    FaultKind::ResetFrames => {
                        let from = *self.reset_from.get_or_insert(pose.frame);
                        p.frame = pose.frame - from;
                        true
                    }
                    FaultKind::Nan => {
                        p.x = f64::NAN;
                        true
                    }
                    FaultKind::Inf => {
                        p.yaw = f64::INFINITY;
                        true
                    }
                    FaultKind::Jump => {
                        p.x += f.offset_m;
                        true
                    }
                    FaultKind::YawJump => {
                        p.yaw = (p.yaw + f.offset_rad).sin().atan2((p.yaw + f.offset_rad).cos());
                        true
                    }
                    FaultKind::Burst => {
                        self.held.push(p);
                        self.record(&p, pose.capture_time_ns, f.kind, true);
                        return (&self.out, 0);
                    }
                    FaultKind::Delay => {
                        // The first frame of the window goes out late; the others are lost.
                        if first_in_window {
                            not_before = pose.capture_time_ns + (f.offset_ms * 1e6) as u64;
                        }
                        first_in_window
                    }
                    FaultKind::NotTracked => {
                        p.quality &= !quality::VALID;
                        true
                    }
                    FaultKind::FeedbackStop
                    | FaultKind::FeedbackStale
                    | FaultKind::OdriveUnplug
                    | FaultKind::OdriveGarbage
                    | FaultKind::OdriveSlow
                    | FaultKind::OdriveError => {
                        unreachable!("plant faults are filtered out")
                    }
                };
                self.record(&p, pose.capture_time_ns, f.kind, published);
                if published {
                    self.out.push(p);
                }
            }
        }
        (&self.out, not_before)
    }

    fn record(&mut self, p: &MocapPose, scheduled_ns: u64, kind: FaultKind, published: bool) {
        if self.log.len() < self.log.capacity() {
            self.log.push(Record {
                frame: p.frame,
                kind,
                capture_ns: p.capture_time_ns,
                scheduled_ns,
                published,
            });
        }
    }
}
