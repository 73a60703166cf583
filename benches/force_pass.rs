//! Criterion benchmarks of the solver's force pass and whole step on a settled ~1,800-grain
//! bed (the `jobs/tiny.toml` bed). `cargo bench --bench force_pass`.

use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use demsweep::dem::bed::BedBuilder;
use demsweep::spec::RunSpec;

fn bench(c: &mut Criterion) {
    let spec = RunSpec::from_toml(include_str!("../jobs/tiny.toml")).expect("tiny spec");
    let mut world = BedBuilder::new(&spec).build().world;
    let n = world.grains().len() as u64;
    let mut group = c.benchmark_group("settled_bed");
    group.throughput(Throughput::Elements(n));
    group.bench_function("force_pass", |b| b.iter(|| world.evaluate_forces()));
    group.bench_function("step", |b| b.iter(|| world.step()));
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
