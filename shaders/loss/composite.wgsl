// The extractor's input: the render times its coverage (over a black background, as the
// renderer's premultiplied output), and the backward to the render (exactly zero where the
// coverage is 0). One invocation per value. CPU reference: reference::loss::composite_*.
//
// Bind group layout (group 0, bound in order by Gpu::dispatch):
//   composite_forward   0 params, 1 image, 2 mask, 3 composite (out)
//   composite_backward  0 params, 1 d composite, 2 mask, 3 d image (out)

struct CompositeParams {
    pixels: u32,    // H * W
    channels: u32,  // C of the image
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<uniform> params: CompositeParams;
@group(0) @binding(1) var<storage, read> src: array<f32>;         // [H, W, C]
@group(0) @binding(2) var<storage, read> mask: array<f32>;        // [H, W] coverage in [0, 1]
@group(0) @binding(3) var<storage, read_write> dst: array<f32>;   // [H, W, C]

fn masked(gid: vec3<u32>, nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * 64u;
    if (i >= params.pixels * params.channels) {
        return;
    }
    dst[i] = src[i] * mask[i / params.channels];
}

@compute @workgroup_size(64)
fn composite_forward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    masked(gid, nwg);
}

// The composite is linear in the image with coefficient mask: the same product.
@compute @workgroup_size(64)
fn composite_backward(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    masked(gid, nwg);
}
