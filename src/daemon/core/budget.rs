//! The bus budget of the API: setpoints (and flight cases) are admitted at most once
//! per interval, so the API can never put more on the bus than it carries. Each one
//! costs two frames per drive (the RPDO with bit 4 high, the one that takes it low at
//! the acknowledge); the cyclic traffic (a SYNC and a feedback TPDO per drive each
//! period, and a velocity RPDO per drive with the host's loop) comes first; of the bus's
//! capacity (8-byte frames, worst-case stuffing) half is planned for both, the rest left
//! for SDO, heartbeats and EMCY (ASSUMPTION: a margin of our choosing). And never more
//! than one per SYNC period: the drives take one set-point per SYNC anyway.

use std::time::{Duration, Instant};

use crate::canopen::frame::frame_bits;
use crate::config::{Config, Strategy};

/// The shortest interval between two admitted setpoints.
pub fn setpoint_interval(config: &Config) -> Duration {
    let n = f64::from(u8::try_from(config.drives.len()).expect("drives have node ids 1..=127"));
    let sync_s = config.network.sync_period.as_secs_f64();
    let capacity = f64::from(config.bus.bitrate) / f64::from(frame_bits(8));
    let host = if config.control.strategy == Strategy::HostCascade { n } else { 0.0 };
    let cyclic = (1.0 + n + host) / sync_s;
    // A configuration whose cyclic traffic alone fills the plan still gets a tenth of
    // the bus for setpoints (its SYNC rate is the problem, and `morphd bench` shows it).
    let spare = (capacity * 0.5 - cyclic).max(capacity * 0.1);
    let per_setpoint = 2.0 * n;
    Duration::from_secs_f64((per_setpoint / spare).max(sync_s))
}

#[derive(Debug, Clone)]
pub struct Budget {
    pub interval: Duration,
    last: Option<Instant>,
}

impl Budget {
    pub fn new(config: &Config) -> Budget {
        Budget { interval: setpoint_interval(config), last: None }
    }

    /// Takes one setpoint at `now`, or says how long until the next may come.
    pub fn take(&mut self, now: Instant) -> Result<(), Duration> {
        if let Some(last) = self.last {
            let next = last + self.interval;
            if now < next {
                return Err(next - now);
            }
        }
        self.last = Some(now);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_interval_by_hand() {
        let mut c = crate::config::builtin();
        // 1 Mbit/s: 10^6 / 135 = 7407 frames/s; half is 3704; 4 drives at a 10 ms SYNC
        // use (1 + 4) / 0.01 = 500/s; 3204/s spare over 8 frames a setpoint = 400/s,
        // but never more than one per SYNC period: 10 ms.
        c.network.sync_period = Duration::from_millis(10);
        c.bus.bitrate = 1_000_000;
        assert_eq!(setpoint_interval(&c), Duration::from_millis(10));
        // 125 kbit/s, 2 ms SYNC: capacity 925.9/s, half 463; cyclic 2500/s is over it, so
        // a tenth (92.6/s) is left: 8 / 92.59 = 86.4 ms.
        c.bus.bitrate = 125_000;
        c.network.sync_period = Duration::from_millis(2);
        let i = setpoint_interval(&c).as_secs_f64();
        assert!((i - 8.0 / (125_000.0 / 135.0 * 0.1)).abs() < 1e-9, "{i}");
        // 125 kbit/s, 50 ms SYNC: half 462.96, cyclic 100 -> 362.96/s spare, 8 frames
        // each: 22.04 ms, below the SYNC period, which bounds it: 50 ms.
        c.network.sync_period = Duration::from_millis(50);
        let i = setpoint_interval(&c).as_secs_f64();
        assert!((i - 0.05).abs() < 1e-12, "the SYNC period bounds it: {i}");
    }

    #[test]
    fn one_setpoint_per_interval() {
        let c = crate::config::builtin();
        let mut b = Budget::new(&c);
        let t = Instant::now();
        assert_eq!(b.take(t), Ok(()));
        assert_eq!(b.take(t + b.interval / 2), Err(b.interval / 2));
        assert_eq!(b.take(t + b.interval), Ok(()));
    }
}
