// Masked Gram matrices and the style loss of one tap (CPU reference: reference::loss::
// gram_forward, style_loss_forward):
//   gram_forward        G_ab = sum_p w_p F_pa F_pb, w from mask_weights_forward (which holds
//                       the 1 / (C sum m)); one invocation per entry, pixels summed in order
//                       (deterministic, no atomics).
//   style_loss_forward  losses[slot] = sum_ab (G - G_target)^2, one workgroup, fixed-order
//                       tree reduction.
// The backward is style_loss_backward.wgsl (its bindings differ).
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   gram_forward        0 params, 1 features, 2 weights, 3 gram (out)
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

var<workgroup> partial: array<f32, 64>;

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
