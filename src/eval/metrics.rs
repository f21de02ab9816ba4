//! The paper's metrics (section 6.3): seed error, precision, coverage, success rate and
//! trials to solve, over one documented distance on mixed variables.

use crate::check::{Problem, VarType};

/// Distance between two assignments of `problem`: the root of the sum of squared per-variable
/// distances. Positions count in metres, angles in radians: SE3 adds the position distance and
/// the rotation angle between the quaternions (sign-invariant), SE2 the planar distance and the
/// wrapped heading difference, `R<n>` and joints the Euclidean distance.
pub fn distance(problem: &Problem, a: &[f64], b: &[f64]) -> f64 {
    let mut sum = 0.0;
    for v in &problem.variables {
        let (a, b) = (
            &a[v.offset..v.offset + v.dim],
            &b[v.offset..v.offset + v.dim],
        );
        sum += match v.ty {
            VarType::Se3 => {
                squared_euclidean(&a[..3], &b[..3]) + quaternion_angle(&a[3..], &b[3..]).powi(2)
            }
            VarType::Se2 => squared_euclidean(&a[..2], &b[..2]) + wrap_angle(a[2] - b[2]).powi(2),
            VarType::R { .. } | VarType::Joints { .. } => squared_euclidean(a, b),
        };
    }
    sum.sqrt()
}

fn squared_euclidean(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Rotation angle between two (not necessarily normalized) quaternions, in [0, π].
pub fn quaternion_angle(a: &[f64], b: &[f64]) -> f64 {
    let na = a.iter().map(|v| v * v).sum::<f64>().sqrt();
    let nb = b.iter().map(|v| v * v).sum::<f64>().sqrt();
    if na == 0.0 || nb == 0.0 {
        return std::f64::consts::PI;
    }
    let dot = a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>() / (na * nb);
    2.0 * dot.abs().min(1.0).acos()
}

/// An angle difference wrapped into [-π, π).
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    (a + PI).rem_euclid(2.0 * PI) - PI
}

/// Mean over `from` of the distance to its nearest neighbour in `to`; `None` when either is empty.
pub fn mean_nearest_distance(problem: &Problem, from: &[Vec<f64>], to: &[Vec<f64>]) -> Option<f64> {
    if from.is_empty() || to.is_empty() {
        return None;
    }
    let total: f64 = from
        .iter()
        .map(|a| {
            to.iter()
                .map(|b| distance(problem, a, b))
                .fold(f64::INFINITY, f64::min)
        })
        .sum();
    Some(total / from.len() as f64)
}

/// Precision: mean nearest-neighbour distance from the samples to the reference set (lower is better).
pub fn precision(problem: &Problem, samples: &[Vec<f64>], reference: &[Vec<f64>]) -> Option<f64> {
    mean_nearest_distance(problem, samples, reference)
}

/// Coverage: mean nearest-neighbour distance from the reference set to the samples (lower is better).
pub fn coverage(problem: &Problem, samples: &[Vec<f64>], reference: &[Vec<f64>]) -> Option<f64> {
    mean_nearest_distance(problem, reference, samples)
}

/// Trials to solve (paper 6.4): the 1-based index of the first feasible seed, or `cap` when none
/// of the first `cap` seeds was feasible.
pub fn trials_to_solve(feasible: &[bool], cap: usize) -> usize {
    feasible
        .iter()
        .take(cap)
        .position(|&f| f)
        .map_or(cap, |i| i + 1)
}

/// Fraction of seeds whose projection is feasible; 0 for no seeds.
pub fn success_rate(feasible: &[bool]) -> f64 {
    if feasible.is_empty() {
        0.0
    } else {
        feasible.iter().filter(|&&f| f).count() as f64 / feasible.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::check::{Problem, Variable};
    use crate::syntax::Span;

    fn problem(types: &[VarType]) -> Problem {
        let mut offset = 0;
        let variables = types
            .iter()
            .enumerate()
            .map(|(i, &ty)| {
                let dim = match ty {
                    VarType::Se3 => 7,
                    VarType::Se2 => 3,
                    VarType::R { n } => n,
                    VarType::Joints { .. } => 7,
                };
                offset += dim;
                Variable {
                    name: format!("v{i}"),
                    ty,
                    dim,
                    offset: offset - dim,
                    span: Span::default(),
                }
            })
            .collect();
        Problem {
            variables,
            ..Problem::empty("t".into(), "t.cg".into())
        }
    }

    #[test]
    fn se3_distance_ignores_quaternion_sign_and_counts_angle() {
        let p = problem(&[VarType::Se3]);
        let a = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0];
        let neg = [0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0];
        assert!(distance(&p, &a, &neg) < 1e-12);
        let half = std::f64::consts::FRAC_PI_4; // rotation by π/2 about z
        let b = [0.3, 0.4, 0.0, half.cos(), 0.0, 0.0, half.sin()];
        let expected = (0.25f64 + std::f64::consts::FRAC_PI_2.powi(2)).sqrt();
        assert!((distance(&p, &a, &b) - expected).abs() < 1e-12);
    }

    #[test]
    fn se2_heading_wraps_around() {
        let p = problem(&[VarType::Se2]);
        let d = distance(&p, &[0.0, 0.0, 3.1], &[0.0, 0.0, -3.1]);
        assert!((d - (2.0 * std::f64::consts::PI - 6.2)).abs() < 1e-12);
    }

    #[test]
    fn precision_and_coverage_are_asymmetric_nearest_neighbour_means() {
        let p = problem(&[VarType::R { n: 1 }]);
        let samples = vec![vec![0.0], vec![0.1]];
        let reference = vec![vec![0.0], vec![1.0]];
        assert!((precision(&p, &samples, &reference).unwrap() - 0.05).abs() < 1e-12);
        assert!((coverage(&p, &samples, &reference).unwrap() - 0.45).abs() < 1e-12);
        assert_eq!(precision(&p, &[], &reference), None);
    }

    #[test]
    fn trials_to_solve_is_capped() {
        assert_eq!(trials_to_solve(&[false, false, true], 10), 3);
        assert_eq!(trials_to_solve(&[false; 12], 10), 10);
        assert_eq!(trials_to_solve(&[], 10), 10);
        assert_eq!(success_rate(&[true, false, false, true]), 0.5);
    }
}
