//! Claim latency against the queue length, and the cost of one big submit, on a real SQLite
//! file through the store (`cargo bench --bench claims`). Issue: a claim must cost the same
//! at 100 and at 50,000 queued runs (it once sorted every claimable row under the write
//! lock), and a 10,000-run sweep must be stored in under a second. Claims name the solver
//! versions as a worker's do; a worker of another version finds nothing to claim, and what
//! that costs at 50,000 queued runs (a scan of the queue) is measured too.

use demsweep::dem::solver_versions;
use demsweep::store::Store;
use demsweep::sweep::SweepSpec;
use std::time::Instant;

fn sweep(runs: usize) -> SweepSpec {
    let seeds: Vec<String> = (1..=runs).map(|s| s.to_string()).collect();
    SweepSpec::from_toml(&format!(
        "name = \"q\"\n[base.bed]\nwidth = 0.026\nlength = 0.026\nheight = 0.022\n\
         [base.intruder]\nradius = 0.0045\nheight = 0.008\nvelocity = 0.05\n\
         [grid]\n\"bed.seed\" = [{}]\n",
        seeds.join(", ")
    ))
    .expect("sweep")
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

/// Claim latency p50 and p99 (ms) with `queued` runs queued, by a worker of this build's
/// solver versions or, with `other_build`, of a version no run is queued for.
async fn claims_at(queued: usize, other_build: bool) -> (f64, f64) {
    let dir = tempfile::tempdir().expect("temp dir");
    let store = Store::open(&dir.path().join("claims.db"))
        .await
        .expect("store");
    let spec = sweep(queued);
    let runs = spec.expand(queued).expect("expand");
    store.create_sweep(&spec, &runs).await.expect("create");
    let worker = store.touch_worker("bench", 1, 1).await.expect("worker");
    let versions: Vec<String> = if other_build {
        vec!["demsweep-dem-0".into()]
    } else {
        solver_versions()
    };
    let mut ms = Vec::new();
    for _ in 0..(queued / 2).min(200) {
        let t0 = Instant::now();
        let claim = store
            .claim(worker, Some(&versions), 60_000, 3)
            .await
            .expect("claim");
        ms.push(t0.elapsed().as_secs_f64() * 1e3);
        assert_eq!(claim.claim.is_some(), !other_build);
    }
    ms.sort_by(f64::total_cmp);
    store.close().await;
    (percentile(&ms, 0.5), percentile(&ms, 0.99))
}

async fn submit(runs: usize) -> (f64, f64) {
    let dir = tempfile::tempdir().expect("temp dir");
    let store = Store::open(&dir.path().join("submit.db"))
        .await
        .expect("store");
    let spec = sweep(runs);
    let t0 = Instant::now();
    let expanded = spec.expand(runs).expect("expand");
    let expand_s = t0.elapsed().as_secs_f64();
    store.create_sweep(&spec, &expanded).await.expect("create");
    let total_s = t0.elapsed().as_secs_f64();
    store.close().await;
    (expand_s, total_s)
}

fn main() {
    let rt = tokio::runtime::Runtime::new().expect("runtime");
    rt.block_on(async {
        let small = claims_at(100, false).await;
        let big = claims_at(50_000, false).await;
        let other = claims_at(50_000, true).await;
        println!(
            "claim latency, 100 queued:    p50 {:.3} ms, p99 {:.3} ms",
            small.0, small.1
        );
        println!(
            "claim latency, 50,000 queued: p50 {:.3} ms, p99 {:.3} ms",
            big.0, big.1
        );
        println!("p50 ratio 50,000 / 100: {:.2}", big.0 / small.0);
        println!(
            "claim of another build's worker (nothing to claim), 50,000 queued: \
             p50 {:.3} ms, p99 {:.3} ms",
            other.0, other.1
        );
        let (expand_s, total_s) = submit(10_000).await;
        println!(
            "submit of 10,000 runs: {total_s:.3} s ({expand_s:.3} s expanding and validating)"
        );
    });
}
