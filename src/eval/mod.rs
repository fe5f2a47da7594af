//! Evaluation: speed benchmarks, the paper's metrics, its multi-modal benchmark and table.

pub mod bench;
pub mod benchmark;
pub mod bootstrap;
pub mod checks;
pub mod control;
pub mod metrics;
pub mod table;
pub mod vocabulary;
pub mod voices;
