//! A thread's scheduling policy: SCHED_FIFO at a priority, or back to the normal policy
//! (nix has no `sched_setscheduler`). Used by `[supervision] realtime` for the daemon's
//! thread and by the simulated drives' own thread (`sim::runner::spawn_thread`).

/// Sets the calling thread's policy to SCHED_FIFO at `priority` (1..=99).
pub fn set_fifo(priority: i32) -> Result<(), nix::errno::Errno> {
    set_policy(libc::SCHED_FIFO, priority)
}

/// Puts the calling thread back to the normal policy (SCHED_OTHER).
pub fn set_normal() -> Result<(), nix::errno::Errno> {
    set_policy(libc::SCHED_OTHER, 0)
}

#[allow(unsafe_code)]
fn set_policy(policy: libc::c_int, priority: i32) -> Result<(), nix::errno::Errno> {
    let param = libc::sched_param { sched_priority: priority };
    // SAFETY: a plain syscall on the calling thread (pid 0) with a valid sched_param.
    let r = unsafe { libc::sched_setscheduler(0, policy, &param) };
    if r == 0 { Ok(()) } else { Err(nix::errno::Errno::last()) }
}
