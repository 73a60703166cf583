//! Exports: a spec's experiment as LIGGGHTS 3.8 decks, so that any demsweep point can be
//! rerun in the peer code, and the intruder as STL meshes. Pure: spec in, files (names and
//! texts) out; the caller writes them.
//!
//! The decks are templates (`src/export/liggghts/*.tmpl`, documented in the README there)
//! whose `{{name}}` placeholders are filled from the spec in SI units. The experiment is the
//! same as demsweep's: the same box, material, time step and skin; the bed poured like a
//! LIGGGHTS user pours one (`insert/pack` at solid fraction 0.32, settled with the
//! preparation friction, then the spec's) or read from a given packing; the intruder as
//! three meshes (bottom, lateral, top) pushed down at the spec's velocity from one d_max
//! above the free surface to depth L; a post-processing script writes demsweep's
//! `curve.csv` columns.

use crate::dem::bed::{grain_count, INSERT_FRACTION};
use crate::dem::packing::Packing;
use crate::dem::time_step;
use crate::dem::vec3::Vec3;
use crate::spec::{Lateral, Preparation, RunSpec, Shape};
use std::f64::consts::PI;

/// Sides of the polygon that stands for a circular section in STL meshes (its area is made
/// equal to the circle's).
pub const CIRCLE_SEGMENTS: usize = 72;

/// One file of an export: its name inside the export folder and its text.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportFile {
    pub name: String,
    pub text: String,
}

/// The section's outline as a counter-clockwise polygon, m: the spec's polygon, or for a
/// cylinder a regular [`CIRCLE_SEGMENTS`]-gon of the circle's area π R̃².
pub fn section_outline(spec: &RunSpec) -> Vec<[f64; 2]> {
    match &spec.intruder.shape {
        Shape::Polygon(v) => v.clone(),
        Shape::Cylinder => {
            let n = CIRCLE_SEGMENTS as f64;
            // area of a regular n-gon of circumradius ρ: (n/2) ρ² sin(2π/n) = π R²
            let rho = spec.intruder.radius * (2.0 * PI / (n * (2.0 * PI / n).sin())).sqrt();
            (0..CIRCLE_SEGMENTS)
                .map(|k| {
                    let t = 2.0 * PI * k as f64 / n;
                    [rho * t.cos(), rho * t.sin()]
                })
                .collect()
        }
    }
}

fn stl(name: &str, triangles: &[[Vec3; 3]]) -> String {
    let mut out = format!("solid {name}\n");
    for t in triangles {
        let n = (t[1] - t[0]).cross(t[2] - t[0]);
        let n = n * (1.0 / n.norm());
        out.push_str(&format!(
            "  facet normal {:e} {:e} {:e}\n    outer loop\n",
            n.x, n.y, n.z
        ));
        for p in t {
            out.push_str(&format!("      vertex {:e} {:e} {:e}\n", p.x, p.y, p.z));
        }
        out.push_str("    endloop\n  endfacet\n");
    }
    out.push_str(&format!("endsolid {name}\n"));
    out
}

/// The intruder as three ASCII STL meshes (m, bottom face at z = 0, axis z): `bottom.stl`
/// (normals −z), `lateral.stl` (outward) and `top.stl` (+z), so that a code reports the force
/// on each face apart.
pub fn intruder_stl(spec: &RunSpec) -> [ExportFile; 3] {
    let v = section_outline(spec);
    let n = v.len();
    let h = spec.intruder.height;
    let at = |k: usize, z: f64| Vec3::new(v[k % n][0], v[k % n][1], z);
    let bottom: Vec<[Vec3; 3]> = (0..n)
        .map(|k| [Vec3::ZERO, at(k + 1, 0.0), at(k, 0.0)])
        .collect();
    let top: Vec<[Vec3; 3]> = (0..n)
        .map(|k| [Vec3::new(0.0, 0.0, h), at(k, h), at(k + 1, h)])
        .collect();
    let lateral: Vec<[Vec3; 3]> = (0..n)
        .flat_map(|k| {
            [
                [at(k, 0.0), at(k + 1, 0.0), at(k + 1, h)],
                [at(k, 0.0), at(k + 1, h), at(k, h)],
            ]
        })
        .collect();
    [
        ExportFile {
            name: "bottom.stl".into(),
            text: stl("bottom", &bottom),
        },
        ExportFile {
            name: "lateral.stl".into(),
            text: stl("lateral", &lateral),
        },
        ExportFile {
            name: "top.stl".into(),
            text: stl("top", &top),
        },
    ]
}

/// The smallest prime ≥ n (LIGGGHTS wants prime seeds above 10,000).
fn prime_at_least(n: u64) -> u64 {
    let is_prime = |m: u64| {
        m >= 2
            && (2..)
                .take_while(|d| d * d <= m)
                .all(|d| !m.is_multiple_of(d))
    };
    (n..).find(|&m| is_prime(m)).unwrap_or(n)
}

fn fill(template: &str, values: &[(&str, String)]) -> String {
    let mut out = template.to_string();
    for (name, value) in values {
        out = out.replace(&format!("{{{{{name}}}}}"), value);
    }
    out
}

/// Placeholders left unfilled in a text (a template out of step with [`liggghts_decks`]).
pub fn unfilled(text: &str) -> Vec<String> {
    let mut names = Vec::new();
    let mut rest = text;
    while let Some(a) = rest.find("{{") {
        let Some(b) = rest[a..].find("}}") else { break };
        names.push(rest[a + 2..a + b].to_string());
        rest = &rest[a + b + 2..];
    }
    names
}

const SETTLE: &str = include_str!("liggghts/in.settle.tmpl");
const SETTLE_PACKING: &str = include_str!("liggghts/in.settle_packing.tmpl");
const PENETRATE: &str = include_str!("liggghts/in.penetrate.tmpl");
const RUN: &str = include_str!("liggghts/run.sh.tmpl");
const POST: &str = include_str!("liggghts/demsweep_liggghts.py");
const README: &str = include_str!("liggghts/README.md");

/// LIGGGHTS 3.8 decks for the spec's experiment: `in.settle` (the pour), `in.settle_packing`
/// with `packing.data` when a packing is given (that packing, relaxed under the spec's laws),
/// `in.penetrate`, the intruder meshes, `run.sh` (settle, surface, penetrate, curve),
/// `demsweep_liggghts.py` (surface, solid fraction, curve.csv) and a README. `grains` is the
/// number to pour (default: demsweep's first estimate for the spec).
pub fn liggghts_decks(
    spec: &RunSpec,
    packing: Option<&Packing>,
    grains: Option<usize>,
) -> Vec<ExportFile> {
    let b = &spec.bed;
    let m = &spec.material;
    let i = &spec.intruder;
    let dt = time_step(spec);
    let n_grains = grains.unwrap_or_else(|| grain_count(spec));
    let (prep_pp, prep_pw) = match &b.preparation {
        Preparation::Poured {
            friction_pp,
            friction_pw,
            ..
        } => (friction_pp.get(), friction_pw.get()),
        Preparation::Packing { .. } => (m.friction_pp.get(), m.friction_pw.get()),
    };
    // demsweep's region (solid fraction 0.32 over the box), raised by 15%: `all_in` keeps
    // centres a radius from the walls, and demsweep's own insertion raises its region when
    // grains find no room (about as much)
    let insert_zhi =
        1.15 * n_grains as f64 * b.mean_grain_volume() / (INSERT_FRACTION * b.width * b.length);
    let zhi = 1.2 * insert_zhi.max(b.height + b.d_max + i.height) + b.d_max;
    let travel_per_step = i.velocity * dt;
    let nout = ((spec.solver.sample_travel / travel_per_step / 8.0).round() as u64).max(1) * 8;
    let seed = b.seed.wrapping_mul(7919) % 1_000_000;
    let seed1 = prime_at_least(10_007 + seed);
    let seed2 = prime_at_least(seed1 + 1_000);
    let seed3 = prime_at_least(seed2 + 1_000);
    let (xlo, xhi, ylo, yhi) = (
        -0.5 * b.width,
        0.5 * b.width,
        -0.5 * b.length,
        0.5 * b.length,
    );
    let (boundary, side_walls, xy_margin) = match b.lateral {
        Lateral::Walls => (
            "f f f",
            format!(
                "fix xw1 all wall/gran model hertz tangential history primitive type 2 xplane {xlo}\n\
                 fix xw2 all wall/gran model hertz tangential history primitive type 2 xplane {xhi}\n\
                 fix yw1 all wall/gran model hertz tangential history primitive type 2 yplane {ylo}\n\
                 fix yw2 all wall/gran model hertz tangential history primitive type 2 yplane {yhi}\n"
            ),
            0.5 * b.d_max,
        ),
        Lateral::Periodic => (
            "p p f",
            "# bed.lateral = \"periodic\": x and y wrap (boundary p p f), no side walls\n".to_string(),
            0.0,
        ),
    };
    let values: Vec<(&str, String)> = vec![
        ("boundary", boundary.to_string()),
        ("side_walls", side_walls),
        ("xy_margin", format!("{xy_margin}")),
        ("xlo", format!("{}", -0.5 * b.width)),
        ("xhi", format!("{}", 0.5 * b.width)),
        ("ylo", format!("{}", -0.5 * b.length)),
        ("yhi", format!("{}", 0.5 * b.length)),
        ("zhi", format!("{zhi}")),
        ("youngs_modulus", format!("{}", m.youngs_modulus)),
        ("poisson_ratio", format!("{}", m.poisson_ratio)),
        ("restitution", format!("{}", m.restitution)),
        ("density", format!("{}", m.density)),
        ("friction_pp", format!("{}", m.friction_pp.get())),
        ("friction_pw", format!("{}", m.friction_pw.get())),
        ("friction_pc", format!("{}", i.friction.get())),
        ("prep_friction_pp", format!("{prep_pp}")),
        ("prep_friction_pw", format!("{prep_pw}")),
        ("dt", format!("{dt}")),
        ("skin", format!("{}", spec.solver.skin)),
        ("r_min", format!("{}", 0.5 * b.d_min)),
        ("r_max", format!("{}", 0.5 * b.d_max)),
        ("d_max", format!("{}", b.d_max)),
        ("n_grains", format!("{n_grains}")),
        ("insert_zlo", "0".to_string()),
        ("insert_zhi", format!("{insert_zhi}")),
        ("seed1", format!("{seed1}")),
        ("seed2", format!("{seed2}")),
        ("seed3", format!("{seed3}")),
        ("velocity", format!("{}", i.velocity)),
        ("nout", format!("{nout}")),
        ("nrep", format!("{}", nout / 8)),
        ("height", format!("{}", i.height)),
        ("radius", format!("{}", i.radius)),
        ("width", format!("{}", b.width)),
        ("length", format!("{}", b.length)),
    ];
    let mut files = vec![
        ExportFile {
            name: "in.settle".into(),
            text: fill(SETTLE, &values),
        },
        ExportFile {
            name: "in.penetrate".into(),
            text: fill(PENETRATE, &values),
        },
        ExportFile {
            name: "run.sh".into(),
            text: fill(RUN, &values),
        },
        ExportFile {
            name: "demsweep_liggghts.py".into(),
            text: POST.to_string(),
        },
        ExportFile {
            name: "README.md".into(),
            text: README.to_string(),
        },
        ExportFile {
            name: "spec.json".into(),
            text: spec.canonical_json(),
        },
    ];
    if let Some(p) = packing {
        let lo = Vec3::new(-0.5 * b.width, -0.5 * b.length, 0.0);
        let hi = Vec3::new(0.5 * b.width, 0.5 * b.length, zhi);
        files.push(ExportFile {
            name: "in.settle_packing".into(),
            text: fill(SETTLE_PACKING, &values),
        });
        files.push(ExportFile {
            name: "packing.data".into(),
            text: p.to_lammps_data(lo, hi, m.density, 3),
        });
    }
    files.extend(intruder_stl(spec));
    files
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec() -> RunSpec {
        RunSpec::from_toml(
            "[bed]\nwidth = 0.08\nlength = 0.08\nheight = 0.06\n[intruder]\nradius = 0.01\nheight = 0.025\nvelocity = 0.02\n",
        )
        .unwrap()
    }

    #[test]
    fn the_circle_outline_has_the_circle_area() {
        let v = section_outline(&spec());
        let n = v.len();
        let area: f64 = (0..n)
            .map(|k| 0.5 * (v[k][0] * v[(k + 1) % n][1] - v[(k + 1) % n][0] * v[k][1]))
            .sum();
        assert!((area - PI * 1e-4).abs() < 1e-12, "{area}");
    }

    #[test]
    fn meshes_face_outwards_and_close_the_prism() {
        let files = intruder_stl(&spec());
        let facets: Vec<usize> = files
            .iter()
            .map(|f| f.text.matches("facet normal").count())
            .collect();
        assert_eq!(
            facets,
            vec![CIRCLE_SEGMENTS, 2 * CIRCLE_SEGMENTS, CIRCLE_SEGMENTS]
        );
        assert!(
            files[0].text.contains("facet normal 0e0 0e0 -1e0") || files[0].text.contains("-1e0\n")
        );
        // a lateral normal points away from the axis: the first facet's normal has a
        // positive dot product with its first vertex's radial direction
        let lines: Vec<&str> = files[1].text.lines().collect();
        let nums = |l: &str| -> Vec<f64> {
            l.split_whitespace()
                .filter_map(|t| t.parse().ok())
                .collect()
        };
        let n = nums(lines[1]);
        let p = nums(lines[3]);
        assert!(n[0] * p[0] + n[1] * p[1] > 0.0, "{n:?} {p:?}");
    }

    #[test]
    fn every_placeholder_is_filled() {
        let p = Packing {
            pos: vec![Vec3::new(0.0, 0.0, 0.002)],
            radius: vec![0.0015],
        };
        for f in liggghts_decks(&spec(), Some(&p), None) {
            if f.name == "README.md" || f.name.ends_with(".py") {
                continue; // not templates
            }
            assert!(
                unfilled(&f.text).is_empty(),
                "{}: {:?}",
                f.name,
                unfilled(&f.text)
            );
        }
    }

    /// Periodic sides become LIGGGHTS' periodic boundaries, with the domain exactly the box
    /// and no side walls; walls keep their four wall fixes.
    #[test]
    fn periodic_sides_are_periodic_boundaries_in_the_decks() {
        let periodic = spec()
            .with_raw(|r| r.bed.lateral = "periodic".into())
            .unwrap();
        for (s, boundary, walls) in [(spec(), "f f f", 4), (periodic, "p p f", 0)] {
            for f in liggghts_decks(&s, None, None) {
                if !f.name.starts_with("in.") {
                    continue;
                }
                assert!(
                    f.text.contains(&format!("boundary        {boundary}\n")),
                    "{}",
                    f.name
                );
                assert_eq!(
                    f.text.matches("plane ").count() - f.text.matches("zplane").count(),
                    walls
                );
                assert!(f.text.contains("zplane 0.0"), "the floor stays: {}", f.name);
            }
        }
        let deck = liggghts_decks(
            &spec()
                .with_raw(|r| r.bed.lateral = "periodic".into())
                .unwrap(),
            None,
            None,
        );
        let settle = &deck.iter().find(|f| f.name == "in.settle").unwrap().text;
        assert!(
            settle.contains("variable        bxlo equal -0.04-0\n"),
            "domain = box"
        );
    }

    #[test]
    fn seeds_are_primes_above_ten_thousand() {
        assert_eq!(prime_at_least(10_000), 10_007);
        assert_eq!(prime_at_least(15_485_863), 15_485_863);
    }
}
