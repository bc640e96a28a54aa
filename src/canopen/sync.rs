//! The SYNC producer: one empty SYNC frame per period, on deadlines it reports.

use std::time::{Duration, Instant};

use super::{Frame, cob};

/// The empty SYNC frame (COB-ID 0x080).
pub fn sync_frame() -> Frame {
    Frame::internal(cob::SYNC, &[])
}

#[derive(Debug)]
pub struct SyncProducer {
    period: Duration,
    next: Option<Instant>,
    pending: u32,
    /// When the last SYNC was put on the bus, as its sender reported ([`Self::sent`]).
    last_sent: Option<Instant>,
    /// Periods skipped because the producer was polled late.
    pub missed: u64,
}

impl SyncProducer {
    pub fn new(period: Duration) -> Self {
        SyncProducer { period, next: None, pending: 0, last_sent: None, missed: 0 }
    }

    pub fn period(&self) -> Duration {
        self.period
    }

    /// Starts producing: the first SYNC goes out at `now`.
    pub fn start(&mut self, now: Instant) {
        self.next = Some(now);
    }

    pub fn stop(&mut self) {
        self.next = None;
        self.pending = 0;
        self.last_sent = None;
    }

    /// The sender put a SYNC on the bus at `now`. A host that was preempted between
    /// producing a SYNC and sending it sends it late; the next deadline then comes soon
    /// after, and is skipped if it is within half a period of this one.
    pub fn sent(&mut self, now: Instant) {
        self.last_sent = Some(now);
    }

    pub fn is_running(&self) -> bool {
        self.next.is_some()
    }

    /// One SYNC for this deadline. Deadlines already past (a stalled host) are counted,
    /// never sent in a burst; and a SYNC sent more than half a period late starts a new
    /// grid from itself, so the next one is a whole period later (the drives' sampling
    /// never sees two SYNCs a few microseconds apart). Timer jitter below half a period
    /// keeps the grid, so the mean period stays exact.
    pub fn handle_timeout(&mut self, now: Instant) {
        let Some(next) = self.next else { return };
        if now < next {
            return;
        }
        if let Some(last) = self.last_sent
            && now.saturating_duration_since(last) < self.period / 2
        {
            // The previous SYNC went out late, so close before this deadline: this one
            // is skipped, and the grid starts again from the one sent.
            self.missed += 1;
            self.next = Some(last + self.period);
            return;
        }
        let behind = now - next;
        let late = u64::try_from(behind.as_nanos() / self.period.as_nanos().max(1)).unwrap_or(u64::MAX);
        self.missed += late;
        self.pending += 1;
        self.next = Some(if behind > self.period / 2 { now + self.period } else { next + self.period });
    }

    pub fn poll_transmit(&mut self) -> Option<Frame> {
        if self.pending == 0 {
            return None;
        }
        self.pending -= 1;
        Some(sync_frame())
    }

    pub fn poll_timeout(&self) -> Option<Instant> {
        self.next
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_sync_per_period_and_late_polls_are_counted() {
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let mut s = SyncProducer::new(ms(10));
        assert_eq!(s.poll_timeout(), None);
        s.start(t0);
        s.handle_timeout(t0);
        let f = s.poll_transmit().unwrap();
        assert_eq!((f.raw_id(), f.len()), (0x080, 0));
        assert_eq!(s.poll_transmit(), None);
        assert_eq!(s.poll_timeout(), Some(t0 + ms(10)));
        s.handle_timeout(t0 + ms(5));
        assert_eq!(s.poll_transmit(), None);
        // 2 ms late: jitter, the grid holds.
        s.handle_timeout(t0 + ms(12));
        assert!(s.poll_transmit().is_some());
        assert_eq!(s.poll_timeout(), Some(t0 + ms(20)));
        // A stall: 19.9 ms late, two deadlines passed. One SYNC, the missed one counted,
        // and the next a whole period later, not 0.1 ms.
        s.handle_timeout(t0 + Duration::from_micros(39_900));
        assert!(s.poll_transmit().is_some());
        assert_eq!(s.poll_transmit(), None);
        assert_eq!(s.missed, 1);
        assert_eq!(s.poll_timeout(), Some(t0 + Duration::from_micros(49_900)));
        s.stop();
        assert_eq!(s.poll_timeout(), None);
    }

    #[test]
    fn a_sync_sent_late_is_not_followed_by_one_a_few_microseconds_later() {
        let t0 = Instant::now();
        let us = Duration::from_micros;
        let mut s = SyncProducer::new(us(1000));
        s.start(t0);
        s.handle_timeout(t0);
        assert!(s.poll_transmit().is_some());
        s.sent(t0);
        // Produced on time at 1000 us, but the sender was preempted: on the bus at 1995.
        s.handle_timeout(t0 + us(1000));
        assert!(s.poll_transmit().is_some());
        s.sent(t0 + us(1995));
        // The 2000 us deadline is 5 us after it: skipped, counted, the next at 2995.
        s.handle_timeout(t0 + us(2000));
        assert_eq!(s.poll_transmit(), None);
        assert_eq!(s.missed, 1);
        assert_eq!(s.poll_timeout(), Some(t0 + us(2995)));
        s.handle_timeout(t0 + us(2995));
        assert!(s.poll_transmit().is_some());
    }
}
