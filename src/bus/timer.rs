//! The driver task's deadline timer. tokio's timers have a 1 ms resolution: a SYNC
//! producer at 1 kHz on them wakes up to a millisecond late and, to never send two SYNCs
//! back to back, skips a period (measured: 2.2 ms periods at a 1 ms setting). So the
//! driver of a real run waits on a Linux `timerfd` with an absolute CLOCK_MONOTONIC
//! deadline (nanosecond resolution, woken through tokio's reactor, no spinning). Tests on
//! tokio's paused clock use tokio's timer (a timerfd knows nothing of a paused clock).

use std::os::fd::{AsFd, AsRawFd, RawFd};
use std::time::Duration;

use nix::sys::time::TimeSpec;
use nix::sys::timerfd::{ClockId, Expiration, TimerFd, TimerFlags, TimerSetTimeFlags};
use tokio::io::unix::AsyncFd;
use tokio::time::Instant;

/// A timerfd as tokio's reactor takes it (nix's `TimerFd` is `AsFd`, tokio wants
/// `AsRawFd`); nix makes the syscalls.
#[derive(Debug)]
pub struct Tfd(TimerFd);

impl AsRawFd for Tfd {
    fn as_raw_fd(&self) -> RawFd {
        self.0.as_fd().as_raw_fd()
    }
}

#[derive(Debug)]
pub enum Timer {
    /// tokio's timer (1 ms resolution; follows a paused test clock).
    Tokio,
    /// A timerfd (real time only), re-armed only when the deadline moves: the driver
    /// waits once per frame, and at 4 drives x 1 kHz re-arming at every wait was four
    /// `timerfd_settime` a period for one deadline. (A first try at this, before
    /// 2026-12-24, cut the vcan lane's SDO round trips from 2,000/s to 320/s, for a reason
    /// not found then; this one forgets the armed deadline once its expiry is read or
    /// arming fails, and keeps it through a cancelled wait, whose expiry is then still in
    /// the descriptor to be read.)
    Precise {
        fd: AsyncFd<Tfd>,
        /// The deadline the descriptor is armed for and has not yet reported.
        armed: Option<Instant>,
    },
}

fn monotonic_now() -> Duration {
    nix::time::clock_gettime(nix::time::ClockId::CLOCK_MONOTONIC).map(Duration::from).unwrap_or_default()
}

impl Timer {
    /// A timerfd, or tokio's timer if the kernel refuses one (said in the log).
    /// (Unsafe allowed: registering the descriptor with tokio's reactor.)
    #[allow(unsafe_code)]
    pub fn precise() -> Timer {
        let fd = match TimerFd::new(ClockId::CLOCK_MONOTONIC, TimerFlags::TFD_NONBLOCK | TimerFlags::TFD_CLOEXEC) {
            Ok(fd) => fd,
            Err(e) => {
                tracing::warn!("no timerfd ({e}): the bus driver uses tokio's 1 ms timer");
                return Timer::Tokio;
            }
        };
        // SAFETY: the TimerFd owns its descriptor, which stays open and the same until the
        // AsyncFd (its owner) is dropped.
        match unsafe { AsyncFd::register(Tfd(fd)) } {
            Ok(fd) => Timer::Precise { fd, armed: None },
            Err(e) => {
                let e = e.into_parts().1;
                tracing::warn!("timerfd not usable ({e}): the bus driver uses tokio's 1 ms timer");
                Timer::Tokio
            }
        }
    }

    /// Waits until `deadline` (forever when `None`). Cancel-safe.
    pub async fn sleep_until(&mut self, deadline: Option<Instant>) {
        let Some(deadline) = deadline else { return std::future::pending().await };
        match self {
            Timer::Tokio => tokio::time::sleep_until(deadline).await,
            Timer::Precise { fd, armed } => {
                if deadline <= Instant::now() {
                    return;
                }
                if *armed != Some(deadline) {
                    let wait = deadline.saturating_duration_since(Instant::now());
                    let at = TimeSpec::from_duration(monotonic_now() + wait);
                    if fd.get_ref().0.set(Expiration::OneShot(at), TimerSetTimeFlags::TFD_TIMER_ABSTIME).is_err() {
                        *armed = None;
                        return tokio::time::sleep_until(deadline).await;
                    }
                    *armed = Some(deadline);
                }
                // Until the expiry is read the descriptor may hold it: a wait cancelled
                // here (another branch of the driver's select won) keeps `armed`, and the
                // next wait for the same deadline finds the expiry still to be read.
                loop {
                    let Ok(mut guard) = fd.readable().await else {
                        *armed = None;
                        return tokio::time::sleep_until(deadline).await;
                    };
                    // The expiration count read (non-blocking: EAGAIN until it fired).
                    let fired = guard.get_inner().0.wait().is_ok();
                    guard.clear_ready();
                    if fired {
                        *armed = None;
                        return;
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_precise_timer_wakes_within_a_fraction_of_a_millisecond() {
        async fn median_lateness(t: &mut Timer) -> Duration {
            let mut late = Vec::new();
            for _ in 0..50 {
                let d = Instant::now() + Duration::from_micros(700);
                t.sleep_until(Some(d)).await;
                let now = Instant::now();
                assert!(now >= d, "never early");
                late.push(now - d);
            }
            late.sort();
            late[25]
        }
        let mut t = Timer::precise();
        assert!(matches!(t, Timer::Precise { .. }));
        // tokio's own timer rounds a 700 us wait up to its next 1 ms tick (about 0.5 ms
        // late in the median, on top of the wake-up); the timerfd is late by the wake-up
        // only. Compared in the same conditions, so a loaded machine slows both.
        let precise = median_lateness(&mut t).await;
        let tokio = median_lateness(&mut Timer::Tokio).await;
        assert!(precise < tokio, "timerfd median {precise:?}, tokio's {tokio:?}");
        t.sleep_until(Some(Instant::now() - Duration::from_millis(1))).await;
    }

    /// The timerfd is armed once per deadline: a wait cancelled (the driver's select took
    /// another branch) and taken up again for the same deadline still ends at it, and a
    /// deadline moved earlier or later is the one kept. No figure depends on the
    /// machine's speed: only "never early" and "ends" (within a generous 5 s).
    #[tokio::test]
    async fn a_wait_taken_up_again_ends_at_its_deadline_and_a_moved_one_is_kept() {
        let armed = |t: &Timer| match t {
            Timer::Precise { armed, .. } => *armed,
            Timer::Tokio => panic!("no timerfd"),
        };
        let ends = Duration::from_secs(5);
        let mut t = Timer::precise();
        let d = Instant::now() + Duration::from_millis(20);
        let cancelled = tokio::time::timeout(Duration::from_millis(1), t.sleep_until(Some(d))).await;
        if cancelled.is_err() {
            assert_eq!(armed(&t), Some(d), "cancelled: still armed for its deadline");
        }
        tokio::time::timeout(ends, t.sleep_until(Some(d))).await.expect("the wait taken up again ends");
        assert!(Instant::now() >= d, "never early");
        assert_eq!(armed(&t), None, "the expiry read: nothing armed");

        // Armed far away, then wanted sooner: re-armed for the sooner one.
        let far = Instant::now() + Duration::from_secs(3600);
        let _ = tokio::time::timeout(Duration::from_millis(1), t.sleep_until(Some(far))).await;
        let soon = Instant::now() + Duration::from_millis(3);
        tokio::time::timeout(ends, t.sleep_until(Some(soon))).await.expect("the sooner deadline ends the wait");
        assert!(Instant::now() >= soon);

        // Armed soon, then moved later: the earlier expiry does not end the later wait.
        let soon = Instant::now() + Duration::from_millis(2);
        let _ = tokio::time::timeout(Duration::from_millis(1), t.sleep_until(Some(soon))).await;
        let later = Instant::now() + Duration::from_millis(30);
        tokio::time::timeout(ends, t.sleep_until(Some(later))).await.expect("the later deadline ends the wait");
        assert!(Instant::now() >= later, "not ended by the expiry of the deadline it replaced");
    }
}
