// Chamfer-L1 nearest-neighbour pass, subgroup variant: the same contract, bindings and
// outputs as chamfer_forward in chamfer.wgsl (same squared-distance formula, same first-index
// tie rule, so the outputs are identical bit for bit). (Prefixed at build time by
// fixed_point.wgsl, and on wasm32 first by enable_subgroups.wgsl: see CHAMFER_SUBGROUP_KERNEL
// in geometry/chamfer.rs for why.)
//
// Why a variant: on lavapipe every storage or workgroup-memory load is a per-lane loop
// costing about as much as 90 FMAs (shared/LAVAPIPE.md), while subgroupBroadcast with a
// constant lane is nearly free. So each lane loads one of 8 consecutive other points and the
// subgroup shares them by broadcast, and each invocation holds R self points (below). Needs
// subgroups of at least 8 lanes (wider subgroups repeat the 8 points; the Rust side picks the
// portable kernel below 8, e.g. SwiftShader's 4).
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   chamfer_subgroup_forward  0 params, 1 self_points, 2 self_labels, 3 other_points,
//                             4 other_labels, 5 matches (out), 6 distances (out)

struct ChamferParams {
    self_count: u32,
    other_count: u32,
    part_count: u32,
    self_side: u32,
    eps: f32,
    d_loss: f32,
    max_contribution_bits: u32,
    _pad1: u32,
}

const NONE: u32 = 0xffffffffu;
const CHUNK: u32 = 8u;

@group(0) @binding(0) var<uniform> params: ChamferParams;
@group(0) @binding(1) var<storage, read> self_points: array<f32>;           // [S, 3] f32
@group(0) @binding(2) var<storage, read> self_labels: array<u32>;           // [S] u32
@group(0) @binding(3) var<storage, read> other_points: array<f32>;          // [O, 3] f32
@group(0) @binding(4) var<storage, read> other_labels: array<u32>;          // [O] u32
@group(0) @binding(5) var<storage, read_write> matches: array<vec4<u32>>;   // [S, 4] u32
@group(0) @binding(6) var<storage, read_write> distances: array<vec2<f32>>; // [S, 2] f32

// Self points per invocation: each broadcast point is compared with R points held in
// registers, so the broadcasts and the one load per 8 pairs are shared R ways. Measured on
// lavapipe (2 cores), D_part forward of 2,048 / 8,192 points a side: R = 1 no faster than the
// tiled pass; R = 4: 18 / 294 ms; R = 8: 11 / 199; R = 16: 7.5 / 105; R = 32: 31 / 121 (2,048
// points then fill one workgroup, so one core). Tiled: 46-67 / 760-1075 ms.
const R: u32 = 16u;

struct Best {
    g: f32,
    p: f32,
    nearest_g: u32,
    nearest_p: u32,
}

@compute @workgroup_size(64)
fn chamfer_subgroup_forward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(subgroup_invocation_id) lane: u32,
) {
    let first = R * linear_id(gid, nwg);
    // Out-of-range invocations keep loading and broadcasting: every lane must take part.
    var a: array<vec3<f32>, R>;
    var label: array<u32, R>;
    var use_labels: array<bool, R>;
    var best: array<Best, R>;
    for (var r = 0u; r < R; r++) {
        let s = first + r;
        a[r] = vec3<f32>(0.0);
        label[r] = NONE;
        if (s < params.self_count) {
            a[r] = vec3<f32>(self_points[3u * s], self_points[3u * s + 1u], self_points[3u * s + 2u]);
            label[r] = self_labels[s];
        }
        use_labels[r] = params.part_count > 0u && label[r] < params.part_count;
        best[r] = Best(3.0e38, 3.0e38, NONE, NONE);
    }
    let lane8 = lane % CHUNK;
    let labelled = params.part_count > 0u;
    for (var start = 0u; start < params.other_count; start += CHUNK) {
        let mine_j = min(start + lane8, params.other_count - 1u);
        let mine = vec3<f32>(other_points[3u * mine_j], other_points[3u * mine_j + 1u], other_points[3u * mine_j + 2u]);
        var mine_label = NONE;
        if (labelled) {
            mine_label = other_labels[mine_j];
        }
        // The constant lane indices subgroupBroadcast needs: one step per lane, unrolled by hand.
        for (var t = 0u; t < CHUNK; t++) {
            var b: vec3<f32>;
            var b_label: u32;
            switch t {
                case 0u: { b = subgroupBroadcast(mine, 0u); b_label = subgroupBroadcast(mine_label, 0u); }
                case 1u: { b = subgroupBroadcast(mine, 1u); b_label = subgroupBroadcast(mine_label, 1u); }
                case 2u: { b = subgroupBroadcast(mine, 2u); b_label = subgroupBroadcast(mine_label, 2u); }
                case 3u: { b = subgroupBroadcast(mine, 3u); b_label = subgroupBroadcast(mine_label, 3u); }
                case 4u: { b = subgroupBroadcast(mine, 4u); b_label = subgroupBroadcast(mine_label, 4u); }
                case 5u: { b = subgroupBroadcast(mine, 5u); b_label = subgroupBroadcast(mine_label, 5u); }
                case 6u: { b = subgroupBroadcast(mine, 6u); b_label = subgroupBroadcast(mine_label, 6u); }
                default: { b = subgroupBroadcast(mine, 7u); b_label = subgroupBroadcast(mine_label, 7u); }
            }
            let j = start + t;
            if (j < params.other_count) {
                for (var r = 0u; r < R; r++) {
                    let d = b - a[r];
                    let d2 = dot(d, d);
                    if (d2 < best[r].g) {
                        best[r].g = d2;
                        best[r].nearest_g = j;
                    }
                    if (use_labels[r] && b_label == label[r] && d2 < best[r].p) {
                        best[r].p = d2;
                        best[r].nearest_p = j;
                    }
                }
            }
        }
    }
    for (var r = 0u; r < R; r++) {
        let s = first + r;
        if (s < params.self_count) {
            matches[s] = vec4<u32>(best[r].nearest_g, best[r].nearest_p, 0u, 0u);
            var d = vec2<f32>(0.0);
            if (best[r].nearest_g != NONE) {
                d.x = sqrt(best[r].g + params.eps);
            }
            if (best[r].nearest_p != NONE) {
                d.y = sqrt(best[r].p + params.eps);
            }
            distances[s] = d;
        }
    }
}
