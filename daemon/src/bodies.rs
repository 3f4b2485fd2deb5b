//! The other tracked bodies as the daemon takes them (`docs/bodies.md`): each frame checked as
//! poses are (its layout; each measurement finite, not from the future, newer than the body's
//! last, of a declared body), the bodies' tracker fed, and the reachable discs handed to the
//! controller at each pose's capture.

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use ipc_types::messages::{BODIES_PER_FRAME, BodiesFrame, Message, quality};
use scenario::{MAX_BODIES, Scenario};

use crate::events::{BodyTally, Telemetry};
use controller::Controller;
use controller::safe::bodies::Reach;
use controller::safe::tracker::{Seen, Tracker};

// A frame carries every body the scenario may declare.
const _: () = assert!(BODIES_PER_FRAME == MAX_BODIES);

/// Why a whole frame was refused.
const WRONG_LAYOUT: &str = "layout";
const WRONG_COUNT: &str = "count";

pub struct BodyIntake {
    tracker: Tracker,
    /// The declared bodies' ids, in the tracker's order.
    ids: [u32; MAX_BODIES],
    n: usize,
    future_tolerance_ns: u64,
    frames_refused: u64,
    appeared_close: u64,
    reaches: [Reach; MAX_BODIES],
}

impl BodyIntake {
    pub fn new(scenario: &Scenario) -> Self {
        let declared = scenario.declared_bodies();
        let classes: Vec<_> = declared.iter().map(|b| b.class).collect();
        let mut ids = [0; MAX_BODIES];
        for (id, b) in ids.iter_mut().zip(&declared) {
            *id = b.body_id;
        }
        Self {
            tracker: Tracker::new(scenario, &classes),
            ids,
            n: declared.len().min(MAX_BODIES),
            future_tolerance_ns: crate::validation::ms_to_ns(scenario.daemon.future_tolerance_ms),
            frames_refused: 0,
            appeared_close: 0,
            reaches: [Reach { centre: [0.0; 2], radius: 0.0, speed: 0.0, extra_margin: 0.0, new: false };
                MAX_BODIES],
        }
    }

    /// The scenario declares bodies: the daemon takes their frames.
    pub fn declared(&self) -> bool {
        self.n > 0
    }

    /// Every declared body has been seen (until then the robot does not move).
    pub fn all_seen(&self) -> bool {
        self.tracker.all_seen()
    }

    /// One frame, taken at `received_ns`: every refusal and speed breach is counted and told.
    pub fn frame(&mut self, f: &BodiesFrame, received_ns: u64, sink: &mut impl FnMut(Telemetry)) {
        let whole = if f.layout_version != BodiesFrame::LAYOUT_VERSION {
            Some(WRONG_LAYOUT)
        } else if f.count as usize > BODIES_PER_FRAME {
            Some(WRONG_COUNT)
        } else {
            None
        };
        if let Some(why) = whole {
            self.frames_refused += 1;
            sink(Telemetry::BodiesRefused {
                frame: f.frame,
                body_id: None,
                why,
                count: 1,
                at_ns: received_ns,
            });
            return;
        }
        // At most one event of each kind per frame: the telemetry channel (which the journal
        // shares) sees no more from a frame of 16 bodies than from one of one.
        let (mut refused, mut breach): (Option<Telemetry>, Option<Telemetry>) = (None, None);
        for b in f.samples().iter().filter(|b| b.quality & quality::VALID != 0) {
            // An id the scenario does not declare is the tracker's to refuse (`UnknownBody`).
            let i = self.ids[..self.n].iter().position(|&id| id == b.body_id).unwrap_or(MAX_BODIES);
            let latest = received_ns + self.future_tolerance_ns;
            match self.tracker.observe(i, [b.x, b.y], b.capture_time_ns, latest) {
                Seen::Accepted => {}
                Seen::Breach { excess_m } => match &mut breach {
                    Some(Telemetry::BodyBreach { body_id, excess_m: worst, count, .. }) => {
                        *count += 1;
                        if excess_m > *worst {
                            (*body_id, *worst) = (b.body_id, excess_m);
                        }
                    }
                    _ => {
                        breach = Some(Telemetry::BodyBreach {
                            body_id: b.body_id,
                            excess_m,
                            count: 1,
                            at_ns: received_ns,
                        })
                    }
                },
                Seen::Refused(r) => match &mut refused {
                    Some(Telemetry::BodiesRefused { count, .. }) => *count += 1,
                    _ => {
                        refused = Some(Telemetry::BodiesRefused {
                            frame: f.frame,
                            body_id: Some(b.body_id),
                            why: r.name(),
                            count: 1,
                            at_ns: received_ns,
                        })
                    }
                },
            }
        }
        refused.into_iter().chain(breach).for_each(sink);
    }

    /// The bodies' discs at `at_ns` (a pose's capture), for the controller's next step.
    pub fn hand_over(&mut self, at_ns: u64, controller: &mut Controller) {
        let (n, breached) = self.tracker.reaches(at_ns, &mut self.reaches);
        controller.set_bodies(&self.reaches[..n], breached);
    }

    /// A step braked for a body first seen in the way of its brake.
    pub fn appeared_close(&mut self) {
        self.appeared_close += 1;
    }

    pub fn tally(&self) -> BodyTally {
        let c = &self.tracker.counts;
        BodyTally {
            bodies_accepted: c.accepted,
            bodies_refused: c.refused + self.frames_refused,
            body_breaches: c.breaches,
            bodies_lost: c.lost,
            bodies_left: c.left,
            bodies_appeared_close: self.appeared_close,
        }
    }
}
