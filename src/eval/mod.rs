//! Evaluation: the paper's metrics, the seeder comparison of `dgcs demo`, the benchmark of
//! `dgcs eval` (§6.4) and the ablation of `dgcs ablation` (§6.3, Table 1).

pub mod ablation;
pub mod benchmark;
pub mod compare;
pub mod journal;
pub mod metrics;
pub mod plots;
pub mod units;
