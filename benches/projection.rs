//! Projection speed and success, single-threaded: the three methods on pick-and-place
//! (Rand seeds, and seeds near a known solution) and on Panda IK; per-seed median times and
//! success fractions of Rand seeds on the three problems. `cargo bench --bench projection`; numbers in
//! docs/projection.md.

use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use dgcs::data::{load_robots, RandSeeder, SceneSolver};
use dgcs::features::{verdict, Features, Tolerances};
use dgcs::geometry::distribution::SceneDistribution;
use dgcs::geometry::scene::Scene;
use dgcs::project::{FeatureResiduals, Manifold, Method, Options, Projector};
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

struct Problem {
    plan: dgcs::graph::Plan,
    features: Features,
    scenes: Vec<Scene>,
}

fn load(name: &str, scenes: u64) -> Problem {
    let file = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("problems/{name}.cg"));
    let plan = dgcs::compile_file(&file).expect("problem compiles");
    let features = Features::load(&plan.problem).expect("features load");
    let dist = SceneDistribution::from_yaml_file(&plan.problem.scene).expect("scenes load");
    let scenes = (0..scenes)
        .map(|n| dist.generate(1_000_000 + n).expect("scene"))
        .collect();
    Problem {
        plan,
        features,
        scenes,
    }
}

/// `per_scene` Rand seeds for each scene.
fn rand_seeds(p: &Problem, per_scene: usize) -> Vec<(usize, Vec<f64>)> {
    let seeder = RandSeeder::new(&p.features);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut out = Vec::new();
    for (i, scene) in p.scenes.iter().enumerate() {
        for _ in 0..per_scene {
            let mut x = vec![0.0; p.plan.problem.dim()];
            seeder.draw(scene, &mut rng, &mut x);
            out.push((i, x));
        }
    }
    out
}

/// Seeds 1-2 cm / 0.02 rad off a solution found by the sequential sampler.
fn near_seeds(p: &Problem) -> Vec<(usize, Vec<f64>)> {
    let robots = load_robots(&p.plan.problem).expect("robots");
    let mut solver = SceneSolver::new(&p.plan, &p.features, &robots, Options::default());
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut out = Vec::new();
    for (i, scene) in p.scenes.iter().enumerate() {
        for _ in 0..20 {
            if let (Some(x), _) = solver.sequential(scene, &mut rng, 3, Tolerances::default()) {
                let x = x
                    .iter()
                    .map(|v| v + rng.random_range(-0.02..0.02))
                    .collect();
                out.push((i, x));
                break;
            }
        }
    }
    out
}

/// What projecting a seed set gives: seeds that pass the exact verdict, and the per-seed
/// projection time (the fastest of `passes` runs of each seed, so that another process
/// stealing the core does not count) as median and 90th percentile in milliseconds.
struct SeedRun {
    feasible: usize,
    seeds: usize,
    median_ms: f64,
    p90_ms: f64,
}

fn run_seeds(p: &Problem, method: Method, seeds: &[(usize, Vec<f64>)], passes: usize) -> SeedRun {
    let all = p.features.all();
    let options = Options {
        method,
        ..Options::default()
    };
    let mut r = FeatureResiduals::new(&p.features, &all, &p.scenes[0]);
    let mut proj = Projector::for_residuals(options, Manifold::of_problem(&p.plan.problem), &r);
    let mut feasible = 0;
    let mut times = vec![f64::INFINITY; seeds.len()];
    for pass in 0..passes.max(1) {
        for ((i, seed), t) in seeds.iter().zip(&mut times) {
            r.set_scene(&p.scenes[*i]);
            let out = proj.project(&mut r, seed);
            *t = t.min(out.time().as_secs_f64() * 1e3);
            if pass == 0
                && out.is_feasible()
                && verdict(&p.features, out.x(), &p.scenes[*i], Tolerances::default()).feasible
            {
                feasible += 1;
            }
        }
    }
    times.sort_by(f64::total_cmp);
    let at = |q: f64| times[((q * times.len() as f64).ceil() as usize).clamp(1, times.len()) - 1];
    SeedRun {
        feasible,
        seeds: seeds.len(),
        median_ms: at(0.5),
        p90_ms: at(0.9),
    }
}

/// Whether the command line's filter (criterion's positional argument) names `name`, so that
/// `cargo bench --bench projection -- lm/rand` also skips the other per-seed runs.
fn wanted(name: &str) -> bool {
    std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with('-'))
        .all(|f| name.contains(&f))
}

fn report(name: &str, run: &SeedRun) {
    println!(
        "{name}: {} of {} seeds feasible ({:.1} %, exact verdict); per-seed projection median {:.3} ms, p90 {:.3} ms",
        run.feasible,
        run.seeds,
        100.0 * run.feasible as f64 / run.seeds as f64,
        run.median_ms,
        run.p90_ms
    );
}

fn pick_and_place(c: &mut Criterion) {
    let p = load("pick_place", 10);
    let all = p.features.all();
    let seeds = rand_seeds(&p, 50);
    let near = near_seeds(&p);
    for (name, method) in METHODS {
        let options = Options {
            method,
            ..Options::default()
        };
        let mut r = FeatureResiduals::new(&p.features, &all, &p.scenes[0]);
        let mut proj = Projector::for_residuals(options, Manifold::of_problem(&p.plan.problem), &r);
        for (kind, set) in [("rand", &seeds), ("near", &near)] {
            let mut k = 0;
            c.bench_function(&format!("pick_place/{name}/{kind}"), |b| {
                b.iter(|| {
                    k = (k + 1) % set.len();
                    let (i, seed) = &set[k];
                    r.set_scene(&p.scenes[*i]);
                    proj.project(&mut r, seed).is_feasible()
                })
            });
            let label = format!("pick_place/{name}/{kind}");
            if wanted(&label) {
                report(&label, &run_seeds(&p, method, set, 3));
            }
        }
    }
    // the two-robot and two-object problems (62 coordinates), timed like pick-and-place
    for other in ["handover", "assembly"] {
        if !wanted(&format!("{other}/lm/rand")) {
            continue;
        }
        let q = load(other, 10);
        let seeds = rand_seeds(&q, 50);
        report(
            &format!("{other}/lm/rand"),
            &run_seeds(&q, Method::LevenbergMarquardt, &seeds, 3),
        );
    }
}

fn ik(c: &mut Criterion) {
    let robot = panda_ik::panda();
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let q = |rng: &mut ChaCha8Rng| -> Vec<f64> {
        robot
            .limits
            .iter()
            .map(|&(lo, hi)| rng.random_range(lo..hi))
            .collect()
    };
    let cases: Vec<(Vec<f64>, Vec<f64>)> = (0..64).map(|_| (q(&mut rng), q(&mut rng))).collect();
    let mut ik = panda_ik::PandaIk::new(robot.clone(), Isometry3::identity());
    let targets: Vec<Isometry3<f64>> = cases.iter().map(|(q, _)| ik.tcp_pose(q)).collect();
    for (name, method) in METHODS {
        let options = Options {
            method,
            ..Options::default()
        };
        let mut p = Projector::for_residuals(options, Manifold::euclidean(), &ik);
        let mut k = 0;
        c.bench_function(&format!("ik/{name}/uniform"), |b| {
            b.iter(|| {
                k = (k + 1) % cases.len();
                ik.target = targets[k];
                p.project(&mut ik, &cases[k].1).is_feasible()
            })
        });
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20).measurement_time(std::time::Duration::from_secs(3));
    targets = pick_and_place, ik
}
criterion_main!(benches);
