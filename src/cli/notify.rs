//! The systemd service protocol, without a library: `READY=1` once the daemon serves
//! (`Type=notify`), `STOPPING=1` at shutdown, and `WATCHDOG=1` every half of
//! `WATCHDOG_USEC` while the supervisor is alive, judged by its published status
//! still arriving (a stalled supervisor stops the pings and systemd restarts the service,
//! which then waits for a reset: `run --wait-for-reset`). Nothing happens when
//! `NOTIFY_SOCKET` is not set.

use std::os::unix::net::UnixDatagram;
use std::time::Duration;

use crate::daemon::supervisor::SupervisorHandle;

/// Sends one state line to the service manager, if there is one. Abstract socket names
/// (`@...`) are supported.
pub fn notify(state: &str) {
    let Ok(path) = std::env::var("NOTIFY_SOCKET") else { return };
    let Ok(sock) = UnixDatagram::unbound() else { return };
    let sent = if let Some(name) = path.strip_prefix('@') {
        use std::os::linux::net::SocketAddrExt;
        std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())
            .and_then(|addr| sock.send_to_addr(state.as_bytes(), &addr))
    } else {
        sock.send_to(state.as_bytes(), &path)
    };
    if let Err(e) = sent {
        tracing::warn!("notifying the service manager ({path}): {e}");
    }
}

/// The watchdog interval systemd asks for (half of WATCHDOG_USEC), if any and for us.
pub fn watchdog_interval() -> Option<Duration> {
    if let Ok(pid) = std::env::var("WATCHDOG_PID")
        && pid.parse::<u32>().ok() != Some(std::process::id())
    {
        return None;
    }
    let usec: u64 = std::env::var("WATCHDOG_USEC").ok()?.parse().ok()?;
    (usec > 0).then(|| Duration::from_micros(usec / 2))
}

/// Pings the watchdog while the supervisor's status keeps coming (it is published every
/// 50 ms by the supervisor's own loop). Runs until the supervisor ends.
pub async fn watchdog(sup: SupervisorHandle) {
    let Some(every) = watchdog_interval() else { return };
    let mut statuses = sup.subscribe();
    let mut tick = tokio::time::interval(every);
    let mut alive = false;
    loop {
        tokio::select! {
            r = statuses.recv() => match r {
                Ok(_) | Err(tokio::sync::broadcast::error::RecvError::Lagged(_)) => alive = true,
                Err(tokio::sync::broadcast::error::RecvError::Closed) => return,
            },
            _ = tick.tick() => {
                if std::mem::take(&mut alive) {
                    notify("WATCHDOG=1");
                } else {
                    tracing::error!("the supervisor published no status for {} ms: no watchdog ping", every.as_millis());
                }
            }
        }
    }
}
