//! The baselines: the same message relayed through three do-nothing processes with the system's
//! pacing and wake-up pattern, over iceoryx2, Unix datagram sockets or UDP loopback.
//!
//! - source: like the mocap bridge, publishes at the capture rate on absolute deadlines;
//! - relay: like the daemon, blocks until a message (or spins around its expected arrival) and
//!   forwards it at once;
//! - sink: like the plant, wakes at its 1 kHz ticks or when a message arrives, and records.

use std::io;
use std::net::UdpSocket;
use std::os::fd::AsRawFd;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};

use iceoryx2::prelude::ZeroCopySend;
use ipc_types::clock::{
    monotonic_ns, sleep_then_spin_until_ns, sleep_until_ns, spin_then_block, wait_readable_until,
};
use ipc_types::services::{Ipc, Receiver, Sender};

use super::Trace;

/// The relayed message: the timestamps so far. `frame == END` ends the run.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("bench::RelayHop1.v1")]
pub struct Hop1(Trace);

/// The same message on the second hop (iceoryx2 needs a type per topic).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("bench::RelayHop2.v1")]
pub struct Hop2(Trace);

ipc_types::message!(Hop1, version 1, topic "bench/relay/hop1", buffer 8, history 0);
ipc_types::message!(Hop2, version 1, topic "bench/relay/hop2", buffer 8, history 0);

pub const END: u64 = u64::MAX;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    Iceoryx2,
    Uds,
    Udp,
}

impl Transport {
    pub const ALL: [Transport; 3] = [Self::Iceoryx2, Self::Uds, Self::Udp];

    pub fn name(self) -> &'static str {
        match self {
            Self::Iceoryx2 => "iceoryx2",
            Self::Uds => "uds",
            Self::Udp => "udp",
        }
    }
}

impl std::str::FromStr for Transport {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Self::ALL.into_iter().find(|t| t.name() == s).ok_or_else(|| format!("unknown transport `{s}`"))
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    Source,
    Relay,
    Sink,
}

impl std::str::FromStr for Role {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "source" => Ok(Self::Source),
            "relay" => Ok(Self::Relay),
            "sink" => Ok(Self::Sink),
            other => Err(format!("unknown role `{other}`")),
        }
    }
}

fn to_bytes(t: &Trace) -> [u8; 48] {
    let mut b = [0u8; 48];
    for (i, v) in [
        t.frame,
        t.capture_ns,
        t.source_publish_ns,
        t.relay_receive_ns,
        t.relay_publish_ns,
        t.sink_receive_ns,
    ]
    .iter()
    .enumerate()
    {
        b[i * 8..i * 8 + 8].copy_from_slice(&v.to_le_bytes());
    }
    b
}

fn from_bytes(b: &[u8; 48]) -> Trace {
    let f = |i: usize| u64::from_le_bytes(b[i * 8..i * 8 + 8].try_into().unwrap());
    Trace {
        frame: f(0),
        capture_ns: f(1),
        source_publish_ns: f(2),
        relay_receive_ns: f(3),
        relay_publish_ns: f(4),
        sink_receive_ns: f(5),
    }
}

/// One direction of a hop: what a role writes to and reads from.
enum Out {
    Iox1(Sender<Hop1>),
    Iox2(Sender<Hop2>),
    Socket(Socket),
}

enum In {
    Iox1(Receiver<Hop1>),
    Iox2(Receiver<Hop2>),
    Socket(Socket),
}

enum Socket {
    Uds(UnixDatagram, Option<PathBuf>),
    Udp(UdpSocket, Option<std::net::SocketAddr>),
}

impl Out {
    fn send(&self, t: &Trace) -> io::Result<()> {
        let e = |e: ipc_types::services::IpcError| io::Error::other(e.to_string());
        match self {
            Out::Iox1(s) => s.send(&Hop1(*t)).map(|_| ()).map_err(e),
            Out::Iox2(s) => s.send(&Hop2(*t)).map(|_| ()).map_err(e),
            Out::Socket(Socket::Uds(sock, Some(to))) => sock.send_to(&to_bytes(t), to).map(|_| ()),
            Out::Socket(Socket::Udp(sock, Some(to))) => sock.send_to(&to_bytes(t), to).map(|_| ()),
            Out::Socket(_) => Err(io::Error::other("socket without a destination")),
        }
    }
}

impl In {
    /// A message if one is waiting, without blocking.
    fn try_recv(&self) -> io::Result<Option<Trace>> {
        let e = |e: ipc_types::services::IpcError| io::Error::other(e.to_string());
        let mut buf = [0u8; 48];
        let got = match self {
            In::Iox1(r) => return r.receive().map(|m| m.map(|m| m.0)).map_err(e),
            In::Iox2(r) => return r.receive().map(|m| m.map(|m| m.0)).map_err(e),
            In::Socket(Socket::Uds(s, _)) => s.recv(&mut buf),
            In::Socket(Socket::Udp(s, _)) => s.recv(&mut buf),
        };
        match got {
            Ok(48) => Ok(Some(from_bytes(&buf))),
            Ok(_) => Err(io::Error::other("short datagram")),
            Err(err) if err.kind() == io::ErrorKind::WouldBlock => Ok(None),
            Err(err) => Err(err),
        }
    }

    /// Blocks until something is readable or `deadline_ns`.
    fn wait_until(&self, deadline_ns: u64) -> io::Result<()> {
        let e = |e: ipc_types::services::IpcError| io::Error::other(e.to_string());
        match self {
            In::Iox1(r) => r.wait_until(deadline_ns).map(|_| ()).map_err(e),
            In::Iox2(r) => r.wait_until(deadline_ns).map(|_| ()).map_err(e),
            In::Socket(Socket::Uds(s, _)) => wait_readable_until(s.as_raw_fd(), deadline_ns).map(|_| ()),
            In::Socket(Socket::Udp(s, _)) => wait_readable_until(s.as_raw_fd(), deadline_ns).map(|_| ()),
        }
    }
}

/// Where the sockets of a run live: `dir/relay.sock`, `dir/sink.sock`, or UDP ports in
/// `dir/relay.port`, `dir/sink.port`.
fn socket_in(transport: Transport, dir: &Path, me: &str) -> io::Result<Socket> {
    match transport {
        Transport::Uds => {
            let path = dir.join(format!("{me}.sock"));
            let _ = std::fs::remove_file(&path);
            let s = UnixDatagram::bind(&path)?;
            s.set_nonblocking(true)?;
            Ok(Socket::Uds(s, None))
        }
        _ => {
            let s = UdpSocket::bind("127.0.0.1:0")?;
            s.set_nonblocking(true)?;
            std::fs::write(dir.join(format!("{me}.port")), s.local_addr()?.port().to_string())?;
            Ok(Socket::Udp(s, None))
        }
    }
}

fn socket_out(transport: Transport, dir: &Path, to: &str) -> io::Result<Socket> {
    match transport {
        Transport::Uds => Ok(Socket::Uds(UnixDatagram::unbound()?, Some(dir.join(format!("{to}.sock"))))),
        _ => {
            let port: u16 = std::fs::read_to_string(dir.join(format!("{to}.port")))?
                .trim()
                .parse()
                .map_err(io::Error::other)?;
            Ok(Socket::Udp(UdpSocket::bind("127.0.0.1:0")?, Some(([127, 0, 0, 1], port).into())))
        }
    }
}

/// Parameters of a relay process.
pub struct RelayArgs {
    pub transport: Transport,
    pub role: Role,
    pub dir: PathBuf,
    pub rate_hz: f64,
    pub duration_s: f64,
    /// The relay busy-polls from this long before the expected arrival (0: always block).
    pub spin_window_ns: u64,
    /// The sink's tick, like the plant's integrator.
    pub tick_ns: u64,
    /// The source's busy-wait before each deadline, like the bridge's.
    pub pacing_spin_ns: u64,
}

/// Runs one role until the END message; the sink writes `dir/traces.csv`.
pub fn run(a: &RelayArgs) -> anyhow::Result<()> {
    let ipc = if a.transport == Transport::Iceoryx2 { Some(Ipc::new("bench-relay")?) } else { None };
    let ready = |name: &str| std::fs::write(a.dir.join(format!("{name}.ready")), b"");
    match a.role {
        Role::Sink => {
            let input = match &ipc {
                Some(ipc) => In::Iox2(ipc.receiver::<Hop2>()?),
                None => In::Socket(socket_in(a.transport, &a.dir, "sink")?),
            };
            ready("sink")?;
            let mut traces = Vec::with_capacity((a.rate_hz * (a.duration_s + 5.0)) as usize);
            let start = monotonic_ns();
            let mut k = 1;
            'run: loop {
                input.wait_until(start + k * a.tick_ns)?;
                while let Some(mut t) = input.try_recv()? {
                    if t.frame == END {
                        break 'run;
                    }
                    t.sink_receive_ns = monotonic_ns();
                    traces.push(t);
                }
                while monotonic_ns() >= start + k * a.tick_ns {
                    k += 1;
                }
            }
            let mut text = String::from(
                "frame,capture_ns,source_publish_ns,relay_receive_ns,relay_publish_ns,sink_receive_ns\n",
            );
            for t in &traces {
                text.push_str(&format!(
                    "{},{},{},{},{},{}\n",
                    t.frame,
                    t.capture_ns,
                    t.source_publish_ns,
                    t.relay_receive_ns,
                    t.relay_publish_ns,
                    t.sink_receive_ns
                ));
            }
            std::fs::write(a.dir.join("traces.csv"), text)?;
        }
        Role::Relay => {
            let (input, output) = match &ipc {
                Some(ipc) => (In::Iox1(ipc.receiver::<Hop1>()?), Out::Iox2(ipc.sender::<Hop2>()?)),
                None => (
                    In::Socket(socket_in(a.transport, &a.dir, "relay")?),
                    Out::Socket(socket_out(a.transport, &a.dir, "sink")?),
                ),
            };
            ready("relay")?;
            let period_ns = (1e9 / a.rate_hz) as u64;
            let mut last = 0u64;
            let mut pending: Option<Trace> = None;
            loop {
                // The daemon's pose deadline is its longest block; the same wait strategy.
                let deadline = monotonic_ns() + 10_000_000;
                if a.spin_window_ns > 0 && last != 0 {
                    let expected = last + period_ns;
                    spin_then_block(
                        |t| input.wait_until(t).map(|_| true),
                        || {
                            if pending.is_none() {
                                pending = input.try_recv()?;
                            }
                            Ok::<bool, io::Error>(pending.is_some())
                        },
                        expected.saturating_sub(a.spin_window_ns),
                        expected + a.spin_window_ns,
                        deadline,
                    )?;
                } else {
                    input.wait_until(deadline)?;
                }
                while let Some(t) = pending.take().map_or_else(|| input.try_recv(), |t| Ok(Some(t)))? {
                    if t.frame == END {
                        output.send(&t)?;
                        return Ok(());
                    }
                    last = forward(&output, t)?;
                }
            }
        }
        Role::Source => {
            let output = match &ipc {
                Some(ipc) => Out::Iox1(ipc.sender::<Hop1>()?),
                None => Out::Socket(socket_out(a.transport, &a.dir, "relay")?),
            };
            let start = monotonic_ns() + (1e9 / a.rate_hz) as u64;
            let frames = (a.duration_s * a.rate_hz) as u64;
            let mut late = 0u64;
            for n in 0..frames {
                let capture = start + (n as f64 * 1e9 / a.rate_hz).round() as u64;
                sleep_then_spin_until_ns(capture, a.pacing_spin_ns);
                let now = monotonic_ns();
                if now > capture + (1e9 / a.rate_hz) as u64 {
                    late += 1;
                    continue;
                }
                output.send(&Trace {
                    frame: n,
                    capture_ns: capture,
                    source_publish_ns: monotonic_ns(),
                    ..Default::default()
                })?;
            }
            std::fs::write(
                a.dir.join("source.json"),
                format!("{{\"frames_sent\": {}, \"frames_late\": {late}}}", frames - late),
            )?;
            // Give the last message time to arrive before the end marker overtakes nothing.
            sleep_until_ns(monotonic_ns() + 20_000_000);
            output.send(&Trace { frame: END, ..Default::default() })?;
        }
    }
    Ok(())
}

/// Stamps and forwards one message; returns its receive time.
fn forward(output: &Out, mut t: Trace) -> io::Result<u64> {
    t.relay_receive_ns = monotonic_ns();
    t.relay_publish_ns = monotonic_ns();
    output.send(&t)?;
    Ok(t.relay_receive_ns)
}
