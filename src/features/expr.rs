//! Algebraic constraints: an [`Expr`] is flattened once into a tape of scalar operations,
//! which is then evaluated forward in f64 with gradients (dual numbers over the constraint's
//! own coordinates) or on candle tensors for a batch. One tape, two evaluations.
//!
//! Pose terms inside an expression (`axis(panda.gripper(q), z)`) are leaves of the tape:
//! the caller evaluates each with the pose kinematics (the same [`PosePlan`] code as the
//! pose equality, with its exact twists) and hands the tape their world coordinates
//! ([`PoseValues`]); the chain rule takes it from there.

use candle_core::Tensor;

use crate::check::problem::{BinOp, EntityKind, Expr, Func, PoseExpr, Problem};
use crate::geometry::scene::Scene;

use super::kin::{w3, PoseJet};
use super::{FeatureError, Locals, PosePlan};

/// Coordinates a pose leaf offers: its origin, then the world directions of its local x, y
/// and z axes, three each.
const POSE_COORDINATES: usize = 12;

/// The world coordinates of a tape's pose leaves at one assignment, with their gradients
/// over the constraint's local coordinates (workspace memory, reused between calls).
#[derive(Debug, Clone, Default)]
pub(crate) struct PoseValues {
    /// `POSE_COORDINATES` per leaf.
    val: Vec<f64>,
    /// `n` per coordinate (row-major).
    grad: Vec<f64>,
    n: usize,
}

impl PoseValues {
    pub fn clear(&mut self, n: usize) {
        self.val.clear();
        self.grad.clear();
        self.n = n;
    }

    /// Appends a leaf: the origin moves with each coordinate's linear velocity, an axis `a`
    /// with `ω × a`.
    pub fn push(&mut self, jet: &PoseJet, want: bool) {
        let r = jet.iso.rotation.to_rotation_matrix();
        let axes = [0, 1, 2].map(|m| r.matrix().column(m).into_owned());
        self.val.extend(jet.iso.translation.vector.iter());
        for a in &axes {
            self.val.extend(a.iter());
        }
        if !want {
            return;
        }
        for row in 0..3 {
            self.grad.extend(jet.d[..self.n].iter().map(|t| t[row]));
        }
        for a in &axes {
            for row in 0..3 {
                let g = jet.d[..self.n].iter().map(|t| w3(t).cross(a)[row]);
                self.grad.extend(g);
            }
        }
    }
}

/// A scene quantity an expression reads (part of τ).
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum SceneRef {
    ObjectSize(String, usize),
    /// Start pose coordinate: x y z qw qx qy qz.
    ObjectStart(String, usize),
    RegionCenter(String, usize),
    RegionSize(String, usize),
    AreaCenter(String, usize),
    AreaSize(String, usize),
    TableSize(usize),
    TableThickness,
    /// The table top is the plane z = 0.
    TableHeight,
}

impl SceneRef {
    pub(crate) fn parse(problem: &Problem, entity: usize, field: &str) -> Option<SceneRef> {
        let e = problem.entities.get(entity)?;
        let name = e.name.clone();
        let (head, axis) = match field.split_once('.') {
            Some((h, a)) => (h, Some(a)),
            None => (field, None),
        };
        let xyz = |a: Option<&str>| match a? {
            "x" => Some(0),
            "y" => Some(1),
            "z" => Some(2),
            _ => None,
        };
        let pose = |a: Option<&str>| match a? {
            "qw" => Some(3),
            "qx" => Some(4),
            "qy" => Some(5),
            "qz" => Some(6),
            other => xyz(Some(other)),
        };
        let planar = |a| xyz(a).filter(|&i| i < 2);
        Some(match (e.kind, head) {
            (EntityKind::Object, "size") => SceneRef::ObjectSize(name, xyz(axis)?),
            (EntityKind::Object, "start") => SceneRef::ObjectStart(name, pose(axis)?),
            (EntityKind::Region, "center") => SceneRef::RegionCenter(name, planar(axis)?),
            (EntityKind::Region, "size") => SceneRef::RegionSize(name, planar(axis)?),
            (EntityKind::BaseArea, "center") => SceneRef::AreaCenter(name, planar(axis)?),
            (EntityKind::BaseArea, "size") => SceneRef::AreaSize(name, planar(axis)?),
            (EntityKind::Table, "size") => SceneRef::TableSize(planar(axis)?),
            (EntityKind::Table, "thickness") if axis.is_none() => SceneRef::TableThickness,
            (EntityKind::Table, "height") if axis.is_none() => SceneRef::TableHeight,
            _ => return None,
        })
    }

    /// The value in `scene`; NaN when the scene lacks the entity.
    pub fn value(&self, scene: &Scene) -> f64 {
        let nan = f64::NAN;
        match self {
            SceneRef::ObjectSize(n, i) => scene.object(n).map_or(nan, |o| o.size[*i]),
            SceneRef::ObjectStart(n, i) => scene.object(n).map_or(nan, |o| {
                let t = o.start.translation.vector;
                let q = o.start.rotation;
                [t.x, t.y, t.z, q.w, q.i, q.j, q.k][*i]
            }),
            SceneRef::RegionCenter(n, i) => scene.region(n).map_or(nan, |r| r.center[*i]),
            SceneRef::RegionSize(n, i) => scene.region(n).map_or(nan, |r| r.size[*i]),
            SceneRef::AreaCenter(n, i) => scene.base_area(n).map_or(nan, |r| r.center[*i]),
            SceneRef::AreaSize(n, i) => scene.base_area(n).map_or(nan, |r| r.size[*i]),
            SceneRef::TableSize(i) => scene.table.size[*i],
            SceneRef::TableThickness => scene.table.thickness,
            SceneRef::TableHeight => 0.0,
        }
    }
}

/// One scalar operation; operands are earlier node indices.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum Node {
    Const(f64),
    /// Stored coordinate: (local index, global index in x).
    Coord(usize, usize),
    Scene(usize),
    Neg(usize),
    Add(usize, usize),
    Sub(usize, usize),
    Mul(usize, usize),
    Div(usize, usize),
    Sqrt(usize),
    Sin(usize),
    Cos(usize),
    Abs(usize),
    Min(usize, usize),
    Max(usize, usize),
    /// World coordinate `k % 12` of pose leaf `k / 12` (see [`PoseValues`]).
    Pose(usize),
}

/// A flattened algebraic constraint: rows are `lhs[i] - rhs[i]`.
#[derive(Debug, Clone)]
pub(crate) struct Tape {
    pub nodes: Vec<Node>,
    pub scene: Vec<SceneRef>,
    pub lhs: Vec<usize>,
    pub rhs: Vec<usize>,
    /// The pose leaves, each evaluated once per evaluation of the tape.
    pub poses: Vec<PosePlan>,
}

/// How a pose term of the constraint is resolved to its plan (the features' one definition).
pub(crate) type PlanOf<'a> = &'a dyn Fn(&PoseExpr) -> Result<PosePlan, String>;

struct Builder<'a> {
    problem: &'a Problem,
    locals: &'a Locals,
    plan_of: PlanOf<'a>,
    nodes: Vec<Node>,
    scene: Vec<SceneRef>,
    /// The pose leaves as written (a term read twice is one leaf) and their plans.
    pose_terms: Vec<PoseExpr>,
    poses: Vec<PosePlan>,
}

impl Builder<'_> {
    fn push(&mut self, n: Node) -> usize {
        self.nodes.push(n);
        self.nodes.len() - 1
    }

    /// Broadcasts scalar operands; vectors must have equal lengths.
    fn zip(
        &mut self,
        a: Vec<usize>,
        b: Vec<usize>,
        f: impl Fn(usize, usize) -> Node,
    ) -> Result<Vec<usize>, String> {
        let n = match (a.len(), b.len()) {
            (x, y) if x == y => x,
            (1, y) => y,
            (x, 1) => x,
            (x, y) => return Err(format!("operands of dimension {x} and {y}")),
        };
        Ok((0..n)
            .map(|i| {
                let (ai, bi) = (a[i.min(a.len() - 1)], b[i.min(b.len() - 1)]);
                self.push(f(ai, bi))
            })
            .collect())
    }

    fn sum(&mut self, items: &[usize]) -> usize {
        let mut acc = items[0];
        for &i in &items[1..] {
            acc = self.push(Node::Add(acc, i));
        }
        acc
    }

    fn expr(&mut self, e: &Expr) -> Result<Vec<usize>, String> {
        Ok(match e {
            Expr::Const { value } => vec![self.push(Node::Const(*value))],
            Expr::Slice { var, start, len } => {
                let v = self
                    .problem
                    .variables
                    .get(*var)
                    .ok_or_else(|| format!("unknown variable index {var}"))?;
                if start + len > v.dim || *len == 0 {
                    return Err(format!(
                        "slice {start}..{} of variable '{}' of dimension {}",
                        start + len,
                        v.name,
                        v.dim
                    ));
                }
                let local = self.locals.local(*var).ok_or_else(|| {
                    format!("variable '{}' is not listed by the constraint", v.name)
                })?;
                (0..*len)
                    .map(|i| self.push(Node::Coord(local + start + i, v.offset + start + i)))
                    .collect()
            }
            Expr::SceneValue { entity, field } => {
                let r = SceneRef::parse(self.problem, *entity, field).ok_or_else(|| {
                    let name = self
                        .problem
                        .entities
                        .get(*entity)
                        .map_or("?", |e| e.name.as_str());
                    format!("'{name}.{field}' is not a known scene value")
                })?;
                self.scene.push(r);
                vec![self.push(Node::Scene(self.scene.len() - 1))]
            }
            Expr::Vector { items } => {
                let mut out = Vec::new();
                for it in items {
                    out.extend(self.expr(it)?);
                }
                out
            }
            Expr::Neg { a } => {
                let a = self.expr(a)?;
                a.into_iter().map(|i| self.push(Node::Neg(i))).collect()
            }
            Expr::Binary { op, a, b } => {
                let (a, b) = (self.expr(a)?, self.expr(b)?);
                let f = match op {
                    BinOp::Add => Node::Add,
                    BinOp::Sub => Node::Sub,
                    BinOp::Mul => Node::Mul,
                    BinOp::Div => Node::Div,
                };
                self.zip(a, b, f)?
            }
            Expr::Call { func, args } => self.call(*func, args)?,
            Expr::PoseCoordinate { pose, of, row } => {
                if *row >= 3 {
                    return Err(format!("pose coordinate row {row} (rows are 0, 1, 2)"));
                }
                let leaf = match self.pose_terms.iter().position(|p| p == pose) {
                    Some(l) => l,
                    None => {
                        self.poses.push((self.plan_of)(pose)?);
                        self.pose_terms.push(pose.clone());
                        self.poses.len() - 1
                    }
                };
                vec![self.push(Node::Pose(leaf * POSE_COORDINATES + of.block() * 3 + row))]
            }
        })
    }

    fn call(&mut self, func: Func, args: &[Expr]) -> Result<Vec<usize>, String> {
        let mut vals = Vec::new();
        for a in args {
            vals.push(self.expr(a)?);
        }
        let arity = |n: usize| {
            if vals.len() == n {
                Ok(())
            } else {
                Err(format!(
                    "{func:?} takes {n} argument(s), got {}",
                    vals.len()
                ))
            }
        };
        let unary = |b: &mut Self, f: fn(usize) -> Node, v: &[usize]| {
            v.iter().map(|&i| b.push(f(i))).collect::<Vec<_>>()
        };
        Ok(match func {
            Func::Sqrt => {
                arity(1)?;
                unary(self, Node::Sqrt, &vals[0])
            }
            Func::Sin => {
                arity(1)?;
                unary(self, Node::Sin, &vals[0])
            }
            Func::Cos => {
                arity(1)?;
                unary(self, Node::Cos, &vals[0])
            }
            Func::Abs => {
                arity(1)?;
                unary(self, Node::Abs, &vals[0])
            }
            Func::Norm => {
                arity(1)?;
                let sq: Vec<usize> = vals[0]
                    .iter()
                    .map(|&i| self.push(Node::Mul(i, i)))
                    .collect();
                let s = self.sum(&sq);
                vec![self.push(Node::Sqrt(s))]
            }
            Func::Dot => {
                arity(2)?;
                let (a, b) = (vals[0].clone(), vals[1].clone());
                if a.len() != b.len() {
                    return Err(format!("dot of dimensions {} and {}", a.len(), b.len()));
                }
                let p = self.zip(a, b, Node::Mul)?;
                vec![self.sum(&p)]
            }
            Func::Min | Func::Max => {
                let f = if func == Func::Min {
                    Node::Min
                } else {
                    Node::Max
                };
                match vals.len() {
                    0 => return Err(format!("{func:?} needs an argument")),
                    // one vector argument: reduce over its components
                    1 => {
                        let v = vals[0].clone();
                        let mut acc = v[0];
                        for &i in &v[1..] {
                            acc = self.push(f(acc, i));
                        }
                        vec![acc]
                    }
                    // several: elementwise
                    _ => {
                        let mut acc = vals[0].clone();
                        for v in vals[1..].iter().cloned() {
                            acc = self.zip(acc, v, f)?;
                        }
                        acc
                    }
                }
            }
        })
    }
}

impl Tape {
    pub fn build(
        problem: &Problem,
        locals: &Locals,
        plan_of: PlanOf,
        lhs: &Expr,
        rhs: &Expr,
        constraint: &str,
    ) -> Result<Tape, FeatureError> {
        let err = |message: String| FeatureError::Constraint {
            constraint: constraint.to_string(),
            message,
        };
        let mut b = Builder {
            problem,
            locals,
            plan_of,
            nodes: Vec::new(),
            scene: Vec::new(),
            pose_terms: Vec::new(),
            poses: Vec::new(),
        };
        let l = b.expr(lhs).map_err(err)?;
        let r = b.expr(rhs).map_err(err)?;
        let n = match (l.len(), r.len()) {
            (x, y) if x == y => x,
            (1, y) => y,
            (x, 1) => x,
            (x, y) => return Err(err(format!("sides of dimension {x} and {y}"))),
        };
        let pick = |v: &Vec<usize>| (0..n).map(|i| v[i.min(v.len() - 1)]).collect();
        Ok(Tape {
            lhs: pick(&l),
            rhs: pick(&r),
            nodes: b.nodes,
            scene: b.scene,
            poses: b.poses,
        })
    }

    pub fn rows(&self) -> usize {
        self.lhs.len()
    }

    /// Whether the tape reads block `block` (0: origin, 1 + m: axis m) of pose leaf `leaf`.
    pub fn reads(&self, leaf: usize, block: usize) -> bool {
        self.nodes
            .iter()
            .any(|n| matches!(*n, Node::Pose(k) if k / 3 == leaf * 4 + block))
    }

    /// Forward evaluation with gradients over `n` local coordinates into `bufs` = (values,
    /// gradients) (workspace buffers, resized only the first time); `poses` are the pose
    /// leaves' coordinates at `x` (with gradients when `jac` is wanted). Writes the rows into
    /// `phi` and, if given, the local Jacobian rows (row-major, `n` columns) into `jac`.
    #[allow(clippy::too_many_arguments)]
    pub fn eval(
        &self,
        x: &[f64],
        scene: &Scene,
        poses: &PoseValues,
        n: usize,
        bufs: (&mut Vec<f64>, &mut Vec<f64>),
        phi: &mut [f64],
        jac: Option<&mut [f64]>,
    ) {
        let (val, grad) = bufs;
        let want = jac.is_some();
        let len = self.nodes.len();
        if val.len() < len {
            val.resize(len, 0.0);
        }
        if want && grad.len() < len * n {
            grad.resize(len * n, 0.0);
        }
        for (i, node) in self.nodes.iter().enumerate() {
            // value and the chain-rule factors (da, db) on the operands
            let (v, a, da, b, db) = match *node {
                Node::Const(c) => (c, None, 0.0, None, 0.0),
                Node::Coord(_, g) => (x[g], None, 0.0, None, 0.0),
                Node::Scene(s) => (self.scene[s].value(scene), None, 0.0, None, 0.0),
                Node::Neg(a) => (-val[a], Some(a), -1.0, None, 0.0),
                Node::Add(a, b) => (val[a] + val[b], Some(a), 1.0, Some(b), 1.0),
                Node::Sub(a, b) => (val[a] - val[b], Some(a), 1.0, Some(b), -1.0),
                Node::Mul(a, b) => (val[a] * val[b], Some(a), val[b], Some(b), val[a]),
                Node::Div(a, b) => {
                    let q = val[a] / val[b];
                    (q, Some(a), 1.0 / val[b], Some(b), -q / val[b])
                }
                Node::Sqrt(a) => {
                    let s = val[a].sqrt();
                    (s, Some(a), 0.5 / s, None, 0.0)
                }
                Node::Sin(a) => (val[a].sin(), Some(a), val[a].cos(), None, 0.0),
                Node::Cos(a) => (val[a].cos(), Some(a), -val[a].sin(), None, 0.0),
                Node::Abs(a) => (val[a].abs(), Some(a), sign(val[a]), None, 0.0),
                Node::Min(a, b) if val[a] <= val[b] => (val[a], Some(a), 1.0, None, 0.0),
                Node::Min(_, b) => (val[b], Some(b), 1.0, None, 0.0),
                Node::Max(a, b) if val[a] >= val[b] => (val[a], Some(a), 1.0, None, 0.0),
                Node::Max(_, b) => (val[b], Some(b), 1.0, None, 0.0),
                Node::Pose(k) => (poses.val[k], None, 0.0, None, 0.0),
            };
            val[i] = v;
            if want {
                let (head, tail) = grad.split_at_mut(i * n);
                let g = &mut tail[..n];
                g.fill(0.0);
                match *node {
                    Node::Coord(l, _) => g[l] = 1.0,
                    Node::Pose(k) => g.copy_from_slice(&poses.grad[k * n..k * n + n]),
                    _ => {}
                }
                for (op, f) in [(a, da), (b, db)] {
                    if let Some(op) = op {
                        for (gi, hi) in g.iter_mut().zip(&head[op * n..op * n + n]) {
                            *gi += f * hi;
                        }
                    }
                }
            }
        }
        for (r, (&l, &rr)) in self.lhs.iter().zip(&self.rhs).enumerate() {
            phi[r] = val[l] - val[rr];
        }
        if let Some(jac) = jac {
            for (r, (&l, &rr)) in self.lhs.iter().zip(&self.rhs).enumerate() {
                for k in 0..n {
                    jac[r * n + k] = grad[l * n + k] - grad[rr * n + k];
                }
            }
        }
    }

    /// Batched evaluation: `x` is `[B, n_x]`, `scene_values[s]` the `[B, 1]` column of
    /// scene reference `s`, `pose_values[k]` that of pose coordinate `k` (as
    /// [`Node::Pose`] numbers them; present where [`Tape::reads`] it). Returns the
    /// `[B, rows]` raw rows.
    pub fn eval_batch(
        &self,
        x: &Tensor,
        scene_values: &[Tensor],
        pose_values: &[Option<Tensor>],
    ) -> candle_core::Result<Tensor> {
        let b = x.dim(0)?;
        let mut t: Vec<Tensor> = Vec::with_capacity(self.nodes.len());
        for node in &self.nodes {
            let v = match *node {
                Node::Const(c) => Tensor::full(c, (b, 1), x.device())?.to_dtype(x.dtype())?,
                Node::Coord(_, g) => x.narrow(1, g, 1)?,
                Node::Scene(s) => scene_values[s].clone(),
                Node::Neg(a) => t[a].neg()?,
                Node::Add(a, c) => (&t[a] + &t[c])?,
                Node::Sub(a, c) => (&t[a] - &t[c])?,
                Node::Mul(a, c) => (&t[a] * &t[c])?,
                Node::Div(a, c) => (&t[a] / &t[c])?,
                Node::Sqrt(a) => t[a].sqrt()?,
                Node::Sin(a) => t[a].sin()?,
                Node::Cos(a) => t[a].cos()?,
                Node::Abs(a) => t[a].abs()?,
                Node::Min(a, c) => t[a].minimum(&t[c])?,
                Node::Max(a, c) => t[a].maximum(&t[c])?,
                Node::Pose(k) => pose_values[k].clone().ok_or_else(|| {
                    candle_core::Error::Msg(format!("pose coordinate {k} was not evaluated"))
                })?,
            };
            t.push(v);
        }
        let rows: Vec<Tensor> = self
            .lhs
            .iter()
            .zip(&self.rhs)
            .map(|(&l, &r)| &t[l] - &t[r])
            .collect::<candle_core::Result<_>>()?;
        Tensor::cat(&rows, 1)
    }
}

pub(crate) fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}
