//! Convolutions on the GPU (`shaders/texture/conv2d*.wgsl`, `depthwise_conv2d.wgsl`): dense
//! k x k (1, 3, 9) and depthwise convs at stride 1 or 2, with nearest x2 upsampling and
//! reflect / zero / TF-"SAME" padding folded into the reads, and bias + activation fused. The
//! CPU reference is `reference::style::conv_layer_forward` without the norm.
//!
//! Dense convs dominate the style network's cost and come in two variants (`ConvVariant`),
//! both forced against the reference in tests/style_kernels.rs. Measured on lavapipe (2 shared
//! cores, load average about 5): the transformer at 384^2 in 1.57 s co-lanes vs 12.9 s tiled;
//! a 32 -> 32 3x3 layer at 96^2 in 54-124 ms vs 400-1110 ms (`texture::bench::bench_style`).

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::reference::style::conv_output_len;
use crate::texture::gpu_map::GpuMap;
use crate::texture::weights::{Activation, Conv2d, Pad, PadMode};

macro_rules! conv_kernel {
    ($name:literal, $wg:expr, [$($part:literal),*]) => {
        Kernel {
            name: $name,
            source: concat!($(include_str!(concat!(env!("CARGO_MANIFEST_DIR"), "/shaders/", $part, ".wgsl")),)*),
            workgroup_size: $wg,
        }
    };
}

pub static CONV2D_KERNEL: Kernel =
    conv_kernel!("texture/conv2d", 64, ["texture/conv_common", "texture/conv2d"]);
pub static DEPTHWISE_CONV2D_KERNEL: Kernel = conv_kernel!(
    "texture/depthwise_conv2d",
    64,
    ["texture/conv_common", "texture/depthwise_conv2d"]
);
/// Depthwise with 4 channels x a strip of pixels per invocation: 3 x 3, channels divisible by
/// 4 (all of MobileNetV2's); the per-value kernel takes every other shape.
pub static DEPTHWISE_CONV2D_STRIP_KERNEL: Kernel = conv_kernel!(
    "texture/depthwise_conv2d_strip",
    64,
    ["texture/conv_common", "texture/depthwise_conv2d_strip"]
);
/// `TW` in depthwise_conv2d_strip.wgsl: output pixels per invocation.
const DEPTHWISE_STRIP: u32 = 8;
// Browsers require `enable subgroups;` first; naga 30 natively rejects the directive (see
// geometry::chamfer), so it is prepended on wasm32 only.
#[cfg(target_arch = "wasm32")]
pub static CONV2D_COLANES_UNIFORM_KERNEL: Kernel = conv_kernel!(
    "texture/conv2d_colanes_uniform",
    8,
    [
        "geometry/enable_subgroups",
        "texture/conv_common",
        "texture/conv2d_colanes_uniform",
        "texture/conv2d_colanes"
    ]
);
#[cfg(not(target_arch = "wasm32"))]
pub static CONV2D_COLANES_UNIFORM_KERNEL: Kernel = conv_kernel!(
    "texture/conv2d_colanes_uniform",
    8,
    [
        "texture/conv_common",
        "texture/conv2d_colanes_uniform",
        "texture/conv2d_colanes"
    ]
);
#[cfg(target_arch = "wasm32")]
pub static CONV2D_COLANES_STORAGE_KERNEL: Kernel = conv_kernel!(
    "texture/conv2d_colanes_storage",
    8,
    [
        "geometry/enable_subgroups",
        "texture/conv_common",
        "texture/conv2d_colanes_storage",
        "texture/conv2d_colanes"
    ]
);
#[cfg(not(target_arch = "wasm32"))]
pub static CONV2D_COLANES_STORAGE_KERNEL: Kernel = conv_kernel!(
    "texture/conv2d_colanes_storage",
    8,
    [
        "texture/conv_common",
        "texture/conv2d_colanes_storage",
        "texture/conv2d_colanes"
    ]
);

/// Every kernel this module dispatches (a test checks them against their WGSL).
pub fn kernels() -> [&'static Kernel; 5] {
    [
        &CONV2D_KERNEL,
        &DEPTHWISE_CONV2D_KERNEL,
        &DEPTHWISE_CONV2D_STRIP_KERNEL,
        &CONV2D_COLANES_UNIFORM_KERNEL,
        &CONV2D_COLANES_STORAGE_KERNEL,
    ]
}

/// `TH`, `TW` in conv2d_colanes.wgsl: the output pixel tile of one 8-lane workgroup.
pub const COLANES_TILE: [u32; 2] = [8, 16];
/// `ROW` in conv2d_colanes.wgsl: the longest padded input row a tile reads.
const COLANES_ROW: u32 = 40;
/// The uniform weights binding: `array<vec4<f32>, 4096>`, WebGPU's 64 KiB uniform limit.
const COLANES_UNIFORM_BYTES: u64 = 65_536;

/// Mirrors `ConvParams` in conv_common.wgsl (a test checks the sizes agree).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
pub struct ConvParams {
    /// input: physical input rows (before the x2 upsample)
    pub in_height: u32,
    pub in_width: u32,
    pub in_channels: u32,
    /// input: output size (also sets the bottom/right padding)
    pub out_height: u32,
    pub out_width: u32,
    pub out_channels: u32,
    pub kernel: u32,
    pub stride: u32,
    pub pad_top: u32,
    pub pad_left: u32,
    /// input: 1 reflect, 0 zeros
    pub reflect: u32,
    /// input: 1 nearest x2 before the pad
    pub upsample: u32,
    /// input: 0 none, 1 relu, 2 relu6, 3 sigmoid
    pub activation: u32,
    /// input: output channels of the weight layout (padded to 4 tiled, 8 co-lanes)
    pub weight_channels: u32,
    /// input: co-lanes pixel tiles across
    pub tiles_x: u32,
    /// input: co-lanes 8-channel blocks; tiled 4-channel groups
    pub co_blocks: u32,
}

/// Variants of the dense conv; each gives the reference's result within f32 rounding (tests
/// force each).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ConvVariant {
    /// Pixel x 4-channel invocations, weights staged through workgroup memory: portable, and
    /// the textbook shape for GPUs.
    Tiled,
    /// 8 subgroup lanes = 8 output channels over an 8 x 16 register tile, input rows shared by
    /// subgroupBroadcast, weights in a uniform binding where they fit 64 KiB: for CPU
    /// rasterizers (shared/LAVAPIPE.md).
    CoLanes,
}

impl ConvVariant {
    pub const ALL: [ConvVariant; 2] = [ConvVariant::Tiled, ConvVariant::CoLanes];

    /// Whether `gpu` can run it: co-lanes needs subgroups of at least 8 lanes (one 8-lane
    /// workgroup must be one subgroup; SwiftShader's 4 is not).
    pub fn available(self, gpu: &Gpu) -> bool {
        match self {
            ConvVariant::Tiled => true,
            ConvVariant::CoLanes => gpu.caps.subgroups && gpu.info.subgroup_min_size >= 8,
        }
    }

    /// From capabilities, never the adapter's name: co-lanes on CPU devices (where it was
    /// measured faster), tiled elsewhere until co-lanes is timed on GPUs (an 8-invocation
    /// workgroup leaves most of a GPU's lanes idle).
    pub fn best(gpu: &Gpu) -> ConvVariant {
        if gpu.info.device_type == wgpu::DeviceType::Cpu && ConvVariant::CoLanes.available(gpu) {
            ConvVariant::CoLanes
        } else {
            ConvVariant::Tiled
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            ConvVariant::Tiled => "tiled",
            ConvVariant::CoLanes => "colanes",
        }
    }
}

/// One conv layer's shape and its weights on the GPU, in each variant's layout.
pub struct GpuConv {
    pub name: String,
    pub depthwise: bool,
    pub kernel: u32,
    pub stride: u32,
    pub in_channels: u32,
    pub out_channels: u32,
    pub pad_mode: PadMode,
    pub pad: Pad,
    pub upsample_before: bool,
    /// [Cout]
    bias: wgpu::Buffer,
    /// Dense: [k, k, Cin, ceil(Cout / 4) * 4]. Depthwise: [k, k, C].
    weights: wgpu::Buffer,
    /// Dense only: [blocks, k*k, ceil(Cin / 8), 8, 8] (see conv2d_colanes.wgsl), in a uniform
    /// buffer of exactly 64 KiB when it fits, else storage.
    colanes: Option<(wgpu::Buffer, bool)>,
}

impl GpuConv {
    /// Uploads `layer`'s weights in both layouts (a few MB for the whole predictor).
    pub fn upload(gpu: &Gpu, layer: &Conv2d) -> Result<GpuConv, GpuError> {
        let (k, cin, cout) = (layer.kernel, layer.in_channels, layer.out_channels);
        let expected = if layer.depthwise {
            k * k * cout
        } else {
            k * k * cin * cout
        };
        let bad = |what: String| GpuError::Limit(format!("conv '{}': {what}", layer.name));
        if layer.weight.len() != expected || layer.bias.len() != cout {
            return Err(bad(format!(
                "{} weights and {} biases for k {k}, {cin} -> {cout}",
                layer.weight.len(),
                layer.bias.len()
            )));
        }
        if k > 9 || k % 2 == 0 || !(1..=2).contains(&layer.stride) || (layer.depthwise && cin != cout) {
            return Err(bad(format!(
                "kernel {k} stride {} is not supported",
                layer.stride
            )));
        }
        let label = |what: &str| format!("{}.{what}", layer.name);
        let bias = gpu.storage(&label("bias"), &layer.bias)?;
        if layer.depthwise {
            let weights = gpu.storage(&label("weight"), &layer.weight)?;
            return Ok(Self::with_buffers(layer, bias, weights, None));
        }
        let cout4 = cout.div_ceil(4) * 4;
        let mut tiled = vec![0f32; k * k * cin * cout4];
        for (row, src) in layer.weight.chunks_exact(cout).enumerate() {
            tiled[row * cout4..][..cout].copy_from_slice(src);
        }
        let (blocks, chunks) = (cout.div_ceil(8), cin.div_ceil(8));
        let mut colanes = vec![0f32; blocks * k * k * chunks * 64];
        for tap in 0..k * k {
            for ci in 0..cin {
                for co in 0..cout {
                    let dst = (((co / 8 * k * k + tap) * chunks + ci / 8) * 8 + co % 8) * 8 + ci % 8;
                    colanes[dst] = layer.weight[(tap * cin + ci) * cout + co];
                }
            }
        }
        let bytes = colanes.len() as u64 * 4;
        let colanes = if bytes <= COLANES_UNIFORM_BYTES {
            colanes.resize(COLANES_UNIFORM_BYTES as usize / 4, 0.0);
            let buffer = gpu.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(&label("weight.colanes")),
                size: COLANES_UNIFORM_BYTES,
                usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            gpu.queue.write_buffer(&buffer, 0, bytemuck::cast_slice(&colanes));
            (buffer, true)
        } else {
            (gpu.storage(&label("weight.colanes"), &colanes)?, false)
        };
        let weights = gpu.storage(&label("weight"), &tiled)?;
        Ok(Self::with_buffers(layer, bias, weights, Some(colanes)))
    }

    fn with_buffers(
        layer: &Conv2d,
        bias: wgpu::Buffer,
        weights: wgpu::Buffer,
        colanes: Option<(wgpu::Buffer, bool)>,
    ) -> GpuConv {
        GpuConv {
            name: layer.name.clone(),
            depthwise: layer.depthwise,
            kernel: layer.kernel as u32,
            stride: layer.stride as u32,
            in_channels: layer.in_channels as u32,
            out_channels: layer.out_channels as u32,
            pad_mode: layer.pad_mode,
            pad: layer.pad,
            upsample_before: layer.upsample_before,
            bias,
            weights,
            colanes,
        }
    }

    /// The output size on an `h` x `w` input, or an error naming the layer when the input is
    /// too small (or too small to mirror).
    pub fn output_size(&self, h: u32, w: u32) -> Result<(u32, u32), GpuError> {
        let up = if self.upsample_before { 2 } else { 1 };
        let (lh, lw) = (h as usize * up, w as usize * up);
        let p = self.pad;
        let reflect_ok =
            self.pad_mode != PadMode::Reflect || (p.top.max(p.bottom) < lh && p.left.max(p.right) < lw);
        let k = self.kernel as usize;
        let s = self.stride as usize;
        match (
            conv_output_len(lh, p.top, p.bottom, k, s),
            conv_output_len(lw, p.left, p.right, k, s),
        ) {
            (Some(oh), Some(ow)) if reflect_ok && oh > 0 && ow > 0 && h > 0 && w > 0 => {
                Ok((oh as u32, ow as u32))
            }
            _ => Err(GpuError::Limit(format!(
                "conv '{}' cannot run on a {h}x{w} map: the input is too small",
                self.name
            ))),
        }
    }
}

fn activation_code(a: Activation) -> u32 {
    match a {
        Activation::None => 0,
        Activation::Relu => 1,
        Activation::Relu6 => 2,
        Activation::Sigmoid => 3,
    }
}

/// Records `y = activation(conv(pad(upsample?(x))) + bias)` into `encoder`; returns y.
/// Depthwise layers have one kernel and ignore `variant`; a variant the device lacks falls
/// back to `Tiled`. `activation` is the layer's own, or `None` when a norm follows.
pub fn conv2d_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    conv: &GpuConv,
    x: &GpuMap,
    activation: Activation,
    variant: ConvVariant,
) -> Result<GpuMap, GpuError> {
    if x.channels != conv.in_channels {
        return Err(GpuError::Limit(format!(
            "conv '{}' takes {} channels, the input has {}",
            conv.name, conv.in_channels, x.channels
        )));
    }
    let (oh, ow) = conv.output_size(x.height, x.width)?;
    let y = GpuMap::zeroed(gpu, &conv.name, oh, ow, conv.out_channels)?;
    let mut params = ConvParams {
        in_height: x.height,
        in_width: x.width,
        in_channels: x.channels,
        out_height: oh,
        out_width: ow,
        out_channels: conv.out_channels,
        kernel: conv.kernel,
        stride: conv.stride,
        pad_top: conv.pad.top as u32,
        pad_left: conv.pad.left as u32,
        reflect: (conv.pad_mode == PadMode::Reflect) as u32,
        upsample: conv.upsample_before as u32,
        activation: activation_code(activation),
        ..Default::default()
    };
    let pixels = oh as u64 * ow as u64;
    let too_many = |n: u64| GpuError::Limit(format!("conv '{}': {n} workgroups", conv.name));
    let variant = if variant.available(gpu) {
        variant
    } else {
        ConvVariant::Tiled
    };
    let buffers = |w: &wgpu::Buffer, p: &wgpu::Buffer| {
        [
            p.clone(),
            x.buffer.clone(),
            w.clone(),
            conv.bias.clone(),
            y.buffer.clone(),
        ]
    };
    if conv.depthwise {
        params.weight_channels = conv.out_channels;
        let p = gpu.uniform("conv params", &params);
        let b = buffers(&conv.weights, &p);
        if conv.out_channels % 4 == 0 && conv.kernel == 3 {
            let strips = oh as u64 * ow.div_ceil(DEPTHWISE_STRIP) as u64;
            let n = strips * (conv.out_channels / 4) as u64;
            let n = u32::try_from(n).map_err(|_| too_many(n))?;
            gpu.dispatch(
                encoder,
                &DEPTHWISE_CONV2D_STRIP_KERNEL,
                if conv.stride == 1 {
                    "depthwise_conv2d_strip_forward_s1"
                } else {
                    "depthwise_conv2d_strip_forward_s2"
                },
                &refs(&b),
                n,
            );
        } else {
            let n = pixels * conv.out_channels as u64;
            let n = u32::try_from(n).map_err(|_| too_many(n))?;
            gpu.dispatch(
                encoder,
                &DEPTHWISE_CONV2D_KERNEL,
                "depthwise_conv2d_forward",
                &refs(&b),
                n,
            );
        }
        return Ok(y);
    }
    match (variant, &conv.colanes) {
        (ConvVariant::CoLanes, Some((weights, uniform))) => {
            let [th, tw] = COLANES_TILE;
            // The shader's row buffer holds stride * (TW - 1) + k values.
            debug_assert!(conv.stride * (tw - 1) + conv.kernel <= COLANES_ROW);
            params.weight_channels = conv.out_channels.div_ceil(8) * 8;
            params.tiles_x = ow.div_ceil(tw);
            params.co_blocks = conv.out_channels.div_ceil(8);
            let groups = params.tiles_x as u64 * oh.div_ceil(th) as u64 * params.co_blocks as u64;
            let groups = u32::try_from(groups).map_err(|_| too_many(groups))?;
            let p = gpu.uniform("conv params", &params);
            let kernel = if *uniform {
                &CONV2D_COLANES_UNIFORM_KERNEL
            } else {
                &CONV2D_COLANES_STORAGE_KERNEL
            };
            dispatch_groups(
                gpu,
                encoder,
                kernel,
                "conv2d_colanes_forward",
                &refs(&buffers(weights, &p)),
                groups,
            );
        }
        _ => {
            params.weight_channels = conv.out_channels.div_ceil(4) * 4;
            params.co_blocks = conv.out_channels.div_ceil(4);
            let groups = pixels.div_ceil(64) * params.co_blocks as u64;
            let groups = u32::try_from(groups).map_err(|_| too_many(groups))?;
            let p = gpu.uniform("conv params", &params);
            dispatch_groups(
                gpu,
                encoder,
                &CONV2D_KERNEL,
                "conv2d_forward",
                &refs(&buffers(&conv.weights, &p)),
                groups,
            );
        }
    }
    Ok(y)
}

fn refs(b: &[wgpu::Buffer; 5]) -> [&wgpu::Buffer; 5] {
    [&b[0], &b[1], &b[2], &b[3], &b[4]]
}

/// `Gpu::dispatch` for kernels indexed by workgroup (`wid.x + wid.y * nwg.x`): asks for
/// exactly `groups` workgroups, split over 2D above 65,535.
fn dispatch_groups(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    kernel: &Kernel,
    entry: &'static str,
    bindings: &[&wgpu::Buffer],
    groups: u32,
) {
    // Gpu::dispatch rounds invocations up to whole workgroups and splits them over 2D as
    // `gpu::grid_2d` does; the kernels skip the groups past the end.
    gpu.dispatch(
        encoder,
        kernel,
        entry,
        bindings,
        groups.saturating_mul(kernel.workgroup_size),
    );
}
