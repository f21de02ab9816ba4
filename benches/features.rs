//! Speed of the features: f64 rows + Jacobian of the whole pick-and-place problem (the
//! projection's inner loop), FK + geometric Jacobian of the arm, and the batched candle
//! evaluation at batch 256 (the training loss) on pick-and-place and on two-arm Handover.
//! Numbers: docs/features.md.

use std::hint::black_box;
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use criterion::{criterion_group, criterion_main, Criterion};
use dgcs::features::check::random_assignment;
use dgcs::features::{BoundScene, Features, SceneBatch, Workspace};
use dgcs::geometry::distribution::SceneDistribution;
use dgcs::geometry::scene::Scene;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn setup() -> (Features, Vec<Scene>) {
    setup_problem("problems/pick_place.cg")
}

fn setup_problem(path: &str) -> (Features, Vec<Scene>) {
    let plan = dgcs::compile_file(Path::new(path)).expect("the problem compiles");
    let features = Features::load(&plan.problem).expect("features");
    let dist = SceneDistribution::from_yaml_file(&plan.problem.scene).expect("scene distribution");
    let scenes = (0..256).map(|n| dist.generate(n).expect("scene")).collect();
    (features, scenes)
}

/// Random assignments to cycle through, more than a workspace's forward-kinematics cache
/// holds: the projection evaluates a new x every time, so no evaluation may reuse the link
/// poses of an earlier one.
const ASSIGNMENTS: usize = 16;

fn assignments(f: &Features, seed: u64) -> Vec<Vec<f64>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..ASSIGNMENTS)
        .map(|_| random_assignment(f, &mut rng))
        .collect()
}

/// The next assignment of the cycle.
fn next<'x>(xs: &'x [Vec<f64>], k: &mut usize) -> &'x [f64] {
    *k = (*k + 1) % xs.len();
    black_box(&xs[*k])
}

fn f64_features(c: &mut Criterion) {
    let (f, scenes) = setup();
    let xs = assignments(&f, 1);
    let x = &xs[0];
    let mut k = 0;
    let all = f.all();
    let rows = f.row_count(&all);
    let dim = f.problem().dim();
    let mut ws = f.workspace();
    let (mut phi, mut jac) = (vec![0.0; rows], vec![0.0; rows * dim]);
    // the projection binds its scene once, then evaluates many times
    let scene = f.bind(&scenes[0]);
    c.bench_function("pick_place: all rows", |b| {
        b.iter(|| f.eval(&all, next(&xs, &mut k), &scene, &mut ws, &mut phi, None))
    });
    c.bench_function("pick_place: all rows + jacobian", |b| {
        b.iter(|| {
            f.eval(
                &all,
                next(&xs, &mut k),
                &scene,
                &mut ws,
                &mut phi,
                Some(&mut jac),
            )
        })
    });
    for name in ["pick", "pick_free", "grasp_box"] {
        let i = f
            .problem()
            .constraints
            .iter()
            .position(|k| k.name == name)
            .expect("constraint");
        let name = format!("pick_place: {name} + jacobian");
        bench_with_jacobian(c, &name, &f, i, &xs, &scene, &mut ws);
    }
    for problem in ["handover", "assembly"] {
        per_constraint(c, problem);
    }
    let tcp = f.robot(0).link_index("panda_hand_tcp").expect("tcp");
    let q = &x[14..21];
    let base = nalgebra::Isometry3::identity();
    let mut twists = vec![[0.0; 6]; 7];
    c.bench_function("panda: FK + geometric jacobian of the TCP", |b| {
        b.iter(|| f.link_pose(0, tcp, black_box(q), &base, &mut ws, Some(&mut twists)))
    });
}

/// Each constraint of a two-arm problem with its Jacobian, one at a time: where the
/// projection's time per evaluation goes.
fn per_constraint(c: &mut Criterion, problem: &str) {
    let (f, scenes) = setup_problem(&format!("problems/{problem}.cg"));
    let xs = assignments(&f, 1);
    let mut ws = f.workspace();
    let scene = f.bind(&scenes[0]);
    for (i, constraint) in f.problem().constraints.iter().enumerate() {
        let name = format!("{problem}: {} + jacobian", constraint.name);
        bench_with_jacobian(c, &name, &f, i, &xs, &scene, &mut ws);
    }
}

/// Constraint `constraint`'s rows with their Jacobian, over the cycle of assignments `xs`.
fn bench_with_jacobian(
    c: &mut Criterion,
    name: &str,
    f: &Features,
    constraint: usize,
    xs: &[Vec<f64>],
    scene: &BoundScene,
    ws: &mut Workspace,
) {
    let n = f.row_count(&[constraint]);
    let (mut p, mut j) = (vec![0.0; n], vec![0.0; n * f.problem().dim()]);
    let mut k = 0;
    c.bench_function(name, |b| {
        b.iter(|| {
            let x = next(xs, &mut k);
            f.eval(&[constraint], x, scene, ws, &mut p, Some(&mut j))
        })
    });
}

fn candle_features(c: &mut Criterion) {
    for (name, path) in [
        ("pick_place", "problems/pick_place.cg"),
        ("handover", "problems/handover.cg"),
    ] {
        candle_problem(c, name, path);
    }
}

fn candle_problem(c: &mut Criterion, name: &str, path: &str) {
    let (f, scenes) = setup_problem(path);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let dim = f.problem().dim();
    let flat: Vec<f32> = (0..256)
        .flat_map(|_| random_assignment(&f, &mut rng))
        .map(|v| v as f32)
        .collect();
    let device = Device::Cpu;
    let x =
        Var::from_tensor(&Tensor::from_vec(flat, (256, dim), &device).expect("x")).expect("var");
    let refs: Vec<&Scene> = scenes.iter().collect();
    let batch = SceneBatch::new(&refs, f.problem(), DType::F32, &device).expect("batch");
    let all = f.all();
    let mut group = c.benchmark_group(format!("{name}: candle f32, batch 256"));
    group.sample_size(10);
    group.bench_function("scene batch", |b| {
        b.iter(|| SceneBatch::new(&refs, f.problem(), DType::F32, &device).expect("batch"))
    });
    group.bench_function("violation_batch, all constraints", |b| {
        b.iter(|| {
            f.violation_batch(&all, x.as_tensor(), &batch)
                .expect("rows")
        })
    });
    group.bench_function("violation_batch + backward", |b| {
        b.iter(|| {
            let v = f
                .violation_batch(&all, x.as_tensor(), &batch)
                .expect("rows");
            v.sqr()
                .and_then(|s| s.sum_all())
                .and_then(|l| l.backward())
                .expect("grad")
        })
    });
    group.finish();
}

criterion_group!(benches, f64_features, candle_features);
criterion_main!(benches);
