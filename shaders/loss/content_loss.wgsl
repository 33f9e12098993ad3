// Masked content loss of one tap (CPU reference: reference::loss::content_loss_*):
//   forward   losses[slot] = sum_p w_p sum_c (F - T)^2, w from mask_weights_forward. One
//             workgroup, fixed-order tree reduction (deterministic, no atomics).
//   backward  dF += dloss * 2 w_p (F - T), one invocation per value (accumulates, llm.c style:
//             the style loss's backward adds into the same buffer).
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   content_loss_forward   0 params, 1 features, 2 target, 3 weights, 4 losses (out)
//   content_loss_backward  0 params, 1 features, 2 target, 3 weights, 4 d features (in/out)

struct ContentParams {
    pixels: u32,    // h * w of the tap
    channels: u32,
    slot: u32,      // forward: index into losses
    _pad0: u32,
    dloss: f32,     // backward: d(total)/d(this loss), the content weight
    _pad1: u32,
    _pad2: u32,
    _pad3: u32,
}

@group(0) @binding(0) var<uniform> params: ContentParams;
@group(0) @binding(1) var<storage, read> features: array<f32>;  // [h, w, C]
@group(0) @binding(2) var<storage, read> target_features: array<f32>;  // [h, w, C]
@group(0) @binding(3) var<storage, read> weights: array<f32>;   // [h, w]
@group(0) @binding(4) var<storage, read_write> dst: array<f32>; // forward: losses; backward: dF [h, w, C]

var<workgroup> partial: array<f32, 64>;

@compute @workgroup_size(64)
fn content_loss_forward(@builtin(local_invocation_index) lane: u32) {
    let c_n = params.channels;
    var s = 0.0;
    for (var p = lane; p < params.pixels; p += 64u) {
        var d2 = 0.0;
        for (var c = 0u; c < c_n; c++) {
            let d = features[p * c_n + c] - target_features[p * c_n + c];
            d2 += d * d;
        }
        s += weights[p] * d2;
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

@compute @workgroup_size(64)
fn content_loss_backward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= params.pixels * params.channels) {
        return;
    }
    let w = weights[i / params.channels];
    dst[i] += params.dloss * 2.0 * w * (features[i] - target_features[i]);
}
