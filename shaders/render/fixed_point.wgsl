// Converts fixed-point gradient accumulators (exact, order-independent atomic<i32> sums) to f32.
// Bindings: 0 params (uniform FixedParams), 1 src [count] i32 (read), 2 dst [count] f32 (write)

struct FixedParams {
    count: u32,
    inv_scale: f32,
    _pad0: u32,
    _pad1: u32,
}

const WG: u32 = 64u;

@group(0) @binding(0) var<uniform> params: FixedParams;
@group(0) @binding(1) var<storage, read> src: array<i32>;         // [count]
@group(0) @binding(2) var<storage, read_write> dst: array<f32>;   // [count]

@compute @workgroup_size(64)
fn fixed_to_float(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= params.count) { return; }
    dst[i] = f32(src[i]) * params.inv_scale;
}
