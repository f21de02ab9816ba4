use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::check::{jacobian_error, random_assignment};
use super::fixtures;
use super::*;

fn pick_place() -> Features {
    Features::load(&fixtures::pick_place_problem()).expect("pick-and-place features")
}

#[test]
fn jacobians_match_finite_differences() {
    let scene = fixtures::scene();
    for f in [pick_place(), Features::load(&fixtures::assembly_problem()).unwrap()] {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..20 {
            let x = random_assignment(&f, &mut rng);
            for c in f.all() {
                let err = jacobian_error(&f, c, &x, &scene);
                assert!(err < 1e-5, "{}: jacobian error {err}", f.problem().constraints[c].name);
            }
        }
    }
}
