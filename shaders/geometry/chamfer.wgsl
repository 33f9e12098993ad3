// Chamfer-L1 between point clouds A [NA, 3] and B [NB, 3], global and per part (D_part):
// forward (nearest neighbours, coefficients, loss) and backward. (Prefixed at build time by
// fixed_point.wgsl, for linear_id only.)
//
// Contract. r(a, b) = sqrt(|a - b|^2 + eps) (eps keeps the gradient finite at coincident
// points; the loss uses the same r, so the backward is its exact gradient). For each point of
// one cloud ("self") against the other: the global nearest index (first of equal distances)
// and, when labels are used (part_count > 0), the nearest of the same label, NONE when self's
// label is >= part_count or the other cloud has no point of it. Then
//   D_part = 0.5 (mean_a r_g(a) + mean_b r_g(b))
//          + sum over parts i non-empty on both sides of 0.5 (mean_{a in A_i} r_p(a) + mean_{b in B_i} r_p(b)),
// i.e. D_part = sum over both clouds of coef_g r_g + coef_p r_p, coef_g = 0.5 / |cloud|,
// coef_p = 0.5 / |own part| (0 when the part is skipped). With part_count = 0 it is the plain
// Chamfer. matches hold (nearest_g, nearest_p, coef_g bits, coef_p bits) per point.
//
// Backward of d_loss * D_part: each matched pair (a, b) of either direction, weight coef of
// the point it belongs to, adds d_loss coef (a - b) / r to a and its negative to b. The adds
// are scattered in 64-bit fixed point (fixed_point.wgsl: exact, order-independent, so
// bit-reproducible), O(NA + NB) rather than the O(NA NB) of a gather, and a finalize pass per
// cloud converts and adds to d_a / d_b. A slot gets at most 2 max(NA, NB) + 2 contributions;
// any of 2^23 / that or more, NaN or Inf makes the whole cloud's gradient NaN.
//
// Brute force: the forward reads the other cloud through 64-point workgroup-memory tiles.
//
// Bind group layouts (group 0, bound in order by Gpu::dispatch):
//   chamfer_forward               0 params, 1 self_points, 2 self_labels, 3 other_points,
//                                 4 other_labels, 5 matches (out), 6 distances (out)
//   chamfer_forward_counts        0 params, 1 labels_a, 2 labels_b, 3 counts (out)
//   chamfer_forward_coefficients  0 params, 1 self_labels, 2 counts, 3 matches (in/out)
//   chamfer_forward_loss          0 params, 1 matches_a, 2 distances_a, 3 matches_b,
//                                 4 distances_b, 5 loss (out)
//   chamfer_backward              0 params, 1 self_points, 2 other_points, 3 self_matches,
//                                 4 self_accumulator (atomic), 5 other_accumulator (atomic)
//   chamfer_backward_finalize     0 params, 1 accumulator, 2 d_self (+=)

struct ChamferParams {
    self_count: u32,  // input: points in the self cloud (A for the counts and loss passes)
    other_count: u32, // input: points in the other cloud (B for the counts and loss passes)
    part_count: u32,  // input: K; 0 = plain Chamfer, labels ignored
    self_side: u32,   // input: 0 when self is A, 1 when self is B (offset into counts)
    eps: f32,         // input: r = sqrt(d^2 + eps)
    d_loss: f32,      // input: gradient of the caller's loss with respect to D_part
    max_contribution_bits: u32, // input: bits of the f32 2^23 / (2 max(NA, NB) + 2) (backward)
    _pad1: u32,
}

const NONE: u32 = 0xffffffffu;
const TILE: u32 = 64u;

@group(0) @binding(0) var<uniform> params: ChamferParams;

// ---- forward: nearest neighbours ----------------------------------------------------------

@group(0) @binding(1) var<storage, read> self_points: array<f32>;           // [S, 3] f32
@group(0) @binding(2) var<storage, read> self_labels: array<u32>;           // [S] u32
@group(0) @binding(3) var<storage, read> other_points: array<f32>;          // [O, 3] f32
@group(0) @binding(4) var<storage, read> other_labels: array<u32>;          // [O] u32
@group(0) @binding(5) var<storage, read_write> matches: array<vec4<u32>>;   // [S, 4] u32
@group(0) @binding(6) var<storage, read_write> distances: array<vec2<f32>>; // [S, 2] f32 (r_g, r_p)

struct TilePoint {
    p: vec3<f32>,
    label: u32,
}

var<workgroup> tile: array<TilePoint, TILE>;

@compute @workgroup_size(64)
fn chamfer_forward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let s = linear_id(gid, nwg);
    // Out-of-range invocations still load tiles and reach every barrier.
    let in_range = s < params.self_count;
    var a = vec3<f32>(0.0);
    var label = NONE;
    if (in_range) {
        a = vec3<f32>(self_points[3u * s], self_points[3u * s + 1u], self_points[3u * s + 2u]);
        label = self_labels[s];
    }
    let use_labels = params.part_count > 0u && label < params.part_count;
    var best_g = 3.0e38;
    var best_p = 3.0e38;
    var nearest_g = NONE;
    var nearest_p = NONE;
    for (var start = 0u; start < params.other_count; start += TILE) {
        let j = start + lid;
        if (j < params.other_count) {
            tile[lid] = TilePoint(
                vec3<f32>(other_points[3u * j], other_points[3u * j + 1u], other_points[3u * j + 2u]),
                other_labels[j],
            );
        }
        workgroupBarrier();
        let n = min(TILE, params.other_count - start);
        if (in_range) {
            for (var t = 0u; t < n; t++) {
                let e = tile[t];
                let d = e.p - a;
                let d2 = dot(d, d);
                if (d2 < best_g) {
                    best_g = d2;
                    nearest_g = start + t;
                }
                if (use_labels && e.label == label && d2 < best_p) {
                    best_p = d2;
                    nearest_p = start + t;
                }
            }
        }
        workgroupBarrier();
    }
    if (in_range) {
        matches[s] = vec4<u32>(nearest_g, nearest_p, 0u, 0u);
        var r = vec2<f32>(0.0);
        if (nearest_g != NONE) {
            r.x = sqrt(best_g + params.eps);
        }
        if (nearest_p != NONE) {
            r.y = sqrt(best_p + params.eps);
        }
        distances[s] = r;
    }
}

// ---- forward: part sizes, coefficients, loss ----------------------------------------------

@group(0) @binding(1) var<storage, read> labels_a: array<u32>;              // [NA] u32
@group(0) @binding(2) var<storage, read> labels_b: array<u32>;              // [NB] u32
@group(0) @binding(3) var<storage, read_write> counts: array<u32>;          // [2, K] u32 (A's, B's)

@compute @workgroup_size(64)
fn chamfer_forward_counts(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let k = linear_id(gid, nwg);
    if (k >= params.part_count) {
        return;
    }
    var na = 0u;
    for (var i = 0u; i < params.self_count; i++) {
        na += select(0u, 1u, labels_a[i] == k);
    }
    var nb = 0u;
    for (var i = 0u; i < params.other_count; i++) {
        nb += select(0u, 1u, labels_b[i] == k);
    }
    counts[k] = na;
    counts[params.part_count + k] = nb;
}

@group(0) @binding(1) var<storage, read> coefficient_labels: array<u32>;    // [S] u32
@group(0) @binding(2) var<storage, read> part_counts: array<u32>;           // [2, K] u32
@group(0) @binding(3) var<storage, read_write> coefficient_matches: array<vec4<u32>>; // [S, 4] u32

@compute @workgroup_size(64)
fn chamfer_forward_coefficients(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let s = linear_id(gid, nwg);
    if (s >= params.self_count) {
        return;
    }
    var m = coefficient_matches[s];
    m.z = bitcast<u32>(0.5 / f32(params.self_count));
    m.w = 0u;
    let label = coefficient_labels[s];
    if (m.y != NONE && label < params.part_count) {
        m.w = bitcast<u32>(0.5 / f32(part_counts[params.self_side * params.part_count + label]));
    }
    coefficient_matches[s] = m;
}

@group(0) @binding(1) var<storage, read> loss_matches_a: array<vec4<u32>>;  // [NA, 4] u32
@group(0) @binding(2) var<storage, read> loss_distances_a: array<vec2<f32>>; // [NA, 2] f32
@group(0) @binding(3) var<storage, read> loss_matches_b: array<vec4<u32>>;  // [NB, 4] u32
@group(0) @binding(4) var<storage, read> loss_distances_b: array<vec2<f32>>; // [NB, 2] f32
@group(0) @binding(5) var<storage, read_write> loss: array<f32>;            // [2] (D_part, global Ch)

// One invocation, summing in index order: deterministic, and cheap beside the O(NA NB) search.
@compute @workgroup_size(64)
fn chamfer_forward_loss(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x != 0u || gid.y != 0u) {
        return;
    }
    var global_sum = 0.0;
    var part_sum = 0.0;
    for (var i = 0u; i < params.self_count; i++) {
        let m = loss_matches_a[i];
        let r = loss_distances_a[i];
        global_sum += bitcast<f32>(m.z) * r.x;
        part_sum += bitcast<f32>(m.w) * r.y;
    }
    for (var i = 0u; i < params.other_count; i++) {
        let m = loss_matches_b[i];
        let r = loss_distances_b[i];
        global_sum += bitcast<f32>(m.z) * r.x;
        part_sum += bitcast<f32>(m.w) * r.y;
    }
    loss[0] = global_sum + part_sum;
    loss[1] = global_sum;
}

// ---- backward -----------------------------------------------------------------------------

@group(0) @binding(1) var<storage, read> grad_self_points: array<f32>;      // [S, 3] f32
@group(0) @binding(2) var<storage, read> grad_other_points: array<f32>;     // [O, 3] f32
@group(0) @binding(3) var<storage, read> self_matches: array<vec4<u32>>;    // [S, 4] u32
// [S, 3, 2] and [O, 3, 2] (lo, hi) fixed point, each followed by 1 overflow flag word.
@group(0) @binding(4) var<storage, read_write> self_accumulator: array<atomic<u32>>;
@group(0) @binding(5) var<storage, read_write> other_accumulator: array<atomic<u32>>;

fn accumulate_self(slot: u32, x: f32) {
    if ((bitcast<u32>(x) & 0x7fffffffu) >= params.max_contribution_bits) {
        atomicOr(&self_accumulator[6u * params.self_count], 1u);
        return;
    }
    let v = to_fixed(x);
    let old = atomicAdd(&self_accumulator[2u * slot], v.x);
    atomicAdd(&self_accumulator[2u * slot + 1u], v.y + select(0u, 1u, old + v.x < old));
}

fn accumulate_other(slot: u32, x: f32) {
    if ((bitcast<u32>(x) & 0x7fffffffu) >= params.max_contribution_bits) {
        atomicOr(&other_accumulator[6u * params.other_count], 1u);
        return;
    }
    let v = to_fixed(x);
    let old = atomicAdd(&other_accumulator[2u * slot], v.x);
    atomicAdd(&other_accumulator[2u * slot + 1u], v.y + select(0u, 1u, old + v.x < old));
}

fn other_point(j: u32) -> vec3<f32> {
    return vec3<f32>(grad_other_points[3u * j], grad_other_points[3u * j + 1u], grad_other_points[3u * j + 2u]);
}

// For one matched pair (a, b) with weight coef: d_loss coef (a - b) / r goes to a, its
// negative to b.
fn pair(s: u32, a: vec3<f32>, j: u32, coef: f32) {
    let d = a - other_point(j);
    let g = (params.d_loss * coef / sqrt(dot(d, d) + params.eps)) * d;
    for (var c = 0u; c < 3u; c++) {
        accumulate_self(3u * s + c, g[c]);
        accumulate_other(3u * j + c, -g[c]);
    }
}

@compute @workgroup_size(64)
fn chamfer_backward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let s = linear_id(gid, nwg);
    if (s >= params.self_count) {
        return;
    }
    let a = vec3<f32>(grad_self_points[3u * s], grad_self_points[3u * s + 1u], grad_self_points[3u * s + 2u]);
    let m = self_matches[s];
    if (m.x != NONE) {
        pair(s, a, m.x, bitcast<f32>(m.z));
    }
    if (m.y != NONE) {
        pair(s, a, m.y, bitcast<f32>(m.w));
    }
}

@group(0) @binding(1) var<storage, read> fixed_gradients: array<u32>;       // [S, 3, 2] + 1
@group(0) @binding(2) var<storage, read_write> d_self: array<f32>;          // [S, 3] f32, +=

@compute @workgroup_size(64)
fn chamfer_backward_finalize(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = linear_id(gid, nwg);
    if (i >= 3u * params.self_count) {
        return;
    }
    let overflow = fixed_gradients[6u * params.self_count];
    if (overflow != 0u) {
        d_self[i] = overflow_nan(overflow);
        return;
    }
    d_self[i] += fixed_to_f32(fixed_gradients[2u * i], fixed_gradients[2u * i + 1u]);
}
