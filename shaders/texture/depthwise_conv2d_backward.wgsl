// Input gradient of a depthwise conv with zero padding (frozen weights), as a direct gather:
// one invocation per input value sums the taps of the output pixels that read it,
//   dx[iy, ix, c] = sum_{ky, kx} w[ky, kx, c] dy[(iy + pad_top - ky) / s, (ix + pad_left - kx) / s, c]
// over the taps where the division is exact and the output pixel exists. Each channel is its
// own conv, so there is no sum over channels to share: this skips the dilation (3/4 zeros at
// stride 2) and the fold of the transposed-conv path, measured 3-4x faster on lavapipe for
// the predictor's depthwise layers. No atomics; deterministic.
//
// Stride 2 with 3 x 3 filters and channels divisible by 4 (the predictor's contracting
// depthwise layers) run a strip entry instead: one invocation = 4 channels (a vec4) x a strip
// of TW input-gradient pixels of one row, like the forward's strip kernel. With the stride and
// the left pad constants, which taps reach which pixel of the strip is known at compile time
// (the per-value entry divides by a runtime stride per tap, which lavapipe runs lane by lane).
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   depthwise_conv2d_backward_input           0 params, 1 dy, 2 weights, 3 dx (out)
//   depthwise_conv2d_backward_input_strip_s2  the same buffers as vec4s (dy4, weights4, dx4)

struct DepthwiseBackwardParams {
    in_height: u32,   // the layer's input (dx) rows
    in_width: u32,
    channels: u32,
    out_height: u32,  // dy's rows
    out_width: u32,
    kernel: u32,
    stride: u32,
    pad_top: u32,
    pad_left: u32,
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: DepthwiseBackwardParams;
@group(0) @binding(1) var<storage, read> dy: array<f32>;        // [OH, OW, C]
@group(0) @binding(2) var<storage, read> weights: array<f32>;   // [k, k, C]
@group(0) @binding(3) var<storage, read_write> dx: array<f32>;  // [H, W, C]

// The output index that reads input index `i` through tap `t`, or -1.
fn source(i: u32, pad: u32, t: u32, n: u32) -> i32 {
    let p = i32(i + pad) - i32(t);
    let s = i32(params.stride);
    if (p < 0 || p % s != 0 || p / s >= i32(n)) {
        return -1;
    }
    return p / s;
}

@compute @workgroup_size(64)
fn depthwise_conv2d_backward_input(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * 64u;
    let c_n = params.channels;
    if (i >= params.in_height * params.in_width * c_n) {
        return;
    }
    let c = i % c_n;
    let p = i / c_n;
    let iy = p / params.in_width;
    let ix = p % params.in_width;
    let k = params.kernel;
    var acc = 0.0;
    for (var ky = 0u; ky < k; ky++) {
        let oy = source(iy, params.pad_top, ky, params.out_height);
        if (oy < 0) {
            continue;
        }
        for (var kx = 0u; kx < k; kx++) {
            let ox = source(ix, params.pad_left, kx, params.out_width);
            if (ox >= 0) {
                acc += weights[(ky * k + kx) * c_n + c] * dy[(u32(oy) * params.out_width + u32(ox)) * c_n + c];
            }
        }
    }
    dx[i] = acc;
}

@group(0) @binding(1) var<storage, read> dy4: array<vec4<f32>>;        // [OH, OW, C / 4]
@group(0) @binding(2) var<storage, read> weights4: array<vec4<f32>>;   // [3, 3, C / 4]
@group(0) @binding(3) var<storage, read_write> dx4: array<vec4<f32>>;  // [H, W, C / 4]

// dx pixels per strip.
const TW: u32 = 8u;

// The strip `i` at stride 2 with pad_left PL (a literal at each call, so the parity tests
// fold): dx[iy, ix0 + j] sums w[ky, kx] dy[(iy + pad_top - ky) / 2, (ix0 + j + PL - kx) / 2]
// over the taps where both divisions are exact. ix0 is even, so column tap kx reaches pixel
// j when j + PL - kx is even, at dy column ix0 / 2 + (j + PL - kx) / 2: the strip reads the
// 6 dy columns from ix0 / 2 - 1.
fn strip_s2(i: u32, PL: u32) {
    let c4 = params.channels / 4u;
    let strips = (params.in_width + TW - 1u) / TW;
    if (i >= params.in_height * strips * c4) {
        return;
    }
    let g = i % c4;
    let strip = i / c4;
    let iy = strip / strips;
    let ix0 = (strip % strips) * TW;
    let n = min(TW, params.in_width - ix0);
    var acc: array<vec4<f32>, TW>;
    for (var ky = 0u; ky < 3u; ky++) {
        let p = i32(iy + params.pad_top) - i32(ky);
        let oy = p >> 1u;
        let row_ok = p >= 0 && (p & 1) == 0 && oy < i32(params.out_height);
        var seg: array<vec4<f32>, 6>;
        for (var m = 0u; m < 6u; m++) {
            let ox = i32(ix0 / 2u + m) - 1;
            let ok = row_ok && ox >= 0 && ox < i32(params.out_width);
            let at = select(0u, (u32(oy) * params.out_width + u32(ox)) * c4 + g, ok);
            seg[m] = select(vec4<f32>(0.0), dy4[at], ok);
        }
        for (var kx = 0u; kx < 3u; kx++) {
            let wt = weights4[(ky * 3u + kx) * c4 + g];
            for (var j = 0u; j < TW; j++) {
                // j + PL - kx >= -2; even -> dy column index (j + PL - kx) / 2 + 1 in seg.
                let c = j + PL + 2u - kx;
                if ((c & 1u) == 0u) {
                    acc[j] = fma(seg[c / 2u], wt, acc[j]);
                }
            }
        }
    }
    for (var j = 0u; j < n; j++) {
        dx4[(iy * params.in_width + ix0 + j) * c4 + g] = acc[j];
    }
}

@compute @workgroup_size(64)
fn depthwise_conv2d_backward_input_strip_s2(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * 64u;
    switch params.pad_left {
        case 0u: {
            strip_s2(i, 0u);
        }
        case 1u: {
            strip_s2(i, 1u);
        }
        default: {
            strip_s2(i, 2u);
        }
    }
}
