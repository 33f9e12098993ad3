//! CPU references of every GPU op, same names and argument order as the GPU versions.
pub mod antialias;
pub mod camera;
pub mod interpolate;
pub mod rasterize;
pub mod texture;
