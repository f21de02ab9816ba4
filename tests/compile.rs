//! The `.cg` front end: the three problems compile to their plans, every error kind is
//! reported with its message and place, and no input makes the compiler panic.

use std::path::{Path, PathBuf};
use std::process::Command;

use dgcs::check::{Channel, ConstraintKind, Face, Sense, Support};
use dgcs::diagnostics::render_plain;
use dgcs::{compile_file, compile_str, CompileError};
use proptest::prelude::*;

fn problem_path(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("problems")
        .join(name)
}

/// Compiles `src` as if it were `problems/t.cg`, so `panda/panda.urdf` resolves.
fn compile(src: &str) -> Result<dgcs::graph::Plan, CompileError> {
    compile_str(src, Path::new("problems/t.cg"))
}

/// The plain rendering of the errors of a source that must fail.
fn errors(src: &str) -> String {
    match compile(src) {
        Ok(_) => panic!("expected errors, the source compiled:\n{src}"),
        Err(e) => render_plain(&e),
    }
}

#[track_caller]
fn assert_starts(text: &str, prefix: &str) {
    assert!(
        text.starts_with(prefix),
        "expected a start of\n{prefix}\ngot\n{text}"
    );
}

#[track_caller]
fn assert_contains(text: &str, part: &str) {
    assert!(text.contains(part), "expected\n{part}\nin\n{text}");
}

const HEADER: &str = r#"scene "s.yaml"
robot panda "panda/panda.urdf" { frame gripper = "panda_hand_tcp" }
mobile robot left "panda/mobile_panda.urdf" { frame gripper = "panda_hand_tcp" }
table table
object box
region goal
obstacles obstacles
base_area area
var p, t: SE3
var q: joints(panda)
var r: SE2
var lq: joints(left)
"#;

const SAMPLERS: &str = "sample p image (goal)\nsample t given (p)\nsample q given (t)\n\
                        sample r\nsample lq given (r)\n";

/// A valid file with `body` as its constraints (HEADER is 12 lines, so `body` starts on 13).
fn with(body: &str) -> String {
    format!("{HEADER}{body}\n{SAMPLERS}")
}

// ---------------------------------------------------------------- the three problems

#[test]
fn pick_place_plan_snapshot() {
    let plan = compile_file(&problem_path("pick_place.cg")).unwrap();
    insta::assert_json_snapshot!("pick_place_plan", plan.to_json());
}

#[test]
fn handover_plan_snapshot() {
    let plan = compile_file(&problem_path("handover.cg")).unwrap();
    insta::assert_json_snapshot!("handover_plan", plan.to_json());
}

#[test]
fn assembly_plan_snapshot() {
    let plan = compile_file(&problem_path("assembly.cg")).unwrap();
    insta::assert_json_snapshot!("assembly_plan", plan.to_json());
}

#[test]
fn pick_place_factors_follow_the_paper() {
    let plan = compile_file(&problem_path("pick_place.cg")).unwrap();
    let p = &plan.problem;
    let names = |ids: &[usize]| -> Vec<&str> {
        ids.iter().map(|&v| p.variables[v].name.as_str()).collect()
    };
    let outputs: Vec<Vec<&str>> = plan.factors.iter().map(|f| names(&f.outputs)).collect();
    assert_eq!(outputs, [["p"], ["t"], ["q1"], ["q2"]]);
    let given: Vec<Vec<&str>> = plan
        .factors
        .iter()
        .map(|f| names(&f.conditioning))
        .collect();
    assert_eq!(given, [vec![], vec!["p"], vec!["t"], vec!["t", "p"]]);
    assert_eq!(
        plan.factors[0].channels,
        [Channel::Depth, Channel::Goal, Channel::Obstacles]
    );
    // Each constraint sits on the factor of its last-sampled variable.
    let attached = |c: &str| {
        plan.factor_of_constraint(p.constraints.iter().position(|k| k.name == c).unwrap())
    };
    assert_eq!(attached("place_box"), Some(0));
    assert_eq!(attached("grasp_box"), Some(1));
    assert_eq!(attached("pick"), Some(2));
    assert_eq!(attached("put_down"), Some(3));
    // A grasp has both row senses, so it is listed under both.
    let grasp = p
        .constraints
        .iter()
        .position(|k| k.name == "grasp_box")
        .unwrap();
    assert!(plan.factors[1].equalities.contains(&grasp));
    assert!(plan.factors[1].inequalities.contains(&grasp));
    // Dimensions: SE3 is 7, the Panda has 7 movable joints.
    assert_eq!(p.dim(), 28);
    assert_eq!(plan.factors[3].output_dim(p), 7);
    assert_eq!(plan.factors[3].conditioning_dim(p), 14);
    // DAG edges are conditioning: p→t, t→q1, t→q2, p→q2.
    let mut edges: Vec<(usize, usize)> = plan
        .dag
        .edge_indices()
        .map(|e| plan.dag.edge_endpoints(e).unwrap())
        .map(|(a, b)| (plan.dag[a], plan.dag[b]))
        .collect();
    edges.sort();
    assert_eq!(edges, [(0, 1), (0, 3), (1, 2), (1, 3)]);
    assert!(petgraph::algo::toposort(&plan.dag, None).is_ok());
}

#[test]
fn mobile_robots_get_their_base_in_kinematics() {
    let plan = compile_file(&problem_path("handover.cg")).unwrap();
    let p = &plan.problem;
    let pick = p.constraints.iter().find(|c| c.name == "pick").unwrap();
    let ConstraintKind::Pose { lhs, .. } = &pick.kind else {
        panic!("pick is a pose constraint")
    };
    let json = serde_json::to_value(lhs).unwrap();
    assert_eq!(json["a"]["base"], p.variable("rl").unwrap());
    assert_eq!(pick.kind.senses(), [Sense::Eq]);
    assert!(p.robots.iter().all(|r| r.mobile && r.dof == 7));
}

#[test]
fn plan_hash_ignores_paths_but_not_structure() {
    let original = std::fs::read_to_string(problem_path("pick_place.cg")).unwrap();
    let a = compile_file(&problem_path("pick_place.cg")).unwrap();
    // The same text in another directory (with the robot model beside it): same hash.
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("panda")).unwrap();
    std::fs::copy(
        problem_path("panda/panda.urdf"),
        dir.path().join("panda/panda.urdf"),
    )
    .unwrap();
    let moved = dir.path().join("renamed.cg");
    std::fs::write(&moved, &original).unwrap();
    let b = compile_file(&moved).unwrap();
    assert_eq!(a.hash(), b.hash());
    assert_eq!(a.hash().len(), 64);
    // A changed margin changes the plan.
    let changed = original.replace(
        "box at p, obstacles, margin = 1 cm",
        "box at p, obstacles, margin = 2 cm",
    );
    assert_ne!(changed, original);
    let c = compile_str(&changed, &problem_path("pick_place.cg")).unwrap();
    assert_ne!(a.hash(), c.hash());
}

#[test]
fn algebraic_terms_lower_with_units_and_dimensions() {
    let plan = compile(&with(
        "constraint lift: p.z >= box.size.z / 2 + 5 mm\n\
         constraint spread: norm(p.pos - [goal.center.x, goal.center.y, 0]) <= 0.2\n\
         constraint turn: abs(r.theta) <= 90 deg\n\
         constraint wrist: q[4..7] == [0, 0, 0]",
    ))
    .unwrap();
    let p = &plan.problem;
    let lift = &p.constraints[0];
    // `a >= b` is stored as `b <= a`.
    let ConstraintKind::Algebraic { lhs, rhs, .. } = &lift.kind else {
        panic!()
    };
    assert_eq!(rhs.dim(), 1);
    let text = serde_json::to_string(lhs).unwrap();
    assert!(text.contains("0.005"), "{text}");
    assert!(text.contains("size.z"), "{text}");
    let turn = serde_json::to_string(&p.constraints[2].kind).unwrap();
    assert!(
        turn.contains(&std::f64::consts::FRAC_PI_2.to_string()),
        "{turn}"
    );
    let ConstraintKind::Algebraic { lhs, .. } = &p.constraints[3].kind else {
        panic!()
    };
    assert_eq!(lhs.dim(), 3);
    assert_eq!(p.constraints[3].kind.senses(), [Sense::Eq]);
    assert_eq!(p.constraints[1].kind.senses(), [Sense::Ineq]);
}

#[test]
fn language_reference_example_compiles() {
    let doc =
        std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/language.md"))
            .unwrap();
    let start = doc.find("```text\n").unwrap() + "```text\n".len();
    let example = &doc[start..start + doc[start..].find("```").unwrap()];
    let plan = compile_str(example, &problem_path("doc_example.cg")).unwrap();
    assert_eq!(plan.factors.len(), 4);
    assert_eq!(plan.problem.constraints.len(), 5);
}

#[test]
fn groups_inverses_slices_and_held_objects() {
    let plan = compile(&format!(
        "{HEADER}constraint rel: inv(panda.gripper(q)) * p == t\n\
         constraint high: p.pos.z >= t.pos[2]\n\
         constraint held: collision_free(box at panda.gripper(q) * t, obstacles)\n\
         constraint reach: norm(p.pos - [goal.center.x, goal.center.y, table.height]) <= 0.3 m\n\
         sample (p, t) image (goal)\nsample q given (t)\nsample r\nsample lq given (r)\n"
    ))
    .unwrap();
    let p = &plan.problem;
    assert_eq!(
        plan.factors[0].outputs,
        [p.variable("p").unwrap(), p.variable("t").unwrap()]
    );
    assert_eq!(plan.factors[0].output_dim(p), 14);
    // `rel` and `held` need q, so they wait for the q factor; `high` only needs p and t.
    let on = |f: usize| -> Vec<&str> {
        plan.factors[f]
            .constraints
            .iter()
            .map(|&c| p.constraints[c].name.as_str())
            .collect()
    };
    assert_eq!(on(0), ["high", "reach"]);
    assert_eq!(on(1), ["rel", "held"]);
    let held = &p.constraints[2];
    assert_eq!(
        held.variables,
        [p.variable("q").unwrap(), p.variable("t").unwrap()]
    );
}

#[test]
fn cli_prints_json_summary_and_dot() {
    let exe = env!("CARGO_BIN_EXE_dgcs");
    let file = problem_path("pick_place.cg");
    let out = Command::new(exe)
        .arg("compile")
        .arg(&file)
        .arg("--json")
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["variables"][0]["name"], "p");
    assert_eq!(v["variables"][0]["type"], "SE3");
    assert_eq!(v["variables"][0]["dim"], 7);
    assert_eq!(v["constraints"][2]["name"], "pick");
    assert_eq!(
        v["constraints"][2]["variables"],
        serde_json::json!(["q1", "t"])
    );
    assert_eq!(v["factors"][3]["outputs"], serde_json::json!(["q2"]));
    assert_eq!(
        v["factors"][3]["conditioning"],
        serde_json::json!(["t", "p"])
    );
    assert_eq!(
        v["factors"][1]["image_channels"],
        serde_json::json!(["depth", "start"])
    );
    let out = Command::new(exe)
        .arg("compile")
        .arg(&file)
        .output()
        .unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.contains("4. sample q2 given (t, p)"), "{text}");
    let out = Command::new(exe)
        .arg("compile")
        .arg(&file)
        .arg("--dot")
        .output()
        .unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(text.starts_with("digraph"), "{text}");
    assert!(text.contains("f1 -> f3"), "{text}");
}

#[test]
fn cli_exits_1_on_bad_input_and_names_the_file() {
    let exe = env!("CARGO_BIN_EXE_dgcs");
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, &[u8]); 4] = [
        ("empty.cg", b""),
        ("garbage.cg", &[0x00, 0xff, 0x13, 0x80, 0x7f, 0xc3]),
        ("truncated.cg", b"scene \"s.yaml\"\nvar p: SE"),
        ("latin1.cg", b"// caf\xe9\nscene \"s.yaml\""),
    ];
    for (name, bytes) in cases {
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).unwrap();
        let out = Command::new(exe)
            .arg("compile")
            .arg(&path)
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(1), "{name}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(name), "{name}: {err}");
        assert!(!err.contains("panicked"), "{name}: {err}");
    }
    let out = Command::new(exe)
        .arg("compile")
        .arg(dir.path().join("missing.cg"))
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1));
}

// ---------------------------------------------------------------- one test per error kind

#[test]
fn syntax_error_says_what_was_expected() {
    let e = errors("scene \"s.yaml\"\nvar p SE3\n");
    assert_eq!(
        e,
        "problems/t.cg:2:7: error[dgcs::syntax]: syntax error: expected `,` or `:`, found `SE3`\n"
    );
}

#[test]
fn several_syntax_errors_one_per_broken_declaration() {
    let src = with("constraint a: p.z >=\nconstraint b: grasp(box t)\nvar 9v: SE3");
    let e = errors(&src);
    assert_eq!(
        e,
        "problems/t.cg:14:1: error[dgcs::syntax]: syntax error: expected an expression, found `constraint`\n\
         problems/t.cg:14:25: error[dgcs::syntax]: syntax error: expected `(`, `)`, `*`, `+`, `,`, `-`, `.`, `/`, `=`, `[` or `at`, found `t)`\n\
         problems/t.cg:15:5: error[dgcs::syntax]: syntax error: expected a name, found `9v:`\n"
    );
}

#[test]
fn truncated_file_is_a_syntax_error_at_the_end() {
    let e = errors("scene \"s.yaml\"\nconstraint c: p.z >=");
    assert_starts(&e, "problems/t.cg:2:21: error[dgcs::syntax]: syntax error: expected an expression, found end of file");
}

#[test]
fn empty_file_is_an_error() {
    let e = errors("");
    assert_starts(
        &e,
        "problems/t.cg:1:1: error[dgcs::empty_problem]: the problem declares no variables",
    );
}

#[test]
fn invalid_utf8_reports_its_offset() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.cg");
    std::fs::write(&path, b"scene \"s.yaml\"\nvar \xff: SE3\n").unwrap();
    let e = compile_file(&path).unwrap_err();
    assert!(matches!(e, CompileError::Utf8 { offset: 19, .. }), "{e:?}");
    let text = render_plain(&e);
    assert!(text.contains("bad.cg:2:5: error[dgcs::utf8]"), "{text}");
    assert!(text.contains("offset 19"), "{text}");
}

#[test]
fn unreadable_file_is_an_error() {
    let e = compile_file(Path::new("problems/does_not_exist.cg")).unwrap_err();
    let text = render_plain(&e);
    assert!(
        text.starts_with("problems/does_not_exist.cg: error[dgcs::read]: cannot read"),
        "{text}"
    );
}

#[test]
fn unknown_name_suggests_a_close_one() {
    let e = errors(&with("constraint k: panda.gripper(q) * t == bx.start"));
    assert_eq!(
        e,
        "problems/t.cg:13:39: error[dgcs::unknown_name]: unknown name `bx`\n  help: did you mean `box`?\n"
    );
}

#[test]
fn unknown_image_channel_suggests_a_close_one() {
    let src = with("").replace("sample p image (goal)", "sample p image (goals)");
    let e = errors(&src);
    assert_eq!(
        e,
        "problems/t.cg:14:17: error[dgcs::unknown_name]: unknown image channel `goals`\n  help: did you mean `goal`?\n"
    );
}

/// `with("")` with q's image channels replaced by `channels`.
fn q_sees(channels: &str) -> String {
    with("").replace(
        "sample q given (t)\n",
        &format!("sample q given (t) image ({channels})\n"),
    )
}

/// `obstacles(box at p)`: the box drawn where p (sampled by an earlier line) puts it.
#[test]
fn obstacles_draw_an_object_at_an_earlier_pose() {
    let plan = compile(&q_sees("depth, obstacles(box at p)")).unwrap();
    let q = plan.factor_of_variable(2).unwrap();
    assert_eq!(plan.factors[q].placed, [(1, 0)]);
    // q does not read p: no edge, no conditioning
    assert_eq!(plan.factors[q].conditioning, [1]);
    let json = plan.to_json();
    assert_eq!(
        json["factors"][q]["image_placed"],
        serde_json::json!(["box at p"])
    );
    assert!(plan
        .summary()
        .contains("image (depth, obstacles(box at p))"));
    // not a signature of the plan without it
    let without = compile(&q_sees("depth, obstacles")).unwrap();
    assert_ne!(plan.hash(), without.hash());
    assert!(without.to_json()["factors"][q]
        .get("image_placed")
        .is_none());
}

#[test]
fn obstacles_at_errors() {
    insta::assert_snapshot!(
        "obstacles_at_unknown_object",
        errors(&q_sees("obstacles(bx at p)"))
    );
    insta::assert_snapshot!(
        "obstacles_at_unknown_variable",
        errors(&q_sees("obstacles(box at pp)"))
    );
    insta::assert_snapshot!(
        "obstacles_at_not_se3",
        errors(&q_sees("obstacles(box at r)"))
    );
    // t is sampled on the line before q's; q itself and r (sampled after) are not yet
    insta::assert_snapshot!(
        "obstacles_at_not_yet_sampled",
        errors(&with("").replace(
            "sample t given (p)\n",
            "sample t given (p) image (obstacles(box at t))\n",
        ))
    );
    insta::assert_snapshot!(
        "obstacles_at_in_another_channel",
        errors(&q_sees("start(box at p)"))
    );
}

#[test]
fn unknown_frame_alias_suggests_a_close_one() {
    let e = errors(&with("constraint k: panda.griper(q) * t == box.start"));
    assert_eq!(
        e,
        "problems/t.cg:13:21: error[dgcs::unknown_name]: unknown frame `griper` of robot `panda`\n  help: did you mean `gripper`?\n"
    );
}

#[test]
fn duplicate_name_points_at_the_second_declaration() {
    let e = errors(&with("constraint box: joint_limits(q)"));
    assert_starts(
        &e,
        "problems/t.cg:13:12: error[dgcs::duplicate_name]: duplicate name `box`",
    );
}

#[test]
fn repeated_scene_is_an_error() {
    let e = errors(&with("scene \"other.yaml\""));
    assert_starts(
        &e,
        "problems/t.cg:13:7: error[dgcs::repeated_declaration]: `scene` is declared twice",
    );
}

#[test]
fn missing_scene_is_an_error() {
    let src = with("").replacen("scene \"s.yaml\"\n", "\n", 1);
    let e = errors(&src);
    assert_starts(&e, "problems/t.cg:1:1: error[dgcs::missing_scene]");
}

#[test]
fn unknown_type_suggests_a_close_one() {
    let e = errors(&with("var v: SE4\nsample v"));
    assert_eq!(
        e,
        "problems/t.cg:13:8: error[dgcs::unknown_type]: unknown type `SE4`\n  help: did you mean `SE3`?\n"
    );
}

#[test]
fn invalid_type_arguments_are_errors() {
    let e = errors(&with("var v: R<0>\nsample v"));
    assert_starts(
        &e,
        "problems/t.cg:13:10: error[dgcs::invalid_type]: invalid type: R<0>",
    );
    let e = errors(&with("var v: R\nsample v"));
    assert_contains(
        &e,
        "13:8: error[dgcs::invalid_type]: invalid type: `R` needs a size",
    );
}

#[test]
fn wrong_argument_type_for_a_constraint_kind() {
    let e = errors(&with("constraint g: grasp(box, q)"));
    assert_eq!(
        e,
        "problems/t.cg:13:26: error[dgcs::wrong_argument_type]: wrong argument for `grasp`: expected an SE3 variable, found `q` of type joints(panda)\n"
    );
    let e = errors(&with("constraint g: place(goal at p, goal)"));
    assert!(e.contains("13:21: error[dgcs::wrong_argument_type]: wrong argument for `place`: expected an object, found `goal`, a region") || e.contains("13:21: error[dgcs::wrong_argument_type]"), "{e}");
    let e = errors(&with("constraint c: collision_free(panda(q), goal)"));
    assert_contains(&e, "13:40: error[dgcs::wrong_argument_type]");
}

#[test]
fn wrong_argument_count_for_a_constraint_kind() {
    let e = errors(&with("constraint j: joint_limits(q, q)"));
    assert_eq!(
        e,
        "problems/t.cg:13:15: error[dgcs::wrong_argument_count]: `joint_limits` takes 1 argument (a joints variable), found 2\n"
    );
    let e = errors(&with("constraint c: collision_free(panda(q))"));
    assert_contains(&e, "13:15: error[dgcs::wrong_argument_count]: `collision_free` takes at least 2 bodies, found 1");
}

#[test]
fn dimension_mismatch_between_sides() {
    let e = errors(&with("constraint d: p.pos == [0, 0]"));
    assert_eq!(
        e,
        "problems/t.cg:13:1: error[dgcs::dimension_mismatch]: dimension mismatch: the left side has dimension 3, the right side 2\n"
    );
    let e = errors(&with("constraint d: p.pos + r.pos <= 1"));
    assert_contains(
        &e,
        "13:15: error[dgcs::dimension_mismatch]: dimension mismatch: `+` of dimensions 3 and 2",
    );
}

#[test]
fn index_out_of_range() {
    let e = errors(&with("constraint i: q[7] <= 1"));
    assert_eq!(
        e,
        "problems/t.cg:13:15: error[dgcs::index_out_of_range]: index out of range: [7] of a value of dimension 7\n"
    );
}

#[test]
fn type_mismatch_between_poses_and_numbers() {
    let e = errors(&with("constraint m: panda.gripper(q) <= 1"));
    assert_starts(&e, "problems/t.cg:13:32: error[dgcs::type_mismatch]: type mismatch: expected `==` between poses");
    let e = errors(&with("constraint m: box.start + 1 == 1"));
    assert_starts(&e, "problems/t.cg:13:15: error[dgcs::type_mismatch]");
}

#[test]
fn mobile_robot_needs_its_base_and_fixed_robot_refuses_one() {
    let e = errors(&with("constraint k: left.gripper(lq) * t == box.start"));
    assert_starts(&e, "problems/t.cg:13:15: error[dgcs::mobile_base]: robot `left` is mobile and needs its SE2 base");
    let e = errors(&with("constraint k: panda.gripper(q, r) * t == box.start"));
    assert_eq!(
        e,
        "problems/t.cg:13:15: error[dgcs::mobile_base]: robot `panda` has a fixed base and takes no base argument\n"
    );
    // The base must be SE2, and the joints the robot's own.
    let e = errors(&with("constraint k: left.gripper(lq, p) * t == box.start"));
    assert_contains(&e, "13:32: error[dgcs::wrong_argument_type]: wrong argument for `left`: expected an SE2 variable (the base)");
    let e = errors(&with("constraint k: left.gripper(q, r) * t == box.start"));
    assert_contains(&e, "13:28: error[dgcs::wrong_argument_type]: wrong argument for `left`: expected joints(left), found `q` of type joints(panda)");
}

#[test]
fn variable_sampled_twice() {
    // Line 13 samples p first; the regular sampler on line 14 is the second.
    let e = errors(&with("sample p"));
    assert_starts(
        &e,
        "problems/t.cg:14:8: error[dgcs::sampled_twice]: variable `p` is sampled twice",
    );
}

#[test]
fn variable_never_sampled() {
    let e = errors(&with("var extra: R<2>"));
    assert_starts(
        &e,
        "problems/t.cg:13:5: error[dgcs::never_sampled]: variable `extra` is never sampled",
    );
}

#[test]
fn sampler_conditioned_on_a_later_variable() {
    let src = with("").replace("sample t given (p)", "sample t given (q)");
    let e = errors(&src);
    assert_starts(&e, "problems/t.cg:15:17: error[dgcs::not_sampled_before]: sampler is conditioned on `q`, which is not sampled before it");
}

#[test]
fn unreadable_urdf_names_the_file() {
    let src = with("").replace("panda/panda.urdf", "panda/nope.urdf");
    let e = errors(&src);
    assert_starts(&e, "problems/t.cg:2:13: error[dgcs::unreadable_urdf]: cannot read URDF problems/panda/nope.urdf");
}

#[test]
fn frame_alias_must_name_a_link() {
    let src = with("").replace(
        "frame gripper = \"panda_hand_tcp\" }\nmobile",
        "frame gripper = \"panda_hand_tpc\" }\nmobile",
    );
    let e = errors(&src);
    assert_eq!(
        e,
        "problems/t.cg:2:50: error[dgcs::unknown_frame]: robot `panda` has no link `panda_hand_tpc`\n  help: did you mean `panda_hand_tcp`?\n"
    );
}

#[test]
fn constraint_on_scene_values_only() {
    let e = errors(&with("constraint s: box.size.x <= 0.3"));
    assert_starts(
        &e,
        "problems/t.cg:13:1: error[dgcs::no_variables]: constraint `s` depends on no variable",
    );
}

#[test]
fn expression_that_is_not_a_constraint() {
    let e = errors(&with("constraint n: p.z + 1"));
    assert_starts(&e, "problems/t.cg:13:15: error[dgcs::not_a_constraint]");
    let e = errors(&with("constraint n: grap(box, t)"));
    assert_contains(&e, "13:15: error[dgcs::unknown_name]: unknown constraint kind `grap`\n  help: did you mean `grasp`?");
}

#[test]
fn several_errors_in_one_run_in_source_order() {
    let e = errors(&with(
        "constraint a: joint_limits(qq)\nconstraint b: grasp(bx, t)\nconstraint c: p.pos == [1, 2]",
    ));
    let lines: Vec<&str> = e.lines().filter(|l| l.contains("error[")).collect();
    assert_eq!(lines.len(), 3, "{e}");
    assert!(lines[0].contains("13:28"), "{e}");
    assert!(lines[1].contains("14:21"), "{e}");
    assert!(lines[2].contains("15:1"), "{e}");
}

#[test]
fn miette_report_shows_file_line_col_and_label() {
    let err = compile(&with("constraint k: panda.gripper(q) * t == bx.start")).unwrap_err();
    let report = dgcs::diagnostics::report(&err);
    let mut out = String::new();
    miette::GraphicalReportHandler::new_themed(miette::GraphicalTheme::unicode_nocolor())
        .render_report(&mut out, report.as_ref())
        .unwrap();
    assert!(out.contains("[problems/t.cg:13:39]"), "{out}");
    assert!(out.contains("not a known name"), "{out}");
    assert!(out.contains("did you mean `box`?"), "{out}");
}

// ---------------------------------------------------------------- robustness

fn problem_texts() -> Vec<Vec<u8>> {
    ["pick_place.cg", "handover.cg", "assembly.cg"]
        .iter()
        .map(|n| std::fs::read(problem_path(n)).unwrap())
        .collect()
}

/// Compiles bytes as a file with the robot models beside it (so URDF paths resolve); it must
/// not panic, and a failure must render and name the file.
fn compile_bytes(bytes: &[u8]) {
    let dir = tempfile::tempdir().unwrap();
    let panda = dir.path().join("panda");
    std::fs::create_dir(&panda).unwrap();
    for f in ["panda.urdf", "mobile_panda.urdf"] {
        std::fs::copy(problem_path("panda").join(f), panda.join(f)).unwrap();
    }
    let file = dir.path().join("case.cg");
    std::fs::write(&file, bytes).unwrap();
    if let Err(e) = compile_file(&file) {
        let text = render_plain(&e);
        assert!(text.contains("case.cg"), "{text}");
        let _ = format!("{:?}", dgcs::diagnostics::report(&e));
    }
}

#[derive(Debug, Clone)]
enum Mutation {
    Flip { at: usize, bit: u8 },
    Truncate { at: usize },
    Delete { at: usize, len: usize },
    Insert { at: usize, byte: u8 },
    Duplicate { at: usize, len: usize },
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        (any::<usize>(), 0u8..8).prop_map(|(at, bit)| Mutation::Flip { at, bit }),
        any::<usize>().prop_map(|at| Mutation::Truncate { at }),
        (any::<usize>(), 1usize..40).prop_map(|(at, len)| Mutation::Delete { at, len }),
        (any::<usize>(), any::<u8>()).prop_map(|(at, byte)| Mutation::Insert { at, byte }),
        (any::<usize>(), 1usize..40).prop_map(|(at, len)| Mutation::Duplicate { at, len }),
    ]
}

fn apply(bytes: &mut Vec<u8>, m: &Mutation) {
    let n = bytes.len().max(1);
    match *m {
        Mutation::Flip { at, bit } => {
            if !bytes.is_empty() {
                bytes[at % n] ^= 1 << bit;
            }
        }
        Mutation::Truncate { at } => bytes.truncate(at % n),
        Mutation::Delete { at, len } => {
            let a = at % n;
            let b = (a + len).min(bytes.len());
            bytes.drain(a.min(bytes.len())..b);
        }
        Mutation::Insert { at, byte } => bytes.insert((at % n).min(bytes.len()), byte),
        Mutation::Duplicate { at, len } => {
            let a = (at % n).min(bytes.len());
            let b = (a + len).min(bytes.len());
            let piece = bytes[a..b].to_vec();
            bytes.splice(a..a, piece);
        }
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        compile_bytes(&bytes);
    }

    #[test]
    fn arbitrary_text_never_panics(text in "[a-z_(){}\\[\\],.:=<>+*/ \n\"0-9-]{0,300}") {
        let _ = compile(&text);
    }

    #[test]
    fn mutated_problem_files_never_panic(
        which in 0usize..3,
        mutations in proptest::collection::vec(mutation(), 1..6),
    ) {
        let mut bytes = problem_texts()[which].clone();
        for m in &mutations {
            apply(&mut bytes, m);
        }
        compile_bytes(&bytes);
    }
}

#[test]
fn deep_nesting_and_long_chains_are_errors_not_crashes() {
    let deep = format!(
        "{}constraint c: {}p.z{} == 1",
        HEADER,
        "(".repeat(100_000),
        ")".repeat(100_000)
    );
    assert!(errors(&deep).contains("nested deeper"));
    let long = format!(
        "{}constraint c: p.z{} == 1",
        HEADER,
        " + p.z".repeat(50_000)
    );
    assert!(errors(&long).contains("expression too long"));
    let negs = format!("{}constraint c: {}p.z == 1", HEADER, "-".repeat(50_000));
    assert!(errors(&negs).contains("expression too long"));
}

#[test]
fn compile_json_reports_each_factors_module_sizes() {
    let file = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("problems/pick_place.cg");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_dgcs"))
        .args(["compile", "--json"])
        .arg(&file)
        .output()
        .unwrap();
    assert!(out.status.success());
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let factors = json["factors"].as_array().unwrap();
    let modules = json["modules"].as_array().unwrap();
    assert_eq!(modules.len(), factors.len());
    // the networks read each SE3 variable as position and rotation matrix (12 numbers):
    // p and t are SE3, q1 and q2 joint vectors; q1 and q2 also read the gripper pose that
    // pick and put_down require (a frame target, 12 more)
    let width =
        |key: &str| -> Vec<u64> { modules.iter().map(|m| m[key].as_u64().unwrap()).collect() };
    assert_eq!(
        width("conditioning"),
        [0, 12, 24, 36],
        "p, t|p, q1|t, q2|t,p"
    );
    let read_outputs = [12, 12, 7, 7];
    for ((f, m), out) in factors.iter().zip(modules).zip(read_outputs) {
        assert_eq!(m["generator_out"], f["output_dim"]);
        assert!(m["conditioning"].as_u64() >= f["conditioning_dim"].as_u64());
        let critic_in =
            out + m["conditioning"].as_u64().unwrap() + m["embedding"].as_u64().unwrap();
        assert_eq!(m["critic_in"].as_u64().unwrap(), critic_in);
        let channels = f["image_channels"].as_array().unwrap().len() as u64;
        assert_eq!(m["image_channels"].as_u64().unwrap(), channels);
        let gin = m["noise"].as_u64().unwrap()
            + m["conditioning"].as_u64().unwrap()
            + m["embedding"].as_u64().unwrap();
        assert_eq!(m["generator_in"].as_u64().unwrap(), gin);
    }
}

/// A closed output pipe (`dgcs compile F | head -1`) ends the process quietly: no panic
/// message, no Rust panic exit code.
#[test]
fn closed_stdout_pipe_does_not_panic() {
    use std::process::Stdio;
    let mut child = Command::new(env!("CARGO_BIN_EXE_dgcs"))
        .args(["compile", "--json"])
        .arg(problem_path("handover.cg"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("dgcs runs");
    // close the read end before dgcs writes anything
    drop(child.stdout.take());
    let out = child.wait_with_output().expect("dgcs ends");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert!(!stderr.contains("Broken pipe"), "{stderr}");
    assert_ne!(out.status.code(), Some(101), "{stderr}");
}

/// A `collision_free` that keeps a placed object a margin off the table contradicts the
/// `place` that rests it there (issue 12's trap): an error naming both, with both places.
#[test]
fn resting_contact_with_a_margin_is_an_error_naming_both_constraints() {
    let e = errors(&with(
        "constraint place_box: place(box at p, goal)\n\
         constraint lifted: collision_free(box at p, obstacles, table, margin = 1 cm)",
    ));
    assert_starts(
        &e,
        "problems/t.cg:14:1: error[dgcs::resting_contact]: `lifted` keeps `box` 0.01 m away \
         from the table, but `place_box` puts it on the table",
    );
    assert_contains(&e, "help: an object resting on the table touches it");
    // the place constraint is the diagnostic's second location
    let Err(err) = compile(&with(
        "constraint place_box: place(box at p, goal)\n\
         constraint lifted: collision_free(box at p, obstacles, table, margin = 1 cm)",
    )) else {
        panic!("compiled")
    };
    let (_, _, diags) = dgcs::diagnostics::diagnose(&err);
    let (span, label) = diags[0].secondary.clone().expect("a second location");
    assert_eq!(label, "puts it on the table here");
    assert!(span.start < diags[0].span.unwrap().start);
    // without the table, or with no margin, the same bodies are fine
    for ok in [
        "constraint lifted: collision_free(box at p, obstacles, margin = 1 cm)",
        "constraint lifted: collision_free(box at p, obstacles, table)",
    ] {
        let src = with(&format!(
            "constraint place_box: place(box at p, goal)\n{ok}"
        ));
        assert!(compile(&src).is_ok(), "{ok}");
    }
}

#[test]
fn image_channels_show_the_named_entities_or_the_one_the_factor_handles() {
    let src = r#"scene "s.yaml"
robot panda "panda/panda.urdf" { frame gripper = "panda_hand_tcp" }
table table
object box_a, box_b
region goal_a, goal_b
obstacles obstacles
var pa, t: SE3
var q: joints(panda)
constraint place_a: place(box_a at pa, goal_a)
constraint hold: grasp(box_b, t)
constraint pick: panda.gripper(q) * t == box_b.start
sample pa image (depth, goal, start)
sample t given (pa) image (start(box_a, box_b), goal(goal_b))
sample q given (t) image (depth, start, goal)
"#;
    let plan = compile(src).unwrap();
    let json = plan.to_json();
    let shows = |i: usize| json["factors"][i]["image_shows"].clone();
    // pa: `place` names goal_a; nothing names one object's start, so start shows both
    assert_eq!(shows(0), serde_json::json!({"goal": ["goal_a"]}));
    // t: both objects named (every object: no narrowing), goal_b named
    assert_eq!(shows(1), serde_json::json!({"goal": ["goal_b"]}));
    // q: the grasp's and the pick's box_b; no place, so goal shows both regions
    assert_eq!(shows(2), serde_json::json!({"start": ["box_b"]}));
    assert_contains(
        &plan.summary(),
        "sample t given (pa) image (start, goal(goal_b))",
    );

    let bad = src.replace(
        "image (depth, start, goal)\n",
        "image (depth(box_a), start(goal_a))\n",
    );
    let e = errors(&bad);
    assert_contains(&e, "only `start` and `goal` take entities");
    assert_contains(
        &e,
        "t.cg:14:47: error[dgcs::wrong_argument_type]: wrong argument for `start`: expected an \
         object, found `goal_a`, a region",
    );
}

// ---------------------------------------------------------------- place supports, faces, axis

#[test]
fn place_lowers_its_support_face_and_margin() {
    let src = with(
        "object base\n\
         constraint a: place(box at p, goal)\n\
         constraint b: place(box at p, goal, face = +y, margin = 5 mm)\n\
         constraint c: place(box at p, on = base, face = -x)",
    );
    let plan = compile(&src).unwrap();
    let kinds: Vec<&ConstraintKind> = plan.problem.constraints.iter().map(|c| &c.kind).collect();
    let (goal, base) = (
        plan.problem.entity("goal").unwrap(),
        plan.problem.entity("base").unwrap(),
    );
    let face = |axis, positive| Face { axis, positive };
    let place = |support, face, margin| ConstraintKind::Place {
        pose: 0,
        object: plan.problem.entity("box").unwrap(),
        support,
        face,
        margin,
    };
    assert_eq!(
        *kinds[0],
        place(Support::Region { region: goal }, Face::BOTTOM, 0.0)
    );
    assert_eq!(
        *kinds[1],
        place(Support::Region { region: goal }, face(1, true), 0.005)
    );
    assert_eq!(
        *kinds[2],
        place(
            Support::Object {
                object: base,
                at: None
            },
            face(0, false),
            0.0
        )
    );
    // the rows follow the face and the support
    let f = dgcs::features::Features::load(&plan.problem).unwrap();
    let labels = |c: usize| -> Vec<String> { f.rows(c).iter().map(|r| r.label.clone()).collect() };
    assert_eq!(
        labels(0)[..4],
        ["upright x", "upright y", "on table", "in region +x"]
    );
    assert_eq!(
        labels(1)[..4],
        [
            "+y face down x",
            "+y face down y",
            "on table",
            "in region +x"
        ]
    );
    assert_eq!(labels(2)[2..4], ["on base", "on base +x"]);
}

#[test]
fn place_with_an_unknown_face_is_an_error() {
    let e = errors(&with("constraint a: place(box at p, goal, face = +w)"));
    insta::assert_snapshot!("place_unknown_face", e);
    let e = errors(&with("constraint a: place(box at p, goal, face = 2)"));
    assert_contains(
        &e,
        "13:44: error[dgcs::unknown_name]: unknown face `(an expression)`",
    );
}

#[test]
fn place_on_a_region_or_a_robot_is_an_error() {
    let e = errors(&with("constraint a: place(box at p, on = goal)"));
    insta::assert_snapshot!("place_on_a_region", e);
    let e = errors(&with("constraint a: place(box at p, on = panda)"));
    assert_contains(
        &e,
        "13:36: error[dgcs::wrong_argument_type]: wrong argument for `place`",
    );
}

#[test]
fn place_on_itself_is_an_error() {
    let e = errors(&with("constraint a: place(box at p, on = box)"));
    insta::assert_snapshot!("place_on_itself", e);
}

#[test]
fn place_needs_exactly_one_support_and_known_options() {
    let e = errors(&with(
        "object base\nconstraint a: place(box at p, goal, on = base)",
    ));
    insta::assert_snapshot!("place_two_supports", e);
    let e = errors(&with("constraint a: place(box at p)"));
    insta::assert_snapshot!("place_no_support", e);
    let e = errors(&with("constraint a: place(box at p, goal, magrin = 1 cm)"));
    insta::assert_snapshot!("place_unknown_option", e);
    let e = errors(&with("constraint a: place(box at p, goal, margin = -1 cm)"));
    assert_contains(&e, "the margin must be a non-negative number");
    let e = errors(&with(
        "constraint a: place(box at p, goal, face = x, face = y)",
    ));
    assert_contains(&e, "`face` is given twice");
}

#[test]
fn above_lowers_its_region_clearance_and_margin() {
    let src = with(
        "constraint a: above(box at p, goal)\n\
         constraint b: above(box at p, goal, margin = 5 mm, clearance = 10 cm)",
    );
    let plan = compile(&src).unwrap();
    let above = |clearance, margin| ConstraintKind::Above {
        pose: 0,
        object: plan.problem.entity("box").unwrap(),
        region: plan.problem.entity("goal").unwrap(),
        clearance,
        margin,
    };
    assert_eq!(plan.problem.constraints[0].kind, above(0.0, 0.0));
    assert_eq!(plan.problem.constraints[1].kind, above(0.1, 0.005));
    assert_eq!(plan.problem.constraints[1].kind.senses(), [Sense::Ineq]);
    let json = plan.to_json();
    assert_eq!(json["constraints"][1]["kind"], "above");
    assert_eq!(json["constraints"][1]["definition"]["clearance"], 0.1);
}

#[test]
fn above_needs_an_object_at_a_pose_a_region_and_known_options() {
    let e = errors(&with(
        "constraint a: above(box at p, goal, clearence = 1 cm)",
    ));
    insta::assert_snapshot!("above_unknown_option", e);
    let e = errors(&with("constraint a: above(box at p)"));
    insta::assert_snapshot!("above_no_region", e);
    let e = errors(&with("constraint a: above(box at p, box)"));
    assert_contains(&e, "wrong argument for `above`: expected a region");
    let e = errors(&with("constraint a: above(box, goal)"));
    assert_contains(&e, "expected `object at p` with p an SE3 variable");
    let e = errors(&with(
        "constraint a: above(box at p, goal, clearance = -1 cm)",
    ));
    assert_contains(&e, "the clearance must be a non-negative number");
    let e = errors(&with(
        "constraint a: above(box at p, goal, margin = 1 cm, margin = 2 cm)",
    ));
    assert_contains(&e, "`margin` is given twice");
}

/// Resting on another object is a contact too: a margin between them is a contradiction.
#[test]
fn resting_contact_on_a_support_object_is_an_error() {
    let e = errors(&with(
        "object base\n\
         constraint stack: place(box at p, on = base)\n\
         constraint apart: collision_free(box at p, base, margin = 1 cm)",
    ));
    insta::assert_snapshot!("resting_contact_on_an_object", e);
    // the table is not its support, so a margin to the table is fine
    let src = with(
        "object base\n\
         constraint stack: place(box at p, on = base)\n\
         constraint apart: collision_free(box at p, table, margin = 1 cm)",
    );
    assert!(compile(&src).is_ok());
}

/// `on = base at pb` rests on base where pb puts it: the constraint reads pb, so it is
/// attached to whichever of p and pb is sampled last, and the backing-up and the data read
/// it as one of its variables.
#[test]
fn place_on_a_moved_object_reads_its_pose_variable() {
    for (order, last) in [("sample pb\n", "p"), ("", "pb")] {
        let tail = if order.is_empty() {
            "sample pb given (p)\n"
        } else {
            ""
        };
        let src = format!(
            "{HEADER}object base\nvar pb: SE3\n{order}\
             constraint a: place(box at p, on = base at pb, margin = 5 mm)\n{SAMPLERS}{tail}"
        );
        let plan = compile(&src).unwrap();
        let (p, pb) = (
            plan.problem.variable("p").unwrap(),
            plan.problem.variable("pb").unwrap(),
        );
        let c = &plan.problem.constraints[0];
        assert_eq!(
            c.kind,
            ConstraintKind::Place {
                pose: p,
                object: plan.problem.entity("box").unwrap(),
                support: Support::Object {
                    object: plan.problem.entity("base").unwrap(),
                    at: Some(pb),
                },
                face: Face::BOTTOM,
                margin: 0.005,
            }
        );
        assert_eq!(c.variables, [p, pb]);
        let f = plan.factor_of_constraint(0).unwrap();
        let last = plan.problem.variable(last).unwrap();
        assert_eq!(plan.factors[f].outputs, [last], "{order:?}");
        // the plan JSON names the variable of the support
        let json = plan.to_json();
        assert_eq!(
            json["constraints"][0]["variables"],
            serde_json::json!(["p", "pb"])
        );
        assert_eq!(json["constraints"][0]["definition"]["support"]["at"], pb);
        // the image's start mask does not show base's start for the moved support
        assert!(json["factors"][f]["image_shows"].is_null(), "{json}");
    }
}

#[test]
fn place_on_a_moved_object_needs_an_se3_variable_of_its_own() {
    let src = |on: &str| {
        format!(
            "{HEADER}object base\nvar pb: SE3\nsample pb\n\
             constraint a: place(box at p, {on})\n{SAMPLERS}"
        )
    };
    // base at `q` (joints), at an unknown name, at the placed object's own pose
    insta::assert_snapshot!("place_on_at_not_se3", errors(&src("on = base at q")));
    insta::assert_snapshot!("place_on_at_unknown", errors(&src("on = base at pc")));
    insta::assert_snapshot!("place_on_at_own_pose", errors(&src("on = base at p")));
    // `at` after an option other than `on`
    insta::assert_snapshot!(
        "place_at_after_face",
        errors(&src("on = base, face = y at pb"))
    );
    insta::assert_snapshot!(
        "place_on_at_an_expression",
        errors(&src("on = base at pb.pos"))
    );
    let e = errors(&src("on = goal at pb"));
    assert_contains(
        &e,
        "t.cg:16:36: error[dgcs::wrong_argument_type]: wrong argument for `place`: expected an \
         object, found `goal`, a region",
    );
    let e = errors(&src("on = box at pb"));
    assert_contains(&e, "`box` cannot rest on itself");
}

/// Resting on a moved object is a contact with it at that pose: a margin between the two is
/// a contradiction; the same object at its start (where it no longer is) may keep one.
#[test]
fn resting_contact_on_a_moved_object_is_an_error() {
    let src = |free: &str| {
        format!(
            "{HEADER}object base\nvar pb: SE3\nsample pb\n\
             constraint stack: place(box at p, on = base at pb)\n\
             constraint apart: collision_free({free}, margin = 1 cm)\n{SAMPLERS}"
        )
    };
    insta::assert_snapshot!(
        "resting_contact_on_a_moved_object",
        errors(&src("box at p, base at pb, obstacles"))
    );
    for ok in ["box at p, base, obstacles", "box at p, obstacles, table"] {
        assert!(compile(&src(ok)).is_ok(), "{ok}");
    }
    // with `on = base` (its start), the moved base is not the support
    let start = src("box at p, base at pb").replace("on = base at pb", "on = base");
    assert!(compile(&start).is_ok());
}

/// A module trained for `on = base` (base at its start) is not one for `on = base at pb`:
/// the support's variable is part of the factor's signature.
#[test]
fn module_signatures_tell_a_moved_support_from_a_start_one() {
    use dgcs::learn::signature::{factor_signature, RobotIdentity};
    let sig = |on: &str| {
        let src = format!(
            "{HEADER}object base\nvar pb: SE3\nsample pb\n\
             constraint a: place(box at p, {on})\n{SAMPLERS}"
        );
        let plan = compile(&src).unwrap();
        let robots = RobotIdentity::of_problem(&plan.problem).unwrap();
        let p = plan.problem.variable("p").unwrap();
        let f = plan.factor_of_variable(p).unwrap();
        let given = plan.factors[f].conditioning.clone();
        factor_signature(&plan, &robots, f, &given)
    };
    let (start, moved) = (sig("on = base"), sig("on = base at pb"));
    assert_ne!(start.hash, moved.hash);
    // pb is read from upstream (the factor of p is not conditioned on it)
    assert!(
        moved.value.to_string().contains("\"at\":\"upstream0\""),
        "{}",
        moved.value
    );
    assert!(
        !start.value.to_string().contains("\"at\""),
        "{}",
        start.value
    );
}

#[test]
fn axis_lowers_to_a_vector_with_components() {
    let src = with(
        "constraint a: axis(p, y).z <= 0\n\
         constraint b: dot(axis(p, z), axis(box.start, x)) == 0\n\
         constraint c: [axis(t, x).x, axis(t, x).y] == [0, 0]",
    );
    let plan = compile(&src).unwrap();
    let rows: Vec<usize> = plan
        .problem
        .constraints
        .iter()
        .map(|c| match &c.kind {
            ConstraintKind::Algebraic { lhs, .. } => lhs.dim(),
            other => panic!("{other:?}"),
        })
        .collect();
    assert_eq!(rows, [1, 1, 2]);
    let e = errors(&with("constraint a: axis(p, w).x == 0"));
    insta::assert_snapshot!("axis_bad_axis", e);
    let e = errors(&with("constraint a: axis(box.size, z).z == 1"));
    insta::assert_snapshot!("axis_of_a_vector", e);
    let e = errors(&with("constraint a: axis(p, y).w == 0"));
    assert_contains(&e, "unknown field `w` of a vector");
}

// ---------------------------------------------------------------- pose terms and literals

#[test]
fn pose_terms_of_any_kind_lower_to_pose_coordinates() {
    use dgcs::check::problem::{Expr, PoseExpr, PosePart};
    let src = with(
        "constraint a: [axis(panda.gripper(q), z).x, axis(panda.gripper(q), z).y] == [0, 0]\n\
         constraint b: (panda.gripper(q) * t).pos == [0.1, 0.2, 0.3]\n\
         constraint c: left.gripper(lq, r).z >= 10 cm\n\
         constraint d: axis(r, x).y <= 0.5",
    );
    let plan = compile(&src).unwrap();
    let lhs = |c: usize| match &plan.problem.constraints[c].kind {
        ConstraintKind::Algebraic { lhs, rhs, .. } => (lhs.clone(), rhs.clone()),
        other => panic!("{other:?}"),
    };
    let gripper = PoseExpr::Frame {
        robot: 0,
        link: "panda_hand_tcp".into(),
        q: plan.problem.variable("q").unwrap(),
        base: None,
    };
    let coordinate = |pose: &PoseExpr, of, row| Expr::PoseCoordinate {
        pose: pose.clone(),
        of,
        row,
    };
    let (a, _) = lhs(0);
    assert_eq!(
        a,
        Expr::Vector {
            items: vec![
                coordinate(&gripper, PosePart::AxisZ, 0),
                coordinate(&gripper, PosePart::AxisZ, 1)
            ]
        }
    );
    let held = PoseExpr::Compose {
        a: Box::new(gripper.clone()),
        b: Box::new(PoseExpr::Var {
            var: plan.problem.variable("t").unwrap(),
        }),
    };
    let (b, _) = lhs(1);
    let want: Vec<Expr> = (0..3)
        .map(|row| coordinate(&held, PosePart::Position, row))
        .collect();
    assert_eq!(b, Expr::Vector { items: want });
    // `>=` swaps the sides: the frame's height is the right-hand side
    let (_, c) = lhs(2);
    assert!(
        matches!(
            &c,
            Expr::PoseCoordinate {
                pose: PoseExpr::Frame { base: Some(_), .. },
                of: PosePart::Position,
                row: 2
            }
        ),
        "{c:?}"
    );
    let (d, _) = lhs(3);
    assert!(
        matches!(
            &d,
            Expr::PoseCoordinate {
                pose: PoseExpr::Var { .. },
                of: PosePart::AxisX,
                row: 1
            }
        ),
        "{d:?}"
    );
    // the constraints depend on the frames' variables
    let vars = |c: usize| plan.problem.constraints[c].variables.clone();
    let (q, t, r, lq) = (
        plan.problem.variable("q").unwrap(),
        plan.problem.variable("t").unwrap(),
        plan.problem.variable("r").unwrap(),
        plan.problem.variable("lq").unwrap(),
    );
    assert_eq!(vars(0), [q]);
    assert_eq!(vars(1), [q, t]);
    assert_eq!(vars(2), [lq, r]);
    assert_eq!(vars(3), [r]);
}

#[test]
fn pose_literals_lower_with_units_and_fold_inside_expressions() {
    use dgcs::check::problem::{Expr, PoseExpr};
    use std::f64::consts::PI;
    let src = with(
        "constraint a: panda.gripper(q) == pose(0.4, -5 cm, 30 cm, 180 deg, 0, -3.141592653589793 rad)\n\
         constraint b: dot(axis(p, x), axis(pose(0, 0, 0, 0, 0, 90 deg), x)) == 0\n\
         constraint c: p.pos == pose(1, 2 mm, 0.5 + 0.25, 0, 0, 0).pos",
    );
    let plan = compile(&src).unwrap();
    let ConstraintKind::Pose { rhs, .. } = &plan.problem.constraints[0].kind else {
        panic!("not a pose equality")
    };
    let PoseExpr::Literal { position, rpy } = rhs else {
        panic!("{rhs:?}")
    };
    assert_eq!(*position, [0.4, -0.05, 0.3]);
    assert!((rpy[0] - PI).abs() < 1e-15 && rpy[1] == 0.0 && (rpy[2] + PI).abs() < 1e-15);
    // a literal's axis and position are constants
    let consts = |e: &Expr| -> Vec<f64> {
        let Expr::Vector { items } = e else {
            panic!("{e:?}")
        };
        items
            .iter()
            .map(|i| match i {
                Expr::Const { value } => *value,
                other => panic!("{other:?}"),
            })
            .collect()
    };
    let ConstraintKind::Algebraic { lhs, .. } = &plan.problem.constraints[1].kind else {
        panic!("not algebraic")
    };
    let Expr::Call { args, .. } = lhs else {
        panic!("{lhs:?}")
    };
    let yaw = consts(&args[1]);
    assert!(yaw[0].abs() < 1e-15 && (yaw[1] - 1.0).abs() < 1e-15 && yaw[2] == 0.0);
    let ConstraintKind::Algebraic { rhs, .. } = &plan.problem.constraints[2].kind else {
        panic!("not algebraic")
    };
    assert_eq!(consts(rhs), [1.0, 0.002, 0.75]);
    // the literal's values are part of the plan, so of its hash
    let moved = compile(&src.replace("30 cm, 180 deg", "31 cm, 180 deg")).unwrap();
    assert_ne!(plan.hash(), moved.hash());
}

#[test]
fn bad_pose_literals_are_errors() {
    let e = errors(&with("constraint a: panda.gripper(q) == pose(0.4, 0, 0.3)"));
    insta::assert_snapshot!("pose_literal_arity", e);
    let e = errors(&with(
        "constraint a: panda.gripper(q) == pose(p.x, 0, 0.3, 0, 0, 0)",
    ));
    insta::assert_snapshot!("pose_literal_not_constant", e);
    let e = errors(&with(
        "constraint a: panda.gripper(q) == pose(0, 0, 10 deg, 0, 5 cm, 0)",
    ));
    assert_contains(
        &e,
        "13:46: error[dgcs::wrong_argument_type]: wrong argument for `pose`: argument 3 (`z`) is a length, so its unit must be one too",
    );
    assert_contains(&e, "argument 5 (`pitch`) is an angle");
    let e = errors(&with(
        "constraint a: panda.gripper(q) == pose(1 / 0, 0, 0, 0, 0, 0)",
    ));
    assert_contains(&e, "argument 1 (`x`) is not a finite number (inf)");
    let e = errors(&with(
        "constraint a: panda.gripper(q) <= pose(0, 0, 0, 0, 0, 0)",
    ));
    assert_contains(&e, "error[dgcs::type_mismatch]");
    let e = errors(&with("constraint a: panda.gripper(q).qw == 1"));
    assert_contains(&e, "unknown field `qw` of a pose term");
}

/// Module reuse matches factors by signature: a factor holding the box at another literal
/// pose is another factor.
#[test]
fn module_signatures_include_pose_literal_values() {
    use dgcs::learn::signature::{factor_signature, RobotIdentity};
    let src = |z: &str| {
        with(&format!(
            "constraint g: grasp(box, t)\nconstraint show: panda.gripper(q) * t == pose(0.4, 0, {z}, 0, 0, 0)"
        ))
    };
    let sig = |z: &str| {
        let plan = compile(&src(z)).unwrap();
        let robots = RobotIdentity::of_problem(&plan.problem).unwrap();
        let q = plan.problem.variable("q").unwrap();
        let f = plan
            .factors
            .iter()
            .position(|f| f.outputs.contains(&q))
            .unwrap();
        let given = plan.factors[f].conditioning.clone();
        factor_signature(&plan, &robots, f, &given)
    };
    let (a, b, c) = (sig("0.3"), sig("30 cm"), sig("0.35"));
    assert_eq!(a.hash, b.hash);
    assert_ne!(a.hash, c.hash);
    assert!(
        a.value.to_string().contains("\"position\":[0.4,0.0,0.3]"),
        "{}",
        a.value
    );
}
