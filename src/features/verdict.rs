//! The final feasibility check of a full assignment, per named constraint.
//!
//! Every row is checked against [`Tolerances`]; collision constraints are checked with the
//! EXACT geometry (the URDF collision shapes, boxes and the table through parry, see
//! `geometry::collision`), not with the sphere rows, so the sphere approximation can never
//! let a colliding sample pass: a body pair passes when `margin − d_exact <= tol.ineq`.

use serde::Serialize;

use crate::check::problem::Sense;
use crate::geometry::scene::Scene;

use super::collision::BodyPlan;
use super::{BoundScene, Features, Plan};
use crate::geometry::collision::{
    box_at, exact_signed_distance, obstacle_shapes, table_shape, PlacedShape, RobotGeometry,
};
use crate::geometry::robot::se2_to_isometry;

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
    let mut geometry = features.geometry.clone();
    let mut constraints = Vec::new();
    let scene = &features.bind(scene);
    for (ci, c) in features.constraints.iter().enumerate() {
        if let Plan::Collision {
            bodies,
            pairs,
            margin,
        } = &c.plan
        {
            let mut seen: Vec<(usize, usize)> = Vec::new();
            let mut worst: Option<(f64, String)> = None;
            for p in pairs {
                if seen.contains(&(p.spheres, p.other)) {
                    continue;
                }
                seen.push((p.spheres, p.other));
                let a = features.exact_shapes(&bodies[p.spheres], x, scene, &mut geometry, &mut ws);
                let b = features.exact_shapes(&bodies[p.other], x, scene, &mut geometry, &mut ws);
                // a body the scene cannot place (missing entity or base) never passes
                let d = match (a, b) {
                    (Some(a), Some(b)) => exact_signed_distance(&a, &b),
                    _ => f64::NAN,
                };
                let amount = if d.is_nan() {
                    f64::INFINITY
                } else {
                    (margin - d).max(0.0)
                };
                if worst.as_ref().is_none_or(|w| amount > w.0) {
                    let label = format!(
                        "{} vs {} (exact distance {d:.4} m)",
                        super::collision::body_name(&bodies[p.spheres], features),
                        super::collision::body_name(&bodies[p.other], features)
                    );
                    worst = Some((amount, label));
                }
            }
            let violation = worst.as_ref().map_or(0.0, |w| w.0);
            constraints.push(ConstraintVerdict {
                name: c.name.clone(),
                violation,
                feasible: violation <= tol.ineq,
                worst_row: worst.filter(|w| w.0 > 0.0).map(|w| w.1),
            });
            continue;
        }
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

impl Features {
    /// World collision shapes of a body for the exact check.
    fn exact_shapes(
        &self,
        body: &BodyPlan,
        x: &[f64],
        scene: &BoundScene,
        geometry: &mut [RobotGeometry],
        ws: &mut super::Workspace,
    ) -> Option<Vec<PlacedShape>> {
        let finite = |iso: &nalgebra::Isometry3<f64>| {
            iso.translation.vector.iter().all(|v| v.is_finite())
                && iso.rotation.coords.iter().all(|v| v.is_finite())
        };
        let shapes = match body {
            BodyPlan::Robot { robot, q, base } => {
                let k = &self.robots[*robot];
                let root = match base {
                    Some(s) => se2_to_isometry(x[s.global], x[s.global + 1], x[s.global + 2]),
                    None => scene.fixed_base(*robot)?,
                };
                let q = &x[q.global..q.global + k.robot.dof()];
                if !finite(&root) || q.iter().any(|v| !v.is_finite()) {
                    return None;
                }
                geometry[*robot].place(q, &root)
            }
            BodyPlan::Object { entity, pose } => {
                self.eval_pose(pose, x, scene, &mut ws.jets, &mut ws.fk_cache, false);
                let size = scene.object(*entity)?.size;
                if !finite(&ws.jets[0].iso) {
                    return None;
                }
                vec![box_at(size, ws.jets[0].iso)]
            }
            BodyPlan::Obstacles(entity) => obstacle_shapes(scene.obstacles(*entity)),
            BodyPlan::Table => vec![table_shape(&scene.scene().table)],
        };
        Some(shapes)
    }
}
