//! Geometry stage: surface sampling, ellipsoids, skinning, warp, Chamfer.
pub mod sample;
