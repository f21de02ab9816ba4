//! Scene distributions: the YAML file a `.cg` names, and the sampler that turns a scene number
//! into a [`Scene`]. A scene is a deterministic function of (distribution, number): the number
//! seeds a ChaCha8 generator and entities are drawn in a fixed order (by kind, then by name).
//!
//! Objects, regions and obstacles are placed by rejection sampling so that their footprints
//! lie on the table and keep `clearance` apart; each entity gets a bounded number of tries and
//! the whole scene is redrawn a bounded number of times before giving up with an error.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::scene::{Obstacle, Rect, RobotBase, Scene, SceneObject, Table};
use super::yaml::{parse_yaml, read_yaml, YamlError};

/// Tries per entity before the whole scene is redrawn.
const TRIES_PER_ENTITY: usize = 200;
/// Whole-scene redraws before reporting that the distribution is too crowded.
const SCENE_ATTEMPTS: usize = 50;

/// Why a scene distribution could not be read or a scene not be drawn from it.
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum SceneError {
    #[error(transparent)]
    Yaml(#[from] YamlError),
    #[error("{}: {field}: {message}", path.display())]
    Invalid {
        path: PathBuf,
        field: String,
        message: String,
    },
    #[error("{}: scene {number}: could not place {what} without overlap after {SCENE_ATTEMPTS} attempts; widen its ranges or shrink the other entities", path.display())]
    Crowded {
        path: PathBuf,
        number: u64,
        what: String,
    },
}

/// Why a scene does not lie within a distribution ([`SceneDistribution::admits`]); an
/// entity is named as in the messages, e.g. "object box" or "obstacle 2 of obstacles".
#[derive(Debug, Clone, PartialEq, thiserror::Error, miette::Diagnostic)]
pub enum Inadmissible {
    #[error("table differs")]
    Table,
    #[error("{kind} {name} missing")]
    Missing { kind: &'static str, name: String },
    #[error("{entity} outside its ranges")]
    OutsideRanges { entity: String },
    #[error("object {name} does not rest on the table")]
    NotResting { name: String },
    #[error("object {name} yaw {yaw} outside its range")]
    Yaw { name: String, yaw: f64 },
    #[error("obstacles {name}: count {count} outside its range")]
    Count { name: String, count: u32 },
    #[error("{entity} leaves the table")]
    OffTable { entity: String },
    #[error("{entity} and {other} are closer than the clearance")]
    TooClose { entity: String, other: String },
}

/// The entity that found no free place in one attempt of [`SceneDistribution::generate`].
struct Unplaced(String);

/// A number, or a closed interval `[lo, hi]` drawn uniformly.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Range {
    Fixed(f64),
    Between([f64; 2]),
}

impl Range {
    pub fn bounds(self) -> (f64, f64) {
        match self {
            Range::Fixed(v) => (v, v),
            Range::Between([lo, hi]) => (lo, hi),
        }
    }

    pub fn contains(self, v: f64) -> bool {
        let (lo, hi) = self.bounds();
        v >= lo - 1e-12 && v <= hi + 1e-12
    }

    fn draw(self, rng: &mut ChaCha8Rng) -> f64 {
        let (lo, hi) = self.bounds();
        if lo == hi {
            lo
        } else {
            lo + (hi - lo) * rng.random::<f64>()
        }
    }
}

/// The table: full length along x and width along y, and thickness below z = 0.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableSpec {
    pub size: [f64; 2],
    pub thickness: f64,
}

/// Planar pose of a fixed-base robot's root link; `z` is its height (default 0, the table top).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BaseSpec {
    pub x: Range,
    pub y: Range,
    pub yaw_deg: Range,
    #[serde(default)]
    pub z: f64,
}

/// A movable box: full side lengths and where its centre starts; it rests on the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectSpec {
    pub size: [Range; 3],
    pub x: Range,
    pub y: Range,
    pub yaw_deg: Range,
}

/// An axis-aligned rectangle (goal region or base area): centre and full size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RectSpec {
    pub center: [Range; 2],
    pub size: [Range; 2],
}

/// A varying number of box obstacles standing on the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstaclesSpec {
    /// Inclusive `[min, max]` number of boxes.
    pub count: [u32; 2],
    pub size: [Range; 3],
    pub x: Range,
    pub y: Range,
    pub yaw_deg: Range,
}

fn default_clearance() -> f64 {
    0.03
}

/// A scene distribution as written in YAML (see docs/geometry.md for the schema).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneDistribution {
    /// The file it was read from (for error messages).
    #[serde(skip)]
    pub source: PathBuf,
    pub table: TableSpec,
    /// Minimum gap between footprints of objects, regions and obstacles (metres).
    #[serde(default = "default_clearance")]
    pub clearance: f64,
    /// Fixed-base robots by name.
    #[serde(default)]
    pub robots: BTreeMap<String, BaseSpec>,
    #[serde(default)]
    pub objects: BTreeMap<String, ObjectSpec>,
    #[serde(default)]
    pub regions: BTreeMap<String, RectSpec>,
    #[serde(default)]
    pub obstacles: BTreeMap<String, ObstaclesSpec>,
    /// Where mobile robots' bases may stand, by area name.
    #[serde(default)]
    pub base_areas: BTreeMap<String, RectSpec>,
}

/// A rotated rectangle on the table plane: centre, half sizes, yaw.
#[derive(Debug, Clone, Copy)]
struct Footprint {
    center: [f64; 2],
    half: [f64; 2],
    yaw: f64,
}

impl Footprint {
    fn axes(&self) -> [[f64; 2]; 2] {
        let (s, c) = self.yaw.sin_cos();
        [[c, s], [-s, c]]
    }

    /// Half-length of the projection onto the unit axis `n`.
    fn radius_along(&self, n: [f64; 2]) -> f64 {
        let [u, v] = self.axes();
        self.half[0] * (u[0] * n[0] + u[1] * n[1]).abs()
            + self.half[1] * (v[0] * n[0] + v[1] * n[1]).abs()
    }

    /// Whether the two rectangles come closer than `gap` along every separating axis
    /// (separating-axis test on the four edge normals).
    fn too_close(&self, other: &Footprint, gap: f64) -> bool {
        let d = [
            other.center[0] - self.center[0],
            other.center[1] - self.center[1],
        ];
        self.axes().into_iter().chain(other.axes()).all(|n| {
            let dist = (d[0] * n[0] + d[1] * n[1]).abs();
            dist < self.radius_along(n) + other.radius_along(n) + gap
        })
    }

    /// Whether the rectangle lies within the table's top face.
    fn on_table(&self, table: &Table) -> bool {
        let ex = self.radius_along([1.0, 0.0]);
        let ey = self.radius_along([0.0, 1.0]);
        self.center[0].abs() + ex <= table.size[0] / 2.0 + 1e-12
            && self.center[1].abs() + ey <= table.size[1] / 2.0 + 1e-12
    }
}

fn yaw_isometry(center: [f64; 3], yaw: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(center[0], center[1], center[2]),
        UnitQuaternion::from_euler_angles(0.0, 0.0, yaw),
    )
}

impl SceneDistribution {
    /// Reads and validates a distribution file.
    pub fn from_yaml_file(path: &Path) -> Result<SceneDistribution, SceneError> {
        let mut d: SceneDistribution = read_yaml(path)?;
        d.source = path.to_path_buf();
        d.validate()?;
        Ok(d)
    }

    /// Parses and validates YAML text; `path` names the source in errors.
    pub fn from_yaml_str(text: &str, path: &Path) -> Result<SceneDistribution, SceneError> {
        let mut d: SceneDistribution = parse_yaml(text, path)?;
        d.source = path.to_path_buf();
        d.validate()?;
        Ok(d)
    }

    fn invalid(&self, field: String, message: impl Into<String>) -> SceneError {
        SceneError::Invalid {
            path: self.source.clone(),
            field,
            message: message.into(),
        }
    }

    fn check_range(&self, field: String, r: Range, positive: bool) -> Result<(), SceneError> {
        let (lo, hi) = r.bounds();
        if !lo.is_finite() || !hi.is_finite() {
            return Err(self.invalid(field, "bounds must be finite numbers"));
        }
        if lo > hi {
            return Err(self.invalid(field, format!("lower bound {lo} is above upper {hi}")));
        }
        if positive && lo <= 0.0 {
            return Err(self.invalid(field, format!("sizes must be positive, got {lo}")));
        }
        Ok(())
    }

    fn check_sizes(&self, at: &str, size: &[Range]) -> Result<(), SceneError> {
        for (i, r) in size.iter().enumerate() {
            self.check_range(format!("{at}.size[{i}]"), *r, true)?;
        }
        Ok(())
    }

    /// Checks the ranges once, so that sampling can only fail by crowding.
    fn validate(&self) -> Result<(), SceneError> {
        let t = &self.table;
        if !(t.size[0] > 0.0 && t.size[1] > 0.0 && t.thickness > 0.0) {
            return Err(self.invalid("table".into(), "size and thickness must be positive"));
        }
        if self.clearance.is_nan() || self.clearance < 0.0 {
            return Err(self.invalid("clearance".into(), "must be zero or positive"));
        }
        let (hx, hy) = (t.size[0] / 2.0, t.size[1] / 2.0);
        let on_table = |field: String, r: Range, half: f64| -> Result<(), SceneError> {
            self.check_range(field.clone(), r, false)?;
            let (lo, hi) = r.bounds();
            if lo < -half || hi > half {
                return Err(self.invalid(field, format!("[{lo}, {hi}] leaves the table (±{half})")));
            }
            Ok(())
        };
        for (name, b) in &self.robots {
            let at = format!("robots.{name}");
            self.check_range(format!("{at}.x"), b.x, false)?;
            self.check_range(format!("{at}.y"), b.y, false)?;
            self.check_range(format!("{at}.yaw_deg"), b.yaw_deg, false)?;
        }
        for (name, o) in &self.objects {
            let at = format!("objects.{name}");
            self.check_sizes(&at, &o.size)?;
            on_table(format!("{at}.x"), o.x, hx)?;
            on_table(format!("{at}.y"), o.y, hy)?;
            self.check_range(format!("{at}.yaw_deg"), o.yaw_deg, false)?;
        }
        for (name, r) in &self.regions {
            let at = format!("regions.{name}");
            self.check_sizes(&at, &r.size)?;
            on_table(format!("{at}.center[0]"), r.center[0], hx)?;
            on_table(format!("{at}.center[1]"), r.center[1], hy)?;
        }
        for (name, o) in &self.obstacles {
            let at = format!("obstacles.{name}");
            if o.count[0] > o.count[1] {
                return Err(self.invalid(
                    format!("{at}.count"),
                    format!("minimum {} is above maximum {}", o.count[0], o.count[1]),
                ));
            }
            self.check_sizes(&at, &o.size)?;
            on_table(format!("{at}.x"), o.x, hx)?;
            on_table(format!("{at}.y"), o.y, hy)?;
            self.check_range(format!("{at}.yaw_deg"), o.yaw_deg, false)?;
        }
        for (name, a) in &self.base_areas {
            let at = format!("base_areas.{name}");
            self.check_sizes(&at, &a.size)?;
            self.check_range(format!("{at}.center[0]"), a.center[0], false)?;
            self.check_range(format!("{at}.center[1]"), a.center[1], false)?;
        }
        Ok(())
    }

    fn table(&self) -> Table {
        Table {
            size: self.table.size,
            thickness: self.table.thickness,
        }
    }

    /// Draws scene `number`. The same (distribution, number) always gives the same scene.
    pub fn generate(&self, number: u64) -> Result<Scene, SceneError> {
        let mut rng = ChaCha8Rng::seed_from_u64(number);
        let mut what = String::new();
        for _ in 0..SCENE_ATTEMPTS {
            match self.try_generate(&mut rng, number) {
                Ok(scene) => return Ok(scene),
                Err(Unplaced(failed)) => what = failed,
            }
        }
        Err(SceneError::Crowded {
            path: self.source.clone(),
            number,
            what,
        })
    }

    /// One attempt; on failure returns the name of the entity that found no free place.
    fn try_generate(&self, rng: &mut ChaCha8Rng, number: u64) -> Result<Scene, Unplaced> {
        let table = self.table();
        let mut placed: Vec<Footprint> = Vec::new();
        // draws footprints until one lies on the table and clear of everything placed
        let mut place = |rng: &mut ChaCha8Rng,
                         what: &str,
                         draw: &mut dyn FnMut(&mut ChaCha8Rng) -> Footprint|
         -> Result<Footprint, Unplaced> {
            for _ in 0..TRIES_PER_ENTITY {
                let f = draw(rng);
                if f.on_table(&table) && !placed.iter().any(|p| p.too_close(&f, self.clearance)) {
                    placed.push(f);
                    return Ok(f);
                }
            }
            Err(Unplaced(what.to_string()))
        };

        let robot_bases = self
            .robots
            .iter()
            .map(|(name, b)| RobotBase {
                name: name.clone(),
                pose: [
                    b.x.draw(rng),
                    b.y.draw(rng),
                    b.yaw_deg.draw(rng).to_radians(),
                ],
                z: b.z,
            })
            .collect();
        let base_areas = self
            .base_areas
            .iter()
            .map(|(name, a)| draw_rect(rng, name, a))
            .collect();

        let mut objects = Vec::new();
        for (name, o) in &self.objects {
            let size = o.size.map(|r| r.draw(rng));
            let f = place(rng, &format!("object '{name}'"), &mut |rng| Footprint {
                center: [o.x.draw(rng), o.y.draw(rng)],
                half: [size[0] / 2.0, size[1] / 2.0],
                yaw: o.yaw_deg.draw(rng).to_radians(),
            })?;
            objects.push(SceneObject {
                name: name.clone(),
                size,
                start: yaw_isometry([f.center[0], f.center[1], size[2] / 2.0], f.yaw),
            });
        }

        let mut regions = Vec::new();
        for (name, r) in &self.regions {
            let mut rect = None;
            place(rng, &format!("region '{name}'"), &mut |rng| {
                let drawn = draw_rect(rng, name, r);
                let f = Footprint {
                    center: drawn.center,
                    half: [drawn.size[0] / 2.0, drawn.size[1] / 2.0],
                    yaw: 0.0,
                };
                rect = Some(drawn);
                f
            })?;
            regions.extend(rect);
        }

        let mut obstacles = Vec::new();
        for (name, o) in &self.obstacles {
            let count = rng.random_range(o.count[0]..=o.count[1]);
            let mut boxes = Vec::with_capacity(count as usize);
            for k in 0..count {
                let size = o.size.map(|r| r.draw(rng));
                let f = place(rng, &format!("obstacle {k} of '{name}'"), &mut |rng| {
                    Footprint {
                        center: [o.x.draw(rng), o.y.draw(rng)],
                        half: [size[0] / 2.0, size[1] / 2.0],
                        yaw: o.yaw_deg.draw(rng).to_radians(),
                    }
                })?;
                boxes.push(Obstacle {
                    center: [f.center[0], f.center[1], size[2] / 2.0],
                    size,
                    yaw: f.yaw,
                });
            }
            obstacles.push((name.clone(), boxes));
        }

        Ok(Scene {
            number,
            table,
            objects,
            regions,
            obstacles,
            base_areas,
            robot_bases,
        })
    }

    /// Whether `scene` lies within this distribution's ranges and keeps the clearances
    /// (what [`Self::generate`] promises; used by tests and to vet hand-written scenes).
    pub fn admits(&self, scene: &Scene) -> Result<(), Inadmissible> {
        let table = self.table();
        if scene.table != table {
            return Err(Inadmissible::Table);
        }
        let missing = |kind, name: &String| Inadmissible::Missing {
            kind,
            name: name.clone(),
        };
        let mut prints: Vec<(String, Footprint)> = Vec::new();
        for (name, o) in &self.objects {
            let s = scene.object(name).ok_or_else(|| missing("object", name))?;
            let p = s.start.translation.vector;
            let yaw = s.start.rotation.euler_angles().2;
            let sizes_ok = s.size.iter().zip(&o.size).all(|(v, r)| r.contains(*v));
            if !sizes_ok || !o.x.contains(p.x) || !o.y.contains(p.y) {
                return Err(Inadmissible::OutsideRanges {
                    entity: format!("object {name}"),
                });
            }
            if (p.z - s.size[2] / 2.0).abs() > 1e-9 {
                return Err(Inadmissible::NotResting { name: name.clone() });
            }
            if !yaw_in_range(yaw, o.yaw_deg) {
                return Err(Inadmissible::Yaw {
                    name: name.clone(),
                    yaw,
                });
            }
            prints.push((
                format!("object {name}"),
                Footprint {
                    center: [p.x, p.y],
                    half: [s.size[0] / 2.0, s.size[1] / 2.0],
                    yaw,
                },
            ));
        }
        for (name, r) in &self.regions {
            let s = scene.region(name).ok_or_else(|| missing("region", name))?;
            if !rect_in_spec(s, r) {
                return Err(Inadmissible::OutsideRanges {
                    entity: format!("region {name}"),
                });
            }
            prints.push((
                format!("region {name}"),
                Footprint {
                    center: s.center,
                    half: [s.size[0] / 2.0, s.size[1] / 2.0],
                    yaw: 0.0,
                },
            ));
        }
        for (name, o) in &self.obstacles {
            let boxes = scene.obstacles(name);
            let n = boxes.len() as u32;
            if n < o.count[0] || n > o.count[1] {
                return Err(Inadmissible::Count {
                    name: name.clone(),
                    count: n,
                });
            }
            for (k, b) in boxes.iter().enumerate() {
                let sizes_ok = b.size.iter().zip(&o.size).all(|(v, r)| r.contains(*v));
                if !sizes_ok
                    || !o.x.contains(b.center[0])
                    || !o.y.contains(b.center[1])
                    || !yaw_in_range(b.yaw, o.yaw_deg)
                    || (b.center[2] - b.size[2] / 2.0).abs() > 1e-9
                {
                    return Err(Inadmissible::OutsideRanges {
                        entity: format!("obstacle {k} of {name}"),
                    });
                }
                prints.push((
                    format!("obstacle {k} of {name}"),
                    Footprint {
                        center: [b.center[0], b.center[1]],
                        half: [b.size[0] / 2.0, b.size[1] / 2.0],
                        yaw: b.yaw,
                    },
                ));
            }
        }
        for (name, a) in &self.base_areas {
            let s = scene
                .base_area(name)
                .ok_or_else(|| missing("base area", name))?;
            if !rect_in_spec(s, a) {
                return Err(Inadmissible::OutsideRanges {
                    entity: format!("base area {name}"),
                });
            }
        }
        for (i, (a, fa)) in prints.iter().enumerate() {
            if !fa.on_table(&table) {
                return Err(Inadmissible::OffTable { entity: a.clone() });
            }
            // a hair below the clearance: the test is on the same floating-point values
            for (b, fb) in &prints[..i] {
                if fa.too_close(fb, self.clearance - 1e-9) {
                    return Err(Inadmissible::TooClose {
                        entity: a.clone(),
                        other: b.clone(),
                    });
                }
            }
        }
        Ok(())
    }
}

fn draw_rect(rng: &mut ChaCha8Rng, name: &str, r: &RectSpec) -> Rect {
    Rect {
        name: name.to_string(),
        center: r.center.map(|c| c.draw(rng)),
        size: r.size.map(|s| s.draw(rng)),
    }
}

fn rect_in_spec(s: &Rect, r: &RectSpec) -> bool {
    (0..2).all(|i| r.center[i].contains(s.center[i]) && r.size[i].contains(s.size[i]))
}

/// Whether `yaw` (radians, as recovered from a rotation) equals an angle in the degree range.
fn yaw_in_range(yaw: f64, range_deg: Range) -> bool {
    let (lo, hi) = range_deg.bounds();
    let turn = std::f64::consts::TAU;
    [-turn, 0.0, turn].iter().any(|k| {
        let d = (yaw + k).to_degrees();
        d >= lo - 1e-7 && d <= hi + 1e-7
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fp(x: f64, y: f64, hx: f64, hy: f64, yaw: f64) -> Footprint {
        Footprint {
            center: [x, y],
            half: [hx, hy],
            yaw,
        }
    }

    #[test]
    fn separating_axes_of_rectangles() {
        let a = fp(0.0, 0.0, 0.1, 0.1, 0.0);
        // 0.25 apart along x: gap 0.05 between faces
        let b = fp(0.25, 0.0, 0.1, 0.1, 0.0);
        assert!(!a.too_close(&b, 0.04));
        assert!(a.too_close(&b, 0.06));
        // rotated 45°: its corner reaches x = 0.25 - 0.1·√2 = 0.1086, a gap of 0.0086
        let c = fp(0.25, 0.0, 0.1, 0.1, std::f64::consts::FRAC_PI_4);
        assert!(c.too_close(&a, 0.01));
        assert!(!c.too_close(&a, 0.005));
        // diagonal neighbours that only overlap in both axis-aligned shadows
        let d = fp(0.19, 0.19, 0.1, 0.1, std::f64::consts::FRAC_PI_4);
        assert!(!a.too_close(&d, 0.0));
    }

    #[test]
    fn footprint_on_table() {
        let table = Table {
            size: [1.0, 0.5],
            thickness: 0.05,
        };
        assert!(fp(0.45, 0.0, 0.05, 0.05, 0.0).on_table(&table));
        assert!(!fp(0.46, 0.0, 0.05, 0.05, 0.0).on_table(&table));
        assert!(!fp(0.44, 0.0, 0.05, 0.05, 0.6).on_table(&table));
    }

    const SMALL: &str = "table: {size: [1.0, 0.5], thickness: 0.05}\n\
objects:\n  box: {size: [0.05, 0.05, 0.05], x: [-0.3, 0.3], y: [-0.15, 0.15], yaw_deg: [-90, 90]}\n\
regions:\n  goal: {center: [[-0.3, 0.3], [-0.1, 0.1]], size: [0.12, 0.12]}\n\
obstacles:\n  obstacles: {count: [3, 5], size: [[0.04, 0.1], [0.04, 0.1], [0.05, 0.2]], x: [-0.45, 0.45], y: [-0.2, 0.2], yaw_deg: [-90, 90]}\n";

    #[test]
    fn generated_scenes_are_admitted() {
        let d = SceneDistribution::from_yaml_str(SMALL, Path::new("small.yaml")).unwrap();
        for n in 0..100 {
            let s = d.generate(n).unwrap();
            d.admits(&s).unwrap();
        }
    }

    #[test]
    fn reversed_range_is_rejected_with_its_field() {
        let text = SMALL.replace("x: [-0.3, 0.3]", "x: [0.3, -0.3]");
        let err = SceneDistribution::from_yaml_str(&text, Path::new("r.yaml")).unwrap_err();
        let shown = err.to_string();
        assert!(shown.contains("r.yaml: objects.box.x"), "{shown}");
    }

    #[test]
    fn crowded_distribution_reports_the_entity() {
        let text = SMALL.replace("count: [3, 5]", "count: [60, 60]");
        let d = SceneDistribution::from_yaml_str(&text, Path::new("c.yaml")).unwrap();
        let err = d.generate(7).unwrap_err();
        assert!(
            matches!(err, SceneError::Crowded { number: 7, .. }),
            "{err}"
        );
        assert!(err.to_string().contains("obstacle"), "{err}");
    }
}
