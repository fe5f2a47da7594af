//! The 3D viewport renderer, pure wgpu: the skinned character (linear-blend skinning on
//! the GPU, joint matrices in a dynamic uniform buffer), onion-skin ghosts, a grid floor
//! with contact shadows, and paths on the floor (the take's root path, trajectory
//! clips, a path being drawn), into an offscreen colour + depth target.
//!
//! The output is an `Rgba8Unorm` texture holding sRGB-encoded bytes (the shaders light
//! in linear space and encode; that is what egui expects of its textures, and needs no
//! sRGB view reinterpretation, which GL lacks): the editor shows it as an egui image,
//! tests and benchmarks read its pixels back ([`SceneRenderer::read_rgba`]). Rendering
//! offscreen keeps the renderer independent of the egui pass's MSAA and depth settings.

use eframe::wgpu;
use eframe::wgpu::util::DeviceExt;
use glam::{Mat4, Vec2, Vec3};

use super::camera::Camera;
use crate::body::character::{Character, Surface};
use crate::body::skeleton::joint_index;
use crate::body::JOINT_COUNT;

/// Format of the rendered image.
pub const COLOR_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Ghost poses drawn at most per frame.
pub const MAX_GHOSTS: usize = 48;
/// Floor size (half-width, metres) around the camera; the grid fades out towards it.
const FLOOR_HALF_WIDTH_M: f32 = 30.0;
/// Paths float this high over the floor so they win the depth test.
const PATH_LIFT_M: f32 = 0.004;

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

/// A polyline on the floor.
#[derive(Clone, Debug, PartialEq)]
pub struct FloorPath {
    /// Points on the floor, metres.
    pub points: Vec<Vec2>,
    /// Linear RGBA.
    pub color: [f32; 4],
    pub width_m: f32,
    /// Draw a handle disc on every point (editable paths).
    pub handles: bool,
    /// A handle drawn larger and brighter (hovered or dragged).
    pub highlighted_handle: Option<usize>,
}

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
        }
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Globals {
    view_proj: [[f32; 4]; 4],
    eye: [f32; 4],
    key_dir: [f32; 4],
    sky: [f32; 4],
    ground: [f32; 4],
    key_color: [f32; 4],
    shadow_points: [[f32; 4]; 4],
    floor: [f32; 4],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct MeshAttributes {
    normal: [f32; 3],
    joints: [u16; 4],
    weights: [f32; 4],
    color: [u8; 4],
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct OverlayVertex {
    position: [f32; 3],
    color: [f32; 4],
}

/// Bytes of one pose in the shader (55 matrices + a tint).
const POSE_BYTES: u64 = (JOINT_COUNT * 64 + 16) as u64;
/// Slots: the character and its ghosts.
const POSE_SLOTS: u64 = 1 + MAX_GHOSTS as u64;

/// Linear background colour (what the floor fades into).
const BACKGROUND: [f64; 3] = [0.16, 0.17, 0.19];

/// Albedo (sRGB bytes) of a surface.
fn surface_color(surface: Surface) -> [u8; 4] {
    match surface {
        Surface::Skin => [198, 160, 138, 255],
        Surface::Eye => [235, 235, 232, 255],
    }
}

struct GpuCharacter {
    positions: wgpu::Buffer,
    attributes: wgpu::Buffer,
    indices: wgpu::Buffer,
    index_count: u32,
    /// A coarser mesh for ghosts (vertex clustering): translucent onion skins do not
    /// need full detail, and software rasterisers pay per triangle.
    ghost_indices: wgpu::Buffer,
    ghost_index_count: u32,
    /// Expression coefficients and face weights last uploaded into `positions`.
    uploaded_expressions: Vec<f32>,
    uploaded_face: Vec<f32>,
}

struct Targets {
    size: [u32; 2],
    multisampled: Option<wgpu::TextureView>,
    output: wgpu::Texture,
    output_view: wgpu::TextureView,
    depth: wgpu::TextureView,
}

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
}

impl SceneRenderer {
    /// Builds pipelines and uploads `character`. `sample_count` is the MSAA level (1 or 4).
    pub fn new(device: &wgpu::Device, character: &Character, sample_count: u32) -> SceneRenderer {
        let sample_count = if sample_count >= 4 { 4 } else { 1 };
        let globals_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("moco globals"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: wgpu::BufferSize::new(std::mem::size_of::<Globals>() as u64),
                },
                count: None,
            }],
        });
        let pose_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("moco pose"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: true,
                    min_binding_size: wgpu::BufferSize::new(POSE_BYTES),
                },
                count: None,
            }],
        });
        let globals = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("moco globals"),
            size: std::mem::size_of::<Globals>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let align = device.limits().min_uniform_buffer_offset_alignment.max(16) as u64;
        let pose_stride = POSE_BYTES.div_ceil(align) * align;
        let poses = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("moco poses"),
            size: pose_stride * POSE_SLOTS,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let globals_bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("moco globals"),
            layout: &globals_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: globals.as_entire_binding(),
            }],
        });
        let pose_bind = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("moco pose"),
            layout: &pose_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                    buffer: &poses,
                    offset: 0,
                    size: wgpu::BufferSize::new(POSE_BYTES),
                }),
            }],
        });
        let mesh_shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("moco mesh.wgsl"),
            source: wgpu::ShaderSource::Wgsl(
                concat!(
                    include_str!("../../shaders/common.wgsl"),
                    include_str!("../../shaders/mesh.wgsl")
                )
                .into(),
            ),
        });
        let floor_shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("moco floor.wgsl"),
            source: wgpu::ShaderSource::Wgsl(
                concat!(
                    include_str!("../../shaders/common.wgsl"),
                    include_str!("../../shaders/floor.wgsl")
                )
                .into(),
            ),
        });
        let overlay_shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("moco overlay.wgsl"),
            source: wgpu::ShaderSource::Wgsl(
                concat!(
                    include_str!("../../shaders/common.wgsl"),
                    include_str!("../../shaders/overlay.wgsl")
                )
                .into(),
            ),
        });
        let mesh_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("moco mesh"),
            bind_group_layouts: &[Some(&globals_layout), Some(&pose_layout)],
            immediate_size: 0,
        });
        let globals_only = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("moco globals only"),
            bind_group_layouts: &[Some(&globals_layout)],
            immediate_size: 0,
        });
        let position_layout = wgpu::VertexBufferLayout {
            array_stride: 12,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &wgpu::vertex_attr_array![0 => Float32x3],
        };
        let attribute_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<MeshAttributes>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &wgpu::vertex_attr_array![1 => Float32x3, 2 => Uint16x4, 3 => Float32x4, 4 => Unorm8x4],
        };
        let alpha_blend = wgpu::BlendState::ALPHA_BLENDING;
        let depth = |write: bool, compare: wgpu::CompareFunction| wgpu::DepthStencilState {
            format: DEPTH_FORMAT,
            depth_write_enabled: Some(write),
            depth_compare: Some(compare),
            stencil: wgpu::StencilState::default(),
            bias: wgpu::DepthBiasState::default(),
        };
        let multisample = wgpu::MultisampleState {
            count: sample_count,
            mask: !0,
            alpha_to_coverage_enabled: false,
        };
        // Every pipeline here: one shader module with `vs_main`/`fs_main`, one colour
        // target, our depth and multisample states.
        let pipeline = |label: &str,
                        layout: &wgpu::PipelineLayout,
                        shader: &wgpu::ShaderModule,
                        buffers: &[Option<wgpu::VertexBufferLayout>],
                        primitive: wgpu::PrimitiveState,
                        depth_stencil: wgpu::DepthStencilState,
                        blend: Option<wgpu::BlendState>| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(layout),
                vertex: wgpu::VertexState {
                    module: shader,
                    entry_point: Some("vs_main"),
                    compilation_options: Default::default(),
                    buffers,
                },
                primitive,
                depth_stencil: Some(depth_stencil),
                multisample,
                fragment: Some(wgpu::FragmentState {
                    module: shader,
                    entry_point: Some("fs_main"),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format: COLOR_FORMAT,
                        blend,
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let mesh_buffers = [Some(position_layout.clone()), Some(attribute_layout.clone())];
        let mesh_primitive = wgpu::PrimitiveState {
            topology: wgpu::PrimitiveTopology::TriangleList,
            front_face: wgpu::FrontFace::Ccw,
            cull_mode: Some(wgpu::Face::Back),
            ..Default::default()
        };
        let mesh_pipeline = pipeline(
            "moco mesh",
            &mesh_layout,
            &mesh_shader,
            &mesh_buffers,
            mesh_primitive,
            depth(true, wgpu::CompareFunction::Less),
            None,
        );
        let ghost_pipeline = pipeline(
            "moco ghost",
            &mesh_layout,
            &mesh_shader,
            &mesh_buffers,
            mesh_primitive,
            depth(false, wgpu::CompareFunction::Less),
            Some(alpha_blend),
        );
        let floor_pipeline = pipeline(
            "moco floor",
            &globals_only,
            &floor_shader,
            &[],
            wgpu::PrimitiveState::default(),
            depth(true, wgpu::CompareFunction::Less),
            Some(alpha_blend),
        );
        let overlay_pipeline = pipeline(
            "moco overlay",
            &globals_only,
            &overlay_shader,
            &[Some(wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<OverlayVertex>() as u64,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x4],
            })],
            wgpu::PrimitiveState::default(),
            depth(false, wgpu::CompareFunction::LessEqual),
            Some(alpha_blend),
        );
        let overlay_capacity = 4096 * std::mem::size_of::<OverlayVertex>() as u64;
        let overlay = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("moco overlay"),
            size: overlay_capacity,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        SceneRenderer {
            sample_count,
            globals,
            globals_bind,
            poses,
            pose_bind,
            pose_stride,
            mesh_pipeline,
            ghost_pipeline,
            floor_pipeline,
            overlay_pipeline,
            overlay,
            overlay_capacity,
            character: upload_character(device, character),
            character_cpu: character.clone(),
            targets: None,
        }
    }

    /// The character being drawn.
    pub fn character(&self) -> &Character {
        &self.character_cpu
    }

    /// Replaces the character.
    pub fn set_character(&mut self, device: &wgpu::Device, character: &Character) {
        self.character = upload_character(device, character);
        self.character_cpu = character.clone();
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
        let extent = wgpu::Extent3d {
            width: size[0],
            height: size[1],
            depth_or_array_layers: 1,
        };
        let texture = |label: &str, format, samples, usage| {
            device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size: extent,
                mip_level_count: 1,
                sample_count: samples,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        let output = texture(
            "moco viewport",
            COLOR_FORMAT,
            1,
            wgpu::TextureUsages::RENDER_ATTACHMENT
                | wgpu::TextureUsages::TEXTURE_BINDING
                | wgpu::TextureUsages::COPY_SRC,
        );
        let multisampled = (self.sample_count > 1).then(|| {
            texture(
                "moco viewport msaa",
                COLOR_FORMAT,
                self.sample_count,
                wgpu::TextureUsages::RENDER_ATTACHMENT,
            )
            .create_view(&Default::default())
        });
        let depth = texture(
            "moco viewport depth",
            DEPTH_FORMAT,
            self.sample_count,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        )
        .create_view(&Default::default());
        let output_view = output.create_view(&Default::default());
        self.targets = Some(Targets {
            size,
            multisampled,
            output,
            output_view,
            depth,
        });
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
        let c = &self.character_cpu;

        // The character's pose (rest: standing on the floor).
        let world = frame.pose.unwrap_or_else(|| {
            let lift = Vec3::new(0.0, 0.0, c.skeleton.rest_pelvis_height());
            std::array::from_fn(|j| Mat4::from_translation(c.rest_joint_positions[j] + lift))
        });
        let joint_pos = |m: &[Mat4; JOINT_COUNT], name: &str| m[joint_index(name).unwrap_or(0)].w_axis.truncate();
        // Contact shadows: (x, y, strength, radius), darker and tighter near the floor.
        let mut shadow = [[0.0f32; 4]; 4];
        let blob = |p: Vec3, height: f32, radius: f32| {
            let h = height.max(0.0);
            let t = (h / 0.6).clamp(0.0, 1.0);
            let strength = 0.45 * (1.0 - t * t * (3.0 - 2.0 * t)) + 0.15;
            [p.x, p.y, strength, radius * (1.0 + 1.5 * h)]
        };
        if frame.show_character {
            let pelvis = joint_pos(&world, "pelvis");
            shadow[0] = blob(pelvis, pelvis.z - 0.9, 0.32);
            for (k, side) in ["left", "right"].iter().enumerate() {
                let a = joint_pos(&world, &format!("{side}_ankle"));
                let f = joint_pos(&world, &format!("{side}_foot"));
                let m = 0.5 * (a + f);
                shadow[1 + k] = blob(m, m.z - 0.05, 0.11);
            }
        }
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

        // Poses: slot 0 the character, then the ghosts.
        let write_pose = |slot: usize, m: &[Mat4; JOINT_COUNT], tint: [f32; 4]| {
            let skin = c.skinning_matrices(m);
            let mut bytes: Vec<u8> = Vec::with_capacity(POSE_BYTES as usize);
            for s in &skin {
                bytes.extend_from_slice(bytemuck::cast_slice(&s.to_cols_array()));
            }
            bytes.extend_from_slice(bytemuck::cast_slice(&tint));
            queue.write_buffer(&self.poses, slot as u64 * self.pose_stride, &bytes);
        };
        write_pose(0, &world, [1.0, 1.0, 1.0, 1.0]);
        let ghosts = &frame.ghosts[..frame.ghosts.len().min(MAX_GHOSTS)];
        for (k, g) in ghosts.iter().enumerate() {
            write_pose(
                1 + k,
                &g.world_from_joint,
                [0.55, 0.75, 1.15, g.opacity.clamp(0.0, 1.0)],
            );
        }

        // Expressions change the rest mesh: blend on the CPU, upload when they change.
        let morphs_changed = frame.expressions != self.character.uploaded_expressions
            || frame.face_weights != self.character.uploaded_face;
        if morphs_changed && (c.expressions.is_some() || c.face.is_some()) {
            let p = c.rest_positions_morphed(&frame.expressions, &frame.face_weights);
            queue.write_buffer(&self.character.positions, 0, bytemuck::cast_slice(&p));
            self.character.uploaded_expressions = frame.expressions.clone();
            self.character.uploaded_face = frame.face_weights.clone();
        }

        // Paths → floor triangles.
        let mut overlay: Vec<OverlayVertex> = Vec::new();
        for path in &frame.paths {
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
        let gc = &self.character;
        if frame.show_character {
            pass.set_pipeline(&self.mesh_pipeline);
            pass.set_bind_group(1, &self.pose_bind, &[0]);
            pass.set_vertex_buffer(0, gc.positions.slice(..));
            pass.set_vertex_buffer(1, gc.attributes.slice(..));
            pass.set_index_buffer(gc.indices.slice(..), wgpu::IndexFormat::Uint32);
            pass.draw_indexed(0..gc.index_count, 0, 0..1);
        }
        // The floor after the opaque character: it is hidden where the body covers it.
        pass.set_pipeline(&self.floor_pipeline);
        pass.draw(0..6, 0..1);
        if !overlay.is_empty() {
            pass.set_pipeline(&self.overlay_pipeline);
            pass.set_vertex_buffer(0, self.overlay.slice(..overlay_bytes));
            pass.draw(0..overlay.len() as u32, 0..1);
        }
        if !ghosts.is_empty() {
            pass.set_pipeline(&self.ghost_pipeline);
            pass.set_vertex_buffer(0, gc.positions.slice(..));
            pass.set_vertex_buffer(1, gc.attributes.slice(..));
            pass.set_index_buffer(gc.ghost_indices.slice(..), wgpu::IndexFormat::Uint32);
            for k in 0..ghosts.len() {
                let offset = ((1 + k) as u64 * self.pose_stride) as u32;
                pass.set_bind_group(1, &self.pose_bind, &[offset]);
                pass.draw_indexed(0..gc.ghost_index_count, 0, 0..1);
            }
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
        let t = self.targets.as_ref().ok_or(RenderError::NothingRendered)?;
        let [w, h] = t.size;
        let row = (w * 4).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT) * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("moco readback"),
            size: row as u64 * h as u64,
            usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::MAP_READ,
            mapped_at_creation: false,
        });
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("moco readback"),
        });
        encoder.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &t.output,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(row),
                    rows_per_image: Some(h),
                },
            },
            wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
        );
        queue.submit([encoder.finish()]);
        let slice = buffer.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| RenderError::Readback(e.to_string()))?;
        rx.recv()
            .map_err(|e| RenderError::Readback(e.to_string()))?
            .map_err(|e| RenderError::Readback(e.to_string()))?;
        let data = slice
            .get_mapped_range()
            .map_err(|e| RenderError::Readback(e.to_string()))?;
        let mut pixels = Vec::with_capacity((w * h * 4) as usize);
        for y in 0..h as usize {
            pixels.extend_from_slice(&data[y * row as usize..y * row as usize + (w * 4) as usize]);
        }
        drop(data);
        buffer.unmap();
        image::RgbaImage::from_raw(w, h, pixels).ok_or_else(|| RenderError::Readback("size mismatch".into()))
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

fn upload_character(device: &wgpu::Device, c: &Character) -> GpuCharacter {
    let mut colors = vec![surface_color(Surface::Skin); c.vertex_count()];
    for s in &c.submeshes {
        let tri = &c.indices[s.first_index as usize..(s.first_index + s.index_count) as usize];
        for &i in tri {
            colors[i as usize] = surface_color(s.surface);
        }
        if s.surface == Surface::Eye && !tri.is_empty() {
            // The iris: the front cap of the eyeball (eyes look along −Y at rest).
            let centre = tri.iter().map(|&i| c.positions[i as usize]).sum::<Vec3>() / tri.len() as f32;
            for &i in tri {
                let d = (c.positions[i as usize] - centre).normalize_or_zero();
                if d.y < -0.8 {
                    colors[i as usize] = [70, 52, 40, 255];
                }
            }
        }
    }
    let attributes: Vec<MeshAttributes> = (0..c.vertex_count())
        .map(|v| MeshAttributes {
            normal: c.normals[v].to_array(),
            joints: c.joints[v],
            weights: c.weights[v],
            color: colors[v],
        })
        .collect();
    let positions = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("moco character positions"),
        contents: bytemuck::cast_slice(&c.positions),
        usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
    });
    let attributes = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("moco character attributes"),
        contents: bytemuck::cast_slice(&attributes),
        usage: wgpu::BufferUsages::VERTEX,
    });
    let indices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("moco character indices"),
        contents: bytemuck::cast_slice(&c.indices),
        usage: wgpu::BufferUsages::INDEX,
    });
    let coarse = clustered_indices(&c.positions, &c.indices, GHOST_CELL_M);
    let ghost_indices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("moco ghost indices"),
        contents: bytemuck::cast_slice(&coarse),
        usage: wgpu::BufferUsages::INDEX,
    });
    GpuCharacter {
        positions,
        attributes,
        indices,
        index_count: c.indices.len() as u32,
        ghost_indices,
        ghost_index_count: coarse.len() as u32,
        uploaded_expressions: Vec::new(),
        uploaded_face: Vec::new(),
    }
}

/// Cell size of the ghosts' vertex clustering.
const GHOST_CELL_M: f32 = 0.03;

/// Vertex-clustering simplification: every vertex snaps to the first vertex of its grid
/// cell, triangles that collapse are dropped. The result indexes the same vertices.
pub fn clustered_indices(positions: &[Vec3], indices: &[u32], cell_m: f32) -> Vec<u32> {
    let mut first: std::collections::HashMap<(i32, i32, i32), u32> = std::collections::HashMap::new();
    let map: Vec<u32> = positions
        .iter()
        .enumerate()
        .map(|(v, p)| {
            let k = (*p / cell_m).floor();
            *first.entry((k.x as i32, k.y as i32, k.z as i32)).or_insert(v as u32)
        })
        .collect();
    let mut out = Vec::new();
    for t in indices.chunks_exact(3) {
        let (a, b, c) = (map[t[0] as usize], map[t[1] as usize], map[t[2] as usize]);
        if a != b && b != c && a != c {
            out.extend([a, b, c]);
        }
    }
    out
}

/// A path as floor triangles: a quad per segment, a disc at every joint (round joins),
/// and handle discs.
fn path_triangles(path: &FloorPath, out: &mut Vec<OverlayVertex>) {
    let z = PATH_LIFT_M;
    let half = 0.5 * path.width_m.max(0.002);
    let color = path.color;
    let mut quad = |a: Vec2, b: Vec2, c: Vec2, d: Vec2, z: f32, color: [f32; 4]| {
        for p in [a, b, c, a, c, d] {
            out.push(OverlayVertex {
                position: [p.x, p.y, z],
                color,
            });
        }
    };
    for w in path.points.windows(2) {
        let dir = (w[1] - w[0]).normalize_or_zero();
        if dir == Vec2::ZERO {
            continue;
        }
        let n = Vec2::new(-dir.y, dir.x) * half;
        quad(w[0] - n, w[1] - n, w[1] + n, w[0] + n, z, color);
    }
    let disc = |out: &mut Vec<OverlayVertex>, c: Vec2, r: f32, z: f32, color: [f32; 4]| {
        const SIDES: usize = 12;
        for k in 0..SIDES {
            let a0 = k as f32 / SIDES as f32 * std::f32::consts::TAU;
            let a1 = (k + 1) as f32 / SIDES as f32 * std::f32::consts::TAU;
            for p in [c, c + r * Vec2::from_angle(a0), c + r * Vec2::from_angle(a1)] {
                out.push(OverlayVertex {
                    position: [p.x, p.y, z],
                    color,
                });
            }
        }
    };
    if path.points.len() > 2 {
        for p in &path.points[1..path.points.len() - 1] {
            disc(out, *p, half, z, color);
        }
    }
    if path.handles {
        let dark = [color[0] * 0.35, color[1] * 0.35, color[2] * 0.35, 1.0];
        for (k, p) in path.points.iter().enumerate() {
            let hot = path.highlighted_handle == Some(k);
            let r = if hot { 0.07 } else { 0.045 };
            disc(out, *p, r, z + 0.001, dark);
            let inner = if hot { [1.0, 0.95, 0.6, 1.0] } else { color };
            disc(out, *p, r * 0.65, z + 0.002, inner);
        }
    }
}

/// A wgpu device on the first adapter (lavapipe on a machine without a GPU), for
/// offscreen rendering in tests and benchmarks. Returns the adapter's description too.
pub fn headless_device() -> Result<(wgpu::Device, wgpu::Queue, String), RenderError> {
    // Vulkan (lavapipe) first, quietly; then every backend (GL/llvmpipe) unless the
    // user chose with WGPU_BACKEND.
    let from_env = wgpu::Backends::from_env();
    let mut last_error = String::new();
    let mut found = None;
    for backends in [from_env.unwrap_or(wgpu::Backends::PRIMARY), wgpu::Backends::all()] {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        desc.backends = backends;
        let instance = wgpu::Instance::new(desc);
        match block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default())) {
            Ok(a) => {
                found = Some(a);
                break;
            }
            Err(e) => last_error = e.to_string(),
        }
        if from_env.is_some() {
            break;
        }
    }
    let adapter = found.ok_or(RenderError::NoAdapter(last_error))?;
    let info = adapter.get_info();
    let (device, queue) = block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        label: Some("moco offscreen"),
        ..Default::default()
    }))
    .map_err(|e| RenderError::Device(e.to_string()))?;
    Ok((device, queue, format!("{} ({:?})", info.name, info.backend)))
}

/// Drives a future to completion on this thread (wgpu's native futures resolve at once).
fn block_on<F: std::future::Future>(future: F) -> F::Output {
    let mut future = std::pin::pin!(future);
    let waker = std::task::Waker::noop();
    let mut cx = std::task::Context::from_waker(waker);
    loop {
        if let std::task::Poll::Ready(v) = future.as_mut().poll(&mut cx) {
            return v;
        }
        std::thread::yield_now();
    }
}
