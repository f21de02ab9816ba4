//! The problem's analytic features as [`Residuals`]: a subset of its constraints on one
//! scene, rows reordered equality-first, each row labelled with its constraint's name.

use crate::check::problem::Sense;
use crate::features::{Features, Workspace};
use crate::geometry::scene::Scene;

use super::Residuals;

/// Residuals of `constraints` of a problem on a scene; reusable across scenes.
pub struct FeatureResiduals<'a> {
    features: &'a Features,
    constraints: Vec<usize>,
    scene: Scene,
    ws: Workspace,
    n_eq: usize,
    /// `order[k]` is the row of `Features::eval` placed at position k (eq rows first).
    order: Vec<usize>,
    /// Name of the constraint of each placed row.
    labels: Vec<String>,
    /// Whether `order` is the identity (then eval writes straight into the caller's rows).
    in_order: bool,
    raw_phi: Vec<f64>,
    raw_jac: Vec<f64>,
}

impl<'a> FeatureResiduals<'a> {
    pub fn new(features: &'a Features, constraints: &[usize], scene: &Scene) -> Self {
        let problem = features.problem();
        let mut eq = Vec::new();
        let mut ineq = Vec::new();
        let mut row = 0;
        for &c in constraints {
            for r in features.rows(c) {
                match r.sense {
                    Sense::Eq => eq.push((row, c)),
                    Sense::Ineq => ineq.push((row, c)),
                }
                row += 1;
            }
        }
        let n_eq = eq.len();
        let placed: Vec<(usize, usize)> = eq.into_iter().chain(ineq).collect();
        let order: Vec<usize> = placed.iter().map(|p| p.0).collect();
        let labels = placed
            .iter()
            .map(|p| problem.constraints[p.1].name.clone())
            .collect();
        let in_order = order.iter().enumerate().all(|(k, &r)| k == r);
        let dim = problem.dim();
        FeatureResiduals {
            features,
            constraints: constraints.to_vec(),
            scene: scene.clone(),
            ws: features.workspace(),
            n_eq,
            raw_phi: vec![0.0; row],
            raw_jac: if in_order {
                Vec::new()
            } else {
                vec![0.0; row * dim]
            },
            order,
            labels,
            in_order,
        }
    }

    /// Evaluates on another scene from now on.
    pub fn set_scene(&mut self, scene: &Scene) {
        self.scene.clone_from(scene);
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    pub fn constraints(&self) -> &[usize] {
        &self.constraints
    }

    /// φ only (no Jacobian), in the placed order: for seed errors.
    pub fn eval_phi(&mut self, x: &[f64], phi: &mut [f64]) {
        self.features.eval(
            &self.constraints,
            x,
            &self.scene,
            &mut self.ws,
            &mut self.raw_phi,
            None,
        );
        for (k, &r) in self.order.iter().enumerate() {
            phi[k] = self.raw_phi[r];
        }
    }
}

impl Residuals for FeatureResiduals<'_> {
    fn n_x(&self) -> usize {
        self.features.problem().dim()
    }

    fn n_eq(&self) -> usize {
        self.n_eq
    }

    fn n_ineq(&self) -> usize {
        self.order.len() - self.n_eq
    }

    fn eval(&mut self, x: &[f64], phi: &mut [f64], jac: &mut [f64]) {
        let f = self.features;
        if self.in_order {
            f.eval(
                &self.constraints,
                x,
                &self.scene,
                &mut self.ws,
                phi,
                Some(jac),
            );
            return;
        }
        f.eval(
            &self.constraints,
            x,
            &self.scene,
            &mut self.ws,
            &mut self.raw_phi,
            Some(&mut self.raw_jac),
        );
        let n = x.len();
        for (k, &r) in self.order.iter().enumerate() {
            phi[k] = self.raw_phi[r];
            jac[k * n..(k + 1) * n].copy_from_slice(&self.raw_jac[r * n..(r + 1) * n]);
        }
    }

    fn row_label(&self, row: usize) -> &str {
        &self.labels[row]
    }

    fn set_jacobian_floor(&mut self, floor: f64) {
        self.ws.set_jacobian_floor(floor);
    }
}
