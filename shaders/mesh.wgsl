// Skinned character: linear-blend skinning on the GPU (4 joints per vertex) or
// pre-skinned vertices (vs_preskinned), soft
// lighting (sky/ground hemisphere, a wrapped key light, a camera fill and a rim).

struct Pose {
    skin: array<mat4x4<f32>, 55>,
    tint: vec4<f32>,         // rgb multiplies the albedo; a: opacity
};

@group(1) @binding(0) var<uniform> pose: Pose;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) joints: vec4<u32>,
    @location(3) weights: vec4<f32>,
    @location(4) color: vec4<f32>,
};

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) color: vec4<f32>,
};

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    let m = pose.skin[v.joints.x] * v.weights.x
        + pose.skin[v.joints.y] * v.weights.y
        + pose.skin[v.joints.z] * v.weights.z
        + pose.skin[v.joints.w] * v.weights.w;
    let world = m * vec4<f32>(v.position, 1.0);
    var out: VertexOut;
    out.clip = globals.view_proj * world;
    out.world = world.xyz;
    out.normal = (m * vec4<f32>(v.normal, 0.0)).xyz;
    out.color = vec4<f32>(v.color.rgb * pose.tint.rgb, pose.tint.a);
    return out;
}

// The same vertex skinned on the CPU (software adapters, render/skinning.rs): a
// rasteriser on the CPU runs the shader above per vertex far slower than plain Rust.
struct SkinnedIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(4) color: vec4<f32>,
};

@vertex
fn vs_preskinned(v: SkinnedIn) -> VertexOut {
    var out: VertexOut;
    out.clip = globals.view_proj * vec4<f32>(v.position, 1.0);
    out.world = v.position;
    out.normal = v.normal;
    out.color = vec4<f32>(v.color.rgb * pose.tint.rgb, pose.tint.a);
    return out;
}

@fragment
fn fs_main(in: VertexOut) -> @location(0) vec4<f32> {
    let n = normalize(in.normal);
    let to_eye = normalize(globals.eye.xyz - in.world);
    let hemi = mix(globals.ground.rgb, globals.sky.rgb, 0.5 + 0.5 * n.z);
    // Wrapped diffuse: light reaches a little past the terminator, so shading is soft.
    let wrap = 0.35;
    let key = max((dot(n, globals.key_dir.xyz) + wrap) / (1.0 + wrap), 0.0);
    let fill = 0.25 * max(dot(n, to_eye), 0.0);
    let rim = 0.25 * pow(1.0 - max(dot(n, to_eye), 0.0), 3.0);
    let h = normalize(globals.key_dir.xyz + to_eye);
    let spec = 0.08 * pow(max(dot(n, h), 0.0), 24.0);
    let albedo = in.color.rgb;
    let lit = albedo * (hemi + key * globals.key_color.rgb + fill) + vec3<f32>(rim + spec);
    return encode_srgb(vec4<f32>(lit, in.color.a));
}
