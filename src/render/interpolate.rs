//! Interpolate: per-vertex attributes [N, A] (UVs, normals, positions, ...) to pixels
//! [V, H, W, A] through the rasterizer's output, and the gradient back to the attributes and to
//! the barycentrics (which `rasterize_backward` carries on to the clip positions).
//!
//! Contract: `out[v, y, x] = u * a[i0] + v * a[i1] + (1 - u - v) * a[i2]` for the triangle
//! (i0, i1, i2) covering the pixel, zeros where none does. The attributes are shared by all
//! views. Attribute gradients are summed in fixed point (`grad_scale`, default ATTR_GRAD_SCALE): exact and
//! independent of scheduling, so two runs give identical bits.

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::render::fixed_point;
use crate::render::rasterize::RasterShape;

/// Default fixed-point scale of attribute gradients: resolution 2^-16, range +-2^15 per
/// element, right for per-pixel gradients of order 1 (sum-reduced losses).
pub const ATTR_GRAD_SCALE: f32 = 65536.0;

pub const INTERPOLATE: Kernel = crate::kernel!("render/interpolate", 64);

crate::gpu_struct! {
    /// Mirrors `struct InterpolateParams` in shaders/render/interpolate.wgsl.
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct InterpolateParams {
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
        /// input: A, attributes per vertex
        pub attributes: u32,
        /// input: fixed-point scale of the attribute gradient accumulators
        pub grad_scale: f32,
        pub _pad: u32,
    }
}

fn params(shape: RasterShape, attributes: u32, grad_scale: f32) -> Result<InterpolateParams, GpuError> {
    shape.validate()?;
    crate::render::rasterize::check_scale(grad_scale)?;
    if attributes == 0 || shape.pixels() * attributes as u64 > u32::MAX as u64 {
        return Err(GpuError::Limit(format!(
            "{attributes} attributes per pixel over {} pixels: need 1.. and 32-bit indexing",
            shape.pixels()
        )));
    }
    Ok(InterpolateParams {
        views: shape.views,
        vertices: shape.vertices,
        triangles: shape.triangles,
        width: shape.width,
        height: shape.height,
        attributes,
        grad_scale,
        _pad: 0,
    })
}

/// Records the interpolation; returns the new [V, H, W, A] buffer.
pub fn interpolate_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    attributes: &wgpu::Buffer, // [N, A]
    triangles: &wgpu::Buffer,  // [F, 3] u32
    rast: &wgpu::Buffer,       // [V, H, W, 4] (u, v, z/w, tri+1)
    shape: RasterShape,
    attribute_count: u32,
) -> Result<wgpu::Buffer, GpuError> {
    let p = params(shape, attribute_count, ATTR_GRAD_SCALE)?;
    let out = gpu.storage_zeroed("interpolated", shape.pixels() * attribute_count as u64 * 4)?;
    let params = gpu.uniform("interpolate params", &p);
    gpu.dispatch(
        encoder,
        &INTERPOLATE,
        "interpolate_forward",
        &[&params, attributes, triangles, rast, &out],
        shape.pixels() as u32,
    );
    Ok(out)
}

/// Gradients of `interpolate_forward`.
pub struct InterpolateGradients {
    /// [N, A] d(loss)/d(attributes)
    pub dattributes: wgpu::Buffer,
    /// [V, H, W, 4] (d u, d v, 0, 0): feed to `rasterize_backward`, summed with any other
    /// gradient of the rasterizer output.
    pub drast: wgpu::Buffer,
}

#[allow(clippy::too_many_arguments)]
pub fn interpolate_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    attributes: &wgpu::Buffer, // [N, A]
    triangles: &wgpu::Buffer,  // [F, 3] u32
    rast: &wgpu::Buffer,       // [V, H, W, 4]
    dout: &wgpu::Buffer,       // [V, H, W, A]
    shape: RasterShape,
    attribute_count: u32,
    grad_scale: f32,
) -> Result<InterpolateGradients, GpuError> {
    let p = params(shape, attribute_count, grad_scale)?;
    let count = shape.vertices as u64 * attribute_count as u64;
    let fixed = fixed_point::accumulator(gpu, "dattributes fixed", count)?; // [N, A] i32
    let drast = gpu.storage_zeroed("drast", shape.pixels() * 16)?;
    let params = gpu.uniform("interpolate params", &p);
    gpu.dispatch(
        encoder,
        &INTERPOLATE,
        "interpolate_backward",
        &[&params, attributes, triangles, rast, dout, &fixed, &drast],
        shape.pixels() as u32,
    );
    let dattributes =
        fixed_point::fixed_to_float(gpu, encoder, &fixed, count as u32, grad_scale, "dattributes")?;
    Ok(InterpolateGradients { dattributes, drast })
}
