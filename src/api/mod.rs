//! The control API: HTTP JSON on loopback by default. The router comes from a function
//! so tests call it without a listener. Off loopback, every request but
//! `GET /api/status` must carry `Authorization: Bearer <token>`.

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
            Refusal::Failed(_) => StatusCode::INTERNAL_SERVER_ERROR,
            Refusal::Stopped => StatusCode::INTERNAL_SERVER_ERROR,
            Refusal::BusDown { .. } | Refusal::EstopNotSent { .. } => StatusCode::SERVICE_UNAVAILABLE,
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

async fn done(sup: &SupervisorHandle, c: Command) -> Reply {
    sup.request(c).await?;
    Ok(Json(json!({ "ok": true, "mode": sup.status().mode })))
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

async fn estop(State(s): State<ApiState>) -> Reply {
    done(&s.sup, Command::Estop).await
}

async fn reset(State(s): State<ApiState>) -> Reply {
    done(&s.sup, Command::Reset).await
}

async fn rereference(State(s): State<ApiState>) -> Reply {
    done(&s.sup, Command::Rereference).await
}

async fn authorize(
    State(s): State<ApiState>,
    headers: HeaderMap,
    req: Request,
    next: Next,
) -> Result<Response, ApiError> {
    // The page itself is static; every request it makes carries the token.
    let open = req.method() == Method::GET && matches!(req.uri().path(), "/api/status" | "/");
    if let (Some(token), false) = (&s.token, open) {
        let given = headers.get("authorization").and_then(|v| v.to_str().ok()).and_then(|v| v.strip_prefix("Bearer "));
        if given != Some(token.as_str()) {
            return Err(ApiError(StatusCode::UNAUTHORIZED, "this request needs the header `Authorization: Bearer <token>` (supervision.api_token or MORPHD_API_TOKEN)".into()));
        }
    }
    Ok(next.run(req).await)
}

async fn not_found() -> ApiError {
    ApiError(StatusCode::NOT_FOUND, "no such endpoint; see GET /api/status, GET /api/flight-cases, POST /api/flight-case, /api/setpoint, /api/mode, /api/estop, /api/reset, /api/rereference".into())
}

pub fn router(state: ApiState) -> Router {
    Router::new()
        .route("/", get(operator_page))
        .route("/api/status", get(status))
        .route("/api/flight-cases", get(flight_cases))
        .route("/api/flight-case", post(flight_case))
        .route("/api/setpoint", post(setpoint))
        .route("/api/mode", post(mode))
        .route("/api/estop", post(estop))
        .route("/api/reset", post(reset))
        .route("/api/rereference", post(rereference))
        .fallback(not_found)
        .layer(middleware::from_fn_with_state(state.clone(), authorize))
        .with_state(state)
}

/// The token in force: the environment's, else the configuration's.
pub fn token(config: &crate::config::Config) -> Option<String> {
    std::env::var("MORPHD_API_TOKEN").ok().filter(|t| !t.is_empty()).or_else(|| config.supervision.api_token.clone())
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
