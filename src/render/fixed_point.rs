//! Gradient accumulation without float atomics (WebGPU has none): kernels add
//! `round(g * scale)` into `atomic<i32>` slots, which is exact and so independent of the order
//! invocations run in (two runs give identical bits); this converts the sums back to f32.

use crate::gpu::{Gpu, GpuError, Kernel};

crate::gpu_struct! {
    /// Mirrors `struct FixedParams` in shaders/render/fixed_point.wgsl.
    #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct FixedParams {
        /// input: number of elements
        pub count: u32,
        /// input: 1 / the scale the sums were accumulated with
        pub inv_scale: f32,
        pub _pad: [u32; 2],
    }
}

pub const FIXED_POINT: Kernel = crate::kernel!("render/fixed_point", 64);

/// A zeroed accumulator of `count` i32 slots.
pub fn accumulator(gpu: &Gpu, label: &str, count: u64) -> Result<wgpu::Buffer, GpuError> {
    gpu.storage_zeroed(label, count * 4)
}

/// `dst[i] = src[i] / scale` for `count` elements; returns the new f32 buffer.
pub fn fixed_to_float(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    src: &wgpu::Buffer, // [count] i32
    count: u32,
    scale: f32,
    label: &str,
) -> Result<wgpu::Buffer, GpuError> {
    let dst = gpu.storage_zeroed(label, count as u64 * 4)?; // [count] f32
    let params = gpu.uniform(
        "fixed params",
        &FixedParams {
            count,
            inv_scale: 1.0 / scale,
            _pad: [0; 2],
        },
    );
    gpu.dispatch(
        encoder,
        &FIXED_POINT,
        "fixed_to_float",
        &[&params, src, &dst],
        count,
    );
    Ok(dst)
}
