//! Rendering: the textured preview (raster pipeline) and the differentiable compute
//! rasterizer in nvdiffrast's modular split (rasterize, interpolate, texture, antialias).

pub mod albedo;
pub mod antialias;
pub mod bench;
pub mod camera;
pub mod differentiable;
pub mod fixed_point;
pub mod interpolate;
pub mod preview;
pub mod rasterize;
pub mod texture;

/// Every compute kernel the differentiable renderer dispatches (the preview's raster pipeline
/// is not a compute kernel and is checked by its own test).
pub fn kernels() -> [&'static crate::gpu::Kernel; 7] {
    [
        &rasterize::RASTERIZE,
        &rasterize::RASTERIZE_BINNED,
        &interpolate::INTERPOLATE,
        &texture::TEXTURE,
        &antialias::ANTIALIAS,
        &camera::CAMERA,
        &fixed_point::FIXED_POINT,
    ]
}
