//! The 3D viewport renderer, pure wgpu: the skinned character (linear-blend skinning on
//! the GPU, joint matrices in a dynamic uniform buffer), onion-skin ghosts, a grid floor
//! with contact shadows, and paths on the floor (the take's root path, trajectory
//! clips, a path being drawn), into an offscreen colour + depth target.
//!
//! The output is an `Rgba8Unorm` texture holding sRGB-encoded bytes (the shaders light
//! in linear space and encode; that is what egui expects of its textures, and needs no
//! sRGB view reinterpretation, which GL lacks): the editor copies it into egui's pass
//! ([`super::blit::ViewBlit`]), tests and benchmarks read its pixels back ([`SceneRenderer::read_rgba`]). Rendering
//! offscreen keeps the renderer independent of the egui pass's MSAA and depth settings.

use eframe::wgpu;
use glam::{Mat4, Vec2, Vec3};

use super::camera::Camera;
use super::formats::POSE_BYTES;
pub use super::formats::{RenderError, COLOR_FORMAT, MAX_GHOSTS};
pub use super::gpu_character::clustered_indices;
use super::gpu_character::{upload_character, GpuCharacter};
pub use super::overlay::FloorPath;
use super::overlay::{path_triangles, OverlayVertex};
use super::pipelines::{Globals, Pipelines, Uniforms};
use super::skinning::{skin_into, SkinnedVertex};
pub use super::targets::headless_device;
use super::targets::Targets;
use crate::body::character::Character;
use crate::body::skeleton::joint_index;
use crate::body::JOINT_COUNT;

/// Floor size (half-width, metres) around the camera; the grid fades out towards it.
const FLOOR_HALF_WIDTH_M: f32 = 30.0;
/// A translucent extra pose (onion skin).
#[derive(Clone, Debug, PartialEq)]
pub struct Ghost {
    pub world_from_joint: [Mat4; JOINT_COUNT],
    /// 0..1.
    pub opacity: f32,
}

/// Everything one frame shows.
#[derive(Clone, Debug, PartialEq)]
pub struct SceneFrame {
    pub camera: Camera,
    /// The character's `world_from_joint`s; None draws it at rest, standing on the floor.
    pub pose: Option<[Mat4; JOINT_COUNT]>,
    /// Expression coefficients for characters with blend shapes (empty: neutral).
    pub expressions: Vec<f32>,
    /// Weights of the character's ARKit face shapes (`Character::face`; empty: neutral).
    pub face_weights: Vec<f32>,
    pub ghosts: Vec<Ghost>,
    /// Paths on the floor, drawn in order.
    pub paths: Vec<FloorPath>,
    /// Whether to draw the character (false: floor and paths only).
    pub show_character: bool,
    /// Draw the character's coarser mesh (a moving picture at reduced resolution on a
    /// software adapter).
    pub coarse: bool,
}

impl SceneFrame {
    /// The rest pose seen by the default camera.
    pub fn new(camera: Camera) -> SceneFrame {
        SceneFrame {
            camera,
            pose: None,
            expressions: Vec::new(),
            face_weights: Vec::new(),
            ghosts: Vec::new(),
            paths: Vec::new(),
            show_character: true,
            coarse: false,
        }
    }
}

/// Linear background colour (what the floor fades into).
const BACKGROUND: [f64; 3] = [0.16, 0.17, 0.19];

/// GPU resources for drawing [`SceneFrame`]s of one character.
pub struct SceneRenderer {
    sample_count: u32,
    globals: wgpu::Buffer,
    globals_bind: wgpu::BindGroup,
    poses: wgpu::Buffer,
    pose_bind: wgpu::BindGroup,
    pose_stride: u64,
    mesh_pipeline: wgpu::RenderPipeline,
    ghost_pipeline: wgpu::RenderPipeline,
    floor_pipeline: wgpu::RenderPipeline,
    overlay_pipeline: wgpu::RenderPipeline,
    overlay: wgpu::Buffer,
    overlay_capacity: u64,
    character: GpuCharacter,
    character_cpu: Character,
    targets: Option<Targets>,
    /// The character skinned on the CPU ([`Self::set_cpu_skinning`]).
    cpu_skinning: Option<CpuSkinning>,
    mesh_preskinned_pipeline: wgpu::RenderPipeline,
}

/// The CPU skinning path's state: the rest mesh as last morphed (the face), the
/// skinned vertices and their GPU buffer.
struct CpuSkinning {
    rest: Vec<Vec3>,
    skinned: Vec<SkinnedVertex>,
    buffer: wgpu::Buffer,
}

impl CpuSkinning {
    fn new(device: &wgpu::Device, c: &Character) -> CpuSkinning {
        CpuSkinning {
            rest: c.positions.clone(),
            skinned: Vec::with_capacity(c.vertex_count()),
            buffer: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("moco skinned vertices"),
                size: (c.vertex_count().max(1) * std::mem::size_of::<SkinnedVertex>()) as u64,
                usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }),
        }
    }
}

impl SceneRenderer {
    /// Builds pipelines and uploads `character`. `sample_count` is the MSAA level (1 or 4).
    pub fn new(device: &wgpu::Device, character: &Character, sample_count: u32) -> SceneRenderer {
        let sample_count = if sample_count >= 4 { 4 } else { 1 };
        let u = Uniforms::new(device);
        let p = Pipelines::new(device, &u.globals_layout, &u.pose_layout, sample_count);
        let overlay_capacity = 4096 * std::mem::size_of::<OverlayVertex>() as u64;
        let overlay = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("moco overlay"),
            size: overlay_capacity,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        SceneRenderer {
            sample_count,
            globals: u.globals,
            globals_bind: u.globals_bind,
            poses: u.poses,
            pose_bind: u.pose_bind,
            pose_stride: u.pose_stride,
            mesh_pipeline: p.mesh,
            mesh_preskinned_pipeline: p.mesh_preskinned,
            ghost_pipeline: p.ghost,
            floor_pipeline: p.floor,
            overlay_pipeline: p.overlay,
            overlay,
            overlay_capacity,
            character: upload_character(device, character),
            character_cpu: character.clone(),
            targets: None,
            cpu_skinning: None,
        }
    }

    /// Skins the character on the CPU (on) or in the vertex shader (off, the default).
    /// For software adapters, whose vertex shader runs on the CPU as well
    /// ([`super::skinning::skin_into`]). Ghosts stay skinned in the shader (their coarser
    /// mesh is a small part of the cost).
    pub fn set_cpu_skinning(&mut self, device: &wgpu::Device, on: bool) {
        self.cpu_skinning = on.then(|| CpuSkinning::new(device, &self.character_cpu));
        // The face's morphs are blended again into the CPU's rest mesh on the next frame.
        self.character.uploaded_expressions = vec![f32::NAN];
    }

    /// Triangles of the character's full mesh and of the coarser one a moving picture
    /// may use ([`SceneFrame::coarse`]).
    pub fn triangle_counts(&self) -> [u32; 2] {
        [self.character.index_count / 3, self.character.moving_index_count / 3]
    }

    /// Whether the character is skinned on the CPU.
    pub fn cpu_skinning(&self) -> bool {
        self.cpu_skinning.is_some()
    }

    /// The character being drawn.
    pub fn character(&self) -> &Character {
        &self.character_cpu
    }

    /// Replaces the character.
    pub fn set_character(&mut self, device: &wgpu::Device, character: &Character) {
        self.character = upload_character(device, character);
        self.character_cpu = character.clone();
        if self.cpu_skinning.is_some() {
            self.cpu_skinning = Some(CpuSkinning::new(device, character));
        }
    }

    /// MSAA samples per pixel.
    pub fn sample_count(&self) -> u32 {
        self.sample_count
    }

    /// (Re)creates the targets for `size` (physical pixels); true when they changed, so
    /// a texture registered elsewhere (egui) must be re-registered.
    pub fn ensure_size(&mut self, device: &wgpu::Device, size: [u32; 2]) -> bool {
        let size = [size[0].clamp(1, 8192), size[1].clamp(1, 8192)];
        if self.targets.as_ref().is_some_and(|t| t.size == size) {
            return false;
        }
        self.targets = Some(Targets::new(device, size, self.sample_count));
        true
    }

    /// The rendered image's view (after [`Self::ensure_size`]).
    pub fn output_view(&self) -> Option<&wgpu::TextureView> {
        self.targets.as_ref().map(|t| &t.output_view)
    }

    /// Records the draw of `frame` into `encoder` at the current size (see
    /// [`Self::ensure_size`]); uniforms go through `queue.write_buffer`, so submit the
    /// encoder before rendering the next frame with the same renderer.
    pub fn render(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        frame: &SceneFrame,
    ) {
        if self.targets.is_none() {
            self.ensure_size(device, [640, 400]);
        }
        let Some(targets) = self.targets.as_ref() else { return };
        let size = Vec2::new(targets.size[0] as f32, targets.size[1] as f32);
        // The character's pose (rest: standing on the floor).
        let world = frame.pose.unwrap_or_else(|| standing_at_rest(&self.character_cpu));
        self.write_globals(queue, frame, &world, size);
        let ghosts = &frame.ghosts[..frame.ghosts.len().min(MAX_GHOSTS)];
        self.write_poses(queue, &world, ghosts);
        self.update_morphs(queue, frame);
        if frame.show_character {
            self.skin_on_cpu(queue, &world);
        }
        let overlay_vertices = self.upload_overlay(device, queue, &frame.paths);
        self.record_pass(encoder, frame, overlay_vertices, ghosts.len());
    }

    /// The frame's camera, lights and contact shadows into the globals buffer.
    fn write_globals(&self, queue: &wgpu::Queue, frame: &SceneFrame, world: &[Mat4; JOINT_COUNT], size: Vec2) {
        let shadow = if frame.show_character {
            contact_shadows(world)
        } else {
            [[0.0f32; 4]; 4]
        };
        let light = Vec3::new(-0.45, -0.6, 0.75).normalize();
        let eye = frame.camera.eye();
        let globals = Globals {
            view_proj: frame.camera.view_proj(size.x / size.y).to_cols_array_2d(),
            eye: eye.extend(1.0).to_array(),
            key_dir: light.extend(0.0).to_array(),
            sky: [0.40, 0.42, 0.46, 1.0],
            ground: [0.16, 0.14, 0.13, 1.0],
            key_color: [0.78, 0.74, 0.68, 1.0],
            shadow_points: shadow,
            floor: [FLOOR_HALF_WIDTH_M, 1.0, 0.0, 0.0],
        };
        queue.write_buffer(&self.globals, 0, bytemuck::bytes_of(&globals));
    }

    /// Skinning matrices and tints into the pose buffer: slot 0 the character, then the
    /// ghosts.
    fn write_poses(&self, queue: &wgpu::Queue, world: &[Mat4; JOINT_COUNT], ghosts: &[Ghost]) {
        let c = &self.character_cpu;
        let write_pose = |slot: usize, m: &[Mat4; JOINT_COUNT], tint: [f32; 4]| {
            let skin = c.skinning_matrices(m);
            let mut bytes: Vec<u8> = Vec::with_capacity(POSE_BYTES as usize);
            for s in &skin {
                bytes.extend_from_slice(bytemuck::cast_slice(&s.to_cols_array()));
            }
            bytes.extend_from_slice(bytemuck::cast_slice(&tint));
            queue.write_buffer(&self.poses, slot as u64 * self.pose_stride, &bytes);
        };
        write_pose(0, world, [1.0, 1.0, 1.0, 1.0]);
        for (k, g) in ghosts.iter().enumerate() {
            write_pose(
                1 + k,
                &g.world_from_joint,
                [0.55, 0.75, 1.15, g.opacity.clamp(0.0, 1.0)],
            );
        }
    }

    /// Expressions change the rest mesh: blended on the CPU, uploaded when they change.
    fn update_morphs(&mut self, queue: &wgpu::Queue, frame: &SceneFrame) {
        let c = &self.character_cpu;
        let morphs_changed = frame.expressions != self.character.uploaded_expressions
            || frame.face_weights != self.character.uploaded_face;
        if morphs_changed && (c.expressions.is_some() || c.face.is_some()) {
            let p = c.rest_positions_morphed(&frame.expressions, &frame.face_weights);
            queue.write_buffer(&self.character.positions, 0, bytemuck::cast_slice(&p));
            if let Some(cpu) = &mut self.cpu_skinning {
                cpu.rest = p;
            }
            self.character.uploaded_expressions = frame.expressions.clone();
            self.character.uploaded_face = frame.face_weights.clone();
        }
    }

    /// The character skinned at `world` on the CPU and uploaded, when it is skinned there.
    fn skin_on_cpu(&mut self, queue: &wgpu::Queue, world: &[Mat4; JOINT_COUNT]) {
        let c = &self.character_cpu;
        if let Some(cpu) = self.cpu_skinning.as_mut() {
            let skin = c.skinning_matrices(world);
            skin_into(&cpu.rest, &c.normals, &c.joints, &c.weights, &skin, &mut cpu.skinned);
            queue.write_buffer(&cpu.buffer, 0, bytemuck::cast_slice(&cpu.skinned));
        }
    }

    /// The paths' floor triangles into the overlay buffer (grown when too small); returns
    /// how many vertices they are.
    fn upload_overlay(&mut self, device: &wgpu::Device, queue: &wgpu::Queue, paths: &[FloorPath]) -> usize {
        let mut overlay: Vec<OverlayVertex> = Vec::new();
        for path in paths {
            path_triangles(path, &mut overlay);
        }
        let overlay_bytes = (overlay.len() * std::mem::size_of::<OverlayVertex>()) as u64;
        if overlay_bytes > self.overlay_capacity {
            self.overlay_capacity = overlay_bytes.next_power_of_two();
            self.overlay = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("moco overlay"),
                size: self.overlay_capacity,
                usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
        }
        if !overlay.is_empty() {
            queue.write_buffer(&self.overlay, 0, bytemuck::cast_slice(&overlay));
        }
        overlay.len()
    }

    /// The render pass: the character, then the floor, the paths' `overlay_vertices` and
    /// the first `ghost_count` ghosts, from the buffers written before.
    fn record_pass(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        frame: &SceneFrame,
        overlay_vertices: usize,
        ghost_count: usize,
    ) {
        let Some(targets) = self.targets.as_ref() else { return };
        let (view, resolve) = match &targets.multisampled {
            Some(ms) => (ms, Some(&targets.output_view)),
            None => (&targets.output_view, None),
        };
        let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("moco viewport"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view,
                depth_slice: None,
                resolve_target: resolve,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(wgpu::Color {
                        r: srgb_encode(BACKGROUND[0]),
                        g: srgb_encode(BACKGROUND[1]),
                        b: srgb_encode(BACKGROUND[2]),
                        a: 1.0,
                    }),
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &targets.depth,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    store: wgpu::StoreOp::Discard,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        pass.set_bind_group(0, &self.globals_bind, &[]);
        if frame.show_character {
            self.draw_character(&mut pass, frame.coarse);
        }
        // The floor after the opaque character: it is hidden where the body covers it.
        pass.set_pipeline(&self.floor_pipeline);
        pass.draw(0..6, 0..1);
        if overlay_vertices > 0 {
            let overlay_bytes = (overlay_vertices * std::mem::size_of::<OverlayVertex>()) as u64;
            pass.set_pipeline(&self.overlay_pipeline);
            pass.set_vertex_buffer(0, self.overlay.slice(..overlay_bytes));
            pass.draw(0..overlay_vertices as u32, 0..1);
        }
        if ghost_count > 0 {
            self.draw_ghosts(&mut pass, ghost_count);
        }
    }

    /// The character in pose slot 0, skinned on the CPU or in the shader, its full or
    /// `coarse` mesh.
    fn draw_character(&self, pass: &mut wgpu::RenderPass<'_>, coarse: bool) {
        let gc = &self.character;
        pass.set_bind_group(1, &self.pose_bind, &[0]);
        match &self.cpu_skinning {
            Some(cpu) => {
                pass.set_pipeline(&self.mesh_preskinned_pipeline);
                pass.set_vertex_buffer(0, cpu.buffer.slice(..));
            }
            None => {
                pass.set_pipeline(&self.mesh_pipeline);
                pass.set_vertex_buffer(0, gc.positions.slice(..));
            }
        }
        pass.set_vertex_buffer(1, gc.attributes.slice(..));
        let (indices, count) = if coarse {
            (&gc.moving_indices, gc.moving_index_count)
        } else {
            (&gc.indices, gc.index_count)
        };
        pass.set_index_buffer(indices.slice(..), wgpu::IndexFormat::Uint32);
        pass.draw_indexed(0..count, 0, 0..1);
    }

    /// The first `ghost_count` ghosts, pose slots 1.., with their coarser mesh.
    fn draw_ghosts(&self, pass: &mut wgpu::RenderPass<'_>, ghost_count: usize) {
        let gc = &self.character;
        pass.set_pipeline(&self.ghost_pipeline);
        pass.set_vertex_buffer(0, gc.positions.slice(..));
        pass.set_vertex_buffer(1, gc.attributes.slice(..));
        pass.set_index_buffer(gc.ghost_indices.slice(..), wgpu::IndexFormat::Uint32);
        for k in 0..ghost_count {
            let offset = ((1 + k) as u64 * self.pose_stride) as u32;
            pass.set_bind_group(1, &self.pose_bind, &[offset]);
            pass.draw_indexed(0..gc.ghost_index_count, 0, 0..1);
        }
    }

    /// Renders `frame` at `size`, waits, and returns its pixels (sRGB RGBA8): tests,
    /// `moco bench viewport`, screenshots.
    pub fn render_to_image(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        frame: &SceneFrame,
        size: [u32; 2],
    ) -> Result<image::RgbaImage, RenderError> {
        self.ensure_size(device, size);
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("moco offscreen"),
        });
        self.render(device, queue, &mut encoder, frame);
        queue.submit([encoder.finish()]);
        self.read_rgba(device, queue)
    }

    /// Reads the last rendered image back (waits for the GPU).
    pub fn read_rgba(&self, device: &wgpu::Device, queue: &wgpu::Queue) -> Result<image::RgbaImage, RenderError> {
        self.targets
            .as_ref()
            .ok_or(RenderError::NothingRendered)?
            .read_rgba(device, queue)
    }

    /// Waits until the GPU has finished all submitted work (benchmarks).
    pub fn wait_idle(device: &wgpu::Device) -> Result<(), RenderError> {
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| RenderError::Readback(e.to_string()))
    }
}

/// Linear light to the sRGB-encoded value the target stores.
fn srgb_encode(linear: f64) -> f64 {
    if linear <= 0.0031308 {
        linear * 12.92
    } else {
        1.055 * linear.powf(1.0 / 2.4) - 0.055
    }
}

/// `world_from_joint` of `c` at rest, standing on the floor.
fn standing_at_rest(c: &Character) -> [Mat4; JOINT_COUNT] {
    let lift = Vec3::new(0.0, 0.0, c.skeleton.rest_pelvis_height());
    std::array::from_fn(|j| Mat4::from_translation(c.rest_joint_positions[j] + lift))
}

/// Contact shadows of the character at `world`: (x, y, strength, radius) under the
/// pelvis and each foot, darker and tighter near the floor; the fourth is unused.
fn contact_shadows(world: &[Mat4; JOINT_COUNT]) -> [[f32; 4]; 4] {
    let joint_pos = |m: &[Mat4; JOINT_COUNT], name: &str| m[joint_index(name).unwrap_or(0)].w_axis.truncate();
    let mut shadow = [[0.0f32; 4]; 4];
    let blob = |p: Vec3, height: f32, radius: f32| {
        let h = height.max(0.0);
        let t = (h / 0.6).clamp(0.0, 1.0);
        let strength = 0.45 * (1.0 - t * t * (3.0 - 2.0 * t)) + 0.15;
        [p.x, p.y, strength, radius * (1.0 + 1.5 * h)]
    };
    let pelvis = joint_pos(world, "pelvis");
    shadow[0] = blob(pelvis, pelvis.z - 0.9, 0.32);
    for (k, side) in ["left", "right"].iter().enumerate() {
        let a = joint_pos(world, &format!("{side}_ankle"));
        let f = joint_pos(world, &format!("{side}_foot"));
        let m = 0.5 * (a + f);
        shadow[1 + k] = blob(m, m.z - 0.05, 0.11);
    }
    shadow
}
