// Max pooling over each cloud's points (the PointNet-style encoder's symmetric function):
// forward and backward. CPU reference: src/reference/network.rs.
//
// Contract. X [C, N, F] f32 (C clouds of N points with F features):
//   max_pool_forward:   Y[c, f] = max_n X[c, n, f]; arg[c, f] = the first n attaining it.
//   max_pool_backward:  dX[c, n, f] += dY[c, f] where n == arg[c, f] (a gather per element:
//                       deterministic, no atomics).
//
// Bind group layouts (group 0, bound in order by Gpu::dispatch):
//   max_pool_forward   0 params, 1 x, 2 y (out), 3 arg (out)
//   max_pool_backward  0 params, 1 arg, 2 dy, 3 dx (+=)

struct PoolParams {
    clouds: u32,   // input: C
    points: u32,   // input: N
    features: u32, // input: F
    _pad0: u32,
}

@group(0) @binding(0) var<uniform> params: PoolParams;

fn pool_index(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 64u;
}

@group(0) @binding(1) var<storage, read> fwd_x: array<f32>;          // [C, N, F]
@group(0) @binding(2) var<storage, read_write> fwd_y: array<f32>;    // [C, F]
@group(0) @binding(3) var<storage, read_write> fwd_arg: array<u32>;  // [C, F]

@compute @workgroup_size(64)
fn max_pool_forward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = pool_index(gid, nwg);
    if (id >= params.clouds * params.features) {
        return;
    }
    let c = id / params.features;
    let f = id % params.features;
    let base = c * params.points * params.features + f;
    var best = fwd_x[base];
    var arg = 0u;
    for (var n = 1u; n < params.points; n++) {
        let v = fwd_x[base + n * params.features];
        if (v > best) {
            best = v;
            arg = n;
        }
    }
    fwd_y[id] = best;
    fwd_arg[id] = arg;
}

@group(0) @binding(1) var<storage, read> bwd_arg: array<u32>;       // [C, F]
@group(0) @binding(2) var<storage, read> bwd_dy: array<f32>;        // [C, F]
@group(0) @binding(3) var<storage, read_write> bwd_dx: array<f32>;  // [C, N, F] (+=)

@compute @workgroup_size(64)
fn max_pool_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = pool_index(gid, nwg);
    if (id >= params.clouds * params.points * params.features) {
        return;
    }
    let f = id % params.features;
    let n = (id / params.features) % params.points;
    let c = id / (params.features * params.points);
    let k = c * params.features + f;
    if (bwd_arg[k] == n) {
        bwd_dx[id] += bwd_dy[k];
    }
}
