// wgpu's own raster pipeline drawing the same visibility pass as render/rasterize, as a
// baseline for tests (coverage IoU) and benchmarks. One draw per view; the view index comes in
// as the instance index. Triangles are drawn de-indexed so vertex_index / 3 is the triangle id.
// Bindings: 0 params (uniform RasterPipelineParams), 1 clip [V, N, 4] (read), 2 triangles [F, 3]

struct RasterPipelineParams {
    views: u32,
    vertices: u32,
    triangles: u32,
    _pad0: u32,
}

@group(0) @binding(0) var<uniform> params: RasterPipelineParams;
@group(0) @binding(1) var<storage, read> clip: array<vec4<f32>>;   // [V, N, 4]
@group(0) @binding(2) var<storage, read> triangles: array<u32>;    // [F, 3]

struct VertexOut {
    @builtin(position) position: vec4<f32>,
    @location(0) @interpolate(flat) id: u32,
}

@vertex
fn raster_vertex(@builtin(vertex_index) corner: u32, @builtin(instance_index) view: u32) -> VertexOut {
    let index = min(triangles[corner], params.vertices - 1u);
    return VertexOut(clip[view * params.vertices + index], corner / 3u + 1u);
}

@fragment
fn raster_fragment(input: VertexOut) -> @location(0) u32 {
    return input.id;
}
