//! Hand-built problems and scenes for the features' unit tests: the paper's pick-and-place
//! chain (Fig. 2) with the built-in Panda, independent of the `.cg` front end and the scene
//! generator. Test-only: not part of the library's public surface.

use std::f64::consts::FRAC_PI_2;
use std::path::PathBuf;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::check::problem::*;
use crate::geometry::scene::{Obstacle, Rect, RobotBase, Scene, SceneObject, Table};
use crate::syntax::Span;

fn panda_urdf(mobile: bool) -> PathBuf {
    let name = if mobile {
        "mobile_panda.urdf"
    } else {
        "panda.urdf"
    };
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("problems/panda")
        .join(name)
}

fn var(name: &str, ty: VarType, offset: usize) -> Variable {
    let dim = match ty {
        VarType::Se3 => 7,
        VarType::Se2 => 3,
        VarType::R { n } => n,
        VarType::Joints { .. } => 7,
    };
    Variable {
        name: name.into(),
        ty,
        dim,
        offset,
        span: Span::default(),
    }
}

fn entity(name: &str, kind: EntityKind) -> Entity {
    Entity {
        name: name.into(),
        kind,
        span: Span::default(),
    }
}

fn constraint(name: &str, kind: ConstraintKind, variables: Vec<VarId>) -> Constraint {
    Constraint {
        name: name.into(),
        kind,
        variables,
        span: Span::default(),
    }
}

fn robot(name: &str, mobile: bool) -> RobotDecl {
    RobotDecl {
        name: name.into(),
        urdf: panda_urdf(mobile),
        mobile,
        dof: 7,
        frames: vec![("gripper".into(), "panda_hand_tcp".into())],
        span: Span::default(),
    }
}

fn gripper(robot: RobotId, q: VarId, base: Option<VarId>) -> PoseExpr {
    PoseExpr::Frame {
        robot,
        link: "panda_hand_tcp".into(),
        q,
        base,
    }
}

/// Pick-and-place with the fixed Panda: variables p, t, q1, q2 (x has 28 coordinates);
/// grasp, place, pick and place kinematics, joint limits, collisions, and one algebraic
/// constraint (the placement at most 0.6 m from the table centre).
pub fn pick_place_problem() -> Problem {
    let (p, t, q1, q2) = (0, 1, 2, 3);
    let (table, bx, goal, obstacles) = (0, 1, 2, 3);
    let held = |q| PoseExpr::Compose {
        a: Box::new(gripper(0, q, None)),
        b: Box::new(PoseExpr::Var { var: t }),
    };
    let robot_body = |q| Body::Robot {
        robot: 0,
        q,
        base: None,
    };
    Problem {
        name: "pick_place".into(),
        source: PathBuf::from("pick_place.cg"),
        scene: PathBuf::from("pick_place.scene.yaml"),
        robots: vec![robot("panda", false)],
        entities: vec![
            entity("table", EntityKind::Table),
            entity("box", EntityKind::Object),
            entity("goal", EntityKind::Region),
            entity("obstacles", EntityKind::Obstacles),
        ],
        variables: vec![
            var("p", VarType::Se3, 0),
            var("t", VarType::Se3, 7),
            var("q1", VarType::Joints { robot: 0 }, 14),
            var("q2", VarType::Joints { robot: 0 }, 21),
        ],
        constraints: vec![
            constraint(
                "grasp",
                ConstraintKind::Grasp { rel: t, object: bx },
                vec![t],
            ),
            constraint(
                "place",
                ConstraintKind::Place {
                    pose: p,
                    object: bx,
                    support: Support::Region { region: goal },
                    face: Face::BOTTOM,
                    margin: 0.0,
                },
                vec![p],
            ),
            constraint(
                "pick",
                ConstraintKind::Pose {
                    lhs: held(q1),
                    rhs: PoseExpr::Start { object: bx },
                },
                vec![q1, t],
            ),
            constraint(
                "put",
                ConstraintKind::Pose {
                    lhs: held(q2),
                    rhs: PoseExpr::Var { var: p },
                },
                vec![q2, t, p],
            ),
            constraint("limits1", ConstraintKind::JointLimits { q: q1 }, vec![q1]),
            constraint("limits2", ConstraintKind::JointLimits { q: q2 }, vec![q2]),
            constraint(
                "free1",
                ConstraintKind::CollisionFree {
                    bodies: vec![
                        robot_body(q1),
                        Body::Obstacles { entity: obstacles },
                        Body::Table { entity: table },
                    ],
                    margin: 0.01,
                },
                vec![q1],
            ),
            constraint(
                "free2",
                ConstraintKind::CollisionFree {
                    bodies: vec![
                        robot_body(q2),
                        Body::Obstacles { entity: obstacles },
                        Body::Table { entity: table },
                    ],
                    margin: 0.01,
                },
                vec![q2],
            ),
            constraint(
                "box_free",
                ConstraintKind::CollisionFree {
                    bodies: vec![
                        Body::Object {
                            object: bx,
                            pose: PoseExpr::Var { var: p },
                        },
                        Body::Obstacles { entity: obstacles },
                    ],
                    margin: 0.01,
                },
                vec![p],
            ),
            constraint(
                "reach",
                ConstraintKind::Algebraic {
                    lhs: Expr::Call {
                        func: Func::Norm,
                        args: vec![Expr::Slice {
                            var: p,
                            start: 0,
                            len: 2,
                        }],
                    },
                    cmp: Cmp::Le,
                    rhs: Expr::Const { value: 0.6 },
                },
                vec![p],
            ),
        ],
        samplers: vec![],
    }
}

/// Two mobile Pandas `left` and `right` with bases r1, r2 and joints q1, q2 assembling two
/// boxes held in their grippers: exercises SE2 bases, `in_area`, `assembly`, robot–robot
/// collision and algebraic expressions over scene values. Variables: r1, r2, q1, q2, ta, tb,
/// pa, pb (x has 48 coordinates).
pub fn assembly_problem() -> Problem {
    let (r1, r2, q1, q2, ta, tb, pa, pb) = (0, 1, 2, 3, 4, 5, 6, 7);
    let (table, box_a, box_b, left_area, right_area, obstacles) = (0, 1, 2, 3, 4, 5);
    let holds = |robot, q, base, t, p| ConstraintKind::Pose {
        lhs: PoseExpr::Compose {
            a: Box::new(gripper(robot, q, Some(base))),
            b: Box::new(PoseExpr::Var { var: t }),
        },
        rhs: PoseExpr::Var { var: p },
    };
    let slice = |var, start, len| Expr::Slice { var, start, len };
    Problem {
        name: "assembly".into(),
        source: PathBuf::from("assembly.cg"),
        scene: PathBuf::from("assembly.scene.yaml"),
        robots: vec![robot("left", true), robot("right", true)],
        entities: vec![
            entity("table", EntityKind::Table),
            entity("box_a", EntityKind::Object),
            entity("box_b", EntityKind::Object),
            entity("left_area", EntityKind::BaseArea),
            entity("right_area", EntityKind::BaseArea),
            entity("obstacles", EntityKind::Obstacles),
        ],
        variables: vec![
            var("r1", VarType::Se2, 0),
            var("r2", VarType::Se2, 3),
            var("q1", VarType::Joints { robot: 0 }, 6),
            var("q2", VarType::Joints { robot: 1 }, 13),
            var("ta", VarType::Se3, 20),
            var("tb", VarType::Se3, 27),
            var("pa", VarType::Se3, 34),
            var("pb", VarType::Se3, 41),
        ],
        constraints: vec![
            constraint(
                "left_in",
                ConstraintKind::InArea {
                    base: r1,
                    area: left_area,
                },
                vec![r1],
            ),
            constraint(
                "right_in",
                ConstraintKind::InArea {
                    base: r2,
                    area: right_area,
                },
                vec![r2],
            ),
            constraint("hold_a", holds(0, q1, r1, ta, pa), vec![q1, r1, ta, pa]),
            constraint("hold_b", holds(1, q2, r2, tb, pb), vec![q2, r2, tb, pb]),
            constraint(
                "assemble",
                ConstraintKind::Assembly {
                    pose_a: pa,
                    object_a: box_a,
                    pose_b: pb,
                    object_b: box_b,
                },
                vec![pa, pb],
            ),
            constraint(
                "apart",
                ConstraintKind::CollisionFree {
                    bodies: vec![
                        Body::Robot {
                            robot: 0,
                            q: q1,
                            base: Some(r1),
                        },
                        Body::Robot {
                            robot: 1,
                            q: q2,
                            base: Some(r2),
                        },
                        Body::Obstacles { entity: obstacles },
                        Body::Table { entity: table },
                        Body::Object {
                            object: box_a,
                            pose: PoseExpr::Var { var: pa },
                        },
                    ],
                    margin: 0.02,
                },
                vec![q1, r1, q2, r2, pa],
            ),
            constraint(
                "above",
                ConstraintKind::Algebraic {
                    lhs: Expr::Binary {
                        op: BinOp::Add,
                        a: Box::new(Expr::SceneValue {
                            entity: box_a,
                            field: SceneField::ObjectSize(2),
                        }),
                        b: Box::new(Expr::Const { value: 0.1 }),
                    },
                    cmp: Cmp::Le,
                    rhs: Expr::Binary {
                        op: BinOp::Mul,
                        a: Box::new(slice(pa, 2, 1)),
                        b: Box::new(Expr::Call {
                            func: Func::Cos,
                            args: vec![Expr::Call {
                                func: Func::Min,
                                args: vec![slice(r1, 2, 1), Expr::Const { value: 0.5 }],
                            }],
                        }),
                    },
                },
                vec![pa, r1],
            ),
            constraint(
                "level",
                ConstraintKind::Algebraic {
                    lhs: Expr::Call {
                        func: Func::Dot,
                        args: vec![
                            slice(pa, 0, 3),
                            Expr::Vector {
                                items: vec![
                                    Expr::Const { value: 0.0 },
                                    Expr::Neg {
                                        a: Box::new(Expr::Const { value: 0.0 }),
                                    },
                                    Expr::Const { value: 1.0 },
                                ],
                            },
                        ],
                    },
                    cmp: Cmp::Eq,
                    rhs: Expr::Binary {
                        op: BinOp::Div,
                        a: Box::new(Expr::Call {
                            func: Func::Abs,
                            args: vec![Expr::Call {
                                func: Func::Sqrt,
                                args: vec![Expr::Call {
                                    func: Func::Max,
                                    args: vec![slice(pb, 2, 1), Expr::Const { value: 0.01 }],
                                }],
                            }],
                        }),
                        b: Box::new(Expr::Call {
                            func: Func::Sin,
                            args: vec![Expr::Const { value: 1.0 }],
                        }),
                    },
                },
                vec![pa, pb],
            ),
        ],
        samplers: vec![],
    }
}

fn pose(x: f64, y: f64, z: f64, yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
    )
}

/// A tabletop scene for both problems: 1.0 × 0.5 m table, a 5 cm box (and a second box),
/// a goal region, three obstacles, the fixed Panda at (0, −0.45) facing the table, and base
/// areas beyond both short ends.
pub fn scene() -> Scene {
    let obstacle = |x, y, sx, sy, sz, yaw| Obstacle {
        center: [x, y, sz / 2.0],
        size: [sx, sy, sz],
        yaw,
    };
    let object = |name: &str, size: [f64; 3], x, y, yaw| SceneObject {
        name: name.into(),
        size,
        start: pose(x, y, size[2] / 2.0, yaw),
    };
    let rect = |name: &str, center, size| Rect {
        name: name.into(),
        center,
        size,
    };
    Scene {
        number: 7,
        table: Table {
            size: [1.0, 0.5],
            thickness: 0.05,
        },
        objects: vec![
            object("box", [0.05, 0.04, 0.06], 0.12, 0.02, 0.4),
            object("box_a", [0.06, 0.05, 0.05], -0.3, 0.0, 0.0),
            object("box_b", [0.05, 0.05, 0.06], 0.3, 0.05, 0.2),
        ],
        regions: vec![rect("goal", [-0.25, 0.08], [0.2, 0.15])],
        obstacles: vec![(
            "obstacles".into(),
            vec![
                obstacle(0.3, 0.15, 0.08, 0.1, 0.2, 0.3),
                obstacle(-0.05, 0.15, 0.06, 0.06, 0.12, -0.7),
                obstacle(0.35, -0.12, 0.1, 0.05, 0.08, 1.2),
            ],
        )],
        base_areas: vec![
            rect("left_area", [-0.75, 0.0], [0.3, 0.4]),
            rect("right_area", [0.75, 0.0], [0.3, 0.4]),
        ],
        robot_bases: vec![RobotBase {
            name: "panda".into(),
            pose: [0.0, -0.45, FRAC_PI_2],
            z: 0.0,
        }],
    }
}
