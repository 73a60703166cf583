//! Packings in and out: grain centres and radii as text, so that a bed can be moved between
//! demsweep and other codes (LIGGGHTS, Yade, a user's script). Pure: text in, text out.
//!
//! Two formats are read and written, both in SI units (m):
//!
//! - CSV with the header `x_m,y_m,z_m,radius_m` (an `id` column, if present, is ignored);
//! - LIGGGHTS / LAMMPS `dump custom` text whose `ITEM: ATOMS` line names at least
//!   `x y z radius` (`id` and others allowed, in any order); the last snapshot is read.
//!
//! Grains keep their order; ids are reassigned 0..n in file order. [`Packing::to_csv`] and
//! [`Packing::to_liggghts_dump`] print floats in shortest round-trip form, so a packing
//! written and read back is bitwise the same.

use super::grains::Grains;
use super::vec3::Vec3;

/// Grain centres (m) and radii (m).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Packing {
    pub pos: Vec<Vec3>,
    pub radius: Vec<f64>,
}

/// A packing text that cannot be read: the line (1-based) and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("line {line}: {message}")]
pub struct PackingError {
    pub line: usize,
    pub message: String,
}

fn err(line: usize, message: impl Into<String>) -> PackingError {
    PackingError {
        line,
        message: message.into(),
    }
}

impl Packing {
    /// The packing of a set of grains (positions and radii, in the grains' order).
    pub fn of_grains(grains: &Grains) -> Self {
        let mut order: Vec<usize> = (0..grains.len()).collect();
        order.sort_by_key(|&k| grains.id[k]);
        Packing {
            pos: order.iter().map(|&k| grains.pos[k]).collect(),
            radius: order.iter().map(|&k| grains.radius[k]).collect(),
        }
    }

    pub fn len(&self) -> usize {
        self.pos.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// Reads either format: a LIGGGHTS dump if the text has an `ITEM: ATOMS` line, else CSV.
    pub fn parse(text: &str) -> Result<Self, PackingError> {
        let p = if text.lines().any(|l| l.starts_with("ITEM: ATOMS")) {
            Self::parse_liggghts_dump(text)?
        } else {
            Self::parse_csv(text)?
        };
        if p.is_empty() {
            return Err(err(1, "the packing has no grains"));
        }
        Ok(p)
    }

    /// Reads CSV with a header naming `x_m`, `y_m`, `z_m` and `radius_m` (also accepted:
    /// `x`, `y`, `z`, `radius`).
    pub fn parse_csv(text: &str) -> Result<Self, PackingError> {
        let mut lines = text
            .lines()
            .enumerate()
            .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
        let (hline, header) = lines.next().ok_or_else(|| err(1, "empty file"))?;
        let names: Vec<&str> = header.split(',').map(str::trim).collect();
        let col = |a: &str, b: &str| {
            names
                .iter()
                .position(|n| *n == a || *n == b)
                .ok_or_else(|| err(hline + 1, format!("the header has no `{a}` column")))
        };
        let cols = [
            col("x_m", "x")?,
            col("y_m", "y")?,
            col("z_m", "z")?,
            col("radius_m", "radius")?,
        ];
        let mut p = Packing::default();
        for (k, line) in lines {
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            p.push_fields(k + 1, &fields, cols)?;
        }
        Ok(p)
    }

    /// Reads the last snapshot of a LIGGGHTS/LAMMPS `dump custom` text.
    pub fn parse_liggghts_dump(text: &str) -> Result<Self, PackingError> {
        let lines: Vec<&str> = text.lines().collect();
        let start = lines
            .iter()
            .rposition(|l| l.starts_with("ITEM: ATOMS"))
            .ok_or_else(|| err(1, "no `ITEM: ATOMS` line"))?;
        let names: Vec<&str> = lines[start]["ITEM: ATOMS".len()..]
            .split_whitespace()
            .collect();
        let col = |a: &str| {
            names.iter().position(|n| *n == a).ok_or_else(|| {
                err(
                    start + 1,
                    format!("the ATOMS line has no `{a}` column (dump custom ... x y z radius)"),
                )
            })
        };
        let cols = [col("x")?, col("y")?, col("z")?, col("radius")?];
        // The number of atoms, from the `ITEM: NUMBER OF ATOMS` block of this snapshot.
        let expected = lines[..start]
            .iter()
            .rposition(|l| l.starts_with("ITEM: NUMBER OF ATOMS"))
            .and_then(|k| lines.get(k + 1))
            .and_then(|l| l.trim().parse::<usize>().ok());
        let mut p = Packing::default();
        for (k, line) in lines.iter().enumerate().skip(start + 1) {
            if line.starts_with("ITEM:") {
                break;
            }
            if line.trim().is_empty() {
                continue;
            }
            let fields: Vec<&str> = line.split_whitespace().collect();
            p.push_fields(k + 1, &fields, cols)?;
        }
        if let Some(n) = expected {
            if n != p.len() {
                return Err(err(
                    start + 1,
                    format!("the snapshot announces {n} atoms but lists {}", p.len()),
                ));
            }
        }
        Ok(p)
    }

    fn push_fields(
        &mut self,
        line: usize,
        fields: &[&str],
        cols: [usize; 4],
    ) -> Result<(), PackingError> {
        let mut v = [0.0; 4];
        for (slot, &c) in v.iter_mut().zip(&cols) {
            let text = fields
                .get(c)
                .ok_or_else(|| err(line, format!("expected at least {} fields", c + 1)))?;
            *slot = text
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| err(line, format!("`{text}` is not a finite number")))?;
        }
        if v[3] <= 0.0 {
            return Err(err(line, format!("radius {} m must be > 0", v[3])));
        }
        self.pos.push(Vec3::new(v[0], v[1], v[2]));
        self.radius.push(v[3]);
        Ok(())
    }

    /// CSV `x_m,y_m,z_m,radius_m`, one grain a row in id order.
    pub fn to_csv(&self) -> String {
        let mut out = String::from("id,x_m,y_m,z_m,radius_m\n");
        for (k, (p, r)) in self.pos.iter().zip(&self.radius).enumerate() {
            out.push_str(&format!("{k},{},{},{},{}\n", p.x, p.y, p.z, r));
        }
        out
    }

    /// A LIGGGHTS `dump custom` snapshot (`id type x y z radius`, type 1) in a box of the
    /// given bounds (m): what LIGGGHTS writes with `dump ... custom 1 FILE id type x y z
    /// radius`.
    pub fn to_liggghts_dump(&self, lo: Vec3, hi: Vec3) -> String {
        let mut out = format!(
            "ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n{}\nITEM: BOX BOUNDS ff ff ff\n{} {}\n{} {}\n{} {}\nITEM: ATOMS id type x y z radius\n",
            self.len(),
            lo.x,
            hi.x,
            lo.y,
            hi.y,
            lo.z,
            hi.z
        );
        for (k, (p, r)) in self.pos.iter().zip(&self.radius).enumerate() {
            out.push_str(&format!("{} 1 {} {} {} {}\n", k + 1, p.x, p.y, p.z, r));
        }
        out
    }

    /// A LAMMPS/LIGGGHTS `read_data` file for `atom_style granular` (columns atom-ID
    /// atom-type diameter density x y z; kg/m³ and m), grains of type 1, `types` atom types
    /// declared (walls and the intruder take the others).
    pub fn to_lammps_data(&self, lo: Vec3, hi: Vec3, density: f64, types: usize) -> String {
        let mut out = format!(
            "demsweep packing: {} grains, SI units\n\n{} atoms\n{} atom types\n\n{} {} xlo xhi\n{} {} ylo yhi\n{} {} zlo zhi\n\nAtoms\n\n",
            self.len(),
            self.len(),
            types,
            lo.x,
            hi.x,
            lo.y,
            hi.y,
            lo.z,
            hi.z
        );
        for (k, (p, r)) in self.pos.iter().zip(&self.radius).enumerate() {
            out.push_str(&format!(
                "{} 1 {} {} {} {} {}\n",
                k + 1,
                2.0 * r,
                density,
                p.x,
                p.y,
                p.z
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Packing {
        Packing {
            pos: vec![
                Vec3::new(0.1, -0.2, 0.3),
                Vec3::new(1e-3, 2.5e-3, 1.0 / 3.0),
            ],
            radius: vec![0.00125, 0.0019999999999999],
        }
    }

    #[test]
    fn both_formats_round_trip_bitwise() {
        let p = sample();
        assert_eq!(Packing::parse(&p.to_csv()).unwrap(), p);
        let dump = p.to_liggghts_dump(Vec3::new(-1.0, -1.0, 0.0), Vec3::new(1.0, 1.0, 1.0));
        assert_eq!(Packing::parse(&dump).unwrap(), p);
    }

    #[test]
    fn reads_a_liggghts_dump_with_other_columns_and_two_snapshots() {
        let text = "ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n1\nITEM: BOX BOUNDS ff ff ff\n0 1\n0 1\n0 1\n\
                    ITEM: ATOMS id type x y z radius\n1 1 9 9 9 0.5\n\
                    ITEM: TIMESTEP\n100\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS ff ff ff\n0 1\n0 1\n0 1\n\
                    ITEM: ATOMS radius vx id z y x type\n0.002 0 2 0.3 0.2 0.1 1\n0.001 0 1 0.03 0.02 0.01 1\n";
        let p = Packing::parse(text).unwrap();
        assert_eq!(p.len(), 2);
        assert_eq!(p.pos[0], Vec3::new(0.1, 0.2, 0.3));
        assert_eq!(p.radius[1], 0.001);
    }

    #[test]
    fn bad_text_names_the_line() {
        let e = Packing::parse("x_m,y_m,z_m,radius_m\n0,0,0,0.001\n0,0,zz,0.001\n").unwrap_err();
        assert_eq!(e.line, 3);
        assert!(e.message.contains("zz"), "{e}");
        let e = Packing::parse("x,y,z\n0,0,0\n").unwrap_err();
        assert!(e.message.contains("radius"), "{e}");
        let e = Packing::parse("x,y,z,radius\n0,0,0,-1\n").unwrap_err();
        assert!(e.message.contains("> 0"), "{e}");
        let e = Packing::parse("x,y,z,radius\n").unwrap_err();
        assert!(e.message.contains("no grains"), "{e}");
        let e = Packing::parse(
            "ITEM: NUMBER OF ATOMS\n3\nITEM: ATOMS id x y z radius\n1 0 0 0 0.001\n",
        )
        .unwrap_err();
        assert!(e.message.contains("announces 3"), "{e}");
    }

    #[test]
    fn lammps_data_has_the_granular_columns() {
        let d = sample().to_lammps_data(Vec3::ZERO, Vec3::new(1.0, 1.0, 1.0), 1500.0, 3);
        assert!(d.contains("2 atoms\n3 atom types\n"));
        assert!(
            d.contains("\nAtoms\n\n1 1 0.0025 1500 0.1 -0.2 0.3\n"),
            "{d}"
        );
    }
}
