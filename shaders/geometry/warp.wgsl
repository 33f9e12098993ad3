// Affine-field warp (linear blend skinning) of P points by K affine transforms, with normals:
// forward and backward. (Prefixed at build time by fixed_point.wgsl.)
//
// Contract. A_k is 3x4 row-major [L_k | t_k] ([K, 12] f32; identity = [1 0 0 0, 0 1 0 0,
// 0 0 1 0]). phi(p) = sum_k w_k(p) A_k [p; 1]. The normal goes by the inverse transpose of
// the blended linear part L = sum_k w_k L_k: n' = normalize(sign(det L) cof(L) n), cof the
// cofactor matrix (det L L^-T), so a singular L still gives a direction; a zero result is
// written as zero. Normals have no backward (the losses use positions only).
//
// Backward: given d_warped [P, 3], dA_k[r][c] += w_k dphi_r [p; 1]_c, summed over points in
// 64-bit fixed point (exact, order-independent), and d_weights[p, k] += dphi . A_k [p; 1]
// (per point, no reduction).
//
// Bind group layouts (group 0, bound in order by Gpu::dispatch):
//   warp_forward            0 params, 1 points, 2 normals, 3 weights, 4 affines,
//                           5 warped (out), 6 warped_normals (out)
//   warp_backward           0 params, 1 points, 2 weights, 3 affines, 4 d_warped,
//                           5 accumulator (atomic), 6 d_weights (+=)
//   warp_backward_finalize  0 params, 1 accumulator, 2 d_affines (+=)

struct WarpParams {
    point_count: u32,           // input: P
    part_count: u32,            // input: K
    max_contribution_bits: u32, // input: bits of the f32 2^23 / P (fixed-point overflow guard)
    _pad0: u32,
}

const AFFINE_STRIDE: u32 = 12u;

@group(0) @binding(0) var<uniform> params: WarpParams;

@group(0) @binding(1) var<storage, read> points: array<f32>;              // [P, 3] f32
@group(0) @binding(2) var<storage, read> normals: array<f32>;             // [P, 3] f32
@group(0) @binding(3) var<storage, read> weights: array<f32>;             // [P, K] f32
@group(0) @binding(4) var<storage, read> affines: array<f32>;             // [K, 12] f32
@group(0) @binding(5) var<storage, read_write> warped: array<f32>;        // [P, 3] f32
@group(0) @binding(6) var<storage, read_write> warped_normals: array<f32>; // [P, 3] f32

fn load3(p: u32) -> vec3<f32> {
    return vec3<f32>(points[3u * p], points[3u * p + 1u], points[3u * p + 2u]);
}

// Row r of A_k as a vec4 (L_r0, L_r1, L_r2, t_r).
fn affine_row(k: u32, r: u32) -> vec4<f32> {
    let b = AFFINE_STRIDE * k + 4u * r;
    return vec4<f32>(affines[b], affines[b + 1u], affines[b + 2u], affines[b + 3u]);
}

@compute @workgroup_size(64)
fn warp_forward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let p = linear_id(gid, nwg);
    if (p >= params.point_count) {
        return;
    }
    let h = vec4<f32>(load3(p), 1.0);
    var rows = array<vec4<f32>, 3>(vec4<f32>(0.0), vec4<f32>(0.0), vec4<f32>(0.0));
    for (var k = 0u; k < params.part_count; k++) {
        let w = weights[params.part_count * p + k];
        for (var r = 0u; r < 3u; r++) {
            rows[r] += w * affine_row(k, r);
        }
    }
    let n = vec3<f32>(normals[3u * p], normals[3u * p + 1u], normals[3u * p + 2u]);
    // Rows of L as vectors: cof(L) rows are the cross products of the other two rows.
    let l0 = rows[0].xyz;
    let l1 = rows[1].xyz;
    let l2 = rows[2].xyz;
    let c0 = cross(l1, l2);
    let c1 = cross(l2, l0);
    let c2 = cross(l0, l1);
    let det = dot(l0, c0);
    // cof(L) n = sum_r n_r * (row r of cof(L)); cof's rows are c0, c1, c2.
    var m = n.x * c0 + n.y * c1 + n.z * c2;
    if (det < 0.0) {
        m = -m;
    }
    let len2 = dot(m, m);
    var out_n = vec3<f32>(0.0);
    if (len2 > 0.0) {
        out_n = m * inverseSqrt(len2);
    }
    for (var r = 0u; r < 3u; r++) {
        warped[3u * p + r] = dot(rows[r], h);
        warped_normals[3u * p + r] = out_n[r];
    }
}

// ---- backward -----------------------------------------------------------------------------

@group(0) @binding(2) var<storage, read> saved_weights: array<f32>;       // [P, K] f32
@group(0) @binding(3) var<storage, read> saved_affines: array<f32>;       // [K, 12] f32
@group(0) @binding(4) var<storage, read> d_warped: array<f32>;            // [P, 3] f32
// [K, 12, 2] (lo, hi) fixed point, then 1 overflow flag word.
@group(0) @binding(5) var<storage, read_write> accumulator: array<atomic<u32>>;
@group(0) @binding(6) var<storage, read_write> d_weights: array<f32>;     // [P, K] f32, +=

fn accumulate(slot: u32, x: f32) {
    if ((bitcast<u32>(x) & 0x7fffffffu) >= params.max_contribution_bits) {
        atomicOr(&accumulator[2u * AFFINE_STRIDE * params.part_count], 1u);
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
fn warp_backward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let p = linear_id(gid, nwg);
    if (p >= params.point_count) {
        return;
    }
    let h = vec4<f32>(load3(p), 1.0);
    let g = vec3<f32>(d_warped[3u * p], d_warped[3u * p + 1u], d_warped[3u * p + 2u]);
    for (var k = 0u; k < params.part_count; k++) {
        let b = AFFINE_STRIDE * k;
        var moved = vec3<f32>(0.0);
        for (var r = 0u; r < 3u; r++) {
            let row = vec4<f32>(saved_affines[b + 4u * r], saved_affines[b + 4u * r + 1u], saved_affines[b + 4u * r + 2u], saved_affines[b + 4u * r + 3u]);
            moved[r] = dot(row, h);
        }
        d_weights[params.part_count * p + k] += dot(g, moved);
        let w = saved_weights[params.part_count * p + k];
        if (w == 0.0) {
            continue;
        }
        for (var r = 0u; r < 3u; r++) {
            for (var c = 0u; c < 4u; c++) {
                accumulate(b + 4u * r + c, w * g[r] * h[c]);
            }
        }
    }
}

@group(0) @binding(1) var<storage, read> fixed_gradients: array<u32>;     // [K, 12, 2] + 1
@group(0) @binding(2) var<storage, read_write> d_affines: array<f32>;     // [K, 12] f32, +=

@compute @workgroup_size(64)
fn warp_backward_finalize(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = linear_id(gid, nwg);
    if (i >= AFFINE_STRIDE * params.part_count) {
        return;
    }
    let overflow = fixed_gradients[2u * AFFINE_STRIDE * params.part_count];
    if (overflow != 0u) {
        d_affines[i] = overflow_nan(overflow);
        return;
    }
    d_affines[i] += fixed_to_f32(fixed_gradients[2u * i], fixed_gradients[2u * i + 1u]);
}
