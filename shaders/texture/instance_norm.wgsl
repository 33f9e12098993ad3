// Conditional instance norm: y = (x - mean) * gamma / sqrt(var + eps) + beta, statistics per
// channel over H, W of this map, gamma and beta 1x1 convs of the style code; then the
// activation and an optional residual add, in place.
// Two passes: `_stats` (one workgroup per channel: mean, then the mean of squared differences
// as the graph computes it, each a fixed-order tree so results are deterministic; then gamma
// and beta, folded into scale and shift) and `_apply` (one invocation per value).
//
// The `4` entries do the same on channel quads (C divisible by 4) with vec4 loads: a quarter
// of the storage loads, which are the cost on lavapipe; each channel's sums run in the same
// order as in the scalar entries, so the results are the same bits.
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   instance_norm_forward_stats   0 params, 1 x, 2 code, 3 projection, 4 scale_shift (out)
//   instance_norm_forward_apply   0 params, 1 x_io (in/out), 2 scale_shift_in, 3 skip
//   instance_norm_forward_stats4  as _stats, x as vec4s, one workgroup per channel quad
//   instance_norm_forward_apply4  as _apply, x_io and skip as vec4s (skip at least 16 bytes)

struct NormParams {
    pixels: u32,      // H * W
    channels: u32,    // C
    style_dim: u32,   // D
    activation: u32,  // 0 none, 1 relu, 2 relu6, 3 sigmoid
    has_skip: u32,    // 1: add skip after the activation
    epsilon: f32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: NormParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;                  // [H, W, C]
@group(0) @binding(2) var<storage, read> code: array<f32>;               // [D]
@group(0) @binding(3) var<storage, read> projection: array<f32>;         // [2 (gamma, beta), D + 1 (weights, bias), C]
@group(0) @binding(4) var<storage, read_write> scale_shift: array<vec2<f32>>; // [C]
@group(0) @binding(1) var<storage, read_write> x_io: array<f32>;         // [H, W, C]
@group(0) @binding(2) var<storage, read> scale_shift_in: array<vec2<f32>>; // [C]
@group(0) @binding(3) var<storage, read> skip: array<f32>;               // [H, W, C] (or 1 value)

@group(0) @binding(1) var<storage, read> x4: array<vec4<f32>>;            // [H, W, C / 4]
@group(0) @binding(1) var<storage, read_write> x_io4: array<vec4<f32>>;  // [H, W, C / 4]
@group(0) @binding(3) var<storage, read> skip4: array<vec4<f32>>;        // [H, W, C / 4] (or 1)

const WG: u32 = 64u;
var<workgroup> partial: array<f32, WG>;

// Tree sum of `partial` (fixed order: deterministic); every invocation gets the total.
fn workgroup_sum(lid: u32, v: f32) -> f32 {
    partial[lid] = v;
    workgroupBarrier();
    for (var half = WG / 2u; half > 0u; half /= 2u) {
        if (lid < half) {
            partial[lid] += partial[lid + half];
        }
        workgroupBarrier();
    }
    let total = partial[0];
    workgroupBarrier();
    return total;
}

fn project(role: u32, c: u32) -> f32 {
    let d = params.style_dim;
    let c_n = params.channels;
    let base = role * (d + 1u) * c_n;
    var acc = projection[base + d * c_n + c];
    for (var k = 0u; k < d; k++) {
        acc += code[k] * projection[base + k * c_n + c];
    }
    return acc;
}

@compute @workgroup_size(64)
fn instance_norm_forward_stats(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let c = wid.x + wid.y * nwg.x;
    if (c >= params.channels) {
        return;
    }
    let c_n = params.channels;
    let n = f32(params.pixels);
    var s = 0.0;
    for (var p = lid; p < params.pixels; p += WG) {
        s += x[p * c_n + c];
    }
    let mean = workgroup_sum(lid, s) / n;
    var q = 0.0;
    for (var p = lid; p < params.pixels; p += WG) {
        let d = x[p * c_n + c] - mean;
        q += d * d;
    }
    let variance = workgroup_sum(lid, q) / n;
    if (lid == 0u) {
        let gamma = project(0u, c);
        let beta = project(1u, c);
        let scale = gamma / sqrt(variance + params.epsilon);
        scale_shift[c] = vec2<f32>(scale, beta - mean * scale);
    }
}

fn activate(v: f32, activation: u32) -> f32 {
    switch activation {
        case 1u: {
            return max(v, 0.0);
        }
        case 2u: {
            return clamp(v, 0.0, 6.0);
        }
        case 3u: {
            return 1.0 / (1.0 + exp(-v));
        }
        default: {
            return v;
        }
    }
}

@compute @workgroup_size(64)
fn instance_norm_forward_apply(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= params.pixels * params.channels) {
        return;
    }
    let ss = scale_shift_in[i % params.channels];
    var v = activate(x_io[i] * ss.x + ss.y, params.activation);
    if (params.has_skip != 0u) {
        v += skip[i];
    }
    x_io[i] = v;
}

var<workgroup> partial4: array<vec4<f32>, WG>;

// workgroup_sum on 4 channels at once, the same tree per component.
fn workgroup_sum4(lid: u32, v: vec4<f32>) -> vec4<f32> {
    partial4[lid] = v;
    workgroupBarrier();
    for (var half = WG / 2u; half > 0u; half /= 2u) {
        if (lid < half) {
            partial4[lid] += partial4[lid + half];
        }
        workgroupBarrier();
    }
    let total = partial4[0];
    workgroupBarrier();
    return total;
}

@compute @workgroup_size(64)
fn instance_norm_forward_stats4(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let q = wid.x + wid.y * nwg.x;
    let quads = params.channels / 4u;
    if (q >= quads) {
        return;
    }
    let n = f32(params.pixels);
    var s = vec4<f32>(0.0);
    for (var p = lid; p < params.pixels; p += WG) {
        s += x4[p * quads + q];
    }
    let mean = workgroup_sum4(lid, s) / n;
    var sq = vec4<f32>(0.0);
    for (var p = lid; p < params.pixels; p += WG) {
        let d = x4[p * quads + q] - mean;
        sq += d * d;
    }
    let variance = workgroup_sum4(lid, sq) / n;
    if (lid < 4u) {
        let c = q * 4u + lid;
        let gamma = project(0u, c);
        let beta = project(1u, c);
        let scale = gamma / sqrt(variance[lid] + params.epsilon);
        scale_shift[c] = vec2<f32>(scale, beta - mean[lid] * scale);
    }
}

@compute @workgroup_size(64)
fn instance_norm_forward_apply4(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= params.pixels * params.channels / 4u) {
        return;
    }
    let c = (i * 4u) % params.channels;
    let s0 = scale_shift_in[c];
    let s1 = scale_shift_in[c + 1u];
    let s2 = scale_shift_in[c + 2u];
    let s3 = scale_shift_in[c + 3u];
    let t = x_io4[i] * vec4<f32>(s0.x, s1.x, s2.x, s3.x) + vec4<f32>(s0.y, s1.y, s2.y, s3.y);
    let a = params.activation;
    var v = vec4<f32>(activate(t.x, a), activate(t.y, a), activate(t.z, a), activate(t.w, a));
    if (params.has_skip != 0u) {
        v += skip4[i];
    }
    x_io4[i] = v;
}
