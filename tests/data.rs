//! Dataset generation on the built-in pick-and-place problem: solutions pass the exact
//! verdict, an interrupted run resumes without duplicates, another problem's dataset is
//! refused, and the projection lands near known solutions and names unreachable goals.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use dgcs::data::{
    generate, load_robots, solve, DataError, Dataset, GenerateOptions, Progress, Record,
    SceneSolver, Seeder,
};
use dgcs::features::{verdict, Features, Tolerances};
use dgcs::geometry::distribution::SceneDistribution;
use dgcs::graph::Plan;
use dgcs::project::{FeatureResiduals, Manifold, Options, Outcome, Projector};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn problem(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("problems/{name}.cg"))
}

fn load(name: &str) -> (Plan, Features, SceneDistribution) {
    let plan = dgcs::compile_file(&problem(name)).expect("compiles");
    let features = Features::load(&plan.problem).expect("features");
    let dist = SceneDistribution::from_yaml_file(&plan.problem.scene).expect("scenes");
    (plan, features, dist)
}

/// Counts finished scenes; asks the generation to stop after `stop_after` of them.
struct StopAfter<'a> {
    done: AtomicUsize,
    stop_after: usize,
    stop: &'a AtomicBool,
}

impl Progress for StopAfter<'_> {
    fn start(&self, _total: u64, _done: u64) {}
    fn scene_done(&self, _record: &Record) {
        if self.done.fetch_add(1, Ordering::SeqCst) + 1 >= self.stop_after {
            self.stop.store(true, Ordering::SeqCst);
        }
    }
}

#[test]
fn interrupted_generation_resumes_to_a_complete_verified_dataset() {
    let (plan, features, dist) = load("pick_place");
    let dir = tempfile::tempdir().unwrap();
    let opts = GenerateOptions::new(1, false);
    let stop = AtomicBool::new(false);
    let progress = StopAfter {
        done: AtomicUsize::new(0),
        stop_after: 1,
        stop: &stop,
    };
    let first = generate(&plan, &dist, dir.path(), 10..14, &opts, &progress, &stop).unwrap();
    assert!(first.interrupted, "{first:?}");
    assert!(first.generated >= 1 && first.generated < 4, "{first:?}");
    // a kill in the middle of a write leaves a torn line behind
    let lines = dir.path().join("scenes.jsonl");
    let mut bytes = std::fs::read(&lines).unwrap();
    bytes.extend_from_slice(b"{\"number\":13,\"scene\":{\"num");
    std::fs::write(&lines, bytes).unwrap();
    let torn = Dataset::load(dir.path(), &plan).unwrap();
    assert_eq!(torn.scenes.len(), first.generated);

    let stop = AtomicBool::new(false);
    let progress = StopAfter {
        done: AtomicUsize::new(0),
        stop_after: usize::MAX,
        stop: &stop,
    };
    let second = generate(&plan, &dist, dir.path(), 10..14, &opts, &progress, &stop).unwrap();
    assert!(!second.interrupted);
    assert_eq!(second.resumed, first.generated);
    assert_eq!(second.resumed + second.generated, 4);

    let data = Dataset::load(dir.path(), &plan).unwrap();
    let numbers: Vec<u64> = data.scenes.iter().map(|s| s.number).collect();
    assert_eq!(numbers, [10, 11, 12, 13], "every scene once, none twice");
    assert!(!data.solutions.is_empty());
    for s in &data.solutions {
        let scene = &data.scenes[s.scene];
        assert_eq!(*scene, dist.generate(scene.number).unwrap());
        let v = verdict(&features, &s.x, scene, Tolerances::default());
        assert!(
            v.feasible,
            "scene {}: {:?}",
            scene.number,
            v.violated().collect::<Vec<_>>()
        );
    }
}

#[test]
fn a_dataset_made_for_another_problem_is_refused() {
    let (plan, _, dist) = load("pick_place");
    let dir = tempfile::tempdir().unwrap();
    let stop = AtomicBool::new(false);
    let progress = StopAfter {
        done: AtomicUsize::new(0),
        stop_after: usize::MAX,
        stop: &stop,
    };
    let opts = GenerateOptions::new(1, false);
    generate(&plan, &dist, dir.path(), 0..1, &opts, &progress, &stop).unwrap();
    let other = dgcs::compile_file(&problem("handover")).unwrap();
    match Dataset::load(dir.path(), &other) {
        Err(e @ DataError::WrongPlan { .. }) => {
            let text = e.to_string();
            assert!(
                text.contains("pick_place") && text.contains("handover"),
                "{text}"
            );
        }
        other => panic!("{other:?}"),
    }
    // and generating into it for the other problem is refused too
    let (hplan, _, hdist) = load("handover");
    let err = generate(&hplan, &hdist, dir.path(), 0..1, &opts, &progress, &stop).unwrap_err();
    assert!(err.to_string().contains("not for 'handover'"), "{err}");
}

/// Euclidean distance with q and −q counted as the same rotation.
fn distance(problem: &dgcs::check::problem::Problem, a: &[f64], b: &[f64]) -> f64 {
    let sq = |a: &[f64], b: &[f64], s: f64| -> f64 {
        a.iter().zip(b).map(|(x, y)| (x - s * y).powi(2)).sum()
    };
    let mut total = 0.0;
    for v in &problem.variables {
        let (a, b) = (
            &a[v.offset..v.offset + v.dim],
            &b[v.offset..v.offset + v.dim],
        );
        total += match v.ty {
            dgcs::check::problem::VarType::Se3 => {
                sq(&a[..3], &b[..3], 1.0)
                    + sq(&a[3..], &b[3..], 1.0).min(sq(&a[3..], &b[3..], -1.0))
            }
            _ => sq(a, b, 1.0),
        };
    }
    total.sqrt()
}

#[test]
fn a_seed_near_a_known_solution_projects_onto_it() {
    let (plan, features, dist) = load("pick_place");
    let robots = load_robots(&plan.problem).unwrap();
    let mut solver = SceneSolver::new(&plan, &features, &robots, Options::default());
    let scene = dist.generate(1_000_003).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let known = (0..30)
        .find_map(|_| {
            solver
                .sequential(&scene, &mut rng, 3, Tolerances::default())
                .0
        })
        .expect("the sequential sampler solves the scene");
    let all = features.all();
    let mut r = FeatureResiduals::new(&features, &all, &scene);
    let mut p =
        Projector::for_residuals(Options::default(), Manifold::of_problem(&plan.problem), &r);
    for _ in 0..3 {
        let seed: Vec<f64> = known
            .iter()
            .map(|v| v + rng.random_range(-0.01..0.01))
            .collect();
        let out = p.project(&mut r, &seed);
        let Outcome::Feasible { x, .. } = &out else {
            panic!("{out:?}");
        };
        assert!(verdict(&features, x, &scene, Tolerances::default()).feasible);
        let dist = distance(&plan.problem, x, &known);
        assert!(dist < 0.1, "landed {dist} from the known solution");
    }
}

#[test]
fn an_object_out_of_reach_reports_the_pick_constraint() {
    let (plan, features, dist) = load("pick_place");
    let mut scene = dist.generate(1_000_000).unwrap();
    // the box starts 3 m from the table centre, far beyond the arm
    scene.objects[0].start.translation.vector.x = 3.0;
    let mut seeder: Box<dyn Seeder> = Box::new(dgcs::data::RandSeeder::new(&features));
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let report = solve(
        &features,
        &scene,
        seeder.as_mut(),
        3,
        &mut rng,
        Options::default(),
        Tolerances::default(),
    )
    .unwrap();
    assert_eq!(report.feasible(), 0);
    for t in &report.trials {
        assert_eq!(t.violations[0].constraint, "pick", "{:?}", t.violations);
        assert!(t.violations[0].amount > 0.5, "{:?}", t.violations);
    }
    let json = report.to_json(&plan.problem);
    assert_eq!(json["trials"], 3);
    assert_eq!(json["feasible"], 0);
    assert!(json["first_feasible_trial"].is_null());
    assert!(json["projection_ms"]["median"].as_f64().unwrap() > 0.0);
    assert!(json["seed_error"].as_f64().unwrap() > 1.0);
}

/// A problem class none of the code was written for (one mobile arm picking and placing,
/// `problems/mobile_pick_place.cg`) is only a new file: it compiles, and the data generator
/// solves most of its scenes with solutions that pass the exact verdict.
#[test]
fn a_new_problem_class_gets_verified_solutions() {
    let solved = verified_solutions("mobile_pick_place");
    assert!(solved >= 8, "{solved} of 10");
}

/// A handover between two fixed-base arms (`problems/gallery/fixed_handover.cg`, the
/// handover without the mobile bases): Rand's references come from the arms' reach and
/// the hands' geometry, and the sequential sampler solves most scenes.
#[test]
fn a_fixed_base_handover_gets_verified_solutions() {
    let solved = verified_solutions("gallery/fixed_handover");
    assert!(solved >= 8, "{solved} of 10");
}

/// Scenes 0..10 of `problems/{name}.cg` through the sequential sampler: how many got a
/// solution, each checked to pass the exact verdict.
fn verified_solutions(name: &str) -> usize {
    verified_dataset(name).1.solutions.len()
}

/// The dataset of [`verified_solutions`], with its plan.
fn verified_dataset(name: &str) -> (Plan, Dataset) {
    let (plan, features, dist) = load(name);
    let dir = tempfile::tempdir().unwrap();
    let opts = GenerateOptions::new(1, false);
    let stop = AtomicBool::new(false);
    let progress = StopAfter {
        done: AtomicUsize::new(0),
        stop_after: usize::MAX,
        stop: &stop,
    };
    generate(&plan, &dist, dir.path(), 0..10, &opts, &progress, &stop).unwrap();
    let data = Dataset::load(dir.path(), &plan).unwrap();
    for s in &data.solutions {
        let scene = &data.scenes[s.scene];
        let v = verdict(&features, &s.x, scene, Tolerances::default());
        assert!(v.feasible, "{name}: {:?}", v.violated().collect::<Vec<_>>());
    }
    (plan, data)
}

/// The tower (`problems/gallery/tower.cg`): box_b is moved into the goal at pb, and box_a
/// rests on box_b's top at pb (`on = box_b at pb`), not where box_b started.
#[test]
fn the_tower_puts_box_a_on_box_b_where_it_was_moved() {
    let (plan, data) = verified_dataset("gallery/tower");
    assert!(data.solutions.len() >= 7, "{} of 10", data.solutions.len());
    let offset = |name: &str| {
        let v = plan.problem.variables.iter().find(|v| v.name == name);
        v.unwrap().offset
    };
    let pose = |x: &[f64], o: usize| {
        let q = nalgebra::Quaternion::new(x[o + 3], x[o + 4], x[o + 5], x[o + 6]);
        nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(x[o], x[o + 1], x[o + 2]),
            nalgebra::UnitQuaternion::from_quaternion(q),
        )
    };
    for s in &data.solutions {
        let scene = &data.scenes[s.scene];
        let (a, b) = (
            scene.object("box_a").unwrap(),
            scene.object("box_b").unwrap(),
        );
        let (pa, pb) = (pose(&s.x, offset("pa")), pose(&s.x, offset("pb")));
        let moved = (pb.translation.vector - b.start.translation.vector).norm();
        assert!(moved > 0.05, "box_b moved only {moved} m");
        // box_a's centre in box_b's frame at pb: on its top, inside its footprint
        let centre = nalgebra::Point3::from(pa.translation.vector);
        let local = pb.inverse_transform_point(&centre).coords;
        assert!(
            (local.z - (a.size[2] + b.size[2]) / 2.0).abs() < 2e-3,
            "{local:?}"
        );
        assert!(local.x.abs() < b.size[0] / 2.0 && local.y.abs() < b.size[1] / 2.0);
    }
}

/// More problem classes that are only `.cg` files: a fixed arm handing over to a mobile
/// one, one arm moving two boxes in sequence (the placed box_a an obstacle for box_b's
/// pick and place), a box put on another (`place … on = base`), a tall box laid down on
/// its side (`face = +x`), a box put on another that was just moved (`on = base at p`) and
/// a box held over a region to be dropped (`above`), a bar carried by two arms at once
/// (two grasps of one object at the same poses), a handover between two different arms
/// (a UR5e to a Panda: each hand's geometry from its own URDF) and a regrasp (one hand
/// holding one object twice, at different times, through a station pose both grasps hold)
/// a relay (three arms, two handovers in the air), a swap (two cubes exchange places
/// through a buffer: placements at another object's start pose), a hand back (a box
/// handed to a second arm and taken back with a new grasp), two arms side by side (each
/// moving its own box at the same time, coupled only by collision), a fetch (one mobile
/// arm at two base poses, picking at one end of a long table and placing at the other) and
/// a turn (put down a quarter turn from the start: an orientation tied to the start pose).
/// Each gets verified solutions on most of 10 scenes (400 scenes: 370, 363, 373, 348, 345,
/// 383, 393, 391, 359, 380, 388, 385, 384, 389 and 383 solved, docs/data.md and
/// docs/gallery.md).
#[test]
fn gallery_problems_get_verified_solutions() {
    for name in [
        "gallery/mixed_handover",
        "gallery/two_boxes",
        "gallery/stack",
        "gallery/lay_down",
        "gallery/tower",
        "gallery/drop",
        "gallery/carry",
        "gallery/ur5e_to_panda",
        "gallery/regrasp",
        "gallery/relay",
        "gallery/swap",
        "gallery/hand_back",
        "gallery/side_by_side",
        "gallery/fetch",
        "gallery/turn",
    ] {
        let solved = verified_solutions(name);
        assert!(solved >= 7, "{name}: {solved} of 10");
    }
}

/// A second robot (problems/ur5e_pick_place.cg: a UR5e, 6 joints, with its own gripper and
/// generated spheres) through the sequential sampler: solutions on most of 10 scenes, each
/// passing the exact verdict (400 scenes: 395 solved, docs/gallery.md).
#[test]
fn a_second_robot_gets_verified_solutions() {
    let solved = verified_solutions("ur5e_pick_place");
    assert!(solved >= 8, "{solved} of 10");
}

/// A problem that contradicts itself where the compiler cannot see it: `place` rests the box
/// on the table and `lifted` asks for it 30 cm up. No scene is solved, and the summary says
/// where: every attempt stops at the stage that samples `p`, with `lifted` violated. (The
/// trap of issue 12, a `collision_free` keeping the placed box off the table, is now a
/// compile error: tests/compile.rs.)
#[test]
fn an_infeasible_problem_reports_which_constraints_stopped_the_attempts() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("problems");
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("trap.cg");
    let text = format!(
        r#"problem trap
scene "{scene}"
robot panda "{urdf}" {{ frame gripper = "panda_hand_tcp" }}
table table
object box
region goal
obstacles obstacles
var p, t: SE3
var q: joints(panda)
constraint place_box: place(box at p, goal)
constraint lifted: p.z >= 30 cm
constraint grasp_box: grasp(box, t)
constraint pick: panda.gripper(q) * t == box.start
constraint limits: joint_limits(q)
sample p
sample t given (p)
sample q given (t)
"#,
        scene = root.join("pick_place.scene.yaml").display(),
        urdf = root.join("panda/panda.urdf").display(),
    );
    std::fs::write(&file, text).unwrap();
    let plan = dgcs::compile_file(&file).expect("compiles");
    let dist = SceneDistribution::from_yaml_file(&plan.problem.scene).expect("scenes");
    let mut opts = GenerateOptions::new(1, false);
    opts.max_attempts = 4;
    let stop = AtomicBool::new(false);
    let progress = StopAfter {
        done: AtomicUsize::new(0),
        stop_after: usize::MAX,
        stop: &stop,
    };
    let out = dir.path().join("data");
    let summary = generate(&plan, &dist, &out, 0..3, &opts, &progress, &stop).unwrap();
    assert_eq!((summary.solutions, summary.unsolved), (0, 3), "{summary:?}");
    let stages = &summary.failures.0;
    assert_eq!(stages.len(), 1, "{stages:?}");
    assert_eq!(stages[0].stage, "p");
    assert_eq!(stages[0].attempts, 12);
    assert_eq!(
        stages[0].constraints[0],
        ("lifted".to_string(), 12),
        "{stages:?}"
    );
    let table = summary.failures.table();
    assert!(table.contains("lifted 12"), "{table}");
    let json = serde_json::to_value(&summary).unwrap();
    assert_eq!(json["failures"][0]["stage"], "p");
    assert_eq!(json["failures"][0]["attempts"], 12);
}

/// The sequential sampler's stage labels of `solver` for the stage indices `stages`.
fn labels(solver: &SceneSolver, stages: &[usize]) -> Vec<String> {
    let all = solver.stage_labels();
    stages.iter().map(|&s| all[s].to_string()).collect()
}

/// In the handover, a failed arm stage blames the factors its violated constraints read,
/// nearest first: the pick (`q1`) its base and then its grasp; the right arm at the
/// handover (`q3`) its base, the pose in the air and its grasp, and through the two arms'
/// collision check the left arm and base as well.
#[test]
fn a_failed_arm_stage_of_the_handover_blames_its_base_pose_and_grasp_factors() {
    let (plan, features, _) = load("handover");
    let robots = load_robots(&plan.problem).unwrap();
    let solver = SceneSolver::new(&plan, &features, &robots, Options::default());
    assert_eq!(
        solver.stage_labels(),
        ["p", "tl", "tr", "h", "rl", "rr", "q1", "q2", "q3", "q4"]
    );
    let stage = |name: &str| {
        solver
            .stage_labels()
            .iter()
            .position(|l| *l == name)
            .unwrap()
    };
    let blamed = |at: &str, violated: &[&str]| {
        labels(
            &solver,
            &solver
                .culprits()
                .before(stage(at), violated.iter().copied()),
        )
    };
    assert_eq!(blamed("q1", &["pick"]), ["rl", "tl"]);
    assert_eq!(blamed("q1", &["pick_free", "limits_q1"]), ["rl"]);
    assert_eq!(blamed("q3", &["handover_right"]), ["rr", "h", "tr"]);
    assert_eq!(
        blamed("q3", &["handover_right", "handover_free"]),
        ["q2", "rr", "rl", "h", "tr"]
    );
    assert_eq!(blamed("q4", &["put_down"]), ["rr", "tr", "p"]);
    // a constraint on the failing stage's own variables blames no earlier one
    assert!(blamed("q3", &["limits_q3"]).is_empty());
    assert!(blamed("p", &["place_box"]).is_empty());
    assert_eq!(
        labels(&solver, solver.culprits().stages_read("handover_free")),
        ["rl", "rr", "q2", "q3"]
    );
}

/// In the tower, `stack_a` (box_a on box_b at pb) reads pb: a pa stage that leaves it
/// violated backs up to pb's stage, and so does the arm placing box_a around box_b at pb.
#[test]
fn a_failed_stage_on_a_moved_support_blames_the_support_pose() {
    let (plan, features, _) = load("gallery/tower");
    let robots = load_robots(&plan.problem).unwrap();
    let solver = SceneSolver::new(&plan, &features, &robots, Options::default());
    let stage = |name: &str| {
        let labels = solver.stage_labels();
        labels.iter().position(|l| *l == name).unwrap()
    };
    let culprits = solver.culprits();
    assert_eq!(
        labels(&solver, culprits.stages_read("stack_a")),
        ["pb", "pa"]
    );
    let blamed = |at: &str, violated: &[&str]| {
        labels(
            &solver,
            &culprits.before(stage(at), violated.iter().copied()),
        )
    };
    assert_eq!(blamed("pa", &["stack_a"]), ["pb"]);
    assert_eq!(
        blamed("q4", &["around_b_q4", "put_down_a"]),
        ["ta", "pa", "pb"]
    );
}

/// With the box 3 m away, every pick (`q1`) fails and blames two earlier stages (`rl`,
/// `tl`): an attempt backs up to each once at most, and never more often than the bound.
#[test]
fn back_ups_per_attempt_are_bounded() {
    let (plan, features, dist) = load("handover");
    let robots = load_robots(&plan.problem).unwrap();
    let mut solver = SceneSolver::new(&plan, &features, &robots, Options::default());
    let mut scene = dist.generate(1_000_000).unwrap();
    scene.objects[0].start.translation.vector.x = 3.0;
    let attempts = 2;
    for (bound, per_attempt) in [(0, 0), (1, 1), (6, 2)] {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..attempts {
            let (found, _) =
                solver.sequential_with_backups(&scene, &mut rng, 1, bound, Tolerances::default());
            assert!(found.is_none());
        }
        let failures = solver.take_failures();
        assert_eq!(failures.backups(), attempts * per_attempt, "{failures:?}");
        let q1 = failures.0.iter().find(|s| s.stage == "q1").unwrap();
        assert_eq!(q1.attempts, attempts, "{failures:?}");
        assert_eq!(q1.backups, attempts * per_attempt, "{failures:?}");
    }
}

/// Every line of a dataset directory's `scenes.jsonl`, sorted (the completion order
/// depends on the threads, the lines do not).
fn sorted_lines(dir: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(dir.join("scenes.jsonl")).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    lines.sort();
    lines
}

/// With back-ups, a fixed scene range gives the same dataset in two runs, and a run
/// interrupted after one scene and resumed gives that dataset too. Scenes 26-31: one of
/// them (31) needs back-ups; the Rand references solve the first 20 at once.
#[test]
fn generation_with_back_ups_is_deterministic_and_resumes() {
    let (plan, features, dist) = load("handover");
    let opts = GenerateOptions::new(1, false);
    assert!(opts.stage_backups > 0);
    let run = |dir: &Path, stop_after: usize| {
        let stop = AtomicBool::new(false);
        let progress = StopAfter {
            done: AtomicUsize::new(0),
            stop_after,
            stop: &stop,
        };
        generate(&plan, &dist, dir, 26..32, &opts, &progress, &stop).unwrap()
    };
    let (a, b, c) = (
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
        tempfile::tempdir().unwrap(),
    );
    let first = run(a.path(), usize::MAX);
    assert!(first.backups > 0, "no back-up taken: {first:?}");
    assert_eq!(first.backups, first.failures.backups());
    assert!(first.attempts >= first.generated, "{first:?}");
    run(b.path(), usize::MAX);
    assert_eq!(sorted_lines(a.path()), sorted_lines(b.path()));

    let cut = run(c.path(), 1);
    assert!(cut.interrupted && cut.generated < 6, "{cut:?}");
    let resumed = run(c.path(), usize::MAX);
    assert_eq!(resumed.resumed, cut.generated);
    assert_eq!(sorted_lines(a.path()), sorted_lines(c.path()));
    let data = Dataset::load(c.path(), &plan).unwrap();
    assert!(!data.solutions.is_empty());
    for s in &data.solutions {
        let scene = &data.scenes[s.scene];
        assert!(verdict(&features, &s.x, scene, Tolerances::default()).feasible);
    }
}
