//! `[supervision] realtime = true`: the daemon's thread (the bus driver, the supervisor and
//! the API share it, see `bus_arg::daemon_runtime`) runs under SCHED_FIFO at
//! [`PRIORITY`], and the process's memory is locked (no page fault in the SYNC path).
//! Threads the runtime starts later for blocking work (the gain check, files) go back to
//! the normal policy, so a long computation never holds a real-time core.
//!
//! A system that refuses is an error naming the limit to raise: the operator asked for
//! real time, and running on without it would hide that it is not there.

use std::fmt;

/// The SCHED_FIFO priority: below the 50 that a PREEMPT_RT kernel gives its interrupt
/// threads, so the CAN controller's interrupt handler still preempts the daemon.
pub const PRIORITY: i32 = 40;

/// What the system refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RealtimeError {
    /// `sched_setscheduler` failed.
    Scheduler { errno: nix::errno::Errno, rtprio_soft: Option<u64>, rtprio_hard: Option<u64> },
    /// `mlockall` failed.
    LockMemory { errno: nix::errno::Errno, memlock_soft_kib: Option<u64> },
}

impl fmt::Display for RealtimeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let limit = |v: Option<u64>| {
            v.map_or_else(|| "unknown".to_string(), |v| if v == u64::MAX { "unlimited".into() } else { v.to_string() })
        };
        match self {
            RealtimeError::Scheduler { errno, rtprio_soft, rtprio_hard } => write!(
                f,
                "[supervision] realtime = true: the system refused SCHED_FIFO priority {PRIORITY} ({errno}). \
                 The process needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least {PRIORITY} (it has {} soft, {} hard); \
                 in a systemd unit set LimitRTPRIO={PRIORITY} (or AmbientCapabilities=CAP_SYS_NICE), from a shell \
                 raise it with `ulimit -r {PRIORITY}` as /etc/security/limits.conf allows; in a container the \
                 runtime must grant CAP_SYS_NICE. Or set realtime = false.",
                limit(*rtprio_soft),
                limit(*rtprio_hard),
            ),
            RealtimeError::LockMemory { errno, memlock_soft_kib } => write!(
                f,
                "[supervision] realtime = true: locking the daemon's memory was refused ({errno}). \
                 RLIMIT_MEMLOCK is {} KiB; in a systemd unit set LimitMEMLOCK=infinity (or give CAP_IPC_LOCK), \
                 from a shell `ulimit -l unlimited` as /etc/security/limits.conf allows. Or set realtime = false.",
                limit(*memlock_soft_kib),
            ),
        }
    }
}

impl std::error::Error for RealtimeError {}

fn rlimit(r: nix::sys::resource::Resource) -> (Option<u64>, Option<u64>) {
    match nix::sys::resource::getrlimit(r) {
        Ok((soft, hard)) => (Some(soft), Some(hard)),
        Err(_) => (None, None),
    }
}

/// With `wanted`, makes the calling thread real-time and locks the process's memory
/// (current and future pages). Called on the daemon's thread once the bus is open; the
/// simulated drives of `--bus mem` have a thread of their own, which takes real time by
/// itself where it may ([`crate::sim::runner::SIM_PRIORITY`]).
pub fn apply(wanted: bool) -> Result<(), RealtimeError> {
    if !wanted {
        return Ok(());
    }
    crate::sched::set_fifo(PRIORITY).map_err(|errno| {
        let (rtprio_soft, rtprio_hard) = rlimit(nix::sys::resource::Resource::RLIMIT_RTPRIO);
        RealtimeError::Scheduler { errno, rtprio_soft, rtprio_hard }
    })?;
    use nix::sys::mman::{MlockAllFlags, mlockall};
    mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE).map_err(|errno| {
        // The thread stays as it was before the refusal: not real time.
        let _ = crate::sched::set_normal();
        let memlock_soft_kib =
            rlimit(nix::sys::resource::Resource::RLIMIT_MEMLOCK).0.map(|b| if b == u64::MAX { b } else { b / 1024 });
        RealtimeError::LockMemory { errno, memlock_soft_kib }
    })?;
    tracing::info!("real time: SCHED_FIFO priority {PRIORITY} for the daemon's thread, memory locked");
    Ok(())
}

/// For the runtime's other threads (`on_thread_start`): the normal policy, whatever the
/// thread that started them had.
pub fn leave() {
    let _ = crate::sched::set_normal();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_refusal_names_the_limit_to_raise() {
        let e =
            RealtimeError::Scheduler { errno: nix::errno::Errno::EPERM, rtprio_soft: Some(0), rtprio_hard: Some(0) };
        let m = e.to_string();
        assert!(m.contains("SCHED_FIFO priority 40 (EPERM"), "{m}");
        assert!(m.contains("it has 0 soft, 0 hard"), "{m}");
        assert!(m.contains("LimitRTPRIO=40") && m.contains("CAP_SYS_NICE") && m.contains("realtime = false"), "{m}");
        let e = RealtimeError::LockMemory { errno: nix::errno::Errno::ENOMEM, memlock_soft_kib: Some(8192) };
        let m = e.to_string();
        assert!(m.contains("RLIMIT_MEMLOCK is 8192 KiB") && m.contains("LimitMEMLOCK=infinity"), "{m}");
    }
}
