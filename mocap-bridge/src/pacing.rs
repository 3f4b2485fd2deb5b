//! The pacing of a source that is asked for poses (the simulated one, and the simulated VRPN
//! server): frame `n` is captured at `start + n / rate` (absolute instants: no drift) and handed
//! on `latency` later. It says when the next frame is due and, woken at some instant, which
//! frame to take then; its shell does the waiting.

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use serde::Serialize;

use ipc_types::latency::{Latency, LatencySummary};

pub struct Pacing {
    pub rate_hz: f64,
    pub latency_ns: u64,
    /// Busy-wait this long before each deadline instead of sleeping through it (the shell's).
    pub spin_ns: u64,
}

impl Pacing {
    /// The simulated source's pacing: the control rate, the simulated latency.
    pub fn of(s: &scenario::Scenario) -> Self {
        Self {
            rate_hz: s.timing.control_rate_hz,
            latency_ns: (s.mocap.latency_ms * 1e6).round() as u64,
            spin_ns: (s.mocap.spin_before_due_us * 1e3) as u64,
        }
    }

    pub fn frame_ns(&self) -> u64 {
        (1e9 / self.rate_hz) as u64
    }

    /// Capture instant of frame `n` after `start`: computed from `n`, never accumulated, so the
    /// stream does not drift even though 1/330 s is not a whole number of nanoseconds.
    pub fn capture_ns(&self, start: u64, n: u64) -> u64 {
        start + (n as f64 * 1e9 / self.rate_hz).round() as u64
    }
}

/// The pacing's record.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct PacingSummary {
    /// Frames skipped because the bridge woke more than a frame late (e.g. it was stopped).
    pub frames_skipped_late: u64,
    /// How late frames were taken against their deadline.
    pub lateness: LatencySummary,
    /// The wake-ups that skipped frames, to be set against the machine's stalls (the first
    /// [`LATE_WAKEUPS_KEPT`]; the count above has them all).
    pub late_wakeups: Vec<LateWakeup>,
}

/// A wake-up more than a frame late: frames were skipped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LateWakeup {
    pub due_ns: u64,
    pub woke_ns: u64,
    pub frames_skipped: u64,
}

/// How many late wake-ups a summary keeps (preallocated: the loop never allocates).
pub const LATE_WAKEUPS_KEPT: usize = 10_000;

/// Frame after frame on the pacing's instants.
pub struct Pacer {
    pacing: Pacing,
    start_ns: u64,
    frame: u64,
    frames_skipped_late: u64,
    late_wakeups: Vec<LateWakeup>,
    lateness: Latency,
}

impl Pacer {
    /// Frame 0 is captured at `start_ns`.
    pub fn new(pacing: Pacing, start_ns: u64) -> Self {
        Self {
            pacing,
            start_ns,
            frame: 0,
            frames_skipped_late: 0,
            late_wakeups: Vec::with_capacity(LATE_WAKEUPS_KEPT),
            lateness: Latency::default(),
        }
    }

    pub fn pacing(&self) -> &Pacing {
        &self.pacing
    }

    /// Frame 0's capture instant.
    pub fn start_ns(&self) -> u64 {
        self.start_ns
    }

    /// When the next frame is due.
    pub fn next_due_ns(&self) -> u64 {
        self.pacing.capture_ns(self.start_ns, self.frame) + self.pacing.latency_ns
    }

    /// The frame to take at `now_ns`, as its number and capture instant: none before it is due.
    /// Woken more than a frame late, the frames missed are skipped (never captured in time) and
    /// counted, and the frame due now is taken.
    pub fn take(&mut self, now_ns: u64) -> Option<(u64, u64)> {
        let frame_ns = self.pacing.frame_ns();
        let due = self.next_due_ns();
        if now_ns < due {
            return None;
        }
        if now_ns > due + frame_ns {
            let behind = (now_ns - due) / frame_ns;
            self.frames_skipped_late += behind;
            if self.late_wakeups.len() < LATE_WAKEUPS_KEPT {
                self.late_wakeups.push(LateWakeup { due_ns: due, woke_ns: now_ns, frames_skipped: behind });
            }
            self.frame += behind;
        }
        let capture = self.pacing.capture_ns(self.start_ns, self.frame);
        self.lateness.record_ns(now_ns.saturating_sub(capture + self.pacing.latency_ns));
        let frame = self.frame;
        self.frame += 1;
        Some((frame, capture))
    }

    pub fn summary(&self) -> PacingSummary {
        PacingSummary {
            frames_skipped_late: self.frames_skipped_late,
            lateness: self.lateness.summary(),
            late_wakeups: self.late_wakeups.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pacer() -> Pacer {
        Pacer::new(Pacing { rate_hz: 330.0, latency_ns: 1000, spin_ns: 0 }, 1_000_000_000)
    }

    #[test]
    fn frames_are_due_on_absolute_instants_plus_the_latency() {
        let mut p = pacer();
        assert_eq!(p.next_due_ns(), 1_000_001_000);
        assert_eq!(p.take(1_000_000_999), None);
        assert_eq!(p.take(1_000_001_000), Some((0, 1_000_000_000)));
        // Frame 330 is captured exactly a second after frame 0: no drift.
        for n in 1..330 {
            let due = p.next_due_ns();
            assert_eq!(p.take(due).map(|(f, _)| f), Some(n));
        }
        assert_eq!(p.next_due_ns(), 2_000_001_000);
        assert_eq!(p.summary().frames_skipped_late, 0);
    }

    #[test]
    fn a_late_wake_up_skips_the_frames_it_missed_and_takes_the_one_due() {
        let mut p = pacer();
        p.take(p.next_due_ns());
        let due = p.next_due_ns();
        let frame_ns = p.pacing().frame_ns();
        // A frame late to the nanosecond: still taken.
        assert_eq!(p.take(due + frame_ns).map(|(f, _)| f), Some(1));
        // 100 ms late: the frames in between are skipped, the one due now is taken.
        let due = p.next_due_ns();
        let (frame, capture) = p.take(due + 100_000_000).unwrap();
        assert_eq!(frame, 2 + 100_000_000 / frame_ns);
        assert!(capture + 1000 <= due + 100_000_000 && due + 100_000_000 - (capture + 1000) <= frame_ns + 1);
        let s = p.summary();
        assert_eq!(s.frames_skipped_late, 100_000_000 / frame_ns);
        assert_eq!(s.late_wakeups.len(), 1);
    }
}
