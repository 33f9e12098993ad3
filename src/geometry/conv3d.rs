//! 3D convolution, 3x3x3, stride 1, zero padding, + bias + optional ReLU: PVCNN's voxel
//! branch (`network`'s PVConv encoder). Forward and backward to the input, weights and bias on
//! the GPU (`shaders/geometry/conv3d.wgsl`); CPU references in `crate::reference::conv3d`
//! (same names and argument order).
//!
//! Layouts: grids X [C, R, R, R, I] channels last (voxel ((c R + z) R + y) R + x, as
//! `voxel`'s), weights W [O, 27, I] (tap k = (kz 3 + ky) 3 + kx for the offset
//! (kx - 1, ky - 1, kz - 1)), bias b [O]. R, I and O must be multiples of 4 (vec4 loads,
//! tiles of 4 voxels along x).

use crate::geometry::fixed_point::check_binding;
use crate::gpu::{Gpu, GpuError, Kernel};

pub static CONV3D_KERNEL: Kernel = crate::kernel!("geometry/conv3d", 64);

/// Every kernel this module dispatches (a test checks them against their WGSL).
pub fn kernels() -> [&'static Kernel; 1] {
    [&CONV3D_KERNEL]
}

crate::gpu_struct! {
    /// Mirrors `Conv3dParams` in the WGSL (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct Conv3dParams {
        /// input: C
        pub clouds: u32,
        /// input: R
        pub res: u32,
        /// input: I
        pub inputs: u32,
        /// input: O
        pub outputs: u32,
        /// input: 1 = ReLU
        pub relu: u32,
        pub _pad: [u32; 3],
    }
}

/// Errors unless the shape is one the kernels take.
pub fn check_shape(res: usize, inputs: usize, outputs: usize) -> Result<(), GpuError> {
    if res < 4
        || !res.is_multiple_of(4)
        || inputs == 0
        || outputs == 0
        || !inputs.is_multiple_of(4)
        || !outputs.is_multiple_of(4)
    {
        return Err(GpuError::Limit(format!(
            "conv3d: resolution {res}, channels {inputs} -> {outputs}: need multiples of 4 (resolution >= 4)"
        )));
    }
    Ok(())
}

fn params(
    gpu: &Gpu,
    clouds: usize,
    res: usize,
    inputs: usize,
    outputs: usize,
    relu: bool,
) -> Result<wgpu::Buffer, GpuError> {
    check_shape(res, inputs, outputs)?;
    let n = |v: usize| u32::try_from(v).map_err(|_| GpuError::Limit(format!("conv3d: {v} over 2^32")));
    Ok(gpu.uniform(
        "conv3d params",
        &Conv3dParams {
            clouds: n(clouds)?,
            res: n(res)?,
            inputs: n(inputs)?,
            outputs: n(outputs)?,
            relu: relu as u32,
            _pad: [0; 3],
        },
    ))
}

fn invocations(v: usize) -> Result<u32, GpuError> {
    u32::try_from(v).map_err(|_| GpuError::Limit(format!("conv3d: {v} invocations over 2^32")))
}

/// Records Y [C R^3, O] = act(conv(X [C R^3, I], W [O, 27, I]) + b), zero padding, act = ReLU
/// when `relu`.
#[allow(clippy::too_many_arguments)]
pub fn conv3d_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    x: &wgpu::Buffer,
    w: &wgpu::Buffer,
    b: &wgpu::Buffer,
    clouds: usize,
    res: usize,
    inputs: usize,
    outputs: usize,
    relu: bool,
) -> Result<wgpu::Buffer, GpuError> {
    let voxels = clouds * res * res * res;
    let p = params(gpu, clouds, res, inputs, outputs, relu)?;
    check_binding("conv3d x [C R^3, I] f32", x, (voxels * inputs * 4) as u64)?;
    check_binding("conv3d w [O, 27, I] f32", w, (outputs * 27 * inputs * 4) as u64)?;
    check_binding("conv3d b [O] f32", b, (outputs * 4) as u64)?;
    let y = gpu.storage_zeroed("conv3d y [C R^3, O]", (voxels * outputs * 4) as u64)?;
    gpu.dispatch(
        encoder,
        &CONV3D_KERNEL,
        "conv3d_forward",
        &[&p, x, w, b, &y],
        invocations(voxels / 4 * outputs / 4)?,
    );
    Ok(y)
}

/// Records the backward of `conv3d_forward` (whose output was `y`) given `dy` [C R^3, O]:
/// dx [C R^3, I] += (skipped when None), dw [O, 27, I] +=, db [O] +=. Gathers in a fixed
/// order: deterministic.
#[allow(clippy::too_many_arguments)]
pub fn conv3d_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    x: &wgpu::Buffer,
    w: &wgpu::Buffer,
    y: &wgpu::Buffer,
    dy: &wgpu::Buffer,
    clouds: usize,
    res: usize,
    inputs: usize,
    outputs: usize,
    relu: bool,
    dx: Option<&wgpu::Buffer>,
    dw: &wgpu::Buffer,
    db: &wgpu::Buffer,
) -> Result<(), GpuError> {
    let voxels = clouds * res * res * res;
    let p = params(gpu, clouds, res, inputs, outputs, relu)?;
    check_binding("conv3d x [C R^3, I] f32", x, (voxels * inputs * 4) as u64)?;
    check_binding("conv3d w [O, 27, I] f32", w, (outputs * 27 * inputs * 4) as u64)?;
    check_binding("conv3d y [C R^3, O] f32", y, (voxels * outputs * 4) as u64)?;
    check_binding("conv3d dy [C R^3, O] f32", dy, (voxels * outputs * 4) as u64)?;
    check_binding("conv3d dw [O, 27, I] f32", dw, (outputs * 27 * inputs * 4) as u64)?;
    check_binding("conv3d db [O] f32", db, (outputs * 4) as u64)?;
    let dz = gpu.storage_zeroed("conv3d dz [C R^3, O]", (voxels * outputs * 4) as u64)?;
    gpu.dispatch(
        encoder,
        &CONV3D_KERNEL,
        "conv3d_backward_mask",
        &[&p, y, dy, &dz],
        invocations(voxels * outputs)?,
    );
    if let Some(dx) = dx {
        check_binding("conv3d dx [C R^3, I] f32", dx, (voxels * inputs * 4) as u64)?;
        gpu.dispatch(
            encoder,
            &CONV3D_KERNEL,
            "conv3d_backward_input",
            &[&p, w, &dz, dx],
            invocations(voxels / 4 * inputs / 4)?,
        );
    }
    gpu.dispatch(
        encoder,
        &CONV3D_KERNEL,
        "conv3d_backward_weights",
        &[&p, x, &dz, dw],
        invocations(outputs / 4 * 27 * inputs / 4)?,
    );
    gpu.dispatch(
        encoder,
        &CONV3D_KERNEL,
        "conv3d_backward_bias",
        &[&p, &dz, db],
        invocations(outputs / 4)?,
    );
    Ok(())
}
