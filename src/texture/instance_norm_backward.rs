//! Backward of conditional instance norm + activation on the GPU
//! (`shaders/texture/instance_norm_backward.wgsl`): from the output gradient dy to the
//! gradient of the normalized map z, of the style code, and of the norm's style projections.
//! The CPU reference is `reference::style_backward::instance_norm_backward`.

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::texture::gpu_map::GpuMap;
use crate::texture::instance_norm::{
    record_stat_partials, stat_blocks, stat_partials_buffer, GpuNorm, NormParams,
};
use crate::texture::weights::Activation;

pub static INSTANCE_NORM_BACKWARD_KERNEL: Kernel = crate::prefixed_kernel!(
    "texture/instance_norm_backward",
    64,
    ["texture/instance_norm_stats"]
);

pub fn kernels() -> [&'static Kernel; 1] {
    [&INSTANCE_NORM_BACKWARD_KERNEL]
}

fn activation_code(a: Activation) -> u32 {
    match a {
        Activation::None => 0,
        Activation::Relu => 1,
        Activation::Relu6 => 2,
        Activation::Sigmoid => 3,
    }
}

/// Records the backward of `y = activation(norm(z))` (the skip's gradient, if the layer had
/// one, is dy itself and the caller's to route): returns dz [H, W, C], writes `dprojection`
/// ([2, D + 1, C] f32, overwritten, the layout of `GpuNorm::projection`) and adds into
/// `dcode` ([D] f32). `z` is the conv output the training forward kept; `code` [D] the style
/// code it ran with.
#[allow(clippy::too_many_arguments)]
pub fn instance_norm_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    norm: &GpuNorm,
    z: &GpuMap,
    code: &wgpu::Buffer,
    activation: Activation,
    dy: &GpuMap,
    dprojection: &wgpu::Buffer,
    dcode: &wgpu::Buffer,
) -> Result<GpuMap, GpuError> {
    let (c, d) = (norm.channels, norm.style_dim);
    if z.channels != c || (dy.height, dy.width, dy.channels) != (z.height, z.width, z.channels) {
        return Err(GpuError::Limit(format!(
            "norm backward over {c} channels: z {}x{}x{}, dy {}x{}x{}",
            z.height, z.width, z.channels, dy.height, dy.width, dy.channels
        )));
    }
    let proj_bytes = 2 * (d as u64 + 1) * c as u64 * 4;
    if code.size() < d as u64 * 4 || dcode.size() < d as u64 * 4 || dprojection.size() < proj_bytes {
        return Err(GpuError::Limit(format!(
            "norm backward: code, dcode or dprojection smaller than {d} / {d} / {} values",
            proj_bytes / 4
        )));
    }
    let values =
        u32::try_from(z.len()).map_err(|_| GpuError::Limit(format!("norm over {} values", z.len())))?;
    let (block_pixels, blocks) = stat_blocks(z.height * z.width);
    let params = gpu.uniform(
        "norm backward params",
        &NormParams {
            pixels: z.height * z.width,
            channels: c,
            style_dim: d,
            activation: activation_code(activation),
            has_skip: 0,
            epsilon: norm.epsilon,
            block_pixels,
            blocks,
        },
    );
    let stats = gpu.storage_zeroed("norm backward stats", c as u64 * 32)?;
    // The forward's per-block statistics, recorded the same way (the reduce combines them).
    let partials = stat_partials_buffer(gpu, z)?;
    record_stat_partials(gpu, encoder, z, &params, &partials);
    let k = &INSTANCE_NORM_BACKWARD_KERNEL;
    gpu.dispatch(
        encoder,
        k,
        "instance_norm_backward_reduce",
        &[
            &params,
            &z.buffer,
            code,
            norm.projection(),
            &dy.buffer,
            &stats,
            &partials,
        ],
        c * k.workgroup_size,
    );
    let dz = GpuMap::zeroed(gpu, "norm dz", z.height, z.width, c)?;
    gpu.dispatch(
        encoder,
        k,
        "instance_norm_backward_apply",
        &[&params, &z.buffer, &dy.buffer, &stats, &dz.buffer],
        values,
    );
    gpu.dispatch(
        encoder,
        k,
        "instance_norm_backward_projection",
        &[&params, code, &stats, dprojection],
        2 * (d + 1) * c,
    );
    gpu.dispatch(
        encoder,
        k,
        "instance_norm_backward_code",
        &[&params, norm.projection(), &stats, dcode],
        d,
    );
    Ok(dz)
}
