//! Part ellipsoids and their Gaussian skinning weights on the GPU
//! (`shaders/geometry/skinning.wgsl`): forward [P points] x [K parts] -> weights [P, K] and
//! argmax labels [P]; backward d_weights -> d_ellipsoids. The CPU reference is
//! `crate::reference::skinning`.
//!
//! Ellipsoid parameters, [K, 10] f32 per part: centre T (3), rotation quaternion (w, x, y, z)
//! used normalized (4), log axis scales (3; scale = exp, so scales stay positive and the
//! log-volume is linear in them). w_i = N(p | T_i, lambda M_i M_i^T) / sum_j (same), M = R S.

use crate::geometry::fixed_point::{check_binding, max_contribution};
use crate::gpu::{Gpu, GpuError, Kernel};

pub static SKINNING_KERNEL: Kernel = crate::prefixed_kernel!(
    "geometry/skinning",
    64,
    ["geometry/fixed_point", "geometry/ellipsoid"]
);

/// Every kernel this module dispatches (a test checks them against their WGSL).
pub fn kernels() -> [&'static Kernel; 1] {
    [&SKINNING_KERNEL]
}

/// Floats per ellipsoid: centre (3), quaternion (4), log-scales (3).
pub const ELLIPSOID_STRIDE: usize = 10;
/// The kernels keep one logit per part in registers.
pub const MAX_PARTS: u32 = 16;
/// The paper's covariance scale: Sigma = lambda M M^T.
pub const LAMBDA: f32 = 4.0;

/// One ellipsoid's parameters in the [10] layout.
pub fn ellipsoid(centre: [f32; 3], quaternion: [f32; 4], log_scale: [f32; 3]) -> [f32; ELLIPSOID_STRIDE] {
    let mut e = [0.0; ELLIPSOID_STRIDE];
    e[0..3].copy_from_slice(&centre);
    e[3..7].copy_from_slice(&quaternion);
    e[7..10].copy_from_slice(&log_scale);
    e
}

crate::gpu_struct! {
    /// Mirrors `SkinningParams` in the WGSL (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct SkinningParams {
        /// input: P
        pub point_count: u32,
        /// input: K
        pub part_count: u32,
        /// input: covariance scale
        pub lambda: f32,
        /// input: bits of the f32 2^23 / P (each accumulator slot gets at most P contributions)
        pub max_contribution_bits: u32,
    }
}

impl SkinningParams {
    pub fn new(point_count: u32, part_count: u32, lambda: f32) -> Self {
        SkinningParams {
            point_count,
            part_count,
            lambda,
            max_contribution_bits: max_contribution(point_count).to_bits(),
        }
    }
}

/// Errors unless 1 <= K <= MAX_PARTS and lambda is positive and finite.
pub fn validate_parts(part_count: u32, lambda: f32) -> Result<(), GpuError> {
    if part_count == 0 || part_count > MAX_PARTS {
        return Err(GpuError::Limit(format!(
            "{part_count} parts: the skinning kernels take 1 to {MAX_PARTS}"
        )));
    }
    if !(lambda > 0.0 && lambda.is_finite()) {
        return Err(GpuError::Limit(format!(
            "covariance scale lambda = {lambda} must be positive"
        )));
    }
    Ok(())
}

/// The forward's outputs on the GPU.
pub struct SkinningWeights {
    pub point_count: u32,
    pub part_count: u32,
    pub lambda: f32,
    /// [P, K] f32, rows sum to 1
    pub weights: wgpu::Buffer,
    /// [P] u32, first part of largest weight
    pub labels: wgpu::Buffer,
}

/// Records the forward: weights of `points` ([P, 3] f32) to `ellipsoids` ([K, 10] f32).
pub fn skinning_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    points: &wgpu::Buffer,
    point_count: u32,
    ellipsoids: &wgpu::Buffer,
    part_count: u32,
    lambda: f32,
) -> Result<SkinningWeights, GpuError> {
    validate_parts(part_count, lambda)?;
    let p = point_count as u64;
    let k = part_count as u64;
    check_binding("points [P, 3] f32", points, p * 12)?;
    check_binding("ellipsoids [K, 10] f32", ellipsoids, k * 40)?;
    gpu.check_storage_size("skinning weights [P, K] f32", p * k * 4)?;
    let out = SkinningWeights {
        point_count,
        part_count,
        lambda,
        weights: gpu.storage_zeroed("skinning weights", p * k * 4)?,
        labels: gpu.storage_zeroed("skinning labels", p * 4)?,
    };
    let params = gpu.uniform(
        "skinning params",
        &SkinningParams::new(point_count, part_count, lambda),
    );
    gpu.dispatch(
        encoder,
        &SKINNING_KERNEL,
        "skinning_forward",
        &[&params, points, ellipsoids, &out.weights, &out.labels],
        point_count,
    );
    Ok(out)
}

/// Records the backward: adds to `d_ellipsoids` ([K, 10] f32) the gradient given `d_weights`
/// ([P, K] f32) for the weights in `skin`. Exact and order-independent (64-bit fixed point);
/// if any per-point contribution reaches 2^23 / P or is NaN / Inf, every d_ellipsoids element
/// becomes NaN.
pub fn skinning_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    points: &wgpu::Buffer,
    ellipsoids: &wgpu::Buffer,
    skin: &SkinningWeights,
    d_weights: &wgpu::Buffer,
    d_ellipsoids: &wgpu::Buffer,
) -> Result<(), GpuError> {
    let p = skin.point_count as u64;
    let k = skin.part_count as u64;
    check_binding("points [P, 3] f32", points, p * 12)?;
    check_binding("ellipsoids [K, 10] f32", ellipsoids, k * 40)?;
    check_binding("d_weights [P, K] f32", d_weights, p * k * 4)?;
    check_binding("d_ellipsoids [K, 10] f32", d_ellipsoids, k * 40)?;
    let accumulator = gpu.storage_zeroed("skinning accumulator [K, 15, 2] u32", k * 15 * 8 + 4)?;
    let params = gpu.uniform(
        "skinning params",
        &SkinningParams::new(skin.point_count, skin.part_count, skin.lambda),
    );
    gpu.dispatch(
        encoder,
        &SKINNING_KERNEL,
        "skinning_backward",
        &[
            &params,
            points,
            ellipsoids,
            &skin.weights,
            d_weights,
            &accumulator,
        ],
        skin.point_count,
    );
    gpu.dispatch(
        encoder,
        &SKINNING_KERNEL,
        "skinning_backward_finalize",
        &[&params, ellipsoids, &accumulator, d_ellipsoids],
        skin.part_count,
    );
    Ok(())
}
