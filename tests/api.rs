//! The control API through its router (no listener), against the daemon on the
//! in-process bus; and the binary's `demo` and `run` from the outside.

use axum::body::Body;
use axum::http::{Request, StatusCode};
use http_body_util::BodyExt;
use morphd::api::{self, ApiState};
use serde_json::Value;
use tower::ServiceExt;

#[path = "common/daemon.rs"]
mod common_daemon;
use common_daemon::daemon;

async fn call(
    app: &axum::Router,
    method: &str,
    path: &str,
    body: Option<&str>,
    token: Option<&str>,
) -> (StatusCode, Value) {
    let mut req = Request::builder().method(method).uri(path).header("host", "127.0.0.1:8080");
    if method == "POST" {
        req = req.header("content-type", "application/json");
    }
    if let Some(t) = token {
        req = req.header("authorization", format!("Bearer {t}"));
    }
    let req = req.body(body.map(|b| Body::from(b.to_string())).unwrap_or_else(Body::empty)).unwrap();
    let res = app.clone().oneshot(req).await.unwrap();
    let code = res.status();
    let bytes = res.into_body().collect().await.unwrap().to_bytes();
    (code, serde_json::from_slice(&bytes).unwrap_or(Value::Null))
}

#[tokio::test(start_paused = true)]
async fn endpoints_and_refusals() {
    let sup = daemon().await;
    let app = api::router(ApiState::new(sup, None));
    let (code, s) = call(&app, "GET", "/api/status", None, None).await;
    assert_eq!(code, StatusCode::OK);
    assert_eq!(s["mode"], "manual");
    let drives = s["drives"].as_array().unwrap();
    assert_eq!(drives.len(), 4);
    for key in ["node", "name", "nmt", "state", "setpoint_mm", "position_mm", "lvdt_mm", "fault"] {
        assert!(drives[0].get(key).is_some(), "{key}");
    }
    let (code, t) = call(&app, "GET", "/api/flight-cases", None, None).await;
    assert_eq!(code, StatusCode::OK);
    assert!(t["cases"].as_array().unwrap().iter().any(|c| c["id"] == 19));
    let (code, _) = call(&app, "POST", "/api/setpoint", Some(r#"{"dy_mm": [0.5, 0.4, 0.5, 0.4]}"#), None).await;
    assert_eq!(code, StatusCode::OK);
    let (code, e) = call(&app, "POST", "/api/setpoint", Some(r#"{"dy_mm": [9, 0, 0, 0]}"#), None).await;
    assert_eq!(code, StatusCode::BAD_REQUEST);
    assert!(e["error"].as_str().unwrap().contains("outside its travel"), "{e}");
    let (code, e) = call(&app, "POST", "/api/setpoint", Some(r#"{"dy_mm": [0.5, 0.4]}"#), None).await;
    assert_eq!(code, StatusCode::BAD_REQUEST, "{e}");
    assert!(e["error"].as_str().unwrap().contains("2 setpoints given; this configuration has 4 drives"), "{e}");
    let (code, e) = call(&app, "POST", "/api/flight-case", Some(r#"{"id": 19}"#), None).await;
    assert_eq!(code, StatusCode::CONFLICT, "{e}");
    let (code, _) = call(&app, "POST", "/api/mode", Some(r#"{"mode": "flight_case"}"#), None).await;
    assert_eq!(code, StatusCode::OK);
    let (code, e) = call(&app, "POST", "/api/flight-case", Some(r#"{"id": 4242}"#), None).await;
    assert_eq!(code, StatusCode::NOT_FOUND, "{e}");
    // Within one SYNC period of the last setpoint: over the bus budget.
    let (code, e) = call(&app, "POST", "/api/flight-case", Some(r#"{"id": 19}"#), None).await;
    assert_eq!(code, StatusCode::TOO_MANY_REQUESTS, "{e}");
    assert!(e["error"].as_str().unwrap().contains("bus budget"), "{e}");
    tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    let (code, _) = call(&app, "POST", "/api/flight-case", Some(r#"{"id": 19}"#), None).await;
    assert_eq!(code, StatusCode::OK);
    let (code, e) = call(&app, "POST", "/api/mode", Some(r#"{"mode": "warp"}"#), None).await;
    assert_eq!(code, StatusCode::BAD_REQUEST, "{e}");
    let (code, _) = call(&app, "POST", "/api/estop", None, None).await;
    assert_eq!(code, StatusCode::OK);
    let (code, e) = call(&app, "POST", "/api/setpoint", Some(r#"{"dy_mm": [0, 0, 0, 0]}"#), None).await;
    assert_eq!(code, StatusCode::CONFLICT);
    assert!(e["error"].as_str().unwrap().contains("E-stop"), "{e}");
    let (code, _) = call(&app, "POST", "/api/reset", None, None).await;
    assert_eq!(code, StatusCode::OK);
    let (code, _) = call(&app, "GET", "/api/nothing", None, None).await;
    assert_eq!(code, StatusCode::NOT_FOUND);
    let res = app
        .clone()
        .oneshot(Request::builder().uri("/").header("host", "localhost:8080").body(Body::empty()).unwrap())
        .await
        .unwrap();
    assert_eq!(res.status(), StatusCode::OK);
    let page = String::from_utf8(res.into_body().collect().await.unwrap().to_bytes().to_vec()).unwrap();
    assert!(page.contains("E-STOP") && page.contains("/api/events"), "the operator page");
}

/// The token guards everything but the status and the E-stop: a stop never waits for a
/// credential (before: 401, and the wing kept moving).
#[tokio::test(start_paused = true)]
async fn a_token_guards_everything_but_status_and_the_estop() {
    let sup = daemon().await;
    let app = api::router(ApiState::new(sup.clone(), Some("0123456789abcdef".into())));
    assert_eq!(call(&app, "GET", "/api/status", None, None).await.0, StatusCode::OK);
    let (code, e) = call(&app, "POST", "/api/reset", None, None).await;
    assert_eq!(code, StatusCode::UNAUTHORIZED);
    assert!(e["error"].as_str().unwrap().contains("Bearer"));
    assert_eq!(
        call(&app, "POST", "/api/mode", Some(r#"{"mode": "manual"}"#), Some("wrong")).await.0,
        StatusCode::UNAUTHORIZED
    );
    assert_eq!(call(&app, "GET", "/api/flight-cases", None, None).await.0, StatusCode::UNAUTHORIZED);
    assert_eq!(call(&app, "POST", "/api/estop", None, None).await.0, StatusCode::OK);
    assert_eq!(sup.status().mode, morphd::daemon::status::Mode::Estop);
    assert_eq!(call(&app, "POST", "/api/estop", None, Some("wrong")).await.0, StatusCode::OK);
    assert_eq!(call(&app, "POST", "/api/estop", None, Some("0123456789abcdef")).await.0, StatusCode::OK);
    assert!(api::check_listen(&"0.0.0.0:8080".parse().unwrap(), &None).is_err());
    assert!(api::check_listen(&"0.0.0.0:8080".parse().unwrap(), &Some("0123456789abcdef".into())).is_ok());
    assert!(api::check_listen(&"127.0.0.1:8080".parse().unwrap(), &None).is_ok());
}

#[test]
fn demo_runs_from_a_fresh_folder_and_stops_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_morphd"))
        .args(["demo", "--listen", "127.0.0.1:0", "--seconds", "4"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("flight case 19"), "{out}");
    assert!(out.contains("control API on http://127.0.0.1:"), "{out}");
    assert!(out.contains("stopped: quick stop and disable sent to every drive"), "{out}");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_morphd"))
        .args(["run", "--bus", "mem", "--listen", "0.0.0.0:0"])
        .env_remove("MORPHD_API_TOKEN")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not a loopback address"));
}

/// One request with the headers given (no defaults), for the defences.
async fn raw(
    app: &axum::Router,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: &str,
) -> (StatusCode, Value) {
    let mut req = Request::builder().method(method).uri(path);
    for (k, v) in headers {
        req = req.header(*k, *v);
    }
    let res = app.clone().oneshot(req.body(Body::from(body.to_string())).unwrap()).await.unwrap();
    let code = res.status();
    let bytes = res.into_body().collect().await.unwrap().to_bytes();
    (code, serde_json::from_slice(&bytes).unwrap_or(Value::Null))
}

/// A page on another origin, a DNS-rebinding host name, a form or text/plain POST: all
/// refused before any handler runs, so none can clear an E-stop or move the wing. (Before:
/// `/api/reset` and `/api/estop` took any POST from anywhere.)
#[tokio::test(start_paused = true)]
async fn other_origins_rebinding_hosts_and_non_json_posts_are_refused() {
    let sup = daemon().await;
    let app = api::router(ApiState::new(sup.clone(), None));
    let host = ("host", "127.0.0.1:8080");
    let json = ("content-type", "application/json");
    sup.request(morphd::daemon::supervisor::Request::Estop).await.unwrap();
    // A cross-origin form and a text/plain fetch: 415, and the E-stop stands.
    for ct in ["application/x-www-form-urlencoded", "text/plain", "multipart/form-data; boundary=x"] {
        let (code, e) = raw(&app, "POST", "/api/reset", &[host, ("content-type", ct)], "").await;
        assert_eq!(code, StatusCode::UNSUPPORTED_MEDIA_TYPE, "{ct}: {e}");
    }
    let (code, _) = raw(&app, "POST", "/api/reset", &[host], "").await;
    assert_eq!(code, StatusCode::UNSUPPORTED_MEDIA_TYPE, "no content type");
    // Another origin, even with the right content type (the browser would preflight it,
    // and no CORS header is ever granted; a non-browser client gets 403 too).
    let (code, e) = raw(&app, "POST", "/api/reset", &[host, json, ("origin", "http://evil.example")], "{}").await;
    assert_eq!(code, StatusCode::FORBIDDEN);
    assert!(e["error"].as_str().unwrap().contains("not this server's own"), "{e}");
    // DNS rebinding: the attacker's name resolves to us, the Host header says so.
    let (code, e) = raw(&app, "GET", "/api/status", &[("host", "evil.example:8080")], "").await;
    assert_eq!(code, StatusCode::FORBIDDEN, "{e}");
    let (code, _) = raw(&app, "POST", "/api/reset", &[("host", "evil.example:8080"), json], "{}").await;
    assert_eq!(code, StatusCode::FORBIDDEN);
    assert_eq!(sup.status().mode, morphd::daemon::status::Mode::Estop, "nothing cleared the E-stop");
    // A body where none is taken is refused; `{}` and nothing are fine.
    let (code, e) = raw(&app, "POST", "/api/reset", &[host, json], r#"{"force": true}"#).await;
    assert_eq!(code, StatusCode::BAD_REQUEST, "{e}");
    // The page's own origin, JSON: taken; the reply's mode is the one the request left.
    let (code, r) = raw(&app, "POST", "/api/reset", &[host, json, ("origin", "http://127.0.0.1:8080")], "{}").await;
    assert_eq!((code, r["mode"].as_str()), (StatusCode::OK, Some("manual")), "{r}");
    let (code, r) = raw(&app, "POST", "/api/estop", &[("host", "localhost:8080"), json], "").await;
    assert_eq!((code, r["mode"].as_str()), (StatusCode::OK, Some("estop")), "{r}");
    // The E-stop takes what rig scripts send: a form type, text, no type, a body, no
    // Host a browser would send; only a page of another origin is refused.
    for headers in [
        vec![host, ("content-type", "application/x-www-form-urlencoded")],
        vec![host, ("content-type", "text/plain")],
        vec![host],
        vec![("host", "rig-pc.lab:8080")],
    ] {
        sup.request(morphd::daemon::supervisor::Request::Reset).await.unwrap();
        let (code, r) = raw(&app, "POST", "/api/estop", &headers, "stop=1").await;
        assert_eq!((code, r["mode"].as_str()), (StatusCode::OK, Some("estop")), "{headers:?}: {r}");
    }
    let (code, _) = raw(&app, "POST", "/api/estop", &[host, ("origin", "http://evil.example")], "").await;
    assert_eq!(code, StatusCode::FORBIDDEN);
    // 405 with the JSON error body; HEAD like GET.
    let (code, e) = raw(&app, "GET", "/api/estop", &[host], "").await;
    assert_eq!(code, StatusCode::METHOD_NOT_ALLOWED);
    assert!(e["error"].as_str().unwrap().contains("it takes POST"), "{e}");
    let (code, e) = raw(&app, "DELETE", "/api/status", &[host], "").await;
    assert_eq!(code, StatusCode::METHOD_NOT_ALLOWED);
    assert!(e["error"].as_str().unwrap().contains("GET"), "{e}");
    let (code, _) = raw(&app, "HEAD", "/api/status", &[host], "").await;
    assert_eq!(code, StatusCode::OK);
    // A name given with --allow-host is accepted.
    let named = api::router(ApiState {
        hosts: api::guard::HostPolicy::new(&["wing-rig.lab".into()]),
        ..ApiState::new(sup, None)
    });
    assert_eq!(raw(&named, "GET", "/api/status", &[("host", "wing-rig.lab:8080")], "").await.0, StatusCode::OK);
}

async fn post_raw(addr: std::net::SocketAddr, path: &str) -> String {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
    let req = format!(
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\nContent-Length: 2\r\nConnection: close\r\n\r\n{{}}"
    );
    s.write_all(req.as_bytes()).await.unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).await.unwrap();
    out
}

/// 50 clients hold connections open and send nothing (the limit lowered to 8): the
/// E-stop still gets a connection and is answered at once, because a new connection
/// closes the oldest; a client that sends half a header is closed after the header-read
/// timeout. (Before: 500 half-open connections were held for 45 s, and with the file
/// descriptors gone, E-stop was unreachable.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn estop_gets_through_while_idle_clients_hold_every_connection() {
    use std::time::{Duration, Instant};
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let sup = daemon().await;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let limits = api::server::Limits {
        max_connections: 8,
        max_anonymous: 8,
        max_streams: 4,
        header_read_timeout: Duration::from_millis(300),
    };
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server =
        tokio::spawn(api::server::serve(listener, api::router(ApiState::new(sup.clone(), None)), limits, async {
            let _ = stopped.await;
        }));
    let mut idle = Vec::new();
    for _ in 0..50 {
        idle.push(tokio::net::TcpStream::connect(addr).await.unwrap());
    }
    // Without the cap closing the oldest, this waits for ever (the idle clients never
    // close); the bound is generous so a loaded machine does not fail it.
    let reply = tokio::time::timeout(Duration::from_secs(10), post_raw(addr, "/api/estop")).await.expect("answered");
    assert!(reply.starts_with("HTTP/1.1 200"), "{reply}");
    assert_eq!(sup.status().mode, morphd::daemon::status::Mode::Estop);
    // Half a header, then nothing: closed by the server after the timeout.
    let mut half = tokio::net::TcpStream::connect(addr).await.unwrap();
    half.write_all(b"GET /api/status HTTP/1.1\r\nHo").await.unwrap();
    let t0 = Instant::now();
    let mut buf = [0u8; 256];
    // Closed by the header-read timeout: never before it (a lower bound holds on any
    // machine), and long before the client would give up.
    let n = tokio::time::timeout(Duration::from_secs(10), half.read(&mut buf)).await.expect("closed").unwrap_or(0);
    let elapsed = t0.elapsed();
    assert!(elapsed >= Duration::from_millis(250), "{elapsed:?}");
    let text = String::from_utf8_lossy(&buf[..n]).to_string();
    assert!(n == 0 || text.starts_with("HTTP/1.1 408"), "{text}");
    drop(idle);
    stop.send(()).unwrap();
    tokio::time::timeout(Duration::from_secs(2), server).await.expect("the server stops").unwrap();
}

/// `/api/events` pushes the status (the same JSON as `/api/status`) as Server-Sent
/// Events at 20 Hz; `/api/history` has the last seconds for a page opened late.
#[tokio::test(start_paused = true)]
async fn events_are_pushed_and_history_covers_the_last_seconds() {
    let sup = daemon().await;
    let app = api::router(ApiState::new(sup.clone(), None));
    let req = Request::builder().uri("/api/events").header("host", "127.0.0.1:8080").body(Body::empty()).unwrap();
    let res = app.clone().oneshot(req).await.unwrap();
    assert_eq!(res.status(), StatusCode::OK);
    assert_eq!(res.headers()["content-type"], "text/event-stream");
    let mut body = res.into_body();
    let mut seen = Vec::new();
    while seen.len() < 7 {
        let frame =
            tokio::time::timeout(std::time::Duration::from_secs(1), body.frame()).await.unwrap().unwrap().unwrap();
        let Ok(data) = frame.into_data() else { continue };
        let text = String::from_utf8(data.to_vec()).unwrap();
        if let Some(json) = text.strip_prefix("event: status\ndata: ") {
            let s: Value = serde_json::from_str(json.trim_end()).unwrap();
            assert_eq!(s["drives"].as_array().unwrap().len(), 4);
            seen.push(s["t_s"].as_f64().unwrap());
        }
    }
    // 20 Hz: one every 50 ms (the first two, the snapshot at subscribing and the first
    // tick, may come together), in order; t_s is that of the latest input (a SYNC's).
    for w in seen.windows(2).skip(2) {
        assert!((w[1] - w[0] - 0.05).abs() < 0.011, "{seen:?}");
    }
    tokio::time::sleep(std::time::Duration::from_secs(3)).await;
    let (code, h) = call(&app, "GET", "/api/history?seconds=2", None, None).await;
    assert_eq!(code, StatusCode::OK);
    let samples = h["samples"].as_array().unwrap();
    assert!((38..=42).contains(&samples.len()), "2 s at 20 Hz: {}", samples.len());
    let t: Vec<f64> = samples.iter().map(|s| s["t_s"].as_f64().unwrap()).collect();
    assert!(t.windows(2).all(|w| w[1] > w[0]) && t[t.len() - 1] - t[0] <= 2.0, "{t:?}");
    assert!(samples[0]["drives"][0].get("lvdt_mm").is_some());
    for bad in ["seconds=0", "seconds=601", "seconds=abc", "minutes=1"] {
        let (code, e) = call(&app, "GET", &format!("/api/history?{bad}"), None, None).await;
        assert_eq!(code, StatusCode::BAD_REQUEST, "{bad}: {e}");
    }
}

/// `/metrics` parses as Prometheus text (prometheus-parse, an independent parser) and
/// counts what happened: frames by class, SDO requests of the commissioning, setpoints
/// accepted and refused, each drive's feedback age.
#[tokio::test(start_paused = true)]
async fn metrics_parse_as_prometheus_text_and_count_what_happened() {
    let sup = daemon().await;
    let app = api::router(ApiState::new(sup.clone(), None));
    tokio::time::sleep(std::time::Duration::from_millis(500)).await;
    assert_eq!(
        call(&app, "POST", "/api/setpoint", Some(r#"{"dy_mm": [0.5, 0.4, 0.5, 0.4]}"#), None).await.0,
        StatusCode::OK
    );
    assert_eq!(
        call(&app, "POST", "/api/setpoint", Some(r#"{"dy_mm": [9, 0, 0, 0]}"#), None).await.0,
        StatusCode::BAD_REQUEST
    );
    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
    let req = Request::builder().uri("/metrics").header("host", "127.0.0.1:8080").body(Body::empty()).unwrap();
    let res = app.clone().oneshot(req).await.unwrap();
    assert_eq!(res.status(), StatusCode::OK);
    assert!(res.headers()["content-type"].to_str().unwrap().starts_with("text/plain; version=0.0.4"));
    let text = String::from_utf8(res.into_body().collect().await.unwrap().to_bytes().to_vec()).unwrap();
    let lines = text.lines().map(|l| Ok(l.to_string()));
    let scrape = prometheus_parse::Scrape::parse(lines).expect("valid Prometheus text");
    let value = |name: &str, labels: &[(&str, &str)]| -> f64 {
        let s = scrape
            .samples
            .iter()
            .find(|s| s.metric == name && labels.iter().all(|(k, v)| s.labels.get(k) == Some(*v)))
            .unwrap_or_else(|| panic!("{name} {labels:?} not in:\n{text}"));
        match s.value {
            prometheus_parse::Value::Counter(v)
            | prometheus_parse::Value::Gauge(v)
            | prometheus_parse::Value::Untyped(v) => v,
            _ => panic!("{name}: {:?}", s.value),
        }
    };
    assert!(value("morphd_sdo_requests_total", &[]) > 100.0, "the commissioning's SDO requests");
    assert!(value("morphd_frames_total", &[("class", "tpdo"), ("direction", "rx")]) > 100.0);
    assert!(value("morphd_frames_total", &[("class", "sync"), ("direction", "tx")]) > 10.0);
    assert_eq!(value("morphd_setpoints_total", &[("result", "accepted")]), 1.0);
    assert_eq!(value("morphd_setpoints_total", &[("result", "refused")]), 1.0);
    let age = value("morphd_feedback_age_seconds", &[("node", "1")]);
    assert!((0.0..0.05).contains(&age), "fresh feedback: {age}");
    assert_eq!(value("morphd_bus_up", &[]), 1.0);
    assert_eq!(value("morphd_mode", &[("mode", "manual")]), 1.0);
    assert_eq!(value("morphd_sdo_timeouts_total", &[]), 0.0);
}
