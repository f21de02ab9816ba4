//! Learning speed targets (issue 5): generator throughput for pick-and-place (≥ 10,000
//! seeds/s, batched, one image embedding per scene) and the cost of one training step per
//! factor, from which the time to train on 4000 scenes follows (docs/learning.md).

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use candle_core::Device;
use criterion::{criterion_group, criterion_main, Criterion, Throughput};
use dgcs::check::problem::Channel;
use dgcs::learn::dataset::TrainSet;
use dgcs::learn::train::{train, TrainJob};
use dgcs::learn::{FactorSpec, ModelSpec, Slot, SlotKind, TrainConfig, Variant};
use dgcs::runtime::ModelSampler;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The pick-and-place chain p → t → q1 → q2 (SE3, SE3, 7 joints, 7 joints).
fn pick_place() -> ModelSpec {
    let s = |name: &str, offset, dim, se3: bool| Slot {
        name: name.into(),
        offset,
        dim,
        kind: if se3 { SlotKind::Se3 } else { SlotKind::Vector },
    };
    let (p, t, q1, q2) = (
        s("p", 0, 7, true),
        s("t", 7, 7, true),
        s("q1", 14, 7, false),
        s("q2", 21, 7, false),
    );
    let f = |o: Vec<Slot>, g: Vec<Slot>, channels: Vec<Channel>| FactorSpec {
        name: FactorSpec::default_name(&o, &g),
        outputs: o,
        given: g,
        channels,
        constraints: vec![],
        targets: vec![],
        view: Default::default(),
        relative: vec![],
    };
    use Channel::*;
    ModelSpec::new(
        28,
        vec![
            f(vec![p.clone()], vec![], vec![Goal, Obstacles]),
            f(vec![t.clone()], vec![p.clone()], vec![Start, Obstacles]),
            f(vec![q1], vec![t.clone()], vec![Depth, Start, Obstacles]),
            f(vec![q2], vec![t, p], vec![Depth, Goal, Obstacles]),
        ],
    )
    .unwrap()
}

fn random_image(rng: &mut ChaCha8Rng) -> Vec<f32> {
    (0..4 * 64 * 128)
        .map(|_| f32::from(rng.random::<bool>()))
        .collect()
}

fn dataset(spec: &ModelSpec, scenes: usize, c: &TrainConfig) -> TrainSet {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let sols: Vec<(usize, Vec<f64>)> = (0..scenes)
        .map(|s| (s, (0..28).map(|_| rng.random_range(-1.0..1.0)).collect()))
        .collect();
    let mut img_rng = ChaCha8Rng::seed_from_u64(2);
    TrainSet::new(
        spec,
        scenes,
        |_, _, _| random_image(&mut img_rng),
        &sols,
        c.patch,
        &Device::Cpu,
    )
    .unwrap()
}

fn job(out: &std::path::Path, config: TrainConfig) -> TrainJob<'static> {
    TrainJob {
        spec: pick_place(),
        variant: Variant::Structured,
        config,
        analytic: None,
        targets: None,
        scenes: &[],
        plan_hash: "bench".into(),
        reuse: Vec::new(),
        fine_tune: 0,
        rand: None,
        problem: None,
        data_dir: None,
        out: out.to_owned(),
        progress: false,
        stop: Arc::new(AtomicBool::new(false)),
    }
}

fn bench(c: &mut Criterion) {
    // as the dgcs binary does, before any thread (criterion runs benches on this one)
    dgcs::learn::prepare_process();
    let spec = pick_place();
    let steps = 10;
    let config = TrainConfig {
        steps,
        checkpoint_every: 1000,
        ..TrainConfig::default()
    };
    let set = dataset(&spec, 200, &config);

    let mut g = c.benchmark_group("train");
    g.sample_size(10);
    g.throughput(Throughput::Elements((steps * spec.factors.len()) as u64));
    g.bench_function("pick_place_10_steps_per_factor", |b| {
        b.iter(|| {
            let dir = tempfile::tempdir().unwrap();
            train(&job(dir.path(), config.clone()), &set).unwrap()
        })
    });
    g.finish();

    // An untrained model has the same cost as a trained one.
    let dir = tempfile::tempdir().unwrap();
    let short = TrainConfig { steps: 1, ..config };
    train(&job(dir.path(), short), &set).unwrap();
    let sampler = ModelSampler::load(dir.path(), "bench", &spec).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let image = random_image(&mut rng);
    let n = 4096;
    let mut g = c.benchmark_group("sample");
    g.throughput(Throughput::Elements(n as u64));
    g.bench_function("pick_place_seeds_per_scene_4096", |b| {
        b.iter(|| {
            let emb = sampler.embed_scene(&image).unwrap();
            sampler.sample_tensor(&emb, n, &mut rng).unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
