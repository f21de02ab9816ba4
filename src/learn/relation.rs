//! How far a relative module's sampled relations lie from those of the data: what
//! `relative_critic: auto` measures to choose the critic of such a module.
//!
//! A relative output (a second grasp of an object, generated relative to the first) holds a
//! few near-fixed relations Δ = output · given⁻¹ in the data, e.g. the two half turns
//! between two grasps. With the absolute critic a generator may settle between two of them
//! (the relay's third grasp: a valid grasp, but no relation the rest of the chain admits);
//! with the Δ critic it may spread over the arc between them (Handover's `tr | tl`). Each
//! failure shows as sampled relations far from every relation in the data.

use nalgebra::{Quaternion, UnitQuaternion};
use serde::{Deserialize, Serialize};

use super::config::RelativeCritic;
use super::spec::FactorSpec;

/// Above this median angle (radians, 20°) between a sampled relation and the nearest one in
/// the data, a module trained with the absolute critic is trained again with the Δ critic.
/// The relay's averaged grasp sat 90° from either relation (a half turn about an axis 45°
/// from each of theirs); modules that keep the data's relations sit within a few degrees.
pub const SPREAD_LIMIT: f64 = 0.35;

/// The critic kept for one module under `relative_critic: auto`, and the spreads
/// ([`relation_spread`]) that chose it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CriticChoice {
    pub critic: RelativeCritic,
    /// Spread of the module trained with the absolute critic (radians).
    pub absolute: f64,
    /// Spread of the module trained again with the Δ critic (None: not needed).
    pub delta: Option<f64>,
}

impl CriticChoice {
    /// The choice once the absolute module's spread is known, and whether it needs the Δ
    /// critic tried.
    pub fn after_absolute(spread: f64) -> (CriticChoice, bool) {
        let choice = CriticChoice {
            critic: RelativeCritic::Absolute,
            absolute: spread,
            delta: None,
        };
        (choice, spread > SPREAD_LIMIT)
    }

    /// One line for the training report, e.g. `critic Δ: sampled relations 89° from the
    /// data's with the absolute critic, 5° with the Δ critic`.
    pub fn describe(&self) -> String {
        let kept = match self.critic {
            RelativeCritic::Delta => "Δ",
            _ => "absolute",
        };
        let delta = self.delta.map_or(String::new(), |d| {
            format!(", {:.0}° with the Δ critic", d.to_degrees())
        });
        format!(
            "critic {kept}: sampled relations {:.0}° from the data's with the absolute critic{delta}",
            self.absolute.to_degrees()
        )
    }

    /// Records the Δ module's spread; returns whether it is kept (strictly closer).
    pub fn with_delta(&mut self, spread: f64) -> bool {
        self.delta = Some(spread);
        let keep = spread < self.absolute;
        if keep {
            self.critic = RelativeCritic::Delta;
        }
        keep
    }
}

/// The rotation of each relative output's relation in row `x` (a full row of x).
fn relation_rotations(f: &FactorSpec, x: &[f64]) -> Option<Vec<UnitQuaternion<f64>>> {
    f.relative
        .iter()
        .map(|r| {
            let d = super::dataset::relative_pose(
                x,
                f.outputs[r.output].offset,
                f.given[r.given].offset,
            )?;
            Some(UnitQuaternion::from_quaternion(Quaternion::new(
                d[3], d[4], d[5], d[6],
            )))
        })
        .collect()
}

/// The median, over `samples` (rows of x whose outputs of `f` were sampled), of the angle
/// from each sample's relation to the nearest relation among the rows of `data`; the
/// largest over `f`'s relative outputs. None when `f` has no relative output or either set
/// is empty.
pub fn relation_spread(f: &FactorSpec, samples: &[Vec<f64>], data: &[Vec<f64>]) -> Option<f64> {
    if f.relative.is_empty() {
        return None;
    }
    let of = |rows: &[Vec<f64>]| -> Vec<Vec<UnitQuaternion<f64>>> {
        rows.iter()
            .filter_map(|x| relation_rotations(f, x))
            .collect()
    };
    let (sampled, known) = (of(samples), of(data));
    if sampled.is_empty() || known.is_empty() {
        return None;
    }
    (0..f.relative.len())
        .map(|k| {
            let mut nearest: Vec<f64> = sampled
                .iter()
                .map(|s| {
                    known
                        .iter()
                        .map(|d| s[k].angle_to(&d[k]))
                        .fold(f64::INFINITY, f64::min)
                })
                .collect();
            nearest.sort_by(f64::total_cmp);
            nearest[nearest.len() / 2]
        })
        .reduce(f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::spec::{Relative, Slot, SlotKind};
    use nalgebra::{Isometry3, Translation3, Unit, Vector3};

    fn slot(name: &str, offset: usize) -> Slot {
        Slot {
            name: name.into(),
            kind: SlotKind::Se3,
            offset,
            dim: 7,
        }
    }

    /// A factor with one SE3 output at x[7..14], relative to the SE3 given at x[0..7] when
    /// `relative`.
    fn factor(relative: bool) -> FactorSpec {
        FactorSpec {
            name: "tb|ta".into(),
            outputs: vec![slot("tb", 7)],
            given: vec![slot("ta", 0)],
            channels: vec![],
            constraints: vec![],
            targets: vec![],
            view: Default::default(),
            relative: match relative {
                true => vec![Relative {
                    output: 0,
                    given: 0,
                }],
                false => vec![],
            },
        }
    }

    /// A row of x: the given grasp `g`, and the output `d · g`.
    fn row(g: Isometry3<f64>, d: UnitQuaternion<f64>) -> Vec<f64> {
        let out = Isometry3::from_parts(Translation3::identity(), d) * g;
        let pose = |p: Isometry3<f64>| {
            let (t, q) = (p.translation.vector, p.rotation);
            vec![t.x, t.y, t.z, q.w, q.i, q.j, q.k]
        };
        [pose(g), pose(out)].concat()
    }

    fn half_turn(axis: Vector3<f64>) -> UnitQuaternion<f64> {
        UnitQuaternion::from_axis_angle(&Unit::new_normalize(axis), std::f64::consts::PI)
    }

    fn given(k: usize) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.01 * k as f64, 0.0, 0.1),
            UnitQuaternion::from_euler_angles(0.1 * k as f64, -0.2, 0.3 * k as f64),
        )
    }

    #[test]
    fn an_average_of_two_relations_is_far_and_either_one_is_near() {
        let f = factor(true);
        let (a, b) = (
            half_turn(Vector3::new(1.0, 1.0, 0.0)),
            half_turn(Vector3::new(1.0, -1.0, 0.0)),
        );
        let data: Vec<Vec<f64>> = (0..20)
            .map(|k| row(given(k), if k % 2 == 0 { a } else { b }))
            .collect();
        let between = half_turn(Vector3::new(0.0, 1.0, 0.0));
        let averaged: Vec<Vec<f64>> = (0..9).map(|k| row(given(k + 30), between)).collect();
        let spread = relation_spread(&f, &averaged, &data).unwrap();
        assert!(
            (spread - std::f64::consts::FRAC_PI_2).abs() < 1e-9,
            "{spread}"
        );
        let on_one: Vec<Vec<f64>> = (0..9).map(|k| row(given(k + 30), a)).collect();
        assert!(relation_spread(&f, &on_one, &data).unwrap() < 1e-9);
        // the median: a few samples off the relations do not count
        let mostly: Vec<Vec<f64>> = (0..9)
            .map(|k| row(given(k + 30), if k < 3 { between } else { b }))
            .collect();
        assert!(relation_spread(&f, &mostly, &data).unwrap() < 1e-9);
    }

    #[test]
    fn the_delta_critic_is_tried_above_the_limit_and_kept_only_if_closer() {
        let (c, try_delta) = CriticChoice::after_absolute(0.1);
        assert!(!try_delta);
        assert_eq!(c.critic, RelativeCritic::Absolute);
        let (mut c, try_delta) = CriticChoice::after_absolute(1.2);
        assert!(try_delta);
        assert!(!c.with_delta(1.3));
        assert_eq!(c.critic, RelativeCritic::Absolute);
        assert!(c.with_delta(0.05));
        assert_eq!(c.critic, RelativeCritic::Delta);
        assert_eq!(c.delta, Some(0.05));
        assert_eq!(
            c.describe(),
            "critic Δ: sampled relations 69° from the data's with the absolute critic, 3° with \
             the Δ critic"
        );
        let x = row(given(1), half_turn(Vector3::x()));
        assert_eq!(
            relation_spread(
                &factor(false),
                std::slice::from_ref(&x),
                std::slice::from_ref(&x)
            ),
            None
        );
    }
}
