//! The seeder comparison and the main job, end to end on the built-in problem.

use std::path::PathBuf;
use std::process::Command;

use dgcs::data::{solve, RandSeeder, SeedError, Seeder};
use dgcs::eval::compare::compare_seeders;
use dgcs::features::{Features, Tolerances};
use dgcs::geometry::distribution::SceneDistribution;
use dgcs::geometry::scene::Scene;
use dgcs::project::Options;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn pick_place() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("problems/pick_place.cg")
}

/// Always proposes the same assignment.
struct Fixed(Vec<f64>);

impl Seeder for Fixed {
    fn seed(
        &mut self,
        _scene: &Scene,
        _rng: &mut ChaCha8Rng,
        out: &mut [f64],
    ) -> Result<(), SeedError> {
        out.copy_from_slice(&self.0);
        Ok(())
    }
}

#[test]
fn a_solution_seed_always_succeeds_and_a_nan_seed_never_does() {
    let plan = dgcs::compile_file(&pick_place()).unwrap();
    let features = Features::load(&plan.problem).unwrap();
    let dist = SceneDistribution::from_yaml_file(&plan.problem.scene).unwrap();
    // find a scene Rand can solve, and keep its solution
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (scene, solution) = (1_000_000..1_000_010)
        .find_map(|n| {
            let scene = dist.generate(n).unwrap();
            let mut rand = RandSeeder::new(&features);
            let report = solve(
                &features,
                &scene,
                &mut rand,
                40,
                &mut rng,
                Options::default(),
                Tolerances::default(),
            )
            .unwrap();
            let x = report.trials.into_iter().find_map(|t| t.solution)?;
            Some((scene, x))
        })
        .expect("Rand solves one of ten scenes");
    let nan = vec![f64::NAN; plan.problem.dim()];
    let mut seeders: Vec<(String, Box<dyn Seeder>)> = vec![
        ("solution".into(), Box::new(Fixed(solution))),
        ("nan".into(), Box::new(Fixed(nan))),
    ];
    let mut calls = 0;
    let results = compare_seeders(
        &features,
        &[scene],
        &mut seeders,
        4,
        Options::default(),
        |_, _| calls += 1,
    )
    .unwrap();
    assert_eq!(calls, 2);
    assert_eq!(results[0].name, "solution");
    assert_eq!(results[0].success_rate, 1.0);
    assert_eq!(results[0].mean_trials, 1.0);
    assert_eq!(results[0].solved_scenes, 1);
    assert_eq!(results[1].success_rate, 0.0);
    assert_eq!(
        results[1].mean_trials, 4.0,
        "unsolved scenes count as the cap"
    );
    assert_eq!(results[1].trials_per_scene, vec![4]);
}

/// Fails on its second seed, as a model whose networks break would.
struct Breaking(usize);

impl Seeder for Breaking {
    fn seed(
        &mut self,
        _scene: &Scene,
        _rng: &mut ChaCha8Rng,
        out: &mut [f64],
    ) -> Result<(), SeedError> {
        self.0 += 1;
        if self.0 > 1 {
            return Err(SeedError {
                seeder: "breaking".into(),
                message: "network error".into(),
            });
        }
        out.fill(0.0);
        Ok(())
    }
}

#[test]
fn a_failing_seeder_stops_the_comparison_with_its_error() {
    let plan = dgcs::compile_file(&pick_place()).unwrap();
    let features = Features::load(&plan.problem).unwrap();
    let dist = SceneDistribution::from_yaml_file(&plan.problem.scene).unwrap();
    let scene = dist.generate(1_000_000).unwrap();
    let mut seeders: Vec<(String, Box<dyn Seeder>)> =
        vec![("breaking".into(), Box::new(Breaking(0)))];
    let e = compare_seeders(
        &features,
        &[scene],
        &mut seeders,
        3,
        Options::default(),
        |_, _| {},
    )
    .expect_err("a seeder error is not an infeasible seed");
    assert_eq!(e.seeder, "breaking");
    assert!(e.to_string().contains("network error"), "{e}");
}

/// Runs a tiny `dgcs demo --json` in `out` and returns its JSON.
fn tiny_demo(out: &std::path::Path) -> serde_json::Value {
    tiny_demo_with(out, &[])
}

/// [`tiny_demo`] with more arguments.
fn tiny_demo_with(out: &std::path::Path, more: &[&str]) -> serde_json::Value {
    let base = [
        "demo",
        "--json",
        "--train-scenes",
        "12",
        "--steps",
        "3",
        "--eval-scenes",
        "2",
        "--trials",
        "2",
        // the module choice on a few scenes, to keep the test short
        "--choose-modules",
        "2",
    ];
    dgcs_json(&[&base[..], more].concat(), out)
}

#[test]
fn the_demo_prints_the_seeders_and_writes_its_figures() {
    let out = tempfile::tempdir().unwrap();
    let json = tiny_demo(out.path());
    for name in ["deep", "deep_staged", "rand", "rand_data"] {
        let s = &json["seeders"][name];
        let rate = s["success_rate"].as_f64().unwrap();
        let trials = s["mean_trials"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&rate), "{name}: {rate}");
        assert!((1.0..=2.0).contains(&trials), "{name}: {trials}");
        let (p, t) = (
            s["projection_ms_median"].as_f64().unwrap(),
            s["trial_ms_median"].as_f64().unwrap(),
        );
        assert!(
            t >= p && p >= 0.0,
            "{name}: trial {t} ms, projection {p} ms"
        );
        // a batch's seeding lands in its first trial: the mean carries it
        let mean = s["trial_ms_mean"].as_f64().unwrap();
        assert!(
            mean.is_finite() && mean > 0.0,
            "{name}: mean trial {mean} ms"
        );
    }
    // the evaluation scenes' known solutions: each seeder's mean over those it names
    let solvable = &json["solvable"];
    let known = solvable["scenes"].as_u64().unwrap();
    assert!(known <= 2, "{solvable}");
    for name in ["deep", "deep_staged", "rand", "rand_data"] {
        let t = solvable["mean_trials"][name].as_f64();
        match known {
            0 => assert!(t.is_none(), "{solvable}"),
            _ => assert!((1.0..=2.0).contains(&t.unwrap()), "{name}: {solvable}"),
        }
    }
    for file in [
        "trials_histogram.png",
        "success_rate.png",
        "model/manifest.json",
        "data/meta.json",
        "eval_reference/meta.json",
    ] {
        assert!(out.path().join(file).is_file(), "{file} missing");
    }
    // a rerun resumes: nothing to generate or train, the same evaluation
    let again = tiny_demo(out.path());
    for name in ["deep", "deep_staged", "rand", "rand_data"] {
        for key in ["success_rate", "mean_trials", "seed_error", "solved_scenes"] {
            assert_eq!(
                json["seeders"][name][key], again["seeders"][name][key],
                "{name}.{key}"
            );
        }
    }
    assert_eq!(json["grasp_check"], false);
    // the same model's seeds through the grasp check: the demo says so, and `sample`
    // counts what it drew and rejected
    let checked = tiny_demo_with(out.path(), &["--grasp-check"]);
    assert_eq!(checked["grasp_check"], true);
    let sample = json_of(
        Command::new(env!("CARGO_BIN_EXE_dgcs"))
            .args([
                "sample",
                "problems/pick_place.cg",
                "-n",
                "4",
                "--json",
                "--grasp-check",
            ])
            .arg("--model")
            .arg(out.path().join("model"))
            .current_dir(env!("CARGO_MANIFEST_DIR")),
    );
    let (drawn, rejected) = (
        sample["grasp_check"]["drawn"].as_u64().unwrap(),
        sample["grasp_check"]["rejected"].as_u64().unwrap(),
    );
    assert!(drawn >= 4 && rejected < drawn, "{sample}");
    assert_eq!(drawn - rejected, 4, "one kept draw per seed: {sample}");

    // the same model's modules as a library: a demo on the same problem covers every factor,
    // so it adds zero-shot and fine-tuned rows, plain and staged
    let lib = out.path().join("lib");
    let add = Command::new(env!("CARGO_BIN_EXE_dgcs"))
        .arg("library")
        .arg("add")
        .arg(out.path().join("model"))
        .arg("--library")
        .arg(&lib)
        .output()
        .unwrap();
    assert!(
        add.status.success(),
        "{}",
        String::from_utf8_lossy(&add.stderr)
    );
    let reused = tiny_demo_with(
        &out.path().join("reused"),
        &["--library", lib.to_str().unwrap(), "--fine-tune", "2"],
    );
    for name in [
        "deep_zero_shot",
        "deep_staged_zero_shot",
        "deep_fine_tuned",
        "deep_staged_fine_tuned",
    ] {
        let s = &reused["seeders"][name];
        let rate = s["success_rate"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&rate), "{name}: {reused}");
        assert!(
            s["mean_trials"].as_f64().unwrap() >= 1.0,
            "{name}: {reused}"
        );
    }
    // staged seeds were projected stage by stage, zero-shot as from the trained model
    let error = |name: &str| reused["seeders"][name]["seed_error"].as_f64().unwrap();
    assert!(
        error("deep_staged_zero_shot") < error("deep_zero_shot"),
        "{reused}"
    );
}

/// Runs `dgcs ARGS --out OUT` and returns its parsed JSON stdout (see [`json_of`]).
fn dgcs_json(args: &[&str], out: &std::path::Path) -> serde_json::Value {
    json_of(
        Command::new(env!("CARGO_BIN_EXE_dgcs"))
            .args(args)
            .arg("--out")
            .arg(out),
    )
}

/// Runs `command`, which must succeed, and parses its stdout as JSON.
fn json_of(command: &mut Command) -> serde_json::Value {
    let run = command.output().unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    serde_json::from_slice(&run.stdout).unwrap()
}

/// A CI-sized, seeded model must beat Rand on its own evaluation scenes: a sampler that
/// learned nothing, or whose networks fail, cannot pass. The chain report of the same model
/// must list each module's constraints, and module 1 (no conditioning variables) must see
/// the same distribution on data and in the chain.
#[test]
fn a_trained_deep_seeder_beats_rand_and_its_chain_report_reads() {
    let out = tempfile::tempdir().unwrap();
    let json = dgcs_json(
        &[
            "demo",
            "--json",
            "--train-scenes",
            "80",
            "--steps",
            "150",
            "--eval-scenes",
            "8",
            "--trials",
            "5",
            "--choose-modules",
            "10",
        ],
        out.path(),
    );
    let s = |name: &str, key: &str| json["seeders"][name][key].as_f64().unwrap();
    let (deep, rand) = (s("deep", "success_rate"), s("rand", "success_rate"));
    assert!(deep > rand + 0.1, "deep {deep} vs rand {rand}");
    // where the module choice left factors to Rand, the learned chain alone is a row of its
    // own, and it too must beat Rand
    let choice = &json["module_choice"];
    let left: Vec<&str> = choice["rand_factors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f.as_str().unwrap())
        .collect();
    assert_eq!(choice["tests"].as_array().unwrap().len(), 4, "{choice}");
    match left.is_empty() {
        true => assert!(json["seeders"].get("deep_all_learned").is_none(), "{json}"),
        false => {
            let all = s("deep_all_learned", "success_rate");
            assert!(
                all > rand + 0.1,
                "every learned module {all} vs rand {rand}"
            );
        }
    }
    assert!(
        s("deep", "mean_trials") < s("rand", "mean_trials"),
        "{json}"
    );
    assert!(s("deep", "seed_error") < s("rand", "seed_error"), "{json}");
    // staged seeds were projected stage by stage: they nearly satisfy every constraint
    assert!(
        s("deep_staged", "seed_error") < 0.1 * s("deep", "seed_error"),
        "{json}"
    );
    assert!(s("deep_staged", "success_rate") > rand, "{json}");

    // the trials of one scene walk the stages in growing batches (1, 1, 2, 4 for 8 trials):
    // one network call per stage step serves a whole walk, so at least 4 calls per module
    // and fewer than the 8 per module that seed-by-seed walks need
    let solve = Command::new(env!("CARGO_BIN_EXE_dgcs"))
        .arg("solve")
        .arg(pick_place())
        .args(["--scene", "1000000", "--seeder", "staged", "--trials", "8"])
        .arg("--model")
        .arg(out.path().join("model"))
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&solve.stdout);
    assert!(solve.status.success(), "{text}");
    let calls: usize = text
        .split(" network calls")
        .next()
        .and_then(|head| head.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no network call count in {text}"));
    // (a factor left to Rand by the module choice makes no network call)
    let modules = 4 - left.len();
    assert!(
        (4 * modules..8 * modules).contains(&calls),
        "{calls} calls for {modules} modules: {text}"
    );

    let r = json_of(
        Command::new(env!("CARGO_BIN_EXE_dgcs"))
            .arg("diagnose")
            .arg(pick_place())
            .arg("--model")
            .arg(out.path().join("model"))
            .arg("--data")
            .arg(out.path().join("data"))
            .args(["--solutions", "8", "--samples", "32", "--json"]),
    );
    let factors = r["factors"].as_array().unwrap();
    let names: Vec<&str> = factors
        .iter()
        .map(|f| f["factor"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["p", "t|p", "q1|t", "q2|t,p"]);
    let constraints: Vec<&str> = factors[2]["constraints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["constraint"].as_str().unwrap())
        .collect();
    assert!(constraints.contains(&"pick"), "{constraints:?}");
    for f in factors {
        for key in ["data_conditioned", "chain_conditioned"] {
            let v = f[key].as_f64().unwrap();
            assert!(v.is_finite() && v >= 0.0, "{f}");
        }
        // every module of pick-and-place sees the image, and its samples move with it
        let e = f["image_effect"].as_f64().unwrap();
        assert!(e.is_finite() && e > 0.0, "{f}");
    }
    let (d, c) = (
        factors[0]["data_conditioned"].as_f64().unwrap(),
        factors[0]["chain_conditioned"].as_f64().unwrap(),
    );
    assert!(
        (d - c).abs() <= 0.5 * d.max(c) + 1e-3,
        "module p has no conditioning: {d} vs {c}"
    );
    // rotation modes of the two SE3 outputs (the placement p and the grasp t)
    let modes = r["modes"].as_array().unwrap();
    let outputs: Vec<&str> = modes
        .iter()
        .map(|m| m["output"].as_str().unwrap())
        .collect();
    assert_eq!(outputs, ["p", "t"]);
    for m in modes {
        let recall = m["mode_recall"].as_f64().unwrap();
        let largest = m["largest_sample_share"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&recall), "{m}");
        assert!(largest > 0.0 && largest <= 1.0, "{m}");
        assert!(m["data_modes"].as_u64().unwrap() >= 1, "{m}");
    }
    // projected success with 0 … 4 modules given the solution's values: the solutions
    // themselves project to feasible, and the plain model does no better than they do
    let exact = r["exact_upstream"].as_array().unwrap();
    let success: Vec<f64> = exact
        .iter()
        .map(|e| e["success"].as_f64().unwrap())
        .collect();
    assert_eq!(success.len(), names.len() + 1, "{exact:?}");
    assert_eq!(exact[0]["last_exact"], serde_json::Value::Null);
    assert_eq!(exact[4]["last_exact"], "q2|t,p");
    assert!(success[4] >= 0.99, "the data's own solutions: {success:?}");
    assert!(
        success.iter().all(|s| (0.0..=1.0).contains(s)),
        "{success:?}"
    );
    assert!(success[0] <= success[4], "{success:?}");
}
