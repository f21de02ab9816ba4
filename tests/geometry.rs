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
