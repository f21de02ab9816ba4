//! `dgcs eval` (the paper's benchmark) and `dgcs ablation` (Table 1), end to end at CI size
//! on the built-in pick-and-place problem: output format and consistency, determinism,
//! resuming from a journal, and clear errors on bad input.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use serde_json::Value;

fn pick_place() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("problems/pick_place.cg")
}

fn dgcs(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dgcs"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(out: &Output) -> &Output {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// A small training dataset of pick-and-place, made once for all tests.
fn training_data() -> PathBuf {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    let dir = DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let data = dir.path().join("data");
        ok(&dgcs(&[
            "data",
            path(&pick_place()),
            "--scenes",
            "12",
            "--out",
            path(&data),
        ]));
        dir
    });
    dir.path().join("data")
}

const TRIALS: usize = 3;
const SCENES: usize = 3;

/// `dgcs eval --json` with the two baselines on 3 problems × 2 repetitions × 3 trials.
fn eval_baselines(out: &Path) -> (Value, String) {
    eval_baselines_with(out, &[])
}

/// The arguments of [`eval_baselines_with`], without `--json`.
fn eval_baselines_args(out: &Path, more: &[&str]) -> Vec<String> {
    let (scenes, trials) = (SCENES.to_string(), TRIALS.to_string());
    let (file, data) = (pick_place(), training_data());
    let mut args = vec![
        "eval",
        path(&file),
        "--seeders",
        "rand,rand_data",
        "--data",
        path(&data),
        "--scenes",
        &scenes,
        "--repeats",
        "2",
        "--trials",
        &trials,
        "--out",
        path(out),
    ];
    args.extend_from_slice(more);
    args.into_iter().map(String::from).collect()
}

/// [`eval_baselines`] with more arguments.
fn eval_baselines_with(out: &Path, more: &[&str]) -> (Value, String) {
    let args = eval_baselines_args(out, &[more, &["--json"]].concat());
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let run = dgcs(&args);
    ok(&run);
    (
        serde_json::from_slice(&run.stdout).unwrap(),
        String::from_utf8_lossy(&run.stderr).into_owned(),
    )
}

/// The results without the timing figures, which vary from run to run.
fn without_timings(results: &Value) -> Value {
    let mut r = results.clone();
    r.as_object_mut().unwrap().remove("machine");
    for s in r["seeders"].as_object_mut().unwrap().values_mut() {
        let s = s.as_object_mut().unwrap();
        for key in [
            "wall_s",
            "wall_s_per_repeat",
            "all_trials_s",
            "projection_ms",
        ] {
            assert!(s.remove(key).is_some(), "{key} missing");
        }
    }
    r
}

fn check_consistent(results: &Value, scenes: usize, trials: usize, seeders: &[&str]) {
    assert!(results["machine"]["cores"].as_u64().unwrap() >= 1);
    let names: Vec<&String> = results["seeders"].as_object().unwrap().keys().collect();
    assert_eq!(names, seeders);
    for name in seeders {
        let s = &results["seeders"][name];
        let rate = s["success_rate"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&rate), "{name}: {rate}");
        let mean = s["mean_trials"].as_f64().unwrap();
        assert!((1.0..=trials as f64).contains(&mean), "{name}: {mean}");
        assert!(s["mean_trials_std"].as_f64().unwrap() >= 0.0);
        assert!(s["wall_s"].as_f64().unwrap() > 0.0);
        let median = s["projection_ms"]["median"].as_f64().unwrap();
        assert!(median > 0.0 && median <= s["projection_ms"]["p90"].as_f64().unwrap());
        let hist: Vec<u64> = serde_json::from_value(s["histogram"].clone()).unwrap();
        assert_eq!(hist.len(), trials);
        assert_eq!(hist.iter().sum::<u64>(), scenes as u64, "{name}: {hist:?}");
        let cumulative: Vec<f64> = serde_json::from_value(s["cumulative_solved"].clone()).unwrap();
        assert_eq!(cumulative.len(), trials);
        assert!(
            cumulative.windows(2).all(|w| w[0] <= w[1]),
            "{name}: {cumulative:?}"
        );
        let solved = s["solved"].as_f64().unwrap();
        assert_eq!(*cumulative.last().unwrap(), solved);
        assert!((0.0..=scenes as f64).contains(&solved));
        // an unsolved problem counts as the cap, so mean trials bound the solved count
        let solved_any = s["solved_any"].as_u64().unwrap() as f64;
        assert!(solved <= solved_any && solved_any <= scenes as f64);
        if solved == 0.0 {
            assert_eq!(mean, trials as f64);
        }
    }
}

#[test]
fn eval_writes_consistent_results_and_reproduces_them() {
    let dir = tempfile::tempdir().unwrap();
    let first = dir.path().join("a");
    let (results, _) = eval_baselines(&first);
    check_consistent(&results, SCENES, TRIALS, &["rand", "rand_data"]);
    for file in [
        "results.json",
        "journal.jsonl",
        "benchmark.json",
        "trials_histogram.png",
        "cumulative_solved.png",
    ] {
        assert!(first.join(file).is_file(), "{file} missing");
    }
    let written: Value =
        serde_json::from_str(&std::fs::read_to_string(first.join("results.json")).unwrap())
            .unwrap();
    assert_eq!(written, results, "--json prints results.json");
    // the same command in a fresh directory gives the same numbers
    let (again, _) = eval_baselines(&dir.path().join("b"));
    assert_eq!(without_timings(&again), without_timings(&results));
    // a rerun in the same directory has nothing left to do
    let (rerun, stderr) = eval_baselines(&first);
    assert!(
        stderr.contains("12 units done earlier, 0 run now"),
        "{stderr}"
    );
    assert_eq!(
        rerun, results,
        "resumed from the journal alone, timings included"
    );
}

/// `--solvable REF`: the same summaries again over the problems REF holds a solution for.
#[test]
fn eval_summarizes_the_problems_with_a_known_solution_apart() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("a");
    let (results, _) = eval_baselines(&out);
    assert!(results.get("solvable").is_none(), "{results}");
    let reference = dir.path().join("ref");
    ok(&dgcs(&[
        "data",
        path(&pick_place()),
        "--first",
        "1000000",
        "--scenes",
        "2",
        "--out",
        path(&reference),
    ]));
    // the same directory: every unit is in the journal, only the summaries are new
    let (with, _) = eval_baselines_with(&out, &["--solvable", path(&reference)]);
    assert_eq!(with["seeders"], results["seeders"]);
    let solvable = &with["solvable"];
    let known = solvable["scenes"].as_u64().unwrap();
    assert!(known <= 2, "{solvable}");
    if known == 0 {
        assert!(
            solvable["seeders"].as_object().unwrap().is_empty(),
            "{solvable}"
        );
    }
    // the floor over all problems: known ones at the first trial, the rest at the cap
    let (n, cap) = (
        with["scenes"].as_f64().unwrap(),
        with["trials"].as_f64().unwrap(),
    );
    let fewest = solvable["fewest_mean_trials"].as_f64().unwrap();
    let expected = (known as f64 + cap * (n - known as f64)) / n;
    assert!((fewest - expected).abs() < 1e-12, "{solvable}");
    for name in ["rand", "rand_data"] {
        let all = &with["seeders"][name];
        let on_known = solvable["seeders"]
            .get(name)
            .map_or(0.0, |s| s["solved"].as_f64().unwrap());
        // a seeder that solved only known problems cannot average fewer trials
        if all["solved"].as_f64().unwrap() == on_known {
            let mean = all["mean_trials"].as_f64().unwrap();
            assert!(mean >= fewest - 1e-12, "{name} below the floor: {with}");
        }
    }
    for name in ["rand", "rand_data"].into_iter().filter(|_| known > 0) {
        let s = &solvable["seeders"][name];
        let hist: Vec<u64> = serde_json::from_value(s["histogram"].clone()).unwrap();
        assert_eq!(hist.iter().sum::<u64>(), known, "{name}: {s}");
        assert!(s["solved"].as_f64().unwrap() <= known as f64, "{name}: {s}");
    }
}

#[test]
fn a_killed_benchmark_resumes_from_its_journal() {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole");
    let (results, _) = eval_baselines(&whole);
    // what a run killed after 5 units leaves: 5 complete lines and a torn sixth
    let part = dir.path().join("part");
    std::fs::create_dir(&part).unwrap();
    std::fs::copy(whole.join("benchmark.json"), part.join("benchmark.json")).unwrap();
    let journal = std::fs::read_to_string(whole.join("journal.jsonl")).unwrap();
    let lines: Vec<&str> = journal.lines().collect();
    assert_eq!(lines.len(), 12);
    let mut kept = lines[..5].join("\n");
    kept.push('\n');
    kept.push_str(&lines[5][..lines[5].len() / 2]);
    std::fs::write(part.join("journal.jsonl"), kept).unwrap();
    let (resumed, stderr) = eval_baselines(&part);
    assert!(
        stderr.contains("5 units done earlier, 7 run now"),
        "{stderr}"
    );
    assert_eq!(without_timings(&resumed), without_timings(&results));
    let journal = std::fs::read_to_string(part.join("journal.jsonl")).unwrap();
    assert_eq!(journal.lines().count(), 12, "the torn line was cut off");
    // the units' own figures come from the journal: the resumed run's kept units agree
    let units: Vec<Value> = journal
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let original: Vec<Value> = lines[..5]
        .iter()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(units[..5], original[..]);
}

/// `--grasp-check` is recorded in results.json, and a directory's units are never mixed
/// with units drawn under the other protocol.
#[test]
fn the_grasp_check_is_recorded_and_keeps_its_units_apart() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("checked");
    let (results, _) = eval_baselines_with(&out, &["--grasp-check"]);
    assert_eq!(results["grasp_check"], true);
    check_consistent(&results, SCENES, TRIALS, &["rand", "rand_data"]);
    let plain = eval_baselines_args(&out, &[]);
    fails_with(
        &plain.iter().map(String::as_str).collect::<Vec<_>>(),
        "made with --grasp-check, and this run is without it",
    );
    let (plain, _) = eval_baselines(&dir.path().join("plain"));
    assert_eq!(plain["grasp_check"], false);
}

/// Words of `text` joined by single spaces (miette wraps long messages behind a `│`).
fn words(text: &str) -> String {
    text.replace('│', " ")
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ")
}

fn fails_with(args: &[&str], message: &str) {
    let run = dgcs(args);
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert_eq!(run.status.code(), Some(1), "{args:?}: {stderr}");
    assert!(words(&stderr).contains(message), "{args:?}: {stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
}

#[test]
fn bad_input_is_refused_with_a_clear_message() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o");
    let file = pick_place();
    let (file, out_s) = (path(&file), path(&out));
    let base = [
        "eval",
        file,
        "--scenes",
        "1",
        "--repeats",
        "1",
        "--out",
        out_s,
    ];
    let with = |extra: &[&'static str]| [&base[..], extra].concat();
    fails_with(&with(&["--seeders", "rand,rnd"]), "invalid value 'rnd'");
    fails_with(
        &with(&["--seeders", "rand,rand"]),
        "seeder `rand` is listed twice",
    );
    fails_with(&with(&["--seeders", "deep"]), "needs a trained model");
    fails_with(
        &with(&["--seeders", "deep_staged"]),
        "needs a trained model",
    );
    fails_with(
        &with(&["--seeders", "rand_data"]),
        "needs the training dataset",
    );
    let missing = dir.path().join("no_model");
    fails_with(
        &[
            &with(&["--seeders", "deep", "--model"])[..],
            &[path(&missing)],
        ]
        .concat(),
        path(&missing),
    );
    fails_with(
        &with(&["--seeders", "rand", "--first", "10"]),
        "evaluation problems are numbered from 1000000",
    );
    // a directory made with another cap refuses to mix units
    ok(&dgcs(&with(&["--seeders", "rand", "--trials", "2"])));
    fails_with(
        &with(&["--seeders", "rand", "--trials", "3"]),
        "made with --trials 2, not 3",
    );
}

#[test]
fn a_tiny_ablation_runs_end_to_end_and_its_models_seed_the_benchmark() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("abl");
    let (file, data) = (pick_place(), training_data());
    let ablation = |json: bool| {
        let mut args = vec![
            "ablation",
            path(&file),
            "--data",
            path(&data),
            "--out",
            path(&out),
            "--instances",
            "2",
            "--samples",
            "6",
            "--reference-per-scene",
            "4",
            "--steps",
            "2",
        ];
        if json {
            args.push("--json");
        }
        let run = dgcs(&args);
        ok(&run);
        run
    };
    let run = ablation(true);
    let table: Value = serde_json::from_slice(&run.stdout).unwrap();
    let rows = table["rows"].as_array().unwrap();
    let labels: Vec<&str> = rows.iter().map(|r| r["label"].as_str().unwrap()).collect();
    assert_eq!(
        labels,
        [
            "Big NN",
            "Big NN + analytical",
            "Structure NN",
            "Structure NN + analytical"
        ]
    );
    let reference: Vec<u64> = serde_json::from_value(table["reference"].clone()).unwrap();
    assert_eq!(reference.len(), 2);
    assert!(reference.iter().all(|&n| n <= 4));
    for r in rows {
        let rate = &r["success_rate"];
        assert_eq!(rate["n"], 2, "{r}");
        assert!((0.0..=1.0).contains(&rate["mean"].as_f64().unwrap()));
        assert!(r["seeds"]["error"]["mean"].as_f64().unwrap() >= 0.0);
        let with_reference = reference.iter().filter(|&&n| n > 0).count() as u64;
        assert_eq!(
            r["seeds"]["coverage"]["n"].as_u64().unwrap(),
            with_reference
        );
        if let Some(c) = r["seeds"]["coverage"]["mean"].as_f64() {
            assert!(c > 0.0, "seeds lie off the reference solutions: {r}");
        }
        assert!(r["solutions"]["coverage"]["n"].as_u64().unwrap() <= with_reference);
    }
    for model in [
        "joint",
        "joint_no_analytic",
        "structured",
        "structured_no_analytic",
    ] {
        assert!(out.join(model).join("manifest.json").is_file(), "{model}");
    }
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(md.contains("| Structure NN + analytical |"), "{md}");
    assert_eq!(
        md.lines().filter(|l| l.starts_with("| ")).count(),
        5,
        "{md}"
    );
    // a rerun trains nothing and measures nothing again
    let again = ablation(true);
    let stderr = String::from_utf8_lossy(&again.stderr);
    assert!(
        stderr.contains("8 units done earlier, 0 run now"),
        "{stderr}"
    );
    let again: Value = serde_json::from_slice(&again.stdout).unwrap();
    assert_eq!(again["rows"], table["rows"]);

    // the structured model seeds the benchmark, the same way twice
    let (problem, model) = (pick_place(), out.join("structured"));
    let eval_model = |o: &str, more: &[&str]| {
        let o = dir.path().join(o);
        let mut args = vec!["eval", path(&problem), "--model", path(&model)];
        args.extend(more);
        let tiny = ["--scenes", "2", "--repeats", "2", "--trials", "2", "--json"];
        args.extend(tiny);
        args.extend(["--out", path(&o)]);
        dgcs(&args)
    };
    let deep = |o: &str| {
        let run = eval_model(o, &["--seeders", "deep,deep_staged,deep_other_image,rand"]);
        ok(&run);
        serde_json::from_slice::<Value>(&run.stdout).unwrap()
    };
    let a = deep("e1");
    let seeders = ["deep", "deep_other_image", "deep_staged", "rand"];
    check_consistent(&a, 2, 2, &seeders);
    assert_eq!(without_timings(&deep("e2")), without_timings(&a));
    // one factor drawn by Rand instead of its module: a run of its own (another
    // fingerprint, so it does not mix with the model's units), and an unknown factor is
    // refused with the list of factors
    let rand_t = |o: &str, factors: &str| {
        eval_model(
            o,
            &["--rand-factors", factors, "--seeders", "deep,deep_staged"],
        )
    };
    let r = rand_t("e1r", "t");
    ok(&r);
    let r: Value = serde_json::from_slice(&r.stdout).unwrap();
    check_consistent(&r, 2, 2, &["deep", "deep_staged"]);
    let wrong = rand_t("e1w", "nope");
    assert_eq!(wrong.status.code(), Some(1));
    let err = String::from_utf8_lossy(&wrong.stderr);
    assert!(
        err.contains("no factor `nope`") && err.contains("t|p"),
        "{err}"
    );
    // with one scene there is no other scene's image to show
    fails_with(
        &[
            "eval",
            path(&pick_place()),
            "--model",
            path(&out.join("structured")),
            "--seeders",
            "deep_other_image",
            "--scenes",
            "1",
            "--out",
            path(&dir.path().join("e3")),
        ],
        "--scenes must be at least 2",
    );
}
