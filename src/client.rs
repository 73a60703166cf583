//! A small HTTP client of the API (plain HTTP, bearer token), shared by the worker daemon
//! and the `submit`, `status` and `table` commands.

use crate::sweep::SweepSpec;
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
        body: Value,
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
        let body: Value = serde_json::from_str(&text).unwrap_or(Value::String(text.clone()));
        let message = body
            .get("error")
            .and_then(Value::as_str)
            .map_or(text, str::to_string);
        Err(ClientError::Status {
            status: status.as_u16(),
            message,
            body,
        })
    }

    async fn json_of(resp: reqwest::Response) -> Result<Value> {
        if resp.status() == reqwest::StatusCode::NO_CONTENT {
            return Ok(Value::Null);
        }
        resp.json()
            .await
            .map_err(|e| ClientError::Decode(e.to_string()))
    }

    pub async fn get_json(&self, path: &str) -> Result<Value> {
        let resp = self.send(self.req(reqwest::Method::GET, path)).await?;
        Self::json_of(resp).await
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

    /// POSTs JSON; `Value::Null` for a 204.
    pub async fn post_json(&self, path: &str, body: &Value) -> Result<Value> {
        let resp = self
            .send(self.req(reqwest::Method::POST, path).json(body))
            .await?;
        Self::json_of(resp).await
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
    let body = serde_json::to_value(&spec).map_err(|e| ClientError::Input(e.to_string()))?;
    let v = client.post_json("/api/v1/sweeps", &body).await?;
    v.get("id")
        .and_then(Value::as_i64)
        .ok_or_else(|| ClientError::Decode(format!("no id in {v}")))
}

/// `demsweep status ID`: one human-readable line per fact.
pub async fn status(client: &ApiClient, sweep: i64) -> Result<String> {
    let v = client.get_json(&format!("/api/v1/sweeps/{sweep}")).await?;
    let c = &v["counts"];
    let n = |k: &str| c[k].as_i64().unwrap_or(0);
    let eta = match v["eta_s"].as_f64() {
        Some(s) => format!("{s:.0} s"),
        None => "unknown".into(),
    };
    Ok(format!(
        "sweep {} \"{}\" ({}): {} runs\nqueued {}  leased {}  done {}  failed {}  cancelled {}\nprogress {:.1}%  ETA {}",
        v["id"],
        v["name"].as_str().unwrap_or(""),
        v["state"].as_str().unwrap_or(""),
        v["runs"],
        n("queued"),
        n("leased"),
        n("done"),
        n("failed"),
        n("cancelled"),
        100.0 * v["progress"].as_f64().unwrap_or(0.0),
        eta
    ))
}

/// `demsweep table k-mu --sweep ID --format F`: the table as the server renders it.
pub async fn k_mu_table(client: &ApiClient, sweep: i64, format: &str) -> Result<String> {
    client
        .get_text(
            &format!("/api/v1/tables/k-mu?sweep={sweep}&format={format}"),
            "*/*",
        )
        .await
}

/// Everything `demsweep report --sweep ID` draws: the sweep's finished runs with their specs,
/// curves and fits.
pub async fn sweep_report_data(
    client: &ApiClient,
    sweep: i64,
) -> Result<crate::report::sweep::SweepData> {
    use crate::report::sweep::{ReportRun, SweepData};
    let s = client.get_json(&format!("/api/v1/sweeps/{sweep}")).await?;
    let mut items = Vec::new();
    loop {
        let page = client
            .get_json(&format!(
                "/api/v1/runs?sweep={sweep}&state=done&limit=1000&offset={}",
                items.len()
            ))
            .await?;
        let got = page["items"].as_array().cloned().unwrap_or_default();
        let total = page["total"].as_u64().unwrap_or(0) as usize;
        let empty = got.is_empty();
        items.extend(got);
        if empty || items.len() >= total {
            break;
        }
    }
    let mut runs = Vec::new();
    for item in items {
        let id = item["id"]
            .as_i64()
            .ok_or_else(|| ClientError::Decode(format!("run without id: {item}")))?;
        let run = client.get_json(&format!("/api/v1/runs/{id}")).await?;
        let raw = serde_json::from_value(run["spec"].clone())
            .map_err(|e| ClientError::Decode(format!("run {id} spec: {e}")))?;
        let spec = crate::spec::RunSpec::from_raw(raw)
            .map_err(|e| ClientError::Decode(format!("run {id} spec: {e}")))?;
        let csv = client
            .get_text(&format!("/api/v1/runs/{id}/curve"), "text/csv")
            .await?;
        let curve = crate::curve::Curve::from_csv(&csv)
            .map_err(|e| ClientError::Decode(format!("run {id} curve: {e}")))?;
        let fit = serde_json::from_value(run["fit"].clone()).ok();
        let label = match run["params"].as_object() {
            Some(p) if !p.is_empty() => p
                .iter()
                .map(|(k, v)| format!("{}={}", k.rsplit('.').next().unwrap_or(k), v))
                .collect::<Vec<_>>()
                .join(" "),
            _ => format!("run {id}"),
        };
        runs.push(ReportRun {
            id,
            label,
            spec,
            curve,
            fit,
            solid_fraction: run["metrics"]["solid_fraction"].as_f64(),
        });
    }
    Ok(SweepData {
        id: sweep,
        name: s["name"].as_str().unwrap_or("").to_string(),
        runs,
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
