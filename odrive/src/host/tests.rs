//! The host against a scripted device: replies on time, late, garbled, split across reads, and
//! lines nobody asked for.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use super::*;
use crate::protocol::{Parsed, encode_reply, parse_request};

/// Answers each request line with `answer(line) -> (delay, bytes)`, delivered after the delay,
/// and in pieces of `chunk` bytes (partial reads).
struct Scripted<F> {
    answer: F,
    inbox: VecDeque<(Instant, Vec<u8>)>,
    sent: Vec<String>,
    chunk: usize,
}

impl<F: FnMut(&str) -> Option<(Duration, Vec<u8>)>> Link for Scripted<F> {
    fn send(&mut self, bytes: &[u8]) -> std::io::Result<()> {
        for line in std::str::from_utf8(bytes).unwrap().split_terminator('\n') {
            self.sent.push(line.to_string());
            if let Some((delay, reply)) = (self.answer)(line) {
                self.inbox.push_back((Instant::now() + delay, reply));
            }
        }
        Ok(())
    }

    fn recv(&mut self, buf: &mut [u8], timeout: Duration) -> std::io::Result<usize> {
        let deadline = Instant::now() + timeout;
        loop {
            // Due by this wait's deadline, whenever this thread looks: a machine pause never
            // turns a late reply into one in time.
            if let Some((due, bytes)) = self.inbox.front_mut()
                && *due <= Instant::now().min(deadline)
            {
                let n = bytes.len().min(self.chunk).min(buf.len());
                buf[..n].copy_from_slice(&bytes[..n]);
                bytes.drain(..n);
                if bytes.is_empty() {
                    self.inbox.pop_front();
                }
                return Ok(n);
            }
            if Instant::now() >= deadline {
                return Ok(0);
            }
            std::thread::sleep(Duration::from_micros(100));
        }
    }
}

/// Long against a machine pause: a late reply (two timeouts) must not arrive while this thread
/// is held, or it would be read as an answer in time.
const TIMEOUT: Duration = Duration::from_millis(50);

/// A device that answers `f` with the axis number as its position and `r` with the
/// property's length, checksummed when asked.
fn reply_to(line: &str) -> Option<Vec<u8>> {
    let (Parsed::Request(req), cs) = parse_request(line.as_bytes())? else { return None };
    let text = match req {
        Request::Feedback { axis } => format!("{axis}.000000 0.500000"),
        Request::Read(p) => format!("{}", p.len()),
        _ => return None,
    };
    Some(encode_reply(&text, cs).bytes().to_vec())
}

fn host<F: FnMut(&str) -> Option<(Duration, Vec<u8>)>>(answer: F, chunk: usize) -> Host<Scripted<F>> {
    Host::new(Scripted { answer, inbox: VecDeque::new(), sent: Vec::new(), chunk }, true, TIMEOUT)
}

#[test]
fn replies_split_across_reads_are_reassembled_and_checked() {
    let mut h = host(|l| reply_to(l).map(|r| (Duration::ZERO, r)), 3);
    assert_eq!(h.feedback(1).unwrap(), (1.0, 0.5));
    assert_eq!(h.read::<u32>("axis0.error").unwrap(), 11);
    // What went out, byte for byte: each request checksummed.
    // The checksums, XORed by hand outside this code: 119 and 55.
    assert_eq!(h.link.sent, ["f 1*119", "r axis0.error*55"]);
    assert_eq!(h.counters().replies, 2);
}

/// A device whose first reply comes two timeouts late, every later one on time.
fn first_reply_late() -> Host<Scripted<impl FnMut(&str) -> Option<(Duration, Vec<u8>)>>> {
    let mut first = true;
    host(
        move |l| {
            let delay = if std::mem::take(&mut first) { 2 * TIMEOUT } else { Duration::ZERO };
            reply_to(l).map(|r| (delay, r))
        },
        64,
    )
}

#[test]
fn a_late_reply_is_never_taken_for_the_next_request() {
    let mut h = first_reply_late();
    assert!(matches!(h.feedback(0), Err(HostError::Timeout(_))));
    // Asked next for axis 1, the host must not return axis 0's late reply.
    assert_eq!(h.feedback(1).unwrap(), (1.0, 0.5));
    let c = h.counters();
    assert_eq!((c.timeouts, c.unexpected_lines, c.resyncs, c.abandoned_replies), (1, 1, 1, 0));
}

#[test]
fn a_reply_that_never_comes_is_given_up_after_four_timeouts() {
    let mut n = 0;
    let mut h = host(
        move |l| {
            n += 1;
            (n > 1).then(|| reply_to(l).map(|r| (Duration::ZERO, r))).flatten()
        },
        64,
    );
    assert!(matches!(h.feedback(0), Err(HostError::Timeout(_))));
    let start = Instant::now();
    assert_eq!(h.feedback(1).unwrap(), (1.0, 0.5));
    assert!(start.elapsed() >= 4 * TIMEOUT, "waited for the owed reply first");
    assert_eq!(h.counters().abandoned_replies, 1);
}

#[test]
fn garbled_and_refused_replies_are_errors_and_the_next_request_is_clean() {
    let mut n = 0;
    let mut h = host(
        move |l| {
            n += 1;
            let reply = match n {
                1 => b"0.000000 0.500000*1\r\n".to_vec(), // wrong checksum
                2 => b"0.000000 0.500000\r\n".to_vec(),   // none, though asked
                3 => encode_reply("invalid motor 7", true).bytes().to_vec(),
                4 => encode_reply("1.0 nan", true).bytes().to_vec(),
                _ => reply_to(l)?,
            };
            Some((Duration::ZERO, reply))
        },
        64,
    );
    assert!(matches!(h.feedback(0), Err(HostError::Reply(ReplyError::BadChecksum))));
    assert!(matches!(h.feedback(0), Err(HostError::Reply(ReplyError::MissingChecksum))));
    assert!(matches!(h.feedback(0), Err(HostError::Reply(ReplyError::Refused))));
    assert!(matches!(h.feedback(0), Err(HostError::Reply(ReplyError::Malformed))));
    assert_eq!(h.feedback(1).unwrap(), (1.0, 0.5));
    let c = h.counters();
    assert_eq!((c.bad_checksum, c.refused, c.malformed), (2, 1, 1));
}

#[test]
fn an_unasked_line_before_a_query_is_dropped() {
    let mut h = host(|l| reply_to(l).map(|r| (Duration::ZERO, r)), 64);
    // An error answer to a torque command, waiting in the link.
    h.link.inbox.push_back((Instant::now(), encode_reply("invalid motor 9", true).bytes().to_vec()));
    assert_eq!(h.read::<u32>("vbus").unwrap(), 4);
    assert_eq!(h.counters().unexpected_lines, 1);
}

#[test]
fn an_overlong_line_is_counted_and_does_not_become_a_reply() {
    let mut n = 0;
    let mut h = host(
        move |l| {
            n += 1;
            let mut reply = reply_to(l)?;
            if n == 1 {
                reply = [vec![b'7'; 300], b"\r\n".to_vec(), reply].concat();
            }
            Some((Duration::ZERO, reply))
        },
        64,
    );
    assert_eq!(h.feedback(1).unwrap(), (1.0, 0.5));
    assert_eq!(h.counters().overlong_lines, 1);
}

#[test]
fn a_deadline_defers_a_request_while_a_reply_is_owed_and_never_mixes_them_up() {
    let mut h = first_reply_late();
    assert!(matches!(h.feedback(0), Err(HostError::Timeout(_))));
    // A cycle with almost no time left: nothing is sent while axis 0's reply is owed.
    h.set_deadline(Some(Instant::now() + Duration::from_micros(200)));
    let sent = h.link.sent.len();
    assert!(matches!(h.feedback(1), Err(HostError::Timeout(_))));
    assert_eq!(h.link.sent.len(), sent, "no request sent while a reply is owed");
    h.set_deadline(None);
    // The owed reply arrives and is dropped; axis 1 gets its own.
    assert_eq!(h.feedback(1).unwrap(), (1.0, 0.5));
    let c = h.counters();
    assert_eq!((c.deferred, c.abandoned_replies, c.unexpected_lines), (1, 0, 1));
}
