//! Hand-built problems and scenes for the data unit tests.

use nalgebra::Isometry3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::check::problem::*;
use crate::geometry::robot::Robot;
use crate::geometry::scene::*;
use crate::syntax::Span;

use super::dataset::*;
use super::seeders::*;

pub fn empty_scene(number: u64) -> Scene {
    Scene {
        number,
        table: Table {
            size: [1.0, 0.5],
            thickness: 0.05,
        },
        objects: vec![SceneObject {
            name: "box".into(),
            size: [0.04, 0.05, 0.06],
            start: Isometry3::translation(0.1, 0.0, 0.03),
        }],
        regions: vec![Rect {
            name: "goal".into(),
            center: [0.3, 0.1],
            size: [0.1, 0.08],
        }],
        obstacles: Vec::new(),
        base_areas: Vec::new(),
        robot_bases: Vec::new(),
    }
}

fn panda_urdf() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("problems/panda/panda.urdf")
}

/// The Panda model shipped with the crate.
fn arm() -> Robot {
    Robot::from_urdf_file(&panda_urdf()).expect("panda.urdf loads")
}

/// The Rand seeder of `problem`, its features read from the shipped files.
fn rand_for(problem: &Problem) -> RandSeeder {
    RandSeeder::new(&crate::features::Features::load(problem).expect("features load"))
}

fn var(name: &str, ty: VarType, dim: usize, offset: usize) -> Variable {
    Variable {
        name: name.into(),
        ty,
        dim,
        offset,
        span: Span::default(),
    }
}

/// p (SE3, placed on `goal`), t (SE3, grasp of `box`), q (joints of the arm, picking the
/// box at its start).
pub fn small_problem(name: &str) -> Problem {
    let entity = |name: &str, kind| Entity {
        name: name.into(),
        kind,
        span: Span::default(),
    };
    Problem {
        name: name.into(),
        source: "small.cg".into(),
        scene: "small.scene.yaml".into(),
        robots: vec![RobotDecl {
            name: "panda".into(),
            urdf: panda_urdf(),
            mobile: false,
            dof: 7,
            frames: vec![("gripper".into(), "panda_hand_tcp".into())],
            span: Span::default(),
        }],
        entities: vec![
            entity("table", EntityKind::Table),
            entity("box", EntityKind::Object),
            entity("goal", EntityKind::Region),
        ],
        variables: vec![
            var("p", VarType::Se3, 7, 0),
            var("t", VarType::Se3, 7, 7),
            var("q", VarType::Joints { robot: 0 }, 7, 14),
        ],
        constraints: vec![
            Constraint {
                name: "placed".into(),
                kind: ConstraintKind::Place {
                    pose: 0,
                    object: 1,
                    support: Support::Region { region: 2 },
                    face: Face::BOTTOM,
                    margin: 0.0,
                },
                variables: vec![0],
                span: Span::default(),
            },
            Constraint {
                name: "grasped".into(),
                kind: ConstraintKind::Grasp { rel: 1, object: 1 },
                variables: vec![1],
                span: Span::default(),
            },
            Constraint {
                name: "picked".into(),
                kind: ConstraintKind::Pose {
                    lhs: PoseExpr::Compose {
                        a: Box::new(PoseExpr::Frame {
                            robot: 0,
                            link: "panda_hand_tcp".into(),
                            q: 2,
                            base: None,
                        }),
                        b: Box::new(PoseExpr::Var { var: 1 }),
                    },
                    rhs: PoseExpr::Start { object: 1 },
                },
                variables: vec![2, 1],
                span: Span::default(),
            },
        ],
        samplers: Vec::new(),
    }
}

#[test]
fn rand_draws_every_variable_from_its_reference_set() {
    let problem = small_problem("small");
    let scene = empty_scene(4);
    let limits = arm().limits;
    let seeder = rand_for(&problem);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut x = vec![0.0; problem.dim()];
    for _ in 0..200 {
        seeder.draw(&scene, &mut rng, &mut x);
        // p: upright in the goal rectangle, at half the box height
        assert!(
            (0.25..=0.35).contains(&x[0]) && (0.06..=0.14).contains(&x[1]),
            "{x:?}"
        );
        assert_eq!(x[2], 0.03);
        assert!(x[4] == 0.0 && x[5] == 0.0);
        // t: within the box's half sizes of the TCP, unit quaternion, and one of the
        // rotations that put the box's axes on the tool frame's axes
        assert!(x[7].abs() <= 0.02 && x[8].abs() <= 0.025 && x[9].abs() <= 0.03);
        let n: f64 = x[10..14].iter().map(|v| v * v).sum();
        assert!((n - 1.0).abs() < 1e-12);
        let t = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
            x[10], x[11], x[12], x[13],
        ));
        let m = t.to_rotation_matrix();
        assert!(
            m.matrix()
                .iter()
                .all(|v| v.abs() < 1e-9 || (v.abs() - 1.0).abs() < 1e-9),
            "{m:?}"
        );
        // q: within the joint limits
        for (v, (lo, hi)) in x[14..].iter().zip(&limits) {
            assert!((lo..=hi).contains(&v), "{v} not in [{lo}, {hi}]");
        }
    }
}

#[test]
fn seed_variables_touches_only_the_listed_variables() {
    let problem = small_problem("small");
    let seeder = rand_for(&problem);
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut x = vec![7.0; problem.dim()];
    seeder.seed_variables(&[2], &empty_scene(0), &mut rng, &mut x);
    assert!(x[..14].iter().all(|&v| v == 7.0));
    assert!(x[14..].iter().all(|&v| v != 7.0));
}

fn record(number: u64, dim: usize) -> Record {
    Record {
        number,
        scene: empty_scene(number),
        solutions: vec![vec![number as f64; dim]],
        attempts: 3,
    }
}

#[test]
fn a_torn_last_line_is_ignored_and_cut_off_on_resume() {
    let dir = tempfile::tempdir().unwrap();
    let problem = small_problem("small");
    let meta = Meta::new(&problem, "abc", false);
    let mut w = DatasetWriter::open(dir.path(), &meta).unwrap();
    w.append(&record(5, 21)).unwrap();
    w.append(&record(2, 21)).unwrap();
    w.append(&record(5, 21)).unwrap(); // a duplicate is never written
    drop(w);
    // a killed writer: half a line at the end
    let path = dir.path().join(SCENES_FILE);
    let full = std::fs::read(&path).unwrap();
    let mut torn = full.clone();
    torn.extend_from_slice(&serde_json::to_vec(&record(9, 21)).unwrap()[..40]);
    std::fs::write(&path, &torn).unwrap();

    let d = Dataset::load_for_hash(dir.path(), "small", "abc").unwrap();
    let numbers: Vec<u64> = d.scenes.iter().map(|s| s.number).collect();
    assert_eq!(numbers, [2, 5]);
    assert_eq!(d.solutions.len(), 2);
    assert_eq!(d.solutions[1].scene, 1);
    assert_eq!(d.solutions[1].x[0], 5.0);

    let mut w = DatasetWriter::open(dir.path(), &meta).unwrap();
    assert!(w.has(5) && w.has(2) && !w.has(9));
    assert_eq!(
        std::fs::read(&path).unwrap(),
        full,
        "the torn line is cut off"
    );
    w.append(&record(9, 21)).unwrap();
    let d = Dataset::load_for_hash(dir.path(), "small", "abc").unwrap();
    assert_eq!(d.scenes.len(), 3);
}

#[test]
fn a_dataset_for_another_plan_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let meta = Meta::new(&small_problem("small"), "abc", false);
    DatasetWriter::open(dir.path(), &meta).unwrap();
    let err = Dataset::load_for_hash(dir.path(), "other", "def").unwrap_err();
    assert!(matches!(err, DataError::WrongPlan { .. }), "{err}");
    let text = err.to_string();
    assert!(
        text.contains("'small'") && text.contains("'other'"),
        "{text}"
    );
    let other = Meta::new(&small_problem("other"), "def", false);
    assert!(matches!(
        DatasetWriter::open(dir.path(), &other),
        Err(DataError::WrongPlan { .. })
    ));
    let reference = Meta::new(&small_problem("small"), "abc", true);
    assert!(matches!(
        DatasetWriter::open(dir.path(), &reference),
        Err(DataError::WrongKind { .. })
    ));
}

#[test]
fn a_malformed_line_names_the_file_and_line() {
    let dir = tempfile::tempdir().unwrap();
    let meta = Meta::new(&small_problem("small"), "abc", false);
    let mut w = DatasetWriter::open(dir.path(), &meta).unwrap();
    w.append(&record(1, 21)).unwrap();
    drop(w);
    let path = dir.path().join(SCENES_FILE);
    let mut text = std::fs::read_to_string(&path).unwrap();
    text.push_str("{\"number\": oops}\n");
    std::fs::write(&path, text).unwrap();
    let err = Dataset::load_for_hash(dir.path(), "small", "abc").unwrap_err();
    assert!(err.to_string().contains("scenes.jsonl:2"), "{err}");
}
