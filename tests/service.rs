//! Black-box tests of the service: the real `demsweep serve` on a fresh SQLite file and a
//! free loopback port, real `demsweep worker` processes, plain HTTP.
//!
//! Tests run one at a time (a lock): they share 2 cores, and lease expiries are timed.

use serde_json::{json, Value};
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The binary under test: this build's, or `DEMSWEEP_TEST_BIN` (to run these tests against
/// another build, e.g. to see which faults an older one still has).
static BIN: std::sync::LazyLock<String> = std::sync::LazyLock::new(|| {
    std::env::var("DEMSWEEP_TEST_BIN").unwrap_or_else(|_| env!("CARGO_BIN_EXE_demsweep").into())
});
static SERIAL: Mutex<()> = Mutex::new(());

mod common;
use common::bed_cache;

fn temp_dir(name: &str) -> PathBuf {
    common::temp_dir("service", name)
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A child process killed when dropped (so a failing test leaves nothing running).
struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

impl Proc {
    /// Sends SIGTERM and waits up to `secs` for the exit; true when it exited successfully.
    fn sigterm_and_wait(&mut self, secs: u64) -> bool {
        // SAFETY: kill(2) on our own child's pid with a valid signal.
        unsafe {
            libc::kill(self.0.id() as libc::pid_t, libc::SIGTERM);
        }
        let t0 = Instant::now();
        while t0.elapsed() < Duration::from_secs(secs) {
            if let Some(status) = self.0.try_wait().unwrap() {
                return status.success();
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        false
    }

    fn sigkill(&mut self) {
        self.0.kill().unwrap();
        self.0.wait().unwrap();
    }
}

struct Server {
    dir: PathBuf,
    port: u16,
    db: PathBuf,
    submit: String,
    work: String,
    args: Vec<String>,
    proc: Option<Proc>,
    /// The HTTP client of the test (reqwest, as the CLI and the worker use).
    client: reqwest::blocking::Client,
}

fn token(db: &Path, role: &str) -> String {
    let o = Command::new(&*BIN)
        .args([
            "token",
            "create",
            "--db",
            db.to_str().unwrap(),
            "--role",
            role,
        ])
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8(o.stdout).unwrap().trim().to_string()
}

impl Server {
    fn start(name: &str, args: &[&str]) -> Server {
        let dir = temp_dir(name);
        let db = dir.join("demsweep.db");
        let mut s = Server {
            submit: token(&db, "submit"),
            work: token(&db, "work"),
            port: free_port(),
            db,
            dir,
            args: args.iter().map(|a| a.to_string()).collect(),
            proc: None,
            client: reqwest::blocking::Client::builder()
                .timeout(Duration::from_secs(60))
                .build()
                .unwrap(),
        };
        s.spawn();
        s
    }

    fn spawn(&mut self) {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.dir.join("server.log"))
            .unwrap();
        let child = Command::new(&*BIN)
            .args([
                "serve",
                "--db",
                self.db.to_str().unwrap(),
                "--listen",
                &format!("127.0.0.1:{}", self.port),
            ])
            .args(&self.args)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap();
        self.proc = Some(Proc(child));
        let t0 = Instant::now();
        loop {
            if let Ok((200, _)) = self.http("GET", "/healthz", None, None) {
                return;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(20),
                "server did not start"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn url(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    /// One HTTP/1.1 request; (status, body).
    fn http(
        &self,
        method: &str,
        path: &str,
        token: Option<&str>,
        body: Option<&str>,
    ) -> reqwest::Result<(u16, String)> {
        self.http_accept(method, path, token, body, "application/json")
    }

    fn http_accept(
        &self,
        method: &str,
        path: &str,
        token: Option<&str>,
        body: Option<&str>,
        accept: &str,
    ) -> reqwest::Result<(u16, String)> {
        let method = reqwest::Method::from_bytes(method.as_bytes()).expect("an HTTP method");
        let mut req = self
            .client
            .request(method, format!("{}{path}", self.url()))
            .header(reqwest::header::ACCEPT, accept)
            .header(reqwest::header::CONTENT_TYPE, "application/json");
        if let Some(t) = token {
            req = req.bearer_auth(t);
        }
        if let Some(b) = body {
            req = req.body(b.to_string());
        }
        let resp = req.send()?;
        let status = resp.status().as_u16();
        Ok((status, resp.text()?))
    }

    fn get(&self, path: &str) -> Value {
        let (code, body) = self.http("GET", path, Some(&self.submit), None).unwrap();
        assert_eq!(code, 200, "GET {path}: {body}");
        serde_json::from_str(&body).unwrap()
    }

    fn post(&self, path: &str, token: &str, body: &Value) -> (u16, Value) {
        let (code, text) = self
            .http("POST", path, Some(token), Some(&body.to_string()))
            .unwrap();
        (code, serde_json::from_str(&text).unwrap_or(Value::Null))
    }

    fn submit(&self, sweep: &Value) -> i64 {
        let (code, v) = self.post("/api/v1/sweeps", &self.submit, sweep);
        assert_eq!(code, 201, "{v}");
        v["id"].as_i64().unwrap()
    }

    fn worker(&self, name: &str, extra: &[&str]) -> Proc {
        let log = std::fs::File::create(self.dir.join(format!("{name}.log"))).unwrap();
        let child = Command::new(&*BIN)
            .args([
                "worker",
                "--server",
                &self.url(),
                "--token",
                &self.work,
                "--threads",
                "1",
                "--name",
                name,
                "--heartbeat-every",
                "0.3",
                "--poll-every",
                "0.2",
                "--max-backoff",
                "0.5",
                "--chunk-steps",
                "100",
            ])
            .args(extra)
            .env("DEMSWEEP_BED_CACHE", bed_cache())
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap();
        Proc(child)
    }

    /// Polls the sweep until `done(sweep json)` holds.
    fn wait_sweep(&self, id: i64, secs: u64, done: impl Fn(&Value) -> bool) -> Value {
        let t0 = Instant::now();
        loop {
            let v = self.get(&format!("/api/v1/sweeps/{id}"));
            if done(&v) {
                return v;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(secs),
                "sweep {id} did not get there: {v}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    fn runs(&self, sweep: i64) -> Vec<Value> {
        self.get(&format!("/api/v1/runs?sweep={sweep}"))["items"]
            .as_array()
            .unwrap()
            .clone()
    }

    fn curve_csv(&self, run: i64) -> String {
        let (code, body) = self
            .http_accept(
                "GET",
                &format!("/api/v1/runs/{run}/curve"),
                Some(&self.submit),
                None,
                "text/csv",
            )
            .unwrap();
        assert_eq!(code, 200, "{body}");
        body
    }
}

/// A ~470-grain bed (as in tests/cli.rs): a few seconds per run.
/// Two sweeps sharing their runs, one worker: a loose target met at its first seeds (K of
/// seeds 5–7 on the tiny bed at μ 0.5: 2.131, 1.906, 1.383, ±53%) and an impossible one. Each completion answers the other sweep's queued twin from the cache, and
/// that twin's point is decided too: the impossible sweep ends at its max, not at the seeds
/// the loose one happened to run.
#[test]
fn a_twin_answered_from_the_cache_is_decided_for_in_its_own_sweep() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start("twins", &[]);
    let sweep = |name: &str, rel_ci: f64, min: usize, max: usize| {
        json!({ "name": name, "base": base(0.05),
                "grid": { "material.friction_pp": [0.5] },
                "replicates": { "target": "K", "rel_ci": rel_ci, "min": min, "max": max } })
    };
    let (code, loose) = srv.post("/api/v1/sweeps", &srv.submit, &sweep("loose", 0.99, 3, 5));
    assert_eq!(code, 201, "{loose}");
    let (code, tight) = srv.post("/api/v1/sweeps", &srv.submit, &sweep("tight", 1e-9, 2, 3));
    assert_eq!(code, 201, "{tight}");
    let _w = srv.worker("w1", &[]);
    let l = srv.wait_sweep(loose["id"].as_i64().unwrap(), 300, all_settled);
    let t = srv.wait_sweep(tight["id"].as_i64().unwrap(), 300, all_settled);
    assert_eq!(n(&l, "done"), 3, "the loose target is met at min: {l}");
    assert_eq!(n(&t, "done"), 3, "the impossible one runs to its max: {t}");
}

/// Hostile requests get a JSON error naming the rule, and change nothing: unknown routes and
/// methods, a body that says it is not JSON, a grid key naming a field twice or an axis
/// repeating a value, a table of a field no run has, a worker's failure message of 750 kB with
/// newlines (stored cut, logged escaped), and cancelling a sweep that has finished.
#[test]
fn hostile_requests_are_refused_or_bounded_with_a_json_error() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // an attempt may take 1.8 s of wall clock
    let srv = Server::start(
        "hostile",
        &["--max-attempts", "1", "--max-run-hours", "0.0005"],
    );
    let json_error = |code: u16, text: &str, want: u16| {
        assert_eq!(code, want, "{text}");
        let v: Value = serde_json::from_str(text).unwrap_or_else(|_| panic!("not JSON: {text:?}"));
        assert!(v["error"].is_string(), "{v}");
        v
    };
    let (code, text) = srv
        .http("GET", "/api/v1/nowhere", Some(&srv.submit), None)
        .unwrap();
    json_error(code, &text, 404);
    let (code, text) = srv
        .http("DELETE", "/api/v1/sweeps", Some(&srv.submit), None)
        .unwrap();
    json_error(code, &text, 405);
    let sweep =
        json!({ "name": "h", "base": base(0.05), "grid": { "material.friction_pp": [0.5] } });
    let resp = reqwest::blocking::Client::new()
        .post(format!("{}/api/v1/sweeps", srv.url()))
        .bearer_auth(&srv.submit)
        .header(reqwest::header::CONTENT_TYPE, "text/plain")
        .body(sweep.to_string())
        .send()
        .unwrap();
    let code = resp.status().as_u16();
    json_error(code, &resp.text().unwrap(), 415);
    let mut twice = sweep.clone();
    twice["grid"] = json!({ "material.friction_pp+material.friction_pp": [0.5] });
    assert_refused(
        &srv,
        &twice,
        "grid.\"material.friction_pp+material.friction_pp\"",
    );
    let mut repeated = sweep.clone();
    repeated["grid"] = json!({ "solver.skin": [0.0005, 0.0005] });
    assert_refused(&srv, &repeated, "grid.\"solver.skin\"");
    assert_eq!(srv.get("/api/v1/sweeps")["total"], 0, "nothing was created");

    let id = srv.submit(&sweep);
    let (code, text) = srv
        .http(
            "GET",
            &format!("/api/v1/tables/field?sweep={id}&field=../../etc/passwd"),
            Some(&srv.submit),
            None,
        )
        .unwrap();
    assert_eq!(json_error(code, &text, 422)["field"], "field");
    // the worker protocol by hand: lease the run, fail it with a huge message
    let (code, lease) = srv.post("/api/v1/leases", &srv.work, &json!({ "worker": "h" }));
    assert_eq!(code, 200, "{lease}");
    let huge = "line\n".repeat(150_000);
    let (code, v) = srv.post(
        &format!("/api/v1/leases/{}/fail", lease["lease"].as_str().unwrap()),
        &srv.work,
        &json!({ "error": huge }),
    );
    assert_eq!((code, v["state"].clone()), (200, json!("failed")), "{v}");
    let run = srv.get(&format!("/api/v1/runs/{}", lease["run_id"]));
    let stored = run["last_error"].as_str().unwrap();
    assert!(
        stored.len() < 4200 && stored.contains("cut from 750000 bytes"),
        "{}",
        stored.len()
    );
    let log = std::fs::read_to_string(srv.dir.join("server.log")).unwrap_or_default();
    assert!(
        !log.lines().any(|l| l == "line"),
        "a worker's newlines became log lines"
    );
    // every run ended: the sweep is finished, and cancel changes nothing
    let before = srv.get(&format!("/api/v1/sweeps/{id}"));
    assert_eq!(before["finished"], json!(true), "{before}");
    let (code, text) = srv
        .http(
            "POST",
            &format!("/api/v1/sweeps/{id}/cancel"),
            Some(&srv.submit),
            None,
        )
        .unwrap();
    json_error(code, &text, 409);
    assert_eq!(
        srv.get(&format!("/api/v1/sweeps/{id}"))["state"],
        before["state"]
    );
    // a worker that heartbeats forever on one run: past the wall-clock cap its lease ends
    let mut slow = sweep.clone();
    slow["grid"] = json!({ "material.friction_pp": [0.4] });
    srv.submit(&slow);
    let (code, lease) = srv.post("/api/v1/leases", &srv.work, &json!({ "worker": "slow" }));
    assert_eq!(code, 200, "{lease}");
    let token = lease["lease"].as_str().unwrap();
    let beat = || {
        srv.post(
            &format!("/api/v1/leases/{token}/heartbeat"),
            &srv.work,
            &json!({}),
        )
    };
    assert_eq!(beat().1["action"], "continue");
    std::thread::sleep(Duration::from_millis(2000));
    assert_eq!(beat().1["action"], "cancel", "past the cap");
    let run = srv.get(&format!("/api/v1/runs/{}", lease["run_id"]));
    assert_eq!(run["state"], "failed", "{run}");
    assert!(
        run["last_error"]
            .as_str()
            .unwrap()
            .contains("--max-run-hours"),
        "{run}"
    );
}

/// The row of friction `mu` in the first series of a K(μ) table.
fn k_mu_row(table: &Value, mu: f64) -> Value {
    table["series"][0]["rows"]
        .as_array()
        .and_then(|rows| rows.iter().find(|r| r["mu"].as_f64() == Some(mu)))
        .unwrap_or_else(|| panic!("no row for mu {mu}: {table}"))
        .clone()
}

fn base(velocity: f64) -> Value {
    json!({
        "bed": { "width": 0.026, "length": 0.026, "height": 0.022, "seed": 5 },
        "intruder": { "radius": 0.0045, "height": 0.008, "velocity": velocity }
    })
}

/// A sweep body that the server must refuse (422) naming `field`.
fn assert_refused(srv: &Server, body: &Value, field: &str) {
    let (code, e) = srv.post("/api/v1/sweeps", &srv.submit, body);
    assert_eq!((code, e["field"].clone()), (422, json!(field)), "{e}");
}

fn n(v: &Value, state: &str) -> i64 {
    v["counts"][state].as_i64().unwrap()
}

fn all_settled(v: &Value) -> bool {
    v["finished"] == json!(true)
}

#[test]
fn end_to_end_two_workers_k_mu_table_csv_curves_and_cache() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start("e2e", &[]);
    let sweep_toml = srv.dir.join("mu.toml");
    std::fs::write(
        &sweep_toml,
        "name = \"mu\"\n[base]\nbed = { width = 0.026, length = 0.026, height = 0.022, seed = 5 }\n\
         intruder = { radius = 0.0045, height = 0.008, velocity = 0.05 }\n\
         [grid]\n\"material.friction_pp\" = [0.2, 0.4, 0.6, 0.8]\n",
    )
    .unwrap();
    let cli = |args: &[&str]| {
        let o = Command::new(&*BIN)
            .args(args)
            .env("DEMSWEEP_SERVER", srv.url())
            .env("DEMSWEEP_TOKEN", &srv.submit)
            .env("RUST_LOG", "warn")
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        String::from_utf8(o.stdout).unwrap()
    };
    let id: i64 = cli(&["submit", sweep_toml.to_str().unwrap()])
        .trim()
        .parse()
        .unwrap();
    let _w1 = srv.worker("w1", &["--checkpoint-every", "1"]);
    let _w2 = srv.worker("w2", &["--checkpoint-every", "1"]);
    let v = srv.wait_sweep(id, 240, all_settled);
    assert_eq!(n(&v, "done"), 4, "{v}");
    assert_eq!(v["progress"], json!(1.0));
    // a finished sweep says so in its state, not only in `finished`
    assert_eq!(v["state"], "done", "{v}");

    let status = cli(&["status", &id.to_string()]);
    assert!(status.contains("done 4"), "{status}");
    assert!(status.contains("(done)"), "{status}");
    let list = srv.get("/api/v1/sweeps");
    assert_eq!(list["items"][0]["counts"]["done"], 4, "{list}");

    let table = srv.get(&format!("/api/v1/tables/k-mu?sweep={id}"));
    let rows = table["series"][0]["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 4, "{table}");
    for r in rows {
        // Every run is fitted; on a 470-grain bed the second slope k can come out negative
        // (then K = lg k is undefined and reported as null), so K is checked where k > 0.
        let k = r["k"]["mean"].as_f64();
        assert!(k.is_some_and(f64::is_finite), "no finite k: {r}");
        let k_lg = r["k_lg"]["mean"].as_f64();
        if k.is_some_and(|k| k > 0.0) {
            assert!(
                k_lg.is_some_and(f64::is_finite),
                "k > 0 without a finite K: {r}"
            );
        } else {
            assert!(k_lg.is_none(), "K of a k <= 0: {r}");
        }
    }
    assert!(
        rows.iter().any(|r| r["k_lg"]["mean"].as_f64().is_some()),
        "no row has a K: {table}"
    );
    let md = cli(&[
        "table",
        "k-mu",
        "--sweep",
        &id.to_string(),
        "--format",
        "md",
    ]);
    assert!(md.contains("| 0.4 |"), "{md}");

    let runs = srv.runs(id);
    assert_eq!(runs.len(), 4);
    for r in &runs {
        assert_eq!(r["state"], "done");
        let csv = srv.curve_csv(r["id"].as_i64().unwrap());
        assert!(csv.starts_with(
            "depth_m,f_bottom_n,f_lat_normal_n,f_lat_tangential_n,f_lateral_z_n,f_total_z_n,f_rim_z_n\n"
        ));
        assert!(csv.lines().count() > 10);
    }
    // A served run as a local run folder: `fit` and `table` read it, with the server's fit.
    let served = runs
        .iter()
        .find(|r| r["fit"]["slope"].is_number())
        .expect("a run with a fit");
    let folder = srv.dir.join("fetched");
    cli(&[
        "fetch",
        &served["id"].to_string(),
        "--out",
        folder.to_str().unwrap(),
    ]);
    assert_eq!(
        std::fs::read_to_string(folder.join("curve.csv")).unwrap(),
        srv.curve_csv(served["id"].as_i64().unwrap())
    );
    let local: Value =
        serde_json::from_str(&std::fs::read_to_string(folder.join("fit.json")).unwrap()).unwrap();
    assert_eq!(
        local, served["fit"],
        "the fetched run's fit is the server's"
    );
    let refit = cli(&[
        "fit",
        folder.join("curve.csv").to_str().unwrap(),
        "--spec",
        folder.to_str().unwrap(),
    ]);
    let refit: Value = serde_json::from_str(&refit).unwrap();
    assert_eq!(refit["slope"], served["fit"]["slope"], "{refit}");
    let table = cli(&["table", "k-mu", folder.to_str().unwrap(), "--format", "csv"]);
    assert_eq!(
        table.lines().count(),
        2,
        "one row from the fetched folder: {table}"
    );
    // One primary k for a run wherever it is shown: the served fit (which the dashboard
    // draws), `demsweep fit`, the sweep's K(μ) row of its μ (one seed: the mean is the run's
    // k), the table of the fetched folder and the report's run table.
    let k_run = served["fit"]["deep"]["k"]
        .as_f64()
        .unwrap_or_else(|| panic!("no primary slope: {served}"));
    assert_eq!(refit["deep"]["k"].as_f64(), Some(k_run), "{refit}");
    let mu = served["params"]["material.friction_pp"].as_f64().unwrap();
    let served_table = srv.get(&format!("/api/v1/tables/k-mu?sweep={id}"));
    assert_eq!(served_table["estimator"], "deep", "{served_table}");
    let row = k_mu_row(&served_table, mu);
    assert_eq!(row["k"]["mean"].as_f64(), Some(k_run), "{row}");
    let local_table: Value = serde_json::from_str(&cli(&[
        "table",
        "k-mu",
        folder.to_str().unwrap(),
        "--format",
        "json",
    ]))
    .unwrap();
    assert_eq!(
        local_table["series"][0]["rows"][0]["k"]["mean"].as_f64(),
        Some(k_run)
    );
    let report = srv.dir.join("report");
    cli(&[
        "report",
        "--sweep",
        &id.to_string(),
        "--out",
        report.to_str().unwrap(),
    ]);
    let html = std::fs::read_to_string(report.join("index.html")).unwrap();
    let run_row = format!("<tr><td>{}</td>", served["id"]);
    let line = html
        .lines()
        .find(|l| l.starts_with(&run_row))
        .unwrap_or_else(|| panic!("no row for run {}", served["id"]));
    assert!(line.contains(&format!("<td>{k_run:.3}</td>")), "{line}");
    // the two-segment slope stays available under its own name
    let two: Value = serde_json::from_str(&cli(&[
        "table",
        "k-mu",
        "--sweep",
        &id.to_string(),
        "--format",
        "json",
        "--estimator",
        "two-segment",
    ]))
    .unwrap();
    assert_eq!(two["estimator"], "two-segment");
    // A sweep's [fit] window: the same runs (all from the cache), its tables refitted in
    // x = h/R̃ in [1.0, 1.7], as `demsweep fit --x-min 1.0 --x-max 1.7` fits the curve.
    let (code, windowed) = srv.post(
        "/api/v1/sweeps",
        &srv.submit,
        &json!({ "name": "window", "base": base(0.05),
                 "grid": { "material.friction_pp": [0.2, 0.4, 0.6, 0.8] },
                 "fit": { "x_min": 1.0, "x_max": 1.7 } }),
    );
    assert_eq!(
        (code, windowed["cached"].clone()),
        (201, json!(4)),
        "{windowed}"
    );
    let local_window: Value = serde_json::from_str(&cli(&[
        "fit",
        folder.join("curve.csv").to_str().unwrap(),
        "--spec",
        folder.to_str().unwrap(),
        "--x-min",
        "1.0",
        "--x-max",
        "1.7",
    ]))
    .unwrap();
    let k_window = local_window["deep"]["k"].as_f64().unwrap();
    assert_ne!(k_window, k_run, "another window, another slope");
    let t = srv.get(&format!("/api/v1/tables/k-mu?sweep={}", windowed["id"]));
    let row = k_mu_row(&t, mu);
    assert_eq!(row["k"]["mean"].as_f64(), Some(k_window), "{row}");
    let (code, bad_window) = srv.post(
        "/api/v1/sweeps",
        &srv.submit,
        &json!({ "name": "w", "base": base(0.05), "fit": { "x_min": 2.0, "x_max": 1.0 } }),
    );
    assert_eq!(
        (code, bad_window["field"].clone()),
        (422, json!("fit.x_max")),
        "{bad_window}"
    );
    // Parameter filters on the run list.
    let one = srv.get(&format!("/api/v1/runs?sweep={id}&material.friction_pp=0.6"));
    assert_eq!(one["total"], 1, "{one}");
    let workers = srv.get("/api/v1/workers");
    assert_eq!(workers["total"], 2, "{workers}");

    // The same points again: answered from the cache, nothing to simulate. (An axis that
    // repeats a value is refused: more runs of one point are seeds.)
    let (code, again) = srv.post(
        "/api/v1/sweeps",
        &srv.submit,
        &json!({ "name": "again", "base": base(0.05),
                 "grid": { "material.friction_pp": [0.2, 0.4, 0.6, 0.8] } }),
    );
    assert_eq!(code, 201, "{again}");
    assert_eq!(again["cached"], 4, "{again}");
    let id2 = again["id"].as_i64().unwrap();
    let v2 = srv.get(&format!("/api/v1/sweeps/{id2}"));
    assert_eq!(n(&v2, "done"), 4, "{v2}");
    let r2 = srv.runs(id2);
    assert_eq!(r2[0]["cached"], json!(true));
    assert_eq!(
        srv.curve_csv(r2[0]["id"].as_i64().unwrap()),
        srv.curve_csv(runs[0]["id"].as_i64().unwrap())
    );

    let metrics = srv.http("GET", "/metrics", None, None).unwrap().1;
    assert!(
        metrics.contains("demsweep_runs{state=\"done\"} 12"),
        "{metrics}"
    );
    assert!(
        metrics.contains("demsweep_claim_seconds_count"),
        "{metrics}"
    );
    let doc = srv.http("GET", "/api/v1/openapi.json", None, None).unwrap();
    assert_eq!(doc.0, 200);
    assert!(doc.1.contains("/api/v1/leases/{lease}/complete"));
}

/// Every operation of the generated document exists on the server, answers a caller without a
/// token as its security says (401 with the ErrorBody, or 200 for the public ones), and
/// declares its error answers and response schemas; every schema it references is defined.
#[test]
fn the_generated_openapi_document_is_the_router() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start("openapi", &[]);
    let (code, text) = srv.http("GET", "/api/v1/openapi.json", None, None).unwrap();
    assert_eq!(code, 200, "{text}");
    let doc: Value = serde_json::from_str(&text).unwrap();
    assert!(doc["openapi"].as_str().unwrap().starts_with("3.1"), "{doc}");
    assert_eq!(
        doc["components"]["securitySchemes"]["bearer"]["scheme"], "bearer",
        "{doc}"
    );
    let paths = doc["paths"].as_object().unwrap();
    let mut ops = 0;
    for (path, item) in paths {
        for (method, op) in item.as_object().unwrap() {
            if !["get", "post", "put", "delete"].contains(&method.as_str()) {
                continue;
            }
            ops += 1;
            let concrete = path.replace("{id}", "1").replace("{lease}", "nosuchlease");
            let (code, body) = srv
                .http(&method.to_uppercase(), &concrete, None, Some(""))
                .unwrap();
            let codes: Vec<&str> = op["responses"]
                .as_object()
                .unwrap()
                .keys()
                .map(String::as_str)
                .collect();
            if op.get("security").is_some() {
                assert_eq!(code, 401, "{method} {path} without a token: {body}");
                let e: Value = serde_json::from_str(&body).unwrap();
                assert!(e["error"].is_string(), "{e}");
                for c in ["400", "401", "403", "404", "422"] {
                    assert!(codes.contains(&c), "{method} {path} lacks {c}: {codes:?}");
                }
                if path.starts_with("/api/v1/leases/") {
                    assert!(codes.contains(&"409"), "{method} {path} lacks 409");
                }
                if method != "get" {
                    assert!(codes.contains(&"413"), "{method} {path} lacks 413");
                }
            } else {
                assert_eq!(code, 200, "{method} {path} is public: {body}");
            }
            assert!(
                codes.iter().any(|c| c.starts_with('2')),
                "{method} {path}: no success answer"
            );
        }
    }
    // the routes the README documents, all of them
    for p in [
        "/",
        "/healthz",
        "/metrics",
        "/api/v1/openapi.json",
        "/api/v1/sweeps",
        "/api/v1/sweeps/{id}",
        "/api/v1/sweeps/{id}/cancel",
        "/api/v1/runs",
        "/api/v1/runs/{id}",
        "/api/v1/runs/{id}/curve",
        "/api/v1/tables/k-mu",
        "/api/v1/tables/field",
        "/api/v1/workers",
        "/api/v1/leases",
        "/api/v1/leases/{lease}/heartbeat",
        "/api/v1/leases/{lease}/checkpoint",
        "/api/v1/leases/{lease}/complete",
        "/api/v1/leases/{lease}/fail",
        "/api/v1/leases/{lease}/release",
    ] {
        assert!(paths.contains_key(p), "{p} is not in the document");
    }
    assert_eq!(ops, 21, "operations in the document");
    // every $ref resolves
    let schemas = doc["components"]["schemas"].as_object().unwrap();
    for r in text.split("\"$ref\":\"#/components/schemas/").skip(1) {
        let name = &r[..r.find('"').unwrap()];
        assert!(
            schemas.contains_key(name),
            "{name} is referenced, not defined"
        );
    }
    for s in [
        "SweepView",
        "RunView",
        "Lease",
        "ClaimRequest",
        "ErrorBody",
        "Progress",
    ] {
        assert!(schemas.contains_key(s), "{s} missing: {:?}", schemas.keys());
    }
}

/// Tokens are listed (never shown), expire, and are refused from the request after their
/// revocation.
#[test]
fn tokens_are_listed_expire_and_are_revoked() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start("tokens", &[]);
    let db = srv.db.to_str().unwrap();
    let cli = |args: &[&str]| {
        let o = Command::new(&*BIN)
            .args(args)
            .env("RUST_LOG", "warn")
            .output()
            .unwrap();
        (
            o.status.success(),
            String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr),
        )
    };
    let (ok, short) = cli(&[
        "token",
        "create",
        "--db",
        db,
        "--role",
        "submit",
        "--label",
        "ci-short",
        "--expires-in",
        "2s",
    ]);
    assert!(ok, "{short}");
    let short = short.trim().to_string();
    let (ok, long) = cli(&[
        "token", "create", "--db", db, "--role", "submit", "--label", "alice",
    ]);
    assert!(ok, "{long}");
    let long = long.trim().to_string();
    for t in [&short, &long] {
        let (code, body) = srv.http("GET", "/api/v1/sweeps", Some(t), None).unwrap();
        assert_eq!(code, 200, "{body}");
    }
    let (ok, list) = cli(&["token", "list", "--db", db]);
    assert!(ok, "{list}");
    assert!(
        list.contains("ci-short") && list.contains("alice"),
        "{list}"
    );
    assert!(list.contains(&short[..7]), "the hint is listed: {list}");
    assert!(
        !list.contains(&short) && !list.contains(&long),
        "a token is shown: {list}"
    );
    // revoke alice's token by its id in the list
    let id = list
        .lines()
        .find(|l| l.contains("alice"))
        .and_then(|l| l.split('\t').next())
        .unwrap()
        .to_string();
    let (ok, out) = cli(&["token", "revoke", "--db", db, &id]);
    assert!(ok, "{out}");
    let (code, _) = srv
        .http("GET", "/api/v1/sweeps", Some(&long), None)
        .unwrap();
    assert_eq!(code, 401, "a revoked token is refused");
    let (ok, out) = cli(&["token", "revoke", "--db", db, "99999"]);
    assert!(!ok && out.contains("token 99999 not found"), "{out}");
    let (ok, out) = cli(&[
        "token",
        "create",
        "--db",
        db,
        "--role",
        "submit",
        "--expires-in",
        "3",
    ]);
    assert!(!ok && out.contains("no unit"), "{out}");
    std::thread::sleep(Duration::from_millis(2100));
    let (code, _) = srv
        .http("GET", "/api/v1/sweeps", Some(&short), None)
        .unwrap();
    assert_eq!(code, 401, "an expired token is refused");
    let (_, list) = cli(&["token", "list", "--db", db]);
    assert!(
        list.contains("expired") && list.contains("revoked"),
        "{list}"
    );
}

#[test]
fn killed_worker_run_resumes_from_its_checkpoint_with_the_same_curve() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start("kill-worker", &["--lease-seconds", "1.5"]);
    let sweep = json!({ "name": "resume", "base": base(0.02),
                        "grid": { "material.friction_pp": [0.3] } });
    let id = srv.submit(&sweep);
    let mut w1 = srv.worker("w1", &["--checkpoint-every", "0.3"]);
    // Wait until the run is well under way (checkpoints are uploaded every 0.3 s).
    let t0 = Instant::now();
    loop {
        let r = &srv.runs(id)[0];
        let done = r["progress"]["steps_done"].as_i64().unwrap_or(0);
        let total = r["progress"]["steps_total"].as_i64().unwrap_or(i64::MAX);
        assert_ne!(r["state"], "done", "the run finished before the kill");
        if done > 0 && done * 4 > total {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "{r}");
        std::thread::sleep(Duration::from_millis(100));
    }
    std::thread::sleep(Duration::from_millis(700));
    w1.sigkill();
    let _w2 = srv.worker("w2", &["--checkpoint-every", "30"]);
    let v = srv.wait_sweep(id, 180, all_settled);
    assert_eq!(n(&v, "done"), 1, "{v}");
    let run_id = srv.runs(id)[0]["id"].as_i64().unwrap();
    let run = srv.get(&format!("/api/v1/runs/{run_id}"));
    assert_eq!(run["attempts"], 2, "{run}");
    assert_eq!(run["metrics"]["resumed"], json!(true), "{run}");
    let resumed = srv.curve_csv(run_id);

    // The same point, recomputed without interruption.
    let mut again = sweep.clone();
    again["recompute"] = json!(true);
    let id2 = srv.submit(&again);
    let v2 = srv.wait_sweep(id2, 180, all_settled);
    assert_eq!(n(&v2, "done"), 1, "{v2}");
    let r2 = srv.get(&format!(
        "/api/v1/runs/{}",
        srv.runs(id2)[0]["id"].as_i64().unwrap()
    ));
    assert_eq!(r2["metrics"]["resumed"], json!(false), "{r2}");
    assert_eq!(r2["cached"], json!(false));
    let fresh = srv.curve_csv(r2["id"].as_i64().unwrap());
    assert_eq!(
        resumed, fresh,
        "the resumed curve differs from an uninterrupted run's"
    );
}

/// SIGTERM: the worker checkpoints, gives its lease back at once (no waiting for the
/// lease to expire) and exits 0; the next worker resumes from that final checkpoint (the
/// only one: periodic checkpoints are off) and ends with an uninterrupted run's curve.
#[test]
fn terminated_worker_checkpoints_gives_its_lease_back_and_exits() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start("term-worker", &["--lease-seconds", "600"]);
    let sweep = json!({ "name": "term", "base": base(0.02),
                        "grid": { "material.friction_pp": [0.35] } });
    let id = srv.submit(&sweep);
    let mut w1 = srv.worker("w1", &["--checkpoint-every", "100000"]);
    let t0 = Instant::now();
    loop {
        let r = &srv.runs(id)[0];
        let done = r["progress"]["steps_done"].as_i64().unwrap_or(0);
        let total = r["progress"]["steps_total"].as_i64().unwrap_or(i64::MAX);
        assert_ne!(r["state"], "done", "the run finished before the signal");
        if done > 0 && done * 4 > total {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(120), "{r}");
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        w1.sigterm_and_wait(30),
        "the worker did not exit cleanly on SIGTERM"
    );
    // released, not expired: the lease is 600 s long
    let r = &srv.runs(id)[0];
    assert_eq!(r["state"], "queued", "{r}");
    let _w2 = srv.worker("w2", &["--checkpoint-every", "100000"]);
    let v = srv.wait_sweep(id, 180, all_settled);
    assert_eq!(n(&v, "done"), 1, "{v}");
    let run_id = srv.runs(id)[0]["id"].as_i64().unwrap();
    let run = srv.get(&format!("/api/v1/runs/{run_id}"));
    assert_eq!(
        run["metrics"]["resumed"],
        json!(true),
        "resumed from the SIGTERM checkpoint: {run}"
    );
    let resumed = srv.curve_csv(run_id);
    let mut again = sweep.clone();
    again["recompute"] = json!(true);
    let id2 = srv.submit(&again);
    srv.wait_sweep(id2, 180, all_settled);
    let fresh = srv.curve_csv(srv.runs(id2)[0]["id"].as_i64().unwrap());
    assert_eq!(
        resumed, fresh,
        "the resumed curve differs from an uninterrupted run's"
    );
}

#[test]
fn killed_server_restarts_on_the_same_file_and_the_sweep_completes() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut srv = Server::start("kill-server", &["--lease-seconds", "3"]);
    let id = srv.submit(&json!({ "name": "restart", "base": base(0.05),
                                  "grid": { "material.friction_pp": [0.25, 0.35, 0.45] } }));
    let _w = srv.worker("w", &["--checkpoint-every", "0.5"]);
    let before = srv.wait_sweep(id, 180, |v| n(v, "done") >= 1 && n(v, "leased") == 1);
    let done_before: Vec<(i64, Value)> = srv
        .runs(id)
        .into_iter()
        .filter(|r| r["state"] == "done")
        .map(|r| (r["id"].as_i64().unwrap(), r["fit"].clone()))
        .collect();
    assert!(!done_before.is_empty(), "{before}");
    srv.proc.as_mut().unwrap().sigkill();
    std::thread::sleep(Duration::from_millis(500));
    srv.spawn();
    let v = srv.wait_sweep(id, 180, all_settled);
    assert_eq!(n(&v, "done"), 3, "{v}");
    let runs = srv.runs(id);
    assert_eq!(runs.len(), 3);
    for (rid, fit) in done_before {
        let r = runs.iter().find(|r| r["id"] == rid).unwrap();
        assert_eq!(r["fit"], fit, "a result changed across the restart");
    }
    for r in &runs {
        // A fit, or the reason why none could be made (tiny runs are noisy).
        assert!(
            r["fit"]["model"] == "linear" || r["fit"]["error"].is_string(),
            "{r}"
        );
    }
}

/// After an upgrade of the server, the runs queued before it keep their solver version: the
/// server says so at start, workers of the new build leave them, and a worker of the old
/// build (or a client that names no versions) still claims them.
#[test]
fn runs_queued_for_another_solver_wait_for_a_worker_of_it() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut srv = Server::start("other-solver", &[]);
    let id = srv.submit(&json!({ "name": "old", "base": base(0.05) }));
    assert!(srv.proc.as_mut().unwrap().sigterm_and_wait(10));
    // the run as a server of an older solver queued it
    let db = srv.db.clone();
    tokio::runtime::Runtime::new()
        .unwrap()
        .block_on(async move {
            let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", db.display()))
                .await
                .unwrap();
            sqlx::query("UPDATE runs SET solver_version = 'demsweep-dem-0' WHERE sweep_id = ?")
                .bind(id)
                .execute(&pool)
                .await
                .unwrap();
            pool.close().await;
        });
    srv.spawn();
    let log = std::fs::read_to_string(srv.dir.join("server.log")).unwrap();
    assert!(
        log.contains("queued runs of another solver version") && log.contains("runs=1"),
        "the server names the stranded runs at start: {log}"
    );
    let health = srv.get("/healthz");
    let ours = health["solver_versions"].clone();
    assert_eq!(
        ours.as_array().map(Vec::len),
        Some(4),
        "walls and periodic, poured and front: {health}"
    );
    let (code, _) = srv.post(
        "/api/v1/leases",
        &srv.work,
        &json!({ "worker": "new", "solver_versions": ours }),
    );
    assert_eq!(code, 204, "a worker of this build leaves the old run");
    let (code, v) = srv.post(
        "/api/v1/leases",
        &srv.work,
        &json!({ "worker": "a", "solver_versions": ["x".repeat(65)] }),
    );
    assert_eq!(
        (code, v["field"].clone()),
        (422, json!("solver_versions")),
        "{v}"
    );
    let (code, v) = srv.post(
        "/api/v1/leases",
        &srv.work,
        &json!({ "worker": "old", "solver_versions": ["demsweep-dem-0"] }),
    );
    assert_eq!(code, 200, "{v}");
    let run = srv.get(&format!("/api/v1/runs/{}", v["run_id"]));
    assert_eq!(run["solver_version"], "demsweep-dem-0", "{run}");
    // A run on an advancing-front bed is queued for the front's version, and a real worker
    // of this build claims it by that version and completes it under it.
    let mut front = base(0.05);
    front["bed"]["preparation"] = json!("front");
    let fid = srv.submit(&json!({ "name": "front", "base": front }));
    let _w = srv.worker("w", &[]);
    let v = srv.wait_sweep(fid, 180, all_settled);
    assert_eq!(n(&v, "done"), 1, "{v}");
    let run = &srv.runs(fid)[0];
    assert_eq!(
        run["solver_version"], health["front_solver_version"],
        "{run}"
    );
    let run = srv.get(&format!("/api/v1/runs/{}", run["id"]));
    assert_eq!(
        run["metrics"]["solver_version"], health["front_solver_version"],
        "{run}"
    );
}

#[test]
fn stale_completion_is_refused_and_cancel_stops_runs() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start("protocol", &["--lease-seconds", "1", "--max-attempts", "3"]);
    let id = srv.submit(&json!({ "name": "p", "base": base(0.05),
                                  "grid": { "material.friction_pp": [0.1, 0.9] } }));
    let claim = |name: &str| {
        let (code, v) = srv.post("/api/v1/leases", &srv.work, &json!({ "worker": name }));
        assert_eq!(code, 200, "{v}");
        v
    };
    let a = claim("a");
    std::thread::sleep(Duration::from_millis(1300));
    // a's lease expired: the same run goes to b (runs are claimed in order).
    let b = claim("b");
    assert_eq!(a["run_id"], b["run_id"]);
    let stale = a["lease"].as_str().unwrap();
    let (code, v) = srv.post(
        &format!("/api/v1/leases/{stale}/complete"),
        &srv.work,
        &json!({}),
    );
    assert_eq!(code, 409, "{v}");
    let (code, _) = srv.post(
        &format!("/api/v1/leases/{stale}/heartbeat"),
        &srv.work,
        &json!({}),
    );
    assert_eq!(code, 409);
    // Failures: after --max-attempts (a's expired lease was the first) the run is failed
    // with its last error.
    let lb = b["lease"].as_str().unwrap();
    let (code, v) = srv.post(
        &format!("/api/v1/leases/{lb}/fail"),
        &srv.work,
        &json!({ "error": "boom 1" }),
    );
    assert_eq!((code, v["state"].clone()), (200, json!("queued")));
    let c = claim("c");
    assert_eq!(c["run_id"], a["run_id"]);
    let lc = c["lease"].as_str().unwrap();
    let (_, v) = srv.post(
        &format!("/api/v1/leases/{lc}/fail"),
        &srv.work,
        &json!({ "error": "boom 2" }),
    );
    assert_eq!(v["state"], "failed");
    let failed = srv.get(&format!("/api/v1/runs/{}", a["run_id"]));
    assert_eq!(failed["last_error"], "boom 2", "{failed}");

    // Cancel: the other run is leased by a live holder; it learns on its heartbeat.
    let d = claim("d");
    let ld = d["lease"].as_str().unwrap().to_string();
    let (code, _) = srv.post(
        &format!("/api/v1/sweeps/{id}/cancel"),
        &srv.submit,
        &json!({}),
    );
    assert_eq!(code, 200);
    let (code, v) = srv.post(
        &format!("/api/v1/leases/{ld}/heartbeat"),
        &srv.work,
        &json!({ "steps_done": 1 }),
    );
    assert_eq!((code, v["action"].clone()), (200, json!("cancel")), "{v}");
    let v = srv.get(&format!("/api/v1/sweeps/{id}"));
    assert_eq!(
        (n(&v, "failed"), n(&v, "cancelled"), n(&v, "leased")),
        (1, 1, 0),
        "{v}"
    );
    let (code, _) = srv
        .http(
            "POST",
            "/api/v1/leases",
            Some(&srv.work),
            Some("{\"worker\":\"e\"}"),
        )
        .unwrap();
    assert_eq!(code, 204, "a cancelled sweep has nothing to lease");

    // A real worker on a cancelled sweep's run stops at its next heartbeat.
    let id2 = srv.submit(&json!({ "name": "c", "base": base(0.01),
                                   "grid": { "material.friction_pp": [0.5, 0.55] } }));
    let _w = srv.worker("w", &["--checkpoint-every", "30"]);
    srv.wait_sweep(id2, 120, |v| n(v, "leased") == 1);
    let (code, _) = srv.post(
        &format!("/api/v1/sweeps/{id2}/cancel"),
        &srv.submit,
        &json!({}),
    );
    assert_eq!(code, 200);
    let v = srv.wait_sweep(id2, 30, |v| n(v, "cancelled") == 2);
    assert_eq!(n(&v, "done"), 0, "{v}");
    std::thread::sleep(Duration::from_millis(500));
    let workers = srv.get("/api/v1/workers");
    let w = workers["items"]
        .as_array()
        .unwrap()
        .iter()
        .find(|w| w["name"] == "w")
        .unwrap()
        .clone();
    assert_eq!(w["running"], json!([]), "{workers}");
}

/// A worker that dies without a word (OOM-killed) is a failed attempt: its expired lease
/// counts like `/fail`, so the run ends `failed` after --max-attempts instead of hopping from
/// worker to worker. And a cancelled sweep finishes whatever its lease holders do: release,
/// fail or expiry of a cancelled sweep's lease cancels the run.
#[test]
fn expired_leases_are_failed_attempts_and_cancelled_sweeps_finish() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start("expiry", &["--lease-seconds", "1", "--max-attempts", "2"]);
    let claim = |name: &str| {
        let (code, v) = srv.post("/api/v1/leases", &srv.work, &json!({ "worker": name }));
        assert_eq!(code, 200, "{v}");
        v
    };
    let expire = || std::thread::sleep(Duration::from_millis(1300));
    let id = srv.submit(&json!({ "name": "e", "base": base(0.05),
                                  "grid": { "material.friction_pp": [0.1, 0.9] } }));
    let a = claim("a");
    expire();
    let b = claim("b");
    assert_eq!(a["run_id"], b["run_id"], "the lost run is queued again");
    let run = srv.get(&format!("/api/v1/runs/{}", a["run_id"]));
    assert_eq!(
        (run["failures"].clone(), run["attempts"].clone()),
        (json!(1), json!(2)),
        "{run}"
    );
    expire();
    let c = claim("c");
    assert_ne!(
        c["run_id"], a["run_id"],
        "two lost leases: the run is failed, not leased again"
    );
    let run = srv.get(&format!("/api/v1/runs/{}", a["run_id"]));
    assert_eq!(run["state"], "failed", "{run}");
    assert_eq!(run["failures"], 2, "{run}");
    assert!(
        run["last_error"]
            .as_str()
            .unwrap()
            .contains("lease expired"),
        "{run}"
    );

    // Cancel while c holds the other run; c then gives it back: cancelled, the sweep finished.
    let (code, _) = srv.post(
        &format!("/api/v1/sweeps/{id}/cancel"),
        &srv.submit,
        &json!({}),
    );
    assert_eq!(code, 200);
    let lc = c["lease"].as_str().unwrap();
    let (code, v) = srv.post(
        &format!("/api/v1/leases/{lc}/release"),
        &srv.work,
        &json!({}),
    );
    assert_eq!(code, 200, "{v}");
    let v = srv.get(&format!("/api/v1/sweeps/{id}"));
    assert_eq!(
        (
            n(&v, "failed"),
            n(&v, "cancelled"),
            n(&v, "queued"),
            n(&v, "leased")
        ),
        (1, 1, 0, 0),
        "{v}"
    );
    assert_eq!(v["finished"], true, "{v}");

    // A fail after the cancel cancels too.
    let id2 = srv.submit(&json!({ "name": "f", "base": base(0.05) }));
    let d = claim("d");
    srv.post(
        &format!("/api/v1/sweeps/{id2}/cancel"),
        &srv.submit,
        &json!({}),
    );
    let ld = d["lease"].as_str().unwrap();
    let (code, v) = srv.post(
        &format!("/api/v1/leases/{ld}/fail"),
        &srv.work,
        &json!({ "error": "x" }),
    );
    assert_eq!((code, v["state"].clone()), (200, json!("cancelled")), "{v}");

    // And so does an expiry: the holder vanished after the cancel.
    let id3 = srv.submit(&json!({ "name": "g", "base": base(0.06) }));
    claim("e");
    srv.post(
        &format!("/api/v1/sweeps/{id3}/cancel"),
        &srv.submit,
        &json!({}),
    );
    expire();
    let (code, _) = srv
        .http(
            "POST",
            "/api/v1/leases",
            Some(&srv.work),
            Some("{\"worker\":\"f\"}"),
        )
        .unwrap();
    assert_eq!(code, 204, "nothing left to lease");
    for sweep in [id2, id3] {
        let v = srv.get(&format!("/api/v1/sweeps/{sweep}"));
        assert_eq!(
            (n(&v, "cancelled"), v["finished"].clone()),
            (1, json!(true)),
            "{v}"
        );
    }
}

/// Faults 10 and 12: a heartbeat's progress is checked (a negative step count once gave a
/// sweep progress of -50), worker names are bounded, and no lease token reaches the log.
#[test]
fn impossible_progress_and_names_are_refused_and_leases_stay_out_of_the_log() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start("progress", &[]);
    let id = srv.submit(&json!({ "name": "p", "base": base(0.05) }));
    // Fault 11 (in part): unknown run filters and states are refused, not answered empty.
    for (query, field) in [
        ("material.frction_pp=0.3", "material.frction_pp"),
        ("state=finished", "state"),
    ] {
        let (code, body) = srv
            .http(
                "GET",
                &format!("/api/v1/runs?sweep={id}&{query}"),
                Some(&srv.submit),
                None,
            )
            .unwrap();
        let v: Value = serde_json::from_str(&body).unwrap();
        assert_eq!(
            (code, v["field"].clone()),
            (422, json!(field)),
            "{query}: {body}"
        );
    }
    let page = srv.get(&format!("/api/v1/runs?sweep={id}&limit=1&state=queued"));
    assert_eq!(
        (
            page["total"].clone(),
            page["items"].as_array().unwrap().len()
        ),
        (json!(1), 1),
        "{page}"
    );
    let filtered = srv.get(&format!("/api/v1/runs?sweep={id}&intruder.velocity=0.05"));
    assert_eq!(filtered["total"], 1, "{filtered}");
    let long = "w".repeat(1000);
    let (code, v) = srv.post("/api/v1/leases", &srv.work, &json!({ "worker": long }));
    assert_eq!((code, v["field"].clone()), (422, json!("worker")), "{v}");
    let (code, v) = srv.post(
        "/api/v1/leases",
        &srv.work,
        &json!({ "worker": "a", "threads": 0 }),
    );
    assert_eq!((code, v["field"].clone()), (422, json!("threads")), "{v}");
    // A worker of another build claims only runs queued for its own solver version.
    let (code, v) = srv.post(
        "/api/v1/leases",
        &srv.work,
        &json!({ "worker": "a", "solver_versions": [] }),
    );
    assert_eq!(
        (code, v["field"].clone()),
        (422, json!("solver_versions")),
        "{v}"
    );
    let (code, _) = srv.post(
        "/api/v1/leases",
        &srv.work,
        &json!({ "worker": "old", "solver_versions": ["demsweep-dem-0"] }),
    );
    assert_eq!(code, 204, "no run is queued for another solver");
    let health = srv.get("/healthz");
    let (code, lease) = srv.post(
        "/api/v1/leases",
        &srv.work,
        &json!({ "worker": "a", "solver_versions": [health["solver_version"]] }),
    );
    assert_eq!(code, 200, "{lease}");
    let token = lease["lease"].as_str().unwrap().to_string();
    let beat = |body: Value| {
        srv.post(
            &format!("/api/v1/leases/{token}/heartbeat"),
            &srv.work,
            &body,
        )
    };
    for (body, field) in [
        (json!({ "steps_done": -1000 }), "steps_done"),
        (json!({ "steps_done": 10, "steps_total": 5 }), "steps_done"),
        (json!({ "target_depth_m": -0.001 }), "target_depth_m"),
        (json!({ "eta_s": -1.0 }), "eta_s"),
    ] {
        let (code, v) = beat(body.clone());
        assert_eq!(
            (code, v["field"].clone()),
            (422, json!(field)),
            "{body}: {v}"
        );
    }
    // still above the surface: a negative depth is a real one
    let (code, v) = beat(json!({ "steps_done": 5, "steps_total": 10, "depth_m": -0.003 }));
    assert_eq!((code, v["action"].clone()), (200, json!("continue")), "{v}");
    let v = srv.get(&format!("/api/v1/sweeps/{id}"));
    let progress = v["progress"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&progress), "{v}");
    // Fault 7: a result that is not a whole run is refused before it can answer later sweeps.
    let record = json!({
        "grains": 1800, "steps": 50000, "dt_s": 7.6e-6, "solid_fraction": 0.59,
        "surface_z_m": 0.02, "inertial_number": 0.01, "inertial_warning": true,
        "solver_version": "x", "spec_hash": "x", "neighbor_rebuilds": 3,
        "effective_restitution": 0.5,
        "bed": { "grains": 1800, "preparation": "poured", "preparation_friction": 0.5,
                 "solid_fraction": 0.59, "fill_height_m": 0.022, "wall_weight_share": 0.1,
                 "settle_steps": 1000, "pours": 1, "ke_over_pe": 1e-7, "at_rest": true,
                 "max_displacement_m": null },
        "wall_s": 1.0, "particle_steps_per_s": 1e7, "threads": 1, "bed_source": "Cache",
        "bed_wall_s": 0.0, "resumed": false
    });
    let header = "depth_m,f_bottom_n,f_lat_normal_n,f_lat_tangential_n,f_lateral_z_n,f_total_z_n,f_rim_z_n\n";
    let half = format!("{header}-0.001,0,0,0,0,0,0\n0.002,1,0,0,0,1,0\n");
    for curve in [header.to_string(), half] {
        let (code, v) = srv.post(
            &format!("/api/v1/leases/{token}/complete"),
            &srv.work,
            &json!({ "curve_csv": curve, "record": record }),
        );
        assert_eq!((code, v["field"].clone()), (422, json!("curve_csv")), "{v}");
    }
    let mut dense = record.clone();
    dense["solid_fraction"] = json!(0.9);
    let whole: String = (0..=36)
        .map(|k| format!("{},1,0,0,0,1,0\n", -0.001 + k as f64 * 0.00025))
        .collect();
    let (code, v) = srv.post(
        &format!("/api/v1/leases/{token}/complete"),
        &srv.work,
        &json!({ "curve_csv": format!("{header}{whole}"), "record": dense }),
    );
    assert_eq!(
        (code, v["field"].clone()),
        (422, json!("record.solid_fraction")),
        "{v}"
    );
    // A result computed by another solver would be cached under the run's version.
    let run = srv.get(&format!("/api/v1/runs/{}", lease["run_id"]));
    let mut other = record.clone();
    other["spec_hash"] = run["spec_hash"].clone();
    other["solver_version"] = json!("demsweep-dem-0");
    let (code, v) = srv.post(
        &format!("/api/v1/leases/{token}/complete"),
        &srv.work,
        &json!({ "curve_csv": format!("{header}{whole}"), "record": other }),
    );
    assert_eq!(
        (code, v["field"].clone()),
        (422, json!("record.solver_version")),
        "{v}"
    );
    assert!(
        v["error"]
            .as_str()
            .unwrap()
            .contains(run["solver_version"].as_str().unwrap()),
        "the error names the run's version: {v}"
    );
    let run = srv.get(&format!("/api/v1/runs/{}", lease["run_id"]));
    assert_eq!(run["state"], "leased", "nothing was stored: {run}");

    let (code, v) = srv.post(
        &format!("/api/v1/leases/{token}/fail"),
        &srv.work,
        &json!({ "error": "x" }),
    );
    assert_eq!(code, 200, "{v}");
    let log = std::fs::read_to_string(srv.dir.join("server.log")).unwrap();
    assert!(
        log.contains("run attempt failed"),
        "the log is written: {log}"
    );
    assert!(!log.contains(&token), "a lease token is a secret: {log}");
}

/// Fault 8: a stored checkpoint that cannot be loaded (corrupt, or of another solver
/// version) is dropped and the run starts over from its bed, instead of failing every attempt.
#[test]
fn an_unusable_checkpoint_restarts_the_run_from_its_bed() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start("badckpt", &["--max-attempts", "1"]);
    let id = srv.submit(&json!({ "name": "b", "base": base(0.05) }));
    let (code, lease) = srv.post("/api/v1/leases", &srv.work, &json!({ "worker": "x" }));
    assert_eq!(code, 200, "{lease}");
    let token = lease["lease"].as_str().unwrap();
    let (code, body) = srv
        .http(
            "PUT",
            &format!("/api/v1/leases/{token}/checkpoint?steps_done=10"),
            Some(&srv.work),
            Some("not a checkpoint at all"),
        )
        .unwrap();
    assert_eq!(code, 204, "{body}");
    let (code, v) = srv.post(
        &format!("/api/v1/leases/{token}/release"),
        &srv.work,
        &json!({}),
    );
    assert_eq!((code, v["state"].clone()), (200, json!("queued")), "{v}");
    let _w = srv.worker("w", &[]);
    let v = srv.wait_sweep(id, 120, all_settled);
    assert_eq!(n(&v, "done"), 1, "{v}");
    let run = &srv.runs(id)[0];
    assert_eq!(run["failures"], 0, "{run}");
    let full = srv.get(&format!("/api/v1/runs/{}", run["id"]));
    assert_eq!(full["metrics"]["resumed"], false, "{full}");
    let log = std::fs::read_to_string(srv.dir.join("w.log")).unwrap();
    assert!(log.contains("checkpoint unusable"), "{log}");
}

/// One response read off a kept-alive connection: (status, lower-cased head, body).
fn read_response(s: &mut TcpStream) -> (u16, String, String) {
    let mut raw = Vec::new();
    let mut byte = [0u8; 1];
    while !raw.ends_with(b"\r\n\r\n") {
        assert_eq!(s.read(&mut byte).unwrap(), 1, "connection closed mid-head");
        raw.push(byte[0]);
    }
    let head = String::from_utf8_lossy(&raw).to_ascii_lowercase();
    let len: usize = head
        .lines()
        .find_map(|l| l.strip_prefix("content-length:"))
        .map_or(0, |v| v.trim().parse().unwrap());
    let mut body = vec![0u8; len];
    s.read_exact(&mut body).unwrap();
    let status = head.split_whitespace().nth(1).unwrap().parse().unwrap();
    (status, head, String::from_utf8_lossy(&body).to_string())
}

/// Fault 9: a body that arrives in a second packet, on a route that needs none or after an
/// early 401, once made the server drop the kept-alive connection without a word. Now the
/// body is read (the connection serves the next request) or the answer says `close`.
#[test]
fn a_late_body_keeps_the_connection_usable_or_closes_it_openly() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start("keepalive", &[]);
    let id = srv.submit(&json!({ "name": "k", "base": base(0.05) }));
    let send = |s: &mut TcpStream, head: String, body: &str| {
        s.write_all(head.as_bytes()).unwrap();
        s.flush().unwrap();
        std::thread::sleep(Duration::from_millis(150));
        s.write_all(body.as_bytes()).unwrap();
    };
    let request = |path: &str, token: Option<&str>, body: &str| {
        let auth = token.map_or(String::new(), |t| format!("Authorization: Bearer {t}\r\n"));
        format!(
            "POST {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n{auth}Content-Type: application/json\r\n\
             Content-Length: {}\r\n\r\n",
            body.len()
        )
    };
    let mut s = TcpStream::connect(("127.0.0.1", srv.port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    let body = "{\"reason\": \"a body the route does not need\"}";
    send(
        &mut s,
        request(
            &format!("/api/v1/sweeps/{id}/cancel"),
            Some(&srv.submit),
            body,
        ),
        body,
    );
    let (code, _, text) = read_response(&mut s);
    assert_eq!(code, 200, "{text}");
    s.write_all(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        .unwrap();
    let (code, _, text) = read_response(&mut s);
    assert_eq!(
        code, 200,
        "the same connection serves the next request: {text}"
    );

    let mut s = TcpStream::connect(("127.0.0.1", srv.port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(20))).unwrap();
    send(&mut s, request("/api/v1/sweeps", None, body), body);
    let (code, head, _) = read_response(&mut s);
    assert_eq!(code, 401);
    assert!(head.contains("connection: close"), "{head}");
}

/// Specs a worker could never finish (a 100 m box, v = 1e-300 m/s, a time step of 1e-300 of
/// the critical one, a bed whose settle alone is beyond the budget) are refused at submit with
/// the field, the estimate and the server flag, and nothing is queued; moduli, densities,
/// velocities and friction beyond their physical bounds are refused by the spec's rules.
#[test]
fn runs_beyond_the_servers_budget_are_refused_at_submit() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    // 1e11 particle-steps a run: the stiff, light case below presses in 7.9e10 and settles
    // in 8.0e10 (`submit --dry-run`), so only its settle puts it over
    let srv = Server::start(
        "budget",
        &[
            "--max-grains-per-run",
            "1e6",
            "--max-sweep-bytes",
            "200000",
            "--max-particle-steps-per-run",
            "1e11",
        ],
    );
    let cases = [
        (
            json!({ "bed": { "width": 100.0, "length": 100.0 } }),
            "bed",
            "--max-grains-per-run",
        ),
        (
            json!({ "intruder": { "velocity": 1e-300 } }),
            "intruder.velocity",
            "particle-steps",
        ),
        (
            json!({ "solver": { "time_step_factor": 1e-300 } }),
            "intruder.velocity",
            "time_step_factor",
        ),
        // beyond the physical bounds, refused by the spec's rules before any estimate
        (
            json!({ "material": { "youngs_modulus": 1.7e308 } }),
            "base.material.youngs_modulus",
            "physical range",
        ),
        (
            json!({ "material": { "density": 5e-324 } }),
            "base.material.density",
            "physical range",
        ),
        (
            json!({ "intruder": { "velocity": 1e5 } }),
            "base.intruder.velocity",
            "at most 10 m/s",
        ),
        (
            json!({ "material": { "friction_pp": 1e9 } }),
            "base.material.friction_pp",
            "at most 10",
        ),
        // within bounds, the bed's settle counts in the budget: a stiff, light material
        // settles in many short steps
        (
            json!({ "material": { "youngs_modulus": 1e12, "density": 1.0 } }),
            "bed",
            "settling the bed",
        ),
    ];
    for (change, field, says) in cases {
        let mut spec = base(0.05);
        for (table, fields) in change.as_object().unwrap() {
            for (k, v) in fields.as_object().unwrap() {
                spec[table][k] = v.clone();
            }
        }
        let (code, v) = srv.post(
            "/api/v1/sweeps",
            &srv.submit,
            &json!({ "name": "b", "base": spec }),
        );
        assert_eq!(
            (code, v["field"].clone()),
            (422, json!(field)),
            "{change}: {v}"
        );
        assert!(v["rule"].as_str().unwrap().contains(says), "{change}: {v}");
    }
    // Fault 1: the bytes one submit stores are bounded (each run keeps its spec).
    let seeds: Vec<i64> = (1..=400).collect();
    let (code, v) = srv.post(
        "/api/v1/sweeps",
        &srv.submit,
        &json!({ "name": "many", "base": base(0.05), "grid": { "bed.seed": seeds } }),
    );
    assert_eq!((code, v["field"].clone()), (422, json!("grid")), "{v}");
    assert!(
        v["rule"].as_str().unwrap().contains("--max-sweep-bytes"),
        "{v}"
    );
    // a sweep that may grow (replicates up to 100 seeds) is held to its worst case
    let (code, v) = srv.post(
        "/api/v1/sweeps",
        &srv.submit,
        &json!({ "name": "grows", "base": base(0.05),
                 "grid": { "material.friction_pp": [0.1, 0.3, 0.5, 0.7, 0.9] },
                 "replicates": { "target": "h0", "rel_ci": 0.1, "min": 2, "max": 100 } }),
    );
    assert_eq!(
        (code, v["field"].clone()),
        (422, json!("replicates.max")),
        "{v}"
    );
    assert!(
        v["rule"].as_str().unwrap().contains("at worst 500 runs"),
        "{v}"
    );
    let v = srv.get("/api/v1/sweeps");
    assert_eq!(v["total"], 0, "nothing queued: {v}");
    // the paper's own bed is within the default budget
    let paper = json!({ "name": "p", "base": {} });
    let (code, v) = srv.post("/api/v1/sweeps", &srv.submit, &paper);
    assert_eq!(code, 422, "1.2e6 grains is above this server's 1e6: {v}");
    assert!(v["rule"].as_str().unwrap().contains("GB"), "{v}");
}

#[test]
fn replicates_are_queued_only_where_the_interval_is_still_too_wide() {
    // Two friction values on the tiny bed, seeds from 8, the target h0 (the paper's
    // definition) within ±80% (95%). Seeds 8–10 give h0/R̃ = 0.718, 0.500, 0.944 at μ = 0.8
    // (±76%: met at min = 3) and 0.667, 0.167, 0.555 at μ = 0.5 (±141%): only μ = 0.5 gets
    // more seeds, one at a time, and with seed 11 (0.611) it meets the target (±71%). With
    // `step = "planned"` the first three seeds' scatter asks for 5 at once
    // (t(0.975, 4) · 0.262 / √5 ≤ 0.8 · 0.463), and seed 12 runs although 4 were enough.
    // Real runs; the same spec gives the same numbers every time.
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start("replicates", &[]);
    let mut spec = base(0.05);
    spec["bed"]["seed"] = json!(8);
    let sweep = json!({ "name": "precise", "base": spec,
                        "grid": { "material.friction_pp": [0.5, 0.8] },
                        "replicates": { "target": "h0", "rel_ci": 0.8, "min": 3, "max": 5 } });
    let (code, v) = srv.post("/api/v1/sweeps", &srv.submit, &sweep);
    assert_eq!(
        (code, v["runs"].clone()),
        (201, json!(6)),
        "min seeds per point first: {v}"
    );
    let id = v["id"].as_i64().unwrap();
    let _w1 = srv.worker("w1", &[]);
    let _w2 = srv.worker("w2", &[]);
    let v = srv.wait_sweep(id, 300, all_settled);
    let runs = srv.runs(id);
    let seeds = |mu: f64| -> Vec<i64> {
        runs.iter()
            .filter(|r| r["params"]["material.friction_pp"] == json!(mu))
            .map(|r| r["params"]["bed.seed"].as_i64().unwrap())
            .collect()
    };
    assert_eq!(
        seeds(0.8),
        vec![8, 9, 10],
        "met at min: nothing more queued ({v})"
    );
    assert_eq!(
        seeds(0.5),
        vec![8, 9, 10, 11],
        "one more seed at a time, until met ({v})"
    );
    assert_eq!(n(&v, "done"), 7, "{v}");
    // The tables say which rows met their target.
    let t = srv.get(&format!(
        "/api/v1/tables/field?sweep={id}&field=material.friction_pp"
    ));
    let rows = t["series"][0]["rows"].as_array().unwrap();
    assert_eq!(rows[1]["value"], json!(0.8), "{t}");
    assert_eq!(rows[1]["target_met"], json!(true), "{t}");
    assert_eq!(rows[0]["target_met"], json!(true), "{t}");
    assert_eq!(rows[0]["h0_over_r"]["count"], json!(4), "{t}");
    // The same sweep again: every run, the extra seed included, comes from the cache.
    let (code, again) = srv.post("/api/v1/sweeps", &srv.submit, &sweep);
    assert_eq!(code, 201, "{again}");
    let id2 = again["id"].as_i64().unwrap();
    let v2 = srv.wait_sweep(id2, 60, all_settled);
    assert_eq!(n(&v2, "done"), 7, "{v2}");
    let again_runs = srv.runs(id2);
    assert_eq!(again_runs.len(), 7, "{v2}");
    assert!(
        again_runs.iter().all(|r| r["cached"] == json!(true)),
        "{again_runs:?}"
    );
    // Planned: the seeds the first round's scatter asks for, at once; only seed 12 is new.
    let mut planned = sweep.clone();
    planned["replicates"]["step"] = json!("planned");
    let (code, p) = srv.post("/api/v1/sweeps", &srv.submit, &planned);
    assert_eq!(code, 201, "{p}");
    let id3 = p["id"].as_i64().unwrap();
    let v3 = srv.wait_sweep(id3, 300, all_settled);
    let planned_runs = srv.runs(id3);
    let planned_seeds: Vec<(i64, bool)> = planned_runs
        .iter()
        .filter(|r| r["params"]["material.friction_pp"] == json!(0.5))
        .map(|r| {
            (
                r["params"]["bed.seed"].as_i64().unwrap(),
                r["cached"] == json!(true),
            )
        })
        .collect();
    assert_eq!(
        planned_seeds,
        vec![(8, true), (9, true), (10, true), (11, true), (12, false)],
        "{v3}"
    );
    // A seed axis beside [replicates] is refused with the field and the rule.
    let mut bad = sweep.clone();
    bad["grid"]["bed.seed"] = json!([1, 2]);
    assert_refused(&srv, &bad, "grid.\"bed.seed\"");
    let mut bad = sweep.clone();
    bad["replicates"]["rel_ci"] = json!(0.0);
    assert_refused(&srv, &bad, "replicates.rel_ci");
}

/// The database's size with its write-ahead log folded in: the server is stopped (a clean
/// shutdown checkpoints the log into the file), measured and started again.
fn settled_db_bytes(srv: &mut Server) -> u64 {
    assert!(
        srv.proc.as_mut().unwrap().sigterm_and_wait(30),
        "server did not stop"
    );
    let size = |p: PathBuf| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
    let bytes = size(srv.db.clone()) + size(srv.db.with_extension("db-wal"));
    srv.spawn();
    bytes
}

#[test]
fn a_resubmitted_sweep_stores_its_run_specs_once() {
    // Fault 1, storage: every run stored its full spec, so resubmitting a sweep of polygon
    // intruders wrote the same megabytes again each time. Specs are stored once per hash.
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut srv = Server::start("spec-dedupe", &[]);
    let mut spec = base(0.05);
    let vertices: Vec<[f64; 2]> = (0..64)
        .map(|i| {
            let t = i as f64 * std::f64::consts::TAU / 64.0;
            [0.0045 * t.cos(), 0.0045 * t.sin()]
        })
        .collect();
    spec["intruder"]["shape"] = json!("polygon");
    spec["intruder"]["vertices"] = json!(vertices);
    let seeds: Vec<i64> = (1..=400).collect();
    let sweep = json!({ "name": "polygons", "base": spec, "grid": { "bed.seed": seeds } });
    let empty = settled_db_bytes(&mut srv);
    let first = srv.submit(&sweep);
    let once = settled_db_bytes(&mut srv);
    let mut ids = vec![first];
    for _ in 0..5 {
        ids.push(srv.submit(&sweep));
    }
    let six = settled_db_bytes(&mut srv);
    let (first_growth, later_growth) = (once - empty, six - once);
    eprintln!(
        "database growth: first submit {first_growth} B, five resubmissions {later_growth} B"
    );
    assert!(
        first_growth > 1_000_000,
        "400 specs of 64 vertices are over 1 MB: the first submit grew the file by {first_growth} B"
    );
    assert!(
        later_growth < 2 * first_growth,
        "five resubmissions grew the file by {later_growth} B, the first submit by \
         {first_growth} B: the specs were stored again"
    );
    // every run still has its spec: the runs of the last copy lease the same spec as the first
    let a = srv.get(&format!("/api/v1/runs/{}", srv.runs(first)[7]["id"]));
    let b = srv.get(&format!("/api/v1/runs/{}", srv.runs(ids[5])[7]["id"]));
    assert_eq!(a["spec"], b["spec"], "{a}\n{b}");
    assert_eq!(a["spec"]["intruder"]["shape"], "polygon", "{a}");
}

#[test]
fn auth_roles_and_bad_sweeps_answer_4xx_naming_the_field_and_queue_nothing() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start(
        "auth",
        &["--max-runs-per-sweep", "10", "--max-body-bytes", "4096"],
    );
    let good = json!({ "name": "g", "base": base(0.05) });
    let body = good.to_string();
    assert_eq!(
        srv.http("POST", "/api/v1/sweeps", None, Some(&body))
            .unwrap()
            .0,
        401
    );
    assert_eq!(
        srv.http("GET", "/api/v1/sweeps", Some("ds_nope"), None)
            .unwrap()
            .0,
        401
    );
    assert_eq!(
        srv.http("POST", "/api/v1/sweeps", Some(&srv.work), Some(&body))
            .unwrap()
            .0,
        403
    );
    let (code, _) = srv.post("/api/v1/leases", &srv.submit, &json!({ "worker": "x" }));
    assert_eq!(code, 403, "a submit token cannot lease");

    let grid = |k: &str, v: Value| json!({ "name": "bad", "base": base(0.05), "grid": { k: v } });
    let cases: Vec<(Value, &str)> = vec![
        (json!({ "name": "x", "bogus": 1 }), "bogus"),
        (
            json!({ "name": "x", "base": { "bed": { "widht": 0.1 } } }),
            "widht",
        ),
        (json!({ "name": "" }), "name"),
        (grid("material.frction_pp", json!([0.1])), "frction_pp"),
        (
            grid("material.friction_pp", json!([0.1, -0.2])),
            "grid.\"material.friction_pp\"[1]",
        ),
        (
            grid("material.density", json!(["heavy"])),
            "grid.\"material.density\"[0]",
        ),
        (
            grid("intruder.radius", json!([0.003])),
            "grid.\"intruder.radius\"[0]",
        ),
        (
            json!({ "name": "x", "base": { "bed": { "d_max": 0.006 }, "intruder": { "radius": 0.005 } } }),
            "base.intruder.radius",
        ),
        (grid("bed.seed", json!((0..11).collect::<Vec<_>>())), "grid"),
        (
            grid("material.friction_pp", json!([])),
            "grid.\"material.friction_pp\"",
        ),
        (grid("bed.seed", json!(vec!["x".repeat(100); 50])), "body"),
    ];
    for (spec, field) in &cases {
        let (code, v) = srv.post("/api/v1/sweeps", &srv.submit, spec);
        assert!((400..500).contains(&code), "{spec}: {code} {v}");
        let named = v["field"].as_str().unwrap_or("");
        assert!(
            named.contains(field) || v["error"].as_str().unwrap_or("").contains(field),
            "{spec}: does not name {field}: {v}"
        );
    }
    // NaN only exists in TOML: the CLI path names the field too.
    let toml = srv.dir.join("nan.toml");
    std::fs::write(&toml, "name = \"n\"\n[base.material]\ndensity = nan\n").unwrap();
    let o = Command::new(&*BIN)
        .args([
            "submit",
            toml.to_str().unwrap(),
            "--server",
            &srv.url(),
            "--token",
            &srv.submit,
        ])
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(stderr.contains("material.density"), "{stderr}");

    let list = srv.get("/api/v1/sweeps");
    assert_eq!(list["total"], 0, "a bad sweep queued something: {list}");
    let (code, v) = srv.post("/api/v1/sweeps", &srv.submit, &good);
    assert_eq!((code, v["runs"].clone()), (201, json!(1)), "{v}");
}

/// A headless browser for the dashboard test: chromium if installed, else Debian's
/// package installed here (apt-get as root, or through `sudo -n`), so that the README's
/// `cargo test --release` sets up what it needs on a bare Debian machine.
fn find_or_install_chromium() -> &'static str {
    let find = || {
        ["chromium", "chromium-browser"].into_iter().find(|c| {
            Command::new(c)
                .arg("--version")
                .output()
                .is_ok_and(|o| o.status.success())
        })
    };
    if let Some(c) = find() {
        return c;
    }
    let root = Command::new("id")
        .arg("-u")
        .output()
        .is_ok_and(|o| String::from_utf8_lossy(&o.stdout).trim() == "0");
    let apt = |args: &[&str]| {
        let mut cmd = if root {
            Command::new("apt-get")
        } else {
            let mut c = Command::new("sudo");
            c.args(["-n", "apt-get"]);
            c
        };
        cmd.args(args)
            .env("DEBIAN_FRONTEND", "noninteractive")
            .stdout(Stdio::null())
            .status()
            .is_ok_and(|s| s.success())
    };
    let installed = apt(&["update", "-q"]) && apt(&["install", "-y", "-q", "chromium"]);
    find().unwrap_or_else(|| {
        panic!(
            "the dashboard test needs chromium and could not install it (apt-get {}): \
             apt-get install chromium",
            if installed { "ran" } else { "failed" }
        )
    })
}

/// The dashboard at `/`, in a real headless browser (Debian's chromium, installed by the
/// test itself when missing): the page loads, lists the sweep and its runs, and draws the run's curve and the
/// K(μ) chart from the live API.
#[test]
fn dashboard_in_a_headless_browser_shows_the_sweep_and_draws_the_charts() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let chromium = find_or_install_chromium();
    let srv = Server::start("dashboard", &[]);
    let id = srv.submit(&json!({ "name": "dash-sweep", "base": base(0.05),
                                  "grid": { "material.friction_pp": [0.3, 0.6] } }));
    let _w = srv.worker("w", &[]);
    let v = srv.wait_sweep(id, 180, all_settled);
    assert_eq!(n(&v, "done"), 2, "{v}");
    let profile = srv.dir.join("chromium-profile");
    let url = format!("{}/#token={}&sweep={id}", srv.url(), srv.submit);
    let o = Command::new(chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--virtual-time-budget=8000",
            "--dump-dom",
        ])
        .arg(format!("--user-data-dir={}", profile.display()))
        .arg(&url)
        .output()
        .unwrap();
    let dom = String::from_utf8_lossy(&o.stdout);
    assert!(dom.contains("dash-sweep"), "the sweep is listed: {dom}");
    assert!(
        dom.contains("friction_pp=0.6"),
        "its runs are listed: {dom}"
    );
    assert!(dom.contains("finished"), "{dom}");
    let curve = &dom[dom.find("id=\"curve\"").expect("curve chart")..];
    assert!(
        curve.contains("class=\"line\""),
        "the curve is drawn: {dom}"
    );
    let kmu = &dom[dom.find("id=\"kmu\"").expect("K(mu) chart")..];
    let kmu = &kmu[..kmu.find("</svg>").unwrap()];
    assert!(kmu.contains("paper, Eq. 10"), "{kmu}");
    assert!(kmu.contains("class=\"line\""), "Eq. 10 is drawn: {kmu}");
    assert!(
        dom.contains("no seed still to run"),
        "the sweep is finished: {dom}"
    );
    assert!(
        dom.contains("break of k(μ), 95% interval: all: no break yet (needs 4 or more values"),
        "two values of μ place no break, and the page says why: {dom}"
    );
    // Axis ticks are round numbers: evenly spaced by 1, 2 or 5 × 10^k.
    for chart in ["id=\"curve\"", "id=\"kmu\""] {
        let svg = &dom[dom.find(chart).unwrap()..];
        let svg = &svg[..svg.find("</svg>").unwrap()];
        for axis in ["xtick", "ytick"] {
            let ticks: Vec<f64> = svg
                .split(&format!("class=\"{axis}\""))
                .skip(1)
                .map(|t| {
                    let label = &t[t.find('>').unwrap() + 1..t.find("</text>").unwrap()];
                    label
                        .parse::<f64>()
                        .unwrap_or_else(|_| panic!("tick {label:?}"))
                })
                .collect();
            assert!(ticks.len() >= 3, "{chart} {axis}: {ticks:?}");
            let step = ticks[1] - ticks[0];
            let mantissa = step / 10f64.powf(step.log10().floor());
            assert!(
                [1.0, 2.0, 5.0].iter().any(|m| (mantissa - m).abs() < 1e-6),
                "{chart} {axis}: a step of {step} in {ticks:?}"
            );
            for w in ticks.windows(2) {
                assert!(
                    ((w[1] - w[0]) - step).abs() <= 1e-9 * step,
                    "{chart} {axis}: {ticks:?}"
                );
            }
        }
    }
}

/// The server process's peak resident memory so far (VmHWM), bytes.
fn peak_rss(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    let kb: u64 = status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap();
    kb * 1024
}

/// One binary PUT written in 1 MiB pieces, as a worker streams it; (status, body).
fn put_streamed(port: u16, path: &str, token: &str, data: &[u8]) -> (u16, String) {
    let mut s = TcpStream::connect(("127.0.0.1", port)).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(120))).unwrap();
    let head = format!(
        "PUT {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\
         Authorization: Bearer {token}\r\nContent-Type: application/octet-stream\r\n\
         Content-Length: {}\r\n\r\n",
        data.len()
    );
    s.write_all(head.as_bytes()).unwrap();
    for piece in data.chunks(1 << 20) {
        if s.write_all(piece).is_err() {
            break; // the server answered early (413) and closed
        }
    }
    let mut raw = Vec::new();
    let _ = s.read_to_end(&mut raw);
    let text = String::from_utf8_lossy(&raw).to_string();
    let status = text
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    (status, text)
}

/// Checkpoints are streamed into the database in chunks and out of it: a 64 MB upload round
/// trips byte for byte while the server's peak memory grows by far less than the upload, and
/// an upload over the limit is refused (413) without touching the stored one.
#[test]
fn checkpoints_stream_in_and_out_in_chunks() {
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start("chunks", &["--max-checkpoint-bytes", "70000000"]);
    let pid = srv.proc.as_ref().unwrap().0.id();
    srv.submit(&json!({ "name": "c", "base": base(0.05) }));
    let (code, lease) = srv.post("/api/v1/leases", &srv.work, &json!({ "worker": "w" }));
    assert_eq!(code, 200, "{lease}");
    let lease = lease["lease"].as_str().unwrap().to_string();
    let path = format!("/api/v1/leases/{lease}/checkpoint");
    // 64 MB that no compression or dedup could shrink: a xorshift stream
    let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
    let data: Vec<u8> = (0..64_000_000)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 24) as u8
        })
        .collect();
    let before = peak_rss(pid);
    let (code, text) = put_streamed(srv.port, &format!("{path}?steps_done=7"), &srv.work, &data);
    assert_eq!(code, 204, "{text}");
    let grew = peak_rss(pid).saturating_sub(before);
    assert!(
        grew < 32_000_000,
        "the server's peak memory grew by {grew} bytes for a 64 MB upload"
    );
    let fetch = || {
        reqwest::blocking::Client::new()
            .get(format!("{}{path}", srv.url()))
            .bearer_auth(&srv.work)
            .send()
            .unwrap()
            .bytes()
            .unwrap()
    };
    let back = fetch();
    assert_eq!(back.len(), data.len());
    assert!(back[..] == data[..], "the checkpoint came back changed");
    // over the limit: refused, and the stored checkpoint is still the first one
    let big = vec![7u8; 71_000_000];
    let (code, text) = put_streamed(srv.port, &path, &srv.work, &big);
    assert_eq!(code, 413, "{text}");
    assert!(
        fetch()[..] == data[..],
        "a refused upload changed the checkpoint"
    );
    // a second upload replaces the first; the first one's chunks are gone
    let (code, text) = put_streamed(srv.port, &path, &srv.work, &data[..5_000_000]);
    assert_eq!(code, 204, "{text}");
    assert_eq!(fetch().len(), 5_000_000);
}

#[test]
fn refinement_adds_values_where_k_bends_and_where_its_break_lies() {
    // μ 0.2 and 0.8 on the tiny bed with seeds 8 and 9, refined to 6 values of μ. Values are
    // added only when every run has ended: first the middle (two values: the widest
    // interval), then where k bends, then, from 4 values on (8 runs), the break of the two
    // lines of k(μ) beside the bend. Each value is run on both seeds (both lines of the grid).
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start("refine", &[]);
    let sweep = json!({ "name": "refined", "base": base(0.05),
                        "grid": { "material.friction_pp": [0.2, 0.8], "bed.seed": [8, 9] },
                        "refine": { "axis": "material.friction_pp", "max_points": 6 } });
    let (code, v) = srv.post("/api/v1/sweeps", &srv.submit, &sweep);
    assert_eq!((code, v["runs"].clone()), (201, json!(4)), "{v}");
    let id = v["id"].as_i64().unwrap();
    let _w1 = srv.worker("w1", &[]);
    let _w2 = srv.worker("w2", &[]);
    let v = srv.wait_sweep(id, 600, |v| {
        all_settled(v) && v["refined"].as_array().is_some_and(|a| a.len() == 4)
    });
    let refined = v["refined"].as_array().unwrap().clone();
    assert_eq!(
        refined[0],
        json!({ "value": 0.5, "reason": "bend" }),
        "two values: their middle first ({v})"
    );
    assert!(
        refined.iter().any(|r| r["reason"] == json!("break")),
        "the break is a candidate from 4 values on: {v}"
    );
    // every value lies inside the grid's range, at least 2% of it away from the others
    let mut values: Vec<f64> = vec![0.2, 0.8];
    for r in &refined {
        let x = r["value"].as_f64().unwrap();
        assert!(0.2 < x && x < 0.8, "{r}");
        assert!(
            values.iter().all(|y| (x - y).abs() >= 0.012),
            "{x} near {values:?}"
        );
        values.push(x);
    }
    // 6 values × 2 seeds; a tiny bed may fail to come to rest (one does here: E_kin/E_pot
    // 4.8e-6 at the time cap), which ends its run failed, not the refinement
    assert_eq!(
        n(&v, "done") + n(&v, "failed"),
        12,
        "6 values × 2 seeds: {v}"
    );
    assert!(n(&v, "done") >= 10, "{v}");
    let runs = srv.runs(id);
    for x in &values {
        let mut seeds: Vec<i64> = runs
            .iter()
            .filter(|r| r["params"]["material.friction_pp"].as_f64() == Some(*x))
            .map(|r| r["params"]["bed.seed"].as_i64().unwrap())
            .collect();
        seeds.sort();
        assert_eq!(seeds, vec![8, 9], "μ = {x}: both lines");
    }
    // the K(μ) table has the 6 values and the break of the 12 runs, with its interval
    let t = srv.get(&format!("/api/v1/tables/k-mu?sweep={id}"));
    let s = &t["series"][0];
    assert_eq!(s["rows"].as_array().unwrap().len(), 6, "{t}");
    let brk = &s["breaks"][0];
    assert_eq!(brk["basis"], json!("material"), "{t}");
    assert_eq!(
        brk["fit"]["n_runs"],
        json!(n(&v, "done")),
        "every fitted run: {t}"
    );
    let c = brk["fit"]["at"].as_f64().unwrap();
    assert!((0.2..=0.8).contains(&c), "{brk}");
    // The same sweep again: the same values are added, every run that has a result from the
    // cache (a failed run has none: it runs, and fails, again).
    let id2 = srv.submit(&sweep);
    let v2 = srv.wait_sweep(id2, 300, |v| {
        all_settled(v) && v["refined"].as_array().is_some_and(|a| a.len() == 4)
    });
    assert_eq!(v2["refined"], v["refined"], "{v2}");
    let again = srv.runs(id2);
    assert_eq!(again.len(), 12, "{v2}");
    let fresh = again.iter().filter(|r| r["cached"] != json!(true)).count();
    assert_eq!(fresh as i64, n(&v, "failed"), "{again:?}");
    // An axis that is not in the grid, or takes no numbers, is refused with its field.
    let mut bad = sweep.clone();
    bad["refine"]["axis"] = json!("material.density");
    assert_refused(&srv, &bad, "refine.axis");
    let mut bad = sweep.clone();
    bad["refine"]["max_points"] = json!(1);
    assert_refused(&srv, &bad, "refine.max_points");
}

#[test]
fn a_seed_lost_to_expired_leases_is_replaced_by_the_next_seed() {
    // Two seeds of one point, each lost twice to a worker that vanished (--max-attempts 2):
    // when the second fails for good, no seed of the point is open and none finished, so the
    // point is decided again and its next seed (index 2, seed 7) is queued. No run simulates.
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start(
        "expiry-replicates",
        &["--lease-seconds", "1", "--max-attempts", "2"],
    );
    let id = srv.submit(&json!({ "name": "lost", "base": base(0.05),
                                  "grid": { "material.friction_pp": [0.5] },
                                  "replicates": { "target": "h0", "rel_ci": 0.3, "min": 2, "max": 3 } }));
    let claim = |name: &str| {
        let (code, v) = srv.post("/api/v1/leases", &srv.work, &json!({ "worker": name }));
        (code, v)
    };
    let expire = || std::thread::sleep(Duration::from_millis(1300));
    let mut leased = Vec::new();
    for name in ["a", "b", "c", "d"] {
        let (code, v) = claim(name);
        assert_eq!(code, 200, "{name}: {v}");
        leased.push(v["spec"]["bed"]["seed"].as_i64().unwrap());
        expire();
    }
    assert_eq!(leased, vec![5, 5, 6, 6], "each seed leased twice, in order");
    // the server's reaper (or the next claim) ends the second seed's last lease, and the
    // point is decided again without any worker asking
    let v = srv.wait_sweep(id, 30, |v| n(v, "failed") == 2 && n(v, "queued") == 1);
    assert_eq!((n(&v, "failed"), n(&v, "queued")), (2, 1), "{v}");
    let (code, next) = claim("f");
    assert_eq!(code, 200, "{next}");
    assert_eq!(
        next["spec"]["bed"]["seed"],
        json!(7),
        "the point's next seed: {next}"
    );
}

#[test]
fn a_cancelled_run_abandons_its_bed_and_the_worker_moves_on() {
    // A run of a sweep that is cancelled while its bed (18,000 grains, minutes of settling)
    // is still being poured stops at the bed's next rest check: the worker stores no bed for
    // it and takes the next sweep's run at once.
    let _g = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let srv = Server::start("cancel-bed", &[]);
    let cache = srv.dir.join("beds");
    let big = json!({ "bed": { "width": 0.1, "length": 0.1, "height": 0.06, "seed": 3 },
                      "intruder": { "radius": 0.01, "height": 0.025, "velocity": 0.05 } });
    let a = srv.submit(&json!({ "name": "big", "base": big, "grid": {} }));
    let _w = srv.worker("w", &["--bed-cache", cache.to_str().unwrap()]);
    srv.wait_sweep(a, 60, |v| n(v, "leased") == 1);
    std::thread::sleep(Duration::from_secs(2));
    let (code, _) = srv.post(
        &format!("/api/v1/sweeps/{a}/cancel"),
        &srv.submit,
        &json!({}),
    );
    assert_eq!(code, 200);
    let b = srv.submit(&json!({ "name": "small", "base": base(0.05), "grid": {} }));
    let v = srv.wait_sweep(b, 120, all_settled);
    assert_eq!(n(&v, "done"), 1, "{v}");
    let beds: Vec<_> = std::fs::read_dir(&cache)
        .unwrap()
        .filter_map(Result::ok)
        .filter(|e| e.path().extension().is_some_and(|x| x == "bed"))
        .collect();
    assert_eq!(
        beds.len(),
        1,
        "only the small run's bed is stored: {beds:?}"
    );
    let va = srv.get(&format!("/api/v1/sweeps/{a}"));
    assert_eq!(n(&va, "cancelled"), 1, "{va}");
}
