//! The HTTP API (README "The service"): axum router, bearer-token auth, the worker protocol, and
//! the one place where errors become HTTP statuses ([`ApiError`]).

mod openapi;
pub mod refit;
mod schedule;

use crate::analysis::table::Table as _;
use crate::analysis::{field_table_by, k_mu_table_by, RunSummary};
use crate::curve::Curve;
use crate::protocol::{
    default_limit, CheckpointQuery, ClaimRequest, CompleteReply, CompleteRequest, CurveView,
    ErrorBody, FailRequest, FieldQuery, FitOutcome, Health, HeartbeatAction, HeartbeatReply,
    KMuQuery, Lease, PageQuery, Progress, RefinedValue, RunCounts, RunPage, RunState,
    RunStateReply, RunView, RunsQuery, SweepCancelled, SweepCreated, SweepPage, SweepSpecBody,
    SweepState, SweepView, TableFormat, WorkerList, WorkerView, MAX_SOLVER_VERSIONS,
    MAX_SOLVER_VERSION_CHARS,
};
use crate::runner::RunRecord;
use crate::spec::{RawRunSpec, RunSpec};
use crate::store::{
    now_ms, Counts, HeartbeatAnswer, Role, RunRow, Store, StoreError, StoredCheckpoint,
};
use crate::sweep::{SweepError, SweepSpec};
use axum::body::Body;
use axum::extract::{FromRequestParts, Path, Query, Request, State};
use axum::http::request::Parts;
use axum::http::{header, HeaderMap, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::{Extension, Json, Router};
use futures_util::StreamExt;
use openapi::{CancelErrors, CreateErrors, InputErrors, LeaseErrors, ReadErrors};
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::Histogram;
use serde_json::Value;
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;
use utoipa::ToSchema;
use utoipa_axum::{router::OpenApiRouter, routes};

/// Server settings (`demsweep serve` flags).
#[derive(Debug, Clone)]
pub struct ServerConfig {
    pub db: PathBuf,
    pub listen: SocketAddr,
    /// Lease duration, ms: a worker silent this long loses its run.
    pub lease_ms: i64,
    /// Failures (reported or expired leases) after which a run is failed with its last error.
    pub max_attempts: i64,
    /// Longest one attempt may hold its lease, ms (`--max-run-hours`).
    pub max_run_ms: i64,
    pub max_runs_per_sweep: usize,
    /// Largest JSON body, bytes.
    pub max_body_bytes: usize,
    /// Largest checkpoint upload, bytes (below SQLite's blob limit of 1e9).
    pub max_checkpoint_bytes: usize,
    /// Largest bed one run may have, grains (its memory is about
    /// [`crate::dem::BYTES_PER_GRAIN`] each): a bigger spec is refused at submit, not
    /// discovered by a worker's out-of-memory kill.
    pub max_grains_per_run: f64,
    /// Largest grains × penetration steps one run may take.
    pub max_particle_steps_per_run: f64,
    /// Largest total of the run specs one sweep stores, bytes.
    pub max_sweep_bytes: usize,
}

/// SQLite's default limit on one blob, bytes; checkpoint uploads must stay below it.
pub const SQLITE_MAX_BLOB: usize = 1_000_000_000;

/// Refuses runs beyond the server's budget, naming the field, the estimate and the flag. A
/// sweep that may add runs (`[replicates]`, `[refine]`) is held to its worst case, each
/// further run taken at the first runs' mean size.
/// Longest worker failure message stored and logged, bytes; a longer one is cut and says so.
pub const MAX_FAIL_MESSAGE_BYTES: usize = 4096;

/// A worker's failure message, cut to [`MAX_FAIL_MESSAGE_BYTES`] at a character boundary.
fn bounded_message(text: &str) -> String {
    if text.len() <= MAX_FAIL_MESSAGE_BYTES {
        return text.to_string();
    }
    let mut end = MAX_FAIL_MESSAGE_BYTES;
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}… (cut from {} bytes)", &text[..end], text.len())
}

/// Bytes a run row takes in the store besides its parameters (ids, state, times, lease).
const RUN_ROW_BYTES: usize = 256;

fn check_budget(
    cfg: &ServerConfig,
    runs: &[crate::sweep::SweepRun],
    sweep: &SweepSpec,
) -> ApiResult<()> {
    // every distinct run spec is stored once (by hash), every run its row: bound the bytes
    // one submit writes
    let mut seen = std::collections::HashSet::new();
    let bytes: usize = runs
        .iter()
        .map(|r| {
            let spec = r.spec.canonical_json();
            // the row, with its grid point's parameters as they are stored
            let params = serde_json::to_string(&r.params).map_or(0, |p| p.len());
            let row = RUN_ROW_BYTES + params;
            if seen.insert(crate::spec::sha256_hex(spec.as_bytes())) {
                spec.len() + row
            } else {
                row
            }
        })
        .sum();
    if bytes > cfg.max_sweep_bytes {
        return Err(ApiError::Invalid(SweepError {
            field: "grid".into(),
            rule: format!(
                "{} runs would store about {:.1} MB of specs, more than this server's limit of \
                 {:.1} MB per sweep (--max-sweep-bytes)",
                runs.len(),
                bytes as f64 / 1e6,
                cfg.max_sweep_bytes as f64 / 1e6
            ),
        }));
    }
    let worst = sweep.worst_case_runs();
    if worst > runs.len() && !runs.is_empty() {
        let worst_bytes = bytes as f64 * worst as f64 / runs.len() as f64;
        if worst_bytes > cfg.max_sweep_bytes as f64 {
            return Err(ApiError::Invalid(SweepError {
                field: if sweep.refine.is_some() {
                    "refine.max_points"
                } else {
                    "replicates.max"
                }
                .into(),
                rule: format!(
                    "at worst {worst} runs would store about {:.1} MB of specs, more than this \
                     server's limit of {:.1} MB per sweep (--max-sweep-bytes)",
                    worst_bytes / 1e6,
                    cfg.max_sweep_bytes as f64 / 1e6
                ),
            }));
        }
    }
    for run in runs {
        let c = crate::dem::run_cost(&run.spec);
        let at = if run.params.is_empty() {
            String::new()
        } else {
            let p: Vec<String> = run
                .params
                .iter()
                .map(|(k, v)| format!("{k} = {v}"))
                .collect();
            format!(" (run {}: {})", run.index, p.join(", "))
        };
        if c.grains.is_nan() || c.grains > cfg.max_grains_per_run {
            let b = &run.spec.bed;
            return Err(ApiError::Invalid(SweepError {
                field: "bed".into(),
                rule: format!(
                    "a {} x {} x {} m bed holds about {:.3e} grains (about {:.1} GB), more than \
                     this server's limit of {:.3e} grains per run (--max-grains-per-run){at}",
                    b.width,
                    b.length,
                    b.height,
                    c.grains,
                    c.memory_bytes / 1e9,
                    cfg.max_grains_per_run
                ),
            }));
        }
        if c.particle_steps.is_nan() || c.particle_steps > cfg.max_particle_steps_per_run {
            return Err(ApiError::Invalid(SweepError {
                field: "intruder.velocity".into(),
                rule: format!(
                    "(L + d_max) / (v dt) = {:.3e} steps of dt = {:.3e} s (material and \
                     solver.time_step_factor) for {:.3e} grains: {:.3e} particle-steps, more than \
                     this server's limit of {:.3e} per run (--max-particle-steps-per-run){at}",
                    c.penetration_steps,
                    c.dt_s,
                    c.grains,
                    c.particle_steps,
                    cfg.max_particle_steps_per_run
                ),
            }));
        }
        // the work a worker does for the run is its bed's settle too (once a bed, but the
        // first run of a bed pays it): the same estimate `submit --dry-run` prints
        let settle = c.grains * c.settle_steps;
        let total = c.particle_steps + settle;
        if total.is_nan() || total > cfg.max_particle_steps_per_run {
            return Err(ApiError::Invalid(SweepError {
                field: "bed".into(),
                rule: format!(
                    "settling the bed takes {:.3e} steps of dt = {:.3e} s for {:.3e} grains: with \
                     the penetration {:.3e} particle-steps, more than this server's limit of \
                     {:.3e} per run (--max-particle-steps-per-run){at}",
                    c.settle_steps, c.dt_s, c.grains, total, cfg.max_particle_steps_per_run
                ),
            }));
        }
    }
    Ok(())
}

/// Errors of the API, each with one HTTP status.
#[derive(Debug, thiserror::Error)]
pub enum ApiError {
    #[error("missing or unknown bearer token")]
    Unauthorized,
    #[error("this token's role ({have}) may not {what}")]
    Forbidden {
        have: &'static str,
        what: &'static str,
    },
    #[error("{0}")]
    Invalid(#[from] SweepError),
    #[error("{field}: {rule}")]
    BadRequest { field: String, rule: String },
    /// A path or query that does not parse (400, before any handler runs).
    #[error("{field}: {rule}")]
    Malformed { field: String, rule: String },
    #[error("body: larger than the limit of {limit} bytes")]
    TooLarge { limit: usize },
    #[error("{0}")]
    NotFound(String),
    #[error("{0}")]
    MethodNotAllowed(String),
    #[error("{0}")]
    UnsupportedMediaType(String),
    #[error("{0}")]
    Conflict(String),
    #[error("{0}")]
    Internal(String),
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::NotFound { .. } => ApiError::NotFound(e.to_string()),
            StoreError::LeaseNotCurrent | StoreError::Finished { .. } => {
                ApiError::Conflict(e.to_string())
            }
            other => ApiError::Internal(other.to_string()),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = match &self {
            ApiError::Unauthorized => StatusCode::UNAUTHORIZED,
            ApiError::Forbidden { .. } => StatusCode::FORBIDDEN,
            ApiError::Invalid(_) | ApiError::BadRequest { .. } => StatusCode::UNPROCESSABLE_ENTITY,
            ApiError::Malformed { .. } => StatusCode::BAD_REQUEST,
            ApiError::TooLarge { .. } => StatusCode::PAYLOAD_TOO_LARGE,
            ApiError::NotFound(_) => StatusCode::NOT_FOUND,
            ApiError::MethodNotAllowed(_) => StatusCode::METHOD_NOT_ALLOWED,
            ApiError::UnsupportedMediaType(_) => StatusCode::UNSUPPORTED_MEDIA_TYPE,
            ApiError::Conflict(_) => StatusCode::CONFLICT,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        };
        if status == StatusCode::INTERNAL_SERVER_ERROR {
            tracing::error!(error = %self, "internal error");
        }
        let (field, rule) = match &self {
            ApiError::Invalid(e) => (Some(e.field.clone()), Some(e.rule.clone())),
            ApiError::BadRequest { field, rule } | ApiError::Malformed { field, rule } => {
                (Some(field.clone()), Some(rule.clone()))
            }
            ApiError::TooLarge { limit } => {
                (Some("body".into()), Some(format!("at most {limit} bytes")))
            }
            _ => (None, None),
        };
        let body = ErrorBody {
            error: self.to_string(),
            field,
            rule,
        };
        let mut resp = (status, Json(body)).into_response();
        // Answered before the request body was read: the connection cannot be reused (the
        // unread body would be taken for the next request), so say so instead of dropping it.
        if matches!(
            status,
            StatusCode::UNAUTHORIZED | StatusCode::FORBIDDEN | StatusCode::PAYLOAD_TOO_LARGE
        ) {
            resp.headers_mut().insert(
                header::CONNECTION,
                header::HeaderValue::from_static("close"),
            );
        }
        if status == StatusCode::UNAUTHORIZED {
            resp.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                header::HeaderValue::from_static("Bearer"),
            );
        }
        resp
    }
}

type ApiResult<T> = Result<T, ApiError>;

fn bad(field: &str, rule: impl Into<String>) -> ApiError {
    ApiError::BadRequest {
        field: field.to_string(),
        rule: rule.into(),
    }
}

/// The server's own metrics (`/metrics`, Prometheus text format): the claim latency
/// histogram lives here between scrapes; the gauges are read from the database at each scrape.
struct Metrics {
    registry: prometheus_client::registry::Registry,
    claim_seconds: Histogram,
    runs: Family<StateLabel, Gauge>,
    active_leases: Gauge,
    workers_recent: Gauge,
    workers_known: Gauge,
    sweeps: Gauge,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, prometheus_client::encoding::EncodeLabelSet)]
struct StateLabel {
    state: &'static str,
}

impl Metrics {
    fn new() -> Metrics {
        let mut registry = prometheus_client::registry::Registry::with_prefix("demsweep");
        let claim_seconds = Histogram::new([0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 1.0]);
        let runs = Family::<StateLabel, Gauge>::default();
        let (active_leases, workers_recent, workers_known, sweeps) = Default::default();
        registry.register(
            "claim_seconds",
            "Latency of lease claims, s",
            claim_seconds.clone(),
        );
        registry.register("runs", "Runs by state", runs.clone());
        registry.register(
            "active_leases",
            "Leases that have not expired",
            Gauge::clone(&active_leases),
        );
        registry.register(
            "workers",
            "Workers seen in the last 60 s",
            Gauge::clone(&workers_recent),
        );
        registry.register(
            "workers_known",
            "Workers ever registered",
            Gauge::clone(&workers_known),
        );
        registry.register("sweeps", "Sweeps stored", Gauge::clone(&sweeps));
        Metrics {
            registry,
            claim_seconds,
            runs,
            active_leases,
            workers_recent,
            workers_known,
            sweeps,
        }
    }
}

/// What every handler shares.
#[derive(Clone)]
pub struct AppState {
    store: Store,
    cfg: Arc<ServerConfig>,
    metrics: Arc<Metrics>,
    /// Held while the server decides what a sweep runs next (replicates, refinement), so
    /// that two decisions at once do not both queue the same seeds or values.
    decide: Arc<tokio::sync::Mutex<()>>,
    /// Wakes the scheduler ([`schedule::run`]) when decisions were written.
    wake: Arc<tokio::sync::Notify>,
}

/// The server's errors outside requests.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Store(#[from] StoreError),
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

/// Opens the database, binds, and serves until SIGINT/SIGTERM (graceful: in-flight requests
/// finish, then the pool closes).
pub async fn serve(cfg: ServerConfig) -> Result<(), ServeError> {
    let store = Store::open(&cfg.db).await?;
    let refitted = refit::refit_stale(&store).await?;
    if refitted > 0 {
        tracing::info!(
            results = refitted,
            fit_version = crate::analysis::FIT_VERSION,
            "stored fits of older estimators refitted from their curves"
        );
    }
    let listener = tokio::net::TcpListener::bind(cfg.listen).await?;
    let addr = listener.local_addr()?;
    tracing::info!(%addr, db = %cfg.db.display(), "demsweep server listening");
    let stranded = store
        .queued_of_other_solvers(&crate::dem::solver_versions())
        .await?;
    if stranded > 0 {
        tracing::warn!(
            runs = stranded,
            "queued runs of another solver version: only workers of that version claim them \
             (keep one running, or cancel and resubmit their sweeps to run them with this one)"
        );
    }
    let graced = store.grace_leases(cfg.lease_ms).await?;
    if graced > 0 {
        tracing::info!(
            leases = graced,
            "live leases given one lease duration from start"
        );
    }
    let state = AppState {
        store: store.clone(),
        cfg: Arc::new(cfg),
        metrics: Arc::new(Metrics::new()),
        decide: Arc::default(),
        wake: Arc::default(),
    };
    let reaper = tokio::spawn(reap_on_time(state.clone()));
    // the decisions left by an earlier run of the server are taken first
    let scheduler = tokio::spawn(schedule::run(state.clone()));
    let (app, _) = router(state);
    axum::serve(listener, app)
        .with_graceful_shutdown(shutdown_signal())
        .await?;
    reaper.abort();
    scheduler.abort();
    store.close().await;
    tracing::info!("server stopped");
    Ok(())
}

/// How often the server ends expired leases on its own (a claim ends them too).
const REAP_INTERVAL: std::time::Duration = std::time::Duration::from_secs(5);

/// Ends expired leases on time, not only when the next worker claims: a cancelled sweep
/// whose last worker died finishes, and a point whose seed failed for good is decided.
async fn reap_on_time(st: AppState) {
    let mut tick = tokio::time::interval(REAP_INTERVAL);
    loop {
        tick.tick().await;
        match st.store.reap(st.cfg.max_attempts).await {
            Ok(ended) => {
                if !ended.is_empty() {
                    schedule::wake(&st);
                }
            }
            Err(e) => tracing::warn!(error = %e, "could not end expired leases"),
        }
    }
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        let _ = tokio::signal::ctrl_c().await;
    };
    #[cfg(unix)]
    let term = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut s) => {
                s.recv().await;
            }
            Err(_) => std::future::pending::<()>().await,
        }
    };
    #[cfg(not(unix))]
    let term = std::future::pending::<()>();
    tokio::select! { _ = ctrl_c => {}, _ = term => {} }
}

/// Every route, registered through utoipa so that none exists without its entry in the
/// document (paths, parameters, bodies, status codes, schemas, security). The routes under
/// `/api/v1` sit in one sub-router per role, checked by a layer before any extractor runs:
/// a route cannot be added without its role, and a bad path or query answers 401/403 to a
/// caller without a token, not 400.
fn api_routes() -> OpenApiRouter<AppState> {
    let submit = OpenApiRouter::new()
        .routes(routes!(create_sweep, list_sweeps))
        .routes(routes!(get_sweep))
        .routes(routes!(cancel_sweep))
        .routes(routes!(list_runs))
        .routes(routes!(get_run))
        .routes(routes!(get_curve))
        .routes(routes!(table_k_mu))
        .routes(routes!(table_field))
        .routes(routes!(list_workers))
        .route_layer(middleware::from_fn(require_submit));
    let work = OpenApiRouter::new()
        .routes(routes!(claim))
        .routes(routes!(heartbeat))
        .routes(routes!(get_checkpoint, put_checkpoint))
        .routes(routes!(complete))
        .routes(routes!(fail))
        .routes(routes!(release))
        .route_layer(middleware::from_fn(require_work));
    let api = OpenApiRouter::new()
        .merge(submit)
        .merge(work)
        .routes(routes!(openapi_doc));
    OpenApiRouter::with_openapi(openapi::base())
        .routes(routes!(dashboard))
        .routes(routes!(healthz))
        .routes(routes!(metrics))
        .nest("/api/v1", api)
}

/// The router and its OpenAPI document (served at `/api/v1/openapi.json`).
fn router(st: AppState) -> (Router, utoipa::openapi::OpenApi) {
    let (routes, doc) = api_routes().split_for_parts();
    let served = Arc::new(doc.clone());
    let app = routes
        // unknown routes and methods answer with the same JSON error as every other status
        .fallback(|uri: axum::http::Uri| async move {
            ApiError::NotFound(format!("no route {}", uri.path()))
        })
        .method_not_allowed_fallback(
            |method: axum::http::Method, uri: axum::http::Uri| async move {
                ApiError::MethodNotAllowed(format!("{method} is not allowed on {}", uri.path()))
            },
        )
        // Bodies are read with explicit limits below; no extractor-level default.
        .layer(axum::extract::DefaultBodyLimit::disable())
        .layer(Extension(served))
        .layer(Extension(st.clone()))
        .with_state(st);
    (app, doc)
}

/// The submit role's layer (admin passes too).
async fn require_submit(Extension(st): Extension<AppState>, req: Request, next: Next) -> Response {
    match require(&st, req.headers(), Role::Submit).await {
        Ok(_) => next.run(req).await,
        Err(e) => e.into_response(),
    }
}

/// The work role's layer (admin passes too).
async fn require_work(Extension(st): Extension<AppState>, req: Request, next: Next) -> Response {
    match require(&st, req.headers(), Role::Work).await {
        Ok(_) => next.run(req).await,
        Err(e) => e.into_response(),
    }
}

/// Path parameters, with a rejection that is the API's JSON error (400, field "path").
struct ApiPath<T>(T);

impl<T, S> FromRequestParts<S> for ApiPath<T>
where
    T: serde::de::DeserializeOwned + Send,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        Path::<T>::from_request_parts(parts, state)
            .await
            .map(|Path(v)| ApiPath(v))
            .map_err(|e| ApiError::Malformed {
                field: "path".into(),
                rule: e.body_text(),
            })
    }
}

/// A query string, with a rejection that is the API's JSON error (400, field "query").
struct ApiQuery<T>(T);

impl<T, S> FromRequestParts<S> for ApiQuery<T>
where
    T: serde::de::DeserializeOwned + Send,
    S: Send + Sync,
{
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &S) -> Result<Self, Self::Rejection> {
        Query::<T>::from_request_parts(parts, state)
            .await
            .map(|Query(v)| ApiQuery(v))
            .map_err(|e| ApiError::Malformed {
                field: "query".into(),
                rule: e.body_text(),
            })
    }
}

// ------------------------------------------------------------------------ auth & bodies

/// Checks the bearer token against `need` (admin may do everything).
async fn require(st: &AppState, headers: &HeaderMap, need: Role) -> ApiResult<Role> {
    let token = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.strip_prefix("Bearer "))
        .map(str::trim)
        .ok_or(ApiError::Unauthorized)?;
    let role = st
        .store
        .token_role(token)
        .await?
        .ok_or(ApiError::Unauthorized)?;
    if role == need || role == Role::Admin {
        Ok(role)
    } else {
        Err(ApiError::Forbidden {
            have: role.as_str(),
            what: match need {
                Role::Submit => "use the submit routes",
                Role::Work => "lease runs",
                Role::Admin => "use admin routes",
            },
        })
    }
}

async fn read_body(body: Body, limit: usize) -> ApiResult<axum::body::Bytes> {
    axum::body::to_bytes(body, limit)
        .await
        .map_err(|_| ApiError::TooLarge { limit })
}

async fn read_json<T: serde::de::DeserializeOwned>(body: Body, limit: usize) -> ApiResult<T> {
    parse_json(&read_body(body, limit).await?)
}

fn parse_json<T: serde::de::DeserializeOwned>(bytes: &[u8]) -> ApiResult<T> {
    let mut de = serde_json::Deserializer::from_slice(bytes);
    let value = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        bad(
            if path == "." { "body" } else { &path },
            e.inner().to_string(),
        )
    })?;
    de.end()
        .map_err(|e| bad("body", format!("one JSON value only: {e}")))?;
    Ok(value)
}

fn wants_csv(headers: &HeaderMap) -> bool {
    headers
        .get(header::ACCEPT)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.contains("text/csv"))
}

fn text(content_type: &'static str, body: String) -> Response {
    ([(header::CONTENT_TYPE, content_type)], body).into_response()
}

fn checked_page(limit: i64, offset: i64) -> ApiResult<(i64, i64)> {
    if !(1..=1000).contains(&limit) {
        return Err(bad("limit", "must lie in 1..=1000"));
    }
    if offset < 0 {
        return Err(bad("offset", "must be >= 0"));
    }
    Ok((limit, offset))
}

fn state_of(s: &str) -> ApiResult<RunState> {
    Ok(crate::store::parse_state(s)?)
}

// ------------------------------------------------------------------------ public routes

/// Liveness: the database answers.
#[utoipa::path(get, path = "/healthz", tag = "public",
    responses((status = 200, description = "The server and its database answer", body = Health)))]
#[tracing::instrument(skip_all)]
async fn healthz(State(st): State<AppState>) -> ApiResult<Json<Health>> {
    st.store.numbers(60_000).await?;
    Ok(Json(Health {
        status: "ok".into(),
        solver_version: crate::dem::SOLVER_VERSION.into(),
        front_solver_version: crate::dem::FRONT_SOLVER_VERSION.into(),
        solver_versions: crate::dem::solver_versions(),
    }))
}

/// The dashboard (one HTML page that polls the API with a submit token).
#[utoipa::path(get, path = "/", tag = "public",
    responses((status = 200, description = "The dashboard", body = String, content_type = "text/html")))]
#[tracing::instrument(skip_all)]
async fn dashboard() -> Response {
    text(
        "text/html; charset=utf-8",
        include_str!("dashboard.html").to_string(),
    )
}

/// This document.
#[utoipa::path(get, path = "/openapi.json", tag = "public",
    responses((status = 200, description = "The OpenAPI 3.1 document of this API", body = Object)))]
#[tracing::instrument(skip_all)]
async fn openapi_doc(Extension(doc): Extension<Arc<utoipa::openapi::OpenApi>>) -> Response {
    Json(doc.as_ref()).into_response()
}

/// Prometheus metrics: runs by state, leases, workers, sweeps, claim latency.
#[utoipa::path(get, path = "/metrics", tag = "public",
    responses((status = 200, description = "OpenMetrics text format", body = String, content_type = "application/openmetrics-text")))]
#[tracing::instrument(skip_all)]
async fn metrics(State(st): State<AppState>) -> ApiResult<Response> {
    let n = st.store.numbers(60_000).await?;
    let m = &st.metrics;
    for state in RunState::ALL {
        let v = n
            .runs_by_state
            .iter()
            .find(|(k, _)| k == state.as_str())
            .map_or(0, |(_, v)| *v);
        m.runs
            .get_or_create(&StateLabel {
                state: state.as_str(),
            })
            .set(v);
    }
    m.active_leases.set(n.active_leases);
    m.workers_recent.set(n.workers_recent);
    m.workers_known.set(n.workers_total);
    m.sweeps.set(n.sweeps);
    let mut s = String::new();
    prometheus_client::encoding::text::encode(&mut s, &m.registry)
        .map_err(|e| ApiError::Internal(format!("metrics: {e}")))?;
    Ok(text(
        "application/openmetrics-text; version=1.0.0; charset=utf-8",
        s,
    ))
}

// ------------------------------------------------------------------------ sweeps

fn sweep_view(
    row: &crate::store::SweepRow,
    counts: &Counts,
    refined: Vec<RefinedValue>,
) -> ApiResult<SweepView> {
    let spec: Value = serde_json::from_str(&row.spec_json).map_err(StoreError::from)?;
    let settled = (counts.done + counts.failed + counts.cancelled) as f64;
    let progress = if counts.total > 0 {
        (settled + counts.leased_fraction) / counts.total as f64
    } else {
        1.0
    };
    // ETA from the sweep's own pace: elapsed wall time over the fraction done.
    let elapsed_s = (now_ms() - row.created_at) as f64 / 1e3;
    let open = counts.queued + counts.leased;
    let eta_s = if open == 0 {
        Some(0.0)
    } else if progress > 0.0 {
        Some(elapsed_s * (1.0 - progress) / progress)
    } else {
        None
    };
    let state = match row.state.as_str() {
        "cancelled" => SweepState::Cancelled,
        "active" if open == 0 => SweepState::Done,
        "active" => SweepState::Active,
        other => {
            return Err(StoreError::Corrupt {
                what: "sweep state",
                value: other.into(),
            }
            .into())
        }
    };
    Ok(SweepView {
        id: row.id,
        name: row.name.clone(),
        state,
        recompute: row.recompute,
        created_at: row.created_at,
        spec,
        runs: counts.total,
        counts: RunCounts {
            queued: counts.queued,
            leased: counts.leased,
            done: counts.done,
            failed: counts.failed,
            cancelled: counts.cancelled,
        },
        progress,
        eta_s,
        finished: open == 0 && counts.pending == 0,
        refined,
    })
}

/// The refined values of some sweeps, by sweep.
async fn refined_views(st: &AppState, ids: &[i64]) -> ApiResult<Vec<Vec<RefinedValue>>> {
    let all = st.store.refined_values_of(ids).await?;
    Ok(ids
        .iter()
        .map(|id| {
            all.iter()
                .filter(|(s, _, _)| s == id)
                .map(|&(_, value, reason)| RefinedValue { value, reason })
                .collect()
        })
        .collect())
}

/// Create a sweep from a sweep spec (docs/model.md "Sweeps"): every run is checked with
/// the solver's rules and the server's budget before anything is stored.
#[utoipa::path(post, path = "/sweeps", tag = "submit", security(("bearer" = [])),
    request_body = SweepSpecBody,
    responses((status = 201, description = "Created; runs with a cached result are done at once", body = SweepCreated), CreateErrors))]
#[tracing::instrument(skip_all)]
async fn create_sweep(
    State(st): State<AppState>,
    headers: HeaderMap,
    body: Body,
) -> ApiResult<(StatusCode, Json<SweepCreated>)> {
    require_json(&headers)?;
    let bytes = read_body(body, st.cfg.max_body_bytes).await?;
    let text = std::str::from_utf8(&bytes).map_err(|_| bad("body", "must be UTF-8 JSON"))?;
    let spec = SweepSpec::from_json(text)?;
    let max = st.cfg.max_runs_per_sweep;
    // Expansion validates every run with the solver's rules; CPU-bound for big grids.
    let spec2 = spec.clone();
    let runs = tokio::task::spawn_blocking(move || spec2.expand(max))
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))??;
    check_budget(&st.cfg, &runs, &spec)?;
    let (id, cached) = st.store.create_sweep(&spec, &runs).await?;
    // results loaded without their specs (a study's results.sql) are refitted once their
    // specs arrive, before any table or decision reads them
    if cached > 0 {
        refit::refit_stale(&st.store)
            .await
            .map_err(|e| ApiError::Internal(e.to_string()))?;
    }
    tracing::info!(sweep = id, runs = runs.len(), cached, "sweep created");
    if cached > 0 {
        // points whose first seeds all came from the cache, and a sweep answered whole, are
        // decided by the scheduler (the store wrote their decisions with the runs)
        schedule::wake(&st);
    }
    Ok((
        StatusCode::CREATED,
        Json(SweepCreated {
            id,
            runs: runs.len() as u64,
            cached: cached as u64,
        }),
    ))
}

/// Sweeps, newest first.
#[utoipa::path(get, path = "/sweeps", tag = "submit", security(("bearer" = [])), params(PageQuery),
    responses((status = 200, description = "A page of sweeps", body = SweepPage), ReadErrors))]
#[tracing::instrument(skip_all)]
async fn list_sweeps(
    State(st): State<AppState>,
    ApiQuery(page): ApiQuery<PageQuery>,
) -> ApiResult<Json<SweepPage>> {
    let (limit, offset) = checked_page(page.limit, page.offset)?;
    let (rows, total) = st.store.list_sweeps(limit, offset).await?;
    let ids: Vec<i64> = rows.iter().map(|r| r.id).collect();
    let counts = st.store.sweeps_counts(&ids).await?;
    let refined = refined_views(&st, &ids).await?;
    let items = rows
        .iter()
        .zip(&counts)
        .zip(refined)
        .map(|((row, (_, c)), r)| sweep_view(row, c, r))
        .collect::<ApiResult<Vec<_>>>()?;
    Ok(Json(SweepPage {
        items,
        total,
        limit,
        offset,
    }))
}

/// One sweep with its counts, progress and ETA.
#[utoipa::path(get, path = "/sweeps/{id}", tag = "submit", security(("bearer" = [])),
    params(("id" = i64, Path, description = "Sweep id")),
    responses((status = 200, description = "The sweep", body = SweepView), ReadErrors))]
#[tracing::instrument(skip(st))]
async fn get_sweep(
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<SweepView>> {
    let row = st.store.get_sweep(id).await?;
    let counts = st.store.sweep_counts(id).await?;
    let refined = refined_views(&st, &[id]).await?.pop().unwrap_or_default();
    Ok(Json(sweep_view(&row, &counts, refined)?))
}

/// Cancel a sweep: queued runs are cancelled now, leased ones at their next heartbeat or
/// when their lease ends. A body, if sent, is read and ignored.
#[utoipa::path(post, path = "/sweeps/{id}/cancel", tag = "submit", security(("bearer" = [])),
    params(("id" = i64, Path, description = "Sweep id")),
    responses((status = 200, description = "Cancelled", body = SweepCancelled), CancelErrors))]
#[tracing::instrument(skip(st, body))]
async fn cancel_sweep(
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    body: Body,
) -> ApiResult<Json<SweepCancelled>> {
    // no body is needed, but one sent is read, so the connection stays usable
    read_body(body, st.cfg.max_body_bytes).await?;
    let cancelled = st.store.cancel_sweep(id).await?;
    tracing::info!(sweep = id, cancelled, "sweep cancelled");
    Ok(Json(SweepCancelled {
        id,
        state: SweepState::Cancelled,
        runs_cancelled: cancelled,
    }))
}

// ------------------------------------------------------------------------ runs

fn run_view(r: &RunRow, full: bool) -> ApiResult<RunView> {
    let params: BTreeMap<String, Value> =
        serde_json::from_str(&r.params_json).map_err(StoreError::from)?;
    let fit = r
        .fit_json
        .as_deref()
        .map(serde_json::from_str::<FitOutcome>)
        .transpose()
        .map_err(StoreError::from)?;
    let (spec, metrics, lease_expires) = if full {
        (
            Some(serde_json::from_str::<RawRunSpec>(&r.spec_json).map_err(StoreError::from)?),
            r.metrics_json
                .as_deref()
                .map(serde_json::from_str::<RunRecord>)
                .transpose()
                .map_err(StoreError::from)?,
            r.lease_expires,
        )
    } else {
        (None, None, None)
    };
    Ok(RunView {
        id: r.id,
        sweep_id: r.sweep_id,
        index: r.idx,
        state: state_of(&r.state)?,
        params,
        spec_hash: r.spec_hash.clone(),
        solver_version: r.solver_version.clone(),
        attempts: r.attempts,
        failures: r.failures,
        last_error: r.last_error.clone(),
        cached: r.cached,
        worker_id: r.worker_id,
        progress: Progress {
            depth_m: r.depth_m,
            target_depth_m: r.target_depth_m,
            steps_done: r.steps_done,
            steps_total: r.steps_total,
            eta_s: r.eta_s,
        },
        fit,
        spec,
        metrics,
        lease_expires,
    })
}

/// Whether a stored value matches a query-string filter (numbers compare as numbers).
fn matches(v: &Value, want: &str) -> bool {
    match v {
        Value::Number(n) => match (n.as_f64(), want.parse::<f64>()) {
            (Some(a), Ok(b)) => a == b,
            _ => false,
        },
        Value::String(s) => s == want,
        Value::Bool(b) => want.parse::<bool>().ok() == Some(*b),
        other => serde_json::to_string(other).is_ok_and(|s| s == want),
    }
}

/// A sweep's runs in grid order; other query keys filter on the run spec by dotted path.
#[utoipa::path(get, path = "/runs", tag = "submit", security(("bearer" = [])), params(RunsQuery),
    responses((status = 200, description = "A page of runs", body = RunPage), ReadErrors))]
#[tracing::instrument(skip(st))]
async fn list_runs(
    State(st): State<AppState>,
    ApiQuery(mut q): ApiQuery<BTreeMap<String, String>>,
) -> ApiResult<Json<RunPage>> {
    let sweep: i64 = q
        .remove("sweep")
        .ok_or_else(|| bad("sweep", "is required"))?
        .parse()
        .map_err(|_| bad("sweep", "must be a sweep id"))?;
    let limit = match q.remove("limit") {
        Some(s) => s.parse().map_err(|_| bad("limit", "must be an integer"))?,
        None => default_limit(),
    };
    let offset = match q.remove("offset") {
        Some(s) => s.parse().map_err(|_| bad("offset", "must be an integer"))?,
        None => 0,
    };
    let (limit, offset) = checked_page(limit, offset)?;
    let state = match q.remove("state") {
        Some(s) => Some(RunState::parse(&s).ok_or_else(|| {
            let names: Vec<&str> = RunState::ALL.iter().map(|s| s.as_str()).collect();
            bad("state", format!("must be one of {}", names.join(", ")))
        })?),
        None => None,
    };
    let state = state.map(RunState::as_str);
    st.store.get_sweep(sweep).await?;
    let (rows, total) = if q.is_empty() {
        st.store.list_runs_page(sweep, state, limit, offset).await?
    } else {
        filtered_runs(&st, sweep, state, &q, limit, offset).await?
    };
    let items = rows
        .iter()
        .map(|r| run_view(r, false))
        .collect::<ApiResult<Vec<_>>>()?;
    Ok(Json(RunPage {
        items,
        total,
        limit,
        offset,
    }))
}

/// The page of a sweep's runs whose full spec matches every filter (dotted path → value), and
/// how many match in all.
async fn filtered_runs(
    st: &AppState,
    sweep: i64,
    state: Option<&str>,
    q: &BTreeMap<String, String>,
    limit: i64,
    offset: i64,
) -> ApiResult<(Vec<RunRow>, i64)> {
    let rows = st.store.list_runs(sweep, state).await?;
    // Remaining keys filter on the run's full spec, by dotted path; a path that is no
    // run's spec field (nor a default one) is refused: a typo once returned nothing, silently.
    let mut known: std::collections::BTreeSet<String> = crate::dotted::flatten(
        &RawRunSpec::default()
            .to_full_value()
            .map_err(StoreError::from)?,
    )
    .into_keys()
    .collect();
    // parsing every stored spec is CPU work: off the async threads
    let filters = q.clone();
    let (kept, known) = blocking(move || {
        let mut kept = Vec::new();
        for r in rows {
            let spec: RawRunSpec = serde_json::from_str(&r.spec_json).map_err(StoreError::from)?;
            let flat = crate::dotted::flatten(&spec.to_full_value().map_err(StoreError::from)?);
            let ok = filters
                .iter()
                .all(|(k, want)| flat.get(k).is_some_and(|v| matches(v, want)));
            known.extend(flat.into_keys());
            if ok {
                kept.push(r);
            }
        }
        Ok((kept, known))
    })
    .await?;
    if let Some(k) = q.keys().find(|k| !known.contains(k.as_str())) {
        return Err(bad(
            k,
            "is not a run-spec field (filters are dotted fields such as material.friction_pp)",
        ));
    }
    let total = kept.len() as i64;
    let page = kept
        .into_iter()
        .skip(offset as usize)
        .take(limit as usize)
        .collect();
    Ok((page, total))
}

/// One run with its full spec, `run.json` and fit.
#[utoipa::path(get, path = "/runs/{id}", tag = "submit", security(("bearer" = [])),
    params(("id" = i64, Path, description = "Run id")),
    responses((status = 200, description = "The run", body = RunView), ReadErrors))]
#[tracing::instrument(skip(st))]
async fn get_run(
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<RunView>> {
    Ok(Json(run_view(&st.store.get_run(id).await?, true)?))
}

/// A done run's force–depth curve: JSON, or the curve CSV with `Accept: text/csv`.
#[utoipa::path(get, path = "/runs/{id}/curve", tag = "submit", security(("bearer" = [])),
    params(("id" = i64, Path, description = "Run id")),
    responses((status = 200, description = "The curve (m, N)",
        content((CurveView = "application/json"), (String = "text/csv"))), ReadErrors))]
#[tracing::instrument(skip(st, headers))]
async fn get_curve(
    State(st): State<AppState>,
    headers: HeaderMap,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Response> {
    let csv = st
        .store
        .run_curve(id)
        .await?
        .ok_or_else(|| ApiError::NotFound(format!("run {id} has no curve yet")))?;
    if wants_csv(&headers) {
        return Ok(text("text/csv", csv));
    }
    let curve = Curve::from_csv(&csv).map_err(|e| ApiError::Internal(e.to_string()))?;
    Ok(Json(CurveView {
        run_id: id,
        samples: curve.samples,
    })
    .into_response())
}

// ------------------------------------------------------------------------ tables

/// A body must say it is JSON when it says what it is (no `Content-Type` is taken as JSON,
/// as curl sends none by default).
fn require_json(headers: &HeaderMap) -> ApiResult<()> {
    match headers.get(header::CONTENT_TYPE) {
        None => Ok(()),
        Some(v) => {
            let ok = v
                .to_str()
                .ok()
                .and_then(|t| t.split(';').next())
                .is_some_and(|t| t.trim().eq_ignore_ascii_case("application/json"));
            if ok {
                Ok(())
            } else {
                Err(ApiError::UnsupportedMediaType(format!(
                    "Content-Type {v:?}: the body must be application/json"
                )))
            }
        }
    }
}

/// The sweep's done runs as the tables see them.
async fn summaries(st: &AppState, sweep: i64) -> ApiResult<Vec<RunSummary>> {
    let row = st.store.get_sweep(sweep).await?;
    let spec =
        SweepSpec::from_json(&row.spec_json).map_err(|e| ApiError::Internal(e.to_string()))?;
    let rows = st.store.list_runs(sweep, Some("done")).await?;
    // the fits the sweep reads: stored, or refitted in its `[fit]` window
    let mut fits = refit::SweepFits::load(&st.store, sweep, &spec, 0, i64::MAX).await?;
    // parsing every stored spec and fit is CPU work: off the async threads, so that a big
    // sweep's table cannot stall heartbeats and claims
    blocking(move || {
        let mut out = Vec::with_capacity(rows.len());
        for r in rows {
            let spec =
                RunSpec::from_json(&r.spec_json).map_err(|e| ApiError::Internal(e.to_string()))?;
            let fit = fits.take(r.idx, r.fit_json.as_deref())?;
            out.push(
                RunSummary::from_spec(&spec, fit).map_err(|e| ApiError::Internal(e.to_string()))?,
            );
        }
        Ok(out)
    })
    .await
}

/// Runs CPU work on a blocking thread.
async fn blocking<T: Send + 'static>(
    work: impl FnOnce() -> ApiResult<T> + Send + 'static,
) -> ApiResult<T> {
    tokio::task::spawn_blocking(work)
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?
}

fn table_format(format: Option<TableFormat>, headers: &HeaderMap) -> TableFormat {
    match format {
        Some(f) => f,
        None if wants_csv(headers) => TableFormat::Csv,
        None => TableFormat::Json,
    }
}

/// The `[replicates]` of a sweep, if it has them.
async fn replicates_of(st: &AppState, sweep: i64) -> ApiResult<Option<crate::sweep::Replicates>> {
    let row = st.store.get_sweep(sweep).await?;
    let spec =
        SweepSpec::from_json(&row.spec_json).map_err(|e| ApiError::Internal(e.to_string()))?;
    Ok(spec.replicates)
}

/// A table in the asked format, with its content type: the analysis' one renderer per format.
fn render(
    format: TableFormat,
    table: Result<String, crate::analysis::AnalysisError>,
) -> ApiResult<Response> {
    let body = table.map_err(|e| ApiError::Internal(e.to_string()))?;
    Ok(text(
        match format {
            TableFormat::Md => "text/markdown",
            TableFormat::Csv => "text/csv",
            TableFormat::Json => "application/json",
        },
        body,
    ))
}

/// K(μ) with Eq. 10 fitted on both branches (README "Fitting curves").
#[utoipa::path(get, path = "/tables/k-mu", tag = "submit", security(("bearer" = [])), params(KMuQuery),
    responses((status = 200, description = "The table",
        content((Object = "application/json"), (String = "text/markdown"), (String = "text/csv"))), ReadErrors))]
#[tracing::instrument(skip(st, headers))]
async fn table_k_mu(
    State(st): State<AppState>,
    headers: HeaderMap,
    ApiQuery(q): ApiQuery<KMuQuery>,
) -> ApiResult<Response> {
    let format = table_format(q.format, &headers);
    let runs = summaries(&st, q.sweep).await?;
    let mut table = k_mu_table_by(&runs, q.estimator.unwrap_or_default());
    if let Some(r) = replicates_of(&st, q.sweep).await? {
        table.mark_targets(|g| r.target.summary(g), &r.rule());
    }
    render(format, table.render(format.into()))
}

/// K and h0 against any swept field.
#[utoipa::path(get, path = "/tables/field", tag = "submit", security(("bearer" = [])), params(FieldQuery),
    responses((status = 200, description = "The table",
        content((Object = "application/json"), (String = "text/markdown"), (String = "text/csv"))), ReadErrors))]
#[tracing::instrument(skip(st, headers))]
async fn table_field(
    State(st): State<AppState>,
    headers: HeaderMap,
    ApiQuery(q): ApiQuery<FieldQuery>,
) -> ApiResult<Response> {
    let format = table_format(q.format, &headers);
    let runs = summaries(&st, q.sweep).await?;
    // a field no run has, nor the run spec's defaults, is a typo: refused, not an empty table
    let known: std::collections::BTreeSet<String> = crate::dotted::flatten(
        &RawRunSpec::default()
            .to_full_value()
            .map_err(StoreError::from)?,
    )
    .into_keys()
    .chain(runs.iter().flat_map(|r| r.params.keys().cloned()))
    .collect();
    let well_formed = |p: &str| {
        p.split('.').count() > 1
            && p.split('.').all(|seg| {
                seg.starts_with(|c: char| c.is_ascii_lowercase())
                    && seg
                        .chars()
                        .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
            })
    };
    if let Some(part) = q.field.split('+').find(|p| !well_formed(p)) {
        return Err(bad(
            "field",
            format!("`{part}` is not a dotted field path such as intruder.radius"),
        ));
    }
    if let Some(part) = q.field.split('+').find(|p| !known.contains(*p)) {
        return Err(ApiError::NotFound(format!(
            "`{part}` is no run-spec field of sweep {}: there is no table of it",
            q.sweep
        )));
    }
    let mut table = field_table_by(&runs, &q.field, q.estimator.unwrap_or_default());
    if let Some(r) = replicates_of(&st, q.sweep).await? {
        table.mark_targets(|g| r.target.summary(g), &r.rule());
    }
    render(format, table.render(format.into()))
}

// ------------------------------------------------------------------------ workers

/// Workers, most recently seen first, with the runs they hold.
#[utoipa::path(get, path = "/workers", tag = "submit", security(("bearer" = [])),
    responses((status = 200, description = "The workers", body = WorkerList), ReadErrors))]
#[tracing::instrument(skip_all)]
async fn list_workers(State(st): State<AppState>) -> ApiResult<Json<WorkerList>> {
    let rows = st.store.list_workers().await?;
    let now = now_ms();
    let items: Vec<WorkerView> = rows
        .iter()
        .map(|w| WorkerView {
            id: w.id,
            name: w.name.clone(),
            slots: w.slots,
            threads: w.threads,
            first_seen: w.first_seen,
            last_seen: w.last_seen,
            seen_s_ago: (now - w.last_seen) as f64 / 1e3,
            running: w
                .running
                .as_deref()
                .map(|s| s.split(',').filter_map(|x| x.parse::<i64>().ok()).collect())
                .unwrap_or_default(),
        })
        .collect();
    Ok(Json(WorkerList {
        total: items.len() as i64,
        items,
    }))
}

// ------------------------------------------------------------------------ leases

/// Longest worker name, characters (names are logged and listed).
const MAX_WORKER_NAME: usize = 128;

/// Lease the oldest queued run, of one of the worker's `solver_versions` when it names them
/// (204 when there is none). Expired leases are reaped first: each counts as a failed attempt.
#[utoipa::path(post, path = "/leases", tag = "work", security(("bearer" = [])),
    request_body = ClaimRequest,
    responses((status = 200, description = "A lease on a run", body = Lease),
        (status = 204, description = "Nothing is queued (for the worker's solver versions)"), InputErrors))]
#[tracing::instrument(skip_all)]
async fn claim(State(st): State<AppState>, body: Body) -> ApiResult<Response> {
    let b: ClaimRequest = read_json(body, st.cfg.max_body_bytes).await?;
    if b.worker.trim().is_empty() {
        return Err(bad("worker", "must not be empty or blank"));
    }
    if b.worker.chars().count() > MAX_WORKER_NAME || b.worker.chars().any(char::is_control) {
        return Err(bad(
            "worker",
            format!("at most {MAX_WORKER_NAME} characters, no control characters"),
        ));
    }
    if !(1..=1024).contains(&b.slots) {
        return Err(bad("slots", "must lie in 1..=1024"));
    }
    if !(1..=1024).contains(&b.threads) {
        return Err(bad("threads", "must lie in 1..=1024"));
    }
    if let Some(v) = &b.solver_versions {
        if v.is_empty() || v.len() > MAX_SOLVER_VERSIONS {
            return Err(bad(
                "solver_versions",
                format!("1 to {MAX_SOLVER_VERSIONS} versions when given"),
            ));
        }
        if v.iter()
            .any(|s| s.is_empty() || s.chars().count() > MAX_SOLVER_VERSION_CHARS)
        {
            return Err(bad(
                "solver_versions",
                format!("each version 1 to {MAX_SOLVER_VERSION_CHARS} characters"),
            ));
        }
    }
    let t0 = Instant::now();
    let worker_id = st.store.touch_worker(&b.worker, b.slots, b.threads).await?;
    let claimed = st
        .store
        .claim(
            worker_id,
            b.solver_versions.as_deref(),
            st.cfg.lease_ms,
            st.cfg.max_attempts,
        )
        .await?;
    st.metrics.claim_seconds.observe(t0.elapsed().as_secs_f64());
    for run_id in &claimed.failed_for_good {
        // a seed whose lease expired for the last time (or answered from its twin): its
        // point, or its sweep's refinement, may need another run
        tracing::warn!(run = run_id, "run ended by its expired lease");
    }
    if !claimed.failed_for_good.is_empty() {
        schedule::wake(&st);
    }
    let Some(c) = claimed.claim else {
        return Ok(StatusCode::NO_CONTENT.into_response());
    };
    tracing::info!(run = c.run_id, worker = %b.worker, attempt = c.attempt, resume = c.has_checkpoint, "lease granted");
    let spec: RawRunSpec = serde_json::from_str(&c.spec_json).map_err(StoreError::from)?;
    Ok(Json(Lease {
        lease: c.lease,
        run_id: c.run_id,
        sweep_id: c.sweep_id,
        spec,
        expires_at: c.expires_at,
        lease_ms: st.cfg.lease_ms,
        attempt: c.attempt,
        has_checkpoint: c.has_checkpoint,
    })
    .into_response())
}

/// Report progress and extend the lease; the answer says whether to go on.
#[utoipa::path(post, path = "/leases/{lease}/heartbeat", tag = "work", security(("bearer" = [])),
    params(("lease" = String, Path, description = "Lease token")), request_body = Progress,
    responses((status = 200, description = "Continue, or cancel", body = HeartbeatReply), LeaseErrors))]
#[tracing::instrument(skip_all)] // never the lease token: it is a bearer secret
async fn heartbeat(
    State(st): State<AppState>,
    ApiPath(lease): ApiPath<String>,
    body: Body,
) -> ApiResult<Json<HeartbeatReply>> {
    let p: Progress = read_json(body, st.cfg.max_body_bytes).await?;
    p.check().map_err(|(field, rule)| bad(field, rule))?;
    // an attempt past the wall-clock cap ends here, failed for good with the reason
    if st.store.lease_age_ms(&lease).await? > st.cfg.max_run_ms {
        let reason = format!(
            "ran longer than this server's limit of {:.1} hours an attempt (--max-run-hours)",
            st.cfg.max_run_ms as f64 / 3.6e6
        );
        st.store.fail(&lease, &reason, 1).await?;
        tracing::warn!(reason = %reason, "run failed for good");
        schedule::wake(&st);
        return Ok(Json(HeartbeatReply {
            action: HeartbeatAction::Cancel,
            expires_at: None,
        }));
    }
    Ok(Json(
        match st.store.heartbeat(&lease, &p, st.cfg.lease_ms).await? {
            HeartbeatAnswer::Continue { expires_at } => HeartbeatReply {
                action: HeartbeatAction::Continue,
                expires_at: Some(expires_at),
            },
            HeartbeatAnswer::Cancel => HeartbeatReply {
                action: HeartbeatAction::Cancel,
                expires_at: None,
            },
        },
    ))
}

/// A checkpoint upload (bytes of `demsweep run --checkpoint`).
#[derive(ToSchema)]
#[schema(value_type = String, format = Binary)]
#[allow(dead_code)] // a schema only: the body is streamed, never held as this type
struct CheckpointBytes(Vec<u8>);

/// Store the run's checkpoint (replacing the last one), streamed below
/// `--max-checkpoint-bytes`.
#[utoipa::path(put, path = "/leases/{lease}/checkpoint", tag = "work", security(("bearer" = [])),
    params(("lease" = String, Path, description = "Lease token"), CheckpointQuery),
    request_body(content = CheckpointBytes, content_type = "application/octet-stream"),
    responses((status = 204, description = "Stored"), LeaseErrors))]
#[tracing::instrument(skip_all)] // never the lease token: it is a bearer secret
async fn put_checkpoint(
    State(st): State<AppState>,
    ApiPath(lease): ApiPath<String>,
    ApiQuery(q): ApiQuery<CheckpointQuery>,
    body: Body,
) -> ApiResult<StatusCode> {
    if q.steps_done < 0 {
        return Err(bad("steps_done", "must be >= 0"));
    }
    let upload = st.store.begin_checkpoint(&lease).await?;
    let stored = stream_checkpoint(&st, upload, body).await;
    let stored = match stored {
        Ok(bytes) => st
            .store
            .finish_checkpoint(&lease, upload, q.steps_done, bytes)
            .await
            .map_err(ApiError::from),
        Err(e) => Err(e),
    };
    if stored.is_err() {
        // the chunks written so far belong to no checkpoint: drop them
        if let Err(e) = st.store.abort_checkpoint(upload).await {
            tracing::warn!(error = %e, "cannot drop a broken checkpoint upload");
        }
    }
    stored?;
    Ok(StatusCode::NO_CONTENT)
}

/// Bytes of one stored checkpoint chunk: what an upload holds in memory at most.
const CHECKPOINT_CHUNK_BYTES: usize = 1 << 20;

/// Writes the body into the upload's chunks as it arrives; returns its length, bytes.
async fn stream_checkpoint(st: &AppState, upload: i64, body: Body) -> ApiResult<i64> {
    let limit = st.cfg.max_checkpoint_bytes;
    let mut stream = body.into_data_stream();
    let mut buf: Vec<u8> = Vec::with_capacity(CHECKPOINT_CHUNK_BYTES);
    let (mut seq, mut total) = (0i64, 0usize);
    while let Some(frame) = stream.next().await {
        let frame = frame.map_err(|e| bad("body", format!("the upload broke off: {e}")))?;
        total += frame.len();
        if total > limit {
            return Err(ApiError::TooLarge { limit });
        }
        let mut rest: &[u8] = &frame;
        while !rest.is_empty() {
            let take = rest.len().min(CHECKPOINT_CHUNK_BYTES - buf.len());
            buf.extend_from_slice(&rest[..take]);
            rest = &rest[take..];
            if buf.len() == CHECKPOINT_CHUNK_BYTES {
                st.store.append_checkpoint_chunk(upload, seq, &buf).await?;
                seq += 1;
                buf.clear();
            }
        }
    }
    if !buf.is_empty() || seq == 0 {
        st.store.append_checkpoint_chunk(upload, seq, &buf).await?;
    }
    Ok(total as i64)
}

/// The run's last checkpoint, to resume from.
#[utoipa::path(get, path = "/leases/{lease}/checkpoint", tag = "work", security(("bearer" = [])),
    params(("lease" = String, Path, description = "Lease token")),
    responses((status = 200, description = "The checkpoint", body = CheckpointBytes, content_type = "application/octet-stream"), LeaseErrors))]
#[tracing::instrument(skip_all)] // never the lease token: it is a bearer secret
async fn get_checkpoint(
    State(st): State<AppState>,
    ApiPath(lease): ApiPath<String>,
) -> ApiResult<Response> {
    let stored = st
        .store
        .checkpoint_of(&lease)
        .await?
        .ok_or_else(|| ApiError::NotFound("no checkpoint for this run".into()))?;
    let body = match stored {
        StoredCheckpoint::Whole(data) => Body::from(data),
        // chunk by chunk out of the database, never the whole checkpoint in memory
        StoredCheckpoint::Chunks { upload, chunks } => {
            let store = st.store.clone();
            Body::from_stream(futures_util::stream::unfold(0i64, move |seq| {
                let store = store.clone();
                async move {
                    if seq >= chunks {
                        return None;
                    }
                    match store.checkpoint_chunk(upload, seq).await {
                        Ok(data) => Some((Ok(axum::body::Bytes::from(data)), seq + 1)),
                        Err(e) => Some((Err(e), chunks)),
                    }
                }
            }))
        }
    };
    Ok(([(header::CONTENT_TYPE, "application/octet-stream")], body).into_response())
}

/// Deliver a finished run: its curve and `run.json`. The curve must be a whole run of the
/// spec and the record plausible: a result answers every later run of the same spec.
#[utoipa::path(post, path = "/leases/{lease}/complete", tag = "work", security(("bearer" = [])),
    params(("lease" = String, Path, description = "Lease token")), request_body = CompleteRequest,
    responses((status = 200, description = "Stored and fitted", body = CompleteReply), LeaseErrors))]
#[tracing::instrument(skip_all)] // never the lease token: it is a bearer secret
async fn complete(
    State(st): State<AppState>,
    ApiPath(lease): ApiPath<String>,
    body: Body,
) -> ApiResult<Json<CompleteReply>> {
    let bytes = read_body(body, st.cfg.max_body_bytes).await?;
    // A stale lease is refused whatever it sends, before any time goes into the fit.
    let (run_id, spec_json, solver_version) = st.store.lease_run(&lease).await?;
    let b: CompleteRequest = parse_json(&bytes)?;
    let curve = Curve::from_csv(&b.curve_csv).map_err(|e| bad("curve_csv", e.to_string()))?;
    let spec = RunSpec::from_json(&spec_json).map_err(|e| ApiError::Internal(e.to_string()))?;
    // A result answers every later run of the same spec: refuse one that is not a whole run.
    curve
        .check_whole_run(spec.intruder.height, spec.solver.sample_travel)
        .map_err(|rule| bad("curve_csv", rule))?;
    let m = &b.record.metrics;
    if m.grains == 0 || m.steps == 0 {
        return Err(bad("record.grains", "a run has grains and steps (> 0)"));
    }
    if !(m.solid_fraction > 0.0 && m.solid_fraction < 0.75) {
        return Err(bad(
            "record.solid_fraction",
            "must lie in (0, 0.75): no sphere packing is denser",
        ));
    }
    if b.record.metrics.spec_hash != spec.hash() {
        return Err(bad(
            "record.spec_hash",
            format!("is not the hash of run {run_id}'s spec"),
        ));
    }
    // results are cached per (spec hash, solver version): one of another solver would be
    // filed, and answer later runs, under a version it was not computed with
    if b.record.metrics.solver_version != solver_version {
        return Err(bad(
            "record.solver_version",
            format!(
                "is {}, but run {run_id} was queued for solver {solver_version}",
                b.record.metrics.solver_version
            ),
        ));
    }
    let phi = b.record.metrics.solid_fraction;
    // The fit (with bootstrap intervals) is CPU work: keep it off the async threads.
    let fit = tokio::task::spawn_blocking(move || refit::fit_run(&spec, &curve, phi))
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?;
    let fit = serde_json::to_string(&fit).map_err(StoreError::from)?;
    let metrics = serde_json::to_string(&b.record).map_err(StoreError::from)?;
    let (result_id, twins) = st
        .store
        .complete(&lease, &metrics, &fit, &b.curve_csv)
        .await?;
    tracing::info!(
        run = run_id,
        result = result_id,
        twins = twins.len(),
        "run done"
    );
    // the run's point, and every point whose queued twin the result answered, are decided
    // by the scheduler (the store wrote their decisions with the result)
    schedule::wake(&st);
    Ok(Json(CompleteReply {
        run_id,
        result_id,
        state: RunState::Done,
    }))
}

/// Report a failed attempt: the run is queued again, or failed after `--max-attempts`.
#[utoipa::path(post, path = "/leases/{lease}/fail", tag = "work", security(("bearer" = [])),
    params(("lease" = String, Path, description = "Lease token")), request_body = FailRequest,
    responses((status = 200, description = "The run's state now", body = RunStateReply), LeaseErrors))]
#[tracing::instrument(skip_all)] // never the lease token: it is a bearer secret
async fn fail(
    State(st): State<AppState>,
    ApiPath(lease): ApiPath<String>,
    body: Body,
) -> ApiResult<Json<RunStateReply>> {
    let b: FailRequest = read_json(body, st.cfg.max_body_bytes).await?;
    let error = bounded_message(&b.error);
    let state = st.store.fail(&lease, &error, st.cfg.max_attempts).await?;
    // Debug form: a worker's newlines cannot pose as log lines of the server
    tracing::warn!(error = ?error, %state, "run attempt failed");
    if matches!(state, RunState::Failed | RunState::Done) {
        // a seed failed for good (its point may need another), or its twin's result
        // answered it: the store wrote the decision
        schedule::wake(&st);
    }
    Ok(Json(RunStateReply { state }))
}

/// Give the lease back (a worker shutting down): queued again with its checkpoint, no
/// failure counted. A body, if sent, is read and ignored.
#[utoipa::path(post, path = "/leases/{lease}/release", tag = "work", security(("bearer" = [])),
    params(("lease" = String, Path, description = "Lease token")),
    responses((status = 200, description = "The run's state now", body = RunStateReply), LeaseErrors))]
#[tracing::instrument(skip_all)] // never the lease token: it is a bearer secret
async fn release(
    State(st): State<AppState>,
    ApiPath(lease): ApiPath<String>,
    body: Body,
) -> ApiResult<Json<RunStateReply>> {
    read_body(body, st.cfg.max_body_bytes).await?;
    let state = st.store.release(&lease).await?;
    if state == RunState::Done {
        // its twin's result answered it: the store wrote the decision
        schedule::wake(&st);
    }
    Ok(Json(RunStateReply { state }))
}
