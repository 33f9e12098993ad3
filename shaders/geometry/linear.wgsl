// Fully connected layer of the geometry network, with an optional ReLU: forward and backward. CPU reference: src/reference/network.rs.
//
// Contract. X [R, I] f32 rows, W [O, I] f32 row-major, b [O] f32:
//   linear_forward:           Y[r, o] = act(sum_i X[r, i] W[o, i] + b[o]), act = ReLU when
//                             params.relu != 0, else identity.
//   linear_backward_input:    dX[r, i] += sum_o dZ[r, o] W[o, i]
//   linear_backward_weights:  dW[o, i] += sum_r dZ[r, o] X[r, i];  db[o] += sum_r dZ[r, o]
//   with dZ = dY * (Y > 0) under ReLU (Y is the forward's output), dZ = dY otherwise.
// Every sum is a gather by one invocation in a fixed order: deterministic, no atomics.
//
// Bind group layouts (group 0, bound in order by Gpu::dispatch):
//   linear_forward           0 params, 1 x, 2 w, 3 b, 4 y (out)
//   linear_backward_input    0 params, 1 w, 2 y, 3 dy, 4 dx (+=)
//   linear_backward_weights  0 params, 1 x, 2 y, 3 dy, 4 dw (+=), 5 db (+=)

struct LinearParams {
    rows: u32,    // input: R
    inputs: u32,  // input: I
    outputs: u32, // input: O
    relu: u32,    // input: 1 = ReLU after the affine map, 0 = none
}

@group(0) @binding(0) var<uniform> params: LinearParams;

fn linear_index(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 64u;
}

// ---------------------------------------------------------------------------------------
// forward

@group(0) @binding(1) var<storage, read> fwd_x: array<f32>;        // [R, I]
@group(0) @binding(2) var<storage, read> fwd_w: array<f32>;        // [O, I]
@group(0) @binding(3) var<storage, read> fwd_b: array<f32>;        // [O]
@group(0) @binding(4) var<storage, read_write> fwd_y: array<f32>;  // [R, O]

@compute @workgroup_size(64)
fn linear_forward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = linear_index(gid, nwg);
    if (id >= params.rows * params.outputs) {
        return;
    }
    let r = id / params.outputs;
    let o = id % params.outputs;
    var z = fwd_b[o];
    let xr = r * params.inputs;
    let wo = o * params.inputs;
    for (var i = 0u; i < params.inputs; i++) {
        z += fwd_x[xr + i] * fwd_w[wo + i];
    }
    if (params.relu != 0u) {
        z = max(z, 0.0);
    }
    fwd_y[id] = z;
}

// ---------------------------------------------------------------------------------------
// backward to the input

@group(0) @binding(1) var<storage, read> bi_w: array<f32>;         // [O, I]
@group(0) @binding(2) var<storage, read> bi_y: array<f32>;         // [R, O]
@group(0) @binding(3) var<storage, read> bi_dy: array<f32>;        // [R, O]
@group(0) @binding(4) var<storage, read_write> bi_dx: array<f32>;  // [R, I] (+=)

@compute @workgroup_size(64)
fn linear_backward_input(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = linear_index(gid, nwg);
    if (id >= params.rows * params.inputs) {
        return;
    }
    let r = id / params.inputs;
    let i = id % params.inputs;
    var acc = 0.0;
    for (var o = 0u; o < params.outputs; o++) {
        let k = r * params.outputs + o;
        var dz = bi_dy[k];
        if (params.relu != 0u && bi_y[k] <= 0.0) {
            dz = 0.0;
        }
        acc += dz * bi_w[o * params.inputs + i];
    }
    bi_dx[id] += acc;
}

// ---------------------------------------------------------------------------------------
// backward to the weights and bias: one invocation per (o, i), i = I the bias

@group(0) @binding(1) var<storage, read> bw_x: array<f32>;         // [R, I]
@group(0) @binding(2) var<storage, read> bw_y: array<f32>;         // [R, O]
@group(0) @binding(3) var<storage, read> bw_dy: array<f32>;        // [R, O]
@group(0) @binding(4) var<storage, read_write> bw_dw: array<f32>;  // [O, I] (+=)
@group(0) @binding(5) var<storage, read_write> bw_db: array<f32>;  // [O] (+=)

@compute @workgroup_size(64)
fn linear_backward_weights(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = linear_index(gid, nwg);
    let cols = params.inputs + 1u;
    if (id >= params.outputs * cols) {
        return;
    }
    let o = id / cols;
    let i = id % cols;
    var acc = 0.0;
    for (var r = 0u; r < params.rows; r++) {
        let k = r * params.outputs + o;
        var dz = bw_dy[k];
        if (params.relu != 0u && bw_y[k] <= 0.0) {
            dz = 0.0;
        }
        if (i < params.inputs) {
            acc += dz * bw_x[r * params.inputs + i];
        } else {
            acc += dz;
        }
    }
    if (i < params.inputs) {
        bw_dw[o * params.inputs + i] += acc;
    } else {
        bw_db[o] += acc;
    }
}
