// Interpolate: vertex attributes [N, A] to pixels [V, H, W, A] with the rasterizer's
// barycentrics (u, v weight corners 0 and 1; 1 - u - v corner 2), and the gradient back.
// Bindings, interpolate_forward:
//   0 params (uniform InterpolateParams), 1 attributes [N, A] f32 (read),
//   2 triangles [F, 3] u32 (read), 3 rast [V, H, W, 4] (read), 4 out [V, H, W, A] (write)
// Bindings, interpolate_backward (0-3 as above):
//   4 dout [V, H, W, A] (read), 5 dattributes [N, A] atomic i32 fixed point scaled by
//   params.grad_scale (accumulated), 6 drast [V, H, W, 4] (write: d u, d v, 0, 0)

struct InterpolateParams {
    views: u32,
    vertices: u32,
    triangles: u32,
    width: u32,
    height: u32,
    attributes: u32,
    grad_scale: f32,
    _pad0: u32,
}

const WG: u32 = 64u;

@group(0) @binding(0) var<uniform> params: InterpolateParams;
@group(0) @binding(1) var<storage, read> attr: array<f32>;                   // [N, A]
@group(0) @binding(2) var<storage, read> triangles: array<u32>;              // [F, 3]
@group(0) @binding(3) var<storage, read> rast: array<vec4<f32>>;             // [V, H, W, 4]
@group(0) @binding(4) var<storage, read_write> out: array<f32>;              // [V, H, W, A]

@group(0) @binding(4) var<storage, read> dout: array<f32>;                   // [V, H, W, A]
@group(0) @binding(5) var<storage, read_write> dattr: array<atomic<i32>>;    // [N, A]
@group(0) @binding(6) var<storage, read_write> drast: array<vec4<f32>>;      // [V, H, W, 4]

struct Corners { i0: u32, i1: u32, i2: u32, u: f32, v: f32, ok: bool }

fn corners(pixel: u32) -> Corners {
    var c: Corners;
    let r = rast[pixel];
    let id = u32(r.w);
    c.ok = id > 0u && id <= params.triangles;
    if (!c.ok) { return c; }
    let f = id - 1u;
    c.i0 = triangles[3u * f];
    c.i1 = triangles[3u * f + 1u];
    c.i2 = triangles[3u * f + 2u];
    c.ok = c.i0 < params.vertices && c.i1 < params.vertices && c.i2 < params.vertices;
    c.u = r.x;
    c.v = r.y;
    return c;
}

@compute @workgroup_size(64)
fn interpolate_forward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let pixel = gid.x + gid.y * nwg.x * WG;
    if (pixel >= params.views * params.width * params.height) { return; }
    let c = corners(pixel);
    let a = params.attributes;
    let w = 1.0 - c.u - c.v;
    for (var k = 0u; k < a; k++) {
        var value = 0.0;
        if (c.ok) {
            value = c.u * attr[c.i0 * a + k] + c.v * attr[c.i1 * a + k] + w * attr[c.i2 * a + k];
        }
        out[pixel * a + k] = value;
    }
}

fn add_fixed(slot: u32, g: f32) {
    // Clamped so one pixel cannot wrap the accumulator; NaN becomes 0.
    let q = clamp(round(g * params.grad_scale), -1.0e9, 1.0e9);
    atomicAdd(&dattr[slot], select(0, i32(q), q == q));
}

// One invocation per pixel: scatter to the three corners' attributes (exact fixed-point sums,
// so the result does not depend on the order pixels run in) and d(u, v) for rasterize_backward.
@compute @workgroup_size(64)
fn interpolate_backward(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let pixel = gid.x + gid.y * nwg.x * WG;
    if (pixel >= params.views * params.width * params.height) { return; }
    let c = corners(pixel);
    if (!c.ok) {
        drast[pixel] = vec4<f32>(0.0);
        return;
    }
    let a = params.attributes;
    let w = 1.0 - c.u - c.v;
    var du = 0.0;
    var dv = 0.0;
    for (var k = 0u; k < a; k++) {
        let g = dout[pixel * a + k];
        let a2 = attr[c.i2 * a + k];
        du += g * (attr[c.i0 * a + k] - a2);
        dv += g * (attr[c.i1 * a + k] - a2);
        add_fixed(c.i0 * a + k, c.u * g);
        add_fixed(c.i1 * a + k, c.v * g);
        add_fixed(c.i2 * a + k, w * g);
    }
    drast[pixel] = vec4<f32>(du, dv, 0.0, 0.0);
}
