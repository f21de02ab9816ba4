//! Collision spheres of a robot: per link, spheres `[x, y, z, r]` in the link frame.
//!
//! Read from a YAML file beside the URDF (`panda.urdf` -> `panda.spheres.yaml`); GPU motion
//! planners model robots the same way because sphere distances are cheap and smooth.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::geometry::robot::Robot;
use crate::geometry::yaml::{parse_yaml, read_yaml, YamlError};

/// Why a sphere model could not be loaded.
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum SpheresError {
    /// Unreadable, or not `link name -> list of [x, y, z, r]` (file:line:column). The YAML
    /// error is part of the message, not a source, so it is not printed twice.
    #[error("sphere model {0} (expected: link name -> list of [x, y, z, r])")]
    Yaml(YamlError),
    #[error("sphere model {}: {message}", path.display())]
    Invalid { path: PathBuf, message: String },
    /// No file: `dgcs spheres URDF` writes one.
    #[error(
        "sphere model cannot read {}: no such file; `dgcs spheres {}` writes it from the \
         URDF's <collision> primitives",
        path.display(),
        urdf.display()
    )]
    Missing { path: PathBuf, urdf: PathBuf },
    #[error("sphere model {}: names link '{link}', which {} lacks", path.display(), urdf.display())]
    UnknownLink {
        path: PathBuf,
        link: String,
        urdf: PathBuf,
    },
    #[error("sphere model {}: declares no spheres", path.display())]
    Empty { path: PathBuf },
}

impl From<YamlError> for SpheresError {
    fn from(e: YamlError) -> Self {
        SpheresError::Yaml(e)
    }
}

/// One link's spheres: centre in the link frame and radius, metres.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkSpheres {
    pub link: String,
    pub spheres: Vec<[f64; 4]>,
}

/// The sphere model of one robot, links in the order of the robot's link list.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotSpheres {
    pub source: PathBuf,
    pub links: Vec<LinkSpheres>,
}

impl RobotSpheres {
    /// The sphere file that belongs to a URDF: same stem, extension `.spheres.yaml`.
    pub fn path_for_urdf(urdf: &Path) -> PathBuf {
        let stem = urdf
            .file_stem()
            .map_or_else(Default::default, |s| s.to_owned());
        let mut name = stem;
        name.push(".spheres.yaml");
        urdf.with_file_name(name)
    }

    /// Reads a sphere YAML file and checks it against the robot's links.
    pub fn from_yaml_file(path: &Path, robot: &Robot) -> Result<RobotSpheres, SpheresError> {
        if matches!(path.try_exists(), Ok(false)) {
            return Err(SpheresError::Missing {
                path: path.to_path_buf(),
                urdf: robot.source.clone(),
            });
        }
        let map = read_yaml(path)?;
        Self::from_map(map, path, robot)
    }

    /// Parses sphere YAML text; `path` only names the source in errors.
    pub fn from_yaml_str(
        text: &str,
        path: &Path,
        robot: &Robot,
    ) -> Result<RobotSpheres, SpheresError> {
        let map = parse_yaml(text, path)?;
        Self::from_map(map, path, robot)
    }

    fn from_map(
        map: BTreeMap<String, Vec<[f64; 4]>>,
        path: &Path,
        robot: &Robot,
    ) -> Result<RobotSpheres, SpheresError> {
        let invalid = |message: String| SpheresError::Invalid {
            path: path.to_path_buf(),
            message,
        };
        let mut links = Vec::new();
        for (name, spheres) in map {
            if robot.link_index(&name).is_none() {
                return Err(invalid(format!(
                    "link '{name}' is not a link of robot '{}' ({})",
                    robot.name,
                    robot.source.display()
                )));
            }
            for (i, s) in spheres.iter().enumerate() {
                if s.iter().any(|v| !v.is_finite()) || s[3] <= 0.0 {
                    return Err(invalid(format!(
                        "link '{name}', sphere {i}: expected finite [x, y, z, r] with r > 0, got {s:?}"
                    )));
                }
            }
            if !spheres.is_empty() {
                links.push(LinkSpheres {
                    link: name,
                    spheres,
                });
            }
        }
        links.sort_by_key(|l| robot.link_index(&l.link));
        Ok(RobotSpheres {
            source: path.to_path_buf(),
            links,
        })
    }

    pub fn sphere_count(&self) -> usize {
        self.links.iter().map(|l| l.spheres.len()).sum()
    }
}
