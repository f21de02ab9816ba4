//! Staged seeds: the modules run one at a time, and after each one the seed is projected onto
//! the constraints attached so far, so that every module reads conditioning that satisfies
//! its parents' constraints (the data generator's sequential sampler, with learned draws in
//! place of random ones). A stage left infeasible redraws its module up to `retries` times;
//! if it still fails, the seed backs up to an earlier module whose outputs the violated
//! constraints read, the nearest first (at most `backups` times per seed), and otherwise
//! goes on from the draw whose projection violated least. The seeds a caller will ask for
//! on one scene walk the stages together, so one network call per stage step serves them
//! all. The caller still projects the finished seed onto the whole problem, so a staged seed
//! is judged like any other.

use candle_core::{DType, Tensor};
use rand_chacha::ChaCha8Rng;

use crate::data::{Backups, Culprits, SeedError, Seeder};
use crate::features::Features;
use crate::geometry::scene::Scene;
use crate::project::{
    squared_violation, FeatureResiduals, Manifold, Options, Outcome, Projector, Residuals,
};

use super::{ModelSampler, SceneEmbedding};

/// One stage: the constraints attached up to and including a module's (a module without
/// constraints has no stage; its samples pass straight to the next one).
struct Stage<'a> {
    residuals: FeatureResiduals<'a>,
    projector: Projector,
}

/// How hard a staged seed tries before it gives up on a stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StageBudget {
    /// Redraws of a stage whose projection stays infeasible.
    pub retries: usize,
    /// Back-ups per seed to an earlier module that a failed stage's constraints read.
    pub backups: usize,
    /// Draws per stage, ranked by their violation before any is projected (at most
    /// `1 + retries` of them are): ranking costs a feature evaluation per draw, a
    /// projection tens of them.
    pub candidates: usize,
}

impl Default for StageBudget {
    /// The budget of `dgcs demo` and `dgcs solve --seeder staged` (docs/learning.md).
    fn default() -> Self {
        StageBudget {
            retries: 2,
            backups: 8,
            candidates: 1,
        }
    }
}

/// The `deep_staged` seeder: model draws projected stage by stage.
pub struct StagedSeeds<'a> {
    sampler: &'a ModelSampler,
    stages: Vec<Option<Stage<'a>>>,
    retries: usize,
    /// Draws per stage, ranked by their violation before any is projected.
    candidates: usize,
    scene: Option<u64>,
    embedding: Option<SceneEmbedding>,
    phi: Vec<f64>,
    /// Stage projections run.
    pub projections: usize,
    /// Per module: seeds whose stage stayed infeasible after its redraws.
    pub infeasible: Vec<usize>,
    /// Times a seed backed up to an earlier module.
    pub backed_up: usize,
    /// Network calls made (one per stage step of a batch, however many seeds it holds).
    pub network_calls: usize,
    /// Seconds in the networks and in the stage projections.
    pub network_s: f64,
    pub projection_s: f64,
    /// Most back-ups per seed.
    backups: usize,
    /// The most seeds walked together, those not handed out yet, and those walked on the
    /// queue's scene so far.
    batch: usize,
    queue: Vec<Vec<f64>>,
    queue_scene: Option<u64>,
    walked: usize,
    /// Per constraint: the modules whose outputs it reads.
    culprits: Culprits,
    /// Per module: the columns of x it writes.
    module_columns: Vec<Vec<std::ops::Range<usize>>>,
    /// Draws the factors that no module samples (`--fallback rand`, zero-shot).
    base: Option<Box<dyn Seeder + 'a>>,
}

impl<'a> StagedSeeds<'a> {
    /// Stages of `sampler`'s modules on `features`' constraints, projected with `options`.
    pub fn new(
        sampler: &'a ModelSampler,
        features: &'a Features,
        options: Options,
        budget: StageBudget,
    ) -> StagedSeeds<'a> {
        let manifold = Manifold::of_problem(features.problem());
        let placeholder = Scene::empty();
        let mut attached: Vec<usize> = Vec::new();
        let stages = sampler
            .spec()
            .factors
            .iter()
            .map(|f| {
                if f.constraints.is_empty() {
                    return None;
                }
                attached.extend(&f.constraints);
                let residuals = FeatureResiduals::new(features, &attached, &placeholder);
                let projector = Projector::for_residuals(options, manifold.clone(), &residuals);
                Some(Stage {
                    residuals,
                    projector,
                })
            })
            .collect();
        let module_columns: Vec<_> = sampler
            .spec()
            .factors
            .iter()
            .map(|f| {
                f.outputs
                    .iter()
                    .map(|s| s.offset..s.offset + s.dim)
                    .collect()
            })
            .collect();
        let culprits = Culprits::new(features, &module_columns);
        StagedSeeds {
            sampler,
            backups: budget.backups,
            batch: 1,
            queue: Vec::new(),
            queue_scene: None,
            walked: 0,
            backed_up: 0,
            network_calls: 0,
            network_s: 0.0,
            projection_s: 0.0,
            culprits,
            module_columns,
            base: sampler.rand_base(),
            stages,
            retries: budget.retries,
            candidates: budget.candidates.max(1),
            scene: None,
            embedding: None,
            phi: Vec::new(),
            projections: 0,
            infeasible: vec![0; sampler.spec().factors.len()],
        }
    }

    /// The most seeds walked through the stages together (the seeds a caller will ask for,
    /// e.g. its trials): one network call per stage serves a whole walk. The walks on a
    /// scene grow 1, 1, 2, 4, … until `n` are walked (10 goes 1, 1, 2, 4, 2), so a caller
    /// that stops at its first feasible seed pays for at most twice the seeds it used, not
    /// for `n`.
    pub fn with_batch(mut self, n: usize) -> Self {
        self.batch = n.max(1);
        self
    }

    /// Seeds whose factors without a module (a library that does not cover the problem)
    /// are drawn by `base`: each redraw of such a stage takes those factors' values from a
    /// fresh `base` seed, in place of a network draw.
    pub fn with_base(mut self, base: Box<dyn Seeder + 'a>) -> Self {
        self.base = Some(base);
        self
    }

    /// One line on where the stages failed: per module, the seeds whose stage stayed
    /// infeasible, and the back-ups taken.
    pub fn summary(&self) -> String {
        let failed: Vec<String> = self
            .sampler
            .spec()
            .factors
            .iter()
            .zip(&self.infeasible)
            .filter(|(_, &n)| n > 0)
            .map(|(f, n)| format!("{} {n}", f.name))
            .collect();
        format!(
            "{} stage projections ({:.1} ms), {} network calls ({:.1} ms); stages left infeasible: {}; back-ups: {}",
            self.projections,
            self.projection_s * 1e3,
            self.network_calls,
            self.network_s * 1e3,
            if failed.is_empty() {
                "none".to_string()
            } else {
                failed.join(", ")
            },
            self.backed_up
        )
    }

    /// `n` staged seeds for `scene`, walked through the stages in lockstep: at each step
    /// the seeds standing at the earliest stage draw together in one network call, so a
    /// batch of seeds costs about as many calls as one seed.
    fn draw(
        &mut self,
        scene: &Scene,
        n: usize,
        rng: &mut ChaCha8Rng,
    ) -> crate::learn::Result<Vec<Vec<f64>>> {
        if self.scene != Some(scene.number) {
            self.embedding = Some(self.sampler.embed(scene)?);
            self.scene = Some(scene.number);
            for s in self.stages.iter_mut().flatten() {
                s.residuals.set_scene(scene);
            }
        }
        let emb = self.embedding.take().expect("embedded above");
        let result = self.walk(scene, &emb, n, rng);
        self.embedding = Some(emb);
        result
    }

    fn walk(
        &mut self,
        scene: &Scene,
        emb: &SceneEmbedding,
        n: usize,
        rng: &mut ChaCha8Rng,
    ) -> crate::learn::Result<Vec<Vec<f64>>> {
        let device = self.sampler.device().clone();
        let dim = self.sampler.x_dim();
        let stages = self.stages.len();
        let mut walks: Vec<Walk> = (0..n)
            .map(|_| Walk::new(dim, stages, self.backups))
            .collect();
        if let Some(base) = &mut self.base {
            for w in &mut walks {
                base.seed(scene, rng, &mut w.x).map_err(base_error)?;
            }
        }
        // the earliest stage any unfinished seed stands at
        while let Some(i) = walks.iter().map(|w| w.stage).filter(|&i| i < stages).min() {
            let group: Vec<usize> = (0..n).filter(|&w| walks[w].stage == i).collect();
            // each seed's draw and its redraws, all in one network call
            let draws = if self.stages[i].is_some() {
                (1 + self.retries).max(self.candidates)
            } else {
                1
            };
            let mut rows = Vec::with_capacity(group.len() * draws * dim);
            for &w in &group {
                let walk = &mut walks[w];
                walk.before[i].clone_from(&walk.x);
                for _ in 0..draws {
                    rows.extend(walk.x.iter().map(|&v| v as f32));
                }
            }
            let drawn = match &mut self.base {
                Some(base) if !self.sampler.has_module(i) => {
                    // no module: the factor's values come from fresh base seeds
                    let mut fresh = vec![0.0; dim];
                    rows.chunks(dim)
                        .map(|row| {
                            let mut x: Vec<f64> = row.iter().map(|&v| f64::from(v)).collect();
                            base.seed(scene, rng, &mut fresh).map_err(base_error)?;
                            for c in &self.module_columns[i] {
                                x[c.clone()].copy_from_slice(&fresh[c.clone()]);
                            }
                            Ok(x)
                        })
                        .collect::<crate::learn::Result<Vec<_>>>()?
                }
                _ => {
                    let before = Tensor::from_vec(rows, (group.len() * draws, dim), &device)?;
                    let t = std::time::Instant::now();
                    let drawn = rows_of(&self.sampler.run_module(emb, &before, i, rng)?)?;
                    self.network_s += t.elapsed().as_secs_f64();
                    self.network_calls += 1;
                    drawn
                }
            };
            for (&w, drawn) in group.iter().zip(drawn.chunks(draws)) {
                let walk = &mut walks[w];
                let Some(stage) = self.stages[i].as_mut() else {
                    walk.x.clone_from(&drawn[0]);
                    walk.stage += 1;
                    continue;
                };
                let mut drawn = drawn.to_vec();
                if drawn.len() > 1 + self.retries {
                    drawn = stage.ranked(&mut self.phi, drawn);
                }
                let mut best: Option<(f64, Vec<f64>, Vec<String>)> = None;
                let mut feasible = false;
                for drawn in drawn.into_iter().take(1 + self.retries) {
                    self.projections += 1;
                    let out = stage.projector.project(&mut stage.residuals, &drawn);
                    self.projection_s += out.time().as_secs_f64();
                    let violated = match &out {
                        Outcome::Feasible { .. } => {
                            best = Some((0.0, out.x().to_vec(), Vec::new()));
                            feasible = true;
                            break;
                        }
                        Outcome::Infeasible { violations, .. } => violations
                            .iter()
                            .map(|v| v.constraint.clone())
                            .collect::<Vec<_>>(),
                    };
                    self.phi
                        .resize(stage.residuals.n_eq() + stage.residuals.n_ineq(), 0.0);
                    stage.residuals.eval_phi(out.x(), &mut self.phi);
                    let err = squared_violation(&self.phi, stage.residuals.n_eq());
                    if best.as_ref().is_none_or(|(e, _, _)| err < *e) {
                        best = Some((err, out.x().to_vec(), violated));
                    }
                }
                let (_, projected, violated) = best.expect("at least one draw");
                if !feasible {
                    self.infeasible[i] += 1;
                    // back up to an earlier module whose outputs the violated constraints
                    // read: its draw, not this one, may be what cannot work. The first
                    // back-up from a stage goes to the nearest such module, the next one
                    // further up.
                    let culprits = self.culprits.before(i, violated.iter().map(String::as_str));
                    if let Some(j) = walk.backups.next(i, &culprits) {
                        self.backed_up += 1;
                        walk.x = std::mem::take(&mut walk.before[j]);
                        walk.stage = j;
                        continue;
                    }
                }
                walk.x = projected;
                walk.stage += 1;
            }
        }
        Ok(walks.into_iter().map(|w| w.x).collect())
    }
}

/// One seed on its way through the stages.
struct Walk {
    /// The stage it stands at (the number of stages when finished).
    stage: usize,
    x: Vec<f64>,
    /// x before each stage ran, for backing up to it.
    before: Vec<Vec<f64>>,
    backups: Backups,
}

impl Walk {
    fn new(dim: usize, stages: usize, backups: usize) -> Walk {
        Walk {
            stage: 0,
            x: vec![0.0; dim],
            before: vec![Vec::new(); stages],
            backups: Backups::new(stages, backups),
        }
    }
}

impl Stage<'_> {
    /// `drawn` sorted by their squared violation of the stage's constraints, least first.
    fn ranked(&mut self, phi: &mut Vec<f64>, drawn: Vec<Vec<f64>>) -> Vec<Vec<f64>> {
        let n_eq = self.residuals.n_eq();
        phi.resize(n_eq + self.residuals.n_ineq(), 0.0);
        let mut scored: Vec<(f64, Vec<f64>)> = drawn
            .into_iter()
            .map(|x| {
                self.residuals.eval_phi(&x, phi);
                (squared_violation(phi, n_eq), x)
            })
            .collect();
        scored.sort_by(|a, b| a.0.total_cmp(&b.0));
        scored.into_iter().map(|(_, x)| x).collect()
    }
}

/// Seeds in the next walk on a scene where `walked` have been walked: as many again (one
/// at first), but no more than the `batch` a caller asks for leaves (so a caller that
/// takes all of them walks exactly `batch`), and at most `batch` once they are used up.
fn walk_size(walked: usize, batch: usize) -> usize {
    let batch = batch.max(1);
    let left = batch.saturating_sub(walked);
    walked.clamp(1, if left == 0 { batch } else { left })
}

fn base_error(e: SeedError) -> crate::learn::LearnError {
    crate::learn::LearnError::Data(e.to_string())
}

fn rows_of(t: &Tensor) -> crate::learn::Result<Vec<Vec<f64>>> {
    Ok(t.to_dtype(DType::F64)?.to_vec2::<f64>()?)
}

impl Seeder for StagedSeeds<'_> {
    fn seed(
        &mut self,
        scene: &Scene,
        rng: &mut ChaCha8Rng,
        out: &mut [f64],
    ) -> Result<(), SeedError> {
        if self.queue_scene != Some(scene.number) {
            self.walked = 0;
            self.queue.clear();
        }
        if self.queue.is_empty() {
            let n = walk_size(self.walked, self.batch);
            self.walked += n;
            self.queue = self.draw(scene, n, rng).map_err(|e| SeedError {
                seeder: "deep_staged".into(),
                message: e.to_string(),
            })?;
            self.queue.reverse();
            self.queue_scene = Some(scene.number);
        }
        let x = self.queue.pop().expect("refilled above");
        super::check_finite("deep_staged", &x, scene)?;
        out.copy_from_slice(&x);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::walk_size;

    /// The walks a caller taking `taken` seeds on one scene triggers, in order.
    fn walks(batch: usize, taken: usize) -> Vec<usize> {
        let (mut walked, mut queued, mut sizes) = (0, 0, Vec::new());
        for _ in 0..taken {
            if queued == 0 {
                let n = walk_size(walked, batch);
                walked += n;
                queued = n;
                sizes.push(n);
            }
            queued -= 1;
        }
        sizes
    }

    #[test]
    fn walks_double_until_the_batch_is_walked_and_never_overshoot_it() {
        assert_eq!(walks(10, 1), vec![1]);
        assert_eq!(walks(10, 3), vec![1, 1, 2]);
        assert_eq!(walks(10, 10), vec![1, 1, 2, 4, 2]);
        assert_eq!(walks(10, 11), vec![1, 1, 2, 4, 2, 10]);
        assert_eq!(walks(1, 3), vec![1, 1, 1]);
        assert_eq!(walks(0, 2), vec![1, 1]);
    }
}
