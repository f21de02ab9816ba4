//! Evaluation: the paper's metrics and the seeder comparison of `dgcs demo`.

pub mod compare;
pub mod metrics;
pub mod plots;
