//! Where frames are drawn: the offscreen colour (+ MSAA) and depth targets, reading the
//! image back, and a headless device for tests and benchmarks.

use eframe::wgpu;

use super::formats::{RenderError, COLOR_FORMAT, DEPTH_FORMAT};

pub(super) struct Targets {
    pub(super) size: [u32; 2],
    pub(super) multisampled: Option<wgpu::TextureView>,
    pub(super) output: wgpu::Texture,
    pub(super) output_view: wgpu::TextureView,
    pub(super) depth: wgpu::TextureView,
}

impl Targets {
    /// Targets of `size` (physical pixels) at `sample_count` samples per pixel.
    pub(super) fn new(device: &wgpu::Device, size: [u32; 2], sample_count: u32) -> Targets {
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
        let multisampled = (sample_count > 1).then(|| {
            texture(
                "moco viewport msaa",
                COLOR_FORMAT,
                sample_count,
                wgpu::TextureUsages::RENDER_ATTACHMENT,
            )
            .create_view(&Default::default())
        });
        let depth = texture(
            "moco viewport depth",
            DEPTH_FORMAT,
            sample_count,
            wgpu::TextureUsages::RENDER_ATTACHMENT,
        )
        .create_view(&Default::default());
        let output_view = output.create_view(&Default::default());
        Targets {
            size,
            multisampled,
            output,
            output_view,
            depth,
        }
    }

    /// Reads the last rendered image back (waits for the GPU).
    pub(super) fn read_rgba(
        &self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
    ) -> Result<image::RgbaImage, RenderError> {
        let t = self;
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
