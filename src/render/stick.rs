//! Stick-figure PNGs of a motion: side and front views of a few frames (a filmstrip,
//! each frame centred on its pelvis) and a top view with the whole root path.

use std::path::Path;

use glam::{Vec2, Vec3};
use image::{Rgb, RgbImage};

use crate::body::rotation::yaw_of;
use crate::body::{Pose, Skeleton, JOINT_COUNT, PARENTS};
use crate::motion::Motion;

const CELL: u32 = 220;
const METRES_TO_PX: f32 = 100.0;
const BG: Rgb<u8> = Rgb([250, 250, 247]);
const GROUND: Rgb<u8> = Rgb([150, 140, 120]);
const LEFT: Rgb<u8> = Rgb([40, 90, 220]);
const RIGHT: Rgb<u8> = Rgb([220, 60, 40]);
const CENTRE: Rgb<u8> = Rgb([30, 30, 30]);
const PATH: Rgb<u8> = Rgb([60, 160, 90]);

fn colour(j: usize) -> Rgb<u8> {
    let name = crate::body::JOINT_NAMES[j];
    if name.starts_with("left_") {
        LEFT
    } else if name.starts_with("right_") {
        RIGHT
    } else {
        CENTRE
    }
}

fn line(img: &mut RgbImage, a: Vec2, b: Vec2, c: Rgb<u8>, thickness: i32) {
    let steps = ((b - a).length().ceil() as i32).max(1);
    for s in 0..=steps {
        let p = a.lerp(b, s as f32 / steps as f32);
        for dx in -thickness / 2..=thickness / 2 {
            for dy in -thickness / 2..=thickness / 2 {
                let (x, y) = (p.x as i32 + dx, p.y as i32 + dy);
                if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
                    img.put_pixel(x as u32, y as u32, c);
                }
            }
        }
    }
}

/// Draws the bones of `pose` through `project` (world → pixel).
fn bones(img: &mut RgbImage, pose: &Pose, project: &dyn Fn(Vec3) -> Vec2, thickness: i32) {
    for j in 1..JOINT_COUNT {
        let p = PARENTS[j] as usize;
        line(
            img,
            project(pose.positions[p]),
            project(pose.positions[j]),
            colour(j),
            thickness,
        );
    }
}

/// Renders `frame_count` evenly spaced frames of `motion`. Side view: looking from the
/// character's right at frame 0 (forward to the right of the image); front view:
/// looking at its face; top view: from above, forward of frame 0 pointing up.
pub fn render_stick_png(
    motion: &Motion,
    skeleton: &Skeleton,
    frame_count: usize,
    path: &Path,
) -> Result<(), image::ImageError> {
    let poses = motion.poses(skeleton);
    let n = frame_count.clamp(1, poses.len().max(1));
    let picks: Vec<usize> = if poses.len() <= 1 {
        vec![0; poses.len()]
    } else {
        (0..n).map(|k| k * (poses.len() - 1) / (n - 1).max(1)).collect()
    };
    let width = CELL * n.max(3) as u32;
    let top_h = CELL * 2;
    let mut img = RgbImage::from_pixel(width, CELL * 2 + top_h, BG);
    if poses.is_empty() {
        return crate::fsio::save_png_atomic(&img, path);
    }
    // Frame 0's forward: our rest faces -Y, turned by the pelvis's heading.
    let yaw0 = yaw_of(poses[0].rotations[0]);
    let fwd = Vec2::new(yaw0.sin(), -yaw0.cos());
    // The character's left (+X at rest), a quarter turn anticlockwise from forward.
    let left = Vec2::new(-fwd.y, fwd.x);
    for (k, &f) in picks.iter().enumerate() {
        let pose = &poses[f];
        let centre = pose.positions[crate::body::joint::PELVIS].truncate();
        let ox = (k as u32 * CELL + CELL / 2) as f32;
        let ground_y = (CELL - 10) as f32;
        line(
            &mut img,
            Vec2::new(ox - 100.0, ground_y),
            Vec2::new(ox + 100.0, ground_y),
            GROUND,
            1,
        );
        let side = |p: Vec3| {
            let d = p.truncate() - centre;
            Vec2::new(ox + d.dot(fwd) * METRES_TO_PX, ground_y - p.z * METRES_TO_PX)
        };
        bones(&mut img, pose, &side, 2);
        let gy2 = ground_y + CELL as f32;
        line(
            &mut img,
            Vec2::new(ox - 100.0, gy2),
            Vec2::new(ox + 100.0, gy2),
            GROUND,
            1,
        );
        let front = |p: Vec3| {
            let d = p.truncate() - centre;
            // Facing the viewer: the character's left appears on the image's right.
            Vec2::new(ox + d.dot(left) * METRES_TO_PX, gy2 - p.z * METRES_TO_PX)
        };
        bones(&mut img, pose, &front, 2);
    }
    // Top view: fit the whole path.
    let origin = poses[0].positions[0].truncate();
    let to_view = |p: Vec2| Vec2::new((p - origin).dot(left), (p - origin).dot(fwd));
    let mut lo = Vec2::splat(-1.0);
    let mut hi = Vec2::splat(1.0);
    for pose in &poses {
        let v = to_view(pose.positions[0].truncate());
        lo = lo.min(v - 1.0);
        hi = hi.max(v + 1.0);
    }
    let span = (hi - lo).max(Vec2::splat(1e-3));
    let s = ((width as f32 - 20.0) / span.x).min((top_h as f32 - 20.0) / span.y);
    let y0 = (CELL * 2) as f32;
    let top = |p: Vec3| {
        let v = to_view(p.truncate());
        Vec2::new(10.0 + (v.x - lo.x) * s, y0 + top_h as f32 - 10.0 - (v.y - lo.y) * s)
    };
    for w in poses.windows(2) {
        line(&mut img, top(w[0].positions[0]), top(w[1].positions[0]), PATH, 1);
    }
    for &f in &picks {
        bones(&mut img, &poses[f], &top, 1);
    }
    crate::fsio::save_png_atomic(&img, path)
}
