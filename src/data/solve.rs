//! Algorithm 1 of the paper on one scene: N seeds from a seeder, each projected onto all
//! constraints and checked with the exact verdict.

use rand_chacha::ChaCha8Rng;
use serde_json::{json, Map, Value};

use crate::check::problem::Problem;
use crate::features::{verdict, Features, Tolerances};
use crate::geometry::scene::Scene;
use crate::project::{
    squared_violation, FeatureResiduals, Manifold, Options, Outcome, Projector, Residuals,
    Violation,
};

use super::seeders::{SeedError, Seeder};

/// One projected seed.
#[derive(Debug, Clone)]
pub struct Trial {
    /// ‖φ(x̃)‖² of the seed, φ = [eq, max(0, ineq)].
    pub seed_error: f64,
    pub projection_ms: f64,
    /// The whole trial: seeding, projection and verdict, milliseconds.
    pub trial_ms: f64,
    pub iterations: usize,
    /// The solution when it passed the verdict.
    pub solution: Option<Vec<f64>>,
    /// Why it failed: violated named constraints with their amounts (from the verdict when
    /// the projection converged, else from the projection).
    pub violations: Vec<Violation>,
}

/// What Algorithm 1 produced on one scene.
#[derive(Debug, Clone)]
pub struct SolveReport {
    pub trials: Vec<Trial>,
}

impl SolveReport {
    pub fn feasible(&self) -> usize {
        self.trials.iter().filter(|t| t.solution.is_some()).count()
    }

    /// 1-based number of the first trial that gave a solution.
    pub fn first_feasible_trial(&self) -> Option<usize> {
        self.trials
            .iter()
            .position(|t| t.solution.is_some())
            .map(|i| i + 1)
    }

    /// (median, 90th percentile) of the projection times in milliseconds.
    pub fn projection_ms(&self) -> (f64, f64) {
        let mut t: Vec<f64> = self.trials.iter().map(|t| t.projection_ms).collect();
        (percentile(&mut t, 0.5), percentile(&mut t, 0.9))
    }

    /// Mean seed error over the trials.
    pub fn seed_error(&self) -> f64 {
        let n = self.trials.len().max(1) as f64;
        self.trials.iter().map(|t| t.seed_error).sum::<f64>() / n
    }

    /// The JSON of `dgcs solve --json`.
    pub fn to_json(&self, problem: &Problem) -> Value {
        let (median, p90) = self.projection_ms();
        let solutions: Vec<Value> = self
            .trials
            .iter()
            .filter_map(|t| t.solution.as_ref())
            .map(|x| named_values(problem, x))
            .collect();
        let per_trial: Vec<Value> = self
            .trials
            .iter()
            .map(|t| {
                let violations: Vec<Value> = t
                    .violations
                    .iter()
                    .map(|v| json!({"constraint": v.constraint, "amount": v.amount}))
                    .collect();
                json!({
                    "feasible": t.solution.is_some(),
                    "iterations": t.iterations,
                    "projection_ms": t.projection_ms,
                    "seed_error": t.seed_error,
                    "violations": violations,
                })
            })
            .collect();
        json!({
            "trials": self.trials.len(),
            "feasible": self.feasible(),
            "first_feasible_trial": self.first_feasible_trial(),
            "solutions": solutions,
            "projection_ms": { "median": median, "p90": p90 },
            "seed_error": self.seed_error(),
            "per_trial": per_trial,
        })
    }
}

/// x as {variable name → its values}.
pub fn named_values(problem: &Problem, x: &[f64]) -> Value {
    let mut m = Map::new();
    for v in &problem.variables {
        m.insert(v.name.clone(), json!(x[v.offset..v.offset + v.dim]));
    }
    Value::Object(m)
}

/// The value below which a fraction `q` of `values` lies (nearest rank); NaN when empty.
pub fn percentile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let rank = ((q * values.len() as f64).ceil() as usize).clamp(1, values.len());
    values[rank - 1]
}

/// Runs Algorithm 1: `trials` seeds from `seeder`, each projected with `options` onto every
/// constraint of the problem, kept when the exact verdict passes. A seeder error stops it.
pub fn solve(
    features: &Features,
    scene: &Scene,
    seeder: &mut dyn Seeder,
    trials: usize,
    rng: &mut ChaCha8Rng,
    options: Options,
    tolerances: Tolerances,
) -> Result<SolveReport, SeedError> {
    let problem = features.problem();
    let all = features.all();
    let mut residuals = FeatureResiduals::new(features, &all, scene);
    let mut projector =
        Projector::for_residuals(options, Manifold::of_problem(problem), &residuals);
    let n_eq = residuals.n_eq();
    let mut seed = vec![0.0; problem.dim()];
    let mut phi = vec![0.0; residuals.n_eq() + residuals.n_ineq()];
    let mut out = Vec::with_capacity(trials);
    for _ in 0..trials {
        let started = std::time::Instant::now();
        seeder.seed(scene, rng, &mut seed)?;
        residuals.eval_phi(&seed, &mut phi);
        let seed_error = squared_violation(&phi, n_eq);
        let outcome = projector.project(&mut residuals, &seed);
        let (solution, violations) = match &outcome {
            Outcome::Feasible { x, .. } => {
                let v = verdict(features, x, scene, tolerances);
                if v.feasible {
                    (Some(x.clone()), Vec::new())
                } else {
                    let violated = v
                        .violated()
                        .map(|c| Violation {
                            constraint: c.name.clone(),
                            amount: c.violation,
                        })
                        .collect();
                    (None, violated)
                }
            }
            Outcome::Infeasible { violations, .. } => (None, violations.clone()),
        };
        out.push(Trial {
            seed_error,
            projection_ms: outcome.time().as_secs_f64() * 1e3,
            trial_ms: started.elapsed().as_secs_f64() * 1e3,
            iterations: outcome.iterations(),
            solution,
            violations,
        });
    }
    Ok(SolveReport { trials: out })
}

#[cfg(test)]
mod tests {
    use super::percentile;

    #[test]
    fn percentiles_use_the_nearest_rank() {
        let mut v = [5.0, 1.0, 4.0, 2.0, 3.0, 6.0, 7.0, 8.0, 9.0, 10.0];
        assert_eq!(percentile(&mut v, 0.5), 5.0);
        assert_eq!(percentile(&mut v, 0.9), 9.0);
        assert_eq!(percentile(&mut [2.5], 0.9), 2.5);
        assert!(percentile(&mut [], 0.5).is_nan());
    }
}
