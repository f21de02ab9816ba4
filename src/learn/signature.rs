//! Factor signatures: what a factor's module computes, written without the problem's names,
//! declaration order or file layout, so that the same factor in another problem class can
//! reuse a trained module (docs/reuse.md).
//!
//! A signature is canonical JSON of:
//! - the outputs' and conditioning variables' types, in the module's input order;
//! - the attached constraints in canonical form, sorted: every variable replaced by its role
//!   (`out0`, `given1`, or `upstream0` for an earlier-sampled variable the module does not
//!   read), every scene entity by a local index into a table of entity kinds, every robot by
//!   a local index into a table of robot identities (the SHA-256 of its URDF and of its
//!   sphere file, mobility, dof); margins, links, fields and expressions kept as they are;
//! - the image channels, each with the entities it shows.
//!
//! Scene distributions (box sizes, where the regions lie) are not part of it: a module trained
//! on one distribution may serve another, and the projection enforces every constraint.

use std::path::{Path, PathBuf};

use serde_json::{json, Map, Value};
use sha2::{Digest, Sha256};

use crate::check::problem::{
    Body, Channel, ConstraintKind, EntityId, EntityKind, PoseExpr, Problem, VarId, VarType,
};
use crate::graph::Plan;

/// Why a signature could not be computed.
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
#[error("{}: cannot read robot file for the factor signature", path.display())]
pub struct SignatureError {
    pub path: PathBuf,
    pub source: std::io::Error,
}

/// What identifies a robot to a module: its files' contents, not their names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotIdentity {
    pub urdf_sha256: String,
    /// `None` when the robot has no sphere file yet.
    pub spheres_sha256: Option<String>,
    pub mobile: bool,
    pub dof: usize,
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn file_hash(path: &Path) -> Result<String, SignatureError> {
    std::fs::read(path)
        .map(|b| sha256_hex(&b))
        .map_err(|source| SignatureError {
            path: path.to_path_buf(),
            source,
        })
}

impl RobotIdentity {
    /// The identities of every robot of `problem`, reading their URDF and sphere files.
    pub fn of_problem(problem: &Problem) -> Result<Vec<RobotIdentity>, SignatureError> {
        problem
            .robots
            .iter()
            .map(|r| {
                let spheres = crate::features::RobotSpheres::path_for_urdf(&r.urdf);
                Ok(RobotIdentity {
                    urdf_sha256: file_hash(&r.urdf)?,
                    spheres_sha256: spheres.exists().then(|| file_hash(&spheres)).transpose()?,
                    mobile: r.mobile,
                    dof: r.dof,
                })
            })
            .collect()
    }

    fn to_json(&self) -> Value {
        json!({
            "urdf_sha256": self.urdf_sha256,
            "spheres_sha256": self.spheres_sha256,
            "mobile": self.mobile,
            "dof": self.dof,
        })
    }
}

/// A factor's signature for one order of its conditioning variables.
#[derive(Debug, Clone, PartialEq)]
pub struct FactorSignature {
    pub value: Value,
    /// Hex SHA-256 of the canonical text.
    pub hash: String,
    /// The conditioning variables in the order the signature (and a module) reads them.
    pub given: Vec<VarId>,
    /// For each attached constraint (by problem index), its canonical text: frame targets
    /// are matched across problems by it.
    pub constraint_keys: Vec<(usize, String)>,
    /// The collision bodies a relaxed signature leaves out (objects at their start).
    pub dropped: Vec<String>,
    /// The placed objects a relaxed signature leaves out of the image and of the collision
    /// constraints, as `box_a at pa`.
    pub placed_dropped: Vec<String>,
}

/// Keys of the serialized IR that hold a variable index.
const VAR_KEYS: [&str; 8] = ["var", "q", "base", "rel", "pose", "pose_a", "pose_b", "at"];
/// Keys that hold a scene entity index.
const ENTITY_KEYS: [&str; 6] = ["object", "region", "entity", "object_a", "object_b", "area"];

/// How the canonical form names entities and robots: in the first pass by what they are
/// (so that sorting does not depend on declaration order), in the second by local index.
enum Naming<'a> {
    ByKind,
    Local {
        entities: &'a [usize],
        robots: &'a [usize],
    },
}

struct Canon<'a> {
    problem: &'a Problem,
    robots: &'a [RobotIdentity],
    outputs: &'a [VarId],
    given: &'a [VarId],
    upstream: Vec<VarId>,
}

impl Canon<'_> {
    fn role(&mut self, v: VarId) -> String {
        if let Some(i) = self.outputs.iter().position(|&o| o == v) {
            return format!("out{i}");
        }
        if let Some(i) = self.given.iter().position(|&g| g == v) {
            return format!("given{i}");
        }
        let i = match self.upstream.iter().position(|&u| u == v) {
            Some(i) => i,
            None => {
                self.upstream.push(v);
                self.upstream.len() - 1
            }
        };
        format!("upstream{i}")
    }

    /// Rewrites indices in a serialized constraint kind.
    fn rewrite(
        &mut self,
        v: &Value,
        naming: &Naming,
        seen: &mut (Vec<usize>, Vec<usize>),
    ) -> Value {
        match v {
            Value::Object(m) => {
                let mut out = Map::new();
                for (k, val) in m {
                    let id = val.as_u64().map(|n| n as usize);
                    let new = match (k.as_str(), id) {
                        (key, Some(id)) if VAR_KEYS.contains(&key) => Value::from(self.role(id)),
                        (key, Some(id)) if ENTITY_KEYS.contains(&key) => {
                            push_unique(&mut seen.0, id);
                            match naming {
                                Naming::ByKind => json!(self.problem.entities[id].kind),
                                Naming::Local { entities, .. } => Value::from(format!(
                                    "e{}",
                                    entities.iter().position(|&e| e == id).unwrap_or(usize::MAX)
                                )),
                            }
                        }
                        ("robot", Some(id)) => {
                            push_unique(&mut seen.1, id);
                            match naming {
                                Naming::ByKind => self.robots[id].to_json(),
                                Naming::Local { robots, .. } => Value::from(format!(
                                    "r{}",
                                    robots.iter().position(|&r| r == id).unwrap_or(usize::MAX)
                                )),
                            }
                        }
                        _ => self.rewrite(val, naming, seen),
                    };
                    out.insert(k.clone(), new);
                }
                Value::Object(out)
            }
            Value::Array(a) => {
                Value::Array(a.iter().map(|x| self.rewrite(x, naming, seen)).collect())
            }
            other => other.clone(),
        }
    }

    fn var_type(&mut self, v: VarId, robot_order: &mut Vec<usize>) -> Value {
        let var = &self.problem.variables[v];
        match var.ty {
            VarType::Se3 => json!("SE3"),
            VarType::Se2 => json!("SE2"),
            VarType::R { n } => json!(format!("R<{n}>")),
            VarType::Joints { robot } => {
                push_unique(robot_order, robot);
                json!({"joints": robot})
            }
        }
    }
}

fn push_unique(v: &mut Vec<usize>, x: usize) {
    if !v.contains(&x) {
        v.push(x);
    }
}

/// The signature of factor `factor` of `plan` with its conditioning read in `given` order
/// (a permutation of the factor's conditioning variables).
pub fn factor_signature(
    plan: &Plan,
    robots: &[RobotIdentity],
    factor: usize,
    given: &[VarId],
) -> FactorSignature {
    signature_of(plan, robots, factor, given, false)
}

/// The signature without the collision bodies that the factor's image shows and that the
/// networks need not know by name: scene objects at their start pose, when the factor sees
/// the depth channel (which draws every object standing on the table), and objects its
/// obstacle channel draws at a pose an earlier factor sampled (`obstacles(box_a at pa)`),
/// which also leave the channel. A `collision_free` left with one body checks nothing and
/// goes. A module trained without such a body can serve a factor that adds it: its seeds
/// do not avoid the body by design, and the projection enforces the factor's full
/// constraints (docs/reuse.md). `dropped` and `placed_dropped` name what is left out.
pub fn relaxed_signature(
    plan: &Plan,
    robots: &[RobotIdentity],
    factor: usize,
    given: &[VarId],
) -> FactorSignature {
    signature_of(plan, robots, factor, given, true)
}

fn signature_of(
    plan: &Plan,
    robots: &[RobotIdentity],
    factor: usize,
    given: &[VarId],
    relax: bool,
) -> FactorSignature {
    let p = &plan.problem;
    let f = &plan.factors[factor];
    let relax_start = relax && f.channels.contains(&Channel::Depth);
    let relax_placed = relax && f.channels.contains(&Channel::Obstacles);
    // `box_a at pa` where the factor's obstacle channel draws box_a at pa
    let drawn = |object: EntityId, pose: &PoseExpr| match pose {
        PoseExpr::Var { var } => f.placed.contains(&(object, *var)),
        _ => false,
    };
    let mut dropped = Vec::new();
    let mut canon = Canon {
        problem: p,
        robots,
        outputs: &f.outputs,
        given,
        upstream: Vec::new(),
    };
    // the problem indices of the constraints the signature keeps
    let mut kept: Vec<usize> = Vec::new();
    let kinds: Vec<Value> = f
        .constraints
        .iter()
        .filter_map(|&c| {
            let mut kind = p.constraints[c].kind.clone();
            if let ConstraintKind::CollisionFree { bodies, .. } = &mut kind {
                let before = bodies.len();
                bodies.retain(|b| match b {
                    Body::Object {
                        object,
                        pose: PoseExpr::Start { .. },
                    } if relax_start => {
                        push_unique(&mut dropped, *object);
                        false
                    }
                    Body::Object { object, pose } if relax_placed && drawn(*object, pose) => false,
                    _ => true,
                });
                if bodies.len() < 2 && bodies.len() < before {
                    return None;
                }
            }
            kept.push(c);
            Some(serde_json::to_value(&kind).unwrap_or(Value::Null))
        })
        .collect();
    // Pass 1: entities and robots by what they are, to sort the constraints.
    let mut order: Vec<(String, usize)> = kinds
        .iter()
        .enumerate()
        .map(|(i, k)| {
            canon.upstream.clear();
            let mut seen = (Vec::new(), Vec::new());
            (canon.rewrite(k, &Naming::ByKind, &mut seen).to_string(), i)
        })
        .collect();
    order.sort();
    // Local indices in order of first appearance in the sorted constraints.
    let mut seen = (Vec::new(), Vec::new());
    for (_, i) in &order {
        canon.rewrite(&kinds[*i], &Naming::ByKind, &mut seen);
    }
    canon.upstream.clear();
    let mut robot_order = seen.1.clone();
    let out_types: Vec<Value> = f
        .outputs
        .iter()
        .map(|&v| canon.var_type(v, &mut robot_order))
        .collect();
    let given_types: Vec<Value> = given
        .iter()
        .map(|&v| canon.var_type(v, &mut robot_order))
        .collect();
    let mut entity_order = seen.0.clone();
    let naming = Naming::Local {
        entities: &entity_order,
        robots: &robot_order,
    };
    let mut scratch = (Vec::new(), Vec::new());
    let mut constraint_keys = Vec::new();
    let constraints: Vec<Value> = order
        .iter()
        .map(|(_, i)| {
            let v = canon.rewrite(&kinds[*i], &naming, &mut scratch);
            constraint_keys.push((kept[*i], v.to_string()));
            v
        })
        .collect();
    // the roles of the placed objects' poses, before the upstream table is written
    let placed_roles: Vec<(usize, String)> = if relax_placed {
        Vec::new()
    } else {
        f.placed.iter().map(|&(e, v)| (e, canon.role(v))).collect()
    };
    let local_robot = |v: Value| -> Value {
        match v.get("joints").and_then(Value::as_u64) {
            Some(r) => json!(format!(
                "joints(r{})",
                robot_order
                    .iter()
                    .position(|&x| x == r as usize)
                    .unwrap_or(usize::MAX)
            )),
            None => v,
        }
    };
    let upstream: Vec<Value> = canon
        .upstream
        .clone()
        .into_iter()
        .map(|v| {
            let mut ro = robot_order.clone();
            local_robot(canon.var_type(v, &mut ro))
        })
        .collect();
    // What each channel shows: `depth` the whole table top (what stands there is the scene
    // distribution's business, like the number of obstacles), the masks their entities.
    let mut channels = Map::new();
    for &c in &f.channels {
        let shown: Vec<usize> = match c {
            Channel::Depth => Vec::new(),
            Channel::Start | Channel::Goal => {
                let kind = if c == Channel::Start {
                    EntityKind::Object
                } else {
                    EntityKind::Region
                };
                match f.shows.iter().find(|(k, _)| *k == c) {
                    Some((_, e)) => e.clone(),
                    None => (0..p.entities.len())
                        .filter(|&e| p.entities[e].kind == kind)
                        .collect(),
                }
            }
            Channel::Obstacles => (0..p.entities.len())
                .filter(|&e| p.entities[e].kind == EntityKind::Obstacles)
                .collect(),
        };
        let mut local = |e: usize| {
            push_unique(&mut entity_order, e);
            let k = entity_order.iter().position(|&x| x == e).unwrap_or(0);
            format!("e{k}")
        };
        let mut names: Vec<Value> = shown.iter().map(|&e| Value::from(local(e))).collect();
        if c == Channel::Obstacles {
            // `obstacles(box_a at pa)`: the object, and the role of the pose it is drawn at
            names.extend(
                placed_roles
                    .iter()
                    .map(|(e, role)| json!({"placed": local(*e), "at": role})),
            );
        }
        channels.insert(
            json!(c).as_str().unwrap_or("?").to_string(),
            Value::Array(names),
        );
    }
    let value = json!({
        "outputs": out_types.into_iter().map(local_robot).collect::<Vec<_>>(),
        "given": given_types.into_iter().map(local_robot).collect::<Vec<_>>(),
        "upstream": upstream,
        "constraints": constraints,
        "channels": channels,
        "entities": entity_order.iter().map(|&e| json!(p.entities[e].kind)).collect::<Vec<_>>(),
        "robots": robot_order.iter().map(|&r| robots[r].to_json()).collect::<Vec<_>>(),
    });
    let mut h = Sha256::new();
    h.update(b"dgcs-factor-v1\n");
    h.update(value.to_string().as_bytes());
    FactorSignature {
        hash: h.finalize().iter().map(|b| format!("{b:02x}")).collect(),
        value,
        given: given.to_vec(),
        constraint_keys,
        dropped: dropped
            .iter()
            .map(|&e| p.entities[e].name.clone())
            .collect(),
        placed_dropped: f
            .placed
            .iter()
            .filter(|_| relax_placed)
            .map(|&(e, v)| format!("{} at {}", p.entities[e].name, p.variables[v].name))
            .collect(),
    }
}

/// Every order of the conditioning variables a module may read them in: all permutations
/// up to five variables, only the declared order beyond (720 orders and more is not worth
/// trying).
pub fn given_orders(given: &[VarId]) -> Vec<Vec<VarId>> {
    if given.len() > 5 {
        return vec![given.to_vec()];
    }
    let mut out = Vec::new();
    permute(&mut given.to_vec(), 0, &mut out);
    out
}

fn permute(v: &mut Vec<VarId>, k: usize, out: &mut Vec<Vec<VarId>>) {
    if k == v.len() {
        out.push(v.clone());
        return;
    }
    for i in k..v.len() {
        v.swap(k, i);
        permute(v, k + 1, out);
        v.swap(k, i);
    }
}

/// The first place where a module's signature `a` and a factor's `b` differ, as
/// `path: a in the module, b here`, or `None` when equal.
pub fn first_difference(a: &Value, b: &Value) -> Option<String> {
    diff(a, b, "")
}

/// How far a module's signature `a` lies from a factor's `b`, to name the closest module
/// when none matches: first whether the outputs differ, then how many constraint kinds the
/// two do not share (a placement module is closer to a placement factor than a grasp module
/// that happens to have fewer fields), then how many leaves differ.
pub fn dissimilarity(a: &Value, b: &Value) -> (bool, usize, usize) {
    let kinds = |v: &Value| -> Vec<Value> {
        v["constraints"]
            .as_array()
            .map(|cs| cs.iter().map(|c| c["kind"].clone()).collect())
            .unwrap_or_default()
    };
    // the kinds of one side left over when each of the other's is matched once
    let (ka, mut unmatched) = (kinds(a), kinds(b));
    let mut not_shared = 0;
    for k in ka {
        match unmatched.iter().position(|u| *u == k) {
            Some(i) => {
                unmatched.swap_remove(i);
            }
            None => not_shared += 1,
        }
    }
    (
        a["outputs"] != b["outputs"],
        not_shared + unmatched.len(),
        difference_count(a, b),
    )
}

/// How many leaves two signatures differ in.
fn difference_count(a: &Value, b: &Value) -> usize {
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: std::collections::BTreeSet<&String> = x.keys().chain(y.keys()).collect();
            keys.into_iter()
                .map(|k| match (x.get(k), y.get(k)) {
                    (Some(p), Some(q)) => difference_count(p, q),
                    _ => 1,
                })
                .sum()
        }
        (Value::Array(x), Value::Array(y)) => {
            let common: usize = x.iter().zip(y).map(|(p, q)| difference_count(p, q)).sum();
            common + x.len().abs_diff(y.len())
        }
        _ => usize::from(a != b),
    }
}

/// The order in which a signature's fields are compared, so that the first difference is the
/// one that explains the others: a different kind says more than its fields, and the local
/// entity and robot indices of `entities` and `channels` follow from the constraints, so a
/// constraint that names one more body shows as itself, not as a renumbered channel.
fn key_rank(key: &str) -> u8 {
    match key {
        "kind" => 0,
        "outputs" => 1,
        "given" => 2,
        "robots" => 3,
        "constraints" => 4,
        _ => 5,
    }
}

/// Where one array has an entry more (a constraint, a body), that entry and its side, so the
/// report names it rather than the first of the entries it shifts: by value, else by kind
/// (the entries' local indices may differ too). `None` for arrays of one length, or when
/// both sides have entries the other lacks.
fn extra_entry(x: &[Value], y: &[Value]) -> Option<(Value, &'static str)> {
    if x.len() == y.len() {
        return None;
    }
    let only = |u: &[Value], v: &[Value]| u.iter().find(|e| !v.contains(e)).cloned();
    let one_side = |u: &[Value], v: &[Value]| match (only(u, v), only(v, u)) {
        (Some(e), None) if !e.is_null() => Some((e, "in the module, not here")),
        (None, Some(e)) if !e.is_null() => Some((e, "here, not in the module")),
        _ => None,
    };
    let kinds = |u: &[Value]| u.iter().map(|e| e["kind"].clone()).collect::<Vec<_>>();
    one_side(x, y).or_else(|| one_side(&kinds(x), &kinds(y)))
}

fn diff(a: &Value, b: &Value, path: &str) -> Option<String> {
    let short = |v: &Value| {
        let s = v.to_string();
        if s.len() > 120 {
            format!(
                "{}…",
                &s[..s.char_indices().nth(117).map_or(s.len(), |c| c.0)]
            )
        } else {
            s
        }
    };
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let mut keys: Vec<&String> = x.keys().chain(y.keys()).collect();
            keys.sort();
            keys.dedup();
            keys.sort_by_key(|k| key_rank(k));
            for k in keys {
                let sub = format!("{path}.{k}");
                match (x.get(k), y.get(k)) {
                    (Some(p), Some(q)) => {
                        if let Some(d) = diff(p, q, &sub) {
                            return Some(d);
                        }
                    }
                    (p, q) => {
                        let show = |v: Option<&Value>| v.map_or("(none)".into(), short);
                        return Some(format!(
                            "{}: {} in the module, {} here",
                            &sub[1..],
                            show(p),
                            show(q)
                        ));
                    }
                }
            }
            None
        }
        (Value::Array(x), Value::Array(y)) => {
            if let Some((e, side)) = extra_entry(x, y) {
                // an entry with a kind (a constraint, a body) by its kind: its canonical
                // form is an expression tree no reader wants in a one-line report
                let what = match (e.get("kind"), e.get("cmp")) {
                    (Some(k), Some(c)) => format!("{k} ({})", c.as_str().unwrap_or_default()),
                    (Some(k), None) => k.to_string(),
                    _ => short(&e),
                };
                return Some(format!("{}: {what} {side}", path.trim_start_matches('.')));
            }
            for (i, (p, q)) in x.iter().zip(y).enumerate() {
                if let Some(d) = diff(p, q, &format!("{path}[{i}]")) {
                    return Some(d);
                }
            }
            (x.len() != y.len()).then(|| {
                format!(
                    "{}: {} entries in the module, {} here",
                    path.trim_start_matches('.'),
                    x.len(),
                    y.len()
                )
            })
        }
        _ => (a != b).then(|| {
            format!(
                "{}: {} in the module, {} here",
                path.trim_start_matches('.'),
                short(a),
                short(b)
            )
        }),
    }
}
