//! Refinement along a sweep axis: where k(x) bends, and where the two branches of Eq. 10 meet.
//!
//! **The break.** Two straight lines of k against the axis x that meet at a break c (the
//! paper's Eq. 10 has its two branches of μ meet near 0.5),
//!
//! ```text
//!   k = β0 + β1 x + β2 (x − c)₊,
//! ```
//!
//! fitted by least squares over every run (replicates included, so that their scatter is the
//! error the interval is measured against). For fixed c the model is linear in β; the residual
//! sum of squares RSS(c) is profiled over c on a grid of [`SCAN`] values between the second and
//! the second-last distinct x (two values of x on each side), and ĉ minimises it. The 95%
//! interval of c is the profile-likelihood set
//!
//! ```text
//!   { c : RSS(c) ≤ RSS(ĉ) (1 + t(0.975, N − 4)² / (N − 4)) },
//! ```
//!
//! N runs, four parameters (β0, β1, β2, c). An end of the interval that reaches the scanned
//! range is open: the data do not bound it there. Needs 4 distinct x and N ≥ 5.
//!
//! **Where to refine.** On one line of the sweep (the other axes fixed), with the mean k of each
//! axis value, the bend at an inner value x_i is the change of slope |s_i − s_{i−1}| of the
//! piecewise-linear k between its neighbours, s_i the slope on [x_i, x_{i+1}]. It is measured on
//! k, not on K = lg k: Eq. 10 is linear in k on each branch, so k bends only where the branches
//! meet, and k is defined where K is not (a small bed's k can be ≤ 0). The interval
//! [x_i, x_{i+1}] scores its width times the sum of the bends at its two ends (an interval with
//! a kink inside bends at both; with two values, the interval scores its width), and the best
//! is split at its middle. The break ĉ of the line's fit is the other candidate. A candidate
//! closer than [`MIN_GAP`] of the axis range to a value the axis has is dropped. Candidates
//! are rounded to 5 significant digits of the axis range, so that tables show 0.35, not
//! 0.35000000000000003.
//!
//! Pure: the server hands it the finished runs and queues what it returns.

use super::stats::{not_above, t975};
use serde::{Deserialize, Serialize};

/// Break values tried between the second and the second-last distinct x.
pub const SCAN: usize = 2000;
/// Closest a new value may come to an existing one, as a share of the axis range.
pub const MIN_GAP: f64 = 0.02;

/// Two lines of k against x meeting at a break, with the break's 95% interval.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct BreakFit {
    /// The break ĉ (axis units).
    pub at: f64,
    /// The 95% interval of the break; `None` when the lines fit the runs exactly.
    pub lo: Option<f64>,
    pub hi: Option<f64>,
    /// The interval reaches the lower (upper) end of the scanned range: unbounded there.
    pub lo_open: bool,
    pub hi_open: bool,
    /// Slopes dk/dx below and above the break.
    pub slope_below: f64,
    pub slope_above: f64,
    /// k at the break.
    pub k_at: f64,
    /// Runs and distinct axis values fitted.
    pub n_runs: usize,
    pub n_values: usize,
}

/// Why a break could not be fitted.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum BreakError {
    #[error("needs 4 or more values of the axis (2 on each side of the break), has {0}")]
    TooFewValues(usize),
    #[error("needs 5 or more runs (4 parameters), has {0}")]
    TooFewRuns(usize),
    #[error("the two-line fit is singular at every break tried")]
    Degenerate,
}

/// The distinct values of x, sorted.
fn distinct(xs: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = xs.filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    v.dedup();
    v
}

/// The least squares of k = β0 + β1 x + β2 (x − c)₊ for fixed c: (RSS, β), or `None` when the
/// normal equations are singular.
fn hinge_at(points: &[(f64, f64)], c: f64) -> Option<(f64, [f64; 3])> {
    // normal equations A β = b on the columns [1, x, (x − c)₊], x centred for conditioning
    let mean = points.iter().map(|p| p.0).sum::<f64>() / points.len() as f64;
    let mut a = [[0.0f64; 3]; 3];
    let mut b = [0.0f64; 3];
    for &(x, k) in points {
        let row = [1.0, x - mean, (x - c).max(0.0)];
        for i in 0..3 {
            for j in 0..3 {
                a[i][j] += row[i] * row[j];
            }
            b[i] += row[i] * k;
        }
    }
    let beta = solve3(a, b)?;
    let rss = points
        .iter()
        .map(|&(x, k)| {
            let fit = beta[0] + beta[1] * (x - mean) + beta[2] * (x - c).max(0.0);
            (k - fit).powi(2)
        })
        .sum();
    // back to the uncentred intercept
    Some((rss, [beta[0] - beta[1] * mean, beta[1], beta[2]]))
}

/// Solves a 3 × 3 system by Gaussian elimination with partial pivoting.
fn solve3(mut a: [[f64; 3]; 3], mut b: [f64; 3]) -> Option<[f64; 3]> {
    let scale = a.iter().flatten().fold(0.0f64, |m, x| m.max(x.abs()));
    for col in 0..3 {
        let pivot = (col..3).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if not_above(a[pivot][col].abs(), 1e-12 * scale) {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in col + 1..3 {
            let f = a[row][col] / a[col][col];
            let pivot_row = a[col];
            for (x, p) in a[row][col..].iter_mut().zip(&pivot_row[col..]) {
                *x -= f * p;
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 3];
    for row in (0..3).rev() {
        let s: f64 = (row + 1..3).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

/// Fits the break of k against x over the runs `points` (x, k); see the module doc.
pub fn fit_break(points: &[(f64, f64)]) -> Result<BreakFit, BreakError> {
    let points: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .collect();
    let xs = distinct(points.iter().map(|p| p.0));
    if xs.len() < 4 {
        return Err(BreakError::TooFewValues(xs.len()));
    }
    let n = points.len();
    if n < 5 {
        return Err(BreakError::TooFewRuns(n));
    }
    let (from, to) = (xs[1], xs[xs.len() - 2]);
    // (scan index, c, RSS, β); the last c is `to` itself, not a rounding of it
    let profile: Vec<(usize, f64, f64, [f64; 3])> = (0..=SCAN)
        .filter_map(|i| {
            let c = if i == SCAN {
                to
            } else {
                from + (to - from) * i as f64 / SCAN as f64
            };
            hinge_at(&points, c).map(|(rss, beta)| (i, c, rss, beta))
        })
        .collect();
    let (_, at, rss_min, beta) = profile
        .iter()
        .min_by(|a, b| a.2.total_cmp(&b.2))
        .copied()
        .ok_or(BreakError::Degenerate)?;
    let df = n - 4;
    // the scan indices and values of the interval's ends
    let interval = t975(df).filter(|_| rss_min > 0.0).and_then(|t| {
        let limit = rss_min * (1.0 + t * t / df as f64);
        let mut inside = profile.iter().filter(|p| p.2 <= limit);
        let first = inside.next()?;
        let last = inside.next_back().unwrap_or(first);
        Some(((first.0, first.1), (last.0, last.1)))
    });
    Ok(BreakFit {
        at,
        lo: interval.map(|i| i.0 .1),
        hi: interval.map(|i| i.1 .1),
        lo_open: interval.is_some_and(|i| i.0 .0 == 0),
        hi_open: interval.is_some_and(|i| i.1 .0 == SCAN),
        slope_below: beta[1],
        slope_above: beta[1] + beta[2],
        k_at: beta[0] + beta[1] * at,
        n_runs: n,
        n_values: xs.len(),
    })
}

/// Why a value was added to the axis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Reason {
    /// Where the two lines of the break fit meet.
    Break,
    /// The middle of the interval where k bends most.
    Bend,
}

impl Reason {
    pub fn as_str(self) -> &'static str {
        match self {
            Reason::Break => "break",
            Reason::Bend => "bend",
        }
    }

    pub fn parse(s: &str) -> Option<Reason> {
        match s {
            "break" => Some(Reason::Break),
            "bend" => Some(Reason::Bend),
            _ => None,
        }
    }
}

/// A value to add to the axis.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Candidate {
    pub value: f64,
    pub reason: Reason,
}

/// One line of the sweep: the runs' (x, k) with k the second slope, all seeds.
pub type Line = Vec<(f64, f64)>;

/// x rounded to 5 significant digits of `range`.
fn round_to(x: f64, range: f64) -> f64 {
    if not_above(range, 0.0) {
        return x;
    }
    // divided by an exact power of ten, the result is the double nearest to the decimal
    let per_unit = 10f64.powi(4 - range.log10().floor() as i32);
    (x * per_unit).round() / per_unit
}

/// The middle of the interval of `line` where the mean k bends most (module doc), or `None`
/// with fewer than 2 axis values.
pub fn bend(line: &[(f64, f64)]) -> Option<f64> {
    bends(line).first().copied()
}

/// The middles of all intervals of `line`, the most bent first.
pub fn bends(line: &[(f64, f64)]) -> Vec<f64> {
    let xs = distinct(line.iter().map(|p| p.0));
    let means: Vec<(f64, f64)> = xs
        .iter()
        .map(|&x| {
            let ks: Vec<f64> = line.iter().filter(|p| p.0 == x).map(|p| p.1).collect();
            (x, ks.iter().sum::<f64>() / ks.len() as f64)
        })
        .filter(|m| m.1.is_finite())
        .collect();
    if means.len() < 2 {
        return Vec::new();
    }
    let slope: Vec<f64> = means
        .windows(2)
        .map(|w| (w[1].1 - w[0].1) / (w[1].0 - w[0].0))
        .collect();
    // bend at each value: 0 at the ends
    let bend_at = |i: usize| {
        if i == 0 || i == means.len() - 1 {
            0.0
        } else {
            (slope[i] - slope[i - 1]).abs()
        }
    };
    let score = |i: usize| {
        let width = means[i + 1].0 - means[i].0;
        if means.len() == 2 {
            width
        } else {
            width * (bend_at(i) + bend_at(i + 1))
        }
    };
    let mut order: Vec<usize> = (0..means.len() - 1).collect();
    // the highest score first; among equal scores the later interval, as `max_by` picks
    order.sort_by(|&a, &b| score(b).total_cmp(&score(a)).then(b.cmp(&a)));
    order
        .into_iter()
        .map(|i| 0.5 * (means[i].0 + means[i + 1].0))
        .collect()
}

/// Where a break fit says to look: ĉ, then (when ĉ is a value the axis has) the middle of its
/// interval, then the middles of the interval's halves below and above ĉ.
pub fn break_places(b: &BreakFit) -> Vec<f64> {
    let mut out = vec![b.at];
    if let (Some(lo), Some(hi)) = (b.lo, b.hi) {
        out.extend([0.5 * (lo + hi), 0.5 * (lo + b.at), 0.5 * (b.at + hi)]);
    }
    out
}

/// The values to add to an axis that has `values` (grid and added), given its lines' runs:
/// one for each line's break (when it can be fitted), then one for each line's bend, each the
/// first of its places ([`break_places`], [`bends`]) that is at least [`MIN_GAP`] of the range
/// from every value the axis has or is getting; at most `room` of them.
pub fn candidates(values: &[f64], lines: &[Line], room: usize) -> Vec<Candidate> {
    let known = distinct(values.iter().copied());
    let (Some(&lo), Some(&hi)) = (known.first(), known.last()) else {
        return Vec::new();
    };
    let range = hi - lo;
    let gap = MIN_GAP * range;
    let mut taken = known.clone();
    let mut out = Vec::new();
    // every line's break, then every line's bend
    let breaks = lines.iter().map(|line| {
        let places = fit_break(line).map_or_else(|_| Vec::new(), |b| break_places(&b));
        (places, Reason::Break)
    });
    let places = breaks.chain(lines.iter().map(|line| (bends(line), Reason::Bend)));
    for (xs, reason) in places {
        let free = xs
            .into_iter()
            .map(|x| round_to(x, range))
            .find(|v| taken.iter().all(|t| (t - v).abs() >= gap));
        if let Some(value) = free.filter(|_| out.len() < room) {
            taken.push(value);
            out.push(Candidate { value, reason });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::analysis::table::paper_k;
    use crate::rng::SplitMix64;

    /// Runs of the paper's Eq. 10 (branches meeting at μ = 0.5026) at `mus`, `seeds` each, with
    /// a relative scatter `sigma` in k.
    fn eq10_runs(mus: &[f64], seeds: usize, sigma: f64) -> Vec<(f64, f64)> {
        let mut rng = SplitMix64::new(7);
        mus.iter()
            .flat_map(|&mu| (0..seeds).map(move |_| mu))
            .map(|mu| (mu, paper_k(mu) * (1.0 + sigma * rng.normal())))
            .collect()
    }

    #[test]
    fn the_break_of_eq10_is_found_within_its_interval() {
        let mus = [0.1, 0.2, 0.3, 0.4, 0.6, 0.7, 0.8, 0.9];
        // exact: the branches of Eq. 10 meet at 19 / 37.8 = 0.50265
        let exact = fit_break(&eq10_runs(&mus, 1, 0.0)).unwrap();
        assert!((exact.at - 19.0 / 37.8).abs() < 1e-3, "{exact:?}");
        assert!((exact.slope_below - 41.0).abs() < 0.1, "{exact:?}");
        assert!((exact.slope_above - 3.2).abs() < 0.1, "{exact:?}");
        // with 10% scatter and 3 seeds: an interval around it, bounded on both sides
        let noisy = fit_break(&eq10_runs(&mus, 3, 0.10)).unwrap();
        let (lo, hi) = (noisy.lo.unwrap(), noisy.hi.unwrap());
        assert!(lo <= 0.5027 && 0.5027 <= hi, "{noisy:?}");
        // 10% scatter at 3 seeds bounds it to about ±0.2 (0.33–0.75 here), inside the
        // scanned 0.2–0.8
        assert!(
            hi - lo < 0.5,
            "a 10% scatter still places the break: {noisy:?}"
        );
        assert!(!noisy.lo_open && !noisy.hi_open, "{noisy:?}");
        // more scatter, a wider interval
        let loud = fit_break(&eq10_runs(&mus, 3, 0.30)).unwrap();
        assert!(
            loud.hi.unwrap() - loud.lo.unwrap() > hi - lo,
            "{loud:?} vs {noisy:?}"
        );
    }

    #[test]
    fn a_straight_line_has_an_open_interval_and_too_few_values_are_refused() {
        // k = 10 + 5 μ with scatter: any break fits about as well, the interval is open
        let mut rng = SplitMix64::new(3);
        let line: Vec<(f64, f64)> = [0.1, 0.3, 0.5, 0.7, 0.9]
            .iter()
            .flat_map(|&mu| (0..3).map(move |_| mu))
            .map(|mu| (mu, 10.0 + 5.0 * mu + (rng.next_f64() - 0.5)))
            .collect();
        let b = fit_break(&line).unwrap();
        assert!(b.lo_open || b.hi_open, "{b:?}");
        assert_eq!(
            fit_break(&[(0.1, 1.0), (0.2, 2.0), (0.3, 3.0), (0.3, 3.1), (0.1, 1.1)]),
            Err(BreakError::TooFewValues(3))
        );
        assert_eq!(
            fit_break(&[(0.1, 1.0), (0.2, 2.0), (0.3, 3.0), (0.4, 3.1)]),
            Err(BreakError::TooFewRuns(4))
        );
    }

    #[test]
    fn the_bend_is_split_where_k_kinks_and_candidates_keep_their_distance() {
        // the kink of Eq. 10 lies in [0.4, 0.6]: the bend splits next to it
        let line = eq10_runs(&[0.1, 0.2, 0.4, 0.6, 0.8], 1, 0.0);
        let x = bend(&line).unwrap();
        assert!(
            (x - 0.5).abs() < 1e-12 || (x - 0.3).abs() < 1e-12,
            "split next to the kink, got {x}"
        );
        // two values: the middle
        assert_eq!(bend(&eq10_runs(&[0.2, 0.8], 2, 0.0)), Some(0.5));
        // the break and the bend of one line, rounded, each away from the known values
        let values = [0.1, 0.2, 0.4, 0.6, 0.8];
        let c = candidates(&values, std::slice::from_ref(&line), 2);
        assert_eq!(c[0].reason, Reason::Break);
        assert!((c[0].value - 0.5027).abs() < 1e-3, "{c:?}");
        assert_eq!(
            c[0].value,
            (c[0].value * 1e5).round() / 1e5,
            "5 digits of 0.7: {c:?}"
        );
        // a bend closer than 2% of the range (0.014) to the break's gives way to the next
        // most bent interval
        assert_eq!(c.len(), 2, "{c:?}");
        assert_eq!(c[1].reason, Reason::Bend);
        assert!((c[1].value - c[0].value).abs() >= 0.014, "{c:?}");
        assert!(c
            .iter()
            .all(|a| values.iter().all(|v| (a.value - v).abs() >= 0.014)));
        // three values: no break to fit, the bend alone, in an interval next to the kink
        let three = eq10_runs(&[0.1, 0.5, 0.9], 1, 0.0);
        let c = candidates(&[0.1, 0.5, 0.9], &[three], 2);
        assert_eq!(c.len(), 1, "{c:?}");
        assert_eq!(c[0].reason, Reason::Bend);
        assert!(c[0].value == 0.3 || c[0].value == 0.7, "rounded: {c:?}");
        assert_eq!(
            candidates(&values, std::slice::from_ref(&line), 1).len(),
            1,
            "room for one"
        );
        // a break on a value the axis has: the middle of its interval instead
        let on_value = BreakFit {
            at: 0.4,
            lo: Some(0.3),
            hi: Some(0.6),
            ..fit_break(&line).unwrap()
        };
        let places = break_places(&on_value);
        let want = [0.4, 0.45, 0.35, 0.5];
        assert!(
            places.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-12),
            "{places:?}"
        );
        assert!(candidates(&values, &[], 2).is_empty());
        // two lines (say two densities): each line's break before any line's bend
        let other: Line = line
            .iter()
            .map(|&(x, k)| (x, 2.0 * k + 30.0 * x * x))
            .collect();
        let c = candidates(&values, &[line.clone(), other], 2);
        assert_eq!(c.len(), 2, "{c:?}");
        assert!(c.iter().all(|a| a.reason == Reason::Break), "{c:?}");
    }
}
