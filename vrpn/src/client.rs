//! A VRPN tracker client: connects in either of VRPN's modes, keeps the name tables of the
//! connection, and hands each tracker report to the caller the moment its bytes are read.
//!
//! Modes ([`Server::parse`]):
//! - `tcp://host[:port]`: the client connects to the server's TCP port; everything travels on it.
//! - `host[:port]` (VRPN's default): the client listens on a TCP port of its own, asks the server
//!   over UDP (`"<ip> <port>"` to the server's port) to connect back, and tells it, once
//!   connected, a UDP port of its own (a UDP description), where the server then sends its
//!   low-latency messages: every tracker report.
//!
//! Connecting blocks (up to a timeout); [`Connection::poll`] then waits on both sockets until a
//! deadline, reads what is there, and never waits for the rest of a message: a server that stops
//! mid-message holds nothing up. It does not allocate.

use std::io::{ErrorKind, Read, Write};
use std::net::{IpAddr, Ipv4Addr, SocketAddr, TcpListener, TcpStream, ToSocketAddrs, UdpSocket};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::stream::{StreamBuffer, StreamError};
use crate::tracker::{POS_QUAT, PosQuat, VELOCITY, Velocity};
use crate::wire::{self, COOKIE_LEN, CookieCheck, Header, Message, WireError};

/// Where the server is, and how to reach it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Server {
    pub host: String,
    pub port: u16,
    /// `tcp://`: no UDP at all.
    pub tcp_only: bool,
}

impl Server {
    /// `tcp://host[:port]` or `host[:port]`; the port defaults to 3883.
    pub fn parse(s: &str) -> Result<Self, String> {
        let (tcp_only, rest) = match s.strip_prefix("tcp://") {
            Some(rest) => (true, rest),
            None if s.contains("://") => {
                return Err(format!("{s:?} is not [tcp://]host[:port] (tcp:// is the only scheme)"));
            }
            None => (false, s),
        };
        let (host, port) = match rest.rsplit_once(':') {
            Some((h, p)) => {
                (h, p.parse::<u16>().map_err(|_| format!("port {p:?} is not a number in 1..=65535"))?)
            }
            None => (rest, wire::DEFAULT_PORT),
        };
        if host.is_empty() || port == 0 || host.contains('/') {
            return Err(format!("{s:?} is not [tcp://]host[:port]"));
        }
        Ok(Self { host: host.to_owned(), port, tcp_only })
    }

    fn address(&self) -> std::io::Result<SocketAddr> {
        let mut all: Vec<SocketAddr> = (self.host.as_str(), self.port).to_socket_addrs()?.collect();
        // VRPN announces IPv4 addresses: prefer them.
        all.sort_by_key(|a| !a.is_ipv4());
        all.into_iter().next().ok_or_else(|| {
            std::io::Error::new(ErrorKind::NotFound, format!("{} resolves to nothing", self.host))
        })
    }
}

/// Which of the configured trackers a report is from, and what it says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Report {
    Pose(PosQuat),
    Velocity(Velocity),
}

/// One report, as it arrived.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Event {
    /// Index into the tracker names the connection was made with.
    pub tracker: usize,
    pub report: Report,
    /// The server's time stamp [ns of its clock's epoch].
    pub server_time_ns: u64,
    /// When its bytes were read, by the caller's clock.
    pub received_ns: u64,
    /// The message arrived over UDP.
    pub udp: bool,
}

/// What a connection saw, counted (never reset while it lasts).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct Counters {
    pub messages: u64,
    pub reports: u64,
    pub descriptions: u64,
    /// Messages of a type with no description, or described as something this client does not
    /// read.
    pub unknown_type: u64,
    /// Reports of a sender that is not a configured tracker, or with no description.
    pub other_sender: u64,
    /// System messages that need no action (UDP and log descriptions, unknown system types).
    pub system_ignored: u64,
    /// Messages whose payload is not what their type says.
    pub malformed: u64,
    /// UDP datagrams that ended inside a message.
    pub truncated: u64,
    /// Messages longer than the stream keeps, skipped.
    pub oversized: u64,
    /// Ids beyond the name table's size.
    pub id_out_of_range: u64,
    /// UDP datagrams from another address than the server's, dropped.
    pub foreign_datagrams: u64,
}

impl Counters {
    /// Adds another connection's counts (a bridge's totals over its reconnections).
    pub fn add(&mut self, o: &Counters) {
        let Counters {
            messages,
            reports,
            descriptions,
            unknown_type,
            other_sender,
            system_ignored,
            malformed,
            truncated,
            oversized,
            id_out_of_range,
            foreign_datagrams,
        } = o;
        self.messages += messages;
        self.reports += reports;
        self.descriptions += descriptions;
        self.unknown_type += unknown_type;
        self.other_sender += other_sender;
        self.system_ignored += system_ignored;
        self.malformed += malformed;
        self.truncated += truncated;
        self.oversized += oversized;
        self.id_out_of_range += id_out_of_range;
        self.foreign_datagrams += foreign_datagrams;
    }
}

/// Why a connection ended.
#[derive(Debug, thiserror::Error)]
pub enum Lost {
    #[error("the server closed the connection")]
    Closed,
    #[error("the server said it disconnects")]
    Disconnect,
    #[error("the stream is not VRPN: {0}")]
    Garbage(#[from] StreamError),
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

#[derive(Debug, thiserror::Error)]
pub enum ConnectError {
    #[error("{0}")]
    Io(#[from] std::io::Error),
    #[error("no answer from {0} within {1:?}")]
    Timeout(String, Duration),
    #[error(
        "no connection back from {server} within {timeout:?}; refused one from {refused}, which is not the server's address"
    )]
    RefusedConnectBack { server: SocketAddr, refused: SocketAddr, timeout: Duration },
    #[error(transparent)]
    Wire(#[from] WireError),
    #[error("cancelled")]
    Cancelled,
}

/// Ids a name table holds; a server numbers its names from 0, a few dozen at most.
const MAX_IDS: usize = 1024;
const UDP_BUFFER: usize = 2048;

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Pose,
    Velocity,
}

/// The server's names, by its ids (per connection: another connection numbers them afresh).
struct Names {
    senders: Vec<Option<usize>>,
    types: Vec<Option<Kind>>,
}

impl Names {
    fn new() -> Self {
        Self { senders: vec![None; MAX_IDS], types: vec![None; MAX_IDS] }
    }
}

/// An open connection to a VRPN server.
pub struct Connection {
    tcp: TcpStream,
    udp: Option<UdpSocket>,
    /// Datagrams from any other address are dropped (the server's UDP source port varies).
    server_ip: IpAddr,
    stream: StreamBuffer,
    datagram: Box<[u8]>,
    /// The reports of one read, handed out together.
    batch: Vec<Event>,
    trackers: Vec<String>,
    names: Names,
    counters: Counters,
    clock: fn() -> u64,
    /// The server's cookie named another minor version.
    pub other_minor_version: bool,
}

/// Reads per socket in one [`Connection::poll`]: a server that floods cannot keep a poll from
/// returning.
const READS_PER_POLL: usize = 32;
/// At the end of a connection, the UDP socket is read this many times [`READS_PER_POLL`] more:
/// 2048 datagrams, more than its receive buffer holds.
const UDP_DRAINS_AT_END: usize = 64;
const BATCH: usize = 256;

fn expired(
    start: Instant,
    timeout: Duration,
    what: &str,
    cancel: &AtomicBool,
) -> Result<Duration, ConnectError> {
    if cancel.load(Ordering::Relaxed) {
        return Err(ConnectError::Cancelled);
    }
    timeout
        .checked_sub(start.elapsed())
        .filter(|d| !d.is_zero())
        .ok_or(ConnectError::Timeout(what.into(), timeout))
}

/// A TCP connection, attempted in slices of at most 100 ms so that `cancel` is seen.
fn connect_cancellable(
    addr: SocketAddr,
    start: Instant,
    timeout: Duration,
    cancel: &AtomicBool,
) -> Result<TcpStream, ConnectError> {
    loop {
        let left = expired(start, timeout, &addr.to_string(), cancel)?;
        match TcpStream::connect_timeout(&addr, left.min(Duration::from_millis(100))) {
            Ok(tcp) => return Ok(tcp),
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => {}
            Err(e) => return Err(e.into()),
        }
    }
}

/// Exchanges cookies on a fresh TCP connection (ours first: both sides write before they read).
fn exchange_cookies(
    tcp: &mut TcpStream,
    start: Instant,
    timeout: Duration,
    cancel: &AtomicBool,
) -> Result<CookieCheck, ConnectError> {
    tcp.write_all(&wire::cookie())?;
    let mut theirs = [0u8; COOKIE_LEN];
    let mut got = 0;
    while got < COOKIE_LEN {
        let left = expired(start, timeout, "cookie", cancel)?;
        tcp.set_read_timeout(Some(left.min(Duration::from_millis(50))))?;
        match tcp.read(&mut theirs[got..]) {
            Ok(0) => return Err(std::io::Error::from(ErrorKind::UnexpectedEof).into()),
            Ok(n) => got += n,
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
                ) => {}
            Err(e) => return Err(e.into()),
        }
    }
    Ok(wire::check_cookie(&theirs)?)
}

impl Connection {
    /// Connects to `server` and opens the session for the named trackers (their sender names,
    /// e.g. a VICON Tracker object or a Motive rigid body name). `clock` stamps every read;
    /// `cancel` (checked every 50 ms at most) gives up early.
    pub fn open(
        server: &Server,
        trackers: &[String],
        timeout: Duration,
        clock: fn() -> u64,
        cancel: &AtomicBool,
    ) -> Result<Self, ConnectError> {
        let start = Instant::now();
        let addr = server.address()?;
        let (mut tcp, udp) = if server.tcp_only {
            (connect_cancellable(addr, start, timeout, cancel)?, None)
        } else {
            Self::connected_back(addr, start, timeout, cancel)?
        };
        tcp.set_nodelay(true)?;
        let check = exchange_cookies(&mut tcp, start, timeout, cancel)?;
        let mut hello = Vec::new();
        if let Some(u) = &udp {
            let local = u.local_addr()?;
            let ip = tcp.local_addr()?.ip().to_string();
            let mut p = Vec::new();
            wire::udp_description_payload(&mut p, &ip);
            let h = Header { sender: local.port() as i32, kind: wire::UDP_DESCRIPTION, ..Default::default() };
            wire::encode(&mut hello, h, &p, 0);
        }
        // Our own names, as a reference client's tracker object registers them.
        let names = trackers.iter().map(|t| (wire::SENDER_DESCRIPTION, t.as_str()));
        let types = [POS_QUAT, VELOCITY].into_iter().map(|t| (wire::TYPE_DESCRIPTION, t));
        let mut ids = [0i32; 2];
        for (kind, name) in names.chain(types) {
            let id = &mut ids[(kind == wire::TYPE_DESCRIPTION) as usize];
            let mut p = Vec::new();
            wire::description_payload(&mut p, name);
            wire::encode(&mut hello, Header { sender: *id, kind, ..Default::default() }, &p, 0);
            *id += 1;
        }
        tcp.write_all(&hello)?;
        tcp.set_nonblocking(true)?;
        Ok(Self {
            server_ip: tcp.peer_addr()?.ip(),
            tcp,
            udp,
            stream: StreamBuffer::default(),
            datagram: vec![0; UDP_BUFFER].into_boxed_slice(),
            batch: Vec::with_capacity(BATCH),
            trackers: trackers.to_vec(),
            names: Names::new(),
            counters: Counters::default(),
            clock,
            other_minor_version: check == CookieCheck::OtherMinor,
        })
    }

    /// VRPN's default mode: listen, ask the server to connect back (repeating the request each
    /// second, as a lost datagram is not answered), and open the UDP port for its reports. Only
    /// the server's address may connect back.
    fn connected_back(
        server: SocketAddr,
        start: Instant,
        timeout: Duration,
        cancel: &AtomicBool,
    ) -> Result<(TcpStream, Option<UdpSocket>), ConnectError> {
        let request = UdpSocket::bind((unspecified(server), 0))?;
        request.connect(server)?;
        let ip = request.local_addr()?.ip();
        let listener = TcpListener::bind((ip, 0))?;
        listener.set_nonblocking(true)?;
        let reports = UdpSocket::bind((ip, 0))?;
        reports.set_nonblocking(true)?;
        let message = wire::connection_request(&ip.to_string(), listener.local_addr()?.port());
        let mut refused = None;
        loop {
            // A refused datagram (nothing on the port yet) is the same as a lost one.
            let _ = request.send(&message);
            let until = Instant::now() + Duration::from_secs(1);
            while Instant::now() < until {
                match listener.accept() {
                    Ok((tcp, from)) if from.ip() == server.ip() => {
                        tcp.set_nonblocking(false)?;
                        return Ok((tcp, Some(reports)));
                    }
                    // Someone else (or the server from another of its addresses): dropped, and
                    // named in the error if nothing better comes.
                    Ok((_, from)) => refused = Some(from),
                    Err(e) if e.kind() == ErrorKind::WouldBlock => {
                        match (expired(start, timeout, &server.to_string(), cancel), refused) {
                            (Err(ConnectError::Timeout(..)), Some(refused)) => {
                                return Err(ConnectError::RefusedConnectBack { server, refused, timeout });
                            }
                            (r, _) => r?,
                        };
                        wait_readable(listener.as_raw_fd(), Duration::from_millis(20))?;
                    }
                    Err(e) => return Err(e.into()),
                }
            }
        }
    }

    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Whether reports can come over UDP.
    pub fn has_udp(&self) -> bool {
        self.udp.is_some()
    }

    /// The UDP port the server sends reports to, in the default mode.
    pub fn report_port(&self) -> Option<u16> {
        self.udp.as_ref().and_then(|u| u.local_addr().ok()).map(|a| a.port())
    }

    /// Waits until data arrives or `timeout` passes, then handles what is readable (a bounded
    /// number of reads), calling `on_read` with the reports of configured trackers that each
    /// read brought, in arrival order. Returns how many reports that was.
    pub fn poll(&mut self, timeout: Duration, mut on_read: impl FnMut(&[Event])) -> Result<usize, Lost> {
        let fds = [Some(self.tcp.as_raw_fd()), self.udp.as_ref().map(|u| u.as_raw_fd())];
        let mut pfds = fds.map(|fd| libc::pollfd { fd: fd.unwrap_or(-1), events: libc::POLLIN, revents: 0 });
        poll(&mut pfds, timeout)?;
        // TCP first: the names a UDP report needs were described on TCP before it was sent.
        let tcp = if pfds[0].revents != 0 { self.read_tcp(&mut on_read) } else { Ok(0) };
        if tcp.is_err() {
            // Datagrams that came before the TCP stream ended (a client held up reads both at
            // once) are the server's reports too: handed out before the end is reported, up
            // to what a socket's buffer holds (a server that floods still cannot hold the
            // poll).
            let mut udp = 0;
            for _ in 0..UDP_DRAINS_AT_END {
                match self.read_udp(&mut on_read)? {
                    0 => break,
                    n => udp += n,
                }
            }
            return tcp.map(|t| t + udp);
        }
        let udp = if pfds[1].revents != 0 { self.read_udp(&mut on_read)? } else { 0 };
        Ok(tcp? + udp)
    }

    /// Hands the batch out and empties it.
    fn flush(&mut self, on_read: &mut impl FnMut(&[Event])) -> usize {
        let n = self.batch.len();
        if n > 0 {
            on_read(&self.batch);
            self.batch.clear();
        }
        n
    }

    fn read_tcp(&mut self, on_read: &mut impl FnMut(&[Event])) -> Result<usize, Lost> {
        let mut reports = 0;
        for _ in 0..READS_PER_POLL {
            match self.stream.fill(&mut self.tcp) {
                Ok(0) => return Err(Lost::Closed),
                Ok(_) => {}
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(e.into()),
            }
            let received_ns = (self.clock)();
            let read = loop {
                let message = match self.stream.next_message() {
                    Ok(Some(m)) => m,
                    Ok(None) => break Ok(()),
                    Err(e) if e.recoverable() => {
                        self.counters.oversized += 1;
                        continue;
                    }
                    Err(e) => break Err(e.into()),
                };
                let (c, names, trackers) = (&mut self.counters, &mut self.names, &self.trackers);
                match handle(c, names, trackers, &message, received_ns, false) {
                    Ok(Some(e)) => {
                        if self.batch.len() == BATCH {
                            reports += self.flush(on_read);
                        }
                        self.batch.push(e);
                    }
                    Ok(None) => {}
                    Err(lost) => break Err(lost),
                }
            };
            // The reports before a message that ends the connection (garbage, a disconnect)
            // are the server's: handed out first.
            reports += self.flush(on_read);
            read?;
        }
        Ok(reports)
    }

    fn read_udp(&mut self, on_read: &mut impl FnMut(&[Event])) -> Result<usize, Lost> {
        let mut reports = 0;
        for _ in 0..READS_PER_POLL {
            let Some(udp) = &self.udp else { break };
            let n = match udp.recv_from(&mut self.datagram) {
                Ok((n, from)) if from.ip() == self.server_ip => n,
                Ok(_) => {
                    self.counters.foreign_datagrams += 1;
                    continue;
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(e.into()),
            };
            let received_ns = (self.clock)();
            let mut rest = &self.datagram[..n];
            while !rest.is_empty() {
                let (message, next) = match wire::split(rest) {
                    Ok(x) => x,
                    Err(_) => {
                        // The rest of the datagram cannot be framed: drop it, keep the connection.
                        self.counters.truncated += 1;
                        break;
                    }
                };
                rest = next;
                if matches!(message.header.kind, wire::SENDER_DESCRIPTION | wire::TYPE_DESCRIPTION) {
                    // Names travel reliably, on TCP; a datagram naming them is not the server's.
                    self.counters.system_ignored += 1;
                    continue;
                }
                if let Some(e) =
                    handle(&mut self.counters, &mut self.names, &self.trackers, &message, received_ns, true)?
                {
                    self.batch.push(e);
                }
            }
            // A datagram holds at most 1472 bytes: fewer reports than a batch.
            reports += self.flush(on_read);
        }
        Ok(reports)
    }
}

/// One message: a name to learn, a report to hand out, or something to count and skip.
fn handle(
    c: &mut Counters,
    names: &mut Names,
    trackers: &[String],
    m: &Message<'_>,
    received_ns: u64,
    udp: bool,
) -> Result<Option<Event>, Lost> {
    c.messages += 1;
    let h = m.header;
    let slot = usize::try_from(h.sender).ok().filter(|i| *i < MAX_IDS);
    match h.kind {
        wire::SENDER_DESCRIPTION | wire::TYPE_DESCRIPTION => {
            let Ok(name) = wire::description_name(m.payload) else {
                c.malformed += 1;
                return Ok(None);
            };
            let Some(id) = slot else {
                c.id_out_of_range += 1;
                return Ok(None);
            };
            c.descriptions += 1;
            if h.kind == wire::SENDER_DESCRIPTION {
                names.senders[id] = trackers.iter().position(|t| t.as_bytes() == name);
            } else {
                names.types[id] = match name {
                    n if n == POS_QUAT.as_bytes() => Some(Kind::Pose),
                    n if n == VELOCITY.as_bytes() => Some(Kind::Velocity),
                    _ => None,
                };
            }
            Ok(None)
        }
        wire::DISCONNECT => Err(Lost::Disconnect),
        k if k < 0 => {
            c.system_ignored += 1;
            Ok(None)
        }
        k => {
            let Some(kind) = names.types.get(k as usize).copied().flatten() else {
                c.unknown_type += 1;
                return Ok(None);
            };
            let Some(tracker) = slot.and_then(|i| names.senders[i]) else {
                c.other_sender += 1;
                return Ok(None);
            };
            let report = match kind {
                Kind::Pose => PosQuat::decode(m.payload).map(Report::Pose),
                Kind::Velocity => Velocity::decode(m.payload).map(Report::Velocity),
            };
            // A time stamp with a microsecond field of a second or more is no time stamp.
            let (Ok(report), true) = (report, h.tv_usec < 1_000_000) else {
                c.malformed += 1;
                return Ok(None);
            };
            c.reports += 1;
            Ok(Some(Event { tracker, report, server_time_ns: h.time_ns(), received_ns, udp }))
        }
    }
}

fn unspecified(addr: SocketAddr) -> IpAddr {
    if addr.is_ipv4() { Ipv4Addr::UNSPECIFIED.into() } else { std::net::Ipv6Addr::UNSPECIFIED.into() }
}

/// `poll(2)` on the given descriptors (negative ones ignored), retried on EINTR.
fn poll(pfds: &mut [libc::pollfd], timeout: Duration) -> std::io::Result<usize> {
    let ts = libc::timespec {
        tv_sec: timeout.as_secs() as libc::time_t,
        tv_nsec: timeout.subsec_nanos() as libc::c_long,
    };
    loop {
        // SAFETY: valid pollfds for the slice's length, a valid timespec, no signal mask.
        let n = unsafe { libc::ppoll(pfds.as_mut_ptr(), pfds.len() as libc::nfds_t, &ts, std::ptr::null()) };
        if n >= 0 {
            return Ok(n as usize);
        }
        let e = std::io::Error::last_os_error();
        if e.kind() != ErrorKind::Interrupted {
            return Err(e);
        }
    }
}

fn wait_readable(fd: i32, timeout: Duration) -> std::io::Result<bool> {
    Ok(poll(&mut [libc::pollfd { fd, events: libc::POLLIN, revents: 0 }], timeout)? > 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn server_strings() {
        let s = Server::parse("tcp://vicon.lab:3884").unwrap();
        assert_eq!((s.host.as_str(), s.port, s.tcp_only), ("vicon.lab", 3884, true));
        let s = Server::parse("192.168.1.5").unwrap();
        assert_eq!((s.host.as_str(), s.port, s.tcp_only), ("192.168.1.5", 3883, false));
        for bad in ["", "tcp://", "host:0", "host:99999", "host:x", "udp://host"] {
            assert!(Server::parse(bad).is_err(), "{bad}");
        }
    }

    fn desc(kind: i32, id: i32, name: &str) -> Vec<u8> {
        let mut p = Vec::new();
        wire::description_payload(&mut p, name);
        let mut v = Vec::new();
        wire::encode(&mut v, Header { kind, sender: id, ..Default::default() }, &p, 0);
        v
    }

    fn run(c: &mut Counters, names: &mut Names, bytes: &[u8]) -> Vec<Event> {
        let trackers = ["Robot".to_string(), "Box".to_string()];
        let mut out = Vec::new();
        let mut rest = bytes;
        while !rest.is_empty() {
            let (m, next) = wire::split(rest).unwrap();
            if let Some(e) = handle(c, names, &trackers, &m, 0, false).unwrap() {
                out.push(e);
            }
            rest = next;
        }
        out
    }

    #[test]
    fn reports_are_known_by_the_servers_names_not_its_ids() {
        let (mut c, mut names) = (Counters::default(), Names::new());
        let pose = PosQuat { sensor: 0, pos: [1.0, 2.0, 3.0], quat: [0.0, 0.0, 0.0, 1.0] };
        let report = |sender, kind| {
            let mut v = Vec::new();
            let h = Header { sender, kind, tv_sec: 10, tv_usec: 5, ..Default::default() };
            wire::encode(&mut v, h, &pose.encode(0x77), 0x77);
            v
        };
        let mut bytes = [report(4, 9)].concat(); // before any description: skipped
        bytes.extend(desc(wire::SENDER_DESCRIPTION, 4, "Box"));
        bytes.extend(desc(wire::SENDER_DESCRIPTION, 2, "Somebody"));
        bytes.extend(desc(wire::TYPE_DESCRIPTION, 9, POS_QUAT));
        bytes.extend(desc(wire::TYPE_DESCRIPTION, 3, "vrpn_Tracker Acceleration"));
        bytes.extend(report(4, 9));
        bytes.extend(report(2, 9));
        bytes.extend(report(4, 3));
        let events = run(&mut c, &mut names, &bytes);
        assert_eq!(events.len(), 1);
        assert_eq!(events[0].tracker, 1);
        assert_eq!(events[0].report, Report::Pose(pose));
        assert_eq!(events[0].server_time_ns, 10_000_005_000);
        assert_eq!((c.unknown_type, c.other_sender, c.descriptions, c.reports), (2, 1, 4, 1));
    }

    #[test]
    fn a_wrong_sized_report_is_malformed_and_a_disconnect_ends_the_connection() {
        let (mut c, mut names) = (Counters::default(), Names::new());
        let mut bytes = desc(wire::SENDER_DESCRIPTION, 0, "Robot");
        bytes.extend(desc(wire::TYPE_DESCRIPTION, 0, POS_QUAT));
        wire::encode(&mut bytes, Header::default(), &[0; 40], 0);
        wire::encode(
            &mut bytes,
            Header { kind: wire::UDP_DESCRIPTION, ..Default::default() },
            b"1.2.3.4\0",
            0,
        );
        wire::encode(
            &mut bytes,
            Header { sender: 5000, kind: wire::SENDER_DESCRIPTION, ..Default::default() },
            b"\0\0\0\x02a\0",
            0,
        );
        assert!(run(&mut c, &mut names, &bytes).is_empty());
        assert_eq!((c.malformed, c.system_ignored, c.id_out_of_range), (1, 1, 1));
        let mut d = Vec::new();
        wire::encode(&mut d, Header { kind: wire::DISCONNECT, ..Default::default() }, &[], 0);
        let (m, _) = wire::split(&d).unwrap();
        assert!(matches!(handle(&mut c, &mut names, &[], &m, 0, false), Err(Lost::Disconnect)));
    }
}
