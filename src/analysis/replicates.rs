//! Replicates to a target error bar: when has a grid point enough seeds?
//!
//! A point's n finished replicates give a mean x̄, a sample standard deviation s and the
//! Student-t 95% interval of the mean,
//!
//! ```text
//!   x̄ ± h,   h = t(0.975, n − 1) · s / √n,
//! ```
//!
//! and the target is met when n ≥ min and h ≤ rel_ci · |x̄|. Otherwise, while fewer than `max`
//! seeds have been queued, more are queued ([`Step`]):
//!
//! - `one` (the default): one more seed, and the point is decided again when it is done. The
//!   point ends with the least n ≥ min whose first n seeds meet the target (or `max`): the
//!   fewest runs, and the same seeds whatever order the runs finish in.
//! - `planned`: as many as the present s and x̄ say are needed, the least n* with
//!
//!   ```text
//!     t(0.975, n* − 1) · s / √n* ≤ rel_ci · |x̄|,   i.e.  n* ≥ (t(0.975, n* − 1) s / (rel_ci |x̄|))²,
//!   ```
//!
//!   at least one more and at most up to `max`, all at once: more runs in flight (a cluster
//!   with more workers than points stays busy), at the price of the seeds the plan
//!   overestimates. The t is that of the n* being planned, not of the present n: with 3
//!   seeds t(0.975, 2) = 4.30 against 2.26 at 10, and the present t would ask for
//!   (4.30 / 2.26)² ≈ 3.6 times the seeds.
//!
//! A point short of `min` finished seeds (a seed failed for good) is brought back to `min`.
//! Nothing is decided while a replicate of the point is still queued or running, so either
//! way the decisions do not depend on the order in which runs finish. Pure: the server feeds
//! it the point's finished values and counts, and queues what it says.

use super::stats::{t975, Summary};
use serde::{Deserialize, Serialize};

/// What to do with one grid point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Decision {
    /// Replicates are still queued or running: decide when they are done.
    Wait,
    /// The target is met with this many finished replicates.
    Met,
    /// Queue this many more seeds.
    More(usize),
    /// `max` seeds were queued and the target is still not met.
    Exhausted,
}

/// How many seeds a point that misses its target is given at a time.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Step {
    /// One more, decided again when it is done: the fewest runs.
    #[default]
    One,
    /// As many as the present scatter says are needed ([`seeds_needed`]), at once.
    Planned,
}

/// The rule of a sweep's `[replicates]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rule {
    /// Wanted 95% CI half-width of the mean, relative to |mean|.
    pub rel_ci: f64,
    /// Seeds queued at first, and the fewest with which the target can be met.
    pub min: usize,
    /// Most seeds a point may have.
    pub max: usize,
    /// Seeds queued at a time once the first `min` are done.
    pub step: Step,
}

/// Whether the summary meets the rule's precision (n ≥ min, h ≤ rel_ci |mean|).
pub fn target_met(s: &Summary, rule: &Rule) -> bool {
    match (s.mean, s.ci95) {
        (Some(mean), Some(h)) => s.count >= rule.min && h <= rule.rel_ci * mean.abs(),
        _ => false,
    }
}

/// What to do with a point whose finished replicates are summarised by `done`, with `open`
/// replicates queued or running and `queued_total` seeds queued so far (finished, failed and
/// open alike).
pub fn decide(done: &Summary, open: usize, queued_total: usize, rule: &Rule) -> Decision {
    if open > 0 {
        return Decision::Wait;
    }
    if target_met(done, rule) {
        return Decision::Met;
    }
    if queued_total >= rule.max {
        return Decision::Exhausted;
    }
    let room = rule.max - queued_total;
    if done.count < rule.min {
        // back to min (a seed failed for good), whatever the step
        return Decision::More((rule.min - done.count).clamp(1, room));
    }
    let wanted = match rule.step {
        Step::One => done.count + 1,
        // what the present scatter says n must be (the clamp below keeps it within max);
        // one more when it cannot say
        Step::Planned => seeds_wanted(done, rule).unwrap_or(done.count + 1),
    };
    Decision::More(wanted.saturating_sub(done.count).clamp(1, room))
}

/// Most seeds [`seeds_wanted`] reports: a scatter that asks for more reads as this many.
pub const SEEDS_WANTED_CAP: usize = 1000;

/// The seeds the present scatter of `s` says the rule's target needs, at least `min`
/// ([`seeds_needed`] up to [`SEEDS_WANTED_CAP`], not capped at `max`); `None` without a
/// scatter (fewer than two values) or with a zero mean.
pub fn seeds_wanted(s: &Summary, rule: &Rule) -> Option<usize> {
    match (s.mean, s.std) {
        (Some(mean), Some(sd)) if mean != 0.0 => {
            Some(seeds_needed(sd / (rule.rel_ci * mean.abs()), SEEDS_WANTED_CAP).max(rule.min))
        }
        _ => None,
    }
}

/// The least n ≥ 2 with t(0.975, n − 1) · ratio / √n ≤ 1, where ratio = s / (rel_ci |x̄|):
/// the seeds whose 95% half-width the present scatter puts within the target. `max` when
/// no n up to `max` does (or ratio is not finite).
pub fn seeds_needed(ratio: f64, max: usize) -> usize {
    if !ratio.is_finite() {
        return max;
    }
    (2..=max.max(2))
        .find(|&n| t975(n - 1).is_some_and(|t| t * ratio <= (n as f64).sqrt()))
        .unwrap_or(max)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(xs: &[f64]) -> Summary {
        Summary::of(xs.iter().copied())
    }

    const RULE: Rule = Rule {
        rel_ci: 0.05,
        min: 3,
        max: 12,
        step: Step::One,
    };

    const PLANNED: Rule = Rule {
        step: Step::Planned,
        ..RULE
    };

    #[test]
    fn a_tight_point_is_met_at_min_and_a_loose_one_gets_one_more_seed_at_a_time() {
        // three replicates within 1%: h = 4.303 · 0.1 / √3 = 0.248 < 0.05 · 10
        let tight = summary(&[9.9, 10.0, 10.1]);
        assert_eq!(decide(&tight, 0, 3, &RULE), Decision::Met);
        assert_eq!(decide(&tight, 0, 3, &PLANNED), Decision::Met);
        // 17% scatter: not met, one more seed, and again at each n until max
        let loose = summary(&[8.3, 10.0, 11.7]);
        assert_eq!(decide(&loose, 0, 3, &RULE), Decision::More(1));
        let mut xs = vec![8.3, 10.0, 11.7];
        for queued in 4..12 {
            xs.push(if queued % 2 == 0 { 8.3 } else { 11.7 });
            assert_eq!(
                decide(&summary(&xs), 0, queued, &RULE),
                Decision::More(1),
                "{queued} queued"
            );
        }
        xs.push(10.0);
        assert_eq!(decide(&summary(&xs), 0, 12, &RULE), Decision::Exhausted);
        // met as soon as the first n meet it: 12 values within ±0.5 of 10 (h ≈ 2.6%)
        let settled: Vec<f64> = (0..12).map(|i| 9.5 + (i % 3) as f64 * 0.5).collect();
        let first_met = (3..=12)
            .find(|&n| decide(&summary(&settled[..n]), 0, n, &RULE) == Decision::Met)
            .expect("met by 12");
        assert!(
            !target_met(&summary(&settled[..first_met - 1]), &RULE),
            "met at {first_met} but already before"
        );
        // nothing is decided while replicates run
        assert_eq!(decide(&loose, 2, 5, &RULE), Decision::Wait);
        assert_eq!(decide(&loose, 0, 12, &RULE), Decision::Exhausted);
    }

    #[test]
    fn a_planned_step_queues_what_the_scatter_asks_for_at_once() {
        // 17% scatter (s = 1.7 at mean 10): n* ≥ (t(n* − 1) · 1.7 / 0.5)², more than 12
        let loose = summary(&[8.3, 10.0, 11.7]);
        assert_eq!(
            decide(&loose, 0, 3, &PLANNED),
            Decision::More(9),
            "capped at max − queued: 12 − 3"
        );
        // 5.8% scatter (s = 0.58 at mean 10): t(7) · 1.16 / √8 = 0.970 ≤ 1 at n* = 8, where
        // t(6) · 1.16 / √7 = 1.073 at 7; the present t(2) would have asked for
        // (4.303 · 1.16)² = 25, capped at 12
        let middling = summary(&[9.42, 10.0, 10.58]);
        assert_eq!(decide(&middling, 0, 3, &PLANNED), Decision::More(5));
        assert_eq!(decide(&middling, 0, 3, &RULE), Decision::More(1));
        // a plan that fell short is planned again from the scatter of all its seeds:
        // s = 0.741 at 8 seeds (h 6.2%) asks for 11
        let short = summary(&[9.2, 10.0, 10.8, 9.2, 10.0, 10.8, 9.2, 10.8]);
        assert!(!target_met(&short, &PLANNED));
        assert_eq!(decide(&short, 0, 8, &PLANNED), Decision::More(3));
    }

    #[test]
    fn seeds_needed_is_the_least_n_whose_interval_meets_the_target() {
        for ratio in [0.3, 0.5, 0.9, 1.16, 2.0, 3.4] {
            let n = seeds_needed(ratio, 100);
            let h = |n: usize| t975(n - 1).unwrap() * ratio / (n as f64).sqrt();
            assert!(h(n) <= 1.0, "ratio {ratio}: n {n}, h {}", h(n));
            assert!(
                n == 2 || h(n - 1) > 1.0,
                "ratio {ratio}: {} meets it too",
                n - 1
            );
        }
        assert_eq!(seeds_needed(1.16, 100), 8);
        assert_eq!(seeds_needed(50.0, 12), 12, "none up to max: max");
        assert_eq!(seeds_needed(f64::NAN, 12), 12);
        // what a table row reports: not capped at max, at least min, none without scatter
        let loose = summary(&[8.3, 10.0, 11.7]);
        assert_eq!(seeds_wanted(&loose, &RULE), Some(seeds_needed(3.4, 1000)));
        assert!(seeds_wanted(&loose, &RULE).unwrap() > RULE.max);
        let tight = summary(&[9.9, 10.0, 10.1]);
        assert_eq!(seeds_wanted(&tight, &RULE), Some(RULE.min));
        assert_eq!(seeds_wanted(&summary(&[10.0]), &RULE), None);
    }

    #[test]
    fn fewer_than_min_or_no_scatter_estimate_still_asks() {
        for rule in [RULE, PLANNED] {
            // a failed seed left two finished: back to min
            let two = summary(&[10.0, 10.01]);
            assert_eq!(decide(&two, 0, 3, &rule), Decision::More(1));
            // all three failed: min again, within max
            let none = summary(&[]);
            assert_eq!(decide(&none, 0, 3, &rule), Decision::More(3));
            assert_eq!(decide(&none, 0, 11, &rule), Decision::More(1));
            let zero_mean = summary(&[-1.0, 0.0, 1.0]);
            assert_eq!(decide(&zero_mean, 0, 3, &rule), Decision::More(1));
        }
    }
}
