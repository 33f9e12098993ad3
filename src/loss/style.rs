//! Masked Gram matrices and the style loss of one tap on the GPU (`shaders/loss/
//! style_loss.wgsl`, `style_loss_backward.wgsl`): deterministic sums, no atomics. CPU
//! reference: `reference::loss::{gram_forward, style_loss_forward, style_loss_backward}`.

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::texture::gpu_map::GpuMap;

pub static STYLE_LOSS_KERNEL: Kernel = crate::kernel!("loss/style_loss", 64);
pub static STYLE_LOSS_BACKWARD_KERNEL: Kernel = crate::kernel!("loss/style_loss_backward", 64);

/// `GRAM_CHUNK` in style_loss.wgsl: pixels per partial Gram.
const GRAM_CHUNK: u64 = 256;

pub fn kernels() -> [&'static Kernel; 2] {
    [&STYLE_LOSS_KERNEL, &STYLE_LOSS_BACKWARD_KERNEL]
}

crate::gpu_struct! {
    /// Mirrors `StyleParams` in style_loss.wgsl and style_loss_backward.wgsl (a test checks).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct StyleParams {
        /// input: h * w of the tap
        pub pixels: u32,
        /// input: C (the Gram is C x C)
        pub channels: u32,
        /// input: style_loss_forward: the index written in the losses buffer
        pub slot: u32,
        pub _pad0: u32,
        /// input: backward: d(total)/d(this loss)
        pub dloss: f32,
        pub _pad1: [u32; 3],
    }
}

fn params(features: &GpuMap, weights: &GpuMap) -> Result<StyleParams, GpuError> {
    if (weights.height, weights.width, weights.channels) != (features.height, features.width, 1) {
        return Err(GpuError::Limit(format!(
            "gram: weights {}x{}x{} for {}x{} features",
            weights.height, weights.width, weights.channels, features.height, features.width
        )));
    }
    Ok(StyleParams {
        pixels: features.height * features.width,
        channels: features.channels,
        ..Default::default()
    })
}

/// The masked Gram [C, C] of `features` [h, w, C] with `weights` [h, w, 1] (from
/// `mask_weights_forward`, no target): `G_ab = sum_p w_p F_pa F_pb`.
pub fn gram_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    features: &GpuMap,
    weights: &GpuMap,
) -> Result<wgpu::Buffer, GpuError> {
    let p = params(features, weights)?;
    let c = features.channels as u64;
    let gram = gpu.storage_zeroed("gram", c * c * 4)?;
    let u = gpu.uniform("style params", &p);
    if !c.is_multiple_of(4) {
        gpu.dispatch(
            encoder,
            &STYLE_LOSS_KERNEL,
            "gram_forward",
            &[&u, &features.buffer, &weights.buffer, &gram],
            (c * c) as u32,
        );
        return Ok(gram);
    }
    // Partial Grams of GRAM_CHUNK pixels in 4 x 4 blocks, then their sum in chunk order.
    let chunks = (p.pixels as u64).div_ceil(GRAM_CHUNK);
    let partials = gpu.storage_zeroed("partial grams", chunks * c * c * 4)?;
    let n = u32::try_from(chunks * (c / 4) * (c / 4)).map_err(|_| GpuError::Limit("gram size".into()))?;
    gpu.dispatch(
        encoder,
        &STYLE_LOSS_KERNEL,
        "gram_forward_chunks",
        &[&u, &features.buffer, &weights.buffer, &partials],
        n,
    );
    gpu.dispatch_numbered(
        encoder,
        &STYLE_LOSS_KERNEL,
        "gram_forward_sum",
        &[(0, &u), (1, &partials), (3, &gram)],
        (c * c / 4) as u32,
    );
    Ok(gram)
}

/// Records `losses[slot] = sum_ab (G - G_target)^2` for Grams of `channels` x `channels`.
pub fn style_loss_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    gram: &wgpu::Buffer,
    target_gram: &wgpu::Buffer,
    channels: u32,
    losses: &wgpu::Buffer,
    slot: u32,
) -> Result<(), GpuError> {
    let bytes = channels as u64 * channels as u64 * 4;
    if gram.size() < bytes || target_gram.size() < bytes {
        return Err(GpuError::Limit(format!(
            "style loss: Grams smaller than {channels}^2"
        )));
    }
    let u = gpu.uniform(
        "style params",
        &StyleParams {
            channels,
            slot,
            ..Default::default()
        },
    );
    gpu.dispatch(
        encoder,
        &STYLE_LOSS_KERNEL,
        "style_loss_forward",
        &[&u, gram, target_gram, losses],
        STYLE_LOSS_KERNEL.workgroup_size,
    );
    Ok(())
}

/// Records `dfeatures += dloss * 4 w_p (G - G_target) F_p` (the backward of
/// `style_loss_forward(gram_forward(features, weights), target_gram)`).
#[allow(clippy::too_many_arguments)]
pub fn style_loss_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    features: &GpuMap,
    weights: &GpuMap,
    gram: &wgpu::Buffer,
    target_gram: &wgpu::Buffer,
    dloss: f32,
    dfeatures: &GpuMap,
) -> Result<(), GpuError> {
    let mut p = params(features, weights)?;
    if dfeatures.len() != features.len() {
        return Err(GpuError::Limit("style loss backward: dfeatures' shape".into()));
    }
    p.dloss = dloss;
    let u = gpu.uniform("style params", &p);
    let values = u32::try_from(features.len()).map_err(|_| GpuError::Limit("style loss size".into()))?;
    let (entry, n) = if p.channels.is_multiple_of(4) {
        ("style_loss_backward_quads", values / 4)
    } else {
        ("style_loss_backward", values)
    };
    gpu.dispatch(
        encoder,
        &STYLE_LOSS_BACKWARD_KERNEL,
        entry,
        &[
            &u,
            &features.buffer,
            &weights.buffer,
            gram,
            target_gram,
            &dfeatures.buffer,
        ],
        n,
    );
    Ok(())
}
