//! The host side: requests over a [`Link`], each reply awaited within a bounded time and checked.
//!
//! The protocol has no request ids, so a reply that comes after its request timed out would be
//! taken for the next request's. The host therefore counts the replies it is owed: before it
//! asks again, it waits for the late ones (up to four reply timeouts after they became owed)
//! and drops them, so the first line after a request is that request's; a caller's deadline
//! that comes first defers the request rather than give them up. A request the device never answers (it
//! ignores one garbled on the way) is given up after that wait. Lines nobody asked for (an error
//! answer to a `c` or a `w`) are dropped and counted before each query; one that arrives during
//! a query is an error text, which the reply check refuses.

use std::time::{Duration, Instant};

use crate::link::Link;
use crate::protocol::{
    HOST_LINE_ENDS, Line, LineReader, ReplyError, Request, encode_request, parse_feedback, reply_text,
};

/// Why a request failed.
#[derive(Debug, thiserror::Error)]
pub enum HostError {
    #[error("the link failed: {0}")]
    Link(#[from] std::io::Error),
    #[error("no reply within {0:?}")]
    Timeout(Duration),
    #[error("bad reply: {0}")]
    Reply(#[from] ReplyError),
}

impl HostError {
    /// The device cannot be reached any more (as opposed to one lost or garbled reply).
    pub fn is_link(&self) -> bool {
        matches!(self, HostError::Link(_))
    }
}

/// What went wrong on the link, counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct HostCounters {
    pub requests: u64,
    pub replies: u64,
    pub timeouts: u64,
    pub bad_checksum: u64,
    pub refused: u64,
    pub malformed: u64,
    /// Lines that came unasked (or late) and were dropped.
    pub unexpected_lines: u64,
    pub overlong_lines: u64,
    pub resyncs: u64,
    /// Owed replies that never came (their requests were lost on the way).
    pub abandoned_replies: u64,
    /// Requests not sent because the caller's deadline came while replies were still owed.
    pub deferred: u64,
}

impl HostCounters {
    /// Adds another link's counts (a link opened again starts from zero).
    pub fn add(&mut self, o: &HostCounters) {
        let HostCounters {
            requests,
            replies,
            timeouts,
            bad_checksum,
            refused,
            malformed,
            unexpected_lines,
            overlong_lines,
            resyncs,
            abandoned_replies,
            deferred,
        } = *o;
        self.requests += requests;
        self.replies += replies;
        self.timeouts += timeouts;
        self.bad_checksum += bad_checksum;
        self.refused += refused;
        self.malformed += malformed;
        self.unexpected_lines += unexpected_lines;
        self.overlong_lines += overlong_lines;
        self.resyncs += resyncs;
        self.abandoned_replies += abandoned_replies;
        self.deferred += deferred;
    }
}

pub struct Host<L> {
    link: L,
    reader: LineReader,
    checksum: bool,
    timeout: Duration,
    /// Replies owed by the device for requests that timed out, and since when.
    owed: u32,
    owed_since: Instant,
    /// No wait goes past this (the caller's cycle must end in time), whatever the timeouts.
    deadline: Option<Instant>,
    reply: Line,
    counters: HostCounters,
}

impl<L: Link> Host<L> {
    /// `checksum`: every request carries one, so the device checksums its replies and ignores
    /// a request garbled on the way.
    pub fn new(link: L, checksum: bool, reply_timeout: Duration) -> Self {
        Self {
            link,
            reader: LineReader::new(HOST_LINE_ENDS),
            checksum,
            timeout: reply_timeout,
            owed: 0,
            owed_since: Instant::now(),
            deadline: None,
            reply: Line::default(),
            counters: HostCounters::default(),
        }
    }

    /// How long a reply may take from now on. Replies already owed keep the time they were
    /// given (four of the timeout they were asked under): a shorter one would take a late reply
    /// to an earlier request for a later request's.
    pub fn set_reply_timeout(&mut self, reply_timeout: Duration) {
        if self.owed > 0 && reply_timeout < self.timeout {
            self.owed_since += 4 * (self.timeout - reply_timeout);
        }
        self.timeout = reply_timeout;
    }

    /// Bounds every wait until `deadline` (`None`: only the reply timeouts bound them); a
    /// request that cannot be answered by then fails as a timeout.
    pub fn set_deadline(&mut self, deadline: Option<Instant>) {
        self.deadline = deadline;
    }

    fn until(&self, wait: Duration) -> Instant {
        let at = Instant::now() + wait;
        self.deadline.map_or(at, |d| d.min(at))
    }

    pub fn counters(&self) -> HostCounters {
        HostCounters { overlong_lines: self.reader.overlong, ..self.counters }
    }

    /// Sends requests that have no reply, in one write.
    pub fn send(&mut self, reqs: &[Request]) -> Result<(), HostError> {
        let mut out = Line::default();
        for r in reqs {
            encode_request(r, self.checksum, &mut out).map_err(|_| ReplyError::Malformed)?;
        }
        self.counters.requests += reqs.len() as u64;
        self.link.send(out.bytes())?;
        Ok(())
    }

    /// Sends a request that has a reply and returns the reply's text.
    pub fn query(&mut self, req: &Request) -> Result<&str, HostError> {
        debug_assert!(req.has_reply());
        self.settle()?;
        self.send(std::slice::from_ref(req))?;
        let deadline = self.until(self.timeout);
        let mut buf = [0u8; 256];
        let mut got = false;
        while !got {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                self.counters.timeouts += 1;
                if self.owed == 0 {
                    self.owed_since = Instant::now();
                }
                self.owed += 1;
                return Err(HostError::Timeout(self.timeout));
            }
            let n = self.link.recv(&mut buf, left)?;
            let (reply, counters) = (&mut self.reply, &mut self.counters);
            self.reader.push(&buf[..n], |line| {
                if got {
                    counters.unexpected_lines += 1; // a second line to one request
                } else {
                    *reply = Line::from_bytes(line).unwrap_or_default();
                    got = true;
                }
            });
        }
        self.counters.replies += 1;
        match reply_text(self.reply.bytes(), self.checksum) {
            Ok(_) => Ok(reply_text(self.reply.bytes(), self.checksum).unwrap_or_default()),
            Err(e) => {
                match e {
                    ReplyError::BadChecksum | ReplyError::MissingChecksum | ReplyError::NotText => {
                        self.counters.bad_checksum += 1
                    }
                    ReplyError::Refused => self.counters.refused += 1,
                    ReplyError::Malformed => self.counters.malformed += 1,
                }
                Err(e.into())
            }
        }
    }

    /// `f <axis>`: position [turns] and velocity [turns/s].
    pub fn feedback(&mut self, axis: u8) -> Result<(f32, f32), HostError> {
        let text = self.query(&Request::Feedback { axis })?;
        match parse_feedback(text) {
            Ok(f) => Ok(f),
            Err(e) => {
                self.counters.malformed += 1;
                Err(e.into())
            }
        }
    }

    /// `r <property>`, parsed.
    pub fn read<T: std::str::FromStr>(&mut self, property: &str) -> Result<T, HostError> {
        let text = self.query(&Request::Read(property))?;
        text.trim().parse().map_err(|_| {
            self.counters.malformed += 1;
            HostError::Reply(ReplyError::Malformed)
        })
    }

    /// Drops lines that came unasked, and waits for the replies still owed, dropping them too.
    /// Owed replies are given up four reply timeouts after they became owed; a caller's deadline
    /// that comes first defers the request instead (sent now, the late reply would be taken
    /// for it).
    fn settle(&mut self) -> Result<(), HostError> {
        let mut buf = [0u8; 256];
        if self.owed > 0 {
            self.counters.resyncs += 1;
        }
        let abandon_at = self.owed_since + 4 * self.timeout;
        let owed_until = self.deadline.map_or(abandon_at, |d| d.min(abandon_at));
        let noise_until = self.until(4 * self.timeout);
        loop {
            let wait = if self.owed > 0 {
                owed_until.saturating_duration_since(Instant::now())
            } else {
                Duration::ZERO
            };
            let n = self.link.recv(&mut buf, wait)?;
            if n == 0 {
                break;
            }
            let (owed, counters) = (&mut self.owed, &mut self.counters);
            self.reader.push(&buf[..n], |_| {
                counters.unexpected_lines += 1;
                *owed = owed.saturating_sub(1);
            });
            let now = Instant::now();
            if self.owed == 0 && now >= noise_until {
                // Bytes that never stop (noise on a UART, a wrong baud rate): no quiet line.
                self.counters.timeouts += 1;
                return Err(HostError::Timeout(self.timeout));
            }
            if self.owed > 0 && now >= owed_until {
                break;
            }
        }
        if self.owed > 0 {
            if Instant::now() < abandon_at {
                self.counters.deferred += 1;
                return Err(HostError::Timeout(self.timeout));
            }
            self.counters.abandoned_replies += self.owed as u64;
            self.owed = 0;
            self.reader.reset();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests;
