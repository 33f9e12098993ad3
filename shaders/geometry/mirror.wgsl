// Reflection of a point cloud over a plane (for the symmetry term D_sym), forward and
// backward. (Prefixed at build time by fixed_point.wgsl, for linear_id only.)
//
// Contract. Plane {x : n . x = offset}, n unit: x' = x - 2 (n . x - offset) n. The map is
// its own Jacobian's transpose (H = I - 2 n n^T is symmetric), so d_points += H d_mirrored.
//
// Bind group layouts (group 0, bound in order by Gpu::dispatch):
//   mirror_forward   0 params, 1 points, 2 mirrored (out)
//   mirror_backward  0 params, 1 d_mirrored, 2 d_points (+=)

struct MirrorParams {
    normal: vec3<f32>, // input: unit plane normal
    offset: f32,       // input: n . x on the plane
    point_count: u32,  // input: N
    _pad0: u32,
    _pad1: u32,
    _pad2: u32,
}

@group(0) @binding(0) var<uniform> params: MirrorParams;
@group(0) @binding(1) var<storage, read> points: array<f32>;             // [N, 3] f32
@group(0) @binding(2) var<storage, read_write> mirrored: array<f32>;     // [N, 3] f32

@compute @workgroup_size(64)
fn mirror_forward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = linear_id(gid, nwg);
    if (i >= params.point_count) {
        return;
    }
    let x = vec3<f32>(points[3u * i], points[3u * i + 1u], points[3u * i + 2u]);
    let y = x - 2.0 * (dot(params.normal, x) - params.offset) * params.normal;
    for (var c = 0u; c < 3u; c++) {
        mirrored[3u * i + c] = y[c];
    }
}

@group(0) @binding(1) var<storage, read> d_mirrored: array<f32>;         // [N, 3] f32
@group(0) @binding(2) var<storage, read_write> d_points: array<f32>;     // [N, 3] f32, +=

@compute @workgroup_size(64)
fn mirror_backward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let i = linear_id(gid, nwg);
    if (i >= params.point_count) {
        return;
    }
    let g = vec3<f32>(d_mirrored[3u * i], d_mirrored[3u * i + 1u], d_mirrored[3u * i + 2u]);
    let h = g - 2.0 * dot(params.normal, g) * params.normal;
    for (var c = 0u; c < 3u; c++) {
        d_points[3u * i + c] += h[c];
    }
}
