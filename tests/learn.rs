//! Training and sampling on a small synthetic problem with a known manifold:
//! a ∈ R² on the parabola a₁ = k(τ)·a₀² (a₀ ∈ [−1, 1]), then b ∈ R with b = a₀·a₁ given a.
//! The scene's curvature k (0.5 or 1.5) is drawn into the image's goal channel, so the first
//! module must read the image to be right.

use std::sync::atomic::AtomicBool;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use candle_core::Tensor;
use dgcs::check::problem::Channel;
use dgcs::learn::checkpoint::Manifest;
use dgcs::learn::dataset::TrainSet;
use dgcs::learn::train::{train, Analytic, TrainJob};
use dgcs::learn::{FactorSpec, LearnError, ModelSpec, Slot, SlotKind, TrainConfig, Variant};
use dgcs::runtime::ModelSampler;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

mod common;
use common::{dgcs, ok};

const HASH: &str = "synthetic-1";

fn slot(name: &str, offset: usize, dim: usize) -> Slot {
    Slot {
        name: name.into(),
        offset,
        dim,
        kind: SlotKind::Vector,
    }
}

fn spec() -> ModelSpec {
    let a = slot("a", 0, 2);
    let b = slot("b", 2, 1);
    ModelSpec::new(
        3,
        vec![
            FactorSpec {
                name: "a".into(),
                outputs: vec![a.clone()],
                given: vec![],
                channels: vec![Channel::Goal],
                constraints: vec![0],
                targets: vec![],
                view: Default::default(),
                relative: vec![],
            },
            FactorSpec {
                name: "b|a".into(),
                outputs: vec![b],
                given: vec![a],
                channels: vec![],
                constraints: vec![1],
                targets: vec![],
                view: Default::default(),
                relative: vec![],
            },
        ],
    )
    .unwrap()
}

fn radius(scene: usize) -> f64 {
    if scene.is_multiple_of(2) {
        0.5
    } else {
        1.5
    }
}

/// Goal channel filled in the left half for small circles, the right half for large ones.
fn image(scene: usize) -> Vec<f32> {
    let mut img = vec![0.0f32; 4 * 64 * 128];
    for r in 0..64 {
        for c in 0..128 {
            let left = c < 64;
            if left == (radius(scene) < 1.0) {
                img[(2 * 64 + r) * 128 + c] = 1.0;
            }
        }
    }
    img
}

fn solutions(n_scenes: usize, per: usize) -> Vec<(usize, Vec<f64>)> {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut out = Vec::new();
    for s in 0..n_scenes {
        for _ in 0..per {
            let a0: f64 = rng.random_range(-1.0..1.0);
            let a1 = radius(s) * a0 * a0;
            out.push((s, vec![a0, a1, a0 * a1]));
        }
    }
    out
}

struct Circle {
    scenes: usize,
    /// Return NaN for factor `a` after this many of its calls (modules train side by side,
    /// so only `a`'s calls are counted).
    poison_after: Option<usize>,
    calls: AtomicUsize,
}

impl Circle {
    fn new(scenes: usize) -> Self {
        Self {
            scenes,
            poison_after: None,
            calls: AtomicUsize::new(0),
        }
    }
}

impl Analytic for Circle {
    fn violation(
        &self,
        factor: &FactorSpec,
        x: &Tensor,
        scenes: &[usize],
    ) -> candle_core::Result<Tensor> {
        assert!(scenes.iter().all(|&s| s < self.scenes));
        let calls = if factor.name == "a" {
            self.calls.fetch_add(1, Ordering::SeqCst) + 1
        } else {
            0
        };
        if self.poison_after.is_some_and(|n| calls > n) {
            return (x.narrow(1, 0, 1)? * f64::NAN)?.contiguous();
        }
        let a0 = x.narrow(1, 0, 1)?;
        let a1 = x.narrow(1, 1, 1)?;
        if factor.name == "a" {
            let k: Vec<f32> = scenes.iter().map(|&s| radius(s) as f32).collect();
            let k = Tensor::from_vec(k, (scenes.len(), 1), x.device())?;
            a1 - a0.sqr()?.mul(&k)?
        } else {
            x.narrow(1, 2, 1)? - (a0 * a1)?
        }
    }
}

fn config(steps: usize) -> TrainConfig {
    TrainConfig {
        steps,
        batch_size: 64,
        hidden: vec![64, 64],
        embedding: 16,
        patch: 16,
        noise_dim: 4,
        // the toy targets are single continuous curves; with one-hot modes (the default 8)
        // the 30-step model collapsed to a spread of 0.10 (docs/learning.md)
        noise_modes: 0,
        checkpoint_every: 100,
        lr_generator: 1e-3,
        lr_critic: 1e-3,
        ..TrainConfig::default()
    }
}

fn job<'a>(out: &std::path::Path, c: TrainConfig, a: Option<&'a dyn Analytic>) -> TrainJob<'a> {
    TrainJob {
        spec: spec(),
        variant: Variant::Structured,
        config: c,
        analytic: a,
        targets: None,
        scenes: &[],
        plan_hash: HASH.into(),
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

fn data(n_scenes: usize) -> TrainSet {
    let sols = solutions(n_scenes, 8);
    TrainSet::new(
        &spec(),
        n_scenes,
        |s, _, _| image(s),
        &sols,
        16,
        &candle_core::Device::Cpu,
    )
    .unwrap()
}

/// Mean |a₁ − k a₀²| and mean |b − a₀a₁| of model seeds on scene `s`, and the spread of a₀
/// (the data's is 1/√3 ≈ 0.58).
fn errors(sampler: &ModelSampler, s: usize) -> (f64, f64, f64) {
    let emb = sampler.embed_scene(&image(s)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let xs = sampler.sample(&emb, 400, &mut rng).unwrap();
    let n = xs.len() as f64;
    let curve = xs
        .iter()
        .map(|x| (x[1] - radius(s) * x[0] * x[0]).abs())
        .sum::<f64>()
        / n;
    let product = xs.iter().map(|x| (x[2] - x[0] * x[1]).abs()).sum::<f64>() / n;
    let mean = xs.iter().map(|x| x[0]).sum::<f64>() / n;
    let spread = (xs.iter().map(|x| (x[0] - mean).powi(2)).sum::<f64>() / n).sqrt();
    (curve, product, spread)
}

#[test]
fn trained_model_samples_near_the_scene_dependent_manifold() {
    let dir = tempfile::tempdir().unwrap();
    let set = data(40);
    let analytic = Circle::new(40);
    let mut c = config(300);
    c.beta = 10.0;
    let s = train(&job(dir.path(), c, Some(&analytic)), &set).unwrap();
    assert_eq!(s.manifest.steps_done, vec![300, 300]);
    assert!(dir.path().join("losses.png").exists());
    let csv = std::fs::read_to_string(dir.path().join("losses.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2 * 30);
    // the mode-covering term (on by default) is logged and falls as the samples reach the data
    for factor in ["0", "1"] {
        let cover: Vec<f64> = csv
            .lines()
            .skip(1)
            .map(|l| l.split(',').collect::<Vec<_>>())
            .filter(|f| f[0] == factor)
            .map(|f| f[9].parse().unwrap())
            .collect();
        let (first, last) = (
            cover[..3].iter().sum::<f64>(),
            cover[27..].iter().sum::<f64>(),
        );
        assert!(
            cover.iter().all(|&v| v > 0.0) && last < 0.7 * first,
            "factor {factor}: cover term {cover:?}"
        );
    }

    let sampler = ModelSampler::load(dir.path(), HASH, &spec()).unwrap();
    let mut mean_a1 = Vec::new();
    for scene in [0, 1] {
        let (curve, product, spread) = errors(&sampler, scene);
        // Untrained seeds are off by about k/3 and 0.2; the data's spread is 0.58.
        assert!(curve < 0.15, "scene {scene}: |a1 - k a0²| = {curve}");
        assert!(product < 0.2, "scene {scene}: |b - a0 a1| = {product}");
        assert!(
            spread > 0.25,
            "scene {scene}: collapsed (spread of a0 {spread})"
        );
        let emb = sampler.embed_scene(&image(scene)).unwrap();
        let xs = sampler
            .sample(&emb, 400, &mut ChaCha8Rng::seed_from_u64(8))
            .unwrap();
        mean_a1.push(xs.iter().map(|x| x[1]).sum::<f64>() / 400.0);
    }
    // The data's mean of a1 is k/3: 0.17 on even scenes, 0.5 on odd ones.
    assert!(
        mean_a1[1] - mean_a1[0] > 0.08,
        "the image is ignored: {mean_a1:?}"
    );
}

#[test]
fn interrupted_training_resumes_to_the_same_end() {
    let dir = tempfile::tempdir().unwrap();
    let set = data(6);
    let mut c = config(30);
    c.checkpoint_every = 10;
    let j = job(dir.path(), c.clone(), None);
    j.stop.store(true, std::sync::atomic::Ordering::SeqCst);
    match train(&j, &set) {
        Err(LearnError::Interrupted { step: 1, .. }) => {}
        other => panic!("expected an interruption at step 1, got {other:?}"),
    }
    // the modules train side by side: each one in progress stopped after its current step
    let saved = Manifest::load(dir.path()).unwrap().unwrap().steps_done;
    assert!(
        saved.iter().all(|&d| d <= 1) && saved.contains(&1),
        "{saved:?}"
    );
    let s = train(&job(dir.path(), c.clone(), None), &set).unwrap();
    assert!(s.resumed);
    assert_eq!(s.steps_run, 60 - saved.iter().sum::<usize>());
    assert_eq!(s.manifest.steps_done, vec![30, 30]);
    // A finished model trains no further.
    let again = train(&job(dir.path(), c, None), &set).unwrap();
    assert_eq!(again.steps_run, 0);
}

#[test]
fn model_for_another_plan_is_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let set = data(4);
    train(&job(dir.path(), config(2), None), &set).unwrap();
    let e = ModelSampler::load(dir.path(), "other", &spec())
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("plan hash") && e.contains("manifest.json"),
        "{e}"
    );
    let mut other = spec();
    other.factors[1].given.clear();
    other.factors[1].name = "b".into();
    let e = ModelSampler::load(dir.path(), HASH, &other)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("module 1") && e.contains("`b|a`"), "{e}");
    // A resume with another architecture is refused too.
    let mut c = config(4);
    c.hidden = vec![8];
    let e = train(&job(dir.path(), c, None), &set)
        .unwrap_err()
        .to_string();
    assert!(e.contains("different config"), "{e}");
}

#[test]
fn non_finite_loss_stops_and_keeps_the_last_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let set = data(4);
    let mut c = config(10);
    c.checkpoint_every = 1;
    // Finite for the first three generator steps of factor `a`, NaN from the fourth.
    let poison = Circle {
        scenes: 4,
        poison_after: Some(3),
        calls: AtomicUsize::new(0),
    };
    match train(&job(dir.path(), c, Some(&poison)), &set) {
        Err(LearnError::NonFinite {
            step: 4,
            which,
            factor,
            ..
        }) => {
            assert_eq!(which, "generator loss");
            assert_eq!(factor, "a");
        }
        other => panic!("expected a non-finite stop at step 4, got {other:?}"),
    }
    // `b` trained beside `a` and stopped when `a` failed; the checkpoint holds `a` after its
    // last good step, whatever `b` reached
    let m = Manifest::load(dir.path()).unwrap().unwrap();
    assert_eq!(m.steps_done[0], 3);
    assert!(m.steps_done[1] <= 10);
    ModelSampler::load(dir.path(), HASH, &spec()).unwrap();
}

/// The built-in pick-and-place plan: its modules, their sizes, and a few training steps with
/// the analytic term from the problem's real features on generated scenes.
#[test]
fn pick_place_plan_trains_with_its_features() {
    use dgcs::features::Features;
    use dgcs::geometry::distribution::SceneDistribution;
    use dgcs::learn::problem::FeatureAnalytic;

    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let plan = dgcs::compile::compile_file(&root.join("problems/pick_place.cg")).unwrap();
    let spec = dgcs::learn::model_spec(&plan);
    let names: Vec<&str> = spec.factors.iter().map(|f| f.name.as_str()).collect();
    assert_eq!(names, ["p", "t|p", "q1|t", "q2|t,p"]);
    let c = TrainConfig {
        steps: 3,
        batch_size: 16,
        hidden: vec![32],
        ..TrainConfig::default()
    };
    let sizes = dgcs::learn::module_sizes(&plan, &c);
    assert_eq!(sizes[3].generator_out, 7);
    // t and p enter as position and rotation matrix, 12 numbers each, then the target of
    // the gripper that put_down implies (12 more)
    assert_eq!(sizes[3].conditioning, 36);
    assert_eq!(
        sizes[3].generator_in,
        c.noise_dim + c.noise_modes + 36 + c.embedding
    );
    assert_eq!(sizes[0].image_channels, 3);

    let dist = SceneDistribution::from_yaml_file(&plan.problem.scene).unwrap();
    let scenes: Vec<_> = (0..6).map(|n| dist.generate(n).unwrap()).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let sols: Vec<(usize, Vec<f64>)> = (0..24)
        .map(|i| {
            (
                i % 6,
                (0..spec.x_dim)
                    .map(|_| rng.random_range(-0.5..0.5))
                    .collect(),
            )
        })
        .collect();
    let set = TrainSet::new(
        &spec,
        scenes.len(),
        |s, view, x| dgcs::geometry::image::render_sample(&scenes[s], view, x.unwrap_or_default()),
        &sols,
        c.patch,
        &candle_core::Device::Cpu,
    )
    .unwrap();
    let features = Features::load(&plan.problem).unwrap();
    let analytic = FeatureAnalytic {
        features: &features,
        scenes: &scenes,
    };
    let targets = dgcs::learn::problem::FeatureTargets {
        features: &features,
    };
    let dir = tempfile::tempdir().unwrap();
    let j = TrainJob {
        spec: spec.clone(),
        variant: Variant::Structured,
        config: c.clone(),
        analytic: Some(&analytic),
        targets: Some(&targets),
        scenes: &scenes,
        plan_hash: plan.hash(),
        reuse: Vec::new(),
        fine_tune: 0,
        rand: None,
        problem: None,
        data_dir: None,
        out: dir.path().to_owned(),
        progress: false,
        stop: Arc::new(AtomicBool::new(false)),
    };
    let s = train(&j, &set).unwrap();
    assert_eq!(s.manifest.steps_done, vec![3; 4]);

    let mut more = c.clone();
    let sampler = ModelSampler::load_for_plan(dir.path(), &plan).unwrap();
    let emb = sampler.embed(&scenes[0]).unwrap();
    let xs = sampler.sample(&emb, 5, &mut rng).unwrap();
    // the other-image ablation: the scene's own images give the same seeds, another
    // scene's images other seeds, though the frame targets are the scene's
    let seeds = |e: &dgcs::runtime::SceneEmbedding| {
        sampler
            .sample(e, 5, &mut ChaCha8Rng::seed_from_u64(9))
            .unwrap()
    };
    let own = seeds(&sampler.embed(&scenes[0]).unwrap());
    assert_eq!(
        seeds(&sampler.embed_seen_as(&scenes[0], &scenes[0]).unwrap()),
        own
    );
    let other = seeds(&sampler.embed_seen_as(&scenes[0], &scenes[1]).unwrap());
    assert_ne!(other, own);
    assert_ne!(other, seeds(&sampler.embed(&scenes[1]).unwrap()));
    for x in &xs {
        for q in [3, 10] {
            let n: f64 = x[q..q + 4].iter().map(|v| v * v).sum();
            assert!((n - 1.0).abs() < 1e-4, "quaternion norm² {n}");
        }
    }

    // The inverse-kinematics augmentation runs on the arm modules only (the ones with frame
    // targets) and learns: its distance to the targets falls over 40 steps.
    let ik = TrainConfig {
        steps: 40,
        log_every: 1,
        ik_noise: 0.5,
        ik_updates: 2,
        lr_generator: 1e-3,
        ..c
    };
    let dir = tempfile::tempdir().unwrap();
    let j = TrainJob {
        config: ik,
        out: dir.path().to_owned(),
        ..j
    };
    train(&j, &set).unwrap();
    let rows = dgcs::learn::curves::read_csv(&dir.path().join("losses.csv")).unwrap();
    for f in 0..4 {
        let mine: Vec<f32> = rows
            .iter()
            .filter(|r| r.factor == f)
            .map(|r| r.ik)
            .collect();
        assert_eq!(mine.len(), 40);
        if f < 2 {
            assert!(mine.iter().all(|&v| v == 0.0), "factor {f}: {mine:?}");
            continue;
        }
        assert!(mine.iter().all(|&v| v > 0.0 && v.is_finite()), "{mine:?}");
        let first = mine[..8].iter().sum::<f32>() / 8.0;
        let last = mine[32..].iter().sum::<f32>() / 8.0;
        assert!(last < 0.7 * first, "factor {f}: {first} -> {last}");
    }

    // `factor_steps` gives the named module its own budget; a name that is no module is an
    // error that lists the modules
    more.factor_steps.insert("t|p".into(), 5);
    let more_dir = tempfile::tempdir().unwrap();
    let jm = TrainJob {
        config: more.clone(),
        out: more_dir.path().to_owned(),
        ..j
    };
    assert_eq!(train(&jm, &set).unwrap().manifest.steps_done, [3, 5, 3, 3]);
    more.factor_steps.insert("t".into(), 5);
    let bad = TrainJob { config: more, ..jm };
    let err = train(&bad, &set).unwrap_err().to_string();
    assert!(
        err.contains("`factor_steps` names `t`") && err.contains("t|p"),
        "{err}"
    );
    // Random assignments violate every factor's constraints.
    assert_eq!(s.last.len(), 4);
    for row in &s.last {
        assert!(row.analytic > 0.0 && row.analytic.is_finite(), "{row:?}");
    }
}

#[test]
fn joint_variant_is_one_module_over_all_variables() {
    let dir = tempfile::tempdir().unwrap();
    let set = data(4);
    let mut j = job(dir.path(), config(3), None);
    j.variant = Variant::Joint;
    let s = train(&j, &set).unwrap();
    assert_eq!(s.manifest.spec.factors.len(), 1);
    assert_eq!(s.manifest.spec.factors[0].out_dim(), 3);
    assert_eq!(s.manifest.spec.factors[0].channels, vec![Channel::Goal]);
    // The sampler checks a joint model against the joint form of the problem's modules.
    let sampler = ModelSampler::load(dir.path(), HASH, &spec()).unwrap();
    let emb = sampler.embed_scene(&image(0)).unwrap();
    let xs = sampler
        .sample(&emb, 3, &mut ChaCha8Rng::seed_from_u64(1))
        .unwrap();
    assert_eq!(xs.len(), 3);
    assert!(xs
        .iter()
        .all(|x| x.len() == 3 && x.iter().all(|v| v.is_finite())));
}

/// The path of a shipped problem, `problems/<rel>`.
fn problem(rel: &str) -> String {
    format!("{}/problems/{rel}", env!("CARGO_MANIFEST_DIR"))
}

/// The path `name` inside the temporary directory `dir`.
fn dir_in(dir: &tempfile::TempDir, name: &str) -> String {
    dir.path().join(name).to_str().unwrap().to_string()
}

#[test]
fn cli_bad_inputs_are_clear_errors() {
    let root = env!("CARGO_MANIFEST_DIR");
    let cg = format!("{root}/problems/pick_place.cg");
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().to_str().unwrap();

    let out = dgcs(&["sample", &cg, "--model", d, "-n", "3"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("manifest.json") && err.contains("dgcs train"),
        "{err}"
    );

    let cfg = dir.path().join("c.yaml");
    std::fs::write(&cfg, "beta: 1\ncritic_step: 2\n").unwrap();
    let out = dgcs(&[
        "train",
        &cg,
        "--data",
        d,
        "--out",
        d,
        "--config",
        cfg.to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("c.yaml") && err.contains("critic_step"),
        "{err}"
    );

    let out = dgcs(&["train", &cg, "--data", d, "--out", d, "--variant", "big"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("invalid value 'big'") && err.contains("structured, joint"),
        "{err}"
    );

    let out = dgcs(&["solve", &cg, "--seeder", "staged"]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--seeder staged needs --model"), "{err}");
}

/// The frame target of a module is where its robot frame must be, in the robot's base frame:
/// for pick-and-place's q2 (put_down: gripper(q2) · t == p) it is base⁻¹ · p · t⁻¹, whatever
/// q2 is; q1 reads the box's start pose from the scene the same way; p and t read none.
#[test]
fn frame_targets_are_the_required_frame_pose_in_the_robot_base() {
    use dgcs::features::Features;
    use dgcs::geometry::distribution::SceneDistribution;
    use dgcs::learn::train::FrameTargets;
    use nalgebra::{Isometry3, Matrix3, Quaternion, Translation3, UnitQuaternion};

    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let plan = dgcs::compile::compile_file(&root.join("problems/pick_place.cg")).unwrap();
    let spec = dgcs::learn::model_spec(&plan);
    let names: Vec<Vec<&str>> = spec
        .factors
        .iter()
        .map(|f| f.targets.iter().map(|t| t.name.as_str()).collect())
        .collect();
    assert_eq!(names, [vec![], vec![], vec!["pick"], vec!["put_down"]]);
    let features = Features::load(&plan.problem).unwrap();
    let dist = SceneDistribution::from_yaml_file(&plan.problem.scene).unwrap();
    let scene = dist.generate(3).unwrap();
    let base = scene.robot_bases[0].isometry();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let pose = |v: &[f64]| {
        let q = UnitQuaternion::from_quaternion(Quaternion::new(v[3], v[4], v[5], v[6]));
        Isometry3::from_parts(Translation3::new(v[0], v[1], v[2]), q)
    };
    let src = dgcs::learn::problem::FeatureTargets {
        features: &features,
    };
    for _ in 0..5 {
        let x: Vec<f64> = (0..spec.x_dim)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let t = Tensor::from_vec(x.clone(), (1, spec.x_dim), &candle_core::Device::Cpu).unwrap();
        let (p, tt) = (pose(&x[0..7]), pose(&x[7..14]));
        let start = scene.objects[0].start;
        for (f, want) in [
            (3, base.inverse() * p * tt.inverse()),
            (2, base.inverse() * start * tt.inverse()),
        ] {
            let got = src.frame_targets(&spec.factors[f], &t, &[&scene]).unwrap();
            let g = got.to_vec2::<f64>().unwrap()[0].clone();
            assert_eq!(g.len(), 12);
            let w = want.translation.vector;
            for k in 0..3 {
                assert!((g[k] - w[k]).abs() < 1e-9, "{g:?} vs {want}");
            }
            let r: Matrix3<f64> = *want.rotation.to_rotation_matrix().matrix();
            for col in 0..3 {
                for row in 0..3 {
                    assert!((g[3 + 3 * col + row] - r[(row, col)]).abs() < 1e-9, "{g:?}");
                }
            }
        }
    }
}

/// The reached pose of a target frame (forward kinematics in the robot's base, what the
/// inverse-kinematics augmentation trains against) is the required pose once the equality
/// holds: with p set to base · F · t for the reached F, the required pose base⁻¹ · p · t⁻¹
/// is F again.
#[test]
fn frame_poses_are_forward_kinematics_in_the_robot_base() {
    use dgcs::features::Features;
    use dgcs::geometry::distribution::SceneDistribution;
    use dgcs::learn::train::FrameTargets;
    use nalgebra::{Isometry3, Matrix3, Quaternion, Rotation3, Translation3, UnitQuaternion};

    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let plan = dgcs::compile::compile_file(&root.join("problems/pick_place.cg")).unwrap();
    let spec = dgcs::learn::model_spec(&plan);
    let features = Features::load(&plan.problem).unwrap();
    let dist = SceneDistribution::from_yaml_file(&plan.problem.scene).unwrap();
    let scene = dist.generate(4).unwrap();
    let base = scene.robot_bases[0].isometry();
    let src = dgcs::learn::problem::FeatureTargets {
        features: &features,
    };
    let pose = |v: &[f64]| {
        let q = UnitQuaternion::from_quaternion(Quaternion::new(v[3], v[4], v[5], v[6]));
        Isometry3::from_parts(Translation3::new(v[0], v[1], v[2]), q)
    };
    let dev = candle_core::Device::Cpu;
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let put_down = &spec.factors[3];
    let mut moved = 0.0;
    for _ in 0..5 {
        let mut x: Vec<f64> = (0..spec.x_dim)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let t = Tensor::from_vec(x.clone(), (1, spec.x_dim), &dev).unwrap();
        let f = src
            .frame_poses(put_down, &t, &[&scene])
            .unwrap()
            .to_vec2::<f64>()
            .unwrap()[0]
            .clone();
        assert_eq!(f.len(), 12);
        let r = Matrix3::from_column_slice(&f[3..12]);
        let reached = Isometry3::from_parts(
            Translation3::new(f[0], f[1], f[2]),
            UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r)),
        );
        // the reached pose is a rigid transform, and it depends on q2
        assert!((r.transpose() * r - Matrix3::identity()).norm() < 1e-9);
        let p = base * reached * pose(&x[7..14]);
        let before = x[0..3].to_vec();
        x[0..3].copy_from_slice(p.translation.vector.as_slice());
        let q = p.rotation.quaternion();
        x[3..7].copy_from_slice(&[q.w, q.i, q.j, q.k]);
        moved += (0..3).map(|k| (x[k] - before[k]).abs()).sum::<f64>();
        let t = Tensor::from_vec(x.clone(), (1, spec.x_dim), &dev).unwrap();
        let want = src
            .frame_targets(put_down, &t, &[&scene])
            .unwrap()
            .to_vec2::<f64>()
            .unwrap()[0]
            .clone();
        for k in 0..12 {
            assert!((want[k] - f[k]).abs() < 1e-9, "{want:?} vs {f:?}");
        }
        let again = src
            .frame_poses(put_down, &t, &[&scene])
            .unwrap()
            .to_vec2::<f64>()
            .unwrap()[0]
            .clone();
        assert_eq!(again, f, "the reached pose reads q2 only, not p");
    }
    assert!(moved > 0.1, "the random p was far from the reached one");
}

/// A gallery problem through the whole learning path with the binary: data, a short
/// training with the problem's features, and raw seeds. Its four arm modules read frame
/// targets, the placed box_a conditions box_b's modules, and every seed is finite, with unit
/// quaternions, joints near their limits, and the device is reported.
#[test]
fn a_gallery_problem_trains_and_samples_end_to_end() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let (cg, dir) = (
        problem("gallery/two_boxes.cg"),
        tempfile::tempdir().unwrap(),
    );
    let cg = cg.as_str();
    let (data, model) = (dir_in(&dir, "data"), dir_in(&dir, "model"));
    let (data, model) = (data.as_str(), model.as_str());
    ok(dgcs(&["data", cg, "--scenes", "12", "--out", data]));
    let out = ok(dgcs(&[
        "train",
        cg,
        "--data",
        data,
        "--out",
        model,
        "--steps",
        "6",
        "--quiet",
        // the module choice has its own test
        "--choose-modules",
        "0",
    ]));
    assert!(String::from_utf8_lossy(&out.stderr).contains("on cpu"));
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("model/manifest.json")).unwrap())
            .unwrap();
    let with_targets: Vec<&str> = manifest["spec"]["factors"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| !f["targets"].as_array().unwrap().is_empty())
        .map(|f| f["name"].as_str().unwrap())
        .collect();
    assert_eq!(with_targets, ["q1|ta", "q2|ta,pa", "q3|tb", "q4|tb,pb"]);
    // q3 draws box_a where pa put it: at run time, from the row's pa. Two rows that differ
    // only in pa, run through q3 with the same noise, give different joints; the same pa
    // gives the same joints.
    let plan = dgcs::compile::compile_file(std::path::Path::new(cg)).unwrap();
    let sampler = ModelSampler::load_learned(std::path::Path::new(model), &plan).unwrap();
    let dist = dgcs::geometry::distribution::SceneDistribution::from_yaml_file(&plan.problem.scene)
        .unwrap();
    let emb = sampler.embed(&dist.generate(1000002).unwrap()).unwrap();
    let q3_factor = plan.factor_of_variable(6).unwrap();
    let base = sampler
        .sample_tensor(&emb, 1, &mut ChaCha8Rng::seed_from_u64(2))
        .unwrap();
    let pa = plan.problem.variables[0].offset;
    let q3 = plan.problem.variables[6].offset;
    let run_q3 = |pa_x: Option<f32>| {
        let mut row = base.to_vec2::<f32>().unwrap().remove(0);
        if let Some(v) = pa_x {
            row[pa] = v;
        }
        let n = row.len();
        let x = Tensor::from_vec(row, (1, n), sampler.device()).unwrap();
        let out = sampler
            .run_module(&emb, &x, q3_factor, &mut ChaCha8Rng::seed_from_u64(9))
            .unwrap();
        out.to_vec2::<f32>().unwrap().remove(0)[q3..q3 + 7].to_vec()
    };
    let (here, again) = (run_q3(Some(0.25)), run_q3(Some(0.25)));
    assert_eq!(here, again);
    assert_ne!(
        here,
        run_q3(Some(-0.25)),
        "q3 ignores where box_a was placed"
    );
    let out = ok(dgcs(&[
        "sample", cg, "--model", model, "--scene", "1000002", "-n", "16", "--raw", "--json",
    ]));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["device"], "cpu");
    let seeds = v["seeds"].as_array().unwrap();
    assert_eq!(seeds.len(), 16);
    let limits =
        dgcs::geometry::robot::Robot::from_urdf_file(&root.join("problems/panda/panda.urdf"))
            .unwrap()
            .limits;
    for s in seeds {
        for (name, values) in s.as_object().unwrap() {
            let x: Vec<f64> = values
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_f64().unwrap())
                .collect();
            assert!(x.iter().all(|v| v.is_finite()), "{name}: {x:?}");
            if name.starts_with('p') || name.starts_with('t') {
                let n: f64 = x[3..7].iter().map(|v| v * v).sum();
                assert!((n - 1.0).abs() < 1e-4, "{name}: quaternion norm² {n}");
            } else {
                // joints: near their limits' range at worst (outputs are bounded to the
                // data's range, widened by a tenth)
                for (v, (lo, hi)) in x.iter().zip(&limits) {
                    let pad = 0.2 * (hi - lo);
                    assert!(*v > lo - pad && *v < hi + pad, "{name}: {x:?}");
                }
            }
        }
    }
}

/// Two solutions of one scene that put box_a in different places: the factors whose obstacle
/// channel draws box_a at pa (two_boxes' q3, q4) get one image per solution, from its pa;
/// the others one per scene. Fixed seeds.
#[test]
fn placed_objects_make_training_images_per_solution() {
    use dgcs::geometry::distribution::SceneDistribution;
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let plan = dgcs::compile::compile_file(&root.join("problems/gallery/two_boxes.cg")).unwrap();
    let spec = dgcs::learn::model_spec(&plan);
    let dist = SceneDistribution::from_yaml_file(&plan.problem.scene).unwrap();
    let scene = dist.generate(0).unwrap();
    let pa = plan.problem.variables[0].offset;
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut x: Vec<f64> = (0..spec.x_dim)
        .map(|_| rng.random_range(-0.5..0.5))
        .collect();
    for (k, v) in [0.2, 0.1, 0.03, 1.0, 0.0, 0.0, 0.0].iter().enumerate() {
        x[pa + k] = *v;
    }
    let mut y = x.clone();
    y[pa] = -0.2;
    let per_row_calls = AtomicUsize::new(0);
    let set = TrainSet::new(
        &spec,
        1,
        |_, view, x| {
            if x.is_some() {
                per_row_calls.fetch_add(1, Ordering::SeqCst);
            }
            dgcs::geometry::image::render_sample(&scene, view, x.unwrap_or_default())
        },
        &[(0, x), (0, y)],
        8,
        &candle_core::Device::Cpu,
    )
    .unwrap();
    // two per-solution views (q3's start(box_b), q4's goal(region_b)), two solutions each
    assert_eq!(per_row_calls.load(Ordering::SeqCst), 4);
    let batch = set.batch(&[0, 1]).unwrap();
    let names: Vec<&str> = spec.factors.iter().map(|f| f.name.as_str()).collect();
    for (i, name) in names.iter().enumerate() {
        let Some(p) = batch.patches_of(i) else {
            continue;
        };
        let rows = p.to_dtype(candle_core::DType::F32).unwrap();
        let a = rows
            .get(0)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let b = rows
            .get(1)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let placed = spec.factors[i].view.per_sample();
        assert_eq!(placed, *name == "q3|tb" || *name == "q4|tb,pb", "{name}");
        assert_eq!(a != b, placed, "{name}: rows of one scene");
    }
}

/// Handover's second grasp is generated relative to the first (both grasp the box); no other
/// module of the shipped problems has a relative output except assembly's, whose two grasps
/// are of different boxes and so stay absolute.
#[test]
fn a_second_grasp_of_one_object_is_generated_relative_to_the_first() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let relative_of = |file: &str| -> Vec<(String, Vec<(usize, usize)>)> {
        let plan = dgcs::compile::compile_file(&root.join(file)).unwrap();
        dgcs::learn::model_spec(&plan)
            .factors
            .iter()
            .filter(|f| !f.relative.is_empty())
            .map(|f| {
                let r = f.relative.iter().map(|r| (r.output, r.given)).collect();
                (f.name.clone(), r)
            })
            .collect()
    };
    assert_eq!(
        relative_of("problems/handover.cg"),
        vec![("tr|tl".to_string(), vec![(0, 0)])]
    );
    assert!(relative_of("problems/assembly.cg").is_empty());
    assert!(relative_of("problems/pick_place.cg").is_empty());
}

/// `relative_critic: auto`: a module whose sampled relations lie far from the data's (here
/// after 5 steps, untrained) is trained again with the Δ critic, the closer kept, and the
/// choice is recorded so that a rerun does not make it again; `absolute` makes no choice.
#[test]
fn the_critic_of_a_relative_module_is_chosen_by_the_relations_it_samples() {
    use dgcs::learn::relation::SPREAD_LIMIT;
    use dgcs::learn::spec::Relative;
    use dgcs::learn::RelativeCritic;
    use nalgebra::{Unit, UnitQuaternion, Vector3};
    let se3 = |name: &str, offset| Slot {
        name: name.into(),
        offset,
        dim: 7,
        kind: SlotKind::Se3,
    };
    let factor = |name: &str, out: Slot, given: Vec<Slot>, relative| FactorSpec {
        name: name.into(),
        outputs: vec![out],
        given,
        channels: vec![],
        constraints: vec![],
        targets: vec![],
        view: Default::default(),
        relative,
    };
    let spec = ModelSpec::new(
        14,
        vec![
            factor("ta", se3("ta", 0), vec![], vec![]),
            factor(
                "tb|ta",
                se3("tb", 7),
                vec![se3("ta", 0)],
                vec![Relative {
                    output: 0,
                    given: 0,
                }],
            ),
        ],
    )
    .unwrap();
    // tb = Δ · ta with Δ one of two half turns, as two grasps of one box
    let half = |y: f64| {
        UnitQuaternion::from_axis_angle(
            &Unit::new_normalize(Vector3::new(1.0, y, 0.0)),
            std::f64::consts::PI,
        )
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let sols: Vec<(usize, Vec<f64>)> = (0..64)
        .map(|k| {
            let ta = UnitQuaternion::from_euler_angles(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                rng.random_range(-3.0..3.0),
            );
            let tb = half(if k % 2 == 0 { 1.0 } else { -1.0 }) * ta;
            let q = |q: UnitQuaternion<f64>| [q.w, q.i, q.j, q.k];
            let mut x = vec![0.0, 0.0, 0.1];
            x.extend(q(ta));
            x.extend([0.0, 0.0, 0.1]);
            x.extend(q(tb));
            (k % 4, x)
        })
        .collect();
    let set = TrainSet::new(
        &spec,
        4,
        |_, _, _| vec![0.0; 4 * 64 * 128],
        &sols,
        16,
        &candle_core::Device::Cpu,
    )
    .unwrap();
    let run = |dir: &std::path::Path, critic| {
        let mut j = job(
            dir,
            TrainConfig {
                relative_critic: critic,
                ..config(5)
            },
            None,
        );
        j.spec = spec.clone();
        train(&j, &set).unwrap()
    };
    let dir = tempfile::tempdir().unwrap();
    let s = run(dir.path(), RelativeCritic::Auto);
    assert_eq!(
        s.steps_run,
        5 + 5 + 5,
        "the Δ module trains its 5 steps beside the model"
    );
    let choice = &s.manifest.critics["tb|ta"];
    assert!(choice.absolute > SPREAD_LIMIT, "{choice:?}");
    let delta = choice.delta.expect("the Δ critic was tried");
    let kept = if delta < choice.absolute {
        RelativeCritic::Delta
    } else {
        RelativeCritic::Absolute
    };
    assert_eq!(choice.critic, kept);
    assert_eq!(s.manifest.critic_of("tb|ta"), kept);
    assert!(
        !s.manifest.critics.contains_key("ta"),
        "only relative modules choose"
    );
    let saved = Manifest::load(dir.path()).unwrap().unwrap();
    assert_eq!(saved.critics, s.manifest.critics);
    // a rerun finds the choice made and trains nothing
    let again = run(dir.path(), RelativeCritic::Auto);
    assert_eq!(again.steps_run, 0);
    assert_eq!(again.manifest.critics, s.manifest.critics);

    let fixed = tempfile::tempdir().unwrap();
    let s = run(fixed.path(), RelativeCritic::Absolute);
    assert_eq!(s.steps_run, 10);
    assert!(s.manifest.critics.is_empty());
    assert_eq!(s.manifest.critic_of("tb|ta"), RelativeCritic::Absolute);
}

/// The module choice after training: each module tested in factor order against Rand in
/// its place, kept unless Rand's rate is above its own; the choice lives in the
/// manifest, a rerun keeps it, `--choose-modules 0` removes it, and a factor left to Rand
/// is drawn by Rand in every seeder built on the model (never left at zero).
#[test]
fn the_module_choice_is_tested_recorded_and_applied() {
    let (cg, dir) = (problem("pick_place.cg"), tempfile::tempdir().unwrap());
    let cg = cg.as_str();
    let (data, model_s) = (dir_in(&dir, "data"), dir_in(&dir, "model"));
    let (data, model_s) = (data.as_str(), model_s.as_str());
    let model = dir.path().join("model");
    ok(dgcs(&["data", cg, "--scenes", "12", "--out", data]));
    let train = |choose: &str| {
        ok(dgcs(&[
            "train",
            cg,
            "--data",
            data,
            "--out",
            model_s,
            "--steps",
            "3",
            "--quiet",
            "--choose-modules",
            choose,
        ]))
    };
    let first = train("4");
    let stderr = String::from_utf8_lossy(&first.stderr).to_string();
    assert!(stderr.contains("choosing modules"), "{stderr}");
    let manifest = || Manifest::load(&model).unwrap().unwrap();
    let choice = manifest().choice.expect("a choice after training");
    let names: Vec<String> = manifest()
        .spec
        .factors
        .iter()
        .map(|f| f.name.clone())
        .collect();
    assert_eq!(
        (
            choice.rule.as_str(),
            choice.first_scene,
            choice.scenes,
            choice.seeds
        ),
        ("rand_ahead", 2_000_000, 4, 10)
    );
    assert_eq!(
        choice.tests.iter().map(|t| &t.factor).collect::<Vec<_>>(),
        names.iter().collect::<Vec<_>>()
    );
    let n = 40.0;
    let mut current = choice.tests[0].with_module;
    for t in &choice.tests {
        for r in [t.with_module, t.with_rand] {
            assert!((0.0..=1.0).contains(&r) && (r * n - (r * n).round()).abs() < 1e-9);
        }
        // each test starts from the choices before it
        assert_eq!(t.with_module, current, "{choice:?}");
        // the error is paired by scene: at most 1/√(n−1) for differences in [−1, 1] over
        // n = 4 scenes
        assert!((0.0..=1.0 / 3f64.sqrt() + 1e-9).contains(&t.se), "{t:?}");
        assert_eq!(t.kept, t.with_rand <= t.with_module, "{t:?}");
        if !t.kept {
            current = t.with_rand;
        }
    }
    let dropped: Vec<&String> = choice
        .tests
        .iter()
        .filter(|t| !t.kept)
        .map(|t| &t.factor)
        .collect();
    assert_eq!(choice.rand_factors.iter().collect::<Vec<_>>(), dropped);
    // a rerun finds the same test done and keeps it
    let bytes = std::fs::read(model.join("manifest.json")).unwrap();
    let again = train("4");
    assert!(!String::from_utf8_lossy(&again.stderr).contains("choosing modules"));
    assert_eq!(std::fs::read(model.join("manifest.json")).unwrap(), bytes);
    // a choice made before the rule was recorded (two standard errors) is made again
    let mut old = manifest();
    old.choice.as_mut().unwrap().rule.clear();
    dgcs::learn::checkpoint::save_manifest(&model, &old).unwrap();
    let retested = train("4");
    assert!(String::from_utf8_lossy(&retested.stderr).contains("choosing modules"));
    assert_eq!(std::fs::read(model.join("manifest.json")).unwrap(), bytes);
    // 0: every module samples
    train("0");
    assert!(manifest().choice.is_none());

    // a factor left to Rand: the modules' own draw refuses, with Rand under them the
    // factor takes Rand's values, and the other factors are the networks'
    let mut m = manifest();
    let var = &m.spec.factors[0].outputs[0];
    let (offset, dim) = (var.offset, var.dim);
    m.choice = Some(dgcs::learn::checkpoint::ModuleChoice {
        rand_factors: vec![names[0].clone()],
        ..choice
    });
    dgcs::learn::checkpoint::save_manifest(&model, &m).unwrap();
    let plan = dgcs::compile::compile_file(std::path::Path::new(cg)).unwrap();
    let dist = dgcs::geometry::distribution::SceneDistribution::from_yaml_file(&plan.problem.scene)
        .unwrap();
    let scene = dist.generate(1_000_000).unwrap();
    let sampler = ModelSampler::load_for_plan(&model, &plan).unwrap();
    assert_eq!(sampler.dropped_factors(), vec![names[0].clone()]);
    let emb = sampler.embed(&scene).unwrap();
    let e = sampler
        .sample(&emb, 2, &mut ChaCha8Rng::seed_from_u64(1))
        .unwrap_err();
    assert!(e.to_string().contains(&names[0]), "{e}");
    let features = dgcs::features::Features::load(&plan.problem).unwrap();
    let mut rand = dgcs::data::RandSeeder::new(&features);
    let seeds = sampler
        .sample_over(
            &emb,
            4,
            &mut rand,
            &scene,
            &mut ChaCha8Rng::seed_from_u64(1),
        )
        .unwrap();
    let values: Vec<&[f64]> = seeds.iter().map(|x| &x[offset..offset + dim]).collect();
    assert!(
        values.iter().all(|v| v.iter().any(|c| *c != 0.0)),
        "{values:?}"
    );
    assert_ne!(values[0], values[1], "Rand draws each seed's own value");
    let learned = ModelSampler::load_learned(&model, &plan).unwrap();
    assert!(learned.complete_model());
    // the evaluation says which factors Rand draws, and --all-modules is another seeder
    let eval = |more: &[&str]| {
        let out_dir = dir.path().join(format!("ev{}", more.len()));
        let o = ok(dgcs(
            &[
                &[
                    "eval",
                    cg,
                    "--model",
                    model_s,
                    "--scenes",
                    "2",
                    "--repeats",
                    "1",
                    "--seeders",
                    "deep",
                    "--out",
                    out_dir.to_str().unwrap(),
                ][..],
                more,
            ]
            .concat(),
        ));
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    assert!(eval(&[]).contains(&format!("{} drawn by Rand", names[0])));
    assert!(!eval(&["--all-modules"]).contains("drawn by Rand"));
    let results = |d: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(dir.path().join(d).join("results.json")).unwrap())
            .unwrap()
    };
    assert_eq!(
        results("ev0")["rand_factors"],
        serde_json::json!([names[0]])
    );
    assert!(results("ev1").get("rand_factors").is_none());
    // a choice naming a factor the model lacks is an error naming the manifest
    m.choice.as_mut().unwrap().rand_factors = vec!["nope".into()];
    dgcs::learn::checkpoint::save_manifest(&model, &m).unwrap();
    let out = dgcs(&[
        "solve", cg, "--scene", "1000000", "--seeder", "model", "--model", model_s,
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("manifest.json") && err.contains("module choice") && err.contains("nope"),
        "{err}"
    );
}

/// Chain fine-tuning reads its upstream as the run time does: after phase 1 and its module
/// choice, the factors left to Rand are drawn by Rand in the chain phase (recorded in the
/// manifest), and the modules are chosen again.
#[test]
fn chain_fine_tuning_draws_the_factors_left_to_rand_by_rand() {
    let (cg, dir) = (problem("pick_place.cg"), tempfile::tempdir().unwrap());
    let cg = cg.as_str();
    let data = dir_in(&dir, "data");
    ok(dgcs(&["data", cg, "--scenes", "12", "--out", &data]));
    let config = dir.path().join("chain.yaml");
    std::fs::write(&config, "chain_steps: 2\n").unwrap();
    let train = |out: &str, chain: bool| {
        let mut args = vec![
            "train",
            cg,
            "--data",
            &data,
            "--out",
            out,
            "--steps",
            "3",
            "--quiet",
            "--choose-modules",
            "4",
        ];
        if chain {
            args.extend(["--config", config.to_str().unwrap()]);
        }
        String::from_utf8_lossy(&ok(dgcs(&args)).stderr).to_string()
    };
    let (a, b) = (dir_in(&dir, "a"), dir_in(&dir, "b"));
    train(&a, false);
    let manifest = |d: &str| Manifest::load(std::path::Path::new(d)).unwrap().unwrap();
    let names: Vec<String> = manifest(&a)
        .spec
        .factors
        .iter()
        .map(|f| f.name.clone())
        .collect();
    // the same phase 1 in two copies, one with `p` left to Rand, one with every module
    copy_dir(&a, &b);
    for (d, rand) in [(&a, vec![names[0].clone()]), (&b, vec![])] {
        let mut m = manifest(d);
        m.choice.as_mut().unwrap().rand_factors = rand;
        dgcs::learn::checkpoint::save_manifest(std::path::Path::new(d), &m).unwrap();
    }
    let stderr = train(&a, true);
    assert!(
        stderr.contains(&format!("chain fine-tuning drew {} by Rand", names[0])),
        "{stderr}"
    );
    assert!(
        stderr.contains("choosing modules"),
        "chosen again: {stderr}"
    );
    train(&b, true);
    let (ma, mb) = (manifest(&a), manifest(&b));
    assert_eq!(ma.chain_rand, vec![names[0].clone()]);
    assert!(mb.chain_rand.is_empty());
    // `p` has no conditioning, so only its three successors run the chain steps
    assert_eq!(ma.steps_done, vec![3, 5, 5, 5]);
    assert_eq!(mb.steps_done, ma.steps_done);
    assert!(ma.choice.is_some() && mb.choice.is_some());
    // `t|p` reads p: Rand's p or the module's give it other chain terms
    let chain_terms = |d: &str| -> Vec<String> {
        std::fs::read_to_string(std::path::Path::new(d).join("losses.csv"))
            .unwrap()
            .lines()
            .filter(|l| l.starts_with("1,4,") || l.starts_with("1,5,"))
            .map(|l| l.rsplit(',').nth(2).unwrap().to_string())
            .collect()
    };
    let (ca, cb) = (chain_terms(&a), chain_terms(&b));
    assert!(!ca.is_empty() && ca.iter().all(|c| c != "0"), "{ca:?}");
    assert_ne!(ca, cb);
    // done: a rerun trains nothing and keeps the choice
    let bytes = std::fs::read(std::path::Path::new(&a).join("manifest.json")).unwrap();
    assert!(train(&a, true).contains("0 steps run"));
    assert_eq!(
        std::fs::read(std::path::Path::new(&a).join("manifest.json")).unwrap(),
        bytes
    );
}

fn copy_dir(from: &str, to: &str) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), std::path::Path::new(to).join(e.file_name())).unwrap();
    }
}
