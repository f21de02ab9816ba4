//! The bridge from a compiled problem to the learning side: the modules of a
//! [`Plan`](crate::graph::Plan) and the analytic term through the problem's candle features.

use candle_core::{DType, Tensor};

use super::config::TrainConfig;
use super::nets::ModuleSizes;
use super::spec::{FactorSpec, ModelSpec, Slot};
use super::train::Analytic;
use crate::check::VarType;
use crate::features::{Features, SceneBatch};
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
            se3: var.ty == VarType::Se3,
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
                outputs,
                given,
                channels: f.channels.clone(),
                constraints: f.constraints.clone(),
            }
        })
        .collect();
    // The plan is checked: every variable sampled once, conditioning sampled before.
    ModelSpec::new(p.dim(), factors).expect("a compiled plan samples every variable once")
}

/// Input and output sizes of each structured module of `plan` (for `dgcs compile`).
pub fn module_sizes(plan: &Plan, config: &TrainConfig) -> Vec<ModuleSizes> {
    model_spec(plan)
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
