//! The factor graph: a DAG of sampler factors with their attached constraints.
