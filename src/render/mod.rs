//! Rendering: the wgpu 3D viewport (camera, skinned character, floor and paths) and CPU
//! stick figures for checking motion by eye.

pub mod bench;
pub mod blit;
pub mod camera;
mod formats;
mod gpu_character;
pub mod morph;
mod overlay;
mod pipelines;
pub mod scene;
pub mod skinning;
pub mod stick;
pub mod stroke;
mod targets;
