//! Data without learning: the baseline seeders, the dataset format, and the generator of
//! training data and reference sets.

pub mod dataset;
pub mod seeders;

pub use dataset::{DataError, Dataset, DatasetWriter, Meta, Record, Solution, EVALUATION_START};
pub use seeders::{RandDataSeeder, RandSeeder, Seeder};

#[cfg(test)]
pub(crate) mod tests;
