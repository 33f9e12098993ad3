// Preview shading: a textured, lit mesh for the page's orbit previews and native snapshots.
// Not differentiable and not part of the method; the rasterizer ops live beside it.
//
// Bind group layout (mirrored in src/render/preview.rs, checked by its pipeline layout):
//   @group(0) @binding(0) frame: FrameUniforms          (uniform, vertex + fragment)
//   @group(1) @binding(0) material: MaterialUniforms    (uniform, fragment)
//   @group(1) @binding(1) base_color: texture_2d<f32>   [H, W] RGBA8 sRGB, 1x1 white without one
//   @group(1) @binding(2) base_sampler: sampler         the material's glTF wrap and filter modes
// Vertex buffer 0: [N] { position: vec3f, normal: vec3f, uv: vec2f }, 32 bytes per vertex.
//
// Two pipelines: the surface (preview_vertex / preview_fragment, triangle list, both groups) and
// the wireframe overlay (preview_wire_vertex / preview_wire_fragment, a line list over the mesh's
// unique edges, group 0 only), drawn after the surface in the same pass.

struct FrameUniforms {
    view_proj: mat4x4<f32>,
    // xyz: camera position in object space; w unused.
    eye: vec4<f32>,
    // x: 1 when the target format is not sRGB and the shader must encode; yzw unused.
    flags: vec4<f32>,
};

struct MaterialUniforms {
    // Linear RGBA; multiplies the texture (the texture is white without one).
    base_color_factor: vec4<f32>,
    // x: alpha cutoff (alpha mode MASK), negative when not masked; yzw unused.
    alpha: vec4<f32>,
};

@group(0) @binding(0) var<uniform> frame: FrameUniforms;
@group(1) @binding(0) var<uniform> material: MaterialUniforms;
@group(1) @binding(1) var base_color: texture_2d<f32>;
@group(1) @binding(2) var base_sampler: sampler;

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) world: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) uv: vec2<f32>,
};

@vertex
fn preview_vertex(
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) uv: vec2<f32>,
) -> VertexOut {
    var out: VertexOut;
    out.clip = frame.view_proj * vec4<f32>(position, 1.0);
    out.world = position;
    out.normal = normal;
    out.uv = uv;
    return out;
}

fn linear_to_srgb(c: vec3<f32>) -> vec3<f32> {
    let lo = c * 12.92;
    let hi = 1.055 * pow(c, vec3<f32>(1.0 / 2.4)) - 0.055;
    return select(hi, lo, c <= vec3<f32>(0.0031308));
}

@fragment
fn preview_fragment(in: VertexOut) -> @location(0) vec4<f32> {
    let albedo = textureSample(base_color, base_sampler, in.uv) * material.base_color_factor;
    if (material.alpha.x >= 0.0 && albedo.a < material.alpha.x) {
        discard;
    }
    let to_eye = normalize(frame.eye.xyz - in.world);
    // Degenerate or missing normals fall back to facing the camera rather than going black.
    var n = in.normal;
    if (dot(n, n) < 1e-12) {
        n = to_eye;
    }
    n = normalize(n);
    // Double-sided lighting: inverted normals and back faces are lit as if they faced us.
    if (dot(n, to_eye) < 0.0) {
        n = -n;
    }
    // Headlight: the light sits at the camera, so whatever is seen is lit.
    let diffuse = max(dot(n, to_eye), 0.0);
    let rim = pow(1.0 - diffuse, 3.0) * 0.15;
    let lit = albedo.rgb * (0.25 + 0.75 * diffuse) + vec3<f32>(rim);
    var rgb = clamp(lit, vec3<f32>(0.0), vec3<f32>(1.0));
    if (frame.flags.x > 0.5) {
        rgb = linear_to_srgb(rgb);
    }
    return vec4<f32>(rgb, 1.0);
}

// ---------------------------------------------------------------------------------------------
// Wireframe overlay
// ---------------------------------------------------------------------------------------------

// How far lines are pulled towards the camera, in normalized depth: the edges lie on the
// surface, so without it the surface's own depth hides half of them (the framing keeps depth
// in a tight range around the bounds, where 1e-3 is well under 1% of the radius).
const WIRE_DEPTH_PULL: f32 = 1e-3;
// The page's accent colour (#6aa7ff) in linear RGB.
const WIRE_COLOUR: vec3<f32> = vec3<f32>(0.1441, 0.3864, 1.0);

@vertex
fn preview_wire_vertex(@location(0) position: vec3<f32>) -> @builtin(position) vec4<f32> {
    var clip = frame.view_proj * vec4<f32>(position, 1.0);
    clip.z = max(clip.z - WIRE_DEPTH_PULL * clip.w, 0.0);
    return clip;
}

@fragment
fn preview_wire_fragment() -> @location(0) vec4<f32> {
    var rgb = WIRE_COLOUR;
    if (frame.flags.x > 0.5) {
        rgb = linear_to_srgb(rgb);
    }
    return vec4<f32>(rgb, 1.0);
}
