//! `dgcs spheres`: generated sphere files contain every primitive, stay within the excess
//! bound, load as sphere models, and bad URDFs are clear errors.

use std::path::{Path, PathBuf};
use std::process::Command;

use dgcs::features::cover::{cover_robot, measure_excess, to_yaml, DEFAULT_MAX_EXCESS};
use dgcs::features::RobotSpheres;
use dgcs::geometry::robot::{CollisionShape, Robot, ShapeGeometry};
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};

/// Stderr with miette's frame and line wrapping (at spaces and after '/') taken out.
fn squeeze(t: &[u8]) -> String {
    String::from_utf8_lossy(t)
        .replace('│', "")
        .split_whitespace()
        .collect()
}

const TEST_URDF: &str = r#"<robot name="shapes">
  <link name="base">
    <collision><origin xyz="0.1 0 0.05" rpy="0 0 0.3"/><geometry><box size="0.2 0.1 0.1"/></geometry></collision>
  </link>
  <link name="arm">
    <collision><origin xyz="0 0 0.15" rpy="0.4 0 0"/><geometry><cylinder radius="0.04" length="0.3"/></geometry></collision>
    <collision><origin xyz="0 0.02 0.32" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry></collision>
    <collision><origin xyz="0.05 0 0.2" rpy="0 1.2 0"/><geometry><capsule radius="0.03" length="0.1"/></geometry></collision>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="arm"/><origin xyz="0 0 0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
</robot>
"#;

fn panda_urdf() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("problems/panda/panda.urdf")
}

fn write_test_urdf(dir: &Path) -> PathBuf {
    let path = dir.join("shapes.urdf");
    std::fs::write(&path, TEST_URDF).unwrap();
    path
}

/// A uniform random point inside the primitive, in its link frame.
fn point_inside(shape: &CollisionShape, rng: &mut impl Rng) -> Point3<f64> {
    let mut u = |h: f64| rng.random_range(-h..=h);
    let local = match shape.geometry {
        ShapeGeometry::Box { size } => {
            Vector3::new(u(size[0] / 2.0), u(size[1] / 2.0), u(size[2] / 2.0))
        }
        ShapeGeometry::Cylinder { radius, length } => loop {
            let p = Vector3::new(u(radius), u(radius), u(length / 2.0));
            if p.x * p.x + p.y * p.y <= radius * radius {
                break p;
            }
        },
        ShapeGeometry::Capsule { radius, length } => loop {
            let p = Vector3::new(u(radius), u(radius), u(length / 2.0 + radius));
            let z = p.z.clamp(-length / 2.0, length / 2.0);
            if (p - Vector3::new(0.0, 0.0, z)).norm() <= radius {
                break p;
            }
        },
        ShapeGeometry::Sphere { radius } => loop {
            let p = Vector3::new(u(radius), u(radius), u(radius));
            if p.norm() <= radius {
                break p;
            }
        },
    };
    shape.origin * Point3::from(local)
}

/// Containment of random points, on the surface included, and the reported excess.
fn check_robot(robot: &Robot, max_excess: f64, max_spheres: usize) -> usize {
    let covers = cover_robot(robot, max_excess, max_spheres);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let mut total = 0;
    for (link, shapes) in robot.links.iter().zip(robot.collision_shapes()) {
        if shapes.is_empty() {
            assert!(covers.iter().all(|c| c.link != link.name));
            continue;
        }
        let cover = covers.iter().find(|c| c.link == link.name).unwrap();
        total += cover.spheres.len();
        for shape in shapes {
            for _ in 0..4000 {
                let p = point_inside(shape, &mut rng);
                let inside = cover
                    .spheres
                    .iter()
                    .any(|s| (p - Point3::new(s[0], s[1], s[2])).norm() <= s[3] + 1e-12);
                assert!(
                    inside,
                    "{}: point {p} of {shape:?} outside every sphere",
                    link.name
                );
            }
            let own: Vec<[f64; 4]> =
                dgcs::features::cover::cover_shape(shape, max_excess, max_spheres).spheres;
            assert!(
                own.len() <= max_spheres.max(3),
                "{}: {} spheres",
                link.name,
                own.len()
            );
            // corners of boxes and cylinders (the farthest points) are contained too
            let e = measure_excess(shape, &own);
            assert!(e <= cover.excess + 1e-12);
        }
        assert!(cover.excess.is_finite() && cover.excess >= 0.0);
    }
    total
}

#[test]
fn test_urdf_cover_contains_its_primitives_within_the_bound() {
    let dir = tempfile::tempdir().unwrap();
    let robot = Robot::from_urdf_file(&write_test_urdf(dir.path())).unwrap();
    check_robot(&robot, DEFAULT_MAX_EXCESS, 64);
    let covers = cover_robot(&robot, DEFAULT_MAX_EXCESS, 64);
    for c in &covers {
        assert!(
            c.excess <= DEFAULT_MAX_EXCESS,
            "{}: excess {}",
            c.link,
            c.excess
        );
    }
    let arm = covers.iter().find(|c| c.link == "arm").unwrap();
    assert!(
        arm.spheres.contains(&[0.0, 0.02, 0.32, 0.05]),
        "a sphere is itself"
    );
    // a loose bound needs fewer spheres
    let loose: usize = cover_robot(&robot, 0.05, 64)
        .iter()
        .map(|c| c.spheres.len())
        .sum();
    let tight: usize = covers.iter().map(|c| c.spheres.len()).sum();
    assert!(loose < tight, "{loose} vs {tight}");
}

#[test]
fn panda_cover_contains_every_primitive_and_loads() {
    let robot = Robot::from_urdf_file(&panda_urdf()).unwrap();
    let total = check_robot(&robot, DEFAULT_MAX_EXCESS, 64);
    let covers = cover_robot(&robot, DEFAULT_MAX_EXCESS, 64);
    for c in &covers {
        // panda_link0's box (0.23 x 0.18 x 0.14) needs more than 64 spheres for 1.5 cm
        let bound = if c.link == "panda_link0" {
            0.02
        } else {
            DEFAULT_MAX_EXCESS
        };
        assert!(c.excess <= bound, "{}: excess {}", c.link, c.excess);
    }
    let text = to_yaml(&robot, &covers, DEFAULT_MAX_EXCESS);
    let model =
        RobotSpheres::from_yaml_str(&text, Path::new("panda.spheres.yaml"), &robot).unwrap();
    assert_eq!(model.sphere_count(), total);
    for (l, c) in model.links.iter().zip(&covers) {
        assert_eq!(l.link, c.link);
        for (a, b) in l.spheres.iter().zip(&c.spheres) {
            for k in 0..4 {
                assert!((a[k] - b[k]).abs() < 1e-9, "{a:?} written as {b:?}");
            }
        }
    }
}

#[test]
fn missing_sphere_file_names_the_command_that_writes_it() {
    let dir = tempfile::tempdir().unwrap();
    let urdf = write_test_urdf(dir.path());
    let robot = Robot::from_urdf_file(&urdf).unwrap();
    let path = RobotSpheres::path_for_urdf(&urdf);
    let err = RobotSpheres::from_yaml_file(&path, &robot)
        .unwrap_err()
        .to_string();
    assert!(err.contains("shapes.spheres.yaml"), "{err}");
    assert!(
        err.contains(&format!("dgcs spheres {}", urdf.display())),
        "{err}"
    );
}

#[test]
fn cli_writes_a_loadable_file_and_refuses_to_overwrite() {
    let exe = env!("CARGO_BIN_EXE_dgcs");
    let dir = tempfile::tempdir().unwrap();
    let urdf = write_test_urdf(dir.path());
    let out = Command::new(exe)
        .arg("spheres")
        .arg(&urdf)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("base") && stdout.contains("arm") && stdout.contains("total"),
        "{stdout}"
    );
    let file = dir.path().join("shapes.spheres.yaml");
    let robot = Robot::from_urdf_file(&urdf).unwrap();
    let model = RobotSpheres::from_yaml_file(&file, &robot).unwrap();
    assert_eq!(model.links.len(), 2);
    assert!(!dir.path().join("shapes.spheres.yaml.tmp").exists());

    let again = Command::new(exe)
        .arg("spheres")
        .arg(&urdf)
        .output()
        .unwrap();
    assert_eq!(again.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&again.stderr).contains("--force"));

    let other = dir.path().join("other.yaml");
    let out = Command::new(exe)
        .args(["spheres", "--max-excess", "0.04", "--out"])
        .arg(&other)
        .arg(&urdf)
        .output()
        .unwrap();
    assert!(out.status.success());
    let loose = RobotSpheres::from_yaml_file(&other, &robot).unwrap();
    assert!(loose.sphere_count() < model.sphere_count());

    let bad = Command::new(exe)
        .args(["spheres", "--max-excess", "-1"])
        .arg(&urdf)
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(1));
}

#[test]
fn cli_errors_name_the_link_and_the_file() {
    let exe = env!("CARGO_BIN_EXE_dgcs");
    let dir = tempfile::tempdir().unwrap();
    let mesh = dir.path().join("mesh.urdf");
    std::fs::write(
        &mesh,
        r#"<robot name="m"><link name="gripper_base"><collision><geometry><mesh filename="package://m/base.stl"/></geometry></collision></link></robot>"#,
    )
    .unwrap();
    let out = Command::new(exe)
        .arg("spheres")
        .arg(&mesh)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    let err = squeeze(&out.stderr);
    assert!(
        err.contains("gripper_base") && err.contains("base.stl") && err.contains("mesh.urdf"),
        "{err}"
    );
    assert!(!dir.path().join("mesh.spheres.yaml").exists());

    for (name, text) in [
        ("broken.urdf", "<robot name=\"b\"><link"),
        ("missing.urdf", ""),
    ] {
        let path = dir.path().join(name);
        if !text.is_empty() {
            std::fs::write(&path, text).unwrap();
        }
        let out = Command::new(exe)
            .arg("spheres")
            .arg(&path)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1));
        let err = squeeze(&out.stderr);
        assert!(err.contains(name), "{err}");
        assert!(!err.contains("panicked"), "{err}");
    }
}

#[test]
fn a_problem_without_a_sphere_file_works_after_dgcs_spheres() {
    let exe = env!("CARGO_BIN_EXE_dgcs");
    let problems = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("problems");
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("panda")).unwrap();
    for f in ["pick_place.cg", "pick_place.scene.yaml", "panda/panda.urdf"] {
        std::fs::copy(problems.join(f), dir.path().join(f)).unwrap();
    }
    let cg = dir.path().join("pick_place.cg");
    let solve = || {
        Command::new(exe)
            .args(["solve", "--scene", "3", "--trials", "3"])
            .arg(&cg)
            .output()
            .unwrap()
    };
    let out = solve();
    assert_eq!(out.status.code(), Some(1));
    // miette wraps long lines (also after '/'): compare with all whitespace taken out
    let err = squeeze(&out.stderr);
    let urdf = dir.path().join("panda/panda.urdf");
    let want = squeeze(format!("`dgcs spheres {}`", urdf.display()).as_bytes());
    assert!(err.contains(&want), "{err}");
    let made = Command::new(exe)
        .arg("spheres")
        .arg(&urdf)
        .output()
        .unwrap();
    assert!(made.status.success());
    let out = solve();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("feasible"));
}

/// Signed distance from a point to a box of half sizes `h` placed at `pose`.
fn point_box_distance(p: &Point3<f64>, pose: &nalgebra::Isometry3<f64>, h: &Vector3<f64>) -> f64 {
    let q = pose.inverse_transform_point(p).coords.abs() - h;
    let outside = q.map(|v| v.max(0.0)).norm();
    outside + q.max().min(0.0)
}

/// Each link's excess as the file states it (`LINK:  # N spheres, excess E`), metres.
fn stated_excess(path: &Path) -> Vec<(String, f64)> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .filter_map(|l| {
            let (link, rest) = l.split_once(":  # ")?;
            let e = rest.split("excess ").nth(1)?.trim().parse().ok()?;
            Some((link.to_string(), e))
        })
        .collect()
}

/// Every shipped sphere file is conservative per link: at random joints, against boxes
/// dropped near that link, the sphere distance is never larger than the exact (parry)
/// distance of the link's URDF primitives, and where the exact distance is positive it
/// undercuts it by at most the link's excess that the file states (rounded to 0.1 mm).
#[test]
fn shipped_sphere_files_are_conservative_within_their_stated_excess() {
    use dgcs::geometry::collision::{box_at, exact_signed_distance, RobotGeometry};
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("problems");
    for urdf in [
        "panda/panda.urdf",
        "panda/mobile_panda.urdf",
        "ur5e/ur5e.urdf",
    ] {
        let robot = Robot::from_urdf_file(&root.join(urdf)).unwrap();
        let path = RobotSpheres::path_for_urdf(&root.join(urdf));
        let model = RobotSpheres::from_yaml_file(&path, &robot).unwrap();
        let stated = stated_excess(&path);
        let mut geo = RobotGeometry::new(&robot);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut poses = Vec::new();
        let (mut near, mut colliding, mut worst) = (0, 0, 0.0f64);
        for _ in 0..200 {
            let q: Vec<f64> = robot
                .limits
                .iter()
                .map(|&(lo, hi)| rng.random_range(lo..=hi))
                .collect();
            robot.forward_kinematics(&q, &mut poses);
            for l in &model.links {
                let link = robot.link_index(&l.link).unwrap();
                let excess = stated
                    .iter()
                    .find(|(n, _)| *n == l.link)
                    .unwrap_or_else(|| {
                        panic!("{}: no stated excess for {}", path.display(), l.link)
                    })
                    .1;
                // a box near the link: centred up to 0.25 m from its origin, any yaw and tilt
                let size = [0.0; 3].map(|_| rng.random_range(0.03..0.2));
                let offset = Vector3::new(0.0, 0.0, 0.0).map(|_| rng.random_range(-0.25..0.25));
                let axis = Vector3::new(0.0, 0.0, 0.0).map(|_| rng.random_range(-1.0..1.0));
                let pose = nalgebra::Isometry3::new(
                    poses[link].translation.vector + offset,
                    axis * std::f64::consts::PI,
                );
                let h = Vector3::from(size) / 2.0;
                let spheres = l
                    .spheres
                    .iter()
                    .map(|s| {
                        point_box_distance(
                            &(poses[link] * Point3::new(s[0], s[1], s[2])),
                            &pose,
                            &h,
                        ) - s[3]
                    })
                    .fold(f64::INFINITY, f64::min);
                let shapes = geo.place_links(&q, &nalgebra::Isometry3::identity(), |n| n == l.link);
                let exact = exact_signed_distance(&shapes, &[box_at(size, pose)]);
                if exact >= 0.3 {
                    continue;
                }
                near += 1;
                // where either says apart, the spheres must not measure more room than
                // there is (penetration depths of the two models are not comparable)
                if spheres >= 0.0 || exact >= 0.0 {
                    assert!(
                        spheres <= exact + 1e-9,
                        "{}: {} sphere {spheres} above exact {exact}",
                        path.display(),
                        l.link
                    );
                }
                if exact > 0.0 {
                    worst = worst.max(exact - spheres);
                    assert!(
                        exact - spheres <= excess + 5e-5,
                        "{}: {} sphere {spheres}, exact {exact}, stated excess {excess}",
                        path.display(),
                        l.link
                    );
                } else {
                    colliding += 1;
                }
            }
        }
        assert!(
            near > 500 && colliding > 50,
            "{urdf}: {near} near, {colliding} colliding"
        );
        eprintln!("{urdf}: {near} near pairs, largest undercut {worst:.4} m");
    }
}

/// The Panda's hand (a 0.06 × 0.2 × 0.06 box) is covered by end slabs around a row of large
/// spheres: fewer spheres than any uniform grid within 1.5 cm needs (2 × 5 × 2 = 20), and
/// its middle spheres each span the whole 6 × 6 cm cross-section, so that its long faces
/// carry no crease for a collision row's closest pair to jump across.
#[test]
fn the_hand_box_gets_one_sphere_across_its_middle() {
    let robot = Robot::from_urdf_file(&panda_urdf()).unwrap();
    let hand = robot.link_index("panda_hand").unwrap();
    let shape = &robot.collision_shapes()[hand][0];
    assert!(matches!(shape.geometry, ShapeGeometry::Box { .. }));
    let cover = dgcs::features::cover::cover_shape(shape, DEFAULT_MAX_EXCESS, 64);
    assert!(
        cover.excess <= DEFAULT_MAX_EXCESS + 1e-4,
        "excess {}",
        cover.excess
    );
    assert!(cover.spheres.len() < 20, "{} spheres", cover.spheres.len());
    let across: Vec<&[f64; 4]> = cover
        .spheres
        .iter()
        .filter(|s| s[0].abs() < 1e-9 && (s[2] - 0.03).abs() < 1e-9 && s[3] >= 0.0424)
        .collect();
    assert!(across.len() >= 2, "middle spheres: {across:?}");
}
