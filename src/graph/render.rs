//! Views of a plan: canonical text for the hash, JSON, Graphviz and a readable summary.

use std::fmt::Write as _;
use std::path::Path;

use serde_json::{json, Value};

use super::Plan;
use crate::check::{Channel, EntityKind, Problem, Sense, VarType};

pub(super) fn type_name(problem: &Problem, ty: VarType) -> String {
    match ty {
        VarType::Se3 => "SE3".into(),
        VarType::Se2 => "SE2".into(),
        VarType::R { n } => format!("R<{n}>"),
        VarType::Joints { robot } => format!("joints({})", problem.robots[robot].name),
    }
}

fn channel_name(c: Channel) -> &'static str {
    match c {
        Channel::Depth => "depth",
        Channel::Start => "start",
        Channel::Goal => "goal",
        Channel::Obstacles => "obstacles",
    }
}

/// `box_a at pa` for each object the factor draws at a sampled pose.
fn placed_labels(p: &Problem, f: &super::Factor) -> Vec<String> {
    f.placed
        .iter()
        .map(|&(e, v)| format!("{} at {}", p.entities[e].name, p.variables[v].name))
        .collect()
}

/// A channel as a `sample` line writes it: `start(box_a)` where it shows only some entities,
/// `obstacles(box_a at pa)` where it draws placed objects.
fn channel_label(p: &Problem, f: &super::Factor, c: Channel) -> String {
    let mut args: Vec<String> = match f.shows.iter().find(|(k, _)| *k == c) {
        Some((_, e)) => e.iter().map(|&e| p.entities[e].name.clone()).collect(),
        None => Vec::new(),
    };
    if c == Channel::Obstacles {
        args.extend(placed_labels(p, f));
    }
    if args.is_empty() {
        channel_name(c).to_string()
    } else {
        format!("{}({})", channel_name(c), args.join(", "))
    }
}

fn entity_kind_name(k: EntityKind) -> &'static str {
    match k {
        EntityKind::Table => "table",
        EntityKind::Object => "object",
        EntityKind::Region => "region",
        EntityKind::Obstacles => "obstacles",
        EntityKind::BaseArea => "base_area",
    }
}

fn sense_name(s: Sense) -> &'static str {
    match s {
        Sense::Eq => "eq",
        Sense::Ineq => "ineq",
    }
}

/// `path` relative to the directory of the `.cg` file where possible.
fn relative(path: &Path, problem: &Problem) -> String {
    let base = problem.source.parent().unwrap_or(Path::new(""));
    path.strip_prefix(base)
        .unwrap_or(path)
        .to_string_lossy()
        .replace('\\', "/")
}

/// Everything that defines the plan, as compact JSON text with fixed key order.
pub(super) fn canonical(plan: &Plan) -> String {
    let p = &plan.problem;
    let value = json!({
        "robots": p.robots.iter().map(|r| json!([r.name, r.mobile, r.dof, r.frames])).collect::<Vec<_>>(),
        "entities": p.entities.iter().map(|e| json!([e.name, e.kind])).collect::<Vec<_>>(),
        "variables": p.variables.iter().map(|v| json!([v.name, v.ty, v.dim, v.offset])).collect::<Vec<_>>(),
        "constraints": p.constraints.iter().map(|c| json!([c.name, c.kind, c.variables])).collect::<Vec<_>>(),
        "factors": plan.factors,
    });
    // serde_json without the preserve_order feature sorts object keys: the text is canonical.
    value.to_string()
}

pub(super) fn json(plan: &Plan) -> Value {
    let p = &plan.problem;
    let var = |v: &usize| p.variables[*v].name.clone();
    let cons = |c: &usize| p.constraints[*c].name.clone();
    let variables: Vec<Value> = p
        .variables
        .iter()
        .enumerate()
        .map(|(i, v)| {
            json!({
                "name": v.name,
                "type": type_name(p, v.ty),
                "dim": v.dim,
                "offset": v.offset,
                "factor": plan.factor_of_variable(i),
            })
        })
        .collect();
    let constraints: Vec<Value> = p
        .constraints
        .iter()
        .enumerate()
        .map(|(i, c)| {
            json!({
                "name": c.name,
                "kind": c.kind.name(),
                "variables": c.variables.iter().map(var).collect::<Vec<_>>(),
                "senses": c.kind.senses().iter().map(|s| sense_name(*s)).collect::<Vec<_>>(),
                "factor": plan.factor_of_constraint(i),
                "definition": c.kind,
            })
        })
        .collect();
    let factors: Vec<Value> = plan
        .factors
        .iter()
        .enumerate()
        .map(|(i, f)| {
            let mut v = json!({
                "index": i,
                "outputs": f.outputs.iter().map(var).collect::<Vec<_>>(),
                "conditioning": f.conditioning.iter().map(var).collect::<Vec<_>>(),
                "image_channels": f.channels.iter().map(|c| channel_name(*c)).collect::<Vec<_>>(),
                "constraints": f.constraints.iter().map(cons).collect::<Vec<_>>(),
                "equalities": f.equalities.iter().map(cons).collect::<Vec<_>>(),
                "inequalities": f.inequalities.iter().map(cons).collect::<Vec<_>>(),
                "output_dim": f.output_dim(p),
                "conditioning_dim": f.conditioning_dim(p),
            });
            if !f.shows.is_empty() {
                let shows: serde_json::Map<String, Value> = f
                    .shows
                    .iter()
                    .map(|(c, e)| {
                        let names: Vec<&str> =
                            e.iter().map(|&e| p.entities[e].name.as_str()).collect();
                        (channel_name(*c).to_string(), json!(names))
                    })
                    .collect();
                v["image_shows"] = Value::Object(shows);
            }
            if !f.placed.is_empty() {
                v["image_placed"] = json!(placed_labels(p, f));
            }
            v
        })
        .collect();
    let edges: Vec<Value> = plan
        .dag
        .edge_indices()
        .filter_map(|e| plan.dag.edge_endpoints(e))
        .map(|(a, b)| json!([plan.dag[a], plan.dag[b]]))
        .collect();
    json!({
        "problem": p.name,
        "plan_hash": plan.hash(),
        "scene": relative(&p.scene, p),
        "dim": p.dim(),
        "robots": p.robots.iter().map(|r| json!({
            "name": r.name,
            "urdf": relative(&r.urdf, p),
            "mobile": r.mobile,
            "dof": r.dof,
            "frames": r.frames.iter().map(|(a, l)| json!({"name": a, "link": l})).collect::<Vec<_>>(),
        })).collect::<Vec<_>>(),
        "entities": p.entities.iter().map(|e| json!({"name": e.name, "kind": e.kind})).collect::<Vec<_>>(),
        "variables": variables,
        "constraints": constraints,
        "factors": factors,
        "edges": edges,
    })
}

fn dot_escape(s: &str) -> String {
    s.replace('\\', "\\\\").replace('"', "\\\"")
}

pub(super) fn dot(plan: &Plan) -> String {
    let p = &plan.problem;
    let names = |ids: &[usize], f: &dyn Fn(usize) -> String| {
        ids.iter().map(|&i| f(i)).collect::<Vec<_>>().join(", ")
    };
    let var = |v: usize| p.variables[v].name.clone();
    let cons = |c: usize| p.constraints[c].name.clone();
    let mut out = String::new();
    let _ = writeln!(out, "digraph \"{}\" {{", dot_escape(&p.name));
    out.push_str("  rankdir=LR;\n  node [shape=box, fontname=\"monospace\"];\n");
    for (i, f) in plan.factors.iter().enumerate() {
        let chans: Vec<String> = f.channels.iter().map(|&c| channel_label(p, f, c)).collect();
        let mut label = format!(
            "{} (dim {})\\nimage: {}",
            names(&f.outputs, &var),
            f.output_dim(p),
            if chans.is_empty() {
                "-".to_string()
            } else {
                chans.join(", ")
            }
        );
        if !f.equalities.is_empty() {
            let _ = write!(label, "\\neq: {}", names(&f.equalities, &cons));
        }
        if !f.inequalities.is_empty() {
            let _ = write!(label, "\\nineq: {}", names(&f.inequalities, &cons));
        }
        let _ = writeln!(
            out,
            "  f{i} [label=\"{}\"];",
            dot_escape(&label).replace("\\\\n", "\\n")
        );
    }
    for e in plan.dag.edge_indices() {
        let Some((a, b)) = plan.dag.edge_endpoints(e) else {
            continue;
        };
        let (a, b) = (plan.dag[a], plan.dag[b]);
        let carried: Vec<usize> = plan.factors[b]
            .conditioning
            .iter()
            .copied()
            .filter(|v| plan.factors[a].outputs.contains(v))
            .collect();
        let _ = writeln!(
            out,
            "  f{a} -> f{b} [label=\"{}\"];",
            dot_escape(&names(&carried, &var))
        );
    }
    out.push_str("}\n");
    out
}

pub(super) fn summary(plan: &Plan) -> String {
    let p = &plan.problem;
    let var = |v: &usize| p.variables[*v].name.clone();
    let cons = |c: &usize| p.constraints[*c].name.clone();
    let list = |v: Vec<String>| {
        if v.is_empty() {
            "-".to_string()
        } else {
            v.join(", ")
        }
    };
    let mut s = String::new();
    let _ = writeln!(s, "problem {} ({})", p.name, p.source.display());
    let _ = writeln!(s, "scene   {}", relative(&p.scene, p));
    for r in &p.robots {
        let frames: Vec<String> = r.frames.iter().map(|(a, l)| format!("{a} = {l}")).collect();
        let _ = writeln!(
            s,
            "robot   {} ({}, {} dof, {}; frames: {})",
            r.name,
            if r.mobile { "mobile" } else { "fixed base" },
            r.dof,
            relative(&r.urdf, p),
            list(frames)
        );
    }
    let entities: Vec<String> = p
        .entities
        .iter()
        .map(|e| format!("{} ({})", e.name, entity_kind_name(e.kind)))
        .collect();
    let _ = writeln!(s, "scene entities: {}", list(entities));
    let _ = writeln!(s, "\nvariables (x has dimension {}):", p.dim());
    for v in &p.variables {
        let _ = writeln!(
            s,
            "  {:<10} {:<16} dim {:<3} x[{}..{}]",
            v.name,
            type_name(p, v.ty),
            v.dim,
            v.offset,
            v.offset + v.dim
        );
    }
    let _ = writeln!(s, "\nconstraints:");
    for c in &p.constraints {
        let senses: Vec<&str> = c.kind.senses().iter().map(|x| sense_name(*x)).collect();
        let _ = writeln!(
            s,
            "  {:<16} {:<15} on {:<14} {}",
            c.name,
            c.kind.name(),
            c.variables.iter().map(var).collect::<Vec<_>>().join(", "),
            senses.join("+")
        );
    }
    let _ = writeln!(s, "\nfactors, in sampling order:");
    for (i, f) in plan.factors.iter().enumerate() {
        let chans: Vec<String> = f.channels.iter().map(|&c| channel_label(p, f, c)).collect();
        let _ = writeln!(
            s,
            "  {}. sample {} given ({}) image ({})",
            i + 1,
            f.outputs.iter().map(var).collect::<Vec<_>>().join(", "),
            f.conditioning
                .iter()
                .map(var)
                .collect::<Vec<_>>()
                .join(", "),
            chans.join(", ")
        );
        let _ = writeln!(
            s,
            "     module: outputs {}, conditioning {} + {} image channel(s)",
            f.output_dim(p),
            f.conditioning_dim(p),
            f.channels.len()
        );
        let _ = writeln!(
            s,
            "     equalities:   {}",
            list(f.equalities.iter().map(cons).collect())
        );
        let _ = writeln!(
            s,
            "     inequalities: {}",
            list(f.inequalities.iter().map(cons).collect())
        );
    }
    let _ = writeln!(s, "\nplan hash {}", plan.hash());
    s
}
