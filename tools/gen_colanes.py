#!/usr/bin/env python3
"""Writes shaders/texture/conv2d_colanes_unrolled.wgsl: the co-lanes conv (conv2d_colanes.wgsl)
specialized per kernel size and stride, with every loop inside one (chunk, ky) step unrolled.

Why generated: on lavapipe a private array indexed by a loop variable compiles to per-lane
gathers and scatters, and the generic kernel's accumulator tile `acc[r * TW + c]` and row
buffer `row[c * s + kx]` are indexed that way. With k and s known, the rows, taps along x and
pixels of the tile are constants, every index is a literal, and the tile lives in registers
(2.3-2.6x faster on the transformer's 3x3 layers, measured interleaved in one process). WGSL
has no macros or const generics, hence this script. Run it after editing it:

  python3 tools/gen_colanes.py        (tests/style_kernels.rs checks the file is current)
"""
import os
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
TW = 16  # output columns per tile, as the generic kernel


def entry(k, s, th, lanes):
    name = f"conv2d_colanes_k{k}s{s}" + ("" if lanes == 8 else f"c{lanes}") + "_forward"
    row = s * (TW - 1) + k
    o = []
    w = o.append
    w(f"// k {k}, stride {s}, {th} x {TW} output tile, input channels {'< ' + str(lanes + 1) if lanes < 8 else 'any'}.")
    w("@compute @workgroup_size(8)")
    w(f"fn {name}(")
    w("    @builtin(workgroup_id) wid: vec3<u32>,")
    w("    @builtin(num_workgroups) nwg: vec3<u32>,")
    w("    @builtin(subgroup_invocation_id) lane: u32,")
    w(") {")
    w("    let group = wid.x + wid.y * nwg.x;")
    w(f"    let tiles_y = (params.out_height + {th - 1}u) / {th}u;")
    w("    if (group >= params.tiles_x * tiles_y * params.co_blocks) {")
    w("        return;")
    w("    }")
    w("    let block = group % params.co_blocks;")
    w("    let tile = group / params.co_blocks;")
    w(f"    let oy0 = (tile / params.tiles_x) * {th}u;")
    w(f"    let ox0 = (tile % params.tiles_x) * {TW}u;")
    w("    let cin = params.in_channels;")
    w("    let hl = logical_height();")
    w("    let wl = logical_width();")
    w("    let pad_top = i32(params.pad_top);")
    w("    // Rows and columns past the map's end compute on the last ones and are not written.")
    w("    let last_oy = params.out_height - 1u;")
    w(f"    let last_col = i32(params.out_width - 1u) * {s} + {k - 1};")
    for l in range(row):
        w(f"    let col{l} = source_index(min(i32(ox0 * {s}u) + {l}, last_col) - i32(params.pad_left), wl);")
    w("    let chunks = (cin + 7u) / 8u;")
    w(f"    var acc: array<f32, {th * TW}>;")
    w("    for (var chunk = 0u; chunk < chunks; chunk++) {")
    w("        let ci = chunk * 8u + lane;")
    w("        let ci_ok = ci < cin;")
    w(f"        for (var ky = 0u; ky < {k}u; ky++) {{")
    w(f"            let wbase = (((block * {k}u + ky) * {k}u) * chunks + chunk) * 8u + lane;")
    for kx in range(k):
        w(f"            let wa{kx} = weights[(wbase + {kx}u * chunks * 8u) * 2u];")
        if lanes > 4:
            w(f"            let wb{kx} = weights[(wbase + {kx}u * chunks * 8u) * 2u + 1u];")
    for r in range(th):
        w("            {")
        w(f"                let iy = source_index(i32(min(oy0 + {r}u, last_oy) * {s}u + ky) - pad_top, hl);")
        w("                let ok = ci_ok && iy >= 0;")
        w("                let row_base = iy * i32(params.in_width);")
        for l in range(row):
            w(f"                let v{l} = select(0.0, x[select(0u, u32(row_base + col{l}) * cin + ci, ok && col{l} >= 0)], ok && col{l} >= 0);")
        for kx in range(k):
            for c in range(TW):
                a = f"acc[{r * TW + c}]"
                v = f"v{c * s + kx}"
                expr = a
                comps = [f"wa{kx}.{x}" for x in "xyzw"] + [f"wb{kx}.{x}" for x in "xyzw"]
                for i in range(lanes):
                    expr = f"fma(subgroupBroadcast({v}, {i}u), {comps[i]}, {expr})"
                w(f"                {a} = {expr};")
        w("            }")
    w("        }")
    w("    }")
    w("    let co = block * 8u + lane;")
    w("    if (co < params.out_channels) {")
    w("        let b = bias[co];")
    w("        let rows = min(" + f"{th}u, params.out_height - oy0);")
    w(f"        let cols_n = min({TW}u, params.out_width - ox0);")
    for r in range(th):
        for c in range(TW):
            w(f"        if ({r}u < rows && {c}u < cols_n) {{")
            w(f"            y[((oy0 + {r}u) * params.out_width + ox0 + {c}u) * params.out_channels + co] = activate(acc[{r * TW + c}] + b, params.activation);")
            w("        }")
    w("    }")
    w("}")
    return name, "\n".join(o)


def main():
    out = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "shaders", "texture", "conv2d_colanes_unrolled.wgsl")
    parts = [
        "// GENERATED by tools/gen_colanes.py: do not edit; edit the script and run it.",
        "// The co-lanes conv of conv2d_colanes.wgsl (same bindings, weight layout and output contract:",
        "// y = activation(conv(pad(upsample?(x))) + bias)), one entry point per (k, stride) with the",
        "// loops inside a (chunk, ky) step unrolled so every register index is a literal. Entry",
        "// conv2d_colanes_k{K}s{S}[c{L}]_forward; a c{L} entry needs in_channels <= L. Tile: TH x 16.",
    ]
    for k, s, th, lanes in SHAPES:
        parts.append(entry(k, s, th, lanes)[1])
    text = "\n".join(parts) + "\n"
    if "--check" in sys.argv:
        sys.exit(0 if open(out).read() == text else 1)
    with open(out, "w") as f:
        f.write(text)


if __name__ == "__main__":
    main()
