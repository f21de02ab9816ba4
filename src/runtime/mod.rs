//! Runtime: sampling seeds from a trained model. Factors run in sampling (topological) order
//! on a batch; each module's output is written into x, where its children read their
//! conditioning. Image embeddings are computed once per scene and broadcast to the batch.

use std::collections::BTreeMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use rand_chacha::ChaCha8Rng;

use crate::features::Features;
use crate::geometry::image::ImageView;
use crate::geometry::scene::Scene;
use crate::graph::Plan;
use crate::learn::checkpoint::{self, Manifest};
use crate::learn::dataset::FactorCodec;
use crate::learn::dataset::Normalizer;
use crate::learn::library::{self, architecture_difference, Reuse};
use crate::learn::nets::{latent_spread, pool};
use crate::learn::train::FrameTargets;
use crate::learn::train::Model;
use crate::learn::{LearnError, ModelSpec, Result};

pub mod report;
mod staged;

pub use staged::{StageBudget, StagedSeeds};

/// A trained model ready to sample.
pub struct ModelSampler {
    model: Model,
    /// `None` for a factor that no module samples (seeded by a fallback seeder instead).
    codecs: Vec<Option<FactorCodec>>,
    pub manifest: Manifest,
    device: Device,
    /// The problem's features, for modules that read frame targets.
    features: Option<Features>,
    /// Per factor: its module is left out and Rand draws the factor instead (the manifest's
    /// module choice, `dgcs train --choose-modules`, or `--rand-factors`).
    dropped: Vec<bool>,
    /// Rand on the problem's features, the base of the dropped factors' draws.
    rand: Option<crate::data::RandSeeder>,
}

/// One scene's image embeddings, one per module (None for modules without channels), the
/// scene itself when the modules read frame targets from it, and the scene its images show
/// when that is another one ([`ModelSampler::embed_seen_as`]).
pub struct SceneEmbedding(Vec<Option<Tensor>>, Option<Scene>, Option<Scene>);

impl ModelSampler {
    /// Loads `dir`, checking it was trained for `plan_hash` with the modules `spec` (the
    /// problem's structured modules; a joint model is checked against their joint form).
    pub fn load(dir: &Path, plan_hash: &str, spec: &ModelSpec) -> Result<Self> {
        let manifest = Manifest::load(dir)?.ok_or_else(|| LearnError::Manifest {
            path: dir.join(checkpoint::MANIFEST),
            message: "no trained model here (run `dgcs train` first)".into(),
        })?;
        let expected = spec
            .for_variant(manifest.variant)
            .with_arm_inputs(manifest.config.arm_inputs);
        manifest.check_matches(dir, plan_hash, &expected)?;
        Self::from_manifest(dir, manifest)
    }

    /// Loads `dir` for `plan` as its module choice says: the modules it left to Rand
    /// (`dgcs train --choose-modules`) are dropped, and Rand draws their factors.
    pub fn load_for_plan(dir: &Path, plan: &crate::graph::Plan) -> Result<Self> {
        let mut s = Self::load_learned(dir, plan)?;
        let names = s
            .manifest
            .choice
            .as_ref()
            .map(|c| c.rand_factors.clone())
            .unwrap_or_default();
        s.drop_modules(&names).map_err(|e| LearnError::Manifest {
            path: dir.join(checkpoint::MANIFEST),
            message: format!("its module choice: {e}"),
        })?;
        Ok(s)
    }

    /// Loads `dir` for `plan` with every learned module, whatever its module choice says,
    /// and the plan's features (frame targets, and Rand for factors dropped later).
    pub fn load_learned(dir: &Path, plan: &crate::graph::Plan) -> Result<Self> {
        let mut s = Self::load(dir, &plan.hash(), &crate::learn::model_spec(plan))?;
        let features = Features::load(&plan.problem)
            .map_err(|e| LearnError::Data(format!("features of the problem: {e}")))?;
        s.rand = Some(crate::data::RandSeeder::new(&features));
        s.features = Some(features);
        Ok(s)
    }

    fn from_manifest(dir: &Path, manifest: Manifest) -> Result<Self> {
        let device = crate::learn::device();
        let mut model = Model::build(&manifest.spec, &manifest.config, &device)?;
        checkpoint::load_weights(dir, &mut model.varmap)?;
        let codecs = manifest
            .spec
            .factors
            .iter()
            .map(|f| FactorCodec::new(f, manifest.normalizer_of(&f.name), &device).map(Some))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            dropped: vec![false; codecs.len()],
            model,
            codecs,
            manifest,
            device,
            features: None,
            rand: None,
        })
    }

    /// A model made of library modules alone, for `plan` (zero-shot): `reuse` holds a
    /// module per factor, or `None` for a factor that a fallback seeder must fill (its
    /// values in x pass through untouched).
    pub fn from_library(plan: &Plan, reuse: &[Option<Reuse>]) -> Result<Self> {
        let Some(first) = reuse.iter().flatten().next() else {
            return Err(LearnError::Library(
                "it covers none of the problem's factors".into(),
            ));
        };
        let config = first.entry.config.clone();
        for r in reuse.iter().flatten() {
            if let Some(d) = architecture_difference(&r.entry.config, &config) {
                return Err(LearnError::Mismatch {
                    path: r.entry_dir.join(library::ENTRY_MANIFEST),
                    what: format!("cannot be combined with {}: {d}", first.entry_dir.display()),
                });
            }
        }
        let mut spec = crate::learn::model_spec(plan);
        for (f, r) in spec.factors.iter_mut().zip(reuse) {
            if let Some(r) = r {
                *f = r.spec_for(plan, f);
            }
        }
        let device = crate::learn::device();
        let model = Model::build(&spec, &config, &device)?;
        let normalizer = Normalizer::fit(&[], spec.x_dim);
        let mut module_normalizers = BTreeMap::new();
        let mut origins = Vec::new();
        let mut steps_done = Vec::new();
        for (i, (f, r)) in spec.factors.iter().zip(reuse).enumerate() {
            if let Some(r) = r {
                r.install(&model, i)?;
                module_normalizers.insert(f.name.clone(), r.normalizer_for(f, &normalizer, false));
            }
            origins.push(r.as_ref().map(|r| r.origin(0)));
            steps_done.push(r.as_ref().map_or(0, |r| r.entry.provenance.steps));
        }
        let manifest = Manifest {
            format: checkpoint::FORMAT,
            plan_hash: plan.hash(),
            variant: crate::learn::Variant::Structured,
            analytic: reuse.iter().flatten().all(|r| r.entry.provenance.analytic),
            sizes: spec
                .factors
                .iter()
                .map(|f| crate::learn::ModuleSizes::of(f, &config))
                .collect(),
            spec,
            config,
            normalizer,
            steps_done,
            problem: Some(plan.problem.source.clone()),
            data: None,
            origins,
            module_normalizers,
            critics: Default::default(),
            choice: None,
            chain_rand: Vec::new(),
        };
        let codecs = manifest
            .spec
            .factors
            .iter()
            .zip(reuse)
            .map(|(f, r)| {
                r.as_ref()
                    .map(|_| FactorCodec::new(f, manifest.normalizer_of(&f.name), &device))
                    .transpose()
            })
            .collect::<Result<Vec<_>>>()?;
        let features = if manifest.spec.factors.iter().any(|f| !f.targets.is_empty()) {
            Some(
                Features::load(&plan.problem)
                    .map_err(|e| LearnError::Data(format!("features of the problem: {e}")))?,
            )
        } else {
            None
        };
        Ok(Self {
            dropped: vec![false; codecs.len()],
            rand: features.as_ref().map(crate::data::RandSeeder::new),
            model,
            codecs,
            manifest,
            device,
            features,
        })
    }

    /// Leaves the factors `names` (a module's name such as `tr|tl`, or the variable it
    /// samples, `tr`) to Rand: one learned module against Rand in its place (`dgcs eval
    /// --rand-factors`, the module choice). An unknown name is an error listing the factors.
    pub fn drop_modules(&mut self, names: &[String]) -> std::result::Result<(), String> {
        let factors = &self.manifest.spec.factors;
        for n in names {
            let i = factors
                .iter()
                .position(|f| &f.name == n || f.name.split('|').next() == Some(n.as_str()))
                .ok_or_else(|| {
                    let all: Vec<&str> = factors.iter().map(|f| f.name.as_str()).collect();
                    format!(
                        "no factor `{n}` in the model (its factors: {})",
                        all.join(", ")
                    )
                })?;
            self.dropped[i] = true;
        }
        Ok(())
    }

    /// Drops (`true`) or restores factor `i`'s module (the module choice tries each).
    pub fn set_dropped(&mut self, i: usize, dropped: bool) {
        self.dropped[i] = dropped;
    }

    /// The factors whose learned module is dropped, by module name.
    pub fn dropped_factors(&self) -> Vec<String> {
        let factors = &self.manifest.spec.factors;
        (0..factors.len())
            .filter(|&i| self.dropped[i])
            .map(|i| factors[i].name.clone())
            .collect()
    }

    /// Rand for the factors whose module is dropped, when any is: the base every seeder
    /// built on this sampler starts from unless it is given another.
    pub fn rand_base<'a>(&self) -> Option<Box<dyn crate::data::Seeder + 'a>> {
        match self.dropped.iter().any(|&d| d) {
            true => self
                .rand
                .clone()
                .map(|r| Box::new(r) as Box<dyn crate::data::Seeder>),
            false => None,
        }
    }

    /// Whether every factor has a module (else a fallback seeder fills the others).
    pub fn complete_model(&self) -> bool {
        (0..self.codecs.len()).all(|i| self.has_module(i))
    }

    /// Whether factor `i` has a module (else [`Self::run_module`] passes its values through).
    pub fn has_module(&self, i: usize) -> bool {
        self.codecs[i].is_some() && !self.dropped[i]
    }

    pub fn x_dim(&self) -> usize {
        self.manifest.spec.x_dim
    }

    /// The modules, in sampling order.
    /// The device the networks run on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    pub fn spec(&self) -> &ModelSpec {
        &self.manifest.spec
    }

    /// Runs module `i` alone on each row of `x` [n, x_dim] (f32, data units): its
    /// conditioning is read from `x`, its outputs replace theirs, the rest is kept.
    pub fn run_module(
        &self,
        scene: &SceneEmbedding,
        x: &Tensor,
        i: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tensor> {
        let nets = &self.model.nets[i];
        let (Some(codec), false) = (&self.codecs[i], self.dropped[i]) else {
            return Ok(x.clone());
        };
        let n = x.dim(0)?;
        let mut given = codec.given_of(x)?;
        if !nets.spec.targets.is_empty() {
            let (Some(features), Some(s)) = (&self.features, &scene.1) else {
                return Err(LearnError::Data(format!(
                    "module `{}` reads frame targets: load the model with its problem \
                     (ModelSampler::load_for_plan) and embed scenes with `embed`",
                    nets.spec.name
                )));
            };
            let scenes = vec![s; n];
            let t = crate::learn::problem::FeatureTargets { features }
                .frame_targets(&nets.spec, x, &scenes)?;
            given = codec.with_targets(given, &t)?;
        }
        let emb = if nets.spec.view.per_sample() && nets.generator.encoder.is_some() {
            Some(self.embed_rows(scene, x, i)?)
        } else {
            scene.0[i]
                .as_ref()
                .map(|e| e.broadcast_as((n, e.dim(1)?)))
                .transpose()?
        };
        let z = latent_spread(rng, n, nets.noise_dim, nets.noise_modes, &self.device)?;
        let raw = codec.decode(&nets.generate(&z, &given, emb.as_ref())?, x)?;
        Ok(codec.insert(x, &raw)?)
    }

    /// The image embedding of module `i` for each row of `x` [n, x_dim]: its view draws
    /// objects at poses that earlier modules sampled, so each row has its own image.
    fn embed_rows(&self, scene: &SceneEmbedding, x: &Tensor, i: usize) -> Result<Tensor> {
        let nets = &self.model.nets[i];
        let Some(s) = scene.2.as_ref().or(scene.1.as_ref()) else {
            return Err(LearnError::Data(format!(
                "module `{}` draws objects at sampled poses in its image: embed scenes with \
                 `embed`, not `embed_scene`",
                nets.spec.name
            )));
        };
        let patch = self.manifest.config.patch;
        let np = crate::learn::nets::n_patches(patch);
        let rows = x.to_dtype(DType::F64)?.to_vec2::<f64>()?;
        let mut cells = Vec::with_capacity(rows.len() * 4 * np);
        for row in &rows {
            let image = crate::geometry::image::render_sample(s, &nets.spec.view, row);
            cells.extend(pool(&image, patch));
        }
        let cells = Tensor::from_vec(cells, (rows.len(), 4, np), &self.device)?;
        nets.generator.embed(&cells)?.ok_or_else(|| {
            LearnError::Data(format!("module `{}` has no image encoder", nets.spec.name))
        })
    }

    /// Embeds a scene's CHW image (4×64×128) for every module that sees the image, the
    /// same image for all (modules that show only some entities need [`Self::embed`]).
    pub fn embed_scene(&self, image_chw: &[f32]) -> Result<SceneEmbedding> {
        self.embed_views(|_| image_chw.to_vec())
    }

    /// Embeds `scene` (its image as each module's view shows it) and keeps it for the
    /// modules' frame targets.
    pub fn embed(&self, scene: &Scene) -> Result<SceneEmbedding> {
        let mut e = self.embed_views(|view| crate::geometry::image::render_view(scene, view))?;
        e.1 = Some(scene.clone());
        Ok(e)
    }

    /// Embeds `scene` with the images of `image_scene`: the frame targets and everything
    /// else come from `scene`. An ablation: how much the image informs the seeds.
    pub fn embed_seen_as(&self, scene: &Scene, image_scene: &Scene) -> Result<SceneEmbedding> {
        let mut e = self.embed(image_scene)?;
        e.1 = Some(scene.clone());
        e.2 = Some(image_scene.clone());
        Ok(e)
    }

    /// Embeds the image `image_of(view)` of each module's view, pooled once per view.
    fn embed_views(&self, image_of: impl Fn(&ImageView) -> Vec<f32>) -> Result<SceneEmbedding> {
        let patch = self.manifest.config.patch;
        let np = crate::learn::nets::n_patches(patch);
        let mut pooled: Vec<(ImageView, Tensor)> = Vec::new();
        let mut embs = Vec::with_capacity(self.model.nets.len());
        for n in &self.model.nets {
            // a view drawn from sampled values is embedded per row ([`Self::embed_rows`])
            if n.generator.encoder.is_none() || n.spec.view.per_sample() {
                embs.push(None);
                continue;
            }
            let view = &n.spec.view;
            let k = match pooled.iter().position(|(v, _)| v == view) {
                Some(k) => k,
                None => {
                    let p = pool(&image_of(view), patch);
                    pooled.push((view.clone(), Tensor::from_vec(p, (1, 4, np), &self.device)?));
                    pooled.len() - 1
                }
            };
            embs.push(n.generator.embed(&pooled[k].1)?);
        }
        Ok(SceneEmbedding(embs, None, None))
    }

    /// `n` seeds for one scene as a tensor [n, x_dim] (f32, data units).
    pub fn sample_tensor(
        &self,
        scene: &SceneEmbedding,
        n: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tensor> {
        // a factor without a module would keep its zeros: such seeds need a base seeder
        if !self.complete_model() {
            let missing: Vec<&str> = (0..self.codecs.len())
                .filter(|&i| !self.has_module(i))
                .map(|i| self.manifest.spec.factors[i].name.as_str())
                .collect();
            return Err(LearnError::Data(format!(
                "no module samples {} (left to Rand, or not in the library): draw those \
                 factors with a base seeder (`sample_over`)",
                missing.join(", ")
            )));
        }
        let x = Tensor::zeros((n, self.x_dim()), DType::F32, &self.device)?;
        self.complete(scene, x, 0, rng)
    }

    /// Runs the modules from `first` on (in sampling order) for each row of `x` [n, x_dim]
    /// (f32, data units), keeping what `x` holds for the variables of earlier modules: the
    /// rest of an assignment sampled given its first variables.
    pub fn complete(
        &self,
        scene: &SceneEmbedding,
        mut x: Tensor,
        first: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tensor> {
        for i in first..self.model.nets.len() {
            x = self.run_module(scene, &x, i, rng)?;
        }
        Ok(x)
    }

    /// `n` seeds for one scene, each a full assignment x.
    pub fn sample(
        &self,
        scene: &SceneEmbedding,
        n: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<Vec<f64>>> {
        let x = self.sample_tensor(scene, n, rng)?;
        Ok(x.to_dtype(DType::F64)?.to_vec2::<f64>()?)
    }
}

impl ModelSampler {
    /// `n` seeds for `scene` whose factors without a module (a library that does not cover
    /// the problem) come from `base`: each row is a `base` seed that the modules complete.
    pub fn sample_over(
        &self,
        emb: &SceneEmbedding,
        n: usize,
        base: &mut dyn crate::data::Seeder,
        scene: &crate::geometry::scene::Scene,
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<Vec<f64>>> {
        let dim = self.x_dim();
        let mut rows = vec![0.0f32; n * dim];
        let mut row = vec![0.0f64; dim];
        for r in 0..n {
            base.seed(scene, rng, &mut row)
                .map_err(|e| LearnError::Data(e.to_string()))?;
            for (o, v) in rows[r * dim..(r + 1) * dim].iter_mut().zip(&row) {
                *o = *v as f32;
            }
        }
        let x = Tensor::from_vec(rows, (n, dim), self.device())?;
        let x = self.complete(emb, x, 0, rng)?;
        Ok(x.to_dtype(DType::F64)?.to_vec2::<f64>()?)
    }
}

/// Hands out model seeds one at a time (for seeders that ask for one x per call), sampling
/// a batch per scene so the networks run batched and the image is embedded once per scene.
pub struct BatchedSeeds {
    sampler: ModelSampler,
    batch: usize,
    scene: Option<u64>,
    embedding: Option<SceneEmbedding>,
    queue: Vec<Vec<f64>>,
    /// Fills the factors that no module samples (`--fallback rand`), before the modules run.
    base: Option<Box<dyn crate::data::Seeder>>,
    /// Time spent in the networks, in seconds.
    pub network_s: f64,
}

impl BatchedSeeds {
    pub fn new(sampler: ModelSampler, batch: usize) -> Self {
        Self {
            base: sampler.rand_base(),
            sampler,
            batch: batch.max(1),
            scene: None,
            embedding: None,
            queue: Vec::new(),
            network_s: 0.0,
        }
    }

    /// Seeds whose factors without a module come from `base`.
    pub fn with_base(mut self, base: Box<dyn crate::data::Seeder>) -> Self {
        self.base = Some(base);
        self
    }

    /// Writes the next seed for `scene` into `out` (length x_dim).
    pub fn next(
        &mut self,
        scene: &crate::geometry::scene::Scene,
        rng: &mut ChaCha8Rng,
        out: &mut [f64],
    ) -> Result<()> {
        let t = std::time::Instant::now();
        if self.scene != Some(scene.number) {
            self.embedding = Some(self.sampler.embed(scene)?);
            self.scene = Some(scene.number);
            self.queue.clear();
        }
        if self.queue.is_empty() {
            let emb = self.embedding.as_ref().expect("embedded above");
            self.queue = match &mut self.base {
                None => self.sampler.sample(emb, self.batch, rng)?,
                Some(base) => {
                    self.sampler
                        .sample_over(emb, self.batch, base.as_mut(), scene, rng)?
                }
            };
            self.queue.reverse();
        }
        let x = self.queue.pop().expect("refilled above");
        out.copy_from_slice(&x);
        self.network_s += t.elapsed().as_secs_f64();
        Ok(())
    }
}

/// The learned seeder of `dgcs solve --seeder model` and `dgcs sample`: model seeds,
/// sampled in batches per scene.
pub struct ModelSeeder {
    pub seeds: BatchedSeeds,
}

impl ModelSeeder {
    /// Loads the model in `dir` for `plan`; `batch` seeds are sampled per network call.
    pub fn load(dir: &Path, plan: &crate::graph::Plan, batch: usize) -> Result<Self> {
        let sampler = ModelSampler::load_for_plan(dir, plan)?;
        Ok(Self {
            seeds: BatchedSeeds::new(sampler, batch),
        })
    }

    /// The factors the model's module choice leaves to Rand, by module name.
    pub fn rand_factors(&self) -> Vec<String> {
        self.seeds.sampler.dropped_factors()
    }

    /// Library modules alone (zero-shot); factors without a module are seeded by
    /// `fallback`, and without one they are an error that names them.
    pub fn from_library(
        plan: &Plan,
        reuse: &[Option<Reuse>],
        batch: usize,
        fallback: Option<Box<dyn crate::data::Seeder>>,
    ) -> Result<Self> {
        let spec = crate::learn::model_spec(plan);
        let missing: Vec<&str> = spec
            .factors
            .iter()
            .zip(reuse)
            .filter(|(_, r)| r.is_none())
            .map(|(f, _)| f.name.as_str())
            .collect();
        if !missing.is_empty() && fallback.is_none() {
            return Err(LearnError::Library(format!(
                "no module for factor(s) {}: train them (`dgcs train --library`) or \
                 seed them with `--fallback rand`",
                missing.join(", ")
            )));
        }
        let sampler = ModelSampler::from_library(plan, reuse)?;
        let mut seeds = BatchedSeeds::new(sampler, batch);
        if let (false, Some(f)) = (missing.is_empty(), fallback) {
            seeds = seeds.with_base(f);
        }
        Ok(Self { seeds })
    }
}

impl crate::data::Seeder for ModelSeeder {
    /// A network error stops the run; so does a non-finite seed, which no trained network
    /// should produce (NaN seeds would otherwise count as merely infeasible).
    fn seed(
        &mut self,
        scene: &crate::geometry::scene::Scene,
        rng: &mut ChaCha8Rng,
        out: &mut [f64],
    ) -> std::result::Result<(), crate::data::SeedError> {
        let fail = |message: String| crate::data::SeedError {
            seeder: "model".into(),
            message,
        };
        self.seeds
            .next(scene, rng, out)
            .map_err(|e| fail(e.to_string()))?;
        check_finite("model", out, scene)
    }
}

/// A seed with a non-finite coordinate is an error of `seeder`: no trained network should
/// produce one, and a NaN seed would otherwise count as merely infeasible.
pub fn check_finite(
    seeder: &str,
    x: &[f64],
    scene: &Scene,
) -> std::result::Result<(), crate::data::SeedError> {
    match x.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(crate::data::SeedError {
            seeder: seeder.into(),
            message: format!(
                "the networks produced a non-finite coordinate {i} on scene {}",
                scene.number
            ),
        }),
        None => Ok(()),
    }
}
