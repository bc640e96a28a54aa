//! The driver task's deadline timer. tokio's timers have a 1 ms resolution: a SYNC
//! producer at 1 kHz on them wakes up to a millisecond late and, to never send two SYNCs
//! back to back, skips a period (measured: 2.2 ms periods at a 1 ms setting). So the
//! driver of a real run waits on a Linux `timerfd` with an absolute CLOCK_MONOTONIC
//! deadline (nanosecond resolution, woken through tokio's reactor, no spinning). Tests on
//! tokio's paused clock use tokio's timer (a timerfd knows nothing of a paused clock).

use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::time::Duration;

use tokio::io::unix::AsyncFd;
use tokio::time::Instant;

#[derive(Debug)]
pub enum Timer {
    /// tokio's timer (1 ms resolution; follows a paused test clock).
    Tokio,
    /// A timerfd (real time only), armed at every wait. (Re-arming only when the deadline
    /// changed was tried: in the vcan lane it cut SDO round trips from 2,000/s to 320/s,
    /// for a reason not found; the simple way stays.)
    Precise(AsyncFd<OwnedFd>),
}

fn monotonic_now() -> Duration {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime fills the timespec it is given.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
}

impl Timer {
    /// A timerfd, or tokio's timer if the kernel refuses one (said in the log).
    pub fn precise() -> Timer {
        // SAFETY: plain syscall; the descriptor is owned below.
        let fd = unsafe { libc::timerfd_create(libc::CLOCK_MONOTONIC, libc::TFD_NONBLOCK | libc::TFD_CLOEXEC) };
        if fd < 0 {
            tracing::warn!("no timerfd ({}): the bus driver uses tokio's 1 ms timer", std::io::Error::last_os_error());
            return Timer::Tokio;
        }
        // SAFETY: fd is a new, valid descriptor that nothing else owns.
        let owned = unsafe { OwnedFd::from_raw_fd(fd) };
        // SAFETY: the OwnedFd keeps the descriptor open and the same until the AsyncFd
        // (its owner) is dropped.
        match unsafe { AsyncFd::register(owned) } {
            Ok(a) => Timer::Precise(a),
            Err(e) => {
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
            Timer::Precise(fd) => {
                let wait = deadline.saturating_duration_since(Instant::now());
                if wait.is_zero() {
                    return;
                }
                let at = monotonic_now() + wait;
                let spec = libc::itimerspec {
                    it_interval: libc::timespec { tv_sec: 0, tv_nsec: 0 },
                    it_value: libc::timespec { tv_sec: at.as_secs() as libc::time_t, tv_nsec: at.subsec_nanos() as _ },
                };
                // SAFETY: a timerfd we own; a valid itimerspec.
                let r = unsafe {
                    libc::timerfd_settime(fd.as_raw_fd(), libc::TFD_TIMER_ABSTIME, &spec, std::ptr::null_mut())
                };
                if r != 0 {
                    return tokio::time::sleep_until(deadline).await;
                }
                loop {
                    let Ok(mut guard) = fd.readable().await else {
                        return tokio::time::sleep_until(deadline).await;
                    };
                    let mut expirations = 0u64;
                    // SAFETY: reading the 8-byte expiration count into a u64.
                    let n =
                        unsafe { libc::read(fd.as_raw_fd(), (&mut expirations as *mut u64).cast(), size_of::<u64>()) };
                    if n == size_of::<u64>() as isize {
                        return;
                    }
                    guard.clear_ready();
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
        assert!(matches!(t, Timer::Precise(_)));
        // tokio's own timer rounds a 700 us wait up to its next 1 ms tick (about 0.5 ms
        // late in the median, on top of the wake-up); the timerfd is late by the wake-up
        // only. Compared in the same conditions, so a loaded machine slows both.
        let precise = median_lateness(&mut t).await;
        let tokio = median_lateness(&mut Timer::Tokio).await;
        assert!(precise < tokio, "timerfd median {precise:?}, tokio's {tokio:?}");
        t.sleep_until(Some(Instant::now() - Duration::from_millis(1))).await;
    }
}
