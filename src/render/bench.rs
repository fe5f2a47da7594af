//! `moco bench viewport`: the default human's load time and the viewport's frame time
//! offscreen (pose, upload, draw, wait for the GPU; no readback, as in the editor).

use std::path::Path;
use std::time::Instant;

use glam::Vec3;

use super::camera::Camera;
use super::scene::{headless_device, FloorPath, Ghost, SceneFrame, SceneRenderer};
use crate::body::character::{world_from_joint, Character};
use crate::body::joint;
use crate::motion::retarget::load_bvh_motion;

/// Milliseconds at quantile `q` of `samples_s` (seconds).
fn quantile_ms(samples_s: &[f64], q: f64) -> f64 {
    let mut v = samples_s.to_vec();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return 0.0;
    }
    v[((v.len() - 1) as f64 * q).round() as usize] * 1e3
}

/// Runs the benchmark: `frames` timed frames per configuration at `size`, the take from
/// `motion_file` (a BVH walk).
pub fn bench_viewport(
    assets_dir: &Path,
    motion_file: &Path,
    size: [u32; 2],
    frames: usize,
) -> anyhow::Result<serde_json::Value> {
    let mut loads = Vec::new();
    let mut character = None;
    for _ in 0..5 {
        let t = Instant::now();
        character = Some(Character::default_human(assets_dir)?);
        loads.push(t.elapsed().as_secs_f64());
    }
    let character = character.ok_or_else(|| anyhow::anyhow!("no character loaded"))?;
    let take = load_bvh_motion(motion_file, &character.skeleton)?;
    let poses = take.poses(&character.skeleton);
    anyhow::ensure!(!poses.is_empty(), "{}: no frames", motion_file.display());
    let (device, queue, adapter) = headless_device()?;
    let root: Vec<glam::Vec2> = poses.iter().map(|p| p.positions[joint::PELVIS].truncate()).collect();
    let mut results = serde_json::Map::new();
    for (name, msaa, ghosts) in [
        ("msaa1", 1, 0usize),
        ("msaa1_ghosts6", 1, 6),
        ("msaa4", 4, 0),
        ("msaa4_ghosts6", 4, 6),
    ] {
        let mut renderer = SceneRenderer::new(&device, &character, msaa);
        renderer.ensure_size(&device, size);
        let mut times = Vec::with_capacity(frames);
        for k in 0..frames + 10 {
            let t = Instant::now();
            let f = k % poses.len();
            let pelvis = poses[f].positions[joint::PELVIS];
            let mut frame = SceneFrame::new(Camera {
                target: Vec3::new(pelvis.x, pelvis.y, 0.9),
                ..Camera::default()
            });
            frame.pose = Some(world_from_joint(&poses[f]));
            frame.paths.push(FloorPath {
                points: root.clone(),
                color: [0.95, 0.72, 0.2, 0.85],
                width_m: 0.025,
                handles: false,
                highlighted_handle: None,
            });
            for g in 1..=ghosts {
                let gf = (f + g * 10) % poses.len();
                frame.ghosts.push(Ghost {
                    world_from_joint: world_from_joint(&poses[gf]),
                    opacity: 0.25,
                });
            }
            let mut encoder = device.create_command_encoder(&Default::default());
            renderer.render(&device, &queue, &mut encoder, &frame);
            queue.submit([encoder.finish()]);
            SceneRenderer::wait_idle(&device)?;
            if k >= 10 {
                times.push(t.elapsed().as_secs_f64());
            }
        }
        results.insert(
            name.to_string(),
            serde_json::json!({
                "frame_ms_p50": quantile_ms(&times, 0.5),
                "frame_ms_p95": quantile_ms(&times, 0.95),
                "frames": times.len(),
            }),
        );
    }
    Ok(serde_json::json!({
        "adapter": adapter,
        "size": size,
        "character": {
            "name": character.name,
            "vertices": character.vertex_count(),
            "triangles": character.indices.len() / 3,
            "load_ms_p50": quantile_ms(&loads, 0.5),
            "load_ms_max": quantile_ms(&loads, 1.0),
        },
        "viewport": results,
        // What the editor's panel picks (see app::viewport::ViewportPanel::new).
        "editor_msaa": if adapter.contains("llvmpipe") || adapter.contains("lavapipe") { 1 } else { 4 },
        "threads": std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
    }))
}
