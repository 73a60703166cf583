//! Every file in `jobs/` parses and validates: plain run specs as [`RunSpec`]s, sweep files
//! (DESIGN.md §2: `name`, `[base]`, `[grid]` of dotted paths) point by point.
//!
//! The sweep is parsed and expanded here with a small local type, for now: the real
//! `SweepSpec` (src/sweep.rs) is being written on another branch; once it lands this test
//! should use it instead.

use demsweep::spec::RunSpec;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A sweep file as DESIGN.md §2 writes it.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct Sweep {
    name: String,
    #[serde(default)]
    #[allow(dead_code)]
    recompute: Option<bool>,
    base: toml::Value,
    grid: BTreeMap<String, Vec<toml::Value>>,
}

/// Sets the dotted `path` (e.g. "material.friction_pp") in `spec`, creating tables.
fn set_path(spec: &mut toml::Value, path: &str, value: toml::Value) {
    let mut parts: Vec<&str> = path.split('.').collect();
    let last = parts.pop().unwrap();
    let mut table = spec.as_table_mut().expect("base is a table");
    for p in parts {
        table = table
            .entry(p)
            .or_insert_with(|| toml::Value::Table(Default::default()))
            .as_table_mut()
            .unwrap_or_else(|| panic!("{path}: {p} is not a table"));
    }
    table.insert(last.to_string(), value);
}

/// The Cartesian product of the grid over the base, in the grid's key order.
fn expand(sweep: &Sweep) -> Vec<toml::Value> {
    let mut points = vec![sweep.base.clone()];
    for (path, values) in &sweep.grid {
        assert!(!values.is_empty(), "{}: {path} has no values", sweep.name);
        points = points
            .iter()
            .flat_map(|p| {
                values.iter().map(move |v| {
                    let mut q = p.clone();
                    set_path(&mut q, path, v.clone());
                    q
                })
            })
            .collect();
    }
    points
}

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
        let sweep: Sweep = toml::from_str(&text).unwrap_or_else(|e| panic!("{stem}: {e}"));
        assert_eq!(sweep.name, stem, "a sweep is named after its file");
        let seeds = sweep
            .grid
            .get("bed.seed")
            .unwrap_or_else(|| panic!("{stem}: no bed.seed on the grid"));
        assert!(seeds.len() >= 2, "{stem}: several packings per point");
        let points = expand(&sweep);
        let expected: usize = sweep.grid.values().map(Vec::len).product();
        assert_eq!(points.len(), expected);
        let mut hashes = BTreeSet::new();
        for (k, point) in points.iter().enumerate() {
            let json = serde_json::to_string(point).unwrap();
            let spec = RunSpec::from_json(&json)
                .unwrap_or_else(|e| panic!("{stem}, point {k} {json}: {e}"));
            hashes.insert(spec.hash());
        }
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
        let sweep: Sweep = toml::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        assert!(sweep.grid["material.friction_pp"]
            .iter()
            .any(|v| v.as_float() == Some(0.23)));
    }
}
