//! Editing a take without starting over: regenerate a time region (and optionally some
//! body parts) of a kept take, conditioned on the rest of it (MDM/MoMask-style
//! in-painting), and seamless loops made by in-painting across the wrap.
//!
//! Only a window around the region is denoised: the region plus 0.5–2 s of the kept
//! take on either side ([`context_frames`], as much as fits one denoiser crop), with the scene's conditions cut to that window. At
//! every step x̂0 outside the region (and outside the chosen parts inside it) is the kept
//! take, blended over [`DEFAULT_MARGIN_FRAMES`] at the region's edges, and x_t there is
//! the kept take noised to that step, so the denoisers see the context they join.
//!
//! The root: the window is placed where the kept take stands at its first frame, and
//! where the legs are regenerated the world root solve ([`super::root_solve`]) pins
//! every kept frame of the window to the kept floor point and heading. The region's root
//! is therefore integrated from the kept frame before it, and the solve bends the
//! region's velocities (nearest to the denoisers') so that it arrives where the kept
//! take continues after it: the kept part after the region never moves or jumps, and
//! the region absorbs the difference. After decoding, every frame outside the region is
//! copied from the kept take (rotations, translation, expressions: identical), and the
//! region is blended into it over the margin.
//!
//! Over 600 lines on purpose, one role: region and loop in-painting: the kept window, its
//! conditions and the blend back into the take.

use glam::{Quat, Vec2, Vec3};

use super::crops::MAX_CROP_FRAMES;
use super::finish::Generated;
pub use super::scene::MIN_LOOP_SECS;
use super::scene::{ConditionKind, Scene, SceneCondition};
use super::step_loop::{Known, Observer};
use super::timeline::{frame_span, resolve, Modalities};
use super::trajectory::resample_path;
use super::MocoError;
use crate::body::rotation::{rot_z, wrap_angle, yaw_of};
use crate::body::skeleton::{BodyPart, FINGER_JOINTS, JAW};
use crate::body::{Skeleton, BODY_JOINT_COUNT, JOINT_COUNT};
use crate::motion::features::{
    body_part_dims, detail_layout, encode_body_on_ground, encode_details, BODY_DIM, DETAIL_DIM, FEATURE_FPS,
};
use crate::motion::{Motion, EXPRESSION_COUNT};

/// Most frames of the kept take on each side of the region that the denoisers see (2 s).
pub const CONTEXT_FRAMES: usize = 40;
/// Fewest (0.5 s): a region plus its context is fitted into one denoiser crop
/// ([`MAX_CROP_FRAMES`]) when it can be, since a second crop doubles the work.
pub const MIN_CONTEXT_FRAMES: usize = 10;

/// Context frames on each side of a region of `region_frames`.
pub fn context_frames(region_frames: usize) -> usize {
    (MAX_CROP_FRAMES.saturating_sub(region_frames) / 2).clamp(MIN_CONTEXT_FRAMES, CONTEXT_FRAMES)
}
/// Frames at each inner edge of the region over which the new motion blends into the
/// kept take (0.2 s).
pub const DEFAULT_MARGIN_FRAMES: usize = 4;
/// Shortest region that can be regenerated (frames).
pub const MIN_REGION_FRAMES: usize = 2;
/// Frames before the wrap bent to carry pose and velocity over it (1.2 s of the 1.5 s
/// bridge: long enough that the bend adds no jerk of its own).
const LOOP_JOIN_FRAMES: usize = 24;

/// How much of the end of a loop is regenerated across the wrap (frames, 1.5 s).
pub const LOOP_BRIDGE_FRAMES: usize = 30;

/// What to regenerate of a kept take.
#[derive(Clone, Debug)]
pub struct Inpaint {
    /// The kept take: the scene's frames at 20 fps, or its length at another rate (an
    /// export at 30 fps); the result is at the kept take's rate.
    pub kept: Motion,
    /// Regenerated frames `[start, end)` at the features' 20 fps.
    pub region_frames: (usize, usize),
    /// Parts regenerated there; empty = the whole body (hands and face included).
    pub parts: Vec<BodyPart>,
    /// Blend margin inside each edge of the region that touches kept frames.
    pub margin_frames: usize,
}

impl Inpaint {
    /// The whole body over `start_secs..end_secs` of `kept`, checked against the take.
    pub fn region_secs(
        kept: Motion,
        start_secs: f32,
        end_secs: f32,
        parts: Vec<BodyPart>,
    ) -> Result<Inpaint, MocoError> {
        let take_secs = kept.duration_secs();
        let frames = (take_secs * FEATURE_FPS).round() as usize;
        if !(start_secs.is_finite() && end_secs.is_finite()) {
            return Err(MocoError::Scene(
                "region: start and end must be numbers of seconds".into(),
            ));
        }
        // The take spans its frames' intervals (n frames at f fps: n/f s), within a
        // frame of the coarser rate: a 3 s scene exported at 30 fps is 89 frames, whose
        // last frame is at 2.93 s, and `--region 0 3` means all of it.
        let span_secs = kept.frame_count() as f32 / kept.fps;
        let slack = 1.0 / kept.fps.min(FEATURE_FPS) + 1e-4;
        if start_secs < 0.0 || end_secs > span_secs + slack || start_secs >= end_secs {
            return Err(MocoError::Scene(format!(
                "region {start_secs}–{end_secs} s is not a span inside the take's 0–{span_secs:.2} s: give START < END within it"
            )));
        }
        let a = (start_secs * FEATURE_FPS).round() as usize;
        let b = ((end_secs * FEATURE_FPS).round() as usize).min(frames);
        Ok(Inpaint {
            kept,
            region_frames: (a, b),
            parts,
            margin_frames: DEFAULT_MARGIN_FRAMES,
        })
    }
}

/// Whether `kept` is as long as the scene: at the scene's 20 fps its frame count; at
/// another rate (an export at 30 fps) its length, within a frame of the coarser rate.
pub fn check_take_length(kept: &Motion, scene: &Scene) -> Result<(), MocoError> {
    let frames = scene.frames();
    let same_rate = (kept.fps - FEATURE_FPS).abs() < 1e-6;
    let scene_secs = frames as f32 / FEATURE_FPS;
    let fits = if same_rate {
        kept.frame_count() == frames
    } else {
        (kept.duration_secs() - scene_secs).abs() <= 1.0 / kept.fps.min(FEATURE_FPS) + 1e-4
    };
    if !fits {
        return Err(MocoError::Scene(format!(
            "the kept take has {} frames at {} fps ({:.2} s) but the scene has {frames} at {FEATURE_FPS} fps ({scene_secs:.2} s): regenerate from a take of this scene, or set duration_secs to {:.2}",
            kept.frame_count(),
            kept.fps,
            kept.duration_secs(),
            kept.duration_secs()
        )));
    }
    Ok(())
}

/// Checks the kept take against the scene: rate, length, finiteness, region.
pub(super) fn check(scene: &Scene, inpaint: &Inpaint) -> Result<(), MocoError> {
    let kept = &inpaint.kept;
    kept.validate("the kept take")
        .map_err(|e| MocoError::Scene(e.to_string()))?;
    if kept.local_rotations.len() != kept.frame_count() * JOINT_COUNT {
        return Err(MocoError::Scene(format!(
            "the kept take is not on the {JOINT_COUNT}-joint SMPL-X skeleton"
        )));
    }
    let frames = scene.frames();
    if scene.looped {
        return Err(MocoError::Scene(
            "loop: regenerating a region of a looped take is not supported; set loop to false, regenerate, then generate the loop again".into(),
        ));
    }
    check_take_length(kept, scene)?;
    let (a, b) = inpaint.region_frames;
    if b > frames || a + MIN_REGION_FRAMES > b {
        return Err(MocoError::Scene(format!(
            "region frames {a}–{b} ({:.2}–{:.2} s) are not at least {MIN_REGION_FRAMES} frames inside the take's 0–{frames}",
            a as f32 / FEATURE_FPS,
            b as f32 / FEATURE_FPS
        )));
    }
    Ok(())
}

/// A region of a kept take planned for its pass of the step loop: the window's scene
/// (the region and its context, the conditions cut to it), what is kept of it, and
/// where its take goes back (the post-stage [`Region::onto_kept`]).
pub(super) struct Region<'a> {
    pub(super) scene: Scene,
    pub(super) known: Known,
    blend: Blend<'a>,
}

impl<'a> Region<'a> {
    /// The pass that regenerates `inpaint.region_frames` (and `parts`) of the kept take
    /// under `scene`, checked against the take; frames outside the region stay the kept
    /// take's.
    pub(super) fn plan(scene: &Scene, inpaint: &'a Inpaint) -> Result<Region<'a>, MocoError> {
        check(scene, inpaint)?;
        let skeleton = Skeleton::rest();
        let frames = scene.frames();
        let (ra, rb) = inpaint.region_frames;
        let context = context_frames(rb - ra);
        let (wa, wb) = (ra.saturating_sub(context), (rb + context).min(frames));
        let sub = window_scene(scene, wa, wb);
        let kept20 = at_feature_rate(&inpaint.kept, frames);
        let kept_win = kept20.slice(wa..wb);
        let (body, placement) = encode_body_on_ground(&kept_win, &skeleton, Some(0.0));
        let details = encode_details(&kept_win);
        let n = wb - wa;
        let ramp = region_ramp(frames, ra, rb, inpaint.margin_frames);
        let parts = &inpaint.parts;
        let all = parts.is_empty();
        let mut body_mask = [all; BODY_DIM];
        for p in parts {
            for d in body_part_dims(*p) {
                body_mask[d] = true;
            }
        }
        let mut detail_mask = [all; DETAIL_DIM];
        if parts.contains(&BodyPart::Hands) {
            detail_mask[detail_layout::FINGERS].fill(true);
        }
        if parts.contains(&BodyPart::Face) {
            detail_mask[detail_layout::JAW].fill(true);
            detail_mask[detail_layout::EXPRESSIONS].fill(true);
        }
        let mut body_weight = vec![0.0f32; n * BODY_DIM];
        let mut details_weight = vec![0.0f32; n * DETAIL_DIM];
        for k in 0..n {
            let w = ramp[wa + k];
            for d in 0..BODY_DIM {
                if body_mask[d] {
                    body_weight[k * BODY_DIM + d] = w;
                }
            }
            for d in 0..DETAIL_DIM {
                if detail_mask[d] {
                    details_weight[k * DETAIL_DIM + d] = w;
                }
            }
        }
        // The root: pinned to the kept take on every kept frame when the legs (which own
        // it) are regenerated.
        let legs = body_mask[crate::motion::features::body_layout::ROOT_VELOCITY.start];
        let headings = unwrapped_headings(&kept_win);
        let root_pins = (0..n)
            .map(|k| {
                let kept_frame = !(ra..rb).contains(&(wa + k));
                (legs && kept_frame).then(|| {
                    let p = kept_win.root_translation[k];
                    ([p.x as f64, p.y as f64], headings[k] as f64)
                })
            })
            .collect();
        let known = Known {
            body,
            details,
            body_weight,
            details_weight,
            placement,
            root_pins,
        };
        let blend = Blend {
            kept: &inpaint.kept,
            parts,
            region: (ra, rb),
            window: (wa, wb),
            ramp,
            legs,
        };
        Ok(Region {
            scene: sub,
            known,
            blend,
        })
    }

    /// `observer` shown the window's previews spliced into the whole kept take.
    pub(super) fn spliced<'o>(&'o self, observer: &'o mut dyn Observer) -> Spliced<'o, 'a> {
        Spliced {
            inner: observer,
            blend: &self.blend,
        }
    }

    /// Post-stage: the window's take `g` blended back into the kept take, whose
    /// features are re-read (`scene`: the whole take's).
    pub(super) fn onto_kept(&self, scene: &Scene, g: Generated) -> Generated {
        let skeleton = Skeleton::rest();
        let out = self.blend.onto_kept(&g.motion, !g.details.is_empty());
        let (body, _) = encode_body_on_ground(&out, &skeleton, Some(0.0));
        let details = encode_details(&out);
        Generated {
            timings: g.timings,
            assignment: resolve(scene, Modalities::All),
            motion: out,
            body,
            details,
            references: g.references,
        }
    }
}

/// Where a window's motion goes back into the kept take.
struct Blend<'a> {
    kept: &'a Motion,
    parts: &'a [BodyPart],
    /// The regenerated frames and the denoised window around them (feature frames).
    region: (usize, usize),
    window: (usize, usize),
    /// Weight of the new motion per feature frame of the scene.
    ramp: Vec<f32>,
    /// Whether the legs (and so the root) are regenerated.
    legs: bool,
}

impl Blend<'_> {
    /// The kept take with `gm` (the window's motion) blended into the region: at the
    /// kept take's own rate, its frames outside the region copied as they are; inside,
    /// the new motion (sampled at the frame's time) blends in. `regenerated_details`:
    /// the window has hands and face of its own.
    fn onto_kept(&self, gm: &Motion, regenerated_details: bool) -> Motion {
        let (kept, parts, ramp, legs) = (self.kept, self.parts, &self.ramp, self.legs);
        let ((ra, rb), (wa, wb)) = (self.region, self.window);
        let all = parts.is_empty();
        let hands = regenerated_details && (all || parts.contains(&BodyPart::Hands));
        let face = regenerated_details && (all || parts.contains(&BodyPart::Face));

        let rate = FEATURE_FPS as f64 / kept.fps as f64;
        let mut out = kept.clone();
        let body_joint = |j: usize| all || BodyPart::of_body_joint(j).is_some_and(|p| parts.contains(&p));
        for f in 0..kept.frame_count() {
            let s = f as f64 * rate;
            if s < ra as f64 - 1e-9 || s > (rb - 1) as f64 + 1e-9 {
                continue;
            }
            let i0 = (s.floor() as usize).clamp(ra, rb - 1);
            let i1 = (i0 + 1).min(wb - 1);
            let a = (s - i0 as f64).clamp(0.0, 1.0) as f32;
            let w = ramp[i0] + a * (ramp[i1] - ramp[i0]);
            let (g0, g1) = ((i0 - wa) * JOINT_COUNT, (i1 - wa) * JOINT_COUNT);
            let new_q = |j: usize| {
                gm.local_rotations[g0 + j]
                    .slerp(gm.local_rotations[g1 + j], a)
                    .normalize()
            };
            let dst = f * JOINT_COUNT;
            let mut blend_q = |j: usize| {
                let (old, new) = (out.local_rotations[dst + j], new_q(j));
                out.local_rotations[dst + j] = if w >= 1.0 { new } else { old.slerp(new, w).normalize() };
            };
            for j in 0..BODY_JOINT_COUNT {
                if body_joint(j) {
                    blend_q(j);
                }
            }
            if hands {
                FINGER_JOINTS.for_each(&mut blend_q);
            }
            if face {
                blend_q(JAW);
            }
            if legs {
                let new = gm.root_translation[i0 - wa].lerp(gm.root_translation[i1 - wa], a);
                let old = out.root_translation[f];
                out.root_translation[f] = if w >= 1.0 { new } else { old.lerp(new, w) };
            }
            if face {
                for e in 0..EXPRESSION_COUNT {
                    let (e0, e1) = (
                        gm.expressions[(i0 - wa) * EXPRESSION_COUNT + e],
                        gm.expressions[(i1 - wa) * EXPRESSION_COUNT + e],
                    );
                    let new = e0 + a * (e1 - e0);
                    let old = &mut out.expressions[f * EXPRESSION_COUNT + e];
                    *old += w * (new - *old);
                }
            }
            if hands || face {
                out.has_details = true;
            }
        }
        out
    }
}

/// Previews of the window, spliced into the whole kept take.
pub(super) struct Spliced<'o, 'a> {
    inner: &'o mut dyn Observer,
    blend: &'o Blend<'a>,
}

impl Observer for Spliced<'_, '_> {
    fn progress(&mut self, step: usize, total: usize) {
        self.inner.progress(step, total)
    }
    fn wants_preview(&self) -> bool {
        self.inner.wants_preview()
    }
    fn preview(&mut self, step: usize, total: usize, motion: Motion) {
        // Hands and face stay the kept take's in previews: cheaper, and they settle last.
        let whole = self.blend.onto_kept(&motion, false);
        self.inner.preview(step, total, whole)
    }
}

/// The kept take at the features' rate with the scene's `frames` (a take exported at
/// another rate is resampled, its last frame held or cut to the scene's length).
fn at_feature_rate(kept: &Motion, frames: usize) -> Motion {
    if (kept.fps - FEATURE_FPS).abs() < 1e-6 && kept.frame_count() == frames {
        return kept.clone();
    }
    let mut m = kept.resampled(FEATURE_FPS);
    let n = m.frame_count();
    if n > frames {
        m = m.slice(0..frames);
    }
    let n = n.min(frames);
    for _ in n..frames {
        let last = m.slice(n - 1..n);
        m.local_rotations.extend_from_slice(&last.local_rotations);
        m.root_translation.extend_from_slice(&last.root_translation);
        m.expressions.extend_from_slice(&last.expressions);
    }
    m
}

/// Weight of the new motion per frame of the take: 0 outside `[ra, rb)`, 1 inside,
/// a smooth ramp over `margin` frames at an edge that touches kept frames.
fn region_ramp(frames: usize, ra: usize, rb: usize, margin: usize) -> Vec<f32> {
    (0..frames)
        .map(|f| {
            if !(ra..rb).contains(&f) {
                return 0.0;
            }
            let m = (margin + 1) as f32;
            let from_start = if ra == 0 { 1.0 } else { (f + 1 - ra) as f32 / m };
            let from_end = if rb == frames { 1.0 } else { (rb - f) as f32 / m };
            let u = from_start.min(from_end).min(1.0);
            u * u * (3.0 - 2.0 * u)
        })
        .collect()
}

/// Pelvis headings per frame, unwrapped (no 2π jumps), as the root solve wants them.
fn unwrapped_headings(m: &Motion) -> Vec<f32> {
    let mut out = Vec::with_capacity(m.frame_count());
    for f in 0..m.frame_count() {
        let y = yaw_of(m.local_rotations[f * JOINT_COUNT]);
        out.push(match out.last() {
            Some(&prev) => prev + wrap_angle(y - prev),
            None => y,
        });
    }
    out
}

/// The scene cut to frames `[wa, wb)` and shifted to start there.
fn window_scene(scene: &Scene, wa: usize, wb: usize) -> Scene {
    let frames = scene.frames();
    let mut out = scene.clone();
    out.duration_secs = (wb - wa) as f32 / FEATURE_FPS;
    out.conditions = scene
        .conditions
        .iter()
        .filter_map(|c| cut_condition(c, frames, wa, wb))
        .collect();
    out
}

/// One condition cut to frames `[wa, wb)` of a take of `frames` frames, shifted to start
/// at `wa`; `None` when nothing of it falls there.
fn cut_condition(c: &SceneCondition, frames: usize, wa: usize, wb: usize) -> Option<SceneCondition> {
    let (t0, t1) = (wa as f32 / FEATURE_FPS, wb as f32 / FEATURE_FPS);
    let mut out = c.clone();
    match &mut out.kind {
        ConditionKind::Trajectory { points } => {
            let (a, b) = frame_span(c.start_secs, c.end_secs, frames);
            let (fa, fb) = (a.max(wa), b.min(wb));
            if fb < fa + 2 {
                return None;
            }
            let path = resample_path(points, b - a);
            *points = path[fa - a..fb - a].iter().map(|p| [p.x, p.y]).collect();
            out.start_secs = (fa - wa) as f32 / FEATURE_FPS;
            out.end_secs = (fb - wa) as f32 / FEATURE_FPS;
            return Some(out);
        }
        ConditionKind::Pose { .. } => {
            if c.start_secs < t0 || c.start_secs >= t1 {
                return None;
            }
            out.start_secs -= t0;
            out.end_secs = out.start_secs;
            return Some(out);
        }
        ConditionKind::Waypoint { .. } | ConditionKind::Effector { .. } => {
            if c.end_secs < t0 || c.start_secs >= t1 {
                return None;
            }
        }
        ConditionKind::Text { .. } | ConditionKind::Audio { .. } => {
            if c.end_secs.min(t1) - c.start_secs.max(t0) < 0.05 {
                return None;
            }
        }
    }
    let s = c.start_secs.max(t0);
    if let ConditionKind::Audio { offset_secs, .. } = &mut out.kind {
        *offset_secs += s - c.start_secs;
    }
    out.start_secs = s - t0;
    out.end_secs = (c.end_secs.min(t1) - t0).max(out.start_secs);
    Some(out)
}

/// A rigid floor motion: turn by `yaw` about the vertical through `from`, then move
/// `from` onto `to`.
#[derive(Clone, Copy, Debug)]
struct FloorTransform {
    from: Vec2,
    to: Vec2,
    yaw: f32,
}

impl FloorTransform {
    fn point(&self, p: Vec3) -> Vec3 {
        let d = rot_z(self.yaw) * (p - self.from.extend(0.0));
        d + self.to.extend(0.0)
    }
    fn xy(&self, p: [f32; 2]) -> [f32; 2] {
        let q = self.point(Vec3::new(p[0], p[1], 0.0));
        [q.x, q.y]
    }
    /// Frames of `m` moved rigidly (root translation and pelvis orientation).
    fn motion(&self, m: &Motion) -> Motion {
        let mut out = m.clone();
        let r = rot_z(self.yaw);
        for f in 0..out.frame_count() {
            out.root_translation[f] = self.point(out.root_translation[f]);
            let q = &mut out.local_rotations[f * JOINT_COUNT];
            *q = (r * *q).normalize();
        }
        out
    }
    fn condition(&self, c: &mut SceneCondition) {
        match &mut c.kind {
            ConditionKind::Trajectory { points } => points.iter_mut().for_each(|p| *p = self.xy(*p)),
            ConditionKind::Waypoint { position, heading_deg } => {
                *position = self.xy(*position);
                if let Some(h) = heading_deg {
                    *h += self.yaw.to_degrees();
                }
            }
            ConditionKind::Effector { position, .. } => {
                let q = self.point(Vec3::from(*position));
                *position = q.to_array();
            }
            ConditionKind::Pose {
                rotations,
                root,
                positions,
                ..
            } => {
                if let Some(r) = root {
                    *r = self.point(Vec3::from(*r)).to_array();
                }
                for p in positions.iter_mut() {
                    *p = self.point(Vec3::from(*p)).to_array();
                }
                if let Some(q) = rotations.first_mut() {
                    let turned = (rot_z(self.yaw) * Quat::from_array(*q)).normalize();
                    *q = turned.to_array();
                }
            }
            ConditionKind::Text { .. } | ConditionKind::Audio { .. } => {}
        }
    }
}

/// A seamless loop of the scene: generated whole, then its last 1.5 s regenerated with
/// the take's first frames after the wrap as the kept context, moved to continue where
/// the take goes on (its last step extrapolated), so a walk cycle chains with its root
/// offset. The take gets one frame more than the scene, at exactly `duration_secs`: the
/// first frame so moved (the same pose, the same keys), so the loop's period is the
/// scene's duration and a cycle modifier repeats it without a doubled frame.
///
/// The plan: a first pass over [`loop_base`], then [`LoopBridge::plan`] from its take,
/// the bridge's region pass, and [`LoopBridge::join`].
pub(super) fn loop_base(scene: &Scene) -> Scene {
    let mut base = scene.clone();
    base.looped = false;
    // A loop is the denoisers' own: a capture's excerpt is no cycle, and the bridge
    // that joins its end to its start then jerks (tests/inpaint.rs: wrap jitter 4×).
    base.retrieval = 0.0;
    base
}

/// A loop's bridge: the region pass that regenerates the take's end across the wrap.
pub(super) struct LoopBridge {
    /// The take with its first frames moved on after its end, and its conditions.
    pub(super) scene: Scene,
    pub(super) region: Inpaint,
    /// Frames of the first take, and of the bridge at its end.
    n: usize,
    bridge: usize,
}

impl LoopBridge {
    /// The bridge of the first pass's take `g` (of `base`, [`loop_base`]).
    pub(super) fn plan(base: &Scene, g: &Generated) -> Result<LoopBridge, MocoError> {
        let n = g.motion.frame_count();
        if n < 3 {
            return Err(MocoError::Scene(format!(
                "loop: {n} frames are too few to loop; a loop needs at least {MIN_LOOP_SECS} s"
            )));
        }
        let bridge = LOOP_BRIDGE_FRAMES.min(n / 2);
        let after = context_frames(bridge).min(n - bridge);
        let headings = unwrapped_headings(&g.motion);
        let root = &g.motion.root_translation;
        // Where the take would stand one frame after its end.
        let next_xy = (2.0 * root[n - 1] - root[n - 2]).truncate();
        let next_yaw = 2.0 * headings[n - 1] - headings[n - 2];
        let t = FloorTransform {
            from: root[0].truncate(),
            to: next_xy,
            yaw: wrap_angle(next_yaw - headings[0]),
        };
        // The take, then its first frames moved to continue after it.
        let head = t.motion(&g.motion.slice(0..after));
        let mut ext = g.motion.clone();
        ext.local_rotations.extend_from_slice(&head.local_rotations);
        ext.root_translation.extend_from_slice(&head.root_translation);
        ext.expressions.extend_from_slice(&head.expressions);
        let shift = n as f32 / FEATURE_FPS;
        let mut ext_scene = base.clone();
        ext_scene.duration_secs = (n + after) as f32 / FEATURE_FPS;
        for c in &base.conditions {
            if let Some(mut w) = cut_condition(c, n, 0, after) {
                t.condition(&mut w);
                w.start_secs += shift;
                w.end_secs += shift;
                ext_scene.conditions.push(w);
            }
        }
        let inpaint = Inpaint {
            kept: ext,
            region_frames: (n - bridge, n),
            parts: Vec::new(),
            // No blend margin: inside the bridge the kept take is the end as first
            // generated, which does not lead into the moved start; the bridge is in-painted
            // whole between the kept frames before it and the start after the wrap.
            margin_frames: 0,
        };
        Ok(LoopBridge {
            scene: ext_scene,
            region: inpaint,
            n,
            bridge,
        })
    }

    /// Post-stage: the bridged take `r` joined over the wrap and cut to one period
    /// (and a frame); timings are both passes'.
    pub(super) fn join(&self, g: Generated, r: Generated) -> Generated {
        let n = self.n;
        // In-painting leaves the bridge's last frames close to, but not exactly leading
        // into, the moved start: bend them so pose and velocity carry over the wrap.
        let mut joined = r.motion;
        crate::motion::seam::join_c1(&mut joined, n, LOOP_JOIN_FRAMES.min(self.bridge));
        let motion = joined.slice(0..n + 1);
        let skeleton = Skeleton::rest();
        let (body, _) = encode_body_on_ground(&motion, &skeleton, Some(0.0));
        let details = encode_details(&motion);
        let mut timings = g.timings;
        for (t, (_, s)) in timings.iter_mut().zip(r.timings) {
            t.1 += s;
        }
        Generated {
            timings,
            assignment: g.assignment,
            motion,
            body,
            details,
            references: g.references,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ramp_is_zero_outside_one_inside_and_smooth_at_kept_edges() {
        let r = region_ramp(100, 20, 40, 4);
        assert!(r[..20].iter().chain(&r[40..]).all(|&w| w == 0.0));
        assert!(r[24..36].iter().all(|&w| w == 1.0));
        assert!(r[20] > 0.0 && r[20] < r[21] && r[21] < r[22] && r[23] < 1.0);
        assert!(r[39] > 0.0 && r[39] < r[38]);
        // An edge at the take's end blends nothing there.
        let r = region_ramp(100, 80, 100, 4);
        assert_eq!(r[99], 1.0);
    }

    #[test]
    fn cut_conditions_keep_their_frames() {
        let mut s = Scene::new(10.0);
        s.conditions
            .push(SceneCondition::text("a person walks forward", 1.0, 6.0));
        s.conditions.push(SceneCondition {
            kind: ConditionKind::Trajectory {
                points: vec![[0.0, 0.0], [0.0, -10.0]],
            },
            start_secs: 0.0,
            end_secs: 10.0,
            parts: vec![],
            cfg: None,
        });
        s.conditions.push(SceneCondition::text("a person waves", 8.0, 9.0));
        let w = window_scene(&s, 40, 120);
        assert_eq!(w.frames(), 80);
        assert_eq!(w.conditions.len(), 2);
        assert!((w.conditions[0].start_secs - 0.0).abs() < 1e-6 && (w.conditions[0].end_secs - 4.0).abs() < 1e-5);
        let ConditionKind::Trajectory { points } = &w.conditions[1].kind else {
            panic!("path lost")
        };
        assert_eq!(points.len(), 80);
        // Frame 40 of the 200-frame path is 40/199 of the way along it.
        assert!((points[0][1] + 10.0 * 40.0 / 199.0).abs() < 1e-4);
        assert!(w.validate().is_ok());
    }

    #[test]
    fn floor_transform_moves_points_and_headings_rigidly() {
        let t = FloorTransform {
            from: Vec2::new(1.0, 0.0),
            to: Vec2::new(0.0, 2.0),
            yaw: std::f32::consts::FRAC_PI_2,
        };
        let p = t.point(Vec3::new(2.0, 0.0, 0.9));
        assert!((p - Vec3::new(0.0, 3.0, 0.9)).length() < 1e-6);
    }
}
