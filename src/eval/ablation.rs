//! The paper's ablation (§6.3, Table 1): four model variants (structured or joint, with or
//! without the analytic term), each sampling `samples` seeds on every evaluation instance;
//! seeds and their projected solutions are compared with a reference set of solutions of the
//! same instance (made by random restarts, `dgcs data --reference`).
//!
//! Per instance: seeds' coverage, precision and error (‖φ(x̃)‖²), solutions' coverage and
//! precision, and the success rate (feasible projections / seeds); each reported as mean ±
//! sample standard deviation over the instances. Distances are [`metrics::distance`]: one
//! metric over mixed variables (metres for positions, radians for angles). An instance
//! without reference solutions, or a variant without solutions on it, has no coverage or
//! precision there; the table gives how many instances each mean is over.
//!
//! Resumable like the benchmark: training resumes from its checkpoints, the reference set
//! from its dataset, and each finished (variant, instance) is a line of `units.jsonl`.
//!
//! [`metrics::distance`]: super::metrics::distance

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::data::{generate, solve, Dataset, GenerateError, GenerateOptions, Progress};
use crate::features::{Features, Tolerances};
use crate::geometry::distribution::SceneDistribution;
use crate::geometry::scene::Scene;
use crate::graph::Plan;
use crate::learn::Variant;
use crate::project::Options;
use crate::runtime::ModelSampler;

use super::journal::{Collector, Journal, JournalError};
use super::metrics::{coverage, precision};
use super::units::{mean_std, model_fingerprint, unit_rng, Machine, ModelSeeds};

pub const HEADER_FILE: &str = "ablation.json";
pub const JOURNAL_FILE: &str = "units.jsonl";
pub const TABLE_JSON: &str = "table.json";
pub const TABLE_MD: &str = "table.md";
pub const REFERENCE_DIR: &str = "reference";
const FORMAT: &str = "dgcs-ablation";
const VERSION: u32 = 1;

/// One model variant of the ablation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VariantSpec {
    /// Subdirectory of the output and key in the table.
    pub name: &'static str,
    /// The paper's row name.
    pub label: &'static str,
    pub variant: Variant,
    pub analytic: bool,
}

/// The four variants, in the paper's row order.
pub const VARIANTS: [VariantSpec; 4] = [
    VariantSpec {
        name: "joint_no_analytic",
        label: "Big NN",
        variant: Variant::Joint,
        analytic: false,
    },
    VariantSpec {
        name: "joint",
        label: "Big NN + analytical",
        variant: Variant::Joint,
        analytic: true,
    },
    VariantSpec {
        name: "structured_no_analytic",
        label: "Structure NN",
        variant: Variant::Structured,
        analytic: false,
    },
    VariantSpec {
        name: "structured",
        label: "Structure NN + analytical",
        variant: Variant::Structured,
        analytic: true,
    },
];

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct Spec {
    /// First evaluation instance (scene number, from `EVALUATION_START`).
    pub first: u64,
    pub instances: u64,
    /// Seeds sampled (and projected) per variant and instance.
    pub samples: usize,
    /// Reference solutions wanted per instance.
    pub reference_per_scene: usize,
}

/// One finished (variant, instance), as a journal line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InstanceUnit {
    pub variant: String,
    pub instance: u64,
    /// Reference solutions of the instance.
    pub reference: usize,
    pub seed_coverage: Option<f64>,
    pub seed_precision: Option<f64>,
    /// Mean ‖φ(x̃)‖² of the seeds.
    pub seed_error: f64,
    /// Seeds whose projection passed the verdict.
    pub solutions: usize,
    pub solution_coverage: Option<f64>,
    pub solution_precision: Option<f64>,
    pub success_rate: f64,
    /// Time of the unit, seconds on one thread.
    pub unit_s: f64,
}

/// Mean ± sample standard deviation over `n` instances (`None` mean when n = 0).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stat {
    pub mean: Option<f64>,
    pub std: Option<f64>,
    pub n: usize,
}

impl Stat {
    fn of(values: impl Iterator<Item = Option<f64>>) -> Stat {
        let v: Vec<f64> = values.flatten().collect();
        let ms = mean_std(&v);
        Stat {
            mean: ms.map(|m| m.0),
            std: ms.map(|m| m.1),
            n: v.len(),
        }
    }

    fn cell(&self, digits: usize) -> String {
        match (self.mean, self.std) {
            (Some(m), Some(s)) => format!("{m:.digits$} ± {s:.digits$}"),
            _ => "–".into(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeedStats {
    pub coverage: Stat,
    pub precision: Stat,
    pub error: Stat,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SolutionStats {
    pub coverage: Stat,
    pub precision: Stat,
}

/// One row of Table 1.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    pub variant: String,
    pub label: String,
    pub seeds: SeedStats,
    pub solutions: SolutionStats,
    pub success_rate: Stat,
    /// Sum of the units' times, seconds of one thread.
    pub eval_s: f64,
}

/// `table.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Table {
    pub problem: String,
    pub first: u64,
    pub instances: u64,
    pub samples: usize,
    pub reference_per_scene: usize,
    /// Reference solutions found per instance, in instance order.
    pub reference: Vec<usize>,
    pub machine: Machine,
    pub rows: Vec<Row>,
}

/// `ablation.json`: what the journal's units were made from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Header {
    format: String,
    version: u32,
    problem: String,
    plan_hash: String,
    samples: usize,
    /// Variant name → fingerprint of its trained model.
    models: BTreeMap<String, String>,
}

#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum AblationError {
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
    #[error(transparent)]
    Journal(#[from] JournalError),
    #[error("{path}: {message} (use another --out, or remove the directory to start over)")]
    Mismatch { path: PathBuf, message: String },
    #[error("training {variant}")]
    Train {
        variant: String,
        #[source]
        cause: TrainFailure,
    },
    #[error("reference set")]
    Reference(#[source] GenerateError),
    #[error("reference set: instance {number} is missing")]
    ReferenceMissing { number: u64 },
    #[error("{0}")]
    Input(String),
    #[error("{0}")]
    Run(String),
}

/// Why the `train` of [`run`] failed: whatever the trainer reports, with its causes.
pub type TrainFailure = Box<dyn std::error::Error + Send + Sync>;

fn io(path: &Path, e: impl std::fmt::Display) -> AblationError {
    AblationError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Progress reports of [`run`].
pub trait Hooks: Sync {
    /// A stage begins (training a variant, the reference set, the evaluation).
    fn stage(&self, what: &str);
    /// The reference set's progress.
    fn reference(&self) -> &dyn Progress;
    /// The evaluation begins: `total` units, `done` of them from an earlier run.
    fn units(&self, total: u64, done: u64);
    fn unit_done(&self, unit: &InstanceUnit);
}

/// The problem the ablation runs on.
#[derive(Clone, Copy)]
pub struct Inputs<'a> {
    pub plan: &'a Plan,
    pub features: &'a Features,
    pub distribution: &'a SceneDistribution,
}

/// What a run did.
#[derive(Debug)]
pub struct Outcome {
    pub resumed: usize,
    pub ran: usize,
    pub interrupted: bool,
    pub table: Option<Table>,
}

/// Trains the variants (through `train(variant, model_dir)`, which must resume or skip a
/// finished model), makes the reference set, evaluates every (variant, instance) not yet in
/// the journal, and writes `table.json` and `table.md` when all are done.
pub fn run(
    inputs: &Inputs,
    spec: &Spec,
    out: &Path,
    train: &dyn Fn(&VariantSpec, &Path) -> Result<(), TrainFailure>,
    hooks: &dyn Hooks,
    stop: &AtomicBool,
) -> Result<Outcome, AblationError> {
    let Inputs {
        plan,
        features,
        distribution,
    } = *inputs;
    if spec.instances == 0 || spec.samples == 0 || spec.reference_per_scene == 0 {
        return Err(AblationError::Input(
            "--instances, --samples and --reference-per-scene must be at least 1".into(),
        ));
    }
    std::fs::create_dir_all(out).map_err(|e| io(out, e))?;
    for v in &VARIANTS {
        hooks.stage(&format!("training {} ({})", v.name, v.label));
        train(v, &out.join(v.name)).map_err(|cause| AblationError::Train {
            variant: v.name.into(),
            cause,
        })?;
        if stop.load(Ordering::Relaxed) {
            return Ok(interrupted(0, 0));
        }
    }
    hooks.stage("reference set (random restarts)");
    let reference_dir = out.join(REFERENCE_DIR);
    let numbers = spec.first..spec.first.saturating_add(spec.instances);
    let summary = generate(
        plan,
        distribution,
        &reference_dir,
        numbers.clone(),
        &GenerateOptions::new(spec.reference_per_scene, true),
        hooks.reference(),
        stop,
    )
    .map_err(AblationError::Reference)?;
    if summary.interrupted {
        return Ok(interrupted(0, 0));
    }
    let reference =
        Dataset::load(&reference_dir, plan).map_err(|e| AblationError::Reference(e.into()))?;
    let instances: Vec<(Scene, Vec<Vec<f64>>)> = numbers
        .map(|n| {
            let i = reference
                .scenes
                .iter()
                .position(|s| s.number == n)
                .ok_or(AblationError::ReferenceMissing { number: n })?;
            let solutions = reference.solutions_of(i).map(|s| s.x.clone()).collect();
            Ok((reference.scenes[i].clone(), solutions))
        })
        .collect::<Result<_, AblationError>>()?;

    let mut models = BTreeMap::new();
    for v in &VARIANTS {
        let dir = out.join(v.name);
        models.insert(
            v.name.to_string(),
            model_fingerprint(&dir).map_err(|e| io(&dir, e))?,
        );
    }
    check_header(plan, spec, out, models)?;
    let (journal, earlier) = Journal::open::<InstanceUnit>(&out.join(JOURNAL_FILE))?;
    let done: HashSet<(String, u64)> = earlier
        .iter()
        .map(|u| (u.variant.clone(), u.instance))
        .collect();
    let todo: Vec<(usize, usize)> = (0..VARIANTS.len())
        .flat_map(|v| (0..instances.len()).map(move |i| (v, i)))
        .filter(|&(v, i)| !done.contains(&(VARIANTS[v].name.to_string(), instances[i].0.number)))
        .collect();
    let resumed = VARIANTS.len() * instances.len() - todo.len();
    hooks.stage("sampling, projecting and measuring");
    hooks.units((VARIANTS.len() * instances.len()) as u64, resumed as u64);
    let needed: HashSet<usize> = todo.iter().map(|t| t.0).collect();
    let samplers: Vec<Option<ModelSampler>> = (0..VARIANTS.len())
        .map(|v| {
            if !needed.contains(&v) {
                return Ok(None);
            }
            let dir = out.join(VARIANTS[v].name);
            ModelSampler::load_learned(&dir, plan)
                .map(Some)
                .map_err(|e| AblationError::Run(format!("{}: {e}", dir.display())))
        })
        .collect::<Result<_, _>>()?;

    let collector: Collector<_, AblationError> = Collector::new(journal, stop);
    todo.par_iter().for_each(|&(v, i)| {
        if collector.stopped() {
            return;
        }
        let sampler = samplers[v].as_ref().expect("loaded above");
        let (scene, reference) = &instances[i];
        let result = measure(
            features,
            sampler,
            VARIANTS[v].name,
            scene,
            reference,
            spec.samples,
        );
        collector.record(result, |unit| hooks.unit_done(unit));
    });
    let finished = collector.finish()?;
    let ran = finished.len();
    if ran < todo.len() {
        return Ok(interrupted(resumed, ran));
    }
    let mut all = earlier;
    all.extend(finished);
    let table = tabulate(
        &all,
        &plan.problem.name,
        spec,
        &instances
            .iter()
            .map(|(s, r)| (s.number, r.len()))
            .collect::<Vec<_>>(),
    );
    let json = serde_json::to_string_pretty(&table).expect("table serializes");
    let path = out.join(TABLE_JSON);
    crate::files::write_atomic(&path, json.as_bytes()).map_err(|e| io(&path, e))?;
    let path = out.join(TABLE_MD);
    crate::files::write_atomic(&path, markdown(&table).as_bytes()).map_err(|e| io(&path, e))?;
    Ok(Outcome {
        resumed,
        ran,
        interrupted: false,
        table: Some(table),
    })
}

fn interrupted(resumed: usize, ran: usize) -> Outcome {
    Outcome {
        resumed,
        ran,
        interrupted: true,
        table: None,
    }
}

fn check_header(
    plan: &Plan,
    spec: &Spec,
    out: &Path,
    models: BTreeMap<String, String>,
) -> Result<(), AblationError> {
    let path = out.join(HEADER_FILE);
    let header = Header {
        format: FORMAT.into(),
        version: VERSION,
        problem: plan.problem.name.clone(),
        plan_hash: plan.hash(),
        samples: spec.samples,
        models,
    };
    match std::fs::read_to_string(&path) {
        Ok(text) => {
            let found: Header = serde_json::from_str(&text)
                .map_err(|e| io(&path, format!("not an ablation header: {e}")))?;
            let mismatch = |message: String| AblationError::Mismatch {
                path: path.clone(),
                message,
            };
            if found.format != FORMAT || found.version != VERSION {
                return Err(io(
                    &path,
                    format!("not a {FORMAT} version {VERSION} header"),
                ));
            }
            if found.plan_hash != header.plan_hash {
                return Err(mismatch(format!(
                    "these units were made for problem '{}', not '{}'",
                    found.problem, header.problem
                )));
            }
            if found.samples != header.samples {
                return Err(mismatch(format!(
                    "these units were made with --samples {}, not {}",
                    found.samples, header.samples
                )));
            }
            if let Some((name, _)) = found
                .models
                .iter()
                .find(|(n, fp)| header.models.get(*n) != Some(fp))
            {
                return Err(mismatch(format!(
                    "the model of {name} changed since its units were measured"
                )));
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            let text = serde_json::to_string_pretty(&header).expect("header serializes");
            crate::files::write_atomic(&path, text.as_bytes()).map_err(|e| io(&path, e))
        }
        Err(e) => Err(io(&path, e)),
    }
}

/// One (variant, instance): `samples` seeds in one batch on the unit's stream, each
/// projected and checked, then measured against the reference solutions.
pub fn measure(
    features: &Features,
    sampler: &ModelSampler,
    variant: &str,
    scene: &Scene,
    reference: &[Vec<f64>],
    samples: usize,
) -> Result<InstanceUnit, AblationError> {
    let started = std::time::Instant::now();
    let problem = features.problem();
    let mut rng = unit_rng(&format!("ablation/{variant}"), scene.number, 0);
    let mut seeder = ModelSeeds::new(sampler, samples, true);
    let report = solve(
        features,
        scene,
        &mut seeder,
        samples,
        &mut rng,
        Options::default(),
        Tolerances::default(),
    )
    .map_err(|e| AblationError::Run(format!("{variant}: {e}")))?;
    let solutions: Vec<Vec<f64>> = report
        .trials
        .iter()
        .filter_map(|t| t.solution.clone())
        .collect();
    let seeds = &seeder.handed;
    Ok(InstanceUnit {
        variant: variant.to_string(),
        instance: scene.number,
        reference: reference.len(),
        seed_coverage: coverage(problem, seeds, reference),
        seed_precision: precision(problem, seeds, reference),
        seed_error: report.seed_error(),
        solutions: solutions.len(),
        solution_coverage: coverage(problem, &solutions, reference),
        solution_precision: precision(problem, &solutions, reference),
        success_rate: report.feasible() as f64 / samples as f64,
        unit_s: started.elapsed().as_secs_f64(),
    })
}

/// Table 1 from the units of `instances` (number, reference count), in the paper's order.
pub fn tabulate(
    units: &[InstanceUnit],
    problem: &str,
    spec: &Spec,
    instances: &[(u64, usize)],
) -> Table {
    let wanted: HashSet<u64> = instances.iter().map(|i| i.0).collect();
    let rows = VARIANTS
        .iter()
        .map(|v| {
            let us: Vec<&InstanceUnit> = units
                .iter()
                .filter(|u| u.variant == v.name && wanted.contains(&u.instance))
                .collect();
            let stat = |f: &dyn Fn(&InstanceUnit) -> Option<f64>| Stat::of(us.iter().map(|u| f(u)));
            Row {
                variant: v.name.into(),
                label: v.label.into(),
                seeds: SeedStats {
                    coverage: stat(&|u| u.seed_coverage),
                    precision: stat(&|u| u.seed_precision),
                    error: stat(&|u| Some(u.seed_error)),
                },
                solutions: SolutionStats {
                    coverage: stat(&|u| u.solution_coverage),
                    precision: stat(&|u| u.solution_precision),
                },
                success_rate: stat(&|u| Some(u.success_rate)),
                eval_s: us.iter().map(|u| u.unit_s).sum(),
            }
        })
        .collect();
    Table {
        problem: problem.into(),
        first: spec.first,
        instances: spec.instances,
        samples: spec.samples,
        reference_per_scene: spec.reference_per_scene,
        reference: instances.iter().map(|i| i.1).collect(),
        machine: Machine::this(),
        rows,
    }
}

/// Table 1 as Markdown, in the paper's layout.
pub fn markdown(table: &Table) -> String {
    let mut s = format!(
        "Ablation on {}: {} instances from {}, {} samples each; reference: up to {} solutions \
         per instance ({} in all). Mean ± std over instances; coverage and precision over \
         the instances with reference solutions and (for solutions) at least one solution, \
         n given in table.json.\n\n",
        table.problem,
        table.instances,
        table.first,
        table.samples,
        table.reference_per_scene,
        table.reference.iter().sum::<usize>(),
    );
    s.push_str("| | Seeds: Coverage | Seeds: Precision | Seeds: Error | Solutions: Coverage | Solutions: Precision | Success Rate |\n");
    s.push_str("|---|---|---|---|---|---|---|\n");
    for r in &table.rows {
        s.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} |\n",
            r.label,
            r.seeds.coverage.cell(2),
            r.seeds.precision.cell(2),
            r.seeds.error.cell(2),
            r.solutions.coverage.cell(2),
            r.solutions.precision.cell(2),
            r.success_rate.cell(2),
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(variant: &str, instance: u64, rate: f64, sol_cov: Option<f64>) -> InstanceUnit {
        InstanceUnit {
            variant: variant.into(),
            instance,
            reference: 3,
            seed_coverage: Some(1.0),
            seed_precision: Some(0.5),
            seed_error: 2.0 * rate,
            solutions: 1,
            solution_coverage: sol_cov,
            solution_precision: sol_cov,
            success_rate: rate,
            unit_s: 1.0,
        }
    }

    #[test]
    fn rows_are_means_over_the_asked_instances_in_the_papers_order() {
        let units = vec![
            unit("structured", 1, 0.5, Some(0.2)),
            unit("structured", 2, 0.7, None),
            unit("structured", 3, 0.9, Some(0.4)), // not asked for
            unit("joint", 1, 0.1, Some(0.3)),
        ];
        let spec = Spec {
            first: 1,
            instances: 2,
            samples: 10,
            reference_per_scene: 3,
        };
        let t = tabulate(&units, "p", &spec, &[(1, 3), (2, 3)]);
        let names: Vec<&str> = t.rows.iter().map(|r| r.variant.as_str()).collect();
        assert_eq!(
            names,
            [
                "joint_no_analytic",
                "joint",
                "structured_no_analytic",
                "structured"
            ]
        );
        let s = &t.rows[3];
        assert!((s.success_rate.mean.unwrap() - 0.6).abs() < 1e-12);
        assert!((s.success_rate.std.unwrap() - 0.02f64.sqrt()).abs() < 1e-12);
        assert_eq!(s.success_rate.n, 2);
        assert_eq!(
            s.solutions.coverage.n, 1,
            "an instance without solutions is skipped"
        );
        assert_eq!(s.solutions.coverage.mean, Some(0.2));
        assert_eq!(t.rows[0].success_rate.n, 0);
        let md = markdown(&t);
        assert!(md.contains("| Structure NN + analytical | 1.00 ± 0.00 | 0.50 ± 0.00 | 1.20 ± 0.28 | 0.20 ± 0.00 | 0.20 ± 0.00 | 0.60 ± 0.14 |"), "{md}");
        assert!(md.contains("| Big NN | – |"), "{md}");
    }
}
