// Backward of a conv layer's fused activation, in place: dy *= activation'(.), written from
// the activation's *output* y (what the forward keeps): ReLU y > 0, ReLU6 0 < y < 6, sigmoid
// y (1 - y). One invocation per value, or per 4 (`_quads`). CPU reference:
// reference::style_backward::activation_backward.
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   activation_backward        0 params, 1 y, 2 dy (in/out)
//   activation_backward_quads  0 params, 1 y4, 2 dy4 (in/out): the same buffers as quads

struct ActivationParams {
    values: u32,      // H * W * C
    activation: u32,  // 0 none, 1 relu, 2 relu6, 3 sigmoid (as conv_common.wgsl)
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: ActivationParams;
@group(0) @binding(1) var<storage, read> y: array<f32>;         // [H, W, C] the activation's output
@group(0) @binding(2) var<storage, read_write> dy: array<f32>;  // [H, W, C]

@group(0) @binding(1) var<storage, read> y4: array<vec4<f32>>;         // the same, as quads
@group(0) @binding(2) var<storage, read_write> dy4: array<vec4<f32>>;

// activation'(.) from the activation's output, 4 values at once.
fn gain(v: vec4<f32>) -> vec4<f32> {
    switch params.activation {
        case 1u: {
            return select(vec4<f32>(0.0), vec4<f32>(1.0), v > vec4<f32>(0.0));
        }
        case 2u: {
            return select(vec4<f32>(0.0), vec4<f32>(1.0), (v > vec4<f32>(0.0)) & (v < vec4<f32>(6.0)));
        }
        case 3u: {
            return v * (1.0 - v);
        }
        default: {
            return vec4<f32>(1.0);
        }
    }
}

@compute @workgroup_size(64)
fn activation_backward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= params.values) {
        return;
    }
    dy[i] = dy[i] * gain(vec4<f32>(y[i])).x;
}

// The same on quads, for value counts divisible by 4: a quarter of the loads and stores,
// which lavapipe runs lane by lane.
@compute @workgroup_size(64)
fn activation_backward_quads(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= params.values / 4u) {
        return;
    }
    dy4[i] = dy4[i] * gain(y4[i]);
}
