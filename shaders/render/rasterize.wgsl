// Rasterize: clip positions [V, N, 4] and triangles [F, 3] to [V, H, W, 4] (u, v, z/w, tri+1).
// The arithmetic of snap/edge/top_left/setup/cover is mirrored bit for bit by
// src/reference/rasterize.rs; change both together.
//
// Bindings, forward (each entry uses a prefix of them):
//   0 params (uniform RasterParams)
//   1 clip [V, N, 4] f32 (read)
//   2 triangles [F, 3] u32 (read)
//   3 depth [V, H, W] atomic u32: ~bits(z/w) of the nearest cover, 0 = none (zero-cleared)
//   4 ids [V, H, W] atomic u32: ~triangle of the nearest cover, 0 = none (zero-cleared)
//   5 rast [V, H, W, 4] f32 (write): u, v, z/w, triangle id + 1
// Bindings, rasterize_backward:
//   3 rast [V, H, W, 4] (read), 4 drast [V, H, W, 4] (read; d u, d v, d z/w, ignored)
//   5 dclip [V, N, 4] atomic i32, fixed point scaled by params.grad_scale (accumulated)

struct RasterParams {
    views: u32,
    vertices: u32,
    triangles: u32,
    width: u32,
    height: u32,
    grad_scale: f32,
    _pad0: u32,
    _pad1: u32,
}

const WG: u32 = 64u;
const SUBPIXEL_BITS: u32 = 8u;
const HALF_PIXEL: i32 = 128;
const SPLIT_BITS: u32 = 10u;
const SPLIT_MASK: i32 = 1023;

@group(0) @binding(0) var<uniform> params: RasterParams;
@group(0) @binding(1) var<storage, read> clip: array<vec4<f32>>;               // [V, N, 4]
@group(0) @binding(2) var<storage, read> triangles: array<u32>;                // [F, 3]
@group(0) @binding(3) var<storage, read_write> depth: array<atomic<u32>>;      // [V, H, W]
@group(0) @binding(4) var<storage, read_write> ids: array<atomic<u32>>;        // [V, H, W]
@group(0) @binding(5) var<storage, read_write> rast: array<vec4<f32>>;         // [V, H, W, 4]

@group(0) @binding(3) var<storage, read> rast_in: array<vec4<f32>>;            // [V, H, W, 4]
@group(0) @binding(4) var<storage, read> drast: array<vec4<f32>>;              // [V, H, W, 4]
@group(0) @binding(5) var<storage, read_write> dclip: array<atomic<i32>>;      // [V, N, 4]

struct Snapped { p: vec2<i32>, ok: bool }

fn snap(c: vec4<f32>) -> Snapped {
    let ok = c.w > 0.0 && c.z >= 0.0 && c.z <= c.w && abs(c.x) <= 2.0 * c.w && abs(c.y) <= 2.0 * c.w;
    let sx = f32(params.width) * f32(HALF_PIXEL);
    let sy = f32(params.height) * f32(HALF_PIXEL);
    // round() is round-half-to-even, like the reference's round_ties_even.
    let px = i32(round((c.x / c.w + 1.0) * sx));
    let py = i32(round((1.0 - c.y / c.w) * sy));
    return Snapped(vec2<i32>(px, py), ok);
}

struct Edge { sign: i32, value: f32 }

// Exact sign of (b - a) x (p - a) in i32 arithmetic: see the reference's `edge`.
fn edge(a: vec2<i32>, b: vec2<i32>, p: vec2<i32>) -> Edge {
    let ex = b.x - a.x;
    let ey = b.y - a.y;
    let dx = p.x - a.x;
    let dy = p.y - a.y;
    let t1 = ex * (dy >> SPLIT_BITS) - ey * (dx >> SPLIT_BITS);
    let t2 = ex * (dy & SPLIT_MASK) - ey * (dx & SPLIT_MASK);
    let hi = t1 + (t2 >> SPLIT_BITS);
    let lo = t2 & SPLIT_MASK;
    var sign = select(0, 1, lo != 0);
    if (hi != 0) { sign = select(-1, 1, hi > 0); }
    return Edge(sign, f32(hi) * 1024.0 + f32(lo));
}

fn top_left(a: vec2<i32>, b: vec2<i32>, flip: i32) -> bool {
    let ex = flip * (b.x - a.x);
    let ey = flip * (b.y - a.y);
    return ey < 0 || (ey == 0 && ex > 0);
}

struct Setup {
    p0: vec2<i32>, p1: vec2<i32>, p2: vec2<i32>,
    flip: i32,
    d: vec3<f32>,
    lo: vec2<i32>, hi: vec2<i32>,
    ok: bool,
}

struct Corners { c0: vec4<f32>, c1: vec4<f32>, c2: vec4<f32>, ok: bool }

fn corners(view: u32, f: u32) -> Corners {
    let i0 = triangles[3u * f];
    let i1 = triangles[3u * f + 1u];
    let i2 = triangles[3u * f + 2u];
    let n = params.vertices;
    let ok = i0 < n && i1 < n && i2 < n;
    let base = view * n;
    return Corners(clip[base + min(i0, n - 1u)], clip[base + min(i1, n - 1u)], clip[base + min(i2, n - 1u)], ok);
}

fn setup(c: Corners) -> Setup {
    var t: Setup;
    t.ok = false;
    let s0 = snap(c.c0);
    let s1 = snap(c.c1);
    let s2 = snap(c.c2);
    if (!(c.ok && s0.ok && s1.ok && s2.ok)) { return t; }
    t.p0 = s0.p;
    t.p1 = s1.p;
    t.p2 = s2.p;
    t.flip = edge(t.p0, t.p1, t.p2).sign;
    if (t.flip == 0) { return t; }
    let mn = min(min(t.p0, t.p1), t.p2);
    let mx = max(max(t.p0, t.p1), t.p2);
    let size = vec2<i32>(i32(params.width), i32(params.height));
    t.lo = max((mn - vec2<i32>(HALF_PIXEL) + vec2<i32>(255)) >> vec2<u32>(SUBPIXEL_BITS), vec2<i32>(0));
    t.hi = min((mx - vec2<i32>(HALF_PIXEL)) >> vec2<u32>(SUBPIXEL_BITS), size - vec2<i32>(1));
    if (any(t.lo > t.hi)) { return t; }
    t.d = vec3<f32>(c.c0.z / c.c0.w, c.c1.z / c.c1.w, c.c2.z / c.c2.w);
    t.ok = true;
    return t;
}

// The depth-test value at pixel (x, y), or -1 when the pixel centre is not covered.
fn cover(t: Setup, x: i32, y: i32) -> f32 {
    let s = vec2<i32>((x << SUBPIXEL_BITS) + HALF_PIXEL, (y << SUBPIXEL_BITS) + HALF_PIXEL);
    let e0 = edge(t.p1, t.p2, s);
    let e1 = edge(t.p2, t.p0, s);
    let e2 = edge(t.p0, t.p1, s);
    let in0 = e0.sign * t.flip > 0 || (e0.sign == 0 && top_left(t.p1, t.p2, t.flip));
    let in1 = e1.sign * t.flip > 0 || (e1.sign == 0 && top_left(t.p2, t.p0, t.flip));
    let in2 = e2.sign * t.flip > 0 || (e2.sign == 0 && top_left(t.p0, t.p1, t.flip));
    if (!(in0 && in1 && in2)) { return -1.0; }
    let sum = e0.value + e1.value + e2.value;
    let b0 = e0.value / sum;
    let b1 = e1.value / sum;
    let b2 = e2.value / sum;
    // Plain products and sums in this order, as in the reference (lavapipe does not contract
    // them; a backend that fuses them may resolve one-ulp depth ties differently).
    let d = b2 * t.d.z + (b1 * t.d.y + b0 * t.d.x);
    return select(0.0, d, d > 0.0);
}

fn linear_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}

// Pass 1, one invocation per (view, triangle): the nearest depth per pixel.
@compute @workgroup_size(64)
fn rasterize_forward_depth(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if (i >= params.views * params.triangles) { return; }
    let view = i / params.triangles;
    let t = setup(corners(view, i % params.triangles));
    if (!t.ok) { return; }
    let plane = view * params.width * params.height;
    for (var y = t.lo.y; y <= t.hi.y; y++) {
        let row = plane + u32(y) * params.width;
        for (var x = t.lo.x; x <= t.hi.x; x++) {
            let d = cover(t, x, y);
            // The atomics are most of this pass on lavapipe (measured: without them it ran 3-4x
            // faster), so the read-modify-write is skipped where a load shows it would lose.
            let key = ~bitcast<u32>(d);
            if (d >= 0.0 && atomicLoad(&depth[row + u32(x)]) < key) {
                atomicMax(&depth[row + u32(x)], key);
            }
        }
    }
}

// Pass 2: among the covers at the nearest depth, the smallest triangle id.
@compute @workgroup_size(64)
fn rasterize_forward_id(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    if (i >= params.views * params.triangles) { return; }
    let view = i / params.triangles;
    let f = i % params.triangles;
    let t = setup(corners(view, f));
    if (!t.ok) { return; }
    let plane = view * params.width * params.height;
    for (var y = t.lo.y; y <= t.hi.y; y++) {
        let row = plane + u32(y) * params.width;
        for (var x = t.lo.x; x <= t.hi.x; x++) {
            let d = cover(t, x, y);
            if (d >= 0.0 && atomicLoad(&depth[row + u32(x)]) == ~bitcast<u32>(d)) {
                atomicMax(&ids[row + u32(x)], ~f);
            }
        }
    }
}

struct Bary {
    q0: vec2<f32>, q1: vec2<f32>, q2: vec2<f32>,
    a0: vec2<f32>, a1: vec2<f32>, a2: vec2<f32>,
    area: vec3<f32>,
    t: vec3<f32>,
    t_sum: f32,
    d: vec3<f32>,
    u: f32,
    v: f32,
    depth: f32,
}

fn cross2(a: vec2<f32>, b: vec2<f32>) -> f32 {
    return a.x * b.y - a.y * b.x;
}

fn pixel_ndc(x: u32, y: u32) -> vec2<f32> {
    return vec2<f32>((f32(x) + 0.5) * (2.0 / f32(params.width)) - 1.0,
                     1.0 - (f32(y) + 0.5) * (2.0 / f32(params.height)));
}

// Perspective-correct barycentrics relative to the pixel centre (see the reference's `bary`).
fn bary(c: Corners, r: vec2<f32>) -> Bary {
    var b: Bary;
    b.q0 = c.c0.xy / c.c0.w;
    b.q1 = c.c1.xy / c.c1.w;
    b.q2 = c.c2.xy / c.c2.w;
    b.a0 = b.q0 - r;
    b.a1 = b.q1 - r;
    b.a2 = b.q2 - r;
    b.area = vec3<f32>(cross2(b.a1, b.a2), cross2(b.a2, b.a0), cross2(b.a0, b.a1));
    b.t = b.area / vec3<f32>(c.c0.w, c.c1.w, c.c2.w);
    b.t_sum = b.t.x + b.t.y + b.t.z;
    b.d = vec3<f32>(c.c0.z / c.c0.w, c.c1.z / c.c1.w, c.c2.z / c.c2.w);
    let a_sum = b.area.x + b.area.y + b.area.z;
    b.depth = (b.area.x * b.d.x + b.area.y * b.d.y + b.area.z * b.d.z) / a_sum;
    b.u = b.t.x / b.t_sum;
    b.v = b.t.y / b.t_sum;
    return b;
}

// Pass 3, one invocation per pixel: the winner's barycentrics and depth.
@compute @workgroup_size(64)
fn rasterize_forward_resolve(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    let plane = params.width * params.height;
    if (i >= params.views * plane) { return; }
    let key = atomicLoad(&ids[i]);
    if (key == 0u || atomicLoad(&depth[i]) == 0u) {
        rast[i] = vec4<f32>(0.0);
        return;
    }
    let f = ~key;
    let view = i / plane;
    let pix = i % plane;
    let b = bary(corners(view, f), pixel_ndc(pix % params.width, pix / params.width));
    rast[i] = vec4<f32>(b.u, b.v, b.depth, f32(f + 1u));
}

fn add_fixed(slot: u32, g: f32) {
    // Clamped so one pixel cannot wrap the accumulator; NaN becomes 0.
    let q = clamp(round(g * params.grad_scale), -1.0e9, 1.0e9);
    atomicAdd(&dclip[slot], select(0, i32(q), q == q));
}

fn scatter(view: u32, vertex: u32, g: vec4<f32>) {
    let slot = 4u * (view * params.vertices + vertex);
    add_fixed(slot, g.x);
    add_fixed(slot + 1u, g.y);
    add_fixed(slot + 2u, g.z);
    add_fixed(slot + 3u, g.w);
}

// One invocation per pixel: d(u, v, z/w) to the winner's three clip positions (see the
// reference's `pixel_clip_gradient` for the chain). Fixed-point adds make the sum exact and
// independent of the order the pixels run in.
@compute @workgroup_size(64)
fn rasterize_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = linear_id(gid, nwg);
    let plane = params.width * params.height;
    if (i >= params.views * plane) { return; }
    let id = u32(rast_in[i].w);
    if (id == 0u || id > params.triangles) { return; }
    let f = id - 1u;
    let view = i / plane;
    let pix = i % plane;
    let c = corners(view, f);
    if (!c.ok) { return; }
    let g = drast[i];
    let b = bary(c, pixel_ndc(pix % params.width, pix / params.width));
    let w = vec3<f32>(c.c0.w, c.c1.w, c.c2.w);
    let dot_ = g.x * b.u + g.y * b.v;
    let gt = (vec3<f32>(g.x, g.y, 0.0) - vec3<f32>(dot_)) / b.t_sum;
    let a_sum = b.area.x + b.area.y + b.area.z;
    let d_area = gt / w + g.z * (b.d - vec3<f32>(b.depth)) / a_sum;
    let dd = g.z * b.area / a_sum;
    let dz = dd / w;
    var dw = -gt * b.t / w - dd * b.d / w;
    // area0 = cross(a1, a2), area1 = cross(a2, a0), area2 = cross(a0, a1).
    let da0 = d_area.y * vec2<f32>(-b.a2.y, b.a2.x) + d_area.z * vec2<f32>(b.a1.y, -b.a1.x);
    let da1 = d_area.z * vec2<f32>(-b.a0.y, b.a0.x) + d_area.x * vec2<f32>(b.a2.y, -b.a2.x);
    let da2 = d_area.x * vec2<f32>(-b.a1.y, b.a1.x) + d_area.y * vec2<f32>(b.a0.y, -b.a0.x);
    dw -= vec3<f32>(dot(da0, b.q0), dot(da1, b.q1), dot(da2, b.q2)) / w;
    let i0 = triangles[3u * f];
    let i1 = triangles[3u * f + 1u];
    let i2 = triangles[3u * f + 2u];
    scatter(view, i0, vec4<f32>(da0 / w.x, dz.x, dw.x));
    scatter(view, i1, vec4<f32>(da1 / w.y, dz.y, dw.y));
    scatter(view, i2, vec4<f32>(da2 / w.z, dz.z, dw.z));
}
