//! The wire protocol of the service (README "The service"): every request and response body
//! of `/api/v1`, as typed values shared by the server (`api`), the client, the worker and the
//! demo. Nothing on either side reads a field by name: a body that does not match its type is
//! an error, never a default.
//!
//! The same types generate the OpenAPI document (`utoipa::ToSchema`), so the document cannot
//! drift from what is sent. Bodies that are themselves documented files — a run spec
//! (docs/model.md "Spec"), `fit.json`, `run.json`, the tables — keep their own Rust types and
//! appear in the document as JSON objects with a pointer to their reference.
//!
//! Units: times are Unix milliseconds (`*_at`, `first_seen`, `last_seen`, `lease_expires`),
//! durations say theirs in the name (`_ms`, `_s`), depths are metres.

use crate::curve::CurveSample;
use crate::runner::RunRecord;
use crate::spec::RawRunSpec;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::collections::BTreeMap;
use utoipa::{IntoParams, ToSchema};

/// Every error answer: a sentence, and for input errors the field and the rule it breaks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct ErrorBody {
    /// What went wrong, in one sentence.
    pub error: String,
    /// The offending field (dotted path into the body, or a path/query parameter).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// The rule the field breaks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rule: Option<String>,
}

/// `GET /healthz`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Health {
    /// Always "ok" (the database answered).
    pub status: String,
    /// Results are cached per (spec hash, solver version); this is the version of walled
    /// beds that are not the advancing front's.
    pub solver_version: String,
    /// The solver version of runs on advancing-front beds (`bed.preparation = "front"`) with
    /// side walls: the solver's with the front's revision.
    pub front_solver_version: String,
    /// Every solver version this server queues runs for: the two above, and each with the
    /// periodic sides' revision for `bed.lateral = "periodic"`. A worker claims the runs of
    /// the versions it names (`ClaimRequest::solver_versions`). Empty from a server
    /// older than the periodic sides' revision.
    #[serde(default)]
    pub solver_versions: Vec<String>,
}

// ------------------------------------------------------------------------ sweeps

/// `POST /sweeps` body: a sweep spec (docs/model.md "Sweeps"). Its runs must also obey the
/// run spec's rules (ranges, the intruder in the box, the server's budget), which no schema
/// can say: a 422 names the field and the rule.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)] // the schema of the body; the server parses it as crate::sweep::SweepSpec
pub struct SweepSpecBody {
    /// The sweep's name: 1–200 characters, not all blank.
    #[schema(min_length = 1, max_length = 200, pattern = r"\S")]
    name: String,
    /// The run spec every run starts from (docs/model.md "Spec"); omitted fields take the
    /// paper's defaults.
    #[serde(default)]
    #[schema(value_type = Object)]
    base: Value,
    /// Dotted field path (or `+`-joined paths) → the values it takes; the runs are the
    /// Cartesian product.
    #[serde(default)]
    #[schema(value_type = Object)]
    grid: BTreeMap<String, Vec<Value>>,
    /// Simulate every run even when a result of the same spec is cached.
    #[serde(default)]
    recompute: bool,
    /// Seeds per grid point until the mean's 95% interval is narrow enough (no `bed.seed`
    /// axis in `grid` then).
    #[serde(default)]
    replicates: Option<ReplicatesBody>,
    /// Values added to one numeric grid axis where k bends or where the break of k lies.
    #[serde(default)]
    refine: Option<RefineBody>,
    /// The deep window of the primary slope for this sweep's tables and decisions.
    #[serde(default)]
    fit: Option<FitWindowBody>,
}

/// `fit` of a sweep body: the window x = h/R̃ of the primary slope (a bound left out keeps
/// its default, max(0.15, d/R̃) and L/R̃).
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)] // the schema only, as SweepSpecBody
pub struct FitWindowBody {
    /// Lowest x fitted, ≥ 0.
    #[schema(minimum = 0.0)]
    x_min: Option<f64>,
    /// Highest x fitted, > x_min.
    #[schema(minimum = 0.0)]
    x_max: Option<f64>,
}

/// `refine` of a sweep body: when every run has ended, values are added to the grid axis
/// `axis` (where k bends most between neighbours, and where the two lines of a break
/// fit of k meet) until it has `max_points` values.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)] // the schema only, as SweepSpecBody
pub struct RefineBody {
    /// A key of `grid` whose values are numbers.
    axis: String,
    /// Most values the axis may reach, its grid values included: from their count to 64.
    #[schema(minimum = 2, maximum = 64)]
    max_points: u64,
}

/// A value a sweep's `[refine]` added to its axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RefinedValue {
    /// The axis value, in the axis' unit (SI).
    pub value: f64,
    /// `break`: where the two lines of the break fit meet; `bend`: the middle of the interval
    /// where k bends most.
    #[schema(value_type = String, pattern = "^(break|bend)$")]
    pub reason: crate::analysis::refine::Reason,
}

/// `replicates` of a sweep body: seeds `bed.seed`, `bed.seed + 1`, … per grid point until the
/// Student-t 95% interval of the mean of `target` is at most `rel_ci` of the mean.
#[derive(Debug, Clone, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
#[allow(dead_code)] // the schema only, as SweepSpecBody
pub struct ReplicatesBody {
    /// `k` (the second slope), `K` (lg k) or `h0` (h0/R̃).
    #[schema(pattern = "^(k|K|h0)$")]
    target: String,
    /// Wanted half-width of the 95% interval relative to |mean|, in (0, 1).
    #[schema(exclusive_minimum = 0.0, exclusive_maximum = 1.0)]
    rel_ci: f64,
    /// Seeds queued at first (default 3), at least 2.
    #[schema(minimum = 2)]
    min: Option<u64>,
    /// Most seeds a point may have (default 12), min..=100.
    #[schema(minimum = 2, maximum = 100)]
    max: Option<u64>,
}

/// `POST /sweeps` answer (201).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SweepCreated {
    pub id: i64,
    /// Runs in the sweep (the grid's Cartesian product).
    pub runs: u64,
    /// Of those, runs answered at once from earlier results of the same spec and solver.
    pub cached: u64,
}

/// The life of a sweep: `active` while it has queued or leased runs, `done` when every run
/// is done or failed, `cancelled` once cancelled (its open runs end as `cancelled`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum SweepState {
    Active,
    Done,
    Cancelled,
}

impl SweepState {
    pub fn as_str(self) -> &'static str {
        match self {
            SweepState::Active => "active",
            SweepState::Done => "done",
            SweepState::Cancelled => "cancelled",
        }
    }
}

impl std::fmt::Display for SweepState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A sweep's runs by state.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct RunCounts {
    pub queued: i64,
    pub leased: i64,
    pub done: i64,
    pub failed: i64,
    pub cancelled: i64,
}

/// `GET /sweeps/{id}`, and the items of `GET /sweeps`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SweepView {
    pub id: i64,
    pub name: String,
    pub state: SweepState,
    /// Runs were asked to ignore cached results.
    pub recompute: bool,
    /// Unix ms.
    pub created_at: i64,
    /// The sweep spec as posted (docs/model.md "Sweeps").
    #[schema(value_type = Object)]
    pub spec: Value,
    /// Runs in the sweep.
    pub runs: i64,
    pub counts: RunCounts,
    /// Fraction of the work done, 0–1: settled runs plus the leased runs' step fractions.
    pub progress: f64,
    /// Remaining wall time at the sweep's own pace, s (null before any progress).
    pub eta_s: Option<f64>,
    /// No run is queued or leased.
    pub finished: bool,
    /// The values a `[refine]` has added to its axis, in the order they were added (empty
    /// without `[refine]`).
    #[serde(default)]
    pub refined: Vec<RefinedValue>,
}

/// `GET /sweeps`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SweepPage {
    pub items: Vec<SweepView>,
    /// Sweeps stored.
    pub total: i64,
    pub limit: i64,
    pub offset: i64,
}

/// `POST /sweeps/{id}/cancel`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct SweepCancelled {
    pub id: i64,
    pub state: SweepState,
    /// Queued runs cancelled now (leased ones end at their next heartbeat or expiry).
    pub runs_cancelled: u64,
}

/// Pagination of lists.
#[derive(Debug, Clone, Copy, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct PageQuery {
    /// Items per page, 1–1000 (default 100).
    #[serde(default = "default_limit")]
    #[param(minimum = 1, maximum = 1000, default = 100)]
    pub limit: i64,
    /// Items to skip, >= 0.
    #[serde(default)]
    #[param(minimum = 0, default = 0)]
    pub offset: i64,
}

/// The default page size.
pub fn default_limit() -> i64 {
    100
}

// ------------------------------------------------------------------------ runs

/// The life of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum RunState {
    Queued,
    Leased,
    Done,
    Failed,
    Cancelled,
}

impl RunState {
    pub const ALL: [RunState; 5] = [
        RunState::Queued,
        RunState::Leased,
        RunState::Done,
        RunState::Failed,
        RunState::Cancelled,
    ];

    /// The state's name, as in the database and on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            RunState::Queued => "queued",
            RunState::Leased => "leased",
            RunState::Done => "done",
            RunState::Failed => "failed",
            RunState::Cancelled => "cancelled",
        }
    }

    pub fn parse(s: &str) -> Option<RunState> {
        RunState::ALL.into_iter().find(|r| r.as_str() == s)
    }
}

impl std::fmt::Display for RunState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Progress of a leased run, as its worker reports it in heartbeats (all optional;
/// `steps_done` may not exceed `steps_total`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct Progress {
    /// Depth of the intruder's bottom below the surface, m (negative above it).
    pub depth_m: Option<f64>,
    /// The depth at which the run ends, m.
    #[schema(minimum = 0)]
    pub target_depth_m: Option<f64>,
    #[serde(default, deserialize_with = "integral::opt")]
    #[schema(minimum = 0)]
    pub steps_done: Option<i64>,
    #[serde(default, deserialize_with = "integral::opt")]
    #[schema(minimum = 0)]
    pub steps_total: Option<i64>,
    /// Remaining wall time of the run, s.
    #[schema(minimum = 0)]
    pub eta_s: Option<f64>,
}

impl Progress {
    /// The rules of a progress report: the depth (m) finite, the target depth (m) and the
    /// ETA (s) finite and >= 0, step counts >= 0 and done <= total. Err is (field, rule).
    pub fn check(&self) -> std::result::Result<(), (&'static str, &'static str)> {
        // the depth is negative while the intruder is still above the surface
        if self.depth_m.is_some_and(|v| !v.is_finite()) {
            return Err(("depth_m", "must be a finite number"));
        }
        for (field, v) in [
            ("target_depth_m", self.target_depth_m),
            ("eta_s", self.eta_s),
        ] {
            if v.is_some_and(|v| !(v.is_finite() && v >= 0.0)) {
                return Err((field, "must be a finite number >= 0"));
            }
        }
        for (field, v) in [
            ("steps_done", self.steps_done),
            ("steps_total", self.steps_total),
        ] {
            if v.is_some_and(|v| v < 0) {
                return Err((field, "must be >= 0"));
            }
        }
        if let (Some(done), Some(total)) = (self.steps_done, self.steps_total) {
            if done > total {
                return Err(("steps_done", "must not exceed steps_total"));
            }
        }
        Ok(())
    }
}

/// A run's fit as stored (`fit.json`, or why the curve could not be fitted).
pub use crate::analysis::FitOutcome;

/// `GET /runs/{id}`, and the items of `GET /runs` (without `spec`, `metrics` and
/// `lease_expires`, which only the single run carries).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RunView {
    pub id: i64,
    pub sweep_id: i64,
    /// Position in the sweep's Cartesian product.
    pub index: i64,
    pub state: RunState,
    /// The grid point: dotted field → value.
    #[schema(value_type = Object)]
    pub params: BTreeMap<String, Value>,
    /// SHA-256 of the canonical run spec; with `solver_version`, the cache key.
    pub spec_hash: String,
    pub solver_version: String,
    /// Leases granted.
    pub attempts: i64,
    /// Failed attempts (reported, or leases that expired).
    pub failures: i64,
    pub last_error: Option<String>,
    /// Answered from an earlier result.
    pub cached: bool,
    pub worker_id: Option<i64>,
    pub progress: Progress,
    /// `fit.json` (README "Fitting curves"), `{"error": ...}` when the curve could not be
    /// fitted, null before the run is done.
    #[schema(value_type = Option<Object>)]
    pub fit: Option<FitOutcome>,
    /// The full run spec, defaults filled (docs/model.md "Spec"); single run only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub spec: Option<RawRunSpec>,
    /// `run.json` of the finished run; single run only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(value_type = Option<Object>)]
    pub metrics: Option<RunRecord>,
    /// While leased: when the lease expires, Unix ms; single run only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lease_expires: Option<i64>,
}

/// `GET /runs`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct RunPage {
    pub items: Vec<RunView>,
    /// Runs that match the filters.
    pub total: i64,
    pub limit: i64,
    pub offset: i64,
}

/// `GET /runs` parameters. Any other key filters on the run's full spec by dotted path
/// (`material.friction_pp=0.3`; numbers compare as numbers); an unknown path is a 422.
#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct RunsQuery {
    /// The sweep whose runs are listed.
    pub sweep: i64,
    /// Only runs in this state.
    pub state: Option<RunState>,
    /// Items per page, 1–1000 (default 100).
    #[param(minimum = 1, maximum = 1000, default = 100)]
    pub limit: Option<i64>,
    /// Items to skip, >= 0.
    #[param(minimum = 0, default = 0)]
    pub offset: Option<i64>,
}

/// `GET /runs/{id}/curve` as JSON (with `Accept: text/csv`, the curve CSV instead).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CurveView {
    pub run_id: i64,
    /// The samples, each with the CSV's columns (depth_m, f_bottom_n, ..., N and m).
    #[schema(value_type = Vec<Object>)]
    pub samples: Vec<CurveSample>,
}

// ------------------------------------------------------------------------ tables

/// How a table is rendered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum TableFormat {
    Json,
    Md,
    Csv,
}

impl From<TableFormat> for crate::analysis::table::Format {
    fn from(f: TableFormat) -> Self {
        use crate::analysis::table::Format;
        match f {
            TableFormat::Json => Format::Json,
            TableFormat::Md => Format::Md,
            TableFormat::Csv => Format::Csv,
        }
    }
}

/// `GET /tables/k-mu` parameters.
#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct KMuQuery {
    /// The sweep whose done runs are tabulated.
    pub sweep: i64,
    /// json (default, or csv with `Accept: text/csv`), md or csv.
    #[param(inline)]
    pub format: Option<TableFormat>,
    /// Which slope and h0 the rows read: `deep` (default, the primary slope) or
    /// `two-segment`.
    #[param(inline)]
    pub estimator: Option<crate::analysis::Estimator>,
}

/// `GET /tables/field` parameters.
#[derive(Debug, Clone, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct FieldQuery {
    /// The sweep whose done runs are tabulated.
    pub sweep: i64,
    /// The swept field (dotted path, `+`-joined for a joined axis, e.g.
    /// `bed.width+bed.length`); a well-formed path that is no run-spec field answers 404.
    #[param(
        pattern = r"^[a-z][a-z0-9_]*(\.[a-z][a-z0-9_]*)+(\+[a-z][a-z0-9_]*(\.[a-z][a-z0-9_]*)+)*$"
    )]
    pub field: String,
    /// json (default, or csv with `Accept: text/csv`), md or csv.
    #[param(inline)]
    pub format: Option<TableFormat>,
    /// Which slope and h0 the rows read: `deep` (default, the primary slope) or
    /// `two-segment`.
    #[param(inline)]
    pub estimator: Option<crate::analysis::Estimator>,
}

// ------------------------------------------------------------------------ workers

/// A worker as the server last saw it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct WorkerView {
    pub id: i64,
    pub name: String,
    pub slots: i64,
    pub threads: i64,
    /// Unix ms.
    pub first_seen: i64,
    /// Unix ms.
    pub last_seen: i64,
    pub seen_s_ago: f64,
    /// Runs it holds leases on.
    pub running: Vec<i64>,
}

/// `GET /workers`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct WorkerList {
    pub items: Vec<WorkerView>,
    pub total: i64,
}

// ------------------------------------------------------------------------ leases

/// `POST /leases`: a worker asks for a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct ClaimRequest {
    /// The worker's name: 1–128 characters, not all blank, no control characters.
    #[schema(
        min_length = 1,
        max_length = 128,
        pattern = r"^[^\x00-\x1f\x7f-\x9f]*[^\s\x00-\x1f\x7f-\x9f][^\x00-\x1f\x7f-\x9f]*$"
    )]
    pub worker: String,
    /// Runs it can hold at once, 1–1024.
    #[serde(default = "one", deserialize_with = "integral::int")]
    #[schema(minimum = 1, maximum = 1024, default = 1)]
    pub slots: i64,
    /// Threads per run, 1–1024.
    #[serde(default = "one", deserialize_with = "integral::int")]
    #[schema(minimum = 1, maximum = 1024, default = 1)]
    pub threads: i64,
    /// The solver versions the worker runs (`GET /healthz` names the server's): only runs
    /// queued for one of them are leased, so a worker of another build never files results
    /// under a version it did not run. 1–8 versions of 1–64 characters; absent or null: any
    /// run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schema(schema_with = solver_versions_schema)]
    pub solver_versions: Option<Vec<String>>,
}

/// Most solver versions a claim may name.
pub const MAX_SOLVER_VERSIONS: usize = 8;
/// Longest solver version a claim may name, characters.
pub const MAX_SOLVER_VERSION_CHARS: usize = 64;

fn solver_versions_schema() -> utoipa::openapi::schema::Array {
    use utoipa::openapi::schema::{ArrayBuilder, ObjectBuilder, SchemaType, Type};
    ArrayBuilder::new()
        // null, like an absent field, names no versions
        .schema_type(SchemaType::from_iter([Type::Array, Type::Null]))
        .items(
            ObjectBuilder::new()
                .schema_type(Type::String)
                .min_length(Some(1))
                .max_length(Some(MAX_SOLVER_VERSION_CHARS)),
        )
        .min_items(Some(1))
        .max_items(Some(MAX_SOLVER_VERSIONS))
        .description(Some(
            "The solver versions the worker runs: only runs queued for one of them are leased",
        ))
        .build()
}

fn one() -> i64 {
    1
}

/// `POST /leases` answer (200; 204 when nothing is queued).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct Lease {
    /// The lease token: a bearer secret for the lease routes, never logged.
    pub lease: String,
    pub run_id: i64,
    pub sweep_id: i64,
    /// The run spec, defaults filled (docs/model.md "Spec").
    #[schema(value_type = Object)]
    pub spec: RawRunSpec,
    /// Unix ms; a heartbeat extends it.
    pub expires_at: i64,
    /// The lease duration, ms.
    pub lease_ms: i64,
    /// This lease's number among the run's leases (1 for the first).
    pub attempt: i64,
    /// A checkpoint is stored: `GET /leases/{lease}/checkpoint` resumes.
    pub has_checkpoint: bool,
}

/// What a heartbeat tells the worker.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum HeartbeatAction {
    /// Keep going; the lease now expires at `expires_at`.
    Continue,
    /// Stop the run (the lease is over): its sweep was cancelled, or the attempt ran past the
    /// server's wall-clock cap (`--max-run-hours`; the run is failed with that reason).
    Cancel,
}

/// `POST /leases/{lease}/heartbeat` answer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct HeartbeatReply {
    pub action: HeartbeatAction,
    /// Unix ms, with `continue`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expires_at: Option<i64>,
}

/// `PUT /leases/{lease}/checkpoint` parameters.
#[derive(Debug, Clone, Copy, Deserialize, IntoParams)]
#[into_params(parameter_in = Query)]
pub struct CheckpointQuery {
    /// Penetration steps the checkpoint holds.
    #[serde(default)]
    #[param(minimum = 0)]
    pub steps_done: i64,
}

/// `POST /leases/{lease}/complete`: a finished run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct CompleteRequest {
    /// The curve CSV of README "Outputs of a run" (m and N).
    pub curve_csv: String,
    /// `run.json`.
    #[schema(value_type = Object)]
    pub record: RunRecord,
}

/// `POST /leases/{lease}/complete` answer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
pub struct CompleteReply {
    pub run_id: i64,
    pub result_id: i64,
    pub state: RunState,
}

/// `POST /leases/{lease}/fail`: why the attempt failed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, ToSchema)]
#[serde(deny_unknown_fields)]
pub struct FailRequest {
    pub error: String,
}

/// `fail` and `release` answers: the run's state after it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, ToSchema)]
pub struct RunStateReply {
    pub state: RunState,
}

/// JSON Schema counts 853.0 as an integer: integer fields of request bodies accept a number
/// with no fractional part, and refuse any other.
mod integral {
    use serde::{de::Error, Deserialize, Deserializer};

    fn of(n: serde_json::Number) -> Option<i64> {
        n.as_i64().or_else(|| {
            n.as_f64()
                .filter(|f| f.fract() == 0.0 && f.abs() < 9.0e18)
                .map(|f| f as i64)
        })
    }

    pub fn int<'de, D: Deserializer<'de>>(d: D) -> Result<i64, D::Error> {
        let n = serde_json::Number::deserialize(d)?;
        of(n.clone()).ok_or_else(|| D::Error::custom(format!("{n} is not an integer")))
    }

    pub fn opt<'de, D: Deserializer<'de>>(d: D) -> Result<Option<i64>, D::Error> {
        match Option::<serde_json::Number>::deserialize(d)? {
            None => Ok(None),
            Some(n) => of(n.clone())
                .map(Some)
                .ok_or_else(|| D::Error::custom(format!("{n} is not an integer"))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_states_round_trip_through_their_names() {
        for s in RunState::ALL {
            assert_eq!(RunState::parse(s.as_str()), Some(s));
            let wire = serde_json::to_string(&s).unwrap();
            assert_eq!(wire, format!("\"{}\"", s.as_str()));
        }
        assert_eq!(RunState::parse("canceled"), None);
    }

    #[test]
    fn a_fit_error_and_a_fit_are_told_apart() {
        let e: FitOutcome = serde_json::from_str(r#"{"error":"too few samples"}"#).unwrap();
        assert!(e.fit().is_none());
        assert!(serde_json::from_str::<FitOutcome>(r#"{"slope": 1}"#).is_err());
    }

    #[test]
    fn integral_floats_are_integers_and_others_are_not() {
        let c: ClaimRequest =
            serde_json::from_str(r#"{"worker":"w","slots":853.0,"threads":2}"#).unwrap();
        assert_eq!((c.slots, c.threads), (853, 2));
        let e = serde_json::from_str::<ClaimRequest>(r#"{"worker":"w","slots":1.5}"#);
        assert!(e.unwrap_err().to_string().contains("1.5 is not an integer"));
        let p: Progress = serde_json::from_str(r#"{"steps_done":3.0,"steps_total":null}"#).unwrap();
        assert_eq!((p.steps_done, p.steps_total), (Some(3), None));
    }

    #[test]
    fn progress_rules_name_the_field() {
        let p = Progress {
            steps_done: Some(-1000),
            ..Progress::default()
        };
        assert_eq!(p.check(), Err(("steps_done", "must be >= 0")));
        let p = Progress {
            steps_done: Some(5),
            steps_total: Some(4),
            ..Progress::default()
        };
        assert_eq!(p.check().unwrap_err().0, "steps_done");
        assert!(Progress::default().check().is_ok());
    }
}
