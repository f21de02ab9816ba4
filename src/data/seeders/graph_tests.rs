//! The Rand seeder's graph-derived references on shipped and gallery problems.
use super::*;

/// Loads a problem by its path from the repository root (or an absolute path).
fn load(
    file: impl AsRef<std::path::Path>,
) -> (
    crate::graph::Plan,
    RandSeeder,
    crate::geometry::distribution::SceneDistribution,
) {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let plan = crate::compile_file(&root.join(file)).expect("compiles");
    let dist =
        crate::geometry::distribution::SceneDistribution::from_yaml_file(&plan.problem.scene)
            .expect("scene distribution");
    let features = crate::features::Features::load(&plan.problem).expect("features load");
    let seeder = RandSeeder::new(&features);
    (plan, seeder, dist)
}

fn var(plan: &crate::graph::Plan, name: &str) -> VarId {
    plan.problem.variable(name).expect("variable")
}

#[test]
fn the_hand_geometry_comes_from_the_urdf() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let robot = Robot::from_urdf_file(&root.join("problems/panda/panda.urdf")).unwrap();
    let tcp = robot.link_index("panda_hand_tcp").unwrap();
    let hand = robot.gripper(tcp);
    // the finger frames stand 4 cm either side of the TCP's y axis
    assert!((hand.opening.unwrap() - 0.08).abs() < 1e-9, "{hand:?}");
    assert!(
        (hand.fingers.unwrap().y.abs() - 1.0).abs() < 1e-9,
        "{hand:?}"
    );
    assert_eq!(hand.approach, Vector3::z());
    // hand box, two finger boxes and the flange cylinder, rigid with the TCP
    assert_eq!(hand.shapes.len(), 4);
}

#[test]
fn fixed_handover_references_lie_where_both_arms_reach_and_the_hands_face_each_other() {
    let (plan, seeder, dist) = load("problems/gallery/fixed_handover.cg");
    let problem = &plan.problem;
    let (h, tl, tr, p) = (
        var(&plan, "h"),
        var(&plan, "tl"),
        var(&plan, "tr"),
        var(&plan, "p"),
    );
    let Draw::Held { holders, .. } = &seeder.draws[h].1 else {
        panic!("h is held: {:?}", seeder.draws[h].1)
    };
    assert_eq!(holders.len(), 2);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let mut x = vec![0.0; problem.dim()];
    let pose = |x: &[f64], v: VarId| read_pose(&x[seeder.draws[v].0..]).unwrap();
    let mut opposite = 0;
    for n in 0..20 {
        let scene = dist.generate(n).expect("scene");
        seeder.draw(&scene, &mut rng, &mut x);
        let (hp, tlp, trp, pp) = (pose(&x, h), pose(&x, tl), pose(&x, tr), pose(&x, p));
        let box_size = scene.object("box").unwrap().size;
        // h: where both arms' reach clouds have a point, over the `in_the_air` bound
        for hold in holders {
            assert!(
                seeder.reaches(
                    hold.arm,
                    &hold.mount,
                    &scene,
                    &hp.translation.vector,
                    &|_| true,
                    1
                ),
                "scene {n}: {hp:?} out of {:?}'s reach",
                hold.mount
            );
        }
        assert!(
            hp.translation.z >= box_size[2] / 2.0 + 0.1,
            "scene {n}: {hp:?}"
        );
        // the first hand picks from above
        let start = scene.object("box").unwrap().start;
        assert!(
            ((start * tlp.inverse()).rotation * Vector3::z()).z < -0.99,
            "scene {n}"
        );
        // the second grasp is not the first's rotation: its approach (in the box
        // frame) is opposite or perpendicular, and the two hands clear each other
        let (a1, a2) = (
            tlp.rotation.inverse() * Vector3::z(),
            trp.rotation.inverse() * Vector3::z(),
        );
        let d = a1.dot(&a2);
        assert!(d < -0.99 || d.abs() < 0.01, "scene {n}: {a1:?} {a2:?}");
        opposite += (d < -0.99) as usize;
        let hand = &seeder.arms[0].hand;
        let nominal =
            |t: &Isometry3<f64>| Isometry3::from_parts(Translation3::identity(), t.rotation);
        assert!(
            hands_clear(hand, &nominal(&tlp), hand, &nominal(&trp)),
            "scene {n}"
        );
        // the right hand puts the box down approaching from above
        assert!(
            ((pp * trp.inverse()).rotation * Vector3::z()).z < -0.99,
            "scene {n}"
        );
    }
    assert!(opposite >= 10, "{opposite} of 20 opposite");
}

#[test]
fn pick_place_places_upright_and_grasps_from_above_at_both_holds() {
    let (plan, seeder, dist) = load("problems/pick_place.cg");
    let (p, t) = (var(&plan, "p"), var(&plan, "t"));
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut x = vec![0.0; plan.problem.dim()];
    for n in 0..20 {
        let scene = dist.generate(n).expect("scene");
        seeder.draw(&scene, &mut rng, &mut x);
        let pp = read_pose(&x[seeder.draws[p].0..]).unwrap();
        let tp = read_pose(&x[seeder.draws[t].0..]).unwrap();
        assert!((pp.rotation * Vector3::z()).z > 0.999, "scene {n}");
        let start = scene.object("box").unwrap().start;
        for at in [start, pp] {
            assert!(
                ((at * tp.inverse()).rotation * Vector3::z()).z < -0.99,
                "scene {n}"
            );
        }
        // centred between the fingers (the tool frame's y)
        assert!(tp.translation.y.abs() < 1e-12);
    }
}

#[test]
fn an_inequality_on_a_held_pose_is_respected() {
    // handover: `in_the_air: h.z >= box.size.z / 2 + 10 cm`
    let (plan, seeder, dist) = load("problems/handover.cg");
    let h = var(&plan, "h");
    let Draw::Held { checks, .. } = &seeder.draws[h].1 else {
        panic!("h is held")
    };
    let names: Vec<&str> = checks
        .iter()
        .map(|&c| plan.problem.constraints[c].name.as_str())
        .collect();
    assert!(names.contains(&"in_the_air"), "{names:?}");
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut x = vec![0.0; plan.problem.dim()];
    for n in 0..20 {
        let scene = dist.generate(n).expect("scene");
        seeder.draw(&scene, &mut rng, &mut x);
        let z = x[seeder.draws[h].0 + 2];
        assert!(
            z >= scene.object("box").unwrap().size[2] / 2.0 + 0.1,
            "scene {n}: {z}"
        );
    }
}

/// `place(box_a at p, on = box_b)`: the reference rests box_a, upright, inside the top face
/// of box_b at its start pose, whatever box_b's yaw.
#[test]
fn stack_references_rest_on_the_supporting_box_top() {
    let (plan, seeder, dist) = load("problems/gallery/stack.cg");
    let p = var(&plan, "p");
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut x = vec![0.0; plan.problem.dim()];
    let mut turned = 0;
    for n in 0..20 {
        let scene = dist.generate(n).expect("scene");
        seeder.draw(&scene, &mut rng, &mut x);
        let pose = read_pose(&x[seeder.draws[p].0..]).unwrap();
        let (a, b) = (
            scene.object("box_a").unwrap(),
            scene.object("box_b").unwrap(),
        );
        let local = b
            .start
            .inverse_transform_point(&pose.translation.vector.into());
        assert!(
            local.x.abs() <= b.size[0] / 2.0 + 1e-9,
            "scene {n}: {local:?}"
        );
        assert!(
            local.y.abs() <= b.size[1] / 2.0 + 1e-9,
            "scene {n}: {local:?}"
        );
        assert!(
            (local.z - (b.size[2] + a.size[2]) / 2.0).abs() < 1e-9,
            "scene {n}: {local:?}"
        );
        // upright: box_a's z axis is vertical
        assert!((pose.rotation * Vector3::z()).z.abs() > 1.0 - 1e-9);
        if b.start.rotation.angle() > 0.1 {
            turned += 1;
        }
    }
    assert!(turned > 0, "no scene turns box_b: the test shows nothing");
}

/// `place(box_a at pa, on = box_b at pb)`: the reference of pa is drawn after pb and rests
/// box_a inside box_b's top face at pb's current value: in a full draw, and when only pa is
/// drawn with pb already in x (as the sequential sampler does), tilted and far from the
/// start included.
#[test]
fn tower_references_rest_on_the_supporting_box_where_it_was_moved() {
    let (plan, seeder, dist) = load("problems/gallery/tower.cg");
    let (pa, pb) = (var(&plan, "pa"), var(&plan, "pb"));
    assert!(seeder.rank[pb] < seeder.rank[pa]);
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut x = vec![0.0; plan.problem.dim()];
    let tilted = Isometry3::new(Vector3::new(-0.1, 0.05, 0.2), Vector3::new(0.3, -0.2, 2.0));
    let on_top = |x: &[f64], scene: &Scene, support: &Isometry3<f64>| {
        let pose = read_pose(&x[seeder.draws[pa].0..]).unwrap();
        let (a, b) = (
            scene.object("box_a").unwrap(),
            scene.object("box_b").unwrap(),
        );
        let local = support.inverse_transform_point(&pose.translation.vector.into());
        assert!(local.x.abs() <= b.size[0] / 2.0 + 1e-9, "{local:?}");
        assert!(local.y.abs() <= b.size[1] / 2.0 + 1e-9, "{local:?}");
        assert!(
            (local.z - (b.size[2] + a.size[2]) / 2.0).abs() < 1e-9,
            "{local:?}"
        );
        // box_a's z axis along box_b's: standing on its top face
        let (za, zb) = (
            pose.rotation * Vector3::z(),
            support.rotation * Vector3::z(),
        );
        assert!(za.dot(&zb).abs() > 1.0 - 1e-9, "{za:?} {zb:?}");
    };
    for n in 0..10 {
        let scene = dist.generate(n).expect("scene");
        seeder.draw(&scene, &mut rng, &mut x);
        let at_pb = read_pose(&x[seeder.draws[pb].0..]).unwrap();
        on_top(&x, &scene, &at_pb);
        let start = scene.object("box_b").unwrap().start;
        assert!((at_pb.translation.vector - start.translation.vector).norm() > 0.05);
        // pb fixed earlier, only pa drawn
        write_pose(&tilted, &mut x[seeder.draws[pb].0..]);
        seeder.seed_variables(&[pa], &scene, &mut rng, &mut x);
        on_top(&x, &scene, &tilted);
    }
}

/// `face = +y`: the reference rests the box on a y face, at half its y size above the table.
#[test]
fn a_side_face_placement_is_drawn_lying_on_that_face() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(root.join("problems/pick_place.cg"))
        .unwrap()
        .replace("place(box at p, goal)", "place(box at p, goal, face = +y)");
    assert!(
        text.contains("face = +y"),
        "pick_place.cg changed its place line"
    );
    std::fs::write(dir.path().join("side.cg"), text).unwrap();
    std::fs::copy(
        root.join("problems/pick_place.scene.yaml"),
        dir.path().join("pick_place.scene.yaml"),
    )
    .unwrap();
    std::os::unix::fs::symlink(root.join("problems/panda"), dir.path().join("panda")).unwrap();
    let (plan, seeder, dist) = load(dir.path().join("side.cg"));
    let p = var(&plan, "p");
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let mut x = vec![0.0; plan.problem.dim()];
    for n in 0..10 {
        let scene = dist.generate(n).expect("scene");
        seeder.draw(&scene, &mut rng, &mut x);
        let pose = read_pose(&x[seeder.draws[p].0..]).unwrap();
        let size = scene.object("box").unwrap().size;
        assert!(
            (pose.translation.z - size[1] / 2.0).abs() < 1e-9,
            "{pose:?}"
        );
        // the box's y axis is vertical: one of the y faces is down
        assert!(
            (pose.rotation * Vector3::y()).z.abs() > 1.0 - 1e-9,
            "{pose:?}"
        );
    }
}

/// drop's `release: above(box at p, goal, clearance = 10 cm, margin = 1 cm)` is checked on
/// the held pose p by the features' own definition, so Rand's p lies over the goal.
#[test]
fn a_held_pose_meets_the_above_constraint_on_it() {
    let (plan, seeder, dist) = load("problems/gallery/drop.cg");
    let p = var(&plan, "p");
    let release = plan
        .problem
        .constraints
        .iter()
        .position(|c| c.name == "release")
        .expect("release");
    let Draw::Held { checks, .. } = &seeder.draws[p].1 else {
        panic!("p is held")
    };
    assert!(checks.contains(&release), "{checks:?}");
    let features = crate::features::Features::load(&plan.problem).expect("features");
    let mut ws = features.workspace();
    let mut phi = vec![0.0; features.rows(release).len()];
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let mut x = vec![0.0; plan.problem.dim()];
    let mut over = 0;
    for n in 0..20 {
        let scene = dist.generate(n).expect("scene");
        seeder.draw(&scene, &mut rng, &mut x);
        features.eval(
            &[release],
            &x,
            &features.bind(&scene),
            &mut ws,
            &mut phi,
            None,
        );
        over += phi.iter().all(|&v| v <= 0.0) as usize;
    }
    assert!(over >= 18, "{over} of 20 over the goal");
}

/// The box's axis the fingers close along, in its frame (0: x, 1: y, 2: z), for the grasp
/// reference `t` (the box in the tool frame; the Panda's fingers lie along the tool's y).
fn finger_axis(t: &Isometry3<f64>) -> usize {
    let f = t.rotation.inverse() * Vector3::y();
    (0..3)
        .max_by(|&a, &b| f[a].abs().total_cmp(&f[b].abs()))
        .unwrap()
}

#[test]
fn a_grasp_whose_hand_would_hit_an_obstacle_at_the_pick_is_not_drawn() {
    let (plan, seeder, dist) = load("problems/pick_place.cg");
    let t = var(&plan, "t");
    let mut scene = dist.generate(3).expect("scene");
    let start = scene.object("box").unwrap().start;
    let size = scene.object("box").unwrap().size;
    let draw_axes = |scene: &Scene| {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut x = vec![0.0; plan.problem.dim()];
        let mut axes = [0usize; 3];
        for _ in 0..40 {
            seeder.draw(scene, &mut rng, &mut x);
            axes[finger_axis(&read_pose(&x[seeder.draws[t].0..]).unwrap())] += 1;
        }
        axes
    };
    // nothing near the box: the fingers close along either horizontal axis
    scene.obstacles[0].1.clear();
    let free = draw_axes(&scene);
    assert!(free[0] > 5 && free[1] > 5, "{free:?}");
    // a tall block 4 cm beside the box's +x face: a hand whose fingers close along x
    // (its body reaches 10 cm along them) would hit it, one closing along y clears it
    let yaw = start.rotation.euler_angles().2;
    let d = start.rotation * Vector3::x() * (size[0] / 2.0 + 0.04 + 0.03);
    let c = start.translation.vector + d;
    scene.obstacles[0].1.push(crate::geometry::scene::Obstacle {
        center: [c.x, c.y, 0.1],
        size: [0.06, 0.06, 0.2],
        yaw,
    });
    let blocked = draw_axes(&scene);
    assert_eq!(blocked, [0, 40, 0], "free: {free:?}");
}

/// An object the pick's `collision_free` names at its start (stack: `box_b`) blocks grasps
/// like an obstacle does.
#[test]
fn a_grasp_whose_hand_would_hit_a_standing_object_is_not_drawn() {
    let (plan, seeder, dist) = load("problems/gallery/stack.cg");
    let t = var(&plan, "t");
    let mut scene = dist.generate(3).expect("scene");
    scene.obstacles[0].1.clear();
    let a = scene.object("box_a").unwrap().clone();
    // box_b 5 mm beside box_a's +x face, turned with it
    let b = scene
        .objects
        .iter_mut()
        .find(|o| o.name == "box_b")
        .unwrap();
    let d = a.start.rotation * Vector3::x() * (a.size[0] / 2.0 + 0.005 + b.size[0] / 2.0);
    b.start = Isometry3::from_parts(
        Translation3::from(
            a.start.translation.vector + d + Vector3::z() * (b.size[2] - a.size[2]) / 2.0,
        ),
        a.start.rotation,
    );
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let mut x = vec![0.0; plan.problem.dim()];
    let mut axes = [0usize; 3];
    for _ in 0..40 {
        seeder.draw(&scene, &mut rng, &mut x);
        axes[finger_axis(&read_pose(&x[seeder.draws[t].0..]).unwrap())] += 1;
    }
    assert_eq!(axes, [0, 40, 0]);
}

/// The grasp check rejects a seed whose grasp puts the hand into an obstacle at the pick and
/// passes the same seed with the grasp turned a quarter about the box's vertical axis; the
/// checked seeder draws again until a seed passes, and hands out its last draw unchecked.
#[test]
fn the_grasp_check_rejects_a_hand_in_an_obstacle_and_draws_again() {
    let (plan, seeder, dist) = load("problems/pick_place.cg");
    let t = seeder.draws[var(&plan, "t")].0;
    let mut scene = dist.generate(3).expect("scene");
    scene.obstacles[0].1.clear();
    let start = scene.object("box").unwrap().start;
    let size = scene.object("box").unwrap().size;
    // the block of the test above: fingers closing along the box's x axis hit it
    let c = start.translation.vector + start.rotation * Vector3::x() * (size[0] / 2.0 + 0.07);
    scene.obstacles[0].1.push(crate::geometry::scene::Obstacle {
        center: [c.x, c.y, 0.1],
        size: [0.06, 0.06, 0.2],
        yaw: start.rotation.euler_angles().2,
    });
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let mut clear = vec![0.0; plan.problem.dim()];
    seeder.draw(&scene, &mut rng, &mut clear);
    assert_eq!(finger_axis(&read_pose(&clear[t..]).unwrap()), 1);
    assert!(seeder.grasps_clear(&scene, &clear));
    let mut blocked = clear.clone();
    let g = read_pose(&clear[t..]).unwrap();
    let turned =
        g * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2);
    let q = turned.rotation.quaternion();
    blocked[t + 3..t + 7].copy_from_slice(&[q.w, q.i, q.j, q.k]);
    assert_eq!(finger_axis(&turned), 0);
    assert!(!seeder.grasps_clear(&scene, &blocked));

    /// Hands out its seeds in turn.
    struct Fixed(Vec<Vec<f64>>, usize);
    impl Seeder for Fixed {
        fn seed(
            &mut self,
            _: &Scene,
            _: &mut ChaCha8Rng,
            out: &mut [f64],
        ) -> Result<(), SeedError> {
            out.copy_from_slice(&self.0[self.1 % self.0.len()]);
            self.1 += 1;
            Ok(())
        }
    }
    let mut out = vec![0.0; plan.problem.dim()];
    let inner = Fixed(vec![blocked.clone(), blocked.clone(), clear.clone()], 0);
    let mut checked = GraspChecked::new(inner, seeder.clone());
    checked.seed(&scene, &mut rng, &mut out).unwrap();
    assert_eq!(out, clear);
    assert_eq!((checked.drawn, checked.rejected), (3, 2));
    let mut hopeless = GraspChecked::new(Fixed(vec![blocked.clone()], 0), seeder.clone());
    hopeless.seed(&scene, &mut rng, &mut out).unwrap();
    assert_eq!(out, blocked);
    assert_eq!(
        (hopeless.drawn, hopeless.rejected),
        (GRASP_CHECK_DRAWS, GRASP_CHECK_DRAWS - 1)
    );
}
