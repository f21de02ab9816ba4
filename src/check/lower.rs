//! Lowering of constraint bodies: expressions to [`PoseExpr`] / [`Expr`], kind calls to
//! [`ConstraintKind`], with type and dimension checks.

use super::{CheckError, Checker, Symbol};
use crate::check::problem::*;
use crate::syntax::ast::{self, Arg, CmpOp, ExprKind as Ast};
use crate::syntax::Span;

/// Names of the built-in constraint kinds written as calls.
const KINDS: [&str; 7] = [
    "grasp",
    "place",
    "joint_limits",
    "collision_free",
    "assembly",
    "in_area",
    "above",
];

/// Names of the functions of the algebraic language (`inv` is the pose inverse, `pose` the
/// pose literal).
const FUNCS: [&str; 11] = [
    "sqrt", "sin", "cos", "abs", "min", "max", "norm", "dot", "inv", "axis", "pose",
];

/// The arguments of a pose literal, in order; the first three are lengths, the rest angles.
const LITERAL_ARGS: [&str; 6] = ["x", "y", "z", "roll", "pitch", "yaw"];

/// The world coordinates of a pose term's origin or local axis, as expressions: constants
/// for a literal, pose coordinates (evaluated by the pose kinematics) otherwise.
fn pose_vector(pose: PoseExpr, of: PosePart) -> Expr {
    let items = match pose.literal_isometry() {
        Some(iso) => {
            let v = match of {
                PosePart::Position => iso.translation.vector,
                _ => iso.rotation * nalgebra::Vector3::ith(of.block() - 1, 1.0),
            };
            v.iter().map(|&value| Expr::Const { value }).collect()
        }
        None => (0..3)
            .map(|row| Expr::PoseCoordinate {
                pose: pose.clone(),
                of,
                row,
            })
            .collect(),
    };
    Expr::Vector { items }
}

/// One term `coefficient · q_i · q_j` of a quadratic form in a quaternion's components.
type Quadratic = (f64, usize, usize);

/// The rotation matrix of a quaternion (w, x, y, z) divided by its squared norm, as sums of
/// `coefficient · q_i · q_j`: `ROTATION[m][r]` is row r of column m (the world direction of
/// local axis m). Homogeneous of degree 0, so it is the rotation of the normalized
/// quaternion, and its gradient that of the normalized use of the stored four numbers.
const ROTATION: [[&[Quadratic]; 3]; 3] = [
    [
        &[(1.0, 0, 0), (1.0, 1, 1), (-1.0, 2, 2), (-1.0, 3, 3)],
        &[(2.0, 1, 2), (2.0, 0, 3)],
        &[(2.0, 1, 3), (-2.0, 0, 2)],
    ],
    [
        &[(2.0, 1, 2), (-2.0, 0, 3)],
        &[(1.0, 0, 0), (-1.0, 1, 1), (1.0, 2, 2), (-1.0, 3, 3)],
        &[(2.0, 2, 3), (2.0, 0, 1)],
    ],
    [
        &[(2.0, 1, 3), (2.0, 0, 2)],
        &[(2.0, 2, 3), (-2.0, 0, 1)],
        &[(1.0, 0, 0), (-1.0, 1, 1), (-1.0, 2, 2), (1.0, 3, 3)],
    ],
];

/// `Σ coefficient · q_i · q_j` over the quaternion's component expressions.
fn quadratic(q: &[Expr; 4], terms: &[Quadratic]) -> Expr {
    let mul = |a: Expr, b: Expr| Expr::Binary {
        op: BinOp::Mul,
        a: Box::new(a),
        b: Box::new(b),
    };
    let term = |&(c, i, j): &Quadratic| {
        let product = mul(q[i].clone(), q[j].clone());
        (c, mul(Expr::Const { value: c.abs() }, product))
    };
    let mut items = terms.iter().map(term);
    let (c0, first) = items.next().expect("a term");
    let first = if c0 < 0.0 {
        Expr::Neg { a: Box::new(first) }
    } else {
        first
    };
    items.fold(first, |acc, (c, t)| Expr::Binary {
        op: if c < 0.0 { BinOp::Sub } else { BinOp::Add },
        a: Box::new(acc),
        b: Box::new(t),
    })
}

const XYZ: &[&str] = &["x", "y", "z"];
const XY: &[&str] = &["x", "y"];
const SE3_FIELDS: &[(&str, usize, usize)] = &[
    ("x", 0, 1),
    ("y", 1, 1),
    ("z", 2, 1),
    ("qw", 3, 1),
    ("qx", 4, 1),
    ("qy", 5, 1),
    ("qz", 6, 1),
    ("pos", 0, 3),
    ("quat", 3, 4),
];
const SE2_FIELDS: &[(&str, usize, usize)] =
    &[("x", 0, 1), ("y", 1, 1), ("theta", 2, 1), ("pos", 0, 2)];
const VEC_FIELDS: &[(&str, usize, usize)] = &[("x", 0, 1), ("y", 1, 1), ("z", 2, 1), ("w", 3, 1)];

/// A lowered expression before it is known whether it is used as a pose or as a number.
#[derive(Debug, Clone)]
enum Value {
    /// A term that is only a pose: a frame by FK, a start pose, a composition, an inverse.
    Pose(PoseExpr),
    /// A bare SE3 or SE2 variable: a pose, or its stored coordinates as a vector.
    PoseVar(VarId),
    Num {
        expr: Expr,
        dim: usize,
    },
    Robot(RobotId),
    Entity(EntityId),
    /// `robot.frame`, waiting for its joint arguments.
    Frame {
        robot: RobotId,
        link: String,
    },
    /// `box.size`, `goal.center`: a group of scalar scene values, component `i` of which
    /// is `field(i)`.
    SceneGroup {
        entity: EntityId,
        prefix: &'static str,
        comps: &'static [&'static str],
        field: fn(usize) -> SceneField,
    },
}

/// Coordinates `range` of an object's start pose, as a vector.
fn start_vector(entity: EntityId, range: std::ops::Range<usize>) -> Expr {
    Expr::Vector {
        items: range
            .map(|i| Expr::SceneValue {
                entity,
                field: SceneField::ObjectStart(i),
            })
            .collect(),
    }
}

/// The value of an expression of numbers (with `+ - * /` and unary `-`), and the units it
/// was written with; `None` where it reads anything else.
fn constant(e: &ast::Expr) -> Option<(f64, Vec<ast::Unit>)> {
    match &e.kind {
        Ast::Number { value, unit } => Some((*value, unit.iter().copied().collect())),
        Ast::Neg(a) => constant(a).map(|(v, u)| (-v, u)),
        Ast::Binary { op, a, b } => {
            let ((x, mut units), (y, more)) = (constant(a)?, constant(b)?);
            units.extend(more);
            let v = match op {
                ast::BinOp::Add => x + y,
                ast::BinOp::Sub => x - y,
                ast::BinOp::Mul => x * y,
                ast::BinOp::Div => x / y,
            };
            Some((v, units))
        }
        _ => None,
    }
}

impl Checker {
    pub(super) fn type_name(&self, ty: VarType) -> String {
        match ty {
            VarType::Se3 => "SE3".into(),
            VarType::Se2 => "SE2".into(),
            VarType::R { n } => format!("R<{n}>"),
            VarType::Joints { robot } => format!("joints({})", self.problem.robots[robot].name),
        }
    }

    fn describe(&self, v: &Value) -> String {
        match v {
            Value::Pose(_) => "a pose term".into(),
            Value::PoseVar(var) => {
                let var = &self.problem.variables[*var];
                format!("`{}` ({})", var.name, self.type_name(var.ty))
            }
            Value::Num { dim: 1, .. } => "a number".into(),
            Value::Num { dim, .. } => format!("a vector of dimension {dim}"),
            Value::Robot(r) => format!("robot `{}`", self.problem.robots[*r].name),
            Value::Entity(e) => {
                let e = &self.problem.entities[*e];
                format!("{:?} `{}`", e.kind, e.name).to_lowercase()
            }
            Value::Frame { robot, .. } => format!(
                "a frame of robot `{}` without joints",
                self.problem.robots[*robot].name
            ),
            Value::SceneGroup { comps, .. } => format!("a vector of dimension {}", comps.len()),
        }
    }

    fn mismatch(&mut self, expected: &str, found: &Value, span: Span) {
        let found = self.describe(found);
        self.errors.push(CheckError::TypeMismatch {
            expected: expected.into(),
            found,
            span,
        });
    }

    fn as_pose(&mut self, v: Value, span: Span) -> Option<PoseExpr> {
        match v {
            Value::Pose(p) => Some(p),
            Value::PoseVar(var) => Some(PoseExpr::Var { var }),
            other => {
                self.mismatch(
                    "a pose (an SE3/SE2 variable, `robot.frame(q)`, `object.start`, `pose(...)`)",
                    &other,
                    span,
                );
                None
            }
        }
    }

    fn as_num(&mut self, v: Value, span: Span) -> Option<(Expr, usize)> {
        match v {
            Value::Num { expr, dim } => Some((expr, dim)),
            Value::PoseVar(var) => {
                let len = self.problem.variables[var].dim;
                Some((Expr::Slice { var, start: 0, len }, len))
            }
            Value::SceneGroup {
                entity,
                comps,
                field,
                ..
            } => Some((
                Expr::Vector {
                    items: (0..comps.len())
                        .map(|i| Expr::SceneValue {
                            entity,
                            field: field(i),
                        })
                        .collect(),
                },
                comps.len(),
            )),
            other => {
                self.mismatch("a number or a vector", &other, span);
                None
            }
        }
    }

    fn num(&mut self, e: &ast::Expr) -> Option<(Expr, usize)> {
        let v = self.value(e)?;
        self.as_num(v, e.span)
    }

    fn pose(&mut self, e: &ast::Expr) -> Option<PoseExpr> {
        let v = self.value(e)?;
        self.as_pose(v, e.span)
    }

    /// Lowers an expression; reports errors and returns `None` where it cannot.
    fn value(&mut self, e: &ast::Expr) -> Option<Value> {
        match &e.kind {
            Ast::Number { value, .. } => Some(Value::Num {
                expr: Expr::Const { value: *value },
                dim: 1,
            }),
            Ast::Name(name) => self.name_value(name, e.span),
            Ast::Member { base, field } => {
                let b = self.value(base)?;
                self.member(b, field, base.span)
            }
            Ast::Index { base, start, end } => {
                let b = self.value(base)?;
                self.index(b, *start, *end, e.span)
            }
            Ast::Call { callee, args } => self.call(callee, args, e.span),
            Ast::Vector(items) => {
                if items.is_empty() {
                    self.errors.push(CheckError::DimensionMismatch {
                        message: "a vector needs at least one component".into(),
                        span: e.span,
                    });
                    return None;
                }
                let mut out = Vec::new();
                for item in items {
                    let (x, dim) = self.num(item)?;
                    if dim != 1 {
                        self.errors.push(CheckError::DimensionMismatch {
                            message: format!(
                                "vector components must be numbers, this one has dimension {dim}"
                            ),
                            span: item.span,
                        });
                        return None;
                    }
                    out.push(x);
                }
                let dim = out.len();
                Some(Value::Num {
                    expr: Expr::Vector { items: out },
                    dim,
                })
            }
            Ast::Neg(a) => {
                let (x, dim) = self.num(a)?;
                Some(Value::Num {
                    expr: Expr::Neg { a: Box::new(x) },
                    dim,
                })
            }
            Ast::Binary { op, a, b } => {
                let va = self.value(a);
                let vb = self.value(b);
                let (va, vb) = (va?, vb?);
                self.binary(*op, va, vb, a.span, b.span, e.span)
            }
        }
    }

    fn name_value(&mut self, name: &str, span: Span) -> Option<Value> {
        match self.lookup(name) {
            Some(Symbol::Var(v)) => {
                let var = &self.problem.variables[v];
                Some(match var.ty {
                    VarType::Se3 | VarType::Se2 => Value::PoseVar(v),
                    _ => Value::Num {
                        expr: Expr::Slice {
                            var: v,
                            start: 0,
                            len: var.dim,
                        },
                        dim: var.dim,
                    },
                })
            }
            Some(Symbol::Robot(r)) => Some(Value::Robot(r)),
            Some(Symbol::Entity(e)) => Some(Value::Entity(e)),
            Some(Symbol::Constraint) => {
                self.errors.push(CheckError::TypeMismatch {
                    expected: "a value".into(),
                    found: format!("constraint `{name}`"),
                    span,
                });
                None
            }
            None if FUNCS.contains(&name) || KINDS.contains(&name) => {
                self.errors.push(CheckError::TypeMismatch {
                    expected: "a value".into(),
                    found: format!("`{name}` without arguments; call it as `{name}(...)`"),
                    span,
                });
                None
            }
            None => {
                let id = ast::Ident {
                    name: name.to_string(),
                    span,
                };
                let names = self.names_where(|s| s != Symbol::Constraint);
                self.unknown("name", &id, names);
                None
            }
        }
    }

    fn member(&mut self, base: Value, field: &ast::Ident, base_span: Span) -> Option<Value> {
        let f = field.name.as_str();
        let unknown_field = |c: &mut Checker, context: String, options: Vec<String>| {
            let what = if context.contains("robot") {
                "frame"
            } else {
                "field"
            };
            c.unknown_in(what, &context, field, options);
            None
        };
        match base {
            Value::Robot(r) => {
                let robot = &self.problem.robots[r];
                if let Some((_, link)) = robot.frames.iter().find(|(a, _)| a == f) {
                    return Some(Value::Frame {
                        robot: r,
                        link: link.clone(),
                    });
                }
                if self.broken_robots.contains(&r) {
                    return None;
                }
                let what = format!(" of robot `{}`", robot.name);
                let aliases: Vec<String> = robot.frames.iter().map(|(a, _)| a.clone()).collect();
                unknown_field(self, what, aliases)
            }
            Value::Entity(e) => {
                let entity = &self.problem.entities[e];
                let group = |prefix, comps, field| Value::SceneGroup {
                    entity: e,
                    prefix,
                    comps,
                    field,
                };
                let scalar = |field| Value::Num {
                    expr: Expr::SceneValue { entity: e, field },
                    dim: 1,
                };
                let found = match (entity.kind, f) {
                    (EntityKind::Object, "start") => {
                        Some(Value::Pose(PoseExpr::Start { object: e }))
                    }
                    (EntityKind::Object, "size") => {
                        Some(group("size", XYZ, SceneField::ObjectSize))
                    }
                    (EntityKind::Region | EntityKind::BaseArea, "center") => {
                        Some(group("center", XY, SceneField::Center))
                    }
                    (EntityKind::Region | EntityKind::BaseArea | EntityKind::Table, "size") => {
                        Some(group("size", XY, SceneField::Size))
                    }
                    (EntityKind::Table, "thickness") => Some(scalar(SceneField::TableThickness)),
                    (EntityKind::Table, "height") => Some(scalar(SceneField::TableHeight)),
                    _ => None,
                };
                if found.is_some() {
                    return found;
                }
                let options = match entity.kind {
                    EntityKind::Object => vec!["start", "size"],
                    EntityKind::Region | EntityKind::BaseArea => vec!["center", "size"],
                    EntityKind::Table => vec!["size", "thickness", "height"],
                    EntityKind::Obstacles => vec![],
                };
                let what = format!(" of `{}`", entity.name);
                unknown_field(self, what, options.into_iter().map(String::from).collect())
            }
            Value::SceneGroup {
                entity,
                prefix,
                comps,
                field: component,
            } => {
                if let Some(i) = comps.iter().position(|c| *c == f) {
                    return Some(Value::Num {
                        expr: Expr::SceneValue {
                            entity,
                            field: component(i),
                        },
                        dim: 1,
                    });
                }
                let what = format!(" of `{prefix}`");
                unknown_field(self, what, comps.iter().map(|c| c.to_string()).collect())
            }
            Value::Pose(PoseExpr::Start { object }) => {
                if let Some(&(_, start, len)) = SE3_FIELDS.iter().find(|(n, _, _)| *n == f) {
                    return Some(Value::Num {
                        expr: if len == 1 {
                            Expr::SceneValue {
                                entity: object,
                                field: SceneField::ObjectStart(start),
                            }
                        } else {
                            start_vector(object, start..start + len)
                        },
                        dim: len,
                    });
                }
                let names = SE3_FIELDS.iter().map(|(n, _, _)| n.to_string()).collect();
                unknown_field(self, " of a start pose".into(), names)
            }
            Value::PoseVar(var) => self.var_component(var, 0, None, field),
            // a robot frame, a product, an inverse, a literal: its origin
            Value::Pose(pose) => {
                let pos = pose_vector(pose, PosePart::Position);
                match (f, pos) {
                    ("pos", pos) => Some(Value::Num { expr: pos, dim: 3 }),
                    (_, Expr::Vector { mut items }) if XYZ.contains(&f) => {
                        let row = XYZ.iter().position(|a| *a == f).expect("an axis");
                        Some(Value::Num {
                            expr: items.swap_remove(row),
                            dim: 1,
                        })
                    }
                    _ => {
                        let names = ["pos", "x", "y", "z"].map(String::from).to_vec();
                        unknown_field(self, " of a pose term".into(), names)
                    }
                }
            }
            // a computed vector (`axis(p, y).z`, `[a, b].x`)
            Value::Num {
                expr: Expr::Vector { mut items },
                dim,
            } => match VEC_FIELDS.iter().find(|(n, s, _)| *n == f && *s < dim) {
                Some(&(_, s, _)) => Some(Value::Num {
                    expr: items.swap_remove(s),
                    dim: 1,
                }),
                None => {
                    let names = VEC_FIELDS[..dim.min(4)].iter().map(|c| c.0.to_string());
                    unknown_field(self, " of a vector".into(), names.collect())
                }
            },
            Value::Num {
                expr: Expr::Slice { var, start, len },
                ..
            } => self.var_component(var, start, Some(len), field),
            other => {
                self.mismatch(
                    "a variable, a robot or a scene entity before `.`",
                    &other,
                    base_span,
                );
                None
            }
        }
    }

    /// `.field` of a variable (`whole` = None) or of a slice of it.
    fn var_component(
        &mut self,
        var: VarId,
        start: usize,
        sub_len: Option<usize>,
        field: &ast::Ident,
    ) -> Option<Value> {
        let v = &self.problem.variables[var];
        let table: &[(&str, usize, usize)] = match (sub_len, v.ty) {
            (None, VarType::Se3) => SE3_FIELDS,
            (None, VarType::Se2) => SE2_FIELDS,
            (None, VarType::Joints { .. }) => &[],
            _ => VEC_FIELDS,
        };
        let len = sub_len.unwrap_or(v.dim);
        let fits: Vec<(&str, usize, usize)> = table
            .iter()
            .copied()
            .filter(|(_, s, l)| s + l <= len)
            .collect();
        if let Some((_, s, l)) = fits.iter().find(|(n, _, _)| *n == field.name) {
            return Some(Value::Num {
                expr: Expr::Slice {
                    var,
                    start: start + s,
                    len: *l,
                },
                dim: *l,
            });
        }
        let context = format!(" of `{}`", v.name);
        let names: Vec<&str> = fits.iter().map(|(n, _, _)| *n).collect();
        if names.is_empty() {
            self.errors.push(CheckError::UnknownName {
                what: "component".into(),
                context,
                name: field.name.clone(),
                span: field.span,
                suggestion: None,
            });
            return None;
        }
        self.unknown_in("component", &context, field, names);
        None
    }

    fn index(
        &mut self,
        base: Value,
        start: usize,
        end: Option<usize>,
        span: Span,
    ) -> Option<Value> {
        let (expr, dim) = self.as_num(base, span)?;
        let stop = end.unwrap_or(start.saturating_add(1));
        if start >= stop || stop > dim {
            let what = match end {
                Some(e) => format!("[{start}..{e}]"),
                None => format!("[{start}]"),
            };
            self.errors.push(CheckError::IndexOutOfRange {
                message: format!("{what} of a value of dimension {dim}"),
                span,
            });
            return None;
        }
        let len = stop - start;
        let expr = match expr {
            Expr::Slice { var, start: s, .. } => Expr::Slice {
                var,
                start: s + start,
                len,
            },
            Expr::Vector { mut items } => {
                let mut picked: Vec<Expr> = items.drain(start..stop).collect();
                if len == 1 {
                    picked.pop().expect("one item")
                } else {
                    Expr::Vector { items: picked }
                }
            }
            _ => {
                self.errors.push(CheckError::TypeMismatch {
                    expected: "a variable, a slice of one or a vector literal before `[`".into(),
                    found: "a computed value".into(),
                    span,
                });
                return None;
            }
        };
        Some(Value::Num { expr, dim: len })
    }

    fn positional<'a>(&mut self, what: &str, args: &'a [Arg]) -> Option<Vec<&'a ast::Expr>> {
        let mut out = Vec::new();
        for a in args {
            match a {
                Arg::Positional(e) => out.push(e),
                other => {
                    self.errors.push(CheckError::WrongArgumentType {
                        kind: what.into(),
                        message: "takes plain arguments (no `name = value`, no `at`)".into(),
                        span: other.span(),
                    });
                    return None;
                }
            }
        }
        Some(out)
    }

    fn arity(&mut self, what: &str, expected: &str, n: usize, found: usize, span: Span) -> bool {
        if n == found {
            return true;
        }
        self.errors.push(CheckError::WrongArgumentCount {
            kind: what.into(),
            expected: expected.into(),
            found,
            span,
        });
        false
    }

    fn call(&mut self, callee: &ast::Expr, args: &[Arg], span: Span) -> Option<Value> {
        if let Ast::Name(name) = &callee.kind {
            if FUNCS.contains(&name.as_str()) {
                return self.function(name, args, span);
            }
            if KINDS.contains(&name.as_str()) {
                self.errors.push(CheckError::NotAConstraint {
                    message: format!(
                        "`{name}(...)` is a constraint on its own and cannot be part of an expression"
                    ),
                    span,
                });
                return None;
            }
        }
        match self.value(callee)? {
            Value::Frame { robot, link } => {
                let (q, base) = self.robot_args(robot, args, span)?;
                Some(Value::Pose(PoseExpr::Frame {
                    robot,
                    link,
                    q,
                    base,
                }))
            }
            Value::Robot(r) => {
                self.errors.push(CheckError::TypeMismatch {
                    expected: "a value".into(),
                    found: format!(
                        "robot `{}` at joints, which is a collision body (only in `collision_free`); \
                         for a frame write `{}.FRAME(q)`",
                        self.problem.robots[r].name, self.problem.robots[r].name
                    ),
                    span,
                });
                None
            }
            other => {
                self.mismatch(
                    "a function or `robot.frame` before `(`",
                    &other,
                    callee.span,
                );
                None
            }
        }
    }

    fn function(&mut self, name: &str, args: &[Arg], span: Span) -> Option<Value> {
        let args = self.positional(name, args)?;
        let (n, shape) = match name {
            "min" | "max" | "dot" => (2, "2 arguments of equal dimension"),
            "inv" => (1, "1 pose argument"),
            "axis" => (2, "2 arguments (a pose, an axis x, y or z)"),
            "pose" => (6, "6 numbers (x, y, z, roll, pitch, yaw)"),
            _ => (1, "1 argument"),
        };
        if !self.arity(name, shape, n, args.len(), span) {
            return None;
        }
        if name == "inv" {
            let p = self.pose(args[0])?;
            return Some(Value::Pose(PoseExpr::Inverse { a: Box::new(p) }));
        }
        if name == "axis" {
            return self.axis(args[0], args[1]);
        }
        if name == "pose" {
            return self.literal(&args);
        }
        let mut lowered = Vec::new();
        for a in &args {
            lowered.push(self.num(a));
        }
        let lowered: Vec<(Expr, usize)> = lowered.into_iter().collect::<Option<_>>()?;
        if n == 2 && lowered[0].1 != lowered[1].1 {
            self.errors.push(CheckError::DimensionMismatch {
                message: format!(
                    "`{name}` needs arguments of equal dimension, found {} and {}",
                    lowered[0].1, lowered[1].1
                ),
                span,
            });
            return None;
        }
        let func = match name {
            "sqrt" => Func::Sqrt,
            "sin" => Func::Sin,
            "cos" => Func::Cos,
            "abs" => Func::Abs,
            "min" => Func::Min,
            "max" => Func::Max,
            "norm" => Func::Norm,
            _ => Func::Dot,
        };
        let dim = match func {
            Func::Norm | Func::Dot => 1,
            _ => lowered[0].1,
        };
        Some(Value::Num {
            expr: Expr::Call {
                func,
                args: lowered.into_iter().map(|(e, _)| e).collect(),
            },
            dim,
        })
    }

    /// `axis(p, m)`: the world direction of local axis m of pose term p. Of an SE3 variable
    /// or a start pose it is lowered to arithmetic on the quaternion (so plans written before
    /// pose coordinates existed keep their form); of a literal it is constant; of any other
    /// term (a robot frame, a product, an SE2 variable) it is three pose coordinates.
    fn axis(&mut self, pose: &ast::Expr, axis: &ast::Expr) -> Option<Value> {
        let p = self.value(pose);
        let m = match &axis.kind {
            Ast::Name(n) => XYZ.iter().position(|a| a == n),
            _ => None,
        };
        if m.is_none() {
            self.errors.push(CheckError::WrongArgumentType {
                kind: "axis".into(),
                message: "the second argument is a local axis: `x`, `y` or `z`".into(),
                span: axis.span,
            });
        }
        let quat: [Expr; 4] = match p? {
            Value::PoseVar(var) if self.problem.variables[var].ty == VarType::Se3 => {
                [3, 4, 5, 6].map(|start| Expr::Slice { var, start, len: 1 })
            }
            Value::Pose(PoseExpr::Start { object }) => [3, 4, 5, 6].map(|i| Expr::SceneValue {
                entity: object,
                field: SceneField::ObjectStart(i),
            }),
            other => {
                let m = m?;
                let p = self.as_pose(other, pose.span)?;
                return Some(Value::Num {
                    expr: pose_vector(p, PosePart::axis(m)),
                    dim: 3,
                });
            }
        };
        let column = &ROTATION[m?];
        let norm2 = quadratic(&quat, &[(1.0, 0, 0), (1.0, 1, 1), (1.0, 2, 2), (1.0, 3, 3)]);
        let items = column
            .iter()
            .map(|terms| Expr::Binary {
                op: BinOp::Div,
                a: Box::new(quadratic(&quat, terms)),
                b: Box::new(norm2.clone()),
            })
            .collect();
        Some(Value::Num {
            expr: Expr::Vector { items },
            dim: 3,
        })
    }

    /// `pose(x, y, z, roll, pitch, yaw)`: six constant numbers; lengths may not carry an
    /// angle unit nor angles a length unit.
    fn literal(&mut self, args: &[&ast::Expr]) -> Option<Value> {
        let mut values = [0.0; 6];
        let mut ok = true;
        for (i, a) in args.iter().enumerate() {
            let (what, wrong) = if i < 3 {
                (
                    "a length",
                    [ast::Unit::Degree, ast::Unit::Radian].as_slice(),
                )
            } else {
                (
                    "an angle",
                    [
                        ast::Unit::Metre,
                        ast::Unit::Centimetre,
                        ast::Unit::Millimetre,
                    ]
                    .as_slice(),
                )
            };
            let problem = match constant(a) {
                Some((v, _)) if !v.is_finite() => format!("is not a finite number ({v})"),
                Some((v, units)) if !units.iter().any(|u| wrong.contains(u)) => {
                    values[i] = v;
                    continue;
                }
                Some(_) => format!("is {what}, so its unit must be one too"),
                None => "must be a constant number (a pose term that moves is written with \
                         a variable and a pose equality)"
                    .into(),
            };
            self.errors.push(CheckError::WrongArgumentType {
                kind: "pose".into(),
                message: format!("argument {} (`{}`) {problem}", i + 1, LITERAL_ARGS[i]),
                span: a.span,
            });
            ok = false;
        }
        ok.then(|| {
            Value::Pose(PoseExpr::Literal {
                position: [values[0], values[1], values[2]],
                rpy: [values[3], values[4], values[5]],
            })
        })
    }

    fn binary(
        &mut self,
        op: ast::BinOp,
        a: Value,
        b: Value,
        a_span: Span,
        b_span: Span,
        span: Span,
    ) -> Option<Value> {
        let posey = |v: &Value| matches!(v, Value::Pose(_) | Value::PoseVar(_));
        let pose_only = |v: &Value| matches!(v, Value::Pose(_));
        if op == ast::BinOp::Mul && posey(&a) && posey(&b) {
            let pa = self.as_pose(a, a_span)?;
            let pb = self.as_pose(b, b_span)?;
            return Some(Value::Pose(PoseExpr::Compose {
                a: Box::new(pa),
                b: Box::new(pb),
            }));
        }
        if pose_only(&a) || pose_only(&b) {
            let (bad, bad_span) = if pose_only(&a) {
                (&a, a_span)
            } else {
                (&b, b_span)
            };
            let expected = if op == ast::BinOp::Mul {
                "a pose on both sides of a composition `*`"
            } else {
                "a number or a vector (poses only compose with `*`)"
            };
            self.mismatch(expected, bad, bad_span);
            return None;
        }
        let (ea, da) = self.as_num(a, a_span)?;
        let (eb, db) = self.as_num(b, b_span)?;
        let scalar_ok = matches!(op, ast::BinOp::Mul | ast::BinOp::Div);
        let dim = if da == db {
            da
        } else if scalar_ok && (da == 1 || db == 1) {
            da.max(db)
        } else {
            let symbol = match op {
                ast::BinOp::Add => "+",
                ast::BinOp::Sub => "-",
                ast::BinOp::Mul => "*",
                ast::BinOp::Div => "/",
            };
            self.errors.push(CheckError::DimensionMismatch {
                message: format!("`{symbol}` of dimensions {da} and {db}"),
                span,
            });
            return None;
        };
        let op = match op {
            ast::BinOp::Add => BinOp::Add,
            ast::BinOp::Sub => BinOp::Sub,
            ast::BinOp::Mul => BinOp::Mul,
            ast::BinOp::Div => BinOp::Div,
        };
        Some(Value::Num {
            expr: Expr::Binary {
                op,
                a: Box::new(ea),
                b: Box::new(eb),
            },
            dim,
        })
    }

    /// The joints (and, for a mobile robot, the SE2 base) of a robot term.
    fn robot_args(
        &mut self,
        robot: RobotId,
        args: &[Arg],
        span: Span,
    ) -> Option<(VarId, Option<VarId>)> {
        let r = &self.problem.robots[robot];
        let (name, mobile) = (r.name.clone(), r.mobile);
        let args = self.positional(&name, args)?;
        match (mobile, args.len()) {
            (true, 1) => {
                self.errors.push(CheckError::MobileBase {
                    robot: name.clone(),
                    message: format!(
                        "is mobile and needs its SE2 base: write `{name}.FRAME(q, base)` or `{name}(q, base)`"
                    ),
                    span,
                });
                return None;
            }
            (false, 2) => {
                self.errors.push(CheckError::MobileBase {
                    robot: name.clone(),
                    message: "has a fixed base and takes no base argument".into(),
                    span,
                });
                return None;
            }
            (true, 2) | (false, 1) => {}
            (_, found) => {
                let expected = if mobile {
                    "2 arguments (joints, SE2 base)"
                } else {
                    "1 argument (joints)"
                };
                self.errors.push(CheckError::WrongArgumentCount {
                    kind: name,
                    expected: expected.into(),
                    found,
                    span,
                });
                return None;
            }
        }
        let want = format!("joints({name})");
        let q = self.var_arg(&name, args[0], &want, |ty| ty == VarType::Joints { robot });
        let base = match args.get(1) {
            Some(b) => Some(self.var_arg(&name, b, "an SE2 variable (the base)", |ty| {
                ty == VarType::Se2
            })?),
            None => None,
        };
        Some((q?, base))
    }

    /// An argument that must be a variable whose type satisfies `ok`.
    fn var_arg(
        &mut self,
        kind: &str,
        e: &ast::Expr,
        want: &str,
        ok: impl Fn(VarType) -> bool,
    ) -> Option<VarId> {
        if let Ast::Name(n) = &e.kind {
            match self.lookup(n) {
                Some(Symbol::Var(v)) if ok(self.problem.variables[v].ty) => return Some(v),
                Some(Symbol::Var(v)) => {
                    let var = &self.problem.variables[v];
                    let message = format!(
                        "expected {want}, found `{n}` of type {}",
                        self.type_name(var.ty)
                    );
                    self.errors.push(CheckError::WrongArgumentType {
                        kind: kind.into(),
                        message,
                        span: e.span,
                    });
                    return None;
                }
                None => {
                    self.name_value(n, e.span);
                    return None;
                }
                Some(_) => {}
            }
        }
        self.errors.push(CheckError::WrongArgumentType {
            kind: kind.into(),
            message: format!("expected {want}, found an expression that is not a variable"),
            span: e.span,
        });
        None
    }

    /// An argument that must name a scene entity of the given kind.
    pub(super) fn entity_arg(
        &mut self,
        kind: &str,
        id: &ast::Ident,
        want: EntityKind,
    ) -> Option<EntityId> {
        let wanted = format!("{want:?}").to_lowercase();
        let a = |w: &str| {
            if w.starts_with(['a', 'e', 'i', 'o', 'u']) {
                "an"
            } else {
                "a"
            }
        };
        match self.lookup(&id.name) {
            Some(Symbol::Entity(e)) if self.problem.entities[e].kind == want => Some(e),
            Some(Symbol::Entity(e)) => {
                let found = format!("{:?}", self.problem.entities[e].kind).to_lowercase();
                self.errors.push(CheckError::WrongArgumentType {
                    kind: kind.into(),
                    message: format!(
                        "expected {} {wanted}, found `{}`, {} {found}",
                        a(&wanted),
                        id.name,
                        a(&found)
                    ),
                    span: id.span,
                });
                None
            }
            None => {
                let names = self.names_where(|s| matches!(s, Symbol::Entity(_)));
                self.unknown(&wanted, id, names);
                None
            }
            Some(_) => {
                self.errors.push(CheckError::WrongArgumentType {
                    kind: kind.into(),
                    message: format!("expected a {wanted}, found `{}`", id.name),
                    span: id.span,
                });
                None
            }
        }
    }

    fn entity_expr(&mut self, kind: &str, e: &ast::Expr, want: EntityKind) -> Option<EntityId> {
        if let Ast::Name(n) = &e.kind {
            let id = ast::Ident {
                name: n.clone(),
                span: e.span,
            };
            return self.entity_arg(kind, &id, want);
        }
        self.errors.push(CheckError::WrongArgumentType {
            kind: kind.into(),
            message: format!("expected the name of a {want:?}").to_lowercase(),
            span: e.span,
        });
        None
    }

    /// `object at POSE` where the pose must be a plain SE3 variable.
    fn placed_var(&mut self, kind: &str, a: &Arg, want: &str) -> Option<(EntityId, VarId)> {
        let Arg::Placed { object, pose, .. } = a else {
            self.errors.push(CheckError::WrongArgumentType {
                kind: kind.into(),
                message: format!("expected {want}"),
                span: a.span(),
            });
            return None;
        };
        let e = self.entity_arg(kind, object, EntityKind::Object);
        let v = self.var_arg(kind, pose, "an SE3 variable after `at`", |t| {
            t == VarType::Se3
        });
        Some((e?, v?))
    }

    pub(super) fn constraint_kind(
        &mut self,
        body: &ast::ConstraintBody,
        span: Span,
    ) -> Option<ConstraintKind> {
        if let Some((op, op_span, rhs)) = &body.cmp {
            return self.comparison(&body.lhs, *op, *op_span, rhs, span);
        }
        let Ast::Call { callee, args } = &body.lhs.kind else {
            self.errors.push(CheckError::NotAConstraint {
                message: "an expression without a comparison".into(),
                span: body.lhs.span,
            });
            return None;
        };
        let Ast::Name(kind) = &callee.kind else {
            self.errors.push(CheckError::NotAConstraint {
                message: "only constraint kinds can stand without a comparison".into(),
                span: body.lhs.span,
            });
            return None;
        };
        let kspan = body.lhs.span;
        let positional = |c: &mut Checker| c.positional(kind, args);
        match kind.as_str() {
            "grasp" => {
                let a = positional(self)?;
                if !self.arity(
                    kind,
                    "2 arguments (object, SE3 pose of the object in the gripper)",
                    2,
                    a.len(),
                    kspan,
                ) {
                    return None;
                }
                let object = self.entity_expr(kind, a[0], EntityKind::Object);
                let rel = self.var_arg(kind, a[1], "an SE3 variable", |t| t == VarType::Se3);
                Some(ConstraintKind::Grasp {
                    rel: rel?,
                    object: object?,
                })
            }
            "place" => self.place(args, kspan),
            "joint_limits" => {
                let a = positional(self)?;
                if !self.arity(kind, "1 argument (a joints variable)", 1, a.len(), kspan) {
                    return None;
                }
                let q = self.var_arg(kind, a[0], "a joints(robot) variable", |t| {
                    matches!(t, VarType::Joints { .. })
                })?;
                Some(ConstraintKind::JointLimits { q })
            }
            "in_area" => {
                let a = positional(self)?;
                if !self.arity(kind, "2 arguments (SE2 base, base area)", 2, a.len(), kspan) {
                    return None;
                }
                let base = self.var_arg(kind, a[0], "an SE2 variable", |t| t == VarType::Se2);
                let area = self.entity_expr(kind, a[1], EntityKind::BaseArea);
                Some(ConstraintKind::InArea {
                    base: base?,
                    area: area?,
                })
            }
            "assembly" => {
                if !self.arity(
                    kind,
                    "2 arguments (`a at pa`, `b at pb`)",
                    2,
                    args.len(),
                    kspan,
                ) {
                    return None;
                }
                let want = "`object at p` with p an SE3 variable";
                let a = self.placed_var(kind, &args[0], want);
                let b = self.placed_var(kind, &args[1], want);
                let ((object_a, pose_a), (object_b, pose_b)) = (a?, b?);
                Some(ConstraintKind::Assembly {
                    pose_a,
                    object_a,
                    pose_b,
                    object_b,
                })
            }
            "collision_free" => self.collision_free(args, kspan),
            "above" => self.above(args, kspan),
            _ => {
                let id = ast::Ident {
                    name: kind.clone(),
                    span: callee.span,
                };
                self.unknown("constraint kind", &id, KINDS.to_vec());
                None
            }
        }
    }

    fn comparison(
        &mut self,
        lhs: &ast::Expr,
        op: CmpOp,
        op_span: Span,
        rhs: &ast::Expr,
        span: Span,
    ) -> Option<ConstraintKind> {
        let l = self.value(lhs);
        let r = self.value(rhs);
        let (l, r) = (l?, r?);
        let is_pose = matches!(l, Value::Pose(_))
            || matches!(r, Value::Pose(_))
            || (matches!(l, Value::PoseVar(_)) && matches!(r, Value::PoseVar(_)));
        if is_pose {
            if op != CmpOp::Eq {
                self.errors.push(CheckError::TypeMismatch {
                    expected: "`==` between poses".into(),
                    found: "an inequality; poses can only be equal".into(),
                    span: op_span,
                });
                return None;
            }
            let pl = self.as_pose(l, lhs.span);
            let pr = self.as_pose(r, rhs.span);
            return Some(ConstraintKind::Pose { lhs: pl?, rhs: pr? });
        }
        let nl = self.as_num(l, lhs.span);
        let nr = self.as_num(r, rhs.span);
        let ((el, dl), (er, dr)) = (nl?, nr?);
        if dl != dr {
            self.errors.push(CheckError::DimensionMismatch {
                message: format!("the left side has dimension {dl}, the right side {dr}"),
                span,
            });
            return None;
        }
        Some(match op {
            CmpOp::Eq => ConstraintKind::Algebraic {
                lhs: el,
                cmp: Cmp::Eq,
                rhs: er,
            },
            CmpOp::Le => ConstraintKind::Algebraic {
                lhs: el,
                cmp: Cmp::Le,
                rhs: er,
            },
            CmpOp::Ge => ConstraintKind::Algebraic {
                lhs: er,
                cmp: Cmp::Le,
                rhs: el,
            },
        })
    }

    /// `place(o at p, region [, face = ±a] [, margin = d])` or `place(o at p, on = base, …)`.
    fn place(&mut self, args: &[Arg], span: Span) -> Option<ConstraintKind> {
        const KIND: &str = "place";
        let Some(first) = args.first() else {
            self.arity(
                KIND,
                "`object at p` and a region or `on = object`",
                1,
                0,
                span,
            );
            return None;
        };
        let placed = self.placed_var(KIND, first, "`object at p` with p an SE3 variable");
        let mut ok = placed.is_some();
        let mut region: Option<(EntityId, Span)> = None;
        let mut on: Option<(EntityId, Option<VarId>, Span)> = None;
        let mut face = None;
        let mut margin = None;
        for a in &args[1..] {
            match a {
                Arg::Positional(e) if region.is_none() => {
                    match self.entity_expr(KIND, e, EntityKind::Region) {
                        Some(r) => region = Some((r, e.span)),
                        None => ok = false,
                    }
                }
                Arg::Named { name, value, at } => {
                    if let (Some(at), false) = (at, name.name == "on") {
                        self.errors.push(CheckError::WrongArgumentType {
                            kind: KIND.into(),
                            message: format!(
                                "`at` follows only the object of `on = `, not `{} = `",
                                name.name
                            ),
                            span: at.span,
                        });
                        ok = false;
                    }
                    let seen = match name.name.as_str() {
                        "on" => {
                            let id = self.entity_expr(KIND, value, EntityKind::Object);
                            ok &= id.is_some();
                            let var = at.as_ref().map(|e| {
                                self.var_arg(KIND, e, "an SE3 variable after `at`", |t| {
                                    t == VarType::Se3
                                })
                            });
                            ok &= !matches!(var, Some(None));
                            let span = at.as_ref().map_or(value.span, |a| value.span.join(a.span));
                            on.replace((id.unwrap_or_default(), var.flatten(), span))
                                .is_some()
                        }
                        "face" => {
                            let f = self.face(value);
                            ok &= f.is_some();
                            face.replace(f.unwrap_or(Face::BOTTOM)).is_some()
                        }
                        "margin" => {
                            let m = self.length_option(KIND, "margin", value);
                            ok &= m.is_some();
                            margin.replace(m.unwrap_or_default()).is_some()
                        }
                        _ => {
                            let options = vec!["on", "face", "margin"];
                            self.unknown_in("option", " of `place`", name, options);
                            ok = false;
                            false
                        }
                    };
                    if seen {
                        self.errors.push(CheckError::WrongArgumentType {
                            kind: KIND.into(),
                            message: format!("`{}` is given twice", name.name),
                            span: name.span,
                        });
                        ok = false;
                    }
                }
                other => {
                    self.errors.push(CheckError::WrongArgumentType {
                        kind: KIND.into(),
                        message: "expected one region, then `on = `, `face = ` or `margin = `"
                            .into(),
                        span: other.span(),
                    });
                    ok = false;
                }
            }
        }
        if !ok {
            return None;
        }
        let (object, pose) = placed?;
        let support = match (region, on) {
            (Some((region, _)), None) => Support::Region { region },
            (None, Some((base, at, base_span))) => {
                if base == object {
                    let name = self.problem.entities[object].name.clone();
                    self.errors.push(CheckError::WrongArgumentType {
                        kind: KIND.into(),
                        message: format!("`{name}` cannot rest on itself"),
                        span: base_span,
                    });
                    return None;
                }
                if at == Some(pose) {
                    let var = self.problem.variables[pose].name.clone();
                    self.errors.push(CheckError::WrongArgumentType {
                        kind: KIND.into(),
                        message: format!(
                            "the placed object and its support cannot both be at `{var}`: \
                             give the support its own pose variable"
                        ),
                        span: base_span,
                    });
                    return None;
                }
                Support::Object { object: base, at }
            }
            (Some(_), Some((_, _, s))) => {
                self.errors.push(CheckError::WrongArgumentType {
                    kind: KIND.into(),
                    message: "a region and `on = ` both give the support; keep one".into(),
                    span: s,
                });
                return None;
            }
            (None, None) => {
                self.errors.push(CheckError::WrongArgumentCount {
                    kind: KIND.into(),
                    expected: "a support: a region, or `on = object`".into(),
                    found: 0,
                    span,
                });
                return None;
            }
        };
        Some(ConstraintKind::Place {
            pose,
            object,
            support,
            face: face.unwrap_or(Face::BOTTOM),
            margin: margin.unwrap_or(0.0),
        })
    }

    /// `above(o at p, region [, clearance = d] [, margin = d])`.
    fn above(&mut self, args: &[Arg], span: Span) -> Option<ConstraintKind> {
        const KIND: &str = "above";
        const OPTIONS: [&str; 2] = ["clearance", "margin"];
        let positional = args
            .iter()
            .filter(|a| !matches!(a, Arg::Named { .. }))
            .count();
        if !self.arity(
            KIND,
            "2 arguments (`object at p`, region) and options `clearance = `, `margin = `",
            2,
            positional,
            span,
        ) {
            return None;
        }
        let mut ok = true;
        let mut placed = None;
        let mut region = None;
        let mut options = [None; 2];
        for a in args {
            match a {
                Arg::Named { name, value, at } => {
                    let Some(k) = OPTIONS.iter().position(|o| *o == name.name) else {
                        self.unknown_in("option", " of `above`", name, OPTIONS.to_vec());
                        ok = false;
                        continue;
                    };
                    if let Some(at) = at {
                        self.errors.push(CheckError::WrongArgumentType {
                            kind: KIND.into(),
                            message: format!("`at` has no meaning after `{} = `", name.name),
                            span: at.span,
                        });
                        ok = false;
                    }
                    let v = self.length_option(KIND, OPTIONS[k], value);
                    ok &= v.is_some();
                    if options[k].replace(v.unwrap_or_default()).is_some() {
                        self.errors.push(CheckError::WrongArgumentType {
                            kind: KIND.into(),
                            message: format!("`{}` is given twice", name.name),
                            span: name.span,
                        });
                        ok = false;
                    }
                }
                _ if placed.is_none() => {
                    let want = "`object at p` with p an SE3 variable";
                    placed = Some(self.placed_var(KIND, a, want));
                }
                Arg::Positional(e) => region = Some(self.entity_expr(KIND, e, EntityKind::Region)),
                other => {
                    self.errors.push(CheckError::WrongArgumentType {
                        kind: KIND.into(),
                        message: "expected a region after `object at p`".into(),
                        span: other.span(),
                    });
                    ok = false;
                }
            }
        }
        let (object, pose) = placed.flatten()?;
        let region = region.flatten()?;
        ok.then_some(ConstraintKind::Above {
            pose,
            object,
            region,
            clearance: options[0].unwrap_or(0.0),
            margin: options[1].unwrap_or(0.0),
        })
    }

    /// A box face written `+x`, `-y`, `z` (the sign is optional).
    fn face(&mut self, e: &ast::Expr) -> Option<Face> {
        let (positive, inner) = match &e.kind {
            Ast::Neg(a) => (false, a.as_ref()),
            _ => (true, e),
        };
        let name = match &inner.kind {
            Ast::Name(n) => Some(n.as_str()),
            _ => None,
        };
        if let Some(axis) = name.and_then(|n| XYZ.iter().position(|a| *a == n)) {
            return Some(Face { axis, positive });
        }
        let faces = ["+x", "-x", "+y", "-y", "+z", "-z"];
        let written = match name {
            Some(n) if positive => format!("+{n}"),
            Some(n) => format!("-{n}"),
            None => "(an expression)".into(),
        };
        let id = ast::Ident {
            name: written,
            span: e.span,
        };
        self.unknown_in(
            "face",
            " of a box (faces are +x -x +y -y +z -z)",
            &id,
            faces.to_vec(),
        );
        None
    }

    /// A number option (a length such as `margin = 1 cm`), not negative.
    fn length_option(&mut self, kind: &str, option: &str, value: &ast::Expr) -> Option<f64> {
        match value.kind {
            Ast::Number { value: m, .. } if m >= 0.0 => Some(m),
            _ => {
                self.errors.push(CheckError::WrongArgumentType {
                    kind: kind.into(),
                    message: format!(
                        "the {option} must be a non-negative number, e.g. `{option} = 1 cm`"
                    ),
                    span: value.span,
                });
                None
            }
        }
    }

    fn collision_free(&mut self, args: &[Arg], span: Span) -> Option<ConstraintKind> {
        const KIND: &str = "collision_free";
        let mut bodies = Vec::new();
        let mut margin: Option<f64> = None;
        let mut ok = true;
        for a in args {
            match a {
                Arg::Named { name, value, .. } if name.name == "margin" => {
                    let m = match value.kind {
                        Ast::Number { value, .. } => value,
                        _ => {
                            self.errors.push(CheckError::WrongArgumentType {
                                kind: KIND.into(),
                                message: "the margin must be a number, e.g. `margin = 1 cm`".into(),
                                span: value.span,
                            });
                            ok = false;
                            continue;
                        }
                    };
                    if margin.is_some() {
                        self.errors.push(CheckError::WrongArgumentType {
                            kind: KIND.into(),
                            message: "the margin is given twice".into(),
                            span: name.span,
                        });
                        ok = false;
                    }
                    margin = Some(m);
                }
                Arg::Named { name, .. } => {
                    self.unknown_in("option", " of `collision_free`", name, vec!["margin"]);
                    ok = false;
                }
                Arg::Placed { object, pose, .. } => {
                    let o = self.entity_arg(KIND, object, EntityKind::Object);
                    let p = self.pose(pose);
                    match (o, p) {
                        (Some(object), Some(pose)) => bodies.push(Body::Object { object, pose }),
                        _ => ok = false,
                    }
                }
                Arg::Positional(e) => match self.body(e) {
                    Some(b) => bodies.push(b),
                    None => ok = false,
                },
            }
        }
        if !ok {
            return None;
        }
        if bodies.len() < 2 {
            self.errors.push(CheckError::WrongArgumentCount {
                kind: KIND.into(),
                expected: "at least 2 bodies".into(),
                found: bodies.len(),
                span,
            });
            return None;
        }
        Some(ConstraintKind::CollisionFree {
            bodies,
            margin: margin.unwrap_or(0.0),
        })
    }

    /// A positional collision body: `robot(q[, base])`, `obstacles`, `table`, or an object
    /// (at its start pose).
    fn body(&mut self, e: &ast::Expr) -> Option<Body> {
        const KIND: &str = "collision_free";
        let expected =
            "a collision body: `robot(q)`, `object at POSE`, an obstacles entity or the table";
        match &e.kind {
            Ast::Call { callee, args } => {
                if let Ast::Name(n) = &callee.kind {
                    if let Some(Symbol::Robot(robot)) = self.lookup(n) {
                        let (q, base) = self.robot_args(robot, args, e.span)?;
                        return Some(Body::Robot { robot, q, base });
                    }
                }
            }
            Ast::Name(n) => {
                match self.lookup(n) {
                    Some(Symbol::Entity(entity)) => {
                        return match self.problem.entities[entity].kind {
                            EntityKind::Obstacles => Some(Body::Obstacles { entity }),
                            EntityKind::Table => Some(Body::Table { entity }),
                            EntityKind::Object => Some(Body::Object {
                                object: entity,
                                pose: PoseExpr::Start { object: entity },
                            }),
                            _ => {
                                self.errors.push(CheckError::WrongArgumentType {
                                kind: KIND.into(),
                                message: format!("expected {expected}; regions and base areas do not collide"),
                                span: e.span,
                            });
                                None
                            }
                        };
                    }
                    Some(Symbol::Robot(_)) => {
                        self.errors.push(CheckError::WrongArgumentType {
                            kind: KIND.into(),
                            message: format!("robot `{n}` needs its joints: `{n}(q)`"),
                            span: e.span,
                        });
                        return None;
                    }
                    None => {
                        self.name_value(n, e.span);
                        return None;
                    }
                    _ => {}
                }
            }
            _ => {}
        }
        self.errors.push(CheckError::WrongArgumentType {
            kind: KIND.into(),
            message: format!("expected {expected}"),
            span: e.span,
        });
        None
    }
}
