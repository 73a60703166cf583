//! ParaView output: VTK XML snapshots of a penetration (`demsweep run --vtk-every`).
//!
//! Every frame is two files in `OUT/vtk/`, written with the `vtkio` crate (inline base64
//! binary, uncompressed, 64-bit headers):
//!
//! - `grains_NNNNN.vtu`: an unstructured grid with one point and one `VTK_VERTEX` cell per
//!   grain, in grain-id order (so point k is the same grain in every frame). Point data, SI:
//!   `radius_m` (m), `velocity_m_per_s` (m/s), `force_n` (the total force of the last force
//!   pass, contacts and gravity, N) and `id`. Positions are in m, z up, the container floor
//!   at z = 0 and the intruder's axis at x = y = 0.
//! - `intruder_NNNNN.vtp`: the intruder's prism as a closed, outward-oriented polygon mesh
//!   (bottom, top, one quad per side; a circle is drawn with [`CIRCLE_SEGMENTS`] sides), with
//!   the cell data `face` (0 bottom, 1 lateral, 2 top; the faces of docs/model.md).
//!
//! and two series files, `OUT/grains.pvd` and `OUT/intruder.pvd`, list the frames with
//! `timestep` = simulated time since the intruder started moving (s) and `depth_m` = the
//! depth h of its bottom face below the free surface (m; negative above it). They are
//! rewritten after every frame, so a killed run leaves a readable series.
//!
//! Frames are taken at the start, whenever the intruder has travelled another `every` metres
//! since the last frame's grid point (checked between the runner's chunks of steps, so a frame
//! lands at most one chunk after its mark; its own time and depth are recorded), and at the
//! end. The solver state is read through the public fields of [`World`], never changed.

use super::ReportError;
use crate::dem::bed::Bed;
use crate::dem::intruder::{Intruder, Section};
use crate::dem::penetration::Penetration;
use crate::dem::world::World;
use crate::spec::RunSpec;
use std::io::Write;
use std::path::{Path, PathBuf};
use vtkio::model::{
    Attribute, Attributes, ByteOrder, CellType, Cells, DataArray, DataSet, ElementType,
    PolyDataPiece, UnstructuredGridPiece, Version, VertexNumbers, Vtk,
};

/// Sides of the polygon that draws a circular cross-section.
pub const CIRCLE_SEGMENTS: usize = 48;

/// Folder of the frame files inside the run folder.
pub const VTK_DIR: &str = "vtk";
/// Series file of the grain frames inside the run folder.
pub const GRAINS_PVD: &str = "grains.pvd";
/// Series file of the intruder frames inside the run folder.
pub const INTRUDER_PVD: &str = "intruder.pvd";

/// One written frame, as listed in the `.pvd` files.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Sequence number (the NNNNN of the file names).
    pub index: usize,
    /// Simulated time since the intruder started moving, s.
    pub time_s: f64,
    /// Depth of the intruder's bottom face below the free surface, m.
    pub depth_m: f64,
}

fn vtk_err(path: &Path) -> impl FnOnce(vtkio::Error) -> ReportError + '_ {
    move |e| ReportError::Io {
        path: path.to_path_buf(),
        message: format!("VTK: {e}"),
    }
}

fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> ReportError + '_ {
    move |e| ReportError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

fn vtk_file(data: DataSet) -> Vtk {
    Vtk {
        version: Version::new((1, 0)),
        title: String::new(),
        byte_order: ByteOrder::LittleEndian,
        data,
        file_path: None,
    }
}

fn scalars(name: &str, data: impl Into<vtkio::model::IOBuffer>) -> Attribute {
    Attribute::DataArray(DataArray {
        name: name.into(),
        elem: ElementType::Scalars {
            num_comp: 1,
            lookup_table: None,
        },
        data: data.into(),
    })
}

fn vectors(name: &str, data: Vec<f64>) -> Attribute {
    Attribute::DataArray(DataArray {
        name: name.into(),
        elem: ElementType::Vectors,
        data: data.into(),
    })
}

/// The grains of `world` as an unstructured grid of vertices, in grain-id order.
pub fn grains_vtk(world: &World) -> Vtk {
    let g = &world.grains;
    let n = g.len();
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_unstable_by_key(|&i| g.id[i]);
    let flat = |v: &[crate::dem::vec3::Vec3]| -> Vec<f64> {
        order
            .iter()
            .flat_map(|&i| [v[i].x, v[i].y, v[i].z])
            .collect()
    };
    // with periodic sides, grains that drifted across a seam are drawn in the box
    let pos = world.positions_in_box();
    let piece = UnstructuredGridPiece {
        points: flat(&pos).into(),
        cells: Cells {
            cell_verts: VertexNumbers::XML {
                connectivity: (0..n as u64).collect(),
                offsets: (1..=n as u64).collect(),
            },
            types: vec![CellType::Vertex; n],
        },
        data: Attributes {
            point: vec![
                scalars(
                    "radius_m",
                    order.iter().map(|&i| g.radius[i]).collect::<Vec<f64>>(),
                ),
                vectors("velocity_m_per_s", flat(&g.vel)),
                vectors("force_n", flat(&g.force)),
                scalars("id", order.iter().map(|&i| g.id[i]).collect::<Vec<u32>>()),
            ],
            cell: Vec::new(),
        },
    };
    vtk_file(DataSet::inline(piece))
}

/// The corners of a cross-section, counter-clockwise seen from +z, m.
fn outline(section: &Section) -> Vec<[f64; 2]> {
    match section {
        Section::Circle { radius } => (0..CIRCLE_SEGMENTS)
            .map(|k| {
                let t = 2.0 * std::f64::consts::PI * k as f64 / CIRCLE_SEGMENTS as f64;
                [radius * t.cos(), radius * t.sin()]
            })
            .collect(),
        Section::Polygon { vertices, .. } => vertices.clone(),
    }
}

/// The intruder's prism as a closed polygon mesh with outward normals (right-hand rule).
pub fn intruder_vtk(intruder: &Intruder) -> Vtk {
    let ring = outline(&intruder.section);
    let n = ring.len() as u64;
    let (zb, zt) = (intruder.bottom_z, intruder.top_z());
    // Points 0..n: the bottom ring; n..2n: the top ring.
    let points: Vec<f64> = [zb, zt]
        .iter()
        .flat_map(|&z| ring.iter().flat_map(move |p| [p[0], p[1], z]))
        .collect();
    let mut connectivity: Vec<u64> = (0..n).rev().collect(); // bottom, seen from below
    connectivity.extend(n..2 * n); // top, seen from above
    let mut offsets = vec![n, 2 * n];
    for k in 0..n {
        let k1 = (k + 1) % n;
        connectivity.extend([k, k1, n + k1, n + k]);
        offsets.push(offsets[offsets.len() - 1] + 4);
    }
    let mut face = vec![0u8, 2u8];
    face.extend(std::iter::repeat_n(1u8, n as usize));
    let piece = PolyDataPiece {
        points: points.into(),
        polys: Some(VertexNumbers::XML {
            connectivity,
            offsets,
        }),
        data: Attributes {
            point: Vec::new(),
            cell: vec![scalars("face", face)],
        },
        ..Default::default()
    };
    vtk_file(DataSet::inline(piece))
}

/// Writes `bytes` through a temporary file beside `path`, then renames it.
fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut dyn Write) -> Result<(), ReportError>,
) -> Result<(), ReportError> {
    let tmp = path.with_extension(format!("tmp{}", std::process::id()));
    let file = std::fs::File::create(&tmp).map_err(io_err(&tmp))?;
    let mut w = std::io::BufWriter::new(file);
    write(&mut w)?;
    w.flush().map_err(io_err(&tmp))?;
    drop(w);
    std::fs::rename(&tmp, path).map_err(io_err(path))
}

fn write_vtk(path: &Path, vtk: Vtk) -> Result<(), ReportError> {
    write_atomic(path, |w| vtk.write_xml(w).map_err(vtk_err(path)))
}

/// The text of a `.pvd` series file listing `frames` of `prefix_NNNNN.ext`.
pub fn pvd_text(frames: &[Frame], prefix: &str, ext: &str) -> String {
    let mut s = String::from(
        "<?xml version=\"1.0\"?>\n\
         <!-- demsweep: timestep = simulated time since the intruder started moving, s; \
         depth_m = depth of its bottom face below the free surface, m -->\n\
         <VTKFile type=\"Collection\" version=\"0.1\" byte_order=\"LittleEndian\">\n  <Collection>\n",
    );
    for f in frames {
        s.push_str(&format!(
            "    <DataSet timestep=\"{:e}\" group=\"\" part=\"0\" file=\"{}\" depth_m=\"{:e}\"/>\n",
            f.time_s,
            frame_file(prefix, ext, f.index),
            f.depth_m
        ));
    }
    s.push_str("  </Collection>\n</VTKFile>\n");
    s
}

/// A frame's file name relative to the run folder.
pub fn frame_file(prefix: &str, ext: &str, index: usize) -> String {
    format!("{VTK_DIR}/{prefix}_{index:05}.{ext}")
}

/// Reads the frames listed in a `.pvd` written by [`pvd_text`] (others are not read).
pub fn read_pvd(text: &str) -> Vec<Frame> {
    let attr = |line: &str, name: &str| -> Option<String> {
        let start = line.find(&format!(" {name}=\""))? + name.len() + 3;
        let len = line[start..].find('"')?;
        Some(line[start..start + len].to_string())
    };
    text.lines()
        .filter(|l| l.trim_start().starts_with("<DataSet "))
        .filter_map(|l| {
            let file = attr(l, "file")?;
            let index = file.rsplit('_').next()?.split('.').next()?.parse().ok()?;
            Some(Frame {
                index,
                time_s: attr(l, "timestep")?.parse().ok()?,
                depth_m: attr(l, "depth_m")?.parse().ok()?,
            })
        })
        .collect()
}

/// The series of VTK frames of one run.
pub struct VtkSeries {
    out: PathBuf,
    every: f64,
    /// Travel at which the next grid frame is due, m.
    next_travel: f64,
    frames: Vec<Frame>,
    /// Steps of the last frame written (never two frames of one state).
    last_steps: Option<u64>,
    /// Resumed: the frames read from the old series that are not yet reconciled.
    resumed: bool,
}

impl VtkSeries {
    /// A series in run folder `out`, a frame every `every` m of travel (finite, > 0).
    ///
    /// With `resume`, the frames of an earlier invocation listed in `out`'s `.pvd` files are
    /// kept up to the resumed state (a run resumed from a checkpoint writes the same states,
    /// so later frames are written again).
    pub fn new(out: &Path, every: f64, resume: bool) -> Result<Self, ReportError> {
        let dir = out.join(VTK_DIR);
        std::fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        let frames = if resume {
            std::fs::read_to_string(out.join(GRAINS_PVD))
                .map(|t| read_pvd(&t))
                .unwrap_or_default()
        } else {
            Vec::new()
        };
        Ok(VtkSeries {
            out: out.to_path_buf(),
            every,
            next_travel: 0.0,
            frames,
            last_steps: None,
            resumed: resume,
        })
    }

    /// The frames written (or kept) so far.
    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }

    /// Writes the start frame: the intruder placed over the settled `bed` of `spec`.
    pub fn start(&mut self, spec: &RunSpec, bed: &Bed) -> Result<(), ReportError> {
        self.write_frame(&Penetration::new(spec, bed.clone()))
    }

    /// Called between chunks: writes a frame when one is due (or the run is done).
    pub fn observe(&mut self, pen: &Penetration) -> Result<(), ReportError> {
        let Some(intruder) = pen.world().intruder.as_ref() else {
            return Ok(());
        };
        let time = pen.progress().steps_done as f64 * pen.world().dt;
        if std::mem::take(&mut self.resumed) {
            // Keep the old frames before this state; the grid goes on from the last one.
            self.frames.retain(|f| f.time_s < time * (1.0 - 1e-12));
            self.next_travel = match self.frames.last() {
                Some(f) => self.next_mark(f.time_s * intruder.speed),
                None => 0.0,
            };
        }
        let travel = intruder.start_bottom_z - intruder.bottom_z;
        if travel >= self.next_travel * (1.0 - 1e-9) || pen.is_done() {
            self.write_frame(pen)?;
        }
        Ok(())
    }

    /// The first grid mark strictly after `travel`, m.
    fn next_mark(&self, travel: f64) -> f64 {
        ((travel / self.every + 1e-9).floor() + 1.0) * self.every
    }

    /// Writes the frame of `pen`'s current state and rewrites the `.pvd` files.
    pub fn write_frame(&mut self, pen: &Penetration) -> Result<(), ReportError> {
        let progress = pen.progress();
        if self.last_steps == Some(progress.steps_done) {
            return Ok(());
        }
        let world = pen.world();
        let Some(intruder) = world.intruder.as_ref() else {
            return Ok(());
        };
        let index = self.frames.last().map_or(0, |f| f.index + 1);
        let grains = self.out.join(frame_file("grains", "vtu", index));
        write_vtk(&grains, grains_vtk(world))?;
        let body = self.out.join(frame_file("intruder", "vtp", index));
        write_vtk(&body, intruder_vtk(intruder))?;
        self.frames.push(Frame {
            index,
            time_s: progress.steps_done as f64 * world.dt,
            depth_m: progress.depth_m,
        });
        self.last_steps = Some(progress.steps_done);
        self.next_travel = self.next_mark(intruder.start_bottom_z - intruder.bottom_z);
        for (name, prefix, ext) in [
            (GRAINS_PVD, "grains", "vtu"),
            (INTRUDER_PVD, "intruder", "vtp"),
        ] {
            let text = pvd_text(&self.frames, prefix, ext);
            write_atomic(&self.out.join(name), |w| {
                w.write_all(text.as_bytes())
                    .map_err(io_err(&self.out.join(name)))
            })?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pvd_round_trips() {
        let frames = vec![
            Frame {
                index: 0,
                time_s: 0.0,
                depth_m: -0.004,
            },
            Frame {
                index: 1,
                time_s: 0.125,
                depth_m: 1.5e-3,
            },
        ];
        let text = pvd_text(&frames, "grains", "vtu");
        assert!(text.contains("file=\"vtk/grains_00001.vtu\""));
        assert_eq!(read_pvd(&text), frames);
    }

    #[test]
    fn prism_mesh_is_closed_and_outward() {
        for section in [
            Section::Circle { radius: 0.01 },
            Section::from_shape(
                &crate::spec::RunSpec::from_toml("[intruder]\nshape = \"triangle\"\n")
                    .unwrap()
                    .intruder
                    .shape,
                0.02,
            ),
        ] {
            let intruder = Intruder {
                section,
                height: 0.05,
                start_bottom_z: 0.1,
                speed: 0.003,
                steps_moved: 0,
                bottom_z: 0.1,
            };
            let vtk = intruder_vtk(&intruder);
            let DataSet::PolyData { pieces, .. } = vtk.data else {
                panic!("poly data")
            };
            let vtkio::model::Piece::Inline(p) = &pieces[0] else {
                panic!("inline")
            };
            let pts: Vec<f64> = p.points.clone().into_vec().unwrap();
            let Some(VertexNumbers::XML {
                connectivity,
                offsets,
            }) = &p.polys
            else {
                panic!("polys")
            };
            // every directed edge once, and its reverse once: closed and consistently oriented
            let mut edges = std::collections::BTreeMap::new();
            let mut start = 0usize;
            let mut volume6 = 0.0; // divergence theorem: 6 V = Σ over faces of fan triangles
            for &end in offsets {
                let f = &connectivity[start..end as usize];
                for k in 0..f.len() {
                    *edges.entry((f[k], f[(k + 1) % f.len()])).or_insert(0) += 1;
                }
                let p3 = |i: u64| {
                    let i = i as usize * 3;
                    [pts[i], pts[i + 1], pts[i + 2]]
                };
                let a = p3(f[0]);
                for k in 1..f.len() - 1 {
                    let (b, c) = (p3(f[k]), p3(f[k + 1]));
                    volume6 += a[0] * (b[1] * c[2] - b[2] * c[1])
                        - a[1] * (b[0] * c[2] - b[2] * c[0])
                        + a[2] * (b[0] * c[1] - b[1] * c[0]);
                }
                start = end as usize;
            }
            assert!(edges.values().all(|&c| c == 1));
            assert!(edges.keys().all(|&(a, b)| edges.contains_key(&(b, a))));
            assert!(volume6 > 0.0, "outward normals give a positive volume");
        }
    }
}
