//! What each learned module samples and from what: the learning view of a factor.
//!
//! Kept separate from `graph::Plan` so the networks and the training loop depend only on
//! offsets, dimensions and channels; [`ModelSpec`] is built from a plan by the CLI layer.

use serde::{Deserialize, Serialize};

use crate::check::problem::Channel;
use crate::geometry::image::ImageView;

/// What a variable's coordinates are, which decides how they enter and leave the networks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SlotKind {
    /// Independent coordinates (joints, R^n): standardized, outputs bounded to the data's range.
    Vector,
    /// x y z qw qx qy qz: the quaternion is normalized on output.
    Se3,
    /// x y θ: the heading is periodic, so it enters as (cos θ, sin θ) and leaves as atan2.
    Se2,
}

/// One variable as the networks see it: its coordinates `offset..offset + dim` of x.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct Slot {
    pub name: String,
    pub offset: usize,
    pub dim: usize,
    pub kind: SlotKind,
}

impl Slot {
    /// Width of the variable as the networks read it: an SE3 pose as its position and its
    /// rotation matrix (12), since a quaternion and its negative are the same rotation; an
    /// SE2 pose as its position and (cos θ, sin θ) (4), so headings near ±π stay close.
    pub fn net_dim(&self) -> usize {
        match self.kind {
            SlotKind::Se3 => 12,
            SlotKind::Se2 => 4,
            SlotKind::Vector => self.dim,
        }
    }

    /// Width of the generator's output for the variable: an SE2 heading as (cos, sin).
    pub fn gen_dim(&self) -> usize {
        match self.kind {
            SlotKind::Se2 => 4,
            _ => self.dim,
        }
    }
}

/// One learned module: it samples `outputs` given `given` and the image `channels`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FactorSpec {
    /// A readable name, e.g. `q2|p,t`.
    pub name: String,
    pub outputs: Vec<Slot>,
    pub given: Vec<Slot>,
    #[serde(with = "channel_names")]
    pub channels: Vec<Channel>,
    /// Indices of the problem's constraints attached to this factor (its analytic term).
    pub constraints: Vec<usize>,
    /// Frame targets computed from the conditioning and the scene that both networks read
    /// beside the conditioning variables (see [`FrameTarget`]).
    #[serde(default)]
    pub targets: Vec<FrameTarget>,
    /// Which objects and regions its start and goal channels show.
    #[serde(default, skip_serializing_if = "ImageView::is_default")]
    pub view: ImageView,
    /// SE3 outputs generated relative to an SE3 conditioning variable (see [`Relative`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub relative: Vec<Relative>,
}

/// An SE3 output that the generator gives relative to an SE3 conditioning variable: it
/// outputs Δ = output · given⁻¹ and the codec composes output = Δ · given. Two grasps of one
/// object keep a near-fixed relation (hands on opposite faces, fingers crossed): a constant
/// Δ, where the output itself is a rotation-composition function of the given grasp that a
/// generator smooths over (docs/learning.md, "The second grasp relative to the first").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Relative {
    /// Index into the factor's outputs.
    pub output: usize,
    /// Index into the factor's conditioning variables.
    pub given: usize,
}

/// A pose equality attached to a factor that moves a robot frame by the factor's joints,
/// whose other terms are all conditioning variables or scene poses: the frame's required
/// pose in the robot's base frame is an input the networks can read (12 numbers: position
/// and rotation matrix), so an arm's module learns inverse kinematics of one target instead
/// of composing the transforms itself.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FrameTarget {
    /// Index of the constraint in the problem.
    pub constraint: usize,
    /// Its name, for reports.
    pub name: String,
    /// Offset in x of the joints that move the frame.
    pub q: usize,
}

/// Width of one frame target as the networks read it.
pub const FRAME_TARGET_DIM: usize = 12;

impl FactorSpec {
    /// Whether the module reads anything sampled before it (variables or frame targets).
    pub fn is_conditional(&self) -> bool {
        !self.given.is_empty() || !self.targets.is_empty()
    }

    pub fn out_dim(&self) -> usize {
        self.outputs.iter().map(|s| s.dim).sum()
    }

    pub fn given_dim(&self) -> usize {
        self.given.iter().map(|s| s.dim).sum()
    }

    /// Width of the generator's output layer (see [`Slot::gen_dim`]).
    pub fn out_gen_dim(&self) -> usize {
        self.outputs.iter().map(Slot::gen_dim).sum()
    }

    /// Width of the outputs as the critic reads them (see [`Slot::net_dim`]).
    pub fn out_net_dim(&self) -> usize {
        self.outputs.iter().map(Slot::net_dim).sum()
    }

    /// Width of the conditioning as both networks read it: the variables, then the frame
    /// targets.
    pub fn given_net_dim(&self) -> usize {
        self.given.iter().map(Slot::net_dim).sum::<usize>() + FRAME_TARGET_DIM * self.targets.len()
    }

    /// The name built from output and conditioning variable names.
    pub fn default_name(outputs: &[Slot], given: &[Slot]) -> String {
        let join = |s: &[Slot]| {
            s.iter()
                .map(|v| v.name.as_str())
                .collect::<Vec<_>>()
                .join(",")
        };
        if given.is_empty() {
            join(outputs)
        } else {
            format!("{}|{}", join(outputs), join(given))
        }
    }
}

/// (De)serializes channels by name (`Channel` itself is serialize-only in the IR).
mod channel_names {
    use serde::{Deserialize, Deserializer, Serialize, Serializer};

    use crate::check::problem::Channel;

    const ALL: [(Channel, &str); 4] = [
        (Channel::Depth, "depth"),
        (Channel::Start, "start"),
        (Channel::Goal, "goal"),
        (Channel::Obstacles, "obstacles"),
    ];

    pub fn serialize<S: Serializer>(c: &[Channel], s: S) -> Result<S::Ok, S::Error> {
        c.iter()
            .map(|c| ALL.iter().find(|(k, _)| k == c).map_or("?", |(_, n)| n))
            .collect::<Vec<_>>()
            .serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<Channel>, D::Error> {
        Vec::<String>::deserialize(d)?
            .iter()
            .map(|n| {
                ALL.iter()
                    .find(|(_, k)| k == n)
                    .map(|(c, _)| *c)
                    .ok_or_else(|| serde::de::Error::custom(format!("unknown channel `{n}`")))
            })
            .collect()
    }
}

/// Structured (one module per factor, the paper's "Structure NN") or joint ("Big NN").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// One module per factor.
    Structured,
    /// One module for all variables.
    Joint,
}

/// Why factors do not make a model ([`ModelSpec::new`]).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error, miette::Diagnostic)]
pub enum SpecError {
    #[error("factor `{factor}` is conditioned on `{given}` before it is sampled")]
    GivenBeforeSampled { factor: String, given: String },
    #[error("{} variable `{var}` must have {expected} coordinates", match kind {
        SlotKind::Se3 => "SE3",
        SlotKind::Se2 => "SE2",
        SlotKind::Vector => "vector",
    })]
    Dimension {
        kind: SlotKind,
        var: String,
        expected: usize,
    },
    #[error("`{var}` is sampled twice")]
    SampledTwice { var: String },
    #[error("`{var}` lies outside x (dim {x_dim})")]
    OutsideX { var: String, x_dim: usize },
    #[error("coordinate {coordinate} of x is never sampled")]
    NeverSampled { coordinate: usize },
}

/// The modules of a model, in sampling (topological) order.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ModelSpec {
    /// Dimension of the full assignment x.
    pub x_dim: usize,
    pub factors: Vec<FactorSpec>,
}

impl ModelSpec {
    /// Validates that the factors sample every coordinate of x exactly once, in an order
    /// where every conditioning variable was sampled before.
    pub fn new(x_dim: usize, factors: Vec<FactorSpec>) -> Result<Self, SpecError> {
        let mut sampled = vec![false; x_dim];
        for f in &factors {
            for g in &f.given {
                if !(g.offset..g.offset + g.dim).all(|i| sampled.get(i) == Some(&true)) {
                    return Err(SpecError::GivenBeforeSampled {
                        factor: f.name.clone(),
                        given: g.name.clone(),
                    });
                }
            }
            for o in &f.outputs {
                let expected = match o.kind {
                    SlotKind::Se3 => Some(7),
                    SlotKind::Se2 => Some(3),
                    _ => None,
                };
                if let Some(expected) = expected.filter(|&d| d != o.dim) {
                    return Err(SpecError::Dimension {
                        kind: o.kind,
                        var: o.name.clone(),
                        expected,
                    });
                }
                for i in o.offset..o.offset + o.dim {
                    match sampled.get_mut(i) {
                        Some(s) if !*s => *s = true,
                        Some(_) => {
                            return Err(SpecError::SampledTwice {
                                var: o.name.clone(),
                            })
                        }
                        None => {
                            return Err(SpecError::OutsideX {
                                var: o.name.clone(),
                                x_dim,
                            })
                        }
                    }
                }
            }
        }
        if let Some(i) = sampled.iter().position(|s| !s) {
            return Err(SpecError::NeverSampled { coordinate: i });
        }
        Ok(Self { x_dim, factors })
    }

    /// The joint ("Big NN") model of the same problem: one module for all variables,
    /// conditioned on every channel any factor used, carrying every constraint.
    pub fn joint(&self) -> Self {
        let mut outputs: Vec<Slot> = self
            .factors
            .iter()
            .flat_map(|f| f.outputs.clone())
            .collect();
        outputs.sort_by_key(|s| s.offset);
        let mut channels: Vec<Channel> = self
            .factors
            .iter()
            .flat_map(|f| f.channels.clone())
            .collect();
        channels.sort();
        channels.dedup();
        let mut constraints: Vec<usize> = self
            .factors
            .iter()
            .flat_map(|f| f.constraints.clone())
            .collect();
        constraints.sort();
        constraints.dedup();
        let name = FactorSpec::default_name(&outputs, &[]);
        Self {
            x_dim: self.x_dim,
            factors: vec![FactorSpec {
                name,
                outputs,
                given: vec![],
                channels,
                constraints,
                targets: vec![],
                // one image for every variable: every object and region
                view: ImageView::default(),
                relative: vec![],
            }],
        }
    }

    /// The modules as `arm_inputs` has them read: with `targets`, a module that reads frame
    /// targets reads nothing else (no conditioning variables, no image).
    pub fn with_arm_inputs(mut self, arm_inputs: super::config::ArmInputs) -> Self {
        if arm_inputs == super::config::ArmInputs::Targets {
            for f in self.factors.iter_mut().filter(|f| !f.targets.is_empty()) {
                f.given.clear();
                f.channels.clear();
                f.view = ImageView::default();
            }
        }
        self
    }

    pub fn for_variant(&self, variant: Variant) -> Self {
        match variant {
            Variant::Structured => self.clone(),
            Variant::Joint => self.joint(),
        }
    }

    /// Indices of the x coordinates that are the quaternion parts of SE3 variables.
    pub fn quaternion_offsets(&self) -> Vec<usize> {
        let mut q: Vec<usize> = self
            .factors
            .iter()
            .flat_map(|f| f.outputs.iter())
            .filter(|s| s.kind == SlotKind::Se3)
            .map(|s| s.offset + 3)
            .collect();
        q.sort();
        q
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub(crate) fn slot(name: &str, offset: usize, dim: usize, se3: bool) -> Slot {
        Slot {
            name: name.into(),
            offset,
            dim,
            kind: if se3 { SlotKind::Se3 } else { SlotKind::Vector },
        }
    }

    /// The pick-and-place chain p → t → q1 → q2 with 7-dof joints (x has 28 coordinates).
    pub(crate) fn pick_place() -> ModelSpec {
        let p = slot("p", 0, 7, true);
        let t = slot("t", 7, 7, true);
        let q1 = slot("q1", 14, 7, false);
        let q2 = slot("q2", 21, 7, false);
        let f = |o: Vec<Slot>, g: Vec<Slot>, ch: Vec<Channel>, c: Vec<usize>| FactorSpec {
            name: FactorSpec::default_name(&o, &g),
            outputs: o,
            given: g,
            channels: ch,
            constraints: c,
            targets: vec![],
            view: Default::default(),
            relative: vec![],
        };
        use Channel::*;
        ModelSpec::new(
            28,
            vec![
                f(vec![p.clone()], vec![], vec![Goal, Obstacles], vec![0]),
                f(
                    vec![t.clone()],
                    vec![p.clone()],
                    vec![Start, Obstacles],
                    vec![1],
                ),
                f(
                    vec![q1],
                    vec![t.clone()],
                    vec![Depth, Start, Obstacles],
                    vec![2],
                ),
                f(vec![q2], vec![t, p], vec![Depth, Goal, Obstacles], vec![3]),
            ],
        )
        .unwrap()
    }

    #[test]
    fn pick_place_is_valid_and_joint_covers_all() {
        let m = pick_place();
        assert_eq!(m.factors[3].name, "q2|t,p");
        let j = m.joint();
        assert_eq!(j.factors.len(), 1);
        assert_eq!(j.factors[0].out_dim(), 28);
        assert_eq!(j.factors[0].channels.len(), 4);
        assert_eq!(m.quaternion_offsets(), vec![3, 10]);
    }

    #[test]
    fn conditioning_before_sampling_is_rejected() {
        let a = slot("a", 0, 2, false);
        let b = slot("b", 2, 2, false);
        let f = FactorSpec {
            name: "a|b".into(),
            outputs: vec![a],
            given: vec![b.clone()],
            channels: vec![],
            constraints: vec![],
            targets: vec![],
            view: Default::default(),
            relative: vec![],
        };
        let g = FactorSpec {
            name: "b".into(),
            outputs: vec![b],
            given: vec![],
            channels: vec![],
            constraints: vec![],
            targets: vec![],
            view: Default::default(),
            relative: vec![],
        };
        let e = ModelSpec::new(4, vec![f, g]).unwrap_err();
        assert!(matches!(e, SpecError::GivenBeforeSampled { .. }), "{e}");
        assert!(e.to_string().contains("before it is sampled"), "{e}");
    }
}
