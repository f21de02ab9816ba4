use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use crate::data::CHOICE_START;
use crate::eval::module_test::choose_modules as choose_modules_by_test;
use crate::features::Features;
use crate::geometry::distribution::SceneDistribution;
use crate::learn::dataset::TrainSet;
use crate::learn::problem::{FeatureAnalytic, FeatureTargets};
use crate::learn::train::{train, TrainJob};
use crate::learn::{model_spec, TrainConfig, Variant};
use crate::runtime::ModelSampler;

/// Arguments of `dgcs train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Dataset directory.
    #[arg(long)]
    pub data: PathBuf,
    /// Output (model) directory.
    #[arg(long)]
    pub out: PathBuf,
    /// Training configuration (YAML).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// structured (one module per factor) or joint (one module for all variables).
    #[arg(long, value_enum, default_value_t = Variant::Structured)]
    pub variant: Variant,
    /// Train without the analytic term.
    #[arg(long)]
    pub no_analytic: bool,
    /// Override the config's number of generator steps per module.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Reuse the modules of this library for the factors it covers and train the rest.
    #[arg(long)]
    pub library: Option<PathBuf>,
    /// With --library: continue the reused modules for this many generator steps on the
    /// new data (0: use them as they are).
    #[arg(long, default_value_t = 0, requires = "library")]
    pub fine_tune: usize,
    /// With data: a library module whose training range covers less than this fraction of
    /// the problem's data is not reused; its factor is trained (0: reuse every match).
    #[arg(long, default_value_t = super::library::MIN_COVERAGE, value_parser = super::library::parse_min_coverage, requires = "library")]
    pub min_coverage: f64,
    /// Decide each matching library module by a short zero-shot evaluation on this many
    /// solved scenes of the data (10 seeds each): it serves where its seeds project more
    /// often than with Rand in its place, beyond the test's noise. Replaces the
    /// --min-coverage rule; 0: off.
    #[arg(long, default_value_t = 0, requires = "library")]
    pub measure_reuse: usize,
    /// After training, test each module in factor order against Rand in its place on this
    /// many held-out scenes (10 seeds each, numbers from 2,000,000 on) and leave to Rand
    /// those that Rand is ahead of; the choice is kept in the model and
    /// every seeder applies it (docs/learning.md, "The module choice"). 0: every module
    /// samples.
    #[arg(long, default_value_t = CHOICE_SCENES)]
    pub choose_modules: usize,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Held-out scenes of the module choice by default.
pub const CHOICE_SCENES: usize = 200;

/// Seeds per scene and arm of the module choice.
pub const CHOICE_SEEDS: usize = 10;

pub fn run(args: Args) -> miette::Result<()> {
    let variant = args.variant;
    let plan = crate::compile_file(&args.file).map_err(|e| crate::diagnostics::report(&e))?;
    let mut config = match &args.config {
        Some(p) => TrainConfig::load(p)?,
        None => TrainConfig::default(),
    };
    if let Some(s) = args.steps {
        config.steps = s;
        config
            .validate()
            .map_err(|e| miette::miette!("--steps: {e}"))?;
    }
    let data = crate::data::Dataset::load(&args.data, &plan)?;
    let features = Features::load(&plan.problem)?;
    let mut spec = model_spec(&plan).with_arm_inputs(config.arm_inputs);
    let reuse = match &args.library {
        None => Vec::new(),
        Some(lib) => {
            if variant != Variant::Structured {
                return Err(miette::miette!(
                    "--library reuses per-factor modules: it needs --variant structured"
                ));
            }
            let mut r = super::library::ReusePlan::choose(
                (&plan, Some(&features)),
                lib,
                Some(&config),
                Some(&data),
                args.min_coverage,
                args.measure_reuse,
            )?;
            if args.fine_tune > 0 {
                r.train_placed_anew();
            }
            r.print(&mut std::io::stderr())
                .map_err(|e| miette::miette!("cannot print: {e}"))?;
            let reuse = r.reuse();
            for (f, u) in spec.factors.iter_mut().zip(&reuse) {
                if let Some(u) = u {
                    *f = u.spec_for(&plan, f);
                }
            }
            reuse
        }
    };
    let solutions: Vec<(usize, Vec<f64>)> = data
        .solutions
        .iter()
        .map(|s| (s.scene, s.x.clone()))
        .collect();
    let set = TrainSet::new(
        &spec,
        data.scenes.len(),
        |s, view, x| {
            crate::geometry::image::render_sample(&data.scenes[s], view, x.unwrap_or_default())
        },
        &solutions,
        config.patch,
        &crate::learn::device(),
    )
    .map_err(|e| miette::miette!("{}: {e}", args.data.display()))?;
    let analytic = FeatureAnalytic {
        features: &features,
        scenes: &data.scenes,
    };
    let targets = FeatureTargets {
        features: &features,
    };
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // A second handler registration fails (e.g. in the demo); training still stops
        // at the end, just not on Ctrl-C.
        let _ = ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst));
    }
    let rand = crate::data::RandSeeder::new(&features);
    let job = |config: TrainConfig| TrainJob {
        spec: spec.clone(),
        variant,
        config,
        analytic: (!args.no_analytic).then_some(&analytic as &dyn crate::learn::train::Analytic),
        targets: Some(&targets),
        scenes: &data.scenes,
        plan_hash: plan.hash(),
        reuse: reuse.clone(),
        fine_tune: args.fine_tune,
        rand: Some(&rand),
        problem: Some(std::fs::canonicalize(&args.file).unwrap_or(args.file.clone())),
        data_dir: Some(std::fs::canonicalize(&args.data).unwrap_or(args.data.clone())),
        out: args.out.clone(),
        progress: !args.quiet,
        stop: stop.clone(),
    };
    // Chain fine-tuning reads its upstream as the run time will: phase 1 is trained and its
    // modules chosen first, so the factors left to Rand are drawn by Rand in the chain phase,
    // which is then chosen again (docs/learning.md, "Chain fine-tuning").
    let chosen_first = variant == Variant::Structured
        && config.chain_steps > 0
        && !args.no_analytic
        && args.choose_modules > 0
        && !crate::learn::checkpoint::Manifest::load(&args.out)?.is_some_and(|m| m.chain_began());
    if chosen_first {
        let phase1 = TrainConfig {
            chain_steps: 0,
            ..config.clone()
        };
        if !train_and_choose(&args, &plan, &features, &set, &job(phase1))? {
            return Ok(());
        }
    }
    train_and_choose(&args, &plan, &features, &set, &job(config))?;
    Ok(())
}

/// Trains, prints what it did and, once every module is trained, chooses the modules.
/// Returns whether it got that far (false: interrupted).
fn train_and_choose(
    args: &Args,
    plan: &crate::graph::Plan,
    features: &Features,
    set: &TrainSet,
    job: &TrainJob,
) -> miette::Result<bool> {
    let t = std::time::Instant::now();
    let summary = train(job, set)?;
    eprintln!(
        "trained {} module(s) of {} on {} ({} steps run{}, {:.1} s); model in {}",
        summary.manifest.spec.factors.len(),
        plan.problem.name,
        crate::learn::device_name(&crate::learn::device()),
        summary.steps_run,
        if summary.resumed { ", resumed" } else { "" },
        t.elapsed().as_secs_f64(),
        args.out.display()
    );
    for (name, choice) in &summary.manifest.critics {
        eprintln!("  {name:<14} {}", choice.describe());
    }
    if !summary.manifest.chain_rand.is_empty() {
        eprintln!(
            "  chain fine-tuning drew {} by Rand, as the module choice does",
            summary.manifest.chain_rand.join(", ")
        );
    }
    // an interrupted training resumes before its modules are chosen
    let stopped = job.stop.load(Ordering::SeqCst);
    if job.variant == Variant::Structured && summary.manifest.finished() && !stopped {
        choose_modules(args, plan, features, summary.manifest, &job.stop)?;
        return Ok(!job.stop.load(Ordering::SeqCst));
    }
    Ok(false)
}

/// The module choice after training (`--choose-modules`), written into the model's
/// manifest; a choice already made with the same test is kept.
fn choose_modules(
    args: &Args,
    plan: &crate::graph::Plan,
    features: &Features,
    mut manifest: crate::learn::checkpoint::Manifest,
    stop: &AtomicBool,
) -> miette::Result<()> {
    let n = args.choose_modules;
    let same_test = |c: &crate::learn::checkpoint::ModuleChoice| {
        c.rule == crate::learn::checkpoint::CHOICE_RULE
            && c.first_scene == CHOICE_START
            && c.scenes == n
            && c.seeds == CHOICE_SEEDS
    };
    match &manifest.choice {
        Some(c) if same_test(c) => {}
        _ if n == 0 => {
            if manifest.choice.take().is_some() {
                crate::learn::checkpoint::save_manifest(&args.out, &manifest)?;
            }
            return Ok(());
        }
        _ => {
            let t = std::time::Instant::now();
            eprintln!(
                "choosing modules: each against Rand in its place on {n} held-out scenes \
                 ({CHOICE_SEEDS} seeds each)"
            );
            let distribution = SceneDistribution::from_yaml_file(&plan.problem.scene)?;
            let scenes = (CHOICE_START..CHOICE_START + n as u64)
                .map(|k| {
                    let scene = distribution.generate(k)?;
                    features
                        .check_scene(&scene)
                        .map_err(|e| miette::miette!("{}: {e}", plan.problem.scene.display()))?;
                    Ok(scene)
                })
                .collect::<miette::Result<Vec<_>>>()?;
            let mut sampler = ModelSampler::load_learned(&args.out, plan)
                .map_err(|e| miette::miette!("{}: {e}", args.out.display()))?;
            let bar = super::eval::Bar::new("test runs of the module choice");
            if args.quiet {
                bar.0
                    .set_draw_target(indicatif::ProgressDrawTarget::hidden());
            }
            bar.start(manifest.spec.factors.len() as u64 + 1, 0);
            let before_run = || {
                bar.0.inc(1);
                match stop.load(Ordering::SeqCst) {
                    true => Err(crate::data::SeedError {
                        seeder: "module choice".into(),
                        message: "interrupted; the model is saved, and the same command \
                                  chooses its modules"
                            .into(),
                    }),
                    false => Ok(()),
                }
            };
            let choice = choose_modules_by_test(
                &mut sampler,
                features,
                &scenes,
                CHOICE_SEEDS,
                CHOICE_START,
                &before_run,
            )
            .map_err(|e| miette::miette!("the module choice: {e}"))?;
            bar.0.finish_and_clear();
            manifest.choice = Some(choice);
            crate::learn::checkpoint::save_manifest(&args.out, &manifest)?;
            eprintln!("module choice ({:.1} s):", t.elapsed().as_secs_f64());
        }
    }
    let choice = manifest.choice.as_ref().expect("set above");
    for line in choice.describe() {
        eprintln!("  {line}");
    }
    if !choice.rand_factors.is_empty() {
        eprintln!(
            "  Rand draws {} (`dgcs train --choose-modules 0` keeps every module)",
            choice.rand_factors.join(", ")
        );
    }
    Ok(())
}
