//! The bodies' last measurements, and what the filter makes of them (`docs/bodies.md`): each
//! body's reachable disc at the robot pose's capture, a body that broke its declared speed, a
//! lost body, one that left the capture volume.
//!
//! Times are the shell's nanoseconds (capture stamps); the tracker reads no clock.

use scenario::{BodyClass, CaptureVolume, MAX_BODIES, Scenario};

use crate::safe::bodies::Reach;

/// How far apart a body's anchors lie at least [ns] (`Track::anchors`).
pub const ANCHOR_NS: u64 = 100_000_000;

/// What became of one measurement of a body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Seen {
    /// Taken: inside the disc its previous measurement allows (or the first).
    Accepted,
    /// Taken, but it lies `excess_m` outside the disc the previous measurement allows: the body
    /// broke its declared speed. The robot brakes.
    Breach { excess_m: f64 },
    /// Refused: a non-finite position, a capture stamp from the future or not after the last.
    Refused(Refusal),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    NotFinite,
    FromTheFuture,
    NotNewer,
    UnknownBody,
}

impl Refusal {
    /// For logs.
    pub fn name(self) -> &'static str {
        match self {
            Refusal::NotFinite => "not finite",
            Refusal::FromTheFuture => "from the future",
            Refusal::NotNewer => "not newer than the last",
            Refusal::UnknownBody => "not a declared body",
        }
    }
}

/// Counts for the status and `summary.json`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct BodyCounts {
    pub accepted: u64,
    pub refused: u64,
    pub breaches: u64,
    /// Times a body went unseen past its class's `lost_after_ms` in the middle of the volume.
    pub lost: u64,
    /// Times a body was lost at the edge of the volume, moving out: it has left.
    pub left: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Track {
    radius: f64,
    speed: f64,
    extra_margin: f64,
    lost_after_ns: u64,
    /// The last accepted measurement: position and capture time.
    last: Option<([f64; 2], u64)>,
    /// Older measurements, `[older, newer]`, at least [`ANCHOR_NS`] apart; the newer is
    /// replaced (and becomes the older) once the last is that much after it. A body a little
    /// faster than declared stays inside the last one's disc within the noise, not inside the
    /// older's.
    anchors: [Option<([f64; 2], u64)>; 2],
    /// How far the body moved between its anchors, over at least [`ANCHOR_NS`]: where it was
    /// heading, well above the noise of one frame.
    step: [f64; 2],
    lost: bool,
    left: bool,
    /// Seen since the last [`Tracker::reaches`], for the first time or after it was lost.
    new: bool,
}

/// Every declared body, in the order of declaration (a body's index is its id here).
#[derive(Debug, Clone)]
pub struct Tracker {
    tracks: [Track; MAX_BODIES],
    n: usize,
    error_m: f64,
    volume: CaptureVolume,
    /// A breach since the last [`Tracker::reaches`].
    breached: bool,
    pub counts: BodyCounts,
}

impl Tracker {
    /// The bodies of `classes`, under `scenario`'s limits (at most [`MAX_BODIES`]: the scenario
    /// refuses more).
    pub fn new(scenario: &Scenario, classes: &[BodyClass]) -> Self {
        let b = &scenario.bodies;
        let unseen = Track {
            radius: 0.0,
            speed: 0.0,
            extra_margin: 0.0,
            lost_after_ns: 0,
            last: None,
            anchors: [None; 2],
            step: [0.0; 2],
            lost: false,
            left: false,
            new: false,
        };
        let mut tracks = [unseen; MAX_BODIES];
        for (t, &class) in tracks.iter_mut().zip(classes) {
            let l = b.limits(class);
            *t = Track {
                radius: l.radius_m,
                speed: l.max_speed_mps,
                extra_margin: l.margin_m - scenario.safe.margin_m,
                lost_after_ns: (l.lost_after_ms * 1e6) as u64,
                ..unseen
            };
        }
        Self {
            tracks,
            n: classes.len().min(MAX_BODIES),
            error_m: b.position_error_m,
            volume: b.volume,
            breached: false,
            counts: BodyCounts::default(),
        }
    }

    /// Every declared body has been seen: until then the robot does not move.
    pub fn all_seen(&self) -> bool {
        self.tracks[..self.n].iter().all(|t| t.last.is_some())
    }

    /// Body `i` measured at `p`, captured at `capture_ns`; `now_ns` is the shell's clock.
    pub fn observe(&mut self, i: usize, p: [f64; 2], capture_ns: u64, now_ns: u64) -> Seen {
        let seen = self.judge(i, p, capture_ns, now_ns);
        match seen {
            Seen::Refused(_) => self.counts.refused += 1,
            Seen::Accepted | Seen::Breach { .. } => {
                self.counts.accepted += 1;
                let t = &mut self.tracks[i];
                t.new |= t.last.is_none() || t.lost || t.left;
                let breach = matches!(seen, Seen::Breach { .. });
                if breach {
                    // The old measurements belong to a speed the body does not keep.
                    t.anchors = [None, Some((p, capture_ns))];
                    t.step = [0.0; 2];
                } else if t.anchors[1].is_none_or(|(_, at)| capture_ns - at >= ANCHOR_NS) {
                    t.anchors = [t.anchors[1], Some((p, capture_ns))];
                    if let Some((q, _)) = t.anchors[0] {
                        t.step = [p[0] - q[0], p[1] - q[1]];
                    }
                }
                (t.last, t.lost, t.left) = (Some((p, capture_ns)), false, false);
                if breach {
                    self.counts.breaches += 1;
                    self.breached = true;
                }
            }
        }
        seen
    }

    fn judge(&self, i: usize, p: [f64; 2], capture_ns: u64, now_ns: u64) -> Seen {
        let Some(t) = self.tracks[..self.n].get(i) else { return Seen::Refused(Refusal::UnknownBody) };
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Seen::Refused(Refusal::NotFinite);
        }
        if capture_ns > now_ns {
            return Seen::Refused(Refusal::FromTheFuture);
        }
        let Some((_, at)) = t.last else { return Seen::Accepted };
        if capture_ns <= at {
            return Seen::Refused(Refusal::NotNewer);
        }
        // Both positions are within the error bound of the truth, which moved at most V dt.
        let excess = |(q, at): ([f64; 2], u64)| {
            (p[0] - q[0]).hypot(p[1] - q[1]) - t.speed * (capture_ns - at) as f64 * 1e-9 - 2.0 * self.error_m
        };
        let older = t.anchors[0].or(t.anchors[1]);
        let excess = t.last.into_iter().chain(older).map(excess).fold(f64::NEG_INFINITY, f64::max);
        if excess > 0.0 { Seen::Breach { excess_m: excess } } else { Seen::Accepted }
    }

    /// The bodies as the filter checks them at `at_ns`, the robot pose's capture: each disc
    /// grown since its measurement. A body lost at the edge of the volume moving out has left
    /// and is not in it; a body not seen yet is an infinite disc. Returns whether a body broke
    /// its declared speed since the last call (the robot brakes).
    pub fn reaches(&mut self, at_ns: u64, out: &mut [Reach; MAX_BODIES]) -> (usize, bool) {
        let mut n = 0;
        for t in &mut self.tracks[..self.n] {
            let new = std::mem::take(&mut t.new);
            let (centre, radius) = match t.last {
                None => ([0.0; 2], f64::INFINITY),
                Some((p, seen_ns)) => {
                    // A body captured after the robot's pose could have been anywhere within
                    // its speed's reach of it at the pose's capture too.
                    let age_ns = at_ns.abs_diff(seen_ns);
                    if age_ns > t.lost_after_ns && !t.lost && !t.left {
                        if self.volume.leaving(p, t.step, 2.0 * self.error_m) {
                            t.left = true;
                            self.counts.left += 1;
                        } else {
                            t.lost = true;
                            self.counts.lost += 1;
                        }
                    }
                    if t.left {
                        continue;
                    }
                    (p, t.radius + self.error_m + t.speed * age_ns as f64 * 1e-9)
                }
            };
            out[n] = Reach { centre, radius, speed: t.speed, extra_margin: t.extra_margin, new };
            n += 1;
        }
        (n, std::mem::take(&mut self.breached))
    }
}
