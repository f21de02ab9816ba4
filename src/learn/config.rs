//! Training hyper-parameters. Every field has a default, so a YAML file only lists what it
//! changes; unknown keys are an error (a misspelt key would otherwise be silently ignored).

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::{io_err, LearnError, Result};

/// Hyper-parameters of `dgcs train` (see docs/learning.md for the reasoning behind defaults).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Gradient-penalty weight λ.
    pub lambda: f64,
    /// Analytic-term weight β (ignored with `--no-analytic`). 10 rather than 1: with the
    /// demo's short training (400 steps per module) it pulls the seeds onto the constraints
    /// faster; see docs/learning.md, "Ablation".
    pub beta: f64,
    /// Critic updates per generator update.
    pub critic_steps: usize,
    pub lr_generator: f64,
    pub lr_critic: f64,
    /// Adam's first and second moment decay.
    pub adam_beta1: f64,
    pub adam_beta2: f64,
    /// Hidden layer widths of generator and critic MLPs.
    pub hidden: Vec<usize>,
    /// Dimension of the Gaussian noise z.
    pub noise_dim: usize,
    /// Categories of the discrete part of z (one-hot, uniform; 0 for none). A generator fed
    /// only continuous noise must bend steeply to reach modes that do not touch (the grasps
    /// of a box, paper §5.2); a category lets it pick a mode per sample.
    pub noise_modes: usize,
    /// Side of the square image patches that are averaged into one cell (must divide 64
    /// and 128): 4 gives a 16 × 32 grid per channel.
    pub patch: usize,
    /// Size of the image embedding fed to the MLPs.
    pub embedding: usize,
    /// Negative slope of the leaky ReLU (critics stay piecewise linear).
    pub leaky_slope: f64,
    /// Generator updates per factor on the data's marginals (phase 1). 400, the demo's
    /// budget, at every data size: at 4000 scenes, 1500 updates gave modules whose chained
    /// seeds project less often (docs/learning.md, "Fewer steps at full size").
    pub steps: usize,
    /// Phase-1 updates of particular factors, by module name as `dgcs compile` prints it
    /// (`tl`, `tr|h,tl`), in place of `steps`: a module whose outputs take a few discrete
    /// values (the grasps of a box) needs more updates than the rest (docs/learning.md).
    #[serde(skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub factor_steps: std::collections::BTreeMap<String, usize>,
    /// Further generator updates of each factor with conditioning variables (chain
    /// fine-tuning, phase 2): the analytic term is also taken on conditioning sampled by the
    /// upstream modules, which is what the factor gets at run time. 0 turns it off.
    pub chain_steps: usize,
    /// Inverse-kinematics augmentation of modules that read frame targets: each generator
    /// update also asks the module to reach targets made by forward kinematics of the data's
    /// joints moved by this many of their standard deviations (Gaussian), weighted like the
    /// analytic term. The data hold one solution per scene; this gives the arm's inverse
    /// kinematics targets all around them. 0 turns it off.
    pub ik_noise: f64,
    /// Generator updates on the inverse-kinematics augmentation alone after each full
    /// generator update (cheap: no critic), for modules that read frame targets.
    pub ik_updates: usize,
    /// What the modules that read frame targets (the arms) read besides them: `full` their
    /// conditioning variables and image too, `targets` only the targets, which are in the
    /// robot's base frame, so such a module does not depend on where the robot stands or
    /// where things lie in the world (module reuse across layouts, docs/reuse.md).
    pub arm_inputs: ArmInputs,
    /// How the critic reads an output generated relative to a conditioning grasp (a second
    /// grasp of one object): `absolute` as the grasp itself beside its conditioning, `delta`
    /// as its relation to the conditioning grasp, Δ = output · given⁻¹. With `delta` the
    /// critic sees the data's few relations as points, so a generator that averages two of
    /// them is caught (the relay's third grasp); on Handover it spreads `tr | tl` between
    /// its two and loses (docs/learning.md, "The critic reads the relative output"). `auto`
    /// (the default) trains with `absolute`, and trains again with `delta` only a module
    /// whose sampled relations lie far from every relation in the data, keeping the closer
    /// of the two ([`crate::learn::relation`]).
    pub relative_critic: RelativeCritic,
    /// Weight of the mode-covering term: for each data row of a generator update,
    /// `cover_samples` samples on that row's conditioning, and the squared distance (as the
    /// critic reads outputs) from the row to the nearest of them. A WGAN generator may give
    /// one of a box's four grasp sides only and still fool its critic; this term has every
    /// solution of the data near some sample. 0 turns it off.
    pub cover: f64,
    /// Samples per data row in the mode-covering term; sample k takes the noise category
    /// k mod `noise_modes`, so every category is tried on every row.
    pub cover_samples: usize,
    pub batch_size: usize,
    /// Save a checkpoint every this many generator updates.
    pub checkpoint_every: usize,
    /// Record the losses every this many generator updates.
    pub log_every: usize,
    pub seed: u64,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            lambda: 10.0,
            beta: 10.0,
            critic_steps: 3,
            lr_generator: 2e-4,
            lr_critic: 2e-4,
            adam_beta1: 0.5,
            adam_beta2: 0.9,
            hidden: vec![256, 256],
            noise_dim: 16,
            noise_modes: 8,
            patch: 4,
            embedding: 128,
            leaky_slope: 0.2,
            steps: 400,
            factor_steps: Default::default(),
            chain_steps: 0,
            ik_noise: 0.0,
            ik_updates: 0,
            arm_inputs: ArmInputs::Full,
            relative_critic: RelativeCritic::Auto,
            cover: 1.0,
            cover_samples: 8,
            batch_size: 128,
            checkpoint_every: 250,
            log_every: 10,
            seed: 0,
        }
    }
}

/// Why a training config is not accepted: the YAML does not parse into one, or a key's
/// value would fail deep inside training.
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum ConfigError {
    #[error(transparent)]
    Yaml(#[from] serde_yaml::Error),
    #[error("`{key}` must be at least 1")]
    AtLeastOne { key: &'static str },
    #[error("`cover_samples` must be at least 2 while `cover` is on")]
    CoverSamples,
    #[error("`factor_steps` of `{factor}` must be at least 1")]
    FactorSteps { factor: String },
    #[error("`patch` = {patch} must divide the image size 64 x 128")]
    Patch { patch: usize },
    #[error("`hidden` must list at least one non-zero width")]
    Hidden,
    #[error("`{key}` must be a positive number")]
    Positive { key: &'static str },
    #[error("`{key}` must be a non-negative number")]
    NonNegative { key: &'static str },
    #[error("`{key}` must lie in [0, 1)")]
    UnitInterval { key: &'static str },
}

/// See [`TrainConfig::arm_inputs`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArmInputs {
    #[default]
    Full,
    Targets,
}

/// See [`TrainConfig::relative_critic`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RelativeCritic {
    #[default]
    Auto,
    Absolute,
    Delta,
}

impl TrainConfig {
    /// Phase-1 generator updates of module `name`.
    pub fn steps_of(&self, name: &str) -> usize {
        self.factor_steps.get(name).copied().unwrap_or(self.steps)
    }

    /// Reads a YAML config; missing keys take their defaults.
    pub fn load(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(io_err(path))?;
        Self::from_yaml(&text).map_err(|source| LearnError::Config {
            path: path.to_owned(),
            source,
        })
    }

    /// Parses and validates YAML text; the error says which key is wrong.
    pub fn from_yaml(text: &str) -> std::result::Result<Self, ConfigError> {
        let config: Self = if text.trim().is_empty() {
            Self::default()
        } else {
            serde_yaml::from_str(text)?
        };
        config.validate()?;
        Ok(config)
    }

    /// Checks the values that would otherwise fail deep inside training.
    pub fn validate(&self) -> std::result::Result<(), ConfigError> {
        let positive = [
            ("critic_steps", self.critic_steps),
            ("noise_dim", self.noise_dim),
            ("patch", self.patch),
            ("embedding", self.embedding),
            ("steps", self.steps),
            ("batch_size", self.batch_size),
            ("checkpoint_every", self.checkpoint_every),
            ("log_every", self.log_every),
        ];
        for (key, value) in positive {
            if value == 0 {
                return Err(ConfigError::AtLeastOne { key });
            }
        }
        if self.cover > 0.0 && self.cover_samples < 2 {
            return Err(ConfigError::CoverSamples);
        }
        if let Some((name, _)) = self.factor_steps.iter().find(|(_, &v)| v == 0) {
            return Err(ConfigError::FactorSteps {
                factor: name.clone(),
            });
        }
        if 64 % self.patch != 0 || 128 % self.patch != 0 {
            return Err(ConfigError::Patch { patch: self.patch });
        }
        if self.hidden.is_empty() || self.hidden.contains(&0) {
            return Err(ConfigError::Hidden);
        }
        let rates = [
            ("lr_generator", self.lr_generator),
            ("lr_critic", self.lr_critic),
        ];
        for (key, value) in rates {
            if !(value.is_finite() && value > 0.0) {
                return Err(ConfigError::Positive { key });
            }
        }
        for (key, value) in [
            ("lambda", self.lambda),
            ("beta", self.beta),
            ("ik_noise", self.ik_noise),
            ("cover", self.cover),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(ConfigError::NonNegative { key });
            }
        }
        for (key, value) in [
            ("adam_beta1", self.adam_beta1),
            ("adam_beta2", self.adam_beta2),
        ] {
            if !(0.0..1.0).contains(&value) {
                return Err(ConfigError::UnitInterval { key });
            }
        }
        if !(0.0..1.0).contains(&self.leaky_slope) {
            return Err(ConfigError::UnitInterval { key: "leaky_slope" });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn factor_steps_override_steps_for_the_named_modules_only() {
        let c = TrainConfig::from_yaml("steps: 40\nfactor_steps:\n  tl: 90\n  \"tr|h,tl\": 70\n")
            .unwrap();
        assert_eq!(
            (
                c.steps_of("tl"),
                c.steps_of("tr|h,tl"),
                c.steps_of("q1|rl,tl")
            ),
            (90, 70, 40)
        );
        let e = TrainConfig::from_yaml("factor_steps: {tl: 0}\n").unwrap_err();
        assert!(
            matches!(&e, ConfigError::FactorSteps { factor } if factor == "tl"),
            "{e}"
        );
        assert!(e.to_string().contains("`factor_steps` of `tl`"), "{e}");
    }

    #[test]
    fn partial_yaml_keeps_other_defaults() {
        let c = TrainConfig::from_yaml("beta: 0.5\nsteps: 10\n").unwrap();
        assert_eq!(c.beta, 0.5);
        assert_eq!(c.steps, 10);
        assert_eq!(c.lambda, TrainConfig::default().lambda);
    }

    #[test]
    fn relative_critic_is_chosen_unless_asked_for() {
        assert_eq!(TrainConfig::default().relative_critic, RelativeCritic::Auto);
        let c = TrainConfig::from_yaml("relative_critic: delta\n").unwrap();
        assert_eq!(c.relative_critic, RelativeCritic::Delta);
        let c = TrainConfig::from_yaml("relative_critic: absolute\n").unwrap();
        assert_eq!(c.relative_critic, RelativeCritic::Absolute);
        let e = TrainConfig::from_yaml("relative_critic: both\n").unwrap_err();
        assert!(matches!(e, ConfigError::Yaml(_)), "{e}");
    }

    #[test]
    fn unknown_key_is_named() {
        let e = TrainConfig::from_yaml("lamda: 3\n").unwrap_err();
        assert!(matches!(e, ConfigError::Yaml(_)), "{e}");
        assert!(e.to_string().contains("lamda"), "{e}");
    }

    #[test]
    fn bad_patch_is_rejected() {
        let e = TrainConfig::from_yaml("patch: 7\n").unwrap_err();
        assert!(matches!(e, ConfigError::Patch { patch: 7 }), "{e}");
        assert!(e.to_string().contains("patch"), "{e}");
    }
}
