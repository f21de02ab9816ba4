//! Projection Π(x̃): from a seed, find a nearby x with φ_eq(x) = 0 and φ_ineq(x) ≤ 0
//! (problem (2) of the paper, solved approximately from the seed).
//!
//! The solvers work on any [`Residuals`]; [`FeatureResiduals`] adapts the problem's
//! analytic features. The default, [`Method::LevenbergMarquardt`], is a damped Gauss–Newton
//! on the equality rows and the violated inequality rows; docs/projection.md says why it won
//! over the augmented Lagrangian and the clarabel SQP that are kept for comparison.

mod adapter;
mod gauss_newton;
mod linalg;
mod manifold;
mod sparsity;
mod sqp;

use std::time::Duration;

pub use adapter::FeatureResiduals;
pub use manifold::Manifold;
pub use sparsity::{RowGroup, Sparsity};

/// Constraint rows of a problem instance, evaluated with their Jacobian.
pub trait Residuals {
    fn n_x(&self) -> usize;
    fn n_eq(&self) -> usize;
    fn n_ineq(&self) -> usize;
    /// Where `eval` stores the Jacobian's entries; the default is every entry, row-major
    /// (n_eq + n_ineq) × n_x.
    fn sparsity(&self) -> Sparsity {
        Sparsity::dense(self.n_eq() + self.n_ineq(), self.n_x())
    }
    /// Eq rows then ineq rows (feasible when ≤ 0); `jac` the entries in the layout of
    /// [`Residuals::sparsity`].
    fn eval(&mut self, x: &[f64], phi: &mut [f64], jac: &mut [f64]);
    /// Name of the constraint a row belongs to (several rows may share one name).
    fn row_label(&self, row: usize) -> &str;
    /// Tells the implementation that the solver needs neither the Jacobian nor the exact
    /// value of inequality rows below `floor`: it may leave their Jacobian zero and report
    /// any value below `floor` for them. `f64::NEG_INFINITY` asks for every row exactly.
    fn set_row_floor(&mut self, _floor: f64) {}
}

/// Which algorithm projects.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Method {
    /// Damped Gauss–Newton on eq rows and violated ineq rows (the default).
    #[value(name = "lm")]
    LevenbergMarquardt,
    /// Augmented Lagrangian (rai/KOMO style): outer multiplier updates around Gauss–Newton
    /// steps on a proximity term ‖x − x̃‖² plus the shifted penalties.
    #[value(name = "al")]
    AugmentedLagrangian,
    /// Sequential QP: each step solves the linearized problem with clarabel.
    #[value(name = "sqp")]
    Sqp,
}

/// Settings of a projection. Tolerances are in the constraints' units (metres, radians).
#[derive(Debug, Clone, Copy)]
pub struct Options {
    pub method: Method,
    /// Largest |eq row| and ineq row accepted as converged.
    pub tol: f64,
    /// Inequality rows are pushed to ≤ −margin, so that a converged point is strictly inside.
    pub ineq_margin: f64,
    /// Most solver iterations (accepted or rejected steps each count).
    pub max_iterations: usize,
    /// Longest step in x (Euclidean norm over all coordinates).
    pub max_step: f64,
    /// Levenberg–Marquardt damping λ at the seed (then adapted to each step's gain ratio).
    pub initial_damping: f64,
    /// Stop as stuck when ½‖r‖² improved by less than this fraction over `stall_window` steps.
    pub stall_fraction: f64,
    pub stall_window: usize,
}

impl Default for Options {
    fn default() -> Options {
        Options {
            method: Method::LevenbergMarquardt,
            tol: 1e-4,
            ineq_margin: 1e-4,
            max_iterations: 100,
            max_step: 1.0,
            initial_damping: 3e-2,
            stall_fraction: 3e-3,
            stall_window: 4,
        }
    }
}

/// A violated named constraint and by how much (largest |eq| or positive ineq row).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Violation {
    pub constraint: String,
    pub amount: f64,
}

/// What a projection produced.
#[derive(Debug, Clone)]
pub enum Outcome {
    Feasible {
        x: Vec<f64>,
        iterations: usize,
        time: Duration,
    },
    /// Not converged; `x` is where the solver stopped.
    Infeasible {
        x: Vec<f64>,
        iterations: usize,
        time: Duration,
        violations: Vec<Violation>,
    },
}

impl Outcome {
    pub fn is_feasible(&self) -> bool {
        matches!(self, Outcome::Feasible { .. })
    }

    pub fn x(&self) -> &[f64] {
        match self {
            Outcome::Feasible { x, .. } | Outcome::Infeasible { x, .. } => x,
        }
    }

    pub fn time(&self) -> Duration {
        match self {
            Outcome::Feasible { time, .. } | Outcome::Infeasible { time, .. } => *time,
        }
    }

    pub fn iterations(&self) -> usize {
        match self {
            Outcome::Feasible { iterations, .. } | Outcome::Infeasible { iterations, .. } => {
                *iterations
            }
        }
    }
}

/// Reusable projection state: every buffer is sized once, so projecting allocates only the
/// returned solution.
#[derive(Debug, Clone)]
pub struct Projector {
    pub options: Options,
    manifold: Manifold,
    ws: gauss_newton::Workspace,
}

impl Projector {
    /// A projector for rows whose Jacobian has the layout `sparsity` on `manifold`.
    pub fn new(options: Options, manifold: Manifold, sparsity: Sparsity) -> Projector {
        Projector {
            options,
            manifold,
            ws: gauss_newton::Workspace::new(sparsity),
        }
    }

    /// A projector sized for `residuals`.
    pub fn for_residuals<R: Residuals>(
        options: Options,
        manifold: Manifold,
        residuals: &R,
    ) -> Projector {
        Projector::new(options, manifold, residuals.sparsity())
    }

    /// Projects `seed` onto the constraints of `residuals`.
    pub fn project<R: Residuals>(&mut self, residuals: &mut R, seed: &[f64]) -> Outcome {
        assert_eq!(seed.len(), residuals.n_x(), "seed has the wrong dimension");
        let start = std::time::Instant::now();
        // Levenberg–Marquardt reads only the rows within the margin of activity
        residuals.set_row_floor(match self.options.method {
            Method::LevenbergMarquardt => -self.options.ineq_margin,
            Method::AugmentedLagrangian | Method::Sqp => f64::NEG_INFINITY,
        });
        let iterations = match self.options.method {
            Method::LevenbergMarquardt => gauss_newton::levenberg_marquardt(
                &mut self.ws,
                &self.options,
                &self.manifold,
                residuals,
                seed,
            ),
            Method::AugmentedLagrangian => gauss_newton::augmented_lagrangian(
                &mut self.ws,
                &self.options,
                &self.manifold,
                residuals,
                seed,
            ),
            Method::Sqp => sqp::sqp(&mut self.ws, &self.options, &self.manifold, residuals, seed),
        };
        let time = start.elapsed();
        let x = self.ws.x.clone();
        let violations = violations(residuals, &self.ws.phi, self.options.tol);
        if violations.is_empty() {
            Outcome::Feasible {
                x,
                iterations,
                time,
            }
        } else {
            Outcome::Infeasible {
                x,
                iterations,
                time,
                violations,
            }
        }
    }
}

/// Named constraints whose rows in `phi` exceed `tol`, each with its largest violation,
/// worst first.
pub fn violations<R: Residuals>(residuals: &R, phi: &[f64], tol: f64) -> Vec<Violation> {
    let n_eq = residuals.n_eq();
    let mut out: Vec<Violation> = Vec::new();
    for (row, &v) in phi.iter().enumerate() {
        let amount = if row < n_eq { v.abs() } else { v.max(0.0) };
        if amount <= tol {
            continue;
        }
        let label = residuals.row_label(row);
        match out.iter_mut().find(|o| o.constraint == label) {
            Some(o) => o.amount = o.amount.max(amount),
            None => out.push(Violation {
                constraint: label.to_string(),
                amount,
            }),
        }
    }
    out.sort_by(|a, b| b.amount.total_cmp(&a.amount));
    out
}

/// ‖φ‖² with φ = [eq, max(0, ineq)]: the paper's seed error.
pub fn squared_violation(phi: &[f64], n_eq: usize) -> f64 {
    phi.iter()
        .enumerate()
        .map(|(i, &v)| if i < n_eq { v * v } else { v.max(0.0).powi(2) })
        .sum()
}

#[cfg(test)]
mod tests;
