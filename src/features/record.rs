//! A built-in kind's definition ([`Plan::define`]) recorded once, at compile time, as a flat
//! tape of scalar operations ([`Recorded`]), and replayed in f64 with forward derivatives over
//! the kind's input slots. The Jacobian the projection asks for at every trial point is then a
//! loop over two arrays, not a run of dual numbers through the formula, and it still comes
//! from the one definition: recording is the definition run on the scalar [`Rec`].
//!
//! The recording folds constants (× 0, × 1, + 0, + c), computes each distinct operation once
//! and drops what no row uses; the operations it keeps are the definition's own, in its
//! order, so the replayed values are the f64 run's (a zero's sign aside). Everything a definition reads (variables, scene quantities) is a leaf whose
//! value is fetched at replay; only the formula's structure is fixed at compile time. That
//! structure never depends on values: discrete choices are written as masks ([`Real::ge`]).

use std::cell::RefCell;
use std::collections::HashMap;
use std::convert::Infallible;

use nalgebra::Isometry3;

use crate::check::problem::EntityId;

use super::kin::PoseJet;
use super::kinds::{object_size, object_start, rect_center_half, Reads, Rows, INFALLIBLE};
use super::real::{sign, Pose, Quat, Real, Res, V3};
use super::{BoundScene, Features, Plan, PosePlan, Row, Slot};

/// One operation of a recorded definition; operands are earlier node indices.
#[derive(Debug, Clone, Copy)]
enum Op {
    /// A value [`Read`] fills in before the operations run.
    Leaf,
    Const(f64),
    Add(u32, u32),
    Sub(u32, u32),
    Mul(u32, u32),
    Neg(u32),
    /// `a · s`, `s` a constant of the formula.
    Scale(u32, f64),
    /// `a + c`.
    Plus(u32, f64),
    /// `c − a`.
    FromConst(f64, u32),
    Abs(u32),
    Relu(u32),
    Sqrt(u32),
    Sin(u32),
    Cos(u32),
    /// 1 where `a >= b`, else 0; no derivative.
    Ge(u32, u32),
    Max(u32, u32),
    Min0(u32),
}

impl Op {
    /// The operand nodes.
    fn operands(&self) -> [Option<u32>; 2] {
        match *self {
            Op::Leaf | Op::Const(_) => [None, None],
            Op::Add(a, b) | Op::Sub(a, b) | Op::Mul(a, b) | Op::Ge(a, b) | Op::Max(a, b) => {
                [Some(a), Some(b)]
            }
            Op::Neg(a)
            | Op::Scale(a, _)
            | Op::Plus(a, _)
            | Op::FromConst(_, a)
            | Op::Abs(a)
            | Op::Relu(a)
            | Op::Sqrt(a)
            | Op::Sin(a)
            | Op::Cos(a)
            | Op::Min0(a) => [Some(a), None],
        }
    }

    /// The same operation on renumbered operands.
    fn renumbered(self, new: &[u32]) -> Op {
        let m = |a: u32| new[a as usize];
        match self {
            Op::Leaf | Op::Const(_) => self,
            Op::Add(a, b) => Op::Add(m(a), m(b)),
            Op::Sub(a, b) => Op::Sub(m(a), m(b)),
            Op::Mul(a, b) => Op::Mul(m(a), m(b)),
            Op::Ge(a, b) => Op::Ge(m(a), m(b)),
            Op::Max(a, b) => Op::Max(m(a), m(b)),
            Op::Neg(a) => Op::Neg(m(a)),
            Op::Scale(a, c) => Op::Scale(m(a), c),
            Op::Plus(a, c) => Op::Plus(m(a), c),
            Op::FromConst(c, a) => Op::FromConst(c, m(a)),
            Op::Abs(a) => Op::Abs(m(a)),
            Op::Relu(a) => Op::Relu(m(a)),
            Op::Sqrt(a) => Op::Sqrt(m(a)),
            Op::Sin(a) => Op::Sin(m(a)),
            Op::Cos(a) => Op::Cos(m(a)),
            Op::Min0(a) => Op::Min0(m(a)),
        }
    }

    /// What makes two operations the same computation (leaves never are).
    fn key(&self) -> Option<(std::mem::Discriminant<Op>, [u32; 2], u64)> {
        let constant = match *self {
            Op::Leaf => return None,
            Op::Const(c) | Op::Scale(_, c) | Op::Plus(_, c) | Op::FromConst(c, _) => c.to_bits(),
            _ => 0,
        };
        let [a, b] = self.operands();
        Some((
            std::mem::discriminant(self),
            [a.unwrap_or(u32::MAX), b.unwrap_or(u32::MAX)],
            constant,
        ))
    }
}

/// What a definition read, in reading order, and the leaf nodes it fills.
#[derive(Debug, Clone)]
enum Read {
    /// An SE3 variable's pose: seven leaves (origin, quaternion w x y z) moving with the six
    /// slots from `slot`, whose twists are input jet `jet`.
    Se3 {
        at: Slot,
        leaves: u32,
        slot: usize,
        jet: usize,
    },
    /// A pose expression some variable moves, as `Se3`.
    Pose {
        plan: PosePlan,
        leaves: u32,
        slot: usize,
        jet: usize,
    },
    /// A pose no variable moves: seven leaves without derivatives.
    StaticPose {
        plan: PosePlan,
        leaves: u32,
    },
    /// Coordinate `i` of a variable: one leaf, slot `slot`.
    Coord {
        at: Slot,
        i: usize,
        leaf: u32,
        slot: usize,
    },
    Size {
        entity: EntityId,
        leaves: u32,
    },
    Start {
        entity: EntityId,
        leaves: u32,
    },
    /// Centre then half size: four leaves.
    Rect {
        entity: EntityId,
        leaves: u32,
    },
    /// The three axes of a pose read's rotation (nine leaves, axis by axis), computed from
    /// its quaternion leaves `quat` as the f64 definition computes them, and moving with
    /// its rotation slots from `slot` (none: a pose no slot moves). A definition's
    /// `q.axis(m)` reads them instead of recording the rotation formula.
    Axes {
        quat: u32,
        leaves: u32,
        slot: Option<usize>,
    },
}

impl Read {
    fn renumber(&mut self, new: &[u32]) {
        match self {
            Read::Se3 { leaves, .. }
            | Read::Pose { leaves, .. }
            | Read::StaticPose { leaves, .. }
            | Read::Size { leaves, .. }
            | Read::Start { leaves, .. }
            | Read::Rect { leaves, .. }
            | Read::Coord { leaf: leaves, .. } => *leaves = new[*leaves as usize],
            Read::Axes { quat, leaves, .. } => {
                *quat = new[*quat as usize];
                *leaves = new[*leaves as usize];
            }
        }
    }
}

/// A built-in kind's definition as a tape: operations, the reads that fill its leaves, the
/// node of each row, and the input slots its derivatives run over.
#[derive(Debug, Clone)]
pub(crate) struct Recorded {
    ops: Vec<Op>,
    /// The slots each node depends on, one bit each (none: no derivative row is kept).
    deps: Vec<u64>,
    reads: Vec<Read>,
    /// The slots that are stored coordinates (one bit each), and each slot's local column.
    coords: u64,
    coord_local: Vec<usize>,
    /// The pose inputs: first slot, jet, and the local columns its twists can move (the
    /// other columns' twists are zero).
    poses: Vec<(usize, usize, Vec<std::ops::Range<usize>>)>,
    rows: Vec<u32>,
    /// Each operation's derivative step: the rows of its operands (an operand no slot
    /// moves, or absent, being the zero row `ops.len()`), or `None` where no slot moves it.
    links: Vec<Option<[u32; 2]>>,
    slots: usize,
    /// Pose inputs (jets) a replay needs.
    jets: usize,
}

/// The tape being written while a definition runs on [`Rec`].
#[derive(Default)]
struct Recording {
    ops: Vec<Op>,
    deps: Vec<u64>,
    reads: Vec<Read>,
    slots: usize,
    jets: usize,
    /// Operations already on the tape (each computed once).
    seen: HashMap<(std::mem::Discriminant<Op>, [u32; 2], u64), u32>,
    /// Each pose read's quaternion (its first leaf, w): the rotation slots that move it
    /// (none: static), and its axis leaves once a definition asked for an axis.
    quats: HashMap<u32, (Option<usize>, Option<u32>)>,
}

impl Recording {
    /// Appends `op`, or returns the node that already computes it.
    fn push(&mut self, op: Op, deps: u64) -> u32 {
        let key = op.key();
        if let Some(&n) = key.as_ref().and_then(|k| self.seen.get(k)) {
            return n;
        }
        self.ops.push(op);
        self.deps.push(deps);
        let n = (self.ops.len() - 1) as u32;
        if let Some(k) = key {
            self.seen.insert(k, n);
        }
        n
    }

    /// Consecutive leaves depending on `deps`; returns the first.
    fn leaves(&mut self, deps: &[u64]) -> u32 {
        let first = self.ops.len() as u32;
        for &d in deps {
            self.push(Op::Leaf, d);
        }
        first
    }
}

/// The scalar a definition is recorded on: a constant of the formula, or a node of the tape.
#[derive(Clone)]
enum Rec<'t> {
    C(f64),
    N(&'t RefCell<Recording>, u32),
}

impl<'t> Rec<'t> {
    /// The tape and node of `self`, a constant becoming a `Const` node on `tape`.
    fn node(&self, tape: &'t RefCell<Recording>) -> u32 {
        match *self {
            Rec::C(v) => tape.borrow_mut().push(Op::Const(v), 0),
            Rec::N(_, n) => n,
        }
    }

    /// A unary operation on a node (a constant folds through `fold`).
    fn unary(&self, fold: impl Fn(f64) -> f64, op: impl Fn(u32) -> Op) -> Rec<'t> {
        match *self {
            Rec::C(v) => Rec::C(fold(v)),
            Rec::N(t, a) => {
                let deps = t.borrow().deps[a as usize];
                Rec::N(t, t.borrow_mut().push(op(a), deps))
            }
        }
    }

    /// A binary operation where at least one side is a node; `moves` says whether the
    /// result has a derivative at all.
    fn binary(&self, o: &Rec<'t>, op: impl Fn(u32, u32) -> Op, moves: bool) -> Rec<'t> {
        let t = match (self, o) {
            (Rec::N(t, _), _) | (_, Rec::N(t, _)) => *t,
            _ => unreachable!("constants fold before a binary node"),
        };
        let (a, b) = (self.node(t), o.node(t));
        let deps = if moves {
            let r = t.borrow();
            r.deps[a as usize] | r.deps[b as usize]
        } else {
            0
        };
        Rec::N(t, t.borrow_mut().push(op(a, b), deps))
    }
}

impl<'t> Real for Rec<'t> {
    type Error = Infallible;
    fn c(v: f64) -> Self {
        Rec::C(v)
    }
    fn known_axis(q: &Quat<Self>, m: usize) -> Option<V3<Self>> {
        let Rec::N(t, w) = q.0[0] else {
            return None;
        };
        let leaves = (1..4).all(|k| matches!(q.0[k], Rec::N(_, n) if n == w + k as u32));
        let mut r = t.borrow_mut();
        let (slot, axes) = *r.quats.get(&w).filter(|_| leaves)?;
        let first = match axes {
            Some(first) => first,
            None => {
                let moves = slot.map_or(0, |s| bit(s + 3) | bit(s + 4) | bit(s + 5));
                let first = r.leaves(&[moves; 9]);
                r.reads.push(Read::Axes {
                    quat: w,
                    leaves: first,
                    slot,
                });
                r.quats.insert(w, (slot, Some(first)));
                first
            }
        };
        let first = first + 3 * m as u32;
        Some(V3([0, 1, 2].map(|c| Rec::N(t, first + c))))
    }
    fn add(&self, o: &Self) -> Res<Self, Self> {
        Ok(match (self, o) {
            (_, Rec::C(c)) => self.plus(*c)?,
            (Rec::C(c), _) => o.plus(*c)?,
            _ => self.binary(o, Op::Add, true),
        })
    }
    fn sub(&self, o: &Self) -> Res<Self, Self> {
        Ok(match (self, o) {
            (_, Rec::C(c)) => self.plus(-c)?,
            (Rec::C(c), _) => {
                let c = *c;
                o.unary(|v| c - v, |a| Op::FromConst(c, a))
            }
            _ => self.binary(o, Op::Sub, true),
        })
    }
    fn mul(&self, o: &Self) -> Res<Self, Self> {
        Ok(match (self, o) {
            (_, Rec::C(c)) => self.scale(*c)?,
            (Rec::C(c), _) => o.scale(*c)?,
            _ => self.binary(o, Op::Mul, true),
        })
    }
    fn neg(&self) -> Res<Self, Self> {
        Ok(self.unary(|v| -v, Op::Neg))
    }
    fn scale(&self, s: f64) -> Res<Self, Self> {
        Ok(if s == 0.0 {
            Rec::C(0.0)
        } else if s == 1.0 {
            self.clone()
        } else {
            self.unary(|v| v * s, |a| Op::Scale(a, s))
        })
    }
    fn plus(&self, c: f64) -> Res<Self, Self> {
        // + 0 changes no value but a negative zero's sign (an accumulator's start)
        Ok(match self {
            Rec::N(..) if c == 0.0 => self.clone(),
            _ => self.unary(|v| v + c, |a| Op::Plus(a, c)),
        })
    }
    fn abs(&self) -> Res<Self, Self> {
        Ok(self.unary(f64::abs, Op::Abs))
    }
    fn relu(&self) -> Res<Self, Self> {
        Ok(self.unary(|v| if v > 0.0 { v } else { 0.0 }, Op::Relu))
    }
    fn sqrt(&self) -> Res<Self, Self> {
        Ok(self.unary(f64::sqrt, Op::Sqrt))
    }
    fn sin(&self) -> Res<Self, Self> {
        Ok(self.unary(f64::sin, Op::Sin))
    }
    fn cos(&self) -> Res<Self, Self> {
        Ok(self.unary(f64::cos, Op::Cos))
    }
    fn ge(&self, o: &Self) -> Res<Self, Self> {
        Ok(match (self, o) {
            (Rec::C(a), Rec::C(b)) => Rec::C(if a >= b { 1.0 } else { 0.0 }),
            _ => self.binary(o, Op::Ge, false),
        })
    }
    fn max(&self, o: &Self) -> Res<Self, Self> {
        Ok(match (self, o) {
            (Rec::C(a), Rec::C(b)) => Rec::C(if a > b { *a } else { *b }),
            _ => self.binary(o, Op::Max, true),
        })
    }
    fn min0(&self) -> Res<Self, Self> {
        Ok(self.unary(|v| if v < 0.0 { v } else { 0.0 }, Op::Min0))
    }
}

/// The reads of a recording: each read becomes leaves, moving with the slots it is given.
struct RecReads<'t> {
    tape: &'t RefCell<Recording>,
}

impl<'t> RecReads<'t> {
    fn leaf(&self, n: u32) -> Rec<'t> {
        Rec::N(self.tape, n)
    }

    fn leaves3(&self, first: u32) -> V3<Rec<'t>> {
        V3([0, 1, 2].map(|i| self.leaf(first + i)))
    }

    fn pose_leaves(&self, first: u32) -> Pose<Rec<'t>> {
        Pose {
            p: self.leaves3(first),
            q: Quat([0, 1, 2, 3].map(|i| self.leaf(first + 3 + i))),
        }
    }

    /// A moving pose's leaves, its six slots and its input jet.
    fn moving_pose(&self, read: impl FnOnce(u32, usize, usize) -> Read) -> Pose<Rec<'t>> {
        let first = {
            let mut r = self.tape.borrow_mut();
            let (slot, jet) = (r.slots, r.jets);
            let rotation = bit(slot + 3) | bit(slot + 4) | bit(slot + 5);
            let first = r.leaves(&[
                bit(slot),
                bit(slot + 1),
                bit(slot + 2),
                rotation,
                rotation,
                rotation,
                rotation,
            ]);
            r.slots += 6;
            r.jets += 1;
            r.quats.insert(first + 3, (Some(slot), None));
            r.reads.push(read(first, slot, jet));
            first
        };
        self.pose_leaves(first)
    }

    /// `count` leaves no slot moves, filled by `read`.
    fn fixed(&self, count: usize, read: impl FnOnce(u32) -> Read) -> u32 {
        let mut r = self.tape.borrow_mut();
        let first = r.leaves(&vec![0; count]);
        r.reads.push(read(first));
        first
    }

    /// Seven leaves of a pose no slot moves (origin, quaternion), filled by `read`.
    fn fixed_pose(&self, read: impl FnOnce(u32) -> Read) -> Pose<Rec<'t>> {
        let first = self.fixed(7, read);
        self.tape.borrow_mut().quats.insert(first + 3, (None, None));
        self.pose_leaves(first)
    }
}

impl<'t> Reads<Rec<'t>> for RecReads<'t> {
    fn se3(&mut self, s: &Slot) -> Res<Pose<Rec<'t>>, Rec<'t>> {
        let at = *s;
        Ok(self.moving_pose(|leaves, slot, jet| Read::Se3 {
            at,
            leaves,
            slot,
            jet,
        }))
    }
    fn pose(&mut self, p: &PosePlan) -> Res<Pose<Rec<'t>>, Rec<'t>> {
        if p.is_static() {
            let plan = p.clone();
            return Ok(self.fixed_pose(|leaves| Read::StaticPose { plan, leaves }));
        }
        let plan = p.clone();
        Ok(self.moving_pose(|leaves, slot, jet| Read::Pose {
            plan,
            leaves,
            slot,
            jet,
        }))
    }
    fn coord(&mut self, s: &Slot, i: usize) -> Res<Rec<'t>, Rec<'t>> {
        let mut r = self.tape.borrow_mut();
        let slot = r.slots;
        let leaf = r.leaves(&[bit(slot)]);
        r.slots += 1;
        r.reads.push(Read::Coord {
            at: *s,
            i,
            leaf,
            slot,
        });
        Ok(self.leaf(leaf))
    }
    fn size(&self, entity: EntityId) -> V3<Rec<'t>> {
        let first = self.fixed(3, |leaves| Read::Size { entity, leaves });
        self.leaves3(first)
    }
    fn start(&self, entity: EntityId) -> Pose<Rec<'t>> {
        self.fixed_pose(|leaves| Read::Start { entity, leaves })
    }
    fn rect(&self, entity: EntityId) -> ([Rec<'t>; 2], [Rec<'t>; 2]) {
        let first = self.fixed(4, |leaves| Read::Rect { entity, leaves });
        (
            [self.leaf(first), self.leaf(first + 1)],
            [self.leaf(first + 2), self.leaf(first + 3)],
        )
    }
}

/// The dependency bit of slot `s` (none past 64: the compiler refuses such kinds).
fn bit(s: usize) -> u64 {
    1u64.checked_shl(s as u32).unwrap_or(0)
}

/// The most input slots a built-in kind may read (eight poses); the compiler refuses more.
pub(crate) const MAX_SLOTS: usize = 48;

/// Where a replay evaluates: the features, the assignment, the scene and the constraint's
/// local coordinates.
struct At<'a, 's> {
    f: &'a Features,
    x: &'a [f64],
    scene: &'a BoundScene<'s>,
    n: usize,
}

/// Workspace of a replay: node values, derivative rows (`slots` per node) and the jets of
/// the poses read.
#[derive(Debug, Clone, Default)]
pub(crate) struct Replay {
    val: Vec<f64>,
    grad: Vec<f64>,
    jets: Vec<PoseJet>,
}

impl Recorded {
    /// Records `plan`'s definition; also returns its rows' senses and labels.
    pub(crate) fn of(plan: &Plan, locals: &super::Locals) -> (Recorded, Vec<Row>) {
        let tape = RefCell::new(Recording::default());
        let mut values = Vec::new();
        let mut labels = Vec::new();
        let mut rows = Rows {
            values: &mut values,
            labels: Some(&mut labels),
        };
        plan.define(&mut RecReads { tape: &tape }, &mut rows)
            .expect(INFALLIBLE);
        let rows: Vec<u32> = values.iter().map(|v| v.node(&tape)).collect();
        let mut r = tape.into_inner();
        // drop what no row uses (the reads still fill every leaf)
        let mut live = vec![false; r.ops.len()];
        for &n in &rows {
            live[n as usize] = true;
        }
        for i in (0..r.ops.len()).rev() {
            live[i] |= matches!(r.ops[i], Op::Leaf);
            if live[i] {
                for a in r.ops[i].operands().into_iter().flatten() {
                    live[a as usize] = true;
                }
            }
        }
        let mut new = vec![u32::MAX; r.ops.len()];
        let (mut ops, mut deps) = (Vec::new(), Vec::new());
        for (i, op) in r.ops.iter().enumerate() {
            if live[i] {
                new[i] = ops.len() as u32;
                ops.push(op.renumbered(&new));
                deps.push(r.deps[i]);
            }
        }
        for read in &mut r.reads {
            read.renumber(&new);
        }
        let zero = ops.len() as u32;
        let links = ops
            .iter()
            .enumerate()
            .map(|(i, op)| {
                (deps[i] != 0 && !matches!(op, Op::Leaf)).then(|| {
                    op.operands()
                        .map(|o| o.filter(|&o| deps[o as usize] != 0).unwrap_or(zero))
                })
            })
            .collect();
        // the inputs the derivatives run over, from the reads: each coordinate's column, and
        // each moving pose's slots, jet and the columns of the variables it reads
        let (mut coords, mut coord_local, mut poses) = (0, vec![0; r.slots], Vec::new());
        let columns = |slots: &[Slot]| -> Vec<std::ops::Range<usize>> {
            let mut cols: Vec<_> = slots
                .iter()
                .filter_map(|s| {
                    let v = locals.vars.iter().find(|v| v.1 == s.local)?;
                    Some(v.1..v.1 + v.3)
                })
                .collect();
            cols.sort_by_key(|c| c.start);
            cols.dedup();
            cols
        };
        for read in &r.reads {
            match read {
                Read::Coord { at, i, slot, .. } => {
                    coords |= bit(*slot);
                    coord_local[*slot] = at.local + i;
                }
                Read::Se3 { at, slot, jet, .. } => poses.push((*slot, *jet, columns(&[*at]))),
                Read::Pose {
                    plan, slot, jet, ..
                } => {
                    let mut slots = Vec::new();
                    plan.visit_slots(&mut |s| slots.push(*s));
                    poses.push((*slot, *jet, columns(&slots)));
                }
                _ => {}
            }
        }
        let recorded = Recorded {
            links,
            ops,
            deps,
            reads: r.reads,
            coords,
            coord_local,
            poses,
            rows: rows.iter().map(|&n| new[n as usize]).collect(),
            slots: r.slots,
            jets: r.jets,
        };
        (recorded, labels)
    }

    /// Input slots the derivatives run over (poses six, coordinates one).
    pub(crate) fn slots(&self) -> usize {
        self.slots
    }

    /// The rows at `x` into `out` and their local Jacobian (`n` columns, pre-zeroed) into
    /// `jac`: the reads fill the leaves (each moving leaf seeded along its slots), the
    /// operations run forward, and each row's slot derivatives are chained with the twists of
    /// the pose they belong to, or put straight in a coordinate's column. Derivative rows have
    /// a fixed width (the slots rounded up), so their loops compile to a few vector operations.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn replay(
        &self,
        f: &Features,
        x: &[f64],
        scene: &BoundScene,
        n: usize,
        ws: &mut super::Workspace,
        out: &mut [f64],
        jac: &mut [f64],
    ) {
        let mut rp = std::mem::take(&mut ws.replay);
        let at = At { f, x, scene, n };
        match self.slots {
            0..=4 => self.run::<4>(&at, ws, &mut rp, out, jac),
            5..=6 => self.run::<6>(&at, ws, &mut rp, out, jac),
            7..=8 => self.run::<8>(&at, ws, &mut rp, out, jac),
            9..=12 => self.run::<12>(&at, ws, &mut rp, out, jac),
            13..=24 => self.run::<24>(&at, ws, &mut rp, out, jac),
            _ => self.run::<MAX_SLOTS>(&at, ws, &mut rp, out, jac),
        }
        ws.replay = rp;
    }

    fn run<const W: usize>(
        &self,
        at: &At,
        ws: &mut super::Workspace,
        rp: &mut Replay,
        out: &mut [f64],
        jac: &mut [f64],
    ) {
        let At { f, x, scene, n } = *at;
        let len = self.ops.len();
        rp.val.resize(len, 0.0);
        rp.grad.resize((len + 1) * W, 0.0);
        while rp.jets.len() < self.jets {
            rp.jets.push(PoseJet::new(ws.jet_columns));
        }
        self.fill_leaves::<W>(f, x, scene, ws, rp);
        let Replay {
            val, grad, jets, ..
        } = rp;
        let grad = grad.as_chunks_mut::<W>().0;
        grad[len] = [0.0; W];
        // values, and for each operation a slot moves its derivative row by the chain rule
        // from its two operands' (`g = f_a g_a + f_b g_b`, one uniform step)
        for (i, (op, link)) in self.ops.iter().zip(&self.links).enumerate() {
            let at = |a: u32| val[a as usize];
            let (v, fa, fb) = match *op {
                Op::Leaf => continue,
                Op::Const(c) => (c, 0.0, 0.0),
                Op::Add(a, b) => (at(a) + at(b), 1.0, 1.0),
                Op::Sub(a, b) => (at(a) - at(b), 1.0, -1.0),
                Op::Mul(a, b) => (at(a) * at(b), at(b), at(a)),
                Op::Neg(a) => (-at(a), -1.0, 0.0),
                Op::Scale(a, c) => (at(a) * c, c, 0.0),
                Op::Plus(a, c) => (at(a) + c, 1.0, 0.0),
                Op::FromConst(c, a) => (c - at(a), -1.0, 0.0),
                Op::Abs(a) => (at(a).abs(), sign(at(a)), 0.0),
                Op::Relu(a) if at(a) > 0.0 => (at(a), 1.0, 0.0),
                Op::Relu(_) => (0.0, 0.0, 0.0),
                Op::Sqrt(a) if at(a) > 0.0 => {
                    let r = at(a).sqrt();
                    (r, 0.5 / r, 0.0)
                }
                Op::Sqrt(a) => (at(a).sqrt(), 0.0, 0.0),
                Op::Sin(a) => (at(a).sin(), at(a).cos(), 0.0),
                Op::Cos(a) => (at(a).cos(), -at(a).sin(), 0.0),
                Op::Ge(a, b) => (if at(a) >= at(b) { 1.0 } else { 0.0 }, 0.0, 0.0),
                Op::Max(a, b) if at(a) > at(b) => (at(a), 1.0, 0.0),
                Op::Max(_, b) => (at(b), 0.0, 1.0),
                Op::Min0(a) if at(a) < 0.0 => (at(a), 1.0, 0.0),
                Op::Min0(_) => (0.0, 0.0, 0.0),
            };
            val[i] = v;
            if let Some([a, b]) = *link {
                let (ga, gb) = (grad[a as usize], grad[b as usize]);
                let g = &mut grad[i];
                for k in 0..W {
                    g[k] = fa * ga[k] + fb * gb[k];
                }
            }
        }
        for (o, &r) in out.iter_mut().zip(&self.rows) {
            *o = val[r as usize];
        }
        for (&r, row) in self.rows.iter().zip(jac.chunks_mut(n)) {
            let (d, deps) = (&grad[r as usize], self.deps[r as usize]);
            if deps == 0 {
                continue;
            }
            // a coordinate's slot is its column: only the slots the row depends on
            let mut bits = deps & self.coords;
            while bits != 0 {
                let slot = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                row[self.coord_local[slot]] += d[slot];
            }
            for (slot, jet, cols) in &self.poses {
                let (slot, d_jet) = (*slot, &jets[*jet].d);
                // the row's derivative along this pose's twist, then one dot product per
                // local coordinate with that coordinate's twist
                let moved = (deps >> slot) & 0x3f;
                if moved == 0 {
                    continue;
                }
                let mut g = [0.0; 6];
                for (m, gm) in g.iter_mut().enumerate() {
                    if moved & (1 << m) != 0 {
                        *gm = d[slot + m];
                    }
                }
                for c in cols {
                    for (r, t) in row[c.clone()].iter_mut().zip(&d_jet[c.clone()]) {
                        *r += g[0] * t[0]
                            + g[1] * t[1]
                            + g[2] * t[2]
                            + g[3] * t[3]
                            + g[4] * t[4]
                            + g[5] * t[5];
                    }
                }
            }
        }
    }

    /// Performs the reads: leaf values, and for moving leaves their derivative rows.
    fn fill_leaves<const W: usize>(
        &self,
        f: &Features,
        x: &[f64],
        scene: &BoundScene,
        ws: &mut super::Workspace,
        rp: &mut Replay,
    ) {
        let Replay {
            val, grad, jets, ..
        } = rp;
        let grad = grad.as_chunks_mut::<W>().0;
        let put = |val: &mut [f64], first: u32, v: &[f64]| {
            val[first as usize..first as usize + v.len()].copy_from_slice(v);
        };
        for read in &self.reads {
            match read {
                Read::Se3 {
                    at,
                    leaves,
                    slot,
                    jet,
                } => {
                    jets[*jet].set_se3(&x[at.global..at.global + 7], at.local, true);
                    seed_pose(&jets[*jet].iso, *leaves, *slot, val, grad);
                }
                Read::Pose {
                    plan,
                    leaves,
                    slot,
                    jet,
                } => {
                    f.eval_pose(plan, x, scene, &mut ws.jets, &mut ws.fk_cache, true);
                    std::mem::swap(&mut jets[*jet], &mut ws.jets[0]);
                    seed_pose(&jets[*jet].iso, *leaves, *slot, val, grad);
                }
                Read::StaticPose { plan, leaves } => {
                    f.eval_pose(plan, x, scene, &mut ws.jets, &mut ws.fk_cache, false);
                    put(val, *leaves, &pose_coordinates(&ws.jets[0].iso));
                }
                Read::Coord { at, i, leaf, slot } => {
                    val[*leaf as usize] = x[at.global + i];
                    let g = &mut grad[*leaf as usize];
                    *g = [0.0; W];
                    g[*slot] = 1.0;
                }
                Read::Size { entity, leaves } => put(val, *leaves, &object_size(scene, *entity)),
                Read::Start { entity, leaves } => {
                    put(
                        val,
                        *leaves,
                        &pose_coordinates(&object_start(scene, *entity)),
                    );
                }
                Read::Rect { entity, leaves } => {
                    let (center, half) = rect_center_half(scene, *entity);
                    put(val, *leaves, &[center[0], center[1], half[0], half[1]]);
                }
                Read::Axes { quat, leaves, slot } => {
                    let (quat, first) = (*quat as usize, *leaves as usize);
                    let q = Quat([val[quat], val[quat + 1], val[quat + 2], val[quat + 3]]);
                    for m in 0..3 {
                        let a = q.axis(m).expect(INFALLIBLE).0;
                        let at = first + 3 * m;
                        val[at..at + 3].copy_from_slice(&a);
                        let Some(slot) = slot else { continue };
                        // d a / d ω_j = e_j × a
                        let rows = &mut grad[at..at + 3];
                        for row in rows.iter_mut() {
                            *row = [0.0; W];
                        }
                        let r = slot + 3;
                        rows[0][r + 1] = a[2];
                        rows[0][r + 2] = -a[1];
                        rows[1][r] = -a[2];
                        rows[1][r + 2] = a[0];
                        rows[2][r] = a[1];
                        rows[2][r + 1] = -a[0];
                    }
                }
            }
        }
    }
}

/// A pose's leaf values: origin, then quaternion w x y z (the order of [`Pose::c`]).
fn pose_coordinates(iso: &Isometry3<f64>) -> [f64; 7] {
    let (t, q) = (iso.translation.vector, iso.rotation);
    [t.x, t.y, t.z, q.w, q.i, q.j, q.k]
}

/// The seven leaves of a moving pose from `first`: the origin moves with the twist's linear
/// part (slots `slot..slot + 3`), the quaternion with its angular part ω as
/// q̇ = ½ (0, ω) ⊗ q (slots `slot + 3..slot + 6`).
fn seed_pose<const W: usize>(
    iso: &Isometry3<f64>,
    first: u32,
    slot: usize,
    val: &mut [f64],
    grad: &mut [[f64; W]],
) {
    let first = first as usize;
    val[first..first + 7].copy_from_slice(&pose_coordinates(iso));
    let (w, u) = (iso.rotation.w, iso.rotation.imag());
    let rows = &mut grad[first..first + 7];
    for (i, row) in rows.iter_mut().enumerate() {
        *row = [0.0; W];
        if i < 3 {
            row[slot + i] = 1.0;
        }
    }
    for j in 0..3 {
        let e = nalgebra::Vector3::ith(j, 1.0);
        let dv = (e * w + e.cross(&u)) * 0.5;
        let d = [-0.5 * u[j], dv.x, dv.y, dv.z];
        for (c, dc) in d.into_iter().enumerate() {
            rows[3 + c][slot + 3 + j] = dc;
        }
    }
}
