// Conditional instance norm: y = (x - mean) * gamma / sqrt(var + eps) + beta, statistics per
// channel over H, W of this map, gamma and beta 1x1 convs of the style code; then the
// activation and an optional residual add, in place.
// Three passes: `_partials` (one workgroup per channel and block of `block_pixels` pixels, one
// read: the sums of d and d^2 for d = x - the block's first value, each a fixed-order tree,
// giving the block's mean and M2 = sum d^2 - (sum d)^2 / n; the shift keeps d near the block's
// spread, so an offset far from zero does not cancel as E[x^2] - E[x]^2 would), `_finish`
// (one invocation per channel: the blocks combined in block order as Chan et al. do, the mean
// from the blocks' means and M2 = sum M2_b + n_b (mean_b - mean)^2; then gamma and beta, folded
// into scale and shift) and `_apply` (one invocation per value). Every sum runs in a fixed
// order, so the results are deterministic; the blocks spread a few channels over every core.
//
// The `4` entries do the same on channel quads (C divisible by 4) with vec4 loads: a quarter
// of the storage loads, which are the cost on lavapipe; each channel's sums run in the same
// order as in the scalar entries, so the results are the same bits.
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   instance_norm_forward_partials   0 params, 1 x, 2 partials_out [blocks, C] (mean_b, M2_b)
//   instance_norm_forward_partials4  as _partials, x as vec4s, one workgroup per quad and block
//   instance_norm_forward_partials3  as _partials4, C = 3 and H * W divisible by 4, one workgroup per block
//   instance_norm_forward_finish     0 params, 1 partials_in, 2 code, 3 projection, 4 scale_shift (out)
//   instance_norm_forward_finish_tiles  as _finish, 1 tile_stats ([blocks = tiles, C] (mean_t, M2_t,
//                                 n_t, 0) written by the producing conv, see texture::conv2d::TileStats)
//   instance_norm_forward_apply   0 params, 1 x_io (in/out), 2 scale_shift_in, 3 skip
//   instance_norm_forward_apply4  as _apply, x_io and skip as vec4s (skip at least 16 bytes),
//                                 one invocation per quad and APPLY_PIXELS pixels
//   instance_norm_forward_apply3  as _apply4, C = 3 and H * W divisible by 4, 4 pixels each

struct NormParams {
    pixels: u32,      // H * W
    channels: u32,    // C
    style_dim: u32,   // D
    activation: u32,  // 0 none, 1 relu, 2 relu6, 3 sigmoid
    has_skip: u32,    // 1: add skip after the activation
    epsilon: f32,
    block_pixels: u32, // pixels per statistics block (the last may be shorter; none empty)
    blocks: u32,       // statistics blocks per channel
}

@group(0) @binding(0) var<uniform> params: NormParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;                  // [H, W, C]
@group(0) @binding(2) var<storage, read> code: array<f32>;               // [D]
@group(0) @binding(3) var<storage, read> projection: array<f32>;         // [2 (gamma, beta), D + 1 (weights, bias), C]
@group(0) @binding(4) var<storage, read_write> scale_shift: array<vec2<f32>>; // [C]
@group(0) @binding(1) var<storage, read_write> x_io: array<f32>;         // [H, W, C]
@group(0) @binding(2) var<storage, read> scale_shift_in: array<vec2<f32>>; // [C]
@group(0) @binding(3) var<storage, read> skip: array<f32>;               // [H, W, C] (or 1 value)
@group(0) @binding(2) var<storage, read_write> partials_out: array<vec2<f32>>; // [blocks, C]
@group(0) @binding(1) var<storage, read> partials_in: array<vec2<f32>>;        // [blocks, C]
@group(0) @binding(1) var<storage, read> tile_stats: array<vec4<f32>>;         // [tiles, C]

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
fn instance_norm_forward_partials(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let g = wid.x + wid.y * nwg.x;
    let c_n = params.channels;
    let c = g % c_n;
    let b = g / c_n;
    if (b >= params.blocks) {
        return;
    }
    let r = block_range(b);
    let n = f32(r.y - r.x);
    let shift = x[r.x * c_n + c];
    var s = 0.0;
    var q = 0.0;
    for (var p = r.x + lid; p < r.y; p += WG) {
        let d = x[p * c_n + c] - shift;
        s += d;
        q += d * d;
    }
    let ds = workgroup_sum(lid, s);
    let dq = workgroup_sum(lid, q);
    if (lid == 0u) {
        partials_out[b * c_n + c] = vec2<f32>(shift + ds / n, max(dq - ds * ds / n, 0.0));
    }
}

@compute @workgroup_size(64)
fn instance_norm_forward_finish(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let c = gid.x + gid.y * nwg.x * WG;
    let c_n = params.channels;
    if (c >= c_n) {
        return;
    }
    let mv = combined_stats(c);
    write_scale_shift(c, mv.x, mv.y);
}

// Channel c's gamma and beta from the style code, folded with its (mean, variance) into the
// (scale, shift) that the apply passes and the `..nr_` convs read.
fn write_scale_shift(c: u32, mean: f32, variance: f32) {
    let gamma = project(0u, c);
    let beta = project(1u, c);
    let scale = gamma / sqrt(variance + params.epsilon);
    scale_shift[c] = vec2<f32>(scale, beta - mean * scale);
}

// _finish from the producing conv's per-tile (mean, M2, n), combined in tile order as
// combined_stats combines blocks (params.blocks = the tile count).
@compute @workgroup_size(64)
fn instance_norm_forward_finish_tiles(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let c = gid.x + gid.y * nwg.x * WG;
    let c_n = params.channels;
    if (c >= c_n) {
        return;
    }
    let n = f32(params.pixels);
    var s = 0.0;
    for (var t = 0u; t < params.blocks; t++) {
        let pt = tile_stats[t * c_n + c];
        s += pt.z * pt.x;
    }
    let mean = s / n;
    var m2 = 0.0;
    for (var t = 0u; t < params.blocks; t++) {
        let pt = tile_stats[t * c_n + c];
        let d = pt.x - mean;
        m2 += pt.y + pt.z * d * d;
    }
    write_scale_shift(c, mean, m2 / n);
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
fn instance_norm_forward_partials4(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let g = wid.x + wid.y * nwg.x;
    let quads = params.channels / 4u;
    let q = g % quads;
    let b = g / quads;
    if (b >= params.blocks) {
        return;
    }
    let r = block_range(b);
    let n = f32(r.y - r.x);
    let shift = x4[r.x * quads + q];
    var s = vec4<f32>(0.0);
    var sq = vec4<f32>(0.0);
    for (var p = r.x + lid; p < r.y; p += WG) {
        let d = x4[p * quads + q] - shift;
        s += d;
        sq += d * d;
    }
    let ds = workgroup_sum4(lid, s);
    let dq = workgroup_sum4(lid, sq);
    let mean = shift + ds / n;
    let m2 = max(dq - ds * ds / n, vec4<f32>(0.0));
    if (lid < 4u) {
        partials_out[b * params.channels + q * 4u + lid] = vec2<f32>(mean[lid], m2[lid]);
    }
}

// C = 3 with H * W divisible by 4 (block_pixels is always): one workgroup per block for all 3
// channels, 4 pixels per step as 3 vec4s (channels 0 1 2 0 | 1 2 0 1 | 2 0 1 2), a quarter of
// the scalar entry's loads. Each lane sums its components per channel in a fixed order, the
// channels then share one tree.
@compute @workgroup_size(64)
fn instance_norm_forward_partials3(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let b = wid.x + wid.y * nwg.x;
    if (b >= params.blocks) {
        return;
    }
    let r = block_range(b);
    let n = f32(r.y - r.x);
    let first = x4[r.x / 4u * 3u];
    let k0 = first.x;
    let k1 = first.y;
    let k2 = first.z;
    let ka = vec4<f32>(k0, k1, k2, k0);
    let kb = vec4<f32>(k1, k2, k0, k1);
    let kc = vec4<f32>(k2, k0, k1, k2);
    var sa = vec4<f32>(0.0);
    var sb = vec4<f32>(0.0);
    var sc = vec4<f32>(0.0);
    var qa = vec4<f32>(0.0);
    var qb = vec4<f32>(0.0);
    var qc = vec4<f32>(0.0);
    for (var g = r.x / 4u + lid; g < r.y / 4u; g += WG) {
        let da = x4[g * 3u] - ka;
        let db = x4[g * 3u + 1u] - kb;
        let dc = x4[g * 3u + 2u] - kc;
        sa += da;
        sb += db;
        sc += dc;
        qa += da * da;
        qb += db * db;
        qc += dc * dc;
    }
    let s = vec4<f32>(
        (sa.x + sa.w) + (sb.z + sc.y),
        (sa.y + sb.x) + (sb.w + sc.z),
        (sa.z + sb.y) + (sc.x + sc.w),
        0.0,
    );
    let q = vec4<f32>(
        (qa.x + qa.w) + (qb.z + qc.y),
        (qa.y + qb.x) + (qb.w + qc.z),
        (qa.z + qb.y) + (qc.x + qc.w),
        0.0,
    );
    let ds = workgroup_sum4(lid, s);
    let dq = workgroup_sum4(lid, q);
    let shift = vec4<f32>(k0, k1, k2, 0.0);
    let mean = shift + ds / n;
    let m2 = max(dq - ds * ds / n, vec4<f32>(0.0));
    if (lid < 3u) {
        partials_out[b * 3u + lid] = vec2<f32>(mean[lid], m2[lid]);
    }
}

// Pixels per invocation in `_apply4`: the quad's scale and shift (4 storage loads) are loaded
// once for them.
const APPLY_PIXELS: u32 = 4u;

fn apply_quad(v: vec4<f32>, scale: vec4<f32>, shift: vec4<f32>) -> vec4<f32> {
    let t = v * scale + shift;
    let a = params.activation;
    return vec4<f32>(activate(t.x, a), activate(t.y, a), activate(t.z, a), activate(t.w, a));
}

// One invocation per channel quad and run of APPLY_PIXELS pixels.
@compute @workgroup_size(64)
fn instance_norm_forward_apply4(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * WG;
    let quads = params.channels / 4u;
    let q = i % quads;
    let p0 = (i / quads) * APPLY_PIXELS;
    if (p0 >= params.pixels) {
        return;
    }
    let c = q * 4u;
    let s0 = scale_shift_in[c];
    let s1 = scale_shift_in[c + 1u];
    let s2 = scale_shift_in[c + 2u];
    let s3 = scale_shift_in[c + 3u];
    let scale = vec4<f32>(s0.x, s1.x, s2.x, s3.x);
    let shift = vec4<f32>(s0.y, s1.y, s2.y, s3.y);
    let p_end = min(p0 + APPLY_PIXELS, params.pixels);
    for (var p = p0; p < p_end; p++) {
        let j = p * quads + q;
        var v = apply_quad(x_io4[j], scale, shift);
        if (params.has_skip != 0u) {
            v += skip4[j];
        }
        x_io4[j] = v;
    }
}

// C = 3 with H * W divisible by 4: one invocation per 4 pixels, their 12 values as 3 vec4s
// (channels 0 1 2 0 | 1 2 0 1 | 2 0 1 2): a quarter of the scalar entry's loads.
@compute @workgroup_size(64)
fn instance_norm_forward_apply3(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= params.pixels / 4u) {
        return;
    }
    let s0 = scale_shift_in[0];
    let s1 = scale_shift_in[1];
    let s2 = scale_shift_in[2];
    let j = i * 3u;
    var a = apply_quad(x_io4[j], vec4<f32>(s0.x, s1.x, s2.x, s0.x), vec4<f32>(s0.y, s1.y, s2.y, s0.y));
    var b = apply_quad(x_io4[j + 1u], vec4<f32>(s1.x, s2.x, s0.x, s1.x), vec4<f32>(s1.y, s2.y, s0.y, s1.y));
    var c = apply_quad(x_io4[j + 2u], vec4<f32>(s2.x, s0.x, s1.x, s2.x), vec4<f32>(s2.y, s0.y, s1.y, s2.y));
    if (params.has_skip != 0u) {
        a += skip4[j];
        b += skip4[j + 1u];
        c += skip4[j + 2u];
    }
    x_io4[j] = a;
    x_io4[j + 1u] = b;
    x_io4[j + 2u] = c;
}
