//! Serving the API with limits of its own, so that the operator's page and an E-stop
//! always get through:
//!
//! - connections are of three classes, each seen by the router's middleware: **anonymous**
//!   (no request has passed the guards yet: idle, half-open, junk, or no token), **known**
//!   (a request passed them, with the token when one is in force), **streams** (serving
//!   `/api/events`, the operator's pages);
//! - anonymous connections have a cap of their own; one more closes the oldest anonymous
//!   one, never a known one or a stream, so whoever reaches the port cannot close the
//!   operator's page by opening connections;
//! - at the cap on all connections, the oldest anonymous one is closed first, then the
//!   oldest known one that is not a stream, a stream last; the new connection (an E-stop,
//!   say) is never the one closed;
//! - event streams have a cap: one more is refused (503) and the open ones go on;
//! - a header-read timeout closes a client that sends nothing or half a request.
//!
//! The accept loop survives running out of file descriptors (it waits and tries again).

use std::collections::VecDeque;
use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, AtomicUsize, Ordering};
use std::time::Duration;

use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use tokio::net::TcpListener;
use tokio::sync::mpsc;
use tokio::task::AbortHandle;

/// The server's limits.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Connections open at once, of every class; one more closes the oldest anonymous one
    /// (then the oldest known one, a stream last).
    pub max_connections: usize,
    /// Anonymous connections open at once; one more closes the oldest anonymous one.
    pub max_anonymous: usize,
    /// `/api/events` streams at once; one more is refused with 503.
    pub max_streams: usize,
    /// A request's header must be in within this.
    pub header_read_timeout: Duration,
}

/// A control room: a few dozen pages and rig scripts (tested with 100 clients arriving at
/// once and 50 streams). Every new connection is anonymous until its first request has
/// passed the guards, so the anonymous cap must take a burst of clients connecting at
/// once (the 65th of 100 closed the first before it was read, at a cap of 64); all of it
/// below the 1024 file descriptors a process gets by default.
impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_connections: DEFAULT_MAX_CONNECTIONS,
            max_anonymous: DEFAULT_MAX_ANONYMOUS,
            max_streams: DEFAULT_MAX_STREAMS,
            header_read_timeout: Duration::from_secs(10),
        }
    }
}

pub const DEFAULT_MAX_CONNECTIONS: usize = 512;
pub const DEFAULT_MAX_ANONYMOUS: usize = 256;
pub const DEFAULT_MAX_STREAMS: usize = 128;

const ANONYMOUS: u8 = 0;
const KNOWN: u8 = 1;
const STREAM: u8 = 2;

/// What a connection has shown itself to be; every request carries its connection's
/// (`Extension<Arc<Conn>>`), for the router's middleware to mark.
#[derive(Debug)]
pub struct Conn {
    class: AtomicU8,
    streams: Arc<AtomicUsize>,
    max_streams: usize,
}

impl Conn {
    /// A request on it passed the guards (and the token, when one is in force).
    pub fn known(&self) {
        let _ = self.class.compare_exchange(ANONYMOUS, KNOWN, Ordering::Relaxed, Ordering::Relaxed);
    }

    /// It starts serving an event stream: a guard that ends the stream's count when
    /// dropped; `None` when the server already serves its maximum of streams.
    pub fn stream(self: &Arc<Self>) -> Option<StreamGuard> {
        let n = self.streams.fetch_add(1, Ordering::Relaxed);
        if n >= self.max_streams {
            self.streams.fetch_sub(1, Ordering::Relaxed);
            return None;
        }
        self.class.store(STREAM, Ordering::Relaxed);
        Some(StreamGuard(Arc::clone(self)))
    }

    pub fn max_streams(&self) -> usize {
        self.max_streams
    }

    fn class(&self) -> u8 {
        self.class.load(Ordering::Relaxed)
    }
}

/// An event stream being served (see `Conn::stream`).
#[derive(Debug)]
pub struct StreamGuard(Arc<Conn>);

impl Drop for StreamGuard {
    fn drop(&mut self) {
        self.0.streams.fetch_sub(1, Ordering::Relaxed);
        self.0.class.store(KNOWN, Ordering::Relaxed);
    }
}

/// Which open connection to close for a new one, if any: the oldest anonymous one at the
/// anonymous cap; at the cap on all, the oldest anonymous, else known, else stream.
fn to_close(open: &VecDeque<(u64, AbortHandle, Arc<Conn>)>, limits: &Limits) -> Option<usize> {
    let oldest = |class: u8| open.iter().position(|(_, _, c)| c.class() == class);
    let anonymous = open.iter().filter(|(_, _, c)| c.class() == ANONYMOUS).count();
    if anonymous >= limits.max_anonymous.max(1) {
        return oldest(ANONYMOUS);
    }
    if open.len() >= limits.max_connections.max(1) {
        return oldest(ANONYMOUS).or_else(|| oldest(KNOWN)).or_else(|| oldest(STREAM));
    }
    None
}

/// Serves `app` on `listener` until `stop` resolves; then every connection is closed
/// (a streaming client such as `/api/events` would otherwise hold the shutdown).
pub async fn serve(listener: TcpListener, app: Router, limits: Limits, stop: impl Future<Output = ()>) {
    let (done_tx, mut done_rx) = mpsc::unbounded_channel::<u64>();
    let mut open: VecDeque<(u64, AbortHandle, Arc<Conn>)> = VecDeque::new();
    let streams = Arc::new(AtomicUsize::new(0));
    let mut next_id = 0u64;
    tokio::pin!(stop);
    loop {
        tokio::select! {
            () = &mut stop => break,
            Some(id) = done_rx.recv() => open.retain(|(i, _, _)| *i != id),
            accepted = listener.accept() => match accepted {
                Ok((stream, peer)) => {
                    while let Some(k) = to_close(&open, &limits) {
                        let (_, oldest, conn) = open.remove(k).expect("an open connection");
                        oldest.abort();
                        let what = ["an anonymous", "a known", "an event-stream"][usize::from(conn.class().min(2))];
                        tracing::warn!(
                            "API: {} connections open ({} anonymous at most, {} in all): closed the oldest, {what} one, for the one from {peer}",
                            open.len() + 1,
                            limits.max_anonymous,
                            limits.max_connections
                        );
                    }
                    let conn = Arc::new(Conn {
                        class: AtomicU8::new(ANONYMOUS),
                        streams: Arc::clone(&streams),
                        max_streams: limits.max_streams,
                    });
                    let _ = stream.set_nodelay(true);
                    let id = next_id;
                    next_id += 1;
                    // Every request knows its client's address (`ConnectInfo`): an E-stop
                    // says who sent it.
                    let service = TowerToHyperService::new(tower::ServiceExt::map_request(
                        app.clone(),
                        {
                            let conn = Arc::clone(&conn);
                            move |mut req: axum::http::Request<hyper::body::Incoming>| {
                                req.extensions_mut().insert(axum::extract::ConnectInfo(peer));
                                req.extensions_mut().insert(Arc::clone(&conn));
                                req
                            }
                        },
                    ));
                    let done = done_tx.clone();
                    let task = tokio::spawn(async move {
                        let mut http = hyper::server::conn::http1::Builder::new();
                        http.timer(TokioTimer::new()).header_read_timeout(limits.header_read_timeout);
                        if let Err(e) = http.serve_connection(TokioIo::new(stream), service).await {
                            tracing::debug!("API connection from {peer}: {e}");
                        }
                        let _ = done.send(id);
                    });
                    open.push_back((id, task.abort_handle(), conn));
                }
                Err(e) => {
                    // Out of file descriptors (EMFILE/ENFILE) or a connection reset before
                    // it was accepted: wait a little, the limit frees descriptors.
                    tracing::warn!("API: accepting a connection: {e}");
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
            },
        }
    }
    for (_, c, _) in open {
        c.abort();
    }
}
