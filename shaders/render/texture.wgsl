// Texture: bilinear sampling of a texture [Ht, Wt, C] at UVs [P, 2] (P pixels, e.g. V*H*W from
// interpolate), glTF conventions: uv (0, 0) is the top-left corner of the image, texel centres
// at (i + 1/2) / Wt, wrap modes per axis (0 repeat, 1 mirrored repeat, 2 clamp to edge).
// Bindings, texture_forward:
//   0 params (uniform TextureParams), 1 texture [Ht, Wt, C] f32 (read), 2 uv [P, 2] (read),
//   3 out [P, C] (write)
// texture_forward_rgba: the same for C = 4 with one vec4 load per tap (on lavapipe each load is
//   a per-lane loop, so 4 loads instead of 16 matter): 1 texture [Ht, Wt, 4] as vec4, 3 out [P, 4]
// Bindings, texture_backward (0-2 as above):
//   3 dout [P, C] (read), 4 dtexture [Ht, Wt, C] atomic i32 fixed point scaled by
//   params.grad_scale (accumulated), 5 duv [P, 2] (write)

struct TextureParams {
    pixels: u32,
    width: u32,
    height: u32,
    channels: u32,
    wrap_s: u32,
    wrap_t: u32,
    grad_scale: f32,
    _pad0: u32,
}

const WG: u32 = 64u;

@group(0) @binding(0) var<uniform> params: TextureParams;
@group(0) @binding(1) var<storage, read> tex: array<f32>;                   // [Ht, Wt, C]
@group(0) @binding(2) var<storage, read> uv: array<vec2<f32>>;              // [P, 2]
@group(0) @binding(3) var<storage, read_write> out: array<f32>;             // [P, C]

@group(0) @binding(1) var<storage, read> tex4: array<vec4<f32>>;           // [Ht, Wt, 4]
@group(0) @binding(3) var<storage, read_write> out4: array<vec4<f32>>;      // [P, 4]

@group(0) @binding(3) var<storage, read> dout: array<f32>;                  // [P, C]
@group(0) @binding(4) var<storage, read_write> dtex: array<atomic<i32>>;    // [Ht, Wt, C]
@group(0) @binding(5) var<storage, read_write> duv: array<vec2<f32>>;       // [P, 2]

// i mod n in [0, n) without integer division, which CPU backends cannot vectorize (measured on
// lavapipe: the RGBA forward ran about 2x faster without `%`). |i| < 2^24 (taps() bounds it), so
// the conversions are exact and the rounded quotient is off by at most one, which the selects fix.
fn modulo(i: i32, n: i32) -> i32 {
    let q = i32(floor(f32(i) / f32(n)));
    let m = i - q * n;
    let r = select(m, m + n, m < 0);
    return select(r, r - n, r >= n);
}

fn wrap(i: i32, n: i32, mode: u32) -> i32 {
    if (mode == 2u) { return clamp(i, 0, n - 1); }
    if (mode == 1u) {
        let m = modulo(i, 2 * n);
        return select(m, 2 * n - 1 - m, m >= n);
    }
    return modulo(i, n);
}

// The four texel offsets (row-major, times channels) and the fractions.
struct Taps { t00: u32, t10: u32, t01: u32, t11: u32, f: vec2<f32>, ok: bool }

fn taps(p: vec2<f32>) -> Taps {
    var t: Taps;
    let size = vec2<f32>(f32(params.width), f32(params.height));
    let x = p * size - 0.5;
    t.ok = all(abs(x) < vec2<f32>(1.0e7));   // NaN and huge UVs sample nothing
    if (!t.ok) { return t; }
    let x0 = floor(x);
    t.f = x - x0;
    let w = i32(params.width);
    let h = i32(params.height);
    let i0 = wrap(i32(x0.x), w, params.wrap_s);
    let i1 = wrap(i32(x0.x) + 1, w, params.wrap_s);
    let j0 = wrap(i32(x0.y), h, params.wrap_t);
    let j1 = wrap(i32(x0.y) + 1, h, params.wrap_t);
    let c = params.channels;
    t.t00 = (u32(j0) * params.width + u32(i0)) * c;
    t.t10 = (u32(j0) * params.width + u32(i1)) * c;
    t.t01 = (u32(j1) * params.width + u32(i0)) * c;
    t.t11 = (u32(j1) * params.width + u32(i1)) * c;
    return t;
}

@compute @workgroup_size(64)
fn texture_forward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = gid.x + gid.y * nwg.x * WG;
    if (p >= params.pixels) { return; }
    let t = taps(uv[p]);
    let c = params.channels;
    for (var k = 0u; k < c; k++) {
        var value = 0.0;
        if (t.ok) {
            let top = mix(tex[t.t00 + k], tex[t.t10 + k], t.f.x);
            let bottom = mix(tex[t.t01 + k], tex[t.t11 + k], t.f.x);
            value = mix(top, bottom, t.f.y);
        }
        out[p * c + k] = value;
    }
}

@compute @workgroup_size(64)
fn texture_forward_rgba(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = gid.x + gid.y * nwg.x * WG;
    if (p >= params.pixels) { return; }
    let t = taps(uv[p]);
    if (!t.ok) {
        out4[p] = vec4<f32>(0.0);
        return;
    }
    // Offsets from taps() count scalars; C = 4 makes them multiples of 4.
    let top = mix(tex4[t.t00 / 4u], tex4[t.t10 / 4u], t.f.x);
    let bottom = mix(tex4[t.t01 / 4u], tex4[t.t11 / 4u], t.f.x);
    out4[p] = mix(top, bottom, t.f.y);
}

fn add_fixed(slot: u32, g: f32) {
    // Clamped so one pixel cannot wrap the accumulator; NaN becomes 0.
    let q = clamp(round(g * params.grad_scale), -1.0e9, 1.0e9);
    atomicAdd(&dtex[slot], select(0, i32(q), q == q));
}

// One invocation per pixel: scatter to the four texels (exact fixed-point sums, independent of
// the order pixels run in) and d uv through the bilinear weights.
@compute @workgroup_size(64)
fn texture_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = gid.x + gid.y * nwg.x * WG;
    if (p >= params.pixels) { return; }
    let t = taps(uv[p]);
    if (!t.ok) {
        duv[p] = vec2<f32>(0.0);
        return;
    }
    let c = params.channels;
    let fx = t.f.x;
    let fy = t.f.y;
    var d = vec2<f32>(0.0);
    for (var k = 0u; k < c; k++) {
        let g = dout[p * c + k];
        let a = tex[t.t00 + k];
        let b = tex[t.t10 + k];
        let e = tex[t.t01 + k];
        let h = tex[t.t11 + k];
        d.x += g * ((1.0 - fy) * (b - a) + fy * (h - e));
        d.y += g * (mix(e, h, fx) - mix(a, b, fx));
        // Masked losses leave most pixels (the background, all at one uv) with zero gradient:
        // skipping them keeps every such pixel from contending for the same four texels.
        if (g != 0.0) {
            add_fixed(t.t00 + k, g * (1.0 - fx) * (1.0 - fy));
            add_fixed(t.t10 + k, g * fx * (1.0 - fy));
            add_fixed(t.t01 + k, g * (1.0 - fx) * fy);
            add_fixed(t.t11 + k, g * fx * fy);
        }
    }
    duv[p] = d * vec2<f32>(f32(params.width), f32(params.height));
}
