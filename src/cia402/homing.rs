//! Homing with method 35 (the present position becomes the home position) as a state
//! machine. The caller performs each step over SDO and reports back; whatever happens,
//! the last steps put the mode of operation back to the one the drive ran in (profile
//! position, or velocity mode for the host's loop), so no later setpoint can start a
//! homing search. No I/O, no clock.

use std::time::{Duration, Instant};

use super::{controlword as cw, statusword as sw};

pub const MODE_HOMING: i8 = 6;
pub const MODE_PROFILE_POSITION: i8 = 1;
/// Method 35: the actual position is the home position (no motion).
pub const METHOD_ACTUAL_POSITION: i8 = 35;

/// What the caller does next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HomingStep {
    /// Write 0x6060 (modes of operation).
    SetMode(i8),
    /// Write 0x6098 (homing method).
    SetMethod(i8),
    /// Write 0x6040.
    Controlword(u16),
    /// Read 0x6041 and give it to `statusword`, after `POLL` if the last read was not it.
    ReadStatusword,
    Done,
    Failed(HomingError),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum HomingError {
    #[error("homing error (statusword 0x{0:04X})")]
    Error(u16),
    #[error("homing not attained within {0:?}")]
    Timeout(Duration),
    #[error("a step over SDO failed; the mode was put back to profile position")]
    Step,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Phase {
    SetMode,
    SetMethod,
    Enable,
    Start,
    Poll,
    EndStart,
    Restore,
    Finished,
}

#[derive(Debug, Clone)]
pub struct Homing {
    phase: Phase,
    deadline: Instant,
    timeout: Duration,
    outcome: Option<HomingError>,
    /// The mode put back at the end.
    restore: i8,
}

impl Homing {
    /// Homing, then back to profile position.
    pub fn start(now: Instant, timeout: Duration) -> Homing {
        Homing::then_mode(now, timeout, MODE_PROFILE_POSITION)
    }

    /// Homing, then back to `restore`.
    pub fn then_mode(now: Instant, timeout: Duration, restore: i8) -> Homing {
        Homing { phase: Phase::SetMode, deadline: now + timeout, timeout, outcome: None, restore }
    }

    /// The step to perform now.
    pub fn step(&self) -> HomingStep {
        match self.phase {
            Phase::SetMode => HomingStep::SetMode(MODE_HOMING),
            Phase::SetMethod => HomingStep::SetMethod(METHOD_ACTUAL_POSITION),
            Phase::Enable | Phase::EndStart => HomingStep::Controlword(cw::ENABLE_OPERATION_CMD),
            // Bit 4 starts homing in mode 6.
            Phase::Start => HomingStep::Controlword(cw::ENABLE_OPERATION_CMD | cw::NEW_SET_POINT),
            Phase::Poll => HomingStep::ReadStatusword,
            Phase::Restore => HomingStep::SetMode(self.restore),
            Phase::Finished => match self.outcome {
                None => HomingStep::Done,
                Some(e) => HomingStep::Failed(e),
            },
        }
    }

    /// The last write was done.
    pub fn written(&mut self) {
        self.phase = match self.phase {
            Phase::SetMode => Phase::SetMethod,
            Phase::SetMethod => Phase::Enable,
            Phase::Enable => Phase::Start,
            Phase::Start => Phase::Poll,
            Phase::EndStart => Phase::Restore,
            Phase::Restore => Phase::Finished,
            p => p,
        };
    }

    /// The statusword read in the poll phase, at `now`.
    pub fn statusword(&mut self, word: u16, now: Instant) {
        if self.phase != Phase::Poll {
            return;
        }
        if word & sw::HOMING_ERROR != 0 {
            self.fail(HomingError::Error(word));
        } else if word & sw::HOMING_ATTAINED != 0 {
            self.phase = Phase::EndStart;
        } else if now >= self.deadline {
            self.fail(HomingError::Timeout(self.timeout));
        }
    }

    /// A step failed (an SDO error): go straight to putting the mode back. If putting it
    /// back fails too, the machine finishes failed; the caller reports both.
    pub fn step_failed(&mut self) {
        if self.phase == Phase::Restore {
            self.outcome.get_or_insert(HomingError::Step);
            self.phase = Phase::Finished;
        } else {
            self.fail(HomingError::Step);
        }
    }

    fn fail(&mut self, e: HomingError) {
        self.outcome.get_or_insert(e);
        self.phase = Phase::EndStart;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Runs the machine with a drive that answers `words` to the polls in turn.
    fn walk(mut h: Homing, words: &[u16], now: Instant) -> Vec<HomingStep> {
        let mut steps = Vec::new();
        let mut polls = words.iter();
        loop {
            let s = h.step();
            steps.push(s);
            match s {
                HomingStep::Done | HomingStep::Failed(_) => return steps,
                HomingStep::ReadStatusword => h.statusword(*polls.next().expect("a poll answer"), now),
                _ => h.written(),
            }
        }
    }

    #[test]
    fn method_35_then_back_to_profile_position() {
        let t0 = Instant::now();
        let steps = walk(Homing::start(t0, Duration::from_secs(1)), &[0x0237, 0x1637], t0);
        assert_eq!(
            steps,
            vec![
                HomingStep::SetMode(6),
                HomingStep::SetMethod(35),
                HomingStep::Controlword(0x0F),
                HomingStep::Controlword(0x1F),
                HomingStep::ReadStatusword,
                HomingStep::ReadStatusword,
                HomingStep::Controlword(0x0F),
                HomingStep::SetMode(1),
                HomingStep::Done,
            ]
        );
    }

    #[test]
    fn an_error_or_a_timeout_still_restores_the_mode() {
        let t0 = Instant::now();
        let steps = walk(Homing::start(t0, Duration::from_secs(1)), &[0x2237], t0);
        assert_eq!(
            &steps[steps.len() - 3..],
            &[HomingStep::Controlword(0x0F), HomingStep::SetMode(1), HomingStep::Failed(HomingError::Error(0x2237))]
        );
        let late = t0 + Duration::from_secs(2);
        let steps = walk(Homing::start(t0, Duration::from_secs(1)), &[0x0237], late);
        assert_eq!(steps.last(), Some(&HomingStep::Failed(HomingError::Timeout(Duration::from_secs(1)))));
        assert!(steps.contains(&HomingStep::SetMode(1)));
    }

    #[test]
    fn the_mode_put_back_is_the_one_the_drive_ran_in() {
        let t0 = Instant::now();
        let steps = walk(Homing::then_mode(t0, Duration::from_secs(1), -2), &[0x1637], t0);
        assert_eq!(&steps[steps.len() - 2..], &[HomingStep::SetMode(-2), HomingStep::Done]);
    }

    #[test]
    fn a_failed_sdo_step_goes_to_restoring_the_mode() {
        let mut h = Homing::start(Instant::now(), Duration::from_secs(1));
        h.written(); // mode 6 set
        h.step_failed(); // the method write failed
        assert_eq!(h.step(), HomingStep::Controlword(0x0F));
        h.written();
        assert_eq!(h.step(), HomingStep::SetMode(1));
        h.written();
        assert_eq!(h.step(), HomingStep::Failed(HomingError::Step));
    }
}
