//! Geometry stage: surface sampling, ellipsoids, skinning, warp, Chamfer.
pub mod align;
pub mod bench;
pub mod chamfer;
pub mod conv3d;
pub mod ellipsoid_surface;
pub mod eval;
pub mod fit;
pub mod fixed_point;
pub mod joint;
pub mod network;
pub mod network_init;
pub mod sample;
pub mod shapes;
pub mod skinning;
pub mod train;
pub mod voxel;
pub mod warp;
