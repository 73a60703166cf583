//! `demsweep export`: a settled bed as a packing, or a spec's experiment as LIGGGHTS decks.

use super::{read_spec, settled_bed, CacheArgs};
use anyhow::{Context, Result};
use demsweep::dem::bed::grain_count;
use demsweep::dem::packing::Packing;
use demsweep::dem::vec3::Vec3;
use demsweep::runner::write_atomic;
use std::path::PathBuf;

#[derive(clap::Subcommand)]
pub enum ExportCommand {
    /// The settled bed of a spec (a TOML spec or a run folder; from the bed cache, else
    /// settled now) as OUT/packing.csv (x_m,y_m,z_m,radius_m) and OUT/packing.dump (LIGGGHTS
    /// `dump custom` id type x y z radius): the input of `bed.packing`.
    Bed {
        /// The run spec (TOML) or a run folder.
        spec: PathBuf,
        /// Output folder.
        out: PathBuf,
        #[command(flatten)]
        cache: CacheArgs,
    },
    /// LIGGGHTS 3.8 decks for the spec's experiment (settle, penetrate, the intruder's faces
    /// as STL meshes, run.sh, and a post-processing script that writes curve.csv): rerun any
    /// demsweep point in the other code.
    Liggghts {
        /// The run spec (TOML) or a run folder.
        spec: PathBuf,
        /// Output folder.
        out: PathBuf,
        /// Also write demsweep's settled bed of the spec (packing.data, in.settle_packing):
        /// run.sh then starts LIGGGHTS from demsweep's packing instead of pouring its own.
        #[arg(long)]
        with_bed: bool,
        /// Grains for LIGGGHTS to pour (default: as many as demsweep's settled bed of the
        /// spec has when it is in the cache, else demsweep's first estimate).
        #[arg(long)]
        grains: Option<usize>,
        #[command(flatten)]
        cache: CacheArgs,
    },
}

/// `demsweep export bed|liggghts`.
pub fn exec_export(command: ExportCommand) -> Result<()> {
    match command {
        ExportCommand::Bed { spec, out, cache } => {
            let spec = read_spec(&spec)?;
            let (bed, _, _) = settled_bed(&spec, &cache.cache(), false)?;
            let packing = Packing::of_grains(&bed.world.grains_in_box());
            let b = &spec.bed;
            let lo = Vec3::new(-0.5 * b.width, -0.5 * b.length, 0.0);
            let top = packing
                .pos
                .iter()
                .zip(&packing.radius)
                .map(|(p, r)| p.z + r)
                .fold(b.height, f64::max);
            let hi = Vec3::new(0.5 * b.width, 0.5 * b.length, top);
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            write_atomic(&out.join("packing.csv"), packing.to_csv().as_bytes())?;
            write_atomic(
                &out.join("packing.dump"),
                packing.to_liggghts_dump(lo, hi).as_bytes(),
            )?;
            println!(
                "{} grains (phi {:.3}, fill height {:.2} mm, at rest: {}) -> {}/packing.csv, packing.dump",
                packing.len(),
                bed.report.solid_fraction,
                bed.report.fill_height_m * 1e3,
                bed.report.at_rest,
                out.display()
            );
            Ok(())
        }
        ExportCommand::Liggghts {
            spec,
            out,
            with_bed,
            grains,
            cache,
        } => {
            let spec = read_spec(&spec)?;
            let cache = cache.cache();
            let bed = if with_bed {
                Some(settled_bed(&spec, &cache, false)?.0)
            } else {
                cache.load_key(&demsweep::dem::bed::bed_key(&spec, None))
            };
            let grains = grains.or(bed.as_ref().map(|b| b.world.grains().len()));
            let packing = bed
                .as_ref()
                .filter(|_| with_bed)
                .map(|b| Packing::of_grains(&b.world.grains_in_box()));
            let files = demsweep::export::liggghts_decks(&spec, packing.as_ref(), grains);
            std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
            for f in &files {
                write_atomic(&out.join(&f.name), f.text.as_bytes())?;
            }
            #[cfg(unix)]
            {
                use std::os::unix::fs::PermissionsExt;
                let run = out.join("run.sh");
                std::fs::set_permissions(&run, std::fs::Permissions::from_mode(0o755))
                    .with_context(|| format!("chmod {}", run.display()))?;
            }
            let names: Vec<&str> = files.iter().map(|f| f.name.as_str()).collect();
            println!(
                "LIGGGHTS decks ({} grains{}) -> {}: {}",
                grains.unwrap_or_else(|| grain_count(&spec)),
                if packing.is_some() {
                    ", from demsweep's settled bed"
                } else {
                    ", poured by LIGGGHTS"
                },
                out.display(),
                names.join(", ")
            );
            println!(
                "run them: cd {} && ./run.sh   (RANKS=2 ./run.sh for 2 MPI ranks)",
                out.display()
            );
            Ok(())
        }
    }
}
