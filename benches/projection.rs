//! Projection speed: the three methods on Panda IK from seeds near a solution and from
//! uniform random seeds. `cargo bench --bench projection`; numbers in docs/projection.md.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use dgcs::project::{Manifold, Method, Options, Projector};
use nalgebra::Isometry3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[path = "../tests/projection_support/panda_ik.rs"]
mod panda_ik;

const METHODS: [(&str, Method); 3] = [
    ("lm", Method::LevenbergMarquardt),
    ("al", Method::AugmentedLagrangian),
    ("sqp", Method::Sqp),
];

/// Fixed IK instances: (target joints, seed near them, uniform seed).
fn instances(robot: &dgcs::geometry::robot::Robot) -> Vec<(Vec<f64>, Vec<f64>, Vec<f64>)> {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut q = |rng: &mut ChaCha8Rng| -> Vec<f64> {
        robot.limits.iter().map(|&(lo, hi)| rng.random_range(lo..hi)).collect()
    };
    (0..64)
        .map(|_| {
            let target = q(&mut rng);
            let near = target.iter().map(|v| v + rng.random_range(-0.1..0.1)).collect();
            let uniform = q(&mut rng);
            (target, near, uniform)
        })
        .collect()
}

fn ik(c: &mut Criterion) {
    let robot = panda_ik::panda();
    let cases = instances(&robot);
    let mut ik = panda_ik::PandaIk::new(robot, Isometry3::identity());
    let targets: Vec<Isometry3<f64>> = cases.iter().map(|(q, _, _)| ik.tcp_pose(q)).collect();
    for (name, method) in METHODS {
        let options = Options { method, ..Options::default() };
        let mut p = Projector::for_residuals(options, Manifold::euclidean(), &ik);
        for (kind, pick) in [("near", 1usize), ("uniform", 2)] {
            let mut k = 0;
            c.bench_function(&format!("ik/{name}/{kind}"), |b| {
                b.iter_batched(
                    || {
                        k = (k + 1) % cases.len();
                        k
                    },
                    |k| {
                        ik.target = targets[k];
                        let seed = if pick == 1 { &cases[k].1 } else { &cases[k].2 };
                        p.project(&mut ik, seed).is_feasible()
                    },
                    BatchSize::SmallInput,
                )
            });
        }
        // success fraction from uniform seeds, printed for docs/projection.md
        let solved = cases
            .iter()
            .zip(&targets)
            .filter(|((_, _, seed), target)| {
                ik.target = **target;
                p.project(&mut ik, seed).is_feasible()
            })
            .count();
        println!("ik/{name}/uniform: {solved} of {} seeds feasible", cases.len());
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(3));
    targets = ik
}
criterion_main!(benches);
