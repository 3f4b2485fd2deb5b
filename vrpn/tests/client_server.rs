//! The client against the in-repo test server, over real sockets on loopback: both connection
//! modes, and each way a server can misbehave.

use std::sync::atomic::AtomicBool;
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use vrpn::client::{Connection, Event, Lost, Report, Server};
use vrpn::server::{BodyReport, Fault, TestServer};
use vrpn::tracker::{PosQuat, Velocity};

fn clock() -> u64 {
    static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    START.get_or_init(Instant::now).elapsed().as_nanos() as u64
}

/// Report `n` of the robot (body 0) and an obstacle (body 1).
fn reports(n: usize) -> Vec<BodyReport> {
    let yaw = n as f64 * 0.01;
    let q = [0.0, 0.0, (yaw / 2.0).sin(), (yaw / 2.0).cos()];
    let robot = PosQuat { sensor: 0, pos: [n as f64 * 1e-3, 2.0, 0.1], quat: q };
    let velocity = Velocity { sensor: 0, vel: [0.33, 0.0, 0.0], quat: [0.0, 0.0, 0.0, 1.0], quat_dt: 0.01 };
    let obstacle = PosQuat { sensor: 0, pos: [-1.0, -1.0, 0.0], quat: [0.0, 0.0, 0.0, 1.0] };
    vec![
        BodyReport { body: 0, pose: robot, velocity: Some(velocity) },
        BodyReport { body: 1, pose: obstacle, velocity: None },
    ]
}

/// A server on its own thread: `sends` reports at 330 Hz counted from its first client on, with
/// `faults` injected before the given send, then it closes. Returns its port, and how many
/// clients it had.
fn spawn(faults: Vec<(usize, Fault)>, sends: usize) -> (u16, JoinHandle<u64>) {
    let (tx, rx) = mpsc::channel();
    let handle = std::thread::spawn(move || {
        let mut server = TestServer::bind("127.0.0.1", 0, &["Robot", "Obstacle"]).unwrap();
        tx.send(server.port()).unwrap();
        let give_up = Instant::now() + Duration::from_secs(20);
        let mut n = 0;
        while n < sends && Instant::now() < give_up {
            server.service();
            if server.accepted > 0 && server.peers().0 == 0 {
                break; // its client is gone
            }
            if server.peers().0 > 0 {
                if let Some((_, f)) = faults.iter().find(|(at, _)| *at == n) {
                    server.inject(*f);
                }
                server.send(n as u64 * 3030, &reports(n));
                n += 1;
            }
            std::thread::sleep(Duration::from_micros(3030));
        }
        server.accepted
    });
    (rx.recv().unwrap(), handle)
}

/// How long a test waits at most for the server to finish its sends and close: a guard against
/// a hang, past the server's own give-up (20 s), never a bound a working pair must meet (a
/// machine that stalls the server's thread only makes the sends take longer, and the tests
/// wait for the connection's end, not for a time).
const HANG_GUARD: Duration = Duration::from_secs(30);

fn connect(port: u16, tcp_only: bool) -> Connection {
    let s = Server { host: "127.0.0.1".into(), port, tcp_only };
    Connection::open(&s, &["Robot".into()], Duration::from_secs(5), clock, &AtomicBool::new(false))
        .expect("connects")
}

/// Polls until the connection ends or `until`; the events and how it ended.
fn drain(c: &mut Connection, until: Instant) -> (Vec<Event>, Option<Lost>) {
    let mut events = Vec::new();
    while Instant::now() < until {
        if let Err(e) = c.poll(Duration::from_millis(20), |batch| events.extend_from_slice(batch)) {
            return (events, Some(e));
        }
    }
    (events, None)
}

fn robot_x(e: &Event) -> Option<f64> {
    match e.report {
        Report::Pose(p) => Some(p.pos[0]),
        Report::Velocity(_) => None,
    }
}

fn every_report_arrives_intact(tcp_only: bool) {
    let (port, server) = spawn(vec![], 300);
    let mut c = connect(port, tcp_only);
    assert_eq!(c.has_udp(), !tcp_only);
    let (events, lost) = drain(&mut c, Instant::now() + HANG_GUARD);
    assert!(matches!(lost, Some(Lost::Closed)), "the server's end, nothing before: {lost:?}");
    let xs: Vec<f64> = events.iter().filter_map(robot_x).collect();
    // The client connected before the first send: all 300, in order, bit for bit.
    assert_eq!(xs.len(), 300, "poses received");
    for (n, x) in xs.iter().enumerate() {
        assert_eq!(*x, n as f64 * 1e-3);
    }
    let first = events.iter().find(|e| robot_x(e).is_some()).unwrap();
    let yaw_q = reports(0)[0].pose.quat;
    assert_eq!(first.report, Report::Pose(PosQuat { sensor: 0, pos: [0.0, 2.0, 0.1], quat: yaw_q }));
    assert_eq!(events.iter().filter(|e| matches!(e.report, Report::Velocity(_))).count(), 300);
    assert!(events.iter().all(|e| e.tracker == 0));
    // Reports sent before the client's UDP description arrived went over TCP (how many depends
    // on how the two threads were scheduled); from the first over UDP on, all went by UDP.
    match events.iter().position(|e| e.udp) {
        Some(first) => assert!(!tcp_only && events[first..].iter().all(|e| e.udp), "back to TCP"),
        None => assert!(tcp_only, "no report over UDP"),
    }
    assert_eq!(events[2].server_time_ns, 3_030_000, "the server's time stamp of send 1");
    let k = c.counters();
    // Per send and body: a decoy sender's report and an unknown type; and the obstacle nobody
    // asked for.
    assert_eq!((k.other_sender, k.unknown_type, k.malformed, k.truncated), (900, 600, 0, 0));
    assert_eq!(server.join().unwrap(), 1);
}

#[test]
fn tcp_mode_delivers_every_report() {
    every_report_arrives_intact(true);
}

#[test]
fn default_mode_connects_back_and_reports_over_udp() {
    every_report_arrives_intact(false);
}

#[test]
fn a_truncated_datagram_is_counted_and_the_stream_goes_on() {
    let (port, server) = spawn(vec![(50, Fault::TruncatedDatagram)], 100);
    let mut c = connect(port, false);
    let (events, lost) = drain(&mut c, Instant::now() + HANG_GUARD);
    assert!(matches!(lost, Some(Lost::Closed)), "the server's end, nothing before: {lost:?}");
    assert_eq!(c.counters().truncated, 1);
    // The cut removed the datagram's last message (the obstacle's pose), not the robot's.
    assert_eq!(events.iter().filter_map(robot_x).count(), 100);
    server.join().unwrap();
}

#[test]
fn an_oversized_message_is_skipped_and_the_stream_goes_on() {
    let (port, server) = spawn(vec![(50, Fault::Oversized)], 100);
    let mut c = connect(port, true);
    let (events, lost) = drain(&mut c, Instant::now() + HANG_GUARD);
    assert!(matches!(lost, Some(Lost::Closed)), "the server's end, nothing before: {lost:?}");
    assert_eq!(c.counters().oversized, 1);
    assert_eq!(events.iter().filter_map(robot_x).count(), 100);
    server.join().unwrap();
}

#[test]
fn garbage_on_the_stream_ends_the_connection() {
    let (port, server) = spawn(vec![(20, Fault::Garbage)], 40);
    let mut c = connect(port, true);
    let (events, lost) = drain(&mut c, Instant::now() + HANG_GUARD);
    assert!(matches!(lost, Some(Lost::Garbage(_))), "{lost:?}");
    assert_eq!(events.iter().filter_map(robot_x).count(), 20);
    server.join().unwrap();
}

#[test]
fn a_disconnect_message_and_a_closed_socket_end_the_connection() {
    for (fault, tcp_only) in [(Fault::Disconnect, true), (Fault::Close, false)] {
        let (port, server) = spawn(vec![(10, fault)], 30);
        let mut c = connect(port, tcp_only);
        let (events, lost) = drain(&mut c, Instant::now() + HANG_GUARD);
        match fault {
            Fault::Disconnect => assert!(matches!(lost, Some(Lost::Disconnect)), "{lost:?}"),
            _ => assert!(matches!(lost, Some(Lost::Closed)), "{lost:?}"),
        }
        let xs: Vec<(f64, bool)> = events.iter().filter_map(|e| robot_x(e).map(|x| (x, e.udp))).collect();
        assert_eq!(xs.len(), 10, "{fault:?} {xs:?}");
        server.join().unwrap();
    }
}

/// A client held up (a machine stall) reads what piled up at once: the reports before the end of
/// the connection in the same read are handed out, over TCP and over UDP.
#[test]
fn a_client_held_up_gets_every_report_before_the_end() {
    for (fault, tcp_only, sends) in
        [(Some(Fault::Garbage), true, 40), (Some(Fault::Disconnect), true, 40), (None, false, 100)]
    {
        // The fault (if any) after 20 reports; without one, the server closes after its sends.
        let faults = fault.map(|f| vec![(20, f)]).unwrap_or_default();
        let (port, server) = spawn(faults, sends);
        let mut c = connect(port, tcp_only);
        // Everything the server will send is waiting before the first poll.
        server.join().unwrap();
        let (events, lost) = drain(&mut c, Instant::now() + HANG_GUARD);
        assert!(lost.is_some(), "{fault:?}: the connection did not end");
        let expected = if fault.is_some() { 20 } else { sends };
        assert_eq!(events.iter().filter_map(robot_x).count(), expected, "{fault:?} {lost:?}");
    }
}

#[test]
fn a_server_that_stops_mid_message_never_holds_a_poll_past_its_timeout() {
    let (port, server) = spawn(vec![(10, Fault::StallMidMessage(Duration::from_millis(500)))], 20);
    let mut c = connect(port, true);
    let mut events = Vec::new();
    let mut longest = Duration::ZERO;
    let until = Instant::now() + HANG_GUARD;
    while Instant::now() < until {
        let t = Instant::now();
        let polled = c.poll(Duration::from_millis(10), |batch| events.extend_from_slice(batch));
        longest = longest.max(t.elapsed());
        if let Err(e) = polled {
            assert!(matches!(e, Lost::Closed), "{e:?}");
            break;
        }
    }
    // A poll returns at its timeout (plus scheduling), never waiting out the 500 ms stall; this
    // bound is loose on purpose, for a machine that pauses.
    assert!(longest < Duration::from_millis(400), "a poll took {longest:?}");
    // The message cut in two arrived whole once the rest came.
    assert_eq!(events.iter().filter_map(robot_x).count(), 20);
    server.join().unwrap();
}

#[test]
fn nobody_listening_is_a_timeout_not_a_hang() {
    let free = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    for tcp_only in [true, false] {
        let s = Server { host: "127.0.0.1".into(), port: free, tcp_only };
        let t = Instant::now();
        assert!(
            Connection::open(
                &s,
                &["Robot".into()],
                Duration::from_millis(300),
                clock,
                &AtomicBool::new(false)
            )
            .is_err()
        );
        assert!(t.elapsed() < Duration::from_secs(3), "{:?}", t.elapsed());
    }
}

#[test]
fn a_cancelled_connection_attempt_returns_at_once() {
    let free = std::net::UdpSocket::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let s = Server { host: "127.0.0.1".into(), port: free, tcp_only: false };
    let cancel = AtomicBool::new(true);
    let t = Instant::now();
    let e = Connection::open(&s, &["Robot".into()], Duration::from_secs(30), clock, &cancel).err().unwrap();
    assert!(matches!(e, vrpn::client::ConnectError::Cancelled), "{e}");
    assert!(t.elapsed() < Duration::from_secs(2), "{:?}", t.elapsed());
}

#[test]
fn datagrams_from_another_address_are_dropped() {
    // The test server listens on 127.0.0.1; a second sender on 127.0.0.2 aims at the client's
    // report port with a perfect copy of a report.
    let (port, server) = spawn(vec![], 200);
    let mut c = connect(port, false);
    let mut events = Vec::new();
    let mut foreign_sent = 0;
    let until = Instant::now() + HANG_GUARD;
    let intruder = std::net::UdpSocket::bind("127.0.0.2:0").unwrap();
    while Instant::now() < until {
        match c.poll(Duration::from_millis(5), |batch| events.extend_from_slice(batch)) {
            Err(Lost::Closed) => break,
            Err(e) => panic!("{e}"),
            Ok(_) => {}
        }
        if let Some(to) = c.report_port() {
            let mut d = Vec::new();
            let h = vrpn::wire::Header { sender: 1, kind: 2, ..Default::default() };
            vrpn::wire::encode(&mut d, h, &reports(0)[0].pose.encode(0), 0);
            intruder.send_to(&d, ("127.0.0.1", to)).unwrap();
            foreign_sent += 1;
        }
    }
    assert!(foreign_sent > 10);
    assert!(c.counters().foreign_datagrams > 0, "{:?}", c.counters());
    assert_eq!(events.iter().filter_map(robot_x).count(), 200, "only the server's reports");
    server.join().unwrap();
}
