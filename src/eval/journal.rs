//! An append-only JSONL journal of finished work units, so that a long evaluation killed
//! halfway loses only the units in flight. Each unit is one complete line, appended and
//! synced before the next; a torn last line (a kill during a write) is ignored when read and
//! cut off before the next append, as in `data::dataset`.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Mutex;

use serde::de::DeserializeOwned;
use serde::Serialize;

/// Why a journal could not be read or written.
#[derive(Debug, thiserror::Error, miette::Diagnostic)]
pub enum JournalError {
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
    #[error("{path}:{line}: malformed journal line: {message}")]
    BadLine {
        path: PathBuf,
        line: usize,
        message: String,
    },
}

/// An open journal: the units already in it, and the file to append new ones to.
#[derive(Debug)]
pub struct Journal {
    path: PathBuf,
    file: File,
}

impl Journal {
    /// Opens (or creates) the journal at `path`, returning the complete units in it, in
    /// file order. A torn last line is cut off; a malformed complete line is an error.
    pub fn open<T: DeserializeOwned>(path: &Path) -> Result<(Journal, Vec<T>), JournalError> {
        let (units, complete) = read_units(path)?;
        let io = |e: std::io::Error| JournalError::Io {
            path: path.to_path_buf(),
            message: e.to_string(),
        };
        let mut file = OpenOptions::new()
            .create(true)
            .read(true)
            .write(true)
            .truncate(false)
            .open(path)
            .map_err(io)?;
        file.set_len(complete).map_err(io)?;
        file.seek(SeekFrom::End(0)).map_err(io)?;
        Ok((
            Journal {
                path: path.to_path_buf(),
                file,
            },
            units,
        ))
    }

    /// Appends one unit as one line and syncs it to disk.
    pub fn append<T: Serialize>(&mut self, unit: &T) -> Result<(), JournalError> {
        let mut line = serde_json::to_vec(unit).map_err(|e| JournalError::Io {
            path: self.path.clone(),
            message: e.to_string(),
        })?;
        line.push(b'\n');
        self.file
            .write_all(&line)
            .and_then(|_| self.file.sync_data())
            .map_err(|e| JournalError::Io {
                path: self.path.clone(),
                message: e.to_string(),
            })
    }
}

/// What the workers of a parallel run share: each finished unit is appended to the journal
/// and kept; the first error is kept and raises `stop`, so the others end after their unit.
pub struct Collector<'a, T, E> {
    journal: Mutex<Journal>,
    finished: Mutex<Vec<T>>,
    failure: Mutex<Option<E>>,
    stop: &'a AtomicBool,
}

impl<'a, T: Serialize, E: From<JournalError>> Collector<'a, T, E> {
    pub fn new(journal: Journal, stop: &'a AtomicBool) -> Self {
        Self {
            journal: Mutex::new(journal),
            finished: Mutex::new(Vec::new()),
            failure: Mutex::new(None),
            stop,
        }
    }

    /// Whether a worker should stop (an error, or an interruption from outside).
    pub fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Journals and keeps a finished unit (calling `done` on it), or records the error.
    pub fn record(&self, result: Result<T, E>, done: impl FnOnce(&T)) {
        let result = result.and_then(|unit| {
            self.journal.lock().expect("journal lock").append(&unit)?;
            Ok(unit)
        });
        match result {
            Ok(unit) => {
                done(&unit);
                self.finished.lock().expect("finished lock").push(unit);
            }
            Err(e) => {
                self.stop.store(true, Ordering::Relaxed);
                self.failure.lock().expect("failure lock").get_or_insert(e);
            }
        }
    }

    /// The units finished by this run, or the first error.
    pub fn finish(self) -> Result<Vec<T>, E> {
        if let Some(e) = self.failure.into_inner().expect("failure lock") {
            return Err(e);
        }
        Ok(self.finished.into_inner().expect("finished lock"))
    }
}

/// The complete lines of `path` and the byte length of that complete part; a missing file
/// is an empty journal.
fn read_units<T: DeserializeOwned>(path: &Path) -> Result<(Vec<T>, u64), JournalError> {
    let io = |e: std::io::Error| JournalError::Io {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let file = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((Vec::new(), 0)),
        Err(e) => return Err(io(e)),
    };
    let mut reader = BufReader::new(file);
    let mut units = Vec::new();
    let mut complete = 0u64;
    let mut line = Vec::new();
    for number in 1.. {
        line.clear();
        let n = reader.read_until(b'\n', &mut line).map_err(io)?;
        if n == 0 || line.last() != Some(&b'\n') {
            break; // the end, or a torn last line
        }
        let unit = serde_json::from_slice(&line).map_err(|e| JournalError::BadLine {
            path: path.to_path_buf(),
            line: number,
            message: e.to_string(),
        })?;
        units.push(unit);
        complete += n as u64;
    }
    Ok((units, complete))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_torn_last_line_is_dropped_and_cut_off_before_appending() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("j.jsonl");
        let (mut j, units) = Journal::open::<Vec<u32>>(&path).unwrap();
        assert!(units.is_empty());
        j.append(&vec![1u32]).unwrap();
        j.append(&vec![2u32, 3]).unwrap();
        drop(j);
        let mut f = OpenOptions::new().append(true).open(&path).unwrap();
        f.write_all(b"[4, 5").unwrap();
        drop(f);
        let (mut j, units) = Journal::open::<Vec<u32>>(&path).unwrap();
        assert_eq!(units, vec![vec![1], vec![2, 3]]);
        j.append(&vec![6u32]).unwrap();
        drop(j);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "[1]\n[2,3]\n[6]\n");
    }

    #[test]
    fn a_malformed_complete_line_names_the_file_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("j.jsonl");
        std::fs::write(&path, "[1]\n{oops\n[2]\n").unwrap();
        let e = Journal::open::<Vec<u32>>(&path).unwrap_err();
        let text = e.to_string();
        assert!(text.contains("j.jsonl:2"), "{text}");
    }
}
