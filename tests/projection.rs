//! The projection on Panda inverse kinematics: seeds near a known solution land on it, and
//! an unreachable target is reported as the violated named constraint.

#[path = "projection_support/panda_ik.rs"]
mod panda_ik;

use dgcs::project::{Manifold, Method, Options, Outcome, Projector};
use nalgebra::{Isometry3, Translation3};
use panda_ik::{panda, PandaIk};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn projector(method: Method, ik: &PandaIk) -> Projector {
    let options = Options {
        method,
        ..Options::default()
    };
    Projector::for_residuals(options, Manifold::euclidean(), ik)
}

fn random_q(robot: &dgcs::geometry::robot::Robot, rng: &mut ChaCha8Rng) -> Vec<f64> {
    robot
        .limits
        .iter()
        .map(|&(lo, hi)| rng.random_range(lo + 0.1..hi - 0.1))
        .collect()
}

#[test]
fn a_seed_near_a_known_ik_solution_projects_onto_it() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for method in [
        Method::LevenbergMarquardt,
        Method::AugmentedLagrangian,
        Method::Sqp,
    ] {
        for _ in 0..10 {
            let robot = panda();
            let q_true = random_q(&robot, &mut rng);
            let mut ik = PandaIk::new(robot, Isometry3::identity());
            ik.target = ik.tcp_pose(&q_true);
            let seed: Vec<f64> = q_true
                .iter()
                .map(|q| q + rng.random_range(-0.02..0.02))
                .collect();
            let out = projector(method, &ik).project(&mut ik, &seed);
            let Outcome::Feasible { x, .. } = &out else {
                panic!("{method:?}: {out:?}");
            };
            let pose = ik.tcp_pose(x);
            let err = (pose.translation.vector - ik.target.translation.vector).norm();
            assert!(err < 2e-4, "{method:?}: position error {err}");
            let dist = x
                .iter()
                .zip(&q_true)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                .sqrt();
            assert!(
                dist < 0.1,
                "{method:?}: landed {dist} rad from the known solution"
            );
        }
    }
}

#[test]
fn random_seeds_often_solve_reachable_ik() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let robot = panda();
    let mut ik = PandaIk::new(robot.clone(), Isometry3::identity());
    let mut p = projector(Method::LevenbergMarquardt, &ik);
    let mut solved = 0;
    for _ in 0..100 {
        let q_true = random_q(&robot, &mut rng);
        ik.target = ik.tcp_pose(&q_true);
        let seed = random_q(&robot, &mut rng);
        solved += p.project(&mut ik, &seed).is_feasible() as usize;
    }
    // measured 5 in 10 or more on this seed; a broken solver solves almost none
    assert!(solved >= 30, "only {solved} of 100 random seeds solved IK");
}

#[test]
fn an_unreachable_target_reports_the_reach_constraint() {
    let robot = panda();
    let far = Isometry3::from_parts(Translation3::new(2.0, 0.0, 0.3), Default::default());
    let mut ik = PandaIk::new(robot, far);
    let seed = vec![0.0, 0.3, 0.0, -1.5, 0.0, 1.8, 0.8];
    match projector(Method::LevenbergMarquardt, &ik).project(&mut ik, &seed) {
        Outcome::Infeasible { violations, .. } => {
            assert_eq!(violations[0].constraint, "reach", "{violations:?}");
            // the arm reaches about 0.85 m from joint 2, so at least ~1 m remains
            assert!(violations[0].amount > 0.5, "{violations:?}");
            // the least-squares compromise may lean on a joint limit (by about 0.015 rad
            // where the solver stops as stuck), but only slightly
            assert!(
                violations[1..].iter().all(|v| v.amount < 0.05),
                "{violations:?}"
            );
        }
        other => panic!("{other:?}"),
    }
}
