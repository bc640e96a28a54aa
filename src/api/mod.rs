//! The control API: HTTP JSON on loopback by default. The router comes from a function
//! so tests call it without a listener. Off loopback, every request but
//! `GET /api/status` must carry `Authorization: Bearer <token>`; `guard` has the
//! defences every request passes first (Host, Origin, JSON on every POST).

pub mod guard;
pub mod metrics;
pub mod server;

use axum::extract::rejection::JsonRejection;
use axum::extract::{Request, State};
use axum::http::{HeaderMap, Method, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::json;

use crate::daemon::status::Mode;
use crate::daemon::supervisor::{Refusal, Request as Command, SupervisorHandle};

#[derive(Clone)]
pub struct ApiState {
    pub sup: SupervisorHandle,
    /// Required on every request but GET /api/status, when set.
    pub token: Option<String>,
    /// The host names accepted besides IP literals and localhost.
    pub hosts: guard::HostPolicy,
}

impl ApiState {
    pub fn new(sup: SupervisorHandle, token: Option<String>) -> ApiState {
        ApiState { sup, token, hosts: guard::HostPolicy::default() }
    }
}

/// A refusal as HTTP: 4xx with `{"error": "..."}`.
pub struct ApiError(StatusCode, String);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.0, Json(json!({ "error": self.1 }))).into_response()
    }
}

impl From<Refusal> for ApiError {
    fn from(r: Refusal) -> Self {
        let code = match &r {
            Refusal::Setpoint(_) | Refusal::EstopIsNotAMode => StatusCode::BAD_REQUEST,
            Refusal::InEstop
            | Refusal::WrongMode { .. }
            | Refusal::Busy { .. }
            | Refusal::Cancelled { .. }
            | Refusal::NotReferenced { .. }
            | Refusal::NothingToReference
            | Refusal::CannotReference { .. } => StatusCode::CONFLICT,
            Refusal::UnknownFlightCase { .. } => StatusCode::NOT_FOUND,
            Refusal::Failed { .. } => StatusCode::INTERNAL_SERVER_ERROR,
            Refusal::Stopped => StatusCode::INTERNAL_SERVER_ERROR,
            Refusal::BusDown { .. } | Refusal::EstopNotSent { .. } => StatusCode::SERVICE_UNAVAILABLE,
            Refusal::TooFast { .. } => StatusCode::TOO_MANY_REQUESTS,
        };
        ApiError(code, r.to_string())
    }
}

impl From<JsonRejection> for ApiError {
    fn from(r: JsonRejection) -> Self {
        ApiError(
            StatusCode::BAD_REQUEST,
            format!("the request body is not what this endpoint takes: {}", r.body_text()),
        )
    }
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CaseBody {
    id: u32,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct SetpointBody {
    /// One per configured drive, in the order of the configuration.
    dy_mm: Vec<f64>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ModeBody {
    mode: Mode,
}

type Reply = Result<Json<serde_json::Value>, ApiError>;

/// The request's answer: the mode as the supervisor left it when it took this request
/// (not a later snapshot).
async fn done(sup: &SupervisorHandle, c: Command) -> Reply {
    let mode = sup.request(c).await?;
    Ok(Json(json!({ "ok": true, "mode": mode })))
}

/// The operator page (the paper's GUI, Fig. 16): E-stop, modes, flight cases, the four
/// displacements and their plots, all through this same API.
pub const OPERATOR_PAGE: &str = include_str!("operator.html");

async fn operator_page() -> axum::response::Html<&'static str> {
    axum::response::Html(OPERATOR_PAGE)
}

async fn status(State(s): State<ApiState>) -> Json<crate::daemon::status::Status> {
    Json(s.sup.status())
}

/// `GET /api/events`: the status as Server-Sent Events (`event: status`, the same JSON
/// as `GET /api/status`) at the publishing rate, 20 Hz; a comment every 2 s keeps idle
/// proxies from closing it. A reader that falls behind skips to the newest.
async fn events(
    State(s): State<ApiState>,
    conn: Option<axum::Extension<std::sync::Arc<server::Conn>>>,
) -> Result<
    axum::response::Sse<impl futures_util::Stream<Item = Result<axum::response::sse::Event, std::convert::Infallible>>>,
    ApiError,
> {
    use axum::response::sse::{Event, KeepAlive};
    use tokio::sync::broadcast::error::RecvError;
    // Counted while it lives (the guard goes with the stream); over the cap, refused.
    let guard = match conn {
        Some(axum::Extension(c)) => Some(c.stream().ok_or_else(|| {
            ApiError(
                StatusCode::SERVICE_UNAVAILABLE,
                format!(
                    "{} event streams are open (the limit, --max-streams): close a page, or use GET /api/status",
                    c.max_streams()
                ),
            )
        })?),
        None => None,
    };
    let first = std::sync::Arc::new(s.sup.status());
    let rx = s.sup.subscribe();
    let stream = futures_util::stream::unfold((Some(first), rx, guard), |(first, mut rx, guard)| async move {
        let status = match first {
            Some(f) => f,
            None => loop {
                match rx.recv().await {
                    Ok(st) => break st,
                    Err(RecvError::Lagged(_)) => continue,
                    Err(RecvError::Closed) => return None,
                }
            },
        };
        let event = Event::default()
            .event("status")
            .json_data(&*status)
            .unwrap_or_else(|e| Event::default().comment(e.to_string()));
        Some((Ok(event), (None, rx, guard)))
    });
    Ok(axum::response::Sse::new(stream).keep_alive(KeepAlive::new().interval(std::time::Duration::from_secs(2))))
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct HistoryQuery {
    seconds: Option<f64>,
}

/// `GET /api/history?seconds=N` (default 60, at most 600): the samples, oldest first.
async fn history(
    State(s): State<ApiState>,
    query: Result<axum::extract::Query<HistoryQuery>, axum::extract::rejection::QueryRejection>,
) -> Reply {
    let q = query
        .map_err(|e| ApiError(StatusCode::BAD_REQUEST, format!("{e}: the query takes seconds=N (0 < N <= 600)")))?;
    let max = crate::daemon::history::SPAN.as_secs_f64();
    let seconds = q.seconds.unwrap_or(60.0);
    if !(seconds > 0.0 && seconds <= max) {
        return Err(ApiError(
            StatusCode::BAD_REQUEST,
            format!("seconds={seconds} is not accepted: 0 < seconds <= {max}"),
        ));
    }
    let samples = s.sup.history(seconds);
    Ok(Json(json!({ "period_s": crate::daemon::history::PERIOD.as_secs_f64(), "samples": samples })))
}

async fn prometheus(State(s): State<ApiState>) -> impl IntoResponse {
    let text = metrics::render(&s.sup.status(), &s.sup.bus.counters());
    ([(axum::http::header::CONTENT_TYPE, "text/plain; version=0.0.4; charset=utf-8")], text)
}

async fn flight_cases(State(s): State<ApiState>) -> Json<crate::daemon::flight_cases::FlightCaseTable> {
    Json((*s.sup.table).clone())
}

async fn flight_case(State(s): State<ApiState>, body: Result<Json<CaseBody>, JsonRejection>) -> Reply {
    let Json(b) = body?;
    done(&s.sup, Command::FlightCase(b.id)).await
}

async fn setpoint(State(s): State<ApiState>, body: Result<Json<SetpointBody>, JsonRejection>) -> Reply {
    let Json(b) = body?;
    done(&s.sup, Command::Setpoint(b.dy_mm)).await
}

async fn mode(State(s): State<ApiState>, body: Result<Json<ModeBody>, JsonRejection>) -> Reply {
    let Json(b) = body?;
    done(&s.sup, Command::Mode(b.mode)).await
}

/// The body of a request that takes no value: empty or `{}`.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Empty {}

fn no_value(body: &axum::body::Bytes) -> Result<(), ApiError> {
    if body.iter().all(u8::is_ascii_whitespace) || serde_json::from_slice::<Empty>(body).is_ok() {
        return Ok(());
    }
    Err(ApiError(StatusCode::BAD_REQUEST, "this request takes no value: send {} (or nothing) as its body".into()))
}

async fn estop(State(s): State<ApiState>, req: Request) -> Reply {
    // Whatever the body (a form, text, nothing): a stop is a stop.
    let source = client_of(&req);
    let mode = s.sup.request_from(Command::Estop, Some(source)).await.map_err(ApiError::from)?;
    Ok(Json(serde_json::json!({ "ok": true, "mode": mode })))
}

/// Who sent a request, for the event log: the peer address (when the server knows it),
/// the user agent, and whether it carried the token. Control characters are dropped so
/// that a header cannot forge a log line.
fn client_of(req: &Request) -> String {
    let peer = req
        .extensions()
        .get::<axum::extract::ConnectInfo<std::net::SocketAddr>>()
        .map_or_else(|| "an unknown address".to_string(), |c| c.0.to_string());
    let agent: String = req
        .headers()
        .get(axum::http::header::USER_AGENT)
        .map(|v| String::from_utf8_lossy(v.as_bytes()).chars().filter(|c| !c.is_control()).take(120).collect())
        .unwrap_or_else(|| "no user agent".into());
    let anonymous = req.extensions().get::<Anonymous>().is_some();
    format!("{peer}, {agent}{}", if anonymous { ", without the API token" } else { "" })
}

/// Marks an E-stop that came without the configured token (taken all the same).
#[derive(Clone, Copy)]
struct Anonymous;

async fn reset(State(s): State<ApiState>, body: axum::body::Bytes) -> Reply {
    no_value(&body)?;
    done(&s.sup, Command::Reset).await
}

async fn rereference(State(s): State<ApiState>, body: axum::body::Bytes) -> Reply {
    no_value(&body)?;
    done(&s.sup, Command::Rereference).await
}

async fn authorize(
    State(s): State<ApiState>,
    headers: HeaderMap,
    req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    if req.method() == Method::POST && req.uri().path() == "/api/estop" {
        guard::check_stop(&headers)?;
        let mut req = req;
        if s.token.as_ref().is_some_and(|t| !guard::token_ok(&headers, t)) {
            req.extensions_mut().insert(Anonymous);
        }
        return Ok(next.run(req).await);
    }
    guard::check(&s.hosts, req.method(), &headers)?;
    // The page itself is static; every request it makes carries the token.
    let read = req.method() == Method::GET || req.method() == Method::HEAD;
    let open = read && matches!(req.uri().path(), "/api/status" | "/");
    if let (Some(token), false) = (&s.token, open)
        && !guard::token_ok(&headers, token)
    {
        return Err(ApiError(
            StatusCode::UNAUTHORIZED,
            "this request needs the header `Authorization: Bearer <token>` (supervision.api_token or MORPHD_API_TOKEN)"
                .into(),
        ));
    }
    // Passed every guard (with the token, when one is in force, or on a page and status
    // read when none is): the connection is no longer anonymous.
    if (s.token.is_none() || !open)
        && let Some(c) = req.extensions().get::<std::sync::Arc<server::Conn>>()
    {
        c.known();
    }
    Ok(next.run(req).await)
}

async fn method_not_allowed(method: Method, uri: axum::http::Uri) -> ApiError {
    let path = uri.path();
    let allowed = match path {
        "/" | "/api/status" | "/api/flight-cases" | "/api/events" | "/api/history" | "/metrics" => "GET (or HEAD)",
        _ => "POST",
    };
    ApiError(StatusCode::METHOD_NOT_ALLOWED, format!("{method} is not taken by {path}: it takes {allowed}"))
}

async fn not_found() -> ApiError {
    ApiError(StatusCode::NOT_FOUND, "no such endpoint; see GET /metrics, GET /api/status, GET /api/events, GET /api/history, GET /api/flight-cases, POST /api/flight-case, /api/setpoint, /api/mode, /api/estop, /api/reset, /api/rereference".into())
}

pub fn router(state: ApiState) -> Router {
    Router::new()
        .route("/", get(operator_page))
        .route("/api/status", get(status))
        .route("/api/flight-cases", get(flight_cases))
        .route("/api/events", get(events))
        .route("/api/history", get(history))
        .route("/metrics", get(prometheus))
        .route("/api/flight-case", post(flight_case))
        .route("/api/setpoint", post(setpoint))
        .route("/api/mode", post(mode))
        .route("/api/estop", post(estop))
        .route("/api/reset", post(reset))
        .route("/api/rereference", post(rereference))
        .fallback(not_found)
        .method_not_allowed_fallback(method_not_allowed)
        .layer(middleware::from_fn_with_state(state.clone(), authorize))
        .with_state(state)
}

/// The token in force: the environment's, else the configuration's; both at least 16
/// characters.
pub fn token(config: &crate::config::Config) -> Result<Option<String>, String> {
    match std::env::var("MORPHD_API_TOKEN").ok().filter(|t| !t.is_empty()) {
        Some(t) => match crate::config::check_api_token(&t) {
            Ok(()) => Ok(Some(t)),
            Err(e) => Err(format!("MORPHD_API_TOKEN: {e} (as for supervision.api_token)")),
        },
        None => Ok(config.supervision.api_token.clone()),
    }
}

/// Refuses a non-loopback address without a token.
pub fn check_listen(addr: &std::net::SocketAddr, token: &Option<String>) -> Result<(), String> {
    if !addr.ip().is_loopback() && token.is_none() {
        return Err(format!(
            "--listen {addr} is not a loopback address: set supervision.api_token in the configuration or MORPHD_API_TOKEN (>= 16 characters), so that only holders of the token can move the wing"
        ));
    }
    Ok(())
}
