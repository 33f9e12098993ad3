// Residual add (the geometry network's skip connection): forward and backward.
// CPU reference: src/reference/network.rs.
//
// Contract, over L values:
//   residual_forward:   Y = A + B
//   residual_backward:  dA += dY (the other input's gradient is the same dY, added by a second
//                       dispatch with that buffer bound as dA)
//
// Bind group layouts (group 0, bound in order by Gpu::dispatch):
//   residual_forward   0 params, 1 a, 2 b, 3 y (out)
//   residual_backward  0 params, 1 dy, 2 da (+=)

struct ResidualParams {
    len: u32, // input: L
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: ResidualParams;

fn residual_index(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 64u;
}

@group(0) @binding(1) var<storage, read> fwd_a: array<f32>;        // [L]
@group(0) @binding(2) var<storage, read> fwd_b: array<f32>;        // [L]
@group(0) @binding(3) var<storage, read_write> fwd_y: array<f32>;  // [L]

@compute @workgroup_size(64)
fn residual_forward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = residual_index(gid, nwg);
    if (id >= params.len) {
        return;
    }
    fwd_y[id] = fwd_a[id] + fwd_b[id];
}

@group(0) @binding(1) var<storage, read> bwd_dy: array<f32>;        // [L]
@group(0) @binding(2) var<storage, read_write> bwd_da: array<f32>;  // [L] (+=)

@compute @workgroup_size(64)
fn residual_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = residual_index(gid, nwg);
    if (id >= params.len) {
        return;
    }
    bwd_da[id] += bwd_dy[id];
}
