//! The manifold structure of the assignment vector: which coordinates are unit quaternions
//! (SE3) and which are angles (SE2). Solvers step in the ambient coordinates, then retract.

use crate::check::problem::{Problem, VarType};

/// Offsets of the quaternions and angles inside x.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Manifold {
    /// Start of each quaternion (qw qx qy qz).
    quaternions: Vec<usize>,
    /// Index of each angle, wrapped to (−π, π].
    angles: Vec<usize>,
}

impl Manifold {
    /// Plain Euclidean coordinates.
    pub fn euclidean() -> Manifold {
        Manifold::default()
    }

    pub fn new(quaternions: Vec<usize>, angles: Vec<usize>) -> Manifold {
        Manifold {
            quaternions,
            angles,
        }
    }

    /// The layout of a problem's variables.
    pub fn of_problem(problem: &Problem) -> Manifold {
        let mut m = Manifold::default();
        for v in &problem.variables {
            match v.ty {
                VarType::Se3 => m.quaternions.push(v.offset + 3),
                VarType::Se2 => m.angles.push(v.offset + 2),
                VarType::R { .. } | VarType::Joints { .. } => {}
            }
        }
        m
    }

    /// Maps ambient coordinates back onto the manifold: unit quaternions with qw ≥ 0,
    /// angles in (−π, π]. A zero quaternion becomes the identity.
    pub fn retract(&self, x: &mut [f64]) {
        for &o in &self.quaternions {
            let q = &mut x[o..o + 4];
            let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            if n < 1e-12 {
                q.copy_from_slice(&[1.0, 0.0, 0.0, 0.0]);
                continue;
            }
            let s = if q[0] < 0.0 { -1.0 / n } else { 1.0 / n };
            q.iter_mut().for_each(|v| *v *= s);
        }
        for &a in &self.angles {
            x[a] = wrap_angle(x[a]);
        }
    }
}

/// The angle equal to `a` modulo 2π in (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w == -PI {
        PI
    } else {
        w
    }
}
