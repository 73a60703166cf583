//! Scheduling: what a run's end triggers. Every way a run ends (a completion, a twin
//! answered from the cache, a failure for good, an expiry, a sweep answered at creation)
//! writes a row of `decisions` in the store, in the same transaction as the ending. One
//! task of the server ([`run`]) takes the rows in order and, for each, re-reads the sweep
//! and decides:
//!
//! - with `[replicates]`, whether the run's point needs more seeds (the analysis'
//!   `replicates::decide`), queueing them (a seed answered from the cache is decided again at
//!   once);
//! - with `[refine]`, once no run of the sweep is open and no other decision of it is left,
//!   whether its axis needs another value.
//!
//! A row is deleted once its decision is made, so a server killed in between decides it at
//! its next start, a request dropped by its client cannot cut a decision short, and a sweep
//! reads `finished` only when no run is open and no decision is left. A cancelled sweep's
//! rows are deleted with the cancel, and a decision re-reads the sweep's state before it
//! queues anything. Each decision takes the lock alone, so a big sweep's decisions
//! interleave with everyone else's. Errors are logged and the decision dropped: the run's
//! end stands whatever happens here.

use super::refit::SweepFits;
use super::{ApiError, ApiResult, AppState};
use crate::protocol::RunState;
use crate::store::StoreError;
use serde_json::Value;
use std::collections::BTreeMap;

/// Decisions read from the store per round.
const DECISION_BATCH: i64 = 64;

/// How long the scheduler sleeps when no one wakes it (a row written by another process,
/// or one whose wake-up was missed).
const IDLE_POLL: std::time::Duration = std::time::Duration::from_secs(1);

/// The scheduler: takes the store's decisions in order until the server stops.
pub async fn run(st: AppState) {
    loop {
        let batch = match st.store.next_decisions(DECISION_BATCH).await {
            Ok(b) => b,
            Err(e) => {
                tracing::warn!(error = %e, "scheduler: could not read the decisions");
                Vec::new()
            }
        };
        if batch.is_empty() {
            let _ = tokio::time::timeout(IDLE_POLL, st.wake.notified()).await;
            continue;
        }
        for (sweep_id, idx) in batch {
            {
                let _deciding = st.decide.lock().await;
                if let Err(e) = decide(&st, sweep_id, idx).await {
                    tracing::warn!(sweep = sweep_id, index = idx, error = %e, "could not decide");
                }
            }
            if let Err(e) = st.store.drop_decision(sweep_id, idx).await {
                tracing::warn!(sweep = sweep_id, index = idx, error = %e, "could not drop a decision");
            }
        }
    }
}

/// Tells the scheduler that decisions were written.
pub fn wake(st: &AppState) {
    st.wake.notify_one();
}

/// One decision: the point of run `idx` of sweep `sweep_id`, then the sweep's refinement.
async fn decide(st: &AppState, sweep_id: i64, idx: i64) -> ApiResult<()> {
    let row = st.store.get_sweep(sweep_id).await?;
    if row.state != "active" {
        return Ok(());
    }
    let sweep = crate::sweep::SweepSpec::from_json(&row.spec_json)
        .map_err(|e| ApiError::Internal(e.to_string()))?;
    if sweep.replicates.is_some() {
        let point = sweep.point_of(idx as usize);
        replicate_point(st, sweep_id, &sweep, point).await?;
    }
    // refinement only once every other decision of the sweep is made: an added value must
    // not depend on the order in which points were decided
    if st.store.other_decisions(sweep_id, idx).await? == 0 {
        refine(st, sweep_id, &sweep).await?;
    }
    Ok(())
}

/// The values a `[refine]` has added so far to sweep `sweep_id`'s axis.
pub(super) async fn added_values(st: &AppState, sweep_id: i64) -> ApiResult<Vec<f64>> {
    Ok(st
        .store
        .refined_values(sweep_id)
        .await?
        .into_iter()
        .map(|(v, _)| v)
        .collect())
}

/// Decides point `point` of sweep `sweep_id` and queues the seeds it asks for (the module's
/// docs say when).
async fn replicate_point(
    st: &AppState,
    sweep_id: i64,
    sweep: &crate::sweep::SweepSpec,
    point: usize,
) -> ApiResult<()> {
    use crate::analysis::replicates::{decide, Decision};
    let Some(rep) = sweep.replicates else {
        return Ok(());
    };
    let added = added_values(st, sweep_id).await?;
    let (lo, hi) = ((point * rep.max) as i64, ((point + 1) * rep.max) as i64);
    loop {
        let runs = st.store.runs_in_range(sweep_id, lo, hi).await?;
        let open = runs
            .iter()
            .filter(|(_, s, _)| matches!(s, RunState::Queued | RunState::Leased))
            .count();
        let mut fits = SweepFits::load(&st.store, sweep_id, sweep, lo, hi).await?;
        let mut values = Vec::new();
        for (idx, state, fit) in &runs {
            if *state == RunState::Done {
                if let Some(fit) = fits.take(*idx, fit.as_deref())? {
                    values.extend(rep.target.of(&fit));
                }
            }
        }
        let done = crate::analysis::stats::Summary::of(values);
        let next = runs.iter().map(|r| r.0 - lo + 1).max().unwrap_or(0) as usize;
        match decide(&done, open, next, &rep.rule()) {
            Decision::More(k) => {
                let more = (next..next + k)
                    .map(|i| sweep.replicate(point, i, &added))
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(ApiError::Invalid)?;
                let cached = st.store.add_runs(sweep_id, &more, sweep.recompute).await?;
                tracing::info!(
                    sweep = sweep_id,
                    point,
                    seeds = more.len(),
                    cached,
                    n = done.count,
                    "replicates: target not met, more seeds queued"
                );
                if cached < more.len() {
                    return Ok(());
                }
            }
            d => {
                tracing::info!(sweep = sweep_id, point, n = done.count, decision = ?d, "replicates");
                return Ok(());
            }
        }
    }
}

/// With `[refine]` and no run of the sweep open: the analysis' `refine::candidates` on the
/// finished runs, grouped into lines along the axis (every other parameter but the seed
/// fixed); the values it returns are stored with their runs (with `[replicates]`, their first
/// `min` seeds). Values whose runs all come from the cache are decided again at once.
async fn refine(st: &AppState, sweep_id: i64, sweep: &crate::sweep::SweepSpec) -> ApiResult<()> {
    use crate::analysis::refine::{candidates, Line};
    let Some(rule) = &sweep.refine else {
        return Ok(());
    };
    let grid_values = sweep.refine_values();
    loop {
        let counts = st.store.sweep_counts(sweep_id).await?;
        if counts.queued + counts.leased > 0 {
            return Ok(());
        }
        let added = added_values(st, sweep_id).await?;
        let have = grid_values.len() + added.len();
        if have >= rule.max_points {
            return Ok(());
        }
        // the lines: runs by their parameters but the axis and the seed
        let mut lines: BTreeMap<String, Line> = BTreeMap::new();
        let mut fits = SweepFits::load(&st.store, sweep_id, sweep, 0, i64::MAX).await?;
        for r in st.store.list_runs(sweep_id, Some("done")).await? {
            let mut params: BTreeMap<String, Value> =
                serde_json::from_str(&r.params_json).map_err(StoreError::from)?;
            let Some(x) = params.remove(&rule.axis).and_then(|v| v.as_f64()) else {
                continue;
            };
            params.remove(crate::analysis::table::SEED_FIELD);
            let fit = fits.take(r.idx, r.fit_json.as_deref())?;
            if let Some(e) = fit.and_then(|f| f.estimate(crate::analysis::Estimator::Deep)) {
                let key = serde_json::to_string(&params).map_err(StoreError::from)?;
                lines.entry(key).or_default().push((x, e.k));
            }
        }
        let lines: Vec<Line> = lines.into_values().collect();
        let values: Vec<f64> = grid_values.iter().chain(&added).copied().collect();
        // a break and a bend per line at most, every line its turn
        let room = (rule.max_points - have).min(2 * lines.len().max(1));
        let new = candidates(&values, &lines, room);
        if new.is_empty() {
            tracing::info!(
                sweep = sweep_id,
                values = have,
                "refine: nothing more to add"
            );
            return Ok(());
        }
        let all: Vec<f64> = added
            .iter()
            .copied()
            .chain(new.iter().map(|c| c.value))
            .collect();
        let mut runs = Vec::new();
        for point in sweep.added_points(added.len(), &all) {
            runs.extend(sweep.first_runs(point, &all).map_err(ApiError::Invalid)?);
        }
        let stored: Vec<(f64, crate::analysis::refine::Reason)> =
            new.iter().map(|c| (c.value, c.reason)).collect();
        let cached = st
            .store
            .add_refined(sweep_id, added.len(), &stored, &runs, sweep.recompute)
            .await?;
        tracing::info!(sweep = sweep_id, added = ?stored, runs = runs.len(), cached, "refine: values added");
        // a new point whose first seeds all came from the cache has no completion to come:
        // decide it now (one with seeds still open waits for them); then the loop's top
        // returns while anything is open, or refines again
        for point in sweep.added_points(added.len(), &all) {
            replicate_point(st, sweep_id, sweep, point).await?;
        }
    }
}
