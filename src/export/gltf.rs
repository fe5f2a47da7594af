//! glTF 2.0 export of a take: GLB, or `.gltf` with its buffer embedded or beside it.
//!
//! The file holds our 55-joint skeleton as a node tree under its single root bone (the
//! pelvis), the skinned character as a mesh node at the scene root (glTF ignores the
//! transforms above a skinned mesh, so it must not hang under a joint), and the take as
//! one animation: a rotation per joint, the pelvis translation and, when the character
//! has expression shapes, the face's morph-target weights, all LINEAR, keyed at times in
//! seconds on a chosen frame rate.
//!
//! Axes: ours are Z up, facing −Y, left +X; glTF's are Y up, facing +Z, left +X. The fixed
//! rotation [`gltf_from_moco`] (−90° about X) maps one onto the other. It is applied to
//! positions (p' = C·p) and to rotations (q' = C·q·C⁻¹), so every joint frame stays
//! aligned with the world at rest, as ours are, and identity rotations are the T-pose.
//!
//! Over 600 lines on purpose, one role: the glTF document of a take (skeleton, skin, mesh,
//! animation) and its GLB / `.gltf` containers; the rig exporter reuses its pieces.

use std::path::Path;

use glam::{Mat4, Quat, Vec3};
use gltf_json as json;
use json::validation::{Checked::Valid, USize64};
use json::Index;

use super::ExportError;
use crate::body::character::{Character, Surface};
use crate::body::{Skeleton, JOINT_COUNT, JOINT_NAMES, PARENTS};
use crate::motion::Motion;

/// Rotation taking our Z-up, −Y-facing axes to glTF's Y-up, +Z-facing ones:
/// (x, y, z) → (x, z, −y).
pub fn gltf_from_moco() -> Quat {
    Quat::from_rotation_x(-std::f32::consts::FRAC_PI_2)
}

/// What to write.
#[derive(Clone, Debug, PartialEq)]
pub struct GltfOptions {
    /// Frame rate of the animation keys (the take is resampled to it).
    pub fps: f32,
    /// Write the skeleton and its animation without the character's mesh.
    pub skeleton_only: bool,
    /// Remove the pelvis's horizontal motion (the take plays on the spot).
    pub in_place: bool,
    /// Name of the animation (the clip name game engines show).
    pub animation_name: String,
    /// Weights of the default human's ARKit face shapes per frame (`moco generate` makes
    /// them from the scene's speech); None: from the take alone (jaw joint and blinks).
    pub face_curves: Option<crate::encode::face::FaceCurves>,
    /// The take is a seamless loop (its scene's `loop`): the clip is named with the
    /// engines' loop suffix and its extras say so ([`GltfOptions::clip_name`]).
    pub looped: bool,
}

/// The suffix Godot's importer loops a clip by (`_loop` or `-loop`); Unity and Unreal
/// users tick Loop Time / Looping themselves, guided by the clip's extras.
pub const LOOP_SUFFIX: &str = "_loop";

impl GltfOptions {
    /// The animation's name: `animation_name`, with [`LOOP_SUFFIX`] when looped.
    pub fn clip_name(&self) -> String {
        let lower = self.animation_name.to_lowercase();
        if self.looped && !(lower.ends_with("_loop") || lower.ends_with("-loop")) {
            format!("{}{LOOP_SUFFIX}", self.animation_name)
        } else {
            self.animation_name.clone()
        }
    }

    /// The animation's extras: whether it loops and whether the root moves, for engine
    /// import scripts (`{"moco": {"loop", "root_motion", "fps"}}`).
    pub fn clip_extras(&self) -> serde_json::Value {
        serde_json::json!({ "moco": { "loop": self.looped, "root_motion": !self.in_place, "fps": self.fps } })
    }
}

impl Default for GltfOptions {
    fn default() -> Self {
        GltfOptions {
            fps: 30.0,
            skeleton_only: false,
            in_place: false,
            animation_name: "take".to_string(),
            face_curves: None,
            looped: false,
        }
    }
}

/// Where a `.gltf` keeps its binary buffer.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BufferPlacement {
    /// Inside the JSON as a base64 `data:` URI (one self-contained file).
    Embedded,
    /// In a `.bin` file of the same name beside the `.gltf`. Two exports to one path
    /// at once can leave a `.gltf` of one with the `.bin` of the other; the program's
    /// own exports use [`BufferPlacement::Paired`].
    Sidecar,
    /// In `NAME.<content hash>.bin` beside `NAME.gltf`: the `.bin` is written first and
    /// the `.gltf`, renamed into place last, names its own buffer, so a reader never
    /// sees a mismatched pair; older `NAME.*.bin` files are removed afterwards.
    Paired,
}

/// Checks that a character can be written: sizes, indices and values agree. `what`
/// names the output in errors.
pub fn check_character(ch: &Character, what: &str) -> Result<(), ExportError> {
    let n = ch.positions.len();
    let bad = |m: String| ExportError::Invalid {
        path: what.to_string(),
        message: format!("character `{}`: {m}", ch.name),
    };
    if n == 0 || ch.indices.is_empty() || !ch.indices.len().is_multiple_of(3) {
        return Err(bad(format!(
            "{n} vertices and {} indices (need a non-empty triangle list)",
            ch.indices.len()
        )));
    }
    if ch.normals.len() != n || ch.joints.len() != n || ch.weights.len() != n {
        return Err(bad(format!(
            "{n} positions but {} normals, {} joint sets, {} weight sets",
            ch.normals.len(),
            ch.joints.len(),
            ch.weights.len()
        )));
    }
    if let Some(uv) = &ch.uvs {
        if uv.len() != n {
            return Err(bad(format!("{n} positions but {} texture coordinates", uv.len())));
        }
    }
    if let Some(i) = ch.indices.iter().find(|&&i| i as usize >= n) {
        return Err(bad(format!("index {i} is past the {n} vertices")));
    }
    if let Some(v) = ch
        .joints
        .iter()
        .position(|j| j.iter().any(|&k| k as usize >= JOINT_COUNT))
    {
        return Err(bad(format!("vertex {v} names a joint past the 55")));
    }
    if let Some(v) = (0..n).find(|&v| !ch.positions[v].is_finite() || !ch.normals[v].is_finite()) {
        return Err(bad(format!("vertex {v} is not finite")));
    }
    if let Some(v) = ch.weights.iter().position(|w| {
        let s: f32 = w.iter().sum();
        !(w.iter().all(|x| x.is_finite() && *x >= 0.0) && s > 1e-6)
    }) {
        return Err(bad(format!("vertex {v} has no positive skin weight")));
    }
    for s in &ch.submeshes {
        if (s.first_index + s.index_count) as usize > ch.indices.len() || !s.index_count.is_multiple_of(3) {
            return Err(bad(format!("submesh `{}` runs past the index list", s.name)));
        }
    }
    if let Some(f) = ch.face.as_ref().filter(|f| f.vertex_count != n) {
        return Err(bad(format!(
            "face shapes for {} vertices on a mesh of {n}",
            f.vertex_count
        )));
    }
    if let Some(e) = &ch.expressions {
        if e.offsets.len() != e.count * n || e.offsets.iter().any(|d| !d.is_finite()) {
            return Err(bad(format!(
                "{} expression offsets for {} shapes × {n} vertices, or a non-finite one",
                e.offsets.len(),
                e.count
            )));
        }
    }
    Ok(())
}

/// The GLB of a take, with `character` skinned to it unless `options.skeleton_only`
/// (no character: the skeleton alone).
pub fn glb_bytes(
    motion: &Motion,
    character: Option<&Character>,
    options: &GltfOptions,
) -> Result<Vec<u8>, ExportError> {
    let (root, bin) = build(motion, character, options, "take.glb")?;
    glb_from_parts(&root, bin, "take.glb")
}

/// The `.gltf` JSON of a take and its binary buffer; `bin_uri` is where the JSON says
/// the buffer is (None embeds it as a base64 data URI, and the returned buffer is empty).
pub fn gltf_parts(
    motion: &Motion,
    character: Option<&Character>,
    options: &GltfOptions,
    bin_uri: Option<&str>,
) -> Result<(String, Vec<u8>), ExportError> {
    let (mut root, bin) = build(motion, character, options, "take.gltf")?;
    let bin = match bin_uri {
        Some(uri) => {
            root.buffers[0].uri = Some(uri.to_string());
            bin
        }
        None => {
            root.buffers[0].uri = Some(format!("data:application/octet-stream;base64,{}", base64(&bin)));
            Vec::new()
        }
    };
    let text = root
        .to_string_pretty()
        .map_err(|e| ExportError::write(Path::new("take.gltf"), format!("cannot serialise the glTF JSON: {e}")))?;
    Ok((text, bin))
}

/// Writes a GLB.
pub fn write_glb(
    path: &Path,
    motion: &Motion,
    character: Option<&Character>,
    options: &GltfOptions,
) -> Result<(), ExportError> {
    let (root, bin) = build(motion, character, options, &path.display().to_string())?;
    let bytes = glb_from_parts(&root, bin, &path.display().to_string())?;
    write_file(path, &bytes)
}

/// Writes a `.gltf`, its buffer embedded or in a `.bin` of the same name beside it.
pub fn write_gltf(
    path: &Path,
    motion: &Motion,
    character: Option<&Character>,
    options: &GltfOptions,
    placement: BufferPlacement,
) -> Result<(), ExportError> {
    match placement {
        BufferPlacement::Embedded => {
            let (text, _) = gltf_parts(motion, character, options, None)?;
            write_file(path, text.as_bytes())
        }
        BufferPlacement::Sidecar => {
            let bin_path = path.with_extension("bin");
            let uri = bin_path
                .file_name()
                .and_then(|n| n.to_str())
                .ok_or_else(|| ExportError::write(path, "the file name is not valid UTF-8"))?
                .to_string();
            let (text, bin) = gltf_parts(motion, character, options, Some(&uri_escape(&uri)))?;
            write_file(&bin_path, &bin)?;
            write_file(path, text.as_bytes())
        }
        BufferPlacement::Paired => {
            let started = std::time::SystemTime::now();
            let stem = path
                .file_stem()
                .and_then(|n| n.to_str())
                .ok_or_else(|| ExportError::write(path, "the file name is not valid UTF-8"))?
                .to_string();
            let what = path.display().to_string();
            let (mut root, bin) = build(motion, character, options, &what)?;
            let bin_name = format!("{stem}.{:016x}.bin", crate::fsio::content_hash(&bin));
            root.buffers[0].uri = Some(uri_escape(&bin_name));
            let text = root
                .to_string_pretty()
                .map_err(|e| ExportError::write(path, format!("cannot serialise the glTF JSON: {e}")))?;
            let bin_path = path.with_file_name(&bin_name);
            crate::fsio::write_atomic(&bin_path, &bin)
                .map_err(|e| ExportError::write(path, format!("its buffer {bin_name}: {}", e.message)))?;
            write_file(path, text.as_bytes())?;
            remove_stale_buffers(path, &stem, &bin_name, started);
            Ok(())
        }
    }
}

/// Removes `STEM.<16 hex>.bin` beside `path` other than `keep`, written before this
/// export began (a newer one belongs to an export still running, whose `.gltf` will
/// name it).
fn remove_stale_buffers(path: &Path, stem: &str, keep: &str, started: std::time::SystemTime) {
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(hash) = name
            .strip_prefix(stem)
            .and_then(|r| r.strip_prefix('.'))
            .and_then(|r| r.strip_suffix(".bin"))
        else {
            continue;
        };
        if name == keep || hash.len() != 16 || !hash.bytes().all(|b| b.is_ascii_hexdigit()) {
            continue;
        }
        let older = e.metadata().and_then(|m| m.modified()).is_ok_and(|t| t < started);
        if older {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

/// Every file an export writes goes through the one atomic writer.
pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    crate::fsio::write_atomic(path, bytes).map_err(|e| ExportError::write(path, e.message))
}

pub(crate) fn glb_from_parts(root: &json::Root, bin: Vec<u8>, what: &str) -> Result<Vec<u8>, ExportError> {
    let text = root
        .to_vec()
        .map_err(|e| ExportError::write(Path::new(what), format!("cannot serialise the glTF JSON: {e}")))?;
    glb_from_json(text, bin, what)
}

/// A GLB of serialised glTF JSON and its binary chunk, checked by
/// [`check_glb`](super::glb_check::check_glb) (every GLB the program writes is made here).
pub(crate) fn glb_from_json(text: Vec<u8>, mut bin: Vec<u8>, what: &str) -> Result<Vec<u8>, ExportError> {
    pad4(&mut bin);
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header {
            magic: *b"glTF",
            version: 2,
            // Recomputed by the writer.
            length: 0,
        },
        json: std::borrow::Cow::Owned(text),
        bin: if bin.is_empty() {
            None
        } else {
            Some(std::borrow::Cow::Owned(bin))
        },
    };
    let bytes = glb
        .to_vec()
        .map_err(|e| ExportError::write(Path::new(what), format!("cannot assemble the GLB: {e}")))?;
    // Finite floats and indices in bounds, before any file is touched.
    super::glb_check::check_glb(&bytes, what)?;
    Ok(bytes)
}

fn pad4(bin: &mut Vec<u8>) {
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
}

/// Percent-escapes what a URI may not hold literally (spaces, `%`, `#`, `?`, non-ASCII).
fn uri_escape(name: &str) -> String {
    let mut s = String::new();
    for b in name.bytes() {
        if b.is_ascii_alphanumeric() || b"-._~".contains(&b) {
            s.push(b as char);
        } else {
            s.push_str(&format!("%{b:02X}"));
        }
    }
    s
}

/// Standard base64 with padding (RFC 4648), for data URIs.
pub(crate) fn base64(data: &[u8]) -> String {
    const ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
    let mut s = String::with_capacity(data.len().div_ceil(3) * 4);
    for chunk in data.chunks(3) {
        let b = [chunk[0], *chunk.get(1).unwrap_or(&0), *chunk.get(2).unwrap_or(&0)];
        let n = (b[0] as u32) << 16 | (b[1] as u32) << 8 | b[2] as u32;
        for k in 0..4 {
            if k <= chunk.len() {
                s.push(ALPHABET[(n >> (18 - 6 * k) & 63) as usize] as char);
            } else {
                s.push('=');
            }
        }
    }
    s
}

/// Accumulates buffer views and accessors over one binary buffer.
pub(crate) struct BufferBuilder<'a> {
    pub root: &'a mut json::Root,
    pub bin: &'a mut Vec<u8>,
    pub buffer: Index<json::Buffer>,
}

impl BufferBuilder<'_> {
    fn view(&mut self, bytes: &[u8], target: Option<json::buffer::Target>) -> Index<json::buffer::View> {
        pad4(self.bin);
        let offset = self.bin.len();
        self.bin.extend_from_slice(bytes);
        self.root.push(json::buffer::View {
            buffer: self.buffer,
            byte_length: USize64::from(bytes.len()),
            byte_offset: Some(USize64::from(offset)),
            byte_stride: None,
            name: None,
            target: target.map(Valid),
            extensions: None,
            extras: Default::default(),
        })
    }

    fn accessor(
        &mut self,
        bytes: &[u8],
        count: usize,
        component: json::accessor::ComponentType,
        type_: json::accessor::Type,
        target: Option<json::buffer::Target>,
        bounds: Option<(Vec<f32>, Vec<f32>)>,
    ) -> Index<json::Accessor> {
        let view = self.view(bytes, target);
        let (min, max) = match bounds {
            Some((lo, hi)) => (Some(serde_json::json!(lo)), Some(serde_json::json!(hi))),
            None => (None, None),
        };
        self.root.push(json::Accessor {
            buffer_view: Some(view),
            byte_offset: None,
            count: USize64::from(count),
            component_type: Valid(json::accessor::GenericComponentType(component)),
            extensions: None,
            extras: Default::default(),
            type_: Valid(type_),
            min,
            max,
            name: None,
            normalized: false,
            sparse: None,
        })
    }

    /// A float accessor of `values` in groups of `width` (1, 2, 3, 4 or 16 components),
    /// with min/max when `bounds`.
    pub fn floats(
        &mut self,
        values: &[f32],
        width: usize,
        target: Option<json::buffer::Target>,
        bounds: bool,
    ) -> Index<json::Accessor> {
        use json::accessor::Type;
        let type_ = match width {
            1 => Type::Scalar,
            2 => Type::Vec2,
            3 => Type::Vec3,
            4 => Type::Vec4,
            _ => Type::Mat4,
        };
        let bounds = bounds.then(|| {
            let mut lo = vec![f32::INFINITY; width];
            let mut hi = vec![f32::NEG_INFINITY; width];
            for g in values.chunks_exact(width) {
                for c in 0..width {
                    lo[c] = lo[c].min(g[c]);
                    hi[c] = hi[c].max(g[c]);
                }
            }
            (lo, hi)
        });
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.accessor(
            &bytes,
            values.len() / width,
            json::accessor::ComponentType::F32,
            type_,
            target,
            bounds,
        )
    }

    fn u32s(&mut self, values: &[u32], target: json::buffer::Target) -> Index<json::Accessor> {
        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.accessor(
            &bytes,
            values.len(),
            json::accessor::ComponentType::U32,
            json::accessor::Type::Scalar,
            Some(target),
            None,
        )
    }

    fn joint_sets(&mut self, joints: &[[u16; 4]]) -> Index<json::Accessor> {
        let bytes: Vec<u8> = joints.iter().flatten().map(|&j| j as u8).collect();
        self.accessor(
            &bytes,
            joints.len(),
            json::accessor::ComponentType::U8,
            json::accessor::Type::Vec4,
            Some(json::buffer::Target::ArrayBuffer),
            None,
        )
    }
}

/// One animation sampler + channel, LINEAR.
pub(crate) fn push_channel(
    animation: &mut json::Animation,
    input: Index<json::Accessor>,
    output: Index<json::Accessor>,
    node: Index<json::Node>,
    path: json::animation::Property,
) {
    let sampler = Index::push(
        &mut animation.samplers,
        json::animation::Sampler {
            extensions: None,
            extras: Default::default(),
            input,
            interpolation: Valid(json::animation::Interpolation::Linear),
            output,
        },
    );
    animation.channels.push(json::animation::Channel {
        sampler,
        target: json::animation::Target {
            extensions: None,
            extras: Default::default(),
            node,
            path: Valid(path),
        },
        extensions: None,
        extras: Default::default(),
    });
}

/// Key times in seconds of `frames` frames at `fps`.
pub(crate) fn key_times(frames: usize, fps: f32) -> Vec<f32> {
    (0..frames).map(|k| (k as f64 / fps as f64) as f32).collect()
}

/// Makes each joint's quaternion track continuous (q and −q are one rotation; a sign
/// flip between keys would make LINEAR interpolation take the long way round).
pub(crate) fn continuous(track: &mut [Quat]) {
    for k in 1..track.len() {
        if track[k].dot(track[k - 1]) < 0.0 {
            track[k] = -track[k];
        }
    }
}

/// The take as the exporters write it: checked, resampled to `fps` (rates within 0.01 %
/// count as equal), its horizontal root motion removed if `in_place`. `what` names the
/// output in errors.
pub fn prepared_take(motion: &Motion, fps: f32, in_place: bool, what: &str) -> Result<Motion, ExportError> {
    motion.validate(what).map_err(|e| ExportError::Invalid {
        path: what.to_string(),
        message: format!("the take cannot be exported: {e}"),
    })?;
    if motion.frame_count() == 0 {
        return Err(ExportError::Invalid {
            path: what.to_string(),
            message: "the take has no frames".into(),
        });
    }
    if !(fps.is_finite() && fps > 0.0 && fps <= 1000.0) {
        return Err(ExportError::Invalid {
            path: what.to_string(),
            message: format!("frame rate {fps} is not between 0 and 1000 frames per second"),
        });
    }
    // Before resampling allocates: a few frames at a tiny source rate are hours of take.
    use crate::limits::{MAX_DURATION_SECS, MAX_FRAMES};
    let secs = motion.frame_count().saturating_sub(1) as f64 / motion.fps as f64;
    let out_frames = secs * fps as f64 + 1.0;
    if secs > MAX_DURATION_SECS as f64 || out_frames > MAX_FRAMES as f64 {
        return Err(ExportError::Invalid {
            path: what.to_string(),
            message: format!(
                "the take is {secs:.0} s ({} frames at {} fps), {out_frames:.0} frames at {fps} fps; allowed: at most {MAX_DURATION_SECS} s and {MAX_FRAMES} frames — trim it or lower --fps",
                motion.frame_count(),
                motion.fps
            ),
        });
    }
    // A BVH's frame time (0.033333 s) is 30.00003 fps; resampling that to 30 would drop the
    // last frame for a 3 µs shortfall, so rates this close count as the same.
    let mut m = if (fps - motion.fps).abs() <= 1e-4 * fps {
        Motion { fps, ..motion.clone() }
    } else {
        motion.resampled(fps)
    };
    if in_place {
        for t in m.root_translation.iter_mut() {
            t.x = 0.0;
            t.y = 0.0;
        }
    }
    Ok(m)
}

/// [`prepared_take`] as `options` ask: a looped take written in place also loses the
/// heading it gains over one cycle (spread evenly over its frames), so its last key is
/// its first and an engine's loop does not snap round at the wrap; with root motion
/// the turn is the engine's to accumulate, as the travel is.
pub fn prepared_for(motion: &Motion, options: &GltfOptions, what: &str) -> Result<Motion, ExportError> {
    let mut m = prepared_take(motion, options.fps, options.in_place, what)?;
    let n = m.frame_count();
    if options.in_place && options.looped && n > 1 {
        use crate::body::rotation::{rot_z, wrap_angle, yaw_of};
        let drift = wrap_angle(yaw_of(m.frame_rotations(n - 1)[0]) - yaw_of(m.frame_rotations(0)[0]));
        for f in 0..n {
            let q = &mut m.local_rotations[f * crate::body::JOINT_COUNT];
            *q = (rot_z(-drift * f as f32 / (n - 1) as f32) * *q).normalize();
        }
    }
    Ok(m)
}

/// The take's animation: every joint's rotation, the root's translation and, with a
/// morphing mesh (`morph`: its node, its target count and whether they are face shapes),
/// the morph weights.
fn animation_of(
    bb: &mut BufferBuilder,
    take: &Motion,
    options: &GltfOptions,
    c: Quat,
    morph: Option<(Index<json::Node>, usize, bool)>,
) -> json::Animation {
    let frames = take.frame_count();
    let input = {
        let times = key_times(frames, options.fps);
        bb.floats(&times, 1, None, true)
    };
    let mut animation = json::Animation {
        extensions: None,
        extras: serde_json::value::to_raw_value(&options.clip_extras()).ok(),
        channels: Vec::new(),
        name: Some(options.clip_name()),
        samplers: Vec::new(),
    };
    for j in 0..JOINT_COUNT {
        let mut track: Vec<Quat> = (0..frames)
            .map(|f| (c * take.frame_rotations(f)[j] * c.conjugate()).normalize())
            .collect();
        continuous(&mut track);
        let values: Vec<f32> = track.iter().flat_map(|q| q.to_array()).collect();
        let output = bb.floats(&values, 4, None, false);
        push_channel(
            &mut animation,
            input,
            output,
            Index::new(j as u32),
            json::animation::Property::Rotation,
        );
    }
    let translation: Vec<f32> = take.root_translation.iter().flat_map(|t| (c * *t).to_array()).collect();
    let output = bb.floats(&translation, 3, None, false);
    push_channel(
        &mut animation,
        input,
        output,
        Index::new(0),
        json::animation::Property::Translation,
    );
    if let Some((node, morph_count, face_morphs)) = morph {
        let w = if face_morphs {
            super::morph::face_weights(take, options.face_curves.as_ref(), options.fps, morph_count)
        } else {
            let mut w = Vec::with_capacity(frames * morph_count);
            for f in 0..frames {
                let e =
                    &take.expressions[f * crate::motion::EXPRESSION_COUNT..(f + 1) * crate::motion::EXPRESSION_COUNT];
                w.extend((0..morph_count).map(|k| e.get(k).copied().unwrap_or(0.0)));
            }
            w
        };
        let output = bb.floats(&w, 1, None, false);
        push_channel(
            &mut animation,
            input,
            output,
            node,
            json::animation::Property::MorphTargetWeights,
        );
    }
    animation
}

/// The glTF document and its binary buffer.
fn build(
    motion: &Motion,
    character: Option<&Character>,
    options: &GltfOptions,
    what: &str,
) -> Result<(json::Root, Vec<u8>), ExportError> {
    let take = prepared_for(motion, options, what)?;
    if let Some(ch) = character {
        check_character(ch, what)?;
    }
    let skeleton = character.map(|ch| ch.skeleton.clone()).unwrap_or_else(Skeleton::rest);
    let mesh = if options.skeleton_only { None } else { character };
    let c = gltf_from_moco();
    // The bind pose is the rest skeleton standing on the floor (so is the mesh, shifted
    // up from the character's pelvis-at-origin rest), every joint frame world-aligned.
    let pelvis_bind = Vec3::new(0.0, 0.0, skeleton.rest_pelvis_height());

    let mut root = json::Root {
        asset: json::Asset {
            generator: Some(format!("MOCO Studio {}", env!("CARGO_PKG_VERSION"))),
            ..Default::default()
        },
        ..Default::default()
    };
    let mut bin = Vec::new();
    let buffer = root.push(json::Buffer {
        byte_length: USize64(0),
        name: None,
        uri: None,
        extensions: None,
        extras: Default::default(),
    });
    push_joint_nodes(&mut root, &skeleton, c, pelvis_bind);
    let mut bb = BufferBuilder {
        root: &mut root,
        bin: &mut bin,
        buffer,
    };
    let skin = push_skin(&mut bb, &skeleton, c, pelvis_bind);
    let mut scene_nodes = vec![Index::new(0)];
    let mut morph = None;
    if let Some(m) = mesh {
        let (node, morph_count, face_morphs) = push_mesh_node(&mut bb, m, skin, c, pelvis_bind);
        scene_nodes.push(node);
        if morph_count > 0 {
            morph = Some((node, morph_count, face_morphs));
        }
    }

    let animation = animation_of(&mut bb, &take, options, c, morph);
    pad4(bb.bin);
    root.push(animation);
    root.buffers[0].byte_length = USize64::from(bin.len());
    let scene = root.push(json::Scene {
        extensions: None,
        extras: Default::default(),
        name: Some("take".into()),
        nodes: scene_nodes,
    });
    root.scene = Some(scene);
    Ok((root, bin))
}

/// The joint nodes, first in the document: node j is SMPL-X joint j, at its bind offset.
fn push_joint_nodes(root: &mut json::Root, skeleton: &Skeleton, c: Quat, pelvis_bind: Vec3) {
    for j in 0..JOINT_COUNT {
        let children: Vec<Index<json::Node>> = (0..JOINT_COUNT)
            .filter(|&k| PARENTS[k] == j as i32)
            .map(|k| Index::new(k as u32))
            .collect();
        let t = if j == 0 {
            c * pelvis_bind
        } else {
            c * skeleton.offsets[j]
        };
        root.push(json::Node {
            name: Some(JOINT_NAMES[j].to_string()),
            translation: Some(t.to_array()),
            children: (!children.is_empty()).then_some(children),
            ..Default::default()
        });
    }
}

/// The skin over every joint, with the inverse binds of the floor-standing rest pose.
fn push_skin(bb: &mut BufferBuilder, skeleton: &Skeleton, c: Quat, pelvis_bind: Vec3) -> Index<json::Skin> {
    let rest = skeleton.rest_positions();
    let ibm: Vec<f32> = (0..JOINT_COUNT)
        .flat_map(|j| Mat4::from_translation(-(c * (rest[j] + pelvis_bind))).to_cols_array())
        .collect();
    let ibm = bb.floats(&ibm, 16, None, false);
    bb.root.push(json::Skin {
        extensions: None,
        extras: Default::default(),
        inverse_bind_matrices: Some(ibm),
        joints: (0..JOINT_COUNT).map(|j| Index::new(j as u32)).collect(),
        name: Some("moco_skeleton".into()),
        skeleton: Some(Index::new(0)),
    })
}

type Attributes = std::collections::BTreeMap<json::validation::Checked<json::mesh::Semantic>, Index<json::Accessor>>;

/// The character's skinned mesh and its node: returns the node, its morph target count
/// and whether the targets are face shapes.
fn push_mesh_node(
    bb: &mut BufferBuilder,
    m: &Character,
    skin: Index<json::Skin>,
    c: Quat,
    pelvis_bind: Vec3,
) -> (Index<json::Node>, usize, bool) {
    let attributes = vertex_attributes(bb, m, c, pelvis_bind);
    let targets = morph_targets(bb, m, c);
    let morph_count = targets.len();
    let face_morphs = m.expressions.is_none() && m.face.is_some();
    let primitives = surface_primitives(bb, m, &attributes, &targets);
    let gl_mesh = bb.root.push(json::Mesh {
        extensions: None,
        extras: if face_morphs {
            super::morph::target_names_extras()
        } else {
            Default::default()
        },
        name: Some(m.name.clone()),
        primitives,
        weights: (morph_count > 0).then(|| vec![0.0; morph_count]),
    });
    let node = bb.root.push(json::Node {
        name: Some(m.name.clone()),
        mesh: Some(gl_mesh),
        skin: Some(skin),
        ..Default::default()
    });
    (node, morph_count, face_morphs)
}

/// Positions (standing on the floor), normals, UVs, joints and normalised weights, in
/// glTF's axes; written in this order.
fn vertex_attributes(bb: &mut BufferBuilder, m: &Character, c: Quat, pelvis_bind: Vec3) -> Attributes {
    let positions: Vec<f32> = m
        .positions
        .iter()
        .flat_map(|p| (c * (*p + pelvis_bind)).to_array())
        .collect();
    let normals: Vec<f32> = m
        .normals
        .iter()
        .flat_map(|n| (c * n.normalize_or(Vec3::Z)).to_array())
        .collect();
    let weights: Vec<f32> = m
        .weights
        .iter()
        .flat_map(|w| {
            let s: f32 = w.iter().sum();
            w.map(|x| x / s)
        })
        .collect();
    let array = Some(json::buffer::Target::ArrayBuffer);
    let mut attributes = std::collections::BTreeMap::new();
    attributes.insert(
        Valid(json::mesh::Semantic::Positions),
        bb.floats(&positions, 3, array, true),
    );
    attributes.insert(
        Valid(json::mesh::Semantic::Normals),
        bb.floats(&normals, 3, array, false),
    );
    if let Some(uv) = &m.uvs {
        // OBJ's v runs up, glTF's down.
        let uv: Vec<f32> = uv.iter().flat_map(|t| [t.x, 1.0 - t.y]).collect();
        attributes.insert(
            Valid(json::mesh::Semantic::TexCoords(0)),
            bb.floats(&uv, 2, array, false),
        );
    }
    attributes.insert(Valid(json::mesh::Semantic::Joints(0)), bb.joint_sets(&m.joints));
    attributes.insert(
        Valid(json::mesh::Semantic::Weights(0)),
        bb.floats(&weights, 4, array, false),
    );
    attributes
}

/// The mesh's morph targets: its expression offsets, else its face shapes, else none.
fn morph_targets(bb: &mut BufferBuilder, m: &Character, c: Quat) -> Vec<json::mesh::MorphTarget> {
    let array = Some(json::buffer::Target::ArrayBuffer);
    let n = m.positions.len();
    match &m.expressions {
        Some(e) => (0..e.count)
            .map(|k| {
                let d: Vec<f32> = e.offsets[k * n..(k + 1) * n]
                    .iter()
                    .flat_map(|d| (c * *d).to_array())
                    .collect();
                json::mesh::MorphTarget {
                    positions: Some(bb.floats(&d, 3, array, true)),
                    normals: None,
                    tangents: None,
                }
            })
            .collect(),
        None => match &m.face {
            Some(face) => super::morph::face_targets(face, c, &mut |d| bb.floats(d, 3, array, true)),
            None => Vec::new(),
        },
    }
}

/// One primitive per surface run (skin, eyes), sharing the vertex attributes; one
/// material per surface, made when first used.
fn surface_primitives(
    bb: &mut BufferBuilder,
    m: &Character,
    attributes: &Attributes,
    targets: &[json::mesh::MorphTarget],
) -> Vec<json::mesh::Primitive> {
    let whole = [crate::body::character::Submesh {
        name: m.name.clone(),
        surface: Surface::Skin,
        first_index: 0,
        index_count: m.indices.len() as u32,
    }];
    let runs = if m.submeshes.is_empty() {
        &whole[..]
    } else {
        &m.submeshes[..]
    };
    let mut materials = std::collections::BTreeMap::new();
    let mut primitives = Vec::new();
    for run in runs {
        let range = run.first_index as usize..(run.first_index + run.index_count) as usize;
        let indices = bb.u32s(&m.indices[range], json::buffer::Target::ElementArrayBuffer);
        let key = matches!(run.surface, Surface::Eye);
        let material = *materials.entry(key).or_insert_with(|| push_material(bb, run.surface));
        primitives.push(json::mesh::Primitive {
            attributes: attributes.clone(),
            extensions: None,
            extras: Default::default(),
            indices: Some(indices),
            material: Some(material),
            mode: Valid(json::mesh::Mode::Triangles),
            targets: (!targets.is_empty()).then(|| targets.to_vec()),
        });
    }
    primitives
}

fn push_material(bb: &mut BufferBuilder, surface: Surface) -> Index<json::Material> {
    let (name, color, roughness) = match surface {
        Surface::Skin => ("skin", [0.72, 0.53, 0.44, 1.0], 0.7),
        Surface::Eye => ("eye", [0.9, 0.9, 0.88, 1.0], 0.2),
    };
    bb.root.push(json::Material {
        name: Some(name.into()),
        pbr_metallic_roughness: json::material::PbrMetallicRoughness {
            base_color_factor: json::material::PbrBaseColorFactor(color),
            metallic_factor: json::material::StrengthFactor(0.0),
            roughness_factor: json::material::StrengthFactor(roughness),
            ..Default::default()
        },
        ..Default::default()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn base64_matches_rfc4648_vectors() {
        for (plain, coded) in [
            ("", ""),
            ("f", "Zg=="),
            ("fo", "Zm8="),
            ("foo", "Zm9v"),
            ("foob", "Zm9vYg=="),
            ("fooba", "Zm9vYmE="),
            ("foobar", "Zm9vYmFy"),
        ] {
            assert_eq!(base64(plain.as_bytes()), coded);
        }
    }

    #[test]
    fn basis_change_maps_our_axes_onto_gltfs() {
        let c = gltf_from_moco();
        // Up: +Z → +Y; forward: −Y → +Z; left stays +X.
        assert!((c * Vec3::Z - Vec3::Y).length() < 1e-6);
        assert!((c * -Vec3::Y - Vec3::Z).length() < 1e-6);
        assert!((c * Vec3::X - Vec3::X).length() < 1e-6);
    }
}
