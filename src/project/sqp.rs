//! Sequential quadratic programming with clarabel: each step is the shortest dx that
//! satisfies the linearized rows within a box trust region. Kept for the comparison in
//! benches/projection.rs: a fresh clarabel solver per step costs milliseconds.

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettings, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, ZeroConeT,
};

use super::gauss_newton::{converged, Workspace};
use super::{Manifold, Options, Residuals};

/// Runs SQP from `seed`; the iterate ends in `ws.x` with its rows in `ws.phi`.
pub fn sqp<R: Residuals>(
    ws: &mut Workspace,
    opts: &Options,
    manifold: &Manifold,
    res: &mut R,
    seed: &[f64],
) -> usize {
    ws.start(seed, manifold);
    let n = ws.n_x;
    let n_eq = res.n_eq();
    let n_rows = ws.n_rows;
    let settings = DefaultSettings {
        verbose: false,
        ..DefaultSettings::default()
    };
    let p = CscMatrix::identity(n);
    let q = vec![0.0; n];
    let mut previous = f64::INFINITY;
    let mut dense = vec![0.0; n_rows * n];
    for it in 0..opts.max_iterations {
        res.eval(&ws.x, &mut ws.phi, &mut ws.jac);
        if converged(&ws.phi, n_eq, opts.tol) {
            return it;
        }
        let violation = super::squared_violation(&ws.phi, n_eq);
        if violation > (1.0 - opts.stall_fraction) * previous {
            return it;
        }
        previous = violation;
        ws.sparsity.to_dense(&ws.jac, &mut dense);
        // rows: J_eq dx = −φ_eq; J_in dx ≤ −φ_in − margin; |dx_i| ≤ max_step
        let (mut ri, mut ci, mut vi) = (Vec::new(), Vec::new(), Vec::new());
        for row in 0..n_rows {
            for col in 0..n {
                let v = dense[row * n + col];
                if v != 0.0 {
                    ri.push(row);
                    ci.push(col);
                    vi.push(v);
                }
            }
        }
        for col in 0..n {
            ri.extend([n_rows + 2 * col, n_rows + 2 * col + 1]);
            ci.extend([col, col]);
            vi.extend([1.0, -1.0]);
        }
        let a = CscMatrix::new_from_triplets(n_rows + 2 * n, n, ri, ci, vi);
        let mut b: Vec<f64> = (0..n_rows)
            .map(|row| {
                if row < n_eq {
                    -ws.phi[row]
                } else {
                    -ws.phi[row] - opts.ineq_margin
                }
            })
            .collect();
        b.extend(std::iter::repeat_n(opts.max_step, 2 * n));
        let mut cones = vec![NonnegativeConeT(n_rows - n_eq + 2 * n)];
        if n_eq > 0 {
            cones.insert(0, ZeroConeT(n_eq));
        }
        let solved = DefaultSolver::new(&p, &q, &a, &b, &cones, settings.clone())
            .ok()
            .and_then(|mut solver| {
                solver.solve();
                matches!(
                    solver.solution.status,
                    SolverStatus::Solved | SolverStatus::AlmostSolved
                )
                .then(|| ws.dx.copy_from_slice(&solver.solution.x))
            });
        // an inconsistent linearization falls back to a damped least-squares step
        if solved.is_none() && !ws.damped_step(n_eq, opts.ineq_margin, 1e-2) {
            return it + 1;
        }
        ws.take_step(opts.max_step, manifold);
    }
    res.eval(&ws.x, &mut ws.phi, &mut ws.jac);
    opts.max_iterations
}
