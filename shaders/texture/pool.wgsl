// Global average pool [H, W, C] -> [C] and the residual add y += skip, the predictor's two
// small elementwise-shaped ops (both under 1% of its time at 256^2).
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   pool_forward_mean      0 params, 1 x, 2 y (out)
//   pool_forward_residual  0 params, 1 y_io (in/out), 2 skip

struct PoolParams {
    pixels: u32,   // H * W
    channels: u32, // C
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: PoolParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;           // [H, W, C]
@group(0) @binding(2) var<storage, read_write> y: array<f32>;     // [C]
@group(0) @binding(1) var<storage, read_write> y_io: array<f32>;  // [H, W, C]
@group(0) @binding(2) var<storage, read> skip: array<f32>;        // [H, W, C]

// One invocation per channel, summing in pixel order (deterministic; the predictor pools an
// 8 x 8 map, so a tree would not pay).
@compute @workgroup_size(64)
fn pool_forward_mean(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let c = gid.x + gid.y * nwg.x * 64u;
    if (c >= params.channels) {
        return;
    }
    var s = 0.0;
    for (var p = 0u; p < params.pixels; p++) {
        s += x[p * params.channels + c];
    }
    y[c] = s / f32(params.pixels);
}

@compute @workgroup_size(64)
fn pool_forward_residual(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i < params.pixels * params.channels) {
        y_io[i] += skip[i];
    }
}
