//! Self-checks of the features: Jacobians against central finite differences, and the f64
//! evaluation against the candle one. Used by `dgcs check-features` and the tests.

use nalgebra::{Quaternion, UnitQuaternion};
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::check::problem::VarType;
use crate::geometry::scene::Scene;

use super::Features;

/// Step of the central differences.
pub const FD_STEP: f64 = 1e-6;

/// A random assignment: positions in a box over the table, unit quaternions uniform on the
/// sphere, SE2 bases anywhere around the table, joints uniform within their limits, R^n
/// uniform in [−1, 1].
pub fn random_assignment(features: &Features, rng: &mut impl Rng) -> Vec<f64> {
    let problem = features.problem();
    let mut x = vec![0.0; problem.dim()];
    for v in &problem.variables {
        let c = &mut x[v.offset..v.offset + v.dim];
        match v.ty {
            VarType::Se3 => {
                c[0] = rng.random_range(-0.5..0.5);
                c[1] = rng.random_range(-0.5..0.5);
                c[2] = rng.random_range(0.0..0.5);
                let g: [f64; 4] = std::array::from_fn(|_| StandardNormal.sample(rng));
                let q = UnitQuaternion::from_quaternion(Quaternion::new(g[0], g[1], g[2], g[3]));
                c[3..7].copy_from_slice(&[q.w, q.i, q.j, q.k]);
            }
            VarType::Se2 => {
                c[0] = rng.random_range(-1.0..1.0);
                c[1] = rng.random_range(-0.7..0.7);
                c[2] = rng.random_range(-std::f64::consts::PI..std::f64::consts::PI);
            }
            VarType::R { .. } => c.iter_mut().for_each(|v| *v = rng.random_range(-1.0..1.0)),
            VarType::Joints { robot } => {
                for (v, &(lo, hi)) in c.iter_mut().zip(&features.robots[robot].robot.limits) {
                    *v = rng.random_range(lo..=hi);
                }
            }
        }
    }
    x
}

/// Largest `|J − F| / (1 + |F|)` over the entries of constraint `c`'s Jacobian `J` and its
/// central finite differences `F` at `x`.
pub fn jacobian_error(features: &Features, c: usize, x: &[f64], scene: &Scene) -> f64 {
    let dim = x.len();
    let rows = features.row_count(&[c]);
    let mut ws = features.workspace();
    let mut phi = vec![0.0; rows];
    let mut jac = vec![0.0; rows * dim];
    let scene = &features.bind(scene);
    features.eval(&[c], x, scene, &mut ws, &mut phi, Some(&mut jac));
    let (mut plus, mut minus) = (vec![0.0; rows], vec![0.0; rows]);
    let mut xp = x.to_vec();
    let mut worst: f64 = 0.0;
    for k in 0..dim {
        xp[k] = x[k] + FD_STEP;
        features.eval(&[c], &xp, scene, &mut ws, &mut plus, None);
        xp[k] = x[k] - FD_STEP;
        features.eval(&[c], &xp, scene, &mut ws, &mut minus, None);
        xp[k] = x[k];
        for r in 0..rows {
            let fd = (plus[r] - minus[r]) / (2.0 * FD_STEP);
            let err = (jac[r * dim + k] - fd).abs() / (1.0 + fd.abs());
            worst = worst.max(if err.is_nan() { f64::INFINITY } else { err });
        }
    }
    worst
}

/// Largest |f64 − candle (f64)| over the rows of `constraints` for assignments `xs` in
/// `scenes` (one scene per assignment, evaluated as one batch).
pub fn backend_error(
    features: &Features,
    constraints: &[usize],
    xs: &[Vec<f64>],
    scenes: &[&Scene],
) -> candle_core::Result<f64> {
    let device = candle_core::Device::Cpu;
    let rows = features.row_count(constraints);
    let dim = features.problem().dim();
    let flat: Vec<f64> = xs.iter().flatten().copied().collect();
    let x = candle_core::Tensor::from_vec(flat, (xs.len(), dim), &device)?;
    let batch =
        super::SceneBatch::new(scenes, features.problem(), candle_core::DType::F64, &device)?;
    let got = features
        .eval_batch(constraints, &x, &batch)?
        .to_vec2::<f64>()?;
    let mut ws = features.workspace();
    let mut phi = vec![0.0; rows];
    let mut worst: f64 = 0.0;
    for ((x, scene), row) in xs.iter().zip(scenes).zip(&got) {
        features.eval(
            constraints,
            x,
            &features.bind(scene),
            &mut ws,
            &mut phi,
            None,
        );
        for (a, b) in phi.iter().zip(row) {
            let err = (a - b).abs();
            worst = worst.max(if err.is_nan() { f64::INFINITY } else { err });
        }
    }
    Ok(worst)
}
