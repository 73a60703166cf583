//! `demsweep run` and `demsweep bench`: one penetration into a folder, and timed steps.

use super::{bar, read_spec, settled_bed, with_threads, CacheArgs};
use anyhow::{bail, Context, Result};
use demsweep::analysis::FitOutcome;
use demsweep::dem::bed::grain_count;
use demsweep::dem::bench::time_steps;
use demsweep::dem::solver_version;
use demsweep::report::vtk::VtkSeries;
use demsweep::runner::{run_penetration, write_run_dir, BedCache, Control, RunOptions};
use demsweep::spec::RunSpec;
use std::path::PathBuf;
use std::time::Instant;

/// Simulate one penetration: writes curve.csv and run.json to --out.
#[derive(clap::Args)]
pub struct RunArgs {
    /// The run spec (TOML, README "Spec reference").
    #[arg(long)]
    pub spec: PathBuf,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Solver threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Write a checkpoint (OUT/checkpoint.bin) every this many seconds of wall time.
    #[arg(long)]
    pub checkpoint_every: Option<f64>,
    /// Resume from this checkpoint file.
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// ParaView output: VTK files of the grains and the intruder (OUT/vtk/, series in
    /// OUT/grains.pvd and OUT/intruder.pvd) every this much intruder travel, m, and at
    /// the start and the end.
    #[arg(long, value_name = "METRES", allow_negative_numbers = true)]
    pub vtk_every: Option<f64>,
    #[command(flatten)]
    pub cache: CacheArgs,
}

/// Time plain DEM steps on the standard bench bed (80 × 80 mm, ~11,300 grains).
#[derive(clap::Args)]
pub struct BenchArgs {
    /// Solver threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Steps to time.
    #[arg(long, default_value_t = 5000)]
    pub steps: u64,
    /// Grains: a larger box of the same kind (same fill height) for about this many.
    #[arg(long)]
    pub grains: Option<usize>,
    /// Neighbour-list skin for the timed steps, m (default: the spec's, 0.0005; the
    /// LIGGGHTS deck uses 0.001). The same settled bed, its lists rebuilt with this skin.
    #[arg(long)]
    pub skin: Option<f64>,
    /// Bed preparation of the bench bed (default: the spec's, poured).
    #[arg(long, value_enum)]
    pub preparation: Option<Preparation>,
    /// Side boundaries of the bench bed (default: the spec's, walls).
    #[arg(long, value_enum)]
    pub lateral: Option<Lateral>,
    /// Prepare the bed afresh (not from the cache) and report what the preparation cost:
    /// placement and settling wall time, steps, φ, fill height.
    #[arg(long)]
    pub prepare: bool,
    /// With --prepare: one line per rest check of the settle (every 1,000 steps, 100 for the
    /// advancing front): E_kin/E_pot, the share of the kinetic energy that the 10 and the 100
    /// most energetic grains hold and
    /// the share in the centre of mass's motion, and the shares of the grains that moved more
    /// than 10⁻³ and 0.1 d_min since the last check (docs/model.md, "The advancing front"). A
    /// check that pours the bed again shows the old bed's E_kin/E_pot and the new bed's
    /// energy shares, with `pours` one higher and no displacements (`-`).
    #[arg(long, requires = "prepare")]
    pub trace_settle: bool,
    /// Only place the advancing-front packing of the bed (no settle, no steps) and report
    /// its grains, wall time, solid fraction and digest (sha256 of the kept grains' x, y, z, r
    /// as little-endian f64): affordable for a paper-size bed.
    #[arg(long, conflicts_with_all = ["prepare", "trace_settle"])]
    pub place_only: bool,
    /// Bench the bed of this run spec (TOML) instead of the bench bed (e.g. jobs/paper.toml).
    #[arg(long, conflicts_with = "grains")]
    pub spec: Option<PathBuf>,
    #[command(flatten)]
    pub cache: CacheArgs,
}

/// `demsweep run`: one penetration into `--out` (curve.csv, run.json, spec.json, fit.json).
pub fn exec_run(a: RunArgs) -> Result<()> {
    with_threads(a.threads, |threads| run_on(&a, threads))
}

fn run_on(a: &RunArgs, threads: usize) -> Result<()> {
    let (out, quiet, vtk_every, checkpoint_every) =
        (&a.out, a.quiet, a.vtk_every, a.checkpoint_every);
    let cache = a.cache.cache();
    let spec = read_spec(&a.spec)?;
    if vtk_every.is_some_and(|e| !(e.is_finite() && e > 0.0)) {
        bail!("--vtk-every must be a positive intruder travel in m");
    }
    std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
    let resume_bytes = match a.resume.as_deref() {
        Some(p) => Some((
            p,
            std::fs::read(p).with_context(|| format!("reading {}", p.display()))?,
        )),
        None => None,
    };
    let (bed, bed_source, bed_wall_s) = settled_bed(&spec, &cache, quiet)?;
    let mut vtk = match vtk_every {
        Some(every) => {
            let mut series = VtkSeries::new(out, every, resume_bytes.is_some())?;
            if resume_bytes.is_none() {
                series.start(&spec, &bed)?;
            }
            Some(series)
        }
        None => None,
    };
    let mut vtk_error = None;
    let pb = bar(
        0,
        "{bar:40} depth {msg} [{elapsed_precise}, ETA {eta_precise}]",
        quiet,
    );
    let checkpoint_path = out.join("checkpoint.bin");
    let outcome = run_penetration(
        &spec,
        bed,
        RunOptions {
            restart_on_bad_checkpoint: false,
            checkpoint_every,
            checkpoint_path: Some(checkpoint_path.clone()),
            resume: resume_bytes,
            chunk_steps: 500,
        },
        |p, pen| {
            pb.set_length(p.steps_total);
            pb.set_position(p.steps_done);
            pb.set_message(format!(
                "{:.2} / {:.2} mm",
                p.depth_m * 1e3,
                p.target_depth_m * 1e3
            ));
            if let Some(Err(e)) = vtk.as_mut().map(|v| v.observe(pen)) {
                vtk_error = Some(e);
                return Control::Stop;
            }
            Control::Continue
        },
    );
    if let Some(e) = vtk_error {
        return Err(e).context("writing the VTK files");
    }
    let outcome = outcome?;
    if let Some(v) = &vtk {
        tracing::info!(frames = v.frames().len(), dir = %out.join("vtk").display(), "VTK frames written");
    }
    pb.finish_and_clear();
    let record = outcome.record(threads, bed_source, bed_wall_s);
    let fit = write_run_dir(out, &spec, &outcome.curve, &record)?;
    let _ = std::fs::remove_file(&checkpoint_path);
    let m = &record.metrics;
    if m.inertial_warning {
        tracing::warn!(
            inertial_number = m.inertial_number,
            "inertial number above 1e-3: the penetration is not quasistatic"
        );
    }
    let last = outcome.curve.samples.last().copied().unwrap_or_default();
    let fit_text = match &fit {
        FitOutcome::Fit(f) => match (f.deep.and_then(|d| d.k_lg), f.h0_log) {
            (Some(k), Some(h0)) => format!("k-deep K {k:.3}, h0/R {:.3}", h0.h0_over_r),
            (Some(k), None) => format!("k-deep K {k:.3}"),
            (None, _) => format!(
                "no primary slope ({})",
                f.deep_error.as_deref().unwrap_or("k <= 0")
            ),
        },
        FitOutcome::Error { error } => format!("no fit ({error})"),
    };
    println!(
        "done: {} grains (phi {:.3}), {} steps in {:.1} s ({:.2e} particle-steps/s, {} threads), {} samples, F_bottom {:.3} N at h = {:.1} mm, {fit_text}, I = {:.1e} -> {}",
        m.grains,
        m.solid_fraction,
        m.steps,
        record.wall_s,
        record.particle_steps_per_s,
        threads,
        outcome.curve.len(),
        last.f_bottom_n,
        last.depth_m * 1e3,
        m.inertial_number,
        out.display()
    );
    Ok(())
}

/// `demsweep bench`: timed plain steps on a settled bed (or its preparation, or the
/// advancing front's placement alone).
pub fn exec_bench(a: BenchArgs) -> Result<()> {
    with_threads(a.threads, |threads| {
        let base = match &a.spec {
            Some(file) => RunSpec::from_toml(
                &std::fs::read_to_string(file)
                    .with_context(|| format!("reading {}", file.display()))?,
            )?,
            None => bench_spec(a.grains)?,
        };
        let spec = base.with_raw(|r| {
            if let Some(p) = a.preparation {
                r.bed.preparation = p.name().to_string();
            }
            if let Some(l) = a.lateral {
                r.bed.lateral = l.name().to_string();
            }
        })?;
        if a.place_only {
            return place(&spec);
        }
        let prepare = match (a.prepare, a.trace_settle) {
            (false, _) => Prepare::FromCache,
            (true, false) => Prepare::Afresh,
            (true, true) => Prepare::Traced,
        };
        bench_on(spec, threads, a.steps, a.skin, prepare, &a.cache.cache())
    })
}

/// `bed.preparation` (README "Spec reference").
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Preparation {
    /// Grains rained into the box and settled.
    Poured,
    /// The advancing-front packing, then a short settle.
    Front,
    /// Poured frictionless, then the spec's friction.
    Dense,
}

/// `bed.lateral` (README "Spec reference").
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum Lateral {
    /// Side walls.
    Walls,
    /// Periodic sides (x and y wrap).
    Periodic,
}

impl Preparation {
    fn name(self) -> &'static str {
        match self {
            Preparation::Poured => "poured",
            Preparation::Front => "front",
            Preparation::Dense => "dense",
        }
    }
}

impl Lateral {
    fn name(self) -> &'static str {
        match self {
            Lateral::Walls => "walls",
            Lateral::Periodic => "periodic",
        }
    }
}

/// The standard bench bed (`jobs/bench.toml`, the bed LIGGGHTS is timed on in
/// `benches/vs_liggghts.sh`): 80 × 80 mm box, fill 60 mm,
/// Table 1 material; a wider box of the same kind for `grains`.
fn bench_spec(grains: Option<usize>) -> Result<RunSpec> {
    let base = RunSpec::from_toml(include_str!("../../jobs/bench.toml"))?;
    let Some(target) = grains else {
        return Ok(base);
    };
    let scale = (target as f64 / grain_count(&base) as f64).sqrt();
    Ok(base.with_raw(|r| {
        r.bed.width = 0.08 * scale;
        r.bed.length = 0.08 * scale;
    })?)
}

/// `demsweep bench --place-only`: the advancing front's placement alone (sequential).
fn place(spec: &RunSpec) -> Result<()> {
    let b = &spec.bed;
    let t0 = Instant::now();
    let g = demsweep::dem::bed::front_grains(spec, b.height);
    let wall = t0.elapsed().as_secs_f64();
    let n = g.len();
    let volume: f64 = g
        .radius
        .iter()
        .map(|r| 4.0 / 3.0 * std::f64::consts::PI * r.powi(3))
        .sum();
    // the fill height as a settled bed reports it: the mean column top
    let top = demsweep::dem::bed::surface_height(&g, (0.0, 0.0), None, b.d_max);
    // what identifies the packing to the bit: each kept grain's x, y, z and r (m), in
    // placement order, as little-endian f64
    let mut bits = Vec::with_capacity(32 * n);
    for (p, r) in g.pos.iter().zip(&g.radius) {
        for v in [p.x, p.y, p.z, *r] {
            bits.extend_from_slice(&v.to_le_bytes());
        }
    }
    println!(
        "placement: box {} x {} m, fill to {} m, {} sides: grains={n} (kept after the cut-back) \
         placement_s={wall:.2} (the margin above the fill included) grains_per_s={:.0} \
         solid_fraction={:.4} (over the fill height, the mean column top {top:.4} m) \
         memory_estimate_gb={:.2} packing_sha256={}",
        b.width,
        b.length,
        b.height,
        spec.raw().bed.lateral,
        n as f64 / wall,
        volume / (b.width * b.length * top),
        n as f64 * demsweep::dem::BYTES_PER_GRAIN / 1e9,
        demsweep::spec::sha256_hex(&bits)
    );
    Ok(())
}

/// Where `demsweep bench` takes its bed from.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Prepare {
    FromCache,
    Afresh,
    /// Afresh, with a line per rest check of the settle.
    Traced,
}

/// The `--trace-settle` line of the rest check just made by `builder`: `then` holds the
/// positions at the check before (by id), `pours` the pour count before this check, `d_min`
/// the smallest diameter (m), `wall_s` the wall-clock time of the check's interval (s). A
/// check that poured again shows no displacements (`-`).
fn trace_line(
    builder: &demsweep::dem::bed::BedBuilder,
    then: &[demsweep::dem::vec3::Vec3],
    pours: u32,
    d_min: f64,
    wall_s: f64,
) -> String {
    let shares = builder.kinetic_energy_shares(&[10, 100]);
    let (moved_small, moved_large) = match builder.moved_shares(then, &[1e-3 * d_min, 0.1 * d_min])
    {
        Some(m) if builder.pours() == pours => (format!("{:.3}", m[0]), format!("{:.3}", m[1])),
        _ => ("-".to_string(), "-".to_string()),
    };
    format!(
        "settle steps={} pours={} ke_over_pe={:.3e} top10_share={:.3} top100_share={:.3} \
         com_share={:.3} moved_1e-3dmin_share={moved_small} moved_0.1dmin_share={moved_large} \
         rebuilds={} wall_s={wall_s:.2}",
        builder.steps(),
        builder.pours(),
        builder.ke_over_pe(),
        shares[0],
        shares[1],
        builder.centre_of_mass_share(),
        builder.rebuilds()
    )
}

fn bench_on(
    spec: RunSpec,
    threads: usize,
    steps: u64,
    skin: Option<f64>,
    prepare: Prepare,
    cache: &BedCache,
) -> Result<()> {
    // checked by the spec's rules (positive, at most bed.d_max) before any work
    let timed = match skin {
        Some(s) => spec.with_raw(|r| r.solver.skin = s)?,
        None => spec.clone(),
    };
    let bed = if prepare != Prepare::FromCache {
        let t0 = Instant::now();
        let mut builder = demsweep::dem::bed::BedBuilder::new(&spec);
        let placement = t0.elapsed().as_secs_f64();
        let d_min = spec.bed.d_min;
        let mut then = builder.positions_by_id();
        loop {
            let pours = builder.pours();
            let t_check = Instant::now();
            let phase = builder.advance();
            if prepare == Prepare::Traced {
                let wall_s = t_check.elapsed().as_secs_f64();
                println!("{}", trace_line(&builder, &then, pours, d_min, wall_s));
                then = builder.positions_by_id();
            }
            if phase == demsweep::dem::bed::Phase::Done {
                break;
            }
        }
        let bed = builder.finish();
        let total = t0.elapsed().as_secs_f64();
        let r = &bed.report;
        println!(
            "preparation={} lateral={} grains={} placement_s={placement:.2} \
             settle_s={:.2} prepare_s={total:.2} settle_steps={} pours={} \
             solid_fraction={:.4} fill_height_m={:.5} wall_weight_share={:.4} at_rest={}",
            r.preparation,
            spec.raw().bed.lateral,
            r.grains,
            total - placement,
            r.settle_steps,
            r.pours,
            r.solid_fraction,
            r.fill_height_m,
            r.wall_weight_share,
            r.at_rest
        );
        bed
    } else {
        settled_bed(&spec, cache, false)?.0
    };
    let t = time_steps(bed.world, steps, timed.solver.skin);
    println!("solver={}", solver_version(&spec));
    println!(
        "grains={} steps={} threads={threads} dt_s={:e} skin_m={}",
        t.grains, t.steps, t.dt_s, t.skin_m
    );
    println!(
        "wall_s={:.3} listed_pairs={} closed_pairs={} list_reach={} rebuilds={} \
         state_bytes_per_grain={:.0}",
        t.wall_s, t.listed_pairs, t.closed_pairs, t.list_reach, t.rebuilds, t.state_bytes_per_grain
    );
    let ranges: Vec<String> = t.range_grains.iter().map(|r| r.to_string()).collect();
    println!("range_grains={}", ranges.join(","));
    println!("particle_steps_per_s={:.0}", t.particle_steps_per_s);
    Ok(())
}
