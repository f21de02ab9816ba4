//! Staged seeds: the modules run one at a time, and after each one the seed is projected onto
//! the constraints attached so far, so that every module reads conditioning that satisfies
//! its parents' constraints (the data generator's sequential sampler, with learned draws in
//! place of random ones). A stage left infeasible redraws its module up to `retries` times;
//! if it still fails, the seed backs up to an earlier module whose outputs the violated
//! constraints read, the nearest first (at most `backups` times per seed), and otherwise
//! goes on from the draw whose projection violated least. The caller still projects the
//! finished seed onto the whole problem, so a staged seed is judged like any other.

use std::collections::BTreeMap;

use candle_core::{DType, Tensor};
use rand_chacha::ChaCha8Rng;

use crate::data::{SeedError, Seeder};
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

/// The `deep_staged` seeder: model draws projected stage by stage.
pub struct StagedSeeds<'a> {
    sampler: &'a ModelSampler,
    stages: Vec<Option<Stage<'a>>>,
    retries: usize,
    scene: Option<u64>,
    embedding: Option<SceneEmbedding>,
    phi: Vec<f64>,
    /// Stage projections run.
    pub projections: usize,
    /// Per module: seeds whose stage stayed infeasible after its redraws.
    pub infeasible: Vec<usize>,
    /// Times a seed backed up to an earlier module.
    pub backed_up: usize,
    /// Seconds in the networks and in the stage projections.
    pub network_s: f64,
    pub projection_s: f64,
    /// Most back-ups per seed.
    backups: usize,
    /// Per constraint name: the modules whose outputs it reads.
    constraint_modules: BTreeMap<String, Vec<usize>>,
}

impl<'a> StagedSeeds<'a> {
    /// Stages of `sampler`'s modules on `features`' constraints, projected with `options`.
    pub fn new(
        sampler: &'a ModelSampler,
        features: &'a Features,
        options: Options,
        retries: usize,
        backups: usize,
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
        let factors = &sampler.spec().factors;
        let module_of = |col: usize| {
            factors.iter().position(|f| {
                f.outputs
                    .iter()
                    .any(|s| (s.offset..s.offset + s.dim).contains(&col))
            })
        };
        let constraint_modules = features
            .problem()
            .constraints
            .iter()
            .enumerate()
            .map(|(c, con)| {
                let mut ms: Vec<usize> = features
                    .columns(c)
                    .into_iter()
                    .filter_map(module_of)
                    .collect();
                ms.sort_unstable();
                ms.dedup();
                (con.name.clone(), ms)
            })
            .collect();
        StagedSeeds {
            sampler,
            backups,
            backed_up: 0,
            network_s: 0.0,
            projection_s: 0.0,
            constraint_modules,
            stages,
            retries,
            scene: None,
            embedding: None,
            phi: Vec::new(),
            projections: 0,
            infeasible: vec![0; sampler.spec().factors.len()],
        }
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
            "{} stage projections ({:.1} ms), network {:.1} ms; stages left infeasible: {}; back-ups: {}",
            self.projections,
            self.projection_s * 1e3,
            self.network_s * 1e3,
            if failed.is_empty() {
                "none".to_string()
            } else {
                failed.join(", ")
            },
            self.backed_up
        )
    }

    fn draw(&mut self, scene: &Scene, rng: &mut ChaCha8Rng) -> crate::learn::Result<Vec<f64>> {
        if self.scene != Some(scene.number) {
            self.embedding = Some(self.sampler.embed(scene)?);
            self.scene = Some(scene.number);
            for s in self.stages.iter_mut().flatten() {
                s.residuals.set_scene(scene);
            }
        }
        let emb = self.embedding.as_ref().expect("embedded above");
        let device = self.sampler.device().clone();
        let dim = self.sampler.x_dim();
        let n = self.stages.len();
        // x before each stage ran, for backing up to it
        let mut before_stage: Vec<Vec<f64>> = vec![Vec::new(); n];
        let mut x = vec![0.0f64; dim];
        let mut backups_left = self.backups;
        // back-ups taken from each stage
        let mut backed_from = vec![0usize; n];
        let mut i = 0;
        while i < n {
            before_stage[i].clone_from(&x);
            // the stage's draw and its redraws in one network call
            let draws = 1 + if self.stages[i].is_some() {
                self.retries
            } else {
                0
            };
            let row: Vec<f32> = x.iter().map(|&v| v as f32).collect();
            let before = Tensor::from_vec(row.repeat(draws), (draws, dim), &device)?;
            let t = std::time::Instant::now();
            let mut drawn = rows_of(&self.sampler.run_module(emb, &before, i, rng)?)?;
            self.network_s += t.elapsed().as_secs_f64();
            let Some(stage) = self.stages[i].as_mut() else {
                x = drawn.swap_remove(0);
                i += 1;
                continue;
            };
            let mut best: Option<(f64, Vec<f64>, Vec<String>)> = None;
            let mut feasible = false;
            for drawn in drawn {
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
                // read: its draw, not this one, may be what cannot work. The first back-up
                // from a stage goes to the nearest such module, the next one further up.
                let mut culprits: Vec<usize> = violated
                    .iter()
                    .filter_map(|name| self.constraint_modules.get(name))
                    .flatten()
                    .copied()
                    .filter(|&m| m < i)
                    .collect();
                culprits.sort_unstable_by(|a, b| b.cmp(a));
                culprits.dedup();
                if let (Some(&j), true) = (culprits.get(backed_from[i]), backups_left > 0) {
                    backups_left -= 1;
                    backed_from[i] += 1;
                    self.backed_up += 1;
                    x = std::mem::take(&mut before_stage[j]);
                    i = j;
                    continue;
                }
            }
            x = projected;
            i += 1;
        }
        Ok(x)
    }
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
        let x = self.draw(scene, rng).map_err(|e| SeedError {
            seeder: "deep_staged".into(),
            message: e.to_string(),
        })?;
        super::check_finite("deep_staged", &x, scene)?;
        out.copy_from_slice(&x);
        Ok(())
    }
}
