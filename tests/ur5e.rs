//! The second robot, a UR5e (problems/ur5e/ur5e.urdf): its forward kinematics against the
//! published Denavit-Hartenberg parameters multiplied out here by hand, its gripper as the
//! features read it, its generated sphere model against the exact geometry, and its
//! pick-and-place problem.

use std::f64::consts::{FRAC_PI_2, PI};
use std::path::{Path, PathBuf};

use dgcs::check::problem::Sense;
use dgcs::features::Features;
use dgcs::geometry::collision::{
    exact_signed_distance, obstacle_shapes, table_shape, RobotGeometry,
};
use dgcs::geometry::distribution::SceneDistribution;
use dgcs::geometry::robot::Robot;
use nalgebra::{Isometry3, Matrix4, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn problem_file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("problems")
        .join(name)
}

fn ur5e() -> Robot {
    Robot::from_urdf_file(&problem_file("ur5e/ur5e.urdf")).unwrap()
}

/// The UR5e's published standard DH parameters, joint by joint: (d, a, alpha).
const DH: [(f64, f64, f64); 6] = [
    (0.1625, 0.0, FRAC_PI_2),
    (0.0, -0.425, 0.0),
    (0.0, -0.3922, 0.0),
    (0.1333, 0.0, FRAC_PI_2),
    (0.0997, 0.0, -FRAC_PI_2),
    (0.0996, 0.0, 0.0),
];

/// One standard DH step, Rz(theta) Tz(d) Tx(a) Rx(alpha), written out as a 4 x 4 matrix.
fn dh_step(theta: f64, d: f64, a: f64, alpha: f64) -> Matrix4<f64> {
    let (st, ct) = theta.sin_cos();
    let (sa, ca) = alpha.sin_cos();
    Matrix4::new(
        ct,
        -st * ca,
        st * sa,
        a * ct,
        st,
        ct * ca,
        -ct * sa,
        a * st,
        0.0,
        sa,
        ca,
        d,
        0.0,
        0.0,
        0.0,
        1.0,
    )
}

/// The flange (DH frame 6) in the base frame: the product of the six DH steps.
fn dh_flange(q: &[f64; 6]) -> Matrix4<f64> {
    q.iter()
        .zip(DH)
        .fold(Matrix4::identity(), |t, (&theta, (d, a, alpha))| {
            t * dh_step(theta, d, a, alpha)
        })
}

fn link_pose(robot: &Robot, q: &[f64], link: &str) -> Isometry3<f64> {
    let mut poses = Vec::new();
    robot.forward_kinematics(q, &mut poses);
    poses[robot.link_index(link).unwrap()]
}

fn assert_pose_close(urdf: &Isometry3<f64>, dh: &Matrix4<f64>, what: &str) {
    let err = (urdf.to_homogeneous() - dh).abs().max();
    assert!(
        err < 1e-9,
        "{what}: URDF\n{}\nDH\n{dh}",
        urdf.to_homogeneous()
    );
}

#[test]
fn the_urdf_has_six_joints_with_the_documented_limits() {
    let r = ur5e();
    assert_eq!(r.dof(), 6);
    assert_eq!(
        r.joint_names,
        [
            "shoulder_pan_joint",
            "shoulder_lift_joint",
            "elbow_joint",
            "wrist_1_joint",
            "wrist_2_joint",
            "wrist_3_joint"
        ]
    );
    for (name, &(lo, hi)) in r.joint_names.iter().zip(&r.limits) {
        let want = if name == "elbow_joint" { PI } else { 2.0 * PI };
        assert!(
            (lo + want).abs() < 1e-9 && (hi - want).abs() < 1e-9,
            "{name}"
        );
    }
}

/// At q = 0 the arm lies stretched out along the base's -x axis: the flange at
/// (a2 + a3, -(d4 + d6), d1 - d5) = (-0.8172, -0.2329, 0.0628), pointing along -y.
#[test]
fn flange_at_zero_by_hand() {
    let r = ur5e();
    let f = link_pose(&r, &[0.0; 6], "flange");
    let want = Vector3::new(-0.8172, -0.2329, 0.0628);
    assert!((f.translation.vector - want).norm() < 1e-9, "{f}");
    assert!((f.rotation * Vector3::z() - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-9);
    // the TCP sits 0.15 m further along the flange's z axis
    let tcp = link_pose(&r, &[0.0; 6], "tool_tcp");
    let want_tcp = want + Vector3::new(0.0, -0.15, 0.0);
    assert!((tcp.translation.vector - want_tcp).norm() < 1e-9, "{tcp}");
}

/// With the shoulder lifted by -90 degrees the arm stands upright: the wrist-1 axis at
/// d1 + |a2| + |a3| = 0.9797 above the base, the flange offset by -d5 along x and by
/// -(d4 + d6) along y.
#[test]
fn flange_upright_by_hand() {
    let r = ur5e();
    let f = link_pose(&r, &[0.0, -FRAC_PI_2, 0.0, 0.0, 0.0, 0.0], "flange");
    let want = Vector3::new(-0.0997, -0.2329, 0.9797);
    assert!((f.translation.vector - want).norm() < 1e-9, "{f}");
    assert!((f.rotation * Vector3::z() - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-9);
}

#[test]
fn forward_kinematics_matches_the_dh_product() {
    let r = ur5e();
    let mut configs = vec![
        [0.0; 6],
        [FRAC_PI_2, 0.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0],
        [0.3, -1.2, 1.9, -2.3, -1.57, 0.8],
        [-2.5, -0.4, -2.8, 4.0, 5.5, -6.0],
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for _ in 0..20 {
        configs.push(std::array::from_fn(|i| {
            let (lo, hi) = r.limits[i];
            rng.random_range(lo..=hi)
        }));
    }
    let tool = Matrix4::new_translation(&Vector3::new(0.0, 0.0, 0.15));
    for q in &configs {
        let dh = dh_flange(q);
        assert_pose_close(&link_pose(&r, q, "flange"), &dh, &format!("flange {q:?}"));
        assert_pose_close(
            &link_pose(&r, q, "tool_tcp"),
            &(dh * tool),
            &format!("tcp {q:?}"),
        );
    }
}

/// The features read the gripper from the URDF: two fingers 85 mm apart along the TCP's y
/// axis, approach along z.
#[test]
fn the_gripper_opens_85_mm_along_the_tool_y_axis() {
    let r = ur5e();
    let hand = r.gripper(r.link_index("tool_tcp").unwrap());
    assert!((hand.opening.unwrap() - 0.085).abs() < 1e-9, "{hand:?}");
    let fingers = hand.fingers.unwrap();
    assert!((fingers.y.abs() - 1.0).abs() < 1e-9, "{fingers}");
    assert_eq!(hand.approach, Vector3::z());
    // the wrist-3 housing (rigidly attached to the tool), the body's two boxes, both fingers
    assert_eq!(hand.shapes.len(), 5);
}

#[test]
fn every_link_with_a_body_has_collision_geometry() {
    let r = ur5e();
    for (link, shapes) in r.links.iter().zip(r.collision_shapes()) {
        let bodiless = ["flange", "tool_tcp"].contains(&link.name.as_str());
        assert_eq!(shapes.is_empty(), bodiless, "{}", link.name);
    }
}

fn compile_problem() -> dgcs::graph::Plan {
    dgcs::compile_file(&problem_file("ur5e_pick_place.cg")).unwrap()
}

/// The shipped sphere file (written by `dgcs spheres problems/ur5e/ur5e.urdf`) is
/// conservative: at random joints, with obstacles moved around the arm, no sphere distance
/// exceeds the exact distance of the URDF's collision primitives (so joints that keep the
/// sphere rows satisfied are collision-free in the exact geometry), and none undercuts it by
/// more than the file's largest measured excess (1.55 cm).
#[test]
fn shipped_spheres_are_conservative_within_their_excess() {
    let plan = compile_problem();
    let f = Features::load(&plan.problem).unwrap();
    let robot = ur5e();
    let mut geo = RobotGeometry::new(&robot);
    let dist = SceneDistribution::from_yaml_file(&plan.problem.scene).unwrap();
    let c = plan
        .problem
        .constraints
        .iter()
        .position(|c| c.name == "pick_free")
        .unwrap();
    let q1 = plan
        .problem
        .variables
        .iter()
        .find(|v| v.name == "q1")
        .unwrap()
        .offset;
    let rows = f.rows(c).to_vec();
    assert!(rows.iter().all(|r| r.sense == Sense::Ineq));
    let mut ws = f.workspace();
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut pairs = Vec::new();
    for n in 0..300 {
        let mut scene = dist.generate(n).unwrap();
        for o in scene.obstacles[0].1.iter_mut() {
            o.center[0] = rng.random_range(-0.45..0.45);
            o.center[1] = rng.random_range(-0.25..0.25);
        }
        let mut x = vec![0.0; plan.problem.dim()];
        for (v, &(lo, hi)) in x[q1..q1 + 6].iter_mut().zip(&robot.limits) {
            *v = rng.random_range(lo..=hi);
        }
        let mut phi = vec![0.0; rows.len()];
        f.eval(&[c], &x, &f.bind(&scene), &mut ws, &mut phi, None);
        // rows are margin - distance (margin 1 cm)
        let sphere_min = |other: &str| {
            phi.iter()
                .zip(&rows)
                .filter(|(_, r)| r.label.ends_with(other))
                .map(|(v, _)| 0.01 - v)
                .fold(f64::INFINITY, f64::min)
        };
        let base = scene.robot_base("ur5e").unwrap().isometry();
        let arm = geo.place(&x[q1..q1 + 6], &base);
        pairs.push((
            sphere_min("obstacles"),
            exact_signed_distance(&arm, &obstacle_shapes(scene.obstacles("obstacles"))),
        ));
        pairs.push((
            sphere_min("table"),
            exact_signed_distance(&arm, &[table_shape(&scene.table)]),
        ));
    }
    let near: Vec<&(f64, f64)> = pairs.iter().filter(|(_, e)| *e < 0.3).collect();
    assert!(near.len() > 100, "{} near pairs", near.len());
    assert!(
        near.iter().any(|(_, e)| *e < 0.0),
        "some configurations collide"
    );
    let mut worst: f64 = 0.0;
    for (s, e) in near {
        // where either says apart, the spheres must not measure more room than there is;
        // two penetration depths are not compared (a sphere's depth need not bound that
        // of the convex pair it covers)
        if *s >= 0.0 || *e >= 0.0 {
            assert!(
                *s <= e + 1e-9,
                "spheres must contain the shapes: {s} vs {e}"
            );
        }
        if *e > 0.0 {
            worst = worst.max(e - s);
            // the file states its excess rounded to 0.1 mm
            assert!(e - s <= 0.0155 + 0.00005, "sphere {s}, exact {e}");
        }
    }
    eprintln!("UR5e spheres: largest undercut measured {worst:.6} m");
}

/// A UR5e joint spans two turns, so one pose has two angles; the data generator stores the
/// one nearest the middle of the limits (`AngleWraps`), the same pose. The Panda's joints
/// span less than a turn and are left alone.
#[test]
fn stored_angles_are_one_per_pose() {
    use dgcs::data::generate::AngleWraps;
    let plan = compile_problem();
    let robot = ur5e();
    let wraps = AngleWraps::new(&plan.problem, std::slice::from_ref(&robot));
    let offsets: Vec<usize> = ["q1", "q2"]
        .iter()
        .map(|n| {
            let v = plan.problem.variables.iter().find(|v| v.name == *n);
            v.unwrap().offset
        })
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    for _ in 0..50 {
        let mut x = vec![0.0; plan.problem.dim()];
        for &o in &offsets {
            for (v, &(lo, hi)) in x[o..o + 6].iter_mut().zip(&robot.limits) {
                *v = rng.random_range(lo..=hi);
            }
        }
        let before = x.clone();
        wraps.canonicalize(&mut x);
        for &o in &offsets {
            for (i, (&a, &b)) in x[o..o + 6].iter().zip(&before[o..o + 6]).enumerate() {
                assert!(a.abs() <= PI + 1e-12, "joint {i}: {b} -> {a}");
                let turns = (a - b) / std::f64::consts::TAU;
                assert!(
                    (turns - turns.round()).abs() < 1e-12,
                    "joint {i}: {b} -> {a}"
                );
            }
            let (f0, f1) = (
                link_pose(&robot, &before[o..o + 6], "tool_tcp"),
                link_pose(&robot, &x[o..o + 6], "tool_tcp"),
            );
            assert!((f0.to_homogeneous() - f1.to_homogeneous()).abs().max() < 1e-9);
        }
        // the poses p and t are not joints
        assert_eq!(x[..offsets[0]], before[..offsets[0]]);
    }
    let pp = dgcs::compile_file(&problem_file("pick_place.cg")).unwrap();
    let panda = Robot::from_urdf_file(&problem_file("panda/panda.urdf")).unwrap();
    let panda_wraps = AngleWraps::new(&pp.problem, std::slice::from_ref(&panda));
    let mut x: Vec<f64> = (0..pp.problem.dim())
        .map(|i| i as f64 * 0.37 - 4.0)
        .collect();
    let before = x.clone();
    panda_wraps.canonicalize(&mut x);
    assert_eq!(x, before);
}
