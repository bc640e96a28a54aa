//! Strategy `host_cascade`: the paper's position P loop (K_Pp, Eq. 25) closed by the
//! host at every SYNC over drives in velocity mode, and the watch on its feedback.
//! Pure arithmetic and bookkeeping; the core calls it with each feedback TPDO and `now`.

use std::time::{Duration, Instant};

/// The velocity setting for one drive, in rpm (0x206B): K_Pp times the position error,
/// turned from mm/s into motor rpm through the mechanism, and limited to +-`limit_rpm`
/// (the motor's maximal speed, 0x6410:04, as the paper's cascade saturates its speed
/// reference; K_Pp times the largest error of the travel stays far below it). The
/// profile velocity is not the limit: a ramp at that speed could never be caught up.
pub fn velocity_rpm(kp_per_s: f64, target_mm: f64, measured_mm: f64, mm_per_rev: f64, limit_rpm: f64) -> i64 {
    let mm_per_s = kp_per_s * (target_mm - measured_mm);
    let rpm = mm_per_s / mm_per_rev * 60.0;
    rpm.clamp(-limit_rpm, limit_rpm).round() as i64
}

/// Per drive: when its feedback last came, and how many SYNC periods in a row it has
/// missed since.
#[derive(Debug, Clone)]
pub struct FeedbackWatch {
    period: Duration,
    last: Vec<Instant>,
    missed: Vec<u32>,
    next_check: Instant,
}

/// What the watch found at a check.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Missed {
    /// Drive `index` missed one more TPDO: hold it (velocity 0); `count` in a row.
    Hold { index: usize, count: u32 },
}

impl FeedbackWatch {
    pub fn new(drives: usize, period: Duration, now: Instant) -> FeedbackWatch {
        FeedbackWatch { period, last: vec![now; drives], missed: vec![0; drives], next_check: now + period }
    }

    pub fn next_check(&self) -> Instant {
        self.next_check
    }

    /// Drive `index`'s feedback came.
    /// When drive `index`'s feedback last came (or the watch last restarted).
    pub fn last_seen(&self, index: usize) -> Instant {
        self.last[index]
    }

    pub fn seen(&mut self, index: usize, now: Instant) {
        self.last[index] = now;
        self.missed[index] = 0;
    }

    /// Starts every drive's watch afresh (after a reset or a new setpoint).
    pub fn restart(&mut self, now: Instant) {
        self.last.iter_mut().for_each(|t| *t = now);
        self.missed.iter_mut().for_each(|m| *m = 0);
        self.next_check = now + self.period;
    }

    /// The check, once per SYNC period: a drive whose last TPDO is older than 1.5
    /// periods missed one (the half period is the TPDO's latency after its SYNC).
    pub fn check(&mut self, now: Instant) -> Vec<Missed> {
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
            let expected = (behind.as_secs_f64() / self.period.as_secs_f64()).floor() as u32;
            if behind > late && expected > self.missed[i] {
                self.missed[i] = expected;
                out.push(Missed::Hold { index: i, count: expected });
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn k_pp_times_the_error_in_motor_rpm_within_the_limit() {
        // 2 1/s x 0.5 mm = 1 mm/s; at 0.5 mm per revolution: 2 rev/s = 120 rpm.
        assert_eq!(velocity_rpm(2.0, 1.0, 0.5, 0.5, 1000.0), 120);
        assert_eq!(velocity_rpm(2.0, 0.0, 0.5, 0.5, 1000.0), -120);
        // Limited to the profile velocity.
        assert_eq!(velocity_rpm(2.0, 3.0, -3.0, 0.5, 120.0), 120);
        assert_eq!(velocity_rpm(2.0, 1.0, 1.0, 0.5, 120.0), 0);
    }

    #[test]
    fn a_missed_tpdo_is_counted_once_per_sync_period() {
        let t0 = Instant::now();
        let p = Duration::from_millis(10);
        let mut w = FeedbackWatch::new(2, p, t0);
        let ms = |m| t0 + Duration::from_millis(m);
        w.seen(0, ms(2));
        w.seen(1, ms(2));
        assert!(w.check(ms(10)).is_empty());
        w.seen(0, ms(12));
        // Drive 1's TPDO of about 12 ms did not come: 18 ms behind is more than 1.5 periods.
        assert_eq!(w.check(ms(20)), vec![Missed::Hold { index: 1, count: 1 }]);
        assert!(w.check(ms(25)).is_empty(), "once per period");
        w.seen(0, ms(22));
        assert_eq!(w.check(ms(30)), vec![Missed::Hold { index: 1, count: 2 }]);
        w.seen(0, ms(32));
        assert_eq!(w.check(ms(40)), vec![Missed::Hold { index: 1, count: 3 }]);
        w.seen(1, ms(42));
        w.seen(0, ms(42));
        assert!(w.check(ms(50)).is_empty(), "back: the count starts again");
    }
}
