//! Texture: bilinear sampling of a texture [Ht, Wt, C] at per-pixel UVs [P, 2], with glTF's
//! conventions (uv (0, 0) = top-left corner of the image, texel centres at (i + 1/2) / Wt) and
//! sampler wrap modes, and the gradient back to the texels and to the UVs.
//!
//! Contract: `out[p] = bilinear(texture, uv[p])` for every pixel p (mask background pixels in
//! the loss; UVs that are NaN or beyond 10^7 texels sample zeros). Texel gradients are summed
//! in fixed point (`grad_scale`, default TEXTURE_GRAD_SCALE): exact and independent of
//! scheduling, so two runs give identical bits. No mipmaps yet.

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::mesh::Wrap;
use crate::render::fixed_point;

/// Default fixed-point scale of texel gradients: resolution 2^-16, range +-2^15 per texel,
/// right for per-pixel gradients of order 1 (sum-reduced losses).
pub const TEXTURE_GRAD_SCALE: f32 = 65536.0;

pub const TEXTURE: Kernel = crate::kernel!("render/texture", 64);

crate::gpu_struct! {
    /// Mirrors `struct TextureParams` in shaders/render/texture.wgsl.
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct TextureParams {
        /// input: P, pixels sampled
        pub pixels: u32,
        /// input: Wt
        pub width: u32,
        /// input: Ht
        pub height: u32,
        /// input: C
        pub channels: u32,
        /// input: wrap along u (0 repeat, 1 mirrored repeat, 2 clamp to edge)
        pub wrap_s: u32,
        /// input: wrap along v
        pub wrap_t: u32,
        /// input: fixed-point scale of the texel gradient accumulators
        pub grad_scale: f32,
        pub _pad: u32,
    }
}

/// The sizes and sampler of one texture op.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TextureShape {
    pub pixels: u32,
    pub width: u32,
    pub height: u32,
    pub channels: u32,
    pub wrap_s: Wrap,
    pub wrap_t: Wrap,
}

pub fn wrap_code(w: Wrap) -> u32 {
    match w {
        Wrap::Repeat => 0,
        Wrap::MirroredRepeat => 1,
        Wrap::ClampToEdge => 2,
    }
}

impl TextureShape {
    pub fn validate(&self) -> Result<(), GpuError> {
        let texels = self.width as u64 * self.height as u64 * self.channels as u64;
        if self.width == 0 || self.height == 0 || self.channels == 0 || texels > u32::MAX as u64 {
            return Err(GpuError::Limit(format!(
                "texture {}x{}x{}: every side must be 1.. and the texel count fit 32 bits",
                self.width, self.height, self.channels
            )));
        }
        if self.pixels as u64 * self.channels as u64 > u32::MAX as u64 {
            return Err(GpuError::Limit(format!(
                "{} pixels x {} channels overflows 32-bit indexing",
                self.pixels, self.channels
            )));
        }
        Ok(())
    }

    fn params(&self, grad_scale: f32) -> TextureParams {
        TextureParams {
            pixels: self.pixels,
            width: self.width,
            height: self.height,
            channels: self.channels,
            wrap_s: wrap_code(self.wrap_s),
            wrap_t: wrap_code(self.wrap_t),
            grad_scale,
            _pad: 0,
        }
    }
}

/// Kernel variants of `texture_forward`, all tested against the same reference.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TextureVariant {
    /// Any channel count, one scalar load per channel and tap.
    Scalar,
    /// C = 4 only: one vec4 load per tap (measurably faster on lavapipe, where loads dominate).
    Rgba,
}

/// Records the sampling; returns the new [P, C] buffer. Picks the RGBA variant for C = 4.
pub fn texture_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    texture: &wgpu::Buffer, // [Ht, Wt, C]
    uv: &wgpu::Buffer,      // [P, 2]
    shape: TextureShape,
) -> Result<wgpu::Buffer, GpuError> {
    let variant = if shape.channels == 4 {
        TextureVariant::Rgba
    } else {
        TextureVariant::Scalar
    };
    texture_forward_variant(gpu, encoder, texture, uv, shape, variant)
}

/// `texture_forward` with the kernel variant chosen by the caller (tests force each one).
pub fn texture_forward_variant(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    texture: &wgpu::Buffer, // [Ht, Wt, C]
    uv: &wgpu::Buffer,      // [P, 2]
    shape: TextureShape,
    variant: TextureVariant,
) -> Result<wgpu::Buffer, GpuError> {
    shape.validate()?;
    if variant == TextureVariant::Rgba && shape.channels != 4 {
        return Err(GpuError::Limit(format!(
            "the RGBA texture kernel needs 4 channels, not {}",
            shape.channels
        )));
    }
    let entry = match variant {
        TextureVariant::Scalar => "texture_forward",
        TextureVariant::Rgba => "texture_forward_rgba",
    };
    let out = gpu.storage_zeroed("textured", shape.pixels as u64 * shape.channels as u64 * 4)?;
    let params = gpu.uniform("texture params", &shape.params(TEXTURE_GRAD_SCALE));
    gpu.dispatch(
        encoder,
        &TEXTURE,
        entry,
        &[&params, texture, uv, &out],
        shape.pixels,
    );
    Ok(out)
}

/// Gradients of `texture_forward`.
pub struct TextureGradients {
    /// [Ht, Wt, C]
    pub dtexture: wgpu::Buffer,
    /// [P, 2]
    pub duv: wgpu::Buffer,
}

pub fn texture_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    texture: &wgpu::Buffer, // [Ht, Wt, C]
    uv: &wgpu::Buffer,      // [P, 2]
    dout: &wgpu::Buffer,    // [P, C]
    shape: TextureShape,
    grad_scale: f32,
) -> Result<TextureGradients, GpuError> {
    shape.validate()?;
    crate::render::rasterize::check_scale(grad_scale)?;
    let texels = shape.width * shape.height * shape.channels;
    let fixed = fixed_point::accumulator(gpu, "dtexture fixed", texels as u64)?; // [Ht, Wt, C] i32
    let duv = gpu.storage_zeroed("duv", shape.pixels as u64 * 8)?;
    let params = gpu.uniform("texture params", &shape.params(grad_scale));
    gpu.dispatch(
        encoder,
        &TEXTURE,
        "texture_backward",
        &[&params, texture, uv, dout, &fixed, &duv],
        shape.pixels,
    );
    let dtexture = fixed_point::fixed_to_float(gpu, encoder, &fixed, texels, grad_scale, "dtexture")?;
    Ok(TextureGradients { dtexture, duv })
}
