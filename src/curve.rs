//! The force–depth curve of one penetration: what the solver produces and the analysis reads.
//!
//! One sample per window of intruder travel (`solver.sample_travel`), forces averaged over
//! the window. CSV form (README "Running a penetration"), SI units, floats written in the
//! shortest form that reads back to the same bits:
//!
//! ```text
//! depth_m,f_bottom_n,f_lat_normal_n,f_lat_tangential_n,f_lateral_z_n,f_total_z_n,f_rim_z_n
//! ```
//!
//! `f_rim_z_n` is the vertical force of the contacts on the bottom rim, already counted in
//! `f_bottom_n` or `f_lateral_z_n` by the nearer-normal rule (docs/model.md, "Faces"): with
//! it a user can move the rim to either face, e.g. to compare with a code that splits faces
//! another way.

use serde::{Deserialize, Serialize};

/// The CSV header of a curve.
pub const CSV_HEADER: &str =
    "depth_m,f_bottom_n,f_lat_normal_n,f_lat_tangential_n,f_lateral_z_n,f_total_z_n,f_rim_z_n";

/// One sample of a curve.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CurveSample {
    /// Depth h = z_s − z_bottom of the intruder's bottom face below the free surface, m
    /// (negative while it is still above the surface).
    pub depth_m: f64,
    /// Vertical force on the bottom face, N, positive up (resisting).
    pub f_bottom_n: f64,
    /// Σ over lateral contacts of |component along the contact normal|, N.
    pub f_lat_normal_n: f64,
    /// Σ over lateral contacts of |component across the contact normal| (friction), N.
    pub f_lat_tangential_n: f64,
    /// Vertical resultant on the side faces, N.
    pub f_lateral_z_n: f64,
    /// Vertical resultant on the whole intruder, N.
    pub f_total_z_n: f64,
    /// Vertical resultant of the bottom-rim contacts (part of `f_bottom_n` or
    /// `f_lateral_z_n`), N.
    pub f_rim_z_n: f64,
}

impl CurveSample {
    fn values(&self) -> [f64; 7] {
        [
            self.depth_m,
            self.f_bottom_n,
            self.f_lat_normal_n,
            self.f_lat_tangential_n,
            self.f_lateral_z_n,
            self.f_total_z_n,
            self.f_rim_z_n,
        ]
    }
}

/// A force–depth curve.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Curve {
    pub samples: Vec<CurveSample>,
}

/// A curve file that cannot be read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CurveError {
    #[error("the curve is empty (no header)")]
    Empty,
    #[error("wrong header: expected `{CSV_HEADER}`, found `{0}`")]
    Header(String),
    #[error("line {line}: expected {expected} comma-separated values (one per header column), found {found}")]
    Columns {
        line: usize,
        expected: usize,
        found: usize,
    },
    #[error("no `{column}` column: a curve needs `depth_m` (m) and `f_bottom_n` (N); the header is `{header}`")]
    Missing {
        column: &'static str,
        header: String,
    },
    #[error("column `{0}` appears twice in the header")]
    Duplicate(&'static str),
    #[error("line {line}, column `{column}`: `{text}` is not a finite number")]
    Value {
        line: usize,
        column: &'static str,
        text: String,
    },
}

const COLUMNS: [&str; 7] = [
    "depth_m",
    "f_bottom_n",
    "f_lat_normal_n",
    "f_lat_tangential_n",
    "f_lateral_z_n",
    "f_total_z_n",
    "f_rim_z_n",
];

impl Curve {
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The CSV text, header first.
    pub fn to_csv(&self) -> String {
        let mut s = String::with_capacity(64 * (self.samples.len() + 1));
        s.push_str(CSV_HEADER);
        s.push('\n');
        for sample in &self.samples {
            let v = sample.values();
            s.push_str(&format!(
                "{},{},{},{},{},{},{}\n",
                v[0], v[1], v[2], v[3], v[4], v[5], v[6]
            ));
        }
        s
    }

    /// Whether this is a whole penetration of an intruder of height `target_depth_m` (m)
    /// sampled every `sample_travel_m` (m): the protocol starts above the surface and ends at
    /// h = L, so the depths rise strictly from h <= 0 to within one sample of L, and the
    /// magnitude sums are >= 0. The service checks a worker's curve with it before the result
    /// is stored and cached; Err is the rule broken.
    pub fn check_whole_run(&self, target_depth_m: f64, sample_travel_m: f64) -> Result<(), String> {
        let (Some(first), Some(last)) = (self.samples.first(), self.samples.last()) else {
            return Err("has no samples".into());
        };
        if first.depth_m > 0.0 {
            return Err(format!(
                "must start above the surface (h <= 0), starts at h = {} m",
                first.depth_m
            ));
        }
        if last.depth_m < target_depth_m - 2.5 * sample_travel_m {
            return Err(format!(
                "must reach the intruder height L = {target_depth_m} m, ends at h = {} m",
                last.depth_m
            ));
        }
        if last.depth_m > target_depth_m + 2.5 * sample_travel_m {
            return Err(format!(
                "must end at L = {target_depth_m} m, goes on to h = {} m",
                last.depth_m
            ));
        }
        if let Some(k) = self
            .samples
            .windows(2)
            .position(|w| w[1].depth_m <= w[0].depth_m)
        {
            return Err(format!(
                "depths must rise from sample to sample (sample {})",
                k + 1
            ));
        }
        if let Some(k) = self
            .samples
            .iter()
            .position(|s| s.f_lat_normal_n < 0.0 || s.f_lat_tangential_n < 0.0)
        {
            return Err(format!(
                "f_lat_normal_n and f_lat_tangential_n are sums of magnitudes, >= 0 (sample {k})"
            ));
        }
        Ok(())
    }

    /// Reads the CSV text this program writes: the header must be [`CSV_HEADER`] exactly
    /// (a worker's upload, a stored curve); every value must be a finite number.
    pub fn from_csv(text: &str) -> Result<Curve, CurveError> {
        let header = text
            .lines()
            .find(|l| !l.trim().is_empty())
            .ok_or(CurveError::Empty)?;
        if header.trim() != CSV_HEADER {
            return Err(CurveError::Header(header.trim().to_string()));
        }
        Self::from_csv_columns(text)
    }

    /// Reads a curve from anyone's CSV by column name: `depth_m` (m) and `f_bottom_n` (N)
    /// are required, the other force columns of [`CSV_HEADER`] are optional (0 where absent)
    /// and may come in any order, unknown columns are ignored. Every value read must be a
    /// finite number.
    pub fn from_csv_columns(text: &str) -> Result<Curve, CurveError> {
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty());
        let (_, header) = lines.next().ok_or(CurveError::Empty)?;
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        // where each known column sits in the file, if it is there
        let mut at = [None; 7];
        for (c, name) in COLUMNS.iter().enumerate() {
            let mut found = names.iter().enumerate().filter(|(_, n)| *n == name);
            at[c] = found.next().map(|(i, _)| i);
            if found.next().is_some() {
                return Err(CurveError::Duplicate(name));
            }
        }
        for required in [0, 1] {
            if at[required].is_none() {
                return Err(CurveError::Missing {
                    column: COLUMNS[required],
                    header: header.trim().to_string(),
                });
            }
        }
        let mut samples = Vec::new();
        for (k, line) in lines {
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            if fields.len() != names.len() {
                return Err(CurveError::Columns {
                    line: k + 1,
                    expected: names.len(),
                    found: fields.len(),
                });
            }
            let mut v = [0.0; 7];
            for (c, slot) in at.iter().enumerate() {
                let Some(i) = *slot else { continue };
                v[c] = fields[i]
                    .parse::<f64>()
                    .ok()
                    .filter(|x| x.is_finite())
                    .ok_or_else(|| CurveError::Value {
                        line: k + 1,
                        column: COLUMNS[c],
                        text: fields[i].to_string(),
                    })?;
            }
            samples.push(CurveSample {
                depth_m: v[0],
                f_bottom_n: v[1],
                f_lat_normal_n: v[2],
                f_lat_tangential_n: v[3],
                f_lateral_z_n: v[4],
                f_total_z_n: v[5],
                f_rim_z_n: v[6],
            });
        }
        Ok(Curve { samples })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_round_trip_is_bit_exact() {
        let c = Curve {
            samples: vec![CurveSample {
                depth_m: 0.1 + 0.2,
                f_bottom_n: 1.0 / 3.0,
                f_lat_normal_n: 1e-300,
                f_lat_tangential_n: -0.0,
                f_lateral_z_n: 123456.789,
                f_total_z_n: f64::MIN_POSITIVE,
                f_rim_z_n: 2.5,
            }],
        };
        let back = Curve::from_csv(&c.to_csv()).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn a_whole_run_starts_above_the_surface_and_ends_at_l() {
        let run = |depths: &[f64]| Curve {
            samples: depths
                .iter()
                .map(|&d| CurveSample {
                    depth_m: d,
                    ..CurveSample::default()
                })
                .collect(),
        };
        let (l, dz) = (0.01, 0.001);
        let whole: Vec<f64> = (0..=12).map(|k| -0.002 + k as f64 * dz).collect();
        assert_eq!(run(&whole).check_whole_run(l, dz), Ok(()));
        assert!(run(&[])
            .check_whole_run(l, dz)
            .unwrap_err()
            .contains("no samples"));
        assert!(run(&whole[3..])
            .check_whole_run(l, dz)
            .unwrap_err()
            .contains("above"));
        assert!(run(&whole[..8])
            .check_whole_run(l, dz)
            .unwrap_err()
            .contains("reach"));
        let mut back = whole.clone();
        back.swap(4, 5);
        assert!(run(&back)
            .check_whole_run(l, dz)
            .unwrap_err()
            .contains("rise"));
        let mut c = run(&whole);
        c.samples[3].f_lat_normal_n = -1.0;
        assert!(c.check_whole_run(l, dz).unwrap_err().contains(">= 0"));
    }

    #[test]
    fn a_curve_from_anywhere_is_read_by_column_name() {
        let two = "f_bottom_n,time_s,depth_m\n0,0.1,-0.001\n2.5,0.2,0.001\n";
        let c = Curve::from_csv_columns(two).unwrap();
        assert_eq!(c.len(), 2);
        assert_eq!(
            (c.samples[1].depth_m, c.samples[1].f_bottom_n),
            (0.001, 2.5)
        );
        assert_eq!(c.samples[1].f_total_z_n, 0.0, "absent columns read as 0");
        // the strict reader refuses the same text, the by-name one reads its own format
        assert!(matches!(Curve::from_csv(two), Err(CurveError::Header(_))));
        let own = Curve::from_csv_columns(&c.to_csv()).unwrap();
        assert_eq!(own, c);
        match Curve::from_csv_columns("depth_m,f_total_z_n\n0.1,2\n") {
            Err(CurveError::Missing { column, .. }) => assert_eq!(column, "f_bottom_n"),
            other => panic!("{other:?}"),
        }
        assert_eq!(
            Curve::from_csv_columns("depth_m,f_bottom_n,depth_m\n"),
            Err(CurveError::Duplicate("depth_m"))
        );
    }

    #[test]
    fn bad_csv_names_the_problem() {
        assert_eq!(Curve::from_csv(""), Err(CurveError::Empty));
        assert!(matches!(
            Curve::from_csv("a,b\n"),
            Err(CurveError::Header(_))
        ));
        let nan = format!("{CSV_HEADER}\n0.1,NaN,0,0,0,0,0\n");
        assert!(matches!(
            Curve::from_csv(&nan),
            Err(CurveError::Value {
                column: "f_bottom_n",
                ..
            })
        ));
        let short = format!("{CSV_HEADER}\n0.1,2\n");
        assert!(matches!(
            Curve::from_csv(&short),
            Err(CurveError::Columns { .. })
        ));
    }
}
