use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use indicatif::{ProgressBar, ProgressStyle};
use miette::IntoDiagnostic;

use crate::data::{generate, GenerateOptions, Progress, Record};

/// Arguments of `dgcs data`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Number of scenes.
    #[arg(long)]
    pub scenes: u64,
    /// Output directory.
    #[arg(long)]
    pub out: PathBuf,
    /// First scene number.
    #[arg(long, default_value_t = 0)]
    pub first: u64,
    /// Up to K diverse solutions per scene.
    #[arg(long, default_value_t = 1)]
    pub per_scene: usize,
    /// Reference set: many solutions per scene from exhaustive random restarts.
    #[arg(long)]
    pub reference: bool,
    /// Seeds tried per scene at most (default 20 per wanted solution, 50 for --reference).
    #[arg(long)]
    pub max_attempts: Option<usize>,
    /// Times a sequential stage redraws its own variables before it backs up or the
    /// attempt restarts (default 3).
    #[arg(long)]
    pub stage_retries: Option<usize>,
    /// Back-ups per sequential attempt at most: a stage still infeasible after its redraws
    /// goes back to the nearest earlier stage its violated constraints read (0: restart).
    #[arg(long, default_value_t = crate::data::DEFAULT_STAGE_BACKUPS)]
    pub stage_backups: usize,
    /// Print the summary as JSON on stdout (with `failures`: where attempts stopped, per stage)
    #[arg(long)]
    pub json: bool,
}

/// An indicatif bar: scenes done of all, rate and ETA.
struct Bar(ProgressBar);

impl Progress for Bar {
    fn start(&self, total: u64, done: u64) {
        self.0.set_length(total);
        self.0.set_position(done);
        self.0.reset_eta();
    }
    fn scene_done(&self, _record: &Record) {
        self.0.inc(1);
    }
}

pub fn run(args: Args) -> miette::Result<()> {
    let inst = super::Instance::load(&args.file)?;
    // a scene the problem cannot use (say, a footprint wider than its region) is an error
    // before any solving, not a run that solves nothing
    inst.scene(args.first)?;
    let mut opts = GenerateOptions::new(args.per_scene, args.reference);
    if let Some(m) = args.max_attempts {
        opts.max_attempts = m;
    }
    if let Some(r) = args.stage_retries {
        opts.stage_retries = r;
    }
    opts.stage_backups = args.stage_backups;
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    // a second handler cannot be installed in one process; then Ctrl-C just kills the run,
    // which the format survives as well
    let _ = ctrlc::set_handler(move || flag.store(true, Ordering::Relaxed));
    let bar = ProgressBar::new(args.scenes);
    bar.set_style(
        ProgressStyle::with_template(
            "{bar:40} {pos}/{len} scenes  {per_sec}  elapsed {elapsed_precise}  eta {eta_precise}",
        )
        .expect("valid template"),
    );
    let summary = generate(
        &inst.plan,
        &inst.distribution,
        &args.out,
        args.first..args.first.saturating_add(args.scenes),
        &opts,
        &Bar(bar.clone()),
        &stop,
    )?;
    bar.finish_and_clear();
    eprintln!(
        "{}: {} scenes done earlier, {} generated now ({} solutions, {} scenes unsolved, {} attempts, {} back-ups) in {:.1} s{}",
        args.out.display(),
        summary.resumed,
        summary.generated,
        summary.solutions,
        summary.unsolved,
        summary.attempts,
        summary.backups,
        summary.seconds,
        if summary.interrupted {
            "; interrupted: rerun the same command to continue"
        } else {
            ""
        }
    );
    let wanted = summary.generated * args.per_scene;
    if !summary.failures.is_empty() && (summary.solutions < wanted || summary.unsolved > 0) {
        eprint!("{}", summary.failures.table());
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&summary).into_diagnostic()?
        );
    }
    Ok(())
}
