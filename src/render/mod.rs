//! Rendering: previews now; the differentiable rasterizer later.

pub mod camera;
