//! The HTTP API (README "The service"): axum router, bearer-token auth, the worker protocol, and
//! the one place where errors become HTTP statuses ([`ApiError`]).

mod openapi;

use crate::analysis::{
    field_table, fit_curve, k_mu_table, CurveFit, FitOptions, Normalisation, RunSummary,
};
use crate::curve::Curve;
use crate::runner::RunRecord;
use crate::spec::RunSpec;
use crate::store::{
    now_ms, Counts, HeartbeatAnswer, HeartbeatProgress, Role, RunRow, Store, StoreError,
};
use crate::sweep::{SweepError, SweepSpec};
use axum::body::Body;
use axum::extract::{FromRequestParts, Path, Query, Request, State};
use axum::http::request::Parts;
use axum::http::{header, HeaderMap, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Deserialize;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Server settings (`demsweep serve` flags).
#[derive(Debug, Clone)]
pub struct ServerConfig {
    pub db: PathBuf,
    pub listen: SocketAddr,
    /// Lease duration, ms: a worker silent this long loses its run.
    pub lease_ms: i64,
    /// Failures (reported or expired leases) after which a run is failed with its last error.
    pub max_attempts: i64,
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

/// Refuses runs beyond the server's budget, naming the field, the estimate and the flag.
fn check_budget(cfg: &ServerConfig, runs: &[crate::sweep::SweepRun]) -> ApiResult<()> {
    // every run stores its full spec: bound the bytes one submit writes
    let bytes: usize = runs
        .iter()
        .map(|r| r.spec.canonical_json().len() + 256)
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
    Conflict(String),
    #[error("{0}")]
    Internal(String),
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        match e {
            StoreError::NotFound { .. } => ApiError::NotFound(e.to_string()),
            StoreError::LeaseNotCurrent => ApiError::Conflict(e.to_string()),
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
            ApiError::Conflict(_) => StatusCode::CONFLICT,
            ApiError::Internal(_) => StatusCode::INTERNAL_SERVER_ERROR,
        };
        if status == StatusCode::INTERNAL_SERVER_ERROR {
            tracing::error!(error = %self, "internal error");
        }
        let mut body = json!({ "error": self.to_string() });
        match &self {
            ApiError::Invalid(e) => {
                body["field"] = json!(e.field);
                body["rule"] = json!(e.rule);
            }
            ApiError::BadRequest { field, rule } | ApiError::Malformed { field, rule } => {
                body["field"] = json!(field);
                body["rule"] = json!(rule);
            }
            ApiError::TooLarge { limit } => {
                body["field"] = json!("body");
                body["rule"] = json!(format!("at most {limit} bytes"));
            }
            _ => {}
        }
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

/// Claim latencies, for `/metrics` (a Prometheus histogram, seconds).
#[derive(Debug, Default)]
struct Histogram {
    counts: [u64; BUCKETS.len()],
    count: u64,
    sum: f64,
}

const BUCKETS: [f64; 8] = [0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 1.0];

impl Histogram {
    fn observe(&mut self, v: f64) {
        for (i, b) in BUCKETS.iter().enumerate() {
            if v <= *b {
                self.counts[i] += 1;
            }
        }
        self.count += 1;
        self.sum += v;
    }
}

/// What every handler shares.
#[derive(Clone)]
pub struct AppState {
    store: Store,
    cfg: Arc<ServerConfig>,
    claims: Arc<Mutex<Histogram>>,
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
    let listener = tokio::net::TcpListener::bind(cfg.listen).await?;
    let addr = listener.local_addr()?;
    tracing::info!(%addr, db = %cfg.db.display(), "demsweep server listening");
    let app = router(AppState {
        store: store.clone(),
        cfg: Arc::new(cfg),
        claims: Arc::default(),
    });
    axum::serve(listener, app)
        .with_graceful_shutdown(shutdown_signal())
        .await?;
    store.close().await;
    tracing::info!("server stopped");
    Ok(())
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

/// The router; public for tests that drive it in process. Every route under `/api/v1`
/// but the OpenAPI document sits in a sub-router whose role is checked by a layer, before
/// any extractor runs: a route cannot be added without its role, and a bad path or query
/// answers 401/403 to a caller without a token, not 400.
pub fn router(st: AppState) -> Router {
    let submit = Router::new()
        .route("/sweeps", post(create_sweep).get(list_sweeps))
        .route("/sweeps/{id}", get(get_sweep))
        .route("/sweeps/{id}/cancel", post(cancel_sweep))
        .route("/runs", get(list_runs))
        .route("/runs/{id}", get(get_run))
        .route("/runs/{id}/curve", get(get_curve))
        .route("/tables/k-mu", get(table_k_mu))
        .route("/tables/field", get(table_field))
        .route("/workers", get(list_workers))
        .route_layer(middleware::from_fn_with_state(st.clone(), require_submit));
    let work = Router::new()
        .route("/leases", post(claim))
        .route("/leases/{lease}/heartbeat", post(heartbeat))
        .route(
            "/leases/{lease}/checkpoint",
            get(get_checkpoint).put(put_checkpoint),
        )
        .route("/leases/{lease}/complete", post(complete))
        .route("/leases/{lease}/fail", post(fail))
        .route("/leases/{lease}/release", post(release))
        .route_layer(middleware::from_fn_with_state(st.clone(), require_work));
    let api = Router::new()
        .merge(submit)
        .merge(work)
        .route("/openapi.json", get(openapi_doc));
    Router::new()
        .route("/", get(dashboard))
        .route("/healthz", get(healthz))
        .route("/metrics", get(metrics))
        .nest("/api/v1", api)
        // Bodies are read with explicit limits below; no extractor-level default.
        .layer(axum::extract::DefaultBodyLimit::disable())
        .with_state(st)
}

/// The submit role's layer (admin passes too).
async fn require_submit(State(st): State<AppState>, req: Request, next: Next) -> Response {
    match require(&st, req.headers(), Role::Submit).await {
        Ok(_) => next.run(req).await,
        Err(e) => e.into_response(),
    }
}

/// The work role's layer (admin passes too).
async fn require_work(State(st): State<AppState>, req: Request, next: Next) -> Response {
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

/// Pagination of lists: `limit` (default 100, at most 1000) and `offset`.
#[derive(Debug, Deserialize)]
struct Page {
    #[serde(default = "default_limit")]
    limit: i64,
    #[serde(default)]
    offset: i64,
}

fn default_limit() -> i64 {
    100
}

impl Page {
    fn checked(&self) -> ApiResult<(i64, i64)> {
        if !(1..=1000).contains(&self.limit) {
            return Err(bad("limit", "must lie in 1..=1000"));
        }
        if self.offset < 0 {
            return Err(bad("offset", "must be >= 0"));
        }
        Ok((self.limit, self.offset))
    }
}

// ------------------------------------------------------------------------ public routes

#[tracing::instrument(skip_all)]
async fn healthz(State(st): State<AppState>) -> ApiResult<Json<Value>> {
    st.store.numbers(60_000).await?;
    Ok(Json(
        json!({ "status": "ok", "solver_version": crate::dem::SOLVER_VERSION }),
    ))
}

#[tracing::instrument(skip_all)]
async fn dashboard() -> Response {
    text(
        "text/html; charset=utf-8",
        include_str!("dashboard.html").to_string(),
    )
}

#[tracing::instrument(skip_all)]
async fn openapi_doc() -> Json<Value> {
    Json(openapi::document())
}

#[tracing::instrument(skip_all)]
async fn metrics(State(st): State<AppState>) -> ApiResult<Response> {
    let n = st.store.numbers(60_000).await?;
    let mut s = String::new();
    s.push_str("# HELP demsweep_runs Runs by state.\n# TYPE demsweep_runs gauge\n");
    for state in ["queued", "leased", "done", "failed", "cancelled"] {
        let v = n
            .runs_by_state
            .iter()
            .find(|(k, _)| k == state)
            .map_or(0, |(_, v)| *v);
        s.push_str(&format!("demsweep_runs{{state=\"{state}\"}} {v}\n"));
    }
    s.push_str("# HELP demsweep_active_leases Leases that have not expired.\n");
    s.push_str("# TYPE demsweep_active_leases gauge\n");
    s.push_str(&format!("demsweep_active_leases {}\n", n.active_leases));
    s.push_str("# HELP demsweep_workers Workers seen in the last 60 s.\n");
    s.push_str("# TYPE demsweep_workers gauge\n");
    s.push_str(&format!("demsweep_workers {}\n", n.workers_recent));
    s.push_str("# HELP demsweep_workers_known Workers ever registered.\n");
    s.push_str("# TYPE demsweep_workers_known gauge\n");
    s.push_str(&format!("demsweep_workers_known {}\n", n.workers_total));
    s.push_str("# HELP demsweep_sweeps Sweeps stored.\n# TYPE demsweep_sweeps gauge\n");
    s.push_str(&format!("demsweep_sweeps {}\n", n.sweeps));
    let h = st
        .claims
        .lock()
        .map_err(|_| ApiError::Internal("metrics lock poisoned".into()))?;
    s.push_str("# HELP demsweep_claim_seconds Latency of lease claims.\n");
    s.push_str("# TYPE demsweep_claim_seconds histogram\n");
    for (i, b) in BUCKETS.iter().enumerate() {
        s.push_str(&format!(
            "demsweep_claim_seconds_bucket{{le=\"{b}\"}} {}\n",
            h.counts[i]
        ));
    }
    s.push_str(&format!(
        "demsweep_claim_seconds_bucket{{le=\"+Inf\"}} {}\n",
        h.count
    ));
    s.push_str(&format!("demsweep_claim_seconds_sum {}\n", h.sum));
    s.push_str(&format!("demsweep_claim_seconds_count {}\n", h.count));
    Ok(text("text/plain; version=0.0.4", s))
}

// ------------------------------------------------------------------------ sweeps

fn sweep_json(row: &crate::store::SweepRow, counts: &Counts) -> ApiResult<Value> {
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
    Ok(json!({
        "id": row.id,
        "name": row.name,
        "state": row.state,
        "recompute": row.recompute,
        "created_at": row.created_at,
        "spec": spec,
        "runs": counts.total,
        "counts": {
            "queued": counts.queued,
            "leased": counts.leased,
            "done": counts.done,
            "failed": counts.failed,
            "cancelled": counts.cancelled,
        },
        "progress": progress,
        "eta_s": eta_s,
        "finished": open == 0,
    }))
}

#[tracing::instrument(skip_all)]
async fn create_sweep(
    State(st): State<AppState>,
    body: Body,
) -> ApiResult<(StatusCode, Json<Value>)> {
    let bytes = read_body(body, st.cfg.max_body_bytes).await?;
    let text = std::str::from_utf8(&bytes).map_err(|_| bad("body", "must be UTF-8 JSON"))?;
    let spec = SweepSpec::from_json(text)?;
    let max = st.cfg.max_runs_per_sweep;
    // Expansion validates every run with the solver's rules; CPU-bound for big grids.
    let spec2 = spec.clone();
    let runs = tokio::task::spawn_blocking(move || spec2.expand(max))
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))??;
    check_budget(&st.cfg, &runs)?;
    let (id, cached) = st.store.create_sweep(&spec, &runs).await?;
    tracing::info!(sweep = id, runs = runs.len(), cached, "sweep created");
    Ok((
        StatusCode::CREATED,
        Json(json!({ "id": id, "runs": runs.len(), "cached": cached })),
    ))
}

#[tracing::instrument(skip_all)]
async fn list_sweeps(
    State(st): State<AppState>,
    ApiQuery(page): ApiQuery<Page>,
) -> ApiResult<Json<Value>> {
    let (limit, offset) = page.checked()?;
    let (rows, total) = st.store.list_sweeps(limit, offset).await?;
    let mut items = Vec::with_capacity(rows.len());
    for row in &rows {
        let counts = st.store.sweep_counts(row.id).await?;
        items.push(sweep_json(row, &counts)?);
    }
    Ok(Json(
        json!({ "items": items, "total": total, "limit": limit, "offset": offset }),
    ))
}

#[tracing::instrument(skip(st))]
async fn get_sweep(
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
) -> ApiResult<Json<Value>> {
    let row = st.store.get_sweep(id).await?;
    let counts = st.store.sweep_counts(id).await?;
    Ok(Json(sweep_json(&row, &counts)?))
}

#[tracing::instrument(skip(st, body))]
async fn cancel_sweep(
    State(st): State<AppState>,
    ApiPath(id): ApiPath<i64>,
    body: Body,
) -> ApiResult<Json<Value>> {
    // no body is needed, but one sent is read, so the connection stays usable
    read_body(body, st.cfg.max_body_bytes).await?;
    let cancelled = st.store.cancel_sweep(id).await?;
    tracing::info!(sweep = id, cancelled, "sweep cancelled");
    Ok(Json(
        json!({ "id": id, "state": "cancelled", "runs_cancelled": cancelled }),
    ))
}

// ------------------------------------------------------------------------ runs

fn parse_opt_json(s: &Option<String>) -> Value {
    s.as_deref()
        .and_then(|t| serde_json::from_str(t).ok())
        .unwrap_or(Value::Null)
}

fn run_json(r: &RunRow, full: bool) -> Value {
    let mut v = json!({
        "id": r.id,
        "sweep_id": r.sweep_id,
        "index": r.idx,
        "state": r.state,
        "params": serde_json::from_str::<Value>(&r.params_json).unwrap_or(Value::Null),
        "spec_hash": r.spec_hash,
        "solver_version": r.solver_version,
        "attempts": r.attempts,
        "failures": r.failures,
        "last_error": r.last_error,
        "cached": r.cached,
        "worker_id": r.worker_id,
        "progress": {
            "depth_m": r.depth_m,
            "target_depth_m": r.target_depth_m,
            "steps_done": r.steps_done,
            "steps_total": r.steps_total,
            "eta_s": r.eta_s,
        },
        "fit": parse_opt_json(&r.fit_json),
    });
    if full {
        v["spec"] = serde_json::from_str::<Value>(&r.spec_json).unwrap_or(Value::Null);
        v["metrics"] = parse_opt_json(&r.metrics_json);
        v["lease_expires"] = json!(r.lease_expires);
    }
    v
}

/// The states a run can be in (the `state=` filter of `/runs`).
const RUN_STATES: [&str; 5] = ["queued", "leased", "done", "failed", "cancelled"];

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

#[tracing::instrument(skip(st))]
async fn list_runs(
    State(st): State<AppState>,
    ApiQuery(mut q): ApiQuery<BTreeMap<String, String>>,
) -> ApiResult<Json<Value>> {
    let sweep: i64 = q
        .remove("sweep")
        .ok_or_else(|| bad("sweep", "is required"))?
        .parse()
        .map_err(|_| bad("sweep", "must be a sweep id"))?;
    let page = Page {
        limit: match q.remove("limit") {
            Some(s) => s.parse().map_err(|_| bad("limit", "must be an integer"))?,
            None => default_limit(),
        },
        offset: match q.remove("offset") {
            Some(s) => s.parse().map_err(|_| bad("offset", "must be an integer"))?,
            None => 0,
        },
    };
    let (limit, offset) = page.checked()?;
    let state = q.remove("state");
    if let Some(s) = state.as_deref() {
        if !RUN_STATES.contains(&s) {
            return Err(bad(
                "state",
                format!("must be one of {}", RUN_STATES.join(", ")),
            ));
        }
    }
    st.store.get_sweep(sweep).await?;
    if q.is_empty() {
        let (rows, total) = st
            .store
            .list_runs_page(sweep, state.as_deref(), limit, offset)
            .await?;
        let items: Vec<Value> = rows.iter().map(|r| run_json(r, false)).collect();
        return Ok(Json(
            json!({ "items": items, "total": total, "limit": limit, "offset": offset }),
        ));
    }
    let rows = st.store.list_runs(sweep, state.as_deref()).await?;
    // Remaining keys filter on the run's full spec, by dotted path; a path that is no
    // run's spec field (nor a default one) is refused: a typo once returned nothing, silently.
    let mut known: std::collections::BTreeSet<String> = crate::analysis::table::flatten_params(
        &serde_json::to_value(crate::spec::RawRunSpec::default()).map_err(StoreError::from)?,
    )
    .into_keys()
    .collect();
    let mut kept = Vec::new();
    for r in &rows {
        let spec: Value = serde_json::from_str(&r.spec_json).map_err(StoreError::from)?;
        let flat = crate::analysis::table::flatten_params(&spec);
        let ok = q
            .iter()
            .all(|(k, want)| flat.get(k).is_some_and(|v| matches(v, want)));
        known.extend(flat.into_keys());
        if ok {
            kept.push(r);
        }
    }
    if let Some(k) = q.keys().find(|k| !known.contains(k.as_str())) {
        return Err(bad(
            k,
            "is not a run-spec field (filters are dotted fields such as material.friction_pp)",
        ));
    }
    let total = kept.len();
    let items: Vec<Value> = kept
        .into_iter()
        .skip(offset as usize)
        .take(limit as usize)
        .map(|r| run_json(r, false))
        .collect();
    Ok(Json(
        json!({ "items": items, "total": total, "limit": limit, "offset": offset }),
    ))
}

#[tracing::instrument(skip(st))]
async fn get_run(State(st): State<AppState>, ApiPath(id): ApiPath<i64>) -> ApiResult<Json<Value>> {
    Ok(Json(run_json(&st.store.get_run(id).await?, true)))
}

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
    Ok(Json(json!({ "run_id": id, "samples": curve.samples })).into_response())
}

// ------------------------------------------------------------------------ tables

#[derive(Debug, Deserialize)]
struct TableQuery {
    sweep: i64,
    field: Option<String>,
    format: Option<String>,
}

/// The sweep's done runs as the tables see them.
async fn summaries(st: &AppState, sweep: i64) -> ApiResult<Vec<RunSummary>> {
    st.store.get_sweep(sweep).await?;
    let rows = st.store.list_runs(sweep, Some("done")).await?;
    let mut out = Vec::with_capacity(rows.len());
    for r in rows {
        let spec =
            RunSpec::from_json(&r.spec_json).map_err(|e| ApiError::Internal(e.to_string()))?;
        let fit: Option<CurveFit> = r
            .fit_json
            .as_deref()
            .and_then(|t| serde_json::from_str(t).ok());
        out.push(RunSummary::from_spec(&spec, fit).map_err(|e| ApiError::Internal(e.to_string()))?);
    }
    Ok(out)
}

fn table_format(q: &TableQuery, headers: &HeaderMap) -> ApiResult<&'static str> {
    match q.format.as_deref() {
        Some("json") => Ok("json"),
        Some("md") => Ok("md"),
        Some("csv") => Ok("csv"),
        Some(_) => Err(bad("format", "must be one of json, md, csv")),
        None if wants_csv(headers) => Ok("csv"),
        None => Ok("json"),
    }
}

#[tracing::instrument(skip(st, headers))]
async fn table_k_mu(
    State(st): State<AppState>,
    headers: HeaderMap,
    ApiQuery(q): ApiQuery<TableQuery>,
) -> ApiResult<Response> {
    let format = table_format(&q, &headers)?;
    let runs = summaries(&st, q.sweep).await?;
    let table = k_mu_table(&runs);
    Ok(match format {
        "md" => text("text/markdown", table.to_markdown()),
        "csv" => text("text/csv", table.to_csv()),
        _ => text(
            "application/json",
            table
                .to_json()
                .map_err(|e| ApiError::Internal(e.to_string()))?,
        ),
    })
}

#[tracing::instrument(skip(st, headers))]
async fn table_field(
    State(st): State<AppState>,
    headers: HeaderMap,
    ApiQuery(q): ApiQuery<TableQuery>,
) -> ApiResult<Response> {
    let format = table_format(&q, &headers)?;
    let field = q
        .field
        .clone()
        .ok_or_else(|| bad("field", "is required (a dotted spec field)"))?;
    let runs = summaries(&st, q.sweep).await?;
    let table = field_table(&runs, &field);
    Ok(match format {
        "md" => text("text/markdown", table.to_markdown()),
        "csv" => text("text/csv", table.to_csv()),
        _ => text(
            "application/json",
            table
                .to_json()
                .map_err(|e| ApiError::Internal(e.to_string()))?,
        ),
    })
}

// ------------------------------------------------------------------------ workers

#[tracing::instrument(skip_all)]
async fn list_workers(State(st): State<AppState>) -> ApiResult<Json<Value>> {
    let rows = st.store.list_workers().await?;
    let now = now_ms();
    let items: Vec<Value> = rows
        .iter()
        .map(|w| {
            json!({
                "id": w.id,
                "name": w.name,
                "slots": w.slots,
                "threads": w.threads,
                "first_seen": w.first_seen,
                "last_seen": w.last_seen,
                "seen_s_ago": (now - w.last_seen) as f64 / 1e3,
                "running": w.running.as_deref().map(|s| {
                    s.split(',').filter_map(|x| x.parse::<i64>().ok()).collect::<Vec<_>>()
                }).unwrap_or_default(),
            })
        })
        .collect();
    Ok(Json(json!({ "items": items, "total": items.len() })))
}

// ------------------------------------------------------------------------ leases

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ClaimBody {
    worker: String,
    #[serde(default = "one")]
    slots: i64,
    #[serde(default = "one")]
    threads: i64,
}

fn one() -> i64 {
    1
}

/// Longest worker name, bytes (names are logged and listed).
const MAX_WORKER_NAME: usize = 128;

#[tracing::instrument(skip_all)]
async fn claim(State(st): State<AppState>, body: Body) -> ApiResult<Response> {
    let b: ClaimBody = read_json(body, st.cfg.max_body_bytes).await?;
    if b.worker.trim().is_empty() {
        return Err(bad("worker", "must not be empty"));
    }
    if b.worker.len() > MAX_WORKER_NAME || b.worker.chars().any(char::is_control) {
        return Err(bad(
            "worker",
            format!("at most {MAX_WORKER_NAME} bytes, no control characters"),
        ));
    }
    if !(1..=1024).contains(&b.slots) {
        return Err(bad("slots", "must lie in 1..=1024"));
    }
    if !(1..=1024).contains(&b.threads) {
        return Err(bad("threads", "must lie in 1..=1024"));
    }
    let t0 = Instant::now();
    let worker_id = st.store.touch_worker(&b.worker, b.slots, b.threads).await?;
    let claim = st
        .store
        .claim(worker_id, st.cfg.lease_ms, st.cfg.max_attempts)
        .await?;
    if let Ok(mut h) = st.claims.lock() {
        h.observe(t0.elapsed().as_secs_f64());
    }
    let Some(c) = claim else {
        return Ok(StatusCode::NO_CONTENT.into_response());
    };
    tracing::info!(run = c.run_id, worker = %b.worker, attempt = c.attempt, resume = c.has_checkpoint, "lease granted");
    let spec: Value = serde_json::from_str(&c.spec_json).map_err(StoreError::from)?;
    Ok(Json(json!({
        "lease": c.lease,
        "run_id": c.run_id,
        "sweep_id": c.sweep_id,
        "spec": spec,
        "expires_at": c.expires_at,
        "lease_ms": st.cfg.lease_ms,
        "attempt": c.attempt,
        "has_checkpoint": c.has_checkpoint,
    }))
    .into_response())
}

#[tracing::instrument(skip_all)] // never the lease token: it is a bearer secret
async fn heartbeat(
    State(st): State<AppState>,
    ApiPath(lease): ApiPath<String>,
    body: Body,
) -> ApiResult<Json<Value>> {
    let p: HeartbeatProgress = read_json(body, st.cfg.max_body_bytes).await?;
    p.check().map_err(|(field, rule)| bad(field, rule))?;
    match st.store.heartbeat(&lease, &p, st.cfg.lease_ms).await? {
        HeartbeatAnswer::Continue { expires_at } => Ok(Json(
            json!({ "action": "continue", "expires_at": expires_at }),
        )),
        HeartbeatAnswer::Cancel => Ok(Json(json!({ "action": "cancel" }))),
    }
}

#[derive(Debug, Deserialize)]
struct CheckpointQuery {
    #[serde(default)]
    steps_done: i64,
}

#[tracing::instrument(skip_all)] // never the lease token: it is a bearer secret
async fn put_checkpoint(
    State(st): State<AppState>,
    ApiPath(lease): ApiPath<String>,
    ApiQuery(q): ApiQuery<CheckpointQuery>,
    body: Body,
) -> ApiResult<StatusCode> {
    let bytes = read_body(body, st.cfg.max_checkpoint_bytes).await?;
    st.store
        .put_checkpoint(&lease, &bytes, q.steps_done)
        .await?;
    Ok(StatusCode::NO_CONTENT)
}

#[tracing::instrument(skip_all)] // never the lease token: it is a bearer secret
async fn get_checkpoint(
    State(st): State<AppState>,
    ApiPath(lease): ApiPath<String>,
) -> ApiResult<Response> {
    let data = st
        .store
        .get_checkpoint(&lease)
        .await?
        .ok_or_else(|| ApiError::NotFound("no checkpoint for this run".into()))?;
    Ok(([(header::CONTENT_TYPE, "application/octet-stream")], data).into_response())
}

/// A finished run as a worker sends it.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CompleteBody {
    /// The curve CSV of "Outputs of a run".
    pub curve_csv: String,
    /// `run.json`.
    pub record: RunRecord,
}

#[tracing::instrument(skip_all)] // never the lease token: it is a bearer secret
async fn complete(
    State(st): State<AppState>,
    ApiPath(lease): ApiPath<String>,
    body: Body,
) -> ApiResult<Json<Value>> {
    let bytes = read_body(body, st.cfg.max_body_bytes).await?;
    // A stale lease is refused whatever it sends, before any time goes into the fit.
    let (run_id, spec_json) = st.store.lease_run(&lease).await?;
    let b: CompleteBody = parse_json(&bytes)?;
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
    let phi = b.record.metrics.solid_fraction;
    // The fit (with bootstrap intervals) is CPU work: keep it off the async threads.
    let fit = tokio::task::spawn_blocking(move || {
        let fit = Normalisation::from_spec(&spec, Some(phi))
            .and_then(|norm| fit_curve(&curve, &norm, &FitOptions::default()));
        match fit {
            Ok(f) => serde_json::to_string(&f)
                .unwrap_or_else(|e| json!({ "error": e.to_string() }).to_string()),
            Err(e) => e.to_json().to_string(),
        }
    })
    .await
    .map_err(|e| ApiError::Internal(e.to_string()))?;
    let metrics = serde_json::to_string(&b.record).map_err(StoreError::from)?;
    let result_id = st
        .store
        .complete(&lease, &metrics, &fit, &b.curve_csv)
        .await?;
    tracing::info!(run = run_id, result = result_id, "run done");
    Ok(Json(
        json!({ "run_id": run_id, "result_id": result_id, "state": "done" }),
    ))
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FailBody {
    error: String,
}

#[tracing::instrument(skip_all)] // never the lease token: it is a bearer secret
async fn fail(
    State(st): State<AppState>,
    ApiPath(lease): ApiPath<String>,
    body: Body,
) -> ApiResult<Json<Value>> {
    let b: FailBody = read_json(body, st.cfg.max_body_bytes).await?;
    let state = st.store.fail(&lease, &b.error, st.cfg.max_attempts).await?;
    tracing::warn!(error = %b.error, %state, "run attempt failed");
    Ok(Json(json!({ "state": state })))
}

#[tracing::instrument(skip_all)] // never the lease token: it is a bearer secret
async fn release(
    State(st): State<AppState>,
    ApiPath(lease): ApiPath<String>,
    body: Body,
) -> ApiResult<Json<Value>> {
    read_body(body, st.cfg.max_body_bytes).await?;
    let state = st.store.release(&lease).await?;
    Ok(Json(json!({ "state": state })))
}
