//! The features through the compiled problems and the `dgcs` binary.

use std::path::Path;
use std::process::Command;

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

use dgcs::features::{verdict, Features, Tolerances};
use dgcs::geometry::distribution::SceneDistribution;
use dgcs::geometry::scene::{Rect, Scene, SceneObject};
use nalgebra::{Isometry3, Vector3};
use rand::SeedableRng;

fn dgcs() -> Command {
    Command::new(env!("CARGO_BIN_EXE_dgcs"))
}

fn problem(name: &str) -> String {
    format!("{}/problems/{name}.cg", env!("CARGO_MANIFEST_DIR"))
}

/// The JSON a command printed, after checking that it succeeded.
fn json_of_success(out: &std::process::Output) -> serde_json::Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

#[test]
fn every_shipped_problem_has_features_for_every_constraint() {
    for name in [
        "pick_place",
        "handover",
        "assembly",
        "mobile_pick_place",
        "gallery/fixed_handover",
        "gallery/mixed_handover",
        "gallery/two_boxes",
        "gallery/stack",
        "gallery/lay_down",
        "gallery/present",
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
        "ur5e_pick_place",
    ] {
        let plan = dgcs::compile_file(Path::new(&problem(name))).unwrap();
        let f = Features::load(&plan.problem).unwrap();
        let dist = SceneDistribution::from_yaml_file(&plan.problem.scene).unwrap();
        let scene = dist.generate(1_000_000).unwrap();
        f.check_scene(&scene).unwrap();
        let all = f.all();
        assert_eq!(all.len(), plan.problem.constraints.len());
        assert!(all.iter().all(|&c| !f.rows(c).is_empty()), "{name}");
        // the zero assignment (degenerate quaternions included) gives rows, not a panic,
        // and the verdict refuses it
        let x = vec![0.0; plan.problem.dim()];
        let v = verdict(&f, &x, &scene, Tolerances::default());
        assert!(!v.feasible, "{name}");
        assert_eq!(v.constraints.len(), all.len());
    }
}

#[test]
fn check_features_reports_small_errors_as_json() {
    let out = dgcs()
        .args([
            "check-features",
            &problem("pick_place"),
            "--scenes",
            "2",
            "--samples",
            "2",
            "--json",
        ])
        .output()
        .unwrap();
    let doc = json_of_success(&out);
    let jac = doc["max_jacobian_rel_err"].as_f64().unwrap();
    let backend = doc["max_backend_abs_err"].as_f64().unwrap();
    assert!(jac < 1e-6, "jacobian error {jac}");
    assert!(backend < 1e-9, "backend error {backend}");
    let constraints = doc["constraints"].as_array().unwrap();
    assert_eq!(constraints.len(), 9);
    assert!(constraints
        .iter()
        .any(|c| c["name"] == "pick_free" && c["kind"] == "collision_free"));
}

/// `dgcs solve --json` reports every trial; `dgcs features --project` takes a solution
/// moved off the manifold back onto it.
#[test]
fn a_moved_solution_projects_back_and_solve_reports_each_trial() {
    let out = dgcs()
        .args([
            "solve",
            &problem("pick_place"),
            "--scene",
            "2",
            "--trials",
            "10",
            "--json",
        ])
        .output()
        .unwrap();
    let doc = json_of_success(&out);
    let trials = doc["per_trial"].as_array().unwrap();
    assert_eq!(trials.len(), 10);
    let feasible = trials.iter().filter(|t| t["feasible"] == true).count();
    assert_eq!(feasible as u64, doc["feasible"].as_u64().unwrap());
    assert!(feasible > 0, "{doc}");
    for t in trials {
        let named = !t["violations"].as_array().unwrap().is_empty();
        assert_eq!(named, t["feasible"] == false, "{t}");
    }
    let mut x = doc["solutions"][0].clone();
    for v in x["q1"].as_array_mut().unwrap() {
        *v = serde_json::json!(v.as_f64().unwrap() + 0.02);
    }
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("moved.json");
    std::fs::write(&file, x.to_string()).unwrap();
    let cg = problem("pick_place");
    let features = |more: &[&str]| {
        let mut args = vec!["features", cg.as_str(), "--scene", "2", "--json"];
        args.extend_from_slice(more);
        json_of_success(&dgcs().args(args).arg("--x").arg(&file).output().unwrap())
    };
    let moved = features(&[]);
    assert_eq!(moved["feasible"], false);
    assert!(moved.get("projected").is_none());
    let back = features(&["--project"]);
    assert_eq!(back["feasible"], true, "{back}");
    assert_eq!(back["projected"]["converged"], true);
    let q1 = back["projected"]["x"]["q1"].as_array().unwrap();
    assert_eq!(q1.len(), 7);
    assert!(back["projected"]["iterations"].as_u64().unwrap() > 0);
    let checked = dgcs()
        .args([
            "solve",
            &problem("pick_place"),
            "--scene",
            "2",
            "--grasp-check",
        ])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&checked.stdout);
    assert!(checked.status.success(), "{text}");
    assert!(text.contains("drawn seeds rejected"), "{text}");
}

#[test]
fn features_prints_each_constraint_and_rejects_bad_assignments() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("x.json");
    let home = [0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.8];
    let x = serde_json::json!({
        "p": [-0.2, 0.1, 0.03, 1, 0, 0, 0], "t": [0, 0, 0, 0, 1, 0, 0], "q1": home, "q2": home,
    });
    std::fs::write(&good, x.to_string()).unwrap();
    let out = dgcs()
        .args([
            "features",
            &problem("pick_place"),
            "--scene",
            "2",
            "--json",
            "--x",
        ])
        .arg(&good)
        .output()
        .unwrap();
    let doc = json_of_success(&out);
    let names: Vec<&str> = doc["constraints"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(names[..4], ["grasp_box", "place_box", "pick", "put_down"]);
    // the gripper is not at the box: pick fails, the grasp itself (t) is fine
    let by_name = |n: &str| {
        doc["constraints"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["name"] == n)
            .unwrap()
            .clone()
    };
    assert_eq!(by_name("pick")["feasible"], false);
    assert_eq!(by_name("grasp_box")["feasible"], true);
    assert_eq!(by_name("grasp_box")["rows"].as_array().unwrap().len(), 9);

    let cases = [
        (
            r#"{"p": [0, 0, 0, 1, 0, 0, 0], "tt": []}"#,
            "unknown variable 'tt' (did you mean 't'?)",
        ),
        (
            r#"{"p": [0, 0, 0, 1, 0, 0], "t": [], "q1": [], "q2": []}"#,
            "variable 'p': expected 7 values",
        ),
        (
            r#"{"p": "x"}"#,
            "variable 'p': expected a list of 7 numbers",
        ),
        (
            r#"{"p": [0, 0, 0, 1, 0, 0, 0]}"#,
            "no values for variable(s) t, q1, q2",
        ),
        ("[1, 2]", "expected a JSON object"),
        ("{\"p\": [1,\n", "x.json:2:"),
    ];
    for (text, want) in cases {
        std::fs::write(&good, text).unwrap();
        let out = dgcs()
            .args(["features", &problem("pick_place"), "--x"])
            .arg(&good)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr)
            .replace('\n', " ")
            .replace("│", "");
        let err = err.split_whitespace().collect::<Vec<_>>().join(" ");
        assert_eq!(out.status.code(), Some(1), "{text}: {err}");
        assert!(
            err.contains(want) && err.contains("x.json"),
            "{text}: {err}"
        );
    }
    let out = dgcs()
        .args([
            "features",
            &problem("pick_place"),
            "--x",
            "/nonexistent/x.json",
        ])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/x.json"));
}

/// The grasp feature reads the gripper opening from the URDF of the hand that holds the
/// grasp variable; a grasp no robot frame holds has no opening, and says so.
#[test]
fn a_grasp_without_a_holding_hand_is_an_error_naming_it() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("problems");
    let text = std::fs::read_to_string(root.join("pick_place.cg")).unwrap();
    // drop the two pose equalities that hold t
    let cut: String = text
        .lines()
        .filter(|l| !l.contains("* t =="))
        .map(|l| format!("{l}\n"))
        .collect();
    assert_ne!(cut, text);
    let plan = dgcs::compile::compile_str(&cut, &root.join("t.cg")).unwrap();
    let e = Features::load(&plan.problem).unwrap_err().to_string();
    assert!(
        e.contains("grasp_box") && e.contains("no robot frame holds 't'"),
        "{e}"
    );
}

/// A problem without robots that exercises every form of `place`, `above` and the `axis`
/// helper.
const PLACES: &str = r#"scene "s.yaml"
table table
object box, base
region goal
var p, s, m: SE3
constraint in_goal: place(box at p, goal)
constraint in_goal_margin: place(box at p, goal, margin = 1 cm)
constraint on_side: place(box at p, goal, face = +y)
constraint stacked: place(box at s, on = base)
constraint on_moved: place(box at s, on = base at m, margin = 1 cm)
constraint y_down: [axis(p, y).x, axis(p, y).y] == [0, 0]
constraint y_axis: axis(p, y) == [0, 0, -1]
constraint along_base: dot(axis(base.start, x), axis(s, x)) >= 0.5
constraint over_goal: above(box at p, goal)
constraint over_high: above(box at p, goal, clearance = 10 cm, margin = 1 cm)
sample p
sample m
sample s given (m)
"#;

fn places() -> Features {
    let plan = dgcs::compile_str(PLACES, Path::new("problems/t.cg")).unwrap();
    Features::load(&plan.problem).unwrap()
}

/// box 4 × 6 × 10 cm; a 12 cm square goal at the origin; a 20 × 10 × 10 cm base at
/// (0.1, 0.1) turned 30° about z.
fn places_scene(goal_side: f64) -> Scene {
    let mut scene = Scene::empty();
    scene.objects = vec![
        SceneObject {
            name: "box".into(),
            size: [0.04, 0.06, 0.1],
            start: Isometry3::translation(-0.3, 0.0, 0.05),
        },
        SceneObject {
            name: "base".into(),
            size: [0.2, 0.1, 0.1],
            start: Isometry3::new(
                Vector3::new(0.1, 0.1, 0.05),
                Vector3::z() * 30f64.to_radians(),
            ),
        },
    ];
    scene.regions = vec![Rect {
        name: "goal".into(),
        center: [0.0, 0.0],
        size: [goal_side, goal_side],
    }];
    scene
}

/// `x` with p and s set to the given isometries.
fn at(f: &Features, p: Isometry3<f64>, s: Isometry3<f64>) -> Vec<f64> {
    let mut x = vec![0.0; f.problem().dim()];
    for (offset, iso) in [(0, p), (7, s)] {
        let (t, q) = (iso.translation.vector, iso.rotation);
        x[offset..offset + 7].copy_from_slice(&[t.x, t.y, t.z, q.w, q.i, q.j, q.k]);
    }
    x
}

fn rows_of(f: &Features, name: &str, x: &[f64], scene: &Scene) -> Vec<f64> {
    let c = f
        .problem()
        .constraints
        .iter()
        .position(|c| c.name == name)
        .unwrap();
    let mut ws = f.workspace();
    let mut phi = vec![0.0; f.row_count(&[c])];
    f.eval(&[c], x, &f.bind(scene), &mut ws, &mut phi, None);
    phi
}

#[track_caller]
fn assert_rows(got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len(), "{got:?}");
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-12, "got {got:?}, want {want:?}");
    }
}

#[test]
fn place_keeps_the_whole_footprint_inside_its_support() {
    let f = places();
    let scene = places_scene(0.12);
    let stack = Isometry3::translation(0.1, 0.1, 0.15);
    // upright at x = 5 cm: the centre is 1 cm inside the goal's edge, the corners 1 cm out
    let x = at(&f, Isometry3::translation(0.05, 0.0, 0.05), stack);
    let r = rows_of(&f, "in_goal", &x, &scene);
    assert_rows(&r, &[0.0, 0.0, 0.0, 0.01, -0.09, -0.03, -0.03]);
    let r = rows_of(&f, "in_goal_margin", &x, &scene);
    assert_rows(&r[3..], &[0.02, -0.08, -0.02, -0.02]);
    // a quarter turn about z puts the 6 cm side along x
    let turned = Isometry3::new(Vector3::new(0.05, 0.0, 0.05), Vector3::z() * FRAC_PI_2);
    let r = rows_of(&f, "in_goal", &at(&f, turned, stack), &scene);
    assert_rows(&r[3..], &[0.02, -0.08, -0.04, -0.04]);
    // on the +y face: a quarter turn about x; it rests at half its y size, the 10 cm side
    // (box z) lies along world y
    let side = Isometry3::new(Vector3::new(0.0, 0.0, 0.03), Vector3::x() * FRAC_PI_2);
    let r = rows_of(&f, "on_side", &at(&f, side, stack), &scene);
    assert_rows(&r, &[0.0, 0.0, 0.0, -0.04, -0.04, -0.01, -0.01]);
    // standing upright on its -z face is not resting on +y
    let r = rows_of(&f, "on_side", &x, &scene);
    assert!(r[1].abs() > 0.99, "{r:?}");
    // on the base: on its top (z = 0.1), turned with it, centred: 8 and 2 cm from its edges
    let base = scene.objects[1].start;
    let on_base = base * Isometry3::translation(0.0, 0.0, 0.1);
    let r = rows_of(&f, "stacked", &at(&f, x_iso(&x), on_base), &scene);
    assert_rows(&r, &[0.0, 0.0, 0.0, -0.08, -0.08, -0.02, -0.02]);
    // 5 cm along the base's short side: 0.05 + 0.03 − 0.05 = 3 cm over its edge
    let off = base * Isometry3::translation(0.0, 0.05, 0.1);
    let r = rows_of(&f, "stacked", &at(&f, x_iso(&x), off), &scene);
    assert_rows(&r[3..], &[-0.08, -0.08, 0.03, -0.07]);
}

#[test]
fn on_a_moved_base_the_footprint_follows_the_base_variable_not_its_start() {
    let f = places();
    let scene = places_scene(0.12);
    let put = |m: Isometry3<f64>, local: Isometry3<f64>| {
        let mut x = at(&f, Isometry3::identity(), m * local);
        let (t, q) = (m.translation.vector, m.rotation);
        x[14..21].copy_from_slice(&[t.x, t.y, t.z, q.w, q.i, q.j, q.k]);
        x
    };
    // the base moved off its start, turned and tilted: centred on its top, the box rests
    // (8 and 2 cm from the edges, less the 1 cm margin)
    let m = Isometry3::new(Vector3::new(-0.2, 0.05, 0.3), Vector3::new(0.1, -0.2, 1.0));
    let centred = Isometry3::translation(0.0, 0.0, 0.1);
    let r = rows_of(&f, "on_moved", &put(m, centred), &scene);
    assert_rows(&r, &[0.0, 0.0, 0.0, -0.07, -0.07, -0.01, -0.01]);
    // the same box pose is far from the base's start top (where `on = base` reads it)
    let r = rows_of(&f, "stacked", &put(m, centred), &scene);
    assert!(r[2].abs() > 0.1, "{r:?}");
    // 5 cm along the base's short side: 3 cm over its edge, 4 with the margin
    let off = Isometry3::translation(0.0, 0.05, 0.1);
    let r = rows_of(&f, "on_moved", &put(m, off), &scene);
    assert_rows(&r[3..], &[-0.07, -0.07, 0.04, -0.06]);
    // 2 cm above the top
    let r = rows_of(
        &f,
        "on_moved",
        &put(m, Isometry3::translation(0.0, 0.0, 0.12)),
        &scene,
    );
    assert_rows(&r[..3], &[0.0, 0.0, 0.02]);
}

#[test]
fn above_keeps_every_corner_over_the_region_and_clear_of_the_table() {
    let f = places();
    let scene = places_scene(0.12);
    let stack = Isometry3::translation(0.1, 0.1, 0.15);
    let labels: Vec<&str> = {
        let c = f
            .problem()
            .constraints
            .iter()
            .position(|c| c.name == "over_high");
        f.rows(c.unwrap())
            .iter()
            .map(|r| r.label.as_str())
            .collect()
    };
    assert_eq!(
        labels,
        [
            "over goal +x",
            "over goal -x",
            "over goal +y",
            "over goal -y",
            "clearance above table"
        ]
    );
    // upright, 2 cm to +x, 20 cm up: the 4 × 6 × 10 cm box reaches 2 + 2 cm along x and
    // 3 cm along y of the goal's 6 cm half sides; its lowest corner is 15 cm up
    let x = at(&f, Isometry3::translation(0.02, 0.0, 0.2), stack);
    assert_rows(
        &rows_of(&f, "over_goal", &x, &scene),
        &[-0.02, -0.06, -0.03, -0.03, -0.15],
    );
    assert_rows(
        &rows_of(&f, "over_high", &x, &scene),
        &[-0.01, -0.05, -0.02, -0.02, -0.05],
    );
    // lying on its side (a quarter turn about x): the 10 cm side is horizontal along y, so
    // it reaches 5 cm each way; 6 cm up, its lowest corner is 3 cm up, 7 cm short of 10 cm
    let side = Isometry3::new(Vector3::new(0.0, 0.03, 0.06), Vector3::x() * FRAC_PI_2);
    assert_rows(
        &rows_of(&f, "over_high", &at(&f, side, stack), &scene),
        &[-0.03, -0.03, 0.03, -0.03, 0.07],
    );
    // a corner of a box turned 45° about z reaches h_x cos + h_y sin = 5/√2 cm along x
    let turned = Isometry3::new(Vector3::new(0.0, 0.0, 0.3), Vector3::z() * FRAC_PI_4);
    let reach = 0.05 / 2f64.sqrt();
    let r = rows_of(&f, "over_goal", &at(&f, turned, stack), &scene);
    assert_rows(
        &r,
        &[
            reach - 0.06,
            reach - 0.06,
            reach - 0.06,
            reach - 0.06,
            -0.25,
        ],
    );
}

fn x_iso(x: &[f64]) -> Isometry3<f64> {
    let q = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        x[3], x[4], x[5], x[6],
    ));
    Isometry3::from_parts(nalgebra::Translation3::new(x[0], x[1], x[2]), q)
}

/// Every constraint of `f` on 20 random assignments (seed `seed`): Jacobian relative error
/// at most 1e-8 against finite differences, and the candle rows within 1e-12 of the f64 ones.
#[track_caller]
fn assert_exact_and_equal_backends(f: &Features, scene: &Scene, seed: u64) {
    use dgcs::features::check::{backend_error, jacobian_error, random_assignment};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut xs = Vec::new();
    for _ in 0..20 {
        let x = random_assignment(f, &mut rng);
        for c in f.all() {
            let e = jacobian_error(f, c, &x, scene);
            assert!(e <= 1e-8, "{}: {e}", f.problem().constraints[c].name);
        }
        xs.push(x);
    }
    let scenes = vec![scene; xs.len()];
    let e = backend_error(f, &f.all(), &xs, &scenes).unwrap();
    assert!(e <= 1e-12, "backend error {e}");
}

#[test]
fn place_and_axis_have_exact_jacobians_and_equal_backends() {
    assert_exact_and_equal_backends(&places(), &places_scene(0.12), 7);
}

#[test]
fn axis_is_the_rotated_local_axis_with_a_full_rank_jacobian_where_it_points_down() {
    let f = places();
    let scene = places_scene(0.12);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let stack = Isometry3::translation(0.1, 0.1, 0.15);
    for _ in 0..10 {
        let x = dgcs::features::check::random_assignment(&f, &mut rng);
        let p = x_iso(&x);
        let want = p.rotation * Vector3::y() - Vector3::new(0.0, 0.0, -1.0);
        assert_rows(&rows_of(&f, "y_axis", &x, &scene), want.as_slice());
    }
    // y pointing down (a quarter turn about x, the other way): the two horizontal rows vanish
    // and their Jacobian over p's quaternion has rank 2, so a projection can reach them
    let down = Isometry3::new(Vector3::new(0.0, 0.0, 0.03), -Vector3::x() * FRAC_PI_2);
    let x = at(&f, down, stack);
    let c = f
        .problem()
        .constraints
        .iter()
        .position(|c| c.name == "y_down")
        .unwrap();
    let mut ws = f.workspace();
    let (mut phi, mut jac) = (vec![0.0; 2], vec![0.0; 2 * x.len()]);
    f.eval(&[c], &x, &f.bind(&scene), &mut ws, &mut phi, Some(&mut jac));
    assert_rows(&phi, &[0.0, 0.0]);
    let (a, b) = jac.split_at(x.len());
    let gram = a.iter().map(|v| v * v).sum::<f64>() * b.iter().map(|v| v * v).sum::<f64>()
        - a.iter().zip(b).map(|(u, v)| u * v).sum::<f64>().powi(2);
    assert!(gram > 0.1, "rank-deficient Jacobian: {jac:?}");
}

#[test]
fn a_footprint_wider_than_its_region_is_a_scene_error() {
    let f = places();
    f.check_scene(&places_scene(0.12)).unwrap();
    // 4 cm is the box's short side: with the 1 cm margin on both sides 6 cm are needed
    let err = f.check_scene(&places_scene(0.05)).unwrap_err().to_string();
    assert!(
        err.contains("constraint 'in_goal_margin'")
            && err.contains("cannot fit inside region 'goal'"),
        "{err}"
    );
}

#[test]
fn a_box_wider_than_the_region_it_is_held_over_is_a_scene_error() {
    let src = "scene \"s.yaml\"\ntable table\nobject box, base\nregion goal\nvar p: SE3\n\
               constraint over: above(box at p, goal, margin = 2 cm)\nsample p\n";
    let plan = dgcs::compile_str(src, Path::new("problems/t.cg")).unwrap();
    let f = Features::load(&plan.problem).unwrap();
    // the box's smallest side is 4 cm: with 2 cm margins on both sides 8 cm are needed
    f.check_scene(&places_scene(0.08)).unwrap();
    let err = f.check_scene(&places_scene(0.07)).unwrap_err().to_string();
    assert!(
        err.contains("constraint 'over'") && err.contains("cannot be held over region 'goal'"),
        "{err}"
    );
}

/// pick_place written for a Panda whose tool frame is turned a quarter about its approach
/// (fingers along the frame's x, not y), in a temporary folder: the URDF gains the link
/// `tcp_turned` beside `panda_hand_tcp`.
fn turned_pick_place(dir: &Path) -> std::path::PathBuf {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("problems");
    std::fs::create_dir_all(dir.join("panda")).unwrap();
    let urdf = std::fs::read_to_string(root.join("panda/panda.urdf")).unwrap();
    let turned = r#"  <link name="tcp_turned"/>
  <joint name="tcp_turned_joint" type="fixed">
    <parent link="panda_hand"/>
    <child link="tcp_turned"/>
    <origin xyz="0 0 0.1034" rpy="0 0 1.5707963267948966"/>
  </joint>
</robot>"#;
    let urdf = urdf.replace("</robot>", turned);
    std::fs::write(dir.join("panda/panda.urdf"), urdf).unwrap();
    std::fs::copy(
        root.join("panda/panda.spheres.yaml"),
        dir.join("panda/panda.spheres.yaml"),
    )
    .unwrap();
    std::fs::copy(
        root.join("pick_place.scene.yaml"),
        dir.join("pick_place.scene.yaml"),
    )
    .unwrap();
    let cg = std::fs::read_to_string(root.join("pick_place.cg")).unwrap();
    let cg = cg.replace("\"panda_hand_tcp\"", "\"tcp_turned\"");
    assert!(cg.contains("tcp_turned"));
    let file = dir.join("pick_place.cg");
    std::fs::write(&file, cg).unwrap();
    file
}

/// Grasp geometry comes from the URDF (issue 14): a hand whose fingers lie along its tool
/// frame's x is graded like the same hand described with fingers along y. The same
/// physical grasp (t turned with the frame) gives the same grasp rows up to the sign of
/// each equality and the order of each inequality pair, the pose rows agree, and the
/// turned problem keeps exact Jacobians and gets solutions.
#[test]
fn a_hand_with_fingers_along_its_frames_x_grasps_like_one_along_y() {
    let dir = tempfile::tempdir().unwrap();
    let file = turned_pick_place(dir.path());
    let plan = dgcs::compile_file(&file).unwrap();
    let robot =
        dgcs::geometry::robot::Robot::from_urdf_file(&dir.path().join("panda/panda.urdf")).unwrap();
    let hand = robot.gripper(robot.link_index("tcp_turned").unwrap());
    assert!(
        (hand.fingers.unwrap().x.abs() - 1.0).abs() < 1e-9,
        "{hand:?}"
    );

    let turned = Features::load(&plan.problem).unwrap();
    let straight = Features::load(
        &dgcs::compile_file(Path::new(&problem("pick_place")))
            .unwrap()
            .problem,
    )
    .unwrap();
    let dist = SceneDistribution::from_yaml_file(&plan.problem.scene).unwrap();
    let scene = dist.generate(1_000_000).unwrap();
    // t is the second variable (p, t, q1, q2): 7 coordinates from 7
    let quarter = Isometry3::rotation(Vector3::z() * FRAC_PI_2);
    let mut rng = rand::rngs::StdRng::seed_from_u64(7);
    let mut differ = 0;
    for _ in 0..40 {
        let mut x = vec![0.0; plan.problem.dim()];
        for v in x.iter_mut() {
            *v = rand::Rng::random_range(&mut rng, -1.0..1.0);
        }
        let axis = Vector3::from_fn(|_, _| rand::Rng::random_range(&mut rng, -3.0..3.0));
        let shift = Vector3::from_fn(|_, _| rand::Rng::random_range(&mut rng, -0.04..0.04));
        let t = Isometry3::new(shift, axis);
        let mut y = x.clone();
        for (x, t) in [(&mut x, t), (&mut y, quarter.inverse() * t)] {
            let (p, q) = (t.translation.vector, t.rotation);
            x[7..14].copy_from_slice(&[p.x, p.y, p.z, q.w, q.i, q.j, q.k]);
        }
        let (a, b) = (
            rows_of(&straight, "grasp_box", &x, &scene),
            rows_of(&turned, "grasp_box", &y, &scene),
        );
        // equalities: finger axis ⟂ side, ⟂ approach, side face ⟂ approach, centred
        for i in 0..4 {
            assert!((a[i].abs() - b[i].abs()).abs() < 1e-12, "{a:?} vs {b:?}");
        }
        assert!((a[4] - b[4]).abs() < 1e-12, "width: {a:?} vs {b:?}");
        for pair in [5..7, 7..9] {
            let mut pa = a[pair.clone()].to_vec();
            let mut pb = b[pair].to_vec();
            pa.sort_by(f64::total_cmp);
            pb.sort_by(f64::total_cmp);
            assert_rows(&pb, &pa);
        }
        assert_rows(
            &rows_of(&turned, "pick", &y, &scene),
            &rows_of(&straight, "pick", &x, &scene),
        );
        // reading the turned frame's y as the finger axis would grade another grasp
        differ += usize::from(
            a.iter()
                .zip(&rows_of(&straight, "grasp_box", &y, &scene))
                .any(|(u, v)| (u.abs() - v.abs()).abs() > 1e-6),
        );
    }
    assert!(
        differ > 30,
        "only {differ} of 40 grasps change when the frame turns"
    );

    let out = dgcs()
        .args([
            "check-features",
            file.to_str().unwrap(),
            "--scenes",
            "2",
            "--samples",
            "2",
            "--json",
        ])
        .output()
        .unwrap();
    let doc = json_of_success(&out);
    assert!(
        doc["max_jacobian_rel_err"].as_f64().unwrap() < 1e-6,
        "{doc}"
    );
    assert!(doc["max_backend_abs_err"].as_f64().unwrap() < 1e-9, "{doc}");

    let out = dgcs()
        .args([
            "data",
            file.to_str().unwrap(),
            "--scenes",
            "10",
            "--json",
            "--out",
        ])
        .arg(dir.path().join("data"))
        .output()
        .unwrap();
    let doc = json_of_success(&out);
    let solved = doc["solutions"].as_u64().unwrap();
    assert!(solved >= 8, "{solved} of 10 scenes solved\n{doc}");
}

/// Pose terms of every kind inside expressions, and pose literals (the panda URDF is the
/// shipped one; the file is read from `problems/`).
const FRAMES: &str = r#"scene "s.yaml"
robot panda "panda/panda.urdf" { frame gripper = "panda_hand_tcp" }
table table
object box
var t: SE3
var q: joints(panda)
var r: SE2
constraint down: [axis(panda.gripper(q), z).x, axis(panda.gripper(q), z).y] == [0, 0]
constraint held_at: (panda.gripper(q) * t).pos == [0.1, 0.2, 0.3]
constraint high: panda.gripper(q).z >= 10 cm
constraint square: dot(axis(inv(panda.gripper(q)) * box.start, x), axis(pose(0, 0, 0, 0, 0, 30 deg), x)) <= 0.5
constraint shown: panda.gripper(q) * t == pose(0.4, 0, 30 cm, 180 deg, 0, 0)
constraint literal_axis: dot(axis(t, y), axis(pose(0, 0, 0, 90 deg, 0, 0), z)) == 0
constraint planar: axis(r, x).y <= 0.5
sample t
sample q given (t)
sample r
"#;

fn frames() -> Features {
    let plan = dgcs::compile_str(FRAMES, Path::new("problems/t.cg")).unwrap();
    Features::load(&plan.problem).unwrap()
}

/// The box 0.4 m in front of the panda's base (yawed 0.5 rad about z), which stands at
/// (0, −0.45) facing +y.
fn frames_scene() -> Scene {
    let mut scene = Scene::empty();
    scene.objects = vec![SceneObject {
        name: "box".into(),
        size: [0.05, 0.05, 0.05],
        start: Isometry3::new(Vector3::new(0.0, -0.05, 0.025), Vector3::z() * 0.5),
    }];
    scene.robot_bases = vec![dgcs::geometry::scene::RobotBase {
        name: "panda".into(),
        pose: [0.0, -0.45, FRAC_PI_2],
        z: 0.0,
    }];
    scene
}

#[test]
fn pose_terms_in_expressions_have_exact_jacobians_and_equal_backends() {
    assert_exact_and_equal_backends(&frames(), &frames_scene(), 11);
}

#[test]
fn pose_terms_in_expressions_read_the_robot_model_and_literals_their_values() {
    let f = frames();
    let scene = frames_scene();
    let base = Isometry3::new(Vector3::new(0.0, -0.45, 0.0), Vector3::z() * FRAC_PI_2);
    let tcp = f.problem().robots[0].frames[0].1.clone();
    let link = f.robot(0).link_index(&tcp).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
    for _ in 0..5 {
        let x = dgcs::features::check::random_assignment(&f, &mut rng);
        // the robot model's own forward kinematics, not the features' one
        let mut links = Vec::new();
        f.robot(0).forward_kinematics(&x[7..14], &mut links);
        let g = base * links[link];
        let z = g.rotation * Vector3::z();
        assert_rows(&rows_of(&f, "down", &x, &scene), &[z.x, z.y]);
        let held = (g * x_iso(&x)).translation.vector - Vector3::new(0.1, 0.2, 0.3);
        assert_rows(&rows_of(&f, "held_at", &x, &scene), held.as_slice());
        assert_rows(
            &rows_of(&f, "high", &x, &scene),
            &[0.1 - g.translation.vector.z],
        );
        let start_x = (g.inverse() * scene.objects[0].start).rotation * Vector3::x();
        let dot = start_x.x * 30f64.to_radians().cos() + start_x.y * 30f64.to_radians().sin();
        assert_rows(&rows_of(&f, "square", &x, &scene), &[dot - 0.5]);
        // roll 90°: the literal's z axis is world −y
        let ty = x_iso(&x).rotation * Vector3::y();
        assert_rows(&rows_of(&f, "literal_axis", &x, &scene), &[-ty.y]);
        let heading = x[14 + 2];
        assert_rows(&rows_of(&f, "planar", &x, &scene), &[heading.sin() - 0.5]);
    }
    // the literal pose equality vanishes where the gripper holds t at that pose:
    // roll 180° about x turns the gripper's z straight down
    let shown = Isometry3::from_parts(
        nalgebra::Translation3::new(0.4, 0.0, 0.3),
        nalgebra::UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
    );
    let mut x = dgcs::features::check::random_assignment(&f, &mut rng);
    let mut links = Vec::new();
    f.robot(0).forward_kinematics(&x[7..14], &mut links);
    let t = (base * links[link]).inverse() * shown;
    let (p, q) = (t.translation.vector, t.rotation);
    x[..7].copy_from_slice(&[p.x, p.y, p.z, q.w, q.i, q.j, q.k]);
    let r = rows_of(&f, "shown", &x, &scene);
    assert!(r.iter().all(|v| v.abs() < 1e-12), "{r:?}");
    x[2] += 0.01;
    let r = rows_of(&f, "shown", &x, &scene);
    assert!(r.iter().map(|v| v * v).sum::<f64>().sqrt() > 1e-3, "{r:?}");
}

/// The training loss reads collision rows through relu and measures only the closest pair of
/// each sample in the graph: on two-arm Handover its rows equal relu of the f64 rows, its
/// gradient is the f64 one (2 Jᵀ relu(φ)), and the arm-against-arm rows include both
/// colliding and clear samples.
#[test]
fn batched_two_arm_collision_rows_equal_the_f64_rows_through_relu() {
    use candle_core::{DType, Device, Tensor, Var};
    use dgcs::check::problem::Sense;
    use dgcs::features::check::random_assignment;
    use dgcs::features::SceneBatch;
    let plan = dgcs::compile_file(Path::new(&problem("handover"))).unwrap();
    let f = Features::load(&plan.problem).unwrap();
    let dist = SceneDistribution::from_yaml_file(&plan.problem.scene).unwrap();
    let scenes: Vec<Scene> = (0..24)
        .map(|i| dist.generate(1_000_000 + i).unwrap())
        .collect();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
    let xs: Vec<Vec<f64>> = scenes
        .iter()
        .map(|_| random_assignment(&f, &mut rng))
        .collect();
    let all = f.all();
    let (rows, dim) = (f.row_count(&all), plan.problem.dim());
    let flat: Vec<f64> = xs.iter().flatten().copied().collect();
    let x =
        Var::from_tensor(&Tensor::from_vec(flat, (xs.len(), dim), &Device::Cpu).unwrap()).unwrap();
    let refs: Vec<&Scene> = scenes.iter().collect();
    let batch = SceneBatch::new(&refs, f.problem(), DType::F64, &Device::Cpu).unwrap();
    let v = f.violation_batch(&all, x.as_tensor(), &batch).unwrap();
    let grads = v.sqr().unwrap().sum_all().unwrap().backward().unwrap();
    let grad = grads.get(&x).unwrap().to_vec2::<f64>().unwrap();
    let got = v.to_vec2::<f64>().unwrap();
    let rows_meta: Vec<_> = all.iter().flat_map(|&c| f.rows(c).to_vec()).collect();
    let arm_rows: Vec<usize> = (0..rows)
        .filter(|&r| {
            rows_meta[r].label.contains("left(q2") && rows_meta[r].label.contains("vs right")
        })
        .collect();
    assert!(!arm_rows.is_empty(), "no arm-against-arm rows");
    let mut ws = f.workspace();
    let (mut phi, mut jac) = (vec![0.0; rows], vec![0.0; rows * dim]);
    let (mut hit, mut clear) = (0, 0);
    for (((x, scene), got), grad) in xs.iter().zip(&scenes).zip(&got).zip(&grad) {
        f.eval(&all, x, &f.bind(scene), &mut ws, &mut phi, Some(&mut jac));
        for (k, g) in grad.iter().enumerate() {
            let want: f64 = (0..rows)
                .map(|r| {
                    let active = rows_meta[r].sense == Sense::Eq || phi[r] > 0.0;
                    if active {
                        2.0 * phi[r] * jac[r * dim + k]
                    } else {
                        0.0
                    }
                })
                .sum();
            assert!(
                (want - g).abs() <= 1e-7 * (1.0 + want.abs()),
                "x[{k}]: {want} vs {g}"
            );
        }
        for r in 0..rows {
            let want = match rows_meta[r].sense {
                Sense::Ineq => phi[r].max(0.0),
                Sense::Eq => phi[r],
            };
            assert!(
                (want - got[r]).abs() <= 1e-9,
                "{}: {want} vs {}",
                rows_meta[r].label,
                got[r]
            );
        }
        for &r in &arm_rows {
            if phi[r] > 0.0 {
                hit += 1;
            } else {
                clear += 1;
            }
        }
    }
    assert!(
        hit > 0 && clear > 0,
        "{hit} colliding, {clear} clear arm rows"
    );
}
