//! Top-down picture of a scene with sampled poses: table, obstacles, goal regions, each
//! object's start box, and per sample the placed object (for `place` constraints) with the
//! gripper that holds it (for `grasp` constraints on the same object: gripper = p · t⁻¹).

use std::path::Path;

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use plotters::prelude::*;

use crate::check::{ConstraintKind, Problem, VarId};
use crate::geometry::scene::Scene;
use crate::learn::curves::write_png;
use crate::learn::{LearnError, Result};

const SCALE: f64 = 500.0; // pixels per metre

fn pose_of(x: &[f64], problem: &Problem, v: VarId) -> Isometry3<f64> {
    let o = problem.variables[v].offset;
    let q =
        UnitQuaternion::from_quaternion(Quaternion::new(x[o + 3], x[o + 4], x[o + 5], x[o + 6]));
    Isometry3::from_parts(Translation3::new(x[o], x[o + 1], x[o + 2]), q)
}

/// Corners in the xy plane of a box of full `size` at `pose` (its footprint from above).
fn footprint(pose: &Isometry3<f64>, size: [f64; 3]) -> Vec<[f64; 2]> {
    let (hx, hy) = (size[0] / 2.0, size[1] / 2.0);
    [(-hx, -hy), (hx, -hy), (hx, hy), (-hx, hy)]
        .iter()
        .map(|&(a, b)| {
            let p = pose * nalgebra::Point3::new(a, b, 0.0);
            [p.x, p.y]
        })
        .collect()
}

/// Draws `scene` with the assignments `samples` into a PNG at `path`.
pub fn draw_samples(
    path: &Path,
    problem: &Problem,
    scene: &Scene,
    samples: &[Vec<f64>],
) -> Result<()> {
    let (tw, th) = (scene.table.size[0], scene.table.size[1]);
    let (w, h) = ((tw * SCALE) as u32 + 40, (th * SCALE) as u32 + 40);
    let mut buf = vec![0u8; (w * h * 3) as usize];
    draw(&mut buf, (w, h), problem, scene, samples)
        .map_err(|e| LearnError::Data(format!("{}: cannot draw: {e}", path.display())))?;
    write_png(path, buf, (w, h))
}

fn draw(
    buf: &mut [u8],
    size: (u32, u32),
    problem: &Problem,
    scene: &Scene,
    samples: &[Vec<f64>],
) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::with_buffer(buf, size).into_drawing_area();
    root.fill(&WHITE)?;
    let (cx, cy) = (size.0 as f64 / 2.0, size.1 as f64 / 2.0);
    let px = |p: [f64; 2]| ((cx + p[0] * SCALE) as i32, (cy - p[1] * SCALE) as i32);
    let poly = |pts: Vec<[f64; 2]>| pts.into_iter().map(px).collect::<Vec<_>>();
    let (tw, th) = (scene.table.size[0] / 2.0, scene.table.size[1] / 2.0);
    root.draw(&Polygon::new(
        poly(vec![[-tw, -th], [tw, -th], [tw, th], [-tw, th]]),
        RGBColor(235, 225, 205).filled(),
    ))?;
    for r in &scene.regions {
        let (x, y, a, b) = (r.center[0], r.center[1], r.size[0] / 2.0, r.size[1] / 2.0);
        root.draw(&Polygon::new(
            poly(vec![
                [x - a, y - b],
                [x + a, y - b],
                [x + a, y + b],
                [x - a, y + b],
            ]),
            RGBColor(170, 220, 170).filled(),
        ))?;
    }
    for (_, obstacles) in &scene.obstacles {
        for o in obstacles {
            let pose = Isometry3::new(
                Vector3::new(o.center[0], o.center[1], o.center[2]),
                Vector3::z() * o.yaw,
            );
            root.draw(&Polygon::new(
                poly(footprint(&pose, o.size)),
                RGBColor(90, 90, 90).filled(),
            ))?;
        }
    }
    for o in &scene.objects {
        root.draw(&Polygon::new(
            poly(footprint(&o.start, o.size)),
            BLUE.mix(0.6).filled(),
        ))?;
    }
    // (placement variable, grasp variable or none, object size)
    let mut placed = Vec::new();
    for c in &problem.constraints {
        if let ConstraintKind::Place { pose, object, .. } = &c.kind {
            let name = &problem.entities[*object].name;
            let Some(obj) = scene.object(name) else {
                continue;
            };
            let grasp = problem.constraints.iter().find_map(|g| match &g.kind {
                ConstraintKind::Grasp { rel, object: o } if o == object => Some(*rel),
                _ => None,
            });
            placed.push((*pose, grasp, obj.size));
        }
    }
    for x in samples {
        for &(pose, grasp, size) in &placed {
            let p = pose_of(x, problem, pose);
            root.draw(&Polygon::new(
                poly(footprint(&p, size)),
                RED.mix(0.35).filled(),
            ))?;
            if let Some(t) = grasp {
                let g = p * pose_of(x, problem, t).inverse();
                let c = g.translation.vector;
                // Fingers lie along the gripper's ±y axis.
                let y = g.rotation * Vector3::y() * 0.04;
                root.draw(&PathElement::new(
                    vec![px([c.x - y.x, c.y - y.y]), px([c.x + y.x, c.y + y.y])],
                    BLACK.stroke_width(2),
                ))?;
                root.draw(&Circle::new(px([c.x, c.y]), 3, BLACK.filled()))?;
            }
        }
    }
    root.present()?;
    Ok(())
}
