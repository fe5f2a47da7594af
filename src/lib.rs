//! MOCO Studio: multi-modal controlled coherent motion synthesis.
//!
//! Layers, data flowing one way: `fsio` / `limits` / `resources` (file I/O, input
//! bounds, where the shipped models and assets are; used by all) → `body` → `motion` →
//! `encode` → `dataset` → `model` → `moco` → `project` → `app` / `render` / `export` /
//! `eval` / `cli`. Lower layers never import
//! higher ones; nothing below `app` knows egui.

// Index loops over joints and feature dims read closer to the maths than iterator chains.
#![allow(clippy::needless_range_loop)]

pub mod app;
pub mod body;
pub mod cli;
pub mod dataset;
pub mod encode;
pub mod eval;
pub mod export;
pub mod fsio;
pub mod limits;
pub mod moco;
pub mod model;
pub mod motion;
pub mod project;
pub mod render;
pub mod resources;
