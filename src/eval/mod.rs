//! Evaluation: benchmarks (and, later, the paper's metrics).

pub mod bench;
pub mod checks;
