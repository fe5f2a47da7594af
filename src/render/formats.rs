//! What the renderer's files share: the target formats, the pose buffer's layout and the
//! errors. Below scene, pipelines and targets, so none of them imports another for these.

use eframe::wgpu;

use crate::body::JOINT_COUNT;

/// Format of the rendered image.
pub const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
pub(super) const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Ghost poses drawn at most per frame.
pub const MAX_GHOSTS: usize = 48;
/// Bytes of one pose in the shader (55 matrices + a tint).
pub(super) const POSE_BYTES: u64 = (JOINT_COUNT * 64 + 16) as u64;
/// Slots: the character and its ghosts.
pub(super) const POSE_SLOTS: u64 = 1 + MAX_GHOSTS as u64;

/// Errors of the renderer (no adapter, a failed readback).
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("no GPU adapter (install mesa-vulkan-drivers for lavapipe; scripts/setup does): {0}")]
    NoAdapter(String),
    #[error("cannot create a GPU device: {0}")]
    Device(String),
    #[error("reading the rendered image back failed: {0}")]
    Readback(String),
    #[error("nothing rendered yet")]
    NothingRendered,
}
