// Depthwise 3 x 3 conv, "strip" variant for channel counts divisible by 4 (all of MobileNetV2's): one
// invocation = 4 channels (a vec4) x a strip of up to TW output pixels of one row. Its 9 weight
// vec4s are read once, and each padded input row segment once per ky, shared by the strip's
// pixels and the k taps along x; the per-value variant (depthwise_conv2d.wgsl) reads 2 scalars
// per FMA, which on CPU rasterizers costs far more than the arithmetic (shared/LAVAPIPE.md).
// Neighbouring invocations take neighbouring channel groups, so GPU reads still coalesce.
// Prefixed by conv_common.wgsl.
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   depthwise_conv2d_strip_forward_s1, _s2  0 params, 1 x, 2 weights, 3 bias, 4 y (out)

@group(0) @binding(0) var<uniform> params: ConvParams;
@group(0) @binding(1) var<storage, read> x: array<vec4<f32>>;        // [H, W, C / 4]
@group(0) @binding(2) var<storage, read> weights: array<vec4<f32>>;  // [k, k, C / 4]
@group(0) @binding(3) var<storage, read> bias: array<vec4<f32>>;     // [C / 4]
@group(0) @binding(4) var<storage, read_write> y: array<vec4<f32>>;  // [OH, OW, C / 4]

// Output pixels per strip; 3 x 3 filters only (MobileNetV2's). Stride and kernel are constants
// of each entry point, so the loops below have fixed trip counts that the compiler unrolls and
// keeps in registers (with the trip counts from params this ran 1.7-2.2x slower on lavapipe).
const TW: u32 = 8u;
const K: u32 = 3u;

fn activate4(v: vec4<f32>, activation: u32) -> vec4<f32> {
    return vec4<f32>(activate(v.x, activation), activate(v.y, activation), activate(v.z, activation), activate(v.w, activation));
}

// One strip at stride S (a literal at each call, so it folds).
fn strip(i: u32, S: u32) {
    let c4 = params.out_channels / 4u;
    let strips = (params.out_width + TW - 1u) / TW;
    if (i >= params.out_height * strips * c4) {
        return;
    }
    let g = i % c4;
    let strip = i / c4;
    let oy = strip / strips;
    let ox0 = (strip % strips) * TW;
    let n = min(TW, params.out_width - ox0);
    let hl = logical_height();
    let wl = logical_width();
    var w: array<vec4<f32>, 9>;
    for (var t = 0u; t < K * K; t++) {
        w[t] = weights[t * c4 + g];
    }
    // Physical column of each padded input column of the strip, -1 in the zero padding. A
    // strip that ends early reads columns past the padded map: source_index keeps them in
    // bounds (mirrored or -1), and their outputs are never written.
    var cols: array<i32, 17>; // S * (TW - 1) + K for S <= 2
    for (var l = 0u; l < S * (TW - 1u) + K; l++) {
        cols[l] = source_index(i32(ox0 * S + l) - i32(params.pad_left), wl);
    }
    let b = bias[g];
    var acc: array<vec4<f32>, TW>;
    for (var j = 0u; j < TW; j++) {
        acc[j] = b;
    }
    var seg: array<vec4<f32>, 17>;
    for (var ky = 0u; ky < K; ky++) {
        let iy = source_index(i32(oy * S + ky) - i32(params.pad_top), hl);
        let row = iy * i32(params.in_width);
        for (var l = 0u; l < S * (TW - 1u) + K; l++) {
            let ok = iy >= 0 && cols[l] >= 0;
            // Index 0 when out of range: a select, not a branch, and always in bounds.
            let at = select(0u, u32(row + cols[l]) * c4 + g, ok);
            seg[l] = select(vec4<f32>(0.0), x[at], ok);
        }
        for (var kx = 0u; kx < K; kx++) {
            let wt = w[ky * K + kx];
            for (var j = 0u; j < TW; j++) {
                acc[j] = fma(seg[j * S + kx], wt, acc[j]);
            }
        }
    }
    for (var j = 0u; j < n; j++) {
        y[(oy * params.out_width + ox0 + j) * c4 + g] = activate4(acc[j], params.activation);
    }
}

@compute @workgroup_size(64)
fn depthwise_conv2d_strip_forward_s1(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    strip(gid.x + gid.y * nwg.x * 64u, 1u);
}

@compute @workgroup_size(64)
fn depthwise_conv2d_strip_forward_s2(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    strip(gid.x + gid.y * nwg.x * 64u, 2u);
}
