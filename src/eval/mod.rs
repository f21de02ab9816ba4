//! Evaluation: the paper's metrics, the seeder comparison of `dgcs demo`, the benchmark of
//! `dgcs eval` (§6.4), the ablation of `dgcs ablation` (§6.3, Table 1), and the test that
//! decides whether a library module serves a new problem (`--measure-reuse`).

pub mod ablation;
pub mod benchmark;
pub mod compare;
pub mod journal;
pub mod metrics;
pub mod module_test;
pub mod plots;
pub mod units;
