// Masked Gram matrices and the style loss of one tap (CPU reference: reference::loss::
// gram_forward, style_loss_forward):
//   gram_forward        G_ab = sum_p w_p F_pa F_pb, w from mask_weights_forward (which holds
//                       the 1 / (C sum m)); one invocation per entry, pixels summed in order
//                       (deterministic, no atomics).
//   gram_forward_chunks for C divisible by 4: one invocation per (chunk of GRAM_CHUNK pixels,
//                       4 x 4 block of G), vec4 loads, partial Grams per chunk; then
//   gram_forward_sum    sums each entry's partials in chunk order (16 loads per 4 x 4 FMAs
//                       instead of 3 per FMA, and C^2 / 16 x chunks invocations instead of C^2
//                       long loops: the 16-channel tap at 128^2 has 256 entries).
//   style_loss_forward  losses[slot] = sum_ab (G - G_target)^2, one workgroup, fixed-order
//                       tree reduction.
// The backward is style_loss_backward.wgsl (its bindings differ).
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   gram_forward        0 params, 1 features, 2 weights, 3 gram (out)
//   gram_forward_chunks 0 params, 1 features (as quads), 2 weights, 3 partial Grams (out)
//   gram_forward_sum    0 params, 1 partial Grams, 3 gram (out)
//   style_loss_forward  0 params, 1 gram, 2 target gram, 3 losses (out)

struct StyleParams {
    pixels: u32,    // h * w of the tap
    channels: u32,  // C; the Gram is C x C
    slot: u32,      // style_loss_forward: index into losses
    _pad0: u32,
    dloss: f32,     // style_loss_backward: d(total)/d(this loss), the style weight
    _pad1: u32,
    _pad2: u32,
    _pad3: u32,
}

@group(0) @binding(0) var<uniform> params: StyleParams;
@group(0) @binding(1) var<storage, read> src_a: array<f32>;      // gram: features [h, w, C]; loss: gram [C, C]
@group(0) @binding(2) var<storage, read> src_b: array<f32>;      // gram: weights [h, w]; loss: target gram [C, C]
@group(0) @binding(3) var<storage, read_write> dst: array<f32>;  // gram: [C, C]; loss: losses

@group(0) @binding(1) var<storage, read> src_a4: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> dst4: array<vec4<f32>>;

var<workgroup> partial: array<f32, 64>;

// Pixels per partial Gram of gram_forward_chunks (GRAM_CHUNK in loss/style.rs).
const GRAM_CHUNK: u32 = 256u;

@compute @workgroup_size(64)
fn gram_forward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * 64u;
    let c_n = params.channels;
    if (i >= c_n * c_n) {
        return;
    }
    let a = i / c_n;
    let b = i % c_n;
    var s = 0.0;
    for (var p = 0u; p < params.pixels; p++) {
        s += src_b[p] * src_a[p * c_n + a] * src_a[p * c_n + b];
    }
    dst[i] = s;
}

// Partial Gram [chunk, C, C] of 4 x 4 block (a4, b4) over the chunk's pixels.
@compute @workgroup_size(64)
fn gram_forward_chunks(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * 64u;
    let q = params.channels / 4u;
    let chunks = (params.pixels + GRAM_CHUNK - 1u) / GRAM_CHUNK;
    if (i >= chunks * q * q) {
        return;
    }
    let chunk = i / (q * q);
    let a4 = (i % (q * q)) / q;
    let b4 = i % q;
    var g0 = vec4<f32>(0.0);
    var g1 = vec4<f32>(0.0);
    var g2 = vec4<f32>(0.0);
    var g3 = vec4<f32>(0.0);
    let end = min(params.pixels, (chunk + 1u) * GRAM_CHUNK);
    for (var p = chunk * GRAM_CHUNK; p < end; p++) {
        let fa = src_a4[p * q + a4] * src_b[p];
        let fb = src_a4[p * q + b4];
        g0 = fma(vec4<f32>(fa.x), fb, g0);
        g1 = fma(vec4<f32>(fa.y), fb, g1);
        g2 = fma(vec4<f32>(fa.z), fb, g2);
        g3 = fma(vec4<f32>(fa.w), fb, g3);
    }
    // Row a4 * 4 + r of the chunk's Gram, columns b4 * 4 ..
    let row = (chunk * params.channels + a4 * 4u) * q + b4;
    dst4[row] = g0;
    dst4[row + q] = g1;
    dst4[row + 2u * q] = g2;
    dst4[row + 3u * q] = g3;
}

@compute @workgroup_size(64)
fn gram_forward_sum(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * 64u;
    let quads = params.channels * params.channels / 4u;
    if (i >= quads) {
        return;
    }
    let chunks = (params.pixels + GRAM_CHUNK - 1u) / GRAM_CHUNK;
    var s = vec4<f32>(0.0);
    for (var c = 0u; c < chunks; c++) {
        s += src_a4[c * quads + i];
    }
    dst4[i] = s;
}

@compute @workgroup_size(64)
fn style_loss_forward(@builtin(local_invocation_index) lane: u32) {
    let n = params.channels * params.channels;
    var s = 0.0;
    for (var e = lane; e < n; e += 64u) {
        let d = src_a[e] - src_b[e];
        s += d * d;
    }
    partial[lane] = s;
    workgroupBarrier();
    for (var half = 32u; half > 0u; half >>= 1u) {
        if (lane < half) {
            partial[lane] += partial[lane + half];
        }
        workgroupBarrier();
    }
    if (lane == 0u) {
        dst[params.slot] = partial[0];
    }
}
