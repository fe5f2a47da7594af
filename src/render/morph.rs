//! Close-up renders of a character's face shapes, for checking them by eye
//! (`moco assets face --preview DIR`): the rest pose at the face camera preset, neutral
//! and each shape at full weight, plus a contact sheet of them all.

use std::path::{Path, PathBuf};

use glam::{Mat4, Quat, Vec3};

use super::camera::Camera;
use super::scene::{headless_device, RenderError, SceneFrame, SceneRenderer};
use crate::body::character::{world_from_joint, Character};
use crate::body::skeleton::joint;
use crate::body::{forward_kinematics, JOINT_COUNT};

/// Pixels of one preview image (front and three-quarter views side by side).
const VIEW_PX: [u32; 2] = [360, 400];
const PREVIEW_PX: [u32; 2] = [2 * VIEW_PX[0], VIEW_PX[1]];

/// The character at rest standing on the floor: its joint transforms and head position.
pub fn rest_standing(character: &Character) -> ([Mat4; JOINT_COUNT], Vec3) {
    let rot = vec![Quat::IDENTITY; JOINT_COUNT];
    let root = [Vec3::new(0.0, 0.0, character.skeleton.rest_pelvis_height())];
    let poses = forward_kinematics(&character.skeleton, &rot, &root);
    match poses.first() {
        Some(p) => (world_from_joint(p), p.positions[joint::HEAD]),
        None => ([Mat4::IDENTITY; JOINT_COUNT], Vec3::ZERO),
    }
}

/// Renders the neutral face and each face shape at weight 1 into `dir` (`neutral.png`,
/// `<shape>.png`, `sheet.png`); returns the files written.
pub fn render_face_previews(character: &Character, dir: &Path) -> Result<Vec<PathBuf>, String> {
    let face = character
        .face
        .as_ref()
        .ok_or_else(|| format!("{} has no face shapes", character.name))?;
    let (device, queue, _) = headless_device().map_err(|e: RenderError| e.to_string())?;
    let mut r = SceneRenderer::new(&device, character, 1);
    let (world, head) = rest_standing(character);
    let mut frame = SceneFrame::new(Camera::face_close_up(head, 0.0));
    frame.pose = Some(world);
    let mut images = Vec::new();
    let mut names = vec!["neutral".to_string()];
    names.extend(face.names().iter().map(|s| s.to_string()));
    for (k, name) in names.iter().enumerate() {
        frame.face_weights = (0..face.shapes.len())
            .map(|s| if s + 1 == k { 1.0 } else { 0.0 })
            .collect();
        let mut both = image::RgbImage::new(PREVIEW_PX[0], PREVIEW_PX[1]);
        for (i, yaw) in [0.0f32, 1.1].into_iter().enumerate() {
            frame.camera = Camera::face_close_up(head, yaw);
            let img = r
                .render_to_image(&device, &queue, &frame, VIEW_PX)
                .map_err(|e| e.to_string())?;
            let img = image::DynamicImage::ImageRgba8(img).to_rgb8();
            image::imageops::replace(&mut both, &img, (i as u32 * VIEW_PX[0]) as i64, 0);
        }
        images.push((name.clone(), both));
    }
    let mut written = Vec::new();
    let cols = 3u32;
    let rows = (images.len() as u32).div_ceil(cols);
    let mut sheet = image::RgbImage::new(cols * PREVIEW_PX[0], rows * PREVIEW_PX[1]);
    for (i, (name, img)) in images.iter().enumerate() {
        let path = dir.join(format!("{name}.png"));
        crate::fsio::save_png_atomic(img, &path).map_err(|e| format!("{}: {e}", path.display()))?;
        written.push(path);
        let (cx, cy) = ((i as u32 % cols) * PREVIEW_PX[0], (i as u32 / cols) * PREVIEW_PX[1]);
        image::imageops::replace(&mut sheet, img, cx as i64, cy as i64);
    }
    let path = dir.join("sheet.png");
    crate::fsio::save_png_atomic(&sheet, &path).map_err(|e| format!("{}: {e}", path.display()))?;
    written.push(path);
    Ok(written)
}
