//! The `dgcs` command line: one file per subcommand, each a thin layer over the library.

use std::path::PathBuf;

use std::path::Path;

use clap::{Parser, Subcommand};
use miette::miette;

use crate::features::Features;
use crate::geometry::distribution::SceneDistribution;
use crate::geometry::scene::Scene;
use crate::graph::Plan;
use crate::runtime::StageBudget;

mod ablation;
mod check_features;
mod compile;
mod data;
mod demo;
mod diagnose;
mod eval;
mod features;
mod library;
mod sample;
mod scene;
mod solve;
mod spheres;
mod train;

/// How hard a `deep_staged` seed tries per stage (`dgcs eval`, `dgcs solve --seeder staged`).
#[derive(Debug, Clone, clap::Args)]
pub struct StageArgs {
    /// Redraws of a `deep_staged` stage whose projection stays infeasible.
    #[arg(long, default_value_t = StageBudget::default().retries)]
    pub stage_retries: usize,
    /// Back-ups of a `deep_staged` seed to the earlier module whose outputs a failed stage's
    /// violated constraints read.
    #[arg(long, default_value_t = StageBudget::default().backups)]
    pub stage_backups: usize,
    /// Draws per `deep_staged` stage, ranked by their violation before the best
    /// `1 + --stage-retries` are projected.
    #[arg(long, default_value_t = StageBudget::default().candidates)]
    pub stage_candidates: usize,
}

impl StageArgs {
    pub fn budget(&self) -> StageBudget {
        StageBudget {
            retries: self.stage_retries,
            backups: self.stage_backups,
            candidates: self.stage_candidates,
        }
    }
}

/// Structured deep generative models for sampling on constraint manifolds.
#[derive(Debug, Parser)]
#[command(name = "dgcs", version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Compile a .cg file and print its factor graph (plan).
    Compile(compile::Args),
    /// Generate scene S of a problem's scene distribution; print it or draw its image.
    Scene(scene::Args),
    /// Compare Jacobians with finite differences and the f64 with the candle features.
    CheckFeatures(check_features::Args),
    /// Print each named constraint's violation for an assignment.
    Features(features::Args),
    /// Run Algorithm 1 on one scene with a baseline or model seeder.
    Solve(solve::Args),
    /// Generate a dataset of scenes and diverse solutions (resumable).
    Data(data::Args),
    /// Train the conditional WGAN sampler modules (resumable).
    Train(train::Args),
    /// Sample seeds from a trained model, project them, report the feasible ones.
    Sample(sample::Args),
    /// Where a trained model's sampling chain breaks: each module's constraint violation on
    /// data conditioning and on its upstream modules' samples.
    Diagnose(diagnose::Args),
    /// The main job: data, training and Deep vs Rand vs Rand Data on the built-in problem.
    Demo(demo::Args),
    /// The paper's benchmark: trials to solve per seeder over many problems and repetitions.
    Eval(eval::Args),
    /// The paper's Table 1: four model variants trained and measured against a reference set.
    Ablation(ablation::Args),
    /// Write a robot's collision sphere file from its URDF <collision> primitives.
    Spheres(spheres::Args),
    /// A library of trained modules that other problems reuse: add a model, list modules.
    Library(library::Args),
}

/// Runs one parsed command line.
pub fn run(cli: Cli) -> miette::Result<()> {
    match cli.command {
        Command::Compile(a) => compile::run(a),
        Command::Scene(a) => scene::run(a),
        Command::CheckFeatures(a) => check_features::run(a),
        Command::Features(a) => features::run(a),
        Command::Solve(a) => solve::run(a),
        Command::Data(a) => data::run(a),
        Command::Train(a) => train::run(a),
        Command::Sample(a) => sample::run(a),
        Command::Diagnose(a) => diagnose::run(a),
        Command::Demo(a) => demo::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Ablation(a) => ablation::run(a),
        Command::Spheres(a) => spheres::run(a),
        Command::Library(a) => library::run(a),
    }
}

/// Ctrl-C for long resumable runs: the first sets `stop` (the run ends after the units in
/// flight); a second one, or any while `hard` is set (e.g. during training, which resumes
/// from its checkpoints), exits at once with status 130.
pub(crate) struct CtrlC {
    pub stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    pub hard: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl CtrlC {
    pub fn install() -> CtrlC {
        use std::sync::atomic::{AtomicBool, Ordering};
        use std::sync::Arc;
        let stop = Arc::new(AtomicBool::new(false));
        let hard = Arc::new(AtomicBool::new(false));
        let (s, h) = (stop.clone(), hard.clone());
        // only one handler per process; a second installation (none in the CLI) is ignored
        let _ = ctrlc::set_handler(move || {
            if h.load(Ordering::SeqCst) || s.swap(true, Ordering::SeqCst) {
                eprintln!("\ninterrupted; rerun the same command to continue");
                std::process::exit(130);
            }
            eprintln!("\nstopping after the work in flight (Ctrl-C again to quit now)");
        });
        CtrlC { stop, hard }
    }
}

/// An error and its causes on one line, `outer: cause: …`, for a warning after which the
/// command goes on (errors that end it are printed by miette, a cause a line).
pub(crate) fn one_line(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        text.push_str(": ");
        text.push_str(&c.to_string());
        cause = c.source();
    }
    text
}

/// The built-in default problem, shipped with the crate.
pub fn default_problem() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("problems/pick_place.cg")
}

/// A compiled problem with its features and scene distribution: what every command that
/// evaluates or solves needs.
pub(crate) struct Instance {
    pub plan: Plan,
    pub features: Features,
    pub distribution: SceneDistribution,
}

impl Instance {
    /// Compiles `file`, builds its features and reads its scene distribution.
    pub fn load(file: &Path) -> miette::Result<Instance> {
        let plan = crate::compile_file(file).map_err(|e| crate::diagnostics::report(&e))?;
        let features =
            Features::load(&plan.problem).map_err(|e| miette!("{}: {e}", file.display()))?;
        let distribution = SceneDistribution::from_yaml_file(&plan.problem.scene)?;
        Ok(Instance {
            plan,
            features,
            distribution,
        })
    }

    /// Scene `number` of the distribution, checked against what the features read.
    pub fn scene(&self, number: u64) -> miette::Result<Scene> {
        let scene = self.distribution.generate(number)?;
        self.features
            .check_scene(&scene)
            .map_err(|e| miette!("{}: {e}", self.plan.problem.scene.display()))?;
        Ok(scene)
    }
}
