// Dense conv, portable variant ("tiled"): one invocation = one output pixel x 4 output
// channels (a vec4 accumulator); the 64 invocations of a workgroup share one 4-channel group,
// so they read the same weights, which are staged through workgroup memory 64 (tap, input
// channel) rows at a time. The GPU textbook shape: on GPUs workgroup memory is cheap and the
// input reads coalesce across neighbouring pixels. (On lavapipe the co-lanes variant is
// several times faster: shared/LAVAPIPE.md.) Prefixed by conv_common.wgsl.
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   conv2d_forward  0 params, 1 x, 2 weights, 3 bias, 4 y (out)

@group(0) @binding(0) var<uniform> params: ConvParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;              // [H, W, Cin]
@group(0) @binding(2) var<storage, read> weights: array<vec4<f32>>;  // [k, k, Cin, Cout4 / 4]
@group(0) @binding(3) var<storage, read> bias: array<f32>;           // [Cout]
@group(0) @binding(4) var<storage, read_write> y: array<f32>;        // [OH, OW, Cout]

const WG: u32 = 64u;
var<workgroup> weight_tile: array<vec4<f32>, WG>;

@compute @workgroup_size(64)
fn conv2d_forward(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let group = wid.x + wid.y * nwg.x;
    let pixels = params.out_height * params.out_width;
    let groups4 = params.co_blocks;
    // Whole workgroups past the end leave together (uniform), before any barrier.
    if (group >= ((pixels + WG - 1u) / WG) * groups4) {
        return;
    }
    // The channel group varies fastest, so neighbouring workgroups read the same input.
    let g = group % groups4;
    let p = (group / groups4) * WG + lid;
    let valid = p < pixels;
    let pc = min(p, pixels - 1u);
    let oy = pc / params.out_width;
    let ox = pc % params.out_width;
    let k = params.kernel;
    let cin = params.in_channels;
    let hl = logical_height();
    let wl = logical_width();
    let total = k * k * cin;
    var acc = vec4<f32>(0.0);
    var tap = 0u;
    var ci = 0u;
    var base = -1;
    for (var j0 = 0u; j0 < total; j0 += WG) {
        let j = j0 + lid;
        weight_tile[lid] = weights[min(j, total - 1u) * groups4 + g];
        workgroupBarrier();
        let n = min(WG, total - j0);
        for (var t = 0u; t < n; t++) {
            if (ci == 0u) {
                // A new tap: where its input pixel starts, or -1 in the zero padding.
                let ky = tap / k;
                let kx = tap % k;
                let iy = source_index(i32(oy * params.stride + ky) - i32(params.pad_top), hl);
                let ix = source_index(i32(ox * params.stride + kx) - i32(params.pad_left), wl);
                base = select(-1, (iy * i32(params.in_width) + ix) * i32(cin), iy >= 0 && ix >= 0);
            }
            if (base >= 0) {
                acc += x[u32(base) + ci] * weight_tile[t];
            }
            ci += 1u;
            if (ci == cin) {
                ci = 0u;
                tap += 1u;
            }
        }
        workgroupBarrier();
    }
    if (valid) {
        for (var i = 0u; i < 4u; i++) {
            let co = g * 4u + i;
            if (co < params.out_channels) {
                y[p * params.out_channels + co] = activate(acc[i] + bias[co], params.activation);
            }
        }
    }
}
