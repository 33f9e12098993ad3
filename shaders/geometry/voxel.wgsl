// Voxelization and trilinear devoxelization of per-point features (PVCNN's voxel branch):
// both directions of both ops are one sparse gather. CPU reference: src/reference/voxel.rs;
// the sparse matrices (`crate::geometry::voxel::VoxelIndex`) are built on the CPU.
//
// Contract. A sparse matrix A in compressed rows (offsets [R + 1] u32; per entry e a column
// cols[e] u32 and a weight w[e] f32, entries of a row in increasing column order), X [*, F] f32,
// F a multiple of 4:
//   voxel_gather:  Y[r, f] += sum_{e = offsets[r]}^{offsets[r + 1] - 1} w[e] X[cols[e], f],
//                  summed in entry order by one invocation per (r, 4 features): deterministic,
//                  no atomics.
// With A = the voxel-averaging matrix this is voxelize_forward; with its transpose,
// voxelize_backward; with the trilinear matrix, devoxelize_forward; with its transpose,
// devoxelize_backward (src/geometry/voxel.rs).
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   voxel_gather  0 params, 1 offsets, 2 cols, 3 weights, 4 x, 5 y (+=)

struct GatherParams {
    rows: u32,      // input: R
    features4: u32, // input: F / 4
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: GatherParams;
@group(0) @binding(1) var<storage, read> offsets: array<u32>;          // [R + 1]
@group(0) @binding(2) var<storage, read> cols: array<u32>;             // [entries]
@group(0) @binding(3) var<storage, read> weights: array<f32>;          // [entries]
@group(0) @binding(4) var<storage, read> x: array<vec4<f32>>;          // [*, F / 4]
@group(0) @binding(5) var<storage, read_write> y: array<vec4<f32>>;    // [R, F / 4] (+=)

@compute @workgroup_size(64)
fn voxel_gather(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let id = gid.x + gid.y * nwg.x * 64u;
    if (id >= params.rows * params.features4) {
        return;
    }
    let r = id / params.features4;
    let f = id % params.features4;
    var acc = vec4<f32>(0.0);
    let end = offsets[r + 1u];
    for (var e = offsets[r]; e < end; e++) {
        acc += weights[e] * x[cols[e] * params.features4 + f];
    }
    y[id] += acc;
}
