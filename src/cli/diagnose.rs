use std::path::PathBuf;

use indicatif::{ProgressBar, ProgressStyle};
use miette::{miette, IntoDiagnostic};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::runtime::report::{chain_report, format_report};
use crate::runtime::ModelSampler;

/// Arguments of `dgcs diagnose`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Model directory.
    #[arg(long)]
    pub model: PathBuf,
    /// Dataset whose solutions give the data conditioning: best a reference set on
    /// evaluation scenes (`dgcs data FILE --first 1000000 --scenes 20 --out REF`).
    #[arg(long)]
    pub data: PathBuf,
    /// Solutions used (the first N of the dataset).
    #[arg(long, default_value_t = 20)]
    pub solutions: usize,
    /// Samples drawn per solution.
    #[arg(long, default_value_t = 32)]
    pub samples: usize,
    /// Seeds projected per solution for each number of modules given the solution's values
    /// (0 skips this part of the report).
    #[arg(long, default_value_t = 8)]
    pub projected: usize,
    /// Random seed of the noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Each module's constraint violation on data conditioning and in the chain.
pub fn run(args: Args) -> miette::Result<()> {
    if args.solutions == 0 || args.samples == 0 {
        return Err(miette!("--solutions and --samples must be at least 1"));
    }
    let inst = super::Instance::load(&args.file)?;
    let sampler = ModelSampler::load_learned(&args.model, &inst.plan)?;
    let data = crate::data::Dataset::load(&args.data, &inst.plan)?;
    let pairs: Vec<_> = data
        .solutions
        .iter()
        .take(args.solutions)
        .map(|s| (data.scenes[s.scene].clone(), s.x.clone()))
        .collect();
    if pairs.is_empty() {
        return Err(miette!(
            "{}: the dataset holds no solutions",
            args.data.display()
        ));
    }
    for (scene, _) in &pairs {
        inst.features
            .check_scene(scene)
            .map_err(|e| miette!("{}: {e}", args.data.display()))?;
    }
    let bar = if args.json {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(pairs.len() as u64)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} solutions [{elapsed} < {eta}]")
            .expect("valid template"),
    );
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let report = chain_report(
        &sampler,
        &inst.features,
        &pairs,
        args.samples,
        args.projected,
        &mut rng,
        || bar.inc(1),
    )
    .map_err(|e| miette!("{}: {e}", args.model.display()))?;
    bar.finish_and_clear();
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).into_diagnostic()?
        );
    } else {
        print!("{}", format_report(&report));
    }
    Ok(())
}
