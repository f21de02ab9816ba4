use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::check::{jacobian_error, random_assignment};
use super::fixtures;
use super::*;
use nalgebra::Isometry3;

fn pick_place() -> Features {
    Features::load(&fixtures::pick_place_problem()).expect("pick-and-place features")
}

#[test]
fn jacobians_match_finite_differences() {
    let scene = fixtures::scene();
    for f in [
        pick_place(),
        Features::load(&fixtures::assembly_problem()).unwrap(),
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..6 {
            let x = random_assignment(&f, &mut rng);
            for c in f.all() {
                let err = jacobian_error(&f, c, &x, &scene);
                assert!(
                    err < 1e-5,
                    "{}: jacobian error {err}",
                    f.problem().constraints[c].name
                );
            }
        }
    }
}

fn index(f: &Features, name: &str) -> usize {
    f.problem()
        .constraints
        .iter()
        .position(|c| c.name == name)
        .expect("constraint")
}

fn rows(f: &Features, name: &str, x: &[f64], scene: &Scene) -> Vec<f64> {
    let c = index(f, name);
    let mut phi = vec![0.0; f.row_count(&[c])];
    f.eval(&[c], x, &f.bind(scene), &mut f.workspace(), &mut phi, None);
    phi
}

/// Largest violation: |φ| on equality rows, positive part on inequality rows.
fn violation(f: &Features, name: &str, x: &[f64], scene: &Scene) -> f64 {
    let c = index(f, name);
    rows(f, name, x, scene)
        .iter()
        .zip(f.rows(c))
        .map(|(v, r)| match r.sense {
            Sense::Eq => v.abs(),
            Sense::Ineq => v.max(0.0),
        })
        .fold(0.0, f64::max)
}

fn set_pose(x: &mut [f64], at: usize, iso: &Isometry3<f64>) {
    let (t, q) = (iso.translation.vector, iso.rotation);
    x[at..at + 7].copy_from_slice(&[t.x, t.y, t.z, q.w, q.i, q.j, q.k]);
}

fn rot(axis: nalgebra::Unit<nalgebra::Vector3<f64>>, angle: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        nalgebra::Translation3::identity(),
        nalgebra::UnitQuaternion::from_axis_angle(&axis, angle),
    )
}

const Q_HOME: [f64; 7] = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8];

#[test]
fn own_forward_kinematics_matches_the_robot_model() {
    let f = pick_place();
    let k = &f.robots[0];
    let base = fixtures::scene();
    let base = f.bind(&base).fixed_base(0).unwrap();
    let mut mine = vec![Isometry3::identity(); k.robot.links.len()];
    let mut theirs = Vec::new();
    k.fk(&Q_HOME, &base, &mut mine);
    k.robot.forward_kinematics(&Q_HOME, &mut theirs);
    for (a, b) in mine.iter().zip(&theirs) {
        let b = base * b;
        assert!((a.translation.vector - b.translation.vector).norm() < 1e-12);
        assert!(a.rotation.angle_to(&b.rotation) < 1e-9);
    }
}

#[test]
fn cached_link_poses_are_those_of_their_own_inputs() {
    let f = pick_place();
    let k = &f.robots[0];
    let base = f.bind(&fixtures::scene()).fixed_base(0).unwrap();
    let fk = |q: &[f64], base: &Isometry3<f64>| {
        let mut out = vec![Isometry3::identity(); k.robot.links.len()];
        k.fk(q, base, &mut out);
        out
    };
    let mut moved = Q_HOME;
    moved[3] += 0.25;
    let shifted = nalgebra::Translation3::new(0.0, 0.1, 0.0) * base;
    let mut cache = kin::FkCache::default();
    // the second read of each input is a hit; every read equals a fresh computation
    for (q, b) in [
        (&Q_HOME, &base),
        (&moved, &base),
        (&Q_HOME, &base),
        (&Q_HOME, &shifted),
        (&moved, &base),
    ] {
        assert_eq!(cache.poses(k, q, b), &fk(q, b)[..]);
    }
    // more inputs than entries: the oldest are overwritten, none is served stale
    for step in 0..20 {
        let mut q = Q_HOME;
        q[0] = 0.05 * step as f64;
        assert_eq!(cache.poses(k, &q, &base), &fk(&q, &base)[..]);
    }
}

#[test]
fn pose_is_zero_when_the_gripper_holds_the_box_and_positive_otherwise() {
    let f = pick_place();
    let mut scene = fixtures::scene();
    let k = &f.robots[0];
    let mut fk = Vec::new();
    k.robot.forward_kinematics(&Q_HOME, &mut fk);
    let tcp = k.robot.link_index("panda_hand_tcp").unwrap();
    let t = Isometry3::translation(0.0, 0.005, 0.01) * rot(nalgebra::Vector3::z_axis(), 0.3);
    // the box starts exactly where the gripper at Q_HOME holds it
    scene.objects[0].start = f.bind(&scene).fixed_base(0).unwrap() * fk[tcp] * t;
    let mut x = vec![0.0; f.problem().dim()];
    set_pose(&mut x, 7, &t);
    x[14..21].copy_from_slice(&Q_HOME);
    assert!(violation(&f, "pick", &x, &scene) < 1e-12);
    let mut bent = x.clone();
    bent[16] += 0.05;
    assert!(violation(&f, "pick", &bent, &scene) > 1e-3);
    // a rotation of the held box about its own centre shows in the rotation rows only
    let mut turned = x.clone();
    set_pose(&mut turned, 7, &(t * rot(nalgebra::Vector3::x_axis(), 0.1)));
    let phi = rows(&f, "pick", &turned, &scene);
    assert!(phi[..3].iter().all(|v| v.abs() < 1e-12), "{phi:?}");
    let angle = phi[3..].iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!(
        (angle - 0.1).abs() < 1e-3,
        "rotation rows give the angle: {angle}"
    );
}

#[test]
fn grasp_accepts_every_face_pair_and_rejects_bad_grasps() {
    let f = pick_place();
    let scene = fixtures::scene(); // box 0.05 × 0.04 × 0.06
    let mut x = vec![0.0; f.problem().dim()];
    let (xa, ya, za) = (
        nalgebra::Vector3::x_axis(),
        nalgebra::Vector3::y_axis(),
        nalgebra::Vector3::z_axis(),
    );
    let half_pi = std::f64::consts::FRAC_PI_2;
    for r in [
        rot(za, 0.0),
        rot(za, half_pi),
        rot(xa, half_pi),
        rot(ya, half_pi) * rot(za, half_pi),
        rot(za, std::f64::consts::PI),
    ] {
        set_pose(&mut x, 7, &(Isometry3::translation(0.004, 0.0, -0.005) * r));
        assert!(violation(&f, "grasp", &x, &scene) < 1e-12, "{r:?}");
    }
    let bad = [
        rot(xa, 0.2),                           // tilted between the fingers
        Isometry3::translation(0.02, 0.0, 0.0), // fingertips off the face
        Isometry3::translation(0.0, 0.01, 0.0), // not centred
        Isometry3::translation(0.0, 0.0, 0.03), // too shallow
    ];
    for t in bad {
        set_pose(&mut x, 7, &t);
        assert!(violation(&f, "grasp", &x, &scene) > 1e-3, "{t:?}");
    }
    let mut wide = scene.clone();
    wide.objects[0].size = [0.05, 0.09, 0.05];
    set_pose(&mut x, 7, &Isometry3::identity());
    let v = violation(&f, "grasp", &x, &wide);
    assert!((v - 0.01).abs() < 1e-12, "9 cm between 8 cm fingers: {v}");
}

#[test]
fn place_needs_the_box_upright_on_the_table_in_the_region() {
    let f = pick_place();
    let scene = fixtures::scene(); // goal at (-0.25, 0.08), 0.2 × 0.15; box 6 cm tall
    let mut x = vec![0.0; f.problem().dim()];
    let on = Isometry3::translation(-0.3, 0.12, 0.03) * rot(nalgebra::Vector3::z_axis(), 1.0);
    set_pose(&mut x, 0, &on);
    assert!(violation(&f, "place", &x, &scene) < 1e-12);
    for bad in [
        Isometry3::translation(0.0, 0.0, 0.01) * on,
        Isometry3::translation(0.2, 0.0, 0.0) * on,
        Isometry3::translation(0.0, 0.1, 0.0) * on,
        on * rot(nalgebra::Vector3::x_axis(), 0.2),
    ] {
        set_pose(&mut x, 0, &bad);
        assert!(violation(&f, "place", &x, &scene) > 1e-3, "{bad:?}");
    }
}

#[test]
fn joint_limits_and_algebraic_rows() {
    let f = pick_place();
    let scene = fixtures::scene();
    let mut x = vec![0.0; f.problem().dim()];
    x[14..21].copy_from_slice(&Q_HOME);
    x[3] = 1.0;
    x[0] = 0.3;
    assert!(rows(&f, "limits1", &x, &scene).iter().all(|&v| v < 0.0));
    assert!((rows(&f, "reach", &x, &scene)[0] + 0.3).abs() < 1e-12);
    x[17] = -0.05; // joint 4's upper limit is −0.0698
    let phi = rows(&f, "limits1", &x, &scene);
    assert!((phi[7] - (-0.05 + 0.0698)).abs() < 1e-12, "{phi:?}");
    x[1] = 0.8;
    assert!(violation(&f, "reach", &x, &scene) > 0.2);
}

#[test]
fn collision_rows_see_obstacles_and_the_table() {
    let f = pick_place();
    let mut scene = fixtures::scene();
    let mut x = vec![0.0; f.problem().dim()];
    x[14..21].copy_from_slice(&Q_HOME);
    x[3] = 1.0;
    let free = rows(&f, "free1", &x, &scene);
    assert!(free.iter().all(|&v| v < 0.0), "home pose is free: {free:?}");
    // an obstacle around the gripper
    let k = &f.robots[0];
    let mut fk = Vec::new();
    k.robot.forward_kinematics(&Q_HOME, &mut fk);
    let tcp =
        f.bind(&scene).fixed_base(0).unwrap() * fk[k.robot.link_index("panda_hand_tcp").unwrap()];
    let c = tcp.translation.vector;
    scene.obstacles[0].1[0].center = [c.x, c.y, c.z];
    assert!(violation(&f, "free1", &x, &scene) > 0.02);
    // the box placed inside an obstacle
    set_pose(&mut x, 0, &Isometry3::translation(-0.05, 0.15, 0.03));
    assert!(violation(&f, "box_free", &x, &scene) > 0.02);
    set_pose(&mut x, 0, &Isometry3::translation(-0.3, -0.1, 0.03));
    assert!(violation(&f, "box_free", &x, &scene) == 0.0);
    // the robot standing under the table top reaches through it
    let mut under = fixtures::scene();
    under.robot_bases[0].pose = [0.0, 0.0, 0.0];
    under.robot_bases[0].z = -0.3;
    assert!(violation(&f, "free1", &x, &under) > 0.05);
}

#[test]
fn assembly_and_in_area() {
    let f = Features::load(&fixtures::assembly_problem()).unwrap();
    let scene = fixtures::scene(); // box_a 0.06 × 0.05 × 0.05, box_b 0.05 × 0.05 × 0.06
    let mut x = vec![0.0; f.problem().dim()];
    x[0] = -0.7;
    assert!(rows(&f, "left_in", &x, &scene).iter().all(|&v| v < 0.0));
    x[0] = -0.5;
    assert!((violation(&f, "left_in", &x, &scene) - 0.1).abs() < 1e-12);
    let pa = Isometry3::translation(0.1, 0.0, 0.3) * rot(nalgebra::Vector3::y_axis(), 0.4);
    let on_top = Isometry3::translation(0.01, -0.008, 0.055)
        * rot(nalgebra::Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
    set_pose(&mut x, 34, &pa);
    set_pose(&mut x, 41, &(pa * on_top));
    assert!(violation(&f, "assemble", &x, &scene) < 1e-9);
    for bad in [
        on_top * rot(nalgebra::Vector3::z_axis(), 0.3), // not perpendicular
        on_top * rot(nalgebra::Vector3::x_axis(), 0.2), // tilted off the face
        Isometry3::translation(0.0, 0.0, 0.01) * on_top, // not touching
        Isometry3::translation(0.03, 0.0, 0.0) * on_top, // off the face
    ] {
        set_pose(&mut x, 41, &(pa * bad));
        assert!(violation(&f, "assemble", &x, &scene) > 1e-3, "{bad:?}");
    }
}

/// The fixture scene with obstacle count `n` (0..=3) and the box moved a bit.
fn scene_with(n: usize, shift: f64) -> Scene {
    let mut s = fixtures::scene();
    s.obstacles[0].1.truncate(n);
    s.objects[0].start.translation.vector.x += shift;
    s.number = n as u64;
    s
}

#[test]
fn candle_f64_agrees_with_f64_on_scenes_with_different_obstacle_counts() {
    for f in [
        pick_place(),
        Features::load(&fixtures::assembly_problem()).unwrap(),
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let scenes: Vec<Scene> = (0..8).map(|i| scene_with(i % 4, 0.01 * i as f64)).collect();
        let refs: Vec<&Scene> = scenes.iter().collect();
        let xs: Vec<Vec<f64>> = (0..8).map(|_| random_assignment(&f, &mut rng)).collect();
        for c in f.all() {
            let err = check::backend_error(&f, &[c], &xs, &refs).unwrap();
            assert!(
                err < 1e-9,
                "{}: |f64 − candle| = {err}",
                f.problem().constraints[c].name
            );
        }
    }
}

#[test]
fn violation_batch_relus_inequalities_and_backpropagates() {
    use candle_core::{DType, Device, Tensor, Var};
    let f = pick_place();
    let scene = fixtures::scene();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let xs: Vec<f64> = (0..4)
        .flat_map(|_| random_assignment(&f, &mut rng))
        .collect();
    let x = Var::from_tensor(
        &Tensor::from_vec(xs, (4, 28), &Device::Cpu)
            .unwrap()
            .to_dtype(DType::F32)
            .unwrap(),
    )
    .unwrap();
    let batch = SceneBatch::new(&[&scene; 4], f.problem(), DType::F32, &Device::Cpu).unwrap();
    let all = f.all();
    let v = f.violation_batch(&all, x.as_tensor(), &batch).unwrap();
    assert_eq!(v.dims(), &[4, f.row_count(&all)]);
    let raw = f
        .eval_batch(&all, x.as_tensor(), &batch)
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();
    let rel = v.to_vec2::<f32>().unwrap();
    let senses: Vec<Sense> = all
        .iter()
        .flat_map(|&c| f.rows(c).iter().map(|r| r.sense))
        .collect();
    for (r, v) in raw.iter().zip(&rel) {
        for ((a, b), s) in r.iter().zip(v).zip(&senses) {
            let want = if *s == Sense::Ineq { a.max(0.0) } else { *a };
            assert_eq!(want, *b);
        }
    }
    let loss = v.sqr().unwrap().sum_all().unwrap();
    let grads = loss.backward().unwrap();
    let g = grads.get(&x).unwrap().to_vec2::<f32>().unwrap();
    assert!(g.iter().flatten().all(|v| v.is_finite()));
    assert!(g.iter().flatten().any(|v| *v != 0.0));
}

/// (sphere distance, exact distance) of the robot at random joints to the obstacles and to
/// the table, in scenes whose obstacles are moved next to the arm.
fn sphere_and_exact_distances(samples: usize) -> Vec<(f64, f64)> {
    sphere_and_exact_distances_of(&pick_place(), samples)
}

fn sphere_and_exact_distances_of(f: &Features, samples: usize) -> Vec<(f64, f64)> {
    use crate::geometry::collision::{
        exact_signed_distance, obstacle_shapes, table_shape, RobotGeometry,
    };
    let c = index(f, "free1");
    let mut geo = RobotGeometry::new(&f.robots[0].robot);
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    let mut out = Vec::new();
    let mut ws = f.workspace();
    let rows = f.rows(c).to_vec();
    for _ in 0..samples {
        let x = random_assignment(f, &mut rng);
        let mut scene = fixtures::scene();
        // obstacles scattered around the arm's reach
        for o in scene.obstacles[0].1.iter_mut() {
            o.center[0] = rand::Rng::random_range(&mut rng, -0.4..0.4);
            o.center[1] = rand::Rng::random_range(&mut rng, -0.25..0.25);
        }
        let mut phi = vec![0.0; rows.len()];
        f.eval(&[c], &x, &f.bind(&scene), &mut ws, &mut phi, None);
        let sphere_min = |other: &str| {
            phi.iter()
                .zip(&rows)
                .filter(|(_, r)| r.label.ends_with(other))
                .map(|(v, _)| 0.01 - v)
                .fold(f64::INFINITY, f64::min)
        };
        let base = f.bind(&scene).fixed_base(0).unwrap();
        let arm = geo.place(&x[14..21], &base);
        out.push((
            sphere_min("obstacles"),
            exact_signed_distance(&arm, &obstacle_shapes(scene.obstacles("obstacles"))),
        ));
        out.push((
            sphere_min("table"),
            exact_signed_distance(&arm, &[table_shape(&scene.table)]),
        ));
    }
    out
}

#[test]
fn spheres_are_conservative_and_close_to_the_exact_geometry() {
    let d = sphere_and_exact_distances(300);
    let near: Vec<&(f64, f64)> = d.iter().filter(|(_, e)| *e < 0.3).collect();
    assert!(
        near.len() > 100,
        "enough configurations near obstacles or the table"
    );
    assert!(
        near.iter().any(|(_, e)| *e < 0.0),
        "some configurations collide"
    );
    for (s, e) in near {
        assert!(
            *s <= e + 1e-9,
            "spheres must contain the exact shapes: sphere {s}, exact {e}"
        );
        // the undercut is bounded where the shapes are apart; two penetration depths are
        // not comparable (a sphere's depth need not bound that of the shape it covers)
        if *e > 0.0 {
            assert!(
                e - s <= collision::SPHERE_EXCESS_BOUND,
                "sphere {s}, exact {e}"
            );
        }
    }
}

#[test]
fn generated_spheres_are_conservative_within_their_measured_excess() {
    let shipped = pick_place();
    let robot = shipped.robots[0].robot.clone();
    let covers = cover::cover_robot(&robot, cover::DEFAULT_MAX_EXCESS, 64);
    let excess = covers.iter().map(|c| c.excess).fold(0.0, f64::max);
    let text = cover::to_yaml(&robot, &covers, cover::DEFAULT_MAX_EXCESS);
    let spheres =
        RobotSpheres::from_yaml_str(&text, std::path::Path::new("gen.spheres.yaml"), &robot)
            .unwrap();
    let f = Features::new(shipped.problem(), vec![robot], vec![spheres]).unwrap();
    let d = sphere_and_exact_distances_of(&f, 300);
    let near: Vec<&(f64, f64)> = d.iter().filter(|(_, e)| *e < 0.3).collect();
    assert!(
        near.iter().any(|(_, e)| *e < 0.0),
        "some configurations collide"
    );
    let mut worst: f64 = 0.0;
    for (s, e) in near {
        assert!(
            *s <= e + 1e-9,
            "spheres must contain the shapes: sphere {s}, exact {e}"
        );
        if *e > 0.0 {
            worst = worst.max(e - s);
            assert!(
                e - s <= excess + 1e-6,
                "sphere {s}, exact {e}, excess {excess}"
            );
        }
    }
    eprintln!("generated spheres: excess {excess:.4}, largest undercut measured {worst:.4}");
}

#[test]
fn bad_sphere_files_name_the_file_and_the_place() {
    let f = pick_place();
    let robot = &f.robots[0].robot;
    let path = std::path::Path::new("arm.spheres.yaml");
    let cases = [
        ("panda_link1:\n  - [0, 0, 0]\n", "arm.spheres.yaml:2:"),
        ("panda_link1:\n  - [0, 0, 0, -0.1]\n", "r > 0"),
        (
            "panda_elbow:\n  - [0, 0, 0, 0.1]\n",
            "'panda_elbow' is not a link",
        ),
        ("- 1\n", "arm.spheres.yaml:1:"),
    ];
    for (text, want) in cases {
        let err = RobotSpheres::from_yaml_str(text, path, robot)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(want) && err.contains("arm.spheres.yaml"),
            "{err}"
        );
    }
    let ok =
        RobotSpheres::from_yaml_str("panda_link1:\n  - [0, 0, 0, 0.1]\n", path, robot).unwrap();
    assert_eq!(ok.sphere_count(), 1);
}

#[test]
fn candle_gradient_of_the_loss_matches_the_f64_jacobian() {
    use candle_core::{DType, Device, Tensor, Var};
    let scenes: Vec<Scene> = (0..4).map(|i| scene_with(i, 0.0)).collect();
    let refs: Vec<&Scene> = scenes.iter().collect();
    for f in [
        pick_place(),
        Features::load(&fixtures::assembly_problem()).unwrap(),
    ] {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let dim = f.problem().dim();
        let xs: Vec<Vec<f64>> = (0..4).map(|_| random_assignment(&f, &mut rng)).collect();
        let all = f.all();
        let n = f.row_count(&all);
        let flat: Vec<f64> = xs.iter().flatten().copied().collect();
        let x = Var::from_tensor(&Tensor::from_vec(flat, (4, dim), &Device::Cpu).unwrap()).unwrap();
        let batch = SceneBatch::new(&refs, f.problem(), DType::F64, &Device::Cpu).unwrap();
        let v = f.violation_batch(&all, x.as_tensor(), &batch).unwrap();
        let grads = v.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        let g = grads.get(&x).unwrap().to_vec2::<f64>().unwrap();
        let senses: Vec<Sense> = all
            .iter()
            .flat_map(|&c| f.rows(c).iter().map(|r| r.sense))
            .collect();
        let mut ws = f.workspace();
        for (b, x) in xs.iter().enumerate() {
            let (mut phi, mut jac) = (vec![0.0; n], vec![0.0; n * dim]);
            f.eval(
                &all,
                x,
                &f.bind(&scenes[b]),
                &mut ws,
                &mut phi,
                Some(&mut jac),
            );
            for k in 0..dim {
                let want: f64 = (0..n)
                    .map(|r| {
                        let active = senses[r] == Sense::Eq || phi[r] > 0.0;
                        if active {
                            2.0 * phi[r] * jac[r * dim + k]
                        } else {
                            0.0
                        }
                    })
                    .sum();
                assert!(
                    (want - g[b][k]).abs() <= 1e-7 * (1.0 + want.abs()),
                    "x[{k}]: {want} vs {}",
                    g[b][k]
                );
            }
        }
    }
}

#[test]
fn verdict_names_violated_constraints_and_checks_collisions_exactly() {
    let f = pick_place();
    let mut scene = fixtures::scene();
    let k = &f.robots[0];
    let mut fk = Vec::new();
    k.robot.forward_kinematics(&Q_HOME, &mut fk);
    let base = f.bind(&scene).fixed_base(0).unwrap();
    let tcp = base * fk[k.robot.link_index("panda_hand_tcp").unwrap()];
    // a full solution: the box held at t, picked at its start pose (scene made to match) and
    // put down upright in the goal (q2 = q1 here, so the placement is where the hand holds it)
    let t = rot(nalgebra::Vector3::x_axis(), std::f64::consts::PI);
    let held = tcp * t;
    scene.objects[0].start = held;
    let mut x = vec![0.0; f.problem().dim()];
    set_pose(&mut x, 0, &held);
    set_pose(&mut x, 7, &t);
    x[14..21].copy_from_slice(&Q_HOME);
    x[21..28].copy_from_slice(&Q_HOME);
    let v = verdict(&f, &x, &scene, Tolerances::default());
    let failing: Vec<&str> = v.violated().map(|c| c.name.as_str()).collect();
    // the hand holds the box in the air, far from the goal region: only place fails
    assert_eq!(failing, ["place"], "{v:#?}");
    let place = v.constraints.iter().find(|c| c.name == "place").unwrap();
    assert!(place.violation > 0.1 && place.worst_row.is_some());
    // an obstacle 3 cm beside the hand: sphere rows are violated (the hand's spheres are
    // fatter than its box), the exact geometry is 3 cm clear of it, and the verdict passes
    let c = index(&f, "free1");
    let hand = base * fk[k.robot.link_index("panda_hand").unwrap()];
    let side = hand.rotation * nalgebra::Vector3::x();
    let centre = hand * nalgebra::Point3::new(0.0, 0.0, 0.03) + side * (0.03 + 0.03 + 0.05);
    scene.obstacles[0].1[0] = crate::geometry::scene::Obstacle {
        center: [centre.x, centre.y, centre.z],
        size: [0.1, 0.1, 0.1],
        yaw: 0.0,
    };
    let d_exact = {
        use crate::geometry::collision::*;
        let arm = RobotGeometry::new(&k.robot).place(&Q_HOME, &base);
        exact_signed_distance(&arm, &obstacle_shapes(scene.obstacles("obstacles")))
    };
    assert!(d_exact > 0.015, "exact gap {d_exact}");
    let sphere_rows = rows(&f, "free1", &x, &scene);
    let _ = c;
    let v = verdict(&f, &x, &scene, Tolerances::default());
    let free = v.constraints.iter().find(|c| c.name == "free1").unwrap();
    assert!(free.feasible, "{free:?} (sphere rows {sphere_rows:?})");
    // moved into the hand: the exact check fails and says so
    scene.obstacles[0].1[0].center = [hand.translation.x, hand.translation.y, hand.translation.z];
    let v = verdict(&f, &x, &scene, Tolerances::default());
    let free = v.constraints.iter().find(|c| c.name == "free1").unwrap();
    assert!(
        !free.feasible && free.worst_row.as_deref().unwrap().contains("exact"),
        "{free:?}"
    );
}

#[test]
fn features_can_be_shared_between_threads() {
    fn shared<T: Send + Sync>() {}
    shared::<Features>();
    shared::<Workspace>();
    shared::<SceneBatch>();
}

#[test]
fn a_row_floor_changes_only_the_collision_rows_below_it() {
    let f = pick_place();
    let scene = fixtures::scene();
    let all = f.all();
    let (rows, dim) = (f.row_count(&all), f.problem().dim());
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut ws = f.workspace();
    let (mut phi, mut jac) = (vec![0.0; rows], vec![0.0; rows * dim]);
    let (mut phi_f, mut jac_f) = (vec![0.0; rows], vec![0.0; rows * dim]);
    let floor = -0.05;
    let (mut zeroed, mut kept) = (0, 0);
    for _ in 0..20 {
        let x = random_assignment(&f, &mut rng);
        ws.set_row_floor(f64::NEG_INFINITY);
        f.eval(&all, &x, &f.bind(&scene), &mut ws, &mut phi, Some(&mut jac));
        ws.set_row_floor(floor);
        f.eval(
            &all,
            &x,
            &f.bind(&scene),
            &mut ws,
            &mut phi_f,
            Some(&mut jac_f),
        );
        for r in 0..rows {
            let (exact, floored) = (&jac[r * dim..(r + 1) * dim], &jac_f[r * dim..(r + 1) * dim]);
            if phi[r] >= floor {
                // at or above the floor: value and Jacobian exact
                assert_eq!(phi_f[r], phi[r], "row {r}");
                assert_eq!(exact, floored, "row {r}");
                kept += 1;
            } else {
                // below it: some value below the floor that bounds the exact one, no Jacobian
                assert!(
                    phi_f[r] < floor && phi_f[r] >= phi[r],
                    "row {r}: {} vs {}",
                    phi_f[r],
                    phi[r]
                );
                assert!(floored.iter().all(|&v| v == 0.0) || exact == floored);
                zeroed += usize::from(exact != floored);
            }
        }
    }
    assert!(zeroed > 0 && kept > 0, "zeroed {zeroed}, kept {kept}");
}

/// A pose term read several times in one constraint is evaluated once (one tape leaf); a
/// literal's axis never becomes a leaf (it is folded to constants by the checker).
#[test]
fn a_pose_term_read_twice_is_one_tape_leaf() {
    let src = "scene \"s.yaml\"\n\
               robot panda \"panda/panda.urdf\" { frame gripper = \"panda_hand_tcp\" }\n\
               var q: joints(panda)\n\
               constraint down: [axis(panda.gripper(q), z).x, axis(panda.gripper(q), z).y, \
               panda.gripper(q).z] == [0, 0, 0.3]\n\
               constraint turned: dot(axis(panda.gripper(q), x), axis(pose(0, 0, 0, 0, 0, 1), x)) == 0\n\
               sample q\n";
    let plan = crate::compile_str(src, std::path::Path::new("problems/t.cg")).unwrap();
    let f = Features::load(&plan.problem).unwrap();
    let leaves = |c: usize| match &f.constraints[c].plan {
        Plan::Algebraic { tape } => (
            tape.poses.len(),
            (0..4).filter(|&b| tape.reads(0, b)).collect::<Vec<_>>(),
        ),
        _ => panic!("not algebraic"),
    };
    // one frame, read for its z axis (block 3) and its origin (block 0)
    assert_eq!(leaves(0), (1, vec![0, 3]));
    assert_eq!(leaves(1), (1, vec![1]));
}

/// A binding follows names, not list positions: the same scene with its lists reordered
/// evaluates to the same rows, and a scene without the box reads NaN rows where the box is
/// read (the rows of its size), which `check_scene` reports by name.
#[test]
fn bound_scene_resolves_entities_by_name_once() {
    let f = pick_place();
    let scene = fixtures::scene();
    let mut shuffled = scene.clone();
    shuffled.objects.reverse();
    shuffled.regions.insert(0, shuffled.regions[0].clone());
    shuffled.regions[0].name = "elsewhere".into();
    shuffled.regions[0].center = [0.4, -0.2];
    let all = f.all();
    let n = f.row_count(&all);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut ws = f.workspace();
    let (a, b) = (f.bind(&scene), f.bind(&shuffled));
    for _ in 0..5 {
        let x = random_assignment(&f, &mut rng);
        let (mut pa, mut pb) = (vec![0.0; n], vec![0.0; n]);
        f.eval(&all, &x, &a, &mut ws, &mut pa, None);
        f.eval(&all, &x, &b, &mut ws, &mut pb, None);
        assert_eq!(pa, pb);
    }
    let mut lacking = scene.clone();
    lacking.objects.retain(|o| o.name != "box");
    let err = f.check_scene(&lacking).unwrap_err().to_string();
    assert!(err.contains("object 'box'"), "{err}");
    let x = random_assignment(&f, &mut rng);
    assert!(rows(&f, "grasp", &x, &lacking).iter().any(|v| v.is_nan()));
    assert!(rows(&f, "grasp", &x, &scene).iter().all(|v| v.is_finite()));
}

/// The recorded tape of a built-in kind replays its definition: the same row values as the
/// f64 run of the definition, on every built-in kind of pick-and-place and
/// assembly, and the input slots its reads take (joint limits one per joint, each moving
/// pose six).
#[test]
fn recorded_definitions_replay_the_f64_values_exactly() {
    let scene = fixtures::scene();
    for f in [
        pick_place(),
        Features::load(&fixtures::assembly_problem()).unwrap(),
    ] {
        let bound = f.bind(&scene);
        let mut ws = f.workspace();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..5 {
            let x = random_assignment(&f, &mut rng);
            for c in &f.constraints {
                let Some(recorded) = &c.recorded else {
                    continue;
                };
                let expected_slots = match &c.plan {
                    Plan::JointLimits { joints, .. } => joints.len(),
                    Plan::Pose { lhs, rhs } => {
                        6 * (usize::from(!lhs.is_static()) + usize::from(!rhs.is_static()))
                    }
                    Plan::Grasp { .. } | Plan::Place { .. } | Plan::Above { .. } => 6,
                    Plan::Assembly { .. } => 12,
                    Plan::InArea { .. } => 2,
                    Plan::Collision { .. } | Plan::Algebraic { .. } => unreachable!(),
                };
                assert_eq!(recorded.slots(), expected_slots, "{}", c.name);
                let (rows, n) = (c.rows.len(), c.locals.dim);
                let mut plain = vec![0.0; rows];
                f.eval_constraint(c, &x, &bound, &mut ws, &mut plain, None);
                let (mut out, mut jac) = (vec![0.0; rows], vec![0.0; rows * n]);
                f.eval_constraint(c, &x, &bound, &mut ws, &mut out, Some(&mut jac));
                // equal, a zero's sign aside (the tape drops `+ 0`)
                assert_eq!(plain, out, "{}", c.name);
                assert!(jac.iter().any(|v| *v != 0.0), "{}: a Jacobian", c.name);
            }
        }
    }
}

/// The labels come from the definitions themselves (one run at compile time).
#[test]
fn row_labels_come_from_the_definitions() {
    let f = pick_place();
    let labels = |name: &str| -> Vec<String> {
        f.rows(index(&f, name))
            .iter()
            .map(|r| r.label.clone())
            .collect()
    };
    assert_eq!(
        labels("pick")[..3],
        ["position x", "position y", "position z"]
    );
    assert_eq!(labels("pick")[5], "rotation z");
    let place = labels("place");
    assert_eq!(place[0], "upright x");
    assert_eq!(place[2], "on table");
    assert_eq!(place[6], "in region -y");
    assert!(f.rows(index(&f, "place"))[3..]
        .iter()
        .all(|r| r.sense == Sense::Ineq));
}
