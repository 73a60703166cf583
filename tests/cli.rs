//! Black-box tests of `demsweep run`: the real binary on small beds.

use std::process::Command;
use std::time::{Duration, Instant};

mod common;
use common::{bed_cache, demsweep, write, BIN, SMALL};

#[test]
fn bad_specs_exit_nonzero_naming_the_field_and_write_nothing() {
    let dir = common::temp_dir("cli", "bad");
    let cases = [
        ("[bed]\nwidht = 0.3\n", "widht"),
        ("[material]\ndensity = nan\n", "material.density"),
        ("[bed]\nd_max = -0.004\n", "bed.d_max"),
        ("[bed]\nd_min = 0.005\n", "bed.d_min"),
        ("[intruder]\nradius = 0.004\n", "intruder.radius"),
        ("[bed]\nwidth = 0.05\n", "intruder.radius"),
        (
            "[intruder]\nshape = \"polygon\"\nvertices = [[0,0],[2,0],[1,0.3],[2,2],[0,2]]\n",
            "intruder.vertices",
        ),
        ("[material]\nfriction_pp = -0.2\n", "material.friction_pp"),
    ];
    for (k, (text, field)) in cases.iter().enumerate() {
        let spec = write(&dir, &format!("bad{k}.toml"), text);
        let out = dir.join(format!("out{k}"));
        let o = demsweep(&[
            "run",
            "--spec",
            spec.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{text}: should fail");
        assert!(
            stderr.contains(field),
            "{text}: stderr does not name {field}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(
            !out.exists(),
            "{text}: a failed spec must not create {}",
            out.display()
        );
    }
}

/// A bench skin outside the spec's rules is refused before any bed is prepared or loaded.
#[test]
fn bench_refuses_a_bad_skin_naming_the_field() {
    let cache = common::temp_dir("cli", "bench-skin");
    for (skin, rule) in [("0.01", "at most bed.d_max"), ("0", "must be > 0")] {
        let o = demsweep(&[
            "bench",
            &format!("--skin={skin}"),
            "--bed-cache",
            cache.to_str().unwrap(),
        ]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "skin {skin}: should fail");
        assert!(
            stderr.contains("solver.skin") && stderr.contains(rule),
            "skin {skin}: {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert_eq!(
            std::fs::read_dir(&cache).map(|d| d.count()).unwrap_or(0),
            0,
            "skin {skin}: no bed may be built"
        );
    }
}

#[test]
fn run_writes_curve_and_run_json() {
    let dir = common::temp_dir("cli", "run");
    let spec = write(&dir, "small.toml", SMALL);
    let out = dir.join("out");
    let o = demsweep(&[
        "run",
        "--spec",
        spec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--threads",
        "2",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let summary = String::from_utf8_lossy(&o.stdout);
    assert!(summary.starts_with("done:"), "{summary}");
    let csv = std::fs::read_to_string(out.join("curve.csv")).unwrap();
    assert!(csv.starts_with(
        "depth_m,f_bottom_n,f_lat_normal_n,f_lat_tangential_n,f_lateral_z_n,f_total_z_n,f_rim_z_n\n"
    ));
    assert!(csv.lines().count() > 20);
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    for key in [
        "grains",
        "steps",
        "dt_s",
        "wall_s",
        "particle_steps_per_s",
        "solid_fraction",
        "surface_z_m",
        "inertial_number",
        "solver_version",
        "spec_hash",
    ] {
        assert!(!run[key].is_null(), "run.json lacks {key}: {run}");
    }
    assert!(run["grains"].as_u64().unwrap() > 300);
    // a poured bed (friction on while it settles); the 26 mm box's interior is only
    // 5 grains across, so its fraction sits below a wide bed's 0.59
    let phi = run["solid_fraction"].as_f64().unwrap();
    assert!((0.52..0.63).contains(&phi), "phi {phi}");
    for key in [
        "fill_height_m",
        "wall_weight_share",
        "preparation",
        "at_rest",
    ] {
        assert!(
            !run["bed"][key].is_null(),
            "run.json's bed lacks {key}: {run}"
        );
    }
    assert_eq!(run["bed"]["preparation"], "poured");
    assert!(!out.join("checkpoint.bin").exists());

    // fit.json is written beside the curve, and `demsweep fit` gives the same analysis
    let fit_json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("fit.json")).unwrap()).unwrap();
    let curve = out.join("curve.csv");
    let plot = dir.join("fit.svg");
    for model in ["linear", "semilog", "loglog"] {
        let o = demsweep(&[
            "fit",
            curve.to_str().unwrap(),
            "--spec",
            spec.to_str().unwrap(),
            "--model",
            model,
            "--plot",
            plot.to_str().unwrap(),
        ]);
        assert!(
            o.status.success(),
            "{model}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let fit: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        for key in ["h0_over_r", "slope", "f0", "r2_first", "r2_second"] {
            assert!(
                fit[key].as_f64().is_some_and(f64::is_finite),
                "{model} {key}: {fit}"
            );
        }
        assert_eq!(fit["model"], model);
        if model == "linear" {
            assert_eq!(fit["h0_over_r"], fit_json["h0_over_r"]);
            assert_eq!(
                fit["solid_fraction"], run["solid_fraction"],
                "phi from run.json"
            );
        }
    }
    assert!(std::fs::read_to_string(&plot).unwrap().contains("<svg"));

    // a table over the run folder
    let o = demsweep(&["table", "k-mu", out.to_str().unwrap(), "--format", "csv"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(String::from_utf8_lossy(&o.stdout).contains("0.5"));
}

#[test]
fn fit_of_a_broken_curve_exits_3_with_a_reason() {
    let dir = common::temp_dir("cli", "fit-bad");
    let spec = write(&dir, "small.toml", SMALL);
    let cases = [
        ("empty.csv", String::new()),
        ("header.csv", "a,b,c\n1,2,3\n".to_string()),
        (
            "nan.csv",
            "depth_m,f_bottom_n,f_lat_normal_n,f_lat_tangential_n,f_lateral_z_n,f_total_z_n,f_rim_z_n\n0.001,NaN,0,0,0,0,0\n"
                .to_string(),
        ),
        (
            "two.csv",
            "depth_m,f_bottom_n,f_lat_normal_n,f_lat_tangential_n,f_lateral_z_n,f_total_z_n,f_rim_z_n\n0.001,1,0,0,0,1,0\n0.002,2,0,0,0,2,0\n"
                .to_string(),
        ),
    ];
    for (name, text) in cases {
        let curve = write(&dir, name, &text);
        let o = demsweep(&[
            "fit",
            curve.to_str().unwrap(),
            "--spec",
            spec.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(3), "{name}");
        let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert!(
            v["error"].as_str().is_some_and(|r| !r.is_empty()),
            "{name}: {v}"
        );
    }
}

/// A run killed after writing a checkpoint, resumed with `--resume`, ends with the same
/// curve, byte for byte, as a run that never stopped.
#[test]
fn killed_run_resumed_from_its_checkpoint_gives_the_same_curve() {
    let dir = common::temp_dir("cli", "resume");
    let spec = write(
        &dir,
        "small.toml",
        &SMALL.replace("velocity = 0.05", "velocity = 0.02"),
    );
    let spec = spec.to_str().unwrap();
    let straight = dir.join("straight");
    let o = demsweep(&[
        "run",
        "--spec",
        spec,
        "--out",
        straight.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let killed = dir.join("killed");
    let mut child = Command::new(BIN)
        .args([
            "run",
            "--spec",
            spec,
            "--out",
            killed.to_str().unwrap(),
            "--quiet",
            "--checkpoint-every",
            "0.2",
        ])
        .env("DEMSWEEP_BED_CACHE", bed_cache())
        .spawn()
        .unwrap();
    let checkpoint = killed.join("checkpoint.bin");
    let t0 = Instant::now();
    while !checkpoint.exists() {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no checkpoint written"
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before a checkpoint"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!killed.join("curve.csv").exists());

    let resumed = dir.join("resumed");
    let o = demsweep(&[
        "run",
        "--spec",
        spec,
        "--out",
        resumed.to_str().unwrap(),
        "--quiet",
        "--resume",
        checkpoint.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let a = std::fs::read(straight.join("curve.csv")).unwrap();
    let b = std::fs::read(resumed.join("curve.csv")).unwrap();
    assert_eq!(a, b, "resumed curve differs");
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(resumed.join("run.json")).unwrap()).unwrap();
    assert_eq!(run["resumed"], serde_json::Value::Bool(true));
}

/// The user's first run, exactly as the README gives it: `jobs/tiny.toml`, then its fit.
#[test]
fn tiny_job_runs_and_fits_with_finite_numbers() {
    let dir = common::temp_dir("cli", "tiny");
    let job = concat!(env!("CARGO_MANIFEST_DIR"), "/jobs/tiny.toml");
    let out = dir.join("out");
    let o = demsweep(&[
        "run",
        "--spec",
        job,
        "--out",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    assert!(
        run["grains"].as_u64().unwrap() <= 2000,
        "tiny means at most 2,000 grains"
    );
    let curve = out.join("curve.csv");
    let o = demsweep(&["fit", curve.to_str().unwrap(), "--spec", job]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
    let fit: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for key in [
        "h0_over_r",
        "slope",
        "k_lg",
        "k_lg_bulk",
        "r2_first",
        "r2_second",
    ] {
        assert!(
            fit[key].as_f64().is_some_and(f64::is_finite),
            "{key}: {fit}"
        );
    }
    assert!(
        fit["slope"].as_f64().unwrap() > 0.0,
        "the force grows with depth: {fit}"
    );
}

/// A settled bed goes out as a packing and comes back in: `export bed` writes CSV and a
/// LIGGGHTS dump; a spec with `bed.packing` (relative to the spec file) and
/// `packing_mode = "check"` starts from either, finds it at rest, and penetrates it. A packing
/// that does not fit the box or does not parse is refused naming the file and the grain or
/// line, and nothing is written.
#[test]
fn packings_go_out_and_come_back_in() {
    let dir = common::temp_dir("cli", "packing");
    let spec = write(&dir, "small.toml", SMALL);
    let exported = dir.join("bed");
    let o = demsweep(&[
        "export",
        "bed",
        spec.to_str().unwrap(),
        exported.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let csv = std::fs::read_to_string(exported.join("packing.csv")).unwrap();
    let dump = std::fs::read_to_string(exported.join("packing.dump")).unwrap();
    assert!(csv.starts_with("id,x_m,y_m,z_m,radius_m\n"));
    assert!(dump.contains("ITEM: ATOMS id type x y z radius\n"));
    assert_eq!(csv.lines().count(), dump.lines().count() - 8);
    let check = "packing_mode = \"check\"\n[intruder]";
    for file in ["bed/packing.csv", "bed/packing.dump"] {
        let text = SMALL.replace("[intruder]", &format!("packing = \"{file}\"\n{check}"));
        let from = write(&dir, "from.toml", &text);
        let out = dir.join(format!("out-{}", file.replace('/', "-")));
        let o = demsweep(&[
            "run",
            "--spec",
            from.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(
            o.status.success(),
            "{file}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let run: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
        assert_eq!(run["bed"]["preparation"], "packing", "{run}");
        assert_eq!(run["bed"]["at_rest"], true, "{run}");
        assert_eq!(
            run["grains"].as_u64().unwrap() as usize,
            csv.lines().count() - 1
        );
        assert!(run["bed"]["max_displacement_m"].as_f64().unwrap() < 0.00025);
    }
    // a packing that does not fit the box, or does not parse
    write(
        &dir,
        "outside.csv",
        "x_m,y_m,z_m,radius_m\n0.02,0,0.01,0.0015\n",
    );
    write(
        &dir,
        "broken.csv",
        "x_m,y_m,z_m,radius_m\n0,0,0.01,0.0015\n0,0,zz,0.0015\n",
    );
    for (file, says) in [("outside.csv", "grain 0"), ("broken.csv", "line 3")] {
        let text = SMALL.replace("[intruder]", &format!("packing = \"{file}\"\n[intruder]"));
        let bad = write(&dir, "bad.toml", &text);
        let out = dir.join("out-bad");
        let o = demsweep(&[
            "run",
            "--spec",
            bad.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success());
        assert!(stderr.contains(file) && stderr.contains(says), "{stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
        assert!(!out.join("curve.csv").exists());
    }
}

/// `export liggghts` writes a whole deck: every placeholder filled, the spec's numbers in
/// it, run.sh executable; with --with-bed also demsweep's packing as a read_data file.
#[test]
fn liggghts_export_writes_a_complete_deck() {
    let dir = common::temp_dir("cli", "liggghts");
    let spec = write(
        &dir,
        "small.toml",
        &SMALL.replace("seed = 5", "seed = 5\n[material]\nfriction_pp = 0.3"),
    );
    let out = dir.join("deck");
    let o = demsweep(&[
        "export",
        "liggghts",
        spec.to_str().unwrap(),
        out.to_str().unwrap(),
        "--with-bed",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for name in [
        "in.settle",
        "in.settle_packing",
        "in.penetrate",
        "run.sh",
        "demsweep_liggghts.py",
        "packing.data",
        "bottom.stl",
        "lateral.stl",
        "top.stl",
    ] {
        let text = std::fs::read_to_string(out.join(name)).unwrap();
        assert!(!text.contains("{{"), "{name} has an unfilled placeholder");
    }
    let settle = std::fs::read_to_string(out.join("in.settle")).unwrap();
    assert!(
        settle.contains("coefficientFriction peratomtypepair 3 0.3 0.5 0.5"),
        "{settle}"
    );
    let data = std::fs::read_to_string(out.join("packing.data")).unwrap();
    assert!(data.contains("3 atom types") && data.contains("\nAtoms\n"));
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = std::fs::metadata(out.join("run.sh"))
            .unwrap()
            .permissions()
            .mode();
        assert!(mode & 0o111 != 0, "run.sh is not executable");
    }
}

/// A reader that goes away (`demsweep submit FILE --dry-run | head -1`) stops the command
/// quietly, as it stops other Unix tools, instead of a panic with a stack trace.
#[test]
fn a_closed_stdout_stops_the_command_without_a_panic() {
    let job = concat!(env!("CARGO_MANIFEST_DIR"), "/jobs/fig13-friction.toml");
    // The read end is meant to close before the child writes, so that its write fails and
    // SIGPIPE (restored to its default by main) ends it. A busy machine can undo that: this
    // thread may be preempted between the spawn and the close while the child writes into
    // the pipe's buffer and exits 0, or another test's fork may hold a copy of the read end
    // until it execs. So up to five tries, each without a panic, until one ends by SIGPIPE.
    let mut statuses = Vec::new();
    for _ in 0..5 {
        let mut child = Command::new(BIN)
            .args(["submit", job, "--dry-run"])
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let o = child.wait_with_output().unwrap();
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(!stderr.contains("panicked"), "{stderr}");
        statuses.push(o.status);
        #[cfg(unix)]
        {
            use std::os::unix::process::ExitStatusExt;
            if o.status.signal() == Some(libc::SIGPIPE) {
                return;
            }
        }
        #[cfg(not(unix))]
        if !o.status.success() {
            return;
        }
    }
    panic!("no try ended by the failed write: {statuses:?}");
}

/// `demsweep table --target`: rows of run folders are marked against a precision, by the rule
/// a sweep's `[replicates]` uses on the server (n ≥ min and h ≤ rel_ci |mean|).
#[test]
fn local_tables_mark_rows_against_a_target() {
    let dir = common::temp_dir("cli", "target");
    let mut outs = Vec::new();
    for seed in [5, 6] {
        let spec = write(
            &dir,
            &format!("s{seed}.toml"),
            &SMALL.replace("seed = 5", &format!("seed = {seed}")),
        );
        let out = dir.join(format!("out{seed}"));
        let o = demsweep(&[
            "run",
            "--spec",
            spec.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        outs.push(out.to_str().unwrap().to_string());
    }
    let table = |extra: &[&str]| {
        let mut args = vec!["table", "field", "intruder.shape", "--format", "json"];
        args.extend(outs.iter().map(String::as_str));
        args.extend(extra);
        demsweep(&args)
    };
    let o = table(&["--target", "h0", "--rel-ci", "0.5", "--min-seeds", "2"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let t: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let row = &t["series"][0]["rows"][0];
    let h0 = &row["h0_over_r"];
    assert_eq!(h0["count"], 2, "{row}");
    let met = h0["ci95"].as_f64().unwrap() <= 0.5 * h0["mean"].as_f64().unwrap().abs();
    assert_eq!(row["target_met"], serde_json::json!(met), "{row}");
    // without --target nothing is marked; a bad --rel-ci is refused with the flag named
    let o = table(&[]);
    let t: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(t["series"][0]["rows"][0]["target_met"].is_null(), "{t}");
    let o = table(&["--target", "k", "--rel-ci", "1.5"]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && stderr.contains("--rel-ci"),
        "{stderr}"
    );
}

/// `demsweep bench --prepare --trace-settle`: one line per rest check, the step count rising
/// by the check interval, the last at rest (E_kin < 1e-6 E_pot), and the energy shares of
/// the 10 and 100 most energetic grains ordered and within [0, 1], and so are the shares of
/// the grains that moved more than 10⁻³ and 0.1 d_min since the last check and the centre
/// of mass's share of the energy.
#[test]
fn a_traced_settle_prints_each_rest_check_and_ends_at_rest() {
    let stdout = traced_tiny_settle("trace", &["--preparation", "front"]);
    let field = |line: &str, key: &str| -> f64 { trace_value(line, key).parse().unwrap() };
    let lines: Vec<&str> = stdout
        .lines()
        .filter(|l| l.starts_with("settle "))
        .collect();
    assert!(lines.len() >= 2, "{stdout}");
    for (k, line) in lines.iter().enumerate() {
        // a front bed is checked every 100 steps
        assert_eq!(field(line, "steps"), 100.0 * (k + 1) as f64, "{line}");
        let (top10, top100) = (field(line, "top10_share"), field(line, "top100_share"));
        assert!((0.0..=top100).contains(&top10) && top100 <= 1.0, "{line}");
        let (small, large) = (
            field(line, "moved_1e-3dmin_share"),
            field(line, "moved_0.1dmin_share"),
        );
        assert!((0.0..=small).contains(&large) && small <= 1.0, "{line}");
        assert!((0.0..=1.0).contains(&field(line, "com_share")), "{line}");
    }
    assert!(
        field(lines[0], "moved_1e-3dmin_share") > 0.5,
        "the placed grains take up their weight: {}",
        lines[0]
    );
    let last = lines[lines.len() - 1];
    assert!(field(last, "ke_over_pe") < 1e-6, "{last}");
    assert!(
        field(lines[0], "ke_over_pe") >= 1e-6,
        "not at rest at once: {}",
        lines[0]
    );
    let report = stdout
        .lines()
        .find(|l| l.starts_with("preparation="))
        .unwrap();
    assert_eq!(
        field(report, "settle_steps"),
        100.0 * lines.len() as f64,
        "the trace covers the whole settle: {report}"
    );
    assert_eq!(
        field(last, "pours"),
        field(report, "pours"),
        "{last} / {report}"
    );
}

/// A traced settle that pours the bed again: the check that re-pours shows no displacements
/// (`-`: the new bed's grains are others) and the pour count one higher; every other check
/// shows both shares. The tiny poured bed misses its fill height once and is poured again.
#[test]
fn a_traced_re_pour_shows_no_displacements_at_the_check_that_pours() {
    let stdout = traced_tiny_settle("trace-pour", &[]);
    let value = |line: &str, key: &str| trace_value(line, key).to_string();
    let lines: Vec<&str> = stdout
        .lines()
        .filter(|l| l.starts_with("settle "))
        .collect();
    let mut pours = "1".to_string();
    let mut re_pours = 0;
    for line in &lines {
        let now = value(line, "pours");
        let moved = [
            value(line, "moved_1e-3dmin_share"),
            value(line, "moved_0.1dmin_share"),
        ];
        if now != pours {
            re_pours += 1;
            assert_eq!(moved, ["-", "-"], "{line}");
        } else {
            for m in &moved {
                let share: f64 = m.parse().unwrap_or_else(|_| panic!("{line}"));
                assert!((0.0..=1.0).contains(&share), "{line}");
            }
        }
        pours = now;
    }
    assert_eq!(re_pours, 1, "the tiny bed is poured twice: {stdout}");
}

/// `demsweep bench --place-only` names its packing by a digest: the same for the same spec
/// run twice, another with periodic sides.
#[test]
fn the_placement_alone_reports_the_packings_digest() {
    let digest = |extra: &[&str]| {
        let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/jobs/tiny.toml");
        let mut args = vec![
            "bench",
            "--spec",
            spec,
            "--place-only",
            "--preparation",
            "front",
        ];
        args.extend_from_slice(extra);
        let o = demsweep(&args);
        let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
        assert!(o.status.success(), "{stdout}");
        let line = stdout
            .lines()
            .find(|l| l.starts_with("placement:"))
            .unwrap();
        let d = trace_value(line, "packing_sha256").to_string();
        assert!(
            d.len() == 64 && d.chars().all(|c| c.is_ascii_hexdigit()),
            "{line}"
        );
        d
    };
    let walls = digest(&[]);
    assert_eq!(walls, digest(&[]));
    assert_ne!(walls, digest(&["--lateral", "periodic"]));
}

/// The stdout of `demsweep bench --spec jobs/tiny.toml --prepare --trace-settle` (one
/// thread, 10 timed steps, a fresh bed cache) with `extra` arguments; asserts it succeeded.
fn traced_tiny_settle(name: &str, extra: &[&str]) -> String {
    let dir = common::temp_dir("cli", name);
    let spec = concat!(env!("CARGO_MANIFEST_DIR"), "/jobs/tiny.toml");
    let cache = dir.join("beds");
    let mut args = vec![
        "bench",
        "--spec",
        spec,
        "--prepare",
        "--trace-settle",
        "--threads",
        "1",
        "--steps",
        "10",
        "--bed-cache",
        cache.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let o = demsweep(&args);
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    stdout
}

/// The value of `key=` in a trace line.
fn trace_value<'a>(line: &'a str, key: &str) -> &'a str {
    line.split_whitespace()
        .find_map(|kv| kv.strip_prefix(key)?.strip_prefix('='))
        .unwrap_or_else(|| panic!("no {key} in {line}"))
}
