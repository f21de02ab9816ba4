//! Speed of the per-scene geometry: drawing a scene, rendering its image, the exact
//! collision check of an arm configuration against the obstacles and the table, and the
//! top-down picture.

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use dgcs::check::problem::VarType;
use dgcs::geometry::collision::{
    exact_signed_distance, scene_obstacle_shapes, table_shape, RobotGeometry,
};
use dgcs::geometry::distribution::SceneDistribution;
use dgcs::geometry::image::{render_image_into, IMAGE_LEN};
use dgcs::geometry::robot::Robot;
use dgcs::picture::render_topdown;

fn geometry(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("problems");
    let d = SceneDistribution::from_yaml_file(&root.join("pick_place.scene.yaml")).unwrap();
    let mut n = 0;
    c.bench_function("generate pick_place scene", |b| {
        b.iter(|| {
            n += 1;
            black_box(d.generate(n).unwrap())
        })
    });

    let scene = d.generate(1).unwrap();
    let mut image = vec![0.0f32; IMAGE_LEN];
    c.bench_function("render 4x64x128 image", |b| {
        b.iter(|| render_image_into(black_box(&scene), &mut image))
    });

    let robot = Robot::from_urdf_file(&root.join("panda/panda.urdf")).unwrap();
    let mut arm = RobotGeometry::new(&robot);
    let base = scene.robot_base("panda").unwrap().isometry();
    let mut world = scene_obstacle_shapes(&scene);
    world.push(table_shape(&scene.table));
    let q = [0.3, 0.4, -0.2, -2.0, 0.1, 2.3, 0.7];
    let mut shapes = Vec::new();
    c.bench_function("exact distance arm vs obstacles and table", |b| {
        b.iter(|| {
            arm.place_into(black_box(&q), &base, &mut shapes);
            black_box(exact_signed_distance(&shapes, &world))
        })
    });

    // the top-down picture with 10 overlaid assignments (objects, arms, grippers)
    let plan = dgcs::compile_file(&root.join("pick_place.cg")).unwrap();
    let problem = &plan.problem;
    let mut x = vec![0.0; problem.dim()];
    for v in &problem.variables {
        match v.ty {
            VarType::Se3 => {
                x[v.offset..v.offset + 7].copy_from_slice(&[0.1, 0.0, 0.03, 1.0, 0.0, 0.0, 0.0])
            }
            VarType::Joints { .. } => x[v.offset..v.offset + 7].copy_from_slice(&q),
            _ => {}
        }
    }
    let samples = vec![x; 10];
    let robots = [robot];
    c.bench_function("render top-down picture with 10 assignments", |b| {
        b.iter(|| black_box(render_topdown(&scene, problem, &robots, &samples).unwrap()))
    });
}

criterion_group!(benches, geometry);
criterion_main!(benches);
