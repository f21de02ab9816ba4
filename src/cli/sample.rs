use std::path::PathBuf;

use miette::{miette, IntoDiagnostic};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::data::{GraspChecked, RandSeeder, Seeder};
use crate::features::Tolerances;
use crate::project::Options;

/// Arguments of `dgcs sample`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Model directory.
    #[arg(long, required_unless_present = "library")]
    pub model: Option<PathBuf>,
    /// Sample with library modules alone (no training), instead of --model.
    #[arg(long, conflicts_with = "model")]
    pub library: Option<PathBuf>,
    /// With --library: seed the factors it does not cover with this baseline (and say so);
    /// without, such a factor is an error.
    #[arg(long, value_enum, requires = "library")]
    pub fallback: Option<super::solve::Fallback>,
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
    /// Print the unprojected seeds and each constraint's violation instead of projecting.
    #[arg(long)]
    pub raw: bool,
    /// Write each module's image as the module reads it into DIR/<module>.png (its
    /// channels side by side, the others blank; objects its view places drawn at the first
    /// raw seed's poses).
    #[arg(long)]
    pub views: Option<PathBuf>,
    /// Draw a seed again (up to 16 times) when a grasp would put its hand into a fixed
    /// obstacle where it holds the object (not with --raw).
    #[arg(long, conflicts_with = "raw")]
    pub grasp_check: bool,
}

pub fn run(args: Args) -> miette::Result<()> {
    if args.n == 0 {
        return Err(miette!("-n must be at least 1"));
    }
    let inst = super::Instance::load(&args.file)?;
    let scene = inst.scene(args.scene)?;
    if args.raw || args.views.is_some() {
        let sampler = raw_sampler(&args, &inst)?;
        if let Some(dir) = &args.views {
            let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
            let first = sampler.sample(&sampler.embed(&scene)?, 1, &mut rng)?;
            write_views(&sampler, &scene, &first[0], dir)?;
        }
        if args.raw {
            return raw(&args, &inst, &sampler, &scene);
        }
    }
    // All n seeds come from one batched pass through the modules.
    let mut seeder = super::solve::load_model_seeder(
        args.model.as_deref(),
        args.library.as_deref(),
        args.fallback,
        &inst,
        args.n,
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let mut checked = None;
    let seeds: &mut dyn Seeder = if args.grasp_check {
        checked.insert(GraspChecked::new(
            &mut seeder,
            RandSeeder::new(&inst.features),
        ))
    } else {
        &mut seeder
    };
    let report = crate::data::solve(
        &inst.features,
        &scene,
        seeds,
        args.n,
        &mut rng,
        Options::default(),
        Tolerances::default(),
    )
    .into_diagnostic()?;
    let rejected = checked.as_ref().map(|c| (c.rejected, c.drawn));
    drop(checked);
    let network_ms = seeder.seeds.network_s * 1e3;
    let device = crate::learn::device_name(&crate::learn::device());
    let solutions: Vec<Vec<f64>> = report
        .trials
        .iter()
        .filter_map(|t| t.solution.clone())
        .collect();
    if let Some(png) = &args.png {
        let problem = &inst.plan.problem;
        let robots = crate::data::load_robots(problem)?;
        crate::picture::draw_topdown(&scene, problem, &robots, &solutions, png)?;
    }
    if args.json {
        let mut v = report.to_json(&inst.plan.problem);
        v["network_ms"] = serde_json::json!(network_ms);
        v["device"] = serde_json::json!(device);
        if let Some((rejected, drawn)) = rejected {
            v["grasp_check"] = serde_json::json!({"drawn": drawn, "rejected": rejected});
        }
        let text = serde_json::to_string_pretty(&v)
            .map_err(|e| miette!("cannot serialize the result: {e}"))?;
        println!("{text}");
        return Ok(());
    }
    let (median, p90) = report.projection_ms();
    println!(
        "{} scene {}: {} model seeds ({network_ms:.2} ms in the networks on {device}), {} \
         feasible after \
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
    if let Some((rejected, drawn)) = rejected {
        println!("grasp check: {rejected} of {drawn} drawn seeds rejected");
    }
    if let Some(png) = &args.png {
        println!(
            "drew {} feasible samples into {}",
            solutions.len(),
            png.display()
        );
    }
    Ok(())
}

/// `--raw`: the seeds as the networks give them, with each constraint's mean squared
/// violation over the seeds, so a module whose outputs leave the manifold shows by name.
fn raw(
    args: &Args,
    inst: &super::Instance,
    sampler: &crate::runtime::ModelSampler,
    scene: &crate::geometry::scene::Scene,
) -> miette::Result<()> {
    let plan = &inst.plan;
    let t = std::time::Instant::now();
    let emb = sampler.embed(scene)?;
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let seeds = sampler.sample(&emb, args.n, &mut rng)?;
    let network_ms = t.elapsed().as_secs_f64() * 1e3;
    let problem = &plan.problem;
    let all = inst.features.all();
    let per_seed = crate::runtime::report::squared_violations(&inst.features, &all, &seeds, scene);
    let n = seeds.len() as f64;
    let mean: Vec<f64> = (0..all.len())
        .map(|k| per_seed.iter().map(|r| r[k]).sum::<f64>() / n)
        .collect();
    let errors: Vec<f64> = per_seed.iter().map(|r| r.iter().sum()).collect();
    if args.json {
        let constraints: serde_json::Map<String, serde_json::Value> = all
            .iter()
            .zip(&mean)
            .map(|(&c, m)| (problem.constraints[c].name.clone(), serde_json::json!(m)))
            .collect();
        let v = serde_json::json!({
            "seeds": seeds
                .iter()
                .map(|x| crate::data::solve::named_values(problem, x))
                .collect::<Vec<_>>(),
            "seed_error": errors,
            "constraints": constraints,
            "network_ms": network_ms,
            "device": crate::learn::device_name(&crate::learn::device()),
        });
        let text = serde_json::to_string_pretty(&v)
            .map_err(|e| miette!("cannot serialize the result: {e}"))?;
        println!("{text}");
        return Ok(());
    }
    println!(
        "{} scene {}: {} raw model seeds ({network_ms:.2} ms on {}), mean seed error {:.4}",
        problem.name,
        args.scene,
        seeds.len(),
        crate::learn::device_name(&crate::learn::device()),
        errors.iter().sum::<f64>() / n
    );
    println!("{:<24} {:>14}", "constraint", "mean ‖φ‖²");
    for (&c, m) in all.iter().zip(&mean) {
        println!("{:<24} {:>14.5}", problem.constraints[c].name, m);
    }
    Ok(())
}

/// The model of `--model`, or of `--library` when it covers every factor.
fn raw_sampler(
    args: &Args,
    inst: &super::Instance,
) -> miette::Result<crate::runtime::ModelSampler> {
    let plan = &inst.plan;
    match (&args.model, &args.library) {
        (Some(dir), _) => crate::runtime::ModelSampler::load_learned(dir, plan)
            .map_err(|e| miette!("{}: {e}", dir.display())),
        (None, Some(lib)) => {
            let reuse = super::library::ReusePlan::load(plan, lib, None, None, 0.0)?;
            let missing = reuse.uncovered();
            if !missing.is_empty() {
                return Err(miette!(
                    "{}: --raw and --views need a module for every factor; none for {}",
                    lib.display(),
                    missing.join(", ")
                ));
            }
            crate::runtime::ModelSampler::from_library(plan, &reuse.reuse())
                .map_err(|e| miette!("{}: {e}", lib.display()))
        }
        (None, None) => Err(miette!("--model DIR or --library LIB is needed")),
    }
}

/// `--views`: one PNG per module that reads the image, as it reads it for the seed `x`.
fn write_views(
    sampler: &crate::runtime::ModelSampler,
    scene: &crate::geometry::scene::Scene,
    x: &[f64],
    dir: &std::path::Path,
) -> miette::Result<()> {
    use crate::geometry::image::{keep_channels, render_sample, render_view, write_image_png};
    std::fs::create_dir_all(dir).map_err(|e| miette!("cannot create {}: {e}", dir.display()))?;
    for f in &sampler.spec().factors {
        if f.channels.is_empty() {
            continue;
        }
        let mut image = if f.view.per_sample() {
            render_sample(scene, &f.view, x)
        } else {
            render_view(scene, &f.view)
        };
        keep_channels(&mut image, &f.channels);
        let path = dir.join(format!("{}.png", crate::files::safe_stem(&f.name)));
        write_image_png(&image, &path)?;
        eprintln!(
            "wrote {} (module {}: depth | start | goal | obstacles)",
            path.display(),
            f.name
        );
    }
    Ok(())
}
