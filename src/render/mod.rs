//! Rendering: previews now; the differentiable rasterizer later.

pub mod antialias;
pub mod bench;
pub mod camera;
pub mod fixed_point;
pub mod interpolate;
pub mod rasterize;
pub mod texture;
