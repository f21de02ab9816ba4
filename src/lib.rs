//! dgcs — structured deep generative models for sampling on constraint manifolds.
//!
//! The modules follow the pipeline, and data flows one way through them:
//! `syntax` (text → AST) → `check` (AST → typed [`check::Problem`]) → `graph`
//! (problem → factor DAG [`graph::Plan`]) → `features` (φ(x; τ)) → `project` (Π(x̃)) →
//! `data` (seeders, datasets) → `learn` (WGAN modules) → `runtime` (sampling) → `eval`
//! (metrics, demo). Beside them: `geometry` (URDF robots, scenes, the image τ, exact
//! collision) knows no problem types, so every stage from `check` on may use it; `picture`
//! (top-down pictures of problems and samples) reads `check` and `geometry`, for the later
//! stages and the CLI.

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
pub mod picture;
pub mod project;
pub mod runtime;
pub mod syntax;

pub use compile::{compile_file, compile_str, CompileError};
