//! Rasterize: the visibility op of the differentiable renderer (Laine et al. 2020's split:
//! rasterize, interpolate, texture, antialias), as compute shaders with 32-bit atomics only.
//!
//! # Output contract
//!
//! `rasterize_forward` takes clip positions [V, N, 4] (one set per view) and triangles [F, 3]
//! and returns [V, H, W, 4] f32, row 0 at the top of the image, per pixel:
//! `(u, v, z/w, triangle_id + 1)`, or all zeros where no triangle covers the pixel centre.
//! (u, v) are perspective-correct barycentrics: an attribute interpolates as
//! `u * a0 + v * a1 + (1 - u - v) * a2` for the triangle's corners 0, 1, 2. z/w is the NDC depth
//! in [0, 1]. Triangle ids below 2^24 are exact in the f32 channel.
//!
//! - Coverage: vertices are snapped to a grid of 1/2^SUBPIXEL_BITS pixel; a pixel centre is
//!   inside when the three integer edge functions are positive, or zero on a top or left edge
//!   (top-left rule), so a mesh without gaps covers each pixel once. Both windings are drawn.
//! - Depth: nearest z/w (evaluated from the snapped positions) wins; at equal depth (equal f32
//!   bits) the smaller triangle id wins.
//! - Culling, not clipping: a triangle is not drawn when any corner has w <= 0, z outside
//!   [0, w] (in front of the near plane or beyond the far plane), or x or y outside the guard
//!   band [-2w, 2w]. `CameraRig` framing keeps normalized objects far inside it.
//! - Triangles with an index >= N and degenerate (zero snapped area) triangles are skipped.
//! - Images are at most MAX_SIDE pixels a side: with the guard band this bounds every
//!   edge-function operand by 2^19, which is what keeps the exact arithmetic within i32.
//!
//! The CPU reference (`reference::rasterize`) repeats the integer arithmetic exactly and the
//! depth arithmetic as the same unfused f32 operations in the same order, so ids match
//! exactly on backends that do not contract a * b + c into a fused multiply-add (lavapipe
//! does not; where one does, ties within one ulp of depth may resolve differently).
//!
//! `rasterize_backward` maps d(loss)/d(u, v, z/w) per pixel to d(loss)/d(clip) [V, N, 4]
//! through the winners' barycentrics (coverage is piecewise constant; its gradient belongs to
//! antialias). Sums are fixed point (`grad_scale`, default CLIP_GRAD_SCALE), exact and
//! order-independent.

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::render::fixed_point;

/// Subpixel precision of the snapped vertex positions, as in D3D-class hardware.
pub const SUBPIXEL_BITS: i32 = 8;
/// Largest image side: 2 x 1024 x 2^8 = 2^19, the operand bound of the exact edge functions.
pub const MAX_SIDE: u32 = 1024;
/// Default fixed-point scale of clip-position gradients: resolution 2^-12, range +-2^19 per
/// element, right for per-pixel gradients of order 1 (sum-reduced losses). With mean-reduced
/// losses raise it (or scale the loss), or small gradients round to zero.
pub const CLIP_GRAD_SCALE: f32 = 4096.0;

pub const RASTERIZE: Kernel = crate::kernel!("render/rasterize", 64);

/// Mirrors `struct RasterParams` in shaders/render/rasterize.wgsl; shared by every entry.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RasterParams {
    /// input: V
    pub views: u32,
    /// input: N (vertices per view)
    pub vertices: u32,
    /// input: F
    pub triangles: u32,
    /// input: W
    pub width: u32,
    /// input: H
    pub height: u32,
    /// input: fixed-point scale of the backward accumulators
    pub grad_scale: f32,
    pub _pad: [u32; 2],
}

/// The sizes one rasterization works with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RasterShape {
    pub views: u32,
    pub vertices: u32,
    pub triangles: u32,
    pub width: u32,
    pub height: u32,
}

impl RasterShape {
    pub fn pixels(&self) -> u64 {
        self.views as u64 * self.width as u64 * self.height as u64
    }

    pub fn validate(&self) -> Result<(), GpuError> {
        if self.width == 0 || self.height == 0 || self.width > MAX_SIDE || self.height > MAX_SIDE {
            return Err(GpuError::Limit(format!(
                "image {}x{}: sides must be 1..={MAX_SIDE} pixels (exact edge functions in i32)",
                self.width, self.height
            )));
        }
        if self.pixels() * 16 > u32::MAX as u64 || self.views as u64 * self.triangles as u64 > u32::MAX as u64
        {
            return Err(GpuError::Limit(format!(
                "{} views x {}x{} pixels x {} triangles overflows 32-bit indexing",
                self.views, self.width, self.height, self.triangles
            )));
        }
        if self.triangles >= 1 << 24 {
            return Err(GpuError::Limit(format!(
                "{} triangles: ids are stored in an f32 channel, exact below 2^24",
                self.triangles
            )));
        }
        Ok(())
    }

    fn params(&self, grad_scale: f32) -> RasterParams {
        RasterParams {
            views: self.views,
            vertices: self.vertices,
            triangles: self.triangles,
            width: self.width,
            height: self.height,
            grad_scale,
            _pad: [0; 2],
        }
    }
}

/// What the forward keeps: the output and the two atomic planes (reused by later calls of the
/// same shape through `rasterize_forward_into`).
pub struct Raster {
    /// [V, H, W, 4] (u, v, z/w, tri+1)
    pub rast: wgpu::Buffer,
    /// [V, H, W] u32 scratch: ~bits(z/w) of the nearest cover
    pub depth: wgpu::Buffer,
    /// [V, H, W] u32 scratch: ~triangle id of the nearest cover
    pub ids: wgpu::Buffer,
    pub shape: RasterShape,
}

impl Raster {
    pub fn new(gpu: &Gpu, shape: RasterShape) -> Result<Raster, GpuError> {
        shape.validate()?;
        Ok(Raster {
            rast: gpu.storage_zeroed("rast", shape.pixels() * 16)?,
            depth: gpu.storage_zeroed("raster depth", shape.pixels() * 4)?,
            ids: gpu.storage_zeroed("raster ids", shape.pixels() * 4)?,
            shape,
        })
    }
}

/// Records the rasterization of `triangles` seen through `clip`; see the module contract.
pub fn rasterize_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    clip: &wgpu::Buffer,      // [V, N, 4]
    triangles: &wgpu::Buffer, // [F, 3] u32
    shape: RasterShape,
) -> Result<Raster, GpuError> {
    let raster = Raster::new(gpu, shape)?;
    rasterize_forward_into(gpu, encoder, clip, triangles, &raster)?;
    Ok(raster)
}

/// As `rasterize_forward`, writing into buffers allocated before (for loops of the same shape).
pub fn rasterize_forward_into(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    clip: &wgpu::Buffer,      // [V, N, 4]
    triangles: &wgpu::Buffer, // [F, 3] u32
    raster: &Raster,
) -> Result<(), GpuError> {
    let shape = raster.shape;
    shape.validate()?;
    encoder.clear_buffer(&raster.depth, 0, None);
    encoder.clear_buffer(&raster.ids, 0, None);
    let params = gpu.uniform("raster params", &shape.params(CLIP_GRAD_SCALE));
    if shape.vertices > 0 && shape.triangles > 0 {
        let work = shape.views * shape.triangles;
        let bind = [&params, clip, triangles, &raster.depth, &raster.ids];
        gpu.dispatch(encoder, &RASTERIZE, "rasterize_forward_depth", &bind[..4], work);
        gpu.dispatch(encoder, &RASTERIZE, "rasterize_forward_id", &bind, work);
    }
    let bind = [&params, clip, triangles, &raster.depth, &raster.ids, &raster.rast];
    gpu.dispatch(
        encoder,
        &RASTERIZE,
        "rasterize_forward_resolve",
        &bind,
        shape.pixels() as u32,
    );
    Ok(())
}

/// Records d(loss)/d(u, v, z/w) [V, H, W, 4] -> d(loss)/d(clip) [V, N, 4] (new f32 buffer).
#[allow(clippy::too_many_arguments)]
pub fn rasterize_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    clip: &wgpu::Buffer,      // [V, N, 4]
    triangles: &wgpu::Buffer, // [F, 3] u32
    rast: &wgpu::Buffer,      // [V, H, W, 4] from rasterize_forward
    drast: &wgpu::Buffer,     // [V, H, W, 4] (d u, d v, d z/w, ignored)
    shape: RasterShape,
    grad_scale: f32,
) -> Result<wgpu::Buffer, GpuError> {
    shape.validate()?;
    check_scale(grad_scale)?;
    let count = shape.views as u64 * shape.vertices as u64 * 4;
    let fixed = fixed_point::accumulator(gpu, "dclip fixed", count)?; // [V, N, 4] i32
    if shape.vertices > 0 && shape.triangles > 0 {
        let params = gpu.uniform("raster params", &shape.params(grad_scale));
        gpu.dispatch(
            encoder,
            &RASTERIZE,
            "rasterize_backward",
            &[&params, clip, triangles, rast, drast, &fixed],
            shape.pixels() as u32,
        );
    }
    fixed_point::fixed_to_float(gpu, encoder, &fixed, count as u32, grad_scale, "dclip")
}

/// A fixed-point scale must be a positive finite number.
pub fn check_scale(grad_scale: f32) -> Result<(), GpuError> {
    if grad_scale.is_finite() && grad_scale > 0.0 {
        Ok(())
    } else {
        Err(GpuError::Limit(format!(
            "gradient scale {grad_scale} must be positive and finite"
        )))
    }
}
