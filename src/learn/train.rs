//! The resumable training loop: factors one after another (each trains on the marginals of
//! the dataset, its conditioning taken from the data), `critic_steps` critic updates per
//! generator update, a checkpoint every `checkpoint_every` generator updates.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, RwLock};

use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::checkpoint::{self, Manifest};
use super::config::{RelativeCritic, TrainConfig};
use super::curves::{self, LossRow};
use super::dataset::{FactorCodec, Normalizer, TargetScale, TrainSet};
use super::nets::{latent, FactorNets, ModuleSizes, ParamInit};
use super::relation::{self, CriticChoice};
use super::spec::{FactorSpec, ModelSpec, Variant};
use super::wgan;
use super::{LearnError, Result};
use crate::geometry::scene::Scene;

/// The analytic term's features: violations of a factor's constraints for a batch.
pub trait Analytic: Sync {
    /// `x_full` [B, x_dim] (data units, f32): the generator's output in the factor's
    /// coordinates, the rest from data; `scenes` the dataset scene of each row. Returns
    /// [B, rows] with inequality rows already passed through relu, differentiable in x_full.
    fn violation(
        &self,
        factor: &FactorSpec,
        x_full: &Tensor,
        scenes: &[usize],
    ) -> candle_core::Result<Tensor>;
}

/// Frame targets ([`crate::learn::spec::FrameTarget`]) of a factor for a batch.
pub trait FrameTargets: Sync {
    /// `x_full` [B, x_dim] (data units), `scenes` the scene of each row: [B, 12·targets].
    fn frame_targets(
        &self,
        factor: &FactorSpec,
        x_full: &Tensor,
        scenes: &[&Scene],
    ) -> candle_core::Result<Tensor>;

    /// The poses the target frames have with the joints of `x_full` (forward kinematics, in
    /// the same layout as the targets), differentiable in `x_full`.
    fn frame_poses(
        &self,
        factor: &FactorSpec,
        x_full: &Tensor,
        scenes: &[&Scene],
    ) -> candle_core::Result<Tensor>;
}

/// Everything one training run needs besides the data.
pub struct TrainJob<'a> {
    /// The modules of the problem (structured); the variant decides what is trained.
    pub spec: ModelSpec,
    pub variant: Variant,
    pub config: TrainConfig,
    /// `None` trains without the analytic term (`--no-analytic`).
    pub analytic: Option<&'a dyn Analytic>,
    /// Computes the factors' frame targets; needed when any factor has one.
    pub targets: Option<&'a dyn FrameTargets>,
    /// The dataset's scenes, indexed like the data's scene indices (for frame targets).
    pub scenes: &'a [Scene],
    pub plan_hash: String,
    /// Per factor, a library module to start from (`spec` already holds its conditioning
    /// in the module's order); empty: none. Reused modules are not trained, except for
    /// `fine_tune` generator updates on this data.
    pub reuse: Vec<Option<super::library::Reuse>>,
    pub fine_tune: usize,
    /// Draws the factors that the module choice leaves to Rand, where chain fine-tuning
    /// samples a module's upstream conditioning as the run time does (None: the phase-1
    /// modules sample every earlier factor).
    pub rand: Option<&'a crate::data::RandSeeder>,
    /// Recorded in the manifest (for `dgcs library add`).
    pub problem: Option<PathBuf>,
    pub data_dir: Option<PathBuf>,
    pub out: PathBuf,
    pub progress: bool,
    /// Set (e.g. by Ctrl-C) to save a checkpoint and stop.
    pub stop: Arc<AtomicBool>,
}

/// What a finished run did.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    pub manifest: Manifest,
    /// Generator steps run by this call (0 when the model was already complete).
    pub steps_run: usize,
    pub resumed: bool,
    pub last: Vec<LossRow>,
}

/// A model's modules built in one `VarMap` (`f<i>.gen.*`, `f<i>.critic.*`).
pub struct Model {
    pub varmap: VarMap,
    pub nets: Vec<FactorNets>,
}

impl Model {
    /// Builds the modules with seeded initial weights.
    pub fn build(spec: &ModelSpec, config: &TrainConfig, device: &Device) -> Result<Self> {
        let varmap = VarMap::new();
        let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
        let mut init = ParamInit {
            varmap: &varmap,
            rng: &mut rng,
            device,
            dtype: DType::F32,
        };
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, device);
        let nets = spec
            .factors
            .iter()
            .enumerate()
            .map(|(i, f)| FactorNets::new(&mut init, vb.pp(format!("f{i}")), f, config))
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Self { varmap, nets })
    }

    /// The variables under a name prefix (one optimizer per network).
    fn vars(&self, prefix: &str) -> Vec<candle_core::Var> {
        vars_of(&self.varmap, prefix)
    }
}

/// Whether module `f` still has its critic to choose: `relative_critic: auto`, relative
/// outputs, trained here (a reused module keeps its own) and not chosen yet.
fn chooses_critic(c: &TrainConfig, f: &FactorSpec, reused: bool, m: &Manifest) -> bool {
    c.relative_critic == RelativeCritic::Auto
        && !f.relative.is_empty()
        && !reused
        && !m.critics.contains_key(&f.name)
}

/// Copies the variables of `from` under `prefix` into those of the same names in `to`.
fn copy_vars(from: &VarMap, to: &VarMap, prefix: &str) -> Result<()> {
    let src = from.data().lock().expect("varmap lock");
    let dst = to.data().lock().expect("varmap lock");
    for (name, var) in src.iter().filter(|(k, _)| k.starts_with(prefix)) {
        let target = dst.get(name).ok_or_else(|| {
            LearnError::Data(format!("no variable `{name}` in the model to copy into"))
        })?;
        target.set(var.as_tensor())?;
    }
    Ok(())
}

/// The random stream of the samples that measure a relative module's spread.
const SPREAD_STREAM: u64 = 0x5b2e_ad00 << 24;
/// Data rows whose conditioning a relative module samples on to measure its spread.
const SPREAD_ROWS: u32 = 256;

/// The variables of `varmap` under a name prefix, in name order.
fn vars_of(varmap: &VarMap, prefix: &str) -> Vec<candle_core::Var> {
    let data = varmap.data().lock().expect("varmap lock");
    let mut named: Vec<_> = data
        .iter()
        .filter(|(k, _)| k.starts_with(prefix))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    named.into_iter().map(|(_, v)| v).collect()
}

fn adam(vars: Vec<candle_core::Var>, lr: f64, c: &TrainConfig) -> Result<AdamW> {
    Ok(AdamW::new(
        vars,
        ParamsAdamW {
            lr,
            beta1: c.adam_beta1,
            beta2: c.adam_beta2,
            eps: 1e-8,
            weight_decay: 0.0,
        },
    )?)
}

/// One optimizer step on `loss`. The gradients are detached first: with candle's backward
/// graph kept (for the penalty), Adam's moments would otherwise chain every step's graph.
fn descend(opt: &mut AdamW, loss: &Tensor, vars: &[candle_core::Var]) -> Result<()> {
    let mut grads = loss.backward()?;
    for v in vars {
        if let Some(g) = grads.remove(v.as_tensor()) {
            grads.insert(v.as_tensor(), g.detach());
        }
    }
    opt.step(&grads)?;
    Ok(())
}

fn scalar(t: &Tensor) -> Result<f32> {
    Ok(t.to_dtype(DType::F32)?.to_scalar::<f32>()?)
}

/// Trains (or resumes training of) the model in `job.out` on `data`.
pub fn train(job: &TrainJob, data: &TrainSet) -> Result<TrainSummary> {
    if !wgan::second_order_works()? {
        return Err(LearnError::Data(
            "candle dropped the gradient of the gradient penalty: set \
             CANDLE_GRAD_DO_NOT_DETACH=1 in the environment, or call \
             dgcs::learn::prepare_process() at start-up"
                .into(),
        ));
    }
    let device = super::device();
    let spec = job.spec.for_variant(job.variant);
    let c = &job.config;
    if let Some(name) = c
        .factor_steps
        .keys()
        .find(|n| !spec.factors.iter().any(|f| &f.name == *n))
    {
        return Err(LearnError::Data(format!(
            "the config's `factor_steps` names `{name}`, which is no module of this model (its modules: {})",
            spec.factors
                .iter()
                .map(|f| f.name.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        )));
    }
    let mut model = Model::build(&spec, c, &device)?;
    let csv_path = job.out.join("losses.csv");
    let data_targets = spec
        .factors
        .iter()
        .map(|f| data_frame_targets(job, f, data))
        .collect::<Result<Vec<_>>>()?;
    let mut normalizer = data.normalizer.clone();
    let reuse = |i: usize| job.reuse.get(i).and_then(Option::as_ref);
    let rows_all = match spec.factors.iter().any(|f| !f.relative.is_empty()) {
        true => data.rows()?,
        false => Vec::new(),
    };
    for (i, (f, t)) in spec.factors.iter().zip(&data_targets).enumerate() {
        if reuse(i).is_some() {
            continue;
        }
        if let Some(t) = t {
            normalizer
                .targets
                .insert(f.name.clone(), TargetScale::fit(t)?);
        }
        if let Some(d) = Normalizer::fit_relative(f, &rows_all) {
            normalizer.relative.insert(f.name.clone(), d);
        }
    }

    let (manifest, resumed) = match Manifest::load(&job.out)? {
        Some(m) => {
            m.check_matches(&job.out, &job.plan_hash, &spec)?;
            m.check_config(&job.out, c)?;
            if m.variant != job.variant || m.analytic != job.analytic.is_some() {
                return Err(LearnError::Mismatch {
                    path: job.out.join(checkpoint::MANIFEST),
                    what: format!(
                        "the checkpoint was trained as {:?}{}; this run asks for {:?}{}",
                        m.variant,
                        if m.analytic {
                            ""
                        } else {
                            " without the analytic term"
                        },
                        job.variant,
                        if job.analytic.is_some() {
                            ""
                        } else {
                            " without the analytic term"
                        },
                    ),
                });
            }
            let wanted: Vec<Option<(String, usize)>> = (0..spec.factors.len())
                .map(|i| reuse(i).map(|r| (r.entry.signature_hash.clone(), job.fine_tune)))
                .collect();
            let had: Vec<Option<(String, usize)>> = (0..spec.factors.len())
                .map(|i| {
                    m.origins
                        .get(i)
                        .cloned()
                        .flatten()
                        .map(|o| (o.signature_hash, o.fine_tune))
                })
                .collect();
            if wanted != had {
                return Err(LearnError::Mismatch {
                    path: job.out.join(checkpoint::MANIFEST),
                    what: "the checkpoint reuses other library modules (or fine-tunes them \
                           for other step counts) than this run asks for; use a new --out \
                           directory"
                        .into(),
                });
            }
            checkpoint::load_weights(&job.out, &mut model.varmap)?;
            let mut m = m;
            m.config = c.clone();
            (m, true)
        }
        None => (
            {
                let mut origins = Vec::new();
                let mut module_normalizers = std::collections::BTreeMap::new();
                if job.reuse.iter().any(Option::is_some) {
                    for (i, f) in spec.factors.iter().enumerate() {
                        let origin = reuse(i).map(|r| -> Result<_> {
                            r.install(&model, i)?;
                            module_normalizers.insert(
                                f.name.clone(),
                                r.normalizer_for(f, &normalizer, job.fine_tune > 0),
                            );
                            Ok(r.origin(job.fine_tune))
                        });
                        origins.push(origin.transpose()?);
                    }
                }
                Manifest {
                    format: checkpoint::FORMAT,
                    plan_hash: job.plan_hash.clone(),
                    variant: job.variant,
                    analytic: job.analytic.is_some(),
                    sizes: spec.factors.iter().map(|f| ModuleSizes::of(f, c)).collect(),
                    spec: spec.clone(),
                    config: c.clone(),
                    normalizer,
                    steps_done: vec![0; spec.factors.len()],
                    problem: job.problem.clone(),
                    data: job.data_dir.clone(),
                    origins,
                    module_normalizers,
                    critics: Default::default(),
                    choice: None,
                    chain_rand: Vec::new(),
                }
            },
            false,
        ),
    };
    let rows = if resumed && csv_path.exists() {
        let done = &manifest.steps_done;
        curves::read_csv(&csv_path)?
            .into_iter()
            .filter(|r| done.get(r.factor).is_some_and(|&d| r.step <= d))
            .collect()
    } else {
        Vec::new()
    };

    let targets: Vec<usize> = manifest.step_targets();
    let total: usize = targets.iter().sum();
    let already: usize = manifest
        .steps_done
        .iter()
        .zip(&targets)
        .map(|(&s, &t)| s.min(t))
        .sum();
    let bar = progress_bar(job.progress, total, already);
    let names: Vec<String> = spec.factors.iter().map(|f| f.name.clone()).collect();
    let phase1 = |i: usize| c.steps_of(&names[i]).min(targets[i]);
    let first: Vec<usize> = (0..model.nets.len())
        .filter(|&i| {
            manifest.steps_done[i] < phase1(i)
                || chooses_critic(c, &spec.factors[i], reuse(i).is_some(), &manifest)
        })
        .collect();
    let chained: Vec<usize> = (0..model.nets.len())
        .filter(|&i| manifest.steps_done[i] < targets[i])
        .collect();
    let in_chain_phase = manifest.chain_began();
    let mut manifest = manifest;
    if !in_chain_phase {
        // chain fine-tuning draws upstream as the run time does: Rand where the choice made
        // after phase 1 leaves a factor to it (a choice exists only once phase 1 is done)
        manifest.chain_rand = match (&manifest.choice, job.rand) {
            (Some(choice), Some(_)) if !chained.is_empty() => choice.rand_factors.clone(),
            _ => Vec::new(),
        };
    }
    if already < total {
        // modules that train further must be chosen again
        manifest.choice = None;
    }
    let run = Run {
        job,
        data,
        model: &model,
        names: &names,
        bar: &bar,
        state: Mutex::new(RunState {
            manifest,
            rows,
            last: Vec::new(),
            steps_run: 0,
        }),
        weights: RwLock::new(()),
        targets: &targets,
        data_targets: &data_targets,
        data_rows: &rows_all,
        spec: &spec,
        halt: AtomicBool::new(false),
    };
    // Phase 1: every module on the data's marginals. Phase 2 (chain fine-tuning): the modules
    // with conditioning continue with an analytic term on conditioning sampled by the
    // upstream modules as they were at the end of phase 1 (a snapshot, so that the modules
    // stay independent and training reproduces whatever the thread timing).
    let outcome = (|| -> Result<()> {
        if !in_chain_phase {
            run.phase(&first, None)?;
        }
        if chained.is_empty() {
            return Ok(());
        }
        let frozen = Frozen::snapshot(&model, &spec, c, &run, &job.out, in_chain_phase)?;
        run.phase(&chained, Some(&frozen))
    })();
    let state = run
        .state
        .into_inner()
        .expect("no training thread panicked holding the state");
    if let Err(e) = outcome {
        bar.abandon();
        return Err(e);
    }
    save_all(
        &job.out,
        &model.varmap,
        &state.manifest,
        &state.rows,
        &names,
    )?;
    bar.finish();
    // rows of the modules' final steps, which finished in any order
    let mut last = state.last;
    last.sort_by_key(|r| r.factor);
    Ok(TrainSummary {
        manifest: state.manifest,
        steps_run: state.steps_run,
        resumed,
        last,
    })
}

/// The frame targets of every data row for factor `f` ([N, 12·targets]), computed once:
/// the data do not change during training.
fn data_frame_targets(job: &TrainJob, f: &FactorSpec, data: &TrainSet) -> Result<Option<Tensor>> {
    if f.targets.is_empty() {
        return Ok(None);
    }
    let src = job.targets.ok_or_else(|| {
        LearnError::Data(format!(
            "factor `{}` reads frame targets but the training job computes none",
            f.name
        ))
    })?;
    let n = data.len() as u32;
    let mut parts = Vec::new();
    for start in (0..n).step_by(512) {
        let rows: Vec<u32> = (start..n.min(start + 512)).collect();
        let batch = data.batch(&rows)?;
        let sc: Vec<&Scene> = batch
            .scenes
            .iter()
            .map(|&s| {
                job.scenes.get(s).ok_or_else(|| {
                    LearnError::Data(format!("data row refers to scene {s}, which the job lacks"))
                })
            })
            .collect::<Result<_>>()?;
        parts.push(src.frame_targets(f, &batch.x, &sc)?);
    }
    Ok(Some(Tensor::cat(&parts, 0)?.to_dtype(DType::F32)?))
}

/// Generator steps module `f` trains in all: its `steps` (or `factor_steps`), plus `chain_steps` of chain fine-tuning
/// when it has conditioning variables to be exposed to and the analytic term is on.
pub(crate) fn target_steps(f: &FactorSpec, c: &TrainConfig, analytic: bool) -> usize {
    if analytic && f.is_conditional() {
        c.steps_of(&f.name) + c.chain_steps
    } else {
        c.steps_of(&f.name)
    }
}

/// File of the phase-1 weights, kept in the model directory while chain fine-tuning runs,
/// so a resumed run samples the same upstream conditioning.
pub const PHASE1_WEIGHTS: &str = "phase1.safetensors";

/// The modules as they were at the end of phase 1, read-only: they sample the upstream
/// conditioning of chain fine-tuning.
pub struct Frozen {
    model: Model,
    codecs: Vec<FactorCodec>,
    /// Per module: Rand draws its variables instead (`Manifest::chain_rand`).
    by_rand: Vec<bool>,
    rand: Option<crate::data::RandSeeder>,
}

impl Frozen {
    /// Copies the phase-1 weights (saving them to [`PHASE1_WEIGHTS`]) or, on a resumed
    /// chain phase, reads them back.
    fn snapshot(
        model: &Model,
        spec: &ModelSpec,
        c: &TrainConfig,
        run: &Run,
        out: &Path,
        resumed: bool,
    ) -> Result<Self> {
        let path = out.join(PHASE1_WEIGHTS);
        let device = super::device();
        let mut copy = Model::build(spec, c, &device)?;
        if resumed {
            if !path.exists() {
                return Err(LearnError::Manifest {
                    path,
                    message: "chain fine-tuning began but its phase-1 weights are missing; \
                              train again into a new --out directory"
                        .into(),
                });
            }
            copy.varmap.load(&path).map_err(|e| LearnError::Manifest {
                path: path.clone(),
                message: format!("unreadable phase-1 weights: {e}"),
            })?;
        } else {
            run.checkpoint()?;
            let tmp = crate::files::tmp_sibling(&path);
            model.varmap.save(&tmp)?;
            std::fs::rename(&tmp, &path).map_err(super::io_err(&path))?;
            copy.varmap.load(&path).map_err(|e| LearnError::Manifest {
                path: path.clone(),
                message: format!("unreadable phase-1 weights: {e}"),
            })?;
        }
        let manifest = run.lock_state().manifest.clone();
        let codecs = spec
            .factors
            .iter()
            .map(|f| FactorCodec::new(f, manifest.normalizer_of(&f.name), &device))
            .collect::<Result<Vec<_>>>()?;
        let by_rand: Vec<bool> = spec
            .factors
            .iter()
            .map(|f| manifest.chain_rand.contains(&f.name))
            .collect();
        let rand = match by_rand.iter().any(|&b| b) {
            true => Some(run.job.rand.cloned().ok_or_else(|| {
                LearnError::Data(format!(
                    "chain fine-tuning draws {} by Rand, but the training job has no Rand seeder",
                    manifest.chain_rand.join(", ")
                ))
            })?),
            false => None,
        };
        Ok(Self {
            model: copy,
            codecs,
            by_rand,
            rand,
        })
    }

    /// `x` [B, x_dim] with the variables of modules `0..i` resampled in order, each module
    /// conditioned on the ones before it and on the rows' images; no gradient flows back.
    fn upstream(
        &self,
        i: usize,
        x: &Tensor,
        batch: (&[Option<Tensor>], &[usize]),
        trainer: &FactorTrainer,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tensor> {
        let (patches, scenes) = batch;
        let mut x = x.clone();
        let drawn = self.rand_rows(i, &x, scenes, trainer, rng)?;
        for (k, (nets, codec)) in self.model.nets.iter().zip(&self.codecs).take(i).enumerate() {
            if let (true, Some(d)) = (self.by_rand[k], &drawn) {
                x = codec.insert(&x, &codec.raw_outputs_of(d)?)?;
                continue;
            }
            let emb = patches
                .get(k)
                .and_then(Option::as_ref)
                .map(|p| nets.generator.embed(p))
                .transpose()?
                .flatten();
            let mut given = codec.given_of(&x)?;
            if !nets.spec.targets.is_empty() {
                let (src, sc) = trainer.frame_source(&nets.spec, scenes)?;
                let t = src.frame_targets(&nets.spec, &x, &sc)?;
                given = codec.with_targets(given, &t)?;
            }
            let z = latent(rng, x.dim(0)?, nets.noise_dim, nets.noise_modes, x.device())?;
            let raw = codec.decode(&nets.generate(&z, &given, emb.as_ref())?, &x)?;
            x = codec.insert(&x, &raw)?;
        }
        Ok(x.detach())
    }

    /// A Rand draw [B, x_dim] on each row's scene when a module before `i` is left to Rand.
    fn rand_rows(
        &self,
        i: usize,
        x: &Tensor,
        scenes: &[usize],
        trainer: &FactorTrainer,
        rng: &mut ChaCha8Rng,
    ) -> Result<Option<Tensor>> {
        let Some(rand) = self
            .rand
            .as_ref()
            .filter(|_| self.by_rand[..i].contains(&true))
        else {
            return Ok(None);
        };
        let (b, dim) = x.dims2()?;
        let mut rows = vec![0.0f32; b * dim];
        let mut row = vec![0.0f64; dim];
        for (r, &s) in scenes.iter().enumerate() {
            rand.draw(&trainer.scenes[s], rng, &mut row);
            for (o, v) in rows[r * dim..(r + 1) * dim].iter_mut().zip(&row) {
                *o = *v as f32;
            }
        }
        Ok(Some(Tensor::from_vec(rows, (b, dim), x.device())?))
    }
}

/// What the training threads share.
struct Run<'a> {
    job: &'a TrainJob<'a>,
    data: &'a TrainSet,
    model: &'a Model,
    names: &'a [String],
    bar: &'a indicatif::ProgressBar,
    state: Mutex<RunState>,
    /// Held shared while a module updates its weights, exclusively while a checkpoint is
    /// written: a checkpoint never holds a half-updated module.
    weights: RwLock<()>,
    /// Set when a module failed (non-finite loss): the others stop without saving, so the
    /// last good checkpoint stays.
    halt: AtomicBool,
    /// Generator steps each module trains in all (phase 1 and chain fine-tuning).
    targets: &'a [usize],
    /// Each module's frame targets of every data row ([N, 12·targets]; None without).
    data_targets: &'a [Option<Tensor>],
    /// Every data row (only when a module has relative outputs), for their relations.
    data_rows: &'a [Vec<f64>],
    /// The model's modules, to build a module afresh.
    spec: &'a ModelSpec,
}

struct RunState {
    manifest: Manifest,
    rows: Vec<LossRow>,
    last: Vec<LossRow>,
    steps_run: usize,
}

impl Run<'_> {
    /// Trains the `pending` modules side by side, one per core, each on one thread: they are
    /// independent (own data batches, own random streams), and for these small matrices
    /// candle's own threads cost more in synchronization than they gain. With `frozen`, the
    /// modules train to their full target (chain fine-tuning), else to `steps`.
    fn phase(&self, pending: &[usize], frozen: Option<&Frozen>) -> Result<()> {
        let workers = std::thread::available_parallelism()
            .map_or(1, |n| n.get())
            .min(pending.len())
            .max(1);
        let next = AtomicUsize::new(0);
        std::thread::scope(|scope| {
            let handles: Vec<_> = (0..workers)
                .map(|_| scope.spawn(|| self.worker(pending, &next, frozen)))
                .collect();
            let results: Vec<Result<()>> = handles
                .into_iter()
                .map(|h| {
                    h.join().unwrap_or_else(|_| {
                        Err(LearnError::Data("a training thread panicked".into()))
                    })
                })
                .collect();
            results.into_iter().find(|r| r.is_err()).unwrap_or(Ok(()))
        })
    }

    /// Trains modules of `pending` until none is left.
    fn worker(&self, pending: &[usize], next: &AtomicUsize, frozen: Option<&Frozen>) -> Result<()> {
        // candle reads CANDLE_GRAD_DO_NOT_DETACH once per thread: check it took on this one
        if !wgan::second_order_works()? {
            return Err(LearnError::Data(
                "candle dropped the gradient of the gradient penalty on a training thread".into(),
            ));
        }
        loop {
            let k = next.fetch_add(1, Ordering::SeqCst);
            let Some(&i) = pending.get(k) else {
                return Ok(());
            };
            let until = match frozen {
                Some(_) => self.targets[i],
                None => self
                    .job
                    .config
                    .steps_of(&self.names[i])
                    .min(self.targets[i]),
            };
            self.train_module(i, until, frozen)?;
        }
    }

    fn train_module(&self, i: usize, until: usize, frozen: Option<&Frozen>) -> Result<()> {
        let (job, c) = (self.job, &self.job.config);
        let device = super::device();
        let nets = &self.model.nets[i];
        let normalizer = self
            .lock_state()
            .manifest
            .normalizer_of(&nets.spec.name)
            .clone();
        let codec = FactorCodec::new(&nets.spec, &normalizer, &device)?
            .with_delta_critic(self.critic_of(i) == RelativeCritic::Delta);
        let gen_vars = self.model.vars(&format!("f{i}.gen."));
        let critic_vars = self.model.vars(&format!("f{i}.critic."));
        let mut opt_g = adam(gen_vars.clone(), c.lr_generator, c)?;
        let mut opt_d = adam(critic_vars.clone(), c.lr_critic, c)?;
        let factor = self.trainer(i, nets, &codec, &normalizer, frozen)?;
        let mut step = self.lock_state().manifest.steps_done[i];
        while step < until {
            if self.halt.load(Ordering::SeqCst) {
                return Ok(());
            }
            // A stream per (factor, step), so a resumed run draws what an unbroken one would.
            let mut rng =
                ChaCha8Rng::seed_from_u64(c.seed ^ ((i as u64 + 1) << 40) ^ (step as u64));
            let mut opts = Optimizers {
                gen: (&mut opt_g, &gen_vars),
                critic: (&mut opt_d, &critic_vars),
            };
            {
                let _updating = self.weights.read().expect("weights lock");
                let row = factor.step(i, step + 1, &mut rng, &mut opts)?;
                if let Some((which, value)) = row.non_finite() {
                    self.halt.store(true, Ordering::SeqCst);
                    return Err(LearnError::NonFinite {
                        factor: nets.spec.name.clone(),
                        step: step + 1,
                        which,
                        value,
                        dir: job.out.clone(),
                    });
                }
                step += 1;
                let mut st = self.lock_state();
                st.manifest.steps_done[i] = step;
                st.steps_run += 1;
                if step.is_multiple_of(c.log_every) || step == until {
                    self.bar.set_message(format!(
                        "{} W {:.3} G {:.3} φ {:.4}",
                        nets.spec.name, row.wasserstein, row.generator, row.analytic
                    ));
                    st.rows.push(row.clone());
                }
                if step == self.targets[i] {
                    st.last.push(row);
                }
            }
            self.bar.inc(1);
            let stop = job.stop.load(Ordering::SeqCst);
            if step.is_multiple_of(c.checkpoint_every) || step == until || stop {
                self.checkpoint()?;
            }
            if stop {
                return Err(LearnError::Interrupted {
                    factor: nets.spec.name.clone(),
                    step,
                    dir: job.out.clone(),
                });
            }
        }
        if frozen.is_none() && step >= until && self.chooses_critic(i) {
            return self.choose_critic(i, until, &factor, &normalizer);
        }
        Ok(())
    }

    /// The trainer of module `i` with the networks `nets` and the codec `codec`.
    fn trainer<'b>(
        &'b self,
        i: usize,
        nets: &'b FactorNets,
        codec: &'b FactorCodec,
        normalizer: &Normalizer,
        frozen: Option<&'b Frozen>,
    ) -> Result<FactorTrainer<'b>> {
        let (job, c) = (self.job, &self.job.config);
        Ok(FactorTrainer {
            index: i,
            nets,
            codec,
            data: self.data,
            config: c,
            analytic: job.analytic,
            chain: frozen
                .filter(|_| nets.spec.is_conditional())
                .map(|f| (f, i)),
            data_targets: self.data_targets[i].as_ref(),
            targets: job.targets,
            scenes: job.scenes,
            ik: match job.analytic {
                Some(_) => IkJitter::new(&nets.spec, normalizer, c.ik_noise, &super::device())?,
                None => None,
            },
        })
    }

    /// The critic module `i` trains with: a reused module's own, else the config's (under
    /// `auto`, the one chosen for it, absolute until then).
    fn critic_of(&self, i: usize) -> RelativeCritic {
        match self.job.reuse.get(i).and_then(Option::as_ref) {
            Some(r) => match r.entry.config.relative_critic {
                RelativeCritic::Delta => RelativeCritic::Delta,
                _ => RelativeCritic::Absolute,
            },
            None => self.lock_state().manifest.critic_of(&self.names[i]),
        }
    }

    fn chooses_critic(&self, i: usize) -> bool {
        let reused = self.job.reuse.get(i).is_some_and(Option::is_some);
        chooses_critic(
            &self.job.config,
            &self.model.nets[i].spec,
            reused,
            &self.lock_state().manifest,
        )
    }

    /// `relative_critic: auto` for module `i`, trained with the absolute critic: measures
    /// how far its sampled relations lie from the data's and, above
    /// [`relation::SPREAD_LIMIT`], trains a fresh module with the Δ critic beside the model,
    /// keeping the closer of the two. An interrupted Δ run leaves the absolute module and
    /// starts again on resume.
    fn choose_critic(
        &self,
        i: usize,
        until: usize,
        absolute: &FactorTrainer,
        normalizer: &Normalizer,
    ) -> Result<()> {
        let name = &self.names[i];
        let (mut choice, try_delta) = CriticChoice::after_absolute(self.spread(i, absolute)?);
        if try_delta {
            // the module as a `relative_critic: delta` run would train it: the same initial
            // weights and random streams, only the critic's view differs
            let (device, c) = (super::device(), &self.job.config);
            let fresh = Model::build(self.spec, c, &device)?;
            let nets = &fresh.nets[i];
            let codec = FactorCodec::new(&nets.spec, normalizer, &device)?.with_delta_critic(true);
            let factor = self.trainer(i, nets, &codec, normalizer, None)?;
            self.bar.inc_length(until as u64);
            let Some(rows) = self.train_beside(i, until, &factor, &fresh.varmap)? else {
                return Ok(());
            };
            if choice.with_delta(self.spread(i, &factor)?) {
                let _exclusive = self.weights.write().expect("weights lock");
                copy_vars(&fresh.varmap, &self.model.varmap, &format!("f{i}."))?;
                let mut st = self.lock_state();
                st.rows.retain(|r| r.factor != i);
                st.last.retain(|r| r.factor != i);
                st.last.extend(rows.last().cloned());
                st.rows.extend(rows);
            }
        }
        self.lock_state()
            .manifest
            .critics
            .insert(name.clone(), choice);
        self.checkpoint()
    }

    /// Trains module `i`'s fresh networks in `varmap` (not the model's) for `until` steps on
    /// the streams of training proper, without checkpoints; their logged loss rows, or None
    /// when another module failed.
    fn train_beside(
        &self,
        i: usize,
        until: usize,
        factor: &FactorTrainer,
        varmap: &VarMap,
    ) -> Result<Option<Vec<LossRow>>> {
        let c = &self.job.config;
        let gen_vars = vars_of(varmap, &format!("f{i}.gen."));
        let critic_vars = vars_of(varmap, &format!("f{i}.critic."));
        let mut opt_g = adam(gen_vars.clone(), c.lr_generator, c)?;
        let mut opt_d = adam(critic_vars.clone(), c.lr_critic, c)?;
        let mut rows = Vec::new();
        for step in 0..until {
            if self.halt.load(Ordering::SeqCst) {
                return Ok(None);
            }
            if self.job.stop.load(Ordering::SeqCst) {
                return Err(LearnError::Interrupted {
                    factor: self.names[i].clone(),
                    step,
                    dir: self.job.out.clone(),
                });
            }
            let mut rng =
                ChaCha8Rng::seed_from_u64(c.seed ^ ((i as u64 + 1) << 40) ^ (step as u64));
            let mut opts = Optimizers {
                gen: (&mut opt_g, &gen_vars),
                critic: (&mut opt_d, &critic_vars),
            };
            let row = factor.step(i, step + 1, &mut rng, &mut opts)?;
            if let Some((which, value)) = row.non_finite() {
                self.halt.store(true, Ordering::SeqCst);
                return Err(LearnError::NonFinite {
                    factor: self.names[i].clone(),
                    step: step + 1,
                    which,
                    value,
                    dir: self.job.out.clone(),
                });
            }
            if (step + 1).is_multiple_of(c.log_every) || step + 1 == until {
                rows.push(row);
            }
            self.lock_state().steps_run += 1;
            self.bar.inc(1);
        }
        Ok(Some(rows))
    }

    /// [`relation::relation_spread`] of module `i`'s samples on the conditioning of
    /// [`SPREAD_ROWS`] data rows (a fixed draw), against every data row's relations.
    fn spread(&self, i: usize, factor: &FactorTrainer) -> Result<f64> {
        let n = self.data.len() as u32;
        let mut rng = ChaCha8Rng::seed_from_u64(self.job.config.seed ^ SPREAD_STREAM ^ i as u64);
        let rows: Vec<u32> = (0..SPREAD_ROWS).map(|_| rng.random_range(0..n)).collect();
        let batch = self.data.batch(&rows)?;
        let given = factor.conditioning(&batch.x, Some(&rows), &batch.scenes)?;
        let emb = batch
            .patches_of(i)
            .map(|p| factor.nets.generator.embed(p))
            .transpose()?
            .flatten();
        let (_, raw) = factor.fake(&mut rng, &given, &batch.x, emb.as_ref())?;
        let x = factor
            .codec
            .insert(&batch.x, &raw)?
            .to_dtype(DType::F64)?
            .to_vec2::<f64>()?;
        relation::relation_spread(&factor.nets.spec, &x, self.data_rows).ok_or_else(|| {
            LearnError::Data(format!(
                "factor `{}` has relative outputs but no data rows to measure them on",
                self.names[i]
            ))
        })
    }

    fn lock_state(&self) -> std::sync::MutexGuard<'_, RunState> {
        self.state.lock().expect("training state lock")
    }

    /// Writes every module's weights and the manifest, unless a module has failed.
    fn checkpoint(&self) -> Result<()> {
        let _exclusive = self.weights.write().expect("weights lock");
        if self.halt.load(Ordering::SeqCst) {
            return Ok(());
        }
        let st = self.lock_state();
        save_all(
            &self.job.out,
            &self.model.varmap,
            &st.manifest,
            &st.rows,
            self.names,
        )
    }
}

fn save_all(
    out: &Path,
    varmap: &VarMap,
    manifest: &Manifest,
    rows: &[LossRow],
    names: &[String],
) -> Result<()> {
    checkpoint::save(out, varmap, manifest)?;
    // modules train side by side: their rows arrive interleaved
    let mut rows = rows.to_vec();
    rows.sort_by_key(|r| (r.factor, r.step));
    curves::write_csv(&out.join("losses.csv"), &rows)?;
    curves::plot_png(&out.join("losses.png"), &rows, names)
}

fn progress_bar(show: bool, total: usize, done: usize) -> indicatif::ProgressBar {
    if !show {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new(total as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps (eta {eta}) {msg}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    bar.set_position(done as u64);
    bar
}

impl LossRow {
    fn non_finite(&self) -> Option<(&'static str, f32)> {
        [
            ("critic loss", self.critic),
            ("generator loss", self.generator),
            ("gradient penalty", self.penalty),
            ("analytic term", self.analytic),
            ("mode-covering term", self.cover),
        ]
        .into_iter()
        .find(|(_, v)| !v.is_finite())
    }
}

/// Each network's optimizer with the variables it updates.
struct Optimizers<'a> {
    gen: (&'a mut AdamW, &'a [candle_core::Var]),
    critic: (&'a mut AdamW, &'a [candle_core::Var]),
}

/// One factor's networks and data for its update steps.
struct FactorTrainer<'a> {
    /// The module's index in the model.
    index: usize,
    nets: &'a FactorNets,
    codec: &'a FactorCodec,
    data: &'a TrainSet,
    config: &'a TrainConfig,
    analytic: Option<&'a dyn Analytic>,
    /// In chain fine-tuning: the phase-1 snapshot and this module's index in it.
    chain: Option<(&'a Frozen, usize)>,
    data_targets: Option<&'a Tensor>,
    targets: Option<&'a dyn FrameTargets>,
    scenes: &'a [Scene],
    /// How the inverse-kinematics augmentation moves the data's joints (None: off).
    ik: Option<IkJitter>,
}

/// Per coordinate of x: the Gaussian step of the inverse-kinematics augmentation (zero off
/// the targets' joints) and the data's range it stays in, [1, x_dim] each.
struct IkJitter {
    scale: Tensor,
    lo: Tensor,
    hi: Tensor,
}

impl IkJitter {
    /// None when the factor reads no frame targets or the augmentation is off.
    fn new(
        f: &FactorSpec,
        norm: &super::dataset::Normalizer,
        noise: f64,
        device: &Device,
    ) -> Result<Option<Self>> {
        if f.targets.is_empty() || noise <= 0.0 {
            return Ok(None);
        }
        let n = norm.mean.len();
        let mut scale = vec![0f32; n];
        let mut lo = vec![f32::MIN; n];
        let mut hi = vec![f32::MAX; n];
        for t in &f.targets {
            let slot = f.outputs.iter().find(|s| s.offset == t.q).ok_or_else(|| {
                LearnError::Data(format!(
                    "frame target `{}` of factor `{}` is moved by joints it does not sample",
                    t.name, f.name
                ))
            })?;
            for i in slot.offset..slot.offset + slot.dim {
                scale[i] = (noise * f64::from(norm.std[i])) as f32;
                lo[i] = norm.min[i];
                hi[i] = norm.max[i];
            }
        }
        let row = |v: Vec<f32>| Tensor::from_vec(v, (1, n), device);
        Ok(Some(Self {
            scale: row(scale)?,
            lo: row(lo)?,
            hi: row(hi)?,
        }))
    }

    /// `x` with the targets' joints moved at random, inside the data's range.
    fn jitter(&self, x: &Tensor, rng: &mut ChaCha8Rng) -> Result<Tensor> {
        let (b, n) = x.dims2()?;
        let eps: Vec<f32> = (0..b * n)
            .map(|_| rng.sample::<f32, _>(rand_distr::StandardNormal))
            .collect();
        let eps = Tensor::from_vec(eps, (b, n), x.device())?;
        Ok((x + eps.broadcast_mul(&self.scale)?)?
            .broadcast_maximum(&self.lo)?
            .broadcast_minimum(&self.hi)?)
    }
}

impl FactorTrainer<'_> {
    /// The module's conditioning as the networks read it: the conditioning variables of `x`,
    /// then the frame targets (those of the data rows `rows` when `x` holds them unchanged,
    /// else computed from `x` on the scenes).
    fn conditioning(&self, x: &Tensor, rows: Option<&[u32]>, scenes: &[usize]) -> Result<Tensor> {
        let given = self.codec.given_of(x)?;
        if self.nets.spec.targets.is_empty() {
            return Ok(given);
        }
        let t = match (rows, self.data_targets) {
            (Some(r), Some(all)) => all.index_select(&Tensor::new(r, x.device())?, 0)?,
            _ => {
                let (src, sc) = self.frame_source(&self.nets.spec, scenes)?;
                src.frame_targets(&self.nets.spec, x, &sc)?
            }
        };
        Ok(self.codec.with_targets(given, &t)?)
    }

    /// What computes module `f`'s frame targets, and the scenes of the dataset rows `scenes`.
    fn frame_source(
        &self,
        f: &FactorSpec,
        scenes: &[usize],
    ) -> Result<(&dyn FrameTargets, Vec<&Scene>)> {
        let src = self.targets.ok_or_else(|| {
            LearnError::Data(format!(
                "factor `{}` reads frame targets but none can be computed",
                f.name
            ))
        })?;
        Ok((src, scenes.iter().map(|&s| &self.scenes[s]).collect()))
    }

    fn sample_rows(&self, rng: &mut ChaCha8Rng) -> Vec<u32> {
        let n = self.data.len() as u32;
        (0..self.config.batch_size)
            .map(|_| rng.random_range(0..n))
            .collect()
    }

    /// Generator output for a batch: (fake as the critic reads it, fake in data units).
    /// `x`: the rows the conditioning `given` was read from.
    fn fake(
        &self,
        rng: &mut ChaCha8Rng,
        given: &Tensor,
        x: &Tensor,
        emb: Option<&Tensor>,
    ) -> Result<(Tensor, Tensor)> {
        let b = given.dim(0)?;
        let z = latent(
            rng,
            b,
            self.nets.noise_dim,
            self.nets.noise_modes,
            given.device(),
        )?;
        let raw = self.codec.decode(&self.nets.generate(&z, given, emb)?, x)?;
        Ok((self.codec.critic_view(&raw, x)?, raw))
    }

    /// The inverse-kinematics augmentation: the data rows' target joints moved at random,
    /// their frames' poses (forward kinematics) given as the targets, and the mean squared
    /// distance between those and the poses the generator's joints reach.
    fn ik_term(
        &self,
        jitter: &IkJitter,
        x: &Tensor,
        scenes: &[usize],
        emb: Option<&Tensor>,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tensor> {
        let (src, sc) = self.frame_source(&self.nets.spec, scenes)?;
        let moved = jitter.jitter(x, rng)?;
        let wanted = src
            .frame_poses(&self.nets.spec, &moved, &sc)?
            .to_dtype(DType::F32)?
            .detach();
        let given = self.codec.with_targets(self.codec.given_of(x)?, &wanted)?;
        let (_, raw) = self.fake(rng, &given, x, emb)?;
        let reached = src
            .frame_poses(&self.nets.spec, &self.codec.insert(x, &raw)?, &sc)?
            .to_dtype(DType::F32)?;
        Ok((reached - wanted)?.sqr()?.sum(1)?.mean_all()?)
    }

    /// The mode-covering term on the data rows `x` ([`wgan::cover_term`]): `cover_samples`
    /// samples per row on the row's conditioning `given`, one block per noise category.
    fn cover_term(
        &self,
        x: &Tensor,
        given: &Tensor,
        emb: Option<&Tensor>,
        rng: &mut ChaCha8Rng,
    ) -> Result<Tensor> {
        let k = self.config.cover_samples;
        let z = super::nets::latent_blocks(
            rng,
            given.dim(0)?,
            k,
            self.nets.noise_dim,
            self.nets.noise_modes,
            given.device(),
        )?;
        let given_k = given.repeat((k, 1))?;
        let emb_k = emb.map(|e| e.repeat((k, 1))).transpose()?;
        let x_k = x.repeat((k, 1))?;
        let raw = self
            .codec
            .decode(&self.nets.generate(&z, &given_k, emb_k.as_ref())?, &x_k)?;
        let fakes = self.codec.critic_view(&raw, &x_k)?;
        let real = self.codec.critic_input_of(x)?;
        Ok(wgan::cover_term(&real, &fakes, k)?)
    }

    /// `critic_steps` critic updates, then one generator update.
    fn step(
        &self,
        factor: usize,
        step: usize,
        rng: &mut ChaCha8Rng,
        opts: &mut Optimizers,
    ) -> Result<LossRow> {
        let c = self.config;
        let mut critic = None;
        for _ in 0..c.critic_steps {
            let rows = self.sample_rows(rng);
            let batch = self.data.batch(&rows)?;
            let given = self.conditioning(&batch.x, Some(&rows), &batch.scenes)?;
            let real = self.codec.critic_input_of(&batch.x)?;
            let p = batch.patches_of(self.index);
            let g_emb = p
                .map(|p| self.nets.generator.embed(p))
                .transpose()?
                .flatten();
            let (fake, _) = self.fake(rng, &given, &batch.x, g_emb.as_ref())?;
            let fake = fake.detach();
            let d_emb = p.map(|p| self.nets.critic.embed(p)).transpose()?.flatten();
            let mix: Vec<f32> = (0..real.dim(0)?).map(|_| rng.random::<f32>()).collect();
            let mix = Tensor::from_vec(mix, (real.dim(0)?, 1), real.device())?;
            let loss = wgan::critic_loss(
                self.nets,
                &real,
                &fake,
                &given,
                d_emb.as_ref(),
                &mix,
                c.lambda,
            )?;
            descend(opts.critic.0, &loss.total, opts.critic.1)?;
            critic = Some(loss);
        }
        let critic = critic.expect("critic_steps >= 1");

        let rows = self.sample_rows(rng);
        let batch = self.data.batch(&rows)?;
        let given = self.conditioning(&batch.x, Some(&rows), &batch.scenes)?;
        let p = batch.patches_of(self.index);
        let g_emb = p
            .map(|p| self.nets.generator.embed(p))
            .transpose()?
            .flatten();
        let d_emb = p
            .map(|p| self.nets.critic.embed(p).map(|e| e.map(|e| e.detach())))
            .transpose()?
            .flatten();
        let (fake, raw) = self.fake(rng, &given, &batch.x, g_emb.as_ref())?;
        let analytic = match self.analytic {
            Some(a) if !self.nets.spec.constraints.is_empty() => {
                let x_full = self.codec.insert(&batch.x, &raw)?;
                let v = a.violation(&self.nets.spec, &x_full, &batch.scenes)?;
                Some(wgan::analytic_term(&v.to_dtype(DType::F32)?)?)
            }
            _ => None,
        };
        // Chain fine-tuning: the same rows with every earlier module's variables sampled by
        // the snapshot, so the module learns to satisfy its constraints on the conditioning it
        // gets at run time (the critic knows only the data's, so only the analytic term).
        let chain = match (self.analytic, self.chain) {
            (Some(a), Some((frozen, i))) => {
                let x_chain =
                    frozen.upstream(i, &batch.x, (&batch.patches, &batch.scenes), self, rng)?;
                let given_c = self.conditioning(&x_chain, None, &batch.scenes)?;
                let (_, raw_c) = self.fake(rng, &given_c, &x_chain, g_emb.as_ref())?;
                let x_full = self.codec.insert(&x_chain, &raw_c)?;
                let v = a.violation(&self.nets.spec, &x_full, &batch.scenes)?;
                Some(wgan::analytic_term(&v.to_dtype(DType::F32)?)?)
            }
            _ => None,
        };
        let ik = match &self.ik {
            Some(jitter) => {
                Some(self.ik_term(jitter, &batch.x, &batch.scenes, g_emb.as_ref(), rng)?)
            }
            None => None,
        };
        let analytic_sum = [&analytic, &chain, &ik].into_iter().flatten().try_fold(
            None::<Tensor>,
            |acc, t| -> Result<Option<Tensor>> {
                Ok(Some(match acc {
                    Some(a) => (a + t)?,
                    None => t.clone(),
                }))
            },
        )?;
        // Not for a module with relative outputs: with the term, Handover's `tr|tl` kept its
        // samples spread in rotation (analytic term 0.19 after 400 steps, 0.0005 without),
        // and its Δ takes a few equivalent values, so there is no mode to lose
        // (docs/learning.md, "The second grasp relative to the first").
        let cover = if c.cover > 0.0 && self.nets.spec.relative.is_empty() {
            Some(self.cover_term(&batch.x, &given, g_emb.as_ref(), rng)?)
        } else {
            None
        };
        let mut loss = wgan::generator_loss(
            self.nets,
            &fake,
            &given,
            d_emb.as_ref(),
            analytic_sum.as_ref(),
            c.beta,
        )?;
        if let Some(t) = &cover {
            loss = (loss + (t * c.cover)?)?;
        }
        descend(opts.gen.0, &loss, opts.gen.1)?;
        let mut ik_value = ik.as_ref().map(scalar).transpose()?.unwrap_or(0.0);
        // further generator updates on the inverse-kinematics augmentation alone: a fraction
        // of a full step's cost (no critic, no penalty), they teach the arm's inverse
        // kinematics around the data without adding data
        if let Some(jitter) = &self.ik {
            for _ in 0..c.ik_updates {
                let rows = self.sample_rows(rng);
                let batch = self.data.batch(&rows)?;
                let emb = batch
                    .patches_of(self.index)
                    .map(|p| self.nets.generator.embed(p))
                    .transpose()?
                    .flatten();
                let term = self.ik_term(jitter, &batch.x, &batch.scenes, emb.as_ref(), rng)?;
                ik_value = scalar(&term)?;
                descend(opts.gen.0, &(term * c.beta)?, opts.gen.1)?;
            }
        }
        Ok(LossRow {
            factor,
            step,
            critic: scalar(&critic.total)?,
            wasserstein: scalar(&critic.wasserstein)?,
            penalty: scalar(&critic.penalty)?,
            generator: scalar(&loss)?,
            analytic: analytic.as_ref().map(scalar).transpose()?.unwrap_or(0.0),
            chain: chain.as_ref().map(scalar).transpose()?.unwrap_or(0.0),
            ik: ik_value,
            cover: cover.as_ref().map(scalar).transpose()?.unwrap_or(0.0),
        })
    }
}
