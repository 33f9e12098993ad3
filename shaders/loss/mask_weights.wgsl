// Per-pixel weights of one tap's loss (CPU reference: reference::loss::mask_weights_forward):
// the coverage mask box-averaged over each feature pixel's factor x factor footprint (the
// fraction covered), times the target's mask averaged the same way when `use_target` is 1,
// normalized to sum to 1 / channels. One workgroup: the sum is a fixed-order tree reduction
// (deterministic, no atomics); each invocation owns pixels i, i + 64, ... in both passes.
// Tap maps are small (at most (H/2)(W/2) values), so one workgroup is enough.
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   mask_weights_forward  0 params, 1 mask, 2 target mask (bind the mask again when unused),
//                         3 weights (out)

struct MaskWeightsParams {
    in_width: u32,    // W of the full-resolution masks
    out_height: u32,  // H / factor
    out_width: u32,   // W / factor
    factor: u32,
    channels: u32,    // C of the tap (the weights sum to 1 / C)
    use_target: u32,  // 1: multiply by the target mask's footprint average
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: MaskWeightsParams;
@group(0) @binding(1) var<storage, read> mask: array<f32>;            // [H, W]
@group(0) @binding(2) var<storage, read> target_mask: array<f32>;     // [H, W]
@group(0) @binding(3) var<storage, read_write> weights: array<f32>;   // [H / factor, W / factor]

var<workgroup> partial: array<f32, 64>;

fn footprint(p: u32) -> f32 {
    let f = params.factor;
    let y0 = (p / params.out_width) * f;
    let x0 = (p % params.out_width) * f;
    var a = 0.0;
    var b = 0.0;
    for (var dy = 0u; dy < f; dy++) {
        let row = (y0 + dy) * params.in_width + x0;
        for (var dx = 0u; dx < f; dx++) {
            a += mask[row + dx];
            b += target_mask[row + dx];
        }
    }
    let area = f32(f * f);
    return select(1.0, b / area, params.use_target != 0u) * (a / area);
}

@compute @workgroup_size(64)
fn mask_weights_forward(@builtin(local_invocation_index) lane: u32) {
    let n = params.out_height * params.out_width;
    var s = 0.0;
    for (var p = lane; p < n; p += 64u) {
        let w = footprint(p);
        weights[p] = w;
        s += w;
    }
    partial[lane] = s;
    workgroupBarrier();
    for (var half = 32u; half > 0u; half >>= 1u) {
        if (lane < half) {
            partial[lane] += partial[lane + half];
        }
        workgroupBarrier();
    }
    let total = partial[0];
    let scale = select(0.0, 1.0 / (f32(params.channels) * total), total > 0.0);
    // Each invocation rescales only the values it wrote itself: no barrier needed.
    for (var p = lane; p < n; p += 64u) {
        weights[p] = weights[p] * scale;
    }
}
