// Rasterize, binned variant: the same contract and the same arithmetic as rasterize.wgsl (this
// file is compiled after it and reuses its params, bindings 0-2, snap/edge/setup/cover/bary),
// with the per-pixel global atomics replaced by screen tiles of TILE x TILE pixels:
//
//   1. rasterize_forward_bin (one invocation per view-triangle): triangle setup, stored once;
//      a triangle whose bounding box spans at most MAX_TILES tiles adds 1 to each of their
//      counts (one atomic per tile, not per pixel); a larger one is appended to its view's
//      large list instead.
//   2. rasterize_forward_bin_scan (one workgroup): exclusive prefix sum of the counts, giving
//      each tile its range of the entry list; the counts become fill cursors.
//   3. rasterize_forward_bin_fill (one invocation per view-triangle): the small triangles'
//      ids into their tiles' ranges (order within a range is arbitrary: step 4 does not
//      depend on it).
//   4. rasterize_forward_tile (one workgroup per tile, one invocation per pixel): each
//      invocation walks its tile's range, then its view's large list, keeping the nearest
//      (depth bits, triangle id) in registers; the minimum of that total order does not
//      depend on the walk order, so the result equals the atomic variant's bit for bit. It
//      writes (u, v, z/w, id + 1) directly: no per-pixel atomics, no resolve pass.
//
// All invocations of a tile read the same list entry and setup at the same time (uniform
// loads), and a whole tile row skips a triangle whose bounding box misses that row.
//
// Bindings (after rasterize.wgsl's 0 params, 1 clip, 2 triangles):
//   3 setups [V, F, 3] vec4<u32>: per view-triangle setup (see store_setup); flip 0 = culled
//   4 tiles [2 V T + 1] atomic u32: [0, VT) counts, then cursors (= range ends after fill);
//     [VT, 2VT) range starts; zero-cleared before the bin pass. T = tiles per view.
//   5 entries [V F MAX_TILES] u32: triangle ids by tile range
//   6 large [V + V F] atomic u32: [0, V) count per view (zero-cleared), then V lists of F ids
//   7 rast_out [V, H, W, 4] f32 (write; tile pass): u, v, z/w, triangle id + 1

const TILE: u32 = 8u;
const TILE_SHIFT: u32 = 3u;
// Bounding boxes of at most this many tiles go to tile lists (so `entries` needs V F MAX_TILES
// slots); the rest to the large list, which every tile of the view walks.
const MAX_TILES: u32 = 8u;

@group(0) @binding(3) var<storage, read_write> setups: array<vec4<u32>>;      // [V, F, 3]
@group(0) @binding(4) var<storage, read_write> tiles: array<atomic<u32>>;     // [2 V T + 1]
@group(0) @binding(5) var<storage, read_write> entries: array<u32>;           // [V F MAX_TILES]
@group(0) @binding(6) var<storage, read_write> large: array<atomic<u32>>;     // [V + V F]
@group(0) @binding(7) var<storage, read_write> rast_out: array<vec4<f32>>;    // [V, H, W, 4]

@group(0) @binding(3) var<storage, read> setups_in: array<vec4<u32>>;         // [V, F, 3]
@group(0) @binding(5) var<storage, read> entries_in: array<u32>;              // [V F MAX_TILES]

fn tiles_x() -> u32 { return (params.width + TILE - 1u) >> TILE_SHIFT; }
fn tiles_per_view() -> u32 { return tiles_x() * ((params.height + TILE - 1u) >> TILE_SHIFT); }

fn pack2(v: vec2<i32>) -> u32 { return u32(v.x) | (u32(v.y) << 16u); }
fn unpack2(u: u32) -> vec2<i32> { return vec2<i32>(i32(u & 0xffffu), i32(u >> 16u)); }

// Bounds are in [0, MAX_SIDE), so 16 bits each.
fn store_setup(slot: u32, t: Setup) {
    var flip = 0;
    if (t.ok) { flip = t.flip; }
    setups[3u * slot] = bitcast<vec4<u32>>(vec4<i32>(t.p0, t.p1));
    setups[3u * slot + 1u] = vec4<u32>(bitcast<vec2<u32>>(t.p2), bitcast<u32>(flip), pack2(t.lo));
    setups[3u * slot + 2u] = vec4<u32>(bitcast<vec3<u32>>(t.d), pack2(t.hi));
}

fn load_setup(slot: u32) -> Setup {
    let a = setups_in[3u * slot];
    let b = setups_in[3u * slot + 1u];
    let c = setups_in[3u * slot + 2u];
    var t: Setup;
    t.p0 = bitcast<vec2<i32>>(a.xy);
    t.p1 = bitcast<vec2<i32>>(a.zw);
    t.p2 = bitcast<vec2<i32>>(b.xy);
    t.flip = bitcast<i32>(b.z);
    t.lo = unpack2(b.w);
    t.d = bitcast<vec3<f32>>(c.xyz);
    t.hi = unpack2(c.w);
    t.ok = t.flip != 0;
    return t;
}

struct TileBox { lo: vec2<u32>, hi: vec2<u32>, count: u32 }

fn tile_box(t: Setup) -> TileBox {
    let lo = vec2<u32>(t.lo) >> vec2<u32>(TILE_SHIFT);
    let hi = vec2<u32>(t.hi) >> vec2<u32>(TILE_SHIFT);
    let n = hi - lo + vec2<u32>(1u);
    return TileBox(lo, hi, n.x * n.y);
}

// Pass 1, one invocation per (view, triangle).
@compute @workgroup_size(64)
fn rasterize_forward_bin(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if (i >= params.views * params.triangles) { return; }
    let view = i / params.triangles;
    let t = setup(corners(view, i % params.triangles));
    store_setup(i, t);
    if (!t.ok) { return; }
    let b = tile_box(t);
    if (b.count > MAX_TILES) {
        let slot = atomicAdd(&large[view], 1u);
        atomicStore(&large[params.views + view * params.triangles + slot], i % params.triangles);
        return;
    }
    let base = view * tiles_per_view();
    let tx = tiles_x();
    for (var y = b.lo.y; y <= b.hi.y; y++) {
        for (var x = b.lo.x; x <= b.hi.x; x++) {
            atomicAdd(&tiles[base + y * tx + x], 1u);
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
    if (b.count > MAX_TILES) { return; }
    let view = i / params.triangles;
    let f = i % params.triangles;
    let base = view * tiles_per_view();
    let tx = tiles_x();
    for (var y = b.lo.y; y <= b.hi.y; y++) {
        for (var x = b.lo.x; x <= b.hi.x; x++) {
            entries[atomicAdd(&tiles[base + y * tx + x], 1u)] = f;
        }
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
    let end = atomicLoad(&tiles[tile]);
    for (var k = atomicLoad(&tiles[n + tile]); k < end; k++) {
        let f = entries_in[k];
        let t = load_setup(first + f);
        if (y >= t.lo.y && y <= t.hi.y) {
            best = consider(best, t, f, x, y);
        }
    }
    let large_count = atomicLoad(&large[view]);
    let list = params.views + first;
    for (var k = 0u; k < large_count; k++) {
        let f = atomicLoad(&large[list + k]);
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
    let b = bary(corners(view, best.f), pixel_ndc(u32(x), u32(y)));
    rast_out[pix] = vec4<f32>(b.u, b.v, b.depth, f32(best.f + 1u));
}
