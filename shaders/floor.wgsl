// The floor (z = 0): a metre grid with 10 cm minor lines, antialiased with screen-space
// derivatives and faded with distance, plus soft contact shadows under the character.


struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
};

@vertex
fn vs_main(@builtin(vertex_index) i: u32) -> VertexOut {
    // A square around the camera's ground point, two triangles.
    let corners = array<vec2<f32>, 6>(
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, -1.0), vec2<f32>(1.0, 1.0),
        vec2<f32>(-1.0, -1.0), vec2<f32>(1.0, 1.0), vec2<f32>(-1.0, 1.0),
    );
    let size = globals.floor.x;
    let c = floor(globals.eye.xy);
    let p = vec3<f32>(c + corners[i] * size, 0.0);
    var out: VertexOut;
    out.clip = globals.view_proj * vec4<f32>(p, 1.0);
    out.world = p;
    return out;
}

// Coverage of grid lines `spacing` apart, `width_px` wide; `px` is metres per pixel.
fn grid_line(xy: vec2<f32>, px: vec2<f32>, spacing: f32, width_px: f32) -> f32 {
    let a = abs(fract(xy / spacing - 0.5) - 0.5) * spacing / max(px, vec2<f32>(1e-6));
    return 1.0 - min(min(a.x, a.y) / width_px, 1.0);
}

@fragment
fn fs_main(in: VertexOut) -> @location(0) vec4<f32> {
    let xy = in.world.xy;
    let px = fwidth(xy);
    let minor = grid_line(xy, px, 0.1, 1.0);
    let major = grid_line(xy, px, 1.0, 1.5);
    let to_eye = in.world - globals.eye.xyz;
    let eye_dist = length(to_eye);
    let fade = 1.0 - smoothstep(0.35 * globals.floor.x, globals.floor.x, length(to_eye.xy));
    // Minor lines vanish where they would alias into a grey wash.
    let minor_fade = 1.0 - smoothstep(4.0, 12.0, eye_dist);
    var color = vec3<f32>(0.42, 0.43, 0.45);
    color = mix(color, vec3<f32>(0.34, 0.35, 0.37), minor * minor_fade * 0.6);
    color = mix(color, vec3<f32>(0.25, 0.26, 0.28), major);
    // Axis lines: X red-ish, Y green-ish (the character faces -Y).
    let axis = vec2<f32>(1.0) - min(abs(xy.yx) / max(px.yx, vec2<f32>(1e-6)) / 1.5, vec2<f32>(1.0));
    color = mix(color, vec3<f32>(0.55, 0.25, 0.22), axis.x * 0.8);
    color = mix(color, vec3<f32>(0.25, 0.45, 0.25), axis.y * 0.8);
    // Contact shadows (radius and strength set on the CPU from each point's height).
    var shade = 1.0;
    for (var k = 0; k < 3; k = k + 1) {
        let s = globals.shadow_points[k];
        let d = (xy - s.xy) / max(s.w, 1e-4);
        shade = shade * (1.0 - s.z * exp(-2.5 * dot(d, d)));
    }
    return encode_srgb(vec4<f32>(color * shade, fade * globals.floor.y));
}
