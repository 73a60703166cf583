//! The service's SQLite database: every query of the service lives here (README "The service").
//!
//! Only the server opens the file (WAL mode so readers never block the writer, a busy
//! timeout so `demsweep token create` can write while the server runs, foreign keys on).
//! Queries are runtime `sqlx::query`s, so a fresh clone builds without a database.
//! Times are Unix milliseconds; every write that must be atomic is one statement or one
//! transaction.

use crate::analysis::refine::Reason;
use crate::protocol::{Progress, RunState};
use crate::sweep::{SweepRun, SweepSpec};
use serde::Serialize;
use sqlx::sqlite::{
    SqliteConnectOptions, SqliteJournalMode, SqlitePool, SqlitePoolOptions, SqliteSynchronous,
};
use sqlx::Row;
use std::path::Path;
use std::time::Duration;

/// Errors of the store.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("database: {0}")]
    Db(#[from] sqlx::Error),
    #[error("migrations: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    #[error("{what} {id} not found")]
    NotFound { what: &'static str, id: i64 },
    /// The lease is not the run's current one (expired and taken over, or ended).
    #[error("the lease is not current")]
    LeaseNotCurrent,
    /// The sweep has finished: every run ended, nothing to cancel.
    #[error("sweep {id} has finished (every run ended, nothing left to decide): a finished sweep cannot be cancelled")]
    Finished { id: i64 },
    #[error("stored JSON: {0}")]
    Json(#[from] serde_json::Error),
    #[error("no randomness: {0}")]
    Random(String),
    /// A stored value no version of this program writes (a hand-edited database).
    #[error("stored {what}: {value:?} is not valid")]
    Corrupt { what: &'static str, value: String },
}

type Result<T> = std::result::Result<T, StoreError>;

/// What a bearer token may do.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Role {
    /// Create and read sweeps.
    Submit,
    /// Lease and run.
    Work,
    /// Everything.
    Admin,
}

impl Role {
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Submit => "submit",
            Role::Work => "work",
            Role::Admin => "admin",
        }
    }
    pub fn parse(s: &str) -> Option<Role> {
        match s {
            "submit" => Some(Role::Submit),
            "work" => Some(Role::Work),
            "admin" => Some(Role::Admin),
            _ => None,
        }
    }
}

/// A run state as stored (the schema's CHECK allows only the five).
pub fn parse_state(s: &str) -> Result<RunState> {
    RunState::parse(s).ok_or_else(|| StoreError::Corrupt {
        what: "run state",
        value: s.to_string(),
    })
}

/// Now, Unix ms.
pub fn now_ms() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as i64)
}

fn random_hex(bytes: usize) -> Result<String> {
    let mut buf = vec![0u8; bytes];
    getrandom::fill(&mut buf).map_err(|e| StoreError::Random(e.to_string()))?;
    Ok(buf.iter().map(|b| format!("{b:02x}")).collect())
}

/// Characters of a token kept in the clear as its hint ("ds_" and 4 hex digits).
pub const TOKEN_HINT_CHARS: usize = 7;

/// A token as `demsweep token list` shows it (the token itself is never stored).
#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct TokenRow {
    pub id: i64,
    pub role: String,
    pub label: Option<String>,
    /// The token's first [`TOKEN_HINT_CHARS`] characters (None for tokens of old servers).
    pub hint: Option<String>,
    /// Unix ms.
    pub created_at: i64,
    /// Unix ms; None: never.
    pub expires_at: Option<i64>,
    /// Unix ms; None: not revoked.
    pub revoked_at: Option<i64>,
}

/// A sweep's row.
#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct SweepRow {
    pub id: i64,
    pub name: String,
    pub spec_json: String,
    pub recompute: bool,
    pub state: String,
    pub created_at: i64,
}

/// Runs of a sweep by state, and the fraction of work done.
#[derive(Debug, Clone, Copy, Default, Serialize)]
pub struct Counts {
    pub total: i64,
    pub queued: i64,
    pub leased: i64,
    pub done: i64,
    pub failed: i64,
    pub cancelled: i64,
    /// Sum over leased runs of steps_done / steps_total (from heartbeats).
    pub leased_fraction: f64,
    /// Decisions still to make (the sweep is not finished while any is).
    pub pending: i64,
}

/// A done run's result as a refit needs it (`Store::done_results`).
#[derive(Debug, Clone)]
pub struct DoneResult {
    pub idx: i64,
    pub spec_json: String,
    pub metrics_json: String,
    pub curve_csv: String,
}

/// A run's row with its result (when it has one).
#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct RunRow {
    pub id: i64,
    pub sweep_id: i64,
    pub idx: i64,
    pub params_json: String,
    pub spec_json: String,
    pub spec_hash: String,
    pub solver_version: String,
    pub state: String,
    pub attempts: i64,
    pub failures: i64,
    pub last_error: Option<String>,
    pub cached: bool,
    pub result_id: Option<i64>,
    pub worker_id: Option<i64>,
    pub lease_expires: Option<i64>,
    pub depth_m: Option<f64>,
    pub target_depth_m: Option<f64>,
    pub steps_done: Option<i64>,
    pub steps_total: Option<i64>,
    pub eta_s: Option<f64>,
    pub created_at: i64,
    pub updated_at: i64,
    pub metrics_json: Option<String>,
    pub fit_json: Option<String>,
}

const RUN_COLUMNS: &str = "r.id, r.sweep_id, r.idx, r.params_json, sp.spec_json, r.spec_hash, \
    r.solver_version, r.state, r.attempts, r.failures, r.last_error, r.cached, r.result_id, \
    r.worker_id, r.lease_expires, r.depth_m, r.target_depth_m, r.steps_done, r.steps_total, \
    r.eta_s, r.created_at, r.updated_at, res.metrics_json, res.fit_json";

/// A worker's row.
#[derive(Debug, Clone, Serialize, sqlx::FromRow)]
pub struct WorkerRow {
    pub id: i64,
    pub name: String,
    pub slots: i64,
    pub threads: i64,
    pub first_seen: i64,
    pub last_seen: i64,
    /// Ids of the runs it holds leases on, comma-separated.
    pub running: Option<String>,
}

/// A run's stored checkpoint.
#[derive(Debug, Clone)]
pub enum StoredCheckpoint {
    /// In `chunks` chunks of upload `upload` (seq 0..chunks).
    Chunks { upload: i64, chunks: i64 },
    /// One blob, as servers before chunked uploads stored it.
    Whole(Vec<u8>),
}

/// What a claim did: the lease it granted, if a run was queued, and the runs whose expired
/// leases ended them (failed for good, or answered from a twin's result): their points are
/// to be decided.
#[derive(Debug, Clone)]
pub struct Claimed {
    pub claim: Option<Claim>,
    pub failed_for_good: Vec<i64>,
}

/// A granted lease.
#[derive(Debug, Clone, Serialize)]
pub struct Claim {
    pub lease: String,
    pub run_id: i64,
    pub sweep_id: i64,
    pub spec_json: String,
    pub expires_at: i64,
    pub attempt: i64,
    pub has_checkpoint: bool,
}

/// What a heartbeat tells the worker.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HeartbeatAnswer {
    Continue {
        expires_at: i64,
    },
    /// The sweep was cancelled: stop the run (its lease is over).
    Cancel,
}

/// Service-wide numbers for `/metrics`.
#[derive(Debug, Clone, Default)]
pub struct ServiceNumbers {
    pub runs_by_state: Vec<(String, i64)>,
    pub active_leases: i64,
    pub workers_recent: i64,
    pub workers_total: i64,
    pub sweeps: i64,
}

/// SQL, in an `UPDATE runs`: whether the run's sweep was cancelled. A lease that ends
/// (expired, failed, released) on a cancelled sweep cancels its run, so that no queued run
/// ever belongs to a cancelled sweep and the claim can look at queued runs alone.
macro_rules! sweep_cancelled {
    () => {
        "(SELECT s.state FROM sweeps s WHERE s.id = runs.sweep_id) = 'cancelled'"
    };
}

/// Rows per multi-row statement of a submit: 10 bound values a run row, far below SQLite's
/// 32,766 variables per statement.
const BATCH_ROWS: usize = 500;

/// The database.
#[derive(Clone, Debug)]
pub struct Store {
    pool: SqlitePool,
}

/// The sweeps whose decisions matter: those with `[replicates]` or `[refine]`.
const DECIDING_SWEEP: &str =
    "(SELECT 1 FROM sweeps s WHERE s.id = runs.sweep_id AND s.state = 'active' \
     AND (json_extract(s.spec_json, '$.replicates') IS NOT NULL \
          OR json_extract(s.spec_json, '$.refine') IS NOT NULL))";

/// Records, in the caller's transaction, that the points of `run_ids` are to be decided.
async fn enqueue_decisions(
    tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
    run_ids: &[i64],
    now: i64,
) -> Result<()> {
    for chunk in run_ids.chunks(BATCH_ROWS) {
        let marks = vec!["?"; chunk.len()].join(", ");
        let sql = format!(
            "INSERT OR IGNORE INTO decisions (sweep_id, idx, created_at) \
             SELECT sweep_id, idx, ? FROM runs WHERE id IN ({marks}) AND EXISTS {DECIDING_SWEEP}"
        );
        let mut q = sqlx::query(&sql).bind(now);
        for id in chunk {
            q = q.bind(id);
        }
        q.execute(&mut **tx).await?;
    }
    Ok(())
}

impl Store {
    /// Opens (creating if missing) the database file and applies the migrations.
    pub async fn open(path: &Path) -> Result<Store> {
        let opts = SqliteConnectOptions::new()
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Normal)
            .busy_timeout(Duration::from_secs(30))
            .foreign_keys(true);
        let pool = SqlitePoolOptions::new()
            .max_connections(8)
            .connect_with(opts)
            .await?;
        sqlx::migrate!("./migrations").run(&pool).await?;
        // uploads that never finished (a server killed mid-upload)
        sqlx::query(
            "DELETE FROM checkpoint_uploads WHERE id NOT IN \
             (SELECT upload_id FROM checkpoints WHERE upload_id IS NOT NULL)",
        )
        .execute(&pool)
        .await?;
        Ok(Store { pool })
    }

    pub async fn close(&self) {
        self.pool.close().await;
    }

    // ------------------------------------------------------------------ tokens

    /// Creates a token of `role`, valid until `expires_at` (Unix ms; None: until revoked);
    /// returns its id and the token in the clear (only its hash is stored).
    pub async fn create_token(
        &self,
        role: Role,
        label: Option<&str>,
        expires_at: Option<i64>,
    ) -> Result<(i64, String)> {
        let token = format!("ds_{}", random_hex(24)?);
        let id: i64 = sqlx::query(
            "INSERT INTO tokens (hash, role, created_at, label, hint, expires_at) \
             VALUES (?, ?, ?, ?, ?, ?) RETURNING id",
        )
        .bind(crate::spec::sha256_hex(token.as_bytes()))
        .bind(role.as_str())
        .bind(now_ms())
        .bind(label)
        .bind(&token[..TOKEN_HINT_CHARS])
        .bind(expires_at)
        .fetch_one(&self.pool)
        .await?
        .try_get(0)?;
        Ok((id, token))
    }

    /// The role of a presented token, if it is one of ours and neither expired nor revoked.
    pub async fn token_role(&self, token: &str) -> Result<Option<Role>> {
        let row = sqlx::query(
            "SELECT role FROM tokens WHERE hash = ? AND revoked_at IS NULL \
             AND (expires_at IS NULL OR expires_at > ?)",
        )
        .bind(crate::spec::sha256_hex(token.as_bytes()))
        .bind(now_ms())
        .fetch_optional(&self.pool)
        .await?;
        match row {
            Some(r) => Ok(Role::parse(r.try_get::<String, _>(0)?.as_str())),
            None => Ok(None),
        }
    }

    /// Every token ever created, oldest first (never the tokens themselves).
    pub async fn list_tokens(&self) -> Result<Vec<TokenRow>> {
        Ok(sqlx::query_as::<_, TokenRow>(
            "SELECT id, role, label, hint, created_at, expires_at, revoked_at FROM tokens \
             ORDER BY id",
        )
        .fetch_all(&self.pool)
        .await?)
    }

    /// Revokes a token: it is refused from its next request on. Revoking twice keeps the
    /// first time.
    pub async fn revoke_token(&self, id: i64) -> Result<()> {
        let n = sqlx::query("UPDATE tokens SET revoked_at = coalesce(revoked_at, ?) WHERE id = ?")
            .bind(now_ms())
            .bind(id)
            .execute(&self.pool)
            .await?
            .rows_affected();
        if n == 0 {
            return Err(StoreError::NotFound { what: "token", id });
        }
        Ok(())
    }

    // ------------------------------------------------------------------ sweeps

    /// Stores a sweep and its runs in one transaction. Runs whose identity already has a
    /// result are stored done (from the cache) unless the sweep asks to recompute.
    /// Returns the sweep id and how many runs were answered from the cache.
    pub async fn create_sweep(&self, spec: &SweepSpec, runs: &[SweepRun]) -> Result<(i64, usize)> {
        let now = now_ms();
        let mut tx = self.pool.begin().await?;
        let sweep_id: i64 = sqlx::query(
            "INSERT INTO sweeps (name, spec_json, recompute, state, created_at) \
             VALUES (?, ?, ?, 'active', ?) RETURNING id",
        )
        .bind(&spec.name)
        .bind(serde_json::to_string(spec)?)
        .bind(spec.recompute)
        .bind(now)
        .fetch_one(&mut *tx)
        .await?
        .try_get(0)?;
        let cached = Self::insert_runs(&mut tx, sweep_id, runs, spec.recompute, now).await?;
        if cached > 0 {
            // points whose seeds came from the cache: no completion will come to decide them
            sqlx::query(&format!(
                "INSERT OR IGNORE INTO decisions (sweep_id, idx, created_at) \
                 SELECT sweep_id, idx, ? FROM runs WHERE sweep_id = ? AND state = 'done' \
                 AND EXISTS {DECIDING_SWEEP}"
            ))
            .bind(now)
            .bind(sweep_id)
            .execute(&mut *tx)
            .await?;
        }
        tx.commit().await?;
        Ok((sweep_id, cached))
    }

    /// Inserts runs of sweep `sweep_id` (answered from the cache where a result of the same
    /// identity exists, unless `recompute`); a run whose index the sweep already has is
    /// skipped (two completions that both ask for a point's next seed add it once). Returns
    /// how many came from the cache.
    async fn insert_runs(
        tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
        sweep_id: i64,
        runs: &[SweepRun],
        recompute: bool,
        now: i64,
    ) -> Result<usize> {
        // the runs' identities, their specs once per hash (a resubmitted sweep stores no
        // second copy) and the cached results, in batches of multi-row statements: a
        // 10,000-run sweep is a few dozen statements, not 30,000
        let identities: Vec<(String, &'static str)> = runs.iter().map(|r| r.identity()).collect();
        let mut cache = std::collections::HashMap::<(String, String), i64>::new();
        for (batch, ids) in runs.chunks(BATCH_ROWS).zip(identities.chunks(BATCH_ROWS)) {
            let mut specs = sqlx::QueryBuilder::<sqlx::Sqlite>::new(
                "INSERT OR IGNORE INTO run_specs (spec_hash, spec_json) ",
            );
            specs.push_values(batch.iter().zip(ids), |mut row, (run, (hash, _))| {
                row.push_bind(hash.clone())
                    .push_bind(run.spec.canonical_json());
            });
            specs.build().execute(&mut **tx).await?;
            if !recompute {
                // the newest result of each identity (spec hash, solver version)
                let mut lookup = sqlx::QueryBuilder::<sqlx::Sqlite>::new(
                    "SELECT spec_hash, solver_version, max(id) FROM results \
                     WHERE (spec_hash, solver_version) IN (",
                );
                lookup.push_values(ids, |mut row, (hash, solver)| {
                    row.push_bind(hash.clone()).push_bind(*solver);
                });
                lookup.push(") GROUP BY spec_hash, solver_version");
                for row in lookup.build().fetch_all(&mut **tx).await? {
                    cache.insert((row.try_get(0)?, row.try_get(1)?), row.try_get(2)?);
                }
            }
        }
        let mut cached = 0;
        for (batch, ids) in runs.chunks(BATCH_ROWS).zip(identities.chunks(BATCH_ROWS)) {
            let mut insert = sqlx::QueryBuilder::<sqlx::Sqlite>::new(
                "INSERT OR IGNORE INTO runs (sweep_id, idx, params_json, spec_hash, solver_version, state, \
                 cached, result_id, created_at, updated_at) ",
            );
            let mut rows = Vec::with_capacity(batch.len());
            for (run, (hash, solver)) in batch.iter().zip(ids) {
                let result_id = cache.get(&(hash.clone(), solver.to_string())).copied();
                cached += usize::from(result_id.is_some());
                rows.push((
                    run,
                    hash,
                    *solver,
                    result_id,
                    serde_json::to_string(&run.params)?,
                ));
            }
            insert.push_values(rows, |mut row, (run, hash, solver, result_id, params)| {
                let state = if result_id.is_some() {
                    "done"
                } else {
                    "queued"
                };
                row.push_bind(sweep_id)
                    .push_bind(run.index as i64)
                    .push_bind(params)
                    .push_bind(hash.clone())
                    .push_bind(solver)
                    .push_bind(state)
                    .push_bind(result_id.is_some())
                    .push_bind(result_id)
                    .push_bind(now)
                    .push_bind(now);
            });
            insert.build().execute(&mut **tx).await?;
        }
        Ok(cached)
    }

    /// Adds runs to an active sweep (the further seeds of a point with `[replicates]`), in one
    /// transaction. Returns how many came from the cache.
    pub async fn add_runs(
        &self,
        sweep_id: i64,
        runs: &[SweepRun],
        recompute: bool,
    ) -> Result<usize> {
        let now = now_ms();
        let mut tx = self.pool.begin().await?;
        let cached = Self::insert_runs(&mut tx, sweep_id, runs, recompute, now).await?;
        if cached > 0 {
            // added runs answered from the cache: their points are decided again
            for chunk in runs.chunks(BATCH_ROWS) {
                let marks = vec!["?"; chunk.len()].join(", ");
                let sql = format!(
                    "INSERT OR IGNORE INTO decisions (sweep_id, idx, created_at) \
                     SELECT sweep_id, idx, ? FROM runs WHERE sweep_id = ? AND state = 'done' \
                     AND idx IN ({marks}) AND EXISTS {DECIDING_SWEEP}"
                );
                let mut q = sqlx::query(&sql).bind(now).bind(sweep_id);
                for r in chunk {
                    q = q.bind(r.index as i64);
                }
                q.execute(&mut *tx).await?;
            }
        }
        tx.commit().await?;
        Ok(cached)
    }

    /// The values a `[refine]` added to sweep `sweep_id`'s axis, in the order they were added.
    pub async fn refined_values(&self, sweep_id: i64) -> Result<Vec<(f64, Reason)>> {
        Ok(self
            .refined_values_of(&[sweep_id])
            .await?
            .into_iter()
            .map(|(_, v, r)| (v, r))
            .collect())
    }

    /// The added values of several sweeps in one query: (sweep, value, reason), by sweep and
    /// order of addition.
    pub async fn refined_values_of(&self, ids: &[i64]) -> Result<Vec<(i64, f64, Reason)>> {
        if ids.is_empty() {
            return Ok(Vec::new());
        }
        let marks = vec!["?"; ids.len()].join(", ");
        let sql = format!(
            "SELECT sweep_id, value, reason FROM refined_values WHERE sweep_id IN ({marks}) \
             ORDER BY sweep_id, seq"
        );
        let mut q = sqlx::query(&sql);
        for id in ids {
            q = q.bind(id);
        }
        q.fetch_all(&self.pool)
            .await?
            .iter()
            .map(|r| {
                let reason: String = r.try_get(2)?;
                let reason = Reason::parse(&reason).ok_or_else(|| StoreError::Corrupt {
                    what: "refined value reason",
                    value: reason.clone(),
                })?;
                Ok((r.try_get(0)?, r.try_get(1)?, reason))
            })
            .collect()
    }

    /// Adds values to a refined axis (after the `from` already there) and their runs, in one
    /// transaction. Returns how many runs came from the cache.
    pub async fn add_refined(
        &self,
        sweep_id: i64,
        from: usize,
        values: &[(f64, Reason)],
        runs: &[SweepRun],
        recompute: bool,
    ) -> Result<usize> {
        let now = now_ms();
        let mut tx = self.pool.begin().await?;
        for (k, (value, reason)) in values.iter().enumerate() {
            sqlx::query(
                "INSERT INTO refined_values (sweep_id, seq, value, reason, created_at) \
                 VALUES (?, ?, ?, ?, ?)",
            )
            .bind(sweep_id)
            .bind((from + k) as i64)
            .bind(value)
            .bind(reason.as_str())
            .bind(now)
            .execute(&mut *tx)
            .await?;
        }
        let cached = Self::insert_runs(&mut tx, sweep_id, runs, recompute, now).await?;
        tx.commit().await?;
        Ok(cached)
    }

    /// The runs of a sweep with index in `lo..hi` (one point's replicates): (index, state,
    /// fit JSON of its result).
    /// What a refit of sweep `sweep_id`'s done runs with index in [lo, hi) needs: each run's
    /// index, spec JSON, run.json and curve CSV, by index.
    pub async fn done_results(&self, sweep_id: i64, lo: i64, hi: i64) -> Result<Vec<DoneResult>> {
        let rows = sqlx::query(
            "SELECT r.idx, sp.spec_json, res.metrics_json, c.csv \
             FROM runs r JOIN results res ON res.id = r.result_id \
             JOIN run_specs sp ON sp.spec_hash = r.spec_hash \
             JOIN curves c ON c.result_id = res.id \
             WHERE r.sweep_id = ? AND r.state = 'done' AND r.idx >= ? AND r.idx < ? \
             ORDER BY r.idx",
        )
        .bind(sweep_id)
        .bind(lo)
        .bind(hi)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                Ok(DoneResult {
                    idx: r.try_get(0)?,
                    spec_json: r.try_get(1)?,
                    metrics_json: r.try_get(2)?,
                    curve_csv: r.try_get(3)?,
                })
            })
            .collect()
    }

    pub async fn runs_in_range(
        &self,
        sweep_id: i64,
        lo: i64,
        hi: i64,
    ) -> Result<Vec<(i64, RunState, Option<String>)>> {
        let rows = sqlx::query(
            "SELECT r.idx, r.state, res.fit_json FROM runs r \
             LEFT JOIN results res ON res.id = r.result_id \
             WHERE r.sweep_id = ? AND r.idx >= ? AND r.idx < ? ORDER BY r.idx",
        )
        .bind(sweep_id)
        .bind(lo)
        .bind(hi)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| {
                let state: String = r.try_get(1)?;
                Ok((r.try_get(0)?, parse_state(&state)?, r.try_get(2)?))
            })
            .collect()
    }

    /// Sweeps, newest first, and the total count.
    pub async fn list_sweeps(&self, limit: i64, offset: i64) -> Result<(Vec<SweepRow>, i64)> {
        let rows = sqlx::query_as::<_, SweepRow>(
            "SELECT id, name, spec_json, recompute, state, created_at FROM sweeps \
             ORDER BY id DESC LIMIT ? OFFSET ?",
        )
        .bind(limit)
        .bind(offset)
        .fetch_all(&self.pool)
        .await?;
        let total: i64 = sqlx::query("SELECT count(*) FROM sweeps")
            .fetch_one(&self.pool)
            .await?
            .try_get(0)?;
        Ok((rows, total))
    }

    pub async fn get_sweep(&self, id: i64) -> Result<SweepRow> {
        sqlx::query_as::<_, SweepRow>(
            "SELECT id, name, spec_json, recompute, state, created_at FROM sweeps WHERE id = ?",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?
        .ok_or(StoreError::NotFound { what: "sweep", id })
    }

    pub async fn sweep_counts(&self, id: i64) -> Result<Counts> {
        Ok(self
            .sweeps_counts(&[id])
            .await?
            .pop()
            .map(|(_, c)| c)
            .unwrap_or_default())
    }

    /// The counts of several sweeps in one query, in the order of `ids` (zeros for a sweep
    /// without runs).
    pub async fn sweeps_counts(&self, ids: &[i64]) -> Result<Vec<(i64, Counts)>> {
        if ids.is_empty() {
            return Ok(Vec::new());
        }
        let marks = vec!["?"; ids.len()].join(", ");
        let sql = format!(
            "SELECT sweep_id, state, count(*), coalesce(sum(CASE WHEN state = 'leased' AND \
             steps_total > 0 THEN min(1.0, CAST(steps_done AS REAL) / steps_total) ELSE 0.0 END), \
             0.0) FROM runs WHERE sweep_id IN ({marks}) GROUP BY sweep_id, state"
        );
        let mut q = sqlx::query(&sql);
        for id in ids {
            q = q.bind(id);
        }
        let rows = q.fetch_all(&self.pool).await?;
        let mut out: Vec<(i64, Counts)> = ids.iter().map(|&id| (id, Counts::default())).collect();
        let sql = format!(
            "SELECT sweep_id, count(*) FROM decisions WHERE sweep_id IN ({marks}) GROUP BY sweep_id"
        );
        let mut q = sqlx::query(&sql);
        for id in ids {
            q = q.bind(id);
        }
        for r in q.fetch_all(&self.pool).await? {
            let sweep: i64 = r.try_get(0)?;
            if let Some((_, c)) = out.iter_mut().find(|(id, _)| *id == sweep) {
                c.pending = r.try_get(1)?;
            }
        }
        for r in rows {
            let sweep: i64 = r.try_get(0)?;
            let state: String = r.try_get(1)?;
            let n: i64 = r.try_get(2)?;
            let Some((_, c)) = out.iter_mut().find(|(id, _)| *id == sweep) else {
                continue;
            };
            c.total += n;
            match parse_state(&state)? {
                RunState::Queued => c.queued = n,
                RunState::Leased => {
                    c.leased = n;
                    c.leased_fraction = r.try_get(3)?;
                }
                RunState::Done => c.done = n,
                RunState::Failed => c.failed = n,
                RunState::Cancelled => c.cancelled = n,
            }
        }
        Ok(out)
    }

    /// Cancels a sweep: its queued runs (and leased runs whose lease already expired) are
    /// cancelled now; live leases learn it on their next heartbeat.
    pub async fn cancel_sweep(&self, id: i64) -> Result<u64> {
        let now = now_ms();
        let mut tx = self.pool.begin().await?;
        // a finished sweep (every run ended, nothing left to decide) keeps its state: cancel
        // has nothing to stop
        let n = sqlx::query(
            "UPDATE sweeps SET state = 'cancelled' WHERE id = ? AND (state = 'cancelled' \
             OR EXISTS (SELECT 1 FROM runs WHERE sweep_id = sweeps.id \
                        AND state IN ('queued', 'leased')) \
             OR EXISTS (SELECT 1 FROM decisions WHERE sweep_id = sweeps.id))",
        )
        .bind(id)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        if n == 0 {
            let exists = sqlx::query("SELECT 1 FROM sweeps WHERE id = ?")
                .bind(id)
                .fetch_optional(&mut *tx)
                .await?
                .is_some();
            return Err(if exists {
                StoreError::Finished { id }
            } else {
                StoreError::NotFound { what: "sweep", id }
            });
        }
        sqlx::query("DELETE FROM decisions WHERE sweep_id = ?")
            .bind(id)
            .execute(&mut *tx)
            .await?;
        let cancelled = sqlx::query(
            "UPDATE runs SET state = 'cancelled', lease_token = NULL, lease_expires = NULL, \
             updated_at = ? WHERE sweep_id = ? AND (state = 'queued' \
             OR (state = 'leased' AND lease_expires < ?))",
        )
        .bind(now)
        .bind(id)
        .bind(now)
        .execute(&mut *tx)
        .await?
        .rows_affected();
        tx.commit().await?;
        Ok(cancelled)
    }

    // ------------------------------------------------------------------ runs

    /// A sweep's runs in grid order, optionally of one state.
    pub async fn list_runs(&self, sweep_id: i64, state: Option<&str>) -> Result<Vec<RunRow>> {
        let sql = format!(
            "SELECT {RUN_COLUMNS} FROM runs r JOIN run_specs sp ON sp.spec_hash = r.spec_hash \
             LEFT JOIN results res ON res.id = r.result_id \
             WHERE r.sweep_id = ? AND (? IS NULL OR r.state = ?) ORDER BY r.idx"
        );
        Ok(sqlx::query_as::<_, RunRow>(&sql)
            .bind(sweep_id)
            .bind(state)
            .bind(state)
            .fetch_all(&self.pool)
            .await?)
    }

    /// One page of a sweep's runs in grid order, with the total, paged in SQL and without
    /// the specs and metrics (`spec_json` is empty, `metrics_json` None): a list of a
    /// 2,000-run sweep costs one page, not 2,000 specs.
    pub async fn list_runs_page(
        &self,
        sweep_id: i64,
        state: Option<&str>,
        limit: i64,
        offset: i64,
    ) -> Result<(Vec<RunRow>, i64)> {
        let columns = RUN_COLUMNS
            .replace("sp.spec_json", "'' AS spec_json")
            .replace("res.metrics_json", "NULL AS metrics_json");
        let sql = format!(
            "SELECT {columns} FROM runs r LEFT JOIN results res ON res.id = r.result_id \
             WHERE r.sweep_id = ? AND (? IS NULL OR r.state = ?) ORDER BY r.idx LIMIT ? OFFSET ?"
        );
        let rows = sqlx::query_as::<_, RunRow>(&sql)
            .bind(sweep_id)
            .bind(state)
            .bind(state)
            .bind(limit)
            .bind(offset)
            .fetch_all(&self.pool)
            .await?;
        let total: i64 = sqlx::query(
            "SELECT count(*) FROM runs WHERE sweep_id = ? AND (? IS NULL OR state = ?)",
        )
        .bind(sweep_id)
        .bind(state)
        .bind(state)
        .fetch_one(&self.pool)
        .await?
        .try_get(0)?;
        Ok((rows, total))
    }

    pub async fn get_run(&self, id: i64) -> Result<RunRow> {
        let sql = format!(
            "SELECT {RUN_COLUMNS} FROM runs r JOIN run_specs sp ON sp.spec_hash = r.spec_hash \
             LEFT JOIN results res ON res.id = r.result_id WHERE r.id = ?"
        );
        sqlx::query_as::<_, RunRow>(&sql)
            .bind(id)
            .fetch_optional(&self.pool)
            .await?
            .ok_or(StoreError::NotFound { what: "run", id })
    }

    /// The CSV curve of a run, when it has a result.
    pub async fn run_curve(&self, id: i64) -> Result<Option<String>> {
        let row = sqlx::query(
            "SELECT c.csv FROM runs r JOIN curves c ON c.result_id = r.result_id WHERE r.id = ?",
        )
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        Ok(row.map(|r| r.try_get(0)).transpose()?)
    }

    // ------------------------------------------------------------------ workers

    /// Registers a worker (or refreshes it) by name; returns its id.
    pub async fn touch_worker(&self, name: &str, slots: i64, threads: i64) -> Result<i64> {
        let now = now_ms();
        let id: i64 = sqlx::query(
            "INSERT INTO workers (name, slots, threads, first_seen, last_seen) \
             VALUES (?, ?, ?, ?, ?) ON CONFLICT (name) DO UPDATE SET \
             slots = excluded.slots, threads = excluded.threads, last_seen = excluded.last_seen \
             RETURNING id",
        )
        .bind(name)
        .bind(slots)
        .bind(threads)
        .bind(now)
        .bind(now)
        .fetch_one(&self.pool)
        .await?
        .try_get(0)?;
        Ok(id)
    }

    pub async fn list_workers(&self) -> Result<Vec<WorkerRow>> {
        Ok(sqlx::query_as::<_, WorkerRow>(
            "SELECT w.id, w.name, w.slots, w.threads, w.first_seen, w.last_seen, \
             (SELECT group_concat(r.id) FROM runs r WHERE r.worker_id = w.id \
              AND r.state = 'leased') AS running FROM workers w ORDER BY w.last_seen DESC",
        )
        .fetch_all(&self.pool)
        .await?)
    }

    // ------------------------------------------------------------------ leases

    /// Ends every lease that expired before `now`: a lost worker is a failed attempt
    /// (counted like `/fail`, so a run whose worker is killed every time ends `failed` after
    /// `max_attempts`), and a run of a cancelled sweep is cancelled; a run whose identity has
    /// a result meanwhile is answered from it. Returns the runs that ended so (failed for
    /// good or answered), whose points are to be decided.
    async fn reap_expired(
        tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
        now: i64,
        max_attempts: i64,
    ) -> Result<Vec<i64>> {
        sqlx::query(
            "UPDATE leases SET ended_at = ?1, outcome = 'expired' WHERE token IN \
             (SELECT lease_token FROM runs WHERE state = 'leased' AND lease_expires < ?1)",
        )
        .bind(now)
        .execute(&mut **tx)
        .await?;
        let expired = sqlx::query(concat!(
            "UPDATE runs SET failures = failures + 1, \
                 last_error = 'lease expired: the worker stopped sending heartbeats', \
                 state = CASE WHEN ",
            sweep_cancelled!(),
            " THEN 'cancelled' WHEN failures + 1 >= ?2 THEN 'failed' ELSE 'queued' END, \
                 lease_token = NULL, lease_expires = NULL, updated_at = ?1 \
                 WHERE state = 'leased' AND lease_expires < ?1 RETURNING id, state"
        ))
        .bind(now)
        .bind(max_attempts)
        .fetch_all(&mut **tx)
        .await?;
        let mut ended = Vec::new();
        for r in expired {
            let (id, state): (i64, String) = (r.try_get(0)?, r.try_get(1)?);
            // a run whose twin finished meanwhile is answered, not simulated again
            let cached = state != "cancelled" && Self::answer_from_cache(tx, id, now).await?;
            if cached || state == "failed" {
                ended.push(id);
            }
        }
        enqueue_decisions(tx, &ended, now).await?;
        Ok(ended)
    }

    /// How long ago lease `lease` was granted, ms (refused unless it is a run's current one).
    pub async fn lease_age_ms(&self, lease: &str) -> Result<i64> {
        let granted: i64 = sqlx::query(
            "SELECT l.granted_at FROM leases l JOIN runs r ON r.lease_token = l.token \
             WHERE l.token = ? AND r.state = 'leased'",
        )
        .bind(lease)
        .fetch_optional(&self.pool)
        .await?
        .ok_or(StoreError::LeaseNotCurrent)?
        .try_get(0)?;
        Ok(now_ms() - granted)
    }

    // ------------------------------------------------------------------ decisions

    /// The oldest decisions still to make, up to `limit`, as (sweep id, run index).
    pub async fn next_decisions(&self, limit: i64) -> Result<Vec<(i64, i64)>> {
        let rows = sqlx::query(
            "SELECT sweep_id, idx FROM decisions ORDER BY created_at, sweep_id, idx LIMIT ?",
        )
        .bind(limit)
        .fetch_all(&self.pool)
        .await?;
        rows.iter()
            .map(|r| Ok((r.try_get(0)?, r.try_get(1)?)))
            .collect()
    }

    /// A decision made: its row goes.
    pub async fn drop_decision(&self, sweep_id: i64, idx: i64) -> Result<()> {
        sqlx::query("DELETE FROM decisions WHERE sweep_id = ? AND idx = ?")
            .bind(sweep_id)
            .bind(idx)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// Decisions of sweep `sweep_id` still to make, but the one of run index `except`.
    pub async fn other_decisions(&self, sweep_id: i64, except: i64) -> Result<i64> {
        Ok(
            sqlx::query("SELECT count(*) FROM decisions WHERE sweep_id = ? AND idx != ?")
                .bind(sweep_id)
                .bind(except)
                .fetch_one(&self.pool)
                .await?
                .try_get(0)?,
        )
    }

    /// Ends the leases that expired before now (see `reap_expired`), outside a claim: the
    /// server's reaper calls it on a timer, so that status, tables and cancel are true while
    /// no worker asks for work. Returns the runs it ended for good or answered.
    pub async fn reap(&self, max_attempts: i64) -> Result<Vec<i64>> {
        let mut tx = self.pool.begin().await?;
        let ended = Self::reap_expired(&mut tx, now_ms(), max_attempts).await?;
        tx.commit().await?;
        Ok(ended)
    }

    /// At the server's start: every live lease gets at least one lease duration from now, so
    /// that the time the server was down is not counted against workers that kept running.
    pub async fn grace_leases(&self, lease_ms: i64) -> Result<u64> {
        Ok(sqlx::query(
            "UPDATE runs SET lease_expires = MAX(lease_expires, ?) WHERE state = 'leased'",
        )
        .bind(now_ms() + lease_ms)
        .execute(&self.pool)
        .await?
        .rows_affected())
    }

    /// Claims the next queued run (lowest id) in one atomic UPDATE, after ending the leases
    /// that expired (`reap_expired`). Both steps use partial indexes, so a claim
    /// costs the same at 100 and at 50,000 queued runs. A queued run always belongs to an
    /// active sweep: cancel, release, fail and expiry cancel the runs of a cancelled one.
    /// Also returns the runs that the expiry failed for good (their sweeps decide again).
    ///
    /// With `solver_versions`, only a run queued for one of them is claimed (a worker of
    /// another build leaves the rest to workers that run their version). Such a claim walks
    /// the queue in id order past the runs of other versions: it costs the same at any queue
    /// length only while the queue's head is of its versions (docs/performance.md).
    pub async fn claim(
        &self,
        worker_id: i64,
        solver_versions: Option<&[String]>,
        lease_ms: i64,
        max_attempts: i64,
    ) -> Result<Claimed> {
        let now = now_ms();
        let token = random_hex(16)?;
        let expires = now + lease_ms;
        let versions = solver_versions.map(serde_json::to_string).transpose()?;
        let mut tx = self.pool.begin().await?;
        let failed_for_good = Self::reap_expired(&mut tx, now, max_attempts).await?;
        let row = sqlx::query(
            "UPDATE runs SET state = 'leased', lease_token = ?1, lease_expires = ?2, \
             worker_id = ?3, attempts = attempts + 1, updated_at = ?4 \
             WHERE id = (SELECT id FROM runs INDEXED BY runs_queued WHERE state = 'queued' \
                         AND (?5 IS NULL OR solver_version IN (SELECT value FROM json_each(?5))) \
                         ORDER BY id LIMIT 1) \
             RETURNING id, sweep_id, \
             (SELECT spec_json FROM run_specs WHERE spec_hash = runs.spec_hash), attempts",
        )
        .bind(&token)
        .bind(expires)
        .bind(worker_id)
        .bind(now)
        .bind(versions)
        .fetch_optional(&mut *tx)
        .await?;
        let Some(row) = row else {
            tx.commit().await?;
            return Ok(Claimed {
                claim: None,
                failed_for_good,
            });
        };
        let run_id: i64 = row.try_get(0)?;
        sqlx::query(
            "INSERT INTO leases (token, run_id, worker_id, granted_at) VALUES (?, ?, ?, ?)",
        )
        .bind(&token)
        .bind(run_id)
        .bind(worker_id)
        .bind(now)
        .execute(&mut *tx)
        .await?;
        let has_checkpoint = sqlx::query("SELECT 1 FROM checkpoints WHERE run_id = ?")
            .bind(run_id)
            .fetch_optional(&mut *tx)
            .await?
            .is_some();
        tx.commit().await?;
        Ok(Claimed {
            claim: Some(Claim {
                lease: token,
                run_id,
                sweep_id: row.try_get(1)?,
                spec_json: row.try_get(2)?,
                expires_at: expires,
                attempt: row.try_get(3)?,
                has_checkpoint,
            }),
            failed_for_good,
        })
    }

    /// Queued runs of a solver version not in `versions`: after an upgrade of the server, the
    /// runs queued before it wait for a worker of the old build.
    pub async fn queued_of_other_solvers(&self, versions: &[String]) -> Result<i64> {
        let versions = serde_json::to_string(versions)?;
        Ok(sqlx::query(
            "SELECT count(*) FROM runs INDEXED BY runs_queued WHERE state = 'queued' \
             AND solver_version NOT IN (SELECT value FROM json_each(?))",
        )
        .bind(versions)
        .fetch_one(&self.pool)
        .await?
        .try_get(0)?)
    }

    /// The run, its spec and the solver version it was queued for, under a current lease.
    pub async fn lease_run(&self, lease: &str) -> Result<(i64, String, String)> {
        let row = sqlx::query(
            "SELECT r.id, sp.spec_json, r.solver_version FROM runs r \
             JOIN run_specs sp ON sp.spec_hash = r.spec_hash \
             WHERE r.lease_token = ? AND r.state = 'leased'",
        )
        .bind(lease)
        .fetch_optional(&self.pool)
        .await?
        .ok_or(StoreError::LeaseNotCurrent)?;
        Ok((row.try_get(0)?, row.try_get(1)?, row.try_get(2)?))
    }

    /// Records progress and extends the lease; tells the worker to stop when the sweep was
    /// cancelled (and ends the lease then).
    pub async fn heartbeat(
        &self,
        lease: &str,
        p: &Progress,
        lease_ms: i64,
    ) -> Result<HeartbeatAnswer> {
        let now = now_ms();
        let expires = now + lease_ms;
        let mut tx = self.pool.begin().await?;
        let row = sqlx::query(
            "UPDATE runs SET lease_expires = ?, depth_m = coalesce(?, depth_m), \
             target_depth_m = coalesce(?, target_depth_m), steps_done = coalesce(?, steps_done), \
             steps_total = coalesce(?, steps_total), eta_s = ?, updated_at = ? \
             WHERE lease_token = ? AND state = 'leased' RETURNING id, sweep_id, worker_id",
        )
        .bind(expires)
        .bind(p.depth_m)
        .bind(p.target_depth_m)
        .bind(p.steps_done)
        .bind(p.steps_total)
        .bind(p.eta_s)
        .bind(now)
        .bind(lease)
        .fetch_optional(&mut *tx)
        .await?
        .ok_or(StoreError::LeaseNotCurrent)?;
        let run_id: i64 = row.try_get(0)?;
        let sweep_id: i64 = row.try_get(1)?;
        let worker_id: Option<i64> = row.try_get(2)?;
        sqlx::query("UPDATE workers SET last_seen = ? WHERE id = ?")
            .bind(now)
            .bind(worker_id)
            .execute(&mut *tx)
            .await?;
        let state: String = sqlx::query("SELECT state FROM sweeps WHERE id = ?")
            .bind(sweep_id)
            .fetch_one(&mut *tx)
            .await?
            .try_get(0)?;
        let answer = if state == "cancelled" {
            sqlx::query(
                "UPDATE runs SET state = 'cancelled', lease_token = NULL, lease_expires = NULL \
                 WHERE id = ?",
            )
            .bind(run_id)
            .execute(&mut *tx)
            .await?;
            end_lease(&mut tx, lease, "cancelled", now).await?;
            HeartbeatAnswer::Cancel
        } else {
            HeartbeatAnswer::Continue {
                expires_at: expires,
            }
        };
        tx.commit().await?;
        Ok(answer)
    }

    /// Starts a checkpoint upload for the run under a current lease; its chunks follow with
    /// [`Store::append_checkpoint_chunk`], and [`Store::finish_checkpoint`] makes it the run's
    /// checkpoint. Returns the upload's id.
    pub async fn begin_checkpoint(&self, lease: &str) -> Result<i64> {
        let (run_id, ..) = self.lease_run(lease).await?;
        Ok(sqlx::query(
            "INSERT INTO checkpoint_uploads (run_id, created_at) VALUES (?, ?) RETURNING id",
        )
        .bind(run_id)
        .bind(now_ms())
        .fetch_one(&self.pool)
        .await?
        .try_get(0)?)
    }

    /// Appends chunk `seq` (0, 1, ...) to an upload.
    pub async fn append_checkpoint_chunk(&self, upload: i64, seq: i64, data: &[u8]) -> Result<()> {
        sqlx::query("INSERT INTO checkpoint_chunks (upload_id, seq, data) VALUES (?, ?, ?)")
            .bind(upload)
            .bind(seq)
            .bind(data)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// Makes a finished upload the run's checkpoint, replacing (and deleting) the previous
    /// one, if the lease is still current.
    pub async fn finish_checkpoint(
        &self,
        lease: &str,
        upload: i64,
        steps_done: i64,
        bytes: i64,
    ) -> Result<()> {
        let mut tx = self.pool.begin().await?;
        let run_id: i64 = sqlx::query(
            "SELECT r.id FROM runs r JOIN checkpoint_uploads u ON u.run_id = r.id \
             WHERE r.lease_token = ? AND r.state = 'leased' AND u.id = ?",
        )
        .bind(lease)
        .bind(upload)
        .fetch_optional(&mut *tx)
        .await?
        .ok_or(StoreError::LeaseNotCurrent)?
        .try_get(0)?;
        delete_checkpoint(&mut tx, run_id).await?;
        sqlx::query(
            "INSERT INTO checkpoints (run_id, data, steps_done, created_at, upload_id, bytes) \
             VALUES (?, x'', ?, ?, ?, ?)",
        )
        .bind(run_id)
        .bind(steps_done)
        .bind(now_ms())
        .bind(upload)
        .bind(bytes)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(())
    }

    /// Drops an upload that will not finish (the body broke off or was too large).
    pub async fn abort_checkpoint(&self, upload: i64) -> Result<()> {
        sqlx::query("DELETE FROM checkpoint_uploads WHERE id = ?")
            .bind(upload)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// Where the checkpoint of the run under a current lease is, if one was uploaded.
    pub async fn checkpoint_of(&self, lease: &str) -> Result<Option<StoredCheckpoint>> {
        let (run_id, ..) = self.lease_run(lease).await?;
        let Some(row) = sqlx::query(
            "SELECT c.upload_id, (SELECT count(*) FROM checkpoint_chunks k \
             WHERE k.upload_id = c.upload_id), CASE WHEN c.upload_id IS NULL THEN c.data END \
             FROM checkpoints c WHERE c.run_id = ?",
        )
        .bind(run_id)
        .fetch_optional(&self.pool)
        .await?
        else {
            return Ok(None);
        };
        Ok(Some(match row.try_get::<Option<i64>, _>(0)? {
            Some(upload) => StoredCheckpoint::Chunks {
                upload,
                chunks: row.try_get(1)?,
            },
            None => StoredCheckpoint::Whole(row.try_get(2)?),
        }))
    }

    /// One chunk of an upload.
    pub async fn checkpoint_chunk(&self, upload: i64, seq: i64) -> Result<Vec<u8>> {
        sqlx::query("SELECT data FROM checkpoint_chunks WHERE upload_id = ? AND seq = ?")
            .bind(upload)
            .bind(seq)
            .fetch_optional(&self.pool)
            .await?
            .ok_or(StoreError::NotFound {
                what: "checkpoint chunk",
                id: seq,
            })?
            .try_get(0)
            .map_err(StoreError::from)
    }

    /// Up to `limit` stored results with id > `after` whose fit was made by other estimators
    /// than `fit_version` (a failed fit counts as current), each as (result id, run spec JSON,
    /// run.json, curve CSV), by id.
    pub async fn stale_fits(
        &self,
        fit_version: u32,
        after: i64,
        limit: i64,
    ) -> Result<Vec<(i64, String, String, String)>> {
        let rows = sqlx::query(
            "SELECT res.id, s.spec_json, res.metrics_json, c.csv FROM results res \
             JOIN run_specs s ON s.spec_hash = res.spec_hash \
             JOIN curves c ON c.result_id = res.id \
             WHERE res.id > ? AND json_extract(res.fit_json, '$.error') IS NULL \
             AND COALESCE(json_extract(res.fit_json, '$.fit_version'), 0) != ? \
             ORDER BY res.id LIMIT ?",
        )
        .bind(after)
        .bind(i64::from(fit_version))
        .bind(limit)
        .fetch_all(&self.pool)
        .await?;
        rows.into_iter()
            .map(|r| Ok((r.try_get(0)?, r.try_get(1)?, r.try_get(2)?, r.try_get(3)?)))
            .collect()
    }

    /// Replaces a stored result's fit (a refit by today's estimators).
    pub async fn set_fit(&self, result_id: i64, fit_json: &str) -> Result<()> {
        sqlx::query("UPDATE results SET fit_json = ? WHERE id = ?")
            .bind(fit_json)
            .bind(result_id)
            .execute(&self.pool)
            .await?;
        Ok(())
    }

    /// Stores the result of the run under `lease`, marks the run done, and answers every
    /// queued run of the same identity (in sweeps that do not recompute) from it. Returns the
    /// result's id and the runs so answered (whose points are to be decided too).
    /// Refused with [`StoreError::LeaseNotCurrent`] unless the lease is the current one.
    pub async fn complete(
        &self,
        lease: &str,
        metrics_json: &str,
        fit_json: &str,
        curve_csv: &str,
    ) -> Result<(i64, Vec<i64>)> {
        let now = now_ms();
        let mut tx = self.pool.begin().await?;
        let row = sqlx::query(
            "UPDATE runs SET state = 'done', lease_token = NULL, lease_expires = NULL, \
             eta_s = 0, steps_done = steps_total, updated_at = ? \
             WHERE lease_token = ? AND state = 'leased' RETURNING id, spec_hash, solver_version",
        )
        .bind(now)
        .bind(lease)
        .fetch_optional(&mut *tx)
        .await?
        .ok_or(StoreError::LeaseNotCurrent)?;
        let run_id: i64 = row.try_get(0)?;
        let hash: String = row.try_get(1)?;
        let solver: String = row.try_get(2)?;
        let result_id: i64 = sqlx::query(
            "INSERT INTO results (spec_hash, solver_version, metrics_json, fit_json, created_at) \
             VALUES (?, ?, ?, ?, ?) RETURNING id",
        )
        .bind(&hash)
        .bind(&solver)
        .bind(metrics_json)
        .bind(fit_json)
        .bind(now)
        .fetch_one(&mut *tx)
        .await?
        .try_get(0)?;
        sqlx::query("INSERT INTO curves (result_id, csv) VALUES (?, ?)")
            .bind(result_id)
            .bind(curve_csv)
            .execute(&mut *tx)
            .await?;
        sqlx::query("UPDATE runs SET result_id = ? WHERE id = ?")
            .bind(result_id)
            .bind(run_id)
            .execute(&mut *tx)
            .await?;
        let twins = sqlx::query(
            "UPDATE runs SET state = 'done', cached = 1, result_id = ?, updated_at = ? \
             WHERE spec_hash = ? AND solver_version = ? AND state = 'queued' \
             AND sweep_id IN (SELECT id FROM sweeps WHERE recompute = 0 AND state = 'active') \
             RETURNING id",
        )
        .bind(result_id)
        .bind(now)
        .bind(&hash)
        .bind(&solver)
        .fetch_all(&mut *tx)
        .await?
        .iter()
        .map(|r| r.try_get(0))
        .collect::<std::result::Result<Vec<i64>, _>>()?;
        delete_checkpoint(&mut tx, run_id).await?;
        end_lease(&mut tx, lease, "done", now).await?;
        let mut ended = twins.clone();
        ended.push(run_id);
        enqueue_decisions(&mut tx, &ended, now).await?;
        tx.commit().await?;
        Ok((result_id, twins))
    }

    /// Answers run `run_id` from the result cache if it was just put back in the queue (or
    /// failed for good) while a result of its identity exists and its sweep does not
    /// recompute: a requeued twin is never simulated again. Returns whether it was.
    async fn answer_from_cache(
        tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
        run_id: i64,
        now: i64,
    ) -> Result<bool> {
        let done = sqlx::query(
            "UPDATE runs SET state = 'done', cached = 1, updated_at = ?, result_id = \
             (SELECT res.id FROM results res WHERE res.spec_hash = runs.spec_hash \
              AND res.solver_version = runs.solver_version ORDER BY res.id LIMIT 1) \
             WHERE id = ? AND state IN ('queued', 'failed') \
             AND sweep_id IN (SELECT id FROM sweeps WHERE recompute = 0 AND state = 'active') \
             AND EXISTS (SELECT 1 FROM results res WHERE res.spec_hash = runs.spec_hash \
              AND res.solver_version = runs.solver_version)",
        )
        .bind(now)
        .bind(run_id)
        .execute(&mut **tx)
        .await?
        .rows_affected();
        Ok(done > 0)
    }

    /// Records a failed attempt: the run is queued again, or failed with this error once it
    /// has failed `max_attempts` times (expired leases count), or cancelled when its sweep
    /// was. Returns the run's new state.
    pub async fn fail(&self, lease: &str, error: &str, max_attempts: i64) -> Result<RunState> {
        let now = now_ms();
        let mut tx = self.pool.begin().await?;
        let row = sqlx::query(concat!(
            "UPDATE runs SET failures = failures + 1, last_error = ?, state = CASE WHEN ",
            sweep_cancelled!(),
            " THEN 'cancelled' WHEN failures + 1 >= ? THEN 'failed' ELSE 'queued' END, \
                 lease_token = NULL, lease_expires = NULL, updated_at = ? \
                 WHERE lease_token = ? AND state = 'leased' RETURNING state, id"
        ))
        .bind(error)
        .bind(max_attempts)
        .bind(now)
        .bind(lease)
        .fetch_optional(&mut *tx)
        .await?
        .ok_or(StoreError::LeaseNotCurrent)?;
        end_lease(&mut tx, lease, "failed", now).await?;
        let run_id: i64 = row.try_get(1)?;
        let cached = Self::answer_from_cache(&mut tx, run_id, now).await?;
        let state = if cached {
            RunState::Done
        } else {
            parse_state(&row.try_get::<String, _>(0)?)?
        };
        if matches!(state, RunState::Done | RunState::Failed) {
            enqueue_decisions(&mut tx, &[run_id], now).await?;
        }
        tx.commit().await?;
        Ok(state)
    }

    /// Gives a lease back (a worker shutting down): the run is queued again, keeping its
    /// checkpoint, without counting a failure (cancelled instead when its sweep was).
    pub async fn release(&self, lease: &str) -> Result<RunState> {
        let now = now_ms();
        let mut tx = self.pool.begin().await?;
        let row = sqlx::query(concat!(
            "UPDATE runs SET state = CASE WHEN ",
            sweep_cancelled!(),
            " THEN 'cancelled' ELSE 'queued' END, lease_token = NULL, \
                 lease_expires = NULL, updated_at = ? \
                 WHERE lease_token = ? AND state = 'leased' RETURNING state, id"
        ))
        .bind(now)
        .bind(lease)
        .fetch_optional(&mut *tx)
        .await?
        .ok_or(StoreError::LeaseNotCurrent)?;
        end_lease(&mut tx, lease, "released", now).await?;
        let run_id: i64 = row.try_get(1)?;
        let cached = Self::answer_from_cache(&mut tx, run_id, now).await?;
        if cached {
            enqueue_decisions(&mut tx, &[run_id], now).await?;
        }
        tx.commit().await?;
        if cached {
            return Ok(RunState::Done);
        }
        parse_state(&row.try_get::<String, _>(0)?)
    }

    // ------------------------------------------------------------------ service numbers

    pub async fn numbers(&self, recent_ms: i64) -> Result<ServiceNumbers> {
        let now = now_ms();
        let runs_by_state = sqlx::query("SELECT state, count(*) FROM runs GROUP BY state")
            .fetch_all(&self.pool)
            .await?
            .into_iter()
            .map(|r| Ok((r.try_get::<String, _>(0)?, r.try_get::<i64, _>(1)?)))
            .collect::<Result<Vec<_>>>()?;
        let one = |sql: &'static str| {
            let pool = self.pool.clone();
            async move {
                let v: i64 = sqlx::query(sql)
                    .bind(now)
                    .bind(now - recent_ms)
                    .fetch_one(&pool)
                    .await?
                    .try_get(0)?;
                Ok::<i64, StoreError>(v)
            }
        };
        Ok(ServiceNumbers {
            runs_by_state,
            active_leases: one(
                "SELECT count(*) FROM runs WHERE state = 'leased' AND lease_expires >= ?1 \
                 AND ?2 IS NOT NULL",
            )
            .await?,
            workers_recent: one(
                "SELECT count(*) FROM workers WHERE ?1 IS NOT NULL AND last_seen >= ?2",
            )
            .await?,
            workers_total: one(
                "SELECT count(*) FROM workers WHERE ?1 IS NOT NULL AND ?2 IS NOT NULL",
            )
            .await?,
            sweeps: one("SELECT count(*) FROM sweeps WHERE ?1 IS NOT NULL AND ?2 IS NOT NULL")
                .await?,
        })
    }
}

/// Deletes a run's checkpoint and its chunks.
async fn delete_checkpoint(
    tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
    run_id: i64,
) -> Result<()> {
    let old: Option<Option<i64>> =
        sqlx::query("DELETE FROM checkpoints WHERE run_id = ? RETURNING upload_id")
            .bind(run_id)
            .fetch_optional(&mut **tx)
            .await?
            .map(|r| r.try_get(0))
            .transpose()?;
    if let Some(Some(upload)) = old {
        sqlx::query("DELETE FROM checkpoint_uploads WHERE id = ?")
            .bind(upload)
            .execute(&mut **tx)
            .await?;
    }
    Ok(())
}

async fn end_lease(
    tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
    lease: &str,
    outcome: &str,
    now: i64,
) -> Result<()> {
    sqlx::query("UPDATE leases SET ended_at = ?, outcome = ? WHERE token = ?")
        .bind(now)
        .bind(outcome)
        .bind(lease)
        .execute(&mut **tx)
        .await?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sweep::SweepSpec;

    const SWEEP: &str = r#"
name = "twin"
[base]
bed = { width = 0.026, length = 0.026, height = 0.022 }
intruder = { radius = 0.0045, height = 0.008, velocity = 0.05 }
[grid]
"material.friction_pp" = [MU]
"#;

    /// Every way a run ends writes what is to be decided in the same transaction, and the
    /// rows outlive the store (a server killed before deciding finds them at start); a sweep
    /// without `[replicates]` or `[refine]` has nothing to decide, and a cancel drops its rows.
    #[tokio::test]
    async fn decisions_are_written_with_the_ending_and_survive_a_restart() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.db");
        let store = Store::open(&path).await.unwrap();
        let replicated = SweepSpec::from_toml(&format!(
            "{}[replicates]\ntarget = \"k\"\nrel_ci = 0.05\nmin = 2\nmax = 3\n",
            SWEEP.replace("MU", "0.5")
        ))
        .unwrap();
        let plain = SweepSpec::from_toml(&SWEEP.replace("MU", "0.6")).unwrap();
        let (rep, _) = store
            .create_sweep(&replicated, &replicated.expand(10).unwrap())
            .await
            .unwrap();
        store
            .create_sweep(&plain, &plain.expand(10).unwrap())
            .await
            .unwrap();
        let w = store.touch_worker("w", 1, 1).await.unwrap();
        let mut leases = Vec::new();
        while let Some(c) = store.claim(w, None, 60_000, 1).await.unwrap().claim {
            leases.push(c);
        }
        assert_eq!(leases.len(), 3, "two seeds and the plain run");
        for c in &leases {
            store.complete(&c.lease, "{}", "{}", "c").await.unwrap();
        }
        let pending = store.next_decisions(10).await.unwrap();
        assert_eq!(
            pending,
            vec![(rep, 0), (rep, 1)],
            "the plain sweep decides nothing"
        );
        assert_eq!(store.sweep_counts(rep).await.unwrap().pending, 2);
        store.close().await;
        let store = Store::open(&path).await.unwrap();
        assert_eq!(
            store.next_decisions(10).await.unwrap(),
            pending,
            "kept over a restart"
        );
        assert_eq!(store.other_decisions(rep, 0).await.unwrap(), 1);
        store.drop_decision(rep, 0).await.unwrap();
        assert_eq!(store.next_decisions(10).await.unwrap(), vec![(rep, 1)]);
        // a decision is left: not finished, so a cancel stops it (and drops its row)
        store.cancel_sweep(rep).await.unwrap();
        assert!(store.next_decisions(10).await.unwrap().is_empty());
        let plain_id = rep + 1;
        assert!(
            matches!(
                store.cancel_sweep(plain_id).await,
                Err(StoreError::Finished { .. })
            ),
            "every run ended and nothing to decide: a finished sweep is not cancelled"
        );
    }

    /// Two sweeps with the same run, leased by two workers: one completes, the other's
    /// attempt then fails, is released, or expires. Each time the second run is answered
    /// from the first's result instead of going back to the queue (or failing for good).
    #[tokio::test]
    async fn a_requeued_twin_is_answered_from_the_cache() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().join("s.db")).await.unwrap();
        let w1 = store.touch_worker("w1", 1, 1).await.unwrap();
        let w2 = store.touch_worker("w2", 1, 1).await.unwrap();
        let claim = |w| {
            let store = store.clone();
            async move {
                store
                    .claim(w, None, 60_000, 1)
                    .await
                    .unwrap()
                    .claim
                    .unwrap()
            }
        };
        for (how, mu) in [("fail", "0.5"), ("release", "0.6"), ("expire", "0.7")] {
            // a point of its own each time: the earlier results would answer it at creation
            let spec = SweepSpec::from_toml(&SWEEP.replace("MU", mu)).unwrap();
            let runs = spec.expand(10).unwrap();
            store.create_sweep(&spec, &runs).await.unwrap();
            store.create_sweep(&spec, &runs).await.unwrap();
            let (a, b) = (claim(w1).await, claim(w2).await);
            store.complete(&a.lease, "{}", "{}", "c").await.unwrap();
            let state = match how {
                "fail" => store.fail(&b.lease, "oom", 1).await.unwrap(),
                "release" => store.release(&b.lease).await.unwrap(),
                _ => {
                    sqlx::query("UPDATE runs SET lease_expires = 0 WHERE id = ?")
                        .bind(b.run_id)
                        .execute(&store.pool)
                        .await
                        .unwrap();
                    let c = store.claim(w1, None, 60_000, 1).await.unwrap();
                    assert!(c.claim.is_none(), "{how}: nothing left to claim");
                    assert_eq!(c.failed_for_good, vec![b.run_id], "{how}: decided for");
                    parse_state(&store.get_run(b.run_id).await.unwrap().state).unwrap()
                }
            };
            assert_eq!(state, RunState::Done, "{how}");
            let run = store.get_run(b.run_id).await.unwrap();
            assert_eq!(run.state, "done", "{how}");
            // the stored result of the run that completed (the same curve text)
            assert_eq!(
                store.run_curve(b.run_id).await.unwrap().as_deref(),
                Some("c"),
                "{how}"
            );
        }
    }
}
