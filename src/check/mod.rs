//! Name resolution and type checking: AST → [`Problem`].
//!
//! Declarations (robots, entities, variables) are collected first, so constraints and samplers
//! may refer to names declared anywhere in the file. Samplers are taken in file order.

mod error;
mod lower;
pub mod problem;

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};

pub use error::{did_you_mean, CheckError};
pub use problem::*;

use crate::geometry::robot::Robot;
use crate::syntax::ast::{self, Ident, Item};
use crate::syntax::Span;

/// Largest `R<n>` accepted; anything bigger is surely a typo.
const MAX_VECTOR_DIM: u64 = 100_000;

/// What a declared name denotes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Symbol {
    Robot(RobotId),
    Entity(EntityId),
    Var(VarId),
    Constraint,
}

/// Checks a parsed file. `source` is the `.cg` path; URDF and scene paths resolve next to it.
pub fn check(file: &ast::File, source: &Path) -> Result<Problem, Vec<CheckError>> {
    let mut c = Checker::new(source);
    c.declarations(file);
    c.constraints(file);
    c.resting_contacts();
    c.samplers(file);
    if c.errors.is_empty() {
        Ok(c.problem)
    } else {
        Err(c.errors)
    }
}

struct Checker {
    problem: Problem,
    names: HashMap<String, (Symbol, Span)>,
    /// Robots whose URDF could not be read: their frames and dof are unknown, so errors that
    /// would follow from that are not reported again.
    broken_robots: Vec<RobotId>,
    /// Names whose declaration failed; uses of them are not reported as unknown.
    poisoned: HashSet<String>,
    errors: Vec<CheckError>,
}

impl Checker {
    /// A `place(o at v, …)` rests `o` on its support (the table, the object `b` of `on = b`
    /// at its start, or of `on = b at w` at `w`), so a `collision_free` that keeps `o at v` a
    /// positive margin from that support contradicts it: reported here, naming both, rather
    /// than found by a data run that solves nothing.
    fn resting_contacts(&mut self) {
        use problem::{Body, ConstraintKind, PoseExpr, Support};
        let constraints = &self.problem.constraints;
        let mut found = Vec::new();
        for place in constraints {
            let ConstraintKind::Place {
                pose,
                object,
                support,
                ..
            } = place.kind
            else {
                continue;
            };
            for c in constraints {
                let ConstraintKind::CollisionFree { bodies, margin } = &c.kind else {
                    continue;
                };
                let rests = bodies.iter().any(|b| {
                    matches!(b, Body::Object { object: o, pose: PoseExpr::Var { var } }
                        if *o == object && *var == pose)
                });
                // the support where the `place` puts it: at its start for `on = b`, at the
                // variable for `on = b at v`
                let touched = bodies.iter().any(|b| match (b, support) {
                    (Body::Table { .. }, Support::Region { .. }) => true,
                    (
                        Body::Object {
                            object: o,
                            pose: PoseExpr::Start { .. },
                        },
                        Support::Object {
                            object: base,
                            at: None,
                        },
                    ) => *o == base,
                    (
                        Body::Object {
                            object: o,
                            pose: PoseExpr::Var { var },
                        },
                        Support::Object {
                            object: base,
                            at: Some(at),
                        },
                    ) => *o == base && *var == at,
                    _ => false,
                });
                if rests && touched && *margin > 0.0 {
                    found.push(CheckError::RestingContact {
                        object: self.problem.entities[object].name.clone(),
                        support: match support {
                            Support::Region { .. } => None,
                            Support::Object { object: base, at } => {
                                let base = &self.problem.entities[base].name;
                                Some(match at {
                                    Some(v) => {
                                        format!("{base} at {}", self.problem.variables[v].name)
                                    }
                                    None => base.clone(),
                                })
                            }
                        },
                        place: place.name.clone(),
                        collision: c.name.clone(),
                        margin: *margin,
                        span: c.span,
                        first: place.span,
                    });
                }
            }
        }
        self.errors.extend(found);
    }

    fn new(source: &Path) -> Checker {
        let name = source
            .file_stem()
            .map_or("problem".into(), |s| s.to_string_lossy().into_owned());
        Checker {
            problem: Problem::empty(name, source.to_path_buf()),
            names: HashMap::new(),
            broken_robots: Vec::new(),
            poisoned: HashSet::new(),
            errors: Vec::new(),
        }
    }

    fn base_dir(&self) -> PathBuf {
        match self.problem.source.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        }
    }

    /// Declares a name; reports a duplicate and returns false if it is taken.
    fn declare(&mut self, id: &Ident, sym: Symbol) -> bool {
        if let Some((_, first)) = self.names.get(&id.name) {
            self.errors.push(CheckError::DuplicateName {
                name: id.name.clone(),
                span: id.span,
                first: *first,
            });
            return false;
        }
        self.names.insert(id.name.clone(), (sym, id.span));
        true
    }

    fn lookup(&self, name: &str) -> Option<Symbol> {
        self.names.get(name).map(|(s, _)| *s)
    }

    /// Names of one class, for did-you-mean.
    fn names_where(&self, keep: impl Fn(Symbol) -> bool) -> Vec<String> {
        let mut v: Vec<String> = self
            .names
            .iter()
            .filter(|(_, (s, _))| keep(*s))
            .map(|(n, _)| n.clone())
            .collect();
        v.sort_unstable();
        v
    }

    fn unknown<C: AsRef<str>>(&mut self, what: &str, id: &Ident, candidates: Vec<C>) {
        self.unknown_in(what, "", id, candidates);
    }

    /// Reports an unknown name looked up in a scope named by `context` (" of robot `r`").
    fn unknown_in<C: AsRef<str>>(
        &mut self,
        what: &str,
        context: &str,
        id: &Ident,
        candidates: Vec<C>,
    ) {
        if self.poisoned.contains(&id.name) {
            return;
        }
        let suggestion = did_you_mean(&id.name, candidates.iter().map(|c| c.as_ref()));
        self.errors.push(CheckError::UnknownName {
            what: what.to_string(),
            context: context.to_string(),
            name: id.name.clone(),
            span: id.span,
            suggestion,
        });
    }

    fn declarations(&mut self, file: &ast::File) {
        if file.items.is_empty() {
            self.errors.push(CheckError::NoProblem {
                span: Span::new(0, 0),
            });
            return;
        }
        let mut problem_decl: Option<Span> = None;
        let mut scene_decl: Option<Span> = None;
        // Robots first: variable types refer to them.
        for item in &file.items {
            if let Item::Robot(r) = item {
                self.robot(r);
            }
        }
        for item in &file.items {
            match item {
                Item::Problem(id)
                    if self.first_declaration("problem", &mut problem_decl, id.span) =>
                {
                    self.problem.name = id.name.clone();
                }
                Item::Scene(s) if self.first_declaration("scene", &mut scene_decl, s.span) => {
                    self.problem.scene = self.base_dir().join(&s.value);
                }
                Item::Entity { kind, names } => self.entities(kind, names),
                Item::Var { names, ty } => {
                    if let Some(ty) = self.var_type(ty) {
                        for id in names {
                            self.variable(id, ty);
                        }
                    } else {
                        self.poisoned.extend(names.iter().map(|n| n.name.clone()));
                    }
                }
                _ => {}
            }
        }
        if scene_decl.is_none() {
            self.errors.push(CheckError::MissingScene {
                span: Span::new(0, 0),
            });
        }
        let declares_vars = file.items.iter().any(|i| matches!(i, Item::Var { .. }));
        if !declares_vars {
            self.errors.push(CheckError::NoProblem {
                span: Span::new(0, 0),
            });
        }
    }

    /// Records a once-only declaration; reports and returns false if it was seen before.
    fn first_declaration(
        &mut self,
        what: &'static str,
        seen: &mut Option<Span>,
        span: Span,
    ) -> bool {
        if let Some(first) = *seen {
            self.errors
                .push(CheckError::RepeatedDeclaration { what, span, first });
            return false;
        }
        *seen = Some(span);
        true
    }

    fn robot(&mut self, r: &ast::RobotItem) {
        let id = self.problem.robots.len();
        if !self.declare(&r.name, Symbol::Robot(id)) {
            return;
        }
        let urdf = self.base_dir().join(&r.urdf.value);
        let model = match Robot::from_urdf_file(&urdf) {
            Ok(m) => Some(m),
            Err(e) => {
                let message = match &e {
                    crate::geometry::robot::RobotError::Read { message, .. }
                    | crate::geometry::robot::RobotError::Invalid { message, .. } => {
                        message.clone()
                    }
                };
                self.errors.push(CheckError::UnreadableUrdf {
                    path: urdf.clone(),
                    message,
                    span: r.urdf.span,
                });
                self.broken_robots.push(id);
                None
            }
        };
        let mut frames: Vec<(String, String)> = Vec::new();
        for (alias, link) in &r.frames {
            if let Some(first) = frames.iter().position(|(a, _)| *a == alias.name) {
                let first = r.frames[first].0.span;
                self.errors.push(CheckError::DuplicateName {
                    name: alias.name.clone(),
                    span: alias.span,
                    first,
                });
                continue;
            }
            if let Some(m) = &model {
                if m.link_index(&link.value).is_none() {
                    let suggestion =
                        did_you_mean(&link.value, m.links.iter().map(|l| l.name.as_str()));
                    self.errors.push(CheckError::UnknownFrame {
                        robot: r.name.name.clone(),
                        link: link.value.clone(),
                        span: link.span,
                        suggestion,
                    });
                }
            }
            frames.push((alias.name.clone(), link.value.clone()));
        }
        self.problem.robots.push(RobotDecl {
            name: r.name.name.clone(),
            urdf,
            mobile: r.mobile,
            dof: model.as_ref().map_or(0, Robot::dof),
            frames,
            span: r.span,
        });
    }

    fn entities(&mut self, kind: &Ident, names: &[Ident]) {
        let kind = match kind.name.as_str() {
            "table" => EntityKind::Table,
            "object" => EntityKind::Object,
            "region" => EntityKind::Region,
            "obstacles" => EntityKind::Obstacles,
            _ => EntityKind::BaseArea,
        };
        for id in names {
            let e = self.problem.entities.len();
            if self.declare(id, Symbol::Entity(e)) {
                self.problem.entities.push(Entity {
                    name: id.name.clone(),
                    kind,
                    span: id.span,
                });
            }
        }
    }

    fn var_type(&mut self, ty: &ast::TypeExpr) -> Option<VarType> {
        let invalid = |message: String| CheckError::InvalidType {
            message,
            span: ty.span,
        };
        let name = ty.name.name.as_str();
        let takes_size = name == "R";
        let takes_robot = name == "joints";
        let known = matches!(name, "SE3" | "SE2") || takes_size || takes_robot;
        if !known {
            self.errors.push(CheckError::UnknownType {
                name: name.to_string(),
                span: ty.name.span,
                suggestion: did_you_mean(name, ["SE3", "SE2", "R", "joints"]),
            });
            return None;
        }
        if ty.size.is_some() && !takes_size {
            self.errors
                .push(invalid(format!("`{name}` takes no size; only `R<n>` does")));
            return None;
        }
        if ty.robot.is_some() && !takes_robot {
            self.errors.push(invalid(format!(
                "`{name}` takes no robot; only `joints(robot)` does"
            )));
            return None;
        }
        match name {
            "SE3" => Some(VarType::Se3),
            "SE2" => Some(VarType::Se2),
            "R" => match ty.size {
                Some((n, _)) if (1..=MAX_VECTOR_DIM).contains(&n) => {
                    Some(VarType::R { n: n as usize })
                }
                Some((n, span)) => {
                    self.errors.push(CheckError::InvalidType {
                        message: format!("R<{n}>: the size must be between 1 and {MAX_VECTOR_DIM}"),
                        span,
                    });
                    None
                }
                None => {
                    self.errors
                        .push(invalid("`R` needs a size, e.g. `R<3>`".to_string()));
                    None
                }
            },
            _ => {
                let Some(robot) = &ty.robot else {
                    self.errors.push(invalid(
                        "`joints` needs a robot, e.g. `joints(panda)`".to_string(),
                    ));
                    return None;
                };
                match self.lookup(&robot.name) {
                    Some(Symbol::Robot(r)) => Some(VarType::Joints { robot: r }),
                    _ => {
                        let robots = self.names_where(|s| matches!(s, Symbol::Robot(_)));
                        self.unknown("robot", robot, robots);
                        None
                    }
                }
            }
        }
    }

    fn variable(&mut self, id: &Ident, ty: VarType) {
        let v = self.problem.variables.len();
        if !self.declare(id, Symbol::Var(v)) {
            return;
        }
        let dim = match ty {
            VarType::Se3 => 7,
            VarType::Se2 => 3,
            VarType::R { n } => n,
            VarType::Joints { robot } => self.problem.robots[robot].dof,
        };
        let offset = self.problem.dim();
        self.problem.variables.push(Variable {
            name: id.name.clone(),
            ty,
            dim,
            offset,
            span: id.span,
        });
    }

    fn constraints(&mut self, file: &ast::File) {
        for item in &file.items {
            if let Item::Constraint { name, body, span } = item {
                let declared = self.declare(name, Symbol::Constraint);
                let before = self.errors.len();
                let kind = self.constraint_kind(body, *span);
                let Some(kind) = kind else { continue };
                if self.errors.len() > before || !declared {
                    continue;
                }
                let variables = kind.variables();
                if variables.is_empty() {
                    self.errors.push(CheckError::NoVariables {
                        name: name.name.clone(),
                        span: *span,
                    });
                    continue;
                }
                self.problem.constraints.push(Constraint {
                    name: name.name.clone(),
                    kind,
                    variables,
                    span: *span,
                });
            }
        }
    }

    fn samplers(&mut self, file: &ast::File) {
        // Where each variable is sampled: (sampler index, span).
        let mut sampled: HashMap<VarId, (usize, Span)> = HashMap::new();
        for item in &file.items {
            let Item::Sample {
                outputs,
                given,
                channels,
                span,
            } = item
            else {
                continue;
            };
            let index = self.problem.samplers.len();
            let mut out_ids = Vec::new();
            for id in outputs {
                let Some(v) = self.variable_ref(id) else {
                    continue;
                };
                if let Some((_, first)) = sampled.get(&v) {
                    self.errors.push(CheckError::SampledTwice {
                        name: id.name.clone(),
                        span: id.span,
                        first: *first,
                    });
                    continue;
                }
                sampled.insert(v, (index, id.span));
                out_ids.push(v);
            }
            let mut given_ids = Vec::new();
            for id in given {
                let Some(v) = self.variable_ref(id) else {
                    continue;
                };
                match sampled.get(&v) {
                    Some((i, _)) if *i < index => {
                        if !given_ids.contains(&v) {
                            given_ids.push(v);
                        }
                    }
                    _ => self.errors.push(CheckError::NotSampledBefore {
                        name: id.name.clone(),
                        span: id.span,
                    }),
                }
            }
            let mut chans = Vec::new();
            let mut shows: Vec<(Channel, Vec<EntityId>)> = Vec::new();
            let mut placed: Vec<(EntityId, VarId)> = Vec::new();
            for c in channels {
                let id = &c.name;
                let ch = match id.name.as_str() {
                    "depth" => Channel::Depth,
                    "start" => Channel::Start,
                    "goal" => Channel::Goal,
                    "obstacles" => Channel::Obstacles,
                    _ => {
                        self.unknown(
                            "image channel",
                            id,
                            vec!["depth", "start", "goal", "obstacles"],
                        );
                        continue;
                    }
                };
                chans.push(ch);
                self.placed_in_image(id, ch, &c.placed, index, &sampled, &mut placed);
                if c.entities.is_empty() {
                    continue;
                }
                let want = match ch {
                    Channel::Start => EntityKind::Object,
                    Channel::Goal => EntityKind::Region,
                    _ => {
                        self.errors.push(CheckError::WrongArgumentType {
                            kind: id.name.clone(),
                            message: "this channel shows the whole scene: only `start` and \
                                      `goal` take entities"
                                .into(),
                            span: c.entities[0].span,
                        });
                        continue;
                    }
                };
                let what = id.name.clone();
                let mut ids: Vec<EntityId> = c
                    .entities
                    .iter()
                    .filter_map(|e| self.entity_arg(&what, e, want))
                    .collect();
                ids.sort_unstable();
                ids.dedup();
                match shows.iter_mut().find(|(k, _)| *k == ch) {
                    Some((_, have)) => {
                        have.extend(ids);
                        have.sort_unstable();
                        have.dedup();
                    }
                    None => shows.push((ch, ids)),
                }
            }
            chans.sort();
            chans.dedup();
            shows.sort();
            placed.sort_unstable();
            placed.dedup();
            self.problem.samplers.push(Sampler {
                outputs: out_ids,
                given: given_ids,
                channels: chans,
                shows,
                placed,
                span: *span,
            });
        }
        for (v, var) in self.problem.variables.iter().enumerate() {
            if !sampled.contains_key(&v) {
                self.errors.push(CheckError::NeverSampled {
                    name: var.name.clone(),
                    span: var.span,
                });
            }
        }
    }

    /// Checks the `box_a at pa` arguments of channel `ch` on the `index`-th sample line and
    /// adds them to `placed`. Only `obstacles` draws placed objects, and the pose must be an
    /// SE3 variable that an earlier line samples: the image is rendered from its value
    /// before this factor runs, and the module need not read it as conditioning.
    fn placed_in_image(
        &mut self,
        channel: &Ident,
        ch: Channel,
        args: &[(Ident, Ident)],
        index: usize,
        sampled: &HashMap<VarId, (usize, Span)>,
        placed: &mut Vec<(EntityId, VarId)>,
    ) {
        for (object, var) in args {
            if ch != Channel::Obstacles {
                self.errors.push(CheckError::WrongArgumentType {
                    kind: channel.name.clone(),
                    message: "only `obstacles` draws an object at a pose (`obstacles(box at p)`)"
                        .into(),
                    span: object.span,
                });
                continue;
            }
            let e = self.entity_arg("obstacles", object, EntityKind::Object);
            let Some(v) = self.variable_ref(var) else {
                continue;
            };
            let ty = self.problem.variables[v].ty;
            if ty != VarType::Se3 {
                let message = format!(
                    "expected an SE3 variable after `at`, found `{}` of type {}",
                    var.name,
                    self.type_name(ty)
                );
                self.errors.push(CheckError::WrongArgumentType {
                    kind: "obstacles".into(),
                    message,
                    span: var.span,
                });
                continue;
            }
            if !matches!(sampled.get(&v), Some((i, _)) if *i < index) {
                self.errors.push(CheckError::PlacedNotSampledBefore {
                    name: var.name.clone(),
                    span: var.span,
                });
                continue;
            }
            if let Some(e) = e {
                placed.push((e, v));
            }
        }
    }

    /// Resolves a name that must be a variable.
    fn variable_ref(&mut self, id: &Ident) -> Option<VarId> {
        match self.lookup(&id.name) {
            Some(Symbol::Var(v)) => Some(v),
            Some(_) => {
                self.errors.push(CheckError::TypeMismatch {
                    expected: "a variable".into(),
                    found: format!("`{}`, which is not a variable", id.name),
                    span: id.span,
                });
                None
            }
            None => {
                let vars = self.names_where(|s| matches!(s, Symbol::Var(_)));
                self.unknown("variable", id, vars);
                None
            }
        }
    }
}
