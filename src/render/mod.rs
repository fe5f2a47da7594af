//! Rendering: the wgpu viewport (later) and CPU stick figures for checking motion by eye.

pub mod stick;
