//! Where the sampling chain breaks: each module's constraint violation when it is fed the
//! data's conditioning (what it was trained on) and when it is fed the upstream modules'
//! samples (what it gets at run time). A module that is good on data but bad in the chain
//! suffers from its parents; one that is bad on both has not learned its constraints.

use candle_core::{DType, Tensor};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use super::ModelSampler;
use crate::check::problem::Sense;
use crate::features::Features;
use crate::geometry::scene::Scene;
use crate::learn::Result;

/// One constraint's mean squared violation ‖φ‖² (inequalities relu'd) over the samples.
#[derive(Debug, Clone, Serialize)]
pub struct ConstraintReport {
    pub constraint: String,
    pub data_conditioned: f64,
    pub chain_conditioned: f64,
}

/// One module: the sum over its attached constraints, then each of them.
#[derive(Debug, Clone, Serialize)]
pub struct FactorReport {
    pub factor: String,
    pub data_conditioned: f64,
    pub chain_conditioned: f64,
    pub constraints: Vec<ConstraintReport>,
}

/// The report over a set of (scene, solution) pairs.
#[derive(Debug, Clone, Serialize)]
pub struct ChainReport {
    /// Solutions the conditioning was taken from, and samples drawn per solution.
    pub solutions: usize,
    pub samples_per_solution: usize,
    /// The modules in sampling order.
    pub factors: Vec<FactorReport>,
    /// The first module (in sampling order) whose chain error exceeds its data error by more
    /// than [`BREAK_RATIO`]× plus [`BREAK_FLOOR`]: where the chain starts to break.
    pub first_break: Option<String>,
    /// Mean ‖φ‖² of the whole assignment sampled by the chain.
    pub chain_error: f64,
}

/// A module breaks the chain when its chain error exceeds BREAK_RATIO × data error + BREAK_FLOOR.
pub const BREAK_RATIO: f64 = 2.0;
pub const BREAK_FLOOR: f64 = 0.01;

/// Squared violation of each of `constraints` at each row of `x` [n, x_dim].
fn violations(
    features: &Features,
    constraints: &[usize],
    x: &Tensor,
    scene: &Scene,
) -> Result<Vec<Vec<f64>>> {
    let rows = x.to_dtype(DType::F64)?.to_vec2::<f64>()?;
    Ok(squared_violations(features, constraints, &rows, scene))
}

/// ‖φ_c(x)‖² (inequality rows relu'd) of each constraint c of `constraints`, for each x.
pub fn squared_violations(
    features: &Features,
    constraints: &[usize],
    xs: &[Vec<f64>],
    scene: &Scene,
) -> Vec<Vec<f64>> {
    let mut ws = features.workspace();
    xs.iter()
        .map(|x| {
            constraints
                .iter()
                .map(|&c| {
                    let mut phi = vec![0.0; features.row_count(&[c])];
                    features.eval(&[c], x, scene, &mut ws, &mut phi, None);
                    phi.iter()
                        .zip(features.rows(c))
                        .map(|(v, r)| match r.sense {
                            Sense::Eq => v * v,
                            Sense::Ineq => v.max(0.0).powi(2),
                        })
                        .sum()
                })
                .collect()
        })
        .collect()
}

/// Runs the report on `pairs` (scene, a solution of it), `samples` draws per solution.
pub fn chain_report(
    sampler: &ModelSampler,
    features: &Features,
    pairs: &[(Scene, Vec<f64>)],
    samples: usize,
    rng: &mut ChaCha8Rng,
    mut on_pair: impl FnMut(),
) -> Result<ChainReport> {
    let spec = sampler.spec().clone();
    let dev = sampler.device().clone();
    let nf = spec.factors.len();
    // sums[f][c] = (data, chain)
    let mut sums: Vec<Vec<(f64, f64)>> = spec
        .factors
        .iter()
        .map(|f| vec![(0.0, 0.0); f.constraints.len()])
        .collect();
    let all = features.all();
    let mut chain_total = 0.0;
    for (scene, x) in pairs {
        let emb = sampler.embed(scene)?;
        let row: Vec<f32> = x.iter().map(|&v| v as f32).collect();
        let data = Tensor::from_vec(row, (1, x.len()), &dev)?.repeat((samples, 1))?;
        let chain = sampler.sample_tensor(&emb, samples, rng)?;
        for (i, f) in spec.factors.iter().enumerate() {
            let alone = sampler.run_module(&emb, &data, i, rng)?;
            let d = violations(features, &f.constraints, &alone, scene)?;
            let c = violations(features, &f.constraints, &chain, scene)?;
            for (k, acc) in sums[i].iter_mut().enumerate() {
                acc.0 += d.iter().map(|r| r[k]).sum::<f64>();
                acc.1 += c.iter().map(|r| r[k]).sum::<f64>();
            }
        }
        let whole = violations(features, &all, &chain, scene)?;
        chain_total += whole.iter().flatten().sum::<f64>();
        on_pair();
    }
    let n = (pairs.len() * samples).max(1) as f64;
    let problem = features.problem();
    let factors: Vec<FactorReport> = (0..nf)
        .map(|i| {
            let f = &spec.factors[i];
            let constraints: Vec<ConstraintReport> = f
                .constraints
                .iter()
                .zip(&sums[i])
                .map(|(&c, &(d, ch))| ConstraintReport {
                    constraint: problem.constraints[c].name.clone(),
                    data_conditioned: d / n,
                    chain_conditioned: ch / n,
                })
                .collect();
            FactorReport {
                factor: f.name.clone(),
                data_conditioned: constraints.iter().map(|c| c.data_conditioned).sum(),
                chain_conditioned: constraints.iter().map(|c| c.chain_conditioned).sum(),
                constraints,
            }
        })
        .collect();
    let first_break = factors
        .iter()
        .find(|f| f.chain_conditioned > BREAK_RATIO * f.data_conditioned + BREAK_FLOOR)
        .map(|f| f.factor.clone());
    Ok(ChainReport {
        solutions: pairs.len(),
        samples_per_solution: samples,
        factors,
        first_break,
        chain_error: chain_total / n,
    })
}

/// The report as a fixed-width table, constraints indented under their module.
pub fn format_report(r: &ChainReport) -> String {
    let mut s = format!(
        "{} solutions x {} samples; mean squared violation of each module's constraints\n\
         conditioned on the data (as trained) and on the upstream modules (as run)\n\n",
        r.solutions, r.samples_per_solution
    );
    s.push_str(&format!(
        "{:<28} {:>14} {:>14}\n",
        "module / constraint", "on data", "in chain"
    ));
    for f in &r.factors {
        let mark = if r.first_break.as_deref() == Some(f.factor.as_str()) {
            "  <- chain breaks here"
        } else {
            ""
        };
        s.push_str(&format!(
            "{:<28} {:>14.4} {:>14.4}{mark}\n",
            f.factor, f.data_conditioned, f.chain_conditioned
        ));
        for c in &f.constraints {
            s.push_str(&format!(
                "  {:<26} {:>14.4} {:>14.4}\n",
                c.constraint, c.data_conditioned, c.chain_conditioned
            ));
        }
    }
    s.push_str(&format!(
        "\nwhole chain sample: mean squared violation {:.4}\n",
        r.chain_error
    ));
    s
}
