//! Input gradient of a conv layer on the GPU, weights frozen (`shaders/texture/
//! conv2d_backward.wgsl`): the backward of [nearest x2] -> pad (reflect / zero / TF-"SAME") ->
//! k x k conv at stride 1 or 2. The CPU reference is
//! `reference::style_backward::conv_layer_backward_input`.
//!
//! The hot part is a gather: the gradient of the padded map is a stride-1 conv of dy with the
//! weights flipped and transposed (`[k-1-ky, k-1-kx, out, in]`) and zero padding k - 1, so it
//! runs on the forward conv kernels (`conv2d::conv2d_forward`, either `ConvVariant`), and gets
//! whatever speed they have. Stride 2 first spreads dy onto every other pixel (a strided
//! transposed conv as a dilated one: 4x the multiply-adds of a polyphase split, but only the
//! contracting layers have stride 2, and the transformer's backward never reaches them).
//! `conv2d_backward_fold` then sums the padded gradient back onto the physical input (mirror
//! images and 2x2 upsample blocks included): no atomics, deterministic.
//!
//! The predictor's stem (3 x 3, stride 2, zero padding, RGB in) skips the dilation, the
//! transposed conv and the fold: `conv2d_backward_input_rgb_s2` gathers dx directly in strips
//! of 16 pixels, the taps' parity folded at compile time (25 -> 11 ms per 256^2 view).
//!
//! Depthwise layers (the style predictor's, for the perceptual loss) with zero padding run a
//! direct gather instead (`depthwise_conv2d_backward.wgsl`): with no channel sum to share, the
//! transposed conv's dilation and fold only add work. Measured on lavapipe (2 shared cores,
//! load average 7): the predictor's block1.depthwise (stride 2, 96 channels, 128^2 input) took
//! 487 ms on the transposed path. Reflect-padded or upsampled depthwise layers (none in our
//! networks) take the transposed path: a depthwise conv with each filter flipped, on the
//! depthwise forward kernel, then the fold.

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::texture::conv2d::{conv2d_forward, ConvParams, ConvVariant, GpuConv};
use crate::texture::conv2d_colanes_unrolled::DEPTHWISE_BACKWARD_K3S2;
use crate::texture::gpu_map::GpuMap;
use crate::texture::weights::{Activation, Conv2d, Pad, PadMode};

pub static CONV2D_BACKWARD_KERNEL: Kernel = crate::kernel!("texture/conv2d_backward", 64);
pub static DEPTHWISE_CONV2D_BACKWARD_KERNEL: Kernel = crate::kernel!("texture/depthwise_conv2d_backward", 64);
/// `TW` in conv2d_backward.wgsl: dx pixels per invocation of `conv2d_backward_input_rgb_s2`.
const RGB_S2_STRIP: u32 = 16;
/// `TW` in depthwise_conv2d_backward.wgsl: dx pixels per invocation of the strip entry.
const DEPTHWISE_BACKWARD_STRIP: u32 = 8;

pub fn kernels() -> [&'static Kernel; 2] {
    [&CONV2D_BACKWARD_KERNEL, &DEPTHWISE_CONV2D_BACKWARD_KERNEL]
}

crate::gpu_struct! {
    /// Mirrors `DepthwiseBackwardParams` in depthwise_conv2d_backward.wgsl (a test checks).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct DepthwiseBackwardParams {
        /// input: dx's rows and columns (the layer's input)
        pub in_height: u32,
        pub in_width: u32,
        pub channels: u32,
        /// input: dy's rows and columns
        pub out_height: u32,
        pub out_width: u32,
        pub kernel: u32,
        pub stride: u32,
        pub pad_top: u32,
        pub pad_left: u32,
        pub _pad: [u32; 3],
    }
}

crate::gpu_struct! {
    /// Mirrors `ConvBackwardParams` in conv2d_backward.wgsl (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct ConvBackwardParams {
        /// input: the layer's physical input rows (before the x2 upsample)
        pub in_height: u32,
        pub in_width: u32,
        /// input: dilate: dy's channels; fold: the layer input's channels
        pub channels: u32,
        /// input: 1 the layer upsampled x2 before its pad
        pub upsample: u32,
        /// input: 1 reflect, 0 zeros
        pub reflect: u32,
        pub pad_top: u32,
        pub pad_left: u32,
        /// input: rows and columns of the padded gradient (the transposed conv's output)
        pub grad_height: u32,
        pub grad_width: u32,
        /// input: dilate: the layer's stride
        pub stride: u32,
        /// input: dilate, rgb_s2: dy's rows and columns
        pub src_height: u32,
        pub src_width: u32,
        /// input: rgb_s2: dy's channels
        pub src_channels: u32,
        pub _pad: [u32; 3],
    }
}

/// One frozen conv layer's backward: the transposed conv (as a forward `GpuConv`) and the
/// layer's geometry.
pub struct GpuConvBackward {
    pub name: String,
    pub stride: u32,
    pub kernel: u32,
    pub in_channels: u32,
    pub out_channels: u32,
    pub pad_mode: PadMode,
    pub pad: Pad,
    pub upsample_before: bool,
    /// `out_channels -> in_channels`, k x k, stride 1, zero padding k - 1, no bias (depthwise
    /// when the layer is).
    transposed: GpuConv,
    /// Depthwise layers with zero padding and no upsample: the layer's own weights [k, k, C],
    /// for the direct gather (`depthwise_conv2d_backward.wgsl`) that replaces the transposed
    /// conv there.
    depthwise_gather: Option<wgpu::Buffer>,
    /// Stride-1 layers without upsample and with zero padding (or none): dx is itself a conv
    /// of dy (weights flipped and transposed, zero padding k - 1 - pad on each side), with
    /// no fold pass after it. Dense ones (the predictor's 1 x 1s, for the perceptual loss) run
    /// on the forward's fastest kernel; for those the fold was a plain copy of the whole map.
    /// Depthwise ones: the 3 x 3s with channels divisible by 4, on the forward's strip kernel,
    /// several times faster than the gather on lavapipe.
    direct: Option<GpuConv>,
    /// 3 x 3 stride-2 dense layers with zero padding, at most 4 inputs and outputs of a
    /// multiple of 4 (the predictor's stem): the layer's weights as [3, 3, Cout, 4] (inputs
    /// padded to 4) for `conv2d_backward_input_rgb_s2`, which replaces the dilation, the
    /// transposed conv and the fold.
    rgb_s2: Option<wgpu::Buffer>,
}

impl GpuConvBackward {
    /// Uploads the flipped, transposed weights of `layer`. A depthwise layer's transposed conv
    /// is itself depthwise (each channel's filter flipped), and runs on the depthwise kernel.
    pub fn upload(gpu: &Gpu, layer: &Conv2d) -> Result<GpuConvBackward, GpuError> {
        let (k, cin, cout) = (layer.kernel, layer.in_channels, layer.out_channels);
        let expected = if layer.depthwise {
            k * k * cout
        } else {
            k * k * cin * cout
        };
        if layer.weight.len() != expected || (layer.depthwise && cin != cout) {
            return Err(GpuError::Limit(format!(
                "conv '{}': backward takes dense convs with k*k*in*out weights or depthwise \
                 ones with k*k*channels",
                layer.name
            )));
        }
        let mut weight = vec![0f32; expected];
        for ky in 0..k {
            for kx in 0..k {
                let (src, dst) = ((ky * k + kx), ((k - 1 - ky) * k + (k - 1 - kx)));
                if layer.depthwise {
                    weight[dst * cout..][..cout].copy_from_slice(&layer.weight[src * cout..][..cout]);
                    continue;
                }
                let (src, dst) = (src * cin * cout, dst * cout * cin);
                for ci in 0..cin {
                    for co in 0..cout {
                        weight[dst + co * cin + ci] = layer.weight[src + ci * cout + co];
                    }
                }
            }
        }
        let transposed = Conv2d {
            name: format!("{}.backward", layer.name),
            depthwise: layer.depthwise,
            kernel: k,
            stride: 1,
            in_channels: cout,
            out_channels: cin,
            pad_mode: PadMode::Zero,
            pad: Pad {
                top: k - 1,
                left: k - 1,
                bottom: k - 1,
                right: k - 1,
            },
            upsample_before: false,
            weight,
            bias: vec![0.0; cin],
            norm: None,
            activation: Activation::None,
            residual_from: None,
        };
        let gather = layer.depthwise && layer.pad_mode == PadMode::Zero && !layer.upsample_before;
        let p = layer.pad;
        let pads = [p.top, p.left, p.bottom, p.right];
        let zero_pad = layer.pad_mode == PadMode::Zero || pads.iter().all(|&q| q == 0);
        let direct_geometry =
            zero_pad && layer.stride == 1 && !layer.upsample_before && pads.iter().all(|&q| q < k);
        let direct = (direct_geometry && (!layer.depthwise || (gather && k == 3 && cout % 4 == 0)))
            .then(|| {
                GpuConv::upload(
                    gpu,
                    &Conv2d {
                        name: format!("{}.backward direct", layer.name),
                        pad: Pad {
                            top: k - 1 - p.top,
                            left: k - 1 - p.left,
                            bottom: k - 1 - p.bottom,
                            right: k - 1 - p.right,
                        },
                        weight: transposed.weight.clone(),
                        ..transposed.clone()
                    },
                )
            })
            .transpose()?;
        let rgb_s2 = (!layer.depthwise
            && k == 3
            && layer.stride == 2
            && cin <= 4
            && cout.is_multiple_of(4)
            && layer.pad_mode == PadMode::Zero
            && !layer.upsample_before
            && p.left <= 2)
            .then(|| {
                let mut packed = vec![0f32; 9 * cout * 4];
                for tap in 0..9 {
                    for ci in 0..cin {
                        for co in 0..cout {
                            packed[(tap * cout + co) * 4 + ci] = layer.weight[(tap * cin + ci) * cout + co];
                        }
                    }
                }
                gpu.storage(&format!("{}.weight rgb_s2", layer.name), &packed)
            })
            .transpose()?;
        Ok(GpuConvBackward {
            name: layer.name.clone(),
            stride: layer.stride as u32,
            kernel: k as u32,
            in_channels: cin as u32,
            out_channels: cout as u32,
            pad_mode: layer.pad_mode,
            pad: layer.pad,
            upsample_before: layer.upsample_before,
            transposed: GpuConv::upload(gpu, &transposed)?,
            depthwise_gather: gather
                .then(|| gpu.storage(&format!("{}.weight", layer.name), &layer.weight))
                .transpose()?,
            direct,
            rgb_s2,
        })
    }
}

/// Records dx = d(loss)/d(input) of the conv layer `conv` (its linear part: upsample, pad,
/// conv; the activation's and norm's backward come before) from `dy` [OH, OW, Cout], for an
/// input of `in_height` x `in_width` (physical, before any upsample). Returns dx [in_height,
/// in_width, Cin]. `variant` picks the forward conv kernel the transposed conv runs on.
pub fn conv_layer_backward_input(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    conv: &GpuConvBackward,
    dy: &GpuMap,
    in_height: u32,
    in_width: u32,
    variant: ConvVariant,
) -> Result<GpuMap, GpuError> {
    let up = conv.upsample_before as u32;
    let (lh, lw) = (in_height << up, in_width << up);
    let p = conv.pad;
    let (ph, pw) = (lh + (p.top + p.bottom) as u32, lw + (p.left + p.right) as u32);
    let (k, s) = (conv.kernel, conv.stride);
    let expect = |n: u32| n.checked_sub(k).map(|d| d / s + 1);
    if dy.channels != conv.out_channels
        || expect(ph) != Some(dy.height)
        || expect(pw) != Some(dy.width)
        || in_height == 0
        || in_width == 0
    {
        return Err(GpuError::Limit(format!(
            "conv '{}' backward: dy is {}x{}x{}, not the output of a {in_height}x{in_width} input",
            conv.name, dy.height, dy.width, dy.channels
        )));
    }
    let mut params = ConvBackwardParams {
        in_height,
        in_width,
        upsample: up,
        reflect: (conv.pad_mode == PadMode::Reflect) as u32,
        pad_top: p.top as u32,
        pad_left: p.left as u32,
        stride: s,
        src_height: dy.height,
        src_width: dy.width,
        ..Default::default()
    };
    let count = |n: u64| {
        u32::try_from(n).map_err(|_| GpuError::Limit(format!("conv '{}' backward: {n} values", conv.name)))
    };
    // The gradient's map, for every path but the direct conv (which makes its own).
    let new_dx = || {
        GpuMap::zeroed(
            gpu,
            &format!("{}.dx", conv.name),
            in_height,
            in_width,
            conv.in_channels,
        )
    };
    if let Some(direct) = &conv.direct {
        let dx = conv2d_forward(gpu, encoder, direct, dy, Activation::None, variant)?;
        debug_assert!(dx.height == in_height && dx.width == in_width);
        return Ok(dx);
    }
    if let Some(weights) = &conv.depthwise_gather {
        let dx = new_dx()?;
        let quads = s == 2 && k == 3 && conv.in_channels.is_multiple_of(4);
        if quads && variant == ConvVariant::CoLanesUnrolled && variant.available(gpu) {
            // 8 lanes = 8 channel quads over tiles of the padded grid.
            let entry = &DEPTHWISE_BACKWARD_K3S2;
            let [th, tw] = entry.tile();
            let c4 = conv.in_channels / 4;
            let params = ConvParams {
                in_height: dy.height,
                in_width: dy.width,
                in_channels: conv.in_channels,
                out_height: in_height,
                out_width: in_width,
                out_channels: conv.in_channels,
                kernel: 3,
                stride: 2,
                pad_top: p.top as u32,
                pad_left: p.left as u32,
                tiles_x: (in_width + p.left as u32).div_ceil(tw),
                co_blocks: c4.div_ceil(8),
                ..Default::default()
            };
            let groups = params.tiles_x as u64
                * (in_height + p.top as u32).div_ceil(th) as u64
                * params.co_blocks as u64;
            let u = gpu.uniform("depthwise backward params", &params);
            let kernel = entry.kernel(false);
            gpu.dispatch_numbered(
                encoder,
                kernel,
                entry.name,
                &[(0, &u), (1, &dy.buffer), (2, weights), (4, &dx.buffer)],
                count(groups * kernel.workgroup_size as u64)?,
            );
            return Ok(dx);
        }
        let u = gpu.uniform(
            "depthwise backward params",
            &DepthwiseBackwardParams {
                in_height,
                in_width,
                channels: conv.in_channels,
                out_height: dy.height,
                out_width: dy.width,
                kernel: k,
                stride: s,
                pad_top: p.top as u32,
                pad_left: p.left as u32,
                _pad: [0; 3],
            },
        );
        // Stride 2, 3 x 3, channel quads: vec4 strips of DEPTHWISE_BACKWARD_STRIP pixels.
        let strips = quads && p.left <= 2;
        let (entry, n) = if strips {
            let n = in_height as u64
                * in_width.div_ceil(DEPTHWISE_BACKWARD_STRIP) as u64
                * (conv.in_channels / 4) as u64;
            ("depthwise_conv2d_backward_input_strip_s2", n)
        } else {
            ("depthwise_conv2d_backward_input", dx.len())
        };
        gpu.dispatch(
            encoder,
            &DEPTHWISE_CONV2D_BACKWARD_KERNEL,
            entry,
            &[&u, &dy.buffer, weights, &dx.buffer],
            count(n)?,
        );
        return Ok(dx);
    }
    if let Some(weights) = &conv.rgb_s2 {
        let dx = new_dx()?;
        params.channels = conv.in_channels;
        params.src_channels = conv.out_channels;
        let u = gpu.uniform("conv backward params", &params);
        let strips = in_height as u64 * in_width.div_ceil(RGB_S2_STRIP) as u64;
        gpu.dispatch(
            encoder,
            &CONV2D_BACKWARD_KERNEL,
            "conv2d_backward_input_rgb_s2",
            &[&u, &dy.buffer, &dx.buffer, weights],
            count(strips)?,
        );
        return Ok(dx);
    }
    let spread = if s == 1 {
        dy.clone()
    } else {
        let (dh, dw) = ((dy.height - 1) * s + 1, (dy.width - 1) * s + 1);
        let d = GpuMap::zeroed(gpu, &format!("{}.dilated", conv.name), dh, dw, dy.channels)?;
        params.channels = dy.channels;
        let u = gpu.uniform("conv backward params", &params);
        gpu.dispatch(
            encoder,
            &CONV2D_BACKWARD_KERNEL,
            "conv2d_backward_dilate",
            &[&u, &dy.buffer, &d.buffer],
            count(d.len())?,
        );
        d
    };
    let dpad = conv2d_forward(gpu, encoder, &conv.transposed, &spread, Activation::None, variant)?;
    debug_assert!(dpad.height <= ph && dpad.width <= pw);
    let dx = new_dx()?;
    params.channels = conv.in_channels;
    params.grad_height = dpad.height;
    params.grad_width = dpad.width;
    let u = gpu.uniform("conv backward params", &params);
    gpu.dispatch(
        encoder,
        &CONV2D_BACKWARD_KERNEL,
        "conv2d_backward_fold",
        &[&u, &dpad.buffer, &dx.buffer],
        count(dx.len())?,
    );
    Ok(dx)
}
