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
    /// Periods skipped because the producer was polled late.
    pub missed: u64,
}

impl SyncProducer {
    pub fn new(period: Duration) -> Self {
        SyncProducer { period, next: None, pending: 0, missed: 0 }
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
        let behind = now - next;
        let late = (behind.as_nanos() / self.period.as_nanos().max(1)) as u64;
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
}
