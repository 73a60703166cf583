//! Every file in `jobs/` parses and validates: plain run specs as [`RunSpec`]s, sweep files
//! (README "Spec reference"; `name`, `[base]`, `[grid]` of dotted paths) as [`SweepSpec`]s expanded
//! point by point, exactly as `demsweep submit` and the server do.

use demsweep::spec::RunSpec;
use demsweep::sweep::{SweepSpec, DEFAULT_MAX_RUNS};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

fn job_files() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("jobs");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    files
}

#[test]
fn every_job_file_parses_and_every_grid_point_validates() {
    let mut sweeps = 0;
    let mut plain = 0;
    for file in job_files() {
        let text = std::fs::read_to_string(&file).unwrap();
        let stem = file.file_stem().unwrap().to_str().unwrap().to_string();
        let value: toml::Value = toml::from_str(&text).unwrap_or_else(|e| panic!("{stem}: {e}"));
        if value.get("grid").is_none() {
            RunSpec::from_toml(&text).unwrap_or_else(|e| panic!("{stem}: {e}"));
            plain += 1;
            continue;
        }
        let sweep = SweepSpec::from_toml(&text).unwrap_or_else(|e| panic!("{stem}: {e}"));
        assert_eq!(sweep.name, stem, "a sweep is named after its file");
        // Experiments carry several packings per point (README "Fitting curves"): a seed axis,
        // or [replicates] of at least 2 seeds; the demo's sweeps trade that for a short first
        // run, and say so in their header.
        if let Some(r) = &sweep.replicates {
            assert!(r.min >= 2, "{stem}: several packings per point");
        } else if !stem.starts_with("demo") {
            let seeds = sweep
                .grid
                .get("bed.seed")
                .unwrap_or_else(|| panic!("{stem}: no bed.seed on the grid"));
            assert!(seeds.len() >= 2, "{stem}: several packings per point");
        }
        let points = sweep
            .expand(DEFAULT_MAX_RUNS)
            .unwrap_or_else(|e| panic!("{stem}: {e}"));
        let per_point = sweep.replicates.map_or(1, |r| r.min);
        assert_eq!(points.len(), sweep.run_count() * per_point);
        let hashes: BTreeSet<String> = points.iter().map(|r| r.spec.hash()).collect();
        assert_eq!(
            hashes.len(),
            points.len(),
            "{stem}: grid points must differ"
        );
        // the header says how many runs the file makes
        let header: String = text
            .lines()
            .take_while(|l| l.starts_with('#'))
            .collect::<Vec<_>>()
            .join("\n");
        assert!(
            header.contains(&format!("{} runs", points.len())),
            "{stem}: the header comment should say \"{} runs\"",
            points.len()
        );
        sweeps += 1;
    }
    assert!(plain >= 3, "tiny, small and paper");
    assert!(
        sweeps >= 12,
        "a reduced and a paper-scale sweep per experiment"
    );
}

#[test]
fn every_reduced_sweep_has_its_paper_scale_twin() {
    let stems: BTreeSet<String> = job_files()
        .iter()
        .map(|f| f.file_stem().unwrap().to_str().unwrap().to_string())
        .collect();
    for fig in ["fig03", "fig05", "fig10", "fig11", "fig13", "fig15"] {
        let reduced: Vec<&String> = stems.iter().filter(|s| s.starts_with(fig)).collect();
        assert_eq!(reduced.len(), 1, "{fig}: one reduced-scale sweep");
        assert!(
            stems.contains(&format!("paper-{}", reduced[0])),
            "{fig}: paper-{} missing",
            reduced[0]
        );
    }
    // the friction sweeps include the paper's check at mu = 0.23
    for stem in ["fig13-friction", "paper-fig13-friction"] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("jobs")
            .join(format!("{stem}.toml"));
        let sweep = SweepSpec::from_toml(&std::fs::read_to_string(path).unwrap()).unwrap();
        assert!(sweep.grid["material.friction_pp"]
            .iter()
            .any(|v| v.as_f64() == Some(0.23)));
    }
}

/// Every sweep's header states its cost as `demsweep submit FILE --dry-run` computes it
/// (jobs/costs.py writes it): the same number of runs and beds, and particle-steps within
/// the two figures it is rounded to. A header that quotes a stale rate or total fails.
#[test]
fn every_sweep_header_states_the_cost_of_its_plan() {
    for file in job_files() {
        let text = std::fs::read_to_string(&file).unwrap();
        let stem = file.file_stem().unwrap().to_str().unwrap().to_string();
        let Ok(sweep) = SweepSpec::from_toml(&text) else {
            continue; // plain run specs
        };
        if !text.contains("\n[grid]") {
            continue;
        }
        let plan = demsweep::sweep::Plan::of(&sweep.expand(DEFAULT_MAX_RUNS).unwrap());
        let header: String = text
            .lines()
            .take_while(|l| l.starts_with('#'))
            .map(|l| l.trim_start_matches('#').trim())
            .collect::<Vec<_>>()
            .join(" ");
        let cost = header
            .split("Cost (`demsweep submit")
            .nth(1)
            .unwrap_or_else(|| panic!("{stem}: no cost sentence (run jobs/costs.py)"));
        assert!(
            cost.contains(&format!("{} runs on {} beds", plan.runs.len(), plan.beds)),
            "{stem}: {cost}"
        );
        let stated: f64 = cost
            .split("about ")
            .nth(1)
            .and_then(|s| s.split(' ').next())
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("{stem}: no particle-steps figure in {cost}"));
        let computed = plan.total_particle_steps();
        assert!(
            (stated / computed - 1.0).abs() < 0.05,
            "{stem}: the header says {stated:e} particle-steps, the plan {computed:e}"
        );
        assert!(
            !header.contains("4.55e6"),
            "{stem}: the old hand-quoted rate is still in the header"
        );
    }
}
