//! CPU references of every GPU op, same names and argument order as the GPU versions.
pub mod antialias;
pub mod camera;
pub mod chamfer;
pub mod conv3d;
pub mod ellipsoid_surface;
pub mod interpolate;
pub mod loss;
pub mod network;
pub mod rasterize;
pub mod sample;
pub mod skinning;
pub mod style;
pub mod style_backward;
pub mod texture;
pub mod voxel;
pub mod warp;
