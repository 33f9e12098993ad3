//! CPU references of `crate::geometry::voxel`'s GPU ops (same names and argument order; the
//! GPU's `Gpu`, encoder and buffers become slices). Gradients accumulate (`+=`) like the
//! kernels'; every row's sum is taken in entry order, as the kernel's.

use crate::geometry::voxel::{Csr, VoxelIndex};

/// y [A.rows, F] += A x.
fn gather(a: &Csr, x: &[f32], features: usize, y: &mut [f32]) {
    for r in 0..a.rows {
        for f in 0..features {
            let mut acc = 0.0f32;
            for e in a.offsets[r] as usize..a.offsets[r + 1] as usize {
                acc += a.weights[e] * x[a.cols[e] as usize * features + f];
            }
            y[r * features + f] += acc;
        }
    }
}

/// The voxel grid [C R^3, F]: each voxel the mean of its points' features `x` [C N, F].
pub fn voxelize_forward(x: &[f32], index: &VoxelIndex, features: usize) -> Vec<f32> {
    let mut y = vec![0.0; index.voxels() * features];
    gather(&index.voxelize, x, features, &mut y);
    y
}

/// dx [C N, F] += dy of the point's voxel / the voxel's point count.
pub fn voxelize_backward(dy: &[f32], index: &VoxelIndex, features: usize, dx: &mut [f32]) {
    gather(&index.voxelize_t, dy, features, dx);
}

/// Per-point features [C N, F]: trilinear interpolation of `grid` [C R^3, F].
pub fn devoxelize_forward(grid: &[f32], index: &VoxelIndex, features: usize) -> Vec<f32> {
    let mut y = vec![0.0; index.clouds * index.points * features];
    gather(&index.devoxelize, grid, features, &mut y);
    y
}

/// dgrid [C R^3, F] += per voxel, the sum over its touching points of weight x dy.
pub fn devoxelize_backward(dy: &[f32], index: &VoxelIndex, features: usize, dgrid: &mut [f32]) {
    gather(&index.devoxelize_t, dy, features, dgrid);
}
