//! The renderer's GPU state that does not depend on the character: the uniform buffers
//! (globals, one pose per slot) with their bind groups, and the four pipelines (mesh,
//! ghost, floor, overlay) built from the WGSL in shaders/.

use eframe::wgpu;

use super::gpu_character::MeshAttributes;
use super::overlay::OverlayVertex;
use super::scene::{COLOR_FORMAT, DEPTH_FORMAT, POSE_BYTES, POSE_SLOTS};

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
        Pipelines {
            mesh: mesh_pipeline,
            ghost: ghost_pipeline,
            floor: floor_pipeline,
            overlay: overlay_pipeline,
        }
    }
}
