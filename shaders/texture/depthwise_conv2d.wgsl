// Depthwise conv (one k x k filter per channel, MobileNetV2's 3x3s): one invocation per output
// value. Few FLOPs per value (9), so there is little for tiling to share; reads along
// channels are contiguous across neighbouring invocations. Prefixed by conv_common.wgsl.
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   depthwise_conv2d_forward  0 params, 1 x, 2 weights, 3 bias, 4 y (out)

@group(0) @binding(0) var<uniform> params: ConvParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;        // [H, W, C]
@group(0) @binding(2) var<storage, read> weights: array<f32>;  // [k, k, C]
@group(0) @binding(3) var<storage, read> bias: array<f32>;     // [C]
@group(0) @binding(4) var<storage, read_write> y: array<f32>;  // [OH, OW, C]

@compute @workgroup_size(64)
fn depthwise_conv2d_forward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * 64u;
    let c_n = params.out_channels;
    if (i >= params.out_height * params.out_width * c_n) {
        return;
    }
    let c = i % c_n;
    let p = i / c_n;
    let oy = p / params.out_width;
    let ox = p % params.out_width;
    let k = params.kernel;
    let hl = logical_height();
    let wl = logical_width();
    var acc = bias[c];
    for (var ky = 0u; ky < k; ky++) {
        let iy = source_index(i32(oy * params.stride + ky) - i32(params.pad_top), hl);
        if (iy < 0) {
            continue;
        }
        for (var kx = 0u; kx < k; kx++) {
            let ix = source_index(i32(ox * params.stride + kx) - i32(params.pad_left), wl);
            if (ix >= 0) {
                acc += x[(u32(iy) * params.in_width + u32(ix)) * c_n + c] * weights[(ky * k + kx) * c_n + c];
            }
        }
    }
    y[i] = activate(acc, params.activation);
}
