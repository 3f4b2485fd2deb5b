//! A link as iceoryx2 is one in this system: one publisher to one subscriber's buffer of a
//! topic's depth. A sample is in the buffer once it has crossed the link (its delay, drawn per
//! sample; never overtaking the one before, as shared memory does not reorder); a full buffer
//! loses its oldest sample (safe overflow); a subscriber that appears gets the publisher's last
//! `history` samples; one that dies loses its buffer. Losses on the way are a fault the
//! schedule may add (they model a lossy transport beneath, never iceoryx2 itself).

use std::collections::VecDeque;

use rand::Rng;
use rand::rngs::StdRng;

/// How long a sample takes to be in the subscriber's buffer (and to wake it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delay {
    Fixed(u64),
    /// Drawn uniformly in `[min, max]` ns per sample.
    Uniform(u64, u64),
}

impl Delay {
    pub fn max_ns(&self) -> u64 {
        match *self {
            Delay::Fixed(d) => d,
            Delay::Uniform(_, hi) => hi,
        }
    }

    fn draw(&self, rng: &mut StdRng) -> u64 {
        match *self {
            Delay::Fixed(d) => d,
            Delay::Uniform(lo, hi) => rng.random_range(lo..=hi),
        }
    }
}

/// A stretch of a link's life the schedule changed: extra delay, or a share of samples lost.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Disturbance {
    pub from_ns: u64,
    pub to_ns: u64,
    pub extra_delay_ns: u64,
    pub loss: f64,
}

/// What a link counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct LinkCounts {
    pub sent: u64,
    /// Lost on the way (a scheduled disturbance).
    pub lost: u64,
    /// Lost to a full buffer (the oldest sample gives way).
    pub overflowed: u64,
    /// In the buffer of a subscriber that was not there (dead, not yet started).
    pub unsubscribed: u64,
    pub taken: u64,
}

pub struct Link<T> {
    depth: usize,
    history: usize,
    delay: Delay,
    disturbances: Vec<Disturbance>,
    in_flight: VecDeque<(u64, T)>,
    buffer: VecDeque<T>,
    /// The publisher's last `history` samples.
    recent: VecDeque<T>,
    last_arrival_ns: u64,
    subscribed: bool,
    pub counts: LinkCounts,
}

impl<T: Copy> Link<T> {
    pub fn new(depth: usize, history: usize, delay: Delay) -> Self {
        Self {
            depth,
            history,
            delay,
            disturbances: Vec::new(),
            in_flight: VecDeque::with_capacity(64),
            buffer: VecDeque::with_capacity(depth + 1),
            recent: VecDeque::with_capacity(history + 1),
            last_arrival_ns: 0,
            subscribed: false,
            counts: LinkCounts::default(),
        }
    }

    pub fn disturb(&mut self, d: Disturbance) {
        self.disturbances.push(d);
    }

    pub fn delay(&self) -> Delay {
        self.delay
    }

    /// The longest a sample can take, disturbances included.
    pub fn max_delay_ns(&self) -> u64 {
        self.delay.max_ns() + self.disturbances.iter().map(|d| d.extra_delay_ns).max().unwrap_or(0)
    }

    /// Published at `now_ns`.
    pub fn send(&mut self, now_ns: u64, sample: T, rng: &mut StdRng) {
        self.counts.sent += 1;
        if self.history > 0 {
            if self.recent.len() == self.history {
                self.recent.pop_front();
            }
            self.recent.push_back(sample);
        }
        if !self.subscribed {
            self.counts.unsubscribed += 1;
            return;
        }
        let mut delay = self.delay.draw(rng);
        if let Some(d) = self.disturbances.iter().find(|d| (d.from_ns..d.to_ns).contains(&now_ns)) {
            if d.loss > 0.0 && rng.random_bool(d.loss.min(1.0)) {
                self.counts.lost += 1;
                return;
            }
            delay += d.extra_delay_ns;
        }
        let arrival = (now_ns + delay).max(self.last_arrival_ns);
        self.last_arrival_ns = arrival;
        self.in_flight.push_back((arrival, sample));
    }

    /// When the next sample in flight reaches the buffer.
    pub fn next_arrival_ns(&self) -> Option<u64> {
        self.in_flight.front().map(|(t, _)| *t)
    }

    /// Moves what has arrived by `now_ns` into the buffer, the oldest giving way to a full one.
    /// Returns whether anything arrived (the subscriber's wake-up).
    pub fn arrive(&mut self, now_ns: u64) -> bool {
        let mut any = false;
        while let Some(&(t, sample)) = self.in_flight.front() {
            if t > now_ns {
                break;
            }
            self.in_flight.pop_front();
            if self.buffer.len() == self.depth {
                self.buffer.pop_front();
                self.counts.overflowed += 1;
            }
            self.buffer.push_back(sample);
            any = true;
        }
        any
    }

    /// The subscriber takes the oldest sample in its buffer.
    pub fn take(&mut self) -> Option<T> {
        let s = self.buffer.pop_front();
        self.counts.taken += s.is_some() as u64;
        s
    }

    /// Whether the subscriber's buffer holds a sample.
    pub fn has_samples(&self) -> bool {
        !self.buffer.is_empty()
    }

    /// The subscriber appears (a process started): it gets the publisher's history.
    pub fn subscribe(&mut self) {
        self.subscribed = true;
        self.buffer.clear();
        self.buffer.extend(self.recent.iter().copied());
    }

    /// The subscriber dies: its buffer, and what was on its way to it, are gone.
    pub fn unsubscribe(&mut self) {
        self.subscribed = false;
        self.counts.unsubscribed += (self.buffer.len() + self.in_flight.len()) as u64;
        self.buffer.clear();
        self.in_flight.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn rng() -> StdRng {
        StdRng::seed_from_u64(1)
    }

    #[test]
    fn a_full_buffer_keeps_the_newest_samples() {
        let mut l = Link::new(8, 0, Delay::Fixed(0));
        l.subscribe();
        let mut r = rng();
        for i in 0..20u64 {
            l.send(i, i, &mut r);
            l.arrive(i);
        }
        let got: Vec<u64> = std::iter::from_fn(|| l.take()).collect();
        assert_eq!(got, (12..20).collect::<Vec<_>>());
        assert_eq!(l.counts.overflowed, 12);
    }

    #[test]
    fn samples_arrive_after_their_delay_in_order() {
        let mut l = Link::new(8, 0, Delay::Uniform(0, 1000));
        l.subscribe();
        let mut r = rng();
        for i in 0..50u64 {
            l.send(i * 10_000, i, &mut r);
        }
        let mut last = 0;
        let mut got = Vec::new();
        while let Some(t) = l.next_arrival_ns() {
            assert!(t >= last);
            last = t;
            l.arrive(t);
            got.extend(std::iter::from_fn(|| l.take()));
        }
        assert_eq!(got, (0..50).collect::<Vec<_>>());
    }

    #[test]
    fn a_new_subscriber_gets_the_history_and_a_dead_one_loses_its_buffer() {
        let mut l = Link::new(4, 1, Delay::Fixed(0));
        let mut r = rng();
        l.send(1, 7u64, &mut r);
        l.send(2, 8u64, &mut r);
        l.subscribe();
        assert_eq!(l.take(), Some(8));
        l.send(3, 9, &mut r);
        l.unsubscribe();
        assert!(!l.arrive(3) && l.take().is_none());
    }
}
