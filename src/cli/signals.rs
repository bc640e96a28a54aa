//! The signals that stop a command: SIGINT, SIGTERM and SIGHUP (an ssh session dropped
//! under a foreground `run` must stop the wing as a Ctrl-C would, not kill the daemon
//! with no stop frames). Installed at once, before any work, so none is missed while
//! the runtime is busy; a task then turns the first one into a flag and a wake-up.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use tokio::signal::unix::{SignalKind, signal};
use tokio::sync::watch;

/// Set when a stop signal came; `stopped().await` resolves then.
#[derive(Debug, Clone)]
pub struct Stop {
    pub flag: Arc<AtomicBool>,
    rx: watch::Receiver<Option<&'static str>>,
}

impl Stop {
    /// Installs the handlers now (inside a runtime) and watches them.
    pub fn install() -> std::io::Result<Stop> {
        let (mut int, mut term, mut hup) =
            (signal(SignalKind::interrupt())?, signal(SignalKind::terminate())?, signal(SignalKind::hangup())?);
        let flag = Arc::new(AtomicBool::new(false));
        let (tx, rx) = watch::channel(None);
        let set = Arc::clone(&flag);
        tokio::spawn(async move {
            let name = tokio::select! {
                _ = int.recv() => "SIGINT",
                _ = term.recv() => "SIGTERM",
                _ = hup.recv() => "SIGHUP",
            };
            tracing::warn!("{name}: stopping");
            set.store(true, Ordering::SeqCst);
            let _ = tx.send(Some(name));
        });
        Ok(Stop { flag, rx })
    }

    /// Whether a stop signal has come.
    pub fn is_set(&self) -> bool {
        self.flag.load(Ordering::SeqCst)
    }

    /// Resolves once a stop signal has come (at once if one already has).
    pub async fn stopped(mut self) {
        let _ = self.rx.wait_for(Option::is_some).await;
    }
}
