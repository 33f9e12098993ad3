//! Antialias: analytic blending across silhouette edges, whose backward carries image
//! gradients to the vertex positions (coverage itself is piecewise constant, so without this
//! op geometry gets no gradient from images). Our formulation of the idea in Laine et al. 2020.
//!
//! Contract: for every pair of horizontally or vertically adjacent pixels covered by different
//! triangles (or one by none), the nearer triangle (smaller z/w, then smaller id) is the
//! occluder. Its edges that are silhouettes in this view are tested in order against the
//! segment joining the two pixel centres; the first crossing at t in (0, 1) (0 at the
//! occluder's centre) blends: if t > 1/2 the other pixel takes (t - 1/2) of the occluder's
//! colour, otherwise the occluder's pixel takes (1/2 - t) of the other's. Blends read the
//! input colours only, so the result does not depend on order. An edge is a silhouette when it
//! has no neighbour, or its neighbour is not drawn, or faces the other way (orientation from
//! the snapped corners, exact). Neighbours come from the welded vertex ids, so UV and normal
//! seams are not silhouettes; meshes must be consistently wound.
//!
//! Gradients: to the colours by the same blends (a gather, exact), and to the clip positions of
//! the crossing edge's two vertices through t (fixed-point `grad_scale` sums).

use std::collections::HashMap;

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::render::fixed_point;
use crate::render::rasterize::{check_scale, RasterShape, CLIP_GRAD_SCALE};

/// `neighbors[f][i]` when edge i of triangle f (corners i, i+1) has no single neighbour.
pub const NO_NEIGHBOR: u32 = u32::MAX;

pub const ANTIALIAS: Kernel = crate::kernel!("render/antialias", 64);

/// Default fixed-point scale of the position gradients (same range as rasterize's).
pub const ANTIALIAS_GRAD_SCALE: f32 = CLIP_GRAD_SCALE;

crate::gpu_struct! {
    /// Mirrors `struct AntialiasParams` in shaders/render/antialias.wgsl.
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct AntialiasParams {
        /// input: V
        pub views: u32,
        /// input: N
        pub vertices: u32,
        /// input: F
        pub triangles: u32,
        /// input: W
        pub width: u32,
        /// input: H
        pub height: u32,
        /// input: C, channels of the colour
        pub channels: u32,
        /// input: fixed-point scale of the position gradients
        pub grad_scale: f32,
        pub _pad: u32,
    }
}

/// Edge adjacency [F, 3] over welded vertex ids: for edge i (corners i and i + 1) of each
/// triangle, the one other triangle sharing it, or NO_NEIGHBOR at boundaries and at
/// non-manifold edges (three or more triangles), which are then always silhouettes.
/// Topology only: compute once per mesh.
pub fn antialias_neighbors(triangles: &[[u32; 3]], welded: &[u32]) -> Vec<[u32; 3]> {
    let id = |v: u32| welded.get(v as usize).copied().unwrap_or(u32::MAX - 1 - v);
    let mut edges: HashMap<(u32, u32), Vec<(u32, usize)>> = HashMap::new();
    for (f, t) in triangles.iter().enumerate() {
        for i in 0..3 {
            let (a, b) = (id(t[i]), id(t[(i + 1) % 3]));
            if a != b {
                edges.entry((a.min(b), a.max(b))).or_default().push((f as u32, i));
            }
        }
    }
    let mut out = vec![[NO_NEIGHBOR; 3]; triangles.len()];
    for sharing in edges.values() {
        if let [(f, i), (g, j)] = sharing[..] {
            out[f as usize][i] = g;
            out[g as usize][j] = f;
        }
    }
    out
}

fn params(shape: RasterShape, channels: u32, grad_scale: f32) -> Result<AntialiasParams, GpuError> {
    shape.validate()?;
    check_scale(grad_scale)?;
    if channels == 0 || shape.pixels() * channels as u64 > u32::MAX as u64 {
        return Err(GpuError::Limit(format!(
            "{channels} channels over {} pixels: need 1.. and 32-bit indexing",
            shape.pixels()
        )));
    }
    Ok(AntialiasParams {
        views: shape.views,
        vertices: shape.vertices,
        triangles: shape.triangles,
        width: shape.width,
        height: shape.height,
        channels,
        grad_scale,
        _pad: 0,
    })
}

/// The inputs both passes read.
pub struct AntialiasInputs<'a> {
    /// [V, H, W, C]
    pub color: &'a wgpu::Buffer,
    /// [V, H, W, 4] from rasterize_forward
    pub rast: &'a wgpu::Buffer,
    /// [V, N, 4]
    pub clip: &'a wgpu::Buffer,
    /// [F, 3] u32
    pub triangles: &'a wgpu::Buffer,
    /// [F, 3] u32 from `antialias_neighbors`
    pub neighbors: &'a wgpu::Buffer,
}

/// Records the antialiasing; returns the new [V, H, W, C] buffer.
pub fn antialias_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    inputs: &AntialiasInputs,
    shape: RasterShape,
    channels: u32,
) -> Result<wgpu::Buffer, GpuError> {
    let p = params(shape, channels, ANTIALIAS_GRAD_SCALE)?;
    let out = gpu.storage_zeroed("antialiased", shape.pixels() * channels as u64 * 4)?;
    let params = gpu.uniform("antialias params", &p);
    let i = inputs;
    let silhouettes = silhouettes(gpu, encoder, &params, inputs, shape)?;
    let bind = [&params, i.color, i.rast, i.clip, i.triangles, &silhouettes, &out];
    gpu.dispatch(
        encoder,
        &ANTIALIAS,
        "antialias_forward",
        &bind,
        shape.pixels() as u32,
    );
    Ok(out)
}

/// Records the per-(view, triangle) silhouette classification; returns [V, F] u32 bits.
fn silhouettes(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    params: &wgpu::Buffer,
    inputs: &AntialiasInputs,
    shape: RasterShape,
) -> Result<wgpu::Buffer, GpuError> {
    let work = shape.views as u64 * shape.triangles as u64;
    let out = gpu.storage_zeroed("silhouettes", work * 4)?; // [V, F] u32
    if work == 0 || shape.vertices == 0 {
        return Ok(out);
    }
    // Its bindings are not a prefix of the file's list (0, 3, 4, 9, 10), so bound by number.
    let entry = "antialias_silhouettes";
    let pipeline = gpu.pipeline(&ANTIALIAS, entry);
    let layout = pipeline.get_bind_group_layout(0);
    let bound: [(u32, &wgpu::Buffer); 5] = [
        (0, params),
        (3, inputs.clip),
        (4, inputs.triangles),
        (9, inputs.neighbors),
        (10, &out),
    ];
    let entries: Vec<wgpu::BindGroupEntry> = bound
        .iter()
        .map(|&(binding, buffer)| wgpu::BindGroupEntry {
            binding,
            resource: buffer.as_entire_binding(),
        })
        .collect();
    let bind_group = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some(entry),
        layout: &layout,
        entries: &entries,
    });
    let [x, y] = crate::gpu::grid_2d((work as u32).div_ceil(ANTIALIAS.workgroup_size));
    let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
        label: Some(entry),
        timestamp_writes: None,
    });
    pass.set_pipeline(&pipeline);
    pass.set_bind_group(0, &bind_group, &[]);
    pass.dispatch_workgroups(x, y, 1);
    Ok(out)
}

/// Gradients of `antialias_forward`.
pub struct AntialiasGradients {
    /// [V, H, W, C]
    pub dcolor: wgpu::Buffer,
    /// [V, N, 4]: add to the clip gradient from rasterize_backward
    pub dclip: wgpu::Buffer,
}

pub fn antialias_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    inputs: &AntialiasInputs,
    dout: &wgpu::Buffer, // [V, H, W, C]
    shape: RasterShape,
    channels: u32,
    grad_scale: f32,
) -> Result<AntialiasGradients, GpuError> {
    let p = params(shape, channels, grad_scale)?;
    let count = shape.views as u64 * shape.vertices as u64 * 4;
    let fixed = fixed_point::accumulator(gpu, "antialias dclip fixed", count)?; // [V, N, 4] i32
    let dcolor = gpu.storage_zeroed("dcolor", shape.pixels() * channels as u64 * 4)?;
    let params = gpu.uniform("antialias params", &p);
    let i = inputs;
    let silhouettes = silhouettes(gpu, encoder, &params, inputs, shape)?;
    let bind = [
        &params,
        i.color,
        i.rast,
        i.clip,
        i.triangles,
        &silhouettes,
        dout,
        &dcolor,
        &fixed,
    ];
    gpu.dispatch(
        encoder,
        &ANTIALIAS,
        "antialias_backward",
        &bind,
        shape.pixels() as u32,
    );
    let dclip =
        fixed_point::fixed_to_float(gpu, encoder, &fixed, count as u32, grad_scale, "antialias dclip")?;
    Ok(AntialiasGradients { dcolor, dclip })
}
