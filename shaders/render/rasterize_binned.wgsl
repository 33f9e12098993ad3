// Rasterize, binned variant: the same contract and the same arithmetic as rasterize.wgsl (this
// file is compiled after it and reuses its params, bindings 0-2, snap/edge/setup/bary),
// with the per-pixel global atomics replaced by screen tiles of TILE x TILE pixels:
//
//   1. rasterize_forward_bin (one invocation per view-triangle): the clip corners stored once
//      (later passes load them with one load each, not an index and a position), triangle
//      setup, and 1 added to the count of each tile of its bounding box that it may cover
//      (tile_overlaps; one atomic per tile, not per pixel: a triangle over the whole of a
//      1024^2 image costs 16K, where the atomic variant's one invocation loops over its 1M
//      pixels twice).
//   2. rasterize_forward_bin_scan (one workgroup): exclusive prefix sum of the counts, giving
//      each tile its range of the entry list; the counts become fill cursors.
//   3. rasterize_forward_bin_fill (one invocation per view-triangle): each triangle's packed
//      setup and id into its tiles' ranges (order within a range is arbitrary: step 4 does
//      not depend on it). `entries` has a fixed capacity (arrayLength): a triangle any of
//      whose slots falls past it is appended to its view's spill list once instead, so
//      overflow costs time, never correctness (a triangle seen twice by a tile cannot change
//      a minimum).
//   4. The tile pass, in one of two forms, both walking the tile's range then its view's
//      spill list and keeping the nearest (depth bits, triangle id) per pixel in registers;
//      the minimum of that total order does not depend on the walk order, so the result
//      equals the atomic variant's bit for bit. Both write (u, v, z/w, id + 1) directly: no
//      per-pixel atomics, no resolve pass.
//      - rasterize_forward_tile: one workgroup per tile, one invocation per pixel; all
//        invocations read the same entry at once (broadcast loads on GPUs).
//      - rasterize_forward_tile_by_column: 8 invocations per tile, each owning a column of
//        8 pixels, stepping the edge functions down it (for CPU rasterizers: see there).
//
// Bindings (after rasterize.wgsl's 0 params, 1 clip, 2 triangles):
//   3 corners [V, F, 3] vec4<f32>: per view-triangle clip corners, zeros where an index is out
//     of range (see load_corners); the setup is recomputed from them
//   4 tiles [2 V T + 1] atomic u32: [0, VT) counts, then cursors (= range ends after fill);
//     [VT, 2VT) range starts; zero-cleared before the bin pass. T = tiles per view.
//   5 entries [capacity, 2] vec4<u32>: by tile range, each a packed setup and triangle id (see
//     pack_entry: what the tile passes need in two loads instead of four); slots past the
//     capacity are not stored
//   6 spill [V + V F] atomic u32: [0, V) count per view (zero-cleared), then V lists of F ids
//   7 rast_out [V, H, W, 4] f32 (write; tile pass): u, v, z/w, triangle id + 1

const TILE: u32 = 8u;
const TILE_SHIFT: u32 = 3u;
@group(0) @binding(3) var<storage, read_write> corners_out: array<vec4<f32>>; // [V, F, 3]
@group(0) @binding(4) var<storage, read_write> tiles: array<atomic<u32>>;     // [2 V T + 1]
@group(0) @binding(5) var<storage, read_write> entries: array<vec4<u32>>;     // [capacity, 2]
@group(0) @binding(6) var<storage, read_write> spill: array<atomic<u32>>;     // [V + V F]
@group(0) @binding(7) var<storage, read_write> rast_out: array<vec4<f32>>;    // [V, H, W, 4]

@group(0) @binding(3) var<storage, read> corners_in: array<vec4<f32>>;        // [V, F, 3]
@group(0) @binding(5) var<storage, read> entries_in: array<vec4<u32>>;        // [capacity, 2]

fn tiles_x() -> u32 { return (params.width + TILE - 1u) >> TILE_SHIFT; }
fn tiles_per_view() -> u32 { return tiles_x() * ((params.height + TILE - 1u) >> TILE_SHIFT); }

// The view-triangle's clip corners as the bin pass stored them (zeros where an index was out
// of range, which `setup` culls): one load per corner where `corners` needs two.
fn load_corners(slot: u32) -> Corners {
    return Corners(corners_in[3u * slot], corners_in[3u * slot + 1u], corners_in[3u * slot + 2u], true);
}

fn load_setup(slot: u32) -> Setup {
    return setup(load_corners(slot));
}

// Snapped coordinates lie in [-W 2^7, 3 W 2^7] (the guard band) within (-2^18, 2^20 - 2^18)
// for W <= MAX_SIDE: 20 bits each once biased.
const COORD_BIAS: i32 = 262144;
const COORD_MASK: u32 = 0xfffffu;

struct Entry { t: Setup, f: u32 }

// A tile-list entry: the six snapped coordinates (20 bits each), the orientation bit, the
// three depths and the triangle id. The bounds are recomputed by unpack_entry.
fn pack_entry(t: Setup, f: u32) -> array<vec4<u32>, 2> {
    let q0 = vec2<u32>(t.p0 + vec2<i32>(COORD_BIAS));
    let q1 = vec2<u32>(t.p1 + vec2<i32>(COORD_BIAS));
    let q2 = vec2<u32>(t.p2 + vec2<i32>(COORD_BIAS));
    let flip = select(0u, 1u, t.flip > 0);
    let a = vec4<u32>(
        q0.x | (q0.y << 20u),
        (q0.y >> 12u) | (q1.x << 8u) | (q1.y << 28u),
        (q1.y >> 4u) | (q2.x << 16u),
        (q2.x >> 16u) | (q2.y << 4u) | (flip << 24u),
    );
    return array<vec4<u32>, 2>(a, vec4<u32>(bitcast<vec3<u32>>(t.d), f));
}

fn unpack_entry(a: vec4<u32>, b: vec4<u32>) -> Entry {
    let q0 = vec2<u32>(a.x & COORD_MASK, (a.x >> 20u) | ((a.y & 0xffu) << 12u));
    let q1 = vec2<u32>((a.y >> 8u) & COORD_MASK, (a.y >> 28u) | ((a.z & 0xffffu) << 4u));
    let q2 = vec2<u32>((a.z >> 16u) | ((a.w & 0xfu) << 16u), (a.w >> 4u) & COORD_MASK);
    var t: Setup;
    t.p0 = vec2<i32>(q0) - vec2<i32>(COORD_BIAS);
    t.p1 = vec2<i32>(q1) - vec2<i32>(COORD_BIAS);
    t.p2 = vec2<i32>(q2) - vec2<i32>(COORD_BIAS);
    t.flip = select(-1, 1, ((a.w >> 24u) & 1u) == 1u);
    // The bounds as `setup` computes them.
    let mn = min(min(t.p0, t.p1), t.p2);
    let mx = max(max(t.p0, t.p1), t.p2);
    let size = vec2<i32>(i32(params.width), i32(params.height));
    t.lo = max((mn - vec2<i32>(HALF_PIXEL) + vec2<i32>(255)) >> vec2<u32>(SUBPIXEL_BITS), vec2<i32>(0));
    t.hi = min((mx - vec2<i32>(HALF_PIXEL)) >> vec2<u32>(SUBPIXEL_BITS), size - vec2<i32>(1));
    t.d = bitcast<vec3<f32>>(b.xyz);
    t.ok = true;
    return Entry(t, b.w);
}

struct TileBox { lo: vec2<u32>, hi: vec2<u32> }

fn tile_box(t: Setup) -> TileBox {
    return TileBox(vec2<u32>(t.lo) >> vec2<u32>(TILE_SHIFT), vec2<u32>(t.hi) >> vec2<u32>(TILE_SHIFT));
}

// Whether the triangle may cover a pixel centre of tile (x, y): false only when, for one edge,
// even the tile's pixel centre (within the triangle's box) farthest on the inner side of that
// edge is outside it (the exact integer sign of `edge`; zero counts as possibly inside). Bin and
// fill skip tiles that fail it, so thin and diagonal triangles take fewer tile slots than
// their boxes span; the tile pass tests every pixel exactly, so the output does not change.
// (Skipping the test for boxes one tile wide or high, which the triangle crosses end to end,
// bins 4% more entries at 20K faces and 512^2: small triangles often cross into a neighbour
// tile without covering a pixel centre there.)
fn tile_overlaps(t: Setup, x: u32, y: u32) -> bool {
    let lo = max(vec2<i32>(vec2<u32>(x, y) << vec2<u32>(TILE_SHIFT)), t.lo);
    let hi = min(vec2<i32>(vec2<u32>(x, y) << vec2<u32>(TILE_SHIFT)) + vec2<i32>(i32(TILE) - 1), t.hi);
    let lo_s = (lo << vec2<u32>(SUBPIXEL_BITS)) + vec2<i32>(HALF_PIXEL);
    let hi_s = (hi << vec2<u32>(SUBPIXEL_BITS)) + vec2<i32>(HALF_PIXEL);
    return edge_reaches(t.p1, t.p2, t.flip, lo_s, hi_s)
        && edge_reaches(t.p2, t.p0, t.flip, lo_s, hi_s)
        && edge_reaches(t.p0, t.p1, t.flip, lo_s, hi_s);
}

// flip * (b - a) x (p - a) >= 0 at the corner of [lo, hi] where it is largest: it grows with
// p.x when -flip * (b - a).y > 0 and with p.y when flip * (b - a).x > 0.
fn edge_reaches(a: vec2<i32>, b: vec2<i32>, flip: i32, lo: vec2<i32>, hi: vec2<i32>) -> bool {
    let g = flip * (b - a);
    let p = vec2<i32>(select(lo.x, hi.x, g.y < 0), select(lo.y, hi.y, g.x > 0));
    return edge(a, b, p).sign * flip >= 0;
}

// Pass 1, one invocation per (view, triangle).
@compute @workgroup_size(64)
fn rasterize_forward_bin(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if (i >= params.views * params.triangles) { return; }
    let view = i / params.triangles;
    let c = corners(view, i % params.triangles);
    corners_out[3u * i] = select(vec4<f32>(0.0), c.c0, c.ok);
    corners_out[3u * i + 1u] = select(vec4<f32>(0.0), c.c1, c.ok);
    corners_out[3u * i + 2u] = select(vec4<f32>(0.0), c.c2, c.ok);
    let t = setup(c);
    if (!t.ok) { return; }
    let b = tile_box(t);
    let base = view * tiles_per_view();
    let tx = tiles_x();
    let single = all(b.lo == b.hi);
    for (var y = b.lo.y; y <= b.hi.y; y++) {
        for (var x = b.lo.x; x <= b.hi.x; x++) {
            if (single || tile_overlaps(t, x, y)) {
                atomicAdd(&tiles[base + y * tx + x], 1u);
            }
        }
    }
}

var<workgroup> chunk_sums: array<u32, 64>;

// Pass 2, one workgroup of 64: exclusive prefix sum of the V T tile counts, chunk by chunk.
@compute @workgroup_size(64)
fn rasterize_forward_bin_scan(@builtin(local_invocation_index) lid: u32) {
    let n = params.views * tiles_per_view();
    let chunk = (n + 63u) / 64u;
    let begin = min(lid * chunk, n);
    let end = min(begin + chunk, n);
    var sum = 0u;
    for (var i = begin; i < end; i++) {
        sum += atomicLoad(&tiles[i]);
    }
    chunk_sums[lid] = sum;
    workgroupBarrier();
    var offset = 0u;
    for (var k = 0u; k < lid; k++) {
        offset += chunk_sums[k];
    }
    for (var i = begin; i < end; i++) {
        let c = atomicLoad(&tiles[i]);
        atomicStore(&tiles[n + i], offset);
        atomicStore(&tiles[i], offset);
        offset += c;
    }
    if (lid == 63u) { atomicStore(&tiles[2u * n], offset); }
}

// Pass 3, one invocation per (view, triangle): small triangles into their tiles' ranges.
@compute @workgroup_size(64)
fn rasterize_forward_bin_fill(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if (i >= params.views * params.triangles) { return; }
    let t = load_setup(i);
    if (!t.ok) { return; }
    let b = tile_box(t);
    let view = i / params.triangles;
    let f = i % params.triangles;
    let base = view * tiles_per_view();
    let tx = tiles_x();
    let capacity = arrayLength(&entries) / 2u;
    let packed = pack_entry(t, f);
    var spilled = false;
    let single = all(b.lo == b.hi);
    for (var y = b.lo.y; y <= b.hi.y; y++) {
        for (var x = b.lo.x; x <= b.hi.x; x++) {
            if (!(single || tile_overlaps(t, x, y))) { continue; }
            let slot = atomicAdd(&tiles[base + y * tx + x], 1u);
            if (slot < capacity) {
                entries[2u * slot] = packed[0];
                entries[2u * slot + 1u] = packed[1];
            } else {
                spilled = true;
            }
        }
    }
    if (spilled) {
        let slot = atomicAdd(&spill[view], 1u);
        atomicStore(&spill[params.views + view * params.triangles + slot], f);
    }
}

struct Best { bits: u32, f: u32 }

// Keeps the smaller (depth bits, id): depths are >= 0 (cover maps -0 and NaN to 0), so their
// bits order like their values; 0xffffffff ids mean none.
fn consider(best: Best, t: Setup, f: u32, x: i32, y: i32) -> Best {
    if (x < t.lo.x || x > t.hi.x) { return best; }
    let d = cover(t, x, y);
    if (d < 0.0) { return best; }
    let bits = bitcast<u32>(d);
    if (bits < best.bits || (bits == best.bits && f < best.f)) {
        return Best(bits, f);
    }
    return best;
}

// Pass 4, one workgroup per tile, one invocation per pixel of it (local index = row * 8 + col).
@compute @workgroup_size(64)
fn rasterize_forward_tile(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let tile = wid.x + wid.y * nwg.x;
    let per_view = tiles_per_view();
    let n = params.views * per_view;
    if (tile >= n) { return; }
    let view = tile / per_view;
    let in_view = tile % per_view;
    let tx = tiles_x();
    let x = i32(((in_view % tx) << TILE_SHIFT) + (lid & (TILE - 1u)));
    let y = i32(((in_view / tx) << TILE_SHIFT) + (lid >> TILE_SHIFT));
    if (u32(x) >= params.width || u32(y) >= params.height) { return; }
    var best = Best(0xffffffffu, 0xffffffffu);
    let first = view * params.triangles;
    let capacity = arrayLength(&entries_in) / 2u;
    let end = min(atomicLoad(&tiles[tile]), capacity);
    for (var k = min(atomicLoad(&tiles[n + tile]), capacity); k < end; k++) {
        let e = unpack_entry(entries_in[2u * k], entries_in[2u * k + 1u]);
        if (y >= e.t.lo.y && y <= e.t.hi.y) {
            best = consider(best, e.t, e.f, x, y);
        }
    }
    let spill_count = atomicLoad(&spill[view]);
    let list = params.views + first;
    for (var k = 0u; k < spill_count; k++) {
        let f = atomicLoad(&spill[list + k]);
        let t = load_setup(first + f);
        if (y >= t.lo.y && y <= t.hi.y) {
            best = consider(best, t, f, x, y);
        }
    }
    let pix = (view * params.height + u32(y)) * params.width + u32(x);
    if (best.f == 0xffffffffu) {
        rast_out[pix] = vec4<f32>(0.0);
        return;
    }
    let b = bary(load_corners(view * params.triangles + best.f), pixel_ndc(u32(x), u32(y)));
    rast_out[pix] = vec4<f32>(b.u, b.v, b.depth, f32(best.f + 1u));
}

// A triangle's three edge functions at one pixel centre, exactly, as hi * 2^10 + lo with
// 0 <= lo < 2^10: the unique split that `edge` computes, so signs and f32 values equal its.
// Stepping down a column adds ex * 2^SUBPIXEL_BITS (< 2^28) with a carry (column_triangle).
struct Edges { hi: vec3<i32>, lo: vec3<i32> }

fn edges_at(t: Setup, x: i32, y: i32) -> Edges {
    let s = vec2<i32>((x << SUBPIXEL_BITS) + HALF_PIXEL, (y << SUBPIXEL_BITS) + HALF_PIXEL);
    // Edges (p1, p2), (p2, p0), (p0, p1) side by side, as `cover` orders them.
    let ax = vec3<i32>(t.p1.x, t.p2.x, t.p0.x);
    let ay = vec3<i32>(t.p1.y, t.p2.y, t.p0.y);
    let ex = vec3<i32>(t.p2.x, t.p0.x, t.p1.x) - ax;
    let ey = vec3<i32>(t.p2.y, t.p0.y, t.p1.y) - ay;
    let dx = vec3<i32>(s.x) - ax;
    let dy = vec3<i32>(s.y) - ay;
    let split = vec3<u32>(SPLIT_BITS);
    let mask = vec3<i32>(SPLIT_MASK);
    let t1 = ex * (dy >> split) - ey * (dx >> split);
    let t2 = ex * (dy & mask) - ey * (dx & mask);
    return Edges(t1 + (t2 >> split), t2 & mask);
}

// Per-triangle constants of the column walk.
struct Column { step: vec3<i32>, top_left: vec3<bool>, flip: i32 }

fn column_of(t: Setup) -> Column {
    // Moving one pixel down adds ex * 256 to (b - a) x (p - a).
    let ex = vec3<i32>(t.p2.x - t.p1.x, t.p0.x - t.p2.x, t.p1.x - t.p0.x);
    let tl = vec3<bool>(top_left(t.p1, t.p2, t.flip), top_left(t.p2, t.p0, t.flip), top_left(t.p0, t.p1, t.flip));
    return Column(ex << vec3<u32>(SUBPIXEL_BITS), tl, t.flip);
}

// The bits of `cover`'s depth at the pixel whose edges are e, or all ones (never a winner)
// where the centre is outside; see column_triangle for the inside test.
fn depth_bits(e: Edges, c: Column, t: Setup, threshold: vec3<i32>) -> u32 {
    let key = (e.hi << vec3<u32>(1u)) + vec3<i32>(e.lo != vec3<i32>(0));
    let inside = all(key * c.flip >= threshold);
    let v = vec3<f32>(e.hi) * 1024.0 + vec3<f32>(e.lo);
    let sum = v.x + v.y + v.z;
    let b0 = v.x / sum;
    let b1 = v.y / sum;
    let b2 = v.z / sum;
    let d = b2 * t.d.z + (b1 * t.d.y + b0 * t.d.x);
    return select(0xffffffffu, bitcast<u32>(select(0.0, d, d > 0.0)), inside);
}

struct ColumnWinners { bits_lo: vec4<u32>, bits_hi: vec4<u32>, ids_lo: vec4<u32>, ids_hi: vec4<u32> }

// One triangle against the column at x of the tile whose top row is y0: the tests of `cover`
// in fewer operations, bit for bit the same outcome.
// - Inside: with e = hi 2^10 + lo (0 <= lo < 2^10), key = 2 hi + (lo != 0) has e's sign and
//   |key| < 2^31 (|hi| < 2^29), and `cover`'s test (sign * flip > 0, or sign 0 on a top-left
//   edge) is flip * key >= (top-left ? 0 : 1).
// - Winner: (bits, f) < (best bits, best id) is bits < best bits + (f < best id), with no
//   overflow since depth bits are at most those of +inf and a slot without a winner holds
//   0xfffffffe; the second term is fixed per triangle because a slot changes at most once per
//   triangle (each row is visited once), after which it is not compared again.
fn column_triangle(best: ColumnWinners, w: Entry, x: i32, y0: i32) -> ColumnWinners {
    let t = w.t;
    if (x < t.lo.x || x > t.hi.x) { return best; }
    let f = vec4<u32>(w.f);
    var b = best;
    let limit_lo = b.bits_lo + vec4<u32>(f < b.ids_lo);
    let limit_hi = b.bits_hi + vec4<u32>(f < b.ids_hi);
    // Only the rows of the tile the box spans. On lavapipe a loop's trip count is the only
    // work that is really skipped (both sides of an `if` run, masked), so the rows are a loop
    // and the winner of row r is updated by selects, which keeps all eight in registers (an
    // indexed array would not stay there).
    let ys = max(t.lo.y, y0);
    let ye = min(t.hi.y, y0 + 7);
    let c = column_of(t);
    let threshold = select(vec3<i32>(1), vec3<i32>(0), c.top_left);
    let step_lo = c.step & vec3<i32>(SPLIT_MASK);
    let step_hi = c.step >> vec3<u32>(SPLIT_BITS);
    var e = edges_at(t, x, ys);
    // Rows 0-3 of the tile, then rows 4-7: each loop updates only its half of the winners.
    for (var y = ys; y <= min(ye, y0 + 3); y++) {
        let bits = vec4<u32>(depth_bits(e, c, t, threshold));
        let m = (vec4<i32>(y - y0) == vec4<i32>(0, 1, 2, 3)) & (bits < limit_lo);
        b.bits_lo = select(b.bits_lo, bits, m);
        b.ids_lo = select(b.ids_lo, f, m);
        let l = e.lo + step_lo;
        e = Edges(e.hi + step_hi + (l >> vec3<u32>(SPLIT_BITS)), l & vec3<i32>(SPLIT_MASK));
    }
    for (var y = max(ys, y0 + 4); y <= ye; y++) {
        let bits = vec4<u32>(depth_bits(e, c, t, threshold));
        let m = (vec4<i32>(y - y0) == vec4<i32>(4, 5, 6, 7)) & (bits < limit_hi);
        b.bits_hi = select(b.bits_hi, bits, m);
        b.ids_hi = select(b.ids_hi, f, m);
        let l = e.lo + step_lo;
        e = Edges(e.hi + step_hi + (l >> vec3<u32>(SPLIT_BITS)), l & vec3<i32>(SPLIT_MASK));
    }
    return b;
}

// Pass 4, column form (for CPU rasterizers): 8 invocations per tile, each owning a column of 8
// pixels in registers, so each triangle's entry and setup are loaded once per 8 pixels (on
// lavapipe each load is a loop over the lanes: shared/LAVAPIPE.md) where the pixel form loads
// them once per pixel row. A workgroup is 8 tiles in a row of the tile grid (ids past the
// last tile idle). Same tests, same (depth bits, id) minimum, so the same output.
@compute @workgroup_size(64)
fn rasterize_forward_tile_by_column(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    let tile = (wid.x + wid.y * nwg.x) * 8u + (lid >> TILE_SHIFT);
    let per_view = tiles_per_view();
    let n = params.views * per_view;
    if (tile >= n) { return; }
    let view = tile / per_view;
    let in_view = tile % per_view;
    let tx = tiles_x();
    let x = i32(((in_view % tx) << TILE_SHIFT) + (lid & (TILE - 1u)));
    let y0 = i32((in_view / tx) << TILE_SHIFT);
    if (u32(x) >= params.width) { return; }
    let capacity = arrayLength(&entries_in) / 2u;
    let start = min(atomicLoad(&tiles[n + tile]), capacity);
    let small = min(atomicLoad(&tiles[tile]), capacity) - start;
    let total = small + atomicLoad(&spill[view]);
    let first = view * params.triangles;
    let list = params.views + first;
    // The column's eight winners, rows 0-3 and 4-7: (depth bits, id), all ones = none.
    var w = ColumnWinners(vec4<u32>(0xfffffffeu), vec4<u32>(0xfffffffeu), vec4<u32>(0xffffffffu), vec4<u32>(0xffffffffu));
    // Two loops, not one with a branch: on lavapipe both sides of an `if` run (masked).
    for (var k = start; k < start + small; k++) {
        w = column_triangle(w, unpack_entry(entries_in[2u * k], entries_in[2u * k + 1u]), x, y0);
    }
    for (var k = small; k < total; k++) {
        let f = atomicLoad(&spill[list + k - small]);
        w = column_triangle(w, Entry(load_setup(first + f), f), x, y0);
    }
    let bits_lo = w.bits_lo;
    let bits_hi = w.bits_hi;
    let ids_lo = w.ids_lo;
    let ids_hi = w.ids_hi;
    write_winner(view, x, y0, Best(bits_lo.x, ids_lo.x));
    write_winner(view, x, y0 + 1, Best(bits_lo.y, ids_lo.y));
    write_winner(view, x, y0 + 2, Best(bits_lo.z, ids_lo.z));
    write_winner(view, x, y0 + 3, Best(bits_lo.w, ids_lo.w));
    write_winner(view, x, y0 + 4, Best(bits_hi.x, ids_hi.x));
    write_winner(view, x, y0 + 5, Best(bits_hi.y, ids_hi.y));
    write_winner(view, x, y0 + 6, Best(bits_hi.z, ids_hi.z));
    write_winner(view, x, y0 + 7, Best(bits_hi.w, ids_hi.w));
}

fn write_winner(view: u32, x: i32, y: i32, best: Best) {
    if (u32(y) >= params.height) { return; }
    let pix = (view * params.height + u32(y)) * params.width + u32(x);
    if (best.f == 0xffffffffu) {
        rast_out[pix] = vec4<f32>(0.0);
        return;
    }
    let b = bary(load_corners(view * params.triangles + best.f), pixel_ndc(u32(x), u32(y)));
    rast_out[pix] = vec4<f32>(b.u, b.v, b.depth, f32(best.f + 1u));
}
