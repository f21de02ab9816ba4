//! The features through the compiled problems and the `dgcs` binary.

use std::path::Path;
use std::process::Command;

use dgcs::features::{verdict, Features, Tolerances};
use dgcs::geometry::distribution::SceneDistribution;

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
