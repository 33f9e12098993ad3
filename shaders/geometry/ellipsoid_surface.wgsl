// Ellipsoid surface samples xi(P): M fixed unit-sphere points mapped onto each of K part
// ellipsoids, forward and backward. (Prefixed at build time by fixed_point.wgsl and
// ellipsoid.wgsl.)
//
// Contract. Sample j = k M + m is x_j = T_k + R_k diag(exp(s_k)) u_m, with label k.
// Backward, per part (one invocation each, a gather over its own M samples in index order,
// so no atomics and the sum order is fixed): dT = sum g, dR_ia = sum g_i e^s_a u_a,
// ds_a = sum e^s_a u_a (R^T g)_a, then dR to the quaternion; added to d_ellipsoids.
//
// Bind group layouts (group 0, bound in order by Gpu::dispatch):
//   ellipsoid_surface_forward   0 params, 1 ellipsoids, 2 sphere, 3 points (out), 4 labels (out)
//   ellipsoid_surface_backward  0 params, 1 ellipsoids, 2 sphere, 3 d_points,
//                               4 d_ellipsoids (+=)

struct EllipsoidSurfaceParams {
    part_count: u32,       // input: K
    samples_per_part: u32, // input: M
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: EllipsoidSurfaceParams;
@group(0) @binding(1) var<storage, read> ellipsoids: array<f32>;        // [K, 10] f32
@group(0) @binding(2) var<storage, read> sphere: array<f32>;            // [M, 3] f32, unit
@group(0) @binding(3) var<storage, read_write> points: array<f32>;      // [K M, 3] f32
@group(0) @binding(4) var<storage, read_write> labels: array<u32>;      // [K M] u32

fn quaternion(k: u32) -> vec4<f32> {
    let b = ELLIPSOID_STRIDE * k;
    return vec4<f32>(ellipsoids[b + 3u], ellipsoids[b + 4u], ellipsoids[b + 5u], ellipsoids[b + 6u]);
}

fn centre(k: u32) -> vec3<f32> {
    let b = ELLIPSOID_STRIDE * k;
    return vec3<f32>(ellipsoids[b], ellipsoids[b + 1u], ellipsoids[b + 2u]);
}

fn scale(k: u32) -> vec3<f32> {
    let b = ELLIPSOID_STRIDE * k;
    return exp(vec3<f32>(ellipsoids[b + 7u], ellipsoids[b + 8u], ellipsoids[b + 9u]));
}

fn sphere_point(m: u32) -> vec3<f32> {
    return vec3<f32>(sphere[3u * m], sphere[3u * m + 1u], sphere[3u * m + 2u]);
}

@compute @workgroup_size(64)
fn ellipsoid_surface_forward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let j = linear_id(gid, nwg);
    if (j >= params.part_count * params.samples_per_part) {
        return;
    }
    let k = j / params.samples_per_part;
    let m = j % params.samples_per_part;
    let x = centre(k) + quat_rotation(quaternion(k)) * (scale(k) * sphere_point(m));
    for (var c = 0u; c < 3u; c++) {
        points[3u * j + c] = x[c];
    }
    labels[j] = k;
}

@group(0) @binding(3) var<storage, read> d_points: array<f32>;          // [K M, 3] f32
@group(0) @binding(4) var<storage, read_write> d_ellipsoids: array<f32>; // [K, 10] f32, +=

@compute @workgroup_size(64)
fn ellipsoid_surface_backward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let k = linear_id(gid, nwg);
    if (k >= params.part_count) {
        return;
    }
    let q = quaternion(k);
    let r = quat_rotation(q);
    let s = scale(k);
    var d_centre = vec3<f32>(0.0);
    var d_rotation = mat3x3<f32>(vec3<f32>(0.0), vec3<f32>(0.0), vec3<f32>(0.0));
    var d_log_scale = vec3<f32>(0.0);
    for (var m = 0u; m < params.samples_per_part; m++) {
        let j = k * params.samples_per_part + m;
        let g = vec3<f32>(d_points[3u * j], d_points[3u * j + 1u], d_points[3u * j + 2u]);
        let v = s * sphere_point(m);
        d_centre += g;
        for (var a = 0u; a < 3u; a++) {
            d_rotation[a] += v[a] * g;
        }
        d_log_scale += v * (transpose(r) * g);
    }
    let dq = quat_rotation_backward(q, d_rotation);
    let b = ELLIPSOID_STRIDE * k;
    for (var c = 0u; c < 3u; c++) {
        d_ellipsoids[b + c] += d_centre[c];
        d_ellipsoids[b + 7u + c] += d_log_scale[c];
    }
    for (var c = 0u; c < 4u; c++) {
        d_ellipsoids[b + 3u + c] += dq[c];
    }
}
