use std::path::PathBuf;

use miette::{miette, IntoDiagnostic};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::data::{self, Dataset, GraspChecked, RandDataSeeder, RandSeeder, Seeder};
use crate::features::Tolerances;
use crate::project::{Method, Options};
use crate::runtime::{ModelSampler, StagedSeeds};

use super::Instance;

/// Arguments of `dgcs solve`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Scene number.
    #[arg(long, default_value_t = 1_000_000)]
    pub scene: u64,
    /// Seeder.
    #[arg(long, value_enum, default_value_t = SeederArg::Rand)]
    pub seeder: SeederArg,
    /// Dataset directory (for --seeder data).
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Model directory (for --seeder model).
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Library of trained modules (for --seeder model or staged without --model: no
    /// training).
    #[arg(long, conflicts_with = "model")]
    pub library: Option<PathBuf>,
    /// With --library: seed the factors it does not cover with this baseline.
    #[arg(long, value_enum, requires = "library")]
    pub fallback: Option<Fallback>,
    /// Number of seeds to project.
    #[arg(long, default_value_t = 10)]
    pub trials: usize,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Random seed of the seeder.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Projection method: lm (Levenberg–Marquardt), al (augmented Lagrangian) or sqp
    /// (clarabel).
    #[arg(long, value_enum, default_value_t = Method::LevenbergMarquardt)]
    pub method: Method,
    /// Most projection iterations per seed.
    #[arg(long, default_value_t = Options::default().max_iterations)]
    pub max_iterations: usize,
    #[command(flatten)]
    pub stage: super::StageArgs,
    /// Draw a seed again (up to 16 times) when a grasp would put its hand into a fixed
    /// obstacle where it holds the object.
    #[arg(long)]
    pub grasp_check: bool,
}

/// The seeders `dgcs solve` can run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SeederArg {
    /// Rand: each variable uniform around its reference.
    Rand,
    /// Rand Data: a solution of another scene from `--data`.
    Data,
    /// The learned model from `--model`.
    Model,
    /// The learned model from `--model` (or `--library`), each module's draw projected onto
    /// the constraints attached so far before the next module reads it (the `deep_staged`
    /// of `dgcs eval`).
    Staged,
}

/// The seeder named on the command line.
fn seeder(args: &Args, inst: &Instance) -> miette::Result<Box<dyn Seeder>> {
    match args.seeder {
        SeederArg::Rand => Ok(Box::new(RandSeeder::new(&inst.features))),
        SeederArg::Data => {
            let dir = args.data.as_ref().ok_or_else(|| {
                miette!("--seeder data needs --data DIR (a dataset made by `dgcs data`)")
            })?;
            let dataset = Dataset::load(dir, &inst.plan)?;
            let solutions = dataset
                .solutions
                .into_iter()
                .filter(|s| dataset.scenes[s.scene].number != args.scene)
                .map(|s| s.x)
                .collect();
            RandDataSeeder::new(solutions)
                .map(|s| Box::new(s) as Box<dyn Seeder>)
                .ok_or_else(|| {
                    miette!(
                        "{}: the dataset holds no solutions of other scenes",
                        dir.display()
                    )
                })
        }
        SeederArg::Model => model_seeder(args, inst),
        // staged seeds borrow their model and the features, so `run` builds them
        SeederArg::Staged => Err(miette!("--seeder staged is built by `dgcs solve` itself")),
    }
}

/// Baselines that can seed the factors a library does not cover.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Fallback {
    /// The graph-derived Rand seeder.
    Rand,
}

/// The seeder of the factors `reuse` leaves uncovered: Rand with `--fallback rand` (and
/// stderr says which factors), none when it covers them all, else an error naming them.
pub(crate) fn library_fallback(
    reuse: &super::library::ReusePlan,
    fallback: Option<Fallback>,
    inst: &Instance,
    lib: &std::path::Path,
) -> miette::Result<Option<Box<dyn Seeder>>> {
    let missing = reuse.uncovered();
    match (missing.is_empty(), fallback) {
        (true, _) => Ok(None),
        (false, Some(Fallback::Rand)) => {
            eprintln!(
                "no library module for {}: seeded by Rand (--fallback rand)",
                missing.join(", ")
            );
            Ok(Some(Box::new(RandSeeder::new(&inst.features))))
        }
        (false, None) => Err(miette!(
            "{}: no module for factor(s) {}: train them (`dgcs train --library`) or seed them \
             with `--fallback rand`",
            lib.display(),
            missing.join(", ")
        )),
    }
}

/// The learned seeder: a trained model (`--model DIR`) or library modules alone
/// (`--library LIB`, with `--fallback rand` for the factors it lacks).
pub(crate) fn load_model_seeder(
    model: Option<&std::path::Path>,
    library: Option<&std::path::Path>,
    fallback: Option<Fallback>,
    inst: &Instance,
    batch: usize,
) -> miette::Result<crate::runtime::ModelSeeder> {
    if let Some(lib) = library {
        let reuse = super::library::ReusePlan::load(&inst.plan, lib, None, None, 0.0)?;
        let base = library_fallback(&reuse, fallback, inst, lib)?;
        return crate::runtime::ModelSeeder::from_library(&inst.plan, &reuse.reuse(), batch, base)
            .map_err(|e| miette!("{}: {e}", lib.display()));
    }
    let dir = model.ok_or_else(|| {
        miette!("--seeder model needs --model DIR (a model made by `dgcs train`) or --library LIB")
    })?;
    let seeder = crate::runtime::ModelSeeder::load(dir, &inst.plan, batch)
        .map_err(|e| miette!("{}: {e}", dir.display()))?;
    say_rand_factors(&seeder.rand_factors());
    Ok(seeder)
}

/// Names on stderr the factors a model's module choice leaves to Rand.
fn say_rand_factors(factors: &[String]) {
    if !factors.is_empty() {
        eprintln!(
            "the model's module choice leaves {} to Rand (docs/learning.md, \"The module choice\")",
            factors.join(", ")
        );
    }
}

/// The model staged seeds walk: a trained model (`--model DIR`) or library modules alone
/// (`--library LIB`), with the seeder of the factors the library lacks (`--fallback rand`).
fn staged_sampler(
    args: &Args,
    inst: &Instance,
) -> miette::Result<(ModelSampler, Option<Box<dyn Seeder>>)> {
    if let Some(lib) = &args.library {
        let reuse = super::library::ReusePlan::load(&inst.plan, lib, None, None, 0.0)?;
        let base = library_fallback(&reuse, args.fallback, inst, lib)?;
        let sampler = ModelSampler::from_library(&inst.plan, &reuse.reuse())
            .map_err(|e| miette!("{}: {e}", lib.display()))?;
        return Ok((sampler, base));
    }
    let dir = args.model.as_ref().ok_or_else(|| {
        miette!("--seeder staged needs --model DIR (a model made by `dgcs train`) or --library LIB")
    })?;
    let sampler = ModelSampler::load_for_plan(dir, &inst.plan)
        .map_err(|e| miette!("--model {}: {e}", dir.display()))?;
    say_rand_factors(&sampler.dropped_factors());
    Ok((sampler, None))
}

fn model_seeder(args: &Args, inst: &Instance) -> miette::Result<Box<dyn Seeder>> {
    let seeder = load_model_seeder(
        args.model.as_deref(),
        args.library.as_deref(),
        args.fallback,
        inst,
        args.trials,
    )?;
    Ok(Box::new(seeder))
}

pub fn run(args: Args) -> miette::Result<()> {
    let method = args.method;
    let inst = Instance::load(&args.file)?;
    let scene = inst.scene(args.scene)?;
    let options = Options {
        method,
        max_iterations: args.max_iterations,
        ..Options::default()
    };
    let staged_model;
    let mut staged: Option<StagedSeeds> = None;
    let mut boxed;
    let seeder: &mut dyn Seeder = if args.seeder == SeederArg::Staged {
        let base;
        (staged_model, base) = staged_sampler(&args, &inst)?;
        let seeds = StagedSeeds::new(&staged_model, &inst.features, options, args.stage.budget())
            .with_batch(args.trials);
        staged.insert(match base {
            Some(b) => seeds.with_base(b),
            None => seeds,
        })
    } else {
        boxed = seeder(&args, &inst)?;
        boxed.as_mut()
    };
    let mut checked = None;
    let seeder: &mut dyn Seeder = if args.grasp_check {
        checked.insert(GraspChecked::new(seeder, RandSeeder::new(&inst.features)))
    } else {
        seeder
    };
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let report = data::solve(
        &inst.features,
        &scene,
        seeder,
        args.trials,
        &mut rng,
        options,
        Tolerances::default(),
    )
    .into_diagnostic()?;
    let rejected = checked.as_ref().map(|c| (c.rejected, c.drawn));
    drop(checked);
    if args.json {
        let text = serde_json::to_string_pretty(&report.to_json(&inst.plan.problem))
            .map_err(|e| miette!("cannot serialize the result: {e}"))?;
        println!("{text}");
        return Ok(());
    }
    let problem = &inst.plan.problem;
    println!(
        "{} scene {}: {} seeder, {} trials",
        problem.name,
        args.scene,
        clap::ValueEnum::to_possible_value(&args.seeder)
            .map_or_else(String::new, |v| v.get_name().to_string()),
        args.trials
    );
    for (i, t) in report.trials.iter().enumerate() {
        let what = if t.solution.is_some() {
            "feasible".to_string()
        } else {
            let worst: Vec<String> = t
                .violations
                .iter()
                .take(3)
                .map(|v| format!("{} by {:.3}", v.constraint, v.amount))
                .collect();
            format!("infeasible: {}", worst.join(", "))
        };
        println!(
            "  trial {:>3}: seed error {:>9.3}, {:>3} iterations, {:>7.3} ms ({:.3} ms with seeding), {what}",
            i + 1,
            t.seed_error,
            t.iterations,
            t.projection_ms,
            t.trial_ms
        );
    }
    let (median, p90) = report.projection_ms();
    println!(
        "{} of {} feasible; first feasible trial: {}; projection median {median:.3} ms, p90 {p90:.3} ms; mean seed error {:.3}",
        report.feasible(),
        report.trials.len(),
        report
            .first_feasible_trial()
            .map_or("none".to_string(), |t| t.to_string()),
        report.seed_error()
    );
    if let Some(s) = &staged {
        println!("staged seeds: {}", s.summary());
    }
    if let Some((rejected, drawn)) = rejected {
        println!("grasp check: {rejected} of {drawn} drawn seeds rejected");
    }
    Ok(())
}
