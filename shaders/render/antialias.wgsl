// Antialias: blends across silhouette edges between adjacent pixels (contract in
// src/render/antialias.rs; the same tests in the same order as src/reference/antialias.rs).
// One invocation per pixel gathers the blends of the four pairs it belongs to, so no atomics
// in the forward and none for the colour gradient.
// Bindings, antialias_forward:
//   0 params (uniform AntialiasParams), 1 color [V, H, W, C] (read), 2 rast [V, H, W, 4] (read),
//   3 clip [V, N, 4] (read), 4 triangles [F, 3] u32 (read), 5 silhouettes [V, F] u32 (read,
//   from antialias_silhouettes), 6 out [V, H, W, C] (write)
// Bindings, antialias_silhouettes: 0 params, 3 clip, 4 triangles, 9 neighbors [F, 3] u32 (read),
//   10 silhouettes [V, F] u32 (write)
// Bindings, antialias_backward (0-5 as above):
//   6 dout [V, H, W, C] (read), 7 dcolor [V, H, W, C] (write),
//   8 dclip [V, N, 4] atomic i32 fixed point scaled by params.grad_scale (accumulated)

struct AntialiasParams {
    views: u32,
    vertices: u32,
    triangles: u32,
    width: u32,
    height: u32,
    channels: u32,
    grad_scale: f32,
    _pad0: u32,
}

const WG: u32 = 64u;
const NO_NEIGHBOR: u32 = 0xffffffffu;

@group(0) @binding(0) var<uniform> params: AntialiasParams;
@group(0) @binding(1) var<storage, read> color: array<f32>;                 // [V, H, W, C]
@group(0) @binding(2) var<storage, read> rast: array<vec4<f32>>;            // [V, H, W, 4]
@group(0) @binding(3) var<storage, read> clip: array<vec4<f32>>;            // [V, N, 4]
@group(0) @binding(4) var<storage, read> triangles: array<u32>;             // [F, 3]
@group(0) @binding(5) var<storage, read> silhouettes: array<u32>;           // [V, F] bits, see below
@group(0) @binding(6) var<storage, read_write> out: array<f32>;             // [V, H, W, C]

@group(0) @binding(6) var<storage, read> dout: array<f32>;                  // [V, H, W, C]
@group(0) @binding(7) var<storage, read_write> dcolor: array<f32>;          // [V, H, W, C]
@group(0) @binding(8) var<storage, read_write> dclip: array<atomic<i32>>;   // [V, N, 4]

// antialias_silhouettes, one invocation per (view, triangle): bit i set when edge i (corners i,
// i + 1) is a silhouette in that view, bit 3 when the triangle is drawn (snapped, not culled or
// degenerate). Classifying once per triangle instead of per pixel pair: on the 20K-face sphere
// at 256^2 almost every pair straddles two triangles, and the per-pair classification (four
// orientations, 24 loads) was most of the time.
@group(0) @binding(9) var<storage, read> neighbors: array<u32>;             // [F, 3]
@group(0) @binding(10) var<storage, read_write> silhouettes_out: array<u32>; // [V, F]

// snap and edge_sign: the same arithmetic as rasterize.wgsl (orientation must agree exactly
// with the reference, which uses the rasterizer's functions).
struct Snapped { p: vec2<i32>, ok: bool }

fn snap(c: vec4<f32>) -> Snapped {
    let ok = c.w > 0.0 && c.z >= 0.0 && c.z <= c.w && abs(c.x) <= 2.0 * c.w && abs(c.y) <= 2.0 * c.w;
    let sx = f32(params.width) * 128.0;
    let sy = f32(params.height) * 128.0;
    let px = i32(round((c.x / c.w + 1.0) * sx));
    let py = i32(round((1.0 - c.y / c.w) * sy));
    return Snapped(vec2<i32>(px, py), ok);
}

fn edge_sign(a: vec2<i32>, b: vec2<i32>, p: vec2<i32>) -> i32 {
    let ex = b.x - a.x;
    let ey = b.y - a.y;
    let dx = p.x - a.x;
    let dy = p.y - a.y;
    let t1 = ex * (dy >> 10u) - ey * (dx >> 10u);
    let t2 = ex * (dy & 1023) - ey * (dx & 1023);
    let hi = t1 + (t2 >> 10u);
    let lo = t2 & 1023;
    var sign = select(0, 1, lo != 0);
    if (hi != 0) { sign = select(-1, 1, hi > 0); }
    return sign;
}

fn orientation(f: u32, view: u32) -> i32 {
    if (f >= params.triangles) { return 0; }
    let n = params.vertices;
    let i0 = triangles[3u * f];
    let i1 = triangles[3u * f + 1u];
    let i2 = triangles[3u * f + 2u];
    if (i0 >= n || i1 >= n || i2 >= n) { return 0; }
    let s0 = snap(clip[view * n + i0]);
    let s1 = snap(clip[view * n + i1]);
    let s2 = snap(clip[view * n + i2]);
    if (!(s0.ok && s1.ok && s2.ok)) { return 0; }
    return edge_sign(s0.p, s1.p, s2.p);
}

@compute @workgroup_size(64)
fn antialias_silhouettes(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= params.views * params.triangles) { return; }
    let view = i / params.triangles;
    let f = i % params.triangles;
    let sign = orientation(f, view);
    var bits = 0u;
    if (sign != 0) {
        bits = 8u;
        for (var e = 0u; e < 3u; e++) {
            let nb = neighbors[3u * f + e];
            if (nb == NO_NEIGHBOR || orientation(nb, view) != sign) {
                bits |= 1u << e;
            }
        }
    }
    silhouettes_out[i] = bits;
}

fn pixel_xy(c: vec4<f32>) -> vec2<f32> {
    return vec2<f32>((c.x / c.w + 1.0) * (f32(params.width) * 0.5),
                     (1.0 - c.y / c.w) * (f32(params.height) * 0.5));
}

struct Hit {
    ok: bool,
    occluder: u32,
    other: u32,
    t: f32,
    va: u32,
    vb: u32,
    a: vec2<f32>,
    b: vec2<f32>,
    s: f32,
    axis: u32,
    dir: f32,
}

fn component(v: vec2<f32>, k: u32) -> f32 {
    return select(v.x, v.y, k == 1u);
}

// Pair q of pixel (x, y) (0 right, 1 left, 2 down, 3 up: the reference's order), whose first
// pixel is A and second B along the axis (see the reference's `pair`). `own` is rast at (x, y),
// loaded once by the caller for all four pairs; one call site keeps the inlined code small.
fn pair(view: u32, x: u32, y: u32, q: u32, own: vec4<f32>) -> Hit {
    var hit: Hit;
    hit.ok = false;
    let axis = q / 2u;
    let own_first = q % 2u == 0u;
    if (!own_first && select(x, y, axis == 1u) == 0u) { return hit; }
    let xa = select(x, x - select(1u, 0u, axis == 1u), !own_first);
    let ya = select(y, y - select(0u, 1u, axis == 1u), !own_first);
    let xb = select(xa + 1u, xa, axis == 1u);
    let yb = select(ya, ya + 1u, axis == 1u);
    if (xb >= params.width || yb >= params.height) { return hit; }
    let ia = (view * params.height + ya) * params.width + xa;
    let ib = (view * params.height + yb) * params.width + xb;
    let other = rast[select(ia, ib, own_first)];
    let ra = select(other, own, own_first);
    let rb = select(own, other, own_first);
    if (ra.w == rb.w) { return hit; }
    let a_occludes = rb.w == 0.0 || (ra.w != 0.0 && (ra.z < rb.z || (ra.z == rb.z && ra.w < rb.w)));
    hit.occluder = select(ib, ia, a_occludes);
    hit.other = select(ia, ib, a_occludes);
    let f = u32(select(rb.w, ra.w, a_occludes)) - 1u;
    if (f >= params.triangles) { return hit; }
    let bits = silhouettes[view * params.triangles + f];
    if ((bits & 8u) == 0u) { return hit; }
    hit.dir = select(-1.0, 1.0, a_occludes);
    hit.axis = axis;
    let centre = select(vec2<f32>(f32(xb) + 0.5, f32(yb) + 0.5), vec2<f32>(f32(xa) + 0.5, f32(ya) + 0.5), a_occludes);
    let k = axis;
    let j = 1u - axis;
    let n = params.vertices;
    for (var i = 0u; i < 3u; i++) {
        if ((bits & (1u << i)) == 0u) { continue; }
        let va = triangles[3u * f + i];
        let vb = triangles[3u * f + (i + 1u) % 3u];
        let a = pixel_xy(clip[view * n + va]);
        let b = pixel_xy(clip[view * n + vb]);
        let d = component(b, j) - component(a, j);
        if (d == 0.0) { continue; }
        let s = (component(centre, j) - component(a, j)) / d;
        if (!(s >= 0.0 && s <= 1.0)) { continue; }
        let crossing = component(a, k) + s * (component(b, k) - component(a, k));
        let t = (crossing - component(centre, k)) * hit.dir;
        if (t > 0.0 && t < 1.0) {
            hit.ok = true;
            hit.t = t;
            hit.va = va;
            hit.vb = vb;
            hit.a = a;
            hit.b = b;
            hit.s = s;
            return hit;
        }
    }
    return hit;
}

struct Blend { blended: u32, source: u32, f: f32 }

fn blend(h: Hit) -> Blend {
    if (h.t > 0.5) { return Blend(h.other, h.occluder, h.t - 0.5); }
    return Blend(h.occluder, h.other, 0.5 - h.t);
}

@compute @workgroup_size(64)
fn antialias_forward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = gid.x + gid.y * nwg.x * WG;
    let plane = params.width * params.height;
    if (p >= params.views * plane) { return; }
    let view = p / plane;
    let x = (p % plane) % params.width;
    let y = (p % plane) / params.width;
    let c = params.channels;
    for (var k = 0u; k < c; k++) {
        out[p * c + k] = color[p * c + k];
    }
    let own = rast[p];
    for (var q = 0u; q < 4u; q++) {
        let h = pair(view, x, y, q, own);
        if (!h.ok) { continue; }
        let b = blend(h);
        if (b.blended != p) { continue; }
        for (var k = 0u; k < c; k++) {
            out[p * c + k] += b.f * (color[b.source * c + k] - color[p * c + k]);
        }
    }
}

fn add_fixed(slot: u32, g: f32) {
    // Clamped so one pair cannot wrap the accumulator; NaN becomes 0.
    let q = clamp(round(g * params.grad_scale), -1.0e9, 1.0e9);
    atomicAdd(&dclip[slot], select(0, i32(q), q == q));
}

// d(loss)/d(clip) of the edge's endpoint (the reference's `edge_vertex_gradient`).
fn edge_vertex_gradient(h: Hit, which: u32, gt: f32, c: vec4<f32>) -> vec4<f32> {
    let k = h.axis;
    let j = 1u - h.axis;
    let d = component(h.b, j) - component(h.a, j);
    let span = component(h.b, k) - component(h.a, k);
    let g_cross = gt * h.dir;
    var dk: f32;
    var dj: f32;
    if (which == 0u) {
        dk = g_cross * (1.0 - h.s);
        dj = g_cross * span * (h.s - 1.0) / d;
    } else {
        dk = g_cross * h.s;
        dj = -g_cross * span * h.s / d;
    }
    let dp = select(vec2<f32>(dk, dj), vec2<f32>(dj, dk), k == 1u);
    let sx = f32(params.width) * 0.5;
    let sy = f32(params.height) * 0.5;
    let w = c.w;
    return vec4<f32>(dp.x * sx / w, -dp.y * sy / w, 0.0, (-dp.x * sx * c.x + dp.y * sy * c.y) / (w * w));
}

fn scatter(view: u32, vertex: u32, g: vec4<f32>) {
    let slot = 4u * (view * params.vertices + vertex);
    add_fixed(slot, g.x);
    add_fixed(slot + 1u, g.y);
    add_fixed(slot + 2u, g.z);
    add_fixed(slot + 3u, g.w);
}

// One invocation per pixel: the colour gradient gathered from its four pairs; the position
// gradient of the pairs this pixel starts (right and down), so each pair counts once.
@compute @workgroup_size(64)
fn antialias_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = gid.x + gid.y * nwg.x * WG;
    let plane = params.width * params.height;
    if (p >= params.views * plane) { return; }
    let view = p / plane;
    let x = (p % plane) % params.width;
    let y = (p % plane) / params.width;
    let c = params.channels;
    for (var k = 0u; k < c; k++) {
        dcolor[p * c + k] = dout[p * c + k];
    }
    let own = rast[p];
    for (var q = 0u; q < 4u; q++) {
        let h = pair(view, x, y, q, own);
        if (!h.ok) { continue; }
        let b = blend(h);
        for (var k = 0u; k < c; k++) {
            if (b.blended == p) { dcolor[p * c + k] -= b.f * dout[p * c + k]; }
            if (b.source == p) { dcolor[p * c + k] += b.f * dout[b.blended * c + k]; }
        }
        if (q == 0u || q == 2u) {
            var gt = 0.0;
            for (var k = 0u; k < c; k++) {
                gt += dout[b.blended * c + k] * (color[h.occluder * c + k] - color[h.other * c + k]);
            }
            let n = params.vertices;
            scatter(view, h.va, edge_vertex_gradient(h, 0u, gt, clip[view * n + h.va]));
            scatter(view, h.vb, edge_vertex_gradient(h, 1u, gt, clip[view * n + h.vb]));
        }
    }
}
