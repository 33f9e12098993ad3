// Backward of the style loss of one tap with respect to its features (CPU reference:
// reference::loss::style_loss_backward): with D = G - G_target (symmetric),
//   dF_pk += dloss * 4 w_p sum_j D_kj F_pj
// one invocation per value, accumulating into dF (the content loss's backward wrote first);
// for C divisible by 4, one per pixel and 4 channels (`_quads`), reading the Grams' rows as
// vec4s: a ninth of the loads.
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   style_loss_backward        0 params, 1 features, 2 weights, 3 gram, 4 target gram, 5 d features (in/out)
//   style_loss_backward_quads  the same, features, Grams and d features as quads

struct StyleParams {
    pixels: u32,
    channels: u32,
    slot: u32,
    _pad0: u32,
    dloss: f32,
    _pad1: u32,
    _pad2: u32,
    _pad3: u32,
}

@group(0) @binding(0) var<uniform> params: StyleParams;
@group(0) @binding(1) var<storage, read> features: array<f32>;     // [h, w, C]
@group(0) @binding(2) var<storage, read> weights: array<f32>;      // [h, w]
@group(0) @binding(3) var<storage, read> gram: array<f32>;         // [C, C]
@group(0) @binding(4) var<storage, read> target_gram: array<f32>;  // [C, C]
@group(0) @binding(5) var<storage, read_write> dfeatures: array<f32>; // [h, w, C]

@compute @workgroup_size(64)
fn style_loss_backward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * 64u;
    let c_n = params.channels;
    if (i >= params.pixels * c_n) {
        return;
    }
    let p = i / c_n;
    let k = i % c_n;
    var s = 0.0;
    for (var j = 0u; j < c_n; j++) {
        s += (gram[k * c_n + j] - target_gram[k * c_n + j]) * features[p * c_n + j];
    }
    dfeatures[i] += params.dloss * 4.0 * weights[p] * s;
}

@group(0) @binding(1) var<storage, read> features4: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read> gram4: array<vec4<f32>>;
@group(0) @binding(4) var<storage, read> target_gram4: array<vec4<f32>>;
@group(0) @binding(5) var<storage, read_write> dfeatures4: array<vec4<f32>>;

@compute @workgroup_size(64)
fn style_loss_backward_quads(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = gid.x + gid.y * nwg.x * 64u;
    let q = params.channels / 4u;
    if (i >= params.pixels * q) {
        return;
    }
    let p = i / q;
    let k = (i % q) * 4u;
    // Rows k .. k + 3 of D = G - G_target, 4 columns at a time.
    var s = vec4<f32>(0.0);
    for (var j = 0u; j < q; j++) {
        let f = features4[p * q + j];
        s += vec4<f32>(
            dot(gram4[k * q + j] - target_gram4[k * q + j], f),
            dot(gram4[(k + 1u) * q + j] - target_gram4[(k + 1u) * q + j], f),
            dot(gram4[(k + 2u) * q + j] - target_gram4[(k + 2u) * q + j], f),
            dot(gram4[(k + 3u) * q + j] - target_gram4[(k + 3u) * q + j], f),
        );
    }
    dfeatures4[i] += params.dloss * 4.0 * weights[p] * s;
}
