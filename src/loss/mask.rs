//! The renderer's coverage in the losses, on the GPU (`shaders/loss/composite.wgsl`,
//! `mask_weights.wgsl`): the extractor's input is the render times its coverage (black
//! background, so background pixels are constants and get exactly zero gradient), and each
//! tap's loss weights its feature pixels by the fraction of their footprint that is covered.
//! CPU references: `reference::loss::{composite_forward, composite_backward,
//! mask_weights_forward}`.

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::texture::gpu_map::GpuMap;

pub static COMPOSITE_KERNEL: Kernel = crate::kernel!("loss/composite", 64);
pub static MASK_WEIGHTS_KERNEL: Kernel = crate::kernel!("loss/mask_weights", 64);

pub fn kernels() -> [&'static Kernel; 2] {
    [&COMPOSITE_KERNEL, &MASK_WEIGHTS_KERNEL]
}

crate::gpu_struct! {
    /// Mirrors `CompositeParams` in composite.wgsl (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct CompositeParams {
        /// input: H * W
        pub pixels: u32,
        /// input: the image's channels
        pub channels: u32,
        pub _pad: [u32; 2],
    }
}

crate::gpu_struct! {
    /// Mirrors `MaskWeightsParams` in mask_weights.wgsl (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct MaskWeightsParams {
        /// input: W of the full-resolution masks
        pub in_width: u32,
        /// input: the tap's size (H / factor, W / factor)
        pub out_height: u32,
        pub out_width: u32,
        pub factor: u32,
        /// input: the tap's channels (the weights sum to 1 / channels)
        pub channels: u32,
        /// input: 1 multiply by the target mask's footprint
        pub use_target: u32,
        pub _pad: [u32; 2],
    }
}

fn masked(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    entry: &'static str,
    x: &GpuMap,
    mask: &GpuMap,
) -> Result<GpuMap, GpuError> {
    if (mask.height, mask.width, mask.channels) != (x.height, x.width, 1) {
        return Err(GpuError::Limit(format!(
            "{entry}: mask is {}x{}x{}, the image {}x{}",
            mask.height, mask.width, mask.channels, x.height, x.width
        )));
    }
    let out = GpuMap::zeroed(gpu, entry, x.height, x.width, x.channels)?;
    let values =
        u32::try_from(x.len()).map_err(|_| GpuError::Limit(format!("{entry}: {} values", x.len())))?;
    let params = gpu.uniform(
        "composite params",
        &CompositeParams {
            pixels: x.height * x.width,
            channels: x.channels,
            _pad: [0; 2],
        },
    );
    gpu.dispatch(
        encoder,
        &COMPOSITE_KERNEL,
        entry,
        &[&params, &x.buffer, &mask.buffer, &out.buffer],
        values,
    );
    Ok(out)
}

/// The extractor's input: `image` [H, W, C] times `mask` [H, W, 1]. Returns [H, W, C].
pub fn composite_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    image: &GpuMap,
    mask: &GpuMap,
) -> Result<GpuMap, GpuError> {
    masked(gpu, encoder, "composite_forward", image, mask)
}

/// d(image) = mask * dx: exactly zero where the mask is 0. Returns [H, W, C].
pub fn composite_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    dx: &GpuMap,
    mask: &GpuMap,
) -> Result<GpuMap, GpuError> {
    masked(gpu, encoder, "composite_backward", dx, mask)
}

/// One tap's loss weights [H / factor, W / factor, 1] from `mask` [H, W, 1] (and
/// `target_mask`, same shape, for the content loss): footprint averages, normalized to sum to
/// 1 / channels (see `reference::loss::mask_weights_forward`).
pub fn mask_weights_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    mask: &GpuMap,
    target_mask: Option<&GpuMap>,
    factor: u32,
    channels: u32,
) -> Result<GpuMap, GpuError> {
    let shape = |m: &GpuMap| (m.height, m.width, m.channels);
    if mask.channels != 1
        || factor == 0
        || !mask.height.is_multiple_of(factor)
        || !mask.width.is_multiple_of(factor)
        || target_mask.is_some_and(|t| shape(t) != shape(mask))
    {
        return Err(GpuError::Limit(format!(
            "mask weights: a {}x{}x{} mask at factor {factor} (sides must divide, one channel, \
             target mask the same shape)",
            mask.height, mask.width, mask.channels
        )));
    }
    let (oh, ow) = (mask.height / factor, mask.width / factor);
    let weights = GpuMap::zeroed(gpu, "mask weights", oh, ow, 1)?;
    let params = gpu.uniform(
        "mask weights params",
        &MaskWeightsParams {
            in_width: mask.width,
            out_height: oh,
            out_width: ow,
            factor,
            channels,
            use_target: target_mask.is_some() as u32,
            _pad: [0; 2],
        },
    );
    let target = target_mask.unwrap_or(mask);
    // One workgroup (see the shader).
    gpu.dispatch(
        encoder,
        &MASK_WEIGHTS_KERNEL,
        "mask_weights_forward",
        &[&params, &mask.buffer, &target.buffer, &weights.buffer],
        MASK_WEIGHTS_KERNEL.workgroup_size,
    );
    Ok(weights)
}
