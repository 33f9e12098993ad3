//! The unrolled co-lanes convs: the entry table, its tile constants, and each entry's WGSL,
//! generated from them the first time a device dispatches that entry (`Entry::kernel`).
//! Dispatch code (conv2d.rs, conv2d_backward.rs) picks entries and sizes its grids from this
//! table; nothing here touches a device.
//!
//! Why generated: on lavapipe a private array indexed by a loop variable compiles to per-lane
//! gathers and scatters, and the generic kernel's (conv2d_colanes.wgsl) accumulator tile
//! `acc[r * TW + c]` and row buffer `row[c * s + kx]` are indexed that way. With the kernel
//! size and stride known, the rows, taps along x and pixels of the tile are constants, every
//! index is a literal, and the tile lives in registers (2.3-2.6x faster on the transformer's
//! 3x3 layers, measured interleaved in one process). WGSL has no macros or const generics.
//!
//! Why at first use: all entries together are 7.85 MB of WGSL. Each entry is a module of its
//! own (the generic co-lanes kernel's bindings and helpers, the shared declarations below, and
//! that one entry), generated in milliseconds when first dispatched, so a run builds and parses
//! only the entries it uses and the binary carries no WGSL text of them. Native only: in
//! browsers the variant is unavailable (`ConvVariant::available`), and wasm32 builds hand out
//! the generic kernel instead (the generator is not linked there).
//!
//! Every entry keeps the generic kernel's bindings, weight layout and output contract
//! (`y = activation(conv(pad(upsample?(x))) + bias)`); tests/style_kernels.rs forces each
//! against the CPU reference through `ConvVariant::CoLanesUnrolled`.

use std::fmt::Write;
use std::sync::OnceLock;

use crate::gpu::Kernel;

/// Output columns per tile, as the generic kernel.
const TW: u32 = 16;
/// Tile rows of the lanes-are-input-channels entries (`conv2d_cilanes_*`; 16 columns).
/// expand3 (384^2, 8 -> 3, v4 loads): 8 rows 15.5 ms, 12 14.5, 16 14.0, 24 14.0; each step of
/// 4-8 rows adds about 1 s of compile. Its scalar loads are a third of its time.
const CILANES_ROWS: u32 = 16;
/// Tile rows of the 9x9 RGB-input entry whose input rows slide (`conv2d_colanes_k9s1c3`).
const SLIDE_ROWS: u32 = 4;
/// Tile rows of the 3x3 stride-2 entry computing two 8-channel blocks per lane. 8 rows:
/// contract2 4.6 -> 4.4 ms, contract3 3.4 -> 3.2 ms, but 1.3 s more compile; not kept.
const PAIR_ROWS: u32 = 4;
/// Physical input rows of a nearest x2 + 3x3 tile (`conv2d_colanes_up3v4*`; 2x as many
/// output rows, 32 output columns).
const UP_ROWS: u32 = 4;
/// Bands of 2 output rows per tile of the Winograd-along-y 3x3 stride-1 pair entry
/// (`conv2d_colanes_k3s1v4p2w*`). Residual conv 96^2 32 -> 32: 1 band 4.1 ms, 2 3.45, 3 3.3,
/// 4 3.23, the direct 4-row pair 4.1; 4 bands cost 1.3 s more compile than 2, 3 bands 0.5 s.
const WY_BANDS: u32 = 3;
/// Output rows and columns of a depthwise tile (`depthwise_colanes_k3s*`, and the stride-2
/// input gradient's tiles of the padded grid).
const DW_TILE: [u32; 2] = [4, 8];
/// Pixels of a flat 1x1 tile (`conv2d_colanes_k1s1v4f*`).
const FLAT_PIXELS: u32 = 32;

/// What an entry computes, and the shape its WGSL is generated for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Shape {
    /// k x k at stride s over a `rows` x 16 tile (x 32 with `split`). `lanes` < 8 is for
    /// inputs of fewer than 8 channels (RGB): lanes past it hold zeros, so their FMAs are
    /// skipped, and the row loads flat. `split` (outputs <= 4): lanes 0-3 and 4-7 take output
    /// channels 0-3 of two 16-column halves, so 6 of 8 lanes work instead of 3. `v4`: input
    /// quads (in_channels divisible by 4).
    Direct {
        k: u32,
        s: u32,
        rows: u32,
        lanes: u32,
        split: bool,
        v4: bool,
    },
    /// Direct 9x9 RGB with its rows in flight sliding down one row per ky.
    SlideC3 { k: u32, rows: u32 },
    /// Input quads, each input row loaded once per chunk; `pair`: two 8-channel blocks per lane.
    RowsOnce { k: u32, s: u32, rows: u32, pair: bool },
    /// 3x3 stride-1 pair with Winograd F(2, 3) along y; `pre`: the producer's norm on load.
    Winograd { bands: u32, pre: bool },
    /// Depthwise 3x3 at stride s on channel quads.
    Depthwise { s: u32 },
    /// The input gradient of a depthwise 3x3 at stride 2.
    DepthwiseBackwardS2,
    /// 1x1 over flat tiles of `FLAT_PIXELS` pixels.
    Flat1x1 { pair: bool },
    /// Nearest x2 then 3x3, pad 1.
    Up3 { pre: bool },
    /// Lanes = input channels, at most `outs` outputs.
    CiLanes {
        k: u32,
        rows: u32,
        outs: u32,
        pre: bool,
        v4: bool,
    },
}

/// One generated entry point: its name, its shape, and its kernels (weights in a uniform or a
/// storage binding), made on first use.
pub struct Entry {
    pub name: &'static str,
    shape: Shape,
    kernels: [OnceLock<Kernel>; 2],
}

impl std::fmt::Debug for Entry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.name)
    }
}

impl Entry {
    const fn new(name: &'static str, shape: Shape) -> Entry {
        Entry {
            name,
            shape,
            kernels: [OnceLock::new(), OnceLock::new()],
        }
    }

    /// Output rows and columns of one workgroup's tile (`UP_ROWS` physical input rows for x2
    /// + 3x3; the flat 1x1 entries take `FLAT_PIXELS` pixels of the map as one row).
    pub fn tile(&self) -> [u32; 2] {
        match self.shape {
            Shape::Direct { rows, split, .. } => [rows, if split { 2 * TW } else { TW }],
            Shape::SlideC3 { rows, .. } | Shape::RowsOnce { rows, .. } | Shape::CiLanes { rows, .. } => {
                [rows, TW]
            }
            Shape::Winograd { bands, .. } => [2 * bands, TW],
            Shape::Depthwise { .. } | Shape::DepthwiseBackwardS2 => DW_TILE,
            Shape::Flat1x1 { .. } => [1, FLAT_PIXELS],
            Shape::Up3 { .. } => [UP_ROWS, TW],
        }
    }

    /// Output channels per workgroup: 16 for the entries with two 8-channel blocks per lane.
    pub fn block(&self) -> u32 {
        match self.shape {
            Shape::RowsOnce { pair: true, .. } | Shape::Winograd { .. } | Shape::Flat1x1 { pair: true } => 16,
            _ => 8,
        }
    }

    /// Whether the entry has the `stats_out` binding (each tile's norm statistics of every
    /// output channel, when params.stats is 1).
    pub fn writes_stats(&self) -> bool {
        matches!(
            self.shape,
            Shape::Winograd { .. } | Shape::Up3 { .. } | Shape::CiLanes { .. }
        )
    }

    /// The twin that applies the producer's norm + ReLU as it loads (`..nr_`), if any.
    pub fn normed(&'static self) -> Option<&'static Entry> {
        let want = match self.shape {
            Shape::Winograd { bands, pre: false } => Shape::Winograd { bands, pre: true },
            Shape::Up3 { pre: false } => Shape::Up3 { pre: true },
            Shape::CiLanes {
                k,
                rows,
                outs,
                pre: false,
                v4,
            } => Shape::CiLanes {
                k,
                rows,
                outs,
                pre: true,
                v4,
            },
            _ => return None,
        };
        entries().find(|e| e.shape == want)
    }

    /// The kernel holding this entry, with the generic co-lanes kernel's weights binding
    /// (uniform, 64 KiB, or storage) and its helpers: generated on the first call.
    pub fn kernel(&'static self, uniform: bool) -> &'static Kernel {
        let generic = if uniform {
            &super::conv2d::CONV2D_COLANES_UNIFORM_KERNEL
        } else {
            &super::conv2d::CONV2D_COLANES_STORAGE_KERNEL
        };
        if cfg!(target_arch = "wasm32") {
            // Never dispatched in browsers (`ConvVariant::available`); the generator is not
            // linked there.
            return generic;
        }
        self.kernels[uniform as usize].get_or_init(|| Kernel {
            // Unique per entry: the device caches one module per kernel name.
            name: format!(
                "{}:{}",
                generic.name.replace("colanes", "colanes_unrolled"),
                self.name
            )
            .leak(),
            source: module_source(generic.source, self).leak(),
            workgroup_size: 8,
        })
    }
}

/// Direct entries.
pub static K1S1: Entry = Entry::new("conv2d_colanes_k1s1_forward", direct(1, 1, 8, 8));
pub static K3S1: Entry = Entry::new("conv2d_colanes_k3s1_forward", direct(3, 1, 4, 8));
pub static K3S2: Entry = Entry::new("conv2d_colanes_k3s2_forward", direct(3, 2, 4, 8));
pub static K3S2C3: Entry = Entry::new("conv2d_colanes_k3s2c3_forward", direct(3, 2, 4, 3));
pub static K9S1: Entry = Entry::new("conv2d_colanes_k9s1_forward", direct(9, 1, 2, 8));
pub static K9S1C3: Entry = Entry::new(
    "conv2d_colanes_k9s1c3_forward",
    Shape::SlideC3 {
        k: 9,
        rows: SLIDE_ROWS,
    },
);
pub static K9S1O4: Entry = Entry::new(
    "conv2d_colanes_k9s1o4_forward",
    Shape::Direct {
        k: 9,
        s: 1,
        rows: 2,
        lanes: 8,
        split: true,
        v4: false,
    },
);
/// Input quads.
pub static K1S1V4: Entry = Entry::new(
    "conv2d_colanes_k1s1v4_forward",
    Shape::Direct {
        k: 1,
        s: 1,
        rows: 8,
        lanes: 8,
        split: false,
        v4: true,
    },
);
pub static K3S1V4: Entry = Entry::new(
    "conv2d_colanes_k3s1v4_forward",
    Shape::RowsOnce {
        k: 3,
        s: 1,
        rows: 8,
        pair: false,
    },
);
pub static K3S2V4: Entry = Entry::new(
    "conv2d_colanes_k3s2v4_forward",
    Shape::RowsOnce {
        k: 3,
        s: 2,
        rows: 4,
        pair: false,
    },
);
pub static K9S1V4: Entry = Entry::new(
    "conv2d_colanes_k9s1v4_forward",
    Shape::Direct {
        k: 9,
        s: 1,
        rows: 2,
        lanes: 8,
        split: false,
        v4: true,
    },
);
pub static K9S1O4V4: Entry = Entry::new(
    "conv2d_colanes_k9s1o4v4_forward",
    Shape::Direct {
        k: 9,
        s: 1,
        rows: 2,
        lanes: 8,
        split: true,
        v4: true,
    },
);
pub static K3S2V4P2: Entry = Entry::new(
    "conv2d_colanes_k3s2v4p2_forward",
    Shape::RowsOnce {
        k: 3,
        s: 2,
        rows: PAIR_ROWS,
        pair: true,
    },
);
pub static K3S1V4P2W: Entry = Entry::new(
    "conv2d_colanes_k3s1v4p2w_forward",
    Shape::Winograd {
        bands: WY_BANDS,
        pre: false,
    },
);
pub static DEPTHWISE_K3S1: Entry = Entry::new("depthwise_colanes_k3s1_forward", Shape::Depthwise { s: 1 });
pub static DEPTHWISE_K3S2: Entry = Entry::new("depthwise_colanes_k3s2_forward", Shape::Depthwise { s: 2 });
pub static DEPTHWISE_BACKWARD_K3S2: Entry =
    Entry::new("depthwise_colanes_backward_k3s2", Shape::DepthwiseBackwardS2);
pub static K1S1V4F: Entry = Entry::new("conv2d_colanes_k1s1v4f_forward", Shape::Flat1x1 { pair: false });
pub static K1S1V4FP2: Entry = Entry::new("conv2d_colanes_k1s1v4fp2_forward", Shape::Flat1x1 { pair: true });
pub static UP3V4: Entry = Entry::new("conv2d_colanes_up3v4_forward", Shape::Up3 { pre: false });
pub static CILANES_K9S1O3: Entry = Entry::new("conv2d_cilanes_k9s1o3_forward", cilanes(false, false));
pub static CILANES_K9S1O3V4: Entry = Entry::new("conv2d_cilanes_k9s1o3v4_forward", cilanes(false, true));
/// The `..nr_` twins (`Entry::normed`).
static K3S1V4P2WNR: Entry = Entry::new(
    "conv2d_colanes_k3s1v4p2wnr_forward",
    Shape::Winograd {
        bands: WY_BANDS,
        pre: true,
    },
);
static UP3V4NR: Entry = Entry::new("conv2d_colanes_up3v4nr_forward", Shape::Up3 { pre: true });
static CILANES_K9S1O3NR: Entry = Entry::new("conv2d_cilanes_k9s1o3nr_forward", cilanes(true, false));
static CILANES_K9S1O3V4NR: Entry = Entry::new("conv2d_cilanes_k9s1o3v4nr_forward", cilanes(true, true));

const fn direct(k: u32, s: u32, rows: u32, lanes: u32) -> Shape {
    Shape::Direct {
        k,
        s,
        rows,
        lanes,
        split: false,
        v4: false,
    }
}

const fn cilanes(pre: bool, v4: bool) -> Shape {
    Shape::CiLanes {
        k: 9,
        rows: CILANES_ROWS,
        outs: 3,
        pre,
        v4,
    }
}

/// Every entry, in the order of their modules' text.
pub fn entries() -> impl Iterator<Item = &'static Entry> {
    PARTS.iter().filter_map(|p| match p {
        Part::Entry(e) => Some(*e),
        Part::Text(_) => None,
    })
}

/// A module's text after the generic kernel: declarations every entry's module holds, and the
/// entries, of which a module holds one.
enum Part {
    Text(&'static str),
    Entry(&'static Entry),
}

static PARTS: [Part; 51] = [
    Part::Text("// Generated by src/texture/conv2d_colanes_unrolled.rs at first use: edit that."),
    Part::Text(
        "// The co-lanes conv of conv2d_colanes.wgsl (same bindings, weight layout and output contract:",
    ),
    Part::Text(
        "// y = activation(conv(pad(upsample?(x))) + bias)), one entry point per (k, stride) with the",
    ),
    Part::Text("// loops inside a (chunk, ky) step unrolled so every register index is a literal. Entry"),
    Part::Text(
        "// conv2d_colanes_k{K}s{S}[c{L}][o4]_forward; a c{L} entry needs in_channels <= L, an o4 entry",
    ),
    Part::Text("// out_channels <= 4 (tile TH x 32, lanes 4-7 on its right half); others tile TH x 16."),
    Part::Entry(&K1S1),
    Part::Entry(&K3S1),
    Part::Entry(&K3S2),
    Part::Entry(&K3S2C3),
    Part::Entry(&K9S1),
    Part::Entry(&K9S1C3),
    Part::Entry(&K9S1O4),
    Part::Text("// The same input as vec4s (entries ..v4: in_channels divisible by 4): one storage load"),
    Part::Text("// per lane fetches 4 channels, so a row of 8-channel chunks takes a quarter of the loads."),
    Part::Text("@group(0) @binding(1) var<storage, read> x4: array<vec4<f32>>; // [H, W, Cin / 4]"),
    Part::Entry(&K1S1V4),
    Part::Entry(&K3S1V4),
    Part::Entry(&K3S2V4),
    Part::Entry(&K9S1V4),
    Part::Entry(&K9S1O4V4),
    Part::Entry(&K3S2V4P2),
    Part::Text("// The entries ..p2w_, up3v4 and cilanes (and their ..nr_ twins) also write, when"),
    Part::Text("// params.stats is 1, each tile's norm statistics of every output channel: [tiles, Cout]"),
    Part::Text("// (mean, M2, n, 0), combined by instance_norm_forward_finish_tiles, so the norm that"),
    Part::Text("// follows them skips its statistics read."),
    Part::Text("@group(0) @binding(6) var<storage, read_write> stats_out: array<vec4<f32>>;"),
    Part::Text("// The output as vec4s, for entries storing 4 channels per lane (epilogue_quads; outputs a"),
    Part::Text("// multiple of 8 channels)."),
    Part::Text("@group(0) @binding(4) var<storage, read_write> y4: array<vec4<f32>>; // [OH, OW, Cout / 4]"),
    Part::Entry(&K3S1V4P2W),
    Part::Text("// Bias, activation of a quad (the depthwise entries)."),
    Part::Text("fn activate4(v: vec4<f32>) -> vec4<f32> {"),
    Part::Text("    let a = params.activation;"),
    Part::Text(
        "    return vec4<f32>(activate(v.x, a), activate(v.y, a), activate(v.z, a), activate(v.w, a));",
    ),
    Part::Text("}"),
    Part::Entry(&DEPTHWISE_K3S1),
    Part::Entry(&DEPTHWISE_K3S2),
    Part::Entry(&DEPTHWISE_BACKWARD_K3S2),
    Part::Entry(&K1S1V4F),
    Part::Entry(&K1S1V4FP2),
    Part::Entry(&UP3V4),
    Part::Entry(&CILANES_K9S1O3),
    Part::Entry(&CILANES_K9S1O3V4),
    Part::Text("// The producer's instance norm + ReLU folded into the loads (entries ..nr_): its"),
    Part::Text("// [C] (scale, shift) pairs, as instance_norm_forward_finish writes them."),
    Part::Text("@group(0) @binding(5) var<storage, read> pre: array<vec2<f32>>;"),
    Part::Entry(&K3S1V4P2WNR),
    Part::Entry(&UP3V4NR),
    Part::Entry(&CILANES_K9S1O3NR),
    Part::Entry(&CILANES_K9S1O3V4NR),
];

/// The WGSL module of one entry: `generic` (the generic co-lanes kernel: its bindings,
/// helpers and entry), then every shared declaration of `PARTS` and this entry, in order.
pub fn module_source(generic: &str, entry: &Entry) -> String {
    let mut out = String::with_capacity(generic.len() + (1 << 18));
    out.push_str(generic);
    for part in &PARTS {
        match part {
            Part::Text(t) => {
                out.push_str(t);
                out.push('\n');
            }
            Part::Entry(e) if e.name == entry.name => write_entry(&mut out, e),
            Part::Entry(_) => {}
        }
    }
    out
}

fn write_entry(o: &mut String, e: &Entry) {
    let name = e.name;
    match e.shape {
        Shape::Direct {
            k,
            s,
            rows,
            lanes,
            split,
            v4,
        } => direct_entry(o, name, k, s, rows, lanes, split, v4),
        Shape::SlideC3 { k, rows } => slide_c3_entry(o, name, k, rows),
        Shape::RowsOnce { k, s, rows, pair } => rows_entry(o, name, k, s, rows, pair),
        Shape::Winograd { bands, pre } => winograd_entry(o, name, bands, pre),
        Shape::Depthwise { s } => depthwise_entry(o, name, s),
        Shape::DepthwiseBackwardS2 => depthwise_backward_s2_entry(o, name),
        Shape::Flat1x1 { pair } => flat1_entry(o, name, FLAT_PIXELS, pair),
        Shape::Up3 { pre } => up3_entry(o, name, UP_ROWS, pre),
        Shape::CiLanes {
            k,
            rows,
            outs,
            pre,
            v4,
        } => cilanes_entry(o, name, k, rows, outs, pre, v4),
    }
}

// ---- The generator. Each function writes one entry's WGSL, a line per `w!`. ----

/// Appends one formatted line.
macro_rules! w {
    ($o:expr, $($arg:tt)*) => {{
        let _ = writeln!($o, $($arg)*);
    }};
}

const XYZW: [&str; 4] = ["x", "y", "z", "w"];

/// A row of accumulators for an epilogue: (output row, row valid, first column, valid
/// columns, the accumulators of consecutive columns), all WGSL expressions.
type OutRow = (String, String, String, String, Vec<String>);

/// `n` scalar accumulators `name_0 .. name_{n-1}`: the same code as an `array<f32, n>`
/// indexed by literals, but naga and lavapipe compile it much faster (contract2 in 0.85 s
/// instead of 2.0 s, cached NIR), and it runs a little faster.
fn scalars(o: &mut String, name: &str, n: u32) {
    for i in 0..n {
        w!(o, "    var {name}_{i} = 0.0;");
    }
}

/// The broadcast of component `i` (0..8) of input quad column `l` of row quads `q`: lane
/// 2p + h holds channels 4h..4h+3 of column 4m + p in `{q}{m}`.
fn quad_bcast(q: &str, l: u32, i: u32) -> String {
    format!(
        "subgroupBroadcast({q}{}.{}, {}u)",
        l / 4,
        XYZW[(i % 4) as usize],
        (l % 4) * 2 + i / 4
    )
}

/// An entry's signature and the tile its 8-lane workgroup takes: `group`, returning past the
/// last tile of `th` rows over `height` (the output's, or the input's for x2 + 3x3); with
/// `block`, also `block` (the output-channel block, as that expression) and `tile`.
fn prologue(o: &mut String, name: &str, th: u32, height: &str, block: Option<&str>) {
    w!(o, "@compute @workgroup_size(8)");
    w!(o, "fn {name}(");
    w!(o, "    @builtin(workgroup_id) wid: vec3<u32>,");
    w!(o, "    @builtin(num_workgroups) nwg: vec3<u32>,");
    w!(o, "    @builtin(subgroup_invocation_id) lane: u32,");
    w!(o, ") {{");
    w!(o, "    let group = wid.x + wid.y * nwg.x;");
    w!(o, "    let tiles_y = ({height} + {}u) / {th}u;", th - 1);
    let Some(block) = block else {
        w!(o, "    if (group >= params.tiles_x * tiles_y) {{");
        w!(o, "        return;");
        w!(o, "    }}");
        return;
    };
    w!(
        o,
        "    if (group >= params.tiles_x * tiles_y * params.co_blocks) {{"
    );
    w!(o, "        return;");
    w!(o, "    }}");
    w!(o, "    let block = {block};");
    w!(o, "    let tile = group / params.co_blocks;");
}

const OUT_HEIGHT: &str = "params.out_height";
const BLOCK: &str = "group % params.co_blocks";

/// Rows of `th` x 16 accumulators `acc_{r * 16 + c}` at output row oy0 + r.
fn tile_rows(acc: &str, th: u32) -> Vec<OutRow> {
    (0..th)
        .map(|r| {
            (
                format!("oy0 + {r}u"),
                format!("{r}u < rows"),
                "ox0".to_string(),
                "cols_here".to_string(),
                (0..TW).map(|c| format!("{acc}_{}", r * TW + c)).collect(),
            )
        })
        .collect()
}

/// The direct entry: k x k at stride s, every loop inside one (chunk, ky) step unrolled.
#[allow(clippy::too_many_arguments)]
fn direct_entry(o: &mut String, name: &str, k: u32, s: u32, th: u32, lanes: u32, split: bool, v4: bool) {
    let row = s * (TW - 1) + k;
    // Columns loaded per row: a split tile is two 16-column halves side by side.
    let loaded = row + if split { s * TW } else { 0 };
    let tw = if split { 2 * TW } else { TW };
    let wlane = if split { "(lane & 3u)" } else { "lane" };
    // Inputs of <= 3 channels load the row flat: element e = 3 l + c (padded column l,
    // channel c) on lane e % 8 of f{e / 8}, a third of the loads of one column per load.
    let flat = lanes == 3;
    let flats = (loaded * 3).div_ceil(8);
    let bcast = |l: u32, i: u32| -> String {
        if flat {
            format!("subgroupBroadcast(f{}, {}u)", (3 * l + i) / 8, (3 * l + i) % 8)
        } else if v4 {
            quad_bcast("q", l, i)
        } else {
            format!("subgroupBroadcast(v{l}, {i}u)")
        }
    };
    let cin = if lanes < 8 {
        format!("< {}", lanes + 1)
    } else {
        "any".to_string()
    };
    w!(
        o,
        "// k {k}, stride {s}, {th} x {TW} output tile, input channels {cin}."
    );
    prologue(o, name, th, OUT_HEIGHT, Some(BLOCK));
    w!(o, "    let oy0 = (tile / params.tiles_x) * {th}u;");
    w!(o, "    let ox0 = (tile % params.tiles_x) * {tw}u;");
    if split {
        w!(o, "    // Lanes 4-7 take the right half of the tile.");
        w!(o, "    let right = lane >= 4u;");
    }
    w!(o, "    let cin = params.in_channels;");
    w!(o, "    let hl = logical_height();");
    w!(o, "    let wl = logical_width();");
    w!(o, "    let pad_top = i32(params.pad_top);");
    w!(
        o,
        "    // Rows and columns past the map's end compute on the last ones and are not written."
    );
    w!(o, "    let last_oy = params.out_height - 1u;");
    w!(
        o,
        "    let last_col = i32(params.out_width - 1u) * {s} + {};",
        k - 1
    );
    let quads = loaded.div_ceil(4);
    if v4 {
        w!(o, "    let half = lane & 1u;");
        for m in 0..quads {
            w!(o, "    let pc{m} = source_index(min(i32(ox0 * {s}u) + {} + i32(lane >> 1u), last_col) - i32(params.pad_left), wl);", 4 * m);
        }
    }
    if flat {
        for m in 0..flats {
            w!(o, "    let fe{m} = {}u + lane;", 8 * m);
            w!(o, "    let fc{m} = fe{m} % 3u;");
            w!(o, "    let fp{m} = source_index(min(i32(ox0 * {s}u + min(fe{m} / 3u, {}u)), last_col) - i32(params.pad_left), wl);", loaded - 1);
        }
    }
    let columns = if v4 || flat { 0 } else { loaded };
    for l in 0..columns {
        w!(
            o,
            "    let col{l} = source_index(min(i32(ox0 * {s}u) + {l}, last_col) - i32(params.pad_left), wl);"
        );
    }
    w!(o, "    let chunks = (cin + 7u) / 8u;");
    scalars(o, "acc", th * TW);
    w!(o, "    for (var chunk = 0u; chunk < chunks; chunk++) {{");
    w!(o, "        let ci = chunk * 8u + lane;");
    w!(o, "        let ci_ok = ci < cin;");
    w!(o, "        for (var ky = 0u; ky < {k}u; ky++) {{");
    w!(
        o,
        "            let wbase = (((block * {k}u + ky) * {k}u) * chunks + chunk) * 8u + {wlane};"
    );
    for kx in 0..k {
        w!(
            o,
            "            let wa{kx} = weights[(wbase + {kx}u * chunks * 8u) * 2u];"
        );
        if lanes > 4 {
            w!(
                o,
                "            let wb{kx} = weights[(wbase + {kx}u * chunks * 8u) * 2u + 1u];"
            );
        }
    }
    for r in 0..th {
        w!(o, "            {{");
        w!(
            o,
            "                let iy = source_index(i32(min(oy0 + {r}u, last_oy) * {s}u + ky) - pad_top, hl);"
        );
        w!(o, "                let ok = ci_ok && iy >= 0;");
        w!(o, "                let row_base = iy * i32(params.in_width);");
        if v4 {
            w!(
                o,
                "                let okq = iy >= 0 && chunk * 8u + half * 4u < cin;"
            );
            for m in 0..quads {
                w!(o, "                let q{m} = select(vec4<f32>(0.0), x4[select(0u, u32(row_base + pc{m}) * (cin / 4u) + chunk * 2u + half, okq && pc{m} >= 0)], okq && pc{m} >= 0);");
            }
        }
        if flat {
            for m in 0..flats {
                w!(
                    o,
                    "                let okf{m} = iy >= 0 && fp{m} >= 0 && fc{m} < cin;"
                );
                w!(o, "                let f{m} = select(0.0, x[select(0u, u32(row_base + fp{m}) * cin + fc{m}, okf{m})], okf{m});");
            }
        }
        for l in 0..columns {
            w!(o, "                let v{l} = select(0.0, x[select(0u, u32(row_base + col{l}) * cin + ci, ok && col{l} >= 0)], ok && col{l} >= 0);");
        }
        if split {
            for l in 0..row {
                for i in 0..lanes {
                    w!(
                        o,
                        "                let b{l}_{i} = select({}, {}, right);",
                        bcast(l, i),
                        bcast(l + s * TW, i)
                    );
                }
            }
        }
        for kx in 0..k {
            let comps: Vec<String> = ["wa", "wb"]
                .iter()
                .flat_map(|h| XYZW.iter().map(move |x| format!("{h}{kx}.{x}")))
                .collect();
            for c in 0..TW {
                let a = format!("acc_{}", r * TW + c);
                let mut expr = a.clone();
                for i in 0..lanes {
                    let bc = if split {
                        format!("b{}_{i}", c * s + kx)
                    } else {
                        bcast(c * s + kx, i)
                    };
                    expr = format!("fma({bc}, {}, {expr})", comps[i as usize]);
                }
                w!(o, "                {a} = {expr};");
            }
        }
        w!(o, "            }}");
    }
    w!(o, "        }}");
    w!(o, "    }}");
    if !split {
        w!(o, "    let rows = min({th}u, params.out_height - oy0);");
        w!(o, "    let cols_here = min({TW}u, params.out_width - ox0);");
        epilogue(o, &tile_rows("acc", th), "block");
        w!(o, "}}");
        return;
    }
    w!(o, "    let co = block * 8u + {wlane};");
    w!(o, "    if (co < params.out_channels) {{");
    w!(o, "        let b = bias[co];");
    w!(o, "        let rows = min({th}u, params.out_height - oy0);");
    w!(o, "        let cols_n = min({tw}u, params.out_width - ox0);");
    w!(o, "        let x0 = ox0 + select(0u, {TW}u, right);");
    w!(
        o,
        "        let cols_here = select(min({TW}u, cols_n), cols_n - min({TW}u, cols_n), right);"
    );
    for r in 0..th {
        for c in 0..TW {
            w!(o, "        if ({r}u < rows && {c}u < cols_here) {{");
            w!(o, "            y[((oy0 + {r}u) * params.out_width + x0 + {c}u) * params.out_channels + co] = activate(acc_{} + b, params.activation);", r * TW + c);
            w!(o, "        }}");
        }
    }
    w!(o, "    }}");
    w!(o, "}}");
}

/// `epilogue` for outputs of a multiple of 4 channels, with each group of 4 pixels x 8
/// channels stored as one vec4 per lane (y4): lane l writes channels 4 (l & 1) .. + 3 of
/// pixel l >> 1, gathered from the lanes by constant broadcasts (lavapipe folds them into a
/// few permutes), so a 4-pixel group costs one store, which lavapipe runs as a loop over the
/// lanes, instead of four: residual conv 2.66 -> 2.60 ms, expand1 3.95 -> 3.5, expand2
/// 6.35 -> 5.35. Every lane computes (a broadcast reads all of them); lanes past the last
/// channel store and sum nothing. With `stats` (the tile's index, a WGSL expression), also
/// the norm statistics of the tile's stored values (see `stats_sums`).
fn epilogue_quads(o: &mut String, rows: &[OutRow], block: &str, stats: Option<&str>) {
    w!(o, "    {{");
    w!(o, "    let blk = {block};");
    w!(o, "    let co = blk * 8u + lane;");
    w!(o, "    let b = bias[min(co, params.out_channels - 1u)];");
    w!(o, "    let px = lane >> 1u;");
    w!(o, "    let ch = blk * 8u + (lane & 1u) * 4u;");
    if stats.is_some() {
        w!(
            o,
            "    let st_shift = activate({} + b, params.activation);",
            rows[0].4[0]
        );
        w!(o, "    var st_s = 0.0;");
        w!(o, "    var st_q = 0.0;");
        w!(o, "    var st_n = 0.0;");
    }
    // Component j of lane l's quad: channel 4 (l & 1) + j of pixel l >> 1 (value v{l >> 1}).
    let comps: Vec<String> = (0..4)
        .map(|j| {
            let mut e = String::new();
            for l in 0..8u32 {
                let src = format!("subgroupBroadcast(v{}, {}u)", l >> 1, 4 * (l & 1) + j);
                e = if l == 0 {
                    src
                } else {
                    format!("select({e}, {src}, lane == {l}u)")
                };
            }
            e
        })
        .collect();
    let comps = comps.join(", ");
    for (y, ok, x0, n, accs) in rows {
        for g in (0..accs.len()).step_by(4) {
            w!(o, "    {{");
            for (c, acc) in accs.iter().enumerate().skip(g).take(4) {
                w!(
                    o,
                    "        let v{} = activate({acc} + b, params.activation);",
                    c - g
                );
                if stats.is_some() {
                    w!(
                        o,
                        "        if (co < params.out_channels && {ok} && {c}u < {n}) {{"
                    );
                    w!(o, "            let v = v{};", c - g);
                    stats_sums(o, "            ");
                    w!(o, "        }}");
                }
            }
            w!(
                o,
                "        if (ch < params.out_channels && {ok} && {g}u + px < {n}) {{"
            );
            w!(o, "            y4[((({y}) * params.out_width + {x0} + {g}u + px) * params.out_channels + ch) / 4u] = vec4<f32>({comps});");
            w!(o, "        }}");
            w!(o, "    }}");
        }
    }
    if let Some(tile) = stats {
        w!(o, "    if (co < params.out_channels) {{");
        stats_store(o, tile, "        ");
        w!(o, "    }}");
    }
    w!(o, "    }}");
}

/// Bias, activation and the stores of an 8-lane co-lanes tile (lane = output channel
/// blk * 8 + lane); the first row's first pixel must be valid. (Transposing 4 pixels x 8
/// channels by broadcasts into one vec4 store per lane measured no faster here on lavapipe
/// than `epilogue_quads` where these entries are used.)
fn epilogue(o: &mut String, rows: &[OutRow], block: &str) {
    w!(o, "    {{");
    w!(o, "    let blk = {block};");
    w!(o, "    let co = blk * 8u + lane;");
    w!(o, "    if (co < params.out_channels) {{");
    w!(o, "        let b = bias[co];");
    for (y, ok, x0, n, accs) in rows {
        for (c, a) in accs.iter().enumerate() {
            w!(o, "        if ({ok} && {c}u < {n}) {{");
            w!(o, "            y[(({y}) * params.out_width + {x0} + {c}u) * params.out_channels + co] = activate({a} + b, params.activation);");
            w!(o, "        }}");
        }
    }
    w!(o, "    }}");
    w!(o, "    }}");
}

/// One stored value `v` into its tile's norm statistics: sums of d and d^2 for d = v - the
/// tile's first value (as instance_norm_forward_partials shifts by a block's first), and n.
fn stats_sums(o: &mut String, ind: &str) {
    w!(o, "{ind}let st_d = v - st_shift;");
    w!(o, "{ind}st_s += st_d;");
    w!(o, "{ind}st_q += st_d * st_d;");
    w!(o, "{ind}st_n += 1.0;");
}

/// The tile's (mean, M2, n) of channel `co` into stats_out[tile, co], which
/// instance_norm_forward_finish_tiles combines in tile order. A one-trip loop, not an `if`:
/// lavapipe skips a loop of zero trips (params.stats 0, stats_out a dummy), not an `if`.
fn stats_store(o: &mut String, tile: &str, ind: &str) {
    w!(o, "{ind}for (var st = 0u; st < params.stats; st++) {{");
    w!(o, "{ind}    stats_out[({tile}) * params.out_channels + co] = vec4<f32>(st_shift + st_s / st_n, max(st_q - st_s * st_s / st_n, 0.0), st_n, 0.0);");
    w!(o, "{ind}}}");
}

/// `pre_scale`, `pre_shift`: the producer's instance norm for this lane's channel quad
/// (`first`..+3, clamped into the map), from its [C] (scale, shift) pairs. Entries ..nr_
/// apply max(x * scale + shift, 0) to every value they load (zero padding stays zero), so the
/// norm's own apply pass is skipped.
fn pre_quad(o: &mut String, first: &str, ind: &str) {
    w!(o, "{ind}let pre_c = min({first}, cin - 4u);");
    for t in 0..4 {
        w!(o, "{ind}let pre{t} = pre[pre_c + {t}u];");
    }
    w!(
        o,
        "{ind}let pre_scale = vec4<f32>(pre0.x, pre1.x, pre2.x, pre3.x);"
    );
    w!(
        o,
        "{ind}let pre_shift = vec4<f32>(pre0.y, pre1.y, pre2.y, pre3.y);"
    );
}

/// The set-up of an entry reading input quads (`rows_entry`, `winograd_entry`): the tile's
/// first output row and column, the map's logical size, the last padded row and column a
/// tile may read, and each lane's physical column pc{m} of quad m (lane 2p + h: column
/// 4m + p, channels 4h..4h+3 of the chunk).
fn quad_tile(o: &mut String, k: u32, s: u32, th: u32, quads: u32) {
    w!(o, "    let oy0 = (tile / params.tiles_x) * {th}u;");
    w!(o, "    let ox0 = (tile % params.tiles_x) * {TW}u;");
    w!(o, "    let cin = params.in_channels;");
    w!(o, "    let hl = logical_height();");
    w!(o, "    let wl = logical_width();");
    w!(o, "    let pad_top = i32(params.pad_top);");
    w!(
        o,
        "    // Rows and columns past the map's end compute on the last ones and are not written."
    );
    w!(
        o,
        "    let last_row = i32(params.out_height - 1u) * {s} + {};",
        k - 1
    );
    w!(
        o,
        "    let last_col = i32(params.out_width - 1u) * {s} + {};",
        k - 1
    );
    w!(o, "    let half = lane & 1u;");
    for m in 0..quads {
        w!(o, "    let pc{m} = source_index(min(i32(ox0 * {s}u) + {} + i32(lane >> 1u), last_col) - i32(params.pad_left), wl);", 4 * m);
    }
    w!(o, "    let chunks = (cin + 7u) / 8u;");
}

/// (accumulators, low weight quad, high weight quad, output block) of the entries computing
/// one or (`pair`) two 8-channel blocks per lane, every load and broadcast feeding twice the
/// FMAs in the second case (co_blocks then counts pairs).
fn block_sets(pair: bool) -> &'static [(&'static str, &'static str, &'static str, &'static str)] {
    const SETS: [(&str, &str, &str, &str); 2] =
        [("acc", "wa", "wb", "block"), ("acc2", "wc", "wd", "block + 1u")];
    if pair {
        &SETS
    } else {
        &SETS[..1]
    }
}

/// The v4 entry with each input row loaded once per chunk: a row feeds every output row r of
/// the tile whose taps reach it (ky = j - r s), so the weights of all k x k taps stay in
/// registers for the chunk (10-25% per layer). Same bindings and contract as the direct v4
/// entry.
fn rows_entry(o: &mut String, name: &str, k: u32, s: u32, th: u32, pair: bool) {
    let sets = block_sets(pair);
    let row = s * (TW - 1) + k;
    let quads = row.div_ceil(4);
    let nrows = s * (th - 1) + k;
    w!(o, "// k {k}, stride {s}, {th} x {TW} output tile, input quads, each of the {nrows} input rows loaded once.");
    let block = format!("({BLOCK}){}", if pair { " * 2u" } else { "" });
    prologue(o, name, th, OUT_HEIGHT, Some(&block));
    quad_tile(o, k, s, th, quads);
    for (acc, ..) in sets {
        scalars(o, acc, th * TW);
    }
    w!(o, "    for (var chunk = 0u; chunk < chunks; chunk++) {{");
    w!(o, "        let okq = chunk * 8u + half * 4u < cin;");
    for (_, wa, wb, blk) in sets {
        for ky in 0..k {
            for kx in 0..k {
                w!(o, "        let {wa}{ky}_{kx} = weights[((((({blk}) * {k}u + {ky}u) * {k}u + {kx}u) * chunks + chunk) * 8u + lane) * 2u];");
                w!(o, "        let {wb}{ky}_{kx} = weights[((((({blk}) * {k}u + {ky}u) * {k}u + {kx}u) * chunks + chunk) * 8u + lane) * 2u + 1u];");
            }
        }
    }
    for j in 0..nrows {
        w!(o, "        {{");
        w!(
            o,
            "            let iy = source_index(min(i32(oy0 * {s}u) + {j}, last_row) - pad_top, hl);"
        );
        w!(o, "            let row_base = iy * i32(params.in_width);");
        for m in 0..quads {
            w!(o, "            let q{m} = select(vec4<f32>(0.0), x4[select(0u, u32(row_base + pc{m}) * (cin / 4u) + chunk * 2u + half, okq && iy >= 0 && pc{m} >= 0)], okq && iy >= 0 && pc{m} >= 0);");
        }
        // The output rows this input row reaches, with their tap row.
        let reached: Vec<(u32, u32)> = (0..th)
            .filter_map(|r| j.checked_sub(r * s).filter(|&ky| ky < k).map(|ky| (r, ky)))
            .collect();
        if pair {
            // Outer products per (channel, column): each broadcast feeds the taps that read
            // it right away, so few broadcasts are in flight (contract2 3.67 -> 3.4 ms,
            // contract3 2.65 -> 2.42, against one broadcast per (column, channel) named up
            // front and chains of 8 channels per accumulator).
            for i in 0..8 {
                for l in 0..row {
                    let mut uses = Vec::new();
                    for &(r, ky) in &reached {
                        for kx in 0..k {
                            if l >= kx && (l - kx) % s == 0 && (l - kx) / s < TW {
                                uses.push((r, ky, kx, (l - kx) / s));
                            }
                        }
                    }
                    if uses.is_empty() {
                        continue;
                    }
                    w!(o, "            let e{l}_{i} = {};", quad_bcast("q", l, i));
                    for (r, ky, kx, c) in uses {
                        for (acc, wa, wb, _) in sets {
                            let h = if i < 4 { wa } else { wb };
                            let a = format!("{acc}_{}", r * TW + c);
                            w!(
                                o,
                                "            {a} = fma(e{l}_{i}, {h}{ky}_{kx}.{}, {a});",
                                XYZW[(i % 4) as usize]
                            );
                        }
                    }
                }
            }
            w!(o, "        }}");
            continue;
        }
        // Each broadcast once per row, named: it feeds up to k x k FMAs.
        for l in 0..row {
            for i in 0..8 {
                w!(o, "            let e{l}_{i} = {};", quad_bcast("q", l, i));
            }
        }
        for &(r, ky) in &reached {
            for kx in 0..k {
                for (acc, wa, wb, _) in sets {
                    for c in 0..TW {
                        let l = c * s + kx;
                        let a = format!("{acc}_{}", r * TW + c);
                        let mut expr = a.clone();
                        for i in 0..8 {
                            let h = if i < 4 { wa } else { wb };
                            expr = format!("fma(e{l}_{i}, {h}{ky}_{kx}.{}, {expr})", XYZW[i % 4]);
                        }
                        w!(o, "            {a} = {expr};");
                    }
                }
            }
        }
        w!(o, "        }}");
    }
    w!(o, "    }}");
    w!(o, "    let rows = min({th}u, params.out_height - oy0);");
    w!(o, "    let cols_here = min({TW}u, params.out_width - ox0);");
    for (acc, _, _, blk) in sets {
        let rows = tile_rows(acc, th);
        // The pair entries serve outputs of a multiple of 16 channels only.
        if pair {
            epilogue_quads(o, &rows, blk, None);
        } else {
            epilogue(o, &rows, blk);
        }
    }
    w!(o, "}}");
}

/// A 1x1 conv at stride 1 without padding over input quads, the map taken as one row of
/// H x W pixels: a tile is `px` consecutive pixels whatever the map's width (the predictor's
/// 8 x 8 and 16 x 16 maps fill it; a 16-column tile left half of an 8 x 8 idle), each loaded
/// once per chunk and broadcast to FMAs as outer products per (channel, pixel), stored as
/// quads (outputs of a multiple of 4 channels; pair, of 16). params.tiles_x counts the tiles
/// of px pixels.
fn flat1_entry(o: &mut String, name: &str, px: u32, pair: bool) {
    let sets = block_sets(pair);
    let quads = px / 4;
    w!(
        o,
        "// 1x1, stride 1, no padding, {px} consecutive pixels per tile, input quads, quad stores."
    );
    let block = format!("({BLOCK}){}", if pair { " * 2u" } else { "" });
    prologue(o, name, 1, "1u", Some(&block));
    w!(o, "    let p0 = tile * {px}u;");
    w!(o, "    let cin = params.in_channels;");
    w!(o, "    let last = params.out_height * params.out_width - 1u;");
    w!(o, "    let half = lane & 1u;");
    w!(
        o,
        "    // Lane 2p + h loads channels 4h..4h+3 of the chunk at pixel 4m + p of quad m."
    );
    for m in 0..quads {
        w!(
            o,
            "    let pq{m} = min(p0 + {}u + (lane >> 1u), last) * (cin / 4u) + half;",
            4 * m
        );
    }
    w!(o, "    let chunks = (cin + 7u) / 8u;");
    for (acc, ..) in sets {
        scalars(o, acc, px);
    }
    w!(o, "    for (var chunk = 0u; chunk < chunks; chunk++) {{");
    w!(o, "        let okq = chunk * 8u + half * 4u < cin;");
    for (_, wa, wb, blk) in sets {
        w!(
            o,
            "        let {wa} = weights[((({blk}) * chunks + chunk) * 8u + lane) * 2u];"
        );
        w!(
            o,
            "        let {wb} = weights[((({blk}) * chunks + chunk) * 8u + lane) * 2u + 1u];"
        );
    }
    for m in 0..quads {
        w!(
            o,
            "        let q{m} = select(vec4<f32>(0.0), x4[select(0u, pq{m} + chunk * 2u, okq)], okq);"
        );
    }
    for i in 0..8 {
        for l in 0..px {
            w!(o, "        let e{l}_{i} = {};", quad_bcast("q", l, i));
            for (acc, wa, wb, _) in sets {
                let h = if i < 4 { wa } else { wb };
                w!(
                    o,
                    "        {acc}_{l} = fma(e{l}_{i}, {h}.{}, {acc}_{l});",
                    XYZW[(i % 4) as usize]
                );
            }
        }
    }
    w!(o, "    }}");
    w!(o, "    let n = min({px}u, last + 1u - p0);");
    for (acc, _, _, blk) in sets {
        let row = (
            "0u".to_string(),
            "true".to_string(),
            "p0".to_string(),
            "n".to_string(),
            (0..px).map(|l| format!("{acc}_{l}")).collect(),
        );
        epilogue_quads(o, &[row], blk, None);
    }
    w!(o, "}}");
}

/// Depthwise 3x3 at stride s on channel quads: 8 lanes = 8 consecutive quads of one block
/// (co_blocks = ceil(C / 32)), a `DW_TILE` output tile, each of its s (th - 1) + 3 input rows
/// loaded once (as vec4s, lane = quad) and fed to every output row its taps reach; every
/// index a literal (2-3x the strip kernel, depthwise_conv2d_strip.wgsl, which loads each row
/// once per output row and indexes its row buffer by loop variables). Weights [3, 3, C / 4]
/// and bias [C] as the depthwise layout; stores one vec4 per lane and pixel.
fn depthwise_entry(o: &mut String, name: &str, s: u32) {
    let [th, tw] = DW_TILE;
    let row = s * (tw - 1) + 3;
    let nrows = s * (th - 1) + 3;
    w!(o, "// depthwise 3x3, stride {s}, {th} x {tw} output tile, lanes = channel quads, each input row loaded once.");
    prologue(o, name, th, OUT_HEIGHT, Some(BLOCK));
    w!(o, "    let oy0 = (tile / params.tiles_x) * {th}u;");
    w!(o, "    let ox0 = (tile % params.tiles_x) * {tw}u;");
    w!(o, "    let c4 = params.out_channels / 4u;");
    w!(o, "    let quad = block * 8u + lane;");
    w!(o, "    let qc = min(quad, c4 - 1u);");
    w!(o, "    let hl = logical_height();");
    w!(o, "    let wl = logical_width();");
    w!(o, "    let last_row = i32(params.out_height - 1u) * {s} + 2;");
    w!(o, "    let last_col = i32(params.out_width - 1u) * {s} + 2;");
    for l in 0..row {
        w!(
            o,
            "    let col{l} = source_index(min(i32(ox0 * {s}u) + {l}, last_col) - i32(params.pad_left), wl);"
        );
    }
    for t in 0..9 {
        w!(o, "    let w{t} = weights[{t}u * c4 + qc];");
    }
    w!(
        o,
        "    let b = vec4<f32>(bias[qc * 4u], bias[qc * 4u + 1u], bias[qc * 4u + 2u], bias[qc * 4u + 3u]);"
    );
    for r in 0..th {
        for c in 0..tw {
            w!(o, "    var a{r}_{c} = b;");
        }
    }
    for j in 0..nrows {
        w!(o, "    {{");
        w!(
            o,
            "        let iy = source_index(min(i32(oy0 * {s}u) + {j}, last_row) - i32(params.pad_top), hl);"
        );
        w!(o, "        let row_base = iy * i32(params.in_width);");
        for l in 0..row {
            w!(o, "        let v{l} = select(vec4<f32>(0.0), x4[select(0u, u32(row_base + col{l}) * c4 + qc, iy >= 0 && col{l} >= 0)], iy >= 0 && col{l} >= 0);");
        }
        for r in 0..th {
            let Some(ky) = j.checked_sub(r * s).filter(|&ky| ky < 3) else {
                continue;
            };
            for c in 0..tw {
                for kx in 0..3 {
                    w!(
                        o,
                        "        a{r}_{c} = fma(v{}, w{}, a{r}_{c});",
                        c * s + kx,
                        ky * 3 + kx
                    );
                }
            }
        }
        w!(o, "    }}");
    }
    w!(o, "    if (quad < c4) {{");
    w!(o, "        let rows = min({th}u, params.out_height - oy0);");
    w!(o, "        let cols = min({tw}u, params.out_width - ox0);");
    for r in 0..th {
        for c in 0..tw {
            w!(o, "        if ({r}u < rows && {c}u < cols) {{");
            w!(o, "            y4[((oy0 + {r}u) * params.out_width + ox0 + {c}u) * c4 + qc] = activate4(a{r}_{c});");
            w!(o, "        }}");
        }
    }
    w!(o, "    }}");
    w!(o, "}}");
}

/// The input gradient of a depthwise 3x3 at stride 2 with zero padding, as a gather on
/// channel quads: dx[iy, ix] = sum w[ky, kx] dy[(iy + pad_top - ky) / 2, (ix + pad_left -
/// kx) / 2] over the exact divisions. Tiles are `DW_TILE` pixels of the padded grid (u = iy +
/// pad_top, v = ix + pad_left) starting at even u0, v0, so which taps reach which pixel is
/// known here: pixel (r, c) of the tile reads dy row u0 / 2 + m - 1 through ky = r - 2m + 2,
/// and column v0 / 2 + n - 1 through kx = c - 2n + 2. Each of the th / 2 + 1 dy rows is
/// loaded once. Reads dy as x4 ([in_height, in_width] = dy's size), the layer's weights [3,
/// 3, C / 4]; writes dx as y4 ([out_height, out_width] = dx's size); tiles_x counts tiles of
/// the padded width.
fn depthwise_backward_s2_entry(o: &mut String, name: &str) {
    let [th, tw] = DW_TILE;
    const { assert!(DW_TILE[0].is_multiple_of(2) && DW_TILE[1].is_multiple_of(2)) };
    let (rows, cols) = (th / 2 + 1, tw / 2 + 1);
    w!(o, "// depthwise 3x3 stride 2 input gradient, {th} x {tw} tiles of the padded grid, lanes = channel quads.");
    prologue(o, name, th, "(params.out_height + params.pad_top)", Some(BLOCK));
    w!(o, "    let u0 = (tile / params.tiles_x) * {th}u;");
    w!(o, "    let v0 = (tile % params.tiles_x) * {tw}u;");
    w!(o, "    let c4 = params.out_channels / 4u;");
    w!(o, "    let quad = block * 8u + lane;");
    w!(o, "    let qc = min(quad, c4 - 1u);");
    for n in 0..cols {
        w!(o, "    let ox{n} = i32(v0 / 2u + {n}u) - 1;");
        w!(o, "    let okc{n} = ox{n} >= 0 && ox{n} < i32(params.in_width);");
    }
    for t in 0..9 {
        w!(o, "    let w{t} = weights[{t}u * c4 + qc];");
    }
    for r in 0..th {
        for c in 0..tw {
            w!(o, "    var a{r}_{c} = vec4<f32>(0.0);");
        }
    }
    for m in 0..rows {
        w!(o, "    {{");
        w!(o, "        let oy = i32(u0 / 2u + {m}u) - 1;");
        w!(o, "        let okr = oy >= 0 && oy < i32(params.in_height);");
        w!(o, "        let row_base = oy * i32(params.in_width);");
        for n in 0..cols {
            w!(o, "        let v{n} = select(vec4<f32>(0.0), x4[select(0u, u32(row_base + ox{n}) * c4 + qc, okr && okc{n})], okr && okc{n});");
        }
        for r in 0..th {
            let Some(ky) = (r + 2).checked_sub(2 * m).filter(|&ky| ky < 3) else {
                continue;
            };
            for c in 0..tw {
                for n in 0..cols {
                    if let Some(kx) = (c + 2).checked_sub(2 * n).filter(|&kx| kx < 3) {
                        w!(o, "        a{r}_{c} = fma(v{n}, w{}, a{r}_{c});", ky * 3 + kx);
                    }
                }
            }
        }
        w!(o, "    }}");
    }
    w!(o, "    if (quad < c4) {{");
    for r in 0..th {
        w!(o, "        let iy{r} = i32(u0 + {r}u) - i32(params.pad_top);");
        w!(
            o,
            "        let okr{r} = iy{r} >= 0 && iy{r} < i32(params.out_height);"
        );
    }
    for c in 0..tw {
        w!(o, "        let ix{c} = i32(v0 + {c}u) - i32(params.pad_left);");
        w!(
            o,
            "        let okx{c} = ix{c} >= 0 && ix{c} < i32(params.out_width);"
        );
    }
    for r in 0..th {
        for c in 0..tw {
            w!(o, "        if (okr{r} && okx{c}) {{");
            w!(
                o,
                "            y4[(u32(iy{r}) * params.out_width + u32(ix{c})) * c4 + qc] = a{r}_{c};"
            );
            w!(o, "        }}");
        }
    }
    w!(o, "    }}");
    w!(o, "}}");
}

/// 3x3, stride 1, two 8-channel blocks per lane (as the pair rows entry), with Winograd
/// F(2, 3) along y: each band of 2 output rows reads 4 input rows d0..d3, turns them in the
/// lanes into t0 = d0 - d2, t1 = d1 + d2, t2 = d2 - d1, t3 = d1 - d3 and convolves each t
/// along x with its own 3 taps U0 = g0, U1 = (g0 + g1 + g2) / 2, U2 = (g0 - g1 + g2) / 2,
/// U3 = g2 (g = the kernel's column over ky, built from the same weights); then row 0 =
/// M0 + M1 + M2 and row 1 = M1 - M2 - M3. 12 FMAs per 2 outputs where the direct conv takes
/// 18 (residual conv 4.1 -> 3.3 ms). Same bindings, weight layout and contract; tile `bands`
/// x 2 rows x 16 columns.
fn winograd_entry(o: &mut String, name: &str, bands: u32, pre: bool) {
    let th = 2 * bands;
    let sets = block_sets(true);
    let row = TW + 2;
    let quads = row.div_ceil(4);
    let nrows = th + 2;
    w!(o, "// k 3, stride 1, {th} x {TW} output tile, Winograd F(2, 3) along y, each of the {nrows} input rows loaded once.");
    prologue(o, name, th, OUT_HEIGHT, Some("(group % params.co_blocks) * 2u"));
    quad_tile(o, 3, 1, th, quads);
    for (acc, ..) in sets {
        scalars(o, acc, bands * 4 * TW);
    }
    w!(o, "    for (var chunk = 0u; chunk < chunks; chunk++) {{");
    w!(o, "        let okq = chunk * 8u + half * 4u < cin;");
    if pre {
        pre_quad(o, "chunk * 8u + half * 4u", "        ");
    }
    for (_, wa, wb, blk) in sets {
        for (h, off) in [(wa, ""), (wb, " + 1u")] {
            for ky in 0..3 {
                for kx in 0..3 {
                    w!(o, "        let g{h}{ky}_{kx} = weights[((((({blk}) * 3u + {ky}u) * 3u + {kx}u) * chunks + chunk) * 8u + lane) * 2u{off}];");
                }
            }
            for kx in 0..3 {
                w!(o, "        let {h}0_{kx} = g{h}0_{kx};");
                w!(
                    o,
                    "        let {h}1_{kx} = 0.5 * (g{h}0_{kx} + g{h}1_{kx} + g{h}2_{kx});"
                );
                w!(
                    o,
                    "        let {h}2_{kx} = 0.5 * (g{h}0_{kx} - g{h}1_{kx} + g{h}2_{kx});"
                );
                w!(o, "        let {h}3_{kx} = g{h}2_{kx};");
            }
        }
    }
    for j in 0..nrows {
        w!(
            o,
            "        let iy{j} = source_index(min(i32(oy0) + {j}, last_row) - pad_top, hl);"
        );
        w!(o, "        let rb{j} = iy{j} * i32(params.in_width);");
        for m in 0..quads {
            let mut v = format!("x4[select(0u, u32(rb{j} + pc{m}) * (cin / 4u) + chunk * 2u + half, okq && iy{j} >= 0 && pc{m} >= 0)]");
            if pre {
                v = format!("max({v} * pre_scale + pre_shift, vec4<f32>(0.0))");
            }
            w!(
                o,
                "        let q{j}_{m} = select(vec4<f32>(0.0), {v}, okq && iy{j} >= 0 && pc{m} >= 0);"
            );
        }
        // A band's 4 rows are in once its last is loaded.
        if j < 3 || (j - 3) % 2 != 0 {
            continue;
        }
        let b = (j - 3) / 2;
        let r0 = 2 * b;
        w!(o, "        {{");
        for m in 0..quads {
            w!(o, "            let t0_{m} = q{r0}_{m} - q{}_{m};", r0 + 2);
            w!(o, "            let t1_{m} = q{}_{m} + q{}_{m};", r0 + 1, r0 + 2);
            w!(o, "            let t2_{m} = q{}_{m} - q{}_{m};", r0 + 2, r0 + 1);
            w!(o, "            let t3_{m} = q{}_{m} - q{}_{m};", r0 + 1, r0 + 3);
        }
        for xi in 0..4 {
            w!(o, "            {{");
            // Outer products per (channel, column), as the pair rows entry: 2.57 -> 2.39 ms.
            for i in 0..8 {
                for l in 0..row {
                    w!(
                        o,
                        "                let e{l}_{i} = {};",
                        quad_bcast(&format!("t{xi}_"), l, i)
                    );
                    for kx in 0..3 {
                        let Some(c) = l.checked_sub(kx).filter(|&c| c < TW) else {
                            continue;
                        };
                        for (acc, wa, wb, _) in sets {
                            let h = if i < 4 { wa } else { wb };
                            let a = format!("{acc}_{}", (b * 4 + xi) * TW + c);
                            w!(
                                o,
                                "                {a} = fma(e{l}_{i}, {h}{xi}_{kx}.{}, {a});",
                                XYZW[(i % 4) as usize]
                            );
                        }
                    }
                }
            }
            w!(o, "            }}");
        }
        w!(o, "        }}");
    }
    w!(o, "    }}");
    w!(o, "    let rows = min({th}u, params.out_height - oy0);");
    w!(o, "    let cols_here = min({TW}u, params.out_width - ox0);");
    for (acc, _, _, blk) in sets {
        let m = |b: u32, xi: u32, c: u32| format!("{acc}_{}", (b * 4 + xi) * TW + c);
        let mut rows = Vec::new();
        for b in 0..bands {
            rows.push((
                format!("oy0 + {}u", 2 * b),
                format!("{}u < rows", 2 * b),
                "ox0".to_string(),
                "cols_here".to_string(),
                (0..TW)
                    .map(|c| format!("({} + {} + {})", m(b, 0, c), m(b, 1, c), m(b, 2, c)))
                    .collect(),
            ));
            rows.push((
                format!("oy0 + {}u", 2 * b + 1),
                format!("{}u < rows", 2 * b + 1),
                "ox0".to_string(),
                "cols_here".to_string(),
                (0..TW)
                    .map(|c| format!("({} - {} - {})", m(b, 1, c), m(b, 2, c), m(b, 3, c)))
                    .collect(),
            ));
        }
        epilogue_quads(o, &rows, blk, Some("tile"));
    }
    w!(o, "}}");
}

/// The direct 9x9 RGB entry with the `th` input rows in flight sliding down one row per ky
/// (row r takes row r + 1, the last loads the next), so each input row is loaded once
/// instead of once per output row it feeds. Outputs a multiple of 4 channels (stored as
/// quads: contract1 9.6 -> 8.6 ms).
fn slide_c3_entry(o: &mut String, name: &str, k: u32, th: u32) {
    let row = TW - 1 + k;
    let flats = (row * 3).div_ceil(8);
    let bcast = |r: u32, l: u32, i: u32| {
        format!(
            "subgroupBroadcast(f{r}_{}, {}u)",
            (3 * l + i) / 8,
            (3 * l + i) % 8
        )
    };
    w!(
        o,
        "// k {k}, stride 1, {th} x {TW} output tile, input channels < 4, rows loaded once."
    );
    prologue(o, name, th, OUT_HEIGHT, Some(BLOCK));
    w!(o, "    let oy0 = (tile / params.tiles_x) * {th}u;");
    w!(o, "    let ox0 = (tile % params.tiles_x) * {TW}u;");
    w!(o, "    let cin = params.in_channels;");
    w!(o, "    let hl = logical_height();");
    w!(o, "    let wl = logical_width();");
    w!(o, "    let pad_top = i32(params.pad_top);");
    w!(
        o,
        "    // Rows and columns past the map's end compute on the last ones and are not written."
    );
    w!(o, "    let last_row = i32(params.out_height - 1u) + {};", k - 1);
    w!(o, "    let last_col = i32(params.out_width - 1u) + {};", k - 1);
    for m in 0..flats {
        w!(o, "    let fe{m} = {}u + lane;", 8 * m);
        w!(o, "    let fc{m} = fe{m} % 3u;");
        w!(o, "    let fp{m} = source_index(min(i32(ox0 + min(fe{m} / 3u, {}u)), last_col) - i32(params.pad_left), wl);", row - 1);
    }
    let load = |o: &mut String, r: u32, j: &str, ind: &str| {
        w!(o, "{ind}{{");
        w!(
            o,
            "{ind}    let iy = source_index(min({j}, last_row) - pad_top, hl);"
        );
        w!(o, "{ind}    let row_base = iy * i32(params.in_width);");
        for m in 0..flats {
            w!(o, "{ind}    let okf{m} = iy >= 0 && fp{m} >= 0 && fc{m} < cin;");
            w!(o, "{ind}    f{r}_{m} = select(0.0, x[select(0u, u32(row_base + fp{m}) * cin + fc{m}, okf{m})], okf{m});");
        }
        w!(o, "{ind}}}");
    };
    for r in 0..th {
        for m in 0..flats {
            w!(o, "    var f{r}_{m} = 0.0;");
        }
    }
    for r in 0..th {
        load(o, r, &format!("i32(oy0) + {r}"), "    ");
    }
    scalars(o, "acc", th * TW);
    w!(o, "    for (var ky = 0u; ky < {k}u; ky++) {{");
    w!(o, "        let wbase = ((block * {k}u + ky) * {k}u) * 8u + lane;");
    for kx in 0..k {
        w!(o, "        let wa{kx} = weights[(wbase + {kx}u * 8u) * 2u];");
    }
    // Outer products per (row, channel): 16 accumulators, 9 weights and the broadcast in
    // flight, so they fit the registers; each broadcast feeds the up to 9 taps that read it.
    // (Per (row, tap column) as the other entries: a third more stack spills, 12.3 ms on
    // contract1 against 11.6.)
    for r in 0..th {
        for i in 0..3 {
            for col in 0..row {
                w!(o, "        let e{r}_{i}_{col} = {};", bcast(r, col, i));
                for kx in 0..k {
                    if let Some(c) = col.checked_sub(kx).filter(|&c| c < TW) {
                        let a = format!("acc_{}", r * TW + c);
                        w!(
                            o,
                            "        {a} = fma(e{r}_{i}_{col}, wa{kx}.{}, {a});",
                            XYZW[i as usize]
                        );
                    }
                }
            }
        }
    }
    for r in 0..th - 1 {
        for m in 0..flats {
            w!(o, "        f{r}_{m} = f{}_{m};", r + 1);
        }
    }
    // The last row of the window loads the next input row.
    load(o, th - 1, &format!("i32(oy0 + ky) + {th}"), "        ");
    w!(o, "    }}");
    w!(o, "    let rows = min({th}u, params.out_height - oy0);");
    w!(o, "    let cols_here = min({TW}u, params.out_width - ox0);");
    // Outputs of a multiple of 4 channels only (conv2d::colanes_unrolled_entry).
    epilogue_quads(o, &tile_rows("acc", th), "block", None);
    w!(o, "}}");
}

/// Nearest x2 upsample then 3x3, pad 1 (reflect or zero), stride 1, input quads: each output
/// phase (a, b) = (row, column) parity is a 2x2 conv of the physical input with summed
/// weights (4 taps instead of 9; 1.8-2x on the expand layers). Tile: th x 16 physical pixels
/// = 2th x 32 outputs, the accumulators [a][b][r][c]. Weights [blocks, 4 phases, 4 taps,
/// chunks, 8, 8].
fn up3_entry(o: &mut String, name: &str, th: u32, pre: bool) {
    let cols = TW + 2; // physical columns j0 - 1 .. j0 + 16
    let quads = cols.div_ceil(4);
    let rows = th + 2;
    w!(
        o,
        "// nearest x2 + 3x3, pad 1, stride 1, input channels divisible by 4: {} x {} output tile.",
        2 * th,
        2 * TW
    );
    prologue(o, name, th, "params.in_height", Some(BLOCK));
    w!(o, "    let i0 = i32((tile / params.tiles_x) * {th}u);");
    w!(o, "    let j0 = i32((tile % params.tiles_x) * {TW}u);");
    w!(o, "    let cin = params.in_channels;");
    w!(o, "    let h = i32(params.in_height);");
    w!(o, "    let wd = i32(params.in_width);");
    w!(o, "    let half = lane & 1u;");
    w!(
        o,
        "    // Physical row / column p of the padded map: reflect pad 1 after the x2 repeats the"
    );
    w!(o, "    // edge pixel (clamp); zero pad reads nothing (-1).");
    for m in 0..quads {
        w!(o, "    var pc{m} = j0 - 1 + {} + i32(lane >> 1u);", 4 * m);
        w!(o, "    pc{m} = select(select(-1, clamp(pc{m}, 0, wd - 1), params.reflect != 0u), pc{m}, pc{m} >= 0 && pc{m} < wd);");
    }
    w!(o, "    let chunks = (cin + 7u) / 8u;");
    scalars(o, "acc", 4 * th * TW);
    w!(o, "    for (var chunk = 0u; chunk < chunks; chunk++) {{");
    w!(o, "        let okc = chunk * 8u + half * 4u < cin;");
    if pre {
        pre_quad(o, "chunk * 8u + half * 4u", "        ");
    }
    for m in 0..rows {
        w!(o, "        var pr{m} = i0 - 1 + {m};");
        w!(o, "        pr{m} = select(select(-1, clamp(pr{m}, 0, h - 1), params.reflect != 0u), pr{m}, pr{m} >= 0 && pr{m} < h);");
        for q in 0..quads {
            let mut v = format!("x4[select(0u, u32(pr{m} * wd + pc{q}) * (cin / 4u) + chunk * 2u + half, okc && pr{m} >= 0 && pc{q} >= 0)]");
            if pre {
                v = format!("max({v} * pre_scale + pre_shift, vec4<f32>(0.0))");
            }
            w!(
                o,
                "        let q{m}_{q} = select(vec4<f32>(0.0), {v}, okc && pr{m} >= 0 && pc{q} >= 0);"
            );
        }
    }
    let comps: Vec<String> = ["wa", "wb"]
        .iter()
        .flat_map(|h| XYZW.iter().map(move |x| format!("{h}.{x}")))
        .collect();
    for a in 0..2 {
        for b in 0..2 {
            for t in 0..2 {
                for u in 0..2 {
                    let tap = (a * 2 + b) * 4 + t * 2 + u;
                    w!(o, "        {{");
                    w!(o, "            let wi = ((((block * 16u + {tap}u) * chunks + chunk) * 8u + lane) * 2u);");
                    w!(o, "            let wa = weights[wi];");
                    w!(o, "            let wb = weights[wi + 1u];");
                    for r in 0..th {
                        let m = r + a + t; // loaded row index: physical row i0 + r + a - 1 + t
                        for c in 0..TW {
                            let l = c + b + u; // loaded column index
                            let acc = format!("acc_{}", ((a * 2 + b) * th + r) * TW + c);
                            let mut expr = acc.clone();
                            for (i, comp) in comps.iter().enumerate() {
                                let bc = quad_bcast(&format!("q{m}_"), l, i as u32);
                                expr = format!("fma({bc}, {comp}, {expr})");
                            }
                            w!(o, "            {acc} = {expr};");
                        }
                    }
                    w!(o, "        }}");
                }
            }
        }
    }
    w!(o, "    }}");
    // Output row 2 (i0 + r) + a, column 2 j0 + t: phase (a, t % 2), physical column t / 2.
    w!(o, "    let x0 = u32(2 * j0);");
    w!(o, "    let n = u32(2 * (wd - j0));");
    let mut out_rows = Vec::new();
    for a in 0..2 {
        for r in 0..th {
            out_rows.push((
                format!("u32(2 * (i0 + {r}) + {a})"),
                format!("i0 + {r} < h"),
                "x0".to_string(),
                "n".to_string(),
                (0..2 * TW)
                    .map(|t| format!("acc_{}", ((a * 2 + t % 2) * th + r) * TW + t / 2))
                    .collect(),
            ));
        }
    }
    epilogue_quads(o, &out_rows, "block", Some("tile"));
    w!(o, "}}");
}

/// Lanes = input channels (at most 8), for layers of at most `outs` output channels (the
/// transformer's last, 9x9 8 -> 3), where co-lanes leaves lanes idle: every lane multiplies
/// its own channel, no broadcasts, and the 8 lanes' partial sums are added once per output,
/// 8 columns at a time (`transpose_sum`: expand3 14.5 -> 11.7 ms against a subgroupAdd each,
/// which lavapipe runs as a loop over the lanes), then stored one column per lane. Stride 1,
/// a th x 16 tile; the th input rows in flight slide down one row per ky, so each input row
/// is loaded once. Weights: the dense [k, k, Cin, 4] layout (vec4 = 4 outputs). `v4`
/// (Cin = 8): each pixel loads as two quads and a fixed subgroupShuffle per column moves
/// channel c to lane c, a quarter of the storage loads (expand3 15.7 -> 15.5 ms).
#[allow(clippy::too_many_arguments)]
fn cilanes_entry(o: &mut String, name: &str, k: u32, th: u32, outs: u32, pre: bool, v4: bool) {
    let row = TW + k - 1;
    w!(o, "// k {k}, stride 1, {th} x {TW} output tile, lane = input channel (<= 8), output channels <= {outs}.");
    prologue(o, name, th, OUT_HEIGHT, None);
    w!(o, "    let oy0 = (group / params.tiles_x) * {th}u;");
    w!(o, "    let ox0 = (group % params.tiles_x) * {TW}u;");
    w!(o, "    let cin = params.in_channels;");
    w!(o, "    let ci = min(lane, cin - 1u);");
    w!(o, "    let ok_c = lane < cin;");
    if pre {
        w!(
            o,
            "    // The producer's instance norm + ReLU, applied on load (its apply pass skipped)."
        );
        w!(o, "    let pre_ss = pre[ci];");
    }
    w!(o, "    let hl = logical_height();");
    w!(o, "    let wl = logical_width();");
    w!(o, "    let pad_top = i32(params.pad_top);");
    w!(o, "    let in_w = i32(params.in_width);");
    w!(
        o,
        "    // Rows and columns past the map's end compute on the last ones and are not written."
    );
    w!(o, "    let last_row = i32(params.out_height - 1u) + {};", k - 1);
    w!(o, "    let last_col = i32(params.out_width - 1u) + {};", k - 1);
    for l in 0..row {
        w!(
            o,
            "    let pc{l} = source_index(min(i32(ox0) + {l}, last_col) - i32(params.pad_left), wl);"
        );
    }
    if v4 {
        // 8 input channels as 2 quads: lane 2p + h loads channels 4h..4h+3 of column 4m + p,
        // then lane c takes component c % 4 of lane 2p + c / 4 (a fixed shuffle per column).
        for m in 0..row.div_ceil(4) {
            w!(o, "    let pv{m} = source_index(min(i32(ox0) + {} + i32(lane >> 1u), last_col) - i32(params.pad_left), wl);", 4 * m);
        }
        w!(o, "    let src_hi = lane >> 2u;");
        w!(o, "    let comp1 = (lane & 3u) == 1u;");
        w!(o, "    let comp2 = (lane & 3u) == 2u;");
        w!(o, "    let comp3 = (lane & 3u) == 3u;");
    }
    let normed = |v: String| {
        if pre {
            format!("max({v} * pre_ss.x + pre_ss.y, 0.0)")
        } else {
            v
        }
    };
    let load = |o: &mut String, dst: &str, j: &str| {
        w!(o, "        {{");
        w!(
            o,
            "            let iy = source_index(min({j}, last_row) - pad_top, hl);"
        );
        w!(o, "            let rb = iy * in_w;");
        if !v4 {
            for l in 0..row {
                let v = normed(format!(
                    "x[select(0u, u32(rb + pc{l}) * cin + ci, ok_c && iy >= 0 && pc{l} >= 0)]"
                ));
                w!(
                    o,
                    "            {dst}_{l} = select(0.0, {v}, ok_c && iy >= 0 && pc{l} >= 0);"
                );
            }
        } else {
            for m in 0..row.div_ceil(4) {
                w!(o, "            let q{m} = select(vec4<f32>(0.0), x4[select(0u, u32(rb + pv{m}) * 2u + (lane & 1u), iy >= 0 && pv{m} >= 0)], iy >= 0 && pv{m} >= 0);");
                for p in 0..4 {
                    let l = 4 * m + p;
                    if l >= row {
                        continue;
                    }
                    let sh: Vec<String> = XYZW
                        .iter()
                        .map(|x| format!("subgroupShuffle(q{m}.{x}, {}u + src_hi)", 2 * p))
                        .collect();
                    let v = normed(format!(
                        "select(select(select({}, {}, comp1), {}, comp2), {}, comp3)",
                        sh[0], sh[1], sh[2], sh[3]
                    ));
                    w!(
                        o,
                        "            {dst}_{l} = select(0.0, {v}, iy >= 0 && pc{l} >= 0);"
                    );
                }
            }
        }
        w!(o, "        }}");
    };
    for r in 0..th {
        for l in 0..row {
            w!(o, "    var b{r}_{l} = 0.0;");
        }
    }
    for r in 0..th {
        load(o, &format!("b{r}"), &format!("i32(oy0) + {r}"));
    }
    for r in 0..th {
        for c in 0..TW {
            for q in 0..outs {
                w!(o, "    var a{r}_{c}_{q} = 0.0;");
            }
        }
    }
    w!(o, "    for (var ky = 0u; ky < {k}u; ky++) {{");
    for kx in 0..k {
        w!(o, "        let w{kx} = weights[(ky * {k}u + {kx}u) * cin + ci];");
    }
    for r in 0..th {
        for c in 0..TW {
            for q in 0..outs {
                let a = format!("a{r}_{c}_{q}");
                let mut expr = a.clone();
                for kx in 0..k {
                    expr = format!("fma(b{r}_{}, w{kx}.{}, {expr})", c + kx, XYZW[q as usize]);
                }
                w!(o, "        {a} = {expr};");
            }
        }
    }
    w!(
        o,
        "        // Slide the window: row r takes row r + 1, the last row loads the next."
    );
    for r in 0..th - 1 {
        for l in 0..row {
            w!(o, "        b{r}_{l} = b{}_{l};", r + 1);
        }
    }
    load(o, &format!("b{}", th - 1), &format!("i32(oy0 + ky) + {th}"));
    w!(o, "    }}");
    w!(o, "    let rows = min({th}u, params.out_height - oy0);");
    w!(o, "    let cols_here = min({TW}u, params.out_width - ox0);");
    // The 8 lanes' partial sums of 8 columns at once (transpose_sum): lane j ends with column
    // c0 + bitrev(j) of output q, so each group is one store per lane.
    for q in 0..outs {
        w!(o, "    let b{q} = bias[min({q}u, params.out_channels - 1u)];");
        w!(o, "    var st_s{q} = 0.0;");
        w!(o, "    var st_q{q} = 0.0;");
        w!(o, "    var st_n{q} = 0.0;");
    }
    for q in 0..outs {
        w!(o, "    var st_shift{q} = 0.0;");
    }
    w!(
        o,
        "    let col_l = (lane & 1u) * 4u + (lane & 2u) + (lane >> 2u);"
    );
    for q in 0..outs {
        for r in 0..th {
            for c0 in (0..TW).step_by(8) {
                w!(o, "    {{");
                let vs: Vec<String> = (0..8).map(|c| format!("a{r}_{}_{q}", c0 + c)).collect();
                let v = transpose_sum(o, vs, "        ");
                w!(o, "        let v = activate({v} + b{q}, params.activation);");
                if r == 0 && c0 == 0 {
                    w!(o, "        st_shift{q} = subgroupBroadcast(v, 0u);");
                }
                w!(
                    o,
                    "        if ({q}u < params.out_channels && {r}u < rows && {c0}u + col_l < cols_here) {{"
                );
                w!(o, "            y[((oy0 + {r}u) * params.out_width + ox0 + {c0}u + col_l) * params.out_channels + {q}u] = v;");
                w!(o, "            let st_d = v - st_shift{q};");
                w!(o, "            st_s{q} += st_d;");
                w!(o, "            st_q{q} += st_d * st_d;");
                w!(o, "            st_n{q} += 1.0;");
                w!(o, "        }}");
                w!(o, "    }}");
            }
        }
    }
    // The tile's statistics of channel `lane` (lanes 0 .. outs - 1), summed over the lanes.
    let pick = |f: &dyn Fn(u32) -> String| {
        let mut e = f(0);
        for q in 1..outs {
            e = format!("select({e}, {}, lane == {q}u)", f(q));
        }
        e
    };
    w!(o, "    let st_shift = {};", pick(&|q| format!("st_shift{q}")));
    w!(
        o,
        "    let st_s = {};",
        pick(&|q| format!("subgroupAdd(st_s{q})"))
    );
    w!(
        o,
        "    let st_q = {};",
        pick(&|q| format!("subgroupAdd(st_q{q})"))
    );
    w!(
        o,
        "    let st_n = {};",
        pick(&|q| format!("subgroupAdd(st_n{q})"))
    );
    w!(o, "    let co = lane;");
    w!(o, "    if (lane < params.out_channels) {{");
    stats_store(o, "group", "        ");
    w!(o, "    }}");
    w!(o, "}}");
}

/// Emits the sums over the 8 lanes of the 8 values `vs` at once: returns a WGSL name whose
/// lane j holds the sum of vs[bitrev3(j)]. Three butterfly stages (lane distance 4, 2, 1)
/// each add a pair's halves, the lane swap written as constant broadcasts, which lavapipe
/// turns into one permute, where a subgroupAdd is a loop over the lanes.
fn transpose_sum(o: &mut String, vs: Vec<String>, ind: &str) -> String {
    let mut cur = vs;
    for (stage, d) in [4u32, 2, 1].into_iter().enumerate() {
        let mut next = Vec::new();
        for (i, pair) in cur.chunks_exact(2).enumerate() {
            let (x, y) = (&pair[0], &pair[1]);
            let n = format!("t{stage}_{i}");
            let hi = format!("(lane & {d}u) != 0u");
            w!(o, "{ind}let {n}k = select({x}, {y}, {hi});");
            w!(o, "{ind}let {n}o = select({y}, {x}, {hi});");
            let mut sw = String::new();
            for l in 0..8u32 {
                let src = format!("subgroupBroadcast({n}o, {}u)", l ^ d);
                sw = if l == 0 {
                    src
                } else {
                    format!("select({sw}, {src}, lane == {l}u)")
                };
            }
            w!(o, "{ind}let {n} = {n}k + {sw};");
            next.push(n);
        }
        cur = next;
    }
    cur.swap_remove(0)
}
