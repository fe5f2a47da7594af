//! The renderer's GPU state that does not depend on the character: the uniform buffers
//! (globals, one pose per slot) with their bind groups, and the four pipelines (mesh,
//! ghost, floor, overlay) built from the WGSL in shaders/.

use eframe::wgpu;

use super::formats::{COLOR_FORMAT, DEPTH_FORMAT, POSE_BYTES, POSE_SLOTS};
use super::gpu_character::MeshAttributes;
use super::overlay::OverlayVertex;
use super::skinning::SkinnedVertex;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
pub(super) struct Globals {
    pub(super) view_proj: [[f32; 4]; 4],
    pub(super) eye: [f32; 4],
    pub(super) key_dir: [f32; 4],
    pub(super) sky: [f32; 4],
    pub(super) ground: [f32; 4],
    pub(super) key_color: [f32; 4],
    pub(super) shadow_points: [[f32; 4]; 4],
    pub(super) floor: [f32; 4],
}

/// The uniform buffers and their bind groups (and layouts, for the pipelines).
pub(super) struct Uniforms {
    pub(super) globals_layout: wgpu::BindGroupLayout,
    pub(super) pose_layout: wgpu::BindGroupLayout,
    pub(super) globals: wgpu::Buffer,
    pub(super) globals_bind: wgpu::BindGroup,
    pub(super) poses: wgpu::Buffer,
    pub(super) pose_bind: wgpu::BindGroup,
    /// Bytes between pose slots (a pose rounded up to the device's uniform alignment).
    pub(super) pose_stride: u64,
}

impl Uniforms {
    pub(super) fn new(device: &wgpu::Device) -> Uniforms {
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
        Uniforms {
            globals_layout,
            pose_layout,
            globals,
            globals_bind,
            poses,
            pose_bind,
            pose_stride,
        }
    }
}

/// The render pipelines.
pub(super) struct Pipelines {
    pub(super) mesh: wgpu::RenderPipeline,
    /// The character from vertices skinned on the CPU ([`super::skinning`]).
    pub(super) mesh_preskinned: wgpu::RenderPipeline,
    pub(super) ghost: wgpu::RenderPipeline,
    pub(super) floor: wgpu::RenderPipeline,
    pub(super) overlay: wgpu::RenderPipeline,
}

impl Pipelines {
    /// `sample_count` is the MSAA level of the targets they draw into.
    pub(super) fn new(
        device: &wgpu::Device,
        globals_layout: &wgpu::BindGroupLayout,
        pose_layout: &wgpu::BindGroupLayout,
        sample_count: u32,
    ) -> Pipelines {
        let mesh_shader = shader_module(device, "moco mesh.wgsl", include_str!("../../shaders/mesh.wgsl"));
        let floor_shader = shader_module(device, "moco floor.wgsl", include_str!("../../shaders/floor.wgsl"));
        let overlay_shader = shader_module(device, "moco overlay.wgsl", include_str!("../../shaders/overlay.wgsl"));
        let mesh_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("moco mesh"),
            bind_group_layouts: &[Some(globals_layout), Some(pose_layout)],
            immediate_size: 0,
        });
        let globals_only = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("moco globals only"),
            bind_group_layouts: &[Some(globals_layout)],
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
        let mesh_buffers = [Some(position_layout.clone()), Some(attribute_layout.clone())];
        let mesh_primitive = wgpu::PrimitiveState {
            topology: wgpu::PrimitiveTopology::TriangleList,
            front_face: wgpu::FrontFace::Ccw,
            cull_mode: Some(wgpu::Face::Back),
            ..Default::default()
        };
        let pipeline = |spec: PipelineSpec| build_pipeline(device, &spec, sample_count);
        let mesh_pipeline = pipeline(PipelineSpec {
            label: "moco mesh",
            vs_entry: "vs_main",
            layout: &mesh_layout,
            shader: &mesh_shader,
            buffers: &mesh_buffers,
            primitive: mesh_primitive,
            depth_stencil: depth_state(true, wgpu::CompareFunction::Less),
            blend: None,
        });
        let skinned_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<SkinnedVertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3],
        };
        let color_only = [wgpu::VertexAttribute {
            format: wgpu::VertexFormat::Unorm8x4,
            offset: std::mem::offset_of!(MeshAttributes, color) as u64,
            shader_location: 4,
        }];
        let color_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<MeshAttributes>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &color_only,
        };
        let mesh_preskinned = pipeline(PipelineSpec {
            label: "moco mesh preskinned",
            vs_entry: "vs_preskinned",
            layout: &mesh_layout,
            shader: &mesh_shader,
            buffers: &[Some(skinned_layout), Some(color_layout)],
            primitive: mesh_primitive,
            depth_stencil: depth_state(true, wgpu::CompareFunction::Less),
            blend: None,
        });
        let ghost_pipeline = pipeline(PipelineSpec {
            label: "moco ghost",
            vs_entry: "vs_main",
            layout: &mesh_layout,
            shader: &mesh_shader,
            buffers: &mesh_buffers,
            primitive: mesh_primitive,
            depth_stencil: depth_state(false, wgpu::CompareFunction::Less),
            blend: Some(alpha_blend),
        });
        let floor_pipeline = pipeline(PipelineSpec {
            label: "moco floor",
            vs_entry: "vs_main",
            layout: &globals_only,
            shader: &floor_shader,
            buffers: &[],
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: depth_state(true, wgpu::CompareFunction::Less),
            blend: Some(alpha_blend),
        });
        let overlay_pipeline = pipeline(PipelineSpec {
            label: "moco overlay",
            vs_entry: "vs_main",
            layout: &globals_only,
            shader: &overlay_shader,
            buffers: &[Some(wgpu::VertexBufferLayout {
                array_stride: std::mem::size_of::<OverlayVertex>() as u64,
                step_mode: wgpu::VertexStepMode::Vertex,
                attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x4],
            })],
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: depth_state(false, wgpu::CompareFunction::LessEqual),
            blend: Some(alpha_blend),
        });
        Pipelines {
            mesh: mesh_pipeline,
            mesh_preskinned,
            ghost: ghost_pipeline,
            floor: floor_pipeline,
            overlay: overlay_pipeline,
        }
    }
}

/// A shader module: `common.wgsl` followed by one of ours.
fn shader_module(device: &wgpu::Device, label: &str, wgsl: &str) -> wgpu::ShaderModule {
    device.create_shader_module(wgpu::ShaderModuleDescriptor {
        label: Some(label),
        source: wgpu::ShaderSource::Wgsl([include_str!("../../shaders/common.wgsl"), wgsl].concat().into()),
    })
}

/// Our depth test: the one depth format, writing or not.
fn depth_state(write: bool, compare: wgpu::CompareFunction) -> wgpu::DepthStencilState {
    wgpu::DepthStencilState {
        format: DEPTH_FORMAT,
        depth_write_enabled: Some(write),
        depth_compare: Some(compare),
        stencil: wgpu::StencilState::default(),
        bias: wgpu::DepthBiasState::default(),
    }
}

/// What differs between the pipelines.
struct PipelineSpec<'a> {
    label: &'a str,
    vs_entry: &'a str,
    layout: &'a wgpu::PipelineLayout,
    shader: &'a wgpu::ShaderModule,
    buffers: &'a [Option<wgpu::VertexBufferLayout<'a>>],
    primitive: wgpu::PrimitiveState,
    depth_stencil: wgpu::DepthStencilState,
    blend: Option<wgpu::BlendState>,
}

/// Every pipeline here: one shader module with its vertex entry and `fs_main`, one colour target,
/// our depth state and `sample_count`-fold multisampling.
fn build_pipeline(device: &wgpu::Device, spec: &PipelineSpec, sample_count: u32) -> wgpu::RenderPipeline {
    device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
        label: Some(spec.label),
        layout: Some(spec.layout),
        vertex: wgpu::VertexState {
            module: spec.shader,
            entry_point: Some(spec.vs_entry),
            compilation_options: Default::default(),
            buffers: spec.buffers,
        },
        primitive: spec.primitive,
        depth_stencil: Some(spec.depth_stencil.clone()),
        multisample: wgpu::MultisampleState {
            count: sample_count,
            mask: !0,
            alpha_to_coverage_enabled: false,
        },
        fragment: Some(wgpu::FragmentState {
            module: spec.shader,
            entry_point: Some("fs_main"),
            compilation_options: Default::default(),
            targets: &[Some(wgpu::ColorTargetState {
                format: COLOR_FORMAT,
                blend: spec.blend,
                write_mask: wgpu::ColorWrites::ALL,
            })],
        }),
        multiview_mask: None,
        cache: None,
    })
}
