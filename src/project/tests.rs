use super::*;

const ALL: [Method; 3] = [
    Method::LevenbergMarquardt,
    Method::AugmentedLagrangian,
    Method::Sqp,
];

/// Unit sphere (eq), z ≥ 0.5 and x ≤ 0.9 (ineq) in R³, hand-written Jacobian.
struct SphereCap {
    min_z: f64,
}

impl Residuals for SphereCap {
    fn n_x(&self) -> usize {
        3
    }
    fn n_eq(&self) -> usize {
        1
    }
    fn n_ineq(&self) -> usize {
        2
    }
    fn eval(&mut self, x: &[f64], phi: &mut [f64], jac: &mut [f64]) {
        phi[0] = x[0] * x[0] + x[1] * x[1] + x[2] * x[2] - 1.0;
        phi[1] = self.min_z - x[2];
        phi[2] = x[0] - 0.9;
        jac.copy_from_slice(&[
            2.0 * x[0],
            2.0 * x[1],
            2.0 * x[2],
            0.0,
            0.0,
            -1.0,
            1.0,
            0.0,
            0.0,
        ]);
    }
    fn row_label(&self, row: usize) -> &str {
        ["sphere", "above", "wall"][row]
    }
}

fn projector(method: Method, manifold: Manifold, r: &impl Residuals) -> Projector {
    let options = Options {
        method,
        ..Options::default()
    };
    Projector::for_residuals(options, manifold, r)
}

#[test]
fn a_seed_near_a_solution_projects_onto_it() {
    for method in ALL {
        let mut r = SphereCap { min_z: 0.5 };
        let mut p = projector(method, Manifold::euclidean(), &r);
        let out = p.project(&mut r, &[0.62, 0.01, 0.79]);
        let Outcome::Feasible { x, .. } = &out else {
            panic!("{method:?}: {out:?}");
        };
        let norm = x.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-4, "{method:?}: {x:?}");
        let dist = ((x[0] - 0.6).powi(2) + x[1].powi(2) + (x[2] - 0.8).powi(2)).sqrt();
        assert!(dist < 0.03, "{method:?} moved far from the seed: {x:?}");
    }
}

#[test]
fn violated_inequalities_are_pushed_inside() {
    for method in ALL {
        let mut r = SphereCap { min_z: 0.5 };
        let mut p = projector(method, Manifold::euclidean(), &r);
        // below the cap and beyond the wall
        let out = p.project(&mut r, &[0.95, 0.1, 0.2]);
        let x = out.x();
        assert!(out.is_feasible(), "{method:?}: {out:?}");
        assert!(
            x[2] >= 0.5 - 1e-4 && x[0] <= 0.9 + 1e-4,
            "{method:?}: {x:?}"
        );
    }
}

/// `pin`: x0 = 0 is satisfiable, `impossible`: x1² + 1 ≤ 0 is not.
struct Impossible;

impl Residuals for Impossible {
    fn n_x(&self) -> usize {
        2
    }
    fn n_eq(&self) -> usize {
        1
    }
    fn n_ineq(&self) -> usize {
        1
    }
    fn eval(&mut self, x: &[f64], phi: &mut [f64], jac: &mut [f64]) {
        phi[0] = x[0];
        phi[1] = x[1] * x[1] + 1.0;
        jac.copy_from_slice(&[1.0, 0.0, 0.0, 2.0 * x[1]]);
    }
    fn row_label(&self, row: usize) -> &str {
        ["pin", "impossible"][row]
    }
}

#[test]
fn an_infeasible_instance_names_the_violated_constraint() {
    // SQP has no line search: it stops where the steps stop helping, with both rows off
    for method in [Method::LevenbergMarquardt, Method::AugmentedLagrangian] {
        let mut r = Impossible;
        let mut p = projector(method, Manifold::euclidean(), &r);
        match p.project(&mut r, &[0.3, 0.4]) {
            Outcome::Infeasible { violations, .. } => {
                // worst first; a satisfiable row may still be slightly off where the solver
                // stopped as stuck, but far less than the impossible one
                assert_eq!(violations[0].constraint, "impossible", "{method:?}");
                assert!((violations[0].amount - 1.0).abs() < 1e-3, "{violations:?}");
                assert!(
                    violations[1..].iter().all(|v| v.amount < 1e-2),
                    "{method:?}: {violations:?}"
                );
            }
            other => panic!("{method:?}: {other:?}"),
        }
    }
}

/// A quaternion (raw coordinates 0..4, normalized inside like the features) must turn
/// e_x onto e_y; an angle at coordinate 4 must have cos θ = −1.
struct Turn;

fn rotate_ex(q: &[f64]) -> [f64; 3] {
    let n2: f64 = q.iter().map(|v| v * v).sum();
    let (w, x, y, z) = (q[0], q[1], q[2], q[3]);
    [
        (w * w + x * x - y * y - z * z) / n2,
        2.0 * (x * y + w * z) / n2,
        2.0 * (x * z - w * y) / n2,
    ]
}

impl Residuals for Turn {
    fn n_x(&self) -> usize {
        5
    }
    fn n_eq(&self) -> usize {
        4
    }
    fn n_ineq(&self) -> usize {
        0
    }
    fn eval(&mut self, x: &[f64], phi: &mut [f64], jac: &mut [f64]) {
        let f = |x: &[f64], out: &mut [f64]| {
            let v = rotate_ex(&x[..4]);
            out[0] = v[0];
            out[1] = v[1] - 1.0;
            out[2] = v[2];
            out[3] = x[4].cos() + 1.0;
        };
        f(x, phi);
        let h = 1e-7;
        let mut xp = [0.0; 5];
        let (mut fp, mut fm) = ([0.0; 4], [0.0; 4]);
        for c in 0..5 {
            xp.copy_from_slice(x);
            xp[c] += h;
            f(&xp, &mut fp);
            xp[c] -= 2.0 * h;
            f(&xp, &mut fm);
            for row in 0..4 {
                jac[row * 5 + c] = (fp[row] - fm[row]) / (2.0 * h);
            }
        }
    }
    fn row_label(&self, row: usize) -> &str {
        if row < 3 {
            "turn"
        } else {
            "heading"
        }
    }
}

#[test]
fn quaternions_stay_unit_and_angles_stay_wrapped() {
    for method in [Method::LevenbergMarquardt, Method::AugmentedLagrangian] {
        let mut r = Turn;
        let mut p = projector(method, Manifold::new(vec![0], vec![4]), &r);
        let out = p.project(&mut r, &[0.9, 0.1, -0.1, 0.5, 3.0]);
        let x = out.x();
        assert!(out.is_feasible(), "{method:?}: {out:?}");
        let n: f64 = x[..4].iter().map(|v| v * v).sum();
        assert!((n - 1.0).abs() < 1e-12, "{x:?}");
        assert!(x[0] >= 0.0);
        let v = rotate_ex(&x[..4]);
        assert!((v[1] - 1.0).abs() < 1e-4, "{v:?}");
        assert!(x[4] > 3.0 && x[4] <= std::f64::consts::PI, "{x:?}");
    }
}

#[test]
fn wrap_angle_maps_into_the_half_open_interval() {
    use super::manifold::wrap_angle;
    use std::f64::consts::PI;
    assert!((wrap_angle(3.0 * PI) - PI).abs() < 1e-12);
    assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
    assert!((wrap_angle(7.0) - (7.0 - 2.0 * PI)).abs() < 1e-12);
    assert_eq!(wrap_angle(0.25), 0.25);
}

#[test]
fn squared_violation_counts_only_violated_inequalities() {
    assert_eq!(squared_violation(&[0.5, -2.0, 3.0], 1), 0.25 + 9.0);
}
