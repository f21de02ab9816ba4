use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;

use miette::{miette, IntoDiagnostic};

use crate::data::{Progress, Record, EVALUATION_START};
use crate::eval::ablation::{self, Hooks, InstanceUnit, Spec, VariantSpec};

use super::eval::Bar;

/// Arguments of `dgcs ablation`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The .cg file.
    pub file: PathBuf,
    /// Training dataset (`dgcs data`), used by all four variants.
    #[arg(long)]
    pub data: PathBuf,
    /// Output directory: the four models, the reference set, the journal and the table.
    #[arg(long)]
    pub out: PathBuf,
    /// Evaluation instances (scenes first .. first+N-1).
    #[arg(long, default_value_t = 30)]
    pub instances: u64,
    /// Seeds sampled and projected per variant and instance (the paper: 4000).
    #[arg(long, default_value_t = 1000)]
    pub samples: usize,
    /// Reference solutions wanted per instance (random restarts, `dgcs data --reference`).
    #[arg(long, default_value_t = 100)]
    pub reference_per_scene: usize,
    /// First evaluation instance (1,000,000 or above).
    #[arg(long, default_value_t = EVALUATION_START)]
    pub first: u64,
    /// Generator steps per module, passed to training.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Training configuration (YAML), passed to training.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print table.json instead of the Markdown table.
    #[arg(long)]
    pub json: bool,
}

struct Report {
    bar: Bar,
    reference: Bar,
}

impl Progress for Bar {
    fn start(&self, total: u64, done: u64) {
        Bar::start(self, total, done);
    }
    fn scene_done(&self, _record: &Record) {
        self.0.inc(1);
    }
}

impl Hooks for Report {
    fn stage(&self, what: &str) {
        eprintln!("[ablation] {what}");
    }
    fn reference(&self) -> &dyn Progress {
        &self.reference
    }
    fn units(&self, total: u64, done: u64) {
        self.reference.0.finish_and_clear();
        self.bar.start(total, done);
    }
    fn unit_done(&self, _unit: &InstanceUnit) {
        self.bar.0.inc(1);
    }
}

pub fn run(args: Args) -> miette::Result<()> {
    if args.first < EVALUATION_START {
        return Err(miette!(
            "--first {}: evaluation instances are numbered from {EVALUATION_START}",
            args.first
        ));
    }
    let inst = super::Instance::load(&args.file)?;
    let ctrl_c = super::CtrlC::install();
    let train = |v: &VariantSpec, dir: &Path| -> Result<(), ablation::TrainFailure> {
        // training resumes from its checkpoints, so Ctrl-C may end it at once
        ctrl_c.hard.store(true, Ordering::SeqCst);
        let result = super::train::run(super::train::Args {
            library: None,
            fine_tune: 0,
            min_coverage: super::library::MIN_COVERAGE,
            measure_reuse: 0,
            // Table 1 compares the learned variants themselves
            choose_modules: 0,
            file: args.file.clone(),
            data: args.data.clone(),
            out: dir.to_path_buf(),
            config: args.config.clone(),
            variant: v.variant,
            no_analytic: !v.analytic,
            steps: args.steps,
            quiet: false,
        });
        ctrl_c.hard.store(false, Ordering::SeqCst);
        result.map_err(Into::into)
    };
    let spec = Spec {
        first: args.first,
        instances: args.instances,
        samples: args.samples,
        reference_per_scene: args.reference_per_scene,
    };
    let report = Report {
        bar: Bar::new("(variant, instance) units"),
        reference: Bar::new("reference scenes"),
    };
    let inputs = ablation::Inputs {
        plan: &inst.plan,
        features: &inst.features,
        distribution: &inst.distribution,
    };
    let outcome = ablation::run(&inputs, &spec, &args.out, &train, &report, &ctrl_c.stop)?;
    report.bar.0.finish_and_clear();
    report.reference.0.finish_and_clear();
    eprintln!(
        "{}: {} units done earlier, {} run now",
        args.out.display(),
        outcome.resumed,
        outcome.ran
    );
    let Some(table) = outcome.table else {
        return Err(miette!(
            "interrupted before every unit was done; no table written (rerun the same command to continue)"
        ));
    };
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&table).into_diagnostic()?
        );
    } else {
        print!("{}", ablation::markdown(&table));
        println!(
            "\ntables: {}, {}",
            args.out.join(ablation::TABLE_JSON).display(),
            args.out.join(ablation::TABLE_MD).display()
        );
    }
    Ok(())
}
