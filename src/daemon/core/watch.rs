//! The watch on every drive's feedback TPDO, in time rather than in frame counts: a PC
//! is no real-time target, and a stalled host sees frames late, not missing. Once per
//! SYNC period it reports each drive whose newest feedback is older than 1.5 periods
//! (the half period is the TPDO's latency after its SYNC): once when it becomes late,
//! and once more when it has been late for the budget the core gives it. Bookkeeping
//! only; the core decides what late means (a hold, stale values, a fault).

use std::time::{Duration, Instant};

#[derive(Debug, Clone)]
pub struct FeedbackWatch {
    period: Duration,
    last: Vec<Instant>,
    /// Per drive: how far this gap has been reported.
    reported: Vec<Reported>,
    next_check: Instant,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Reported {
    Nothing,
    Late,
    Overdue,
}

/// What the watch found at a check.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Lateness {
    /// Drive `index`'s feedback has just become late (`behind` since the last one).
    Late { index: usize, behind: Duration },
    /// Drive `index`'s feedback has now been missing for the budget.
    Overdue { index: usize, behind: Duration },
}

impl FeedbackWatch {
    pub fn new(drives: usize, period: Duration, now: Instant) -> FeedbackWatch {
        FeedbackWatch {
            period,
            last: vec![now; drives],
            reported: vec![Reported::Nothing; drives],
            next_check: now + period,
        }
    }

    pub fn next_check(&self) -> Instant {
        self.next_check
    }

    /// When drive `index`'s feedback last came (or the watch last restarted).
    pub fn last_seen(&self, index: usize) -> Instant {
        self.last[index]
    }

    /// Drive `index`'s feedback came: its gap, if any, is over.
    pub fn seen(&mut self, index: usize, now: Instant) {
        self.last[index] = now;
        self.reported[index] = Reported::Nothing;
    }

    /// Whether drive `index`'s feedback is late now (reported and not seen since).
    pub fn is_late(&self, index: usize) -> bool {
        self.reported[index] != Reported::Nothing
    }

    /// Starts every drive's watch afresh (after a reset or a new setpoint).
    pub fn restart(&mut self, now: Instant) {
        self.last.iter_mut().for_each(|t| *t = now);
        self.reported.iter_mut().for_each(|r| *r = Reported::Nothing);
        self.next_check = now + self.period;
    }

    /// The check, once per SYNC period (earlier calls find nothing). A check that comes
    /// late (the host stalled) judges by the time, once, and does not catch up.
    pub fn check(&mut self, now: Instant, budget: Duration) -> Vec<Lateness> {
        if now < self.next_check {
            return Vec::new();
        }
        while self.next_check <= now {
            self.next_check += self.period;
        }
        let late = self.period + self.period / 2;
        let mut out = Vec::new();
        for i in 0..self.last.len() {
            let behind = now.saturating_duration_since(self.last[i]);
            if behind >= budget.max(late) && self.reported[i] != Reported::Overdue {
                self.reported[i] = Reported::Overdue;
                out.push(Lateness::Overdue { index: i, behind });
            } else if behind > late && self.reported[i] == Reported::Nothing {
                self.reported[i] = Reported::Late;
                out.push(Lateness::Late { index: i, behind });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_gap_is_reported_when_late_and_when_overdue_once_each() {
        let t0 = Instant::now();
        let p = Duration::from_millis(10);
        let budget = Duration::from_millis(60);
        let mut w = FeedbackWatch::new(2, p, t0);
        let ms = |m| t0 + Duration::from_millis(m);
        w.seen(0, ms(2));
        w.seen(1, ms(2));
        assert!(w.check(ms(10), budget).is_empty());
        w.seen(0, ms(12));
        // Drive 1's TPDO of about 12 ms did not come: 18 ms behind is more than 1.5 periods.
        assert_eq!(w.check(ms(20), budget), vec![Lateness::Late { index: 1, behind: Duration::from_millis(18) }]);
        assert!(w.is_late(1) && !w.is_late(0));
        w.seen(0, ms(22));
        assert!(w.check(ms(30), budget).is_empty(), "late is said once per gap");
        w.seen(0, ms(32));
        assert!(w.check(ms(40), budget).is_empty());
        // A host stall: the next check comes 40 ms late and judges by the time.
        assert_eq!(
            w.check(ms(90), budget),
            vec![
                Lateness::Late { index: 0, behind: Duration::from_millis(58) },
                Lateness::Overdue { index: 1, behind: Duration::from_millis(88) }
            ]
        );
        assert_eq!(w.next_check(), ms(100), "no catching up on the missed checks");
        w.seen(0, ms(92));
        assert!(w.check(ms(100), budget).is_empty(), "drive 1's overdue is said once");
        w.seen(1, ms(102));
        w.seen(0, ms(102));
        assert!(!w.is_late(1));
        assert!(w.check(ms(110), budget).is_empty(), "back: the gap is over");
    }
}
