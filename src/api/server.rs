//! Serving the API with limits of its own: a cap on open connections, where a new
//! connection closes the oldest one (so an E-stop always gets a connection, however
//! many a misbehaving client holds open), and a header-read timeout (a client that
//! opens a connection and sends nothing, or half a request, is closed after it). The
//! accept loop survives running out of file descriptors (it waits and tries again).

use std::collections::VecDeque;
use std::future::Future;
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
    /// Connections open at once; one more closes the oldest.
    pub max_connections: usize,
    /// A request's header must be in within this.
    pub header_read_timeout: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Limits { max_connections: 128, header_read_timeout: Duration::from_secs(10) }
    }
}

/// Serves `app` on `listener` until `stop` resolves; then every connection is closed
/// (a streaming client such as `/api/events` would otherwise hold the shutdown).
pub async fn serve(listener: TcpListener, app: Router, limits: Limits, stop: impl Future<Output = ()>) {
    let (done_tx, mut done_rx) = mpsc::unbounded_channel::<u64>();
    let mut open: VecDeque<(u64, AbortHandle)> = VecDeque::new();
    let mut next_id = 0u64;
    tokio::pin!(stop);
    loop {
        tokio::select! {
            () = &mut stop => break,
            Some(id) = done_rx.recv() => open.retain(|(i, _)| *i != id),
            accepted = listener.accept() => match accepted {
                Ok((stream, peer)) => {
                    while open.len() >= limits.max_connections.max(1) {
                        let (_, oldest) = open.pop_front().expect("not empty");
                        oldest.abort();
                        tracing::warn!(
                            "API: {} connections open (the limit): closed the oldest for the one from {peer}",
                            limits.max_connections
                        );
                    }
                    let _ = stream.set_nodelay(true);
                    let id = next_id;
                    next_id += 1;
                    // Every request knows its client's address (`ConnectInfo`): an E-stop
                    // says who sent it.
                    let service = TowerToHyperService::new(tower::ServiceExt::map_request(
                        app.clone(),
                        move |mut req: axum::http::Request<hyper::body::Incoming>| {
                            req.extensions_mut().insert(axum::extract::ConnectInfo(peer));
                            req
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
                    open.push_back((id, task.abort_handle()));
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
    for (_, c) in open {
        c.abort();
    }
}
