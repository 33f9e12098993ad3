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
