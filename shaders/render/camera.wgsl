// Object positions to clip space for V views, and the gradient back.
// Bindings (both entries): 0 params (uniform), 1 matrices [V] mat4x4 column-major,
// transform_forward: 2 positions [N, 3], 3 clip [V, N, 4] (out)
// transform_backward: 2 dclip [V, N, 4], 3 dpositions [N, 3] (out, overwritten)

struct CameraParams {
    views: u32,
    vertices: u32,
    _pad0: u32,
    _pad1: u32,
}

const WG: u32 = 64u;

@group(0) @binding(0) var<uniform> params: CameraParams;
@group(0) @binding(1) var<storage, read> matrices: array<mat4x4<f32>>;      // [V]
@group(0) @binding(2) var<storage, read> positions: array<f32>;            // [N, 3]
@group(0) @binding(3) var<storage, read_write> clip: array<vec4<f32>>;     // [V, N, 4]

@compute @workgroup_size(64)
fn transform_forward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= params.views * params.vertices) { return; }
    let v = i / params.vertices;
    let n = i % params.vertices;
    let p = vec4<f32>(positions[3u * n], positions[3u * n + 1u], positions[3u * n + 2u], 1.0);
    clip[i] = matrices[v] * p;
}

@group(0) @binding(2) var<storage, read> dclip: array<vec4<f32>>;                // [V, N, 4]
@group(0) @binding(3) var<storage, read_write> dpositions: array<f32>;          // [N, 3]

// Gather over views in a fixed order, so the result does not depend on scheduling.
@compute @workgroup_size(64)
fn transform_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let n = gid.x + gid.y * nwg.x * WG;
    if (n >= params.vertices) { return; }
    var d = vec3<f32>(0.0);
    for (var v = 0u; v < params.views; v++) {
        let g = dclip[v * params.vertices + n];
        d += (transpose(matrices[v]) * g).xyz;
    }
    dpositions[3u * n] = d.x;
    dpositions[3u * n + 1u] = d.y;
    dpositions[3u * n + 2u] = d.z;
}
