//! Masked content loss of one tap on the GPU (`shaders/loss/content_loss.wgsl`): forward into
//! a slot of a losses buffer (one workgroup, fixed-order reduction), backward accumulating
//! into d(features). CPU reference: `reference::loss::{content_loss_forward,
//! content_loss_backward}`.

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::texture::gpu_map::GpuMap;

pub static CONTENT_LOSS_KERNEL: Kernel = crate::kernel!("loss/content_loss", 64);

pub fn kernels() -> [&'static Kernel; 1] {
    [&CONTENT_LOSS_KERNEL]
}

crate::gpu_struct! {
    /// Mirrors `ContentParams` in content_loss.wgsl (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct ContentParams {
        /// input: h * w of the tap
        pub pixels: u32,
        pub channels: u32,
        /// input: forward: the index written in the losses buffer
        pub slot: u32,
        pub _pad0: u32,
        /// input: backward: d(total)/d(this loss)
        pub dloss: f32,
        pub _pad1: [u32; 3],
    }
}

fn check(features: &GpuMap, target: &GpuMap, weights: &GpuMap) -> Result<ContentParams, GpuError> {
    let shape = |m: &GpuMap| (m.height, m.width, m.channels);
    if shape(features) != shape(target) || shape(weights) != (features.height, features.width, 1) {
        return Err(GpuError::Limit(format!(
            "content loss: features {:?}, target {:?}, weights {:?}",
            shape(features),
            shape(target),
            shape(weights)
        )));
    }
    Ok(ContentParams {
        pixels: features.height * features.width,
        channels: features.channels,
        ..Default::default()
    })
}

/// Records `losses[slot] = sum_p w_p |F_p - T_p|^2` (`weights` from `mask_weights_forward`
/// with the target's mask).
pub fn content_loss_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    features: &GpuMap,
    target: &GpuMap,
    weights: &GpuMap,
    losses: &wgpu::Buffer,
    slot: u32,
) -> Result<(), GpuError> {
    let mut params = check(features, target, weights)?;
    params.slot = slot;
    let p = gpu.uniform("content params", &params);
    gpu.dispatch(
        encoder,
        &CONTENT_LOSS_KERNEL,
        "content_loss_forward",
        &[&p, &features.buffer, &target.buffer, &weights.buffer, losses],
        CONTENT_LOSS_KERNEL.workgroup_size,
    );
    Ok(())
}

/// Records `dfeatures += dloss * 2 w_p (F - T)` (dfeatures the features' shape).
pub fn content_loss_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    features: &GpuMap,
    target: &GpuMap,
    weights: &GpuMap,
    dloss: f32,
    dfeatures: &GpuMap,
) -> Result<(), GpuError> {
    let mut params = check(features, target, weights)?;
    check(features, dfeatures, weights)?;
    params.dloss = dloss;
    let p = gpu.uniform("content params", &params);
    let values = u32::try_from(features.len()).map_err(|_| GpuError::Limit("content loss size".into()))?;
    gpu.dispatch(
        encoder,
        &CONTENT_LOSS_KERNEL,
        "content_loss_backward",
        &[
            &p,
            &features.buffer,
            &target.buffer,
            &weights.buffer,
            &dfeatures.buffer,
        ],
        values,
    );
    Ok(())
}
