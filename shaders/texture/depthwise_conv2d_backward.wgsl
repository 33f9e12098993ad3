// Input gradient of a depthwise conv with zero padding (frozen weights), as a direct gather:
// one invocation per input value sums the taps of the output pixels that read it,
//   dx[iy, ix, c] = sum_{ky, kx} w[ky, kx, c] dy[(iy + pad_top - ky) / s, (ix + pad_left - kx) / s, c]
// over the taps where the division is exact and the output pixel exists. Each channel is its
// own conv, so there is no sum over channels to share: this skips the dilation (3/4 zeros at
// stride 2) and the fold of the transposed-conv path, measured 3-4x faster on lavapipe for
// the predictor's depthwise layers. No atomics; deterministic.
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   depthwise_conv2d_backward_input  0 params, 1 dy, 2 weights, 3 dx (out)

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
