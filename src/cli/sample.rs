use std::path::PathBuf;

use miette::miette;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::features::Tolerances;
use crate::project::Options;
use crate::runtime::ModelSeeder;

/// Arguments of `dgcs sample`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Model directory.
    #[arg(long)]
    pub model: PathBuf,
    /// Scene number.
    #[arg(long, default_value_t = 1_000_000)]
    pub scene: u64,
    /// Number of seeds.
    #[arg(short = 'n', default_value_t = 10)]
    pub n: usize,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
    /// Draw the scene with the samples.
    #[arg(long)]
    pub png: Option<PathBuf>,
    /// Random seed of the noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

pub fn run(args: Args) -> miette::Result<()> {
    if args.n == 0 {
        return Err(miette!("-n must be at least 1"));
    }
    let inst = super::Instance::load(&args.file)?;
    let scene = inst.scene(args.scene)?;
    // All n seeds come from one batched pass through the modules.
    let mut seeder =
        ModelSeeder::load(&args.model, &inst.plan, args.n).map_err(|e| miette!("{e}"))?;
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let report = crate::data::solve(
        &inst.features,
        &scene,
        &mut seeder,
        args.n,
        &mut rng,
        Options::default(),
        Tolerances::default(),
    )
    .map_err(|e| miette!("{e}"))?;
    let network_ms = seeder.seeds.network_s * 1e3;
    let solutions: Vec<Vec<f64>> = report
        .trials
        .iter()
        .filter_map(|t| t.solution.clone())
        .collect();
    if let Some(png) = &args.png {
        let problem = &inst.plan.problem;
        let robots = crate::data::load_robots(problem).map_err(|e| miette!("{e}"))?;
        crate::geometry::draw::draw_topdown(&scene, problem, &robots, &solutions, png)
            .map_err(|e| miette!("{e}"))?;
    }
    if args.json {
        let mut v = report.to_json(&inst.plan.problem);
        v["network_ms"] = serde_json::json!(network_ms);
        let text = serde_json::to_string_pretty(&v)
            .map_err(|e| miette!("cannot serialize the result: {e}"))?;
        println!("{text}");
        return Ok(());
    }
    let (median, p90) = report.projection_ms();
    println!(
        "{} scene {}: {} model seeds ({network_ms:.2} ms in the networks), {} feasible after \
         projection; first feasible trial: {}; projection median {median:.3} ms, p90 \
         {p90:.3} ms; mean seed error {:.3}",
        inst.plan.problem.name,
        args.scene,
        report.trials.len(),
        report.feasible(),
        report
            .first_feasible_trial()
            .map_or("none".to_string(), |t| t.to_string()),
        report.seed_error()
    );
    if let Some(png) = &args.png {
        println!(
            "drew {} feasible samples into {}",
            solutions.len(),
            png.display()
        );
    }
    Ok(())
}
