//! The bridge from a compiled problem to the learning side: the modules of a
//! [`Plan`](crate::graph::Plan) and the analytic term through the problem's candle features.

use candle_core::{DType, Tensor};

use super::config::TrainConfig;
use super::nets::ModuleSizes;
use super::spec::{FactorSpec, FrameTarget, ModelSpec, Slot, SlotKind};
use super::train::{Analytic, FrameTargets};
use crate::check::problem::{Channel, ConstraintKind, PoseExpr, Problem, VarId};
use crate::check::VarType;
use crate::features::{Features, SceneBatch};
use crate::geometry::image::{ImageView, PlacedObject};
use crate::geometry::scene::Scene;
use crate::graph::Plan;

/// The structured modules of a plan: one per factor, in sampling order.
pub fn model_spec(plan: &Plan) -> ModelSpec {
    let p = &plan.problem;
    let slot = |v: usize| {
        let var = &p.variables[v];
        Slot {
            name: var.name.clone(),
            offset: var.offset,
            dim: var.dim,
            kind: match var.ty {
                VarType::Se3 => SlotKind::Se3,
                VarType::Se2 => SlotKind::Se2,
                VarType::R { .. } | VarType::Joints { .. } => SlotKind::Vector,
            },
        }
    };
    let factors = plan
        .factors
        .iter()
        .map(|f| {
            let outputs: Vec<Slot> = f.outputs.iter().map(|&v| slot(v)).collect();
            let given: Vec<Slot> = f.conditioning.iter().map(|&v| slot(v)).collect();
            FactorSpec {
                name: FactorSpec::default_name(&outputs, &given),
                targets: frame_targets(p, &f.outputs, &f.conditioning, &f.constraints),
                relative: second_grasps(p, &f.outputs, &f.conditioning),
                outputs,
                given,
                channels: f.channels.clone(),
                constraints: f.constraints.clone(),
                view: image_view(p, f),
            }
        })
        .collect();
    // The plan is checked: every variable sampled once, conditioning sampled before.
    ModelSpec::new(p.dim(), factors).expect("a compiled plan samples every variable once")
}

/// The names of the entities a factor's start and goal channels show, and the objects its
/// obstacle channel draws at sampled poses.
fn image_view(p: &Problem, f: &crate::graph::Factor) -> ImageView {
    let names = |c: Channel| -> Vec<String> {
        f.shows
            .iter()
            .find(|(k, _)| *k == c)
            .map(|(_, e)| e.iter().map(|&e| p.entities[e].name.clone()).collect())
            .unwrap_or_default()
    };
    ImageView {
        start: names(Channel::Start),
        goal: names(Channel::Goal),
        placed: f
            .placed
            .iter()
            .map(|&(e, v)| PlacedObject {
                object: p.entities[e].name.clone(),
                var: p.variables[v].name.clone(),
                offset: p.variables[v].offset,
            })
            .collect(),
    }
}

/// The frame targets of a factor: each attached pose equality in which one robot frame moved
/// by an output joint variable appears once, and whose other variables are all conditioning.
fn frame_targets(
    p: &Problem,
    outputs: &[VarId],
    given: &[VarId],
    constraints: &[usize],
) -> Vec<FrameTarget> {
    let mut out = Vec::new();
    for &c in constraints {
        let con = &p.constraints[c];
        let ConstraintKind::Pose { lhs, rhs } = &con.kind else {
            continue;
        };
        for &q in outputs {
            if !matches!(p.variables[q].ty, VarType::Joints { .. }) {
                continue;
            }
            let moved = frames_moved_by(lhs, q) + frames_moved_by(rhs, q);
            let others_given = con.variables.iter().all(|v| *v == q || given.contains(v));
            if moved == 1 && others_given {
                out.push(FrameTarget {
                    constraint: c,
                    name: con.name.clone(),
                    q: p.variables[q].offset,
                });
            }
        }
    }
    out
}

/// The outputs that are a second grasp of an object whose first grasp is conditioning:
/// each SE3 output `o` with `grasp(e, o)` is generated relative to the first SE3 conditioning
/// variable `g` with `grasp(e, g)` ([`Relative`](super::spec::Relative)).
fn second_grasps(p: &Problem, outputs: &[VarId], given: &[VarId]) -> Vec<super::spec::Relative> {
    let object_of = |v: VarId| {
        p.constraints.iter().find_map(|c| match c.kind {
            ConstraintKind::Grasp { rel, object } if rel == v => Some(object),
            _ => None,
        })
    };
    let se3 = |v: VarId| matches!(p.variables[v].ty, VarType::Se3);
    outputs
        .iter()
        .enumerate()
        .filter(|(_, &o)| se3(o))
        .filter_map(|(i, &o)| {
            let object = object_of(o)?;
            let g = given
                .iter()
                .position(|&g| se3(g) && object_of(g) == Some(object))?;
            Some(super::spec::Relative {
                output: i,
                given: g,
            })
        })
        .collect()
}

/// How many robot frames moved by joints `q` the expression holds.
fn frames_moved_by(e: &PoseExpr, q: VarId) -> usize {
    match e {
        PoseExpr::Frame { q: v, .. } => usize::from(*v == q),
        PoseExpr::Compose { a, b } => frames_moved_by(a, q) + frames_moved_by(b, q),
        PoseExpr::Inverse { a } => frames_moved_by(a, q),
        PoseExpr::Var { .. } | PoseExpr::Start { .. } | PoseExpr::Literal { .. } => 0,
    }
}

/// Input and output sizes of each structured module of `plan` (for `dgcs compile`).
pub fn module_sizes(plan: &Plan, config: &TrainConfig) -> Vec<ModuleSizes> {
    model_spec(plan)
        .with_arm_inputs(config.arm_inputs)
        .factors
        .iter()
        .map(|f| ModuleSizes::of(f, config))
        .collect()
}

/// The analytic term from the problem's features on the dataset's scenes.
pub struct FeatureAnalytic<'a> {
    pub features: &'a Features,
    pub scenes: &'a [Scene],
}

impl Analytic for FeatureAnalytic<'_> {
    fn violation(
        &self,
        factor: &FactorSpec,
        x_full: &Tensor,
        scenes: &[usize],
    ) -> candle_core::Result<Tensor> {
        let batch: Vec<&Scene> = scenes.iter().map(|&s| &self.scenes[s]).collect();
        let sb = SceneBatch::new(&batch, self.features.problem(), DType::F32, x_full.device())?;
        self.features
            .violation_batch(&factor.constraints, x_full, &sb)
    }
}

/// Frame targets through the problem's candle features, for any scenes.
pub struct FeatureTargets<'a> {
    pub features: &'a Features,
}

impl FeatureTargets<'_> {
    /// Each of the factor's frame targets through `one` (required or reached pose), side by
    /// side: [B, 12·targets].
    fn per_target(
        &self,
        factor: &FactorSpec,
        x_full: &Tensor,
        scenes: &[&Scene],
        one: impl Fn(
            &Features,
            usize,
            usize,
            &Tensor,
            &SceneBatch,
        ) -> candle_core::Result<Option<Tensor>>,
    ) -> candle_core::Result<Tensor> {
        let sb = SceneBatch::new(
            scenes,
            self.features.problem(),
            x_full.dtype(),
            x_full.device(),
        )?;
        let parts = factor
            .targets
            .iter()
            .map(|t| {
                one(self.features, t.constraint, t.q, x_full, &sb)?.ok_or_else(|| {
                    candle_core::Error::Msg(format!(
                        "constraint `{}` gives no frame target for factor `{}`",
                        t.name, factor.name
                    ))
                })
            })
            .collect::<candle_core::Result<Vec<_>>>()?;
        Tensor::cat(&parts, 1)
    }
}

impl FrameTargets for FeatureTargets<'_> {
    fn frame_targets(
        &self,
        factor: &FactorSpec,
        x_full: &Tensor,
        scenes: &[&Scene],
    ) -> candle_core::Result<Tensor> {
        self.per_target(factor, x_full, scenes, Features::frame_target_batch)
    }

    fn frame_poses(
        &self,
        factor: &FactorSpec,
        x_full: &Tensor,
        scenes: &[&Scene],
    ) -> candle_core::Result<Tensor> {
        self.per_target(factor, x_full, scenes, Features::frame_pose_batch)
    }
}
