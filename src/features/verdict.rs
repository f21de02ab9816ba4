//! The final feasibility check of a full assignment, per named constraint.

use serde::Serialize;

use crate::check::problem::Sense;
use crate::geometry::scene::Scene;

use super::Features;

/// Tolerances of the verdict: equality rows must satisfy |φ| <= `eq`, inequality rows
/// φ <= `ineq` (metres or radians, as the row is). Defaults 1e-3 both.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Tolerances {
    pub eq: f64,
    pub ineq: f64,
}

impl Default for Tolerances {
    fn default() -> Self {
        Tolerances {
            eq: 1e-3,
            ineq: 1e-3,
        }
    }
}

/// One named constraint's outcome: its largest violation (|φ| of equality rows, positive
/// part of inequality rows) and the row that has it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConstraintVerdict {
    pub name: String,
    pub violation: f64,
    pub worst_row: Option<String>,
    pub feasible: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Verdict {
    pub feasible: bool,
    pub constraints: Vec<ConstraintVerdict>,
}

impl Verdict {
    /// The constraints that fail.
    pub fn violated(&self) -> impl Iterator<Item = &ConstraintVerdict> {
        self.constraints.iter().filter(|c| !c.feasible)
    }
}

/// Checks every constraint of the problem at `x` in `scene`.
pub fn verdict(features: &Features, x: &[f64], scene: &Scene, tol: Tolerances) -> Verdict {
    let mut ws = features.workspace();
    let mut constraints = Vec::new();
    for (ci, c) in features.constraints.iter().enumerate() {
        let mut phi = vec![0.0; c.rows.len()];
        features.eval(&[ci], x, scene, &mut ws, &mut phi, None);
        let mut worst: Option<(f64, usize)> = None;
        let mut feasible = true;
        for (r, (v, row)) in phi.iter().zip(&c.rows).enumerate() {
            let (amount, ok) = match row.sense {
                Sense::Eq => (v.abs(), v.abs() <= tol.eq),
                Sense::Ineq => (v.max(0.0), *v <= tol.ineq),
            };
            // NaN rows (missing scene data, degenerate input) are never feasible
            let amount = if v.is_nan() { f64::INFINITY } else { amount };
            feasible &= ok && !v.is_nan();
            if worst.is_none_or(|(w, _)| amount > w) {
                worst = Some((amount, r));
            }
        }
        constraints.push(ConstraintVerdict {
            name: c.name.clone(),
            violation: worst.map_or(0.0, |w| w.0),
            worst_row: worst
                .filter(|w| w.0 > 0.0)
                .map(|w| c.rows[w.1].label.clone()),
            feasible,
        });
    }
    Verdict {
        feasible: constraints.iter().all(|c| c.feasible),
        constraints,
    }
}
