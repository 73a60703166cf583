//! The service's fits: one function fits a stored or uploaded curve with the defaults every
//! table reads, and at start the server refits every stored result whose fit was made by
//! older estimators ([`crate::analysis::FIT_VERSION`]), so that a served table never mixes
//! estimators; a sweep with a `[fit]` window reads its runs refitted in that window
//! ([`SweepFits`]). CPU work: all run on blocking threads, never on the async runtime's.

use super::{ApiError, ApiResult, ServeError};
use crate::analysis::CurveFit;
use crate::analysis::{fit_curve, FitOptions, FitOutcome, Normalisation, FIT_VERSION};
use crate::curve::Curve;
use crate::runner::RunRecord;
use crate::spec::RunSpec;
use crate::store::{Store, StoreError};
use crate::sweep::SweepSpec;
use std::collections::BTreeMap;

/// Results refitted per batch (one blocking task and one read of the store a batch).
const REFIT_BATCH: i64 = 64;

/// The default fit of a curve of a run of `spec` on a bed of solid fraction `phi`.
pub fn fit_run(spec: &RunSpec, curve: &Curve, phi: f64) -> FitOutcome {
    Normalisation::from_spec(spec, Some(phi))
        .and_then(|norm| fit_curve(curve, &norm, &FitOptions::default()))
        .into()
}

/// The fits a sweep's tables and decisions read: each run's stored fit, or with the
/// sweep's `[fit]` window its curve refitted in that window (read once, on a blocking
/// thread, only for a windowed sweep).
pub struct SweepFits(Option<BTreeMap<i64, Option<CurveFit>>>);

impl SweepFits {
    /// The refits of sweep `sweep_id`'s done runs with index in [lo, hi), when it has a
    /// window; nothing is read otherwise.
    pub async fn load(
        store: &Store,
        sweep_id: i64,
        sweep: &SweepSpec,
        lo: i64,
        hi: i64,
    ) -> ApiResult<Self> {
        let Some(window) = sweep.fit else {
            return Ok(SweepFits(None));
        };
        let rows = store.done_results(sweep_id, lo, hi).await?;
        let options = FitOptions {
            x_min: window.x_min,
            x_max: window.x_max,
            ..FitOptions::default()
        };
        let fits = tokio::task::spawn_blocking(move || {
            rows.into_iter()
                .map(|r| {
                    let fit =
                        fit_stored_with(&r.spec_json, &r.metrics_json, &r.curve_csv, &options);
                    (r.idx, fit.into_fit())
                })
                .collect()
        })
        .await
        .map_err(|e| ApiError::Internal(e.to_string()))?;
        Ok(SweepFits(Some(fits)))
    }

    /// The fit of run `idx`, whose stored fit is `stored`: `None` for a run without a result
    /// or whose curve could not be fitted; a stored text that is no fit at all is a corrupt
    /// store, never dropped.
    pub fn take(&mut self, idx: i64, stored: Option<&str>) -> ApiResult<Option<CurveFit>> {
        if let Some(refits) = &mut self.0 {
            return Ok(refits.remove(&idx).flatten());
        }
        let outcome = stored
            .map(serde_json::from_str::<FitOutcome>)
            .transpose()
            .map_err(StoreError::from)?;
        Ok(outcome.and_then(FitOutcome::into_fit))
    }
}

/// The fit of one stored result from its stored texts; an unreadable text is a failed fit
/// that says which.
fn fit_stored(spec_json: &str, metrics_json: &str, curve_csv: &str) -> FitOutcome {
    fit_stored_with(spec_json, metrics_json, curve_csv, &FitOptions::default())
}

/// [`fit_stored`] with other options (a sweep's `[fit]` window).
fn fit_stored_with(
    spec_json: &str,
    metrics_json: &str,
    curve_csv: &str,
    options: &FitOptions,
) -> FitOutcome {
    let parsed = RunSpec::from_json(spec_json)
        .map_err(|e| format!("stored spec: {e}"))
        .and_then(|spec| {
            let record: RunRecord =
                serde_json::from_str(metrics_json).map_err(|e| format!("stored run.json: {e}"))?;
            let curve = Curve::from_csv(curve_csv).map_err(|e| format!("stored curve: {e}"))?;
            Ok((spec, record, curve))
        });
    match parsed {
        Ok((spec, record, curve)) => {
            Normalisation::from_spec(&spec, Some(record.metrics.solid_fraction))
                .and_then(|norm| fit_curve(&curve, &norm, options))
                .into()
        }
        Err(error) => FitOutcome::Error { error },
    }
}

/// Refits every stored result of older estimators; returns how many were refitted.
pub async fn refit_stale(store: &Store) -> Result<usize, ServeError> {
    let (mut after, mut done) = (0, 0);
    loop {
        let batch = store.stale_fits(FIT_VERSION, after, REFIT_BATCH).await?;
        let Some(last) = batch.last().map(|b| b.0) else {
            return Ok(done);
        };
        after = last;
        let fits = tokio::task::spawn_blocking(move || {
            batch
                .into_iter()
                .map(|(id, spec, metrics, curve)| {
                    let fit = fit_stored(&spec, &metrics, &curve);
                    (id, serde_json::to_string(&fit))
                })
                .collect::<Vec<_>>()
        })
        .await
        .map_err(std::io::Error::other)?;
        for (id, json) in fits {
            store.set_fit(id, &json.map_err(StoreError::from)?).await?;
            done += 1;
        }
    }
}
