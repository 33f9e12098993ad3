//! Rendering: previews now; the differentiable rasterizer later.
