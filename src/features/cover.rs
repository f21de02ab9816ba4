//! Sphere covers of URDF collision primitives (`dgcs spheres`): the spheres contain each
//! primitive, and the excess (how far their union reaches beyond the primitive's surface) is
//! measured numerically against the exact primitive.
//!
//! Boxes: a grid of cells, each in its circumscribed sphere, or along one axis two thin end
//! slabs of small cells around a middle block of long cells. Cylinders: slices along the axis,
//! each a centre disk and rings of annular sectors in their smallest enclosing spheres, thin
//! slices at the ends where the caps need them. Capsules: the cylinder part plus a sphere at
//! each end. Spheres: themselves. The grid with the fewest spheres whose excess is at most
//! the bound is chosen; when none fits under the count cap, the one with the least excess.

use nalgebra::{Isometry3, Point3, Vector3};

use crate::geometry::robot::{CollisionShape, Robot, ShapeGeometry};

/// Default bound on the excess, metres.
pub const DEFAULT_MAX_EXCESS: f64 = 0.015;
/// Default cap on the spheres of one primitive.
pub const DEFAULT_MAX_SPHERES: usize = 64;
/// Written centres are rounded to this (metres); radii are rounded up to keep containment.
const GRID: f64 = 1e-4;

/// The spheres `[x, y, z, r]` (link frame) of one primitive and their measured excess.
#[derive(Debug, Clone, PartialEq)]
pub struct ShapeCover {
    pub spheres: Vec<[f64; 4]>,
    pub excess: f64,
}

/// One link's cover: all its primitives' spheres and the largest excess among them.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkCover {
    pub link: String,
    pub shapes: usize,
    pub spheres: Vec<[f64; 4]>,
    pub excess: f64,
}

/// Distance from a point (shape frame) to the primitive; 0 inside.
pub fn distance_to_shape(g: &ShapeGeometry, p: &Vector3<f64>) -> f64 {
    match *g {
        ShapeGeometry::Box { size } => {
            let q = Vector3::new(
                (p.x.abs() - size[0] / 2.0).max(0.0),
                (p.y.abs() - size[1] / 2.0).max(0.0),
                (p.z.abs() - size[2] / 2.0).max(0.0),
            );
            q.norm()
        }
        ShapeGeometry::Cylinder { radius, length } => {
            let dr = ((p.x * p.x + p.y * p.y).sqrt() - radius).max(0.0);
            let dz = (p.z.abs() - length / 2.0).max(0.0);
            (dr * dr + dz * dz).sqrt()
        }
        ShapeGeometry::Capsule { radius, length } => {
            let z = p.z.clamp(-length / 2.0, length / 2.0);
            ((p - Vector3::new(0.0, 0.0, z)).norm() - radius).max(0.0)
        }
        ShapeGeometry::Sphere { radius } => (p.norm() - radius).max(0.0),
    }
}

/// `n` nearly uniform unit directions (Fibonacci sphere).
fn directions(n: usize) -> Vec<Vector3<f64>> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / n as f64;
            let s = (1.0 - z * z).max(0.0).sqrt();
            let t = golden * i as f64;
            Vector3::new(s * t.cos(), s * t.sin(), z)
        })
        .collect()
}

/// The largest distance from the boundary of ball (c, r) to the primitive: sampled
/// directions, the best few refined by a local search.
fn ball_excess(g: &ShapeGeometry, c: &Vector3<f64>, r: f64, dirs: &[Vector3<f64>]) -> f64 {
    let f = |u: &Vector3<f64>| distance_to_shape(g, &(c + u * r));
    let mut scored: Vec<(f64, Vector3<f64>)> = dirs.iter().map(|u| (f(u), *u)).collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut best = scored.first().map_or(0.0, |s| s.0);
    for &(mut value, mut u) in scored.iter().take(4) {
        let mut step = 0.1;
        while step > 1e-5 {
            let a = u
                .cross(&Vector3::x())
                .try_normalize(1e-9)
                .unwrap_or(Vector3::y());
            let b = u.cross(&a);
            let mut improved = false;
            for t in [a, -a, b, -b] {
                let v = (u + t * step).normalize();
                let fv = f(&v);
                if fv > value {
                    (value, u, improved) = (fv, v, true);
                }
            }
            if !improved {
                step /= 2.0;
            }
        }
        best = f64::max(best, value);
    }
    best
}

/// A candidate cover: groups of balls; a group's first ball reaches as far as any of it.
type Candidate = Vec<Vec<[f64; 4]>>;

/// The circumscribed spheres of the cells of block `lo..hi` (per axis) split into `n` equal
/// cells; the first sphere is the one at the block's `lo` corner.
fn block_balls(lo: [f64; 3], hi: [f64; 3], n: [usize; 3]) -> Vec<[f64; 4]> {
    let h: Vec<f64> = (0..3)
        .map(|k| (hi[k] - lo[k]) / (2 * n[k]) as f64)
        .collect();
    let r = (h[0] * h[0] + h[1] * h[1] + h[2] * h[2]).sqrt();
    let centre = |k: usize, i: usize| lo[k] + h[k] * (2 * i + 1) as f64;
    let mut out = Vec::with_capacity(n[0] * n[1] * n[2]);
    for i in 0..n[0] {
        for j in 0..n[1] {
            for l in 0..n[2] {
                out.push([centre(0, i), centre(1, j), centre(2, l), r]);
            }
        }
    }
    out
}

/// One block of a box cover: corners `lo`, `hi` (box frame) and its grid of equal cells.
type Block = ([f64; 3], [f64; 3], [usize; 3]);

/// A box cover: along `axis`, two end slabs `end` thick (0: none) split `end_grid` in the
/// other two axes, and between them the middle block split into `cells`.
///
/// Why slabs: a uniform grid needs nearly cubic cells (a thin cell's sphere pokes out of the
/// end faces), so a long box such as the Panda's hand gets many small spheres whose union is
/// creased along its faces, and the hard min of a collision row then jumps between sphere
/// pairs while another body slides along it (docs/geometry.md, "What the generated files
/// change"). Small spheres only in the end slabs let the middle be a row of large, heavily
/// overlapping spheres: a smooth surface, nearly a capsule.
#[derive(Debug, Clone, Copy, PartialEq)]
struct BoxPlan {
    axis: usize,
    end: f64,
    end_grid: [usize; 2],
    cells: [usize; 3],
}

impl BoxPlan {
    /// The middle block, then the end slabs (if any), for half sizes `a`.
    fn blocks(&self, a: [f64; 3]) -> Vec<Block> {
        let k = self.axis;
        let (lo, hi) = ([-a[0], -a[1], -a[2]], a);
        let (mut mid_lo, mut mid_hi) = (lo, hi);
        mid_lo[k] += self.end;
        mid_hi[k] -= self.end;
        let mut out = vec![(mid_lo, mid_hi, self.cells)];
        if self.end > 0.0 {
            let mut grid = [1; 3];
            grid[(k + 1) % 3] = self.end_grid[0];
            grid[(k + 2) % 3] = self.end_grid[1];
            let (mut near_hi, mut far_lo) = (hi, lo);
            near_hi[k] = lo[k] + self.end;
            far_lo[k] = hi[k] - self.end;
            out.push((lo, near_hi, grid));
            out.push((far_lo, hi, grid));
        }
        out
    }

    fn count(&self) -> usize {
        let ends = if self.end > 0.0 {
            2 * self.end_grid[0] * self.end_grid[1]
        } else {
            0
        };
        self.cells.iter().product::<usize>() + ends
    }

    fn balls(&self, a: [f64; 3]) -> Vec<[f64; 4]> {
        self.blocks(a)
            .into_iter()
            .flat_map(|(lo, hi, n)| block_balls(lo, hi, n))
            .collect()
    }
}

/// The entries no other beats in both count and excess (a larger grid of the same block
/// that reaches farther is never chosen), so that slab combinations stay few.
fn pareto<T: Copy>(mut items: Vec<(usize, f64, T)>) -> Vec<(usize, f64, T)> {
    items.sort_by(|x, y| x.0.cmp(&y.0).then(x.1.total_cmp(&y.1)));
    let mut best = f64::INFINITY;
    items.retain(|item| {
        let keep = item.1 < best;
        best = best.min(item.1);
        keep
    });
    items
}

/// Grids of at most `cap` cells.
fn grids(cap: usize) -> Vec<[usize; 3]> {
    let mut out = Vec::new();
    for nx in 1..=cap {
        for ny in 1..=cap / nx {
            for nz in 1..=cap / (nx * ny) {
                out.push([nx, ny, nz]);
            }
        }
    }
    out
}

/// The box covers tried, with their sphere counts and excess: uniform grids, and along
/// each axis end slabs of several thicknesses around a middle block. A block is scored by
/// its corner sphere (its cells are alike, and the one in the box's corner reaches
/// farthest); a slab cover's excess is the larger of its two blocks', each scored once.
fn box_candidates(g: &ShapeGeometry, a: [f64; 3], cap: usize) -> Vec<(usize, f64, BoxPlan)> {
    let dirs = directions(160);
    let corner_excess = |(lo, hi, n): Block| {
        let h = Vector3::new(
            (hi[0] - lo[0]) / (2 * n[0]) as f64,
            (hi[1] - lo[1]) / (2 * n[1]) as f64,
            (hi[2] - lo[2]) / (2 * n[2]) as f64,
        );
        ball_excess(g, &(Vector3::from(lo) + h), h.norm(), &dirs)
    };
    let uniform = grids(cap);
    let mut out: Vec<(usize, f64, BoxPlan)> = uniform
        .iter()
        .map(|&cells| {
            let plan = BoxPlan {
                axis: 0,
                end: 0.0,
                end_grid: [1, 1],
                cells,
            };
            (plan.count(), corner_excess(plan.blocks(a)[0]), plan)
        })
        .collect();
    for axis in 0..3 {
        for f in [0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45] {
            let plan = |end_grid: [usize; 2], cells: [usize; 3]| BoxPlan {
                axis,
                end: 2.0 * a[axis] * f,
                end_grid,
                cells,
            };
            let mut ends = Vec::new();
            for e1 in 1..=cap / 2 {
                for e2 in 1..=(cap / 2) / e1 {
                    let e = corner_excess(plan([e1, e2], [1; 3]).blocks(a)[1]);
                    ends.push((e1 * e2, e, [e1, e2]));
                }
            }
            let middles = uniform
                .iter()
                .map(|&cells| {
                    let e = corner_excess(plan([1, 1], cells).blocks(a)[0]);
                    (cells.iter().product(), e, cells)
                })
                .collect();
            let (ends, middles) = (pareto(ends), pareto(middles));
            for &(_, end_excess, end_grid) in &ends {
                for &(_, middle_excess, cells) in &middles {
                    let p = plan(end_grid, cells);
                    if p.count() <= cap {
                        out.push((p.count(), end_excess.max(middle_excess), p));
                    }
                }
            }
        }
    }
    out
}

/// Smallest enclosing ball of the annular sector r0..r1, |angle| <= alpha (centre on the
/// bisector at distance rc): (rc, planar radius).
fn sector_ball(r0: f64, r1: f64, alpha: f64) -> (f64, f64) {
    let worst = |rc: f64| {
        [r0, r1]
            .iter()
            .map(|&rho| rho * rho + rc * rc - 2.0 * rho * rc * alpha.cos())
            .fold(0.0, f64::max)
    };
    let (mut lo, mut hi) = (0.0, r1);
    for _ in 0..80 {
        let (m1, m2) = (lo + (hi - lo) / 3.0, hi - (hi - lo) / 3.0);
        if worst(m1) < worst(m2) {
            hi = m2;
        } else {
            lo = m1;
        }
    }
    let rc = (lo + hi) / 2.0;
    (rc, worst(rc).sqrt())
}

/// How a cylinder slab is split: `n` rings with boundaries at `radius · (i/n)^(1/bias)`
/// (bias > 1: thinner outer rings), sectors of arc length `k` times their radial width.
#[derive(Clone, Copy)]
struct Rings {
    n: usize,
    k: f64,
    bias: f64,
}

/// A cylinder slab z0..z1 of radius `radius` split into rings of sectors. Groups: one per
/// ring (rotationally symmetric).
fn slab_balls(radius: f64, z0: f64, z1: f64, rings: Rings) -> Vec<Vec<[f64; 4]>> {
    let (zm, hz) = ((z0 + z1) / 2.0, (z1 - z0) / 2.0);
    let Rings { n: count, k, bias } = rings;
    let edge = |i: usize| radius * (i as f64 / count as f64).powf(1.0 / bias);
    let mut groups = Vec::with_capacity(count);
    for i in 0..count {
        let (r0, r1) = (edge(i), edge(i + 1));
        if i == 0 {
            groups.push(vec![[0.0, 0.0, zm, (r1 * r1 + hz * hz).sqrt()]]);
            continue;
        }
        let arc = std::f64::consts::TAU * (r0 + r1) / 2.0;
        let n = ((arc / ((r1 - r0) * k)).ceil() as usize).max(3);
        let alpha = std::f64::consts::PI / n as f64;
        let (rc, planar) = sector_ball(r0, r1, alpha);
        let r = (planar * planar + hz * hz).sqrt();
        groups.push(
            (0..n)
                .map(|s| {
                    let t = 2.0 * alpha * s as f64;
                    [rc * t.cos(), rc * t.sin(), zm, r]
                })
                .collect(),
        );
    }
    groups
}

/// Candidate cylinder covers (groups of symmetric balls): uniform slices, or thin end
/// slabs in rings with single axis balls between them.
fn cylinder_candidates(radius: f64, length: f64) -> Vec<Candidate> {
    let half = length / 2.0;
    let mut splits = vec![Rings {
        n: 1,
        k: 1.0,
        bias: 1.0,
    }];
    for n in 2..=4 {
        for k in [0.7, 1.0, 1.4, 2.0] {
            for bias in [1.0, 1.6] {
                splits.push(Rings { n, k, bias });
            }
        }
    }
    let axis = splits[0];
    let mut out = Vec::new();
    for nz in 1..=16 {
        for &rings in &splits {
            let dz = length / nz as f64;
            let mut c = Vec::new();
            for s in 0..nz {
                let z0 = -half + dz * s as f64;
                c.extend(slab_balls(radius, z0, z0 + dz, rings));
            }
            out.push(c);
        }
    }
    for f in [0.04, 0.07, 0.1, 0.15, 0.2, 0.25, 0.3] {
        let t = length * f;
        for &rings in &splits {
            for m in 1..=12 {
                let mut c = slab_balls(radius, -half, -half + t, rings);
                c.extend(slab_balls(radius, half - t, half, rings));
                let dz = (length - 2.0 * t) / m as f64;
                for s in 0..m {
                    let z0 = -half + t + dz * s as f64;
                    c.extend(slab_balls(radius, z0, z0 + dz, axis));
                }
                out.push(c);
            }
        }
    }
    out
}

/// Picks the fewest balls with excess <= `max_excess` under `cap`, else the least excess.
fn choose(
    g: &ShapeGeometry,
    candidates: Vec<Candidate>,
    extra: &[[f64; 4]],
    max_excess: f64,
    cap: usize,
) -> Vec<[f64; 4]> {
    let dirs = directions(160);
    let count = |c: &Candidate| c.iter().map(Vec::len).sum::<usize>() + extra.len();
    let min_count = candidates.iter().map(count).min().unwrap_or(0);
    let scored: Vec<(usize, f64, Candidate)> = candidates
        .into_iter()
        .filter(|c| count(c) <= cap.max(min_count))
        .map(|c| {
            let e = c
                .iter()
                .filter_map(|group| group.first())
                .map(|b| ball_excess(g, &Vector3::new(b[0], b[1], b[2]), b[3], &dirs))
                .fold(0.0, f64::max);
            (count(&c), e, c)
        })
        .collect();
    let fits = scored.iter().any(|s| s.1 <= max_excess);
    let best = scored
        .into_iter()
        .filter(|s| !fits || s.1 <= max_excess)
        .min_by(|a, b| {
            if fits {
                a.0.cmp(&b.0).then(a.1.total_cmp(&b.1))
            } else {
                a.1.total_cmp(&b.1).then(a.0.cmp(&b.0))
            }
        });
    let mut balls: Vec<[f64; 4]> = best.map(|b| b.2.concat()).unwrap_or_default();
    balls.extend_from_slice(extra);
    balls
}

/// Balls in the shape's own frame covering the primitive.
fn local_cover(g: &ShapeGeometry, max_excess: f64, cap: usize) -> Vec<[f64; 4]> {
    match *g {
        ShapeGeometry::Sphere { radius } => vec![[0.0, 0.0, 0.0, radius]],
        ShapeGeometry::Box { size } => {
            let a = [size[0] / 2.0, size[1] / 2.0, size[2] / 2.0];
            let scored = box_candidates(g, a, cap.max(1));
            let fits = scored.iter().any(|s| s.1 <= max_excess);
            let best = scored
                .into_iter()
                .filter(|s| !fits || s.1 <= max_excess)
                .min_by(|x, y| {
                    if fits {
                        x.0.cmp(&y.0).then(x.1.total_cmp(&y.1))
                    } else {
                        x.1.total_cmp(&y.1).then(x.0.cmp(&y.0))
                    }
                });
            best.map_or_else(
                || block_balls([-a[0], -a[1], -a[2]], a, [1, 1, 1]),
                |b| b.2.balls(a),
            )
        }
        ShapeGeometry::Cylinder { radius, length } => {
            choose(g, cylinder_candidates(radius, length), &[], max_excess, cap)
        }
        ShapeGeometry::Capsule { radius, length } => {
            let ends = [
                [0.0, 0.0, -length / 2.0, radius],
                [0.0, 0.0, length / 2.0, radius],
            ];
            if length <= 0.0 {
                return vec![[0.0, 0.0, 0.0, radius]];
            }
            let cap = cap.saturating_sub(2).max(1);
            choose(
                g,
                cylinder_candidates(radius, length),
                &ends,
                max_excess,
                cap,
            )
        }
    }
}

/// Largest excess of balls (link frame) over the shape, measured finely.
pub fn measure_excess(shape: &CollisionShape, spheres: &[[f64; 4]]) -> f64 {
    let dirs = directions(2000);
    let inv: Isometry3<f64> = shape.origin.inverse();
    spheres
        .iter()
        .map(|s| {
            let c = inv * Point3::new(s[0], s[1], s[2]);
            ball_excess(&shape.geometry, &c.coords, s[3], &dirs)
        })
        .fold(0.0, f64::max)
}

/// Covers one primitive: balls in the link frame (origin applied), rounded outward.
pub fn cover_shape(shape: &CollisionShape, max_excess: f64, max_spheres: usize) -> ShapeCover {
    let round = |v: f64| (v / GRID).round() * GRID;
    let spheres: Vec<[f64; 4]> = local_cover(&shape.geometry, max_excess, max_spheres)
        .into_iter()
        .map(|b| {
            let c = shape.origin * Point3::new(b[0], b[1], b[2]);
            let rc = Point3::new(round(c.x), round(c.y), round(c.z));
            // up to the grid (less 1e-13 m of float noise, so 0.05 stays 0.05)
            let r = ((b[3] + (rc - c).norm()) / GRID - 1e-9).ceil() * GRID;
            [rc.x, rc.y, rc.z, r]
        })
        .collect();
    let excess = measure_excess(shape, &spheres);
    ShapeCover { spheres, excess }
}

/// Covers every link that has collision primitives, in the robot's link order.
pub fn cover_robot(robot: &Robot, max_excess: f64, max_spheres: usize) -> Vec<LinkCover> {
    robot
        .links
        .iter()
        .zip(robot.collision_shapes())
        .filter(|(_, shapes)| !shapes.is_empty())
        .map(|(link, shapes)| {
            let covers: Vec<ShapeCover> = shapes
                .iter()
                .map(|s| cover_shape(s, max_excess, max_spheres))
                .collect();
            LinkCover {
                link: link.name.clone(),
                shapes: shapes.len(),
                excess: covers.iter().map(|c| c.excess).fold(0.0, f64::max),
                spheres: covers.into_iter().flat_map(|c| c.spheres).collect(),
            }
        })
        .collect()
}

/// The sphere file text (the format [`super::RobotSpheres`] reads).
pub fn to_yaml(robot: &Robot, covers: &[LinkCover], max_excess: f64) -> String {
    let total: usize = covers.iter().map(|c| c.spheres.len()).sum();
    let worst = covers.iter().map(|c| c.excess).fold(0.0, f64::max);
    let file = robot
        .source
        .file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
    let mut s = format!(
        "# Collision spheres of {file}, written by `dgcs spheres` from its <collision> \
         primitives:\n# link name -> [x, y, z, r] in the link frame, metres. The spheres \
         contain every primitive;\n# largest excess beyond a primitive {worst:.4} m \
         (bound asked {max_excess}). {total} spheres.\n"
    );
    let num = |v: f64| {
        let t = format!("{:.4}", v);
        let t = t.trim_end_matches('0').trim_end_matches('.').to_string();
        if t == "-0" {
            "0".to_string()
        } else {
            t
        }
    };
    for c in covers {
        s.push_str(&format!(
            "{}:  # {} spheres, excess {:.4}\n",
            c.link,
            c.spheres.len(),
            c.excess
        ));
        for b in &c.spheres {
            s.push_str(&format!(
                "  - [{}, {}, {}, {}]\n",
                num(b[0]),
                num(b[1]),
                num(b[2]),
                num(b[3])
            ));
        }
    }
    s
}
