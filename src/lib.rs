//! dgcs — structured deep generative models for sampling on constraint manifolds.
//!
//! The modules follow the pipeline, and data flows one way through them:
//! `syntax` (text → AST) → `check` (AST → typed [`check::Problem`]) → `graph`
//! (problem → factor DAG [`graph::Plan`]) → `geometry` (robots, scenes, images) →
//! `features` (φ(x; τ)) → `project` (Π(x̃)) → `data` (seeders, datasets) →
//! `learn` (WGAN modules) → `runtime` (sampling) → `eval` (metrics, demo).

pub mod check;
pub mod cli;
pub mod compile;
pub mod data;
pub mod diagnostics;
pub mod eval;
pub mod features;
pub mod files;
pub mod geometry;
pub mod graph;
pub mod learn;
pub mod project;
pub mod runtime;
pub mod syntax;

pub use compile::{compile_file, compile_str, CompileError};
