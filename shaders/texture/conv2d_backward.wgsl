// Input gradient of a conv layer (frozen weights), around the transposed conv that
// texture::conv2d_backward records with the forward conv kernels (flipped, transposed weights,
// zero padding k - 1): these two entries are the parts that are not a stride-1 conv.
//   conv2d_backward_dilate: stride 2 spreads dy onto every other pixel (zeros between), so the
//     transposed conv is a stride-1 conv of the result. One invocation per dilated value.
//   conv2d_backward_fold: the transposed conv gives the gradient of the *padded, upsampled*
//     map; this folds it back onto the physical input, a gather (no atomics, deterministic):
//     each input value sums the padded positions that read it (its own, and with reflect
//     padding its mirror images within the pad), over its 2x2 block when the layer upsampled.
//     One invocation per input value.
//   conv2d_backward_input_rgb_s2: the whole input gradient of a 3 x 3 stride-2 layer with
//     zero padding and at most 4 input channels (the predictor's stem, which the perceptual
//     loss's gradient crosses last), without the dilation and fold: one invocation = a strip
//     of TW dx pixels of one row x its (up to 4) channels, dy read as quads. With the stride
//     and the left pad constants, which taps reach which pixel is known at compile time, as in
//     depthwise_conv2d_backward.wgsl's strip entry.
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   conv2d_backward_dilate        0 params, 1 dy, 2 dilated (out)
//   conv2d_backward_fold          0 params, 1 dpad, 2 dx (out)
//   conv2d_backward_input_rgb_s2  0 params, 1 dy (as quads), 2 dx (out), 3 weights

struct ConvBackwardParams {
    in_height: u32,    // physical input rows of the layer (before the x2 upsample)
    in_width: u32,
    channels: u32,     // dilate: dy's channels; fold: the input's channels
    upsample: u32,     // 1: the layer upsampled x2 before its pad
    reflect: u32,      // 1: mirror padding, 0: zeros
    pad_top: u32,
    pad_left: u32,
    grad_height: u32,  // rows of dpad (the transposed conv's output; may stop short of the pad)
    grad_width: u32,
    stride: u32,       // dilate: the layer's stride
    src_height: u32,   // dilate, rgb_s2: dy's rows
    src_width: u32,
    src_channels: u32, // rgb_s2: dy's channels (a multiple of 4)
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: ConvBackwardParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;         // dilate: dy [OH, OW, C]; fold: dpad [GH, GW, C]
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;   // dilate: [(OH-1)s+1, (OW-1)s+1, C]; fold: dx [H, W, C]

fn linear_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 64u;
}

@compute @workgroup_size(64)
fn conv2d_backward_dilate(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = linear_id(gid, nwg);
    let s = params.stride;
    let c_n = params.channels;
    let dh = (params.src_height - 1u) * s + 1u;
    let dw = (params.src_width - 1u) * s + 1u;
    if (i >= dh * dw * c_n) {
        return;
    }
    let c = i % c_n;
    let p = i / c_n;
    let y = p / dw;
    let x = p % dw;
    var v = 0.0;
    if (y % s == 0u && x % s == 0u) {
        v = src[((y / s) * params.src_width + x / s) * c_n + c];
    }
    dst[i] = v;
}

// The padded rows (indices into dpad) that read logical row l of a map of n logical rows:
// its own, and with reflect padding its mirror within the top pad (-l) and the bottom pad
// (2(n-1) - l). -1 where there is none (or dpad stops before it).
fn padded_rows(l: i32, n: i32, pad: i32, limit: i32) -> vec3<i32> {
    var r = vec3<i32>(l + pad, -1, -1);
    if (params.reflect != 0u) {
        if (l >= 1 && l <= pad) {
            r.y = pad - l;
        }
        let m = 2 * (n - 1) - l;
        if (l <= n - 2 && m >= n) {
            r.z = m + pad;
        }
    }
    return select(vec3<i32>(-1), r, r < vec3<i32>(limit));
}

@compute @workgroup_size(64)
fn conv2d_backward_fold(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = linear_id(gid, nwg);
    let c_n = params.channels;
    if (i >= params.in_height * params.in_width * c_n) {
        return;
    }
    let c = i % c_n;
    let p = i / c_n;
    let iy = p / params.in_width;
    let ix = p % params.in_width;
    let up = params.upsample;
    let hl = i32(params.in_height << up);
    let wl = i32(params.in_width << up);
    let gh = i32(params.grad_height);
    let gw = i32(params.grad_width);
    let block = 1u << up;
    var acc = 0.0;
    for (var by = 0u; by < block; by++) {
        let rows = padded_rows(i32((iy << up) + by), hl, i32(params.pad_top), gh);
        for (var bx = 0u; bx < block; bx++) {
            let cols = padded_rows(i32((ix << up) + bx), wl, i32(params.pad_left), gw);
            for (var a = 0u; a < 3u; a++) {
                if (rows[a] < 0) {
                    continue;
                }
                for (var b = 0u; b < 3u; b++) {
                    if (cols[b] < 0) {
                        continue;
                    }
                    acc += src[(u32(rows[a]) * u32(gw) + u32(cols[b])) * c_n + c];
                }
            }
        }
    }
    dst[i] = acc;
}

@group(0) @binding(1) var<storage, read> src4: array<vec4<f32>>;  // rgb_s2: dy [OH, OW, C / 4]
@group(0) @binding(3) var<storage, read> rgb_weights: array<vec4<f32>>; // rgb_s2: [3, 3, C, 4] the layer's, inputs padded to 4

// dx pixels per strip of conv2d_backward_input_rgb_s2.
const TW: u32 = 16u;

// Strip `i` with pad_left PL (a literal at each call): dx[iy, ix0 + j] sums, over dy's channels
// co and the taps where (iy + pad_top - ky) and (ix0 + j + PL - kx) are even,
// w[ky, kx, :, co] dy[(iy + pad_top - ky) / 2, (ix0 + j + PL - kx) / 2, co]. ix0 is even, so
// the strip reads the TW / 2 + 2 dy columns from ix0 / 2 - 1.
fn strip_rgb_s2(i: u32, PL: u32) {
    let q = params.src_channels / 4u;
    let strips = (params.in_width + TW - 1u) / TW;
    if (i >= params.in_height * strips) {
        return;
    }
    let iy = i / strips;
    let ix0 = (i % strips) * TW;
    let n = min(TW, params.in_width - ix0);
    var acc: array<vec4<f32>, TW>;
    for (var ky = 0u; ky < 3u; ky++) {
        let p = i32(iy + params.pad_top) - i32(ky);
        let oy = p >> 1u;
        if (p < 0 || (p & 1) != 0 || oy >= i32(params.src_height)) {
            continue;
        }
        for (var c4 = 0u; c4 < q; c4++) {
            var seg: array<vec4<f32>, TW / 2u + 2u>;
            for (var m = 0u; m < TW / 2u + 2u; m++) {
                let ox = i32(ix0 / 2u + m) - 1;
                let ok = ox >= 0 && ox < i32(params.src_width);
                let at = select(0u, (u32(oy) * params.src_width + u32(ox)) * q + c4, ok);
                seg[m] = select(vec4<f32>(0.0), src4[at], ok);
            }
            for (var kx = 0u; kx < 3u; kx++) {
                let wb = (ky * 3u + kx) * params.src_channels + c4 * 4u;
                let w0 = rgb_weights[wb];
                let w1 = rgb_weights[wb + 1u];
                let w2 = rgb_weights[wb + 2u];
                let w3 = rgb_weights[wb + 3u];
                for (var j = 0u; j < TW; j++) {
                    let c = j + PL + 2u - kx;
                    if ((c & 1u) == 0u) {
                        let d = seg[c / 2u];
                        acc[j] = fma(vec4<f32>(d.w), w3, fma(vec4<f32>(d.z), w2, fma(vec4<f32>(d.y), w1, fma(vec4<f32>(d.x), w0, acc[j]))));
                    }
                }
            }
        }
    }
    let cin = params.channels;
    for (var j = 0u; j < n; j++) {
        let at = (iy * params.in_width + ix0 + j) * cin;
        for (var t = 0u; t < cin; t++) {
            dst[at + t] = acc[j][t];
        }
    }
}

@compute @workgroup_size(64)
fn conv2d_backward_input_rgb_s2(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = linear_id(gid, nwg);
    switch params.pad_left {
        case 0u: {
            strip_rgb_s2(i, 0u);
        }
        case 1u: {
            strip_rgb_s2(i, 1u);
        }
        default: {
            strip_rgb_s2(i, 2u);
        }
    }
}
