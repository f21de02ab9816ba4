//! Gauss–Newton projections: Levenberg–Marquardt on the violation (the default) and the
//! augmented Lagrangian around it.

use super::linalg::{
    active_norm2, cholesky, cholesky_solve, normal_equations, Elimination, FactorPattern,
    NormalLayout,
};
use super::{Manifold, Options, Residuals, RowGroup, Sparsity};

/// Buffers shared by the solvers, sized once for the rows' Jacobian layout.
#[derive(Debug, Clone)]
pub struct Workspace {
    pub n_x: usize,
    pub n_rows: usize,
    pub sparsity: Sparsity,
    /// Current iterate; the solution after a solve.
    pub x: Vec<f64>,
    /// φ at `x` (raw rows: eq then ineq).
    pub phi: Vec<f64>,
    /// Jacobian entries at `x` in the layout `sparsity`.
    pub jac: Vec<f64>,
    seed: Vec<f64>,
    x_try: Vec<f64>,
    phi_try: Vec<f64>,
    jac_try: Vec<f64>,
    /// Least-squares residual of each row and whether the row is in the least squares.
    r: Vec<f64>,
    active: Vec<bool>,
    r_try: Vec<f64>,
    active_try: Vec<bool>,
    /// Augmented-Lagrangian shift λ/μ per row (zero for plain Levenberg–Marquardt).
    shift: Vec<f64>,
    /// Fill-reducing elimination order: `order[p]` is the column of x at position p, and
    /// `pos` the inverse. The normal equations are built in this order (`normal`: the
    /// layout with positions for columns), so the factorization needs no reordering.
    order: Vec<usize>,
    pos: Vec<usize>,
    normal: NormalLayout,
    /// Lower triangle of the normal matrix and the gradient, in positions.
    h: Vec<f64>,
    g: Vec<f64>,
    /// Cholesky factor of the damped normal matrix, where it can be nonzero, and its
    /// inverse diagonal.
    l: Vec<f64>,
    pattern: FactorPattern,
    inv: Vec<f64>,
    /// Scratch: the group blocks of the normal equations; the solve's right-hand side.
    scratch: Vec<f64>,
    col: Vec<f64>,
    pub(super) dx: Vec<f64>,
}

impl Workspace {
    pub fn new(sparsity: Sparsity) -> Workspace {
        let (n_x, n_rows) = (sparsity.n_x(), sparsity.n_rows());
        let w = sparsity.max_width();
        let elim = Elimination::new(&sparsity);
        let pos = elim.positions();
        let groups = sparsity
            .groups()
            .iter()
            .map(|g| RowGroup {
                rows: g.rows.clone(),
                columns: g.columns.iter().map(|&c| pos[c]).collect(),
                offset: g.offset,
            })
            .collect();
        let normal = Sparsity::new(n_x, n_rows, groups);
        let pattern = FactorPattern::of(&normal);
        let normal = NormalLayout::new(normal);
        Workspace {
            n_x,
            n_rows,
            x: vec![0.0; n_x],
            phi: vec![0.0; n_rows],
            jac: vec![0.0; sparsity.len()],
            seed: vec![0.0; n_x],
            x_try: vec![0.0; n_x],
            phi_try: vec![0.0; n_rows],
            jac_try: vec![0.0; sparsity.len()],
            r: vec![0.0; n_rows],
            active: vec![false; n_rows],
            r_try: vec![0.0; n_rows],
            active_try: vec![false; n_rows],
            shift: vec![0.0; n_rows],
            order: elim.order,
            pos,
            normal,
            h: vec![0.0; n_x * n_x],
            g: vec![0.0; n_x],
            l: vec![0.0; n_x * n_x],
            pattern,
            inv: vec![0.0; n_x],
            scratch: vec![0.0; w * w + w],
            col: vec![0.0; n_x],
            dx: vec![0.0; n_x],
            sparsity,
        }
    }

    /// Starts a solve at the retracted seed.
    pub(super) fn start(&mut self, seed: &[f64], manifold: &Manifold) {
        self.x.copy_from_slice(seed);
        manifold.retract(&mut self.x);
        self.seed.copy_from_slice(&self.x);
        self.shift.fill(0.0);
    }

    /// Moves `x` by `step` (clipped to `max_step`) and retracts.
    pub(super) fn take_step(&mut self, max_step: f64, manifold: &Manifold) {
        clip(&mut self.dx, max_step);
        for (x, d) in self.x.iter_mut().zip(&self.dx) {
            *x += d;
        }
        manifold.retract(&mut self.x);
    }

    /// The normal equations of the active rows at `x` (plus `w` on the diagonal and the
    /// proximity gradient, for the augmented Lagrangian), in positions.
    fn build_normal(&mut self, w: f64) {
        normal_equations(
            &self.normal,
            &self.jac,
            &self.r,
            &self.active,
            &mut self.h,
            &mut self.g,
            &mut self.scratch,
        );
        if w > 0.0 {
            let n = self.n_x;
            for (a, &p) in self.pos.iter().enumerate() {
                self.h[p * n + p] += w;
                self.g[p] += w * (self.x[a] - self.seed[a]);
            }
        }
    }

    /// One damped Gauss–Newton step from the rows at `x` into `dx` (no shift, no proximity).
    /// False when the damped normal matrix is singular.
    pub(super) fn damped_step(&mut self, n_eq: usize, margin: f64, lambda: f64) -> bool {
        self.shift.fill(0.0);
        residual(
            &self.phi,
            &self.shift,
            n_eq,
            margin,
            &mut self.r,
            &mut self.active,
        );
        self.build_normal(0.0);
        self.solve_damped(lambda)
    }

    /// `dx = −(H + λI)⁻¹ g`. False when H + λI is not positive definite.
    fn solve_damped(&mut self, lambda: f64) -> bool {
        let n = self.n_x;
        for a in 0..n {
            let row = a * n..a * n + a + 1;
            self.l[row.clone()].copy_from_slice(&self.h[row]);
            self.l[a * n + a] += lambda;
        }
        if !cholesky(&mut self.l, n, &mut self.inv, &self.pattern) {
            return false;
        }
        for (c, &g) in self.col.iter_mut().zip(&self.g) {
            *c = -g;
        }
        cholesky_solve(&self.l, n, &self.inv, &self.pattern, &mut self.col);
        for (&c, &a) in self.col.iter().zip(&self.order) {
            self.dx[a] = c;
        }
        true
    }

    /// Decrease of the Gauss–Newton model ½‖r + J dx‖² (+ ½ w ‖x + dx − seed‖²) for the
    /// step in `dx`: −gᵀdx − ½ (‖J dx‖² + w ‖dx‖²).
    fn model_decrease(&self, w: f64) -> f64 {
        let gdx: f64 = self
            .pos
            .iter()
            .zip(&self.dx)
            .map(|(&p, d)| self.g[p] * d)
            .sum();
        let curvature = active_norm2(&self.sparsity, &self.jac, &self.active, &self.dx)
            + w * self.dx.iter().map(|d| d * d).sum::<f64>();
        -gdx - 0.5 * curvature
    }
}

fn clip(dx: &mut [f64], max_norm: f64) {
    let n = dx.iter().map(|v| v * v).sum::<f64>().sqrt();
    if n > max_norm {
        let s = max_norm / n;
        dx.iter_mut().for_each(|v| *v *= s);
    }
}

/// Whether raw rows satisfy the tolerance.
pub fn converged(phi: &[f64], n_eq: usize, tol: f64) -> bool {
    phi.iter()
        .enumerate()
        .all(|(i, &v)| if i < n_eq { v.abs() <= tol } else { v <= tol })
}

/// Least-squares residuals of raw rows: eq rows shifted, ineq rows only while
/// `φ + margin + shift > 0`. Returns ½‖r‖².
fn residual(
    phi: &[f64],
    shift: &[f64],
    n_eq: usize,
    margin: f64,
    r: &mut [f64],
    active: &mut [bool],
) -> f64 {
    let mut cost = 0.0;
    for i in 0..phi.len() {
        let v = if i < n_eq {
            phi[i] + shift[i]
        } else {
            phi[i] + margin + shift[i]
        };
        let on = i < n_eq || v > 0.0;
        active[i] = on;
        r[i] = if on { v } else { 0.0 };
        cost += 0.5 * r[i] * r[i];
    }
    cost
}

fn proximity(x: &[f64], seed: &[f64]) -> f64 {
    x.iter().zip(seed).map(|(a, b)| (a - b) * (a - b)).sum()
}

/// How a Gauss–Newton run ends.
#[derive(Debug, Clone, Copy)]
struct Stop {
    max_iterations: usize,
    /// Return as soon as the raw rows converge.
    at_feasible: bool,
    /// Return after an accepted step that improved the cost by less than this fraction
    /// (the inner loop of the augmented Lagrangian).
    at_small_gain: Option<f64>,
}

/// Levenberg–Marquardt on ½‖r(x)‖² + ½ w ‖x − seed‖². Leaves `ws.x`, `ws.phi` and `ws.jac`
/// at the last accepted point; returns the number of iterations.
fn gauss_newton<R: Residuals>(
    ws: &mut Workspace,
    opts: &Options,
    manifold: &Manifold,
    res: &mut R,
    w: f64,
    stop: Stop,
) -> usize {
    let n = ws.n_x;
    let n_eq = res.n_eq();
    res.eval(&ws.x, &mut ws.phi, &mut ws.jac);
    let mut cost = residual(
        &ws.phi,
        &ws.shift,
        n_eq,
        opts.ineq_margin,
        &mut ws.r,
        &mut ws.active,
    ) + 0.5 * w * proximity(&ws.x, &ws.seed);
    // Nielsen's damping schedule: λ follows the gain ratio of each step (actual over
    // predicted decrease), and grows ever faster (ν doubles) over consecutive rejections.
    let mut lambda = opts.initial_damping;
    let mut nu = 2.0;
    // cost `stall_window` accepted steps ago, kept as a small ring in `stall`
    let mut stall = [f64::INFINITY; 32];
    let window = opts.stall_window.clamp(1, stall.len());
    let mut accepted = 0usize;
    let mut fresh_normal = false;
    for it in 0..stop.max_iterations {
        if stop.at_feasible && converged(&ws.phi, n_eq, opts.tol) {
            return it;
        }
        if !fresh_normal {
            ws.build_normal(w);
            fresh_normal = true;
        }
        if !ws.solve_damped(lambda) {
            lambda *= 10.0;
            continue;
        }
        clip(&mut ws.dx, opts.max_step);
        for a in 0..n {
            ws.x_try[a] = ws.x[a] + ws.dx[a];
        }
        let predicted = ws.model_decrease(w);
        manifold.retract(&mut ws.x_try);
        res.eval(&ws.x_try, &mut ws.phi_try, &mut ws.jac_try);
        let cost_try = residual(
            &ws.phi_try,
            &ws.shift,
            n_eq,
            opts.ineq_margin,
            &mut ws.r_try,
            &mut ws.active_try,
        ) + 0.5 * w * proximity(&ws.x_try, &ws.seed);
        if cost_try < cost {
            std::mem::swap(&mut ws.x, &mut ws.x_try);
            std::mem::swap(&mut ws.phi, &mut ws.phi_try);
            std::mem::swap(&mut ws.jac, &mut ws.jac_try);
            std::mem::swap(&mut ws.r, &mut ws.r_try);
            std::mem::swap(&mut ws.active, &mut ws.active_try);
            let gain = (cost - cost_try) / cost.max(f64::MIN_POSITIVE);
            let cost_before = cost;
            cost = cost_try;
            fresh_normal = false;
            let rho = (cost_before - cost_try) / predicted.max(f64::MIN_POSITIVE);
            lambda = (lambda * (1.0 / 3.0f64).max(1.0 - (2.0 * rho - 1.0).powi(3))).max(1e-9);
            nu = 2.0;
            let slot = accepted % window;
            if accepted >= window && cost > (1.0 - opts.stall_fraction) * stall[slot] {
                return it + 1;
            }
            stall[slot] = cost;
            accepted += 1;
            if stop.at_small_gain.is_some_and(|g| gain < g) {
                return it + 1;
            }
        } else {
            lambda *= nu;
            nu *= 2.0;
            if lambda > 1e8 {
                return it + 1;
            }
        }
    }
    stop.max_iterations
}

/// The default projection: Levenberg–Marquardt on [φ_eq, max(0, φ_ineq + margin)] from the
/// seed; the damping keeps steps short, which is the implicit pull towards the seed.
pub fn levenberg_marquardt<R: Residuals>(
    ws: &mut Workspace,
    opts: &Options,
    manifold: &Manifold,
    res: &mut R,
    seed: &[f64],
) -> usize {
    ws.start(seed, manifold);
    gauss_newton(
        ws,
        opts,
        manifold,
        res,
        0.0,
        Stop {
            max_iterations: opts.max_iterations,
            at_feasible: true,
            at_small_gain: None,
        },
    )
}

/// Augmented Lagrangian for min ρ/2 ‖x − x̃‖² s.t. the rows (PHR form, rai/KOMO's schedule:
/// μ starts at 1 and grows ×5 per outer step). Each inner problem is a few
/// Levenberg–Marquardt steps on ½‖φ + λ/μ‖² + (ρ/μ)/2 ‖x − x̃‖².
pub fn augmented_lagrangian<R: Residuals>(
    ws: &mut Workspace,
    opts: &Options,
    manifold: &Manifold,
    res: &mut R,
    seed: &[f64],
) -> usize {
    const RHO: f64 = 1e-2;
    const GROWTH: f64 = 5.0;
    ws.start(seed, manifold);
    let n_eq = res.n_eq();
    let mut mu = 1.0;
    let mut used = 0;
    while used < opts.max_iterations {
        let inner = Stop {
            max_iterations: (opts.max_iterations - used).min(15),
            at_feasible: false,
            at_small_gain: Some(1e-2),
        };
        used += gauss_newton(ws, opts, manifold, res, RHO / mu, inner).max(1);
        if converged(&ws.phi, n_eq, opts.tol) {
            break;
        }
        for i in 0..ws.n_rows {
            let s = ws.shift[i] + ws.phi[i];
            let s = if i < n_eq {
                s
            } else {
                (s + opts.ineq_margin).max(0.0)
            };
            ws.shift[i] = s / GROWTH;
        }
        mu *= GROWTH;
    }
    used
}
