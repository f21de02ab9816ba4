//! Top-down pictures of a scene and of candidate assignments, for people to look at (after
//! `check` and `geometry` in the pipeline: it reads the problem's variables and robots).
//!
//! [`draw_topdown`] paints the table, goal regions, base areas, obstacles, objects at their
//! start poses and fixed robot bases, then overlays each assignment in its own colour
//! (semi-transparent, so several samples stay readable): objects at the poses that SE3
//! variables give them, a two-finger gripper symbol at the TCP of every configuration, the
//! arm as a thin line through its link origins, and mobile bases as oriented footprints.
//! Everything is projected along −z, so tilted boxes show their true silhouette.
//! No text is drawn (no font needed); a 10 cm scale bar sits in the lower left margin.

use std::path::{Path, PathBuf};

use image::{Rgb, RgbImage};
use nalgebra::{
    Isometry3, Matrix3, Point3, Quaternion, Rotation3, Translation3, UnitQuaternion, Vector3,
};

use crate::check::problem::{
    Body, ConstraintKind, EntityKind, PoseExpr, Problem, RobotId, VarId, VarType,
};
use crate::geometry::image::convex_hull;
use crate::geometry::robot::{se2_to_isometry, Gripper, Robot, ShapeGeometry};
use crate::geometry::scene::{Rect, Scene};

/// Pixels per metre of table length: a 1 m table is 768 px wide.
pub const TABLE_PX: f64 = 768.0;
/// Blank border around everything drawn, in metres.
const MARGIN: f64 = 0.04;
/// Extra room around a mobile robot's base area for the base body.
const BASE_ROOM: f64 = 0.25;

pub const BACKGROUND: Rgb<u8> = Rgb([246, 246, 244]);
pub const TABLE: Rgb<u8> = Rgb([226, 210, 178]);
pub const GOAL: Rgb<u8> = Rgb([150, 205, 140]);
pub const BASE_AREA: Rgb<u8> = Rgb([214, 214, 210]);
pub const OBSTACLE: Rgb<u8> = Rgb([88, 92, 104]);
pub const START_OBJECT: Rgb<u8> = Rgb([232, 168, 84]);
pub const ROBOT_BASE: Rgb<u8> = Rgb([112, 112, 118]);
/// One colour per assignment, cycled.
pub const SAMPLE_COLOURS: [Rgb<u8>; 8] = [
    Rgb([31, 119, 180]),
    Rgb([214, 39, 40]),
    Rgb([148, 73, 189]),
    Rgb([0, 150, 160]),
    Rgb([227, 80, 180]),
    Rgb([120, 130, 0]),
    Rgb([140, 86, 75]),
    Rgb([30, 30, 200]),
];
/// Opacity of an assignment's object footprints and bases.
const SAMPLE_FILL: f64 = 0.4;
/// Opacity of an assignment's mobile base footprints (large; kept faint).
const SAMPLE_BASE_FILL: f64 = 0.25;
/// Opacity of an assignment's outlines and gripper symbols.
const SAMPLE_LINE: f64 = 0.9;
/// Half the gap between the finger pads of the two-finger symbol of a hand without two
/// fingers in its URDF (metres).
const FINGER_HALF_GAP: f64 = 0.04;
/// Side of a drawn finger pad (metres).
const FINGER_SIZE: f64 = 0.02;
/// Footprint drawn for a robot root link without collision shapes.
const DEFAULT_BASE: [f64; 3] = [0.2, 0.2, 0.1];

/// Why a picture could not be drawn.
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum DrawError {
    #[error("{got} robot models given for a problem with {expected} robots")]
    Robots { expected: usize, got: usize },
    #[error("assignment {index} has {got} values, the problem has {expected}")]
    Assignment {
        index: usize,
        expected: usize,
        got: usize,
    },
    #[error("variable '{var}' has {got} joints, robot '{robot}' has {expected}")]
    Joints {
        var: String,
        robot: String,
        expected: usize,
        got: usize,
    },
    #[error("the scene has no base for the fixed robot '{robot}'")]
    MissingBase { robot: String },
    #[error("cannot write picture {}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: crate::files::PngError,
    },
}

/// The world rectangle a picture shows and its pixel scale. Depends on the scene only, so
/// pictures of one scene line up.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// World x of the left edge and y of the top edge.
    pub x_min: f64,
    pub y_max: f64,
    /// Pixels per metre.
    pub scale: f64,
    pub width: u32,
    pub height: u32,
}

impl View {
    /// Table, base areas (with room for the base body) and fixed robot bases, plus a margin.
    pub fn of(scene: &Scene) -> View {
        let [tx, ty] = scene.table.size;
        let (mut lo, mut hi) = ([-tx / 2.0, -ty / 2.0], [tx / 2.0, ty / 2.0]);
        let mut grow = |c: [f64; 2], half: [f64; 2]| {
            for k in 0..2 {
                lo[k] = f64::min(lo[k], c[k] - half[k]);
                hi[k] = f64::max(hi[k], c[k] + half[k]);
            }
        };
        for a in &scene.base_areas {
            grow(
                a.center,
                [a.size[0] / 2.0 + BASE_ROOM, a.size[1] / 2.0 + BASE_ROOM],
            );
        }
        for b in &scene.robot_bases {
            grow([b.pose[0], b.pose[1]], [0.15, 0.15]);
        }
        let scale = TABLE_PX / tx.max(1e-3);
        let w = hi[0] - lo[0] + 2.0 * MARGIN;
        let h = hi[1] - lo[1] + 2.0 * MARGIN;
        View {
            x_min: lo[0] - MARGIN,
            y_max: hi[1] + MARGIN,
            scale,
            width: (w * scale).ceil().clamp(1.0, 8192.0) as u32,
            height: (h * scale).ceil().clamp(1.0, 8192.0) as u32,
        }
    }

    /// Continuous pixel coordinates (column, row) of world (x, y); pixel (c, r) spans
    /// [c, c+1) × [r, r+1).
    pub fn to_pixel(&self, x: f64, y: f64) -> [f64; 2] {
        [(x - self.x_min) * self.scale, (self.y_max - y) * self.scale]
    }

    /// The pixel containing world (x, y), if it is inside the picture.
    pub fn pixel(&self, x: f64, y: f64) -> Option<(u32, u32)> {
        let [c, r] = self.to_pixel(x, y);
        let inside =
            (0.0..self.width as f64).contains(&c) && (0.0..self.height as f64).contains(&r);
        inside.then_some((c as u32, r as u32))
    }
}

/// Draws the scene and the assignments (each of length `problem.dim()`) seen from above and
/// writes a PNG to `path` through a temporary file renamed into place. `robots` are the
/// problem's robot models, indexed like `problem.robots`. Non-finite values are skipped.
pub fn draw_topdown(
    scene: &Scene,
    problem: &Problem,
    robots: &[Robot],
    assignments: &[Vec<f64>],
    path: &Path,
) -> Result<(), DrawError> {
    let picture = render_topdown(scene, problem, robots, assignments)?;
    save_png_atomically(&picture, path).map_err(|source| DrawError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// The picture of [`draw_topdown`] as an RGB image (its geometry is [`View::of`]`(scene)`).
pub fn render_topdown(
    scene: &Scene,
    problem: &Problem,
    robots: &[Robot],
    assignments: &[Vec<f64>],
) -> Result<RgbImage, DrawError> {
    if robots.len() != problem.robots.len() {
        return Err(DrawError::Robots {
            expected: problem.robots.len(),
            got: robots.len(),
        });
    }
    for (index, x) in assignments.iter().enumerate() {
        if x.len() != problem.dim() {
            return Err(DrawError::Assignment {
                index,
                expected: problem.dim(),
                got: x.len(),
            });
        }
    }
    let roles = Roles::of(problem, scene, robots)?;
    let mut canvas = Canvas::new(View::of(scene));
    canvas.scene(scene, problem, robots);
    let mut links = Vec::new();
    for (i, x) in assignments.iter().enumerate() {
        let colour = SAMPLE_COLOURS[i % SAMPLE_COLOURS.len()];
        canvas.assignment(&roles, problem, robots, x, colour, &mut links);
    }
    Ok(canvas.image)
}

/// Writes an image as PNG through `path.tmp`, renamed into place.
pub(crate) fn save_png_atomically(
    picture: &RgbImage,
    path: &Path,
) -> Result<(), crate::files::PngError> {
    crate::files::write_png(picture, path)
}

/// What each variable of the problem means for the picture.
struct Roles {
    /// (SE3 variable, size of the object it places).
    objects: Vec<(VarId, [f64; 3])>,
    /// Configurations: (joints variable, robot, TCP link index, base).
    configs: Vec<(VarId, RobotId, usize, Base)>,
    /// SE2 variables and the robot they place, if known.
    bases: Vec<(VarId, Option<RobotId>)>,
}

#[derive(Clone, Copy)]
enum Base {
    Fixed(Isometry3<f64>),
    Se2(VarId),
    /// A mobile robot whose base variable no constraint names: drawn at the origin.
    Unknown,
}

impl Roles {
    fn of(problem: &Problem, scene: &Scene, robots: &[Robot]) -> Result<Roles, DrawError> {
        let mut objects = Vec::new();
        // (q, robot, link name, base variable) from robot frames and robot bodies
        let mut frames: Vec<(VarId, RobotId, Option<String>, Option<VarId>)> = Vec::new();
        let mut add_object = |v: VarId, o: usize| {
            if !objects.contains(&(v, o)) {
                objects.push((v, o));
            }
        };
        for c in &problem.constraints {
            match &c.kind {
                ConstraintKind::Place { pose, object, .. }
                | ConstraintKind::Above { pose, object, .. } => add_object(*pose, *object),
                ConstraintKind::Assembly {
                    pose_a,
                    object_a,
                    pose_b,
                    object_b,
                } => {
                    add_object(*pose_a, *object_a);
                    add_object(*pose_b, *object_b);
                }
                ConstraintKind::CollisionFree { bodies, .. } => {
                    for b in bodies {
                        match b {
                            Body::Object {
                                object,
                                pose: PoseExpr::Var { var },
                            } => add_object(*var, *object),
                            Body::Robot { robot, q, base } => {
                                frames.push((*q, *robot, None, *base))
                            }
                            _ => {}
                        }
                    }
                }
                ConstraintKind::Pose { lhs, rhs } => {
                    collect_frames(lhs, &mut frames);
                    collect_frames(rhs, &mut frames);
                }
                _ => {}
            }
        }
        let objects = objects
            .into_iter()
            .filter(|&(v, _)| problem.variables[v].ty == VarType::Se3)
            .filter_map(|(v, o)| {
                let e = problem
                    .entities
                    .get(o)
                    .filter(|e| e.kind == EntityKind::Object)?;
                Some((v, scene.object(&e.name)?.size))
            })
            .collect();

        let mut configs = Vec::new();
        let mut bases: Vec<(VarId, Option<RobotId>)> = Vec::new();
        for (v, var) in problem.variables.iter().enumerate() {
            match var.ty {
                VarType::Joints { robot } => {
                    let model = &robots[robot];
                    let decl = &problem.robots[robot];
                    if var.dim != model.dof() {
                        return Err(DrawError::Joints {
                            var: var.name.clone(),
                            robot: decl.name.clone(),
                            expected: model.dof(),
                            got: var.dim,
                        });
                    }
                    let mine = frames.iter().filter(|f| f.0 == v && f.1 == robot);
                    let link = mine
                        .clone()
                        .find_map(|f| f.2.as_deref())
                        .and_then(|l| model.link_index(l))
                        .or_else(|| {
                            let alias = decl.frames.iter().find(|(a, _)| a == "gripper");
                            alias
                                .or(decl.frames.first())
                                .and_then(|(_, l)| model.link_index(l))
                        })
                        .unwrap_or(model.links.len().saturating_sub(1));
                    let base = if decl.mobile {
                        mine.clone()
                            .find_map(|f| f.3)
                            .map_or(Base::Unknown, Base::Se2)
                    } else {
                        let b =
                            scene
                                .robot_base(&decl.name)
                                .ok_or_else(|| DrawError::MissingBase {
                                    robot: decl.name.clone(),
                                })?;
                        Base::Fixed(b.isometry())
                    };
                    configs.push((v, robot, link, base));
                }
                VarType::Se2 => {
                    let robot = frames.iter().find(|f| f.3 == Some(v)).map(|f| f.1);
                    bases.push((v, robot));
                }
                _ => {}
            }
        }
        Ok(Roles {
            objects,
            configs,
            bases,
        })
    }
}

fn collect_frames(e: &PoseExpr, out: &mut Vec<(VarId, RobotId, Option<String>, Option<VarId>)>) {
    match e {
        PoseExpr::Frame {
            robot,
            link,
            q,
            base,
        } => out.push((*q, *robot, Some(link.clone()), *base)),
        PoseExpr::Compose { a, b } => {
            collect_frames(a, out);
            collect_frames(b, out);
        }
        PoseExpr::Inverse { a } => collect_frames(a, out),
        PoseExpr::Var { .. } | PoseExpr::Start { .. } | PoseExpr::Literal { .. } => {}
    }
}

/// An SE3 value (x y z qw qx qy qz) as a pose; `None` when not finite or degenerate.
fn se3(v: &[f64]) -> Option<Isometry3<f64>> {
    let q = Quaternion::new(v[3], v[4], v[5], v[6]);
    let ok = v.iter().all(|c| c.is_finite()) && q.norm() > 1e-9;
    ok.then(|| {
        Isometry3::from_parts(
            Translation3::new(v[0], v[1], v[2]),
            UnitQuaternion::from_quaternion(q),
        )
    })
}

/// The top-down silhouette of a box: convex hull of its 8 corners projected on xy.
fn box_silhouette(size: [f64; 3], pose: &Isometry3<f64>) -> Vec<[f64; 2]> {
    let h = Vector3::new(size[0], size[1], size[2]) / 2.0;
    let mut corners = Vec::with_capacity(8);
    for k in 0..8 {
        let s = |bit: usize| if k & (1 << bit) == 0 { -1.0 } else { 1.0 };
        let p = pose * Point3::new(s(0) * h.x, s(1) * h.y, s(2) * h.z);
        corners.push([p.x, p.y]);
    }
    convex_hull(corners)
}

fn rect_corners(r: &Rect) -> Vec<[f64; 2]> {
    let ([cx, cy], [hx, hy]) = (r.center, [r.size[0] / 2.0, r.size[1] / 2.0]);
    vec![
        [cx - hx, cy - hy],
        [cx + hx, cy - hy],
        [cx + hx, cy + hy],
        [cx - hx, cy + hy],
    ]
}

/// The shade used for outlines and the TCP dot of a fill colour.
pub fn darker(c: Rgb<u8>, f: f64) -> Rgb<u8> {
    Rgb(c.0.map(|v| (v as f64 * f) as u8))
}

/// An RGB picture with anti-aliased, alpha-blended convex shapes in world coordinates.
struct Canvas {
    view: View,
    image: RgbImage,
}

impl Canvas {
    fn new(view: View) -> Canvas {
        Canvas {
            view,
            image: RgbImage::from_pixel(view.width, view.height, BACKGROUND),
        }
    }

    fn blend(&mut self, col: u32, row: u32, colour: Rgb<u8>, alpha: f64) {
        let p = self.image.get_pixel_mut(col, row);
        for k in 0..3 {
            let v = p.0[k] as f64 * (1.0 - alpha) + colour.0[k] as f64 * alpha;
            p.0[k] = v.round().clamp(0.0, 255.0) as u8;
        }
    }

    /// Fills a convex polygon (world coordinates, either orientation). Pixels well inside
    /// get full coverage, pixels near an edge are supersampled 4 × 4.
    fn fill(&mut self, poly: &[[f64; 2]], colour: Rgb<u8>, alpha: f64) {
        if poly.len() < 3 || poly.iter().flatten().any(|c| !c.is_finite()) {
            return;
        }
        let px: Vec<[f64; 2]> = poly
            .iter()
            .map(|p| self.view.to_pixel(p[0], p[1]))
            .collect();
        // edges as unit-normal half planes a·p + b >= 0 (inside)
        let area: f64 = (0..px.len())
            .map(|i| {
                let (p, q) = (px[i], px[(i + 1) % px.len()]);
                p[0] * q[1] - q[0] * p[1]
            })
            .sum();
        let sign = if area >= 0.0 { 1.0 } else { -1.0 };
        let mut edges = Vec::with_capacity(px.len());
        for i in 0..px.len() {
            let (p, q) = (px[i], px[(i + 1) % px.len()]);
            let n = [-(q[1] - p[1]) * sign, (q[0] - p[0]) * sign];
            let len = (n[0] * n[0] + n[1] * n[1]).sqrt();
            if len > 1e-12 {
                let n = [n[0] / len, n[1] / len];
                edges.push((n, -(n[0] * p[0] + n[1] * p[1])));
            }
        }
        let (mut lo, mut hi) = ([f64::MAX; 2], [f64::MIN; 2]);
        for p in &px {
            for k in 0..2 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let c0 = lo[0].floor().max(0.0) as u32;
        let r0 = lo[1].floor().max(0.0) as u32;
        let c1 = (hi[0].ceil().min(self.view.width as f64)) as u32;
        let r1 = (hi[1].ceil().min(self.view.height as f64)) as u32;
        let inside = |x: f64, y: f64| edges.iter().all(|(n, b)| n[0] * x + n[1] * y + b >= 0.0);
        for row in r0..r1 {
            // columns whose centres are within 0.75 px of every edge's inner side
            let y = row as f64 + 0.5;
            let (mut x_lo, mut x_hi) = (c0 as f64, c1 as f64);
            for (n, b) in &edges {
                let rhs = -0.75 - b - n[1] * y;
                if n[0] > 1e-12 {
                    x_lo = x_lo.max(rhs / n[0] - 0.5);
                } else if n[0] < -1e-12 {
                    x_hi = x_hi.min(rhs / n[0] + 0.5);
                } else if rhs > 0.0 {
                    x_hi = x_lo;
                }
            }
            let (col_lo, col_hi) = (
                x_lo.floor().max(c0 as f64) as u32,
                x_hi.ceil().min(c1 as f64) as u32,
            );
            for col in col_lo..col_hi {
                let x = col as f64 + 0.5;
                let d = edges
                    .iter()
                    .map(|(n, b)| n[0] * x + n[1] * y + b)
                    .fold(f64::MAX, f64::min);
                let coverage = if d >= 0.75 {
                    1.0
                } else if d <= -0.75 {
                    0.0
                } else {
                    let mut n = 0;
                    for i in 0..4 {
                        for j in 0..4 {
                            let sx = col as f64 + (i as f64 + 0.5) / 4.0;
                            let sy = row as f64 + (j as f64 + 0.5) / 4.0;
                            n += inside(sx, sy) as u32;
                        }
                    }
                    n as f64 / 16.0
                };
                if coverage > 0.0 {
                    self.blend(col, row, colour, alpha * coverage);
                }
            }
        }
    }

    /// A straight stroke `width_px` pixels wide between world points.
    fn line(&mut self, a: [f64; 2], b: [f64; 2], width_px: f64, colour: Rgb<u8>, alpha: f64) {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = (dx * dx + dy * dy).sqrt();
        let h = width_px / 2.0 / self.view.scale;
        let (nx, ny) = if len > 1e-12 {
            (-dy / len * h, dx / len * h)
        } else {
            (0.0, h)
        };
        // extend a little along the line so that joined strokes meet
        let (ex, ey) = if len > 1e-12 {
            (dx / len * h, dy / len * h)
        } else {
            (h, 0.0)
        };
        let quad = [
            [a[0] - ex + nx, a[1] - ey + ny],
            [b[0] + ex + nx, b[1] + ey + ny],
            [b[0] + ex - nx, b[1] + ey - ny],
            [a[0] - ex - nx, a[1] - ey - ny],
        ];
        self.fill(&quad, colour, alpha);
    }

    /// The outline of a closed polygon.
    fn outline(&mut self, poly: &[[f64; 2]], width_px: f64, colour: Rgb<u8>, alpha: f64) {
        for i in 0..poly.len() {
            self.line(poly[i], poly[(i + 1) % poly.len()], width_px, colour, alpha);
        }
    }

    /// A filled disc of radius `r` metres (a 24-gon).
    fn disc(&mut self, c: [f64; 2], r: f64, colour: Rgb<u8>, alpha: f64) {
        let poly: Vec<[f64; 2]> = (0..24)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 24.0;
                [c[0] + r * a.cos(), c[1] + r * a.sin()]
            })
            .collect();
        self.fill(&poly, colour, alpha);
    }

    fn shape(&mut self, poly: &[[f64; 2]], fill: Rgb<u8>, line: Rgb<u8>, alpha: [f64; 2]) {
        self.fill(poly, fill, alpha[0]);
        self.outline(poly, 1.5, line, alpha[1]);
    }

    fn scene(&mut self, scene: &Scene, problem: &Problem, robots: &[Robot]) {
        let [tx, ty] = scene.table.size;
        let table = rect_corners(&Rect {
            name: String::new(),
            center: [0.0, 0.0],
            size: [tx, ty],
        });
        self.shape(&table, TABLE, darker(TABLE, 0.7), [1.0, 1.0]);
        for a in &scene.base_areas {
            self.shape(
                &rect_corners(a),
                BASE_AREA,
                darker(BASE_AREA, 0.6),
                [1.0, 1.0],
            );
        }
        for r in &scene.regions {
            self.shape(&rect_corners(r), GOAL, darker(GOAL, 0.65), [0.8, 1.0]);
        }
        for (_, boxes) in &scene.obstacles {
            for o in boxes {
                let pose = Isometry3::from_parts(
                    Translation3::new(o.center[0], o.center[1], o.center[2]),
                    UnitQuaternion::from_euler_angles(0.0, 0.0, o.yaw),
                );
                let s = box_silhouette(o.size, &pose);
                self.shape(&s, OBSTACLE, darker(OBSTACLE, 0.6), [1.0, 1.0]);
            }
        }
        for o in &scene.objects {
            let s = box_silhouette(o.size, &o.start);
            self.shape(&s, START_OBJECT, darker(START_OBJECT, 0.6), [1.0, 1.0]);
        }
        for b in &scene.robot_bases {
            let model = problem
                .robots
                .iter()
                .position(|r| r.name == b.name)
                .and_then(|i| robots.get(i));
            self.robot_base(model, &b.isometry(), ROBOT_BASE, [0.85, 1.0]);
        }
        self.scale_bar();
    }

    /// A robot's root link seen from above (its collision shapes), with a tick along its
    /// x axis showing the heading.
    fn robot_base(
        &mut self,
        robot: Option<&Robot>,
        pose: &Isometry3<f64>,
        c: Rgb<u8>,
        a: [f64; 2],
    ) {
        let shapes = robot
            .and_then(|r| r.collision_shapes().first())
            .filter(|s| !s.is_empty());
        match shapes {
            Some(shapes) => {
                for s in shapes {
                    let size = match s.geometry {
                        ShapeGeometry::Box { size } => size,
                        ShapeGeometry::Cylinder { radius, length } => {
                            [2.0 * radius, 2.0 * radius, length]
                        }
                        ShapeGeometry::Capsule { radius, length } => {
                            [2.0 * radius, 2.0 * radius, length + 2.0 * radius]
                        }
                        ShapeGeometry::Sphere { radius } => [2.0 * radius; 3],
                    };
                    let sil = box_silhouette(size, &(pose * s.origin));
                    self.shape(&sil, c, darker(c, 0.6), a);
                }
            }
            None => {
                let sil = box_silhouette(DEFAULT_BASE, pose);
                self.shape(&sil, c, darker(c, 0.6), a);
            }
        }
        let o = pose.translation.vector;
        let x = pose * Point3::new(0.12, 0.0, 0.0);
        self.line([o.x, o.y], [x.x, x.y], 3.0, Rgb([255, 255, 255]), 0.9);
        self.disc([o.x, o.y], 0.012, Rgb([255, 255, 255]), 0.9);
    }

    /// A 10 cm bar with end ticks in the lower left margin.
    fn scale_bar(&mut self) {
        let v = self.view;
        let y = v.y_max - (v.height as f64 - 10.0) / v.scale;
        let x = v.x_min + 10.0 / v.scale;
        let k = Rgb([40, 40, 40]);
        self.line([x, y], [x + 0.1, y], 2.0, k, 1.0);
        for end in [x, x + 0.1] {
            self.line(
                [end, y - 4.0 / v.scale],
                [end, y + 4.0 / v.scale],
                2.0,
                k,
                1.0,
            );
        }
    }

    fn assignment(
        &mut self,
        roles: &Roles,
        problem: &Problem,
        robots: &[Robot],
        x: &[f64],
        colour: Rgb<u8>,
        links: &mut Vec<Isometry3<f64>>,
    ) {
        let value = |v: VarId| {
            let var = &problem.variables[v];
            &x[var.offset..var.offset + var.dim]
        };
        let se2 = |v: VarId| {
            let b = value(v);
            b.iter()
                .all(|c| c.is_finite())
                .then(|| se2_to_isometry(b[0], b[1], b[2]))
        };
        for &(v, robot) in &roles.bases {
            if let Some(pose) = se2(v) {
                let model = robot.and_then(|r| robots.get(r));
                self.robot_base(model, &pose, colour, [SAMPLE_BASE_FILL, SAMPLE_LINE]);
            }
        }
        for &(v, size) in &roles.objects {
            let Some(pose) = se3(value(v)) else {
                continue;
            };
            let s = box_silhouette(size, &pose);
            self.shape(&s, colour, darker(colour, 0.7), [SAMPLE_FILL, SAMPLE_LINE]);
        }
        for &(v, robot, link, base) in &roles.configs {
            let q = value(v);
            let base = match base {
                Base::Fixed(b) => Some(b),
                Base::Se2(b) => se2(b),
                Base::Unknown => Some(Isometry3::identity()),
            };
            let Some(base) = base.filter(|_| q.iter().all(|c| c.is_finite())) else {
                continue;
            };
            robots[robot].forward_kinematics(q, links);
            // the arm: a thin line through the origins of the links up to the TCP
            let (mut chain, mut at) = (vec![link], link);
            while let Some(p) = robots[robot].links[at].parent {
                chain.push(p);
                at = p;
            }
            let pts: Vec<[f64; 2]> = chain
                .iter()
                .rev()
                .map(|&i| {
                    let t = (base * links[i]).translation.vector;
                    [t.x, t.y]
                })
                .collect();
            for w in pts.windows(2) {
                self.line(w[0], w[1], 2.0, colour, 0.45);
            }
            let hand = robots[robot].gripper(link);
            self.gripper(&(base * links[link]), &hand, colour);
        }
    }

    /// The two-finger symbol at a TCP pose: finger pads on the hand's finger axis at its
    /// opening (the URDF's; a Panda-sized hand along y when it has no two fingers), the bar
    /// joining them, and a dot at the TCP.
    fn gripper(&mut self, tcp: &Isometry3<f64>, hand: &Gripper, colour: Rgb<u8>) {
        let fingers = hand.fingers.unwrap_or_else(Vector3::y);
        let half_gap = hand.opening.map_or(FINGER_HALF_GAP, |o| o / 2.0);
        // the hand's frame: side, fingers, approach
        let axes = Matrix3::from_columns(&[fingers.cross(&hand.approach), fingers, hand.approach]);
        let turn = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(axes));
        let pad = [FINGER_SIZE, FINGER_SIZE / 2.0, FINGER_SIZE * 1.5];
        let mut ends = Vec::new();
        for side in [-1.0, 1.0] {
            let centre = Translation3::from(fingers * side * (half_gap + pad[1] / 2.0));
            let pose = tcp * Isometry3::from_parts(centre, turn);
            let s = box_silhouette(pad, &pose);
            self.shape(&s, colour, darker(colour, 0.6), [SAMPLE_LINE, 1.0]);
            let e = tcp * Point3::from(fingers * side * half_gap);
            ends.push([e.x, e.y]);
        }
        self.line(ends[0], ends[1], 2.5, colour, SAMPLE_LINE);
        let t = tcp.translation.vector;
        self.disc([t.x, t.y], 0.006, darker(colour, 0.6), 1.0);
    }
}

/// Font family the figures' font is registered under: plotters' default text style family.
pub const FAMILY: &str = "sans-serif";
const FONT_PATHS: [&str; 6] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/TTF/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/truetype/liberation/LiberationSans-Regular.ttf",
    "/Library/Fonts/Arial.ttf",
    "C:\\Windows\\Fonts\\arial.ttf",
];

/// Registers the figures' font once, from `$DGCS_FONT` or the first common system font
/// found (none ships with the crate); whether text can be drawn.
pub fn font_available() -> bool {
    static FOUND: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *FOUND.get_or_init(|| {
        let candidates: Vec<PathBuf> = match std::env::var_os("DGCS_FONT") {
            Some(p) => vec![PathBuf::from(p)],
            None => FONT_PATHS.iter().map(PathBuf::from).collect(),
        };
        for p in candidates {
            if let Ok(bytes) = std::fs::read(&p) {
                // registered fonts live for the whole run, as plotters requires
                let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
                if plotters::style::register_font(FAMILY, plotters::style::FontStyle::Normal, bytes)
                    .is_ok()
                {
                    return true;
                }
            }
        }
        false
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn area(poly: &[[f64; 2]]) -> f64 {
        let n = poly.len();
        (0..n)
            .map(|i| poly[i][0] * poly[(i + 1) % n][1] - poly[(i + 1) % n][0] * poly[i][1])
            .sum::<f64>()
            / 2.0
    }

    #[test]
    fn hull_drops_interior_points_and_turns_counter_clockwise() {
        let pts = vec![
            [0.0, 0.0],
            [1.0, 0.0],
            [0.5, 0.5],
            [1.0, 1.0],
            [0.0, 1.0],
            [0.2, 0.7],
        ];
        let hull = convex_hull(pts);
        assert_eq!(hull.len(), 4);
        assert!((area(&hull) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn a_box_tipped_on_its_side_shows_its_tall_face() {
        let upright = box_silhouette([0.1, 0.04, 0.3], &Isometry3::identity());
        assert!((area(&upright) - 0.1 * 0.04).abs() < 1e-12);
        let tipped = Isometry3::from_parts(
            Translation3::new(0.2, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::FRAC_PI_2),
        );
        let s = box_silhouette([0.1, 0.04, 0.3], &tipped);
        assert!((area(&s) - 0.1 * 0.3).abs() < 1e-9, "{}", area(&s));
        assert!(s.iter().all(|p| (p[0] - 0.2).abs() <= 0.05 + 1e-9));
    }

    #[test]
    fn filled_polygons_cover_their_area_with_soft_edges() {
        let view = View {
            x_min: 0.0,
            y_max: 1.0,
            scale: 100.0,
            width: 100,
            height: 100,
        };
        let mut canvas = Canvas::new(view);
        // a 0.305 m square: 30.5 × 30.5 pixels of full black
        let sq = [[0.1, 0.1], [0.405, 0.1], [0.405, 0.405], [0.1, 0.405]];
        canvas.fill(&sq, Rgb([0, 0, 0]), 1.0);
        let ink: f64 = canvas
            .image
            .pixels()
            .map(|p| 1.0 - p.0[0] as f64 / BACKGROUND.0[0] as f64)
            .sum();
        assert!((ink - 30.5 * 30.5).abs() < 1.0, "{ink}");
        // the half-covered column at the right edge is half dark
        let (c, r) = view.pixel(0.4, 0.25).unwrap();
        let edge = canvas.image.get_pixel(c, r).0[0] as f64;
        assert!((edge - BACKGROUND.0[0] as f64 / 2.0).abs() < 12.0, "{edge}");
    }
}
