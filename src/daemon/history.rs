//! The status over the last minutes, for a page opened late or reloaded
//! (`GET /api/history?seconds=N`): a ring of compact samples taken at the publishing
//! rate (`PERIOD`), the oldest dropped first.

use std::collections::VecDeque;
use std::time::Duration;

use serde::Serialize;

use super::status::{Mode, Status};

/// How often the status is published (`/api/events`) and sampled: 20 Hz.
pub const PERIOD: Duration = Duration::from_millis(50);
/// How far back the history goes.
pub const SPAN: Duration = Duration::from_secs(600);

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DriveSample {
    pub setpoint_mm: Option<f64>,
    pub target_mm: Option<f64>,
    pub position_mm: Option<f64>,
    pub lvdt_mm: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Sample {
    /// Seconds since supervision started (the recording's time base).
    pub t_s: f64,
    pub mode: Mode,
    pub bus_up: bool,
    pub drives: Vec<DriveSample>,
}

impl Sample {
    pub fn of(s: &Status) -> Sample {
        Sample {
            t_s: s.t_s,
            mode: s.mode,
            bus_up: s.bus.up,
            drives: s
                .drives
                .iter()
                .map(|d| DriveSample {
                    setpoint_mm: d.setpoint_mm,
                    target_mm: d.target_mm,
                    position_mm: d.position_mm,
                    lvdt_mm: d.lvdt_mm,
                })
                .collect(),
        }
    }
}

#[derive(Debug, Clone)]
pub struct History {
    ring: VecDeque<Sample>,
    capacity: usize,
}

impl Default for History {
    fn default() -> Self {
        History::new((SPAN.as_millis() / PERIOD.as_millis()) as usize)
    }
}

impl History {
    pub fn new(capacity: usize) -> History {
        History { ring: VecDeque::with_capacity(capacity.min(1 << 16)), capacity: capacity.max(1) }
    }

    pub fn push(&mut self, s: Sample) {
        if self.ring.len() == self.capacity {
            self.ring.pop_front();
        }
        self.ring.push_back(s);
    }

    /// The samples of the last `seconds` (as of the newest), oldest first.
    pub fn last(&self, seconds: f64) -> Vec<Sample> {
        let Some(newest) = self.ring.back() else { return Vec::new() };
        let from = newest.t_s - seconds;
        let start = self.ring.partition_point(|s| s.t_s < from);
        self.ring.range(start..).cloned().collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(t_s: f64) -> Sample {
        Sample { t_s, mode: Mode::Manual, bus_up: true, drives: Vec::new() }
    }

    #[test]
    fn a_ring_of_the_last_samples() {
        let mut h = History::new(5);
        assert!(h.last(10.0).is_empty());
        for k in 0..8 {
            h.push(at(f64::from(k) * 0.05));
        }
        let all = h.last(100.0);
        assert_eq!(all.len(), 5, "the oldest dropped");
        assert!((all[0].t_s - 0.15).abs() < 1e-12);
        let recent = h.last(0.1);
        assert_eq!(recent.iter().map(|s| (s.t_s * 100.0).round() as i32).collect::<Vec<_>>(), vec![25, 30, 35]);
        assert_eq!(History::default().capacity, 12_000);
    }
}
