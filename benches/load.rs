//! The service under load (`cargo bench --bench load [-- SECONDS CLIENTS]`, default 60 s and
//! 32 clients): a real `demsweep serve` on a fresh SQLite file and a loopback port, and as
//! many concurrent clients through the crate's own typed client, in three roles:
//!
//! - submitters (1 in 4): submit a 5-run sweep, then read its status;
//! - readers (1 in 4): the sweep list, one sweep, a page of its runs;
//! - workers (1 in 2): claim, two heartbeats, complete.
//!
//! Completions carry a real curve and `run.json` (one tiny run, simulated once before the
//! clock starts; its spec hash is set to each leased run's), so that the server fits every
//! one as it would a worker's. Printed: requests/s by kind, p50/p99 latency, errors, and the
//! server's peak resident memory. The figures go in docs/performance.md.

use demsweep::client::ApiClient;
use demsweep::protocol::{ClaimRequest, CompleteRequest, Progress};
use demsweep::runner::RunRecord;
use demsweep::spec::RunSpec;
use demsweep::sweep::SweepSpec;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_demsweep");

const BASE: &str = "[base.bed]\nwidth = 0.026\nlength = 0.026\nheight = 0.022\n\
                    [base.intruder]\nradius = 0.0045\nheight = 0.008\nvelocity = 0.05\n";

struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn cli(args: &[&str]) -> String {
    let o = Command::new(BIN)
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .expect("demsweep");
    assert!(
        o.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout)
        .expect("utf-8")
        .trim()
        .to_string()
}

fn peak_rss_mb(pid: u32) -> f64 {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("VmHWM:"))
                .and_then(|v| v.split_whitespace().next())
                .and_then(|v| v.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

#[derive(Default)]
struct Tally {
    /// (kind, latency s, ok)
    calls: Vec<(&'static str, f64, bool)>,
    errors: Vec<String>,
}

async fn timed<T, E: std::fmt::Display>(
    tally: &Mutex<Tally>,
    kind: &'static str,
    f: impl std::future::Future<Output = Result<T, E>>,
) -> Option<T> {
    let t0 = Instant::now();
    let r = f.await;
    let dt = t0.elapsed().as_secs_f64();
    let mut t = tally.lock().expect("tally");
    t.calls.push((kind, dt, r.is_ok()));
    match r {
        Ok(v) => Some(v),
        Err(e) => {
            if t.errors.len() < 20 {
                t.errors.push(format!("{kind}: {e}"));
            }
            None
        }
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let secs: u64 = args.first().and_then(|a| a.parse().ok()).unwrap_or(60);
    let clients: usize = args.get(1).and_then(|a| a.parse().ok()).unwrap_or(32);

    let dir = tempfile::tempdir().expect("temp dir");
    let db = dir.path().join("load.db");
    let dbs = db.to_str().expect("path");
    let submit_token = cli(&["token", "create", "--db", dbs, "--role", "submit"]);
    let work_token = cli(&["token", "create", "--db", dbs, "--role", "work"]);

    // one real result to deliver, simulated before the clock starts
    let spec_file = dir.path().join("one.toml");
    std::fs::write(
        &spec_file,
        BASE.replace("[base.bed]", "[bed]")
            .replace("[base.intruder]", "[intruder]"),
    )
    .expect("spec");
    let out = dir.path().join("one");
    eprintln!("simulating the one result the workers will deliver...");
    cli(&[
        "run",
        "--spec",
        spec_file.to_str().expect("path"),
        "--out",
        out.to_str().expect("path"),
        "--quiet",
        "--bed-cache",
        dir.path().join("beds").to_str().expect("path"),
    ]);
    let curve_csv = std::fs::read_to_string(out.join("curve.csv")).expect("curve.csv");
    let record: RunRecord =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).expect("run.json"))
            .expect("run.json");

    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("port")
        .port();
    let server = Server(
        Command::new(BIN)
            .args([
                "serve",
                "--db",
                dbs,
                "--listen",
                &format!("127.0.0.1:{port}"),
            ])
            .env("RUST_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("serve"),
    );
    let pid = server.0.id();
    let url = format!("http://127.0.0.1:{port}");
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let tally = Arc::new(Mutex::new(Tally::default()));
    let (done_runs, elapsed) = rt.block_on(async {
        let submitter = ApiClient::new(&url, Some(submit_token.clone())).expect("client");
        for _ in 0..200 {
            if submitter.health().await.is_ok() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        // a queue for the workers: 5,000 runs
        let seeds: Vec<String> = (1..=5000).map(|s| s.to_string()).collect();
        let queue = SweepSpec::from_toml(&format!(
            "name = \"queue\"\n{BASE}[grid]\n\"bed.seed\" = [{}]\n",
            seeds.join(", ")
        ))
        .expect("sweep");
        let queue_id = submitter.create_sweep(&queue).await.expect("queue").id;
        let end = Instant::now() + Duration::from_secs(secs);
        let t0 = Instant::now();
        let mut tasks = Vec::new();
        for c in 0..clients {
            let tally = tally.clone();
            let url = url.clone();
            let (submit_token, work_token) = (submit_token.clone(), work_token.clone());
            let (curve_csv, record) = (curve_csv.clone(), record.clone());
            tasks.push(tokio::spawn(async move {
                let role = c % 4;
                let token = if role >= 2 { work_token } else { submit_token };
                let api = ApiClient::new(&url, Some(token)).expect("client");
                let mut n = 0u64;
                while Instant::now() < end {
                    n += 1;
                    match role {
                        0 => {
                            let spec = SweepSpec::from_toml(&format!(
                                "name = \"s{c}-{n}\"\n{BASE}[grid]\n\"bed.seed\" = [{}]\n",
                                (0..5)
                                    .map(|k| (100_000 + c as u64 * 10_000 + n * 5 + k).to_string())
                                    .collect::<Vec<_>>()
                                    .join(", ")
                            ))
                            .expect("sweep");
                            if let Some(s) = timed(&tally, "submit", api.create_sweep(&spec)).await
                            {
                                timed(&tally, "status", api.sweep(s.id)).await;
                            }
                        }
                        1 => {
                            timed(
                                &tally,
                                "list",
                                api.get::<serde_json::Value>("/api/v1/sweeps?limit=20"),
                            )
                            .await;
                            timed(&tally, "status", api.sweep(queue_id)).await;
                            timed(
                                &tally,
                                "runs",
                                api.runs(queue_id, None, 50, (n as i64 * 50) % 5000),
                            )
                            .await;
                        }
                        _ => {
                            let req = ClaimRequest {
                                worker: format!("load-{c}"),
                                slots: 1,
                                threads: 1,
                                // as a worker claims: the version filter is on the path
                                solver_versions: Some(demsweep::dem::solver_versions()),
                            };
                            let Some(Some(lease)) = timed(&tally, "claim", api.claim(&req)).await
                            else {
                                continue;
                            };
                            for k in 0..2 {
                                let p = Progress {
                                    steps_done: Some(k),
                                    steps_total: Some(2),
                                    ..Progress::default()
                                };
                                timed(&tally, "heartbeat", api.heartbeat(&lease.lease, &p)).await;
                            }
                            let Ok(spec) = RunSpec::from_raw(lease.spec.clone()) else {
                                continue;
                            };
                            let mut record = record.clone();
                            record.metrics.spec_hash = spec.hash();
                            let body = CompleteRequest {
                                curve_csv: curve_csv.clone(),
                                record,
                            };
                            timed(&tally, "complete", api.complete(&lease.lease, &body)).await;
                        }
                    }
                }
            }));
        }
        for t in tasks {
            t.await.expect("client task");
        }
        let elapsed = t0.elapsed().as_secs_f64();
        let done = submitter
            .sweep(queue_id)
            .await
            .map(|s| s.counts.done)
            .unwrap_or(-1);
        (done, elapsed)
    });
    let rss = peak_rss_mb(pid);
    drop(server);
    let t = tally.lock().expect("tally");
    println!(
        "load: {clients} clients for {elapsed:.1} s against a fresh server (SQLite, loopback)"
    );
    println!("kind        calls   per_s    p50_ms   p99_ms  errors");
    let mut all: Vec<f64> = Vec::new();
    let mut errors = 0;
    for kind in [
        "submit",
        "status",
        "list",
        "runs",
        "claim",
        "heartbeat",
        "complete",
    ] {
        let mut lat: Vec<f64> = t
            .calls
            .iter()
            .filter(|c| c.0 == kind)
            .map(|c| c.1 * 1e3)
            .collect();
        let errs = t.calls.iter().filter(|c| c.0 == kind && !c.2).count();
        errors += errs;
        lat.sort_by(f64::total_cmp);
        all.extend(&lat);
        println!(
            "{kind:<10} {:>6} {:>7.1} {:>9.2} {:>8.2} {:>7}",
            lat.len(),
            lat.len() as f64 / elapsed,
            percentile(&lat, 0.5),
            percentile(&lat, 0.99),
            errs
        );
    }
    all.sort_by(f64::total_cmp);
    println!(
        "all        {:>6} {:>7.1} {:>9.2} {:>8.2} {:>7}",
        all.len(),
        all.len() as f64 / elapsed,
        percentile(&all, 0.5),
        percentile(&all, 0.99),
        errors
    );
    println!("queue runs completed: {done_runs}; server peak RSS: {rss:.1} MB");
    for e in &t.errors {
        println!("error: {e}");
    }
}
