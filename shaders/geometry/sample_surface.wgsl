// Prefixed with geometry/fixed_point.wgsl (to_fixed, fixed_to_f32, overflow_nan, linear_id).
//
// Area-weighted surface point sampling: forward (sample points, then their attributes) and
// backward (gradients of the sampled points to vertex positions).
//
// Contract. For sample s in 0..S, three counter-based random numbers u_k = rand(seed, s, k)
// pick triangle t = the first index with area_cdf[t] > u_0 * total_area (so a zero-area
// triangle is never picked) and barycentrics (1 - r, r (1 - u_2), r u_2), r = sqrt(u_1), which
// are uniform over the triangle. The backward holds t and the barycentrics fixed (they are
// piecewise constant in the positions) and sends d_points[s] to the triangle's three vertices
// weighted by the barycentrics.
//
// The area CDF is an input: computed on the CPU at upload (geometry::sample::area_cdf), so the
// GPU and the CPU reference search the same f32 values and pick the same triangles bit for bit.
//
// Bind group layouts (group 0; each entry point binds exactly these, in order, because
// Gpu::dispatch binds its buffer list to bindings 0.. of the entry point's derived layout):
//
//   sample_surface_forward             0 params, 1 positions, 2 triangles, 3 area_cdf,
//                                      4 points (out), 5 triangle_ids (out), 6 barycentrics (out)
//   sample_surface_forward_attributes  0 params, 1 positions, 2 triangles, 3 normals, 4 uvs,
//                                      5 triangle_ids, 6 barycentrics,
//                                      7 sample_normals (out), 8 sample_uvs (out)
//   sample_surface_backward            0 params, 1 triangles, 2 triangle_ids, 3 barycentrics,
//                                      4 d_points, 5 gradient_accumulator (atomic, out)
//   sample_surface_backward_finalize   0 params, 1 gradient_accumulator, 2 d_positions (+=)
//
// The forward is two passes because one would bind 10 storage buffers, over WebGPU's 8 per
// stage. Vectors are packed f32 (x, y, z) without padding, so the buffers are plain [S, 3].
//
// Fixed point. WebGPU has no f32 atomics, so the backward adds each contribution
// b_k * d_points[s][c], converted exactly (integer bit manipulation, truncated toward zero) to
// a 64-bit two's-complement integer of 2^-40 units, into a (lo, hi) pair of atomic<u32> with a
// carry. Integer addition is associative, so the result is exact and independent of the order
// of the adds: two runs give identical bits and the CPU reference reproduces them. Resolution
// 2^-40 (9.1e-13); range |sum| < 2^23 (8.4e6) per vertex coordinate. A vertex coordinate gets
// at most S contributions, so requiring |contribution| < 2^23 / S (params.max_contribution_bits)
// rules out overflow; a contribution outside that (or NaN / Inf) sets the accumulator's last
// word, and the finalize pass then writes NaN to every d_positions element so the failure shows.

struct SampleParams {
    vertex_count: u32,          // input: N
    triangle_count: u32,        // input: F
    sample_count: u32,          // input: S
    seed: u32,                  // input: RNG seed
    total_area: f32,            // input: area_cdf[F - 1]
    max_contribution_bits: u32, // input: bits of the f32 2^23 / S (backward overflow guard)
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: SampleParams;

// ---- forward, pass 1: triangle ids, barycentrics, points ---------------------------------

@group(0) @binding(1) var<storage, read> positions: array<f32>;             // [N, 3] f32
@group(0) @binding(2) var<storage, read> triangles: array<u32>;             // [F, 3] u32
@group(0) @binding(3) var<storage, read> area_cdf: array<f32>;              // [F] f32, inclusive
@group(0) @binding(4) var<storage, read_write> points: array<f32>;          // [S, 3] f32
@group(0) @binding(5) var<storage, read_write> triangle_ids: array<u32>;    // [S] u32
@group(0) @binding(6) var<storage, read_write> barycentrics: array<f32>;    // [S, 3] f32

// PCG hash (Jarzynski and Olano, "Hash Functions for GPU Rendering", 2020): a counter-based
// generator, so sample s needs no state and any dispatch order gives the same numbers.
fn pcg_hash(v: u32) -> u32 {
    let state = v * 747796405u + 2891336453u;
    let word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

// Uniform in [0, 1) with 24 bits: exact in f32, so the CPU reference gets the same value.
fn rand(seed: u32, s: u32, k: u32) -> f32 {
    let h = pcg_hash(pcg_hash(pcg_hash(seed) ^ s) + k);
    return f32(h >> 8u) * (1.0 / 16777216.0);
}

// First t with area_cdf[t] > wanted, or with area_cdf[t] == total: the rounded product
// u_0 * total can equal total, and the first index reaching total has positive area, while a
// plain "last index" could be a trailing degenerate triangle.
fn pick_triangle(wanted: f32, total: f32, count: u32) -> u32 {
    var lo = 0u;
    var hi = count - 1u;
    while (lo < hi) {
        let mid = lo + (hi - lo) / 2u;
        let c = area_cdf[mid];
        if (c > wanted || c >= total) {
            hi = mid;
        } else {
            lo = mid + 1u;
        }
    }
    return lo;
}

fn position(v: u32) -> vec3<f32> {
    return vec3<f32>(positions[3u * v], positions[3u * v + 1u], positions[3u * v + 2u]);
}


@compute @workgroup_size(64)
fn sample_surface_forward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let s = linear_id(gid, nwg);
    if (s >= params.sample_count || params.triangle_count == 0u) {
        return;
    }
    let t = pick_triangle(rand(params.seed, s, 0u) * params.total_area, params.total_area, params.triangle_count);
    let r = sqrt(rand(params.seed, s, 1u));
    let u2 = rand(params.seed, s, 2u);
    let b = vec3<f32>(1.0 - r, r * (1.0 - u2), r * u2);
    let p = b.x * position(triangles[3u * t]) + b.y * position(triangles[3u * t + 1u])
        + b.z * position(triangles[3u * t + 2u]);
    triangle_ids[s] = t;
    for (var k = 0u; k < 3u; k++) {
        barycentrics[3u * s + k] = b[k];
        points[3u * s + k] = p[k];
    }
}

// ---- forward, pass 2: interpolated normals and UVs ---------------------------------------

@group(0) @binding(3) var<storage, read> vertex_normals: array<f32>;        // [N, 3] f32
@group(0) @binding(4) var<storage, read> vertex_uvs: array<f32>;            // [N, 2] f32
@group(0) @binding(5) var<storage, read> sampled_triangles: array<u32>;     // [S] u32
@group(0) @binding(6) var<storage, read> sampled_barycentrics: array<f32>;  // [S, 3] f32
@group(0) @binding(7) var<storage, read_write> sample_normals: array<f32>;  // [S, 3] f32
@group(0) @binding(8) var<storage, read_write> sample_uvs: array<f32>;      // [S, 2] f32

fn vertex_normal(v: u32) -> vec3<f32> {
    return vec3<f32>(vertex_normals[3u * v], vertex_normals[3u * v + 1u], vertex_normals[3u * v + 2u]);
}

fn vertex_uv(v: u32) -> vec2<f32> {
    return vec2<f32>(vertex_uvs[2u * v], vertex_uvs[2u * v + 1u]);
}

// Below this squared length the interpolated normal has no direction to keep (opposed vertex
// normals on a crease, or zero normals from a file): the face normal is used instead.
const DEGENERATE_NORMAL_SQ: f32 = 1e-12;

@compute @workgroup_size(64)
fn sample_surface_forward_attributes(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let s = linear_id(gid, nwg);
    if (s >= params.sample_count) {
        return;
    }
    let t = sampled_triangles[s];
    let b = vec3<f32>(
        sampled_barycentrics[3u * s],
        sampled_barycentrics[3u * s + 1u],
        sampled_barycentrics[3u * s + 2u],
    );
    let i0 = triangles[3u * t];
    let i1 = triangles[3u * t + 1u];
    let i2 = triangles[3u * t + 2u];
    var n = b.x * vertex_normal(i0) + b.y * vertex_normal(i1) + b.z * vertex_normal(i2);
    if (!(dot(n, n) > DEGENERATE_NORMAL_SQ)) {
        let p0 = position(i0);
        n = cross(position(i1) - p0, position(i2) - p0);
    }
    n = normalize(n);
    let uv = b.x * vertex_uv(i0) + b.y * vertex_uv(i1) + b.z * vertex_uv(i2);
    for (var k = 0u; k < 3u; k++) {
        sample_normals[3u * s + k] = n[k];
    }
    sample_uvs[2u * s] = uv.x;
    sample_uvs[2u * s + 1u] = uv.y;
}

// ---- backward: d_points -> d_positions -----------------------------------------------------

@group(0) @binding(1) var<storage, read> grad_triangles: array<u32>;        // [F, 3] u32
@group(0) @binding(2) var<storage, read> grad_triangle_ids: array<u32>;     // [S] u32
@group(0) @binding(3) var<storage, read> grad_barycentrics: array<f32>;     // [S, 3] f32
@group(0) @binding(4) var<storage, read> d_points: array<f32>;              // [S, 3] f32
// [N, 3, 2] (lo, hi) of 64-bit fixed point in 2^-40 units, then 1 overflow flag word.
@group(0) @binding(5) var<storage, read_write> accumulator: array<atomic<u32>>;

fn accumulate(slot: u32, x: f32) {
    let magnitude_bits = bitcast<u32>(x) & 0x7fffffffu;
    // An integer compare of the bits also catches NaN and Inf, which float compares may not.
    if (magnitude_bits >= params.max_contribution_bits) {
        atomicOr(&accumulator[6u * params.vertex_count], 1u);
        return;
    }
    let v = to_fixed(x);
    let old = atomicAdd(&accumulator[2u * slot], v.x);
    let carry = select(0u, 1u, old + v.x < old);
    atomicAdd(&accumulator[2u * slot + 1u], v.y + carry);
}

@compute @workgroup_size(64)
fn sample_surface_backward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let s = linear_id(gid, nwg);
    if (s >= params.sample_count) {
        return;
    }
    let t = grad_triangle_ids[s];
    let g = vec3<f32>(d_points[3u * s], d_points[3u * s + 1u], d_points[3u * s + 2u]);
    for (var k = 0u; k < 3u; k++) {
        let v = grad_triangles[3u * t + k];
        let b = grad_barycentrics[3u * s + k];
        for (var c = 0u; c < 3u; c++) {
            accumulate(3u * v + c, b * g[c]);
        }
    }
}

@group(0) @binding(1) var<storage, read> fixed_gradients: array<u32>;       // [N, 3, 2] + 1
@group(0) @binding(2) var<storage, read_write> d_positions: array<f32>;     // [N, 3] f32, +=


@compute @workgroup_size(64)
fn sample_surface_backward_finalize(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = linear_id(gid, nwg);
    if (i >= 3u * params.vertex_count) {
        return;
    }
    let overflow = fixed_gradients[6u * params.vertex_count];
    if (overflow != 0u) {
        d_positions[i] = overflow_nan(overflow);
        return;
    }
    d_positions[i] = d_positions[i] + fixed_to_f32(fixed_gradients[2u * i], fixed_gradients[2u * i + 1u]);
}
