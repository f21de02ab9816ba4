//! The paper's benchmark (§6.4): each seeder runs Algorithm 1 with `trials` seeds on every
//! evaluation problem, `repeats` times with independent streams, and we report trials to the
//! first feasible solution (capped; an unsolved problem counts as the cap), its histogram
//! (Fig. 6), problems solved within k trials (Fig. 7), the success rate per seed and the time.
//!
//! A work unit is one (seeder, scene, repetition). Units run in parallel (rayon), each on
//! one thread with a stream of its own ([`unit_rng`]), and every finished unit is appended
//! to `journal.jsonl` in the output directory, so a killed run loses only the units in
//! flight and a rerun skips the units already there. `benchmark.json` records what the
//! units were made from (plan, cap, model, training data); a rerun with other inputs is
//! refused rather than mixed. `results.json` is written atomically once every unit is done.

use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::data::{solve, GraspChecked, RandDataSeeder, RandSeeder, SeedError, Seeder};
use crate::features::{Features, Tolerances};
use crate::geometry::scene::Scene;
use crate::project::Options;
use crate::runtime::{ModelSampler, StageBudget, StagedSeeds};

use super::journal::{Collector, Journal, JournalError};
use super::metrics::trials_to_solve;
use super::units::{mean_std, unit_rng, Machine, ModelSeeds};

pub const HEADER_FILE: &str = "benchmark.json";
pub const JOURNAL_FILE: &str = "journal.jsonl";
pub const RESULTS_FILE: &str = "results.json";
const FORMAT: &str = "dgcs-benchmark";
const VERSION: u32 = 1;

/// A seeder of the benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, clap::ValueEnum)]
pub enum SeederKind {
    /// The trained model (`--model`).
    Deep,
    /// The trained model, each module's draw projected onto the constraints attached so
    /// far before the next module reads it (`runtime::StagedSeeds`).
    #[value(name = "deep_staged")]
    DeepStaged,
    /// The trained model conditioned on the images of the next evaluation scene (the last
    /// takes the first's), with everything else from its own: an ablation that shows how
    /// much the image informs the seeds.
    #[value(name = "deep_other_image")]
    DeepOtherImage,
    /// Random seeds around each variable's reference.
    Rand,
    /// Solutions of training problems (`--data`).
    #[value(name = "rand_data")]
    RandData,
}

impl SeederKind {
    pub const ALL: [SeederKind; 5] = [
        SeederKind::Deep,
        SeederKind::DeepStaged,
        SeederKind::DeepOtherImage,
        SeederKind::Rand,
        SeederKind::RandData,
    ];

    /// Whether it needs the trained model.
    pub fn needs_model(self) -> bool {
        matches!(
            self,
            SeederKind::Deep | SeederKind::DeepStaged | SeederKind::DeepOtherImage
        )
    }

    pub fn name(self) -> &'static str {
        match self {
            SeederKind::Deep => "deep",
            SeederKind::DeepStaged => "deep_staged",
            SeederKind::DeepOtherImage => "deep_other_image",
            SeederKind::Rand => "rand",
            SeederKind::RandData => "rand_data",
        }
    }

    /// The list of `--seeders`, refused when a seeder is listed twice.
    pub fn distinct(list: &[SeederKind]) -> Result<Vec<SeederKind>, BenchError> {
        for (i, k) in list.iter().enumerate() {
            if list[..i].contains(k) {
                return Err(BenchError::RepeatedSeeder { seeder: k.name() });
            }
        }
        Ok(list.to_vec())
    }
}

/// What to run.
#[derive(Debug, Clone)]
pub struct Spec {
    pub first: u64,
    pub scenes: u64,
    pub repeats: usize,
    /// Seeds per problem and repetition, and the cap of trials to solve.
    pub trials: usize,
    pub seeders: Vec<SeederKind>,
    /// How hard a `deep_staged` seed tries per stage.
    pub stage: StageBudget,
    /// Every seeder's seeds pass the grasp check ([`GraspChecked`]).
    pub grasp_check: bool,
}

/// What the seeders need. `scenes` are the problems `spec.first ..`, in order.
pub struct Inputs<'a> {
    pub problem: String,
    pub plan_hash: String,
    pub features: &'a Features,
    pub scenes: &'a [Scene],
    pub rand: RandSeeder,
    /// Problems known to have a solution and where that is known from (`--solvable`): the
    /// results are also summarized over those of `scenes`.
    pub solvable: Option<(BTreeSet<u64>, String)>,
    /// The model and its fingerprint (`units::model_fingerprint`), for `deep`.
    pub model: Option<(&'a ModelSampler, String)>,
    /// Training solutions and their fingerprint, for `rand_data`.
    pub training: Option<(Vec<Vec<f64>>, String)>,
}

/// One finished (seeder, scene, repetition), as a journal line.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Unit {
    pub seeder: String,
    pub scene: u64,
    pub repeat: usize,
    /// Per seed, in order: did its projection pass the verdict.
    pub feasible: Vec<bool>,
    /// Per seed: projection time, milliseconds.
    pub projection_ms: Vec<f64>,
    /// Per seed: ‖φ(x̃)‖² before projection.
    pub seed_error: Vec<f64>,
    /// Time to solve this problem: set-up plus every trial up to the first feasible one
    /// (all of them when none is), seconds, on one thread.
    pub solve_s: f64,
    /// Time of the whole unit, all `trials` seeds, seconds, on one thread.
    pub unit_s: f64,
}

/// `benchmark.json`: what the journal's units were made from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Header {
    format: String,
    version: u32,
    problem: String,
    plan_hash: String,
    trials: usize,
    /// Whether the seeds passed the grasp check (`--grasp-check`); absent in older headers.
    #[serde(default)]
    grasp_check: bool,
    /// Seeder name → fingerprint of its input (model or training data).
    sources: BTreeMap<String, String>,
}

/// Median and 90th percentile.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Percentiles {
    pub median: f64,
    pub p90: f64,
}

/// A mean and a sample standard deviation.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct MeanStd {
    pub mean: f64,
    pub std: f64,
}

/// One seeder's benchmark results (the keys of `results.json`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SeederSummary {
    /// Feasible projections / all seeds projected.
    pub success_rate: f64,
    /// Trials to solve (1-based trial of the first feasible seed, the cap when none), mean
    /// over problems and repetitions.
    pub mean_trials: f64,
    /// Sample standard deviation (n − 1) over the repetitions of each repetition's mean
    /// trials over the problems; 0 with one repetition.
    pub mean_trials_std: f64,
    /// Sample standard deviation over the problems of each problem's mean trials over the
    /// repetitions: how much problems differ (the paper's ± may be this one).
    pub mean_trials_std_problems: f64,
    /// Problems solved (a feasible seed within the cap), mean over repetitions.
    pub solved: f64,
    /// Problems solved in at least one repetition.
    pub solved_any: usize,
    /// Sum over problems and repetitions of the time to solve (`Unit::solve_s`): what the
    /// benchmark costs when each problem stops at its first feasible seed. Seconds of one
    /// thread (units ran side by side on `machine.threads` threads).
    pub wall_s: f64,
    /// `wall_s` of each repetition (one pass over the problems): mean and sample standard
    /// deviation over the repetitions, as the paper reports its benchmark times.
    pub wall_s_per_repeat: MeanStd,
    /// Sum of the whole units' times (every seed projected, for the success rate), seconds
    /// of one thread.
    pub all_trials_s: f64,
    /// Over all seeds projected, milliseconds.
    pub projection_ms: Percentiles,
    /// Mean ‖φ(x̃)‖² of the seeds.
    pub seed_error: f64,
    /// `histogram[k]`: problems whose mean trials over the repetitions lies in [k+1, k+2);
    /// the last bin (k = cap−1) holds a mean of exactly the cap. Sums to the problem count.
    pub histogram: Vec<usize>,
    /// `cumulative_solved[k]`: problems solved within k+1 trials, mean over repetitions;
    /// the last entry equals `solved`.
    pub cumulative_solved: Vec<f64>,
    /// Each repetition's mean trials over the problems.
    pub mean_trials_per_repeat: Vec<f64>,
}

/// `results.json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Results {
    pub problem: String,
    pub first: u64,
    pub scenes: u64,
    pub repeats: usize,
    pub trials: usize,
    /// Whether every seeder's seeds passed the grasp check (`--grasp-check`).
    pub grasp_check: bool,
    pub machine: Machine,
    pub seeders: BTreeMap<String, SeederSummary>,
    /// The same summaries over the problems a reference dataset solved (`--solvable`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub solvable: Option<Solvable>,
    /// The factors the deep seeders leave to Rand (the model's module choice and
    /// `--rand-factors`), by module name.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub rand_factors: Vec<String>,
}

/// Results over the evaluation problems known to have a solution: the paper's protocol, whose
/// evaluation problems come from a dataset of solved instances. A problem that no seeder can
/// solve adds the cap to every seeder's mean trials and pulls their ratios towards 1.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Solvable {
    /// Where the known solutions come from.
    pub reference: String,
    /// How many of the evaluated problems it solved.
    pub scenes: usize,
    /// The fewest mean trials any seeder can reach over all the evaluated problems while
    /// the others stay unsolved: each known one solved at its first trial, each other one
    /// at the cap. With the summaries over all problems, it says how far a ratio of mean
    /// trials can fall there at all.
    pub fewest_mean_trials: f64,
    /// Empty when it solved none of them.
    pub seeders: BTreeMap<String, SeederSummary>,
}

/// What a run did.
#[derive(Debug)]
pub struct Outcome {
    /// Units found in the journal (from earlier runs).
    pub resumed: usize,
    /// Units finished by this run.
    pub ran: usize,
    /// Stopped before every unit was done; no results were written.
    pub interrupted: bool,
    pub results: Option<Results>,
}

#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum BenchError {
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
    #[error(transparent)]
    Journal(#[from] JournalError),
    #[error("{path}: {message} (use another --out, or remove the directory to start over)")]
    Mismatch { path: PathBuf, message: String },
    #[error("{0}")]
    Input(String),
    #[error(transparent)]
    Seed(#[from] SeedError),
    #[error("seeder `{seeder}` is listed twice")]
    RepeatedSeeder { seeder: &'static str },
}

fn io(path: &Path, e: impl std::fmt::Display) -> BenchError {
    BenchError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// Progress reports of [`run`].
pub trait UnitProgress: Sync {
    /// The run begins: `total` units asked for, `done` of them found in the journal.
    fn start(&self, total: u64, done: u64);
    fn unit_done(&self, unit: &Unit);
}

/// Runs every unit of `spec` not yet in `out`'s journal, then, when all are done, writes
/// `results.json` and returns the results. `stop` (set from a Ctrl-C handler) ends the run
/// after the units in flight.
pub fn run(
    inputs: &Inputs,
    spec: &Spec,
    out: &Path,
    progress: &dyn UnitProgress,
    stop: &AtomicBool,
) -> Result<Outcome, BenchError> {
    if spec.trials == 0 || spec.repeats == 0 || spec.scenes == 0 || spec.seeders.is_empty() {
        return Err(BenchError::Input(
            "--scenes, --repeats and --trials must be at least 1, and --seeders not empty".into(),
        ));
    }
    if inputs.scenes.len() as u64 != spec.scenes {
        return Err(BenchError::Input(format!(
            "{} scenes given for --scenes {}",
            inputs.scenes.len(),
            spec.scenes
        )));
    }
    if spec.seeders.contains(&SeederKind::DeepOtherImage) && inputs.scenes.len() < 2 {
        return Err(BenchError::Input(
            "deep_other_image shows each scene another scene's images: --scenes must be at least 2"
                .into(),
        ));
    }
    let mut sources = BTreeMap::new();
    for &kind in &spec.seeders {
        let source = match kind {
            SeederKind::Deep => inputs.model.as_ref().map(|m| m.1.clone()),
            SeederKind::DeepStaged => inputs.model.as_ref().map(|m| {
                format!(
                    "{} stage_retries={} stage_backups={} stage_candidates={}",
                    m.1, spec.stage.retries, spec.stage.backups, spec.stage.candidates
                )
            }),
            SeederKind::DeepOtherImage => inputs
                .model
                .as_ref()
                .map(|m| format!("{} images of the next scene", m.1)),
            SeederKind::RandData => inputs.training.as_ref().map(|t| t.1.clone()),
            SeederKind::Rand => continue,
        };
        let source = source.ok_or_else(|| {
            BenchError::Input(format!(
                "seeder `{}` needs {}",
                kind.name(),
                if kind.needs_model() {
                    "a trained model (--model DIR)"
                } else {
                    "the training dataset (--data DIR)"
                }
            ))
        })?;
        sources.insert(kind.name().to_string(), source);
    }
    std::fs::create_dir_all(out).map_err(|e| io(out, e))?;
    check_header(inputs, spec, out, sources)?;
    let (journal, earlier) = Journal::open::<Unit>(&out.join(JOURNAL_FILE))?;
    let done: HashSet<(String, u64, usize)> = earlier
        .iter()
        .map(|u| (u.seeder.clone(), u.scene, u.repeat))
        .collect();
    let mut todo = Vec::new();
    let mut resumed = 0;
    for &kind in &spec.seeders {
        for (i, scene) in inputs.scenes.iter().enumerate() {
            for repeat in 0..spec.repeats {
                if done.contains(&(kind.name().to_string(), scene.number, repeat)) {
                    resumed += 1;
                } else {
                    todo.push((kind, i, repeat));
                }
            }
        }
    }
    progress.start((resumed + todo.len()) as u64, resumed as u64);
    let collector: Collector<_, BenchError> = Collector::new(journal, stop);
    let rand_data = inputs
        .training
        .as_ref()
        .and_then(|(s, _)| RandDataSeeder::new(s.clone()));
    if spec.seeders.contains(&SeederKind::RandData) && rand_data.is_none() {
        return Err(BenchError::Input(
            "the training dataset holds no solutions for rand_data".into(),
        ));
    }
    todo.par_iter().for_each_init(
        || (inputs.rand.clone(), rand_data.clone()),
        |(rand, data), &(kind, i, repeat)| {
            if collector.stopped() {
                return;
            }
            let scene = &inputs.scenes[i];
            let mut deep;
            let mut staged;
            let seeder: &mut dyn Seeder = match kind {
                SeederKind::Rand => rand,
                SeederKind::RandData => data.as_mut().expect("checked above"),
                SeederKind::Deep => {
                    let model = inputs.model.as_ref().expect("checked above").0;
                    // fresh per unit: its seeds depend on the unit's stream only
                    deep = ModelSeeds::new(model, spec.trials, false);
                    if !model.complete_model() {
                        deep = deep.with_base(Box::new(inputs.rand.clone()));
                    }
                    &mut deep
                }
                SeederKind::DeepOtherImage => {
                    let model = inputs.model.as_ref().expect("checked above").0;
                    let other = &inputs.scenes[(i + 1) % inputs.scenes.len()];
                    deep = ModelSeeds::new(model, spec.trials, false).with_images_of(other);
                    if !model.complete_model() {
                        deep = deep.with_base(Box::new(inputs.rand.clone()));
                    }
                    &mut deep
                }
                SeederKind::DeepStaged => {
                    let model = inputs.model.as_ref().expect("checked above").0;
                    staged =
                        StagedSeeds::new(model, inputs.features, Options::default(), spec.stage)
                            .with_batch(spec.trials);
                    if !model.complete_model() {
                        staged = staged.with_base(Box::new(inputs.rand.clone()));
                    }
                    &mut staged
                }
            };
            let mut checked;
            let seeder: &mut dyn Seeder = if spec.grasp_check {
                checked = GraspChecked::new(seeder, inputs.rand.clone());
                &mut checked
            } else {
                seeder
            };
            let result = run_unit(
                inputs.features,
                scene,
                kind.name(),
                seeder,
                repeat,
                spec.trials,
            )
            .map_err(BenchError::from);
            collector.record(result, |unit| progress.unit_done(unit));
        },
    );
    let finished = collector.finish()?;
    let ran = finished.len();
    if ran < todo.len() {
        return Ok(Outcome {
            resumed,
            ran,
            interrupted: true,
            results: None,
        });
    }
    let mut all = earlier;
    all.extend(finished);
    let numbers: Vec<u64> = inputs.scenes.iter().map(|s| s.number).collect();
    let summaries = |numbers: &[u64]| -> BTreeMap<String, SeederSummary> {
        spec.seeders
            .iter()
            .map(|k| {
                let units: Vec<&Unit> = all.iter().filter(|u| u.seeder == k.name()).collect();
                (
                    k.name().to_string(),
                    summarize(&units, numbers, spec.repeats, spec.trials),
                )
            })
            .collect()
    };
    let seeders = summaries(&numbers);
    let solvable = inputs.solvable.as_ref().map(|(known, reference)| {
        let numbers: Vec<u64> = numbers
            .iter()
            .copied()
            .filter(|n| known.contains(n))
            .collect();
        let (all, solved) = (spec.scenes.max(1) as f64, numbers.len() as f64);
        Solvable {
            reference: reference.clone(),
            scenes: numbers.len(),
            fewest_mean_trials: (solved + spec.trials as f64 * (all - solved)) / all,
            // none known: no summaries, rather than means over nothing
            seeders: match numbers.is_empty() {
                true => BTreeMap::new(),
                false => summaries(&numbers),
            },
        }
    });
    let results = Results {
        problem: inputs.problem.clone(),
        first: spec.first,
        scenes: spec.scenes,
        repeats: spec.repeats,
        trials: spec.trials,
        grasp_check: spec.grasp_check,
        machine: Machine::this(),
        seeders,
        solvable,
        rand_factors: inputs
            .model
            .as_ref()
            .map(|(m, _)| m.dropped_factors())
            .unwrap_or_default(),
    };
    let path = out.join(RESULTS_FILE);
    let text = serde_json::to_string_pretty(&results).expect("results serialize");
    crate::files::write_atomic(&path, text.as_bytes()).map_err(|e| io(&path, e))?;
    Ok(Outcome {
        resumed,
        ran,
        interrupted: false,
        results: Some(results),
    })
}

/// Writes `benchmark.json` for a new directory, or checks an existing one: same plan and
/// cap, and every seeder asked for now made from the same input as its units there.
fn check_header(
    inputs: &Inputs,
    spec: &Spec,
    out: &Path,
    sources: BTreeMap<String, String>,
) -> Result<(), BenchError> {
    let path = out.join(HEADER_FILE);
    let mut header = match std::fs::read_to_string(&path) {
        Ok(text) => {
            let found: Header = serde_json::from_str(&text)
                .map_err(|e| io(&path, format!("not a benchmark header: {e}")))?;
            if found.format != FORMAT || found.version != VERSION {
                return Err(io(
                    &path,
                    format!("not a {FORMAT} version {VERSION} header"),
                ));
            }
            let mismatch = |message: String| BenchError::Mismatch {
                path: path.clone(),
                message,
            };
            if found.plan_hash != inputs.plan_hash {
                return Err(mismatch(format!(
                    "these units were made for problem '{}' (plan {}), not '{}' (plan {})",
                    found.problem, found.plan_hash, inputs.problem, inputs.plan_hash
                )));
            }
            if found.trials != spec.trials {
                return Err(mismatch(format!(
                    "these units were made with --trials {}, not {}",
                    found.trials, spec.trials
                )));
            }
            if found.grasp_check != spec.grasp_check {
                let with = |on: bool| if on { "with" } else { "without" };
                return Err(mismatch(format!(
                    "these units were made {} --grasp-check, and this run is {} it",
                    with(found.grasp_check),
                    with(spec.grasp_check)
                )));
            }
            for (name, fp) in &sources {
                if let Some(old) = found.sources.get(name) {
                    if old != fp {
                        let what = if name == "deep" {
                            "model"
                        } else {
                            "training data"
                        };
                        return Err(mismatch(format!(
                            "the {name} units were made with another {what} ({old}, now {fp})"
                        )));
                    }
                }
            }
            found
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Header {
            format: FORMAT.into(),
            version: VERSION,
            problem: inputs.problem.clone(),
            plan_hash: inputs.plan_hash.clone(),
            trials: spec.trials,
            grasp_check: spec.grasp_check,
            sources: BTreeMap::new(),
        },
        Err(e) => return Err(io(&path, e)),
    };
    let before = header.clone();
    header.sources.extend(sources);
    if header != before || !path.exists() {
        let text = serde_json::to_string_pretty(&header).expect("header serializes");
        crate::files::write_atomic(&path, text.as_bytes()).map_err(|e| io(&path, e))?;
    }
    Ok(())
}

/// One (seeder, scene, repetition): Algorithm 1 with `trials` seeds from `seeder` on the
/// unit's own stream.
pub fn run_unit(
    features: &Features,
    scene: &Scene,
    seeder_name: &str,
    seeder: &mut dyn Seeder,
    repeat: usize,
    trials: usize,
) -> Result<Unit, SeedError> {
    let mut rng = unit_rng(seeder_name, scene.number, repeat);
    let started = std::time::Instant::now();
    let report = solve(
        features,
        scene,
        seeder,
        trials,
        &mut rng,
        Options::default(),
        Tolerances::default(),
    )?;
    let unit_s = started.elapsed().as_secs_f64();
    let trial_s: Vec<f64> = report.trials.iter().map(|t| t.trial_ms / 1e3).collect();
    let set_up = (unit_s - trial_s.iter().sum::<f64>()).max(0.0);
    let feasible: Vec<bool> = report.trials.iter().map(|t| t.solution.is_some()).collect();
    let until = trials_to_solve(&feasible, trials).min(trial_s.len());
    Ok(Unit {
        seeder: seeder_name.to_string(),
        scene: scene.number,
        repeat,
        feasible,
        projection_ms: report.trials.iter().map(|t| t.projection_ms).collect(),
        seed_error: report.trials.iter().map(|t| t.seed_error).collect(),
        solve_s: set_up + trial_s[..until].iter().sum::<f64>(),
        unit_s,
    })
}

/// The results of one seeder from its units on `scenes` × `repeats` (units of other scenes
/// or repetitions are ignored; every asked-for one must be present).
///
/// # Panics
/// When a unit of `scenes` × `0..repeats` is missing.
pub fn summarize(units: &[&Unit], scenes: &[u64], repeats: usize, cap: usize) -> SeederSummary {
    let by_key: BTreeMap<(u64, usize), &Unit> =
        units.iter().map(|u| ((u.scene, u.repeat), *u)).collect();
    let grid: Vec<Vec<&Unit>> = scenes
        .iter()
        .map(|&s| {
            (0..repeats)
                .map(|r| {
                    *by_key
                        .get(&(s, r))
                        .unwrap_or_else(|| panic!("no unit for scene {s}, repetition {r}"))
                })
                .collect()
        })
        .collect();
    let trials = |u: &Unit| trials_to_solve(&u.feasible, cap);
    let solved = |u: &Unit| u.feasible.iter().take(cap).any(|&f| f);
    let n_scenes = scenes.len().max(1) as f64;
    let per_repeat: Vec<f64> = (0..repeats)
        .map(|r| grid.iter().map(|row| trials(row[r]) as f64).sum::<f64>() / n_scenes)
        .collect();
    let (mean_trials, mean_trials_std) = mean_std(&per_repeat).unwrap_or((f64::NAN, 0.0));
    let per_scene: Vec<f64> = grid
        .iter()
        .map(|row| row.iter().map(|u| trials(u) as f64).sum::<f64>() / repeats as f64)
        .collect();
    let mut histogram = vec![0usize; cap];
    for mean in &per_scene {
        let bin = (mean.floor() as usize).clamp(1, cap) - 1;
        histogram[bin] += 1;
    }
    let cumulative_solved: Vec<f64> = (1..=cap)
        .map(|k| {
            let count = grid
                .iter()
                .flatten()
                .filter(|u| solved(u) && trials(u) <= k)
                .count();
            count as f64 / repeats as f64
        })
        .collect();
    let wall_per_repeat: Vec<f64> = (0..repeats)
        .map(|r| grid.iter().map(|row| row[r].solve_s).sum())
        .collect();
    let (wall_mean, wall_std) = mean_std(&wall_per_repeat).unwrap_or((0.0, 0.0));
    let cells: Vec<&Unit> = grid.iter().flatten().copied().collect();
    let seeds: usize = cells.iter().map(|u| u.feasible.len()).sum();
    let feasible: usize = cells
        .iter()
        .map(|u| u.feasible.iter().filter(|&&f| f).count())
        .sum();
    let mut times: Vec<f64> = cells
        .iter()
        .flat_map(|u| u.projection_ms.iter().copied())
        .collect();
    SeederSummary {
        success_rate: feasible as f64 / seeds.max(1) as f64,
        mean_trials,
        mean_trials_std,
        mean_trials_std_problems: mean_std(&per_scene).map_or(0.0, |m| m.1),
        solved: cumulative_solved.last().copied().unwrap_or(0.0),
        solved_any: grid
            .iter()
            .filter(|row| row.iter().any(|u| solved(u)))
            .count(),
        wall_s: cells.iter().map(|u| u.solve_s).sum(),
        wall_s_per_repeat: MeanStd {
            mean: wall_mean,
            std: wall_std,
        },
        all_trials_s: cells.iter().map(|u| u.unit_s).sum(),
        projection_ms: Percentiles {
            median: crate::data::solve::percentile(&mut times, 0.5),
            p90: crate::data::solve::percentile(&mut times, 0.9),
        },
        seed_error: cells.iter().flat_map(|u| u.seed_error.iter()).sum::<f64>()
            / seeds.max(1) as f64,
        histogram,
        cumulative_solved,
        mean_trials_per_repeat: per_repeat,
    }
}

/// A fixed-width table of the results, one row per seeder.
pub fn format_table(results: &Results) -> String {
    let mut s = format!(
        "{}: {} problems from {} × {} repetitions, {} seeds each (trials to solve capped at {}); \
         times are sums over units of one thread each ({} threads, {} cores)\n\n",
        results.problem,
        results.scenes,
        results.first,
        results.repeats,
        results.trials,
        results.trials,
        results.machine.threads,
        results.machine.cores,
    );
    rows_of(&mut s, &results.seeders, results.scenes as usize);
    s.push_str("\n(projection ms: median / 90th percentile)\n");
    if let Some(k) = &results.solvable {
        s.push_str(&format!(
            "\nover the {} of these problems that {} solved:\n",
            k.scenes, k.reference
        ));
        rows_of(&mut s, &k.seeders, k.scenes);
        s.push_str(&format!(
            "(over all {} problems no seeder can average fewer than {:.2} trials while the other {} stay unsolved)\n",
            results.scenes,
            k.fewest_mean_trials,
            results.scenes as usize - k.scenes,
        ));
    }
    s
}

/// The table's header and one row per seeder, `scenes` problems.
fn rows_of(s: &mut String, seeders: &BTreeMap<String, SeederSummary>, scenes: usize) {
    s.push_str(&format!(
        "{:<10} {:>12} {:>16} {:>14} {:>10} {:>15}\n",
        "seeder", "success rate", "mean trials", "solved", "wall s", "projection ms"
    ));
    for (name, r) in seeders {
        s.push_str(&format!(
            "{:<10} {:>12.3} {:>16} {:>14} {:>10.1} {:>15}\n",
            name,
            r.success_rate,
            format!("{:.2} ± {:.2}", r.mean_trials, r.mean_trials_std),
            format!("{:.1}/{}", r.solved, scenes),
            r.wall_s,
            format!("{:.3} / {:.3}", r.projection_ms.median, r.projection_ms.p90),
        ));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn unit(scene: u64, repeat: usize, feasible: &[bool]) -> Unit {
        Unit {
            seeder: "rand".into(),
            scene,
            repeat,
            feasible: feasible.to_vec(),
            projection_ms: vec![1.0; feasible.len()],
            seed_error: vec![2.0; feasible.len()],
            solve_s: 0.5,
            unit_s: 1.0,
        }
    }

    #[test]
    fn summary_follows_the_papers_conventions() {
        let (t, f) = (true, false);
        // scene 1: trials 1 and 3; scene 2: unsolved twice (cap 3); scene 3: 2 and 2
        let units = [
            unit(1, 0, &[t, f, f]),
            unit(1, 1, &[f, f, t]),
            unit(2, 0, &[f, f, f]),
            unit(2, 1, &[f, f, f]),
            unit(3, 0, &[f, t, t]),
            unit(3, 1, &[f, t, f]),
            unit(9, 0, &[t, t, t]), // not asked for
        ];
        let refs: Vec<&Unit> = units.iter().collect();
        let s = summarize(&refs, &[1, 2, 3], 2, 3);
        assert_eq!(s.mean_trials_per_repeat, vec![2.0, 8.0 / 3.0]);
        assert!((s.mean_trials - 7.0 / 3.0).abs() < 1e-12);
        let std = ((2.0f64 - 7.0 / 3.0).powi(2) * 2.0).sqrt();
        assert!((s.mean_trials_std - std).abs() < 1e-12);
        // per-scene means 2, 3, 2
        let std = ((1.0f64 / 9.0 + 4.0 / 9.0 + 1.0 / 9.0) / 2.0).sqrt();
        assert!((s.mean_trials_std_problems - std).abs() < 1e-12);
        // per-scene means 2, 3, 2 → bins [2,3) twice and the cap once
        assert_eq!(s.histogram, vec![0, 2, 1]);
        // within 1 trial: 1 (rep 0) + 0 → 0.5; within 2: 2 + 1 → 1.5; within 3: 2 + 2 → 2
        assert_eq!(s.cumulative_solved, vec![0.5, 1.5, 2.0]);
        assert_eq!(s.solved, 2.0);
        assert_eq!(s.solved_any, 2);
        assert!((s.success_rate - 5.0 / 18.0).abs() < 1e-12);
        assert_eq!(s.wall_s, 3.0);
        assert_eq!(
            s.wall_s_per_repeat,
            MeanStd {
                mean: 1.5,
                std: 0.0
            }
        );
        assert_eq!(s.all_trials_s, 6.0);
        assert_eq!(s.seed_error, 2.0);
    }

    #[test]
    #[should_panic(expected = "no unit for scene 2")]
    fn a_missing_unit_is_a_bug() {
        let units = [unit(1, 0, &[true])];
        let refs: Vec<&Unit> = units.iter().collect();
        summarize(&refs, &[1, 2], 1, 1);
    }

    #[test]
    fn seeder_lists_parse_by_name_and_reject_repeats() {
        use clap::ValueEnum;
        let parsed: Vec<SeederKind> = ["rand", "rand_data"]
            .iter()
            .map(|n| SeederKind::from_str(n, false).unwrap())
            .collect();
        assert_eq!(parsed, vec![SeederKind::Rand, SeederKind::RandData]);
        assert!(SeederKind::from_str("rnd", false).is_err());
        for k in SeederKind::ALL {
            assert_eq!(SeederKind::from_str(k.name(), false), Ok(k));
        }
        assert!(SeederKind::distinct(&[SeederKind::Rand, SeederKind::Rand]).is_err());
    }
}
