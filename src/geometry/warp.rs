//! The affine-field warp (linear blend skinning) on the GPU (`shaders/geometry/warp.wgsl`):
//! phi(p) = sum_k w_k(p) A_k [p; 1] with normals by the blended linear part's inverse
//! transpose; backward d_warped -> d_affines and d_weights (which `skinning_backward` then
//! takes to the ellipsoids). The CPU reference is `crate::reference::warp`.
//!
//! Affines are [K, 12] f32, each 3x4 row-major [L | t]; `identity_affines` is the start.

use crate::geometry::fixed_point::{check_binding, max_contribution};
use crate::gpu::{Gpu, GpuError, Kernel};

pub static WARP_KERNEL: Kernel = crate::prefixed_kernel!("geometry/warp", 64, ["geometry/fixed_point"]);

/// Every kernel this module dispatches (a test checks them against their WGSL).
pub fn kernels() -> [&'static Kernel; 1] {
    [&WARP_KERNEL]
}

/// Floats per affine: 3x4 row-major.
pub const AFFINE_STRIDE: usize = 12;

/// K identity affines, [K, 12].
pub fn identity_affines(part_count: usize) -> Vec<f32> {
    let one = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    (0..part_count).flat_map(|_| one).collect()
}

crate::gpu_struct! {
    /// Mirrors `WarpParams` in the WGSL (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct WarpParams {
        /// input: P
        pub point_count: u32,
        /// input: K
        pub part_count: u32,
        /// input: bits of the f32 2^23 / P (each affine entry gets at most P contributions)
        pub max_contribution_bits: u32,
        pub _pad0: u32,
    }
}

impl WarpParams {
    pub fn new(point_count: u32, part_count: u32) -> Self {
        WarpParams {
            point_count,
            part_count,
            max_contribution_bits: max_contribution(point_count).to_bits(),
            _pad0: 0,
        }
    }
}

/// The forward's outputs on the GPU.
pub struct Warped {
    pub point_count: u32,
    /// [P, 3] f32
    pub points: wgpu::Buffer,
    /// [P, 3] f32, unit (zero where the blended linear part maps the normal to zero)
    pub normals: wgpu::Buffer,
}

#[allow(clippy::too_many_arguments)]
fn check_shapes(
    points: &wgpu::Buffer,
    weights: &wgpu::Buffer,
    affines: &wgpu::Buffer,
    point_count: u32,
    part_count: u32,
) -> Result<(), GpuError> {
    if part_count == 0 {
        return Err(GpuError::Limit("the warp needs at least one part".into()));
    }
    let p = point_count as u64;
    let k = part_count as u64;
    check_binding("points [P, 3] f32", points, p * 12)?;
    check_binding("weights [P, K] f32", weights, p * k * 4)?;
    check_binding("affines [K, 12] f32", affines, k * 48)
}

/// Records the forward: warps `points` and `normals` ([P, 3] f32 each) by `affines`
/// ([K, 12] f32) blended with `weights` ([P, K] f32).
#[allow(clippy::too_many_arguments)]
pub fn warp_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    points: &wgpu::Buffer,
    normals: &wgpu::Buffer,
    weights: &wgpu::Buffer,
    affines: &wgpu::Buffer,
    point_count: u32,
    part_count: u32,
) -> Result<Warped, GpuError> {
    check_shapes(points, weights, affines, point_count, part_count)?;
    let p = point_count as u64;
    check_binding("normals [P, 3] f32", normals, p * 12)?;
    let out = Warped {
        point_count,
        points: gpu.storage_zeroed("warped points", p * 12)?,
        normals: gpu.storage_zeroed("warped normals", p * 12)?,
    };
    let params = gpu.uniform("warp params", &WarpParams::new(point_count, part_count));
    gpu.dispatch(
        encoder,
        &WARP_KERNEL,
        "warp_forward",
        &[
            &params,
            points,
            normals,
            weights,
            affines,
            &out.points,
            &out.normals,
        ],
        point_count,
    );
    Ok(out)
}

/// Records the backward: given `d_warped` ([P, 3] f32), adds to `d_weights` ([P, K] f32) and
/// `d_affines` ([K, 12] f32). The affine sums are exact and order-independent (64-bit fixed
/// point); a contribution of 2^23 / P or more, NaN or Inf makes every d_affines element NaN.
#[allow(clippy::too_many_arguments)]
pub fn warp_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    points: &wgpu::Buffer,
    weights: &wgpu::Buffer,
    affines: &wgpu::Buffer,
    d_warped: &wgpu::Buffer,
    point_count: u32,
    part_count: u32,
    d_weights: &wgpu::Buffer,
    d_affines: &wgpu::Buffer,
) -> Result<(), GpuError> {
    check_shapes(points, weights, affines, point_count, part_count)?;
    let p = point_count as u64;
    let k = part_count as u64;
    check_binding("d_warped [P, 3] f32", d_warped, p * 12)?;
    check_binding("d_weights [P, K] f32", d_weights, p * k * 4)?;
    check_binding("d_affines [K, 12] f32", d_affines, k * 48)?;
    let accumulator = gpu.storage_zeroed("warp accumulator [K, 12, 2] u32", k * 12 * 8 + 4)?;
    let params = gpu.uniform("warp params", &WarpParams::new(point_count, part_count));
    gpu.dispatch(
        encoder,
        &WARP_KERNEL,
        "warp_backward",
        &[
            &params,
            points,
            weights,
            affines,
            d_warped,
            &accumulator,
            d_weights,
        ],
        point_count,
    );
    gpu.dispatch(
        encoder,
        &WARP_KERNEL,
        "warp_backward_finalize",
        &[&params, &accumulator, d_affines],
        part_count * AFFINE_STRIDE as u32,
    );
    Ok(())
}
