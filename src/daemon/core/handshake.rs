//! The CiA 402 set-point handshake of profile position mode, per drive, as the drive
//! really samples and applies: at each SYNC it first samples its TPDOs, then applies
//! the RPDO received since the last SYNC (the last one wins). So:
//!
//! 1. `Idle`: bit 4 low, and the drive has shown set-point acknowledge (statusword bit
//!    12) low since. A new set-point may go out (bit 4 high) only when every drive is
//!    idle: the last RPDO each drive got has been applied, so no drive ever gets two
//!    RPDO1 frames between two SYNCs, and all take the targets at the same SYNC.
//! 2. `Raised`: bit 4 high sent. Bit 12 was low before, so the first TPDO showing it
//!    high is a real 0 -> 1 change, seen after the SYNC that carried the set-point; a
//!    TPDO sampled before that SYNC still shows it low and changes nothing.
//! 3. `Lowered`: the acknowledge came; bit 4 low sent. The drive lowers bit 12 once it
//!    has applied that (at least one SYNC later); the first TPDO showing it low makes
//!    the drive idle again.
//!
//! A drive that does not raise bit 12 within the budget, or keeps it high after bit 4
//! went low, is reported once. Bookkeeping only: the core sends the frames.

use std::time::{Duration, Instant};

/// Where one drive is in the handshake.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Idle,
    /// Bit 4 high sent at `since`; waiting for bit 12 to rise.
    Raised {
        since: Instant,
        reported: bool,
    },
    /// Bit 4 low sent at `since`; waiting for bit 12 to fall.
    Lowered {
        since: Instant,
        reported: bool,
    },
}

/// What a TPDO's bit 12 asks of the core for one drive.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    Nothing,
    /// The drive acknowledged (or shows a stale acknowledge): send it bit 4 low.
    Lower,
    /// The drive, idle with bit 12 seen low since morphd's last set-point, shows it high:
    /// it took a set-point morphd did not send (another master, a spoofed RPDO). Send it
    /// bit 4 low, as for `Lower`, and report it.
    Foreign,
}

/// A drive late in the handshake.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Late {
    /// Bit 12 never rose after bit 4 went high.
    NoAcknowledge,
    /// Bit 12 stayed high after bit 4 went low.
    KeepsAcknowledge,
}

#[derive(Debug, Clone)]
pub struct Handshake {
    phases: Vec<Phase>,
    /// Per drive: it acknowledged the set-point last raised (so its "target reached" is
    /// about that set-point).
    acked: Vec<bool>,
    /// Per drive: left out of set-points (quick-stopped alone, until a reset).
    excluded: Vec<bool>,
    /// Per drive: idle after its own acknowledge went low, so a rise of bit 12 now can
    /// only be someone else's set-point (false after a reset: the drive's bit 12 may
    /// still show what a procedure left).
    settled: Vec<bool>,
}

impl Handshake {
    /// Every drive idle: after an enable by SDO (applied at once, bit 4 low) nothing is in
    /// flight.
    pub fn new(drives: usize) -> Handshake {
        Handshake {
            phases: vec![Phase::Idle; drives],
            acked: vec![false; drives],
            excluded: vec![false; drives],
            settled: vec![false; drives],
        }
    }

    /// Leaves drive `index` out of set-points (`true`) or takes it back: an excluded
    /// drive is idle and raises nothing; its "target reached" is about its stop, not a
    /// set-point.
    pub fn exclude(&mut self, index: usize, excluded: bool) {
        self.excluded[index] = excluded;
        self.phases[index] = Phase::Idle;
        self.acked[index] = false;
        self.settled[index] = false;
    }

    pub fn excluded(&self, index: usize) -> bool {
        self.excluded[index]
    }

    /// Forget what was in flight (a quick stop, an enable, a homing ended).
    pub fn reset(&mut self) {
        self.phases.iter_mut().for_each(|p| *p = Phase::Idle);
        self.acked.iter_mut().for_each(|a| *a = false);
        self.settled.iter_mut().for_each(|s| *s = false);
    }

    pub fn phase(&self, index: usize) -> Phase {
        self.phases[index]
    }

    /// Whether a new set-point may go out now.
    pub fn ready(&self) -> bool {
        self.phases.iter().all(|p| *p == Phase::Idle)
    }

    /// Whether drive `index` acknowledged the set-point last raised.
    pub fn acked(&self, index: usize) -> bool {
        self.acked[index]
    }

    /// A new set-point went out to every drive with bit 4 high.
    pub fn raise(&mut self, now: Instant) {
        assert!(self.ready(), "a set-point is raised only when every drive is idle");
        for (i, p) in self.phases.iter_mut().enumerate() {
            if !self.excluded[i] {
                *p = Phase::Raised { since: now, reported: false };
            }
        }
        self.acked.iter_mut().for_each(|a| *a = false);
    }

    /// Drive `index`'s TPDO showed bit 12 as `bit12`.
    pub fn observe(&mut self, index: usize, bit12: bool, now: Instant) -> Step {
        if self.excluded[index] {
            return Step::Nothing;
        }
        let p = &mut self.phases[index];
        match (*p, bit12) {
            (Phase::Raised { .. }, true) => {
                self.acked[index] = true;
                *p = Phase::Lowered { since: now, reported: false };
                Step::Lower
            }
            // An acknowledge nobody waits for: bit 4 goes low so the next set-point is an
            // edge. Left over from before a procedure, or, once the drive had settled,
            // a set-point of someone else.
            (Phase::Idle, true) => {
                *p = Phase::Lowered { since: now, reported: false };
                if std::mem::take(&mut self.settled[index]) { Step::Foreign } else { Step::Lower }
            }
            (Phase::Lowered { .. }, false) => {
                *p = Phase::Idle;
                self.settled[index] = true;
                Step::Nothing
            }
            _ => Step::Nothing,
        }
    }

    /// The drives late by more than `budget`, each reported once per phase.
    /// `heard(i)`: drive `i`'s feedback is fresh. A silent drive's acknowledge is not
    /// judged (its silence is the feedback watch's to judge, in its own budget): it is
    /// judged at the first check after its feedback is back.
    pub fn overdue(&mut self, now: Instant, budget: Duration, heard: impl Fn(usize) -> bool) -> Vec<(usize, Late)> {
        let mut out = Vec::new();
        for (i, p) in self.phases.iter_mut().enumerate() {
            let due = |since: &Instant| now.saturating_duration_since(*since) >= budget && heard(i);
            match p {
                Phase::Raised { since, reported } if !*reported && due(since) => {
                    *reported = true;
                    out.push((i, Late::NoAcknowledge));
                }
                Phase::Lowered { since, reported } if !*reported && due(since) => {
                    *reported = true;
                    out.push((i, Late::KeepsAcknowledge));
                }
                _ => {}
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_acknowledge_rising_on_a_settled_drive_is_someone_elses_set_point() {
        let ms = |n: u64| Instant::now() + Duration::from_millis(n);
        let mut h = Handshake::new(1);
        // After a reset, a high bit 12 is what a procedure left: lowered, not reported.
        assert_eq!(h.observe(0, true, ms(0)), Step::Lower);
        assert_eq!(h.observe(0, false, ms(10)), Step::Nothing);
        // morphd's own set-point: raised, acknowledged, lowered, settled.
        h.raise(ms(20));
        assert_eq!(h.observe(0, false, ms(25)), Step::Nothing);
        assert_eq!(h.observe(0, true, ms(30)), Step::Lower);
        assert_eq!(h.observe(0, true, ms(35)), Step::Nothing);
        assert_eq!(h.observe(0, false, ms(40)), Step::Nothing);
        // Now bit 12 rises with morphd's bit 4 low: another master's set-point, once.
        assert_eq!(h.observe(0, true, ms(50)), Step::Foreign);
        assert_eq!(h.observe(0, true, ms(60)), Step::Nothing);
        assert_eq!(h.observe(0, false, ms(70)), Step::Nothing);
        // A reset (an enable, a homing) forgets it: the next high bit 12 is left over.
        h.reset();
        assert_eq!(h.observe(0, true, ms(80)), Step::Lower);
    }

    #[test]
    fn a_stale_low_changes_nothing_and_each_phase_needs_its_own_edge() {
        let t0 = Instant::now();
        let ms = |m| t0 + Duration::from_millis(m);
        let mut h = Handshake::new(2);
        assert!(h.ready());
        h.raise(t0);
        assert!(!h.ready());
        // The TPDO sampled before the SYNC that carried bit 4 still shows bit 12 low.
        assert_eq!(h.observe(0, false, ms(2)), Step::Nothing);
        assert_eq!(h.observe(0, true, ms(12)), Step::Lower);
        assert!(h.acked(0) && !h.acked(1));
        // The TPDO of the SYNC that applies bit 4 low was sampled before it: still high.
        assert_eq!(h.observe(0, true, ms(22)), Step::Nothing);
        assert_eq!(h.phase(0), Phase::Lowered { since: ms(12), reported: false });
        assert_eq!(h.observe(0, false, ms(32)), Step::Nothing);
        assert_eq!(h.phase(0), Phase::Idle);
        assert!(!h.ready(), "drive 1 has not acknowledged");
        assert_eq!(h.observe(1, true, ms(12)), Step::Lower);
        assert_eq!(h.observe(1, false, ms(32)), Step::Nothing);
        assert!(h.ready());
    }

    #[test]
    fn late_drives_are_named_once_by_what_they_failed() {
        let t0 = Instant::now();
        let ms = |m| t0 + Duration::from_millis(m);
        let budget = Duration::from_millis(100);
        let mut h = Handshake::new(3);
        h.raise(t0);
        h.observe(1, true, ms(10));
        h.observe(2, true, ms(10));
        h.observe(2, false, ms(30));
        let all = |_| true;
        assert!(h.overdue(ms(99), budget, all).is_empty());
        assert_eq!(h.overdue(ms(100), budget, all), vec![(0, Late::NoAcknowledge)]);
        // A silent drive is not judged; once heard again, it is.
        assert!(h.overdue(ms(110), budget, |i| i != 1).is_empty(), "drive 1 silent");
        assert_eq!(h.overdue(ms(120), budget, all), vec![(1, Late::KeepsAcknowledge)]);
        assert!(h.overdue(ms(500), budget, all).is_empty(), "once");
    }

    #[test]
    fn an_excluded_drive_takes_no_set_point_and_holds_up_no_other() {
        let t0 = Instant::now();
        let mut h = Handshake::new(2);
        h.exclude(1, true);
        h.raise(t0);
        assert_eq!(h.phase(1), Phase::Idle);
        assert_eq!(h.observe(1, true, t0), Step::Nothing);
        h.observe(0, true, t0);
        h.observe(0, false, t0);
        assert!(h.ready());
        assert!(h.overdue(t0 + Duration::from_secs(9), Duration::from_millis(1), |_| true).is_empty());
    }

    #[test]
    fn a_stray_acknowledge_while_idle_lowers_bit_4_before_the_next_set_point() {
        let t0 = Instant::now();
        let mut h = Handshake::new(1);
        assert_eq!(h.observe(0, true, t0), Step::Lower);
        assert!(!h.ready(), "not before the drive shows bit 12 low");
        h.observe(0, false, t0);
        assert!(h.ready());
    }
}
