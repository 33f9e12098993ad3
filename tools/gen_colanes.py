#!/usr/bin/env python3
"""Writes shaders/texture/conv2d_colanes_unrolled.wgsl: the co-lanes conv (conv2d_colanes.wgsl)
specialized per kernel size and stride, with every loop inside one (chunk, ky) step unrolled.

Why generated: on lavapipe a private array indexed by a loop variable compiles to per-lane
gathers and scatters, and the generic kernel's accumulator tile `acc[r * TW + c]` and row
buffer `row[c * s + kx]` are indexed that way. With k and s known, the rows, taps along x and
pixels of the tile are constants, every index is a literal, and the tile lives in registers
(2.3-2.6x faster on the transformer's 3x3 layers, measured interleaved in one process). WGSL
has no macros or const generics, hence this script. Run it after editing it:

  python3 tools/gen_colanes.py          (writes the file)
  python3 tools/gen_colanes.py --check  (exit 1 when the committed file is not current)

The entries are forced against the CPU reference through ConvVariant::CoLanesUnrolled in
tests/style_kernels.rs; texture::conv2d::colanes_unrolled_entry maps layer shapes to them.
"""
import os
import re
import sys

# (k, stride, TH rows, lanes used): the shapes the style networks run. `lanes used` < 8 is for
# inputs of fewer than 8 channels (RGB): lanes past it hold zeros, so their FMAs are skipped.
SHAPES = [
    (1, 1, 8, 8),
    (3, 1, 4, 8),
    (3, 2, 4, 8),
    (3, 2, 4, 3),
    (9, 1, 2, 8),
    (9, 1, 2, 3),
]
# Layers of at most 4 output channels (the transformer's last, 8 -> 3): lanes 0-3 and 4-7 take
# output channels 0-3 of two halves of a 32-column tile, so 6 of 8 lanes work instead of 3.
SPLIT = [(9, 1, 2, 8)]
# Entries reading the input as vec4s, for inputs of a multiple of 4 channels.
V4 = [(1, 1, 8, 8), (3, 1, 4, 8), (3, 2, 4, 8), (9, 1, 2, 8)]
# (k, stride) -> tile rows of the v4 entries that load each input row once (entry_rows).
ROWS = {(3, 1): 8, (3, 2): 4}
# Tile rows of the lanes-are-input-channels entry (entry_cilanes; CILANES_ROWS in conv2d.rs).
# expand3 (384^2, 8 -> 3, v4 loads): 8 rows 15.5 ms, 12 14.5, 16 14.0, 24 14.0; each step of
# 4-8 rows adds about 1 s of compile. Its scalar loads are a third of its time.
CILANES_TH = 16
# Tile rows of the 9x9 RGB-input entry whose input rows slide (entry_slide_c3).
SLIDE_TH = 4
# Tile rows of the 3x3 stride-2 entry computing two 8-channel blocks per lane. 8 rows: contract2
# 4.6 -> 4.4 ms, contract3 3.4 -> 3.2 ms, but 1.3 s more compile; not kept.
PAIR_TH = 4
# Physical input rows of the nearest x2 + 3x3 entry's tile (2 x as many output rows).
UP_TH = 4
# Bands of 2 output rows per tile of the Winograd-along-y 3x3 stride-1 pair entry (entry_wy;
# 6 rows in conv2d.rs). Residual conv 96^2 32 -> 32: 1 band 4.1 ms, 2 3.45, 3 3.3, 4 3.23, the
# direct 4-row pair 4.1; 4 bands cost 1.3 s more compile than 2, 3 bands 0.5 s.
WY_BANDS = 3
# Output tile of the depthwise entries (entry_dw; DW_TILE in conv2d.rs).
DW_TH = 4
DW_TW = 8
# Pixels per tile of the flat 1x1 entries (entry_flat1; FLAT_PIXELS in conv2d.rs).
FLAT_PX = 32
TW = 16  # output columns per tile, as the generic kernel


def prologue(w, name, th, height="params.out_height", blocks=True, block="group % params.co_blocks"):
    """An entry's signature and the tile its 8-lane workgroup takes: `group`, returning past
    the last tile of `th` rows over `height` (the output's, or the input's for x2 + 3x3); with
    `blocks`, also `block` (the output-channel block, as the `block` expression) and `tile`."""
    w("@compute @workgroup_size(8)")
    w(f"fn {name}(")
    w("    @builtin(workgroup_id) wid: vec3<u32>,")
    w("    @builtin(num_workgroups) nwg: vec3<u32>,")
    w("    @builtin(subgroup_invocation_id) lane: u32,")
    w(") {")
    w("    let group = wid.x + wid.y * nwg.x;")
    w(f"    let tiles_y = ({height} + {th - 1}u) / {th}u;")
    if not blocks:
        w("    if (group >= params.tiles_x * tiles_y) {")
        w("        return;")
        w("    }")
        return
    w("    if (group >= params.tiles_x * tiles_y * params.co_blocks) {")
    w("        return;")
    w("    }")
    w(f"    let block = {block};")
    w("    let tile = group / params.co_blocks;")


def entry(k, s, th, lanes, split=False, v4=False):
    name = (
        f"conv2d_colanes_k{k}s{s}"
        + ("" if lanes == 8 else f"c{lanes}")
        + ("o4" if split else "")
        + ("v4" if v4 else "")
        + "_forward"
    )
    row = s * (TW - 1) + k
    # Columns loaded per row: a split tile is two 16-column halves side by side.
    loaded = row + (s * TW if split else 0)
    tw = 2 * TW if split else TW
    wlane = "(lane & 3u)" if split else "lane"
    o = []
    w = o.append

    # Inputs of <= 3 channels load the row flat: element e = 3 l + c (padded column l,
    # channel c) on lane e % 8 of f{e // 8}, a third of the loads of one column per load.
    flat = lanes == 3
    flats = (loaded * 3 + 7) // 8

    def bcast(l, i):
        """Padded column l of the row, input channel i of the chunk, on every lane."""
        if flat:
            return f"subgroupBroadcast(f{(3 * l + i) // 8}, {(3 * l + i) % 8}u)"
        if v4:
            # Lane 2p + h holds channels 4h..4h+3 of column 4m + p in q{m}.
            return f"subgroupBroadcast(q{l // 4}.{'xyzw'[i % 4]}, {(l % 4) * 2 + i // 4}u)"
        return f"subgroupBroadcast(v{l}, {i}u)"

    w(f"// k {k}, stride {s}, {th} x {TW} output tile, input channels {'< ' + str(lanes + 1) if lanes < 8 else 'any'}.")
    prologue(w, name, th)
    w(f"    let oy0 = (tile / params.tiles_x) * {th}u;")
    w(f"    let ox0 = (tile % params.tiles_x) * {tw}u;")
    if split:
        w("    // Lanes 4-7 take the right half of the tile.")
        w("    let right = lane >= 4u;")
    w("    let cin = params.in_channels;")
    w("    let hl = logical_height();")
    w("    let wl = logical_width();")
    w("    let pad_top = i32(params.pad_top);")
    w("    // Rows and columns past the map's end compute on the last ones and are not written.")
    w("    let last_oy = params.out_height - 1u;")
    w(f"    let last_col = i32(params.out_width - 1u) * {s} + {k - 1};")
    quads = (loaded + 3) // 4
    if v4:
        w("    let half = lane & 1u;")
        for m in range(quads):
            w(f"    let pc{m} = source_index(min(i32(ox0 * {s}u) + {4 * m} + i32(lane >> 1u), last_col) - i32(params.pad_left), wl);")
    if flat:
        for m in range(flats):
            w(f"    let fe{m} = {8 * m}u + lane;")
            w(f"    let fc{m} = fe{m} % 3u;")
            w(f"    let fp{m} = source_index(min(i32(ox0 * {s}u + min(fe{m} / 3u, {loaded - 1}u)), last_col) - i32(params.pad_left), wl);")
    for l in range(loaded if not (v4 or flat) else 0):
        w(f"    let col{l} = source_index(min(i32(ox0 * {s}u) + {l}, last_col) - i32(params.pad_left), wl);")
    w("    let chunks = (cin + 7u) / 8u;")
    w(f"    var acc: array<f32, {th * TW}>;")
    w("    for (var chunk = 0u; chunk < chunks; chunk++) {")
    w("        let ci = chunk * 8u + lane;")
    w("        let ci_ok = ci < cin;")
    w(f"        for (var ky = 0u; ky < {k}u; ky++) {{")
    w(f"            let wbase = (((block * {k}u + ky) * {k}u) * chunks + chunk) * 8u + {wlane};")
    for kx in range(k):
        w(f"            let wa{kx} = weights[(wbase + {kx}u * chunks * 8u) * 2u];")
        if lanes > 4:
            w(f"            let wb{kx} = weights[(wbase + {kx}u * chunks * 8u) * 2u + 1u];")
    for r in range(th):
        w("            {")
        w(f"                let iy = source_index(i32(min(oy0 + {r}u, last_oy) * {s}u + ky) - pad_top, hl);")
        w("                let ok = ci_ok && iy >= 0;")
        w("                let row_base = iy * i32(params.in_width);")
        if v4:
            w("                let okq = iy >= 0 && chunk * 8u + half * 4u < cin;")
            for m in range(quads):
                w(f"                let q{m} = select(vec4<f32>(0.0), x4[select(0u, u32(row_base + pc{m}) * (cin / 4u) + chunk * 2u + half, okq && pc{m} >= 0)], okq && pc{m} >= 0);")
        if flat:
            for m in range(flats):
                w(f"                let okf{m} = iy >= 0 && fp{m} >= 0 && fc{m} < cin;")
                w(f"                let f{m} = select(0.0, x[select(0u, u32(row_base + fp{m}) * cin + fc{m}, okf{m})], okf{m});")
        for l in range(loaded if not (v4 or flat) else 0):
            w(f"                let v{l} = select(0.0, x[select(0u, u32(row_base + col{l}) * cin + ci, ok && col{l} >= 0)], ok && col{l} >= 0);")
        if split:
            for l in range(row):
                for i in range(lanes):
                    w(f"                let b{l}_{i} = select({bcast(l, i)}, {bcast(l + s * TW, i)}, right);")
        for kx in range(k):
            for c in range(TW):
                a = f"acc[{r * TW + c}]"
                v = f"v{c * s + kx}"
                expr = a
                comps = [f"wa{kx}.{x}" for x in "xyzw"] + [f"wb{kx}.{x}" for x in "xyzw"]
                for i in range(lanes):
                    bc = f"b{c * s + kx}_{i}" if split else bcast(c * s + kx, i)
                    expr = f"fma({bc}, {comps[i]}, {expr})"
                w(f"                {a} = {expr};")
        w("            }")
    w("        }")
    w("    }")
    if not split:
        w(f"    let rows = min({th}u, params.out_height - oy0);")
        w(f"    let cols_here = min({TW}u, params.out_width - ox0);")
        epilogue(w, [(f"oy0 + {r}u", f"{r}u < rows", "ox0", "cols_here", [f"acc[{r * TW + c}]" for c in range(TW)]) for r in range(th)])
        w("}")
        return name, "\n".join(o)
    w(f"    let co = block * 8u + {wlane};")
    w("    if (co < params.out_channels) {")
    w("        let b = bias[co];")
    w("        let rows = min(" + f"{th}u, params.out_height - oy0);")
    w(f"        let cols_n = min({tw}u, params.out_width - ox0);")
    if split:
        w(f"        let x0 = ox0 + select(0u, {TW}u, right);")
        w(f"        let cols_here = select(min({TW}u, cols_n), cols_n - min({TW}u, cols_n), right);")
    else:
        w("        let x0 = ox0;")
        w("        let cols_here = cols_n;")
    for r in range(th):
        for c in range(TW):
            w(f"        if ({r}u < rows && {c}u < cols_here) {{")
            w(f"            y[((oy0 + {r}u) * params.out_width + x0 + {c}u) * params.out_channels + co] = activate(acc[{r * TW + c}] + b, params.activation);")
            w("        }")
    w("    }")
    w("}")
    return name, "\n".join(o)


def epilogue_quads(w, rows, block, stats=None):
    """epilogue() for outputs of a multiple of 4 channels, with each group of 4 pixels x 8
    channels stored as one vec4 per lane (y4): lane l writes channels 4 (l & 1) .. + 3 of
    pixel l >> 1, gathered from the lanes by constant broadcasts (lavapipe folds them into a
    few permutes), so a 4-pixel group costs one store, which lavapipe runs as a loop over the
    lanes, instead of four: residual conv 2.66 -> 2.60 ms, expand1 3.95 -> 3.5, expand2
    6.35 -> 5.35. Every lane computes (a broadcast reads all of them); lanes past the last
    channel store and sum nothing."""
    w("    {")
    w(f"    let blk = {block};")
    w("    let co = blk * 8u + lane;")
    w("    let b = bias[min(co, params.out_channels - 1u)];")
    w("    let px = lane >> 1u;")
    w("    let ch = blk * 8u + (lane & 1u) * 4u;")
    if stats:
        w(f"    let st_shift = activate({rows[0][4][0]} + b, params.activation);")
        w("    var st_s = 0.0;")
        w("    var st_q = 0.0;")
        w("    var st_n = 0.0;")
    for ri, (y, ok, x0, n, accs) in enumerate(rows):
        for g in range(0, len(accs), 4):
            w("    {")
            for c in range(g, g + 4):
                w(f"        let v{c - g} = activate({accs[c]} + b, params.activation);")
                if stats:
                    w(f"        if (co < params.out_channels && {ok} && {c}u < {n}) {{")
                    w(f"            let v = v{c - g};")
                    stats_sums(w, "            ")
                    w("        }")
            comps = []
            for j in range(4):
                e = None
                for l in range(8):
                    src = f"subgroupBroadcast(v{l >> 1}, {4 * (l & 1) + j}u)"
                    e = src if e is None else f"select({e}, {src}, lane == {l}u)"
                comps.append(e)
            w(f"        if (ch < params.out_channels && {ok} && {g}u + px < {n}) {{")
            w(f"            y4[((({y}) * params.out_width + {x0} + {g}u + px) * params.out_channels + ch) / 4u] = vec4<f32>({', '.join(comps)});")
            w("        }")
            w("    }")
    if stats:
        w("    if (co < params.out_channels) {")
        stats_store(w, stats, "        ")
        w("    }")
    w("    }")


def epilogue(w, rows, block="block", stats=None):
    """Bias, activation and the stores of an 8-lane co-lanes tile (lane = output channel
    blk * 8 + lane). `rows`: (output row, row valid, first column, valid columns, the
    accumulators of consecutive columns), all WGSL expressions; the first row's first pixel
    must be valid. With `stats` (the tile's index, a WGSL expression), also the norm statistics
    of the tile's stored values (stats_out, when params.stats is 1): see stats_sums.
    (Transposing 4 pixels x 8 channels by broadcasts into one vec4 store per lane measured no
    faster on lavapipe.)"""
    w("    {")
    w(f"    let blk = {block};")
    w("    let co = blk * 8u + lane;")
    w("    if (co < params.out_channels) {")
    w("        let b = bias[co];")
    if stats:
        w(f"        let st_shift = activate({rows[0][4][0]} + b, params.activation);")
        w("        var st_s = 0.0;")
        w("        var st_q = 0.0;")
        w("        var st_n = 0.0;")
    for y, ok, x0, n, accs in rows:
        for c, a in enumerate(accs):
            w(f"        if ({ok} && {c}u < {n}) {{")
            if stats:
                w(f"            let v = activate({a} + b, params.activation);")
                w(f"            y[(({y}) * params.out_width + {x0} + {c}u) * params.out_channels + co] = v;")
                stats_sums(w, "            ")
            else:
                w(f"            y[(({y}) * params.out_width + {x0} + {c}u) * params.out_channels + co] = activate({a} + b, params.activation);")
            w("        }")
    if stats:
        stats_store(w, stats, "        ")
    w("    }")
    w("    }")


def stats_sums(w, ind):
    """One stored value `v` into its tile's norm statistics: sums of d and d^2 for d = v - the
    tile's first value (as instance_norm_forward_partials shifts by a block's first), and n."""
    w(ind + "let st_d = v - st_shift;")
    w(ind + "st_s += st_d;")
    w(ind + "st_q += st_d * st_d;")
    w(ind + "st_n += 1.0;")


def stats_store(w, tile, ind):
    """The tile's (mean, M2, n) of channel `co` into stats_out[tile, co], which
    instance_norm_forward_finish_tiles combines in tile order. A one-trip loop, not an `if`:
    lavapipe skips a loop of zero trips (params.stats 0, stats_out a dummy), not an `if`."""
    w(ind + "for (var st = 0u; st < params.stats; st++) {")
    w(ind + f"    stats_out[({tile}) * params.out_channels + co] = vec4<f32>(st_shift + st_s / st_n, max(st_q - st_s * st_s / st_n, 0.0), st_n, 0.0);")
    w(ind + "}")


def pre_quad(w, first, ind):
    """`pre_scale`, `pre_shift`: the producer's instance norm for this lane's channel quad
    (`first`..+3, clamped into the map), from its [C] (scale, shift) pairs. Entries ..nr_ apply
    max(x * scale + shift, 0) to every value they load (zero padding stays zero), so the
    norm's own apply pass is skipped."""
    w(ind + f"let pre_c = min({first}, cin - 4u);")
    for t in range(4):
        w(ind + f"let pre{t} = pre[pre_c + {t}u];")
    w(ind + "let pre_scale = vec4<f32>(pre0.x, pre1.x, pre2.x, pre3.x);")
    w(ind + "let pre_shift = vec4<f32>(pre0.y, pre1.y, pre2.y, pre3.y);")


def quad_tile(w, k, s, th, quads):
    """The set-up of an entry reading input quads (entry_rows, entry_wy): the tile's first
    output row and column, the map's logical size, the last padded row and column a tile may
    read, and each lane's physical column pc{m} of quad m (lane 2p + h: column 4m + p,
    channels 4h..4h+3 of the chunk)."""
    w(f"    let oy0 = (tile / params.tiles_x) * {th}u;")
    w(f"    let ox0 = (tile % params.tiles_x) * {TW}u;")
    w("    let cin = params.in_channels;")
    w("    let hl = logical_height();")
    w("    let wl = logical_width();")
    w("    let pad_top = i32(params.pad_top);")
    w("    // Rows and columns past the map's end compute on the last ones and are not written.")
    w(f"    let last_row = i32(params.out_height - 1u) * {s} + {k - 1};")
    w(f"    let last_col = i32(params.out_width - 1u) * {s} + {k - 1};")
    w("    let half = lane & 1u;")
    for m in range(quads):
        w(f"    let pc{m} = source_index(min(i32(ox0 * {s}u) + {4 * m} + i32(lane >> 1u), last_col) - i32(params.pad_left), wl);")
    w("    let chunks = (cin + 7u) / 8u;")


def entry_rows(k, s, th, pair=False, pre=False):
    """The v4 entry with each input row loaded once per chunk: a row feeds every output row r
    of the tile whose taps reach it (ky = j - r s), so the weights of all k x k taps stay in
    registers for the chunk. Same name, bindings and contract as entry(k, s, th, 8, v4=True)."""
    name = f"conv2d_colanes_k{k}s{s}v4{'p2' if pair else ''}{'nr' if pre else ''}_forward"
    # pair: each lane computes two output channels, of 8-channel blocks 2b and 2b + 1
    # (co_blocks counts pairs), so every load and broadcast feeds twice the FMAs.
    sets = [("acc", "wa", "wb", "block")] + ([("acc2", "wc", "wd", "block + 1u")] if pair else [])
    row = s * (TW - 1) + k
    quads = (row + 3) // 4
    nrows = s * (th - 1) + k
    o = []
    w = o.append
    w(f"// k {k}, stride {s}, {th} x {TW} output tile, input quads, each of the {nrows} input rows loaded once.")
    prologue(w, name, th, block="(group % params.co_blocks)" + (" * 2u" if pair else ""))
    quad_tile(w, k, s, th, quads)
    acc_ref = lambda n, i: f"{n}[{i}]"
    for accn, _, _, _ in sets:
        w(f"    var {accn}: array<f32, {th * TW}>;")
    w("    for (var chunk = 0u; chunk < chunks; chunk++) {")
    w("        let okq = chunk * 8u + half * 4u < cin;")
    if pre:
        pre_quad(w, "chunk * 8u + half * 4u", "        ")
    for _, wa, wb, blk in sets:
        for ky in range(k):
            for kx in range(k):
                w(f"        let {wa}{ky}_{kx} = weights[((((({blk}) * {k}u + {ky}u) * {k}u + {kx}u) * chunks + chunk) * 8u + lane) * 2u];")
                w(f"        let {wb}{ky}_{kx} = weights[((((({blk}) * {k}u + {ky}u) * {k}u + {kx}u) * chunks + chunk) * 8u + lane) * 2u + 1u];")
    for j in range(nrows):
        w("        {")
        w(f"            let iy = source_index(min(i32(oy0 * {s}u) + {j}, last_row) - pad_top, hl);")
        w("            let row_base = iy * i32(params.in_width);")
        for m in range(quads):
            v = f"x4[select(0u, u32(row_base + pc{m}) * (cin / 4u) + chunk * 2u + half, okq && iy >= 0 && pc{m} >= 0)]"
            if pre:
                v = f"max({v} * pre_scale + pre_shift, vec4<f32>(0.0))"
            w(f"            let q{m} = select(vec4<f32>(0.0), {v}, okq && iy >= 0 && pc{m} >= 0);")
        if pair:
            # Outer products per (channel, column): each broadcast feeds the taps that read
            # it right away, so few broadcasts are in flight (contract2 3.67 -> 3.4 ms,
            # contract3 2.65 -> 2.42, against one broadcast per (column, channel) named up
            # front and chains of 8 channels per accumulator).
            for i in range(8):
                for l in range(row):
                    uses = []
                    for r in range(th):
                        ky = j - r * s
                        if not 0 <= ky < k:
                            continue
                        for kx in range(k):
                            if (l - kx) % s == 0 and 0 <= (l - kx) // s < TW:
                                uses.append((r, ky, kx, (l - kx) // s))
                    if not uses:
                        continue
                    w(f"            let e{l}_{i} = subgroupBroadcast(q{l // 4}.{'xyzw'[i % 4]}, {(l % 4) * 2 + i // 4}u);")
                    for r, ky, kx, c in uses:
                        for accn, wa, wb, _ in sets:
                            wc = f"{wa if i < 4 else wb}{ky}_{kx}.{'xyzw'[i % 4]}"
                            a = acc_ref(accn, r * TW + c)
                            w(f"            {a} = fma(e{l}_{i}, {wc}, {a});")
            w("        }")
            continue
        # Each broadcast once per row, named: it feeds up to k x k FMAs (x 2 with pairs).
        for l in range(row):
            for i in range(8):
                w(f"            let e{l}_{i} = subgroupBroadcast(q{l // 4}.{'xyzw'[i % 4]}, {(l % 4) * 2 + i // 4}u);")
        for r in range(th):
            ky = j - r * s
            if ky < 0 or ky >= k:
                continue
            for kx in range(k):
                for accn, wa, wb, _ in sets:
                    comps = [f"{wa}{ky}_{kx}.{x}" for x in "xyzw"] + [f"{wb}{ky}_{kx}.{x}" for x in "xyzw"]
                    for c in range(TW):
                        l = c * s + kx
                        a = f"{accn}[{r * TW + c}]"
                        expr = a
                        for i in range(8):
                            expr = f"fma(e{l}_{i}, {comps[i]}, {expr})"
                        w(f"            {a} = {expr};")
        w("        }")
    w("    }")
    w(f"    let rows = min({th}u, params.out_height - oy0);")
    w(f"    let cols_here = min({TW}u, params.out_width - ox0);")
    for accn, _, _, blk in sets:
        rs = [(f"oy0 + {r}u", f"{r}u < rows", "ox0", "cols_here", [acc_ref(accn, r * TW + c) for c in range(TW)]) for r in range(th)]
        # The pair entries serve outputs of a multiple of 16 channels only.
        (epilogue_quads if pair else epilogue)(w, rs, blk)
    w("}")
    return name, "\n".join(o)


def entry_flat1(px, pair=False):
    """A 1x1 conv at stride 1 without padding over input quads, the map taken as one row of
    H x W pixels: a tile is `px` consecutive pixels whatever the map's width (the predictor's
    8 x 8 and 16 x 16 maps fill it; a 16-column tile left half of an 8 x 8 idle), each
    loaded once per chunk and broadcast to FMAs as outer products per (channel, pixel),
    stored as quads (epilogue_quads: outputs of a multiple of 4 channels; pair, of 16). The
    generic k1 entry stored scalars, the larger cost of an expand layer (16 FMAs per output
    on block1.expand). params.tiles_x counts the tiles of px pixels."""
    name = f"conv2d_colanes_k1s1v4f{'p2' if pair else ''}_forward"
    sets = [("acc", "wa", "wb", "block")] + ([("acc2", "wc", "wd", "block + 1u")] if pair else [])
    quads = px // 4
    o = []
    w = o.append
    w(f"// 1x1, stride 1, no padding, {px} consecutive pixels per tile, input quads, quad stores.")
    prologue(w, name, 1, height="1u", block="(group % params.co_blocks)" + (" * 2u" if pair else ""))
    w(f"    let p0 = tile * {px}u;")
    w("    let cin = params.in_channels;")
    w("    let last = params.out_height * params.out_width - 1u;")
    w("    let half = lane & 1u;")
    w("    // Lane 2p + h loads channels 4h..4h+3 of the chunk at pixel 4m + p of quad m.")
    for m in range(quads):
        w(f"    let pq{m} = min(p0 + {4 * m}u + (lane >> 1u), last) * (cin / 4u) + half;")
    w("    let chunks = (cin + 7u) / 8u;")
    for accn, _, _, _ in sets:
        w(f"    var {accn}: array<f32, {px}>;")
    w("    for (var chunk = 0u; chunk < chunks; chunk++) {")
    w("        let okq = chunk * 8u + half * 4u < cin;")
    for _, wa, wb, blk in sets:
        w(f"        let {wa} = weights[((({blk}) * chunks + chunk) * 8u + lane) * 2u];")
        w(f"        let {wb} = weights[((({blk}) * chunks + chunk) * 8u + lane) * 2u + 1u];")
    for m in range(quads):
        w(f"        let q{m} = select(vec4<f32>(0.0), x4[select(0u, pq{m} + chunk * 2u, okq)], okq);")
    for i in range(8):
        for l in range(px):
            w(f"        let e{l}_{i} = subgroupBroadcast(q{l // 4}.{'xyzw'[i % 4]}, {(l % 4) * 2 + i // 4}u);")
            for accn, wa, wb, _ in sets:
                wc = f"{wa if i < 4 else wb}.{'xyzw'[i % 4]}"
                w(f"        {accn}[{l}] = fma(e{l}_{i}, {wc}, {accn}[{l}]);")
    w("    }")
    w(f"    let n = min({px}u, last + 1u - p0);")
    for accn, _, _, blk in sets:
        epilogue_quads(w, [("0u", "true", "p0", "n", [f"{accn}[{l}]" for l in range(px)])], blk)
    w("}")
    return name, "\n".join(o)


def entry_dw(s, th=DW_TH, tw=DW_TW):
    """Depthwise 3x3 at stride s on channel quads: 8 lanes = 8 consecutive quads of one block
    (co_blocks = ceil(C / 32)), a th x tw output tile, each of its s (th - 1) + 3 input rows
    loaded once (as vec4s, lane = quad) and fed to every output row its taps reach; every
    index a literal. The strip kernel (depthwise_conv2d_strip.wgsl) loads each row once per
    output row and indexes its row buffer by loop variables. Weights [3, 3, C / 4] and bias
    [C] as the depthwise layout; stores one vec4 per lane and pixel."""
    name = f"depthwise_colanes_k3s{s}_forward"
    row = s * (tw - 1) + 3
    nrows = s * (th - 1) + 3
    o = []
    w = o.append
    w(f"// depthwise 3x3, stride {s}, {th} x {tw} output tile, lanes = channel quads, each input row loaded once.")
    prologue(w, name, th)
    w(f"    let oy0 = (tile / params.tiles_x) * {th}u;")
    w(f"    let ox0 = (tile % params.tiles_x) * {tw}u;")
    w("    let c4 = params.out_channels / 4u;")
    w("    let quad = block * 8u + lane;")
    w("    let qc = min(quad, c4 - 1u);")
    w("    let hl = logical_height();")
    w("    let wl = logical_width();")
    w(f"    let last_row = i32(params.out_height - 1u) * {s} + 2;")
    w(f"    let last_col = i32(params.out_width - 1u) * {s} + 2;")
    for l in range(row):
        w(f"    let col{l} = source_index(min(i32(ox0 * {s}u) + {l}, last_col) - i32(params.pad_left), wl);")
    for t in range(9):
        w(f"    let w{t} = weights[{t}u * c4 + qc];")
    w("    let b = vec4<f32>(bias[qc * 4u], bias[qc * 4u + 1u], bias[qc * 4u + 2u], bias[qc * 4u + 3u]);")
    for r in range(th):
        for c in range(tw):
            w(f"    var a{r}_{c} = b;")
    for j in range(nrows):
        w("    {")
        w(f"        let iy = source_index(min(i32(oy0 * {s}u) + {j}, last_row) - i32(params.pad_top), hl);")
        w("        let row_base = iy * i32(params.in_width);")
        for l in range(row):
            w(f"        let v{l} = select(vec4<f32>(0.0), x4[select(0u, u32(row_base + col{l}) * c4 + qc, iy >= 0 && col{l} >= 0)], iy >= 0 && col{l} >= 0);")
        for r in range(th):
            ky = j - r * s
            if not 0 <= ky < 3:
                continue
            for c in range(tw):
                for kx in range(3):
                    w(f"        a{r}_{c} = fma(v{c * s + kx}, w{ky * 3 + kx}, a{r}_{c});")
        w("    }")
    w("    if (quad < c4) {")
    w(f"        let rows = min({th}u, params.out_height - oy0);")
    w(f"        let cols = min({tw}u, params.out_width - ox0);")
    for r in range(th):
        for c in range(tw):
            w(f"        if ({r}u < rows && {c}u < cols) {{")
            w(f"            y4[((oy0 + {r}u) * params.out_width + ox0 + {c}u) * c4 + qc] = activate4(a{r}_{c});")
            w("        }")
    w("    }")
    w("}")
    return name, "\n".join(o)


def entry_dw_backward_s2(th=DW_TH, tw=DW_TW):
    """The input gradient of a depthwise 3x3 at stride 2 with zero padding, as a gather on
    channel quads: dx[iy, ix] = sum w[ky, kx] dy[(iy + pad_top - ky) / 2, (ix + pad_left -
    kx) / 2] over the exact divisions. Tiles are th x tw pixels of the padded grid (u = iy +
    pad_top, v = ix + pad_left) starting at even u0, v0, so which taps reach which pixel is
    known here: pixel (r, c) of the tile reads dy row u0 / 2 + m - 1 through ky = r - 2m + 2,
    and column v0 / 2 + n - 1 through kx = c - 2n + 2. Each of the th / 2 + 1 dy rows is
    loaded once. Reads dy as x4 ([in_height, in_width] = dy's size), the layer's weights [3, 3,
    C / 4]; writes dx as y4 ([out_height, out_width] = dx's size); tiles_x counts tiles of the
    padded width."""
    assert th % 2 == 0 and tw % 2 == 0
    name = "depthwise_colanes_backward_k3s2"
    rows, cols = th // 2 + 1, tw // 2 + 1
    o = []
    w = o.append
    w(f"// depthwise 3x3 stride 2 input gradient, {th} x {tw} tiles of the padded grid, lanes = channel quads.")
    prologue(w, name, th, height="(params.out_height + params.pad_top)")
    w(f"    let u0 = (tile / params.tiles_x) * {th}u;")
    w(f"    let v0 = (tile % params.tiles_x) * {tw}u;")
    w("    let c4 = params.out_channels / 4u;")
    w("    let quad = block * 8u + lane;")
    w("    let qc = min(quad, c4 - 1u);")
    for n in range(cols):
        w(f"    let ox{n} = i32(v0 / 2u + {n}u) - 1;")
        w(f"    let okc{n} = ox{n} >= 0 && ox{n} < i32(params.in_width);")
    for t in range(9):
        w(f"    let w{t} = weights[{t}u * c4 + qc];")
    for r in range(th):
        for c in range(tw):
            w(f"    var a{r}_{c} = vec4<f32>(0.0);")
    for m in range(rows):
        w("    {")
        w(f"        let oy = i32(u0 / 2u + {m}u) - 1;")
        w("        let okr = oy >= 0 && oy < i32(params.in_height);")
        w("        let row_base = oy * i32(params.in_width);")
        for n in range(cols):
            w(f"        let v{n} = select(vec4<f32>(0.0), x4[select(0u, u32(row_base + ox{n}) * c4 + qc, okr && okc{n})], okr && okc{n});")
        for r in range(th):
            ky = r - 2 * m + 2
            if not 0 <= ky < 3:
                continue
            for c in range(tw):
                for n in range(cols):
                    kx = c - 2 * n + 2
                    if 0 <= kx < 3:
                        w(f"        a{r}_{c} = fma(v{n}, w{ky * 3 + kx}, a{r}_{c});")
        w("    }")
    w("    if (quad < c4) {")
    for r in range(th):
        w(f"        let iy{r} = i32(u0 + {r}u) - i32(params.pad_top);")
        w(f"        let okr{r} = iy{r} >= 0 && iy{r} < i32(params.out_height);")
    for c in range(tw):
        w(f"        let ix{c} = i32(v0 + {c}u) - i32(params.pad_left);")
        w(f"        let okx{c} = ix{c} >= 0 && ix{c} < i32(params.out_width);")
    for r in range(th):
        for c in range(tw):
            w(f"        if (okr{r} && okx{c}) {{")
            w(f"            y4[(u32(iy{r}) * params.out_width + u32(ix{c})) * c4 + qc] = a{r}_{c};")
            w("        }")
    w("    }")
    w("}")
    return name, "\n".join(o)


def entry_wy(bands, pre=False):
    """3x3, stride 1, two 8-channel blocks per lane (as entry_rows(3, 1, pair=True)), with
    Winograd F(2, 3) along y: each band of 2 output rows reads 4 input rows d0..d3, turns them
    in the lanes into t0 = d0 - d2, t1 = d1 + d2, t2 = d2 - d1, t3 = d1 - d3 and convolves each
    t along x with its own 3 taps U0 = g0, U1 = (g0 + g1 + g2) / 2, U2 = (g0 - g1 + g2) / 2,
    U3 = g2 (g = the kernel's column over ky, built from the same weights as entry_rows);
    then row 0 = M0 + M1 + M2 and row 1 = M1 - M2 - M3. 12 FMAs per 2 outputs where the direct
    conv takes 18. Same bindings, weight layout and contract; tile 2 bands x 16 columns."""
    th = 2 * bands
    name = f"conv2d_colanes_k3s1v4p2w{'nr' if pre else ''}_forward"
    sets = [("acc", "wa", "wb", "block"), ("acc2", "wc", "wd", "block + 1u")]
    row = TW + 2
    quads = (row + 3) // 4
    nrows = th + 2
    o = []
    w = o.append
    w(f"// k 3, stride 1, {th} x {TW} output tile, Winograd F(2, 3) along y, each of the {nrows} input rows loaded once.")
    prologue(w, name, th, block="(group % params.co_blocks) * 2u")
    quad_tile(w, 3, 1, th, quads)
    for accn, _, _, _ in sets:
        w(f"    var {accn}: array<f32, {bands * 4 * TW}>;")
    w("    for (var chunk = 0u; chunk < chunks; chunk++) {")
    w("        let okq = chunk * 8u + half * 4u < cin;")
    if pre:
        pre_quad(w, "chunk * 8u + half * 4u", "        ")
    for _, wa, wb, blk in sets:
        for h in (wa, wb):
            for ky in range(3):
                for kx in range(3):
                    off = " + 1u" if h == wb else ""
                    w(f"        let g{h}{ky}_{kx} = weights[((((({blk}) * 3u + {ky}u) * 3u + {kx}u) * chunks + chunk) * 8u + lane) * 2u{off}];")
            for kx in range(3):
                w(f"        let {h}0_{kx} = g{h}0_{kx};")
                w(f"        let {h}1_{kx} = 0.5 * (g{h}0_{kx} + g{h}1_{kx} + g{h}2_{kx});")
                w(f"        let {h}2_{kx} = 0.5 * (g{h}0_{kx} - g{h}1_{kx} + g{h}2_{kx});")
                w(f"        let {h}3_{kx} = g{h}2_{kx};")
    for j in range(nrows):
        w(f"        let iy{j} = source_index(min(i32(oy0) + {j}, last_row) - pad_top, hl);")
        w(f"        let rb{j} = iy{j} * i32(params.in_width);")
        for m in range(quads):
            v = f"x4[select(0u, u32(rb{j} + pc{m}) * (cin / 4u) + chunk * 2u + half, okq && iy{j} >= 0 && pc{m} >= 0)]"
            if pre:
                v = f"max({v} * pre_scale + pre_shift, vec4<f32>(0.0))"
            w(f"        let q{j}_{m} = select(vec4<f32>(0.0), {v}, okq && iy{j} >= 0 && pc{m} >= 0);")
        if j < 3 or (j - 3) % 2 != 0:
            continue
        b = (j - 3) // 2
        r0 = 2 * b
        w("        {")
        for m in range(quads):
            w(f"            let t0_{m} = q{r0}_{m} - q{r0 + 2}_{m};")
            w(f"            let t1_{m} = q{r0 + 1}_{m} + q{r0 + 2}_{m};")
            w(f"            let t2_{m} = q{r0 + 2}_{m} - q{r0 + 1}_{m};")
            w(f"            let t3_{m} = q{r0 + 1}_{m} - q{r0 + 3}_{m};")
        for xi in range(4):
            w("            {")
            # Outer products per (channel, column), as entry_rows' pairs: 2.57 -> 2.39 ms.
            for i in range(8):
                for l in range(row):
                    w(f"                let e{l}_{i} = subgroupBroadcast(t{xi}_{l // 4}.{'xyzw'[i % 4]}, {(l % 4) * 2 + i // 4}u);")
                    for kx in range(3):
                        c = l - kx
                        if not 0 <= c < TW:
                            continue
                        for accn, wa, wb, _ in sets:
                            wc = f"{wa if i < 4 else wb}{xi}_{kx}.{'xyzw'[i % 4]}"
                            a = f"{accn}[{(b * 4 + xi) * TW + c}]"
                            w(f"                {a} = fma(e{l}_{i}, {wc}, {a});")
            w("            }")
        w("        }")
    w("    }")
    w(f"    let rows = min({th}u, params.out_height - oy0);")
    w(f"    let cols_here = min({TW}u, params.out_width - ox0);")
    for accn, _, _, blk in sets:
        rs = []
        for b in range(bands):
            m = lambda xi, c: f"{accn}[{(b * 4 + xi) * TW + c}]"
            rs.append((f"oy0 + {2 * b}u", f"{2 * b}u < rows", "ox0", "cols_here", [f"({m(0, c)} + {m(1, c)} + {m(2, c)})" for c in range(TW)]))
            rs.append((f"oy0 + {2 * b + 1}u", f"{2 * b + 1}u < rows", "ox0", "cols_here", [f"({m(1, c)} - {m(2, c)} - {m(3, c)})" for c in range(TW)]))
        epilogue_quads(w, rs, blk, stats="tile")
    w("}")
    return name, "\n".join(o)


def entry_cilanes(k, th, outs, pre=False, v4=False):
    """Lanes = input channels (at most 8), for layers of at most `outs` output channels (the
    transformer's last, 9x9 8 -> 3), where co-lanes leaves lanes idle: every lane multiplies
    its own channel, no broadcasts, and the 8 lanes' partial sums are added once per output,
    8 columns at a time (transpose_sum: expand3 14.5 -> 11.7 ms against a subgroupAdd each,
    which lavapipe runs as a loop over the lanes), then stored one column per lane.
    Stride 1, a th x 16 tile; the th input rows in flight slide down one row per ky, so each
    input row is loaded once. Weights: the dense [k, k, Cin, 4] layout (vec4 = 4 outputs).
    `v4` (Cin = 8): each pixel loads as two quads and a fixed subgroupShuffle per column moves
    channel c to lane c, a quarter of the storage loads (expand3 15.7 -> 15.5 ms)."""
    name = f"conv2d_cilanes_k{k}s1o{outs}{'v4' if v4 else ''}{'nr' if pre else ''}_forward"
    row = TW + k - 1
    o = []
    w = o.append
    w(f"// k {k}, stride 1, {th} x {TW} output tile, lane = input channel (<= 8), output channels <= {outs}.")
    prologue(w, name, th, blocks=False)
    w(f"    let oy0 = (group / params.tiles_x) * {th}u;")
    w(f"    let ox0 = (group % params.tiles_x) * {TW}u;")
    w("    let cin = params.in_channels;")
    w("    let ci = min(lane, cin - 1u);")
    w("    let ok_c = lane < cin;")
    if pre:
        w("    // The producer's instance norm + ReLU, applied on load (its apply pass skipped).")
        w("    let pre_ss = pre[ci];")
    w("    let hl = logical_height();")
    w("    let wl = logical_width();")
    w("    let pad_top = i32(params.pad_top);")
    w("    let in_w = i32(params.in_width);")
    w("    // Rows and columns past the map's end compute on the last ones and are not written.")
    w(f"    let last_row = i32(params.out_height - 1u) + {k - 1};")
    w(f"    let last_col = i32(params.out_width - 1u) + {k - 1};")
    for l in range(row):
        w(f"    let pc{l} = source_index(min(i32(ox0) + {l}, last_col) - i32(params.pad_left), wl);")
    if v4:
        # 8 input channels as 2 quads: lane 2p + h loads channels 4h..4h+3 of column 4m + p,
        # then lane c takes component c % 4 of lane 2p + c / 4 (a fixed shuffle per column).
        for m in range((row + 3) // 4):
            w(f"    let pv{m} = source_index(min(i32(ox0) + {4 * m} + i32(lane >> 1u), last_col) - i32(params.pad_left), wl);")
        w("    let src_hi = lane >> 2u;")
        w("    let comp1 = (lane & 3u) == 1u;")
        w("    let comp2 = (lane & 3u) == 2u;")
        w("    let comp3 = (lane & 3u) == 3u;")

    def load(dst, j):
        if v4:
            return load4(dst, j)
        w(f"        {{")
        w(f"            let iy = source_index(min({j}, last_row) - pad_top, hl);")
        w("            let rb = iy * in_w;")
        for l in range(row):
            v = f"x[select(0u, u32(rb + pc{l}) * cin + ci, ok_c && iy >= 0 && pc{l} >= 0)]"
            if pre:
                v = f"max({v} * pre_ss.x + pre_ss.y, 0.0)"
            w(f"            {dst}_{l} = select(0.0, {v}, ok_c && iy >= 0 && pc{l} >= 0);")
        w("        }")

    def load4(dst, j):
        w(f"        {{")
        w(f"            let iy = source_index(min({j}, last_row) - pad_top, hl);")
        w("            let rb = iy * in_w;")
        for m in range((row + 3) // 4):
            w(f"            let q{m} = select(vec4<f32>(0.0), x4[select(0u, u32(rb + pv{m}) * 2u + (lane & 1u), iy >= 0 && pv{m} >= 0)], iy >= 0 && pv{m} >= 0);")
            for p in range(4):
                l = 4 * m + p
                if l >= row:
                    continue
                sh = [f"subgroupShuffle(q{m}.{x}, {2 * p}u + src_hi)" for x in "xyzw"]
                v = f"select(select(select({sh[0]}, {sh[1]}, comp1), {sh[2]}, comp2), {sh[3]}, comp3)"
                if pre:
                    v = f"max({v} * pre_ss.x + pre_ss.y, 0.0)"
                w(f"            {dst}_{l} = select(0.0, {v}, iy >= 0 && pc{l} >= 0);")
        w("        }")

    for r in range(th):
        for l in range(row):
            w(f"    var b{r}_{l} = 0.0;")
    for r in range(th):
        load(f"b{r}", f"i32(oy0) + {r}")
    for r in range(th):
        for c in range(TW):
            for q in range(outs):
                w(f"    var a{r}_{c}_{q} = 0.0;")
    w(f"    for (var ky = 0u; ky < {k}u; ky++) {{")
    for kx in range(k):
        w(f"        let w{kx} = weights[(ky * {k}u + {kx}u) * cin + ci];")
    for r in range(th):
        for c in range(TW):
            for q in range(outs):
                a = f"a{r}_{c}_{q}"
                expr = a
                for kx in range(k):
                    expr = f"fma(b{r}_{c + kx}, w{kx}.{'xyzw'[q]}, {expr})"
                w(f"        {a} = {expr};")
    w("        // Slide the window: row r takes row r + 1, the last row loads the next.")
    for r in range(th - 1):
        for l in range(row):
            w(f"        b{r}_{l} = b{r + 1}_{l};")
    load(f"b{th - 1}", f"i32(oy0 + ky) + {th}")
    w("    }")
    w("    let rows = min(" + f"{th}u, params.out_height - oy0);")
    w(f"    let cols_here = min({TW}u, params.out_width - ox0);")
    # The 8 lanes' partial sums of 8 columns at once (transpose_sum): lane j ends with column
    # c0 + bitrev(j) of output q, so each group is one store per lane.
    for q in range(outs):
        w(f"    let b{q} = bias[min({q}u, params.out_channels - 1u)];")
        w(f"    var st_s{q} = 0.0;")
        w(f"    var st_q{q} = 0.0;")
        w(f"    var st_n{q} = 0.0;")
    for q in range(outs):
        w(f"    var st_shift{q} = 0.0;")
    w("    let col_l = (lane & 1u) * 4u + (lane & 2u) + (lane >> 2u);")
    for q in range(outs):
        for r in range(th):
            for c0 in range(0, TW, 8):
                w("    {")
                v = transpose_sum(w, [f"a{r}_{c0 + c}_{q}" for c in range(8)], "        ")
                w(f"        let v = activate({v} + b{q}, params.activation);")
                if r == 0 and c0 == 0:
                    w(f"        st_shift{q} = subgroupBroadcast(v, 0u);")
                w(f"        if ({q}u < params.out_channels && {r}u < rows && {c0}u + col_l < cols_here) {{")
                w(f"            y[((oy0 + {r}u) * params.out_width + ox0 + {c0}u + col_l) * params.out_channels + {q}u] = v;")
                w(f"            let st_d = v - st_shift{q};")
                w(f"            st_s{q} += st_d;")
                w(f"            st_q{q} += st_d * st_d;")
                w(f"            st_n{q} += 1.0;")
                w("        }")
                w("    }")
    # The tile's statistics of channel `lane` (lanes 0 .. outs - 1), summed over the lanes.
    def pick(fmt):
        e = fmt.format(0)
        for q in range(1, outs):
            e = f"select({e}, {fmt.format(q)}, lane == {q}u)"
        return e
    w(f"    let st_shift = {pick('st_shift{}')};")
    w(f"    let st_s = {pick('subgroupAdd(st_s{})')};")
    w(f"    let st_q = {pick('subgroupAdd(st_q{})')};")
    w(f"    let st_n = {pick('subgroupAdd(st_n{})')};")
    w("    let co = lane;")
    w("    if (lane < params.out_channels) {")
    stats_store(w, "group", "        ")
    w("    }")
    w("}")
    return name, "\n".join(o)


def transpose_sum(w, vs, ind):
    """Emits the sums over the 8 lanes of the 8 values `vs` at once: returns a WGSL name whose
    lane j holds the sum of vs[bitrev3(j)]. Three butterfly stages (lane distance 4, 2, 1)
    each add a pair's halves, the lane swap written as constant broadcasts, which lavapipe
    turns into one permute, where a subgroupAdd is a loop over the lanes."""
    cur = vs
    for stage, d in enumerate((4, 2, 1)):
        nxt = []
        for i in range(0, len(cur), 2):
            x, y = cur[i], cur[i + 1]
            n = f"t{stage}_{i // 2}"
            hi = f"(lane & {d}u) != 0u"
            w(ind + f"let {n}k = select({x}, {y}, {hi});")
            w(ind + f"let {n}o = select({y}, {x}, {hi});")
            sw = None
            for l in range(8):
                src = f"subgroupBroadcast({n}o, {l ^ d}u)"
                sw = src if sw is None else f"select({sw}, {src}, lane == {l}u)"
            w(ind + f"let {n} = {n}k + {sw};")
            nxt.append(n)
        cur = nxt
    return cur[0]


def entry_slide_c3(k, th):
    """entry(k, 1, th, 3) with the th input rows in flight sliding down one row per ky (row r
    takes row r + 1, the last loads the next), so each input row is loaded once instead of
    once per output row it feeds. Same name and bindings; outputs a multiple of 4 channels
    (stored as quads: contract1 9.6 -> 8.6 ms)."""
    name = f"conv2d_colanes_k{k}s1c3_forward"
    row = TW - 1 + k
    flats = (row * 3 + 7) // 8
    o = []
    w = o.append

    def bcast(r, l, i):
        return f"subgroupBroadcast(f{r}_{(3 * l + i) // 8}, {(3 * l + i) % 8}u)"

    w(f"// k {k}, stride 1, {th} x {TW} output tile, input channels < 4, rows loaded once.")
    prologue(w, name, th)
    w(f"    let oy0 = (tile / params.tiles_x) * {th}u;")
    w(f"    let ox0 = (tile % params.tiles_x) * {TW}u;")
    w("    let cin = params.in_channels;")
    w("    let hl = logical_height();")
    w("    let wl = logical_width();")
    w("    let pad_top = i32(params.pad_top);")
    w("    // Rows and columns past the map's end compute on the last ones and are not written.")
    w(f"    let last_row = i32(params.out_height - 1u) + {k - 1};")
    w(f"    let last_col = i32(params.out_width - 1u) + {k - 1};")
    for m in range(flats):
        w(f"    let fe{m} = {8 * m}u + lane;")
        w(f"    let fc{m} = fe{m} % 3u;")
        w(f"    let fp{m} = source_index(min(i32(ox0 + min(fe{m} / 3u, {row - 1}u)), last_col) - i32(params.pad_left), wl);")

    def load(r, j, ind="    "):
        w(ind + "{")
        w(ind + f"    let iy = source_index(min({j}, last_row) - pad_top, hl);")
        w(ind + "    let row_base = iy * i32(params.in_width);")
        for m in range(flats):
            w(ind + f"    let okf{m} = iy >= 0 && fp{m} >= 0 && fc{m} < cin;")
            w(ind + f"    f{r}_{m} = select(0.0, x[select(0u, u32(row_base + fp{m}) * cin + fc{m}, okf{m})], okf{m});")
        w(ind + "}")

    for r in range(th):
        for m in range(flats):
            w(f"    var f{r}_{m} = 0.0;")
    for r in range(th):
        load(r, f"i32(oy0) + {r}")
    w(f"    var acc: array<f32, {th * TW}>;")
    w(f"    for (var ky = 0u; ky < {k}u; ky++) {{")
    w(f"        let wbase = ((block * {k}u + ky) * {k}u) * 8u + lane;")
    for kx in range(k):
        w(f"        let wa{kx} = weights[(wbase + {kx}u * 8u) * 2u];")
    # Outer products per (row, channel): 16 accumulators, 9 weights and the broadcast in
    # flight, so they fit the registers; each broadcast feeds the up to 9 taps that read it.
    # (Per (row, tap column) as the other entries: a third more stack spills, 12.3 ms on
    # contract1 against 11.6.)
    for r in range(th):
        for i in range(3):
            for col in range(row):
                w(f"        let e{r}_{i}_{col} = {bcast(r, col, i)};")
                for kx in range(k):
                    c = col - kx
                    if 0 <= c < TW:
                        a = f"acc[{r * TW + c}]"
                        w(f"        {a} = fma(e{r}_{i}_{col}, wa{kx}.{'xyz'[i]}, {a});")
    for r in range(th - 1):
        for m in range(flats):
            w(f"        f{r}_{m} = f{r + 1}_{m};")
    # The last row of the window loads the next input row.
    load(th - 1, f"i32(oy0 + ky) + {th}", "        ")
    w("    }")
    w(f"    let rows = min({th}u, params.out_height - oy0);")
    w(f"    let cols_here = min({TW}u, params.out_width - ox0);")
    # Outputs of a multiple of 4 channels only (colanes_unrolled_entry).
    epilogue_quads(w, [(f"oy0 + {r}u", f"{r}u < rows", "ox0", "cols_here", [f"acc[{r * TW + c}]" for c in range(TW)]) for r in range(th)], "block")
    w("}")
    return name, "\n".join(o)


def entry_up(th=UP_TH, pre=False):
    """Nearest x2 upsample then 3x3, pad 1 (reflect or zero), stride 1, input quads: each
    output phase (a, b) = (row, column) parity is a 2x2 conv of the physical input with summed
    weights (4 taps instead of 9). Tile: th x 16 physical pixels = 2th x 32 outputs, the
    accumulators [a][b][r][c]. Weights [blocks, 4 phases, 4 taps, chunks, 8, 8]."""
    name = "conv2d_colanes_up3v4" + ("nr" if pre else "") + "_forward"
    cols = TW + 2  # physical columns j0 - 1 .. j0 + 16
    quads = (cols + 3) // 4
    rows = th + 2
    o = []
    w = o.append
    w(f"// nearest x2 + 3x3, pad 1, stride 1, input channels divisible by 4: {2 * th} x {2 * TW} output tile.")
    prologue(w, name, th, "params.in_height")
    w(f"    let i0 = i32((tile / params.tiles_x) * {th}u);")
    w(f"    let j0 = i32((tile % params.tiles_x) * {TW}u);")
    w("    let cin = params.in_channels;")
    w("    let h = i32(params.in_height);")
    w("    let wd = i32(params.in_width);")
    w("    let half = lane & 1u;")
    w("    // Physical row / column p of the padded map: reflect pad 1 after the x2 repeats the")
    w("    // edge pixel (clamp); zero pad reads nothing (-1).")
    for m in range(quads):
        w(f"    var pc{m} = j0 - 1 + {4 * m} + i32(lane >> 1u);")
        w(f"    pc{m} = select(select(-1, clamp(pc{m}, 0, wd - 1), params.reflect != 0u), pc{m}, pc{m} >= 0 && pc{m} < wd);")
    w("    let chunks = (cin + 7u) / 8u;")
    w(f"    var acc: array<f32, {4 * th * TW}>;")
    w("    for (var chunk = 0u; chunk < chunks; chunk++) {")
    w("        let okc = chunk * 8u + half * 4u < cin;")
    if pre:
        pre_quad(w, "chunk * 8u + half * 4u", "        ")
    for m in range(rows):
        w(f"        var pr{m} = i0 - 1 + {m};")
        w(f"        pr{m} = select(select(-1, clamp(pr{m}, 0, h - 1), params.reflect != 0u), pr{m}, pr{m} >= 0 && pr{m} < h);")
        for q in range(quads):
            v = f"x4[select(0u, u32(pr{m} * wd + pc{q}) * (cin / 4u) + chunk * 2u + half, okc && pr{m} >= 0 && pc{q} >= 0)]"
            if pre:
                v = f"max({v} * pre_scale + pre_shift, vec4<f32>(0.0))"
            w(f"        let q{m}_{q} = select(vec4<f32>(0.0), {v}, okc && pr{m} >= 0 && pc{q} >= 0);")
    for a in range(2):
        for b in range(2):
            for t in range(2):
                for u in range(2):
                    tap = ((a * 2 + b) * 4) + t * 2 + u
                    w("        {")
                    w(f"            let wi = ((((block * 16u + {tap}u) * chunks + chunk) * 8u + lane) * 2u);")
                    w("            let wa = weights[wi];")
                    w("            let wb = weights[wi + 1u];")
                    comps = [f"wa.{x}" for x in "xyzw"] + [f"wb.{x}" for x in "xyzw"]
                    for r in range(th):
                        m = r + a + t  # loaded row index: physical row i0 + r + a - 1 + t
                        for c in range(TW):
                            l = c + b + u  # loaded column index
                            acc = f"acc[{((a * 2 + b) * th + r) * TW + c}]"
                            expr = acc
                            for i in range(8):
                                bc = f"subgroupBroadcast(q{m}_{l // 4}.{'xyzw'[i % 4]}, {(l % 4) * 2 + i // 4}u)"
                                expr = f"fma({bc}, {comps[i]}, {expr})"
                            w(f"            {acc} = {expr};")
                    w("        }")
    w("    }")
    # Output row 2 (i0 + r) + a, column 2 j0 + t: phase (a, t % 2), physical column t / 2.
    w("    let x0 = u32(2 * j0);")
    w("    let n = u32(2 * (wd - j0));")
    epilogue_quads(
        w,
        [
            (f"u32(2 * (i0 + {r}) + {a})", f"i0 + {r} < h", "x0", "n",
             [f"acc[{((a * 2 + t % 2) * th + r) * TW + t // 2}]" for t in range(2 * TW)])
            for a in range(2)
            for r in range(th)
        ],
        "block",
        stats="tile",
    )
    w("}")
    return name, "\n".join(o)


def scalar_arrays(text):
    """Each accumulator array of an entry (`var acc: array<f32, N>;`, only ever indexed by
    literals) as N scalar variables acc_0 .. acc_N-1. Same code, but naga and lavapipe
    compile it much faster: contract2 in 0.85 s instead of 2.0 s (cached NIR), and it runs
    a little faster."""
    for name, n in re.findall(r"var (\w+): array<f32, (\d+)>;", text):
        decl = "\n".join(f"    var {name}_{i} = 0.0;" for i in range(int(n)))
        text = text.replace(f"    var {name}: array<f32, {n}>;", decl)
        text = re.sub(rf"\b{name}\[(\d+)\]", rf"{name}_\1", text)
        assert not re.search(rf"\b{name}\[", text), f"{name} indexed by a variable"
    return text


def main():
    out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "shaders", "texture", "conv2d_colanes_unrolled.wgsl")
    def add(e):
        # Markers: the GPU module of an entry holds the prelude and that entry only
        # (gpu::Gpu::pipeline), so no process parses all of this file's entries.
        parts.append(f"// ENTRY {e[0]}\n{scalar_arrays(e[1])}\n// END ENTRY")

    parts = [
        "// GENERATED by tools/gen_colanes.py: do not edit; edit the script and run it.",
        "// The co-lanes conv of conv2d_colanes.wgsl (same bindings, weight layout and output contract:",
        "// y = activation(conv(pad(upsample?(x))) + bias)), one entry point per (k, stride) with the",
        "// loops inside a (chunk, ky) step unrolled so every register index is a literal. Entry",
        "// conv2d_colanes_k{K}s{S}[c{L}][o4]_forward; a c{L} entry needs in_channels <= L, an o4 entry",
        "// out_channels <= 4 (tile TH x 32, lanes 4-7 on its right half); others tile TH x 16.",
    ]
    for k, s, th, lanes in SHAPES:
        if (k, s, lanes) == (9, 1, 3):
            add(entry_slide_c3(k, SLIDE_TH))
        else:
            add(entry(k, s, th, lanes))
    for k, s, th, lanes in SPLIT:
        add(entry(k, s, th, lanes, split=True))
    parts.append("// The same input as vec4s (entries ..v4: in_channels divisible by 4): one storage load")
    parts.append("// per lane fetches 4 channels, so a row of 8-channel chunks takes a quarter of the loads.")
    parts.append("@group(0) @binding(1) var<storage, read> x4: array<vec4<f32>>; // [H, W, Cin / 4]")
    for k, s, th, lanes in V4:
        if (k, s) in ROWS:
            add(entry_rows(k, s, ROWS[(k, s)]))
        else:
            add(entry(k, s, th, lanes, v4=True))
    for k, s, th, lanes in SPLIT:
        add(entry(k, s, th, lanes, split=True, v4=True))
    add(entry_rows(3, 2, PAIR_TH, pair=True))
    parts.append("// The entries ..p2w_, up3v4 and cilanes (and their ..nr_ twins) also write, when")
    parts.append("// params.stats is 1, each tile's norm statistics of every output channel: [tiles, Cout]")
    parts.append("// (mean, M2, n, 0), combined by instance_norm_forward_finish_tiles, so the norm that")
    parts.append("// follows them skips its statistics read.")
    parts.append("@group(0) @binding(6) var<storage, read_write> stats_out: array<vec4<f32>>;")
    parts.append("// The output as vec4s, for entries storing 4 channels per lane (epilogue_quads; outputs a")
    parts.append("// multiple of 8 channels).")
    parts.append("@group(0) @binding(4) var<storage, read_write> y4: array<vec4<f32>>; // [OH, OW, Cout / 4]")
    add(entry_wy(WY_BANDS))
    parts.append("// Bias, activation of a quad (the depthwise entries).")
    parts.append("fn activate4(v: vec4<f32>) -> vec4<f32> {")
    parts.append("    let a = params.activation;")
    parts.append("    return vec4<f32>(activate(v.x, a), activate(v.y, a), activate(v.z, a), activate(v.w, a));")
    parts.append("}")
    add(entry_dw(1))
    add(entry_dw(2))
    add(entry_dw_backward_s2())
    add(entry_flat1(FLAT_PX))
    add(entry_flat1(FLAT_PX, pair=True))
    add(entry_up())
    add(entry_cilanes(9, CILANES_TH, 3))
    add(entry_cilanes(9, CILANES_TH, 3, v4=True))
    parts.append("// The producer's instance norm + ReLU folded into the loads (entries ..nr_): its")
    parts.append("// [C] (scale, shift) pairs, as instance_norm_forward_finish writes them.")
    parts.append("@group(0) @binding(5) var<storage, read> pre: array<vec2<f32>>;")
    add(entry_wy(WY_BANDS, pre=True))
    add(entry_up(pre=True))
    add(entry_cilanes(9, CILANES_TH, 3, pre=True))
    add(entry_cilanes(9, CILANES_TH, 3, pre=True, v4=True))
    text = "\n".join(parts) + "\n"
    if "--check" in sys.argv:
        sys.exit(0 if open(out).read() == text else 1)
    with open(out, "w") as f:
        f.write(text)


if __name__ == "__main__":
    main()
