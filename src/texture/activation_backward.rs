//! Backward of a conv layer's fused activation on the GPU (`shaders/texture/
//! activation_backward.wgsl`), for layers without a norm (the style predictor's ReLU6s; norm
//! layers fuse theirs into `instance_norm_backward`). CPU reference:
//! `reference::style_backward::activation_backward`.

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::texture::gpu_map::GpuMap;
use crate::texture::weights::Activation;

pub static ACTIVATION_BACKWARD_KERNEL: Kernel = crate::kernel!("texture/activation_backward", 64);

pub fn kernels() -> [&'static Kernel; 1] {
    [&ACTIVATION_BACKWARD_KERNEL]
}

crate::gpu_struct! {
    /// Mirrors `ActivationParams` in activation_backward.wgsl (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct ActivationParams {
        /// input: H * W * C
        pub values: u32,
        /// input: 0 none, 1 relu, 2 relu6, 3 sigmoid
        pub activation: u32,
        pub _pad: [u32; 2],
    }
}

/// Records `dy *= activation'(.)` in place, from `y` (the activation's output, same shape).
/// `Activation::None` records nothing.
pub fn activation_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    dy: &GpuMap,
    y: &GpuMap,
    activation: Activation,
) -> Result<(), GpuError> {
    if (dy.height, dy.width, dy.channels) != (y.height, y.width, y.channels) {
        return Err(GpuError::Limit(format!(
            "activation backward: dy is {}x{}x{}, y {}x{}x{}",
            dy.height, dy.width, dy.channels, y.height, y.width, y.channels
        )));
    }
    let code = match activation {
        Activation::None => return Ok(()),
        Activation::Relu => 1,
        Activation::Relu6 => 2,
        Activation::Sigmoid => 3,
    };
    let values = u32::try_from(dy.len()).map_err(|_| GpuError::Limit(format!("{} values", dy.len())))?;
    let params = gpu.uniform(
        "activation params",
        &ActivationParams {
            values,
            activation: code,
            _pad: [0; 2],
        },
    );
    // Quads when they tile the map exactly (every map of the predictor but its RGB input).
    let (entry, n) = if values.is_multiple_of(4) {
        ("activation_backward_quads", values / 4)
    } else {
        ("activation_backward", values)
    };
    gpu.dispatch(
        encoder,
        &ACTIVATION_BACKWARD_KERNEL,
        entry,
        &[&params, &y.buffer, &dy.buffer],
        n,
    );
    Ok(())
}
