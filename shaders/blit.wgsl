// The 3D view's image copied into egui's render pass, opaque (no blending): one
// triangle covering the paint callback's viewport. The image holds sRGB-encoded bytes in
// an Rgba8Unorm texture (render/scene.rs); a gamma framebuffer takes them as they are,
// an sRGB one gets them decoded so the hardware re-encodes the same bytes.

struct VertexOutput {
    @builtin(position) position: vec4<f32>,
    @location(0) uv: vec2<f32>,
};

@vertex
fn vs_main(@builtin(vertex_index) i: u32) -> VertexOutput {
    // (0,0), (2,0), (0,2) in uv: a triangle whose [0,1]² part fills the viewport.
    let uv = vec2<f32>(f32((i << 1u) & 2u), f32(i & 2u));
    var out: VertexOutput;
    out.position = vec4<f32>(uv.x * 2.0 - 1.0, 1.0 - uv.y * 2.0, 0.0, 1.0);
    out.uv = uv;
    return out;
}

@group(0) @binding(0) var r_image: texture_2d<f32>;
@group(0) @binding(1) var r_sampler: sampler;

// The texel under the pixel: the image is the viewport's size (a still picture).
fn texel(uv: vec2<f32>) -> vec3<f32> {
    let size = vec2<i32>(textureDimensions(r_image, 0));
    let p = clamp(vec2<i32>(uv * vec2<f32>(size)), vec2<i32>(0, 0), size - vec2<i32>(1, 1));
    return textureLoad(r_image, p, 0).rgb;
}

// Bilinear: a reduced-resolution image scaled up (a moving picture on a software adapter).
fn filtered(uv: vec2<f32>) -> vec3<f32> {
    return textureSample(r_image, r_sampler, uv).rgb;
}

fn linear_from_gamma(srgb: vec3<f32>) -> vec3<f32> {
    let cutoff = srgb < vec3<f32>(0.04045);
    let lower = srgb / vec3<f32>(12.92);
    let higher = pow((srgb + vec3<f32>(0.055)) / vec3<f32>(1.055), vec3<f32>(2.4));
    return select(higher, lower, cutoff);
}

@fragment
fn fs_texel_gamma(in: VertexOutput) -> @location(0) vec4<f32> {
    return vec4<f32>(texel(in.uv), 1.0);
}

@fragment
fn fs_filtered_gamma(in: VertexOutput) -> @location(0) vec4<f32> {
    return vec4<f32>(filtered(in.uv), 1.0);
}

@fragment
fn fs_texel_linear(in: VertexOutput) -> @location(0) vec4<f32> {
    return vec4<f32>(linear_from_gamma(texel(in.uv)), 1.0);
}

@fragment
fn fs_filtered_linear(in: VertexOutput) -> @location(0) vec4<f32> {
    return vec4<f32>(linear_from_gamma(filtered(in.uv)), 1.0);
}
