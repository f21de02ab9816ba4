//! Algebraic constraints: an [`Expr`] is flattened once into a tape of scalar operations,
//! which is then evaluated forward in f64 with gradients (dual numbers over the constraint's
//! own coordinates) or on candle tensors for a batch. One tape, two evaluations.
//!
//! Pose terms inside an expression (`axis(panda.gripper(q), z)`) are leaves of the tape:
//! the caller evaluates each with the pose kinematics (the same [`PosePlan`] code as the
//! pose equality, with its exact twists) and hands the tape their world coordinates
//! ([`PoseValues`]); the chain rule takes it from there.

use candle_core::Tensor;

use crate::check::problem::{
    BinOp, EntityId, EntityKind, Expr, Func, PoseExpr, Problem, SceneField,
};

use super::kin::{w3, PoseJet};
use super::real::sign;
use super::{BoundScene, Locals, PosePlan, LISTED};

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

/// A scene quantity an expression reads (part of τ): a field the checker resolved, of
/// entity `entity` of kind `kind`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct SceneRef {
    entity: EntityId,
    kind: EntityKind,
    field: SceneField,
}

impl SceneRef {
    pub(crate) fn new(problem: &Problem, entity: EntityId, field: SceneField) -> SceneRef {
        SceneRef {
            entity,
            kind: problem.entities[entity].kind,
            field,
        }
    }

    /// The value in `scene`; NaN when the scene lacks the entity.
    pub fn value(&self, scene: &BoundScene) -> f64 {
        let nan = f64::NAN;
        let table = &scene.scene().table;
        let object = || scene.object(self.entity);
        let rect = || scene.rect(self.entity);
        match (self.kind, self.field) {
            (EntityKind::Object, SceneField::ObjectSize(i)) => object().map_or(nan, |o| o.size[i]),
            (EntityKind::Object, SceneField::ObjectStart(i)) => object().map_or(nan, |o| {
                let t = o.start.translation.vector;
                let q = o.start.rotation;
                [t.x, t.y, t.z, q.w, q.i, q.j, q.k][i]
            }),
            (EntityKind::Region | EntityKind::BaseArea, SceneField::Center(i)) => {
                rect().map_or(nan, |r| r.center[i])
            }
            (EntityKind::Region | EntityKind::BaseArea, SceneField::Size(i)) => {
                rect().map_or(nan, |r| r.size[i])
            }
            (EntityKind::Table, SceneField::Size(i)) => table.size[i],
            (EntityKind::Table, SceneField::TableThickness) => table.thickness,
            (EntityKind::Table, SceneField::TableHeight) => 0.0,
            // the checker gives each kind its own fields only
            _ => nan,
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
pub(crate) type PlanOf<'a> = &'a dyn Fn(&PoseExpr) -> PosePlan;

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

    /// Broadcasts scalar operands; vectors have equal lengths (the checker's dimensions).
    fn zip(
        &mut self,
        a: Vec<usize>,
        b: Vec<usize>,
        f: impl Fn(usize, usize) -> Node,
    ) -> Vec<usize> {
        let n = broadcast(a.len(), b.len());
        (0..n)
            .map(|i| {
                let (ai, bi) = (a[i.min(a.len() - 1)], b[i.min(b.len() - 1)]);
                self.push(f(ai, bi))
            })
            .collect()
    }

    fn sum(&mut self, items: &[usize]) -> usize {
        let mut acc = items[0];
        for &i in &items[1..] {
            acc = self.push(Node::Add(acc, i));
        }
        acc
    }

    /// The tape nodes of `e`'s components. The checker proved `e` well formed (variables,
    /// slices, dimensions, arities), so nothing is checked again here.
    fn expr(&mut self, e: &Expr) -> Vec<usize> {
        match e {
            Expr::Const { value } => vec![self.push(Node::Const(*value))],
            Expr::Slice { var, start, len } => {
                let v = &self.problem.variables[*var];
                let local = self.locals.local(*var).expect(LISTED);
                (0..*len)
                    .map(|i| self.push(Node::Coord(local + start + i, v.offset + start + i)))
                    .collect()
            }
            Expr::SceneValue { entity, field } => {
                let r = SceneRef::new(self.problem, *entity, *field);
                self.scene.push(r);
                vec![self.push(Node::Scene(self.scene.len() - 1))]
            }
            Expr::Vector { items } => {
                let mut out = Vec::new();
                for it in items {
                    out.extend(self.expr(it));
                }
                out
            }
            Expr::Neg { a } => {
                let a = self.expr(a);
                a.into_iter().map(|i| self.push(Node::Neg(i))).collect()
            }
            Expr::Binary { op, a, b } => {
                let (a, b) = (self.expr(a), self.expr(b));
                let f = match op {
                    BinOp::Add => Node::Add,
                    BinOp::Sub => Node::Sub,
                    BinOp::Mul => Node::Mul,
                    BinOp::Div => Node::Div,
                };
                self.zip(a, b, f)
            }
            Expr::Call { func, args } => self.call(*func, args),
            Expr::PoseCoordinate { pose, of, row } => {
                let leaf = match self.pose_terms.iter().position(|p| p == pose) {
                    Some(l) => l,
                    None => {
                        self.poses.push((self.plan_of)(pose));
                        self.pose_terms.push(pose.clone());
                        self.poses.len() - 1
                    }
                };
                vec![self.push(Node::Pose(leaf * POSE_COORDINATES + of.block() * 3 + row))]
            }
        }
    }

    fn call(&mut self, func: Func, args: &[Expr]) -> Vec<usize> {
        let vals: Vec<Vec<usize>> = args.iter().map(|a| self.expr(a)).collect();
        let unary = |b: &mut Self, f: fn(usize) -> Node, v: &[usize]| {
            v.iter().map(|&i| b.push(f(i))).collect::<Vec<_>>()
        };
        match func {
            Func::Sqrt => unary(self, Node::Sqrt, &vals[0]),
            Func::Sin => unary(self, Node::Sin, &vals[0]),
            Func::Cos => unary(self, Node::Cos, &vals[0]),
            Func::Abs => unary(self, Node::Abs, &vals[0]),
            Func::Norm => {
                let sq: Vec<usize> = vals[0]
                    .iter()
                    .map(|&i| self.push(Node::Mul(i, i)))
                    .collect();
                let s = self.sum(&sq);
                vec![self.push(Node::Sqrt(s))]
            }
            Func::Dot => {
                let (a, b) = (vals[0].clone(), vals[1].clone());
                let p = self.zip(a, b, Node::Mul);
                vec![self.sum(&p)]
            }
            Func::Min | Func::Max => {
                let f = if func == Func::Min {
                    Node::Min
                } else {
                    Node::Max
                };
                match vals.len() {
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
                            acc = self.zip(acc, v, f);
                        }
                        acc
                    }
                }
            }
        }
    }
}

/// Length of two operands broadcast against each other: equal, or one of them a scalar.
fn broadcast(a: usize, b: usize) -> usize {
    debug_assert!(
        a == b || a == 1 || b == 1,
        "operands of dimension {a} and {b}"
    );
    a.max(b)
}

impl Tape {
    /// Flattens `lhs` (op) `rhs`, which the checker proved well formed.
    pub fn build(
        problem: &Problem,
        locals: &Locals,
        plan_of: PlanOf,
        lhs: &Expr,
        rhs: &Expr,
    ) -> Tape {
        let mut b = Builder {
            problem,
            locals,
            plan_of,
            nodes: Vec::new(),
            scene: Vec::new(),
            pose_terms: Vec::new(),
            poses: Vec::new(),
        };
        let l = b.expr(lhs);
        let r = b.expr(rhs);
        let n = broadcast(l.len(), r.len());
        let pick = |v: &Vec<usize>| (0..n).map(|i| v[i.min(v.len() - 1)]).collect();
        Tape {
            lhs: pick(&l),
            rhs: pick(&r),
            nodes: b.nodes,
            scene: b.scene,
            poses: b.poses,
        }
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
        scene: &BoundScene,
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
