//! Checkpoints: the weights of every module as one safetensors file plus a JSON manifest
//! saying what they are (plan hash, factor signatures, sizes, config, progress). Both are
//! written to temporary files and renamed, so a killed run leaves the previous checkpoint.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

use super::config::{RelativeCritic, TrainConfig};
use super::dataset::Normalizer;
use super::library::ModuleOrigin;
use super::nets::ModuleSizes;
use super::spec::{ModelSpec, Variant};
use super::{io_err, LearnError, Result};

pub const WEIGHTS: &str = "model.safetensors";
pub const MANIFEST: &str = "manifest.json";
/// 2: SE3 variables enter the networks as position and rotation matrix.
/// 3: SE2 headings enter as (cos θ, sin θ) and leave through atan2; outputs are bounded to
/// the data's range (the normalizer keeps min and max).
/// 4: frame-target positions enter standardized (the normalizer keeps their scaling).
pub(crate) const FORMAT: u32 = 4;

/// What a model directory holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    pub format: u32,
    /// `Plan::hash()` of the problem the model was trained for.
    pub plan_hash: String,
    pub variant: Variant,
    pub analytic: bool,
    /// The modules (factor signatures) in sampling order.
    pub spec: ModelSpec,
    pub sizes: Vec<ModuleSizes>,
    pub config: TrainConfig,
    pub normalizer: Normalizer,
    /// Generator updates done, per factor.
    pub steps_done: Vec<usize>,
    /// The problem file and dataset it was trained on (absent in models from before module
    /// reuse; `dgcs library add --problem` supplies the problem then).
    #[serde(default)]
    pub problem: Option<PathBuf>,
    #[serde(default)]
    pub data: Option<PathBuf>,
    /// Per module: `None` when trained here, else the library module it was taken from
    /// (empty: all trained here).
    #[serde(default)]
    pub origins: Vec<Option<ModuleOrigin>>,
    /// The scaling of reused modules, by factor name, in this problem's layout; the other
    /// modules use `normalizer`.
    #[serde(default)]
    pub module_normalizers: BTreeMap<String, Normalizer>,
    /// Per module trained with `relative_critic: auto` (by factor name): the critic kept
    /// and the relation spreads that chose it (docs/learning.md).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub critics: BTreeMap<String, super::relation::CriticChoice>,
    /// Which learned modules sample and which factors Rand draws instead, as tested after
    /// training (`dgcs train --choose-modules`; absent: every module samples).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub choice: Option<ModuleChoice>,
    /// The factors Rand drew upstream in chain fine-tuning, as at run time: the module
    /// choice made before it (empty: every earlier module sampled; docs/learning.md).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub chain_rand: Vec<String>,
}

/// The module choice of a trained model: each module, in factor order, against Rand in its
/// place on held-out scenes; a module that the test puts behind Rand is left to Rand
/// (docs/learning.md, "The module choice").
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModuleChoice {
    /// The rule that decided, [`CHOICE_RULE`]; empty in choices made before the rule was
    /// recorded (Rand ahead by two standard errors), which `dgcs train` makes again.
    #[serde(default)]
    pub rule: String,
    /// First scene number of the test (held out from training and evaluation).
    pub first_scene: u64,
    pub scenes: usize,
    /// Seeds per scene and arm.
    pub seeds: usize,
    pub tests: Vec<ModuleChoiceTest>,
    /// The factors Rand draws, by module name.
    pub rand_factors: Vec<String>,
}

/// The module choice's rule: a module goes when Rand's rate in its place is above its own.
pub const CHOICE_RULE: &str = "rand_ahead";

/// One module's test: the fraction of seeds that project with it and with Rand in its place.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModuleChoiceTest {
    pub factor: String,
    pub with_module: f64,
    pub with_rand: f64,
    /// Standard error of the difference, paired by scene.
    pub se: f64,
    pub kept: bool,
}

impl ModuleChoice {
    /// One line per tested module.
    pub fn describe(&self) -> Vec<String> {
        self.tests
            .iter()
            .map(|t| {
                format!(
                    "{:<14} {:.3} with the module, {:.3} with Rand (± {:.3}): {}",
                    t.factor,
                    t.with_module,
                    t.with_rand,
                    t.se,
                    if t.kept { "kept" } else { "left to Rand" }
                )
            })
            .collect()
    }
}

impl Manifest {
    /// The critic module `name` was trained with: the config's, or under `auto` the one
    /// kept for it (absolute until chosen).
    pub fn critic_of(&self, name: &str) -> RelativeCritic {
        match self.config.relative_critic {
            RelativeCritic::Auto => self
                .critics
                .get(name)
                .map_or(RelativeCritic::Absolute, |c| c.critic),
            fixed => fixed,
        }
    }

    /// The config module `name` was trained with, its critic resolved ([`Self::critic_of`]).
    pub fn config_of(&self, name: &str) -> TrainConfig {
        let mut c = self.config.clone();
        c.relative_critic = self.critic_of(name);
        c
    }

    /// Every module has run all its steps (chain fine-tuning included).
    pub fn finished(&self) -> bool {
        self.steps_done
            .iter()
            .zip(self.step_targets())
            .all(|(&s, t)| s >= t)
    }

    /// Whether chain fine-tuning has begun: a module trained here has run more updates than
    /// its phase 1.
    pub fn chain_began(&self) -> bool {
        self.spec.factors.iter().enumerate().any(|(i, f)| {
            self.origins.get(i).and_then(Option::as_ref).is_none()
                && self
                    .steps_done
                    .get(i)
                    .is_some_and(|&s| s > self.config.steps_of(&f.name))
        })
    }

    /// Generator updates each module is to get: a reused module only its fine-tuning.
    pub fn step_targets(&self) -> Vec<usize> {
        self.spec
            .factors
            .iter()
            .enumerate()
            .map(
                |(i, f)| match self.origins.get(i).and_then(Option::as_ref) {
                    Some(o) => o.fine_tune,
                    None => super::train::target_steps(f, &self.config, self.analytic),
                },
            )
            .collect()
    }

    /// The scaling module `name` reads and writes its variables with.
    pub fn normalizer_of(&self, name: &str) -> &Normalizer {
        self.module_normalizers
            .get(name)
            .unwrap_or(&self.normalizer)
    }

    /// Whether module `i` came from a library.
    pub fn reused(&self, i: usize) -> bool {
        matches!(self.origins.get(i), Some(Some(_)))
    }

    /// Reads `dir/manifest.json`; `Ok(None)` when there is none yet.
    pub fn load(dir: &Path) -> Result<Option<Self>> {
        let path = dir.join(MANIFEST);
        if !path.exists() {
            return Ok(None);
        }
        let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
        let unreadable = |e: serde_json::Error| LearnError::Manifest {
            path: path.clone(),
            message: e.to_string(),
        };
        // The format first: an older model's fields need not parse as this version's.
        let value: serde_json::Value = serde_json::from_str(&text).map_err(unreadable)?;
        let format = value.get("format").and_then(serde_json::Value::as_u64);
        if format != Some(u64::from(FORMAT)) {
            let found = format.map_or("no format".to_string(), |f| format!("format {f}"));
            return Err(LearnError::Manifest {
                path: path.clone(),
                message: format!(
                    "{found}, but this dgcs reads format {FORMAT} (format 3: SE2 headings enter \
                     the networks as cos/sin and outputs are bounded; format 4: frame targets \
                     enter standardized); the weights \
                     cannot be converted: train the model again with `dgcs train` into a new \
                     --out directory"
                ),
            });
        }
        let m: Self = serde_json::from_value(value).map_err(unreadable)?;
        if m.steps_done.len() != m.spec.factors.len() {
            return Err(LearnError::Manifest {
                path,
                message: "steps_done does not list one count per factor".into(),
            });
        }
        if !m.origins.is_empty() && m.origins.len() != m.spec.factors.len() {
            return Err(LearnError::Manifest {
                path,
                message: "origins does not list one entry per factor".into(),
            });
        }
        Ok(Some(m))
    }

    /// Errors naming the first difference between this model and the problem's modules.
    pub fn check_matches(&self, dir: &Path, plan_hash: &str, spec: &ModelSpec) -> Result<()> {
        let mismatch = |what: String| LearnError::Mismatch {
            path: dir.join(MANIFEST),
            what,
        };
        if self.spec.factors.len() != spec.factors.len() {
            return Err(mismatch(format!(
                "the model has {} modules ({}), the problem needs {} ({})",
                self.spec.factors.len(),
                names(&self.spec),
                spec.factors.len(),
                names(spec)
            )));
        }
        if self.spec.x_dim != spec.x_dim {
            return Err(mismatch(format!(
                "the model samples x of dimension {}, the problem's x has {}",
                self.spec.x_dim, spec.x_dim
            )));
        }
        for (i, (a, b)) in self.spec.factors.iter().zip(&spec.factors).enumerate() {
            // a library module reads the conditioning in its own order
            let same = if self.reused(i) {
                in_offset_order(a) == in_offset_order(b)
            } else {
                a == b
            };
            if !same {
                return Err(mismatch(format!(
                    "module {i}: the model's is {}, the problem's is {}; weights trained for \
                     another module cannot be converted: train again into a new --out",
                    signature(a),
                    signature(b)
                )));
            }
        }
        if self.plan_hash != plan_hash {
            return Err(mismatch(format!(
                "plan hash {} differs from the problem's {plan_hash} (a variable, constraint, \
                 robot or sampling line changed, image channels included: since 15 Dec \
                 `start` and `goal` show a factor's own object and region by default, which \
                 changes the plans of problems with several); train again into a new --out",
                self.plan_hash
            )));
        }
        Ok(())
    }

    /// Errors when a resumed run's config would build different networks.
    pub fn check_config(&self, dir: &Path, config: &TrainConfig) -> Result<()> {
        let mut a = self.config.clone();
        let b = config;
        a.steps = b.steps;
        a.factor_steps.clone_from(&b.factor_steps);
        a.chain_steps = b.chain_steps;
        a.checkpoint_every = b.checkpoint_every;
        a.log_every = b.log_every;
        // `auto` goes on from modules trained with `absolute` (it measures them and trains
        // again only those it must), and a model without relative outputs trains the same
        // under any of the three
        let relative = self.spec.factors.iter().any(|f| !f.relative.is_empty());
        if !relative
            || (a.relative_critic, b.relative_critic)
                == (RelativeCritic::Absolute, RelativeCritic::Auto)
        {
            a.relative_critic = b.relative_critic;
        }
        if &a == b {
            return Ok(());
        }
        let ya = serde_yaml::to_string(&a).unwrap_or_default();
        let yb = serde_yaml::to_string(b).unwrap_or_default();
        let diff: Vec<String> = ya
            .lines()
            .zip(yb.lines())
            .filter(|(x, y)| x != y)
            .map(|(x, y)| format!("checkpoint `{x}` vs config `{y}`"))
            .collect();
        Err(LearnError::Mismatch {
            path: dir.join(MANIFEST),
            what: format!(
                "cannot resume with a different config: {} (use a new --out directory)",
                diff.join(", ")
            ),
        })
    }
}

/// The spec with its conditioning and frame targets in problem order.
fn in_offset_order(f: &super::spec::FactorSpec) -> super::spec::FactorSpec {
    let mut f = f.clone();
    f.given.sort_by_key(|s| s.offset);
    f.targets.sort_by_key(|t| t.constraint);
    f
}

fn names(spec: &ModelSpec) -> String {
    spec.factors
        .iter()
        .map(|f| f.name.as_str())
        .collect::<Vec<_>>()
        .join("; ")
}

/// A readable signature of one module: outputs, conditioning, channels, constraints.
fn signature(f: &super::spec::FactorSpec) -> String {
    let slots = |s: &[super::spec::Slot]| {
        s.iter()
            .map(|v| format!("{}@{}:{}", v.name, v.offset, v.dim))
            .collect::<Vec<_>>()
            .join(",")
    };
    let shown = |names: &[String]| match names.len() {
        0 => "all".to_string(),
        _ => names.join(","),
    };
    let mut s = format!(
        "`{}` (outputs [{}], given [{}], channels {:?}, constraints {:?}",
        f.name,
        slots(&f.outputs),
        slots(&f.given),
        f.channels,
        f.constraints
    );
    if !f.view.shows_all() {
        s.push_str(&format!(
            ", start shows {}, goal shows {}",
            shown(&f.view.start),
            shown(&f.view.goal)
        ));
    }
    if f.view.per_sample() {
        let placed: Vec<String> = f
            .view
            .placed
            .iter()
            .map(|p| format!("{} at {}", p.object, p.var))
            .collect();
        s.push_str(&format!(", obstacles draw {}", placed.join(", ")));
    }
    if !f.targets.is_empty() {
        let t: Vec<&str> = f.targets.iter().map(|t| t.name.as_str()).collect();
        s.push_str(&format!(", frame targets [{}]", t.join(",")));
    }
    // an older model gives these outputs absolutely: the same slots, another meaning
    if !f.relative.is_empty() {
        let rel: Vec<String> = f
            .relative
            .iter()
            .filter_map(|r| {
                let (o, g) = (f.outputs.get(r.output)?, f.given.get(r.given)?);
                Some(format!("{} to {}", o.name, g.name))
            })
            .collect();
        s.push_str(&format!(", relative outputs [{}]", rel.join(",")));
    }
    s.push(')');
    s
}

/// Writes `bytes` to `path` through a temporary file and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    crate::files::write_atomic(path, bytes).map_err(io_err(path))
}

/// Saves weights and manifest atomically (weights first: a manifest never names
/// weights that are not on disk).
pub fn save(dir: &Path, varmap: &VarMap, manifest: &Manifest) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(io_err(dir))?;
    let weights = dir.join(WEIGHTS);
    let tmp = crate::files::tmp_sibling(&weights);
    varmap.save(&tmp)?;
    std::fs::rename(&tmp, &weights).map_err(io_err(&weights))?;
    save_manifest(dir, manifest)
}

/// Rewrites the manifest of `dir` alone (the weights unchanged), atomically.
pub fn save_manifest(dir: &Path, manifest: &Manifest) -> Result<()> {
    let json = serde_json::to_vec_pretty(manifest).expect("manifest serializes");
    write_atomic(&dir.join(MANIFEST), &json)
}

/// Loads the weights of `dir` into an already built `varmap` (names and shapes must match).
pub fn load_weights(dir: &Path, varmap: &mut VarMap) -> Result<()> {
    let weights = dir.join(WEIGHTS);
    if !weights.exists() {
        return Err(LearnError::Manifest {
            path: weights,
            message: "the weights file is missing".into(),
        });
    }
    varmap.load(&weights).map_err(|e| LearnError::Manifest {
        path: weights,
        message: format!("weights do not fit the modules of the manifest: {e}"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::spec::tests::pick_place;

    fn manifest() -> Manifest {
        let spec = pick_place();
        let config = TrainConfig::default();
        Manifest {
            format: FORMAT,
            plan_hash: "abc".into(),
            variant: Variant::Structured,
            analytic: true,
            sizes: spec
                .factors
                .iter()
                .map(|f| ModuleSizes::of(f, &config))
                .collect(),
            normalizer: Normalizer {
                mean: vec![0.0; 28],
                std: vec![1.0; 28],
                min: vec![-1.0; 28],
                max: vec![1.0; 28],
                targets: Default::default(),
                relative: Default::default(),
            },
            steps_done: vec![0; 4],
            problem: None,
            data: None,
            origins: Vec::new(),
            module_normalizers: BTreeMap::new(),
            critics: BTreeMap::new(),
            choice: None,
            chain_rand: Vec::new(),
            spec,
            config,
        }
    }

    #[test]
    fn manifest_round_trips_and_detects_mismatches() {
        let dir = tempfile::tempdir().unwrap();
        let m = manifest();
        save(dir.path(), &VarMap::new(), &m).unwrap();
        let back = Manifest::load(dir.path()).unwrap().unwrap();
        assert_eq!(back, m);
        back.check_matches(dir.path(), "abc", &m.spec).unwrap();

        let e = back
            .check_matches(dir.path(), "xyz", &m.spec)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("plan hash abc") && e.contains("manifest.json"),
            "{e}"
        );

        let mut other = m.spec.clone();
        other.factors[2].channels.pop();
        let e = back
            .check_matches(dir.path(), "abc", &other)
            .unwrap_err()
            .to_string();
        assert!(e.contains("module 2") && e.contains("q1|t"), "{e}");
        assert!(e.contains("train again into a new --out"), "{e}");

        let e = back
            .check_matches(dir.path(), "abc", &m.spec.joint())
            .unwrap_err()
            .to_string();
        assert!(e.contains("4 modules") && e.contains("needs 1"), "{e}");
    }

    #[test]
    fn resume_with_different_architecture_is_refused() {
        let m = manifest();
        let mut c = m.config.clone();
        c.steps += 10;
        m.check_config(Path::new("d"), &c).unwrap();
        c.hidden = vec![64];
        let e = m.check_config(Path::new("d"), &c).unwrap_err().to_string();
        assert!(e.contains("hidden") || e.contains("64"), "{e}");
    }

    #[test]
    fn an_older_format_is_refused_with_how_to_convert() {
        let dir = tempfile::tempdir().unwrap();
        let mut v = serde_json::to_value(manifest()).unwrap();
        v["format"] = serde_json::json!(2);
        // format 2 had no slot kinds nor ranges: the refusal must not depend on them
        v["normalizer"].as_object_mut().unwrap().remove("min");
        std::fs::write(dir.path().join(MANIFEST), v.to_string()).unwrap();
        let e = Manifest::load(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("format 2") && e.contains("dgcs train") && e.contains("manifest.json"),
            "{e}"
        );
    }

    #[test]
    fn garbage_manifest_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(MANIFEST), b"{not json").unwrap();
        let e = Manifest::load(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("manifest.json") && e.contains("unreadable"),
            "{e}"
        );
    }
}
