// Shared by mesh.wgsl, floor.wgsl and overlay.wgsl (prepended to each at build time).

struct Globals {
    view_proj: mat4x4<f32>,
    eye: vec4<f32>,
    key_dir: vec4<f32>,      // towards the light, unit
    sky: vec4<f32>,
    ground: vec4<f32>,
    key_color: vec4<f32>,
    shadow_points: array<vec4<f32>, 4>, // x, y, strength, radius (floor shader)
    floor: vec4<f32>,        // x: floor half-width and fade distance (m), y: floor alpha
};

@group(0) @binding(0) var<uniform> globals: Globals;

// The target is plain Rgba8Unorm holding sRGB-encoded bytes (what egui's textures hold),
// so shading in linear light is encoded here.
fn encode_srgb(c: vec4<f32>) -> vec4<f32> {
    let rgb = clamp(c.rgb, vec3<f32>(0.0), vec3<f32>(1.0));
    let lower = rgb * 12.92;
    let higher = 1.055 * pow(rgb, vec3<f32>(1.0 / 2.4)) - 0.055;
    return vec4<f32>(select(higher, lower, rgb < vec3<f32>(0.0031308)), c.a);
}
