use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressStyle};
use miette::{miette, IntoDiagnostic};

use crate::data::{Dataset, RandSeeder, EVALUATION_START};
use crate::eval::benchmark::{self, format_table, Inputs, Results, SeederKind, Spec};
use crate::eval::plots::{cumulative_solved, mean_trials_histogram, PlotError};
use crate::eval::units::{library_fingerprint, model_fingerprint, solutions_fingerprint};
use crate::runtime::ModelSampler;

/// Arguments of `dgcs eval`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Trained model directory (needed by the deep seeder).
    #[arg(long, conflicts_with = "library")]
    pub model: Option<PathBuf>,
    /// Library modules alone (zero-shot, docs/reuse.md) instead of --model: the deep
    /// seeders run the modules the library has for this problem.
    #[arg(long)]
    pub library: Option<PathBuf>,
    /// With --library: seed the factors it does not cover by Rand (else they are an error).
    #[arg(long, value_enum, requires = "library")]
    pub fallback: Option<super::solve::Fallback>,
    /// With --library and --data: a module whose training range covers less than this
    /// fraction of the data is not reused (docs/reuse.md).
    #[arg(long, default_value_t = super::library::MIN_COVERAGE, value_parser = super::library::parse_min_coverage, requires = "library")]
    pub min_coverage: f64,
    /// Decide each matching library module by a short zero-shot evaluation on this many
    /// solved scenes of the data (10 seeds each): it serves where its seeds project more
    /// often than with Rand in its place, beyond the test's noise. Replaces the
    /// --min-coverage rule; 0: off.
    #[arg(long, default_value_t = 0, requires = "library")]
    pub measure_reuse: usize,
    /// Comma-separated factors (a module such as `tr|tl`, or the variable it samples) that
    /// the deep seeders draw by Rand instead of the model: one module against Rand in its
    /// place, e.g. `--rand-factors tl` (docs/learning.md).
    #[arg(long, value_delimiter = ',')]
    pub rand_factors: Vec<String>,
    /// With --model: every learned module samples, whatever the model's module choice left
    /// to Rand (`dgcs train --choose-modules`).
    #[arg(long)]
    pub all_modules: bool,
    /// First evaluation problem (scene number, 1,000,000 or above).
    #[arg(long, default_value_t = EVALUATION_START)]
    pub first: u64,
    /// Evaluation problems (scenes first .. first+N-1).
    #[arg(long, default_value_t = 200)]
    pub scenes: u64,
    /// Repetitions with independent seeds.
    #[arg(long, default_value_t = 10)]
    pub repeats: usize,
    /// Seeds per problem and repetition (also the cap of trials to solve).
    #[arg(long, default_value_t = 10)]
    pub trials: usize,
    /// Comma-separated seeders: deep, deep_staged, deep_other_image, rand, rand_data.
    #[arg(
        long,
        value_enum,
        value_delimiter = ',',
        default_value = "deep,rand,rand_data"
    )]
    pub seeders: Vec<SeederKind>,
    #[command(flatten)]
    pub stage: super::StageArgs,
    /// Training dataset (needed by the rand_data seeder).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Reference solutions of the evaluation problems (`dgcs data FILE --first 1000000
    /// --scenes N`): the results are also summarized over the problems it solved, as in the
    /// paper, whose evaluation problems are solved instances (`solvable` in results.json).
    #[arg(long)]
    pub solvable: Option<PathBuf>,
    /// Output directory: journal, results.json, figures (resumable).
    #[arg(long)]
    pub out: PathBuf,
    /// Print results.json instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Every seeder's seeds keep each hand clear of the fixed obstacles where it holds its
    /// object; a seed that fails is drawn again (up to 16 draws). Off: the paper's protocol.
    #[arg(long)]
    pub grasp_check: bool,
}

pub fn run(args: Args) -> miette::Result<()> {
    let seeders = SeederKind::distinct(&args.seeders).map_err(|e| miette!("--seeders: {e}"))?;
    if args.first < EVALUATION_START {
        return Err(miette!(
            "--first {}: evaluation problems are numbered from {EVALUATION_START} (training scenes lie below)",
            args.first
        ));
    }
    let needs = |k| seeders.contains(&k);
    let needs_model = seeders.iter().any(|k| k.needs_model());
    if needs_model && args.model.is_none() && args.library.is_none() {
        return Err(miette!(
            "a deep seeder needs a trained model: pass --model DIR or --library LIB (or leave deep, deep_staged and deep_other_image out of --seeders)"
        ));
    }
    if needs(SeederKind::RandData) && args.data.is_none() {
        return Err(miette!(
            "the rand_data seeder needs the training dataset: pass --data DIR (or leave rand_data out of --seeders)"
        ));
    }
    let inst = super::Instance::load(&args.file)?;
    let plan = &inst.plan;
    let end = args
        .first
        .checked_add(args.scenes)
        .ok_or_else(|| miette!("--first + --scenes overflows"))?;
    let scenes = (args.first..end)
        .map(|n| inst.scene(n))
        .collect::<miette::Result<Vec<_>>>()?;
    let dataset = match &args.data {
        Some(dir) if needs(SeederKind::RandData) || args.library.is_some() => {
            Some(Dataset::load(dir, plan).map_err(|e| miette!("--data: {e}"))?)
        }
        _ => None,
    };
    let sampler = match (&args.model, &args.library, needs_model) {
        (Some(dir), _, true) => {
            let sampler = match args.all_modules {
                true => ModelSampler::load_learned(dir, plan),
                false => ModelSampler::load_for_plan(dir, plan),
            }
            .map_err(|e| miette!("--model {}: {e}", dir.display()))?;
            let fp = model_fingerprint(dir).map_err(|e| miette!("--model: {e}"))?;
            Some((sampler, fp))
        }
        (None, Some(lib), true) => Some(library_sampler(&args, lib, &inst, dataset.as_ref())?),
        _ => None,
    };
    // factors left to Rand (the model's choice, --rand-factors): the units are another
    // seeder's, so the fingerprint says so
    let sampler = match sampler {
        Some((mut s, fp)) => {
            s.drop_modules(&args.rand_factors)
                .map_err(|e| miette!("--rand-factors: {e}"))?;
            let dropped = s.dropped_factors();
            match dropped.is_empty() {
                true => Some((s, fp)),
                false => {
                    eprintln!(
                        "{} drawn by Rand (the model's module choice and --rand-factors), \
                         the other factors by the model",
                        dropped.join(", ")
                    );
                    Some((s, format!("{fp} rand {}", dropped.join(","))))
                }
            }
        }
        None => None,
    };
    let data: Option<Vec<Vec<f64>>> =
        dataset.map(|d| d.solutions.into_iter().map(|s| s.x).collect());
    let training = match (data, needs(SeederKind::RandData)) {
        (Some(solutions), true) => {
            let dir = args.data.as_ref().expect("loaded above");
            if solutions.is_empty() {
                return Err(miette!(
                    "--data {}: the dataset holds no solutions",
                    dir.display()
                ));
            }
            let fp = solutions_fingerprint(&solutions);
            Some((solutions, fp))
        }
        _ => None,
    };
    let solvable = args
        .solvable
        .as_ref()
        .map(|dir| known_solvable(dir, plan))
        .transpose()?;
    let inputs = Inputs {
        problem: plan.problem.name.clone(),
        plan_hash: plan.hash(),
        features: &inst.features,
        scenes: &scenes,
        rand: RandSeeder::new(&inst.features),
        model: sampler.as_ref().map(|(s, fp)| (s, fp.clone())),
        training,
        solvable,
    };
    let spec = Spec {
        first: args.first,
        scenes: args.scenes,
        repeats: args.repeats,
        trials: args.trials,
        seeders,
        stage: args.stage.budget(),
        grasp_check: args.grasp_check,
    };
    let ctrl_c = super::CtrlC::install();
    let bar = Bar::new("(seeder, problem, repetition) units");
    let outcome = benchmark::run(&inputs, &spec, &args.out, &bar, &ctrl_c.stop)?;
    bar.0.finish_and_clear();
    eprintln!(
        "{}: {} units done earlier, {} run now{}",
        args.out.display(),
        outcome.resumed,
        outcome.ran,
        if outcome.interrupted {
            "; interrupted: rerun the same command to continue"
        } else {
            ""
        }
    );
    let Some(results) = outcome.results else {
        return Err(miette!(
            "interrupted before every unit was done; no results written"
        ));
    };
    let figures = write_figures(&results, &args.out);
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&results).into_diagnostic()?
        );
    } else {
        println!("{}", format_table(&results));
        println!(
            "results: {}",
            args.out.join(benchmark::RESULTS_FILE).display()
        );
    }
    match figures {
        Ok(paths) => eprintln!("figures: {}", paths.join(", ")),
        Err(e) => eprintln!("figures not written: {}", super::one_line(&e)),
    }
    Ok(())
}

/// The zero-shot model of `--library` and its fingerprint: the library's modules for the
/// problem (chosen by `data` where given), the uncovered factors Rand's with `--fallback
/// rand` and an error naming them without it.
fn library_sampler(
    args: &Args,
    lib: &std::path::Path,
    inst: &super::Instance,
    data: Option<&Dataset>,
) -> miette::Result<(ModelSampler, String)> {
    let reuse = super::library::ReusePlan::choose(
        (&inst.plan, Some(&inst.features)),
        lib,
        None,
        data,
        args.min_coverage,
        args.measure_reuse,
    )?;
    if !args.json {
        reuse
            .print(&mut std::io::stderr())
            .map_err(|e| miette!("cannot print: {e}"))?;
    }
    // the Rand seeder itself comes from the benchmark; this checks and says what it seeds
    super::solve::library_fallback(&reuse, args.fallback, inst, lib)?;
    let reuse = reuse.reuse();
    let sampler = ModelSampler::from_library(&inst.plan, &reuse)
        .map_err(|e| miette!("{}: {e}", lib.display()))?;
    let fp = library_fingerprint(&reuse).map_err(|e| miette!("--library: {e}"))?;
    Ok((sampler, format!("library {fp}")))
}

/// An indicatif bar over work units: done of all, rate and ETA.
pub(crate) struct Bar(pub ProgressBar);

impl Bar {
    pub fn new(what: &str) -> Bar {
        let bar = ProgressBar::new(0);
        bar.set_style(
            ProgressStyle::with_template(&format!(
                "{{bar:40}} {{pos}}/{{len}} {what}  {{per_sec}}  elapsed {{elapsed_precise}}  eta {{eta_precise}}"
            ))
            .expect("valid template"),
        );
        Bar(bar)
    }

    pub fn start(&self, total: u64, done: u64) {
        self.0.set_length(total);
        self.0.set_position(done);
        self.0.reset_eta();
    }
}

impl benchmark::UnitProgress for Bar {
    fn start(&self, total: u64, done: u64) {
        Bar::start(self, total, done);
    }
    fn unit_done(&self, _unit: &benchmark::Unit) {
        self.0.inc(1);
    }
}

/// Fig. 6 (histogram of mean trials) and Fig. 7 (problems solved within k trials).
fn write_figures(results: &Results, out: &std::path::Path) -> Result<Vec<String>, PlotError> {
    let hist = out.join("trials_histogram.png");
    let cumulative = out.join("cumulative_solved.png");
    let series: Vec<(&str, Vec<usize>)> = results
        .seeders
        .iter()
        .map(|(n, r)| (n.as_str(), r.histogram.clone()))
        .collect();
    mean_trials_histogram(&series, &hist)?;
    let series: Vec<(&str, Vec<f64>)> = results
        .seeders
        .iter()
        .map(|(n, r)| (n.as_str(), r.cumulative_solved.clone()))
        .collect();
    cumulative_solved(&series, results.scenes as usize, &cumulative)?;
    Ok(vec![
        hist.display().to_string(),
        cumulative.display().to_string(),
    ])
}

/// The scene numbers the dataset in `dir` holds a solution for, and how to name it.
pub fn known_solvable(
    dir: &std::path::Path,
    plan: &crate::graph::Plan,
) -> miette::Result<(std::collections::BTreeSet<u64>, String)> {
    let data = Dataset::load(dir, plan).map_err(|e| miette!("--solvable: {e}"))?;
    let known = data
        .solutions
        .iter()
        .map(|s| data.scenes[s.scene].number)
        .collect();
    Ok((known, dir.display().to_string()))
}
