// Backward of conditional instance norm + its activation (instance_norm.wgsl's forward), with
// respect to the normalized map z (the conv output the training forward kept), gamma and beta,
// and through the style projections to the style code and the projection weights.
// With n = gamma * xhat + beta, xhat = (z - mean) * rstd, dn = dy * act'(n), N pixels:
//   dbeta = sum dn, dgamma = sum dn * xhat, dz = gamma * rstd * (dn - dbeta / N - xhat * dgamma / N)
// Entries (each sum is a fixed-order tree or loop: deterministic, no atomics):
//   instance_norm_backward_reduce   one workgroup per channel: the forward's statistics again
//                                   (from its per-block partials, recorded again by its
//                                   `_partials` entries, and combined by the same code, so the
//                                   same bits), then dgamma and dbeta.
//   instance_norm_backward_apply    one invocation per value: dz.
//   instance_norm_backward_projection  one invocation per projection value: dprojection
//                                   [2 (gamma, beta), D + 1 (weights, bias), C] (overwritten).
//   instance_norm_backward_code     one invocation per code value: dcode[k] += sum over c of
//                                   dgamma[c] Wg[k, c] + dbeta[c] Wb[k, c] (accumulated).
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   instance_norm_backward_reduce      0 params, 1 z, 2 code, 3 projection, 4 dy, 5 stats (out),
//                                      6 partials_in ([blocks, C] (mean_b, M2_b))
//   instance_norm_backward_apply       0 params, 1 z, 2 dy, 3 stats_in, 4 dz (out)
//   instance_norm_backward_projection  0 params, 1 code, 2 stats_in, 3 dprojection (out)
//   instance_norm_backward_code        0 params, 1 projection_in, 2 stats_in, 3 dcode (in/out)
// stats [C] x 2 vec4: (scale, shift, mean, rstd), (gamma, dgamma, dbeta, 0).

struct NormParams {
    pixels: u32,      // H * W
    channels: u32,    // C
    style_dim: u32,   // D
    activation: u32,  // 0 none, 1 relu, 2 relu6, 3 sigmoid
    has_skip: u32,    // unused here (the skip's gradient is dy itself)
    epsilon: f32,
    block_pixels: u32, // the forward's statistics blocks (instance_norm.wgsl)
    blocks: u32,
}

@group(0) @binding(0) var<uniform> params: NormParams;
@group(0) @binding(1) var<storage, read> z: array<f32>;                      // [H, W, C]
@group(0) @binding(2) var<storage, read> code: array<f32>;                   // [D]
@group(0) @binding(3) var<storage, read> projection: array<f32>;             // [2, D + 1, C]
@group(0) @binding(4) var<storage, read> dy: array<f32>;                     // [H, W, C]
@group(0) @binding(5) var<storage, read_write> stats: array<vec4<f32>>;      // [C, 2]
@group(0) @binding(6) var<storage, read> partials_in: array<vec2<f32>>;      // [blocks, C]
@group(0) @binding(2) var<storage, read> dy_in: array<f32>;                  // [H, W, C]
@group(0) @binding(3) var<storage, read> stats_in: array<vec4<f32>>;         // [C, 2]
@group(0) @binding(4) var<storage, read_write> dz: array<f32>;               // [H, W, C]
@group(0) @binding(1) var<storage, read> code_in: array<f32>;                // [D]
@group(0) @binding(2) var<storage, read> stats_p: array<vec4<f32>>;          // [C, 2]
@group(0) @binding(3) var<storage, read_write> dprojection: array<f32>;      // [2, D + 1, C]
@group(0) @binding(1) var<storage, read> projection_in: array<f32>;          // [2, D + 1, C]
@group(0) @binding(3) var<storage, read_write> dcode: array<f32>;            // [D]

const WG: u32 = 64u;
var<workgroup> partial: array<f32, WG>;

// The forward's tree sum (instance_norm.wgsl), so the statistics come out bit-identical.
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

// act'(n), from the pre-activation value.
fn activation_slope(n: f32, activation: u32) -> f32 {
    switch activation {
        case 1u: {
            return select(0.0, 1.0, n > 0.0);
        }
        case 2u: {
            return select(0.0, 1.0, n > 0.0 && n < 6.0);
        }
        case 3u: {
            let s = 1.0 / (1.0 + exp(-n));
            return s * (1.0 - s);
        }
        default: {
            return 1.0;
        }
    }
}

@compute @workgroup_size(64)
fn instance_norm_backward_reduce(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let c = wid.x + wid.y * nwg.x;
    if (c >= params.channels) {
        return;
    }
    let c_n = params.channels;
    // The forward's `_finish` combine of the same partials (instance_norm_stats.wgsl), so the
    // same bits.
    let mv = combined_stats(c);
    let mean = mv.x;
    let variance = mv.y;
    let gamma = project(0u, c);
    let beta = project(1u, c);
    let rstd = 1.0 / sqrt(variance + params.epsilon);
    let scale = gamma / sqrt(variance + params.epsilon);
    let shift = beta - mean * scale;
    var sb = 0.0;
    var sg = 0.0;
    for (var p = lid; p < params.pixels; p += WG) {
        let zv = z[p * c_n + c];
        let dn = dy[p * c_n + c] * activation_slope(zv * scale + shift, params.activation);
        sb += dn;
        sg += dn * (zv - mean) * rstd;
    }
    let dbeta = workgroup_sum(lid, sb);
    let dgamma = workgroup_sum(lid, sg);
    if (lid == 0u) {
        stats[2u * c] = vec4<f32>(scale, shift, mean, rstd);
        stats[2u * c + 1u] = vec4<f32>(gamma, dgamma, dbeta, 0.0);
    }
}

@compute @workgroup_size(64)
fn instance_norm_backward_apply(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= params.pixels * params.channels) {
        return;
    }
    let c = i % params.channels;
    let a = stats_in[2u * c];
    let b = stats_in[2u * c + 1u];
    let zv = z[i];
    let dn = dy_in[i] * activation_slope(zv * a.x + a.y, params.activation);
    let inv_n = 1.0 / f32(params.pixels);
    let xhat = (zv - a.z) * a.w;
    dz[i] = b.x * a.w * (dn - b.z * inv_n - xhat * b.y * inv_n);
}

@compute @workgroup_size(64)
fn instance_norm_backward_projection(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * WG;
    let d = params.style_dim;
    let c_n = params.channels;
    if (i >= 2u * (d + 1u) * c_n) {
        return;
    }
    let c = i % c_n;
    let row = (i / c_n) % (d + 1u);
    let role = i / ((d + 1u) * c_n);
    let b = stats_p[2u * c + 1u];
    // role 0: gamma's projection (dgamma), 1: beta's (dbeta).
    let g = select(b.y, b.z, role == 1u);
    dprojection[i] = select(code_in[min(row, d - 1u)] * g, g, row == d);
}

@compute @workgroup_size(64)
fn instance_norm_backward_code(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let k = gid.x + gid.y * nwg.x * WG;
    let d = params.style_dim;
    let c_n = params.channels;
    if (k >= d) {
        return;
    }
    var acc = 0.0;
    for (var c = 0u; c < c_n; c++) {
        let b = stats_p[2u * c + 1u];
        acc += b.y * projection_in[k * c_n + c] + b.z * projection_in[((d + 1u) + k) * c_n + c];
    }
    dcode[k] += acc;
}
