//! Ellipsoid surface samples xi(P) on the GPU (`shaders/geometry/ellipsoid_surface.wgsl`):
//! M fixed unit-sphere points (`unit_sphere_samples`) mapped by each part's ellipsoid, with
//! the part index as label; backward d_points -> d_ellipsoids (a per-part gather, so no
//! atomics). The CPU reference is `crate::reference::ellipsoid_surface`.

use crate::geometry::fixed_point::check_binding;
use crate::geometry::skinning::MAX_PARTS;
use crate::gpu::{Gpu, GpuError, Kernel};

pub static ELLIPSOID_SURFACE_KERNEL: Kernel = crate::prefixed_kernel!(
    "geometry/ellipsoid_surface",
    64,
    ["geometry/fixed_point", "geometry/ellipsoid"]
);

/// Every kernel this module dispatches (a test checks them against their WGSL).
pub fn kernels() -> [&'static Kernel; 1] {
    [&ELLIPSOID_SURFACE_KERNEL]
}

crate::gpu_struct! {
    /// Mirrors `EllipsoidSurfaceParams` in the WGSL (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct EllipsoidSurfaceParams {
        /// input: K
        pub part_count: u32,
        /// input: M
        pub samples_per_part: u32,
        pub _pad0: u32,
        pub _pad1: u32,
    }
}

/// `m` points spread evenly over the unit sphere (a Fibonacci lattice: deterministic, and
/// without the clustering at the poles of a latitude-longitude grid), [M, 3].
pub fn unit_sphere_samples(m: u32) -> Vec<[f32; 3]> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..m)
        .map(|i| {
            let y = 1.0 - 2.0 * (i as f64 + 0.5) / m as f64;
            let r = (1.0 - y * y).max(0.0).sqrt();
            let t = golden * i as f64;
            [(r * t.cos()) as f32, y as f32, (r * t.sin()) as f32]
        })
        .collect()
}

/// The forward's outputs on the GPU.
pub struct EllipsoidSamples {
    /// K M
    pub count: u32,
    /// [K M, 3] f32, sample k M + m on ellipsoid k
    pub points: wgpu::Buffer,
    /// [K M] u32, the part index
    pub labels: wgpu::Buffer,
}

fn check(
    part_count: u32,
    samples_per_part: u32,
    ellipsoids: &wgpu::Buffer,
    sphere: &wgpu::Buffer,
) -> Result<u32, GpuError> {
    if part_count == 0 || part_count > MAX_PARTS {
        return Err(GpuError::Limit(format!(
            "{part_count} parts: take 1 to {MAX_PARTS}"
        )));
    }
    check_binding("ellipsoids [K, 10] f32", ellipsoids, part_count as u64 * 40)?;
    check_binding("sphere [M, 3] f32", sphere, samples_per_part as u64 * 12)?;
    part_count.checked_mul(samples_per_part).ok_or_else(|| {
        GpuError::Limit(format!(
            "{part_count} x {samples_per_part} samples overflow a u32"
        ))
    })
}

/// Records the forward: `samples_per_part` points of `sphere` ([M, 3] f32) on each of the
/// `part_count` ellipsoids ([K, 10] f32).
pub fn ellipsoid_surface_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    ellipsoids: &wgpu::Buffer,
    part_count: u32,
    sphere: &wgpu::Buffer,
    samples_per_part: u32,
) -> Result<EllipsoidSamples, GpuError> {
    let count = check(part_count, samples_per_part, ellipsoids, sphere)?;
    let n = count as u64;
    let out = EllipsoidSamples {
        count,
        points: gpu.storage_zeroed("ellipsoid samples [K M, 3]", n * 12)?,
        labels: gpu.storage_zeroed("ellipsoid sample labels [K M]", n * 4)?,
    };
    let params = gpu.uniform(
        "ellipsoid surface params",
        &EllipsoidSurfaceParams {
            part_count,
            samples_per_part,
            _pad0: 0,
            _pad1: 0,
        },
    );
    gpu.dispatch(
        encoder,
        &ELLIPSOID_SURFACE_KERNEL,
        "ellipsoid_surface_forward",
        &[&params, ellipsoids, sphere, &out.points, &out.labels],
        count,
    );
    Ok(out)
}

/// Records the backward: adds to `d_ellipsoids` ([K, 10] f32) the gradient given `d_points`
/// ([K M, 3] f32).
#[allow(clippy::too_many_arguments)]
pub fn ellipsoid_surface_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    ellipsoids: &wgpu::Buffer,
    part_count: u32,
    sphere: &wgpu::Buffer,
    samples_per_part: u32,
    d_points: &wgpu::Buffer,
    d_ellipsoids: &wgpu::Buffer,
) -> Result<(), GpuError> {
    let count = check(part_count, samples_per_part, ellipsoids, sphere)?;
    check_binding("d_points [K M, 3] f32", d_points, count as u64 * 12)?;
    check_binding("d_ellipsoids [K, 10] f32", d_ellipsoids, part_count as u64 * 40)?;
    let params = gpu.uniform(
        "ellipsoid surface params",
        &EllipsoidSurfaceParams {
            part_count,
            samples_per_part,
            _pad0: 0,
            _pad1: 0,
        },
    );
    gpu.dispatch(
        encoder,
        &ELLIPSOID_SURFACE_KERNEL,
        "ellipsoid_surface_backward",
        &[&params, ellipsoids, sphere, d_points, d_ellipsoids],
        part_count,
    );
    Ok(())
}
