//! The one way a pose leaves the bridge, whatever its source: stamped with the stream's id and
//! its frame, passed through the scenario's fault schedule, and released when due; and the
//! end-of-stream frame when the source stops. It reads no clock and sends nothing itself: its
//! caller says when it is, and gets each frame to send (the real shell sends it over iceoryx2,
//! the simulation onto its link). A fault that holds a frame back makes it due later: the
//! caller waits, not the outlet. Frames leave in the order they came (a later frame waits
//! behind a delayed one), as they would from one thread that sleeps.

#![deny(clippy::disallowed_methods, clippy::disallowed_types, clippy::disallowed_macros)]

use std::collections::VecDeque;

use ipc_types::messages::{Message, MocapPose, quality};
use scenario::Fault;

use crate::faults::{Injector, Record};
use crate::source::RawPose;

/// Frames waiting for their release (a burst, a delay); more are lost.
const PENDING: usize = 1024;

pub struct Outlet {
    body_id: u32,
    stream_id: u64,
    injector: Injector,
    /// Frames to send, with the instant each may go at the earliest.
    pending: VecDeque<(u64, MocapPose)>,
    pub published: u64,
    /// Frames the source had no pose for (lost, not tracked).
    pub without_pose: u64,
    /// Frames the fault schedule held back beyond [`PENDING`]: lost.
    pub pending_lost: u64,
    last: Option<(u64, u64)>,
}

impl Outlet {
    /// `faults` (the scenario's schedule; empty in production) count from `start_ns`, the
    /// stream's start; `stream_id` names the stream (random in the real process, seeded in a
    /// simulation).
    pub fn new(body_id: u32, faults: &[Fault], start_ns: u64, stream_id: u64) -> Self {
        Self {
            body_id,
            stream_id,
            injector: Injector::new(faults, start_ns),
            pending: VecDeque::with_capacity(if faults.is_empty() { 1 } else { PENDING }),
            published: 0,
            without_pose: 0,
            pending_lost: 0,
            last: None,
        }
    }

    pub fn stream_id(&self) -> u64 {
        self.stream_id
    }

    /// The schedule's fault windows, absolute [ns].
    pub fn fault_windows_ns(&self) -> Vec<(u64, u64)> {
        self.injector.windows_ns()
    }

    /// The frames a fault touched.
    pub fn fault_log(&self) -> &[Record] {
        self.injector.log()
    }

    /// A new stream, named `stream_id`: the source restarted (a new connection to a server),
    /// so frame numbers and times start afresh and the daemon must not check them against the
    /// old ones. The old stream is not ended: it broke off, and its silence is a fault the
    /// daemon must see.
    pub fn new_stream(&mut self, stream_id: u64) {
        self.last = None;
        self.stream_id = stream_id;
    }

    /// Frame `frame` of the source, captured at `capture_ns`, handed over at `now_ns`; a pose
    /// of `quality` without [`quality::VALID`] is sent (the daemon counts it as not tracked)
    /// but carries no position. It is released by [`Outlet::release`] once due.
    pub fn publish(&mut self, frame: u64, capture_ns: u64, pose: RawPose, quality: u32, now_ns: u64) {
        self.last = Some((frame, capture_ns));
        let pose = MocapPose {
            layout_version: MocapPose::LAYOUT_VERSION,
            body_id: self.body_id,
            stream_id: self.stream_id,
            frame,
            capture_time_ns: capture_ns,
            x: pose.x,
            y: pose.y,
            z: pose.z,
            yaw: pose.yaw,
            quality,
            ..Default::default()
        };
        let (out, not_before) = self.injector.apply(pose);
        for p in out {
            if self.pending.len() < self.pending.capacity() {
                self.pending.push_back((not_before.max(now_ns), *p));
            } else {
                self.pending_lost += 1;
            }
        }
    }

    /// When the next frame is due to leave, if one waits.
    pub fn next_release_ns(&self) -> Option<u64> {
        self.pending.front().map(|(t, _)| *t)
    }

    /// Sends (through `send`) every frame due by `now_ns`, in order, stamped as published now.
    /// Returns how many it sent.
    pub fn release(&mut self, now_ns: u64, send: &mut impl FnMut(&MocapPose)) -> usize {
        let mut n = 0;
        while let Some(&(due, p)) = self.pending.front() {
            if due > now_ns {
                break;
            }
            self.pending.pop_front();
            send(&MocapPose { publish_time_ns: now_ns, ..p });
            self.published += 1;
            n += 1;
        }
        n
    }

    /// The end-of-stream frame (the silence that follows is not a fault), to send at `now_ns`
    /// after what is pending. Once per stream; none if the stream published nothing.
    pub fn end(&mut self, now_ns: u64) -> Option<MocapPose> {
        let (frame, capture_ns) = self.last.take()?;
        Some(MocapPose {
            layout_version: MocapPose::LAYOUT_VERSION,
            body_id: self.body_id,
            stream_id: self.stream_id,
            frame: frame.saturating_add(1),
            capture_time_ns: capture_ns,
            publish_time_ns: now_ns,
            quality: quality::END_OF_STREAM,
            ..Default::default()
        })
    }
}
