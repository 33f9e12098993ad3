//! PVCNN's voxelization and trilinear devoxelization (the voxel branch of `network`'s PVConv
//! encoder), forward and backward on the GPU (`shaders/geometry/voxel.wgsl`); CPU references
//! in `crate::reference::voxel` (same names and argument order).
//!
//! Grid mapping. Clouds are normalized to a unit-diagonal box centred at 0, so every
//! coordinate lies in [-0.5, 0.5]. A resolution-R grid has its R voxel centres per axis on
//! that interval's lattice: the grid coordinate of x is u = clamp((x + 0.5) (R - 1), 0, R - 1)
//! (centre j at x = j / (R - 1) - 0.5; points outside the box clamp to the border voxels).
//! This is PVCNN's `clamp(norm * r, 0, r - 1)` with a fixed normalization instead of its
//! per-cloud one (our clouds are already normalized the same way at training and test time).
//!   voxelize:   each point belongs to the voxel of centre nearest to it, round(u) per axis;
//!               a voxel's feature is the mean of its points' (zero for an empty voxel).
//!   devoxelize: a point's feature is the trilinear interpolation of the grid at u (corner
//!               base min(floor(u), R - 2) per axis, so u = R - 1 weighs the last voxel by 1).
//! Voxel v = ((c R + z) R + y) R + x of cloud c, x from the first coordinate. Grids are
//! [C R^3, F] (channels last), per-point features [C N, F], clouds stacked.
//!
//! Both ops are linear in the features: Y = A X with A sparse (`Csr`), backward dX = A^T dY.
//! `VoxelIndex` holds A and A^T for both, built on the CPU from the coordinates (a counting
//! sort, entries of each row in increasing column order), so every GPU sum is a gather in a
//! fixed order: deterministic, no atomics, any subgroup size.

use crate::geometry::fixed_point::check_binding;
use crate::gpu::{Gpu, GpuError, Kernel};

pub static VOXEL_KERNEL: Kernel = crate::kernel!("geometry/voxel", 64);

/// Every kernel this module dispatches (a test checks them against their WGSL).
pub fn kernels() -> [&'static Kernel; 1] {
    [&VOXEL_KERNEL]
}

crate::gpu_struct! {
    /// Mirrors `GatherParams` in the WGSL (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct GatherParams {
        /// input: R
        pub rows: u32,
        /// input: F / 4
        pub features4: u32,
        pub _pad: [u32; 2],
    }
}

/// A sparse matrix in compressed rows: row r's entries are `offsets[r]..offsets[r + 1]`, each
/// a column and a weight, in increasing column order.
#[derive(Clone, Debug, PartialEq)]
pub struct Csr {
    pub rows: usize,
    pub cols_count: usize,
    pub offsets: Vec<u32>,
    pub cols: Vec<u32>,
    pub weights: Vec<f32>,
}

impl Csr {
    /// From per-row entry lists (each in increasing column order).
    fn from_rows(cols_count: usize, rows: Vec<Vec<(u32, f32)>>) -> Csr {
        let mut offsets = Vec::with_capacity(rows.len() + 1);
        let (mut cols, mut weights) = (Vec::new(), Vec::new());
        offsets.push(0);
        for row in &rows {
            for &(c, w) in row {
                cols.push(c);
                weights.push(w);
            }
            offsets.push(cols.len() as u32);
        }
        Csr {
            rows: rows.len(),
            cols_count,
            offsets,
            cols,
            weights,
        }
    }

    /// A^T, by a counting sort: each row of the transpose lists the original rows in
    /// increasing order.
    pub fn transpose(&self) -> Csr {
        let mut rows = vec![Vec::new(); self.cols_count];
        for r in 0..self.rows {
            for e in self.offsets[r] as usize..self.offsets[r + 1] as usize {
                rows[self.cols[e] as usize].push((r as u32, self.weights[e]));
            }
        }
        Csr::from_rows(self.rows, rows)
    }
}

/// The grid coordinate of `x` at resolution `r` (module doc).
pub fn grid_coordinate(x: f32, r: usize) -> f32 {
    ((x + 0.5) * (r - 1) as f32).clamp(0.0, (r - 1) as f32)
}

/// The voxelization and devoxelization matrices of `cloud_count` clouds of `points` points
/// ([C N, 3], stacked) at resolution R.
#[derive(Clone, Debug, PartialEq)]
pub struct VoxelIndex {
    pub clouds: usize,
    pub points: usize,
    pub resolution: usize,
    /// [C R^3 rows, C N cols]: voxel v averages its points (weight 1 / count)
    pub voxelize: Csr,
    /// its transpose [C N, C R^3]: one entry per point
    pub voxelize_t: Csr,
    /// [C N, C R^3]: the 8 trilinear corners of each point
    pub devoxelize: Csr,
    /// its transpose [C R^3, C N]
    pub devoxelize_t: Csr,
}

impl VoxelIndex {
    pub fn build(
        coords: &[[f32; 3]],
        cloud_count: usize,
        points: usize,
        resolution: usize,
    ) -> Result<VoxelIndex, GpuError> {
        let r = resolution;
        if !(2..=64).contains(&r) {
            return Err(GpuError::Limit(format!("voxel resolution {r} not in 2..=64")));
        }
        if coords.len() != cloud_count * points || points == 0 {
            return Err(GpuError::Limit(format!(
                "voxel index: {} points for {cloud_count} clouds of {points}",
                coords.len()
            )));
        }
        if coords.iter().flatten().any(|v| !v.is_finite()) {
            return Err(GpuError::Limit("voxel index: non-finite coordinate".into()));
        }
        let v = r * r * r;
        let voxel_of = |c: usize, [x, y, z]: [usize; 3]| (((c * r + z) * r + y) * r + x) as u32;
        let mut members: Vec<Vec<u32>> = vec![Vec::new(); cloud_count * v];
        let mut corners: Vec<Vec<(u32, f32)>> = Vec::with_capacity(coords.len());
        for (p, xyz) in coords.iter().enumerate() {
            let c = p / points;
            let u = xyz.map(|x| grid_coordinate(x, r));
            members[voxel_of(c, u.map(|a| a.round() as usize)) as usize].push(p as u32);
            let base = u.map(|a| (a.floor() as usize).min(r - 2));
            let f = [0, 1, 2].map(|a| u[a] - base[a] as f32);
            let mut row = Vec::with_capacity(8);
            for dz in 0..2 {
                for dy in 0..2 {
                    for dx in 0..2 {
                        let w = [dx, dy, dz]
                            .iter()
                            .zip(f)
                            .map(|(&d, fa)| if d == 1 { fa } else { 1.0 - fa })
                            .product::<f32>();
                        let corner = voxel_of(c, [base[0] + dx, base[1] + dy, base[2] + dz]);
                        row.push((corner, w));
                    }
                }
            }
            corners.push(row);
        }
        let rows = members
            .into_iter()
            .map(|m| {
                let w = 1.0 / m.len().max(1) as f32;
                m.into_iter().map(|p| (p, w)).collect()
            })
            .collect();
        let voxelize = Csr::from_rows(coords.len(), rows);
        let devoxelize = Csr::from_rows(cloud_count * v, corners);
        Ok(VoxelIndex {
            clouds: cloud_count,
            points,
            resolution: r,
            voxelize_t: voxelize.transpose(),
            devoxelize_t: devoxelize.transpose(),
            voxelize,
            devoxelize,
        })
    }
    /// C R^3
    pub fn voxels(&self) -> usize {
        self.clouds * self.resolution.pow(3)
    }
}

/// A `Csr` on the GPU.
pub struct GpuCsr {
    pub rows: usize,
    pub cols_count: usize,
    pub offsets: wgpu::Buffer,
    pub cols: wgpu::Buffer,
    pub weights: wgpu::Buffer,
}

impl GpuCsr {
    fn upload(gpu: &Gpu, m: &Csr) -> Result<GpuCsr, GpuError> {
        Ok(GpuCsr {
            rows: m.rows,
            cols_count: m.cols_count,
            offsets: gpu.storage("voxel csr offsets", &m.offsets)?,
            cols: gpu.storage("voxel csr cols", &m.cols)?,
            weights: gpu.storage("voxel csr weights", &m.weights)?,
        })
    }
}

/// A `VoxelIndex` on the GPU.
pub struct GpuVoxelIndex {
    pub clouds: usize,
    pub points: usize,
    pub resolution: usize,
    pub voxelize: GpuCsr,
    pub voxelize_t: GpuCsr,
    pub devoxelize: GpuCsr,
    pub devoxelize_t: GpuCsr,
}

impl GpuVoxelIndex {
    pub fn upload(gpu: &Gpu, index: &VoxelIndex) -> Result<GpuVoxelIndex, GpuError> {
        Ok(GpuVoxelIndex {
            clouds: index.clouds,
            points: index.points,
            resolution: index.resolution,
            voxelize: GpuCsr::upload(gpu, &index.voxelize)?,
            voxelize_t: GpuCsr::upload(gpu, &index.voxelize_t)?,
            devoxelize: GpuCsr::upload(gpu, &index.devoxelize)?,
            devoxelize_t: GpuCsr::upload(gpu, &index.devoxelize_t)?,
        })
    }
    /// C R^3
    pub fn voxels(&self) -> usize {
        self.clouds * self.resolution.pow(3)
    }
}

/// Records y [A.rows, F] += A x (x [A.cols, F]).
fn gather(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    a: &GpuCsr,
    x: &wgpu::Buffer,
    features: usize,
    y: &wgpu::Buffer,
) -> Result<(), GpuError> {
    if !features.is_multiple_of(4) || features == 0 {
        return Err(GpuError::Limit(format!(
            "voxel features {features}: need a positive multiple of 4"
        )));
    }
    check_binding("voxel gather x f32", x, (a.cols_count * features * 4) as u64)?;
    check_binding("voxel gather y f32", y, (a.rows * features * 4) as u64)?;
    let n = a.rows * features / 4;
    let params = gpu.uniform(
        "voxel gather params",
        &GatherParams {
            rows: u32::try_from(a.rows).map_err(|_| GpuError::Limit("voxel rows over 2^32".into()))?,
            features4: (features / 4) as u32,
            _pad: [0; 2],
        },
    );
    let n = u32::try_from(n).map_err(|_| GpuError::Limit("voxel gather over 2^32".into()))?;
    gpu.dispatch(
        encoder,
        &VOXEL_KERNEL,
        "voxel_gather",
        &[&params, &a.offsets, &a.cols, &a.weights, x, y],
        n,
    );
    Ok(())
}

/// Records the voxel grid [C R^3, F] of per-point features `x` [C N, F]: each voxel the mean
/// of its points' features (0 when empty). F a multiple of 4.
pub fn voxelize_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    x: &wgpu::Buffer,
    index: &GpuVoxelIndex,
    features: usize,
) -> Result<wgpu::Buffer, GpuError> {
    let y = gpu.storage_zeroed("voxelize y [C R^3, F]", (index.voxels() * features * 4) as u64)?;
    gather(gpu, encoder, &index.voxelize, x, features, &y)?;
    Ok(y)
}

/// Records dx [C N, F] += dy [C R^3, F] of the point's voxel / its point count (a gather per
/// point).
pub fn voxelize_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    dy: &wgpu::Buffer,
    index: &GpuVoxelIndex,
    features: usize,
    dx: &wgpu::Buffer,
) -> Result<(), GpuError> {
    gather(gpu, encoder, &index.voxelize_t, dy, features, dx)
}

/// Records per-point features [C N, F], the trilinear interpolation of `grid` [C R^3, F] at
/// each point.
pub fn devoxelize_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    grid: &wgpu::Buffer,
    index: &GpuVoxelIndex,
    features: usize,
) -> Result<wgpu::Buffer, GpuError> {
    let y = gpu.storage_zeroed(
        "devoxelize y [C N, F]",
        (index.clouds * index.points * features * 4) as u64,
    )?;
    gather(gpu, encoder, &index.devoxelize, grid, features, &y)?;
    Ok(y)
}

/// Records dgrid [C R^3, F] += for each voxel the sum over the points touching it of their
/// trilinear weight times dy [C N, F] (a gather per voxel over its point list).
pub fn devoxelize_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    dy: &wgpu::Buffer,
    index: &GpuVoxelIndex,
    features: usize,
    dgrid: &wgpu::Buffer,
) -> Result<(), GpuError> {
    gather(gpu, encoder, &index.devoxelize_t, dy, features, dgrid)
}
