use std::path::{Path, PathBuf};

use indicatif::{ProgressBar, ProgressStyle};
use miette::{miette, IntoDiagnostic};
use serde_json::json;

use crate::data::{Dataset, GraspChecked, RandDataSeeder, RandSeeder, Seeder, EVALUATION_START};
use crate::eval::compare::{compare_seeders, format_table, SeederResult};
use crate::eval::plots::{success_bars, trials_histogram, PlotError};
use crate::project::Options;
use crate::runtime::{ModelSampler, ModelSeeder, StageBudget, StagedSeeds};

/// Arguments of `dgcs demo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Working directory for the dataset and model.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// The problem (default: the built-in pick-and-place).
    #[arg(long)]
    pub problem: Option<PathBuf>,
    /// Training scenes generated (numbers 0..N).
    #[arg(long, default_value_t = 400)]
    pub train_scenes: u64,
    /// Generator steps per module (400: the structured training took 316 s at load ~4 on the
    /// 2-core machine, inside the demo's ~6-min training budget; see docs/learning.md).
    #[arg(long, default_value_t = 400)]
    pub steps: usize,
    /// Evaluation scenes (numbers from 1,000,000 on).
    #[arg(long, default_value_t = 30)]
    pub eval_scenes: u64,
    /// Seeds per evaluation scene and seeder (also the cap of trials to solve).
    #[arg(long, default_value_t = 10)]
    pub trials: usize,
    /// Model variant for the ablation: structured (one module per factor) or joint (Big NN).
    #[arg(long, value_enum, default_value_t = crate::learn::Variant::Structured)]
    pub variant: crate::learn::Variant,
    /// Train without the analytic term (ablation).
    #[arg(long)]
    pub no_analytic: bool,
    /// Training configuration (YAML); --steps overrides its steps.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Module reuse (docs/reuse.md): also evaluate the library's modules zero-shot (factors
    /// the library does not cover seeded by Rand, and said so) and a model fine-tuned
    /// from them, beside the model trained from scratch.
    #[arg(long)]
    pub library: Option<PathBuf>,
    /// With --library: fine-tuning steps of the reused modules (default: a quarter of
    /// --steps).
    #[arg(long, requires = "library")]
    pub fine_tune: Option<usize>,
    /// With --library: a module whose training range covers less than this fraction of the
    /// training data is not reused; the fine-tuned model trains its factor and the
    /// zero-shot rows seed it by Rand (0: reuse every match).
    #[arg(long, default_value_t = super::library::MIN_COVERAGE, value_parser = super::library::parse_min_coverage, requires = "library")]
    pub min_coverage: f64,
    /// Decide each matching library module by a short zero-shot evaluation on this many
    /// solved scenes of the data (10 seeds each): it serves where its seeds project more
    /// often than with Rand in its place, beyond the test's noise. Replaces the
    /// --min-coverage rule; 0: off.
    #[arg(long, default_value_t = 0, requires = "library")]
    pub measure_reuse: usize,
    /// Held-out scenes of the module choice after training (`dgcs train --choose-modules`):
    /// modules that Rand beats in their place are left to Rand. 0: every module samples.
    #[arg(long, default_value_t = super::train::CHOICE_SCENES)]
    pub choose_modules: usize,
    /// Every seeder's seeds keep each hand clear of the fixed obstacles where it holds its
    /// object (as `dgcs eval --grasp-check`). Off: the paper's protocol.
    #[arg(long)]
    pub grasp_check: bool,
}

/// The main job: a small dataset, a structured model trained with the analytic term, then
/// Deep vs Rand vs Rand Data seeds on held-out scenes. Every stage resumes from `--out`.
pub fn run(args: Args) -> miette::Result<()> {
    let file = args.problem.clone().unwrap_or_else(super::default_problem);
    std::fs::create_dir_all(&args.out)
        .into_diagnostic()
        .map_err(|e| miette!("cannot create {}: {e}", args.out.display()))?;
    let data_dir = args.out.join("data");
    let model_dir = args.out.join("model");

    stage(1, "generating the training data", &args);
    super::data::run(super::data::Args {
        file: file.clone(),
        scenes: args.train_scenes,
        out: data_dir.clone(),
        first: 0,
        per_scene: 1,
        reference: false,
        max_attempts: None,
        stage_backups: crate::data::DEFAULT_STAGE_BACKUPS,
        stage_retries: None,
        json: false,
    })?;

    stage(
        2,
        "training the structured model with the analytic term",
        &args,
    );
    let train = |out: &Path, library: Option<PathBuf>, fine_tune: usize| -> miette::Result<f64> {
        let started = std::time::Instant::now();
        super::train::run(super::train::Args {
            library,
            fine_tune,
            min_coverage: args.min_coverage,
            measure_reuse: args.measure_reuse,
            choose_modules: args.choose_modules,
            file: file.clone(),
            data: data_dir.clone(),
            out: out.to_path_buf(),
            config: args.config.clone(),
            variant: args.variant,
            no_analytic: args.no_analytic,
            steps: Some(args.steps),
            quiet: false,
        })?;
        Ok(started.elapsed().as_secs_f64())
    };
    let mut train_s = vec![("deep".to_string(), train(&model_dir, None, 0)?)];
    let fine_tuned_dir = args.out.join("model_fine_tuned");
    if let Some(lib) = &args.library {
        let steps = args.fine_tune.unwrap_or(args.steps / 4);
        let t = train(&fine_tuned_dir, Some(lib.clone()), steps)?;
        train_s.push(("deep_fine_tuned".into(), t));
    }

    stage(
        3,
        "projecting Deep, Deep staged, Rand and Rand Data seeds on new scenes",
        &args,
    );
    let results = evaluate(&file, &data_dir, &model_dir, &fine_tuned_dir, &args)?;
    let solvable = solvable_scenes(&file, &args)?;
    let mut table = format_table(&results, args.eval_scenes as usize, args.trials);
    table.push_str(&solvable_line(&results, &solvable));
    let figures = write_figures(&results, &args.out, args.trials);
    let warning = deep_warning(&results);
    if let Some(w) = &warning {
        eprintln!("warning: {w}");
    }
    let choice = crate::learn::checkpoint::Manifest::load(&model_dir)?.and_then(|m| m.choice);
    if args.json {
        let seeders: serde_json::Map<String, serde_json::Value> = results
            .iter()
            .map(|r| {
                (
                    r.name.clone(),
                    json!({
                        "success_rate": r.success_rate,
                        "mean_trials": r.mean_trials,
                        "solved_scenes": r.solved_scenes,
                        "seed_error": r.seed_error,
                        "projection_ms_median": r.projection_ms_median,
                        "trial_ms_median": r.trial_ms_median,
                        "trial_ms_mean": r.trial_ms_mean,
                        "train_s": train_s.iter().find(|(n, _)| *n == r.name).map(|(_, t)| *t),
                    }),
                )
            })
            .collect();
        let out = json!({
            "problem": file.display().to_string(),
            "variant": args.variant,
            "analytic": !args.no_analytic,
            "training_scenes": args.train_scenes,
            "steps": args.steps,
            "evaluation_scenes": args.eval_scenes,
            "trials": args.trials,
            "grasp_check": args.grasp_check,
            "module_choice": choice,
            "seeders": seeders,
            "solvable": {
                "reference": solvable.1.display().to_string(),
                "scenes": solvable.0.iter().filter(|&&k| k).count(),
                "mean_trials": results
                    .iter()
                    .map(|r| (r.name.clone(), json!(mean_over(&r.trials_per_scene, &solvable.0))))
                    .collect::<serde_json::Map<_, _>>(),
            },
            "warnings": warning.iter().collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&out).into_diagnostic()?);
    } else {
        println!("{table}");
        if let Some(c) = choice.as_ref().filter(|c| !c.rand_factors.is_empty()) {
            println!(
                "module choice: Rand draws {} in deep and deep_staged (tested on {} held-out \
                 scenes); deep_all_learned runs every learned module",
                c.rand_factors.join(", "),
                c.scenes
            );
        }
        for (name, t) in &train_s {
            println!("training time of {name}: {t:.0} s");
        }
        match figures {
            Ok(paths) => println!("figures: {}", paths.join(", ")),
            Err(e) => eprintln!("figures not written: {}", super::one_line(&e)),
        }
    }
    Ok(())
}

/// Attempts per evaluation scene of the search for a known solution: far more than any
/// seeder gets, so a scene it leaves unsolved is very likely infeasible.
const SOLVABLE_ATTEMPTS: usize = 400;

/// Which evaluation scenes have a known solution (in order), from a search written to
/// `--out`/eval_reference (resumable like the rest).
fn solvable_scenes(file: &Path, args: &Args) -> miette::Result<(Vec<bool>, PathBuf)> {
    let dir = args.out.join("eval_reference");
    super::data::run(super::data::Args {
        file: file.to_path_buf(),
        scenes: args.eval_scenes,
        out: dir.clone(),
        first: EVALUATION_START,
        per_scene: 1,
        reference: false,
        max_attempts: Some(SOLVABLE_ATTEMPTS),
        stage_backups: crate::data::DEFAULT_STAGE_BACKUPS,
        stage_retries: None,
        json: false,
    })?;
    let inst = super::Instance::load(file)?;
    let (known, _) = super::eval::known_solvable(&dir, &inst.plan)?;
    let solvable = (EVALUATION_START..EVALUATION_START + args.eval_scenes)
        .map(|n| known.contains(&n))
        .collect();
    Ok((solvable, dir))
}

/// Mean of `trials` over the scenes marked in `keep`; NaN for none.
fn mean_over(trials: &[usize], keep: &[bool]) -> f64 {
    let kept: Vec<f64> = trials
        .iter()
        .zip(keep)
        .filter(|(_, &k)| k)
        .map(|(&t, _)| t as f64)
        .collect();
    kept.iter().sum::<f64>() / kept.len() as f64
}

/// The mean trials over the scenes with a known solution: the paper's evaluation problems
/// are solved instances, and a scene no seeder can solve adds the cap to every mean.
fn solvable_line(results: &[SeederResult], solvable: &(Vec<bool>, PathBuf)) -> String {
    let n = solvable.0.iter().filter(|&&k| k).count();
    let means: Vec<String> = results
        .iter()
        .map(|r| {
            format!(
                "{} {:.2}",
                r.name,
                mean_over(&r.trials_per_scene, &solvable.0)
            )
        })
        .collect();
    format!(
        "\nmean trials over the {n} of {} scenes with a known solution ({}): {}\n",
        solvable.0.len(),
        solvable.1.display(),
        means.join(", ")
    )
}

/// Deep must never be silently worse than the baseline it is meant to beat.
fn deep_warning(results: &[SeederResult]) -> Option<String> {
    let rate = |name: &str| {
        results
            .iter()
            .find(|r| r.name == name)
            .map(|r| r.success_rate)
    };
    let data = rate("rand_data")?;
    let worse: Vec<String> = ["deep", "deep_staged"]
        .into_iter()
        .filter_map(|n| rate(n).filter(|r| *r < data).map(|r| format!("{n} {r:.3}")))
        .collect();
    (!worse.is_empty()).then(|| {
        format!(
            "Deep seeds projected to feasible less often than Rand Data's ({} < {data:.3}): \
             the learned sampler is worse than replaying training solutions on these scenes; \
             `dgcs diagnose` shows which module breaks the chain",
            worse.join(", ")
        )
    })
}

fn stage(n: usize, what: &str, args: &Args) {
    if !args.json {
        eprintln!("[{n}/3] {what}");
    }
}

/// Runs the seeders on the evaluation scenes: Deep (plain and staged), Rand, Rand Data,
/// and with a library the reused modules.
fn evaluate(
    file: &Path,
    data_dir: &Path,
    model_dir: &Path,
    fine_tuned_dir: &Path,
    args: &Args,
) -> miette::Result<Vec<SeederResult>> {
    let inst = super::Instance::load(file)?;
    let scenes = (EVALUATION_START..EVALUATION_START + args.eval_scenes)
        .map(|n| inst.scene(n))
        .collect::<miette::Result<Vec<_>>>()?;
    let dataset = Dataset::load(data_dir, &inst.plan)?;
    // the zero-shot row chooses among modules of one signature by this data, as training
    // with the library does
    let reuse_plan = args
        .library
        .as_deref()
        .map(|lib| {
            super::library::ReusePlan::choose(
                (&inst.plan, Some(&inst.features)),
                lib,
                None,
                Some(&dataset),
                args.min_coverage,
                args.measure_reuse,
            )
        })
        .transpose()?;
    let training: Vec<Vec<f64>> = dataset.solutions.into_iter().map(|s| s.x).collect();
    let rand_data = RandDataSeeder::new(training)
        .ok_or_else(|| miette!("{}: the dataset holds no solutions", data_dir.display()))?;
    let deep = ModelSeeder::load(model_dir, &inst.plan, args.trials.max(1))
        .map_err(|e| miette!("{}: {e}", model_dir.display()))?;
    // the library's modules and the fine-tuned model also seed staged (below)
    let zero_model;
    let tuned_model;
    let staged_model = ModelSampler::load_for_plan(model_dir, &inst.plan)
        .map_err(|e| miette!("{}: {e}", model_dir.display()))?;
    let staged_seeds = |model| {
        StagedSeeds::new(
            model,
            &inst.features,
            Options::default(),
            StageBudget::default(),
        )
        .with_batch(args.trials)
    };
    let staged = staged_seeds(&staged_model);
    let mut seeders: Vec<(String, Box<dyn Seeder + '_>)> = vec![
        ("deep".into(), Box::new(deep)),
        ("deep_staged".into(), Box::new(staged)),
        ("rand".into(), Box::new(RandSeeder::new(&inst.features))),
        ("rand_data".into(), Box::new(rand_data)),
    ];
    // where the module choice left factors to Rand, the learned chain alone beside it
    if !staged_model.complete_model() {
        let all = ModelSampler::load_learned(model_dir, &inst.plan)
            .map_err(|e| miette!("{}: {e}", model_dir.display()))?;
        let all = ModelSeeder {
            seeds: crate::runtime::BatchedSeeds::new(all, args.trials.max(1)),
        };
        seeders.insert(2, ("deep_all_learned".into(), Box::new(all)));
    }
    if let (Some(lib), Some(reuse)) = (&args.library, reuse_plan) {
        if !args.json {
            reuse
                .print(&mut std::io::stderr())
                .map_err(|e| miette!("cannot print: {e}"))?;
        }
        if reuse.covered() == 0 {
            eprintln!(
                "warning: {} covers none of the factors: no zero-shot row, and the \
                 fine-tuned model was trained from scratch",
                lib.display()
            );
        } else {
            let fallback = Box::new(RandSeeder::new(&inst.features));
            let zero = ModelSeeder::from_library(
                &inst.plan,
                &reuse.reuse(),
                args.trials.max(1),
                Some(fallback),
            )
            .map_err(|e| miette!("{}: {e}", lib.display()))?;
            seeders.push(("deep_zero_shot".into(), Box::new(zero)));
            zero_model = ModelSampler::from_library(&inst.plan, &reuse.reuse())
                .map_err(|e| miette!("{}: {e}", lib.display()))?;
            let mut zero = staged_seeds(&zero_model);
            if !zero_model.complete_model() {
                zero = zero.with_base(Box::new(RandSeeder::new(&inst.features)));
            }
            seeders.push(("deep_staged_zero_shot".into(), Box::new(zero)));
        }
        let tuned = ModelSeeder::load(fine_tuned_dir, &inst.plan, args.trials.max(1))
            .map_err(|e| miette!("{}: {e}", fine_tuned_dir.display()))?;
        seeders.push(("deep_fine_tuned".into(), Box::new(tuned)));
        tuned_model = ModelSampler::load_for_plan(fine_tuned_dir, &inst.plan)
            .map_err(|e| miette!("{}: {e}", fine_tuned_dir.display()))?;
        seeders.push((
            "deep_staged_fine_tuned".into(),
            Box::new(staged_seeds(&tuned_model)),
        ));
    }
    if args.grasp_check {
        let check = RandSeeder::new(&inst.features);
        seeders = seeders
            .into_iter()
            .map(|(name, s)| {
                let checked = GraspChecked::new(s, check.clone());
                (name, Box::new(checked) as Box<dyn Seeder + '_>)
            })
            .collect();
    }
    let total = args.eval_scenes * seeders.len() as u64;
    let bar = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(total)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} scene runs, {msg} [{elapsed} < {eta}]")
            .expect("valid template"),
    );
    let results = compare_seeders(
        &inst.features,
        &scenes,
        &mut seeders,
        args.trials,
        Options::default(),
        |name, _| {
            bar.set_message(name.to_string());
            bar.inc(1);
        },
    );
    bar.finish_and_clear();
    results.into_diagnostic()
}

/// The trials histogram (paper Fig. 6) and the success rates, as PNG.
fn write_figures(
    results: &[SeederResult],
    out: &Path,
    cap: usize,
) -> Result<Vec<String>, PlotError> {
    let hist = out.join("trials_histogram.png");
    let bars = out.join("success_rate.png");
    let series: Vec<(&str, Vec<usize>)> = results
        .iter()
        .map(|r| (r.name.as_str(), r.trials_per_scene.clone()))
        .collect();
    trials_histogram(&series, cap, &hist)?;
    let rates: Vec<(&str, f64)> = results
        .iter()
        .map(|r| (r.name.as_str(), r.success_rate))
        .collect();
    success_bars(&rates, &bars)?;
    Ok(vec![hist.display().to_string(), bars.display().to_string()])
}
