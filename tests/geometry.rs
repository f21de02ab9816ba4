//! Geometry: scene distributions, robot kinematics, the image and exact distances.

use std::path::{Path, PathBuf};

use dgcs::geometry::distribution::{SceneDistribution, SceneError};

fn problem_file(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("problems")
        .join(name)
}

fn distribution(name: &str) -> SceneDistribution {
    SceneDistribution::from_yaml_file(&problem_file(name)).unwrap()
}

const SCENE_FILES: [&str; 3] = [
    "pick_place.scene.yaml",
    "handover.scene.yaml",
    "assembly.scene.yaml",
];

#[test]
fn scenes_are_deterministic_per_number_and_differ_across_numbers() {
    for file in SCENE_FILES {
        let d = distribution(file);
        let a = d.generate(42).unwrap();
        let again = distribution(file).generate(42).unwrap();
        assert_eq!(a, again, "{file}");
        let b = d.generate(43).unwrap();
        assert_ne!(a.objects, b.objects, "{file}");
        assert_ne!(a.obstacles, b.obstacles, "{file}");
        let eval = d.generate(1_000_000).unwrap();
        assert_ne!(a.objects, eval.objects, "{file}");
    }
}

#[test]
fn every_generated_scene_respects_ranges_and_clearance() {
    for file in SCENE_FILES {
        let d = distribution(file);
        let mut counts = [0usize; 6];
        for n in (0..300).chain(1_000_000..1_000_100) {
            let s = d.generate(n).unwrap();
            if let Err(why) = d.admits(&s) {
                panic!("{file} scene {n}: {why}");
            }
            counts[s.obstacles("obstacles").len()] += 1;
        }
        // every count of the [3, 5] range occurs, no other
        assert_eq!(counts[..3], [0, 0, 0], "{file}");
        assert!(counts[3..].iter().all(|&c| c > 50), "{file}: {counts:?}");
    }
}

#[test]
fn scene_files_hold_the_documented_entities() {
    let pp = distribution("pick_place.scene.yaml").generate(0).unwrap();
    assert!(pp.object("box").is_some() && pp.region("goal").is_some());
    let base = pp.robot_base("panda").unwrap();
    assert_eq!(base.pose, [0.0, -0.45, std::f64::consts::FRAC_PI_2]);
    for file in ["handover.scene.yaml", "assembly.scene.yaml"] {
        let s = distribution(file).generate(0).unwrap();
        let left = s.base_area("left_area").unwrap();
        let right = s.base_area("right_area").unwrap();
        // both areas lie wholly beyond the table's short ends
        assert!(
            left.center[0] + left.size[0] / 2.0 < -s.table.size[0] / 2.0,
            "{file}"
        );
        assert!(
            right.center[0] - right.size[0] / 2.0 > s.table.size[0] / 2.0,
            "{file}"
        );
    }
    let ho = distribution("handover.scene.yaml").generate(5).unwrap();
    assert!(ho.object("box").unwrap().start.translation.x < 0.0);
    assert!(ho.region("goal").unwrap().center[0] > 0.0);
    let asm = distribution("assembly.scene.yaml").generate(5).unwrap();
    assert!(asm.object("box_a").unwrap().start.translation.x < 0.0);
    assert!(asm.object("box_b").unwrap().start.translation.x > 0.0);
}

#[test]
fn malformed_yaml_names_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.scene.yaml");
    std::fs::write(
        &path,
        "table: {size: [1.0, 0.5], thickness: 0.05}\nobjects:\n  box:\n    size: [0.05, 0.05]\n    x: 0\n    y: 0\n    yaw_deg: 0\n",
    )
    .unwrap();
    let err = SceneDistribution::from_yaml_file(&path).unwrap_err();
    assert!(matches!(err, SceneError::Yaml(_)), "{err}");
    let shown = err.to_string();
    let prefix = format!("{}:4:", path.display());
    assert!(shown.starts_with(&prefix), "{shown}");

    std::fs::write(
        &path,
        "table: {size: [1.0, 0.5], thickness: 0.05}\nobstacle: {}\n",
    )
    .unwrap();
    let shown = SceneDistribution::from_yaml_file(&path)
        .unwrap_err()
        .to_string();
    assert!(
        shown.contains(":2:1:") && shown.contains("obstacle"),
        "{shown}"
    );
}

mod kinematics {
    use super::problem_file;
    use dgcs::geometry::robot::{se2_to_isometry, Robot};
    use nalgebra::{Isometry3, Point3, Vector3};
    use std::f64::consts::FRAC_PI_2;

    fn panda() -> Robot {
        Robot::from_urdf_file(&problem_file("panda/panda.urdf")).unwrap()
    }

    fn tcp(robot: &Robot, q: &[f64]) -> Isometry3<f64> {
        let mut poses = Vec::new();
        robot.forward_kinematics(q, &mut poses);
        poses[robot.link_index("panda_hand_tcp").unwrap()]
    }

    fn assert_close(a: Vector3<f64>, b: Vector3<f64>, what: &str) {
        assert!((a - b).norm() < 1e-5, "{what}: {a:?} vs {b:?}");
    }

    /// Height of the TCP at q = 0: d1 + d3 + d5 - flange - hand-to-TCP.
    const Z_ZERO: f64 = 0.333 + 0.316 + 0.384 - 0.107 - 0.1034;

    #[test]
    fn tcp_at_zero_points_down_above_the_flange_offset() {
        let r = panda();
        assert_eq!(r.dof(), 7);
        let t = tcp(&r, &[0.0; 7]);
        assert_close(
            t.translation.vector,
            Vector3::new(0.088, 0.0, Z_ZERO),
            "position",
        );
        assert_close(t * Vector3::z(), -Vector3::z(), "approach axis");
        // the hand is turned -45° about the flange, which points down: fingers along
        // (1, -1, 0)/√2 in the world
        let s = std::f64::consts::FRAC_1_SQRT_2;
        assert_close(t * Vector3::y(), Vector3::new(s, -s, 0.0), "finger axis");
    }

    #[test]
    fn first_joint_turns_the_whole_arm_about_z() {
        let r = panda();
        let t = tcp(&r, &[FRAC_PI_2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_close(
            t.translation.vector,
            Vector3::new(0.0, 0.088, Z_ZERO),
            "position",
        );
    }

    #[test]
    fn elbow_and_wrist_bent_by_right_angles() {
        let r = panda();
        // q4 = -90°: the forearm turns about the elbow axis (world -y through
        // (0.0825, 0, 0.649)) and now points along +x
        let t = tcp(&r, &[0.0, 0.0, 0.0, -FRAC_PI_2, 0.0, 0.0, 0.0]);
        assert_close(
            t.translation.vector,
            Vector3::new(0.2561, 0.0, 0.6435),
            "q4",
        );
        assert_close(t * Vector3::z(), -Vector3::x(), "q4 approach");
        // then q6 = +90° turns the hand about the wrist axis through (0.4665, 0, 0.7315)
        // so that it points down again, 0.088 beyond the wrist and 0.2104 below it
        let t = tcp(&r, &[0.0, 0.0, 0.0, -FRAC_PI_2, 0.0, FRAC_PI_2, 0.0]);
        assert_close(
            t.translation.vector,
            Vector3::new(0.5545, 0.0, 0.5211),
            "q4 q6",
        );
        assert_close(t * Vector3::z(), -Vector3::z(), "q4 q6 approach");
    }

    #[test]
    fn a_robot_built_in_code_has_kinematics_and_no_shapes() {
        use dgcs::geometry::robot::{JointMotion, Link};
        let link = |name: &str, parent: Option<usize>, q: Option<usize>, x: f64| Link {
            name: name.into(),
            parent,
            origin: Isometry3::translation(x, 0.0, 0.0),
            motion: match q {
                Some(_) => JointMotion::Revolute {
                    axis: Vector3::z_axis(),
                },
                None => JointMotion::Fixed,
            },
            q_index: q,
        };
        let links = vec![
            link("base", None, None, 0.0),
            link("l1", Some(0), Some(0), 0.0),
            link("tip", Some(1), None, 0.5),
        ];
        let robot = Robot::from_links(
            "arm".into(),
            "arm.urdf".into(),
            links,
            vec!["j1".into()],
            vec![(-1.0, 1.0)],
        );
        assert_eq!(robot.dof(), 1);
        assert!(robot.collision_shapes().iter().all(|s| s.is_empty()));
        assert_eq!(robot.collision_shapes().len(), 3);
        let mut poses = Vec::new();
        robot.forward_kinematics(&[FRAC_PI_2], &mut poses);
        let tip = poses[2].translation.vector;
        assert!((tip - Vector3::new(0.0, 0.5, 0.0)).norm() < 1e-12, "{tip}");
    }

    #[test]
    fn mobile_base_places_the_arm() {
        let r = Robot::from_urdf_file(&problem_file("panda/mobile_panda.urdf")).unwrap();
        assert_eq!(r.dof(), 7);
        let base = se2_to_isometry(0.5, -0.2, FRAC_PI_2);
        let t = base * tcp(&r, &[0.0; 7]);
        assert_close(
            t.translation.vector,
            Vector3::new(0.5, -0.112, Z_ZERO),
            "position",
        );
        // the base body reaches from the mount down to the floor at z = -0.75
        let shapes = &r.collision_shapes()[r.link_index("mobile_base").unwrap()];
        assert_eq!(shapes.len(), 1);
        let bottom = shapes[0].origin * Point3::new(0.0, 0.0, -0.375);
        assert!((bottom.z + 0.75).abs() < 1e-12);
    }

    #[test]
    fn every_arm_link_with_a_body_has_collision_geometry() {
        let r = panda();
        for (link, shapes) in r.links.iter().zip(r.collision_shapes()) {
            let bodiless = ["panda_link8", "panda_hand_tcp"].contains(&link.name.as_str());
            assert_eq!(shapes.is_empty(), bodiless, "{}", link.name);
        }
    }

    #[test]
    fn mesh_collision_is_refused_with_the_link_named() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.urdf");
        std::fs::write(
            &path,
            r#"<robot name="m"><link name="a"><collision><geometry><mesh filename="a.stl"/></geometry></collision></link></robot>"#,
        )
        .unwrap();
        let err = Robot::from_urdf_file(&path).unwrap_err().to_string();
        assert!(err.contains("link 'a'") && err.contains("mesh"), "{err}");
    }
}

mod exact_distance {
    use super::{distribution, problem_file};
    use dgcs::geometry::collision::{
        box_at, exact_signed_distance, scene_obstacle_shapes, table_shape, RobotGeometry,
        SharedShape,
    };
    use dgcs::geometry::robot::{se2_to_isometry, Robot};
    use dgcs::geometry::scene::Table;
    use nalgebra::{Isometry3, Vector3};

    fn table() -> Vec<(Isometry3<f64>, SharedShape)> {
        vec![table_shape(&Table {
            size: [1.0, 0.5],
            thickness: 0.05,
        })]
    }

    #[test]
    fn fixed_panda_at_zero_clears_the_table_by_its_base_offset() {
        let robot = Robot::from_urdf_file(&problem_file("panda/panda.urdf")).unwrap();
        let mut geometry = RobotGeometry::new(&robot);
        let base = se2_to_isometry(0.0, -0.45, std::f64::consts::FRAC_PI_2);
        let arm = geometry.place(&[0.0; 7], &base);
        // the base housing reaches 0.07 in front of the mount: y = -0.38, table edge -0.25
        let d = exact_signed_distance(&arm, &table());
        assert!((d - 0.13).abs() < 1e-9, "{d}");
    }

    #[test]
    fn the_open_gripper_leaves_four_centimetres_each_side() {
        let robot = Robot::from_urdf_file(&problem_file("panda/panda.urdf")).unwrap();
        // elbow and wrist bent by right angles: the hand points down, clear of the forearm
        // (at q = 0 it hangs beside the forearm, 1.8 cm from it)
        let half = std::f64::consts::FRAC_PI_2;
        let q = [0.0, 0.0, 0.0, -half, 0.0, half, 0.0];
        let mut poses = Vec::new();
        robot.forward_kinematics(&q, &mut poses);
        let tcp = poses[robot.link_index("panda_hand_tcp").unwrap()];
        let arm = RobotGeometry::new(&robot).place(&q, &Isometry3::identity());
        // a 1 cm ball at the TCP: the finger pads are 4 cm away, the palm 4.34 cm
        let ball = [(tcp, SharedShape::ball(0.01))];
        let d = exact_signed_distance(&arm, &ball);
        assert!((d - 0.03).abs() < 1e-9, "{d}");
        // a 4 cm box held at the TCP clears both fingers by 2 cm
        let held = [box_at([0.04, 0.04, 0.04], tcp)];
        let d = exact_signed_distance(&arm, &held);
        assert!((d - 0.02).abs() < 1e-9, "{d}");
        // a 10 cm box cannot fit between the 8 cm gap
        let wide = [box_at([0.04, 0.10, 0.04], tcp)];
        let d = exact_signed_distance(&arm, &wide);
        assert!(d < -0.009, "{d}");
    }

    #[test]
    fn mobile_base_body_is_closest_to_the_table_edge() {
        let robot = Robot::from_urdf_file(&problem_file("panda/mobile_panda.urdf")).unwrap();
        let mut geometry = RobotGeometry::new(&robot);
        // the base box reaches 0.1 in front of the mount: x = -0.65, table edge -0.5
        let arm = geometry.place(&[0.0; 7], &se2_to_isometry(-0.75, 0.0, 0.0));
        let d = exact_signed_distance(&arm, &table());
        assert!((d - 0.15).abs() < 1e-9, "{d}");
        // pushed 0.2 into the table the base overlaps it by 5 cm
        let arm = geometry.place(&[0.0; 7], &se2_to_isometry(-0.55, 0.0, 0.0));
        let d = exact_signed_distance(&arm, &table());
        assert!((d + 0.05).abs() < 1e-6, "{d}");
    }

    #[test]
    fn obstacles_stand_on_the_table_and_clear_the_object() {
        let d = distribution("pick_place.scene.yaml");
        for n in 0..50 {
            let scene = d.generate(n).unwrap();
            let obstacles = scene_obstacle_shapes(&scene);
            assert!((exact_signed_distance(&obstacles, &table())).abs() < 1e-9);
            let object = scene.object("box").unwrap();
            let start = [box_at(object.size, object.start)];
            let gap = exact_signed_distance(&obstacles, &start);
            assert!(gap >= d.clearance - 1e-9, "scene {n}: {gap}");
            let above = Isometry3::new(Vector3::new(0.0, 0.0, 1.0), Vector3::zeros());
            assert!(exact_signed_distance(&[box_at([0.1; 3], above)], &obstacles) > 0.7);
        }
    }
}

mod image {
    use super::distribution;
    use dgcs::geometry::image::{
        index, pixel_at, render_image, write_channels_png, CHANNELS, IMAGE_H, IMAGE_LEN, IMAGE_W,
        MAX_HEIGHT,
    };
    use dgcs::geometry::scene::Scene;

    fn value(scene: &Scene, img: &[f32], channel: usize, x: f64, y: f64) -> f32 {
        let (row, col) = pixel_at(&scene.table, x, y).unwrap();
        img[index(channel, row, col)]
    }

    /// `start(box_b)`, `goal(region_b)`: the masks show only the named entities, the depth
    /// channel everything on the table.
    #[test]
    fn a_view_restricts_the_masks_to_its_entities() {
        use dgcs::geometry::image::{render_view, ImageView};
        let d = dgcs::geometry::distribution::SceneDistribution::from_yaml_file(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("problems/gallery/two_boxes.scene.yaml"),
        )
        .unwrap();
        let scene = d.generate(3).unwrap();
        let all = render_image(&scene);
        let view = ImageView {
            placed: Vec::new(),
            start: vec!["box_b".into()],
            goal: vec!["region_b".into()],
        };
        let img = render_view(&scene, &view);
        for (name, shown) in [("box_a", false), ("box_b", true)] {
            let p = scene.object(name).unwrap().start.translation.vector;
            assert_eq!(
                value(&scene, &img, 1, p.x, p.y),
                f32::from(u8::from(shown)),
                "{name}"
            );
            assert_eq!(value(&scene, &all, 1, p.x, p.y), 1.0, "{name}");
            assert!(value(&scene, &img, 0, p.x, p.y) > 0.0, "{name} in depth");
        }
        for (name, shown) in [("region_a", false), ("region_b", true)] {
            let [x, y] = scene.region(name).unwrap().center;
            assert_eq!(
                value(&scene, &img, 2, x, y),
                f32::from(u8::from(shown)),
                "{name}"
            );
        }
        // depth and obstacles are the whole scene's
        let plane = IMAGE_H * IMAGE_W;
        assert_eq!(img[..plane], all[..plane]);
        assert_eq!(img[3 * plane..], all[3 * plane..]);
        assert_eq!(render_view(&scene, &ImageView::default()), all);
    }

    #[test]
    fn the_image_shows_what_the_scene_holds() {
        let d = distribution("pick_place.scene.yaml");
        for n in [0, 1, 2, 1_000_000] {
            let scene = d.generate(n).unwrap();
            let img = render_image(&scene);
            assert_eq!(img.len(), IMAGE_LEN);
            let object = scene.object("box").unwrap();
            let p = object.start.translation.vector;
            assert_eq!(value(&scene, &img, 1, p.x, p.y), 1.0, "scene {n} start");
            let top = (object.size[2] / MAX_HEIGHT) as f32;
            assert!((value(&scene, &img, 0, p.x, p.y) - top).abs() < 1e-6);
            assert_eq!(value(&scene, &img, 3, p.x, p.y), 0.0);
            let goal = scene.region("goal").unwrap();
            let [gx, gy] = goal.center;
            assert_eq!(value(&scene, &img, 2, gx, gy), 1.0, "scene {n} goal");
            assert_eq!(value(&scene, &img, 0, gx, gy), 0.0, "the region is flat");
            // just outside the region's +x edge (one pixel is 7.8 mm)
            let outside = gx + goal.size[0] / 2.0 + 0.008;
            if outside < 0.5 {
                assert_eq!(value(&scene, &img, 2, outside, gy), 0.0);
            }
            for o in scene.obstacles("obstacles") {
                let [x, y, _] = o.center;
                assert_eq!(value(&scene, &img, 3, x, y), 1.0, "scene {n} obstacle");
                let h = ((o.size[2] / MAX_HEIGHT).min(1.0)) as f32;
                assert!((value(&scene, &img, 0, x, y) - h).abs() < 1e-6);
                assert_eq!(value(&scene, &img, 1, x, y), 0.0);
            }
            // the obstacle mask covers the obstacles' footprints, within a pixel border
            let area: f64 = scene
                .obstacles("obstacles")
                .iter()
                .map(|o| o.size[0] * o.size[1])
                .sum();
            let pixels = img[index(3, 0, 0)..index(3, 0, 0) + IMAGE_H * IMAGE_W]
                .iter()
                .filter(|&&v| v == 1.0)
                .count() as f64;
            let pixel_area = (1.0 / IMAGE_W as f64) * (0.5 / IMAGE_H as f64);
            assert!((pixels * pixel_area - area).abs() < 0.3 * area, "scene {n}");
        }
    }

    #[test]
    fn an_empty_corner_is_blank_in_every_channel() {
        let d = distribution("pick_place.scene.yaml");
        let scene = d.generate(3).unwrap();
        let img = render_image(&scene);
        // the obstacles' x range stops 6 cm short of the table's ends, the box and goal
        // ranges further in
        for c in 0..CHANNELS {
            assert_eq!(img[index(c, 0, 0)], 0.0);
            assert_eq!(img[index(c, IMAGE_H - 1, IMAGE_W - 1)], 0.0);
        }
    }

    #[test]
    fn png_holds_the_four_channels_side_by_side() {
        let d = distribution("handover.scene.yaml");
        let scene = d.generate(9).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scene.png");
        write_channels_png(&scene, &path).unwrap();
        let png = ::image::open(&path).unwrap().to_luma8();
        assert_eq!(
            png.dimensions(),
            ((CHANNELS * IMAGE_W) as u32, IMAGE_H as u32)
        );
        let img = render_image(&scene);
        let p = scene.object("box").unwrap().start.translation.vector;
        let (row, col) = pixel_at(&scene.table, p.x, p.y).unwrap();
        // start mask in the second panel, nothing in the goal panel there
        assert_eq!(png.get_pixel((IMAGE_W + col) as u32, row as u32).0[0], 255);
        assert_eq!(
            png.get_pixel((2 * IMAGE_W + col) as u32, row as u32).0[0],
            0
        );
        let depth = png.get_pixel(col as u32, row as u32).0[0];
        assert_eq!(depth, (img[index(0, row, col)] * 255.0).round() as u8);
        assert!(
            std::fs::read_dir(dir.path()).unwrap().count() == 1,
            "no temp file left"
        );
    }
}

mod command {
    use super::problem_file;
    use std::process::Command;

    fn dgcs(args: &[&std::ffi::OsStr]) -> std::process::Output {
        Command::new(env!("CARGO_BIN_EXE_dgcs"))
            .arg("scene")
            .args(args)
            .output()
            .unwrap()
    }

    #[test]
    fn scene_of_a_cg_file_prints_json_and_writes_the_png() {
        let dir = tempfile::tempdir().unwrap();
        let cg = problem_file("pick_place.cg");
        let yaml = problem_file("pick_place.scene.yaml");
        let png = dir.path().join("out.png");
        let out = dgcs(&[
            cg.as_os_str(),
            "--scene".as_ref(),
            "17".as_ref(),
            "--json".as_ref(),
            "--png".as_ref(),
            png.as_os_str(),
        ]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let scene: dgcs::geometry::scene::Scene = serde_json::from_slice(&out.stdout).unwrap();
        let expected = dgcs::geometry::distribution::SceneDistribution::from_yaml_file(&yaml)
            .unwrap()
            .generate(17)
            .unwrap();
        assert_eq!(scene, expected);
        assert!(png.exists());
    }

    #[test]
    fn scene_draw_writes_the_top_down_picture() {
        let dir = tempfile::tempdir().unwrap();
        // 768 px per metre over the table plus 4 cm margins; handover adds the base areas
        // (centres ±0.75 m, 5 cm half width) with 25 cm room for the base body
        for (file, n) in [("pick_place.cg", 830), ("handover.scene.yaml", 1675)] {
            let out = dir.path().join(format!("{file}.png"));
            let o = dgcs(&[
                problem_file(file).as_os_str(),
                "--scene".as_ref(),
                "7".as_ref(),
                "--draw".as_ref(),
                out.as_os_str(),
            ]);
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            assert!(o.stdout.is_empty(), "a picture only, no summary");
            let img = image::open(&out).unwrap();
            assert_eq!(img.width(), n, "{file}");
        }
        let o = dgcs(&[
            problem_file("pick_place.cg").as_os_str(),
            "--draw".as_ref(),
            dir.path().join("no").join("x.png").as_os_str(),
        ]);
        assert_eq!(o.status.code(), Some(1));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("cannot write picture") && !err.contains("panicked"),
            "{err}"
        );
    }

    #[test]
    fn bad_yaml_exits_1_naming_file_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let yaml = dir.path().join("bad.scene.yaml");
        std::fs::write(
            &yaml,
            "table: {size: [1.0, 0.5], thickness: 0.05}\nclearance: [0.1\n",
        )
        .unwrap();
        // the pick-and-place problem with its robot, pointed at the bad distribution
        std::fs::create_dir(dir.path().join("panda")).unwrap();
        let urdf = dir.path().join("panda/panda.urdf");
        std::fs::copy(problem_file("panda/panda.urdf"), urdf).unwrap();
        let source = std::fs::read_to_string(problem_file("pick_place.cg")).unwrap();
        let source = source.replace("\"pick_place.scene.yaml\"", "\"bad.scene.yaml\"");
        let cg = dir.path().join("bad.cg");
        std::fs::write(&cg, source).unwrap();
        let out = dgcs(&[cg.as_os_str()]);
        assert_eq!(out.status.code(), Some(1));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains("bad.scene.yaml:2:12"), "{err}");
        assert!(!err.contains("panicked"), "{err}");
        // a .cg that does not compile
        std::fs::write(&cg, "problem x\n").unwrap();
        let out = dgcs(&[cg.as_os_str()]);
        assert_eq!(out.status.code(), Some(1));
        assert!(String::from_utf8_lossy(&out.stderr).contains("bad.cg"));
    }
}

/// The scene files' ranges keep the tasks within the arm's reach: a top-down grasp at the
/// box's start and at the goal centre has an inverse-kinematics solution for most scenes.
mod reach {
    use super::{distribution, problem_file};
    use dgcs::geometry::robot::{se2_to_isometry, Robot};
    use nalgebra::{Isometry3, Matrix6x1, SMatrix, Translation3, UnitQuaternion, Vector3};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// Position and rotation error of the TCP at q from the target, stacked.
    fn error(robot: &Robot, tcp: usize, q: &[f64], target: &Isometry3<f64>) -> Matrix6x1<f64> {
        let mut poses = Vec::new();
        robot.forward_kinematics(q, &mut poses);
        let p = poses[tcp];
        let dp = target.translation.vector - p.translation.vector;
        let dr = (target.rotation * p.rotation.inverse()).scaled_axis();
        Matrix6x1::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
    }

    fn solvable(robot: &Robot, target: &Isometry3<f64>, rng: &mut ChaCha8Rng) -> bool {
        solve_ik(robot, target, rng).is_some()
    }

    /// Damped least squares with a finite-difference Jacobian and random restarts.
    pub fn solve_ik(
        robot: &Robot,
        target: &Isometry3<f64>,
        rng: &mut ChaCha8Rng,
    ) -> Option<Vec<f64>> {
        let tcp = robot.link_index("panda_hand_tcp").unwrap();
        for _ in 0..8 {
            let mut q: Vec<f64> = robot
                .limits
                .iter()
                .map(|&(lo, hi)| rng.random_range(lo..hi))
                .collect();
            for _ in 0..150 {
                let e = error(robot, tcp, &q, target);
                if e.norm() < 1e-4 {
                    return Some(q);
                }
                let mut j = SMatrix::<f64, 6, 7>::zeros();
                for k in 0..7 {
                    let mut qk = q.clone();
                    qk[k] += 1e-6;
                    // d(error)/dq = −d(pose)/dq
                    j.set_column(k, &((e - error(robot, tcp, &qk, target)) / 1e-6));
                }
                let jjt = j * j.transpose() + SMatrix::<f64, 6, 6>::identity() * 1e-4;
                let step = j.transpose() * jjt.cholesky().unwrap().solve(&e);
                for (k, (lo, hi)) in robot.limits.iter().enumerate() {
                    q[k] = (q[k] + step[k].clamp(-0.3, 0.3)).clamp(*lo, *hi);
                }
            }
        }
        None
    }

    /// TCP pointing down at (x, y, z), fingers turned by `yaw`, in the robot's root frame.
    pub fn top_grasp(base: &Isometry3<f64>, x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let world = Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * down,
        );
        base.inverse() * world
    }

    fn fraction_reachable(
        file: &str,
        urdf: &str,
        targets: impl Fn(&dgcs::geometry::scene::Scene) -> Vec<(Isometry3<f64>, [f64; 3])>,
    ) -> f64 {
        let robot = Robot::from_urdf_file(&problem_file(urdf)).unwrap();
        let d = distribution(file);
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (mut hits, mut total) = (0, 0);
        for n in 0..10 {
            let scene = d.generate(n).unwrap();
            for (base, [x, y, z]) in targets(&scene) {
                total += 1;
                hits += solvable(&robot, &top_grasp(&base, x, y, z, 0.3), &mut rng) as usize;
            }
        }
        let f = hits as f64 / total as f64;
        eprintln!("{file}: {hits} of {total} top grasps reachable");
        f
    }

    #[test]
    fn pick_place_box_and_goal_are_reachable() {
        let f = fraction_reachable("pick_place.scene.yaml", "panda/panda.urdf", |s| {
            let base = s.robot_base("panda").unwrap().isometry();
            let object = s.object("box").unwrap();
            let p = object.start.translation.vector;
            let goal = s.region("goal").unwrap();
            vec![
                (base, [p.x, p.y, p.z]),
                (base, [goal.center[0], goal.center[1], object.size[2] / 2.0]),
            ]
        });
        assert!(f >= 0.9, "{f}");
    }

    #[test]
    fn handover_ends_are_reachable_from_their_areas() {
        let f = fraction_reachable("handover.scene.yaml", "panda/mobile_panda.urdf", |s| {
            let left = s.base_area("left_area").unwrap();
            let right = s.base_area("right_area").unwrap();
            let lb = se2_to_isometry(left.center[0], left.center[1], 0.0);
            let rb = se2_to_isometry(right.center[0], right.center[1], std::f64::consts::PI);
            let object = s.object("box").unwrap();
            let p = object.start.translation.vector;
            let goal = s.region("goal").unwrap();
            vec![
                (lb, [p.x, p.y, p.z]),
                (rb, [goal.center[0], goal.center[1], object.size[2] / 2.0]),
                // a handover above the middle of the table, from either side
                (lb, [0.0, 0.0, 0.25]),
                (rb, [0.0, 0.0, 0.25]),
            ]
        });
        assert!(f >= 0.9, "{f}");
    }
}

/// The top-down picture: pixels of scene parts and of assignments where they belong.
mod draw {
    use super::problem_file;
    use super::reach::{solve_ik, top_grasp};
    use dgcs::check::problem::Problem;
    use dgcs::geometry::distribution::SceneDistribution;
    use dgcs::geometry::robot::{se2_to_isometry, Robot};
    use dgcs::geometry::scene::Scene;
    use dgcs::picture::{
        darker, draw_topdown, render_topdown, DrawError, View, BACKGROUND, OBSTACLE,
        SAMPLE_COLOURS, START_OBJECT,
    };
    use image::{Rgb, RgbImage};
    use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn pick_place(scene: u64) -> (Problem, Vec<Robot>, Scene) {
        let plan = dgcs::compile_file(&problem_file("pick_place.cg")).unwrap();
        let robots = plan
            .problem
            .robots
            .iter()
            .map(|r| Robot::from_urdf_file(&r.urdf).unwrap())
            .collect();
        let d = SceneDistribution::from_yaml_file(&plan.problem.scene).unwrap();
        (plan.problem, robots, d.generate(scene).unwrap())
    }

    fn set(x: &mut [f64], problem: &Problem, name: &str, v: &[f64]) {
        let var = &problem.variables[problem.variable(name).unwrap()];
        assert_eq!(var.dim, v.len(), "{name}");
        x[var.offset..var.offset + v.len()].copy_from_slice(v);
    }

    fn se3(p: &Isometry3<f64>) -> [f64; 7] {
        let (t, q) = (p.translation.vector, p.rotation);
        [t.x, t.y, t.z, q.w, q.i, q.j, q.k]
    }

    /// An assignment with the arm at q = 0 (TCP near the base, off the table) and t = 1.
    fn assignment(problem: &Problem) -> Vec<f64> {
        let mut x = vec![0.0; problem.dim()];
        set(&mut x, problem, "t", &se3(&Isometry3::identity()));
        x
    }

    fn at(img: &RgbImage, view: &View, x: f64, y: f64) -> Rgb<u8> {
        let (c, r) = view.pixel(x, y).expect("inside the picture");
        *img.get_pixel(c, r)
    }

    fn close(a: Rgb<u8>, b: Rgb<u8>, tol: u8) -> bool {
        a.0.iter().zip(b.0).all(|(&u, v)| u.abs_diff(v) <= tol)
    }

    fn blend(under: Rgb<u8>, over: Rgb<u8>, alpha: f64) -> Rgb<u8> {
        Rgb(std::array::from_fn(|k| {
            (under.0[k] as f64 * (1.0 - alpha) + over.0[k] as f64 * alpha).round() as u8
        }))
    }

    #[test]
    fn scene_parts_have_their_colours_and_the_file_its_size() {
        let (problem, robots, scene) = pick_place(3);
        let view = View::of(&scene);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scene.png");
        draw_topdown(&scene, &problem, &robots, &[], &path).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!(img.dimensions(), (view.width, view.height));
        // the 1 m table is 768 px wide; the view reaches down to the robot base
        assert!((view.scale - 768.0).abs() < 1e-9);
        assert!(view.y_max - view.height as f64 / view.scale < -0.45 - 0.1);
        let obstacles = scene.obstacles("obstacles");
        assert!(obstacles.len() >= 3);
        for o in obstacles {
            assert_eq!(at(&img, &view, o.center[0], o.center[1]), OBSTACLE);
        }
        let start = scene.object("box").unwrap().start.translation.vector;
        assert_eq!(at(&img, &view, start.x, start.y), START_OBJECT);
        assert_eq!(*img.get_pixel(view.width - 2, 1), BACKGROUND);
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "no temp file left"
        );
    }

    #[test]
    fn an_object_is_drawn_at_its_pose_and_not_at_its_start() {
        let (problem, robots, scene) = pick_place(3);
        let view = View::of(&scene);
        let goal = scene.region("goal").unwrap().center;
        let size = scene.object("box").unwrap().size;
        let mut x = assignment(&problem);
        let p = Isometry3::from_parts(
            Translation3::new(goal[0], goal[1], size[2] / 2.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.4),
        );
        set(&mut x, &problem, "p", &se3(&p));
        let bare = render_topdown(&scene, &problem, &robots, &[]).unwrap();
        let drawn = render_topdown(&scene, &problem, &robots, &[x]).unwrap();
        let under = at(&bare, &view, goal[0], goal[1]);
        let over = at(&drawn, &view, goal[0], goal[1]);
        assert!(
            close(over, blend(under, SAMPLE_COLOURS[0], 0.4), 1),
            "{over:?}"
        );
        // just outside the box's rotated footprint (along its diagonal) nothing changes
        let d = p * nalgebra::Point3::new(size[0] / 2.0 + 0.01, size[1] / 2.0 + 0.01, 0.0);
        assert_eq!(at(&drawn, &view, d.x, d.y), at(&bare, &view, d.x, d.y));
        let start = scene.object("box").unwrap().start.translation.vector;
        assert_eq!(at(&drawn, &view, start.x, start.y), START_OBJECT);
    }

    #[test]
    fn the_gripper_symbol_sits_at_the_tcp_with_fingers_along_its_y_axis() {
        let (problem, robots, scene) = pick_place(3);
        let view = View::of(&scene);
        let base = scene.robot_base("panda").unwrap().isometry();
        let target = top_grasp(&base, 0.1, 0.05, 0.03, 0.6);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let q1 = solve_ik(&robots[0], &target, &mut rng).expect("reachable");
        let mut x = assignment(&problem);
        set(&mut x, &problem, "q1", &q1);
        let img = render_topdown(&scene, &problem, &robots, &[x]).unwrap();
        let mut links = Vec::new();
        robots[0].forward_kinematics(&q1, &mut links);
        let tcp = base * links[robots[0].link_index("panda_hand_tcp").unwrap()];
        let t = tcp.translation.vector;
        assert_eq!(at(&img, &view, t.x, t.y), darker(SAMPLE_COLOURS[0], 0.6));
        for side in [-1.0, 1.0] {
            let pad = tcp * nalgebra::Point3::new(0.0, side * 0.045, 0.0);
            let c = at(&img, &view, pad.x, pad.y);
            assert!(close(c, SAMPLE_COLOURS[0], 30), "{side}: {c:?}");
            // across the finger axis there is no pad
            let off = tcp * nalgebra::Point3::new(side * 0.045, 0.0, 0.0);
            let c = at(&img, &view, off.x, off.y);
            assert!(!close(c, SAMPLE_COLOURS[0], 30), "{side}: {c:?}");
        }
    }

    #[test]
    fn several_solutions_overlay_in_their_own_colours() {
        let (problem, robots, scene) = pick_place(3);
        let view = View::of(&scene);
        let base = scene.robot_base("panda").unwrap().isometry();
        let object = scene.object("box").unwrap();
        let goal = scene.region("goal").unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let mut xs = Vec::new();
        let mut places = Vec::new();
        for (k, (dx, yaw)) in [(-0.035, 0.0), (0.0, 0.5), (0.035, 1.0)]
            .into_iter()
            .enumerate()
        {
            let p = Isometry3::from_parts(
                Translation3::new(
                    goal.center[0] + dx,
                    goal.center[1] + dx,
                    object.size[2] / 2.0,
                ),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
            );
            // grasp from above, fingers turned by k·0.3 relative to the box
            let spin = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3 * k as f64);
            let t = Isometry3::from_parts(Translation3::identity(), (spin * down).inverse());
            let pick = object.start * t.inverse();
            let place = p * t.inverse();
            let q1 = solve_ik(&robots[0], &(base.inverse() * pick), &mut rng).unwrap();
            let q2 = solve_ik(&robots[0], &(base.inverse() * place), &mut rng).unwrap();
            let mut x = assignment(&problem);
            for (name, v) in [
                ("p", &se3(&p)[..]),
                ("t", &se3(&t)[..]),
                ("q1", &q1),
                ("q2", &q2),
            ] {
                set(&mut x, &problem, name, v);
            }
            xs.push(x);
            places.push(p);
        }
        let path =
            std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("pick_place_solutions.png");
        draw_topdown(&scene, &problem, &robots, &xs, &path).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        // a corner of each placed box carries that sample's tint (its grippers sit at the centre)
        let tints: Vec<Rgb<u8>> = places
            .iter()
            .map(|p| {
                let c =
                    p * nalgebra::Point3::new(-object.size[0] * 0.3, -object.size[1] * 0.3, 0.0);
                at(&img, &view, c.x, c.y)
            })
            .collect();
        assert_ne!(tints[0], tints[1]);
        assert_ne!(tints[1], tints[2]);
    }

    #[test]
    fn mobile_bases_and_their_grippers_follow_the_se2_variables() {
        let plan = dgcs::compile_file(&problem_file("handover.cg")).unwrap();
        let problem = plan.problem;
        let robots: Vec<Robot> = problem
            .robots
            .iter()
            .map(|r| Robot::from_urdf_file(&r.urdf).unwrap())
            .collect();
        let d = SceneDistribution::from_yaml_file(&problem.scene).unwrap();
        let scene = d.generate(3).unwrap();
        let view = View::of(&scene);
        let mut x = vec![0.0; problem.dim()];
        for v in ["p", "h", "tl", "tr"] {
            set(&mut x, &problem, v, &se3(&Isometry3::identity()));
        }
        let (left, right) = (
            scene.base_area("left_area").unwrap(),
            scene.base_area("right_area").unwrap(),
        );
        let rl = [left.center[0], left.center[1] + 0.05, 0.2];
        let rr = [right.center[0], right.center[1], std::f64::consts::PI];
        set(&mut x, &problem, "rl", &rl);
        set(&mut x, &problem, "rr", &rr);
        let bent = [0.0, 0.6, 0.0, -1.2, 0.0, 1.8, 0.5];
        set(&mut x, &problem, "q2", &bent);
        set(&mut x, &problem, "q3", &bent);
        let path = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("handover.png");
        draw_topdown(&scene, &problem, &robots, &[x], &path).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        let bare = render_topdown(&scene, &problem, &robots, &[]).unwrap();
        let mut links = Vec::new();
        robots[0].forward_kinematics(&bent, &mut links);
        let tcp = links[robots[0].link_index("panda_hand_tcp").unwrap()];
        for b in [rl, rr] {
            let base = se2_to_isometry(b[0], b[1], b[2]);
            // the base body's centre (0.05 m behind the mount) is tinted
            let body = base * nalgebra::Point3::new(-0.05, 0.0, 0.0);
            let (c, plain) = (
                at(&img, &view, body.x, body.y),
                at(&bare, &view, body.x, body.y),
            );
            assert!(close(c, blend(plain, SAMPLE_COLOURS[0], 0.25), 1), "{c:?}");
            let t = (base * tcp).translation.vector;
            assert_eq!(at(&img, &view, t.x, t.y), darker(SAMPLE_COLOURS[0], 0.6));
        }
    }

    #[test]
    fn bad_input_and_unwritable_paths_are_errors() {
        let (problem, robots, scene) = pick_place(3);
        let dir = tempfile::tempdir().unwrap();
        let short = vec![0.0; problem.dim() - 1];
        let out = dir.path().join("x.png");
        let e = draw_topdown(&scene, &problem, &robots, &[short], &out).unwrap_err();
        assert!(matches!(e, DrawError::Assignment { index: 0, .. }), "{e}");
        let e = draw_topdown(&scene, &problem, &[], &[], &out).unwrap_err();
        assert!(
            matches!(
                e,
                DrawError::Robots {
                    expected: 1,
                    got: 0
                }
            ),
            "{e}"
        );
        // non-finite values are skipped, not drawn and not an error
        let x = vec![f64::NAN; problem.dim()];
        let bare = render_topdown(&scene, &problem, &robots, &[]).unwrap();
        assert_eq!(
            render_topdown(&scene, &problem, &robots, &[x]).unwrap(),
            bare
        );
        for bad in [
            dir.path().join("missing").join("x.png"),
            dir.path().to_path_buf(),
        ] {
            let e = draw_topdown(&scene, &problem, &robots, &[], &bad).unwrap_err();
            assert!(matches!(e, DrawError::Write { .. }), "{e}");
            assert!(e.to_string().contains(&*bad.to_string_lossy()), "{e}");
        }
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            0,
            "no temp file left"
        );
    }
}
