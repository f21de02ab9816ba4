//! The problem's analytic features as [`Residuals`]: a subset of its constraints on one
//! scene, rows reordered equality-first, each row labelled with its constraint's name.

use crate::check::problem::Sense;
use crate::features::{BoundScene, Features, Workspace};
use crate::geometry::scene::Scene;

use super::{Residuals, RowGroup, Sparsity};

/// Residuals of `constraints` of a problem on a scene; reusable across scenes.
pub struct FeatureResiduals<'a> {
    features: &'a Features,
    constraints: Vec<usize>,
    scene: BoundScene<'static>,
    ws: Workspace,
    n_eq: usize,
    /// `order[k]` is the row of `Features::eval` placed at position k (eq rows first).
    order: Vec<usize>,
    /// Name of the constraint of each placed row.
    labels: Vec<String>,
    /// The Jacobian's layout: [`Features::eval_local`]'s blocks, one group per run of rows
    /// of one constraint and one sense, so `eval` writes the caller's values directly.
    sparsity: Sparsity,
    raw_phi: Vec<f64>,
}

impl<'a> FeatureResiduals<'a> {
    pub fn new(features: &'a Features, constraints: &[usize], scene: &Scene) -> Self {
        let problem = features.problem();
        // runs of rows of one constraint and one sense: (sense, first raw row, rows,
        // constraint, offset of the run's values)
        let mut runs: Vec<(Sense, usize, usize, usize, usize)> = Vec::new();
        let (mut row, mut at) = (0, 0);
        for &c in constraints {
            let width = features.columns(c).len();
            for (k, r) in features.rows(c).iter().enumerate() {
                match runs.last_mut() {
                    Some(run) if run.3 == c && run.0 == r.sense && k > 0 => run.2 += 1,
                    _ => runs.push((r.sense, row, 1, c, at + k * width)),
                }
                row += 1;
            }
            at += features.rows(c).len() * width;
        }
        let mut order = Vec::with_capacity(row);
        let mut labels = Vec::with_capacity(row);
        let mut groups = Vec::with_capacity(runs.len());
        for sense in [Sense::Eq, Sense::Ineq] {
            for &(_, first, len, c, offset) in runs.iter().filter(|r| r.0 == sense) {
                groups.push(RowGroup {
                    rows: order.len()..order.len() + len,
                    columns: features.columns(c),
                    offset,
                });
                order.extend(first..first + len);
                labels.extend(std::iter::repeat_n(
                    problem.constraints[c].name.clone(),
                    len,
                ));
            }
        }
        let n_eq = runs.iter().filter(|r| r.0 == Sense::Eq).map(|r| r.2).sum();
        let sparsity = Sparsity::new(problem.dim(), row, groups);
        debug_assert_eq!(sparsity.len(), at);
        FeatureResiduals {
            features,
            constraints: constraints.to_vec(),
            scene: features.bind(scene).into_owned(),
            ws: features.workspace(),
            n_eq,
            raw_phi: vec![0.0; row],
            order,
            labels,
            sparsity,
        }
    }

    /// Evaluates on another scene from now on.
    pub fn set_scene(&mut self, scene: &Scene) {
        self.features.rebind(&mut self.scene, scene);
    }

    pub fn scene(&self) -> &Scene {
        self.scene.scene()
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

    fn sparsity(&self) -> Sparsity {
        self.sparsity.clone()
    }

    fn eval(&mut self, x: &[f64], phi: &mut [f64], jac: &mut [f64]) {
        self.features.eval_local(
            &self.constraints,
            x,
            &self.scene,
            &mut self.ws,
            &mut self.raw_phi,
            jac,
        );
        for (p, &r) in phi.iter_mut().zip(&self.order) {
            *p = self.raw_phi[r];
        }
    }

    fn row_label(&self, row: usize) -> &str {
        &self.labels[row]
    }

    fn set_row_floor(&mut self, floor: f64) {
        self.ws.set_row_floor(floor);
    }
}
