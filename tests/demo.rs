//! `demsweep demo --quick` end to end: the real binary starts its server and workers, runs
//! the quick sweep, prints the K(μ) table and writes a report whose table has finite K.

use std::path::PathBuf;
use std::process::Command;

#[test]
fn quick_demo_runs_to_the_end_and_writes_a_report() {
    let dir =
        PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("demo-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let o = Command::new(env!("CARGO_BIN_EXE_demsweep"))
        .args(["demo", "--quick", "--dir", dir.to_str().unwrap()])
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("K(μ) table"), "{stdout}");
    // stdout is a pipe here, as in `demsweep demo > demo.log`: plain progress lines in it
    assert!(
        stdout
            .lines()
            .any(|l| l.starts_with("progress: ") && l.contains("runs done after")),
        "{stdout}"
    );
    let report = dir.join("report");
    let html = std::fs::read_to_string(report.join("index.html")).unwrap();
    assert!(html.contains("<svg") && html.contains("K(μ)"));
    for f in [
        "bottom_force.svg",
        "bottom_force.png",
        "collapse.svg",
        "k_mu_bulk.svg",
    ] {
        assert!(report.join(f).exists(), "{f} missing");
    }
    // one row per μ, each with a finite mean K
    let csv = std::fs::read_to_string(report.join("k_mu.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| h.starts_with(name)).unwrap();
    let (mu, k) = (col("mu_pp"), col("K_mean"));
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 2, "{csv}");
    for r in &rows {
        let kv: f64 = r[k].parse().unwrap_or(f64::NAN);
        assert!(kv.is_finite(), "μ = {}: K = {}", r[mu], r[k]);
    }
    // the demo's processes are gone: a second run reuses every result at once
    let o = Command::new(env!("CARGO_BIN_EXE_demsweep"))
        .args(["demo", "--quick", "--dir", dir.to_str().unwrap()])
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(o.status.success());
    let again = String::from_utf8_lossy(&o.stdout);
    assert!(again.contains("K(μ) table"), "{again}");
}
