// Dense conv, "co-lanes" variant for CPU rasterizers (shared/LAVAPIPE.md): a workgroup is 8
// lanes of one subgroup; lane i computes output channel 8 * block + i for a tile of TH x TW
// output pixels held in registers. For each block of 8 input channels, lane i loads input
// channel i of one padded input row, and the 8 lanes share the row by subgroupBroadcast,
// which lavapipe turns into nearly free register shuffles, while every storage load is a
// per-lane loop costing about 90 FMAs. One row serves all k taps along x (and TW pixels), so a
// 3x3 conv does 24 FMAs per load. Needs subgroups of at least 8 lanes (the Rust side picks
// the tiled variant otherwise). Prefixed by conv_common.wgsl and one of
// conv2d_colanes_uniform.wgsl / conv2d_colanes_storage.wgsl (the weights binding).
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   conv2d_colanes_forward  0 params, 1 x, 2 weights, 3 bias, 4 y (out)
// weights [blocks, k*k, ceil(Cin / 8), 8 lanes (output channel), 8 input channels] as vec4s,
// zero-padded, so each lane reads its 8 weights of one tap and input block as two vec4s.

@group(0) @binding(0) var<uniform> params: ConvParams;
@group(0) @binding(1) var<storage, read> x: array<f32>;        // [H, W, Cin]
@group(0) @binding(3) var<storage, read> bias: array<f32>;     // [Cout]
@group(0) @binding(4) var<storage, read_write> y: array<f32>;  // [OH, OW, Cout]

// Register tile: 128 accumulators per lane. The probe found large tiles pay up to about 200
// accumulators, and 8 x 16 measured best there.
const TH: u32 = 8u;
const TW: u32 = 16u;
// Longest padded input row one tile reads: stride 2 * (TW - 1) + k, k <= 9.
const ROW: u32 = 40u;

@compute @workgroup_size(8)
fn conv2d_colanes_forward(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(subgroup_invocation_id) lane: u32,
) {
    let group = wid.x + wid.y * nwg.x;
    let tiles_y = (params.out_height + TH - 1u) / TH;
    if (group >= params.tiles_x * tiles_y * params.co_blocks) {
        return;
    }
    // Output-channel blocks vary fastest: neighbouring workgroups read the same input rows.
    let block = group % params.co_blocks;
    let tile = group / params.co_blocks;
    let oy0 = (tile / params.tiles_x) * TH;
    let ox0 = (tile % params.tiles_x) * TW;
    let rows = min(TH, params.out_height - oy0);
    let cols_n = min(TW, params.out_width - ox0);
    let s = params.stride;
    let k = params.kernel;
    let cin = params.in_channels;
    let hl = logical_height();
    let wl = logical_width();
    // Physical column of each padded input column of the tile (same for every row).
    let row_len = s * (cols_n - 1u) + k;
    var cols: array<i32, ROW>;
    for (var l = 0u; l < row_len; l++) {
        cols[l] = source_index(i32(ox0 * s + l) - i32(params.pad_left), wl);
    }
    var acc: array<f32, 128>; // [TH, TW]
    var row: array<f32, ROW>;
    let chunks = (cin + 7u) / 8u;
    for (var chunk = 0u; chunk < chunks; chunk++) {
        let ci = chunk * 8u + lane;
        let ci_ok = ci < cin;
        for (var ky = 0u; ky < k; ky++) {
            for (var r = 0u; r < rows; r++) {
                let iy = source_index(i32((oy0 + r) * s + ky) - i32(params.pad_top), hl);
                let row_base = iy * i32(params.in_width);
                for (var l = 0u; l < row_len; l++) {
                    let ix = cols[l];
                    let ok = ci_ok && iy >= 0 && ix >= 0;
                    // Index 0 when out of range: a select, not a branch, and always in bounds.
                    let at = select(0u, u32(row_base + ix) * cin + ci, ok);
                    row[l] = select(0.0, x[at], ok);
                }
                for (var kx = 0u; kx < k; kx++) {
                    let wi = ((((block * k + ky) * k + kx) * chunks + chunk) * 8u + lane) * 2u;
                    let wa = weights[wi];
                    let wb = weights[wi + 1u];
                    for (var c = 0u; c < cols_n; c++) {
                        let v = row[c * s + kx];
                        var a = acc[r * TW + c];
                        a = fma(subgroupBroadcast(v, 0u), wa.x, a);
                        a = fma(subgroupBroadcast(v, 1u), wa.y, a);
                        a = fma(subgroupBroadcast(v, 2u), wa.z, a);
                        a = fma(subgroupBroadcast(v, 3u), wa.w, a);
                        a = fma(subgroupBroadcast(v, 4u), wb.x, a);
                        a = fma(subgroupBroadcast(v, 5u), wb.y, a);
                        a = fma(subgroupBroadcast(v, 6u), wb.z, a);
                        a = fma(subgroupBroadcast(v, 7u), wb.w, a);
                        acc[r * TW + c] = a;
                    }
                }
            }
        }
    }
    let co = block * 8u + lane;
    if (co < params.out_channels) {
        let b = bias[co];
        for (var r = 0u; r < rows; r++) {
            for (var c = 0u; c < cols_n; c++) {
                let p = (oy0 + r) * params.out_width + ox0 + c;
                y[p * params.out_channels + co] = activate(acc[r * TW + c] + b, params.activation);
            }
        }
    }
}
