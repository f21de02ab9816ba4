//! The abstract syntax tree of a `.cg` file. Names are unresolved; every node has its span.

use super::Span;

/// A name as written, with where it was written.
#[derive(Debug, Clone, PartialEq)]
pub struct Ident {
    pub name: String,
    pub span: Span,
}

/// A string literal's contents and span (quotes included).
#[derive(Debug, Clone, PartialEq)]
pub struct StringLit {
    pub value: String,
    pub span: Span,
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct File {
    pub items: Vec<Item>,
}

#[derive(Debug, Clone, PartialEq)]
pub enum Item {
    /// `problem NAME`
    Problem(Ident),
    /// `scene "FILE"`
    Scene(StringLit),
    Robot(RobotItem),
    /// `object a, b` and the other entity kinds.
    Entity {
        kind: Ident,
        names: Vec<Ident>,
    },
    /// `var a, b: TYPE`
    Var {
        names: Vec<Ident>,
        ty: TypeExpr,
    },
    /// `constraint NAME: BODY`
    Constraint {
        name: Ident,
        body: ConstraintBody,
        span: Span,
    },
    /// `sample OUTPUTS given (VARS) image (CHANNELS)`
    Sample {
        outputs: Vec<Ident>,
        given: Vec<Ident>,
        channels: Vec<ChannelRef>,
        span: Span,
    },
}

/// An image channel of a `sample` line, `start` or `start(box_b, box_c)`.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelRef {
    pub name: Ident,
    /// The entities it shows (empty: the channel's default).
    pub entities: Vec<Ident>,
    /// `box_a at pa`: objects drawn at a pose variable sampled earlier (object, variable).
    pub placed: Vec<(Ident, Ident)>,
}

/// `[mobile] robot NAME "URDF" { frame ALIAS = "LINK" ... }`
#[derive(Debug, Clone, PartialEq)]
pub struct RobotItem {
    pub name: Ident,
    pub mobile: bool,
    pub urdf: StringLit,
    pub frames: Vec<(Ident, StringLit)>,
    pub span: Span,
}

/// A type as written: `SE3`, `R<3>`, `joints(panda)`.
#[derive(Debug, Clone, PartialEq)]
pub struct TypeExpr {
    pub name: Ident,
    pub size: Option<(u64, Span)>,
    pub robot: Option<Ident>,
    pub span: Span,
}

/// Either a comparison (`a == b`, `a <= b`, `a >= b`) or a call of a constraint kind.
#[derive(Debug, Clone, PartialEq)]
pub struct ConstraintBody {
    pub lhs: Expr,
    pub cmp: Option<(CmpOp, Span, Expr)>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CmpOp {
    Eq,
    Le,
    Ge,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BinOp {
    Add,
    Sub,
    Mul,
    Div,
}

/// Length and angle units; values are converted to metres and radians.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Unit {
    Metre,
    Centimetre,
    Millimetre,
    Degree,
    Radian,
}

impl Unit {
    /// Factor to metres or radians.
    pub fn scale(self) -> f64 {
        match self {
            Unit::Metre | Unit::Radian => 1.0,
            Unit::Centimetre => 0.01,
            Unit::Millimetre => 0.001,
            Unit::Degree => std::f64::consts::PI / 180.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct Expr {
    pub kind: ExprKind,
    pub span: Span,
}

#[derive(Debug, Clone, PartialEq)]
pub enum ExprKind {
    /// A number, already scaled by its unit.
    Number {
        value: f64,
        unit: Option<Unit>,
    },
    Name(String),
    /// `base.field`
    Member {
        base: Box<Expr>,
        field: Ident,
    },
    /// `base[i]` or `base[i..j]` (end exclusive).
    Index {
        base: Box<Expr>,
        start: usize,
        end: Option<usize>,
    },
    /// `callee(args)`
    Call {
        callee: Box<Expr>,
        args: Vec<Arg>,
    },
    Vector(Vec<Expr>),
    Neg(Box<Expr>),
    Binary {
        op: BinOp,
        a: Box<Expr>,
        b: Box<Expr>,
    },
}

#[derive(Debug, Clone, PartialEq)]
pub enum Arg {
    Positional(Expr),
    /// `name = value`, or `name = value at pose` (`on = box_b at pb`)
    Named {
        name: Ident,
        value: Expr,
        at: Option<Expr>,
    },
    /// `object at pose`
    Placed {
        object: Ident,
        pose: Expr,
        span: Span,
    },
}

impl Arg {
    pub fn span(&self) -> Span {
        match self {
            Arg::Positional(e) => e.span,
            Arg::Named { name, value, at } => name.span.join(at.as_ref().unwrap_or(value).span),
            Arg::Placed { span, .. } => *span,
        }
    }
}
