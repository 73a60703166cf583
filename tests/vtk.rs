//! Black-box test of `demsweep run --vtk-every`: the real binary on a small bed, its files
//! read back with the VTK crate (vtkio).

use std::collections::BTreeMap;
use std::path::Path;
use vtkio::model::{CellType, DataSet, Piece, PolyDataPiece, UnstructuredGridPiece, VertexNumbers};
use vtkio::Vtk;

mod common;
use common::{demsweep, SMALL};

/// `(timestep, file, depth_m)` of each `<DataSet>` of a .pvd file.
fn pvd_entries(path: &Path) -> Vec<(f64, String, f64)> {
    let text = std::fs::read_to_string(path).unwrap();
    assert!(text.contains("<VTKFile type=\"Collection\""), "{text}");
    let attr = |line: &str, name: &str| -> String {
        let key = format!(" {name}=\"");
        let start = line
            .find(&key)
            .unwrap_or_else(|| panic!("{name} in {line}"))
            + key.len();
        let len = line[start..].find('"').unwrap();
        line[start..start + len].to_string()
    };
    text.lines()
        .filter(|l| l.trim_start().starts_with("<DataSet "))
        .map(|l| {
            (
                attr(l, "timestep").parse().unwrap(),
                attr(l, "file"),
                attr(l, "depth_m").parse().unwrap(),
            )
        })
        .collect()
}

fn grid_piece(vtk: Vtk) -> UnstructuredGridPiece {
    let DataSet::UnstructuredGrid { pieces, .. } = vtk.data else {
        panic!("not an unstructured grid")
    };
    assert_eq!(pieces.len(), 1);
    match pieces.into_iter().next().unwrap() {
        Piece::Inline(p) => *p,
        _ => panic!("piece not inline"),
    }
}

fn poly_piece(vtk: Vtk) -> PolyDataPiece {
    let DataSet::PolyData { pieces, .. } = vtk.data else {
        panic!("not poly data")
    };
    assert_eq!(pieces.len(), 1);
    match pieces.into_iter().next().unwrap() {
        Piece::Inline(p) => *p,
        _ => panic!("piece not inline"),
    }
}

/// Point arrays by name: (components, values as f64).
fn point_arrays(data: &vtkio::model::Attributes) -> BTreeMap<String, (u32, Vec<f64>)> {
    data.point
        .iter()
        .map(|a| match a {
            vtkio::model::Attribute::DataArray(d) => (
                d.name.clone(),
                (
                    d.elem.num_comp(),
                    d.data.clone().cast_into::<f64>().unwrap(),
                ),
            ),
            other => panic!("unexpected attribute {other:?}"),
        })
        .collect()
}

#[test]
fn vtk_every_writes_a_readable_series_of_grains_and_intruder() {
    let dir = common::temp_dir("vtk", "series");
    let spec = dir.join("small.toml");
    std::fs::write(&spec, SMALL).unwrap();
    let out = dir.join("out");
    let o = demsweep(&[
        "run",
        "--spec",
        spec.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--quiet",
        "--vtk-every",
        "0.002",
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let run: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("run.json")).unwrap()).unwrap();
    let grains = run["grains"].as_u64().unwrap() as usize;
    let dt = run["dt_s"].as_f64().unwrap();
    let steps = run["steps"].as_u64().unwrap();

    let frames = pvd_entries(&out.join("grains.pvd"));
    let bodies = pvd_entries(&out.join("intruder.pvd"));
    // the start, every 2 mm of the 12 mm of travel (the 12 mm mark is the end), the end
    assert!(
        (7..=8).contains(&frames.len()),
        "{} frames: {frames:?}",
        frames.len()
    );
    assert_eq!(bodies.len(), frames.len());
    // the .pvd lists every frame file there is, and nothing else
    let on_disk = std::fs::read_dir(out.join("vtk")).unwrap().count();
    assert_eq!(on_disk, 2 * frames.len(), "files in vtk/ not in the series");
    assert_eq!(frames[0].0, 0.0, "a frame at the start");
    assert!(
        (frames[0].2 + 0.004).abs() < 1e-12,
        "starts one d_max above the surface"
    );
    let end = frames.last().unwrap();
    assert!(
        (end.0 - steps as f64 * dt).abs() < 1e-9,
        "a frame at the end"
    );
    assert!((end.2 - 0.008).abs() < 1e-5, "ends at h = L: {}", end.2);
    let travel = 0.05 * dt * 500.0; // the most the runner's chunks of 500 steps move
    for (k, w) in frames.windows(2).enumerate() {
        assert!(w[1].0 > w[0].0, "times increase");
        let mark = 0.002 * (k + 1) as f64; // travel of the k+1-th grid mark
        let done = w[1].2 + 0.004;
        if k + 2 < frames.len() {
            assert!(
                done >= mark - 1e-12 && done < mark + travel + 1e-12,
                "frame {}",
                k + 1
            );
        }
    }

    let mut bottom0 = None;
    for ((time, file, depth), (btime, bfile, bdepth)) in frames.iter().zip(&bodies) {
        assert_eq!((time, depth), (btime, bdepth));
        assert_eq!(
            file.replace("grains", "intruder").replace(".vtu", ".vtp"),
            *bfile
        );

        let g = grid_piece(Vtk::import(out.join(file)).unwrap());
        assert_eq!(g.num_points(), grains, "{file}: one point per grain");
        assert_eq!(g.cells.num_cells(), grains);
        assert!(g.cells.types.iter().all(|t| *t == CellType::Vertex));
        let arrays = point_arrays(&g.data);
        for (name, comp) in [
            ("radius_m", 1),
            ("velocity_m_per_s", 3),
            ("force_n", 3),
            ("id", 1),
        ] {
            let (c, v) = arrays
                .get(name)
                .unwrap_or_else(|| panic!("{file}: no {name}"));
            assert_eq!(*c, comp, "{file}: {name} components");
            assert_eq!(v.len(), comp as usize * grains, "{file}: {name} length");
            assert!(v.iter().all(|x| x.is_finite()), "{file}: {name} finite");
        }
        let ids = &arrays["id"].1;
        assert!(
            ids.iter().enumerate().all(|(k, &id)| id == k as f64),
            "grains in id order"
        );
        assert!(arrays["radius_m"]
            .1
            .iter()
            .all(|&r| (0.00125 - 1e-12..=0.002 + 1e-12).contains(&r)));
        let pts: Vec<f64> = g.points.cast_into().unwrap();
        assert!(pts
            .chunks(3)
            .all(|p| p[0].abs() < 0.013 && p[1].abs() < 0.013 && p[2] > 0.0));

        let b = poly_piece(Vtk::import(out.join(bfile)).unwrap());
        assert_eq!(
            b.num_points(),
            2 * 48,
            "a circle of 48 segments, bottom and top"
        );
        assert_eq!(b.num_polys(), 48 + 2);
        let Some(VertexNumbers::XML { connectivity, .. }) = &b.polys else {
            panic!("XML polygons")
        };
        assert!(connectivity.iter().all(|&i| i < 96));
        let z: Vec<f64> = b.points.cast_into::<f64>().unwrap()[2..]
            .iter()
            .step_by(3)
            .copied()
            .collect();
        let (zb, zt) = z
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), &z| (a.min(z), b.max(z)));
        assert!((zt - zb - 0.008).abs() < 1e-12, "the prism is L high");
        // the bottom face moves down by exactly the depth gained
        let (z0, d0) = *bottom0.get_or_insert((zb, *depth));
        assert!(
            (z0 - zb - (depth - d0)).abs() < 1e-12,
            "{bfile}: bottom at {zb}"
        );
    }
}

#[test]
fn bad_vtk_every_fails_and_writes_nothing() {
    let dir = common::temp_dir("vtk", "bad");
    let spec = dir.join("small.toml");
    std::fs::write(&spec, SMALL).unwrap();
    for bad in ["0", "-0.001", "nan"] {
        let out = dir.join(format!("out{bad}"));
        let o = demsweep(&[
            "run",
            "--spec",
            spec.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--vtk-every",
            bad,
        ]);
        assert!(!o.status.success(), "--vtk-every {bad} should fail");
        let stderr = String::from_utf8_lossy(&o.stderr);
        assert!(stderr.contains("--vtk-every"), "{stderr}");
        assert!(
            !out.exists(),
            "--vtk-every {bad} must not create the output folder"
        );
    }
}
