// 3D convolution, 3x3x3, stride 1, zero padding 1, + bias, optional ReLU (PVCNN's voxel
// branch): forward and backward. CPU reference: src/reference/conv3d.rs.
//
// Contract. X [C, R, R, R, I] f32 (C grids, voxel ((c R + z) R + y) R + x, channels last),
// W [O, 27, I] f32 (tap k = (kz 3 + ky) 3 + kx, offset d_k = (kx - 1, ky - 1, kz - 1)),
// b [O]; R, I, O multiples of 4; X = 0 outside the grid:
//   conv3d_forward:           Y[v, o] = act(b[o] + sum_k sum_i W[o, k, i] X[v + d_k, i]),
//                             act = ReLU when params.relu != 0.
//   conv3d_backward_mask:     dZ = dY * (Y > 0) under ReLU, dY otherwise.
//   conv3d_backward_input:    dX[v, i] += sum_k sum_o dZ[v - d_k, o] W[o, k, i]
//   conv3d_backward_weights:  dW[o, k, i] += sum_v dZ[v, o] X[v + d_k, i]
//   conv3d_backward_bias:     db[o] += sum_v dZ[v, o]
// Every sum is a gather by one invocation in a fixed order (taps, then channels or voxels):
// deterministic, no atomics. vec4 loads and 4 x 4 register tiles (4 voxels along x by 4
// channels), since on lavapipe each load costs about as much as many FMAs (LAVAPIPE.md).
//
// Bind group layouts (group 0, bound in order by Gpu::dispatch):
//   conv3d_forward           0 params, 1 x, 2 w, 3 b, 4 y (out)
//   conv3d_backward_mask     0 params, 1 y, 2 dy, 3 dz (out)
//   conv3d_backward_input    0 params, 1 w, 2 dz, 3 dx (+=)
//   conv3d_backward_weights  0 params, 1 x, 2 dz, 3 dw (+=)
//   conv3d_backward_bias     0 params, 1 dz, 2 db (+=)

struct Conv3dParams {
    clouds: u32,  // input: C
    res: u32,     // input: R
    inputs: u32,  // input: I
    outputs: u32, // input: O
    relu: u32,    // input: 1 = ReLU
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: Conv3dParams;

fn conv_index(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 64u;
}

// Voxel index of (c, z, y, x), or -1 outside the grid.
fn voxel_at(c: u32, z: i32, y: i32, x: i32) -> i32 {
    let r = i32(params.res);
    if (z < 0 || z >= r || y < 0 || y >= r || x < 0 || x >= r) {
        return -1;
    }
    return ((i32(c) * r + z) * r + y) * r + x;
}

// Splits a tile id (4 channels fastest, then 4-voxel blocks along x, y, z, cloud).
struct Tile {
    ch4: u32,
    c: u32,
    z: i32,
    y: i32,
    x0: i32,
}

fn tile(id: u32, ch4s: u32) -> Tile {
    let rb = params.res / 4u;
    var t = id / ch4s;
    let xb = t % rb;
    t = t / rb;
    let y = t % params.res;
    t = t / params.res;
    let z = t % params.res;
    let c = t / params.res;
    return Tile(id % ch4s, c, i32(z), i32(y), i32(xb * 4u));
}

// ---------------------------------------------------------------------------------------
// forward: one invocation per (4 voxels along x, 4 outputs)

@group(0) @binding(1) var<storage, read> fwd_x: array<vec4<f32>>;        // [C R^3, I / 4]
@group(0) @binding(2) var<storage, read> fwd_w: array<vec4<f32>>;        // [O, 27, I / 4]
@group(0) @binding(3) var<storage, read> fwd_b: array<vec4<f32>>;        // [O / 4]
@group(0) @binding(4) var<storage, read_write> fwd_y: array<vec4<f32>>;  // [C R^3, O / 4]

@compute @workgroup_size(64)
fn conv3d_forward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = conv_index(gid, nwg);
    let o4s = params.outputs / 4u;
    let i4s = params.inputs / 4u;
    if (id >= params.clouds * params.res * params.res * (params.res / 4u) * o4s) {
        return;
    }
    let t = tile(id, o4s);
    let o = t.ch4 * 4u;
    var acc = array<vec4<f32>, 4>();
    for (var k = 0u; k < 27u; k++) {
        let kx = i32(k % 3u) - 1;
        let ky = i32((k / 3u) % 3u) - 1;
        let kz = i32(k / 9u) - 1;
        var src = array<i32, 4>();
        for (var j = 0; j < 4; j++) {
            src[j] = voxel_at(t.c, t.z + kz, t.y + ky, t.x0 + j + kx);
        }
        if (src[0] < 0 && src[1] < 0 && src[2] < 0 && src[3] < 0) {
            continue;
        }
        let wk = k * i4s;
        for (var i = 0u; i < i4s; i++) {
            let w0 = fwd_w[(o * 27u) * i4s + wk + i];
            let w1 = fwd_w[((o + 1u) * 27u) * i4s + wk + i];
            let w2 = fwd_w[((o + 2u) * 27u) * i4s + wk + i];
            let w3 = fwd_w[((o + 3u) * 27u) * i4s + wk + i];
            for (var j = 0; j < 4; j++) {
                let s = src[j];
                let xv = select(vec4<f32>(0.0), fwd_x[u32(max(s, 0)) * i4s + i], s >= 0);
                acc[j] += vec4<f32>(dot(xv, w0), dot(xv, w1), dot(xv, w2), dot(xv, w3));
            }
        }
    }
    let b = fwd_b[t.ch4];
    for (var j = 0; j < 4; j++) {
        var z = acc[j] + b;
        if (params.relu != 0u) {
            z = max(z, vec4<f32>(0.0));
        }
        fwd_y[u32(voxel_at(t.c, t.z, t.y, t.x0 + j)) * o4s + t.ch4] = z;
    }
}

// ---------------------------------------------------------------------------------------
// dZ

@group(0) @binding(1) var<storage, read> mask_y: array<f32>;          // [C R^3, O]
@group(0) @binding(2) var<storage, read> mask_dy: array<f32>;         // [C R^3, O]
@group(0) @binding(3) var<storage, read_write> mask_dz: array<f32>;   // [C R^3, O]

@compute @workgroup_size(64)
fn conv3d_backward_mask(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = conv_index(gid, nwg);
    if (id >= params.clouds * params.res * params.res * params.res * params.outputs) {
        return;
    }
    var d = mask_dy[id];
    if (params.relu != 0u && mask_y[id] <= 0.0) {
        d = 0.0;
    }
    mask_dz[id] = d;
}

// ---------------------------------------------------------------------------------------
// backward to the input: one invocation per (4 voxels along x, 4 inputs)

@group(0) @binding(1) var<storage, read> bi_w: array<vec4<f32>>;         // [O, 27, I / 4]
@group(0) @binding(2) var<storage, read> bi_dz: array<vec4<f32>>;        // [C R^3, O / 4]
@group(0) @binding(3) var<storage, read_write> bi_dx: array<vec4<f32>>;  // [C R^3, I / 4] (+=)

@compute @workgroup_size(64)
fn conv3d_backward_input(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = conv_index(gid, nwg);
    let o4s = params.outputs / 4u;
    let i4s = params.inputs / 4u;
    if (id >= params.clouds * params.res * params.res * (params.res / 4u) * i4s) {
        return;
    }
    let t = tile(id, i4s);
    var acc = array<vec4<f32>, 4>();
    for (var k = 0u; k < 27u; k++) {
        let kx = i32(k % 3u) - 1;
        let ky = i32((k / 3u) % 3u) - 1;
        let kz = i32(k / 9u) - 1;
        var dst = array<i32, 4>();
        for (var j = 0; j < 4; j++) {
            dst[j] = voxel_at(t.c, t.z - kz, t.y - ky, t.x0 + j - kx);
        }
        if (dst[0] < 0 && dst[1] < 0 && dst[2] < 0 && dst[3] < 0) {
            continue;
        }
        for (var o4 = 0u; o4 < o4s; o4++) {
            let o = o4 * 4u;
            let w0 = bi_w[((o * 27u) + k) * i4s + t.ch4];
            let w1 = bi_w[(((o + 1u) * 27u) + k) * i4s + t.ch4];
            let w2 = bi_w[(((o + 2u) * 27u) + k) * i4s + t.ch4];
            let w3 = bi_w[(((o + 3u) * 27u) + k) * i4s + t.ch4];
            for (var j = 0; j < 4; j++) {
                let s = dst[j];
                let d = select(vec4<f32>(0.0), bi_dz[u32(max(s, 0)) * o4s + o4], s >= 0);
                acc[j] += d.x * w0 + d.y * w1 + d.z * w2 + d.w * w3;
            }
        }
    }
    for (var j = 0; j < 4; j++) {
        let at = u32(voxel_at(t.c, t.z, t.y, t.x0 + j)) * i4s + t.ch4;
        bi_dx[at] += acc[j];
    }
}

// ---------------------------------------------------------------------------------------
// backward to the weights: one invocation per (4 outputs, tap, 4 inputs), over every voxel

@group(0) @binding(1) var<storage, read> bw_x: array<vec4<f32>>;         // [C R^3, I / 4]
@group(0) @binding(2) var<storage, read> bw_dz: array<vec4<f32>>;        // [C R^3, O / 4]
@group(0) @binding(3) var<storage, read_write> bw_dw: array<vec4<f32>>;  // [O, 27, I / 4] (+=)

@compute @workgroup_size(64)
fn conv3d_backward_weights(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = conv_index(gid, nwg);
    let o4s = params.outputs / 4u;
    let i4s = params.inputs / 4u;
    if (id >= o4s * 27u * i4s) {
        return;
    }
    let i4 = id % i4s;
    let k = (id / i4s) % 27u;
    let o4 = id / (i4s * 27u);
    let kx = i32(k % 3u) - 1;
    let ky = i32((k / 3u) % 3u) - 1;
    let kz = i32(k / 9u) - 1;
    let r = i32(params.res);
    var acc = array<vec4<f32>, 4>();
    for (var c = 0u; c < params.clouds; c++) {
        for (var z = max(0, -kz); z < min(r, r - kz); z++) {
            for (var y = max(0, -ky); y < min(r, r - ky); y++) {
                for (var x = max(0, -kx); x < min(r, r - kx); x++) {
                    let v = u32(voxel_at(c, z, y, x));
                    let s = u32(voxel_at(c, z + kz, y + ky, x + kx));
                    let d = bw_dz[v * o4s + o4];
                    let xv = bw_x[s * i4s + i4];
                    acc[0] += d.x * xv;
                    acc[1] += d.y * xv;
                    acc[2] += d.z * xv;
                    acc[3] += d.w * xv;
                }
            }
        }
    }
    for (var m = 0u; m < 4u; m++) {
        let at = ((o4 * 4u + m) * 27u + k) * i4s + i4;
        bw_dw[at] += acc[m];
    }
}

// ---------------------------------------------------------------------------------------
// backward to the bias: one invocation per 4 outputs

@group(0) @binding(1) var<storage, read> bb_dz: array<vec4<f32>>;        // [C R^3, O / 4]
@group(0) @binding(2) var<storage, read_write> bb_db: array<vec4<f32>>;  // [O / 4] (+=)

@compute @workgroup_size(64)
fn conv3d_backward_bias(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = conv_index(gid, nwg);
    let o4s = params.outputs / 4u;
    if (id >= o4s) {
        return;
    }
    let voxels = params.clouds * params.res * params.res * params.res;
    var acc = vec4<f32>(0.0);
    for (var v = 0u; v < voxels; v++) {
        acc += bb_dz[v * o4s + id];
    }
    bb_db[id] += acc;
}
