//! Evaluation: speed benchmarks, the paper's metrics, its multi-modal benchmark and table.

pub mod bench;
pub mod benchmark;
pub mod bootstrap;
pub mod checks;
pub mod control;
pub mod gesture;
pub mod metrics;
pub mod record;
pub mod speech_models;
pub mod table;
pub mod vocabulary;
pub mod voices;
