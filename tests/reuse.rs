//! Module reuse: factor signatures (equal under renaming and reordering, different under
//! every change of what a module must learn), the library round trip, and zero-shot
//! sampling of a problem from library modules alone.

use std::path::{Path, PathBuf};

use dgcs::learn::signature::{factor_signature, given_orders, RobotIdentity};

mod common;
use common::{dgcs, ok};

fn root() -> &'static Path {
    Path::new(env!("CARGO_MANIFEST_DIR"))
}

fn compile(path: &Path) -> dgcs::graph::Plan {
    dgcs::compile_file(path).unwrap_or_else(|e| panic!("{}: {e:?}", path.display()))
}

/// The declared-order signature hash of every factor.
fn declared(plan: &dgcs::graph::Plan) -> Vec<String> {
    let robots = RobotIdentity::of_problem(&plan.problem).unwrap();
    (0..plan.factors.len())
        .map(|i| factor_signature(plan, &robots, i, &plan.factors[i].conditioning).hash)
        .collect()
}

/// For factor `i` of `plan`, the conditioning orders whose signature hash is `hash`.
fn matching_orders(plan: &dgcs::graph::Plan, i: usize, hash: &str) -> Vec<Vec<String>> {
    let robots = RobotIdentity::of_problem(&plan.problem).unwrap();
    given_orders(&plan.factors[i].conditioning)
        .into_iter()
        .filter(|o| factor_signature(plan, &robots, i, o).hash == hash)
        .map(|o| {
            o.iter()
                .map(|&v| plan.problem.variables[v].name.clone())
                .collect()
        })
        .collect()
}

#[test]
fn a_renamed_and_reordered_copy_has_the_signatures_of_pick_and_place() {
    let original = compile(&root().join("problems/pick_place.cg"));
    let renamed = compile(&root().join("tests/reuse_support/renamed_pick_place.cg"));
    let want = declared(&original);
    assert_eq!(want.len(), 4);
    let orders: Vec<Vec<Vec<String>>> = (0..4)
        .map(|i| matching_orders(&renamed, i, &want[i]))
        .collect();
    assert_eq!(orders[0], [Vec::<String>::new()]);
    assert_eq!(orders[1], [["spot"]]);
    assert_eq!(orders[2], [["hold"]]);
    // q2 | t, p: the copy declares (spot, hold); the module reads (hold, spot)
    assert_eq!(orders[3], [["hold", "spot"]]);
    // and factors of different jobs never share a signature
    let mut unique = want.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), 4);
}

/// The placed-object rule (docs/reuse.md): two_boxes' second pick and place draw box_a at
/// pa in their obstacle channel and avoid it. Their exact signatures name the placed object
/// and its pose's role, so they differ from pick-and-place's; without the placed object (out
/// of the image and of the collision constraints) they are pick-and-place's pick and place.
/// A placed body that the image does not draw is not relaxed.
#[test]
fn placed_obstacles_relax_to_the_module_trained_without_them() {
    use dgcs::learn::signature::relaxed_signature;
    let pp = compile(&root().join("problems/pick_place.cg"));
    let pp_sig = declared(&pp);
    let tb_path = root().join("problems/gallery/two_boxes.cg");
    let tb = compile(&tb_path);
    let robots = RobotIdentity::of_problem(&tb.problem).unwrap();
    let (q3, q4) = (6, 7);
    for (i, module) in [(q3, 2), (q4, 3)] {
        let f = &tb.factors[i];
        let exact = factor_signature(&tb, &robots, i, &f.conditioning);
        assert_ne!(exact.hash, pp_sig[module]);
        let placed: Vec<&serde_json::Value> = exact.value["channels"]["obstacles"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|v| v.get("placed").is_some())
            .collect();
        assert_eq!(placed.len(), 1, "{}", exact.value);
        // pa is sampled before but not read by the module: an upstream role
        assert_eq!(placed[0]["at"], "upstream0", "{}", exact.value);
        let matched: Vec<_> = given_orders(&f.conditioning)
            .into_iter()
            .map(|o| relaxed_signature(&tb, &robots, i, &o))
            .filter(|s| s.hash == pp_sig[module])
            .collect();
        assert_eq!(matched.len(), 1, "factor {i}");
        assert_eq!(matched[0].placed_dropped, ["box_a at pa"]);
        assert!(matched[0].dropped.is_empty());
    }
    // the same problem without `obstacles(box_a at pa)` on q3's line: box_a at pa is still
    // a collision body of q3, but no longer drawn, so it stays in the relaxed signature
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(&tb_path).unwrap();
    let edited = text.replace(
        "image (depth, start, obstacles(box_a at pa))",
        "image (depth, start, obstacles)",
    );
    assert_ne!(edited, text);
    let gallery = dir.path().join("gallery");
    std::fs::create_dir(&gallery).unwrap();
    std::fs::write(
        gallery.join("two_boxes.scene.yaml"),
        std::fs::read(root().join("problems/gallery/two_boxes.scene.yaml")).unwrap(),
    )
    .unwrap();
    let edited = edited.replace(
        "\"../panda/panda.urdf\"",
        &format!("\"{}\"", root().join("problems/panda/panda.urdf").display()),
    );
    std::fs::write(gallery.join("two_boxes.cg"), edited).unwrap();
    let undrawn = compile(&gallery.join("two_boxes.cg"));
    assert!(undrawn.factors[q3].placed.is_empty());
    let f = &undrawn.factors[q3];
    let relaxed = relaxed_signature(&undrawn, &robots, q3, &f.conditioning);
    assert_ne!(relaxed.hash, pp_sig[2]);
    assert!(relaxed.placed_dropped.is_empty());
}

/// pick_place.cg with `edit` applied, written to `dir` with absolute paths to its scene and
/// robot (the robot file given by `urdf`).
fn variant(dir: &Path, name: &str, urdf: &Path, edit: impl Fn(String) -> String) -> PathBuf {
    let text = std::fs::read_to_string(root().join("problems/pick_place.cg")).unwrap();
    let scene = root().join("problems/pick_place.scene.yaml");
    let text = text
        .replace(
            "scene \"pick_place.scene.yaml\"",
            &format!("scene \"{}\"", scene.display()),
        )
        .replace("\"panda/panda.urdf\"", &format!("\"{}\"", urdf.display()));
    let text = edit(text);
    let path = dir.join(format!("{name}.cg"));
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn every_change_of_what_a_module_learns_breaks_its_signature() {
    let dir = tempfile::tempdir().unwrap();
    let panda = root().join("problems/panda/panda.urdf");
    let base = declared(&compile(&variant(dir.path(), "same", &panda, |t| t)));
    assert_eq!(
        base,
        declared(&compile(&root().join("problems/pick_place.cg")))
    );
    // another robot: the same URDF with one more comment is another file content
    let other_urdf = dir.path().join("arm.urdf");
    let mut bytes = std::fs::read(&panda).unwrap();
    bytes.extend_from_slice(b"\n<!-- edited -->\n");
    std::fs::write(&other_urdf, bytes).unwrap();
    std::fs::copy(
        root().join("problems/panda/panda.spheres.yaml"),
        dir.path().join("arm.spheres.yaml"),
    )
    .unwrap();
    type Edit = Box<dyn Fn(String) -> String>;
    let cases: Vec<(&str, PathBuf, Edit, Vec<usize>)> = vec![
        (
            "margin",
            panda.clone(),
            Box::new(|t: String| {
                t.replace(
                    "pick_free:  collision_free(panda(q1), obstacles, table, margin = 1 cm)",
                    "pick_free:  collision_free(panda(q1), obstacles, table, margin = 2 cm)",
                )
            }),
            vec![2],
        ),
        ("robot", other_urdf, Box::new(|t| t), vec![2, 3]),
        (
            "kind",
            panda.clone(),
            Box::new(|t: String| {
                t.replace(
                    "constraint place_box: place(box at p, goal)",
                    "constraint place_box: p.z == box.size.z / 2",
                )
            }),
            vec![0],
        ),
        (
            "channel",
            panda.clone(),
            Box::new(|t: String| {
                t.replace(
                    "sample t  given (p)      image (depth, start)",
                    "sample t  given (p)      image (depth)",
                )
            }),
            vec![1],
        ),
        (
            "conditioning",
            panda.clone(),
            Box::new(|t: String| {
                t.replace(
                    "sample q2 given (t, p)   image (depth, goal, obstacles)",
                    "sample q2 given (t)      image (depth, goal, obstacles)",
                )
            }),
            vec![3],
        ),
    ];
    for (name, urdf, edit, changed) in cases {
        let path = variant(dir.path(), name, &urdf, edit);
        if name != "robot" {
            let same = std::fs::read_to_string(dir.path().join("same.cg")).unwrap();
            assert_ne!(
                std::fs::read_to_string(&path).unwrap(),
                same,
                "{name}: edit applied"
            );
        }
        let got = declared(&compile(&path));
        let differ: Vec<usize> = (0..4).filter(|&i| got[i] != base[i]).collect();
        assert_eq!(differ, changed, "{name}");
    }
}

/// The first difference reported between two signatures is the one that explains the
/// others. side_by_side's left pick checks the arm against the other box and leaves the
/// obstacles to the right arm's pick; fixed_handover's checks the obstacles. That is a
/// constraint difference, and the renumbered entities of the image channels follow from it.
#[test]
fn the_first_difference_is_the_constraint_not_its_renumbered_channels() {
    // the factor that samples `output`
    let signature = |file: &str, output: &str| {
        let plan = compile(&root().join(file));
        let robots = RobotIdentity::of_problem(&plan.problem).unwrap();
        let i = plan
            .factors
            .iter()
            .position(|f| plan.problem.variables[f.outputs[0]].name == output)
            .unwrap_or_else(|| panic!("{file}: no factor of {output}"));
        factor_signature(&plan, &robots, i, &plan.factors[i].conditioning).value
    };
    let module = signature("problems/gallery/fixed_handover.cg", "q1");
    let here = signature("problems/gallery/side_by_side.cg", "q1");
    assert_ne!(module["channels"], here["channels"]);
    let d = dgcs::learn::signature::first_difference(&module, &here).unwrap();
    assert!(d.starts_with("constraints["), "{d}");
    assert!(d.contains("\"obstacles\" in the module"), "{d}");
    // equal signatures have no difference
    assert_eq!(dgcs::learn::signature::first_difference(&here, &here), None);
    // the closest of fixed_handover's modules to side_by_side's placement `pa` (which
    // matches none of them) is fixed_handover's placement, not a grasp with fewer fields
    let plan = compile(&root().join("problems/gallery/fixed_handover.cg"));
    let robots = RobotIdentity::of_problem(&plan.problem).unwrap();
    let pa = signature("problems/gallery/side_by_side.cg", "pa");
    let closest = (0..plan.factors.len())
        .min_by_key(|&i| {
            let m = factor_signature(&plan, &robots, i, &plan.factors[i].conditioning).value;
            dgcs::learn::signature::dissimilarity(&m, &pa)
        })
        .unwrap();
    let name = &plan.problem.variables[plan.factors[closest].outputs[0]].name;
    assert_eq!(name, "p");
    // and what sets them apart is the constraint one has and the other lacks (the module's
    // box_free; side_by_side checks its boxes when it samples pb), not the first entry that
    // the missing one shifts
    let p = factor_signature(&plan, &robots, closest, &plan.factors[closest].conditioning).value;
    let d = dgcs::learn::signature::first_difference(&p, &pa).unwrap();
    assert_eq!(d, "constraints: \"collision_free\" in the module, not here");
    // a constraint more, named by its kind rather than its expression tree: turn's
    // placement adds a quarter turn from the start to pick-and-place's
    let module = signature("problems/pick_place.cg", "p");
    let here = signature("problems/gallery/turn.cg", "p");
    let d = dgcs::learn::signature::first_difference(&module, &here).unwrap();
    assert_eq!(d, "constraints: \"algebraic\" (eq) here, not in the module");
}

/// `compile FILE --library LIB --json`, parsed.
fn compile_with_library(file: &str, lib: &str) -> serde_json::Value {
    let out = ok(dgcs(&["compile", file, "--library", lib, "--json"]));
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Raw seeds of `sample --raw --json`, per variable name.
fn raw_seeds(out: &std::process::Output) -> Vec<serde_json::Map<String, serde_json::Value>> {
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    v["seeds"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_object().unwrap().clone())
        .collect()
}

fn values(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

/// A tiny pick-and-place model goes into a library; the renamed copy is then sampled from
/// the library alone and gives exactly the seeds of the original model; a problem the
/// library covers only in part is refused by name, or seeded by Rand with `--fallback`;
/// training with the library trains only what it must; a corrupt entry names its file.
#[test]
fn library_round_trip_and_zero_shot_sampling() {
    let pp = root().join("problems/pick_place.cg");
    let renamed = root().join("tests/reuse_support/renamed_pick_place.cg");
    let partial = root().join("problems/reuse/handover_to_fixed.cg");
    let (pp, renamed, partial) = (
        pp.to_str().unwrap(),
        renamed.to_str().unwrap(),
        partial.to_str().unwrap(),
    );
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let (data, model, lib) = (p("data"), p("model"), p("lib"));
    ok(dgcs(&["data", pp, "--scenes", "8", "--out", &data]));
    // the module choice is off in this file's trainings: they compare learned modules with
    // their library copies (the choice has its own test, tests/learn.rs)
    ok(dgcs(&[
        "train",
        pp,
        "--data",
        &data,
        "--out",
        &model,
        "--steps",
        "3",
        "--quiet",
        "--choose-modules",
        "0",
    ]));
    ok(dgcs(&["library", "add", &model, "--library", &lib]));
    let again = ok(dgcs(&["library", "add", &model, "--library", &lib]));
    let text = String::from_utf8_lossy(&again.stdout);
    assert_eq!(text.matches("kept").count(), 4, "{text}");
    let list = ok(dgcs(&["library", "list", &lib, "--json"]));
    let v: serde_json::Value = serde_json::from_slice(&list.stdout).unwrap();
    let modules = v["modules"].as_array().unwrap();
    assert_eq!(modules.len(), 4);
    for m in modules {
        assert_eq!(m["provenance"]["problem"], "pick_place");
        assert_eq!(m["provenance"]["steps"], 3);
    }

    // two factors of one model with the same signature (two_boxes' grasps): one module
    let tb = root().join("problems/gallery/two_boxes.cg");
    let tb = tb.to_str().unwrap();
    let (tb_data, tb_model, tb_lib) = (p("tb_data"), p("tb_model"), p("tb_lib"));
    ok(dgcs(&["data", tb, "--scenes", "6", "--out", &tb_data]));
    ok(dgcs(&[
        "train",
        tb,
        "--data",
        &tb_data,
        "--out",
        &tb_model,
        "--steps",
        "2",
        "--quiet",
        "--choose-modules",
        "0",
    ]));
    // each module's image as it reads it: q3 and q4 draw box_a at the seed's pa
    let views = p("tb_views");
    ok(dgcs(&[
        "sample", tb, "--model", &tb_model, "-n", "1", "--views", &views, "--raw", "--json",
    ]));
    let lit = |module: &str, channel: u32| -> usize {
        let img = image::open(Path::new(&views).join(format!("{module}.png")))
            .unwrap()
            .to_luma8();
        assert_eq!(img.dimensions(), (4 * 128, 64));
        img.enumerate_pixels()
            .filter(|(x, _, v)| x / 128 == channel && v.0[0] > 0)
            .count()
    };
    assert!(
        lit("q3_tb", 3) > lit("q1_ta", 3),
        "box_a at pa in q3's obstacles"
    );
    assert_eq!(lit("q3_tb", 2), 0, "q3 reads no goal channel");
    assert!(lit("q2_ta_pa", 2) > 0, "q2 reads goal(region_a)");
    let out = ok(dgcs(&["library", "add", &tb_model, "--library", &tb_lib]));
    let text = String::from_utf8_lossy(&out.stdout);
    assert_eq!(text.matches("kept").count(), 1, "{text}");
    let list = ok(dgcs(&["library", "list", &tb_lib, "--json"]));
    let v: serde_json::Value = serde_json::from_slice(&list.stdout).unwrap();
    assert_eq!(v["modules"].as_array().unwrap().len(), 7);

    // the compile report
    let v = compile_with_library(renamed, &lib);
    let reuse = v["reuse"].as_array().unwrap();
    assert_eq!(reuse.len(), 4);
    assert!(reuse
        .iter()
        .all(|r| r["module"].is_string() && r["difference"].is_null()));
    let v = compile_with_library(partial, &lib);
    let uncovered: Vec<&str> = v["reuse"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["module"].is_null())
        .map(|r| {
            assert!(r["difference"].as_str().unwrap().contains("in the module"));
            r["factor"].as_str().unwrap()
        })
        .collect();
    assert_eq!(
        uncovered,
        [
            "tl",
            "tr|tl",
            "h|p,tl,tr",
            "rl|h",
            "q1|rl,tl",
            "q2|rl,tl,h",
            "q3|tr,h,q2"
        ]
    );

    // --measure-reuse: every matching module is tested against Rand in its place on
    // scenes of the data (10 seeds each), and serves exactly where its rate beats Rand's by
    // two standard errors; the JSON gives both rates and the error, the report says why a
    // module lost
    let with_lib = ["compile", pp, "--library", lib.as_str()];
    let measured = |n: &str| {
        let more = ["--data", data.as_str(), "--measure-reuse", n, "--json"];
        let out = ok(dgcs(&[&with_lib[..], &more[..]].concat()));
        serde_json::from_slice::<serde_json::Value>(&out.stdout).unwrap()["reuse"].clone()
    };
    let reuse = measured("3");
    assert_eq!(reuse, measured("3"), "the test is seeded");
    for r in reuse.as_array().unwrap() {
        let m = &r["measured"];
        let (with, rand) = (
            m["with_module"].as_f64().unwrap(),
            m["with_rand"].as_f64().unwrap(),
        );
        assert!(
            (0.0..=1.0).contains(&with) && (0.0..=1.0).contains(&rand),
            "{m}"
        );
        assert_eq!(
            (m["scenes"].as_u64(), m["seeds"].as_u64()),
            (Some(3), Some(10))
        );
        // the standard error of the difference is paired by scene: at most 1/√(n−1) for
        // differences in [−1, 1] over n = 3 scenes
        let se = m["se"].as_f64().unwrap();
        assert!((0.0..=1.0 / 2f64.sqrt() + 1e-9).contains(&se), "{m}");
        let keeps = with > rand && with - rand >= 2.0 * se;
        assert_eq!(r["module"].is_string(), keeps, "{r}");
        if !keeps {
            let why = r["difference"].as_str().unwrap();
            assert!(why.contains("with Rand in its place") && why.contains("--measure-reuse"));
        }
    }
    let out = dgcs(&[&with_lib[..], &["--measure-reuse", "3"]].concat());
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--measure-reuse needs"));

    // drop (a new kind, `above`, on p): the pick-and-place modules serve t, q1 and q2; p
    // needs training, and the report names the kind as the difference
    let drop = root().join("problems/gallery/drop.cg");
    let v = compile_with_library(drop.to_str().unwrap(), &lib);
    let report: Vec<(&str, bool, &str)> = v["reuse"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let f = r["factor"].as_str().unwrap();
            (
                f,
                r["module"].is_string(),
                r["difference"].as_str().unwrap_or(""),
            )
        })
        .collect();
    assert_eq!(
        report,
        [
            (
                "p",
                false,
                "closest pick_place-p: constraints[1].kind: \"place\" in the module, \"above\" here"
            ),
            ("t|p", true, ""),
            ("q1|t", true, ""),
            ("q2|t,p", true, ""),
        ]
    );

    // two boxes: the pick-and-place modules serve the first box's chain, the second box's
    // grasp and its arm modules; the first box's arm modules also avoid box_b at its start
    // (shown in depth), the second box's see box_a where pa put it (`obstacles(box_a at pa)`)
    let two = root().join("problems/gallery/two_boxes.cg");
    let v = compile_with_library(two.to_str().unwrap(), &lib);
    let covered: Vec<(String, serde_json::Value, serde_json::Value)> = v["reuse"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|r| r["module"].is_string())
        .map(|r| {
            (
                r["factor"].as_str().unwrap().to_string(),
                r["extra_bodies"].clone(),
                r["placed"].clone(),
            )
        })
        .collect();
    let none = serde_json::json!([]);
    let box_b = serde_json::json!(["box_b"]);
    let box_a = serde_json::json!(["box_a at pa"]);
    let row = |f: &str, extra: &serde_json::Value, placed: &serde_json::Value| {
        (f.to_string(), extra.clone(), placed.clone())
    };
    assert_eq!(
        covered,
        [
            row("pa", &none, &none),
            row("ta|pa", &none, &none),
            row("tb|pb", &none, &none),
            row("q1|ta", &box_b, &none),
            row("q2|ta,pa", &box_b, &none),
            row("q3|tb", &none, &box_a),
            row("q4|tb,pb", &none, &box_a),
        ]
    );
    let text = ok(dgcs(&["compile", two.to_str().unwrap(), "--library", &lib]));
    let text = String::from_utf8_lossy(&text.stdout);
    let q3 = text
        .lines()
        .find(|l| l.trim_start().starts_with("q3|tb") && l.contains("reuses"))
        .unwrap_or_else(|| panic!("{text}"));
    assert!(q3.contains("image: + box_a at pa (placed)"), "{q3}");

    // training with the library: fine-tuned, the modules that match only without box_a
    // (placed) are trained here; used as they are (--fine-tune 0), they serve
    let tb_data = p("tb_data");
    ok(dgcs(&[
        "data",
        two.to_str().unwrap(),
        "--scenes",
        "6",
        "--out",
        &tb_data,
    ]));
    // `dgcs train` with the library: 3 steps, no module choice
    let train_with_library =
        |problem: &str, data: &str, out: &str, fine_tune: &str, more: &[&str]| {
            let mut args = vec![
                "train",
                problem,
                "--data",
                data,
                "--out",
                out,
                "--steps",
                "3",
                "--quiet",
                "--choose-modules",
                "0",
                "--library",
                &lib,
                "--fine-tune",
                fine_tune,
            ];
            args.extend(more);
            ok(dgcs(&args))
        };
    let origins = |fine_tune: &str| {
        let out = p(&format!("tb_model_{fine_tune}"));
        let o = train_with_library(
            two.to_str().unwrap(),
            &tb_data,
            &out,
            fine_tune,
            &["--min-coverage", "0"],
        );
        let m = dgcs::learn::checkpoint::Manifest::load(Path::new(&out))
            .unwrap()
            .unwrap();
        let reused: Vec<String> = m
            .spec
            .factors
            .iter()
            .zip(&m.origins)
            .filter(|(_, o)| o.is_some())
            .map(|(f, _)| f.name.clone())
            .collect();
        (reused, String::from_utf8_lossy(&o.stderr).to_string())
    };
    let (tuned, report) = origins("2");
    assert_eq!(
        tuned,
        ["pa", "ta|pa", "tb|pb", "q1|ta", "q2|ta,pa"],
        "{report}"
    );
    let q3 = report
        .lines()
        .find(|l| l.trim_start().starts_with("q3|tb"))
        .unwrap_or_else(|| panic!("{report}"));
    assert!(
        q3.contains("needs training") && q3.contains("matches without box_a at pa (placed)"),
        "{q3}"
    );
    let (as_they_are, _) = origins("0");
    assert_eq!(
        as_they_are,
        ["pa", "ta|pa", "tb|pb", "q1|ta", "q2|ta,pa", "q3|tb", "q4|tb,pb"]
    );

    // zero-shot on the renamed copy = the original model, variable by variable
    let args = [
        "--scene", "1000001", "-n", "6", "--raw", "--json", "--seed", "3",
    ];
    let mut a = vec!["sample", pp, "--model", &model];
    a.extend(args);
    let from_model = raw_seeds(&ok(dgcs(&a)));
    let mut b = vec!["sample", renamed, "--library", &lib];
    b.extend(args);
    let from_library = raw_seeds(&ok(dgcs(&b)));
    assert_eq!(from_model.len(), 6);
    for (m, l) in from_model.iter().zip(&from_library) {
        for (mine, theirs) in [
            ("p", "spot"),
            ("t", "hold"),
            ("q1", "q_pick"),
            ("q2", "q_place"),
        ] {
            let (x, y) = (values(&m[mine]), values(&l[theirs]));
            assert!(
                x.iter().zip(&y).all(|(u, w)| (u - w).abs() < 1e-5),
                "{mine}: {x:?} vs {theirs}: {y:?}"
            );
        }
    }

    // a partly covered problem: refused by name, or seeded by Rand where uncovered
    let solve = [
        "solve",
        partial,
        "--seeder",
        "model",
        "--library",
        &lib,
        "--trials",
        "2",
    ];
    let out = dgcs(&solve);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("q3|tr,h,q2") && err.contains("--fallback rand"),
        "{err}"
    );
    let out = ok(dgcs(
        &[&solve[..], &["--fallback", "rand", "--json"]].concat(),
    ));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["trials"], 2);
    assert!(String::from_utf8_lossy(&out.stderr).contains("seeded by Rand"));

    // staged seeds from the library alone: the same refusal, then stages walked with Rand
    // drawing the uncovered factor, and on the fully covered copy no fallback at all
    let staged = [&solve[..2], &["--seeder", "staged"], &solve[4..]].concat();
    let out = dgcs(&staged);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("q3|tr,h,q2") && err.contains("--fallback rand"),
        "{err}"
    );
    let out = ok(dgcs(&[&staged[..], &["--fallback", "rand"]].concat()));
    assert!(String::from_utf8_lossy(&out.stderr).contains("seeded by Rand"));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("of 2 feasible"), "{text}");
    let walked = |text: &str| -> usize {
        let line = text
            .lines()
            .find_map(|l| l.strip_prefix("staged seeds: "))
            .unwrap_or_else(|| panic!("{text}"));
        line.split(' ').next().unwrap().parse().unwrap()
    };
    assert!(walked(&text) >= 2, "{text}");
    let out = ok(dgcs(&[
        "solve",
        renamed,
        "--seeder",
        "staged",
        "--library",
        &lib,
        "--trials",
        "3",
    ]));
    assert!(!String::from_utf8_lossy(&out.stderr).contains("seeded by Rand"));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("of 3 feasible") && walked(&text) >= 3,
        "{text}"
    );

    // the benchmark on library modules alone: the same refusal, then Rand for the
    // uncovered factor in both deep seeders; a rerun resumes every unit
    let bench = p("bench");
    let eval = |extra: &[&str]| {
        let mut a = vec![
            "eval",
            partial,
            "--library",
            &lib,
            "--scenes",
            "2",
            "--repeats",
            "1",
            "--trials",
            "2",
            "--seeders",
            "deep,deep_staged",
            "--out",
            &bench,
        ];
        a.extend(extra);
        dgcs(&a)
    };
    let out = eval(&[]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("q3|tr,h,q2") && err.contains("--fallback rand"),
        "{err}"
    );
    let out = ok(eval(&["--fallback", "rand", "--json"]));
    assert!(String::from_utf8_lossy(&out.stderr).contains("seeded by Rand"));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for name in ["deep", "deep_staged"] {
        let r = &v["seeders"][name];
        assert!(
            (0.0..=1.0).contains(&r["success_rate"].as_f64().unwrap()),
            "{r}"
        );
        assert_eq!(
            r["histogram"]
                .as_array()
                .unwrap()
                .iter()
                .map(|c| c.as_u64().unwrap())
                .sum::<u64>(),
            2,
            "{r}"
        );
    }
    let again = ok(eval(&["--fallback", "rand"]));
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(err.contains("4 units done earlier, 0 run now"), "{err}");

    // training with the library: nothing to train, or only the fine-tuning
    let train_with_library = |out: &str, fine_tune: &str| {
        let o = train_with_library(pp, &data, out, fine_tune, &[]);
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    assert!(train_with_library(&p("reused"), "0").contains("0 steps run"));
    assert!(train_with_library(&p("tuned"), "2").contains("8 steps run"));
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("tuned/manifest.json")).unwrap())
            .unwrap();
    for o in manifest["origins"].as_array().unwrap() {
        assert_eq!(o["fine_tune"], 2);
        assert!(o["provenance"]["factor"].is_string());
    }

    // an entry whose layout no longer fits its signature is an error naming its file
    let t_entry = std::path::Path::new(&lib).join("pick_place-t_p/module.json");
    let mut e: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&t_entry).unwrap()).unwrap();
    let saved = e.clone();
    e["spec"]["outputs"][0]["dim"] = serde_json::json!(3);
    for key in ["mean", "std", "min", "max"] {
        let v = e["normalizer"][key].as_array_mut().unwrap();
        v.drain(3..7);
    }
    std::fs::write(&t_entry, serde_json::to_vec(&e).unwrap()).unwrap();
    let out = dgcs(&["compile", renamed, "--library", &lib]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("pick_place-t_p") && err.contains("samples 3 coordinates"),
        "{err}"
    );
    std::fs::write(&t_entry, serde_json::to_vec(&saved).unwrap()).unwrap();
    ok(dgcs(&["compile", renamed, "--library", &lib]));

    // a corrupt entry is an error naming its file
    let entry = std::fs::read_dir(&lib)
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path()
        .join("module.json");
    std::fs::write(&entry, "{ not json").unwrap();
    let out = dgcs(&["library", "list", &lib]);
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("module.json"), "{err}");
}

/// `arm_inputs: targets`: the arm modules read their frame targets (in the robot's base
/// frame) and nothing else, so they do not depend on where things are in the world.
#[test]
fn arm_modules_can_read_only_their_targets() {
    use dgcs::learn::config::ArmInputs;
    let plan = compile(&root().join("problems/pick_place.cg"));
    let full = dgcs::learn::model_spec(&plan);
    let targets = full.clone().with_arm_inputs(ArmInputs::Targets);
    for (a, b) in full.factors.iter().zip(&targets.factors) {
        if a.targets.is_empty() {
            assert_eq!(a, b);
        } else {
            assert!(!a.given.is_empty() && !a.channels.is_empty(), "{}", a.name);
            assert!(b.given.is_empty() && b.channels.is_empty(), "{}", b.name);
            assert_eq!((&a.targets, &a.outputs), (&b.targets, &b.outputs));
        }
    }
    assert_eq!(
        targets
            .factors
            .iter()
            .filter(|f| f.given.is_empty())
            .count(),
        3
    );
    let yaml = dgcs::learn::TrainConfig::from_yaml("arm_inputs: targets").unwrap();
    assert_eq!(yaml.arm_inputs, ArmInputs::Targets);
    assert!(dgcs::learn::TrainConfig::from_yaml("arm_inputs: joints").is_err());
}

/// Two models of pick-and-place give a library two modules per signature; a second add of
/// the same model keeps them, `--replace` leaves one. Where modules share a signature, the
/// data chooses: a copy of the placement module whose recorded training range lies a metre
/// away (and whose name sorts first, so it serves without data) covers none of the data, and
/// the original, which covers it, serves instead.
#[test]
fn modules_of_one_signature_are_chosen_by_the_data_they_cover() {
    let pp = root().join("problems/pick_place.cg");
    let pp = pp.to_str().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    let (data, lib) = (p("data"), p("lib"));
    ok(dgcs(&["data", pp, "--scenes", "8", "--out", &data]));
    for m in ["m1", "m2"] {
        ok(dgcs(&[
            "train",
            pp,
            "--data",
            &data,
            "--out",
            &p(m),
            "--steps",
            "2",
            "--quiet",
            "--choose-modules",
            "0",
        ]));
    }
    let count = |out: &std::process::Output, word: &str| {
        String::from_utf8_lossy(&out.stdout).matches(word).count()
    };
    let listed = || {
        let v: serde_json::Value =
            serde_json::from_slice(&ok(dgcs(&["library", "list", &lib, "--json"])).stdout).unwrap();
        v["modules"].as_array().unwrap().len()
    };
    ok(dgcs(&["library", "add", &p("m1"), "--library", &lib]));
    let second = ok(dgcs(&["library", "add", &p("m2"), "--library", &lib]));
    assert_eq!(count(&second, "kept"), 0, "{second:?}");
    assert_eq!(listed(), 8);
    let again = ok(dgcs(&["library", "add", &p("m2"), "--library", &lib]));
    assert_eq!(count(&again, "kept"), 4);
    assert_eq!(listed(), 8);

    // without data the first of each signature serves and the report names the other
    let report = |extra: &[&str]| -> Vec<serde_json::Value> {
        let mut args = vec!["compile", pp, "--library", &lib, "--json"];
        args.extend(extra);
        let v: serde_json::Value = serde_json::from_slice(&ok(dgcs(&args)).stdout).unwrap();
        v["reuse"].as_array().unwrap().clone()
    };
    for r in report(&[]) {
        assert!(r["coverage"].is_null(), "{r}");
        assert_eq!(r["alternatives"].as_array().unwrap().len(), 1, "{r}");
    }

    // a far copy of the placement module, first in name order
    let placement = Path::new(&lib).join("pick_place-p");
    let far = Path::new(&lib).join("a_far-p");
    std::fs::create_dir(&far).unwrap();
    for f in std::fs::read_dir(&placement).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, far.join(f.file_name().unwrap())).unwrap();
    }
    let manifest = far.join("module.json");
    let mut e: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&manifest).unwrap()).unwrap();
    for key in ["mean", "min", "max"] {
        let x = e["normalizer"][key][0].as_f64().unwrap();
        e["normalizer"][key][0] = serde_json::json!(x + 1.0);
    }
    e["provenance"]["model"] = serde_json::json!("/elsewhere");
    std::fs::write(&manifest, serde_json::to_vec(&e).unwrap()).unwrap();
    let p_row =
        |rows: &[serde_json::Value]| rows.iter().find(|r| r["factor"] == "p").unwrap().clone();
    let without = p_row(&report(&[]));
    assert_eq!(without["module"], "a_far-p");
    let with = p_row(&report(&["--data", &data]));
    assert_ne!(with["module"], "a_far-p", "{with}");
    assert_eq!(with["coverage"].as_f64(), Some(1.0), "{with}");
    let alts = with["alternatives"].as_array().unwrap();
    assert_eq!(alts.len(), 2);
    let far_alt = alts.iter().find(|a| a["module"] == "a_far-p").unwrap();
    assert_eq!(far_alt["coverage"].as_f64(), Some(0.0), "{with}");

    // --replace: one module per signature again
    std::fs::remove_dir_all(&far).unwrap();
    ok(dgcs(&[
        "library",
        "add",
        &p("m1"),
        "--library",
        &lib,
        "--replace",
    ]));
    assert_eq!(listed(), 4);

    // with data, a module alone in its signature gets its coverage too, and one whose
    // training range misses the data is flagged
    for r in report(&["--data", &data]) {
        assert_eq!(r["coverage"].as_f64(), Some(1.0), "{r}");
    }
    let manifest = placement.join("module.json");
    let mut e: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&manifest).unwrap()).unwrap();
    for key in ["mean", "min", "max"] {
        let x = e["normalizer"][key][0].as_f64().unwrap();
        e["normalizer"][key][0] = serde_json::json!(x + 1.0);
    }
    std::fs::write(&manifest, serde_json::to_vec(&e).unwrap()).unwrap();
    // by default (--min-coverage 0.5) such a module is not reused: its factor needs
    // training, and the difference says why and how to reuse it anyway
    let refused = p_row(&report(&["--data", &data]));
    assert!(refused["module"].is_null(), "{refused}");
    let why = refused["difference"].as_str().unwrap();
    assert!(
        why.contains("pick_place-p")
            && why.contains("covers 0 %")
            && why.contains("--min-coverage 0"),
        "{why}"
    );
    assert_eq!(
        p_row(&report(&["--data", &data, "--min-coverage", "0"]))["coverage"].as_f64(),
        Some(0.0)
    );
    let with_data = |min_coverage: &str| {
        dgcs(&[
            "compile",
            pp,
            "--library",
            &lib,
            "--data",
            &data,
            "--min-coverage",
            min_coverage,
        ])
    };
    let bad = with_data("1.5");
    assert_eq!(bad.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("fraction"),
        "{bad:?}"
    );
    // training with the library trains the refused factor and reuses the other three
    let model = p("m3");
    let trained = ok(dgcs(&[
        "train",
        pp,
        "--data",
        &data,
        "--out",
        &model,
        "--library",
        &lib,
        "--steps",
        "2",
        "--quiet",
        "--choose-modules",
        "0",
    ]));
    let stderr = String::from_utf8_lossy(&trained.stderr);
    assert!(stderr.contains("3 of 4 factors covered"), "{stderr}");
    let m: serde_json::Value =
        serde_json::from_slice(&std::fs::read(Path::new(&model).join("manifest.json")).unwrap())
            .unwrap();
    let origins = m["origins"].as_array().unwrap();
    assert_eq!(
        origins.iter().filter(|o| o.is_null()).count(),
        1,
        "{origins:?}"
    );
    let text = ok(with_data("0"));
    let text = String::from_utf8_lossy(&text.stdout);
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with("p ") && l.contains("reuses"))
        .unwrap_or_else(|| panic!("{text}"));
    assert!(
        line.contains("covers 0 % of the data") && line.contains("--fine-tune"),
        "{line}"
    );
    let line = text
        .lines()
        .find(|l| l.trim_start().starts_with("t|p") && l.contains("reuses"))
        .unwrap_or_else(|| panic!("{text}"));
    assert!(
        line.contains("covers 100 % of the data") && !line.contains("--fine-tune"),
        "{line}"
    );
}
