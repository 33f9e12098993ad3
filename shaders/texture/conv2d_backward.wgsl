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
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   conv2d_backward_dilate  0 params, 1 dy, 2 dilated (out)
//   conv2d_backward_fold    0 params, 1 dpad, 2 dx (out)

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
    src_height: u32,   // dilate: dy's rows
    src_width: u32,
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
