//! Global average pool and residual add on the GPU (`shaders/texture/pool.wgsl`), the
//! predictor's small ops. CPU references: `reference::style::global_average_pool_forward`,
//! `residual_add_forward`.

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::texture::gpu_map::GpuMap;

pub static POOL_KERNEL: Kernel = crate::kernel!("texture/pool", 64);

pub fn kernels() -> [&'static Kernel; 1] {
    [&POOL_KERNEL]
}

crate::gpu_struct! {
    /// Mirrors `PoolParams` in pool.wgsl (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct PoolParams {
        /// input: H * W
        pub pixels: u32,
        /// input: C
        pub channels: u32,
        pub _pad: [u32; 2],
    }
}

/// [H, W, C] -> [1, 1, C], the mean over pixels.
pub fn global_average_pool_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    x: &GpuMap,
) -> Result<GpuMap, GpuError> {
    let y = GpuMap::zeroed(gpu, "pool", 1, 1, x.channels)?;
    let params = gpu.uniform(
        "pool params",
        &PoolParams {
            pixels: x.height * x.width,
            channels: x.channels,
            _pad: [0; 2],
        },
    );
    gpu.dispatch(
        encoder,
        &POOL_KERNEL,
        "pool_forward_mean",
        &[&params, &x.buffer, &y.buffer],
        x.channels,
    );
    Ok(y)
}

/// `y += skip` in place (same shape).
pub fn residual_add_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    y: &GpuMap,
    skip: &GpuMap,
) -> Result<(), GpuError> {
    if (y.height, y.width, y.channels) != (skip.height, skip.width, skip.channels) {
        return Err(GpuError::Limit(format!(
            "residual {}x{}x{} onto a {}x{}x{} map",
            skip.height, skip.width, skip.channels, y.height, y.width, y.channels
        )));
    }
    let values = u32::try_from(y.len()).map_err(|_| GpuError::Limit(format!("add of {} values", y.len())))?;
    let params = gpu.uniform(
        "residual params",
        &PoolParams {
            pixels: y.height * y.width,
            channels: y.channels,
            _pad: [0; 2],
        },
    );
    gpu.dispatch(
        encoder,
        &POOL_KERNEL,
        "pool_forward_residual",
        &[&params, &y.buffer, &skip.buffer],
        values,
    );
    Ok(())
}
