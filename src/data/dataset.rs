//! The on-disk dataset: `meta.json` (what it was made for) and `scenes.jsonl` (one complete
//! line per finished scene with all its solutions). Format in docs/data.md.
//!
//! Lines are appended whole and synced, so a killed run leaves at most a torn last line;
//! the loader ignores it and the writer cuts it off before appending again.

use std::collections::BTreeSet;
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::check::problem::Problem;
use crate::geometry::scene::Scene;
use crate::graph::Plan;

/// First scene number of the evaluation split; training scenes are numbered below it.
pub const EVALUATION_START: u64 = 1_000_000;

/// First scene number of the module choice's test (`dgcs train --choose-modules`): held out
/// from training and from evaluation.
pub const CHOICE_START: u64 = 2_000_000;

pub const FORMAT: &str = "dgcs-dataset";
pub const VERSION: u32 = 1;
pub const META_FILE: &str = "meta.json";
pub const SCENES_FILE: &str = "scenes.jsonl";

/// Why a dataset could not be read or written.
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum DataError {
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
    #[error("{path}: not a dgcs dataset ({message})")]
    NotADataset { path: PathBuf, message: String },
    #[error("{path}:{line}: malformed dataset line: {message}")]
    BadLine {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error(
        "{path}: dataset was made for problem '{found_problem}' (plan {found}), not for '{expected_problem}' (plan {expected}); a plan changes with any variable, constraint, robot or sampling line, image channels included (since 15 Dec `start` and `goal` show a factor's own object and region by default, which changes the plans of problems with several): make the data again with `dgcs data` into another --out"
    )]
    WrongPlan {
        path: PathBuf,
        found: String,
        found_problem: String,
        expected: String,
        expected_problem: String,
    },
    #[error(
        "{path}: dataset was made as a {found} set; this run asks for a {expected} set (use another --out)"
    )]
    WrongKind {
        path: PathBuf,
        found: &'static str,
        expected: &'static str,
    },
}

fn io_error(path: &Path, e: impl std::fmt::Display) -> DataError {
    DataError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// A variable's layout in x, recorded so the files can be read without dgcs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VariableLayout {
    pub name: String,
    #[serde(rename = "type")]
    pub ty: String,
    pub dim: usize,
    pub offset: usize,
}

/// `meta.json`: what the dataset was made for.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Meta {
    pub format: String,
    pub version: u32,
    pub problem: String,
    pub plan_hash: String,
    /// A reference set (many solutions per scene from random restarts) or training data.
    pub reference: bool,
    pub dim: usize,
    pub variables: Vec<VariableLayout>,
}

impl Meta {
    pub fn new(problem: &Problem, plan_hash: &str, reference: bool) -> Meta {
        Meta {
            format: FORMAT.into(),
            version: VERSION,
            problem: problem.name.clone(),
            plan_hash: plan_hash.into(),
            reference,
            dim: problem.dim(),
            variables: problem
                .variables
                .iter()
                .map(|v| VariableLayout {
                    name: v.name.clone(),
                    ty: type_name(v.ty),
                    dim: v.dim,
                    offset: v.offset,
                })
                .collect(),
        }
    }

    fn kind(&self) -> &'static str {
        if self.reference {
            "reference"
        } else {
            "training/evaluation"
        }
    }
}

fn type_name(ty: crate::check::problem::VarType) -> String {
    use crate::check::problem::VarType;
    match ty {
        VarType::Se3 => "SE3".into(),
        VarType::Se2 => "SE2".into(),
        VarType::R { n } => format!("R{n}"),
        VarType::Joints { .. } => "joints".into(),
    }
}

/// One line of `scenes.jsonl`: a finished scene and every solution found for it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Record {
    pub number: u64,
    pub scene: Scene,
    /// Full assignment vectors x (layout in `meta.json`), each passing the verdict.
    pub solutions: Vec<Vec<f64>>,
    /// Seeds projected for this scene.
    pub attempts: usize,
}

/// A solution of `scenes[scene]`.
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// Index into [`Dataset::scenes`].
    pub scene: usize,
    pub x: Vec<f64>,
}

/// A loaded dataset, scenes sorted by number.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub meta: Meta,
    pub scenes: Vec<Scene>,
    pub solutions: Vec<Solution>,
}

impl Dataset {
    /// Loads the dataset in `dir`, which must have been made for `plan`
    /// ([`DataError::WrongPlan`] otherwise).
    pub fn load(dir: &Path, plan: &Plan) -> Result<Dataset, DataError> {
        Dataset::load_for_hash(dir, &plan.problem.name, &plan.hash())
    }

    /// Loads the dataset in `dir` made for the plan with hash `plan_hash` (see
    /// `graph::Plan::hash`); any other plan is a [`DataError::WrongPlan`].
    pub fn load_for_hash(
        dir: &Path,
        problem_name: &str,
        plan_hash: &str,
    ) -> Result<Dataset, DataError> {
        let meta = read_meta(dir)?;
        check_plan(dir, &meta, problem_name, plan_hash)?;
        let (mut records, _) = read_records(&dir.join(SCENES_FILE), meta.dim)?;
        records.sort_by_key(|r| r.number);
        let mut scenes = Vec::with_capacity(records.len());
        let mut solutions = Vec::new();
        for (i, r) in records.into_iter().enumerate() {
            solutions.extend(r.solutions.into_iter().map(|x| Solution { scene: i, x }));
            scenes.push(r.scene);
        }
        Ok(Dataset {
            meta,
            scenes,
            solutions,
        })
    }

    /// Solutions of the scene at index `scene`.
    pub fn solutions_of(&self, scene: usize) -> impl Iterator<Item = &Solution> {
        self.solutions.iter().filter(move |s| s.scene == scene)
    }
}

fn check_plan(
    dir: &Path,
    meta: &Meta,
    problem_name: &str,
    plan_hash: &str,
) -> Result<(), DataError> {
    if meta.plan_hash != plan_hash {
        return Err(DataError::WrongPlan {
            path: dir.join(META_FILE),
            found: meta.plan_hash.clone(),
            found_problem: meta.problem.clone(),
            expected: plan_hash.to_string(),
            expected_problem: problem_name.to_string(),
        });
    }
    Ok(())
}

fn read_meta(dir: &Path) -> Result<Meta, DataError> {
    let path = dir.join(META_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| io_error(&path, e))?;
    let meta: Meta = serde_json::from_str(&text).map_err(|e| DataError::NotADataset {
        path: path.clone(),
        message: e.to_string(),
    })?;
    if meta.format != FORMAT || meta.version != VERSION {
        return Err(DataError::NotADataset {
            path,
            message: format!(
                "format {} version {}, expected {FORMAT} version {VERSION}",
                meta.format, meta.version
            ),
        });
    }
    Ok(meta)
}

/// Reads the complete lines of `scenes.jsonl`; returns them and the byte length of the
/// complete part (a torn last line, from a killed run, is not part of it). A missing file
/// is an empty dataset.
fn read_records(path: &Path, dim: usize) -> Result<(Vec<Record>, u64), DataError> {
    let file = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((Vec::new(), 0)),
        Err(e) => return Err(io_error(path, e)),
    };
    let mut reader = BufReader::new(file);
    let mut records = Vec::new();
    let mut complete = 0u64;
    let mut line = Vec::new();
    for number in 1.. {
        line.clear();
        let n = reader
            .read_until(b'\n', &mut line)
            .map_err(|e| io_error(path, e))?;
        if n == 0 || line.last() != Some(&b'\n') {
            break; // end, or a torn last line
        }
        let bad = |message: String| DataError::BadLine {
            path: path.to_path_buf(),
            line: number,
            message,
        };
        let record: Record = serde_json::from_slice(&line).map_err(|e| bad(e.to_string()))?;
        if let Some(x) = record.solutions.iter().find(|x| x.len() != dim) {
            return Err(bad(format!(
                "a solution has {} values, the problem has {dim}",
                x.len()
            )));
        }
        records.push(record);
        complete += n as u64;
    }
    Ok((records, complete))
}

/// Appends finished scenes to a dataset directory, creating it or continuing it.
#[derive(Debug)]
pub struct DatasetWriter {
    path: PathBuf,
    file: File,
    /// Scene numbers already in the file.
    done: BTreeSet<u64>,
}

impl DatasetWriter {
    /// Opens `dir` for `meta`: creates it (meta.json written atomically) or, when it holds a
    /// dataset, checks that it was made for the same plan and kind and cuts off a torn line.
    pub fn open(dir: &Path, meta: &Meta) -> Result<DatasetWriter, DataError> {
        std::fs::create_dir_all(dir).map_err(|e| io_error(dir, e))?;
        let meta_path = dir.join(META_FILE);
        if meta_path.exists() {
            let found = read_meta(dir)?;
            check_plan(dir, &found, &meta.problem, &meta.plan_hash)?;
            if found.reference != meta.reference {
                return Err(DataError::WrongKind {
                    path: meta_path,
                    found: found.kind(),
                    expected: meta.kind(),
                });
            }
        } else {
            let text = serde_json::to_string_pretty(meta).expect("meta serializes");
            write_atomically(&meta_path, text.as_bytes())?;
        }
        let path = dir.join(SCENES_FILE);
        let (records, complete) = read_records(&path, meta.dim)?;
        let mut file = OpenOptions::new()
            .create(true)
            .read(true)
            .write(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| io_error(&path, e))?;
        file.set_len(complete).map_err(|e| io_error(&path, e))?;
        file.seek(SeekFrom::End(0))
            .map_err(|e| io_error(&path, e))?;
        Ok(DatasetWriter {
            path,
            file,
            done: records.iter().map(|r| r.number).collect(),
        })
    }

    /// Whether scene `number` is already in the dataset.
    pub fn has(&self, number: u64) -> bool {
        self.done.contains(&number)
    }

    pub fn len(&self) -> usize {
        self.done.len()
    }

    pub fn is_empty(&self) -> bool {
        self.done.is_empty()
    }

    /// Appends one finished scene as one line and syncs it to disk. A scene already present
    /// is skipped, so no scene is ever written twice.
    pub fn append(&mut self, record: &Record) -> Result<(), DataError> {
        if !self.done.insert(record.number) {
            return Ok(());
        }
        let mut line = serde_json::to_vec(record).expect("record serializes");
        line.push(b'\n');
        self.file
            .write_all(&line)
            .and_then(|_| self.file.sync_data())
            .map_err(|e| io_error(&self.path, e))
    }
}

/// Writes `bytes` to `path` through a temporary file in the same directory and a rename.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), DataError> {
    crate::files::write_atomic(path, bytes).map_err(|e| io_error(path, e))
}
