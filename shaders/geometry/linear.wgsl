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

// ---------------------------------------------------------------------------------------
// vec4 variants, for I % 4 == 0 and O % 4 == 0 (every layer but the first). On lavapipe each
// storage load is a per-lane loop that costs about as much as many FMAs (../shared/LAVAPIPE.md),
// so these load vec4s and keep a 4 x 4 register tile: the scalar kernels above make 2 to 3
// loads per multiply-add, these 1/8 to 1/2. Same sums in the same order per output element
// as the scalar kernels up to the grouping by 4 (results agree to rounding, both are tested
// against the CPU reference). The backward takes dZ precomputed by linear_backward_mask.
//
// Bind group layouts:
//   linear_forward_vec4           0 params, 1 x, 2 w, 3 b, 4 y (out)
//   linear_backward_mask          0 params, 1 y, 2 dy, 3 dz (out)
//   linear_backward_input_vec4    0 params, 1 w, 2 dz, 3 dx (+=)
//   linear_backward_weights_vec4  0 params, 1 x, 2 dz, 3 dw (+=), 4 db (+=)

@group(0) @binding(1) var<storage, read> f4_x: array<vec4<f32>>;        // [R, I / 4]
@group(0) @binding(2) var<storage, read> f4_w: array<vec4<f32>>;        // [O, I / 4]
@group(0) @binding(3) var<storage, read> f4_b: array<vec4<f32>>;        // [O / 4]
@group(0) @binding(4) var<storage, read_write> f4_y: array<vec4<f32>>;  // [R, O / 4]

// One invocation per (r, 4 outputs).
@compute @workgroup_size(64)
fn linear_forward_vec4(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = linear_index(gid, nwg);
    let o4s = params.outputs / 4u;
    if (id >= params.rows * o4s) {
        return;
    }
    let r = id / o4s;
    let o4 = id % o4s;
    let i4s = params.inputs / 4u;
    let o0 = 4u * o4;
    var acc = vec4<f32>(0.0);
    for (var i4 = 0u; i4 < i4s; i4++) {
        let xv = f4_x[r * i4s + i4];
        acc += vec4<f32>(
            dot(xv, f4_w[o0 * i4s + i4]),
            dot(xv, f4_w[(o0 + 1u) * i4s + i4]),
            dot(xv, f4_w[(o0 + 2u) * i4s + i4]),
            dot(xv, f4_w[(o0 + 3u) * i4s + i4]),
        );
    }
    var z = acc + f4_b[o4];
    if (params.relu != 0u) {
        z = max(z, vec4<f32>(0.0));
    }
    f4_y[id] = z;
}

@group(0) @binding(1) var<storage, read> m_y: array<f32>;         // [R, O]
@group(0) @binding(2) var<storage, read> m_dy: array<f32>;        // [R, O]
@group(0) @binding(3) var<storage, read_write> m_dz: array<f32>;  // [R, O]

// dZ = dY masked by Y > 0 under ReLU (dY otherwise).
@compute @workgroup_size(64)
fn linear_backward_mask(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = linear_index(gid, nwg);
    if (id >= params.rows * params.outputs) {
        return;
    }
    var dz = m_dy[id];
    if (params.relu != 0u && m_y[id] <= 0.0) {
        dz = 0.0;
    }
    m_dz[id] = dz;
}

@group(0) @binding(1) var<storage, read> i4_w: array<vec4<f32>>;         // [O, I / 4]
@group(0) @binding(2) var<storage, read> i4_dz: array<vec4<f32>>;        // [R, O / 4]
@group(0) @binding(3) var<storage, read_write> i4_dx: array<vec4<f32>>;  // [R, I / 4] (+=)

// One invocation per (r, 4 inputs).
@compute @workgroup_size(64)
fn linear_backward_input_vec4(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = linear_index(gid, nwg);
    let i4s = params.inputs / 4u;
    if (id >= params.rows * i4s) {
        return;
    }
    let r = id / i4s;
    let i4 = id % i4s;
    let o4s = params.outputs / 4u;
    var acc = vec4<f32>(0.0);
    for (var o4 = 0u; o4 < o4s; o4++) {
        let dz = i4_dz[r * o4s + o4];
        let o0 = 4u * o4;
        acc += dz.x * i4_w[o0 * i4s + i4];
        acc += dz.y * i4_w[(o0 + 1u) * i4s + i4];
        acc += dz.z * i4_w[(o0 + 2u) * i4s + i4];
        acc += dz.w * i4_w[(o0 + 3u) * i4s + i4];
    }
    i4_dx[id] += acc;
}

@group(0) @binding(1) var<storage, read> w4_x: array<vec4<f32>>;         // [R, I / 4]
@group(0) @binding(2) var<storage, read> w4_dz: array<vec4<f32>>;        // [R, O / 4]
@group(0) @binding(3) var<storage, read_write> w4_dw: array<vec4<f32>>;  // [O, I / 4] (+=)
@group(0) @binding(4) var<storage, read_write> w4_db: array<vec4<f32>>;  // [O / 4] (+=)

// One invocation per (4 outputs, 4 inputs), the last i4 = I / 4 being the bias: a 4 x 4
// tile of dW summed over all rows.
@compute @workgroup_size(64)
fn linear_backward_weights_vec4(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = linear_index(gid, nwg);
    let i4s = params.inputs / 4u;
    let o4s = params.outputs / 4u;
    let cols = i4s + 1u;
    if (id >= o4s * cols) {
        return;
    }
    let o4 = id / cols;
    let i4 = id % cols;
    if (i4 == i4s) {
        var db = vec4<f32>(0.0);
        for (var r = 0u; r < params.rows; r++) {
            db += w4_dz[r * o4s + o4];
        }
        w4_db[o4] += db;
        return;
    }
    var a0 = vec4<f32>(0.0);
    var a1 = vec4<f32>(0.0);
    var a2 = vec4<f32>(0.0);
    var a3 = vec4<f32>(0.0);
    for (var r = 0u; r < params.rows; r++) {
        let xv = w4_x[r * i4s + i4];
        let dz = w4_dz[r * o4s + o4];
        a0 += dz.x * xv;
        a1 += dz.y * xv;
        a2 += dz.z * xv;
        a3 += dz.w * xv;
    }
    let o0 = 4u * o4;
    w4_dw[o0 * i4s + i4] += a0;
    w4_dw[(o0 + 1u) * i4s + i4] += a1;
    w4_dw[(o0 + 2u) * i4s + i4] += a2;
    w4_dw[(o0 + 3u) * i4s + i4] += a3;
}
