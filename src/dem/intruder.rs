//! The intruder: a rigid prism (axis z, through x = y = 0) with a circular or convex-polygon
//! cross-section, moved downwards at constant velocity.
//!
//! Geometry: the solid prism is the product P × [z_b, z_t] of its cross-section P and its
//! height interval, so the point of the prism closest to a grain centre c is
//!
//! ```text
//!   q = (closest point of P to (c_x, c_y),  clamp(c_z, z_b, z_t))
//! ```
//!
//! (the projection onto a product of convex sets is the product of the projections). The
//! contact normal is n = (c − q)/|c − q| and the overlap δ = R − |c − q|.
//!
//! Faces (docs/model.md, "Faces of the intruder"): q strictly inside P on the bottom plane → bottom face;
//! q on the side → lateral face with the horizontal face normal n_h/|n_h|; on the bottom
//! rim the contact goes to the face whose normal is nearer to n: bottom when −n_z ≥ |n_h|
//! (and is flagged `rim`, so that the rim's share can be reported apart).
//! Contacts on the top face (a buried intruder) count in the total force only.

use super::contact::Touch;
use super::vec3::Vec3;
use crate::spec::Shape;
use serde::{Deserialize, Serialize};

/// Which face of the intruder a contact is on.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[repr(u8)]
pub enum Face {
    Bottom = 0,
    Lateral = 1,
    Top = 2,
}

/// A cross-section in the xy plane, centred on the axis.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Section {
    /// A circle of this radius, m.
    Circle { radius: f64 },
    /// A convex polygon (counter-clockwise vertices, m) with its edges' outward unit normals.
    Polygon {
        vertices: Vec<[f64; 2]>,
        normals: Vec<[f64; 2]>,
    },
}

impl Section {
    /// The section of a spec's shape (polygons are already scaled to area π R̃²).
    pub fn from_shape(shape: &Shape, radius: f64) -> Self {
        match shape {
            Shape::Cylinder => Section::Circle { radius },
            Shape::Polygon(v) => {
                let n = v.len();
                let normals = (0..n)
                    .map(|k| {
                        let (a, b) = (v[k], v[(k + 1) % n]);
                        let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
                        let len = (ex * ex + ey * ey).sqrt();
                        [ey / len, -ex / len]
                    })
                    .collect();
                Section::Polygon {
                    vertices: v.clone(),
                    normals,
                }
            }
        }
    }

    /// The point of the filled section closest to (x, y), and whether (x, y) is inside.
    pub fn closest_point(&self, x: f64, y: f64) -> ([f64; 2], bool) {
        match self {
            Section::Circle { radius } => {
                let r2 = x * x + y * y;
                if r2 <= radius * radius {
                    ([x, y], true)
                } else {
                    let s = radius / r2.sqrt();
                    ([x * s, y * s], false)
                }
            }
            Section::Polygon { vertices, normals } => {
                let n = vertices.len();
                let outside = (0..n).any(|k| {
                    let (a, nn) = (vertices[k], normals[k]);
                    (x - a[0]) * nn[0] + (y - a[1]) * nn[1] > 0.0
                });
                if !outside {
                    return ([x, y], true);
                }
                let mut best = [x, y];
                let mut best_d2 = f64::INFINITY;
                for k in 0..n {
                    let (a, b) = (vertices[k], vertices[(k + 1) % n]);
                    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
                    let t =
                        (((x - a[0]) * ex + (y - a[1]) * ey) / (ex * ex + ey * ey)).clamp(0.0, 1.0);
                    let q = [a[0] + t * ex, a[1] + t * ey];
                    let d2 = (x - q[0]).powi(2) + (y - q[1]).powi(2);
                    if d2 < best_d2 {
                        best_d2 = d2;
                        best = q;
                    }
                }
                (best, false)
            }
        }
    }

    /// Distance from an inside point (x, y) to the section's boundary, m, and the outward
    /// horizontal normal of the nearest side.
    fn depth_inside(&self, x: f64, y: f64) -> (f64, [f64; 2]) {
        match self {
            Section::Circle { radius } => {
                let r = (x * x + y * y).sqrt();
                let dir = if r > 0.0 { [x / r, y / r] } else { [1.0, 0.0] };
                (radius - r, dir)
            }
            Section::Polygon { vertices, normals } => {
                let mut best = (f64::INFINITY, [1.0, 0.0]);
                for (a, nn) in vertices.iter().zip(normals) {
                    let d = -((x - a[0]) * nn[0] + (y - a[1]) * nn[1]);
                    if d < best.0 {
                        best = (d, *nn);
                    }
                }
                best
            }
        }
    }
}

/// A grain touching the intruder: the contact, its face and the face's outward unit normal.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PrismTouch {
    pub touch: Touch,
    pub face: Face,
    /// Outward unit normal of the face the contact is on (horizontal for lateral contacts).
    pub face_normal: Vec3,
    /// Whether the grain touches the bottom rim (the edge between the bottom and the side
    /// faces: centre below the bottom, outside the section); `face` then says which face
    /// the nearer-normal rule gave it.
    pub rim: bool,
}

/// Geometry: a sphere (centre m, radius m) against the prism `section` × [z_bottom, z_top].
/// `None` when they do not overlap.
pub fn sphere_prism(
    section: &Section,
    z_bottom: f64,
    z_top: f64,
    centre: Vec3,
    radius: f64,
) -> Option<PrismTouch> {
    let (q_xy, inside) = section.closest_point(centre.x, centre.y);
    let q = Vec3::new(q_xy[0], q_xy[1], centre.z.clamp(z_bottom, z_top));
    let d = centre - q;
    let d2 = d.norm2();
    if d2 >= radius * radius {
        return None;
    }
    const DOWN: Vec3 = Vec3::new(0.0, 0.0, -1.0);
    const UP: Vec3 = Vec3::new(0.0, 0.0, 1.0);
    if d2 == 0.0 {
        // The centre is inside the solid: push it out through the nearest face.
        let (side_depth, side_n) = section.depth_inside(centre.x, centre.y);
        let below = centre.z - z_bottom;
        let above = z_top - centre.z;
        let side = Vec3::new(side_n[0], side_n[1], 0.0);
        let (depth, normal, face) = if below <= above && below <= side_depth {
            (below, DOWN, Face::Bottom)
        } else if above <= side_depth {
            (above, UP, Face::Top)
        } else {
            (side_depth, side, Face::Lateral)
        };
        return Some(PrismTouch {
            touch: Touch {
                normal,
                overlap: radius + depth,
            },
            face,
            face_normal: normal,
            rim: false,
        });
    }
    let dist = d2.sqrt();
    let normal = d * (1.0 / dist);
    let touch = Touch {
        normal,
        overlap: radius - dist,
    };
    let horizontal = Vec3::new(normal.x, normal.y, 0.0);
    let h_len = horizontal.norm();
    let lateral = |touch| PrismTouch {
        touch,
        face: Face::Lateral,
        face_normal: horizontal * (1.0 / h_len),
        rim: false,
    };
    let face = if inside {
        if centre.z < z_bottom {
            PrismTouch {
                touch,
                face: Face::Bottom,
                face_normal: DOWN,
                rim: false,
            }
        } else {
            PrismTouch {
                touch,
                face: Face::Top,
                face_normal: UP,
                rim: false,
            }
        }
    } else if centre.z < z_bottom {
        let on_rim = if -normal.z >= h_len {
            PrismTouch {
                touch,
                face: Face::Bottom,
                face_normal: DOWN,
                rim: false,
            }
        } else {
            lateral(touch)
        };
        PrismTouch {
            rim: true,
            ..on_rim
        }
    } else if centre.z > z_top {
        PrismTouch {
            touch,
            face: Face::Top,
            face_normal: UP,
            rim: false,
        }
    } else {
        lateral(touch)
    };
    Some(face)
}

/// The intruder as a moving rigid body.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Intruder {
    pub section: Section,
    /// Height L of the prism, m.
    pub height: f64,
    /// Bottom-face height when the motion started, m.
    pub start_bottom_z: f64,
    /// Downward speed, m/s.
    pub speed: f64,
    /// Steps taken since the motion started.
    pub steps_moved: u64,
    /// Current bottom-face height, m (start_bottom_z − speed · steps_moved · Δt).
    pub bottom_z: f64,
}

impl Intruder {
    /// Velocity vector, m/s.
    pub fn velocity(&self) -> Vec3 {
        Vec3::new(0.0, 0.0, -self.speed)
    }
    pub fn top_z(&self) -> f64 {
        self.bottom_z + self.height
    }
    /// Advances the prescribed motion by one step of `dt` s (exact in the step count, so a
    /// resumed run lands on the same positions).
    pub fn advance(&mut self, dt: f64) {
        self.steps_moved += 1;
        self.bottom_z = self.start_bottom_z - self.speed * (self.steps_moved as f64 * dt);
    }
    /// Contact of a sphere with the intruder.
    #[inline]
    pub fn touch(&self, centre: Vec3, radius: f64) -> Option<PrismTouch> {
        sphere_prism(&self.section, self.bottom_z, self.top_z(), centre, radius)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::spec::RunSpec;

    fn section(shape: &str) -> Section {
        let s = RunSpec::from_toml(&format!("[intruder]\nshape = \"{shape}\"\naspect = 2.0\n"))
            .unwrap();
        Section::from_shape(&s.intruder.shape, s.intruder.radius)
    }

    const R: f64 = 0.002;

    #[test]
    fn bottom_face_contact_for_every_shape() {
        for shape in ["cylinder", "triangle", "square", "hexagon", "rectangle"] {
            let s = section(shape);
            let t = sphere_prism(&s, 0.0, 0.05, Vec3::new(0.001, -0.002, -0.0015), R).unwrap();
            assert_eq!(t.face, Face::Bottom, "{shape}");
            assert_eq!(t.touch.normal, Vec3::new(0.0, 0.0, -1.0));
            assert!((t.touch.overlap - 0.0005).abs() < 1e-12);
            assert_eq!(t.face_normal, Vec3::new(0.0, 0.0, -1.0));
        }
    }

    #[test]
    fn lateral_contact_on_a_flat_side_has_the_edge_normal() {
        // square of area pi (0.02)^2: half side = sqrt(pi) * 0.01
        let s = section("square");
        let half = std::f64::consts::PI.sqrt() * 0.01;
        let t = sphere_prism(&s, 0.0, 0.05, Vec3::new(half + 0.0015, 0.003, 0.02), R).unwrap();
        assert_eq!(t.face, Face::Lateral);
        assert!((t.touch.normal.x - 1.0).abs() < 1e-12);
        assert!((t.touch.overlap - 0.0005).abs() < 1e-12);
        assert!((t.face_normal.x - 1.0).abs() < 1e-12 && t.face_normal.z == 0.0);
    }

    #[test]
    fn cylinder_side_normal_is_radial() {
        let s = section("cylinder");
        let dir = Vec3::new(0.6, 0.8, 0.0);
        let c = dir * (0.02 + 0.0018) + Vec3::new(0.0, 0.0, 0.01);
        let t = sphere_prism(&s, 0.0, 0.05, c, R).unwrap();
        assert_eq!(t.face, Face::Lateral);
        assert!((t.touch.normal - dir).norm() < 1e-12);
        assert!((t.touch.overlap - 0.0002).abs() < 1e-12);
    }

    #[test]
    fn rim_goes_to_the_nearer_face() {
        let s = section("cylinder");
        // below and outside the rim, mostly below: bottom
        let t = sphere_prism(&s, 0.0, 0.05, Vec3::new(0.0203, 0.0, -0.0015), R).unwrap();
        assert_eq!(t.face, Face::Bottom);
        assert!(t.touch.normal.z < 0.0 && t.touch.normal.x > 0.0);
        // mostly outside: lateral
        let t = sphere_prism(&s, 0.0, 0.05, Vec3::new(0.0215, 0.0, -0.0003), R).unwrap();
        assert_eq!(t.face, Face::Lateral);
        assert!((t.face_normal - Vec3::new(1.0, 0.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn polygon_corner_contact() {
        let s = section("triangle");
        let Section::Polygon { vertices, .. } = &s else {
            panic!()
        };
        let v = vertices[0];
        let dir = Vec3::new(v[0], v[1], 0.0) * (1.0 / (v[0] * v[0] + v[1] * v[1]).sqrt());
        let c = Vec3::new(v[0], v[1], 0.02) + dir * 0.0015;
        let t = sphere_prism(&s, 0.0, 0.05, c, R).unwrap();
        assert_eq!(t.face, Face::Lateral);
        assert!((t.touch.normal - dir).norm() < 1e-12);
        assert!((t.touch.overlap - 0.0005).abs() < 1e-12);
        // a corner of the bottom rim, straight below the vertex: bottom face
        let c = Vec3::new(v[0] * 0.999, v[1] * 0.999, -0.0015);
        assert_eq!(
            sphere_prism(&s, 0.0, 0.05, c, R).unwrap().face,
            Face::Bottom
        );
    }

    #[test]
    fn no_contact_when_apart_and_top_face_is_top() {
        let s = section("hexagon");
        assert!(sphere_prism(&s, 0.0, 0.05, Vec3::new(0.0, 0.0, -0.0021), R).is_none());
        assert!(sphere_prism(&s, 0.0, 0.05, Vec3::new(0.03, 0.0, 0.01), R).is_none());
        let t = sphere_prism(&s, 0.0, 0.05, Vec3::new(0.0, 0.0, 0.0515), R).unwrap();
        assert_eq!(t.face, Face::Top);
    }

    #[test]
    fn centre_inside_is_pushed_out_of_the_nearest_face() {
        let s = section("cylinder");
        let t = sphere_prism(&s, 0.0, 0.05, Vec3::new(0.0, 0.0, 0.0005), R).unwrap();
        assert_eq!(t.face, Face::Bottom);
        assert!((t.touch.overlap - 0.0025).abs() < 1e-12);
    }
}
