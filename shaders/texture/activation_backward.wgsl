// Backward of a conv layer's fused activation, in place: dy *= activation'(.), written from
// the activation's *output* y (what the forward keeps): ReLU y > 0, ReLU6 0 < y < 6, sigmoid
// y (1 - y). One invocation per value. CPU reference:
// reference::style_backward::activation_backward.
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   activation_backward  0 params, 1 y, 2 dy (in/out)

struct ActivationParams {
    values: u32,      // H * W * C
    activation: u32,  // 0 none, 1 relu, 2 relu6, 3 sigmoid (as conv_common.wgsl)
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: ActivationParams;
@group(0) @binding(1) var<storage, read> y: array<f32>;         // [H, W, C] the activation's output
@group(0) @binding(2) var<storage, read_write> dy: array<f32>;  // [H, W, C]

@compute @workgroup_size(64)
fn activation_backward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= params.values) {
        return;
    }
    let v = y[i];
    var g = 1.0;
    switch params.activation {
        case 1u: {
            g = select(0.0, 1.0, v > 0.0);
        }
        case 2u: {
            g = select(0.0, 1.0, v > 0.0 && v < 6.0);
        }
        case 3u: {
            g = v * (1.0 - v);
        }
        default: {}
    }
    dy[i] = dy[i] * g;
}
