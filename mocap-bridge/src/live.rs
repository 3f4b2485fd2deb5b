//! The VRPN source: connects (and reconnects, with backoff), and publishes each report of the
//! robot the moment its bytes are read: event-driven, no polling rate of its own. Each
//! connection is a new stream (a new `stream_id`), as a restarted server numbers afresh; a
//! connection that breaks off is not ended for the daemon (its silence is a fault), only the
//! bridge's own stop ends the stream.
//!
//! Per read (a datagram, a TCP read): every report's stamp feeds the clock map ([`ClockMap`]);
//! the newest report of the robot is published, the older ones of the same read are superseded
//! (a backlog is never published as fresh), and a report stamped at or before the last published
//! is dropped (UDP may reorder). The pose goes through the frame conventions ([`crate::frame`]);
//! one that gives no pose, or the same pose bit for bit too many times in a row (a server that
//! repeats the last pose of a body it lost), is published as not tracked. Other configured
//! bodies go to their own topic, every one a read reported in one frame ([`BodiesFrame`]).

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use ipc_types::clock::{monotonic_ns, realtime_ns};
use ipc_types::messages::{BodiesFrame, BodySample, Message, MocapPose, quality};
use ipc_types::services::Sender;
use scenario::MocapFrame;
use serde::Serialize;
use vrpn::client::{ConnectError, Connection, Counters, Event, Lost, Report, Server};
use vrpn::tracker::PosQuat;

use crate::bridge::{end_stream, new_stream_id, send_pending};
use crate::clock_map::ClockMap;
use crate::frame::to_scenario;
use crate::outlet::Outlet;
use crate::source::RawPose;
use ipc_types::latency::{Latency, LatencySummary};

/// How long one poll waits at most: the bound on noticing shutdown or a silent server.
const POLL: Duration = Duration::from_millis(20);
/// A robot pose mapped this much older than its receipt is reported: a server clock that stepped
/// back (or a delay that grew) makes every pose look this old until the offset has risen at the
/// drift rate, and the daemon refuses them; restarting the bridge re-learns the offset.
const OLD_NS: u64 = 50_000_000;
/// At most one such warning per this long.
const WARN_EVERY_NS: u64 = 10_000_000_000;
/// Stream ids kept in the summary (preallocated).
const STREAMS_KEPT: usize = 1000;

/// The VRPN source's record, written to `mocap.json`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct VrpnSummary {
    pub server: String,
    /// Robot poses published (tracked or not), as the daemon receives them.
    pub frames_published: u64,
    /// Robot reports that gave no pose (not finite, not a rotation, tilted): published as not
    /// tracked.
    pub frames_untracked: u64,
    /// Robot reports stamped at or before the last published one (reordered datagrams), dropped.
    pub reports_out_of_order: u64,
    /// Robot reports with a newer one in the same read, not published.
    pub reports_superseded: u64,
    /// Robot poses mapped more than 50 ms before their receipt (a server clock stepped back, a
    /// delay that grew): published with that age, which the daemon refuses.
    pub poses_mapped_old: u64,
    /// Robot reports published as not tracked because they repeated the last pose exactly.
    pub frames_frozen: u64,
    pub velocity_reports: u64,
    /// Reports of the other configured bodies published on their topic, and the frames that
    /// carried them (one per read that reported any).
    pub bodies_published: u64,
    pub bodies_frames_published: u64,
    /// Reports of a configured tracker with another sensor number.
    pub other_sensor: u64,
    pub connections: u64,
    pub connect_failures: u64,
    /// Connections dropped because the robot went silent on them.
    pub silence_reconnects: u64,
    /// The first streams' ids (a new one per connection).
    pub stream_ids: Vec<u64>,
    /// The client's counts over every connection.
    pub client: Counters,
    /// Bytes read to the pose's publish stamp (this process's own latency).
    pub receive_to_publish: LatencySummary,
    /// Receipt minus the mapped capture time: the delay above the smallest one.
    pub delay_above_smallest: LatencySummary,
    /// Receipt (our wall clock) minus the server's stamp: the transport delay if both clocks
    /// agree (NTP; exact with the server on this machine). Negative values count as 0.
    pub server_stamp_to_receive: LatencySummary,
    /// The server's clock minus ours, less the smallest delay, as last estimated [ms].
    pub clock_offset_ms: Option<f64>,
}

/// What a report is, by the scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Role {
    Robot,
    /// Index into `others`.
    Other(usize),
}

/// The newest report of one body in a read, and the last one published.
#[derive(Debug, Clone, Copy, Default)]
struct Track {
    newest: Option<(u64, u64, PosQuat)>,
    last_stamp: u64,
    last_report: Option<PosQuat>,
    identical: u32,
    frame: u64,
}

pub struct Live<'a> {
    config: &'a scenario::Mocap,
    /// The conventions for other bodies: the robot's axle and heading offsets are the robot's.
    others_frame: MocapFrame,
    outlet: Outlet,
    poses: Sender<MocapPose>,
    bodies: Sender<BodiesFrame>,
    /// The other bodies of the read being handled.
    pending: BodiesFrame,
    /// Tracker names as the connection is opened with them, and each (name, sensor)'s role.
    names: Vec<String>,
    roles: Vec<(usize, i32, Role)>,
    /// One per role: the robot first.
    tracks: Vec<Track>,
    /// The server's clock on ours: kept across reconnections.
    clock: ClockMap,
    wall_minus_mono: i128,
    summary: VrpnSummary,
    receive_to_publish: Latency,
    delay_above_smallest: Latency,
    stamp_to_receive: Latency,
    failed: Option<anyhow::Error>,
    /// A robot pose went out since the session last looked (its liveness).
    robot_published: bool,
    /// When the last old-pose warning was logged.
    warned_ns: u64,
}

impl<'a> Live<'a> {
    pub fn new(
        config: &'a scenario::Mocap,
        outlet: Outlet,
        poses: Sender<MocapPose>,
        bodies: Sender<BodiesFrame>,
    ) -> Self {
        let v = &config.vrpn;
        let mut names: Vec<String> = Vec::new();
        let mut index = |name: &str| match names.iter().position(|n| n == name) {
            Some(i) => i,
            None => {
                names.push(name.to_owned());
                names.len() - 1
            }
        };
        let mut roles = vec![(index(&v.tracker), v.sensor, Role::Robot)];
        for (i, b) in v.others.iter().enumerate() {
            roles.push((index(&b.tracker), b.sensor, Role::Other(i)));
        }
        Self {
            config,
            others_frame: MocapFrame { heading_offset_rad: 0.0, axle_offset_m: [0.0, 0.0], ..config.frame },
            outlet,
            poses,
            bodies,
            pending: BodiesFrame { layout_version: BodiesFrame::LAYOUT_VERSION, ..Default::default() },
            names,
            tracks: vec![Track::default(); roles.len()],
            roles,
            clock: ClockMap::new(v.clock_drift_ppm),
            wall_minus_mono: 0,
            summary: VrpnSummary {
                server: v.server.clone(),
                stream_ids: Vec::with_capacity(STREAMS_KEPT),
                ..Default::default()
            },
            receive_to_publish: Latency::default(),
            delay_above_smallest: Latency::default(),
            stamp_to_receive: Latency::default(),
            failed: None,
            robot_published: false,
            warned_ns: 0,
        }
    }

    /// Connects, streams, reconnects, until `shutdown`; then ends the stream.
    pub fn run(mut self, shutdown: &AtomicBool) -> anyhow::Result<(VrpnSummary, Outlet)> {
        let config: &'a scenario::Mocap = self.config;
        let v = &config.vrpn;
        let server = Server::parse(&v.server).map_err(anyhow::Error::msg)?;
        let timeout = Duration::from_secs_f64(v.connect_timeout_ms * 1e-3);
        let mut backoff = v.reconnect_min_ms;
        while !shutdown.load(Ordering::Relaxed) {
            let connection = match Connection::open(&server, &self.names, timeout, monotonic_ns, shutdown) {
                Ok(c) => c,
                Err(ConnectError::Cancelled) => break,
                Err(e) => {
                    self.summary.connect_failures += 1;
                    tracing::warn!(server = %v.server, %e, retry_in_ms = backoff, "VRPN server not reached");
                    pause(Duration::from_secs_f64(backoff * 1e-3), shutdown);
                    backoff = (backoff * 2.0).min(v.reconnect_max_ms);
                    continue;
                }
            };
            if connection.other_minor_version {
                tracing::warn!(server = %v.server, "the VRPN server speaks another minor version of 07");
            }
            self.summary.connections += 1;
            let stream = new_stream_id();
            self.outlet.new_stream(stream);
            if self.summary.stream_ids.len() < STREAMS_KEPT {
                self.summary.stream_ids.push(stream);
            }
            tracing::info!(server = %v.server, udp = connection.has_udp(), stream, "VRPN connected");
            let (delivered, ended) = self.session(connection, shutdown)?;
            if delivered {
                backoff = v.reconnect_min_ms;
            }
            if let Some(why) = ended {
                tracing::warn!(server = %v.server, %why, "VRPN connection ended; reconnecting");
                pause(Duration::from_secs_f64(backoff * 1e-3), shutdown);
            }
        }
        end_stream(&mut self.outlet, &self.poses);
        self.summary.frames_published = self.outlet.published;
        self.summary.receive_to_publish = self.receive_to_publish.summary();
        self.summary.delay_above_smallest = self.delay_above_smallest.summary();
        self.summary.server_stamp_to_receive = self.stamp_to_receive.summary();
        if let Some(o) = self.clock.offset_ns() {
            // local_mono - server = offset; server - local_wall = -(offset + wall - mono).
            self.summary.clock_offset_ms = Some(-((o + self.wall_minus_mono) as f64) * 1e-6);
        }
        Ok((self.summary, self.outlet))
    }

    /// Streams from one connection until it ends (`Some(why)`) or `shutdown` (`None`); and
    /// whether it delivered a robot pose.
    fn session(
        &mut self,
        mut c: Connection,
        shutdown: &AtomicBool,
    ) -> anyhow::Result<(bool, Option<String>)> {
        let config: &'a scenario::Mocap = self.config;
        let v = &config.vrpn;
        let silence_ns = (v.silence_reconnect_ms * 1e6) as u64;
        self.wall_minus_mono = realtime_ns() as i128 - monotonic_ns() as i128;
        // A new stream: frames count afresh, and a restarted server's stamps are not checked
        // against the old ones (the clock map carries over).
        self.tracks.fill(Track::default());
        self.pending.frame = 0;
        let delivered_before = self.outlet.published;
        let mut last_robot_ns = monotonic_ns();
        let ended = loop {
            if shutdown.load(Ordering::Relaxed) {
                break None;
            }
            let polled = c.poll(POLL, |batch| self.on_read(batch));
            if let Some(e) = self.failed.take() {
                self.summary.client.add(&c.counters());
                return Err(e);
            }
            if std::mem::take(&mut self.robot_published) {
                last_robot_ns = monotonic_ns();
            }
            match polled {
                Err(Lost::Io(e)) => break Some(format!("socket error: {e}")),
                Err(lost) => break Some(lost.to_string()),
                Ok(_) if monotonic_ns().saturating_sub(last_robot_ns) > silence_ns => {
                    self.summary.silence_reconnects += 1;
                    break Some(format!("no report of {} for {} ms", v.tracker, v.silence_reconnect_ms));
                }
                Ok(_) => {}
            }
        };
        self.summary.client.add(&c.counters());
        Ok((self.outlet.published > delivered_before, ended))
    }

    /// One read's reports: the clock learns from all of them, the newest of each body is
    /// published.
    fn on_read(&mut self, batch: &[Event]) {
        for e in batch {
            let sensor = match e.report {
                Report::Pose(p) => p.sensor,
                Report::Velocity(v) => v.sensor,
            };
            let Some(i) = self.roles.iter().position(|(t, sn, _)| *t == e.tracker && *sn == sensor) else {
                self.summary.other_sensor += 1;
                continue;
            };
            let Report::Pose(report) = e.report else {
                self.summary.velocity_reports += 1;
                continue;
            };
            self.clock.observe(e.server_time_ns, e.received_ns);
            let t = &mut self.tracks[i];
            if t.newest.is_some_and(|(stamp, _, _)| stamp >= e.server_time_ns) {
                continue; // older than one already in this read
            }
            if i == 0 && t.newest.is_some() {
                self.summary.reports_superseded += 1; // by this one
            }
            t.newest = Some((e.server_time_ns, e.received_ns, report));
        }
        // The other bodies first, in one frame, then the robot: the daemon wakes on the robot's
        // pose and finds this read's bodies already waiting.
        for i in (1..self.tracks.len()).chain([0]) {
            if i == 0 {
                self.send_bodies();
            }
            let Some((stamp, received, report)) = self.tracks[i].newest.take() else { continue };
            if self.failed.is_none()
                && let Err(err) = self.publish(i, stamp, received, report)
            {
                self.failed = Some(err);
            }
        }
    }

    /// The frame of the other bodies this read reported, if it reported any.
    fn send_bodies(&mut self) {
        let f = &mut self.pending;
        if f.count == 0 {
            return;
        }
        f.stream_id = self.outlet.stream_id();
        f.frame += 1;
        f.publish_time_ns = monotonic_ns();
        match self.bodies.send(f) {
            Ok(_) => self.summary.bodies_frames_published += 1,
            Err(err) => {
                self.failed.get_or_insert(err.into());
            }
        }
        f.count = 0;
    }

    fn publish(&mut self, i: usize, stamp: u64, received: u64, report: PosQuat) -> anyhow::Result<()> {
        let max_identical = self.config.vrpn.max_identical_reports;
        let t = &mut self.tracks[i];
        if stamp <= t.last_stamp {
            if i == 0 {
                self.summary.reports_out_of_order += 1;
            }
            return Ok(());
        }
        t.last_stamp = stamp;
        let same = t.last_report.is_some_and(|l| l.pos == report.pos && l.quat == report.quat);
        t.identical = if same { t.identical.saturating_add(1) } else { 0 };
        t.last_report = Some(report);
        t.frame += 1;
        let frozen = max_identical > 0 && t.identical >= max_identical;
        let frame = t.frame;
        let capture = self.clock.map(stamp, received);
        let (role, frame_conventions) = match self.roles[i].2 {
            Role::Robot => (Role::Robot, &self.config.frame),
            other => (other, &self.others_frame),
        };
        let (pose, q) = match (to_scenario(frame_conventions, report.pos, report.quat), frozen) {
            (Ok(p), false) => (p, quality::VALID),
            (_, is_frozen) => {
                if i == 0 {
                    self.summary.frames_untracked += 1;
                    self.summary.frames_frozen += is_frozen as u64;
                }
                (RawPose { x: 0.0, y: 0.0, z: 0.0, yaw: 0.0 }, 0)
            }
        };
        match role {
            Role::Robot => {
                self.delay_above_smallest.record_ns(received - capture);
                if received - capture > OLD_NS {
                    self.summary.poses_mapped_old += 1;
                    if received.saturating_sub(self.warned_ns) > WARN_EVERY_NS {
                        self.warned_ns = received;
                        tracing::warn!(
                            age_ms = (received - capture) as f64 * 1e-6,
                            "VRPN poses look old: the server's clock stepped back or its delay grew; \
                             restart the bridge to re-learn the clock offset"
                        );
                    }
                }
                let wall = received as i128 + self.wall_minus_mono;
                self.stamp_to_receive.record_ns((wall - stamp as i128).max(0) as u64);
                self.outlet.publish(frame, capture, pose, q, monotonic_ns());
                let published = send_pending(&mut self.outlet, &self.poses)?;
                self.receive_to_publish.record_ns(published.saturating_sub(received));
                self.robot_published = true;
            }
            Role::Other(o) => {
                // At most one report per body and read, and at most `BODIES_PER_FRAME` bodies
                // (the scenario's limit): the frame has room.
                let f = &mut self.pending;
                f.bodies[f.count as usize] = BodySample {
                    body_id: self.config.vrpn.others[o].body_id,
                    quality: q,
                    capture_time_ns: capture,
                    x: pose.x,
                    y: pose.y,
                };
                f.count += 1;
                self.summary.bodies_published += 1;
            }
        }
        Ok(())
    }
}

/// Sleeps `d`, waking early for `shutdown`.
fn pause(d: Duration, shutdown: &AtomicBool) {
    let until = monotonic_ns() + d.as_nanos() as u64;
    while !shutdown.load(Ordering::Relaxed) && monotonic_ns() < until {
        std::thread::sleep(
            Duration::from_millis(10).min(Duration::from_nanos(until.saturating_sub(monotonic_ns()))),
        );
    }
}
