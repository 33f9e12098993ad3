// Chamfer-L1 nearest-neighbour pass, subgroup variant: the same contract, bindings and
// outputs as chamfer_forward in chamfer.wgsl (same squared-distance formula, same first-index
// tie rule, so the outputs are identical bit for bit). (Prefixed at build time by
// fixed_point.wgsl, and on wasm32 first by enable_subgroups.wgsl: see CHAMFER_SUBGROUP_KERNEL
// in geometry/chamfer.rs for why.)
//
// Why a variant: on lavapipe every storage or workgroup-memory load is a per-lane loop
// costing about as much as 90 FMAs (shared/LAVAPIPE.md), while subgroupBroadcast with a
// constant lane is nearly free. So each lane loads one of 8 consecutive other points and the
// subgroup shares them by broadcast: 1 load per 8 pairs per lane instead of 1 per pair. Needs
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

struct Best {
    g: f32,
    p: f32,
    nearest_g: u32,
    nearest_p: u32,
}

fn consider(best: ptr<function, Best>, a: vec3<f32>, label: u32, use_labels: bool, b: vec3<f32>, b_label: u32, j: u32) {
    let d = b - a;
    let d2 = dot(d, d);
    if (j < params.other_count) {
        if (d2 < (*best).g) {
            (*best).g = d2;
            (*best).nearest_g = j;
        }
        if (use_labels && b_label == label && d2 < (*best).p) {
            (*best).p = d2;
            (*best).nearest_p = j;
        }
    }
}

@compute @workgroup_size(64)
fn chamfer_subgroup_forward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(subgroup_invocation_id) lane: u32,
) {
    let s = linear_id(gid, nwg);
    // Out-of-range invocations keep loading and broadcasting: every lane must take part.
    let in_range = s < params.self_count;
    var a = vec3<f32>(0.0);
    var label = NONE;
    if (in_range) {
        a = vec3<f32>(self_points[3u * s], self_points[3u * s + 1u], self_points[3u * s + 2u]);
        label = self_labels[s];
    }
    let use_labels = params.part_count > 0u && label < params.part_count;
    var best = Best(3.0e38, 3.0e38, NONE, NONE);
    let lane8 = lane % CHUNK;
    for (var start = 0u; start < params.other_count; start += CHUNK) {
        let j = min(start + lane8, params.other_count - 1u);
        let mine = vec3<f32>(other_points[3u * j], other_points[3u * j + 1u], other_points[3u * j + 2u]);
        var mine_label = NONE;
        if (params.part_count > 0u) {
            mine_label = other_labels[j];
        }
        consider(&best, a, label, use_labels, subgroupBroadcast(mine, 0u), subgroupBroadcast(mine_label, 0u), start);
        consider(&best, a, label, use_labels, subgroupBroadcast(mine, 1u), subgroupBroadcast(mine_label, 1u), start + 1u);
        consider(&best, a, label, use_labels, subgroupBroadcast(mine, 2u), subgroupBroadcast(mine_label, 2u), start + 2u);
        consider(&best, a, label, use_labels, subgroupBroadcast(mine, 3u), subgroupBroadcast(mine_label, 3u), start + 3u);
        consider(&best, a, label, use_labels, subgroupBroadcast(mine, 4u), subgroupBroadcast(mine_label, 4u), start + 4u);
        consider(&best, a, label, use_labels, subgroupBroadcast(mine, 5u), subgroupBroadcast(mine_label, 5u), start + 5u);
        consider(&best, a, label, use_labels, subgroupBroadcast(mine, 6u), subgroupBroadcast(mine_label, 6u), start + 6u);
        consider(&best, a, label, use_labels, subgroupBroadcast(mine, 7u), subgroupBroadcast(mine_label, 7u), start + 7u);
    }
    if (in_range) {
        matches[s] = vec4<u32>(best.nearest_g, best.nearest_p, 0u, 0u);
        var r = vec2<f32>(0.0);
        if (best.nearest_g != NONE) {
            r.x = sqrt(best.g + params.eps);
        }
        if (best.nearest_p != NONE) {
            r.y = sqrt(best.p + params.eps);
        }
        distances[s] = r;
    }
}
