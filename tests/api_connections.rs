//! The API's connection classes over real TCP (`api::server`): a control room's load
//! with the default limits loses nothing, and connections that have passed no guard
//! (idle, or without the token) can never close the operator's page or block an E-stop.
//!
//! Counts, not times: every wait is for an event (a reply, a pushed status), bounded
//! generously only against a hung server.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

use morphd::api::{self, ApiState};
use morphd::daemon::supervisor::SupervisorHandle;
use tokio::io::{AsyncReadExt, AsyncWriteExt};

#[path = "common/daemon.rs"]
mod common_daemon;
use common_daemon::daemon;

const TOKEN: &str = "0123456789abcdef";
/// Against a hung server only; nothing here waits for a time.
const BOUND: Duration = Duration::from_secs(60);

async fn serve(token: Option<&str>, limits: api::server::Limits) -> (SupervisorHandle, SocketAddr) {
    let sup = daemon().await;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let app = api::router(ApiState::new(sup.clone(), token.map(str::to_string)));
    tokio::spawn(api::server::serve(listener, app, limits, std::future::pending()));
    (sup, addr)
}

fn auth(token: Option<&str>) -> String {
    token.map(|t| format!("Authorization: Bearer {t}\r\n")).unwrap_or_default()
}

/// One request on a connection of its own; the status code (0: no reply).
async fn request(addr: SocketAddr, method: &str, path: &str, token: Option<&str>) -> u16 {
    let Ok(mut s) = tokio::net::TcpStream::connect(addr).await else { return 0 };
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\n{}Content-Type: application/json\r\nContent-Length: 2\r\nConnection: close\r\n\r\n{{}}",
        auth(token)
    );
    if s.write_all(head.as_bytes()).await.is_err() {
        return 0;
    }
    let mut out = Vec::new();
    let _ = s.read_to_end(&mut out).await;
    String::from_utf8_lossy(&out).split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0)
}

/// An operator's page: `/api/events` read until `stop`; counts the statuses pushed.
/// Returns whether the server closed it before `stop`.
fn stream(
    addr: SocketAddr,
    token: Option<&'static str>,
    seen: Arc<AtomicUsize>,
    stop: Arc<AtomicBool>,
) -> tokio::task::JoinHandle<bool> {
    tokio::spawn(async move {
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        let head = format!("GET /api/events HTTP/1.1\r\nHost: {addr}\r\n{}\r\n", auth(token));
        s.write_all(head.as_bytes()).await.unwrap();
        let mut buf = vec![0u8; 64 * 1024];
        loop {
            if stop.load(Ordering::Relaxed) {
                return false;
            }
            match tokio::time::timeout(Duration::from_millis(200), s.read(&mut buf)).await {
                Ok(Ok(0)) | Ok(Err(_)) => return true,
                Ok(Ok(n)) => {
                    let text = String::from_utf8_lossy(&buf[..n]);
                    if text.starts_with("HTTP/1.1 ") && !text.starts_with("HTTP/1.1 200") {
                        return true;
                    }
                    seen.fetch_add(text.matches("event: status").count(), Ordering::Relaxed);
                }
                Err(_) => {}
            }
        }
    })
}

/// Waits until every counter has grown past where it stood.
async fn every_stream_gets_more(counts: &[Arc<AtomicUsize>]) {
    let before: Vec<usize> = counts.iter().map(|c| c.load(Ordering::Relaxed)).collect();
    tokio::time::timeout(BOUND, async {
        while counts.iter().zip(&before).any(|(c, b)| c.load(Ordering::Relaxed) <= *b) {
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    })
    .await
    .expect("every stream receives statuses");
}

/// 50 pages and 100 rig scripts at once with the default limits: no stream dropped, no
/// request failed. (With one cap of 128 that closed the oldest connection, this load
/// dropped 281 streams and failed 655 requests.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_control_room_of_100_clients_and_50_pages_loses_nothing() {
    let (_sup, addr) = serve(None, api::server::Limits::default()).await;
    let stop = Arc::new(AtomicBool::new(false));
    let counts: Vec<Arc<AtomicUsize>> = (0..50).map(|_| Arc::new(AtomicUsize::new(0))).collect();
    let pages: Vec<_> = counts.iter().map(|c| stream(addr, None, Arc::clone(c), Arc::clone(&stop))).collect();
    every_stream_gets_more(&counts).await;
    let failed = Arc::new(AtomicUsize::new(0));
    let clients: Vec<_> = (0..100)
        .map(|_| {
            let failed = Arc::clone(&failed);
            tokio::spawn(async move {
                for _ in 0..5 {
                    if request(addr, "GET", "/api/status", None).await != 200 {
                        failed.fetch_add(1, Ordering::Relaxed);
                    }
                }
            })
        })
        .collect();
    for c in clients {
        tokio::time::timeout(BOUND, c).await.expect("the clients finish").unwrap();
    }
    every_stream_gets_more(&counts).await;
    stop.store(true, Ordering::Relaxed);
    let mut dropped = 0;
    for p in pages {
        dropped += usize::from(p.await.unwrap());
    }
    assert_eq!((failed.load(Ordering::Relaxed), dropped), (0, 0), "(failed requests, dropped streams)");
}

/// With a token in force: 300 connections that never send the token (idle) cannot close
/// the operator's page, and an E-stop without the token still gets through; a stream
/// over the cap is refused, the open ones go on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn anonymous_connections_never_close_the_operators_page_or_block_an_estop() {
    let limits = api::server::Limits { max_connections: 64, max_anonymous: 16, max_streams: 2, ..Default::default() };
    let (sup, addr) = serve(Some(TOKEN), limits).await;
    let stop = Arc::new(AtomicBool::new(false));
    let seen = [Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0))];
    let pages: Vec<_> = seen.iter().map(|c| stream(addr, Some(TOKEN), Arc::clone(c), Arc::clone(&stop))).collect();
    every_stream_gets_more(&seen).await;
    // A third page: over the stream cap, refused with 503.
    assert_eq!(request(addr, "GET", "/api/events", Some(TOKEN)).await, 503);
    let mut idle = Vec::new();
    for _ in 0..300 {
        idle.push(tokio::net::TcpStream::connect(addr).await.unwrap());
    }
    // Requests without the token are anonymous too: refused, and they close nothing known.
    for _ in 0..20 {
        assert_eq!(request(addr, "POST", "/api/reset", None).await, 401);
    }
    let estop = tokio::time::timeout(BOUND, request(addr, "POST", "/api/estop", None)).await.expect("answered");
    assert_eq!(estop, 200);
    assert_eq!(sup.status().mode, morphd::daemon::status::Mode::Estop);
    every_stream_gets_more(&seen).await;
    stop.store(true, Ordering::Relaxed);
    for p in pages {
        assert!(!p.await.unwrap(), "the operator's page was closed");
    }
    drop(idle);
}
