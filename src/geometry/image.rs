//! The conditioning image τ of a scene: 4 channels × 64 rows × 128 columns over the table
//! top, row-major CHW f32, ready to become a tensor.
//!
//! Layout: column 0 is the table's −x edge, column 127 its +x edge; row 0 is the +y (far)
//! edge and row 63 the −y edge, so the array reads like a top-down photo with x to the right
//! and y up. Pixels are square when the table is 2:1 (1.0 × 0.5 m: 7.8 mm). A pixel belongs
//! to a shape when its centre lies inside the shape's footprint.
//!
//! Channels (the order of [`crate::check::problem::Channel`]):
//! 0. depth: height of the top surface above the table top divided by [`MAX_HEIGHT`],
//!    clamped to [0, 1] (0 = bare table);
//! 1. start mask: 1 under every movable object at its start pose;
//! 2. goal mask: 1 inside every goal/placement region;
//! 3. obstacle mask: 1 under every obstacle.

use std::path::{Path, PathBuf};

use super::scene::{Scene, Table};

pub const IMAGE_H: usize = 64;
pub const IMAGE_W: usize = 128;
pub const CHANNELS: usize = 4;
/// Number of f32 values of one image.
pub const IMAGE_LEN: usize = CHANNELS * IMAGE_H * IMAGE_W;
/// Height (metres above the table top) that maps to depth 1.0; taller things saturate.
pub const MAX_HEIGHT: f64 = 0.3;

const DEPTH: usize = 0;
const START: usize = 1;
const GOAL: usize = 2;
const OBSTACLES: usize = 3;

/// Why the image could not be written.
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum ImageError {
    #[error("cannot write image {}: image buffer has the wrong size", path.display())]
    BufferSize { path: PathBuf },
    #[error("cannot write image {}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: crate::files::PngError,
    },
}

/// World (x, y) of the centre of pixel (row, col).
pub fn pixel_center(table: &Table, row: usize, col: usize) -> [f64; 2] {
    let (px, py) = pixel_size(table);
    [
        -table.size[0] / 2.0 + (col as f64 + 0.5) * px,
        table.size[1] / 2.0 - (row as f64 + 0.5) * py,
    ]
}

/// The pixel (row, col) whose cell contains world (x, y), if it is over the table.
pub fn pixel_at(table: &Table, x: f64, y: f64) -> Option<(usize, usize)> {
    let (px, py) = pixel_size(table);
    let col = ((x + table.size[0] / 2.0) / px).floor();
    let row = ((table.size[1] / 2.0 - y) / py).floor();
    let inside = (0.0..IMAGE_W as f64).contains(&col) && (0.0..IMAGE_H as f64).contains(&row);
    inside.then_some((row as usize, col as usize))
}

/// Index of (channel, row, col) in the CHW array.
pub fn index(channel: usize, row: usize, col: usize) -> usize {
    (channel * IMAGE_H + row) * IMAGE_W + col
}

fn pixel_size(table: &Table) -> (f64, f64) {
    (
        table.size[0] / IMAGE_W as f64,
        table.size[1] / IMAGE_H as f64,
    )
}

/// The rows and columns of the pixels whose centres may lie within `half` of `center`
/// along x and y (table coordinates), clipped to the image; None when none do.
fn pixel_bounds(
    table: &Table,
    center: [f64; 2],
    half: [f64; 2],
) -> Option<(
    std::ops::RangeInclusive<usize>,
    std::ops::RangeInclusive<usize>,
)> {
    let (px, py) = pixel_size(table);
    let col_lo = ((center[0] - half[0] + table.size[0] / 2.0) / px - 0.5)
        .ceil()
        .max(0.0);
    let col_hi = ((center[0] + half[0] + table.size[0] / 2.0) / px - 0.5)
        .floor()
        .min(IMAGE_W as f64 - 1.0);
    let row_lo = ((table.size[1] / 2.0 - center[1] - half[1]) / py - 0.5)
        .ceil()
        .max(0.0);
    let row_hi = ((table.size[1] / 2.0 - center[1] + half[1]) / py - 0.5)
        .floor()
        .min(IMAGE_H as f64 - 1.0);
    (col_lo <= col_hi && row_lo <= row_hi).then_some((
        row_lo as usize..=row_hi as usize,
        col_lo as usize..=col_hi as usize,
    ))
}

/// A footprint rectangle standing `height` above the table: centre, half sizes, yaw.
struct Footprint {
    center: [f64; 2],
    half: [f64; 2],
    yaw: f64,
    height: f64,
}

/// Visits the pixels whose centres lie inside the footprint.
fn for_pixels(table: &Table, f: &Footprint, mut visit: impl FnMut(usize, usize)) {
    let (s, c) = f.yaw.sin_cos();
    let ex = f.half[0] * c.abs() + f.half[1] * s.abs();
    let ey = f.half[0] * s.abs() + f.half[1] * c.abs();
    let Some((rows, cols)) = pixel_bounds(table, f.center, [ex, ey]) else {
        return;
    };
    for row in rows {
        for col in cols.clone() {
            let [x, y] = pixel_center(table, row, col);
            let (dx, dy) = (x - f.center[0], y - f.center[1]);
            // into the footprint's frame
            let u = c * dx + s * dy;
            let v = -s * dx + c * dy;
            if u.abs() <= f.half[0] && v.abs() <= f.half[1] {
                visit(row, col);
            }
        }
    }
}

/// Raises the depth channel under the footprint to its height.
fn paint_depth(out: &mut [f32], table: &Table, f: &Footprint) {
    let depth = (f.height / MAX_HEIGHT).clamp(0.0, 1.0) as f32;
    for_pixels(table, f, |row, col| {
        let d = &mut out[index(DEPTH, row, col)];
        *d = d.max(depth);
    });
}

/// Marks `mask` under the footprint and raises the depth channel to its height.
fn paint(out: &mut [f32], table: &Table, f: &Footprint, mask: usize) {
    let depth = (f.height / MAX_HEIGHT).clamp(0.0, 1.0) as f32;
    for_pixels(table, f, |row, col| {
        out[index(mask, row, col)] = 1.0;
        let d = &mut out[index(DEPTH, row, col)];
        *d = d.max(depth);
    });
}

/// Which entities the start and goal masks show: empty lists show every object and every
/// region (a `sample` line's `start(box_b)`, `goal(region_b)`); and which objects the
/// obstacle mask draws where earlier factors placed them (`obstacles(box_a at pa)`).
#[derive(
    Debug, Clone, Default, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize,
)]
pub struct ImageView {
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub start: Vec<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub goal: Vec<String>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub placed: Vec<PlacedObject>,
}

/// A scene object drawn as an obstacle at the value of a pose variable of the assignment.
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
pub struct PlacedObject {
    /// The object's scene name (its box size comes from the scene).
    pub object: String,
    /// The pose variable's name, for reports.
    pub var: String,
    /// Offset of the SE3 pose in x: x y z qw qx qy qz.
    pub offset: usize,
}

impl ImageView {
    /// Every object and every region.
    pub fn shows_all(&self) -> bool {
        self.start.is_empty() && self.goal.is_empty()
    }

    /// Every object and region, and nothing drawn from sampled values: the view of models
    /// written before views existed (kept out of their JSON).
    pub fn is_default(&self) -> bool {
        self.shows_all() && self.placed.is_empty()
    }

    /// Whether the image depends on the assignment, not only on the scene.
    pub fn per_sample(&self) -> bool {
        !self.placed.is_empty()
    }
}

/// How far a box's axis may lean from vertical and still be drawn as resting on a face.
const RESTING_TILT: f64 = 1e-6;

/// What a box at a pose covers seen from above.
enum Cover {
    /// Resting on a face: that face's rectangle.
    Resting(Footprint),
    /// Tilted: the convex outline of its eight corners, standing as high as the highest.
    Tilted(Outline),
}

/// A convex outline on the table (corners counter-clockwise) standing `height` above it.
struct Outline {
    corners: Vec<[f64; 2]>,
    height: f64,
}

/// What a box of full `size` at `pose` covers seen from above: the rectangle of the face
/// it rests on when an axis stands vertical (within [`RESTING_TILT`]), else the outline of
/// its corners.
fn box_cover(size: &[f64; 3], pose: &nalgebra::Isometry3<f64>) -> Cover {
    let m = pose.rotation.to_rotation_matrix().into_inner();
    let most_vertical = (0..3).map(|k| m[(2, k)].abs()).fold(0.0, f64::max);
    if most_vertical >= 1.0 - RESTING_TILT {
        return Cover::Resting(box_footprint(size, pose));
    }
    let mut points = Vec::with_capacity(8);
    let mut height = f64::NEG_INFINITY;
    for corner in 0..8 {
        let local = nalgebra::Point3::from(nalgebra::Vector3::from_fn(|k, _| {
            let sign = if corner >> k & 1 == 1 { 1.0 } else { -1.0 };
            sign * size[k] / 2.0
        }));
        let w = pose * local;
        points.push([w.x, w.y]);
        height = height.max(w.z);
    }
    Cover::Tilted(Outline {
        corners: convex_hull(points),
        height,
    })
}

/// Counter-clockwise convex hull (Andrew's monotone chain).
pub(crate) fn convex_hull(mut pts: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(2 * pts.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// Visits the pixels whose centres lie inside the outline.
fn for_outline_pixels(table: &Table, o: &Outline, mut visit: impl FnMut(usize, usize)) {
    if o.corners.len() < 3 {
        return;
    }
    let lo = |k: usize| o.corners.iter().map(|c| c[k]).fold(f64::INFINITY, f64::min);
    let hi = |k: usize| {
        o.corners
            .iter()
            .map(|c| c[k])
            .fold(f64::NEG_INFINITY, f64::max)
    };
    let center = [(lo(0) + hi(0)) / 2.0, (lo(1) + hi(1)) / 2.0];
    let half = [(hi(0) - lo(0)) / 2.0, (hi(1) - lo(1)) / 2.0];
    let Some((rows, cols)) = pixel_bounds(table, center, half) else {
        return;
    };
    for row in rows {
        for col in cols.clone() {
            let [x, y] = pixel_center(table, row, col);
            let inside = (0..o.corners.len()).all(|k| {
                let a = o.corners[k];
                let b = o.corners[(k + 1) % o.corners.len()];
                (b[0] - a[0]) * (y - a[1]) - (b[1] - a[1]) * (x - a[0]) >= 0.0
            });
            if inside {
                visit(row, col);
            }
        }
    }
}

/// Marks the obstacle mask under what `cover` covers and raises the depth channel there.
fn paint_cover(out: &mut [f32], table: &Table, cover: &Cover) {
    match cover {
        Cover::Resting(f) => paint(out, table, f, OBSTACLES),
        Cover::Tilted(o) => {
            let depth = (o.height / MAX_HEIGHT).clamp(0.0, 1.0) as f32;
            for_outline_pixels(table, o, |row, col| {
                out[index(OBSTACLES, row, col)] = 1.0;
                let d = &mut out[index(DEPTH, row, col)];
                *d = d.max(depth);
            });
        }
    }
}

/// The footprint of a box of full `size` at `pose` resting on a face: its most vertical
/// axis stands up, the other two span the rectangle, and its height is the top of the box.
fn box_footprint(size: &[f64; 3], pose: &nalgebra::Isometry3<f64>) -> Footprint {
    let r = pose.rotation.to_rotation_matrix();
    let m = r.matrix();
    let up = (0..3)
        .max_by(|&a, &b| m[(2, a)].abs().total_cmp(&m[(2, b)].abs()))
        .unwrap_or(2);
    let [i, j] = match up {
        0 => [1, 2],
        1 => [0, 2],
        _ => [0, 1],
    };
    let p = pose.translation.vector;
    let top: f64 = (0..3).map(|k| m[(2, k)].abs() * size[k] / 2.0).sum();
    Footprint {
        center: [p.x, p.y],
        half: [size[i] / 2.0, size[j] / 2.0],
        yaw: m[(1, i)].atan2(m[(0, i)]),
        height: p.z + top,
    }
}

/// The pose x[offset..offset + 7] (x y z qw qx qy qz, the quaternion normalized).
pub(crate) fn pose_in(x: &[f64], offset: usize) -> Option<nalgebra::Isometry3<f64>> {
    let v = x.get(offset..offset + 7)?;
    let q = nalgebra::Quaternion::new(v[3], v[4], v[5], v[6]);
    if q.norm() <= 1e-12 || v.iter().any(|c| !c.is_finite()) {
        return None;
    }
    Some(nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(v[0], v[1], v[2]),
        nalgebra::UnitQuaternion::from_quaternion(q),
    ))
}

/// Renders the image of `scene` into `out` (length [`IMAGE_LEN`]); no allocation.
/// Objects are drawn by their upright footprint (yaw of their start pose).
pub fn render_image_into(scene: &Scene, out: &mut [f32]) {
    render_view_into(scene, &ImageView::default(), out);
}

/// The image with the start and goal masks restricted to the entities of `view` (the
/// depth channel still shows everything on the table).
pub fn render_view(scene: &Scene, view: &ImageView) -> Vec<f32> {
    let mut out = vec![0.0; IMAGE_LEN];
    render_view_into(scene, view, &mut out);
    out
}

/// [`render_view`] into `out` (length [`IMAGE_LEN`]). Objects the view places are drawn at
/// their start: without an assignment there is no placement to draw.
pub fn render_view_into(scene: &Scene, view: &ImageView, out: &mut [f32]) {
    render_placed_into(scene, view, &[], out);
}

/// The image of `view` for the assignment `x`: each object of `view.placed` is drawn in the
/// obstacle mask and the depth channel at its pose in `x`, and no longer at its start (it
/// has moved). An object whose pose in `x` is not a pose (too short, zero quaternion) is
/// left out.
pub fn render_sample(scene: &Scene, view: &ImageView, x: &[f64]) -> Vec<f32> {
    let mut out = vec![0.0; IMAGE_LEN];
    let placed: Vec<(&str, nalgebra::Isometry3<f64>)> = view
        .placed
        .iter()
        .filter_map(|p| Some((p.object.as_str(), pose_in(x, p.offset)?)))
        .collect();
    render_placed_into(scene, view, &placed, &mut out);
    out
}

fn render_placed_into(
    scene: &Scene,
    view: &ImageView,
    placed: &[(&str, nalgebra::Isometry3<f64>)],
    out: &mut [f32],
) {
    assert_eq!(out.len(), IMAGE_LEN, "image buffer has the wrong length");
    let shown = |list: &[String], name: &str| list.is_empty() || list.iter().any(|n| n == name);
    out.fill(0.0);
    let table = &scene.table;
    for region in &scene.regions {
        let f = Footprint {
            center: region.center,
            half: [region.size[0] / 2.0, region.size[1] / 2.0],
            yaw: 0.0,
            height: 0.0,
        };
        if shown(&view.goal, &region.name) {
            for_pixels(table, &f, |row, col| out[index(GOAL, row, col)] = 1.0);
        }
    }
    for (_, boxes) in &scene.obstacles {
        for o in boxes {
            let f = Footprint {
                center: [o.center[0], o.center[1]],
                half: [o.size[0] / 2.0, o.size[1] / 2.0],
                yaw: o.yaw,
                height: o.center[2] + o.size[2] / 2.0,
            };
            paint(out, table, &f, OBSTACLES);
        }
    }
    for object in &scene.objects {
        let mut at = placed.iter().filter(|(n, _)| *n == object.name).peekable();
        if at.peek().is_some() {
            for (_, pose) in at {
                paint_cover(out, table, &box_cover(&object.size, pose));
            }
            continue;
        }
        let p = object.start.translation.vector;
        let f = Footprint {
            center: [p.x, p.y],
            half: [object.size[0] / 2.0, object.size[1] / 2.0],
            yaw: object.start.rotation.euler_angles().2,
            height: p.z + object.size[2] / 2.0,
        };
        if shown(&view.start, &object.name) {
            paint(out, table, &f, START);
        } else {
            paint_depth(out, table, &f);
        }
    }
}

/// The image of `scene` as CHW f32 values.
pub fn render_image(scene: &Scene) -> Vec<f32> {
    let mut out = vec![0.0; IMAGE_LEN];
    render_image_into(scene, &mut out);
    out
}

/// Writes the four channels side by side (depth, start, goal, obstacles; each 128 × 64)
/// as an 8-bit grey PNG, through a temporary file renamed into place.
pub fn write_channels_png(scene: &Scene, path: &Path) -> Result<(), ImageError> {
    write_image_png(&render_image(scene), path)
}

/// Writes a CHW image ([`IMAGE_LEN`] values in [0, 1]) as [`write_channels_png`] does.
pub fn write_image_png(image: &[f32], path: &Path) -> Result<(), ImageError> {
    let width = CHANNELS * IMAGE_W;
    let mut grey = vec![0u8; width * IMAGE_H];
    for channel in 0..CHANNELS {
        for row in 0..IMAGE_H {
            for col in 0..IMAGE_W {
                let v = image
                    .get(index(channel, row, col))
                    .map_or(0.0, |v| v.clamp(0.0, 1.0));
                grey[row * width + channel * IMAGE_W + col] = (v * 255.0).round() as u8;
            }
        }
    }
    let buffer =
        image::GrayImage::from_raw(width as u32, IMAGE_H as u32, grey).ok_or_else(|| {
            ImageError::BufferSize {
                path: path.to_path_buf(),
            }
        })?;
    crate::files::write_png(&buffer, path).map_err(|source| ImageError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// `image` with the channels not in `keep` blanked: what a module that reads only `keep`
/// sees of it.
pub fn keep_channels(image: &mut [f32], keep: &[crate::check::problem::Channel]) {
    for channel in 0..CHANNELS {
        if !keep.iter().any(|&c| c as usize == channel) {
            image[channel * IMAGE_H * IMAGE_W..(channel + 1) * IMAGE_H * IMAGE_W].fill(0.0);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table() -> Table {
        Table {
            size: [1.0, 0.5],
            thickness: 0.05,
        }
    }

    #[test]
    fn pixel_centres_and_lookup_agree() {
        let t = table();
        assert_eq!(
            pixel_center(&t, 0, 0),
            [-0.5 + 0.5 / 128.0, 0.25 - 0.25 / 64.0]
        );
        for (row, col) in [(0, 0), (63, 127), (10, 100), (32, 64)] {
            let [x, y] = pixel_center(&t, row, col);
            assert_eq!(pixel_at(&t, x, y), Some((row, col)));
        }
        assert_eq!(pixel_at(&t, 0.51, 0.0), None);
        assert_eq!(pixel_at(&t, 0.0, -0.26), None);
        // +y is the top row
        assert_eq!(pixel_at(&t, 0.0, 0.2).unwrap().0, 6);
    }

    #[test]
    fn rotated_footprint_covers_its_area() {
        let t = table();
        let f = Footprint {
            center: [0.1, -0.05],
            half: [0.05, 0.02],
            yaw: 0.7,
            height: 0.1,
        };
        let mut n = 0;
        for_pixels(&t, &f, |_, _| n += 1);
        // area 0.1 × 0.04 over pixels of (1/128)² m²: about 65
        let expected = 0.1 * 0.04 * 128.0 * 128.0;
        assert!(
            (n as f64 - expected).abs() < 0.15 * expected,
            "{n} vs {expected}"
        );
    }

    fn object(
        name: &str,
        size: [f64; 3],
        x: f64,
        y: f64,
        yaw: f64,
    ) -> super::super::scene::SceneObject {
        super::super::scene::SceneObject {
            name: name.into(),
            size,
            start: nalgebra::Isometry3::new(
                nalgebra::Vector3::new(x, y, size[2] / 2.0),
                nalgebra::Vector3::z() * yaw,
            ),
        }
    }

    fn channel(image: &[f32], c: usize) -> &[f32] {
        &image[c * IMAGE_H * IMAGE_W..(c + 1) * IMAGE_H * IMAGE_W]
    }

    /// A placed box is drawn where its pose in x puts it, in the obstacle mask and in depth,
    /// and no longer at its start: the same pixels as a scene whose box starts at that pose.
    #[test]
    fn placed_object_is_drawn_at_its_sampled_pose() {
        let mut scene = Scene::empty();
        let size = [0.05, 0.06, 0.08];
        scene.objects = vec![
            object("box_a", size, -0.3, -0.1, 0.0),
            object("box_b", [0.04; 3], 0.2, -0.1, 0.0),
        ];
        let view = ImageView {
            start: vec!["box_b".into()],
            placed: vec![PlacedObject {
                object: "box_a".into(),
                var: "pa".into(),
                offset: 2,
            }],
            ..ImageView::default()
        };
        // x holds 2 other coordinates, then pa: (0.25, 0.1) on the table, turned 0.4 rad
        let placed_at = object("box_a", size, 0.25, 0.1, 0.4).start;
        let q = placed_at.rotation.quaternion();
        let t = placed_at.translation.vector;
        let x = [9.0, 9.0, t.x, t.y, t.z, q.w, q.i, q.j, q.k];
        let image = render_sample(&scene, &view, &x);
        let unplaced = render_view(&scene, &view);
        assert_ne!(image, unplaced);

        // the same box standing at that pose in a static scene
        let mut moved = scene.clone();
        moved.objects[0].start = placed_at;
        let only_a = ImageView {
            start: vec!["box_a".into()],
            ..ImageView::default()
        };
        let static_a = render_view(&moved, &only_a);
        let static_b = render_view(&moved, &view);
        assert_eq!(channel(&image, DEPTH), channel(&static_a, DEPTH));
        assert_eq!(channel(&image, OBSTACLES), channel(&static_a, START));
        assert_eq!(channel(&image, START), channel(&static_b, START));
        let marked = channel(&image, OBSTACLES)
            .iter()
            .filter(|&&v| v == 1.0)
            .count();
        // 5 × 6 cm over (1/128 m)² pixels: about 49
        assert!((35..=65).contains(&marked), "{marked}");
        // nothing left at the start: its pixel is bare table
        let (row, col) = pixel_at(&scene.table, -0.3, -0.1).unwrap();
        assert_eq!(image[index(DEPTH, row, col)], 0.0);
        assert!(unplaced[index(DEPTH, row, col)] > 0.0);
        // without a pose in x (too short), the box stays at its start
        assert_eq!(render_sample(&scene, &view, &x[..5]), unplaced);
    }

    /// A box lying on its side shows the face it lies on and stands as high as its side.
    #[test]
    fn placed_box_on_its_side_shows_that_face() {
        let size = [0.04, 0.06, 0.16];
        // a quarter turn about x: the long z axis lies along y, the y axis stands up
        let pose = nalgebra::Isometry3::new(
            nalgebra::Vector3::new(0.0, 0.0, 0.03),
            nalgebra::Vector3::x() * std::f64::consts::FRAC_PI_2,
        );
        let f = box_footprint(&size, &pose);
        assert!((f.half[0] - 0.02).abs() < 1e-12 && (f.half[1] - 0.08).abs() < 1e-12);
        assert!((f.height - 0.06).abs() < 1e-9, "{}", f.height);
    }

    /// A box tilted about x covers its corners' outline, wider than any of its faces.
    #[test]
    fn a_tilted_box_covers_the_outline_of_its_corners() {
        let t = table();
        let size = [0.06, 0.06, 0.06];
        let pose = nalgebra::Isometry3::new(
            nalgebra::Vector3::new(0.0, 0.0, 0.1),
            nalgebra::Vector3::x() * std::f64::consts::FRAC_PI_4,
        );
        let Cover::Tilted(o) = box_cover(&size, &pose) else {
            panic!("a box at 45° is tilted")
        };
        // seen from above: 6 cm along x, 6·√2 cm along y; its top corner 3·√2 cm up
        assert_eq!(o.corners.len(), 4, "{:?}", o.corners);
        assert!(
            (o.height - (0.1 + 0.03 * 2f64.sqrt())).abs() < 1e-12,
            "{}",
            o.height
        );
        let mut n = 0;
        for_outline_pixels(&t, &o, |_, _| n += 1);
        let (px, py) = pixel_size(&t);
        let expected = 0.06 * 0.06 * 2f64.sqrt() / (px * py);
        assert!(
            (n as f64 - expected).abs() < 0.25 * expected,
            "{n} of {expected}"
        );
        // resting boxes keep their exact rectangle
        let upright = nalgebra::Isometry3::translation(0.0, 0.0, 0.03);
        assert!(matches!(box_cover(&size, &upright), Cover::Resting(_)));
    }

    #[test]
    fn footprint_off_the_table_is_clipped() {
        let t = table();
        let f = Footprint {
            center: [0.5, 0.25],
            half: [0.05, 0.05],
            yaw: 0.0,
            height: 0.1,
        };
        let mut pixels = Vec::new();
        for_pixels(&t, &f, |r, c| pixels.push((r, c)));
        // a quarter of the 0.1 × 0.1 square lies on the table: about 6 × 6 pixels
        assert!(pixels.len() >= 25 && pixels.len() <= 49, "{}", pixels.len());
        assert!(pixels.iter().all(|&(r, c)| r < 7 && c > 120));
    }
}
