//! A library of trained modules: one directory per module, each with its factor signature,
//! its weights, the scaling its networks were trained with, its provenance and its losses.
//! Any problem whose factor has the same signature can use the module without training
//! (docs/reuse.md).
//!
//! A module is stored in a layout of its own: its outputs at offsets `0..`, then its
//! conditioning, in the order its networks read them; [`Reuse`] maps it onto a problem.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::checkpoint::{self, Manifest};
use super::config::TrainConfig;
use super::curves;
use super::dataset::Normalizer;
use super::signature::{self, FactorSignature, RobotIdentity};
use super::spec::{FactorSpec, FrameTarget, Slot, Variant};
use super::train::Model;
use super::{io_err, LearnError, Result};
use crate::check::problem::VarId;
use crate::graph::Plan;

pub const ENTRY_MANIFEST: &str = "module.json";
pub const ENTRY_WEIGHTS: &str = "module.safetensors";
pub const ENTRY_LOSSES: &str = "losses.csv";
/// Version of `module.json`.
pub const ENTRY_FORMAT: u32 = 1;
/// The key of a module's frame-target scaling in its own normalizer.
const MODULE_KEY: &str = "module";

/// Where a module came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The problem name and file it was trained on.
    pub problem: String,
    pub problem_file: Option<PathBuf>,
    /// The model directory and training data it came from.
    pub model: PathBuf,
    pub data: Option<PathBuf>,
    /// The factor's name in that problem, e.g. `q1|t`.
    pub factor: String,
    /// Generator updates it had.
    pub steps: usize,
    pub variant: Variant,
    pub analytic: bool,
}

/// One library module, as `module.json` holds it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModuleEntry {
    pub format: u32,
    pub signature_hash: String,
    pub signature: Value,
    /// In the module's own layout (outputs, then conditioning, from offset 0).
    pub spec: FactorSpec,
    /// The canonical text of each frame target's constraint, in the module's target order.
    pub target_keys: Vec<String>,
    /// The training configuration (the network architecture must match where it is used).
    pub config: TrainConfig,
    /// Mean, spread and range of the module's coordinates in its own layout.
    pub normalizer: Normalizer,
    pub provenance: Provenance,
}

/// What a model's module records when it came from a library.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModuleOrigin {
    /// The library entry's directory.
    pub entry: PathBuf,
    pub signature_hash: String,
    pub provenance: Provenance,
    /// Generator updates run on this problem's data after reuse (0: used as it was).
    pub fine_tune: usize,
}

/// Settings of the network architecture: a module can be combined with others only where
/// these agree.
fn architecture(
    c: &TrainConfig,
) -> (
    Vec<usize>,
    usize,
    usize,
    usize,
    usize,
    u64,
    super::config::ArmInputs,
) {
    (
        c.hidden.clone(),
        c.noise_dim,
        c.noise_modes,
        c.patch,
        c.embedding,
        c.leaky_slope.to_bits(),
        c.arm_inputs,
    )
}

/// The first architecture setting two configs differ in.
pub fn architecture_difference(a: &TrainConfig, b: &TrainConfig) -> Option<String> {
    if architecture(a) == architecture(b) {
        return None;
    }
    let d = |what: &str, x: String, y: String| Some(format!("architecture {what}: {x} vs {y}"));
    if a.hidden != b.hidden {
        return d(
            "hidden",
            format!("{:?}", a.hidden),
            format!("{:?}", b.hidden),
        );
    }
    if a.noise_dim != b.noise_dim || a.noise_modes != b.noise_modes {
        return d(
            "noise",
            format!("{}+{}", a.noise_dim, a.noise_modes),
            format!("{}+{}", b.noise_dim, b.noise_modes),
        );
    }
    if a.patch != b.patch || a.embedding != b.embedding {
        return d(
            "image encoder",
            format!("patch {} embedding {}", a.patch, a.embedding),
            format!("patch {} embedding {}", b.patch, b.embedding),
        );
    }
    if a.arm_inputs != b.arm_inputs {
        return d(
            "arm_inputs",
            format!("{:?}", a.arm_inputs).to_lowercase(),
            format!("{:?}", b.arm_inputs).to_lowercase(),
        );
    }
    d(
        "leaky slope",
        a.leaky_slope.to_string(),
        b.leaky_slope.to_string(),
    )
}

/// An opened library.
pub struct Library {
    pub dir: PathBuf,
    /// Entry directories and their modules, by directory name. Several modules may share
    /// a signature (the same factor trained on different problems or layouts).
    pub entries: Vec<(PathBuf, ModuleEntry)>,
}

/// A library module matched to a factor of a problem.
#[derive(Debug, Clone)]
pub struct Reuse {
    pub entry_dir: PathBuf,
    pub entry: ModuleEntry,
    /// The problem's conditioning variables in the module's input order.
    pub given: Vec<VarId>,
    /// For each of the module's frame targets, the index of the problem factor's target.
    pub targets: Vec<usize>,
    /// Collision bodies of the factor that the module was not trained to avoid (objects at
    /// their start, shown by the depth channel; the projection enforces them).
    pub extra_bodies: Vec<String>,
    /// Objects the factor's obstacle channel draws at sampled poses (`box_a at pa`) that
    /// the module was trained without, in its image and as collision bodies.
    pub placed: Vec<String>,
    /// Where the library chose among modules of one signature by data: the fraction of it
    /// this module's training range covers ([`Reuse::coverage`]).
    pub coverage: Option<f64>,
}

/// What the library offers one factor of a problem.
#[derive(Debug, Clone)]
pub struct FactorMatch {
    pub factor: usize,
    pub name: String,
    pub reuse: Option<Reuse>,
    /// Without a match: the closest module (fewest differing signature entries) and the
    /// first difference to it.
    pub closest: Option<(PathBuf, String)>,
    /// The other modules of the same signature that were not chosen.
    pub alternatives: Vec<Reuse>,
}

fn manifest_err(path: &Path, message: impl Into<String>) -> LearnError {
    LearnError::Manifest {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

impl Library {
    /// Reads every entry of `dir` (a missing directory is an empty library). A corrupt
    /// entry is an error that names its file.
    pub fn open(dir: &Path) -> Result<Library> {
        let mut entries = Vec::new();
        if dir.exists() {
            let mut dirs: Vec<PathBuf> = std::fs::read_dir(dir)
                .map_err(io_err(dir))?
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_dir())
                .collect();
            dirs.sort();
            for d in dirs {
                entries.push((d.clone(), read_entry(&d)?));
            }
        }
        Ok(Library {
            dir: dir.to_path_buf(),
            entries,
        })
    }

    /// Matches every factor of `plan` against the library. Where several modules share the
    /// factor's signature, the one whose training range covers the most of `data` (solved
    /// instances of this problem, in its layout) serves it, ties and no data to the first
    /// in directory order ([`Reuse::coverage`]; with data every module gets its coverage,
    /// also one alone in its signature). An entry whose stored spec does not fit the
    /// signature it claims (a hand-edited or corrupt `module.json`) is an error naming its
    /// file.
    pub fn match_plan(
        &self,
        plan: &Plan,
        robots: &[RobotIdentity],
        data: Option<&[Vec<f64>]>,
    ) -> Result<Vec<FactorMatch>> {
        let specs = super::model_spec(plan);
        (0..plan.factors.len())
            .map(|i| {
                let spec = &specs.factors[i];
                let mut m = self.match_factor(plan, robots, spec, i);
                for r in m.reuse.iter().chain(&m.alternatives) {
                    r.check_fits(spec)?;
                }
                if let Some(rows) = data {
                    let mut all: Vec<Reuse> = m.reuse.take().into_iter().collect();
                    all.append(&mut m.alternatives);
                    for r in &mut all {
                        r.coverage = Some(r.coverage(plan, spec, rows));
                    }
                    // the most covering first; the sort is stable, so ties keep their order
                    all.sort_by(|a, b| b.coverage.unwrap().total_cmp(&a.coverage.unwrap()));
                    let mut all = all.into_iter();
                    m.reuse = all.next();
                    m.alternatives = all.collect();
                }
                Ok(m)
            })
            .collect()
    }

    fn match_factor(
        &self,
        plan: &Plan,
        robots: &[RobotIdentity],
        spec: &FactorSpec,
        i: usize,
    ) -> FactorMatch {
        let f = &plan.factors[i];
        let declared = signature::factor_signature(plan, robots, i, &f.conditioning);
        let mut found: Vec<Reuse> = Vec::new();
        // the exact signature first, then without the image-visible extra bodies; every
        // module of the first signature that matches is a candidate
        'search: for relax in [false, true] {
            for order in signature::given_orders(&f.conditioning) {
                let sig = if relax {
                    signature::relaxed_signature(plan, robots, i, &order)
                } else {
                    signature::factor_signature(plan, robots, i, &order)
                };
                if relax && sig.dropped.is_empty() && sig.placed_dropped.is_empty() {
                    break 'search;
                }
                for (dir, e) in &self.entries {
                    if e.signature_hash != sig.hash || e.signature != sig.value {
                        continue;
                    }
                    if let Some(targets) = target_map(spec, &sig, &e.target_keys) {
                        found.push(Reuse {
                            entry_dir: dir.clone(),
                            entry: e.clone(),
                            given: order.clone(),
                            targets,
                            extra_bodies: sig.dropped.clone(),
                            placed: sig.placed_dropped.clone(),
                            coverage: None,
                        });
                    }
                }
                if !found.is_empty() {
                    break 'search;
                }
            }
        }
        let mut found = found.into_iter();
        let reuse = found.next();
        let closest = if reuse.is_some() {
            None
        } else {
            self.entries
                .iter()
                .min_by_key(|(_, e)| signature::dissimilarity(&e.signature, &declared.value))
                .and_then(|(dir, e)| {
                    signature::first_difference(&e.signature, &declared.value)
                        .map(|d| (dir.clone(), d))
                })
        };
        FactorMatch {
            factor: i,
            name: spec.name.clone(),
            reuse,
            closest,
            alternatives: found.collect(),
        }
    }

    /// Adds every module of the trained model in `model_dir` (trained for `plan`) to the
    /// library at `lib`. A module of a signature the library already holds from the same
    /// model is not added again; one from another model is added beside it (the library
    /// chooses between them per problem, [`Library::match_plan`]), unless `replace`, which
    /// removes the modules of that signature first. Returns, per module, its entry
    /// directory and what happened.
    pub fn add_model(
        lib: &Path,
        model_dir: &Path,
        plan: &Plan,
        replace: bool,
    ) -> Result<Vec<(PathBuf, Added)>> {
        let m = Manifest::load(model_dir)?.ok_or_else(|| {
            manifest_err(
                &model_dir.join(checkpoint::MANIFEST),
                "no trained model here (run `dgcs train` first)",
            )
        })?;
        if m.variant != Variant::Structured {
            return Err(manifest_err(
                &model_dir.join(checkpoint::MANIFEST),
                "only structured models have one module per factor; a joint model cannot \
                 go into a library",
            ));
        }
        let expected = super::model_spec(plan).with_arm_inputs(m.config.arm_inputs);
        m.check_matches(model_dir, &plan.hash(), &expected)?;
        let robots = RobotIdentity::of_problem(&plan.problem)?;
        let weights_path = model_dir.join(checkpoint::WEIGHTS);
        let weights = candle_core::safetensors::load(&weights_path, &Device::Cpu)
            .map_err(|e| manifest_err(&weights_path, format!("unreadable weights: {e}")))?;
        let losses_path = model_dir.join("losses.csv");
        let losses = if losses_path.exists() {
            curves::read_csv(&losses_path)?
        } else {
            Vec::new()
        };
        std::fs::create_dir_all(lib).map_err(io_err(lib))?;
        // what the library holds, with the modules this call adds (two factors of one
        // problem may share a signature: two_boxes' grasps)
        let mut existing = Library::open(lib)?;
        let steps = m.step_targets();
        let mut added = Vec::new();
        for (i, f) in m.spec.factors.iter().enumerate() {
            if m.steps_done[i] < steps[i] {
                return Err(manifest_err(
                    &model_dir.join(checkpoint::MANIFEST),
                    format!(
                        "module `{}` is not fully trained ({} of {} steps): finish \
                         `dgcs train` first",
                        f.name, m.steps_done[i], steps[i]
                    ),
                ));
            }
            // the signature is the problem factor's, whatever the module reads of it
            let given: Vec<VarId> = if f.given.is_empty() {
                plan.factors[i].conditioning.clone()
            } else {
                f.given
                    .iter()
                    .map(|s| var_at(plan, s))
                    .collect::<Result<_>>()?
            };
            let sig = signature::factor_signature(plan, &robots, i, &given);
            let spec_local = local_spec(f);
            let keys = f
                .targets
                .iter()
                .map(|t| key_of(&sig, t.constraint))
                .collect::<Result<Vec<_>>>()?;
            let norm = local_normalizer(m.normalizer_of(&f.name), f);
            let provenance = match m.origins.get(i).cloned().flatten() {
                Some(o) if o.fine_tune == 0 => o.provenance,
                _ => Provenance {
                    problem: plan.problem.name.clone(),
                    problem_file: m.problem.clone(),
                    model: std::fs::canonicalize(model_dir)
                        .unwrap_or_else(|_| model_dir.to_path_buf()),
                    data: m.data.clone(),
                    factor: f.name.clone(),
                    steps: m.steps_done[i],
                    variant: m.variant,
                    analytic: m.analytic,
                },
            };
            let entry = ModuleEntry {
                format: ENTRY_FORMAT,
                signature_hash: sig.hash.clone(),
                signature: sig.value.clone(),
                spec: spec_local,
                target_keys: keys,
                config: m.config_of(&f.name),
                normalizer: norm,
                provenance,
            };
            let prefix = format!("f{i}.");
            let tensors: HashMap<String, Tensor> = weights
                .iter()
                .filter_map(|(k, t)| k.strip_prefix(&prefix).map(|s| (s.to_string(), t.clone())))
                .collect();
            if tensors.is_empty() {
                return Err(manifest_err(
                    &weights_path,
                    format!("no weights for module {i} (`{}`)", f.name),
                ));
            }
            let rows: Vec<curves::LossRow> = losses
                .iter()
                .filter(|r| r.factor == i)
                .map(|r| curves::LossRow {
                    factor: 0,
                    ..r.clone()
                })
                .collect();
            let same_signature = |e: &ModuleEntry| e.signature_hash == entry.signature_hash;
            let ours = |d: &PathBuf| {
                added
                    .iter()
                    .any(|(a, k): &(PathBuf, Added)| a == d && *k != Added::Kept)
            };
            // the same signature from the same model (again, or a second factor of it)
            let kept = existing.entries.iter().find(|(d, e)| {
                same_signature(e)
                    && (ours(d) || (!replace && e.provenance.model == entry.provenance.model))
            });
            let written = match kept {
                Some((dir, _)) => (dir.clone(), Added::Kept),
                None => {
                    let old: Vec<PathBuf> = existing
                        .entries
                        .iter()
                        .filter(|(_, e)| replace && same_signature(e))
                        .map(|(d, _)| d.clone())
                        .collect();
                    for dir in &old {
                        std::fs::remove_dir_all(dir).map_err(io_err(dir))?;
                    }
                    existing.entries.retain(|(d, _)| !old.contains(d));
                    let kind = if old.is_empty() {
                        Added::New
                    } else {
                        Added::Replaced
                    };
                    (write_entry(lib, &entry, &tensors, &rows)?, kind)
                }
            };
            if written.1 != Added::Kept {
                existing.entries.push((written.0.clone(), entry));
            }
            added.push(written);
        }
        Ok(added)
    }
}

/// What `add_model` did with one module.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Added {
    New,
    /// A module of the same signature from the same model was already there and stays.
    Kept,
    /// The modules of the same signature were replaced.
    Replaced,
}

/// Writes one entry (weights, losses, then the manifest, each atomically) in a new
/// directory named after its problem and factor.
fn write_entry(
    lib: &Path,
    entry: &ModuleEntry,
    tensors: &HashMap<String, Tensor>,
    losses: &[curves::LossRow],
) -> Result<PathBuf> {
    let base = format!(
        "{}-{}",
        crate::files::safe_stem(&entry.provenance.problem),
        crate::files::safe_stem(&entry.provenance.factor)
    );
    for k in 0.. {
        let dir = lib.join(if k == 0 {
            base.clone()
        } else {
            format!("{base}-{k}")
        });
        if dir.exists() {
            continue;
        }
        std::fs::create_dir_all(&dir).map_err(io_err(&dir))?;
        let w = dir.join(ENTRY_WEIGHTS);
        let tmp = crate::files::tmp_sibling(&w);
        candle_core::safetensors::save(tensors, &tmp)?;
        std::fs::rename(&tmp, &w).map_err(io_err(&w))?;
        curves::write_csv(&dir.join(ENTRY_LOSSES), losses)?;
        let json = serde_json::to_vec_pretty(entry).expect("module entry serializes");
        checkpoint::write_atomic(&dir.join(ENTRY_MANIFEST), &json)?;
        return Ok(dir);
    }
    unreachable!("the loop returns")
}

fn read_entry(dir: &Path) -> Result<ModuleEntry> {
    let path = dir.join(ENTRY_MANIFEST);
    let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
    let e: ModuleEntry = serde_json::from_str(&text)
        .map_err(|e| manifest_err(&path, format!("unreadable library module: {e}")))?;
    if e.format != ENTRY_FORMAT {
        return Err(manifest_err(
            &path,
            format!(
                "library module format {}, this dgcs reads {ENTRY_FORMAT}: add the model again \
                 with `dgcs library add`",
                e.format
            ),
        ));
    }
    let width = e.spec.out_dim() + e.spec.given_dim();
    if e.normalizer.mean.len() != width
        || e.normalizer.std.len() != width
        || e.normalizer.min.len() != width
        || e.normalizer.max.len() != width
    {
        return Err(manifest_err(
            &path,
            format!("its normalizer does not have the module's {width} coordinates"),
        ));
    }
    if e.target_keys.len() != e.spec.targets.len() {
        return Err(manifest_err(
            &path,
            "one target key per frame target expected",
        ));
    }
    Ok(e)
}

/// The problem variable whose coordinates a slot holds.
fn var_at(plan: &Plan, s: &Slot) -> Result<VarId> {
    plan.problem
        .variables
        .iter()
        .position(|v| v.offset == s.offset && v.dim == s.dim)
        .ok_or_else(|| LearnError::Data(format!("no variable of the problem at slot `{}`", s.name)))
}

fn key_of(sig: &FactorSignature, constraint: usize) -> Result<String> {
    sig.constraint_keys
        .iter()
        .find(|(c, _)| *c == constraint)
        .map(|(_, k)| k.clone())
        .ok_or_else(|| {
            LearnError::Data(format!(
                "frame target of constraint {constraint} is not attached"
            ))
        })
}

/// For each of the module's targets (by key), a distinct target of the problem's factor
/// with the same key; `None` when they do not pair up.
fn target_map(spec: &FactorSpec, sig: &FactorSignature, keys: &[String]) -> Option<Vec<usize>> {
    if keys.len() != spec.targets.len() {
        return None;
    }
    let mine: Vec<String> = spec
        .targets
        .iter()
        .map(|t| key_of(sig, t.constraint).ok())
        .collect::<Option<_>>()?;
    let mut used = vec![false; mine.len()];
    keys.iter()
        .map(|k| {
            let j = (0..mine.len()).find(|&j| !used[j] && &mine[j] == k)?;
            used[j] = true;
            Some(j)
        })
        .collect()
}

/// The module's spec moved to its own layout: outputs from offset 0, then the conditioning.
fn local_spec(f: &FactorSpec) -> FactorSpec {
    let mut at = 0;
    let mut place = |s: &Slot| {
        let out = Slot {
            offset: at,
            ..s.clone()
        };
        at += s.dim;
        out
    };
    let outputs: Vec<Slot> = f.outputs.iter().map(&mut place).collect();
    let given: Vec<Slot> = f.given.iter().map(&mut place).collect();
    let targets = f
        .targets
        .iter()
        .enumerate()
        .map(|(k, t)| {
            let q = f
                .outputs
                .iter()
                .zip(&outputs)
                .find(|(s, _)| s.offset == t.q)
                .map_or(0, |(_, l)| l.offset);
            FrameTarget {
                constraint: k,
                name: t.name.clone(),
                q,
            }
        })
        .collect();
    FactorSpec {
        name: f.name.clone(),
        outputs,
        given,
        channels: f.channels.clone(),
        constraints: (0..f.constraints.len()).collect(),
        targets,
        // placed objects keep the source problem's offsets: a record of what the module saw;
        // the serving problem's own view is the one rendered (`Reuse::spec_for`)
        view: f.view.clone(),
        relative: f.relative.clone(),
    }
}

/// `norm`'s coordinates of `f`'s slots, in the module's own layout.
fn local_normalizer(norm: &Normalizer, f: &FactorSpec) -> Normalizer {
    let pick = |v: &[f32]| -> Vec<f32> {
        f.outputs
            .iter()
            .chain(&f.given)
            .flat_map(|s| v[s.offset..s.offset + s.dim].iter().copied())
            .collect()
    };
    let mut targets = BTreeMap::new();
    if let Some(t) = norm.targets.get(&f.name) {
        targets.insert(MODULE_KEY.to_string(), t.clone());
    }
    let mut relative = BTreeMap::new();
    if let Some(d) = norm.relative.get(&f.name) {
        relative.insert(MODULE_KEY.to_string(), d.clone());
    }
    Normalizer {
        mean: pick(&norm.mean),
        std: pick(&norm.std),
        min: pick(&norm.min),
        max: pick(&norm.max),
        targets,
        relative,
    }
}

impl Reuse {
    /// The module's spec in the problem's layout: the problem's slots and names, in the
    /// module's input order.
    pub fn spec_for(&self, plan: &Plan, problem_spec: &FactorSpec) -> FactorSpec {
        let slot_of = |v: VarId| {
            problem_spec
                .given
                .iter()
                .find(|s| s.offset == plan.problem.variables[v].offset)
                .cloned()
                .expect("the order is a permutation of the factor's conditioning")
        };
        // a module that reads only its frame targets (arm_inputs: targets) keeps doing so
        let reads_all = !self.entry.spec.given.is_empty() || self.entry.spec.targets.is_empty();
        FactorSpec {
            given: if reads_all {
                self.given.iter().map(|&v| slot_of(v)).collect()
            } else {
                Vec::new()
            },
            channels: if self.entry.spec.channels.is_empty() {
                Vec::new()
            } else {
                problem_spec.channels.clone()
            },
            targets: self
                .targets
                .iter()
                .map(|&j| problem_spec.targets[j].clone())
                .collect(),
            // the module's own: its weights give Δ of its outputs to its inputs, in its order
            relative: if reads_all {
                self.entry.spec.relative.clone()
            } else {
                Vec::new()
            },
            ..problem_spec.clone()
        }
    }

    /// A normalizer of the problem's width whose coordinates of the module's variables are
    /// the module's (the rest copied from `base`), for `spec` = [`Reuse::spec_for`].
    /// With `widen`, the output bounds also cover `base`'s range: a module fine-tuned on new
    /// data keeps the scaling its weights were trained with, but may reach the new data.
    pub fn normalizer_for(&self, spec: &FactorSpec, base: &Normalizer, widen: bool) -> Normalizer {
        let mut n = base.clone();
        let local = &self.entry.normalizer;
        let mut at = 0;
        for s in spec.outputs.iter().chain(&spec.given) {
            for k in 0..s.dim {
                let i = s.offset + k;
                let (lo, hi) = (local.min[at + k], local.max[at + k]);
                n.mean[i] = local.mean[at + k];
                n.std[i] = local.std[at + k];
                (n.min[i], n.max[i]) = if widen {
                    (lo.min(base.min[i]), hi.max(base.max[i]))
                } else {
                    (lo, hi)
                };
            }
            at += s.dim;
        }
        n.targets.clear();
        if let Some(t) = local.targets.get(MODULE_KEY) {
            n.targets.insert(spec.name.clone(), t.clone());
        }
        n.relative.clear();
        if let Some(d) = local.relative.get(MODULE_KEY) {
            n.relative.insert(spec.name.clone(), d.clone());
        }
        n
    }

    /// The fraction of `rows` (solved instances in the problem's layout) whose coordinates
    /// of this module's outputs and inputs all lie within the range the module was trained
    /// on, widened as its output bounds are (a tenth of the range and of a standard
    /// deviation on each side). A module trained where this problem's values lie covers
    /// most of them; one from another layout or distribution few (docs/reuse.md).
    pub fn coverage(&self, plan: &Plan, problem_spec: &FactorSpec, rows: &[Vec<f64>]) -> f64 {
        let spec = self.spec_for(plan, problem_spec);
        let local = &self.entry.normalizer;
        let mut bounds = Vec::new();
        let mut at = 0;
        for s in spec.outputs.iter().chain(&spec.given) {
            for k in 0..s.dim {
                let (lo, hi, sd) = (
                    local.min[at + k] as f64,
                    local.max[at + k] as f64,
                    local.std[at + k] as f64,
                );
                let widen = 0.1 * (hi - lo) + 0.1 * sd;
                bounds.push((s.offset + k, lo - widen, hi + widen));
            }
            at += s.dim;
        }
        let quaternions: Vec<usize> = spec
            .outputs
            .iter()
            .chain(&spec.given)
            .filter(|s| s.kind == super::spec::SlotKind::Se3)
            .map(|s| s.offset + 3)
            .collect();
        let inside = rows
            .iter()
            .filter(|x| {
                let mut x = x.to_vec();
                super::dataset::canonicalize(&mut x, &quaternions);
                bounds
                    .iter()
                    .all(|&(i, lo, hi)| x.get(i).is_some_and(|v| (lo..=hi).contains(v)))
            })
            .count();
        inside as f64 / rows.len().max(1) as f64
    }

    /// Errors when the entry's stored layout has other widths than the factor it matched.
    fn check_fits(&self, spec: &FactorSpec) -> Result<()> {
        let e = &self.entry.spec;
        let given_fits = e.given.is_empty() || e.given_dim() == spec.given_dim();
        if e.out_dim() != spec.out_dim() || !given_fits || e.targets.len() != spec.targets.len() {
            return Err(manifest_err(
                &self.entry_dir.join(ENTRY_MANIFEST),
                format!(
                    "its module samples {} coordinates from {} (with {} frame targets), but \
                     its signature matches factor `{}`, which samples {} from {} (with {})",
                    e.out_dim(),
                    e.given_dim(),
                    e.targets.len(),
                    spec.name,
                    spec.out_dim(),
                    spec.given_dim(),
                    spec.targets.len()
                ),
            ));
        }
        Ok(())
    }

    /// The record the model keeps of where module came from.
    pub fn origin(&self, fine_tune: usize) -> ModuleOrigin {
        ModuleOrigin {
            entry: self.entry_dir.clone(),
            signature_hash: self.entry.signature_hash.clone(),
            provenance: self.entry.provenance.clone(),
            fine_tune,
        }
    }

    /// Copies the module's weights into module `i` of `model`.
    pub fn install(&self, model: &Model, i: usize) -> Result<()> {
        let path = self.entry_dir.join(ENTRY_WEIGHTS);
        let device = model
            .varmap
            .all_vars()
            .first()
            .map_or(Device::Cpu, |v| v.device().clone());
        let tensors = candle_core::safetensors::load(&path, &device)
            .map_err(|e| manifest_err(&path, format!("unreadable module weights: {e}")))?;
        let data = model.varmap.data().lock().expect("varmap lock");
        let prefix = format!("f{i}.");
        let wanted: Vec<&String> = data.keys().filter(|k| k.starts_with(&prefix)).collect();
        if wanted.len() != tensors.len() {
            return Err(manifest_err(
                &path,
                format!(
                    "{} tensors, the module needs {}",
                    tensors.len(),
                    wanted.len()
                ),
            ));
        }
        for name in wanted {
            let local = &name[prefix.len()..];
            let t = tensors
                .get(local)
                .ok_or_else(|| manifest_err(&path, format!("no tensor `{local}`")))?;
            let var = &data[name];
            if t.dims() != var.dims() {
                return Err(manifest_err(
                    &path,
                    format!(
                        "tensor `{local}` has shape {:?}, the module needs {:?}",
                        t.dims(),
                        var.dims()
                    ),
                ));
            }
            var.set(&t.to_dtype(var.dtype())?)?;
        }
        Ok(())
    }
}
