//! A scene bound to a problem: each entity and fixed robot base the features read is found
//! once per scene, so evaluation reads τ by entity index, never by name.

use std::borrow::Cow;

use nalgebra::Isometry3;

use crate::check::problem::{EntityId, EntityKind, Problem, RobotId};
use crate::geometry::scene::{Obstacle, Rect, Scene, SceneObject};

use super::kin::planar_isometry;

/// Where one of the problem's entities sits in the scene's lists.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Place {
    Object(usize),
    Region(usize),
    BaseArea(usize),
    Obstacles(usize),
    /// The table: every scene has it.
    Table,
    /// An entity the scene lacks (its rows read NaN; [`super::Features::check_scene`]
    /// reports it).
    None,
}

/// Position of `name` among `names`.
fn index_of<'s>(mut names: impl Iterator<Item = &'s String>, name: &str) -> Option<usize> {
    names.position(|n| n == name)
}

/// A scene with the problem's entities and fixed robot bases resolved
/// ([`super::Features::bind`]); it borrows the scene or owns a copy
/// ([`BoundScene::into_owned`]).
#[derive(Debug, Clone)]
pub struct BoundScene<'a> {
    scene: Cow<'a, Scene>,
    places: Vec<Place>,
    /// Per robot: its root's pose for a fixed-base robot the scene places, else `None`.
    bases: Vec<Option<Isometry3<f64>>>,
}

impl<'a> BoundScene<'a> {
    pub(crate) fn new(problem: &Problem, scene: &'a Scene) -> BoundScene<'a> {
        let places = problem
            .entities
            .iter()
            .map(|e| {
                let found = match e.kind {
                    EntityKind::Object => {
                        index_of(scene.objects.iter().map(|o| &o.name), &e.name).map(Place::Object)
                    }
                    EntityKind::Region => {
                        index_of(scene.regions.iter().map(|r| &r.name), &e.name).map(Place::Region)
                    }
                    EntityKind::BaseArea => {
                        index_of(scene.base_areas.iter().map(|r| &r.name), &e.name)
                            .map(Place::BaseArea)
                    }
                    EntityKind::Obstacles => {
                        index_of(scene.obstacles.iter().map(|o| &o.0), &e.name)
                            .map(Place::Obstacles)
                    }
                    EntityKind::Table => Some(Place::Table),
                };
                found.unwrap_or(Place::None)
            })
            .collect();
        let bases = problem
            .robots
            .iter()
            .map(|r| {
                let b = scene.robot_base(&r.name).filter(|_| !r.mobile)?;
                Some(planar_isometry(b.pose[0], b.pose[1], b.pose[2], b.z))
            })
            .collect();
        BoundScene {
            scene: Cow::Borrowed(scene),
            places,
            bases,
        }
    }

    /// Binds `scene` in place of the current one, reusing this binding's memory (the
    /// projection's per-scene step).
    pub(crate) fn rebind(&mut self, problem: &Problem, scene: &Scene) {
        let fresh = BoundScene::new(problem, scene);
        self.scene.to_mut().clone_from(scene);
        self.places.clone_from(&fresh.places);
        self.bases.clone_from(&fresh.bases);
    }

    /// The same binding with its own copy of the scene.
    pub fn into_owned(self) -> BoundScene<'static> {
        BoundScene {
            scene: Cow::Owned(self.scene.into_owned()),
            places: self.places,
            bases: self.bases,
        }
    }

    /// Whether the scene holds entity `e`.
    pub(crate) fn holds(&self, e: EntityId) -> bool {
        self.places.get(e).is_some_and(|p| *p != Place::None)
    }

    /// The scene itself.
    pub fn scene(&self) -> &Scene {
        &self.scene
    }

    /// Object `e`; `None` when the scene lacks it.
    pub(crate) fn object(&self, e: EntityId) -> Option<&SceneObject> {
        match self.places.get(e)? {
            Place::Object(i) => self.scene.objects.get(*i),
            _ => None,
        }
    }

    /// Region or base area `e`; `None` when the scene lacks it.
    pub(crate) fn rect(&self, e: EntityId) -> Option<&Rect> {
        match self.places.get(e)? {
            Place::Region(i) => self.scene.regions.get(*i),
            Place::BaseArea(i) => self.scene.base_areas.get(*i),
            _ => None,
        }
    }

    /// The boxes of obstacle set `e` (none when the scene has no such set).
    pub(crate) fn obstacles(&self, e: EntityId) -> &[Obstacle] {
        match self.places.get(e) {
            Some(Place::Obstacles(i)) => self.scene.obstacles.get(*i).map_or(&[], |o| &o.1),
            _ => &[],
        }
    }

    /// Where fixed-base robot `r`'s root stands; `None` for a mobile robot or when the
    /// scene lacks its base.
    pub(crate) fn fixed_base(&self, r: RobotId) -> Option<Isometry3<f64>> {
        self.bases.get(r).copied().flatten()
    }
}
