// Gaussian skinning weights of P points to K part ellipsoids: forward and backward.
// (Prefixed at build time by fixed_point.wgsl and ellipsoid.wgsl.)
//
// Contract. For part k with centre T, rotation R, log-scales s (ellipsoid.wgsl) and
// u = diag(exp(-s)) R^T (p - T), the log of the normalized Gaussian density
// N(p | T, lambda M M^T), M = R diag(exp(s)), is
//     logit_k = -|u|^2 / (2 lambda) - (s_0 + s_1 + s_2) - 1.5 log(2 pi lambda);
// the constant cancels in the normalization and is dropped. Weights w_k = softmax_k(logit),
// computed with the maximum subtracted (log-sum-exp), so far points get finite weights.
// labels[p] = the first k of largest weight (the point's part).
//
// Backward: given d_weights [P, K], d_logit_k = w_k (d_w_k - sum_j w_j d_w_j), and per part
//     dT = dl R diag(e^-s) u / lambda,  dR_ia = -dl d_i e^-s_a u_a / lambda,  ds_a = dl (u_a^2 / lambda - 1),
// summed over points in 64-bit fixed point (exact, order-independent); the finalize pass
// (one invocation per part) maps dR to the quaternion and adds to d_ellipsoids.
//
// Bind group layouts (group 0, bound in order by Gpu::dispatch):
//   skinning_forward            0 params, 1 points, 2 ellipsoids, 3 weights (out), 4 labels (out)
//   skinning_backward           0 params, 1 points, 2 ellipsoids, 3 weights, 4 d_weights,
//                               5 accumulator (atomic)
//   skinning_backward_finalize  0 params, 1 ellipsoids, 2 accumulator, 3 d_ellipsoids (+=)

struct SkinningParams {
    point_count: u32,           // input: P
    part_count: u32,            // input: K, 1..=MAX_PARTS
    lambda: f32,                // input: covariance scale (4 in the paper)
    max_contribution_bits: u32, // input: bits of the f32 2^23 / P (fixed-point overflow guard)
}

const MAX_PARTS: u32 = 16u;
// Per part in the accumulator: dT (3), dR (9, g[a][i] at 3 a + i), ds (3).
const SLOTS: u32 = 15u;

@group(0) @binding(0) var<uniform> params: SkinningParams;

fn load_point(p: u32) -> vec3<f32> {
    return vec3<f32>(points[3u * p], points[3u * p + 1u], points[3u * p + 2u]);
}

struct Frame {
    centre: vec3<f32>,
    rotation: mat3x3<f32>,
    log_scale: vec3<f32>,
}

fn load_frame(k: u32) -> Frame {
    let b = ELLIPSOID_STRIDE * k;
    var f: Frame;
    f.centre = vec3<f32>(ellipsoids[b], ellipsoids[b + 1u], ellipsoids[b + 2u]);
    f.rotation = quat_rotation(vec4<f32>(ellipsoids[b + 3u], ellipsoids[b + 4u], ellipsoids[b + 5u], ellipsoids[b + 6u]));
    f.log_scale = vec3<f32>(ellipsoids[b + 7u], ellipsoids[b + 8u], ellipsoids[b + 9u]);
    return f;
}

// u = diag(exp(-s)) R^T (p - T)
fn local_coords(f: Frame, p: vec3<f32>) -> vec3<f32> {
    return exp(-f.log_scale) * (transpose(f.rotation) * (p - f.centre));
}

fn logit(f: Frame, u: vec3<f32>) -> f32 {
    return -dot(u, u) / (2.0 * params.lambda) - (f.log_scale.x + f.log_scale.y + f.log_scale.z);
}

// ---- forward ------------------------------------------------------------------------------

@group(0) @binding(1) var<storage, read> points: array<f32>;            // [P, 3] f32
@group(0) @binding(2) var<storage, read> ellipsoids: array<f32>;        // [K, 10] f32
@group(0) @binding(3) var<storage, read_write> weights: array<f32>;     // [P, K] f32
@group(0) @binding(4) var<storage, read_write> labels: array<u32>;      // [P] u32

@compute @workgroup_size(64)
fn skinning_forward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let p = linear_id(gid, nwg);
    if (p >= params.point_count) {
        return;
    }
    let x = load_point(p);
    let k_count = min(params.part_count, MAX_PARTS);
    var logits: array<f32, MAX_PARTS>;
    var best = -3.0e38;
    var label = 0u;
    for (var k = 0u; k < k_count; k++) {
        let f = load_frame(k);
        logits[k] = logit(f, local_coords(f, x));
        if (logits[k] > best) {
            best = logits[k];
            label = k;
        }
    }
    var total = 0.0;
    for (var k = 0u; k < k_count; k++) {
        logits[k] = exp(logits[k] - best);
        total += logits[k];
    }
    for (var k = 0u; k < k_count; k++) {
        weights[params.part_count * p + k] = logits[k] / total;
    }
    labels[p] = label;
}

// ---- backward -----------------------------------------------------------------------------

@group(0) @binding(3) var<storage, read> saved_weights: array<f32>;     // [P, K] f32
@group(0) @binding(4) var<storage, read> d_weights: array<f32>;         // [P, K] f32
// [K, 15, 2] (lo, hi) fixed point, then 1 overflow flag word.
@group(0) @binding(5) var<storage, read_write> accumulator: array<atomic<u32>>;

fn accumulate(slot: u32, x: f32) {
    // An integer compare of the bits also catches NaN and Inf.
    if ((bitcast<u32>(x) & 0x7fffffffu) >= params.max_contribution_bits) {
        atomicOr(&accumulator[2u * SLOTS * params.part_count], 1u);
        return;
    }
    let v = to_fixed(x);
    if (v.x == 0u && v.y == 0u) {
        return;
    }
    let old = atomicAdd(&accumulator[2u * slot], v.x);
    let carry = select(0u, 1u, old + v.x < old);
    atomicAdd(&accumulator[2u * slot + 1u], v.y + carry);
}

@compute @workgroup_size(64)
fn skinning_backward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let p = linear_id(gid, nwg);
    if (p >= params.point_count) {
        return;
    }
    let x = load_point(p);
    let k_count = min(params.part_count, MAX_PARTS);
    let row = params.part_count * p;
    var mean = 0.0;
    for (var k = 0u; k < k_count; k++) {
        mean += saved_weights[row + k] * d_weights[row + k];
    }
    let inv_lambda = 1.0 / params.lambda;
    for (var k = 0u; k < k_count; k++) {
        let dl = saved_weights[row + k] * (d_weights[row + k] - mean);
        if (dl == 0.0) {
            continue;
        }
        let f = load_frame(k);
        let d = x - f.centre;
        let inv_scale = exp(-f.log_scale);
        let u = inv_scale * (transpose(f.rotation) * d);
        let base = SLOTS * k;
        let d_centre = dl * inv_lambda * (f.rotation * (inv_scale * u));
        for (var c = 0u; c < 3u; c++) {
            accumulate(base + c, d_centre[c]);
        }
        let a_coef = -dl * inv_lambda * inv_scale * u;
        for (var a = 0u; a < 3u; a++) {
            for (var i = 0u; i < 3u; i++) {
                accumulate(base + 3u + 3u * a + i, a_coef[a] * d[i]);
            }
        }
        let d_log_scale = dl * (u * u * inv_lambda - vec3<f32>(1.0));
        for (var c = 0u; c < 3u; c++) {
            accumulate(base + 12u + c, d_log_scale[c]);
        }
    }
}

@group(0) @binding(1) var<storage, read> frame_ellipsoids: array<f32>;  // [K, 10] f32
@group(0) @binding(2) var<storage, read> fixed_gradients: array<u32>;   // [K, 15, 2] + 1
@group(0) @binding(3) var<storage, read_write> d_ellipsoids: array<f32>; // [K, 10] f32, +=

fn fixed_slot(slot: u32) -> f32 {
    return fixed_to_f32(fixed_gradients[2u * slot], fixed_gradients[2u * slot + 1u]);
}

@compute @workgroup_size(64)
fn skinning_backward_finalize(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let k = linear_id(gid, nwg);
    if (k >= params.part_count) {
        return;
    }
    let b = ELLIPSOID_STRIDE * k;
    let overflow = fixed_gradients[2u * SLOTS * params.part_count];
    if (overflow != 0u) {
        for (var c = 0u; c < ELLIPSOID_STRIDE; c++) {
            d_ellipsoids[b + c] = overflow_nan(overflow);
        }
        return;
    }
    let base = SLOTS * k;
    var g: mat3x3<f32>;
    for (var a = 0u; a < 3u; a++) {
        g[a] = vec3<f32>(fixed_slot(base + 3u + 3u * a), fixed_slot(base + 4u + 3u * a), fixed_slot(base + 5u + 3u * a));
    }
    let q = vec4<f32>(frame_ellipsoids[b + 3u], frame_ellipsoids[b + 4u], frame_ellipsoids[b + 5u], frame_ellipsoids[b + 6u]);
    let dq = quat_rotation_backward(q, g);
    for (var c = 0u; c < 3u; c++) {
        d_ellipsoids[b + c] += fixed_slot(base + c);
        d_ellipsoids[b + 7u + c] += fixed_slot(base + 12u + c);
    }
    for (var c = 0u; c < 4u; c++) {
        d_ellipsoids[b + 3u + c] += dq[c];
    }
}
