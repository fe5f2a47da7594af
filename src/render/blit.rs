//! The 3D view's image drawn into egui's render pass from a paint callback: one opaque
//! triangle (no blending), the texel under each pixel when the image is the view's size,
//! bilinear when it is smaller (a moving picture on a software adapter, scaled up).
//!
//! Drawn as an egui image instead, the view went through egui's blended textured-triangle
//! pipeline: on llvmpipe the largest single cost of an idle editor frame (about 35 ms of
//! ~65 at 1400×900), for a picture that is opaque anyway.

use eframe::wgpu;

/// The render pass the image is drawn in (egui's): its colour format, samples per pixel
/// and depth attachment, which the pipeline must match.
#[derive(Clone, Copy, Debug)]
pub struct PassFormat {
    pub color: wgpu::TextureFormat,
    pub sample_count: u32,
    pub depth: Option<wgpu::TextureFormat>,
}

/// The blit's pipelines and the bind group of the image it shows.
pub struct ViewBlit {
    texel: wgpu::RenderPipeline,
    filtered: wgpu::RenderPipeline,
    layout: wgpu::BindGroupLayout,
    sampler: wgpu::Sampler,
    image: Option<wgpu::BindGroup>,
}

impl ViewBlit {
    pub fn new(device: &wgpu::Device, pass: PassFormat) -> ViewBlit {
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("moco blit.wgsl"),
            source: wgpu::ShaderSource::Wgsl(include_str!("../../shaders/blit.wgsl").into()),
        });
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("moco blit"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        multisampled: false,
                        sample_type: wgpu::TextureSampleType::Float { filterable: true },
                        view_dimension: wgpu::TextureViewDimension::D2,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("moco blit"),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let srgb = pass.color.is_srgb();
        let pipeline = |label: &str, entry: &str| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some(label),
                layout: Some(&pipeline_layout),
                vertex: wgpu::VertexState {
                    module: &shader,
                    entry_point: Some("vs_main"),
                    compilation_options: Default::default(),
                    buffers: &[],
                },
                primitive: wgpu::PrimitiveState::default(),
                depth_stencil: pass.depth.map(|format| wgpu::DepthStencilState {
                    format,
                    depth_write_enabled: Some(false),
                    depth_compare: Some(wgpu::CompareFunction::Always),
                    stencil: wgpu::StencilState::default(),
                    bias: wgpu::DepthBiasState::default(),
                }),
                multisample: wgpu::MultisampleState {
                    count: pass.sample_count.max(1),
                    mask: !0,
                    alpha_to_coverage_enabled: false,
                },
                fragment: Some(wgpu::FragmentState {
                    module: &shader,
                    entry_point: Some(entry),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format: pass.color,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        let (texel, filtered) = if srgb {
            ("fs_texel_linear", "fs_filtered_linear")
        } else {
            ("fs_texel_gamma", "fs_filtered_gamma")
        };
        ViewBlit {
            texel: pipeline("moco blit texel", texel),
            filtered: pipeline("moco blit filtered", filtered),
            sampler: device.create_sampler(&wgpu::SamplerDescriptor {
                label: Some("moco blit"),
                mag_filter: wgpu::FilterMode::Linear,
                min_filter: wgpu::FilterMode::Linear,
                ..Default::default()
            }),
            layout,
            image: None,
        }
    }

    /// Shows `view` from now on (after the offscreen targets were made anew).
    pub fn set_image(&mut self, device: &wgpu::Device, view: &wgpu::TextureView) {
        self.image = Some(device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("moco blit image"),
            layout: &self.layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: wgpu::BindingResource::TextureView(view),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::Sampler(&self.sampler),
                },
            ],
        }));
    }

    /// Draws the image over the pass's current viewport (egui sets it to the callback's
    /// rect, and the scissor to its clip); `filtered` for a reduced-resolution image.
    pub fn draw(&self, pass: &mut wgpu::RenderPass<'_>, filtered: bool) {
        let Some(image) = &self.image else { return };
        pass.set_pipeline(if filtered { &self.filtered } else { &self.texel });
        pass.set_bind_group(0, image, &[]);
        pass.draw(0..3, 0..1);
    }
}
