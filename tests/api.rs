//! The control API through its router (no listener), against the daemon on the
//! in-process bus; and the binary's `demo` and `run` from the outside.

use std::sync::Arc;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use http_body_util::BodyExt;
use morphd::api::{self, ApiState};
use morphd::bus::{self, BusPort, MemoryBus};
use morphd::canopen::NodeId;
use morphd::canopen::sdo::SdoConfig;
use morphd::daemon::supervisor::{self, StartOptions, SupervisorHandle};
use serde_json::Value;
use tower::ServiceExt;

async fn daemon() -> SupervisorHandle {
    let bus = MemoryBus::new();
    let config = morphd::config::builtin();
    let od = Arc::new(morphd::od::epos2());
    let nodes: Vec<NodeId> = config.drives.iter().map(|d| d.node_id).collect();
    let (_sims, _t) = morphd::sim::runner::spawn(BusPort::Memory(bus.port()), &config, Arc::clone(&od), &nodes);
    let (h, _d) = bus::spawn(BusPort::Memory(bus.port()), SdoConfig::default());
    supervisor::start(h, Arc::new(config), od, StartOptions { commission: true, record: None, stop: None })
        .await
        .unwrap()
}

async fn call(
    app: &axum::Router,
    method: &str,
    path: &str,
    body: Option<&str>,
    token: Option<&str>,
) -> (StatusCode, Value) {
    let mut req = Request::builder().method(method).uri(path);
    if body.is_some() {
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
    let app = api::router(ApiState { sup, token: None });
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
    let res = app.clone().oneshot(Request::builder().uri("/").body(Body::empty()).unwrap()).await.unwrap();
    assert_eq!(res.status(), StatusCode::OK);
    let page = String::from_utf8(res.into_body().collect().await.unwrap().to_bytes().to_vec()).unwrap();
    assert!(page.contains("E-STOP") && page.contains("/api/status"), "the operator page");
}

#[tokio::test(start_paused = true)]
async fn a_token_guards_everything_but_status() {
    let sup = daemon().await;
    let app = api::router(ApiState { sup, token: Some("0123456789abcdef".into()) });
    assert_eq!(call(&app, "GET", "/api/status", None, None).await.0, StatusCode::OK);
    let (code, e) = call(&app, "POST", "/api/estop", None, None).await;
    assert_eq!(code, StatusCode::UNAUTHORIZED);
    assert!(e["error"].as_str().unwrap().contains("Bearer"));
    assert_eq!(call(&app, "POST", "/api/estop", None, Some("wrong")).await.0, StatusCode::UNAUTHORIZED);
    assert_eq!(call(&app, "GET", "/api/flight-cases", None, None).await.0, StatusCode::UNAUTHORIZED);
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
