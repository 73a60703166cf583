//! A small HTTP client of the API (plain HTTP, bearer token), shared by the worker daemon
//! and the `submit`, `status` and `table` commands.

use crate::protocol::{
    ClaimRequest, CompleteReply, CompleteRequest, ErrorBody, FailRequest, Health, HeartbeatReply,
    Lease, Progress, RunPage, RunState, RunStateReply, RunView, SweepCreated, SweepView,
};
use crate::sweep::SweepSpec;
use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::Value;
use std::time::Duration;

/// Errors of a call to the server.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// The server could not be reached (or the connection broke): worth retrying.
    #[error("server unreachable: {0}")]
    Unreachable(#[source] reqwest::Error),
    /// The server answered with an error status; `body` is its JSON error when it has one.
    #[error("HTTP {status}: {message}")]
    Status {
        status: u16,
        message: String,
        body: ErrorBody,
    },
    #[error("bad answer from the server: {0}")]
    Decode(String),
    #[error("{0}")]
    Input(String),
}

impl ClientError {
    pub fn status(&self) -> Option<u16> {
        match self {
            ClientError::Status { status, .. } => Some(*status),
            _ => None,
        }
    }
}

/// Percent-encodes a query-string value (RFC 3986: every byte but the unreserved
/// `A–Z a–z 0–9 - . _ ~`), so that a field such as `bed.width+bed.length` arrives intact.
pub fn query_value(value: &str) -> String {
    let mut out = String::with_capacity(value.len());
    for b in value.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'-' | b'.' | b'_' | b'~') {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

/// The API at `base` (e.g. `http://127.0.0.1:8080`).
#[derive(Clone, Debug)]
pub struct ApiClient {
    http: reqwest::Client,
    base: String,
    token: Option<String>,
}

type Result<T> = std::result::Result<T, ClientError>;

impl ApiClient {
    pub fn new(base: &str, token: Option<String>) -> Result<Self> {
        let http = reqwest::Client::builder()
            .connect_timeout(Duration::from_secs(5))
            .timeout(Duration::from_secs(300))
            .build()
            .map_err(|e| ClientError::Input(e.to_string()))?;
        Ok(ApiClient {
            http,
            base: base.trim_end_matches('/').to_string(),
            token,
        })
    }

    fn req(&self, method: reqwest::Method, path: &str) -> reqwest::RequestBuilder {
        let r = self.http.request(method, format!("{}{path}", self.base));
        match &self.token {
            Some(t) => r.bearer_auth(t),
            None => r,
        }
    }

    async fn send(&self, r: reqwest::RequestBuilder) -> Result<reqwest::Response> {
        let resp = r.send().await.map_err(ClientError::Unreachable)?;
        let status = resp.status();
        if status.is_success() {
            return Ok(resp);
        }
        let text = resp.text().await.unwrap_or_default();
        // every error of the API is an ErrorBody; anything else (a proxy's page) is kept whole
        let body = serde_json::from_str::<ErrorBody>(&text).unwrap_or(ErrorBody {
            error: text,
            field: None,
            rule: None,
        });
        Err(ClientError::Status {
            status: status.as_u16(),
            message: body.error.clone(),
            body,
        })
    }

    async fn decode<T: DeserializeOwned>(resp: reqwest::Response) -> Result<T> {
        let bytes = resp
            .bytes()
            .await
            .map_err(|e| ClientError::Decode(e.to_string()))?;
        serde_json::from_slice(&bytes).map_err(|e| ClientError::Decode(e.to_string()))
    }

    /// GETs a typed JSON answer.
    pub async fn get<T: DeserializeOwned>(&self, path: &str) -> Result<T> {
        let resp = self.send(self.req(reqwest::Method::GET, path)).await?;
        Self::decode(resp).await
    }

    /// POSTs a typed body; `None` for a 204 (no content).
    pub async fn post<B: Serialize, T: DeserializeOwned>(
        &self,
        path: &str,
        body: &B,
    ) -> Result<Option<T>> {
        let resp = self
            .send(self.req(reqwest::Method::POST, path).json(body))
            .await?;
        if resp.status() == reqwest::StatusCode::NO_CONTENT {
            return Ok(None);
        }
        Self::decode(resp).await.map(Some)
    }

    /// POSTs a typed body whose answer always has content.
    async fn post_some<B: Serialize, T: DeserializeOwned>(
        &self,
        path: &str,
        body: &B,
    ) -> Result<T> {
        self.post(path, body)
            .await?
            .ok_or_else(|| ClientError::Decode(format!("{path}: no content")))
    }

    // -------------------------------------------------------------- the protocol

    pub async fn health(&self) -> Result<Health> {
        self.get("/healthz").await
    }

    pub async fn create_sweep(&self, spec: &SweepSpec) -> Result<SweepCreated> {
        self.post_some("/api/v1/sweeps", spec).await
    }

    pub async fn sweep(&self, id: i64) -> Result<SweepView> {
        self.get(&format!("/api/v1/sweeps/{id}")).await
    }

    /// One page of a sweep's runs, optionally of one state.
    pub async fn runs(
        &self,
        sweep: i64,
        state: Option<RunState>,
        limit: i64,
        offset: i64,
    ) -> Result<RunPage> {
        let state = state.map_or(String::new(), |s| format!("&state={s}"));
        self.get(&format!(
            "/api/v1/runs?sweep={sweep}{state}&limit={limit}&offset={offset}"
        ))
        .await
    }

    pub async fn run(&self, id: i64) -> Result<RunView> {
        self.get(&format!("/api/v1/runs/{id}")).await
    }

    /// Asks for a run; `None` when nothing is queued.
    pub async fn claim(&self, body: &ClaimRequest) -> Result<Option<Lease>> {
        self.post("/api/v1/leases", body).await
    }

    pub async fn heartbeat(&self, lease: &str, progress: &Progress) -> Result<HeartbeatReply> {
        self.post_some(&format!("/api/v1/leases/{lease}/heartbeat"), progress)
            .await
    }

    pub async fn complete(&self, lease: &str, body: &CompleteRequest) -> Result<CompleteReply> {
        self.post_some(&format!("/api/v1/leases/{lease}/complete"), body)
            .await
    }

    pub async fn fail(&self, lease: &str, error: &str) -> Result<RunStateReply> {
        let body = FailRequest {
            error: error.to_string(),
        };
        self.post_some(&format!("/api/v1/leases/{lease}/fail"), &body)
            .await
    }

    pub async fn release(&self, lease: &str) -> Result<RunStateReply> {
        self.post_some(&format!("/api/v1/leases/{lease}/release"), &Value::Null)
            .await
    }

    pub async fn put_checkpoint(&self, lease: &str, bytes: Vec<u8>, steps_done: u64) -> Result<()> {
        self.put_bytes(
            &format!("/api/v1/leases/{lease}/checkpoint?steps_done={steps_done}"),
            bytes,
        )
        .await
    }

    pub async fn checkpoint(&self, lease: &str) -> Result<Vec<u8>> {
        self.get_bytes(&format!("/api/v1/leases/{lease}/checkpoint"))
            .await
    }

    pub async fn get_text(&self, path: &str, accept: &str) -> Result<String> {
        let resp = self
            .send(
                self.req(reqwest::Method::GET, path)
                    .header(reqwest::header::ACCEPT, accept),
            )
            .await?;
        resp.text()
            .await
            .map_err(|e| ClientError::Decode(e.to_string()))
    }

    pub async fn put_bytes(&self, path: &str, bytes: Vec<u8>) -> Result<()> {
        self.send(
            self.req(reqwest::Method::PUT, path)
                .header(reqwest::header::CONTENT_TYPE, "application/octet-stream")
                .body(bytes),
        )
        .await?;
        Ok(())
    }

    pub async fn get_bytes(&self, path: &str) -> Result<Vec<u8>> {
        let resp = self.send(self.req(reqwest::Method::GET, path)).await?;
        Ok(resp
            .bytes()
            .await
            .map_err(|e| ClientError::Decode(e.to_string()))?
            .to_vec())
    }
}

/// `demsweep submit FILE`: posts the sweep; returns its id.
pub async fn submit(client: &ApiClient, toml_text: &str, recompute: bool) -> Result<i64> {
    let mut spec =
        SweepSpec::from_toml(toml_text).map_err(|e| ClientError::Input(e.to_string()))?;
    spec.recompute |= recompute;
    Ok(client.create_sweep(&spec).await?.id)
}

/// `demsweep status ID`: one human-readable line per fact.
pub async fn status(client: &ApiClient, sweep: i64) -> Result<String> {
    let v = client.sweep(sweep).await?;
    let c = v.counts;
    let eta = match v.eta_s {
        Some(s) => format!("{s:.0} s"),
        None => "unknown".into(),
    };
    Ok(format!(
        "sweep {} \"{}\" ({}): {} runs\nqueued {}  leased {}  done {}  failed {}  cancelled {}\nprogress {:.1}%  ETA {}",
        v.id,
        v.name,
        v.state,
        v.runs,
        c.queued,
        c.leased,
        c.done,
        c.failed,
        c.cancelled,
        100.0 * v.progress,
        eta
    ))
}

/// `demsweep table k-mu --sweep ID --format F`: the table as the server renders it.
pub async fn k_mu_table(
    client: &ApiClient,
    sweep: i64,
    format: &str,
    estimator: crate::analysis::Estimator,
) -> Result<String> {
    client
        .get_text(
            &format!("/api/v1/tables/k-mu?sweep={sweep}&format={format}&estimator={estimator}"),
            "*/*",
        )
        .await
}

/// A run as the server serves it: its view (state, fit, `run.json`), its spec, its curve.
pub struct ServedRun {
    pub run: RunView,
    pub spec: crate::spec::RunSpec,
    pub curve: crate::curve::Curve,
}

/// Run `id` with its spec and curve (`GET /runs/{id}` and `/runs/{id}/curve`); the run must be
/// done.
pub async fn served_run(client: &ApiClient, id: i64) -> Result<ServedRun> {
    let run = client.run(id).await?;
    if run.state != RunState::Done {
        return Err(ClientError::Input(format!(
            "run {id} is {}, not done: it has no curve yet",
            run.state.as_str()
        )));
    }
    let raw = run
        .spec
        .clone()
        .ok_or_else(|| ClientError::Decode(format!("run {id} came without its spec")))?;
    let spec = crate::spec::RunSpec::from_raw(raw)
        .map_err(|e| ClientError::Decode(format!("run {id} spec: {e}")))?;
    let csv = client
        .get_text(&format!("/api/v1/runs/{id}/curve"), "text/csv")
        .await?;
    let curve = crate::curve::Curve::from_csv(&csv)
        .map_err(|e| ClientError::Decode(format!("run {id} curve: {e}")))?;
    Ok(ServedRun { run, spec, curve })
}

/// Everything `demsweep report --sweep ID` draws: the sweep's finished runs with their specs,
/// curves and fits.
pub async fn sweep_report_data(
    client: &ApiClient,
    sweep: i64,
) -> Result<crate::report::sweep::SweepData> {
    use crate::report::sweep::{ReportRun, SweepData};
    let s = client.sweep(sweep).await?;
    let mut items = Vec::new();
    loop {
        let page = client
            .runs(sweep, Some(RunState::Done), 1000, items.len() as i64)
            .await?;
        let empty = page.items.is_empty();
        items.extend(page.items);
        if empty || items.len() as i64 >= page.total {
            break;
        }
    }
    let mut runs = Vec::new();
    for item in items {
        let id = item.id;
        let ServedRun { run, spec, curve } = served_run(client, id).await?;
        let fit = run.fit.as_ref().and_then(|f| f.fit()).cloned();
        let label = if run.params.is_empty() {
            format!("run {id}")
        } else {
            run.params
                .iter()
                .map(|(k, v)| format!("{}={}", k.rsplit('.').next().unwrap_or(k), v))
                .collect::<Vec<_>>()
                .join(" ")
        };
        runs.push(ReportRun {
            id,
            label,
            spec,
            curve,
            fit,
            solid_fraction: run.metrics.map(|m| m.metrics.solid_fraction),
        });
    }
    // the sweep's own spec, as posted: its rule for the tables' targets
    let replicates = serde_json::from_value::<crate::sweep::SweepSpec>(s.spec)
        .ok()
        .and_then(|spec| spec.replicates);
    Ok(SweepData {
        id: sweep,
        name: s.name,
        runs,
        replicates,
        refined: s.refined,
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn query_values_are_percent_encoded() {
        assert_eq!(
            super::query_value("bed.width+bed.length"),
            "bed.width%2Bbed.length"
        );
        assert_eq!(super::query_value("a b&c=é"), "a%20b%26c%3D%C3%A9");
    }
}
