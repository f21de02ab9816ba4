//! Data without learning: the baseline seeders, the dataset format, and the generator of
//! training data and reference sets.

pub mod backup;
pub mod dataset;
pub mod generate;
pub mod seeders;
pub mod solve;

pub use backup::{Backups, Culprits};
pub use dataset::{
    DataError, Dataset, DatasetWriter, Meta, Record, Solution, CHOICE_START, EVALUATION_START,
};
pub use generate::{
    generate, Failures, GenerateError, GenerateOptions, Progress, SceneSolver, StageFailures,
    Summary, DEFAULT_STAGE_BACKUPS,
};
pub use seeders::{
    load_robots, GraspChecked, RandDataSeeder, RandSeeder, SeedError, Seeder, GRASP_CHECK_DRAWS,
};
pub use solve::{solve, SolveReport, Trial};

#[cfg(test)]
pub(crate) mod tests;
