//! CPU time of a thread or of the process (`getrusage`), for the benchmarks that split a
//! run's CPU between the daemon and the simulated drives.

use std::time::Duration;

pub use nix::sys::resource::UsageWho;

/// The CPU time (user + system) of the calling thread (`RUSAGE_THREAD`) or the process
/// (`RUSAGE_SELF`); `None` when the kernel refuses.
pub fn cpu_time(who: UsageWho) -> Option<Duration> {
    let u = nix::sys::resource::getrusage(who).ok()?;
    let tv = |t: nix::sys::time::TimeVal| {
        Duration::from_secs(u64::try_from(t.tv_sec()).unwrap_or(0))
            + Duration::from_micros(u64::try_from(t.tv_usec()).unwrap_or(0))
    };
    Some(tv(u.user_time()) + tv(u.system_time()))
}
