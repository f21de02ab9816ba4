//! Producing solutions without learning: the sequential sampler (training data), random
//! restarts (reference sets), and the resumable, parallel dataset generation around them.

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::check::problem::{Problem, VarType};
use crate::features::{verdict, Features, Tolerances};
use crate::geometry::distribution::{SceneDistribution, SceneError};
use crate::geometry::robot::{JointMotion, Robot};
use crate::geometry::scene::Scene;
use crate::graph::Plan;
use crate::project::{FeatureResiduals, Manifold, Options, Projector};

use super::backup::{Backups, Culprits};
use super::dataset::{DataError, DatasetWriter, Meta, Record, EVALUATION_START};
use super::seeders::RandSeeder;

/// How solutions are searched for.
#[derive(Debug, Clone, Copy)]
pub struct GenerateOptions {
    /// Solutions wanted per scene.
    pub per_scene: usize,
    /// Seeds tried per scene at most.
    pub max_attempts: usize,
    /// Reference set: each seed is a full Rand seed projected onto all constraints
    /// (random restarts); otherwise the sequential sampler.
    pub reference: bool,
    /// Times a sequential stage redraws its own variables before it backs up or the
    /// attempt restarts.
    pub stage_retries: usize,
    /// Back-ups per sequential attempt at most: a stage that stays infeasible after its
    /// redraws goes back to the nearest earlier stage whose variables the violated
    /// constraints read ([`Culprits`]); 0 restarts the attempt at once.
    pub stage_backups: usize,
    pub projection: Options,
    pub tolerances: Tolerances,
}

impl GenerateOptions {
    /// Defaults for `per_scene` solutions: up to 20 seeds per wanted solution (training)
    /// or 50 (reference).
    pub fn new(per_scene: usize, reference: bool) -> GenerateOptions {
        GenerateOptions {
            per_scene,
            max_attempts: per_scene.max(1) * if reference { 50 } else { 20 },
            reference,
            stage_retries: 3,
            stage_backups: DEFAULT_STAGE_BACKUPS,
            projection: Options::default(),
            tolerances: Tolerances::default(),
        }
    }
}

/// Back-ups per sequential attempt unless told otherwise (measured: docs/data.md).
pub const DEFAULT_STAGE_BACKUPS: usize = 4;

/// One projection stage: the constraints attached up to a factor, and the variables that
/// factor samples.
struct Stage<'a> {
    residuals: FeatureResiduals<'a>,
    projector: Projector,
    outputs: Vec<usize>,
    /// The variables it samples, by name ("q3", "(rl, rr)").
    label: String,
}

/// Where the sequential sampler's attempts stopped: per stage (or the final verdict), how
/// many attempts it stopped and which constraints were left violated how often.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct StageFailures {
    /// The variables the stage samples, or `verdict` for the final exact check.
    pub stage: String,
    /// Attempts that stopped here (after the stage's redraws and any back-ups).
    pub attempts: usize,
    /// Times this stage stayed infeasible after its redraws and the attempt backed up to
    /// an earlier stage instead of stopping.
    pub backups: usize,
    /// Constraint name and the number of those attempts it was violated in, most first.
    pub constraints: Vec<(String, usize)>,
}

/// Failure counts of many attempts, in stage order.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Failures(pub Vec<StageFailures>);

impl Failures {
    fn entry(&mut self, stage: &str) -> &mut StageFailures {
        let i = match self.0.iter().position(|s| s.stage == stage) {
            Some(i) => i,
            None => {
                self.0.push(StageFailures {
                    stage: stage.to_string(),
                    ..StageFailures::default()
                });
                self.0.len() - 1
            }
        };
        &mut self.0[i]
    }

    fn record_backup(&mut self, stage: &str) {
        self.entry(stage).backups += 1;
    }

    fn record<'n>(&mut self, stage: &str, names: impl IntoIterator<Item = &'n str>) {
        let s = self.entry(stage);
        s.attempts += 1;
        for n in names {
            match s.constraints.iter_mut().find(|c| c.0 == n) {
                Some(c) => c.1 += 1,
                None => s.constraints.push((n.to_string(), 1)),
            }
        }
    }

    /// Adds `other`'s counts; stages keep the order `order` gives (stage labels).
    pub fn merge(&mut self, other: &Failures) {
        for o in &other.0 {
            match self.0.iter_mut().find(|s| s.stage == o.stage) {
                Some(s) => {
                    s.attempts += o.attempts;
                    s.backups += o.backups;
                    for (n, k) in &o.constraints {
                        match s.constraints.iter_mut().find(|c| &c.0 == n) {
                            Some(c) => c.1 += k,
                            None => s.constraints.push((n.clone(), *k)),
                        }
                    }
                }
                None => self.0.push(o.clone()),
            }
        }
    }

    /// Sorts stages into `order` (labels; others last) and constraints by count.
    fn sort(&mut self, order: &[String]) {
        let rank = |s: &StageFailures| {
            order
                .iter()
                .position(|o| *o == s.stage)
                .unwrap_or(usize::MAX)
        };
        self.0.sort_by_key(rank);
        for s in &mut self.0 {
            s.constraints
                .sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        }
    }

    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }

    /// Back-ups taken, over all stages.
    pub fn backups(&self) -> usize {
        self.0.iter().map(|s| s.backups).sum()
    }

    /// A short table: one line per stage with the constraints left violated.
    pub fn table(&self) -> String {
        let mut out = String::from("attempts stopped by the sequential sampler, per stage:\n");
        let width = self
            .0
            .iter()
            .map(|s| s.stage.len())
            .max()
            .unwrap_or(5)
            .max(5);
        out.push_str(&format!(
            "  {:width$}  {:>8}  {:>9}  constraints left violated (attempts)\n",
            "stage", "stopped", "backed up"
        ));
        for s in &self.0 {
            let list: Vec<String> = s
                .constraints
                .iter()
                .take(6)
                .map(|(n, k)| format!("{n} {k}"))
                .collect();
            out.push_str(&format!(
                "  {:width$}  {:>8}  {:>9}  {}\n",
                s.stage,
                s.attempts,
                s.backups,
                if list.is_empty() {
                    "-".to_string()
                } else {
                    list.join(", ")
                }
            ));
        }
        out
    }
}

/// Per-thread solver state for one problem.
pub struct SceneSolver<'a> {
    features: &'a Features,
    seeder: RandSeeder,
    /// Sequential stages in sampling order (factors without constraints are merged into
    /// the next stage).
    stages: Vec<Stage<'a>>,
    /// All constraints at once.
    full: Stage<'a>,
    /// Per constraint, the stages whose variables it reads (where a failed stage backs up).
    culprits: Culprits,
    x: Vec<f64>,
    /// Revolute joints of the assignment whose limits span more than one turn.
    wraps: AngleWraps,
    /// Where the sequential attempts since the last [`SceneSolver::take_failures`] stopped.
    failures: Failures,
}

/// The revolute joints of a problem's `joints` variables whose limits admit one pose at
/// several angles (a UR arm's ±2π): (index into x, lower, upper).
#[derive(Debug, Clone, Default)]
pub struct AngleWraps(Vec<(usize, f64, f64)>);

impl AngleWraps {
    pub fn new(problem: &Problem, robots: &[Robot]) -> AngleWraps {
        let mut out = Vec::new();
        for v in &problem.variables {
            let VarType::Joints { robot } = v.ty else {
                continue;
            };
            let Some(r) = robots.get(robot) else { continue };
            for l in &r.links {
                if let (JointMotion::Revolute { .. }, Some(k)) = (l.motion, l.q_index) {
                    let (lo, hi) = r.limits[k];
                    if hi - lo > std::f64::consts::TAU && k < v.dim {
                        out.push((v.offset + k, lo, hi));
                    }
                }
            }
        }
        AngleWraps(out)
    }

    /// Writes each such joint of `x` as the angle of the same pose (a whole number of turns
    /// away) that lies nearest the middle of its limits, so that a dataset holds one angle
    /// per pose; a joint outside its limits is left as it is. Robots whose joints span at
    /// most one turn (the Panda) are unchanged.
    pub fn canonicalize(&self, x: &mut [f64]) {
        for &(i, lo, hi) in &self.0 {
            let Some(v) = x.get_mut(i) else { continue };
            let turns = ((0.5 * (lo + hi) - *v) / std::f64::consts::TAU).round();
            let c = *v + turns * std::f64::consts::TAU;
            if c.is_finite() && (lo..=hi).contains(&c) && (lo..=hi).contains(v) {
                *v = c;
            }
        }
    }
}

impl<'a> SceneSolver<'a> {
    pub fn new(
        plan: &Plan,
        features: &'a Features,
        robots: &[Robot],
        options: Options,
    ) -> SceneSolver<'a> {
        let problem = &plan.problem;
        let manifold = Manifold::of_problem(problem);
        let placeholder = Scene::empty();
        let stage = |constraints: &[usize], outputs: Vec<usize>| {
            let residuals = FeatureResiduals::new(features, constraints, &placeholder);
            let projector = Projector::for_residuals(options, manifold.clone(), &residuals);
            let label = stage_label(problem, &outputs);
            Stage {
                residuals,
                projector,
                outputs,
                label,
            }
        };
        let plan_stages = sequential_stages(plan);
        let culprits = Culprits::new(
            features,
            &plan_stages
                .iter()
                .map(|s| variable_columns(problem, &s.outputs))
                .collect::<Vec<_>>(),
        );
        let stages = plan_stages
            .into_iter()
            .map(|s| stage(&s.attached, s.outputs))
            .collect();
        let all = features.all();
        let mut full = stage(&all, Vec::new());
        full.outputs = (0..problem.variables.len()).collect();
        SceneSolver {
            features,
            seeder: RandSeeder::new(features),
            stages,
            full,
            culprits,
            x: vec![0.0; problem.dim()],
            wraps: AngleWraps::new(problem, robots),
            failures: Failures::default(),
        }
    }

    /// The sequential stages' labels (the variables each samples), in sampling order.
    pub fn stage_labels(&self) -> Vec<&str> {
        self.stages.iter().map(|s| s.label.as_str()).collect()
    }

    /// Which stages each constraint's variables belong to (indices into
    /// [`SceneSolver::stage_labels`]).
    pub fn culprits(&self) -> &Culprits {
        &self.culprits
    }

    /// The failure counts gathered since the last call (sequential attempts only).
    pub fn take_failures(&mut self) -> Failures {
        let order: Vec<String> = self
            .stages
            .iter()
            .map(|s| s.label.clone())
            .chain(std::iter::once(VERDICT_STAGE.to_string()))
            .collect();
        let mut f = std::mem::take(&mut self.failures);
        f.sort(&order);
        f
    }

    fn set_scene(&mut self, scene: &Scene) {
        for s in self
            .stages
            .iter_mut()
            .chain(std::iter::once(&mut self.full))
        {
            s.residuals.set_scene(scene);
        }
    }

    /// [`SceneSolver::sequential_with_backups`] with [`DEFAULT_STAGE_BACKUPS`].
    pub fn sequential(
        &mut self,
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        retries: usize,
        tol: Tolerances,
    ) -> (Option<Vec<f64>>, usize) {
        self.sequential_with_backups(scene, rng, retries, DEFAULT_STAGE_BACKUPS, tol)
    }

    /// One attempt of the sequential sampler: draw each factor's variables in sampling
    /// order and project onto the constraints attached so far, redrawing a failed stage's
    /// variables up to `retries` times. A stage still infeasible then backs up (at most
    /// `backups` times in the attempt) to the nearest earlier stage whose variables the
    /// violated constraints read, further up on its next failure, with x as it was before
    /// that stage; without such a stage the attempt stops. The final point must pass the
    /// exact verdict. Returns the solution and the stage projections run.
    pub fn sequential_with_backups(
        &mut self,
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        retries: usize,
        backups: usize,
        tol: Tolerances,
    ) -> (Option<Vec<f64>>, usize) {
        self.set_scene(scene);
        self.seeder.draw(scene, rng, &mut self.x);
        let mut projections = 0;
        let n = self.stages.len();
        // x before each stage ran, to back up to it
        let mut before_stage: Vec<Vec<f64>> = vec![Vec::new(); n];
        let mut budget = Backups::new(n, backups);
        let mut i = 0;
        while i < n {
            let stage = &mut self.stages[i];
            before_stage[i].clone_from(&self.x);
            let mut ok = false;
            let mut left = Vec::new();
            for _ in 0..=retries {
                self.seeder
                    .seed_variables(&stage.outputs, scene, rng, &mut self.x);
                projections += 1;
                let out = stage.projector.project(&mut stage.residuals, &self.x);
                if let crate::project::Outcome::Infeasible { violations, .. } = &out {
                    left = violations.iter().map(|v| v.constraint.clone()).collect();
                } else {
                    self.x.copy_from_slice(out.x());
                    ok = true;
                    break;
                }
                self.x.copy_from_slice(&before_stage[i]);
            }
            if ok {
                i += 1;
                continue;
            }
            let culprits = self.culprits.before(i, left.iter().map(String::as_str));
            if let Some(j) = budget.next(i, &culprits) {
                self.failures.record_backup(&stage.label);
                self.x.copy_from_slice(&before_stage[j]);
                i = j;
                continue;
            }
            self.failures
                .record(&stage.label, left.iter().map(String::as_str));
            return (None, projections);
        }
        self.wraps.canonicalize(&mut self.x);
        let v = verdict(self.features, &self.x, scene, tol);
        if !v.feasible {
            self.failures
                .record(VERDICT_STAGE, v.violated().map(|c| c.name.as_str()));
        }
        (v.feasible.then(|| self.x.clone()), projections)
    }

    /// One random restart: a full Rand seed projected onto all constraints at once,
    /// accepted when it passes the exact verdict.
    pub fn restart(
        &mut self,
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        tol: Tolerances,
    ) -> Option<Vec<f64>> {
        self.set_scene(scene);
        self.seeder.draw(scene, rng, &mut self.x);
        let out = self
            .full
            .projector
            .project(&mut self.full.residuals, &self.x);
        if !out.is_feasible() {
            return None;
        }
        let mut x = out.x().to_vec();
        self.wraps.canonicalize(&mut x);
        verdict(self.features, &x, scene, tol).feasible.then_some(x)
    }

    /// Searches scene `number` for up to `per_scene` solutions.
    pub fn solve_scene(&mut self, scene: &Scene, opts: &GenerateOptions) -> Record {
        let mut rng = scene_rng(scene.number, opts.reference);
        let mut solutions = Vec::new();
        let mut attempts = 0;
        while solutions.len() < opts.per_scene && attempts < opts.max_attempts {
            attempts += 1;
            let found = if opts.reference {
                self.restart(scene, &mut rng, opts.tolerances)
            } else {
                self.sequential_with_backups(
                    scene,
                    &mut rng,
                    opts.stage_retries,
                    opts.stage_backups,
                    opts.tolerances,
                )
                .0
            };
            solutions.extend(found);
        }
        Record {
            number: scene.number,
            scene: scene.clone(),
            solutions,
            attempts,
        }
    }
}

/// The stage name of the final exact check in [`Failures`].
pub const VERDICT_STAGE: &str = "verdict";

/// The random stream of one scene, the same on any thread and in any run.
pub fn scene_rng(number: u64, reference: bool) -> ChaCha8Rng {
    let salt = if reference {
        0x005E_ED0F_2EF5
    } else {
        0x005E_ED0F_DA7A
    };
    ChaCha8Rng::seed_from_u64(number.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ salt)
}

/// One sequential stage of a plan: the variables it samples and the constraints attached
/// up to it.
struct PlanStage {
    outputs: Vec<usize>,
    attached: Vec<usize>,
}

/// The sequential stages of `plan`: one per factor with constraints, which also samples the
/// variables of the constraint-free factors just before it.
fn sequential_stages(plan: &Plan) -> Vec<PlanStage> {
    let mut out = Vec::new();
    let mut attached: Vec<usize> = Vec::new();
    let mut pending: Vec<usize> = Vec::new();
    for f in &plan.factors {
        pending.extend(&f.outputs);
        if f.constraints.is_empty() {
            continue;
        }
        attached.extend(&f.constraints);
        out.push(PlanStage {
            outputs: std::mem::take(&mut pending),
            attached: attached.clone(),
        });
    }
    out
}

/// A stage's name in [`Failures`]: its variable, or its variables in parentheses.
fn stage_label(problem: &Problem, outputs: &[usize]) -> String {
    let names: Vec<&str> = outputs
        .iter()
        .filter_map(|&v| problem.variables.get(v).map(|v| v.name.as_str()))
        .collect();
    match names.len() {
        1 => names[0].to_string(),
        _ => format!("({})", names.join(", ")),
    }
}

/// The columns of x that `variables` occupy.
fn variable_columns(problem: &Problem, variables: &[usize]) -> Vec<std::ops::Range<usize>> {
    variables
        .iter()
        .filter_map(|&v| problem.variables.get(v))
        .map(|v| v.offset..v.offset + v.dim)
        .collect()
}

/// The labels of the sequential stages of `plan` in order, then [`VERDICT_STAGE`].
fn stage_labels(plan: &Plan) -> Vec<String> {
    sequential_stages(plan)
        .iter()
        .map(|s| stage_label(&plan.problem, &s.outputs))
        .chain(std::iter::once(VERDICT_STAGE.to_string()))
        .collect()
}

/// Why a generation stopped.
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum GenerateError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error(transparent)]
    Robot(#[from] crate::geometry::robot::RobotError),
    #[error(
        "scenes {first}..{last} straddle {EVALUATION_START}: training scenes are numbered below it, evaluation scenes from it up"
    )]
    MixedSplit { first: u64, last: u64 },
    #[error("reference sets are made on evaluation scenes (numbers from {EVALUATION_START}); --first is {first}")]
    ReferenceOnTraining { first: u64 },
    #[error(transparent)]
    Features(#[from] crate::features::FeatureError),
}

/// What a generation did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Summary {
    /// Scenes found already done (from an earlier, interrupted run).
    pub resumed: usize,
    /// Scenes finished by this run.
    pub generated: usize,
    pub solutions: usize,
    /// Finished scenes of this run with no solution.
    pub unsolved: usize,
    pub interrupted: bool,
    pub seconds: f64,
    /// Seeds tried over the scenes of this run (sequential attempts or restarts).
    pub attempts: usize,
    /// Back-ups the sequential sampler took over this run ([`Failures::backups`]).
    pub backups: usize,
    /// Where the sequential sampler's failed attempts stopped (empty for reference sets).
    pub failures: Failures,
}

/// Progress reports of [`generate`]: called once per finished scene.
pub trait Progress: Sync {
    fn start(&self, total: u64, done: u64);
    fn scene_done(&self, record: &Record);
}

/// Generates the scenes numbered `scenes` of `plan`'s distribution with their solutions
/// into `dir`, on all rayon threads. A rerun continues an earlier run; `stop` (set from a
/// Ctrl-C handler) ends it after the scenes in flight.
pub fn generate(
    plan: &Plan,
    distribution: &SceneDistribution,
    dir: &Path,
    scenes: std::ops::Range<u64>,
    opts: &GenerateOptions,
    progress: &dyn Progress,
    stop: &AtomicBool,
) -> Result<Summary, GenerateError> {
    let (first, count) = (scenes.start, scenes.end.saturating_sub(scenes.start));
    let last = first.saturating_add(count.saturating_sub(1));
    if count > 0 && first < EVALUATION_START && last >= EVALUATION_START {
        return Err(GenerateError::MixedSplit { first, last });
    }
    if opts.reference && first < EVALUATION_START {
        return Err(GenerateError::ReferenceOnTraining { first });
    }
    let problem = &plan.problem;
    let features = Features::load(problem)?;
    let robots = super::seeders::load_robots(problem)?;
    let meta = Meta::new(problem, &plan.hash(), opts.reference);
    let writer = DatasetWriter::open(dir, &meta)?;
    let todo: Vec<u64> = scenes.filter(|n| !writer.has(*n)).collect();
    let mut summary = Summary {
        resumed: (count as usize) - todo.len(),
        ..Summary::default()
    };
    progress.start(count, summary.resumed as u64);
    let started = std::time::Instant::now();
    let writer = Mutex::new(writer);
    let failure: Mutex<Option<GenerateError>> = Mutex::new(None);
    let tally = Mutex::new((0usize, 0usize, 0usize, 0usize));
    let failures = Mutex::new(Failures::default());
    todo.par_iter().for_each_init(
        || SceneSolver::new(plan, &features, &robots, opts.projection),
        |solver, &number| {
            if stop.load(Ordering::Relaxed) {
                return;
            }
            let result = distribution
                .generate(number)
                .map_err(GenerateError::from)
                .and_then(|scene| {
                    let record = solver.solve_scene(&scene, opts);
                    failures
                        .lock()
                        .expect("failures lock")
                        .merge(&solver.take_failures());
                    writer.lock().expect("writer lock").append(&record)?;
                    Ok(record)
                });
            match result {
                Ok(record) => {
                    let mut t = tally.lock().expect("tally lock");
                    t.0 += 1;
                    t.1 += record.solutions.len();
                    t.2 += record.solutions.is_empty() as usize;
                    t.3 += record.attempts;
                    progress.scene_done(&record);
                }
                Err(e) => {
                    stop.store(true, Ordering::Relaxed);
                    failure.lock().expect("failure lock").get_or_insert(e);
                }
            }
        },
    );
    if let Some(e) = failure.into_inner().expect("failure lock") {
        return Err(e);
    }
    let (generated, solutions, unsolved, attempts) = tally.into_inner().expect("tally lock");
    summary.generated = generated;
    summary.attempts = attempts;
    summary.solutions = solutions;
    summary.unsolved = unsolved;
    summary.interrupted = summary.resumed + generated < count as usize;
    summary.seconds = started.elapsed().as_secs_f64();
    let mut failures = failures.into_inner().expect("failures lock");
    failures.sort(&stage_labels(plan));
    summary.backups = failures.backups();
    summary.failures = failures;
    Ok(summary)
}
