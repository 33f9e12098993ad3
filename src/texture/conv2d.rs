//! Convolutions on the GPU (`shaders/texture/conv2d*.wgsl`, `depthwise_conv2d.wgsl`): dense
//! k x k (1, 3, 9) and depthwise convs at stride 1 or 2, with nearest x2 upsampling and
//! reflect / zero / TF-"SAME" padding folded into the reads, and bias + activation fused. The
//! CPU reference is `reference::style::conv_layer_forward` without the norm.
//!
//! Dense convs dominate the style network's cost and come in three variants (`ConvVariant`),
//! each forced against the reference in tests/style_kernels.rs: `Tiled` (portable, for GPUs
//! and SwiftShader's 4-lane subgroups), `CoLanes` (8 lanes = 8 output channels, one generic
//! kernel) and `CoLanesUnrolled` (the same scheme generated per kernel size and stride by
//! `conv2d_colanes_unrolled`, chosen on CPU devices). What made the unrolled one fast on
//! lavapipe, measured interleaved in one process on the transformer's real layers:
//! - every private-array index a literal (a loop-variable index compiles to per-lane gathers
//!   and scatters): 2.3-3x on 3x3 layers;
//! - vec4 input loads when Cin is a multiple of 4 (a quarter of the storage loads): 15-30%;
//! - Cin <= 3 (RGB) loaded flat, 3 channels x 8/3 columns per load, FMAs of lanes past Cin
//!   skipped: the first 9x9 layer about 8x in all;
//! - Cout <= 4: lanes 4-7 take a second 16-column half of the tile: 1.2x on the last 9x9;
//! - nearest x2 + 3x3 (pad 1) as four 2x2 convs with summed weights, one per output parity
//!   (4 taps instead of 9): 1.8-2x on the expand layers.
//!
//! - each input row loaded once per tile and chunk (the 3x3 quad entries feed every output
//!   row a row reaches; the 9x9 RGB entry slides its rows down one per ky): 10-25%;
//! - `..p2_` entries, two 8-channel blocks per lane when Cout is a multiple of 16: 5-15%;
//! - the 3x3 stride-1 pair entry (`..p2w_`, the residual convs) with Winograd F(2, 3) along y:
//!   12 FMAs per 2 outputs and tap column instead of 18, the 4 transformed rows made in the
//!   lanes from the loaded rows, the transformed taps from the same weights: 4.1 -> 3.3 ms;
//! - the last 9x9 (Cin 4-8, Cout <= 3) with lanes = input channels (`conv2d_cilanes_*`, dense
//!   weights, the lanes summed 8 outputs at a time by a butterfly of constant broadcasts): 2x;
//! - stores as quads: 4 pixels x 8 channels transposed into one vec4 per lane (entries of
//!   outputs a multiple of 4 or 16 channels): 10-16% on the layers writing 384^2 maps;
//! - FMAs as outer products per (input channel, column) in the 9x9 RGB, stride-2 pair and
//!   residual entries: 7-13%;
//! - 1x1 at stride 1 (the predictor's expand and project layers) on flat tiles of 32 pixels
//!   of the map taken as one row (`conv2d_colanes_k1s1v4f[p2]`), outer products and quad
//!   stores: the predictor's 1x1s 75 -> 30 ms (16-column tiles left half of an 8 x 8 map idle);
//! - depthwise 3x3 on channel quads with 8 lanes = 8 quads (`depthwise_colanes_k3s*`), each
//!   input row loaded once per tile: 2-3x the strip kernel;
//! - `..nr_` twins that apply the producer's norm + ReLU as they load
//!   (`conv2d_forward_normed`), so that norm's apply pass is skipped;
//! - the residual, x2 + 3x3 and lanes-are-input-channels entries also write each tile's norm
//!   statistics (`conv2d_forward_stats`, `TileStats`), so the norm after them skips its
//!   statistics pass.
//!
//! Transformer 384^2 forward on lavapipe (`stylenet bench --preset style`, 2 cores): 59-61 ms,
//! onnxruntime (f32, 2 threads) 33-33.5 ms in the same command (1.78-1.83x); 1024^2 407 ms vs
//! 262 ms (1.55x). docs/performance.md has the per-pass figures and what measured no faster.

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::reference::style::conv_output_len;
use crate::texture::conv2d_colanes_unrolled::{self as unrolled, Entry};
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

/// Every kernel this module dispatches (a test checks them against their WGSL), the unrolled
/// co-lanes entries' included (each is generated here, with either weights binding).
pub fn kernels() -> Vec<&'static Kernel> {
    let mut kernels: Vec<&'static Kernel> = vec![
        &CONV2D_KERNEL,
        &DEPTHWISE_CONV2D_KERNEL,
        &DEPTHWISE_CONV2D_STRIP_KERNEL,
        &CONV2D_COLANES_UNIFORM_KERNEL,
        &CONV2D_COLANES_STORAGE_KERNEL,
    ];
    for entry in unrolled::entries() {
        kernels.extend([entry.kernel(true), entry.kernel(false)]);
    }
    kernels
}

/// The unrolled co-lanes entry for a dense layer shape: a `c3` entry serves inputs of at most
/// 3 channels (lanes past them skip their FMAs), an `o4` entry outputs of at most 4 (two
/// 16-column halves on lanes 0-3 and 4-7), a `p2` entry outputs of a multiple of 16 (two
/// 8-channel blocks per lane: every load and broadcast feeds twice the FMAs).
pub fn colanes_unrolled_entry(kernel: u32, stride: u32, cin: u32, cout: u32) -> Option<&'static Entry> {
    // vec4 input loads need whole quads of channels.
    let v4 = cin.is_multiple_of(4);
    Some(match (kernel, stride, cin <= 3, cout <= 4, v4) {
        (1, 1, _, _, false) => &unrolled::K1S1,
        (1, 1, _, _, true) => &unrolled::K1S1V4,
        (3, 1, _, _, false) => &unrolled::K3S1,
        (3, 1, _, _, true) if cout.is_multiple_of(16) => &unrolled::K3S1V4P2W,
        (3, 1, _, _, true) => &unrolled::K3S1V4,
        (3, 2, true, _, _) => &unrolled::K3S2C3,
        (3, 2, false, _, false) => &unrolled::K3S2,
        (3, 2, false, _, true) if cout.is_multiple_of(16) => &unrolled::K3S2V4P2,
        (3, 2, false, _, true) => &unrolled::K3S2V4,
        // The RGB entry stores quads: outputs of a multiple of 4 channels.
        (9, 1, true, _, _) if cout.is_multiple_of(4) => &unrolled::K9S1C3,
        (9, 1, true, _, _) => &unrolled::K9S1,
        (9, 1, false, true, false) => &unrolled::K9S1O4,
        (9, 1, false, true, true) => &unrolled::K9S1O4V4,
        (9, 1, false, false, false) => &unrolled::K9S1,
        (9, 1, false, false, true) => &unrolled::K9S1V4,
        _ => return None,
    })
}

/// The flat 1x1 entry for a layer: 1x1, stride 1, no padding or upsampling, input quads and
/// outputs of a multiple of 4 channels (stored as quads), two 8-channel blocks per lane for
/// outputs of a multiple of 16 (all of the predictor's but the 24- and 100-channel ones).
pub fn flat_1x1_entry(conv: &GpuConv) -> Option<&'static Entry> {
    let p = conv.pad;
    let fits = conv.kernel == 1
        && conv.stride == 1
        && !conv.upsample_before
        && (p.top, p.left, p.bottom, p.right) == (0, 0, 0, 0)
        && conv.in_channels.is_multiple_of(4)
        && conv.out_channels.is_multiple_of(4);
    match (fits, conv.out_channels.is_multiple_of(16)) {
        (false, _) => None,
        (true, true) => Some(&unrolled::K1S1V4FP2),
        (true, false) => Some(&unrolled::K1S1V4F),
    }
}

/// Whether the lanes-are-input-channels entry serves a layer: 9x9, stride 1, at most 8 input
/// channels (one per lane of lavapipe's 8-lane subgroups) and at most 3 outputs, where co-lanes
/// would leave most lanes idle (the transformer's last layer, 8 -> 3).
pub fn cilanes_fits(kernel: u32, stride: u32, cin: u32, cout: u32) -> bool {
    kernel == 9 && stride == 1 && (4..=8).contains(&cin) && cout <= 3
}

/// `TH`, `TW` in conv2d_colanes.wgsl: the output pixel tile of one 8-lane workgroup.
pub const COLANES_TILE: [u32; 2] = [8, 16];
/// `ROW` in conv2d_colanes.wgsl: the longest padded input row a tile reads.
const COLANES_ROW: u32 = 40;
/// The uniform weights binding: `array<vec4<f32>, 4096>`, WebGPU's 64 KiB uniform limit.
const COLANES_UNIFORM_BYTES: u64 = 65_536;

crate::gpu_struct! {
    /// Mirrors `ConvParams` in conv_common.wgsl (tests/kernel_registry.rs checks it field by field).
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
        /// input: 1 makes the entries with a `stats_out` binding write each tile's norm statistics
        pub stats: u32,
        pub _pad: [u32; 3],
    }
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
    /// Co-lanes with the (chunk, ky) step unrolled per kernel size and stride
    /// (`conv2d_colanes_unrolled`, generated WGSL) so the register tile is indexed by
    /// literals; shapes without an unrolled entry run `CoLanes`. Native builds only.
    CoLanesUnrolled,
}

impl ConvVariant {
    pub const ALL: [ConvVariant; 3] = [
        ConvVariant::Tiled,
        ConvVariant::CoLanes,
        ConvVariant::CoLanesUnrolled,
    ];

    /// Whether `gpu` can run it: co-lanes needs subgroups of at least 8 lanes (one 8-lane
    /// workgroup must be one subgroup; SwiftShader's 4 is not).
    pub fn available(self, gpu: &Gpu) -> bool {
        match self {
            ConvVariant::Tiled => true,
            ConvVariant::CoLanes => gpu.caps.subgroups && gpu.info.subgroup_min_size >= 8,
            // Native only (see `conv2d_colanes_unrolled`).
            ConvVariant::CoLanesUnrolled => {
                !cfg!(target_arch = "wasm32") && gpu.caps.subgroups && gpu.info.subgroup_min_size >= 8
            }
        }
    }

    /// From capabilities, never the adapter's name: co-lanes on CPU devices (where it was
    /// measured faster), tiled elsewhere until co-lanes is timed on GPUs (an 8-invocation
    /// workgroup leaves most of a GPU's lanes idle).
    pub fn best(gpu: &Gpu) -> ConvVariant {
        let cpu = gpu.info.device_type == wgpu::DeviceType::Cpu;
        if cpu && ConvVariant::CoLanesUnrolled.available(gpu) {
            ConvVariant::CoLanesUnrolled
        } else if cpu && ConvVariant::CoLanes.available(gpu) {
            ConvVariant::CoLanes
        } else {
            ConvVariant::Tiled
        }
    }

    /// For a network run only a few times in a process (one stylization, no fine-tuning):
    /// `best`, but the generic co-lanes kernels instead of the unrolled entries, whose compile
    /// costs more than they save in a few passes. `stylize-texture` at 384^2 on lavapipe, the
    /// same minutes: 10.0-10.6 s against 64-68 s with `MESA_SHADER_CACHE_DISABLE=true`, 2.8-3.0 s
    /// against 16-18 s with Mesa's cache warm, peak RSS 288 against 780 MB; the demo's whole
    /// stylize, 20 fine-tuning steps, still favours the unrolled entries (41.8 s against 64.4 s).
    pub fn best_for_few_passes(gpu: &Gpu) -> ConvVariant {
        match ConvVariant::best(gpu) {
            ConvVariant::CoLanesUnrolled => ConvVariant::CoLanes,
            v => v,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            ConvVariant::Tiled => "tiled",
            ConvVariant::CoLanes => "colanes",
            ConvVariant::CoLanesUnrolled => "colanes-unrolled",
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
    /// Nearest x2 + 3x3 with pad 1 on input quads and outputs of a multiple of 4 channels
    /// (stored as quads) only: the 4 output phases' 2x2 summed
    /// weights, [blocks, 4 phases, 4 taps, ceil(Cin / 8), 8, 8] (conv2d_colanes_up3v4).
    colanes_up: Option<(wgpu::Buffer, bool)>,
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
        let colanes = colanes_buffer(gpu, &label("weight.colanes"), colanes)?;
        let p = layer.pad;
        let up = layer.upsample_before
            && k == 3
            && layer.stride == 1
            && cin.is_multiple_of(4)
            && cout.is_multiple_of(4)
            && (p.top, p.left, p.bottom, p.right) == (1, 1, 1, 1);
        let colanes_up = if up {
            // Output row 2i + a reads upsampled rows 2i + a - 1 + ky, i.e. physical rows
            // i + a - 1 + t with t = 0 for ky in TAPS[a][0], t = 1 for ky in TAPS[a][1].
            const TAPS: [[&[usize]; 2]; 2] = [[&[0], &[1, 2]], [&[0, 1], &[2]]];
            let mut packed = vec![0f32; blocks * 16 * chunks * 64];
            for (a, b, t, u) in (0..16).map(|i| (i >> 3, (i >> 2) & 1, (i >> 1) & 1, i & 1)) {
                let tap = (a * 2 + b) * 4 + t * 2 + u;
                for &ky in TAPS[a][t] {
                    for &kx in TAPS[b][u] {
                        for ci in 0..cin {
                            for co in 0..cout {
                                let dst = (((co / 8 * 16 + tap) * chunks + ci / 8) * 8 + co % 8) * 8 + ci % 8;
                                packed[dst] += layer.weight[((ky * 3 + kx) * cin + ci) * cout + co];
                            }
                        }
                    }
                }
            }
            Some(colanes_buffer(gpu, &label("weight.colanes_up"), packed)?)
        } else {
            None
        };
        let weights = gpu.storage(&label("weight"), &tiled)?;
        let mut conv = Self::with_buffers(layer, bias, weights, Some(colanes));
        conv.colanes_up = colanes_up;
        Ok(conv)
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
            colanes_up: None,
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

/// Co-lanes weights in a uniform buffer of exactly 64 KiB (`conv2d_colanes_uniform.wgsl`) when
/// they fit, else storage; (buffer, uniform).
fn colanes_buffer(gpu: &Gpu, label: &str, mut packed: Vec<f32>) -> Result<(wgpu::Buffer, bool), GpuError> {
    if packed.len() as u64 * 4 <= COLANES_UNIFORM_BYTES {
        packed.resize(COLANES_UNIFORM_BYTES as usize / 4, 0.0);
        let buffer = gpu.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: COLANES_UNIFORM_BYTES,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        gpu.queue.write_buffer(&buffer, 0, bytemuck::cast_slice(&packed));
        Ok((buffer, true))
    } else {
        Ok((gpu.storage(label, &packed)?, false))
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
/// Depthwise layers run the strip kernel, or with `CoLanesUnrolled` and channel quads the
/// 8-lane depthwise entries; a variant the device lacks falls back to `Tiled`. `activation` is the layer's own, or `None` when a norm follows.
pub fn conv2d_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    conv: &GpuConv,
    x: &GpuMap,
    activation: Activation,
    variant: ConvVariant,
) -> Result<GpuMap, GpuError> {
    conv2d_record(gpu, encoder, conv, x, activation, variant, None, false, None).map(|(y, _)| y)
}

/// Whether `conv2d_forward_normed` can run `conv` with `variant` on `gpu`: the unrolled
/// co-lanes entries with a `..nr_` twin (the transformer's residual conv2, expand2, expand3).
pub fn folds_norm(gpu: &Gpu, conv: &GpuConv, variant: ConvVariant) -> bool {
    if variant != ConvVariant::CoLanesUnrolled || !variant.available(gpu) || conv.depthwise {
        return false;
    }
    let (k, s, cin, cout) = (conv.kernel, conv.stride, conv.in_channels, conv.out_channels);
    // The layers conv2d_record runs on an entry that has a `..nr_` twin.
    let p2 = || {
        conv.colanes.is_some()
            && colanes_unrolled_entry(k, s, cin, cout).is_some_and(|e| e.normed().is_some())
    };
    conv.colanes_up.is_some() || (!conv.upsample_before && (cilanes_fits(k, s, cin, cout) || p2()))
}

/// `conv2d_forward` of `max(x * scale + shift, 0)`: the producer's instance norm and ReLU
/// applied as the conv loads `x` (`pre`: its [C] (scale, shift) pairs from
/// `instance_norm::instance_norm_scale_shift`), so the norm's apply pass, a read and a write
/// of the whole map, is skipped. Only where `folds_norm` says so.
pub fn conv2d_forward_normed(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    conv: &GpuConv,
    x: &GpuMap,
    pre: &wgpu::Buffer,
    activation: Activation,
    variant: ConvVariant,
) -> Result<GpuMap, GpuError> {
    check_pre(gpu, conv, x, pre, variant)?;
    conv2d_record(gpu, encoder, conv, x, activation, variant, Some(pre), false, None).map(|(y, _)| y)
}

/// That `conv2d_forward_normed` can apply `pre` to `x` for `conv`.
fn check_pre(
    gpu: &Gpu,
    conv: &GpuConv,
    x: &GpuMap,
    pre: &wgpu::Buffer,
    variant: ConvVariant,
) -> Result<(), GpuError> {
    if !folds_norm(gpu, conv, variant) {
        return Err(GpuError::Limit(format!(
            "conv '{}' has no entry that applies the input's norm",
            conv.name
        )));
    }
    if pre.size() < x.channels as u64 * 8 {
        return Err(GpuError::Limit(format!(
            "conv '{}': {} bytes of norm scale and shift for {} channels",
            conv.name,
            pre.size(),
            x.channels
        )));
    }
    Ok(())
}

/// Per-tile instance-norm statistics of a conv's output, written by the conv itself
/// (`conv2d_forward_stats`): [tiles, C] of (mean, M2, n, 0) for
/// `instance_norm::instance_norm_forward_tiles`, which combines them in tile order.
pub struct TileStats {
    pub buffer: wgpu::Buffer,
    pub tiles: u32,
}

/// `conv2d_forward`, or `conv2d_forward_normed` with `pre`, with two options: `stats` also
/// returns the per-tile statistics of the output when the layer runs on an entry that writes
/// them (the unrolled residual, x2 + 3x3 and lanes-are-input-channels entries: every conv of
/// the transformer that a norm follows), so that norm skips its statistics pass, a read of
/// the whole map (`None` on other entries); `out` is written instead of a new map (its shape
/// must be the output's), so a caller that runs the same shapes again skips the allocation and
/// the zero fill wgpu gives every new buffer before its first use.
#[allow(clippy::too_many_arguments)]
pub fn conv2d_forward_stats(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    conv: &GpuConv,
    x: &GpuMap,
    pre: Option<&wgpu::Buffer>,
    activation: Activation,
    variant: ConvVariant,
    stats: bool,
    out: Option<GpuMap>,
) -> Result<(GpuMap, Option<TileStats>), GpuError> {
    if let Some(pre) = pre {
        check_pre(gpu, conv, x, pre, variant)?;
    }
    conv2d_record(gpu, encoder, conv, x, activation, variant, pre, stats, out)
}

#[allow(clippy::too_many_arguments)]
fn conv2d_record(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    conv: &GpuConv,
    x: &GpuMap,
    activation: Activation,
    variant: ConvVariant,
    pre: Option<&wgpu::Buffer>,
    want_stats: bool,
    out: Option<GpuMap>,
) -> Result<(GpuMap, Option<TileStats>), GpuError> {
    if x.channels != conv.in_channels {
        return Err(GpuError::Limit(format!(
            "conv '{}' takes {} channels, the input has {}",
            conv.name, conv.in_channels, x.channels
        )));
    }
    let (oh, ow) = conv.output_size(x.height, x.width)?;
    let y = match out {
        Some(y) if (y.height, y.width, y.channels) == (oh, ow, conv.out_channels) => y,
        Some(y) => {
            return Err(GpuError::Limit(format!(
                "conv '{}': output {}x{}x{} into a {}x{}x{} map",
                conv.name, oh, ow, conv.out_channels, y.height, y.width, y.channels
            )))
        }
        None => GpuMap::zeroed(gpu, &conv.name, oh, ow, conv.out_channels)?,
    };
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
    let mut stats = None;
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
        let quads = conv.out_channels.is_multiple_of(4) && conv.kernel == 3;
        if variant == ConvVariant::CoLanesUnrolled && quads {
            // 8 lanes = 8 channel quads over the entry's output tiles: depthwise_colanes_k3s*.
            let entry = if conv.stride == 1 {
                &unrolled::DEPTHWISE_K3S1
            } else {
                &unrolled::DEPTHWISE_K3S2
            };
            let [th, tw] = entry.tile();
            params.tiles_x = ow.div_ceil(tw);
            params.co_blocks = (conv.out_channels / 4).div_ceil(8);
            let groups = params.tiles_x as u64 * oh.div_ceil(th) as u64 * params.co_blocks as u64;
            let groups = u32::try_from(groups).map_err(|_| too_many(groups))?;
            let p = gpu.uniform("conv params", &params);
            dispatch_groups(
                gpu,
                encoder,
                entry.kernel(false),
                entry.name,
                &refs(&buffers(&conv.weights, &p)),
                groups,
            );
            return Ok((y, None));
        }
        let p = gpu.uniform("conv params", &params);
        let b = buffers(&conv.weights, &p);
        if quads {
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
        return Ok((y, None));
    }
    let unrolled = match variant {
        ConvVariant::CoLanesUnrolled => {
            colanes_unrolled_entry(conv.kernel, conv.stride, conv.in_channels, conv.out_channels)
        }
        _ => None,
    };
    match (variant, &conv.colanes) {
        (ConvVariant::CoLanesUnrolled, _)
            if cilanes_fits(conv.kernel, conv.stride, conv.in_channels, conv.out_channels)
                && !conv.upsample_before =>
        {
            // Lanes = input channels over the dense [k, k, Cin, 4] weights (conv2d_cilanes_*).
            // Eight channels load as two quads per pixel, moved into the lanes by shuffles.
            let entry = if conv.in_channels == 8 {
                &unrolled::CILANES_K9S1O3V4
            } else {
                &unrolled::CILANES_K9S1O3
            };
            let [th, tw] = entry.tile();
            params.weight_channels = 4;
            params.tiles_x = ow.div_ceil(tw);
            params.co_blocks = 1;
            let groups = params.tiles_x as u64 * oh.div_ceil(th) as u64;
            let groups = u32::try_from(groups).map_err(|_| too_many(groups))?;
            let st = stats_for(gpu, &mut params, entry, want_stats, groups, conv.out_channels)?;
            let p = gpu.uniform("conv params", &params);
            let b = buffers(&conv.weights, &p);
            dispatch_unrolled(gpu, encoder, entry, false, &b, pre, st.0.as_ref(), groups);
            stats = st.1;
        }
        (ConvVariant::CoLanesUnrolled, _) if conv.colanes_up.is_some() => {
            let (weights, uniform) = conv.colanes_up.as_ref().expect("checked");
            // Tiles of `th` x 16 physical input pixels (2 th x 32 outputs).
            let entry = &unrolled::UP3V4;
            let [th, tw] = entry.tile();
            params.weight_channels = conv.out_channels.div_ceil(8) * 8;
            params.tiles_x = x.width.div_ceil(tw);
            params.co_blocks = conv.out_channels.div_ceil(entry.block());
            let groups = params.tiles_x as u64 * x.height.div_ceil(th) as u64 * params.co_blocks as u64;
            let groups = u32::try_from(groups).map_err(|_| too_many(groups))?;
            let tiles = groups / params.co_blocks;
            let st = stats_for(gpu, &mut params, entry, want_stats, tiles, conv.out_channels)?;
            let p = gpu.uniform("conv params", &params);
            let b = buffers(weights, &p);
            dispatch_unrolled(gpu, encoder, entry, *uniform, &b, pre, st.0.as_ref(), groups);
            stats = st.1;
        }
        (ConvVariant::CoLanesUnrolled, Some((weights, uniform))) if flat_1x1_entry(conv).is_some() => {
            // The map as one row of H x W pixels, `tw` per tile: conv2d_colanes_k1s1v4f*.
            let entry = flat_1x1_entry(conv).expect("checked");
            let [_, tw] = entry.tile();
            params.weight_channels = conv.out_channels.div_ceil(8) * 8;
            params.tiles_x = u32::try_from(pixels.div_ceil(tw as u64)).map_err(|_| too_many(pixels))?;
            params.co_blocks = conv.out_channels.div_ceil(entry.block());
            let groups = params.tiles_x as u64 * params.co_blocks as u64;
            let groups = u32::try_from(groups).map_err(|_| too_many(groups))?;
            let p = gpu.uniform("conv params", &params);
            let b = buffers(weights, &p);
            dispatch_unrolled(gpu, encoder, entry, *uniform, &b, pre, None, groups);
        }
        (ConvVariant::CoLanes | ConvVariant::CoLanesUnrolled, Some((weights, uniform))) => {
            let [th, tw] = unrolled.map_or(COLANES_TILE, |e| e.tile());
            // The generic shader's row buffer holds stride * (TW - 1) + k values.
            debug_assert!(unrolled.is_some() || conv.stride * (tw - 1) + conv.kernel <= COLANES_ROW);
            params.weight_channels = conv.out_channels.div_ceil(8) * 8;
            params.tiles_x = ow.div_ceil(tw);
            params.co_blocks = conv.out_channels.div_ceil(unrolled.map_or(8, |e| e.block()));
            let groups = params.tiles_x as u64 * oh.div_ceil(th) as u64 * params.co_blocks as u64;
            let groups = u32::try_from(groups).map_err(|_| too_many(groups))?;
            match unrolled {
                Some(entry) => {
                    let tiles = groups / params.co_blocks;
                    let st = stats_for(gpu, &mut params, entry, want_stats, tiles, conv.out_channels)?;
                    let p = gpu.uniform("conv params", &params);
                    let b = buffers(weights, &p);
                    dispatch_unrolled(gpu, encoder, entry, *uniform, &b, pre, st.0.as_ref(), groups);
                    stats = st.1;
                }
                None => {
                    let p = gpu.uniform("conv params", &params);
                    let kernel = if *uniform {
                        &CONV2D_COLANES_UNIFORM_KERNEL
                    } else {
                        &CONV2D_COLANES_STORAGE_KERNEL
                    };
                    let b = buffers(weights, &p);
                    dispatch_groups(gpu, encoder, kernel, "conv2d_colanes_forward", &refs(&b), groups);
                }
            }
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
    Ok((y, stats))
}

/// The `stats_out` binding of `entry`, `None` when it has none (`Entry::writes_stats`):
/// [tiles, C] vec4 with `params.stats` 1 when the caller wants the statistics (also
/// returned), else a 16-byte stand-in the entry does not write (stats 0).
fn stats_for(
    gpu: &Gpu,
    params: &mut ConvParams,
    entry: &Entry,
    want: bool,
    tiles: u32,
    channels: u32,
) -> Result<(Option<wgpu::Buffer>, Option<TileStats>), GpuError> {
    if !entry.writes_stats() {
        return Ok((None, None));
    }
    if !want {
        return Ok((Some(gpu.storage_zeroed("no tile stats", 16)?), None));
    }
    params.stats = 1;
    let buffer = gpu.storage_zeroed("tile stats", tiles as u64 * channels as u64 * 16)?;
    Ok((Some(buffer.clone()), Some(TileStats { buffer, tiles })))
}

fn refs(b: &[wgpu::Buffer; 5]) -> [&wgpu::Buffer; 5] {
    [&b[0], &b[1], &b[2], &b[3], &b[4]]
}

/// Records `groups` workgroups of an unrolled entry, its weights binding `uniform` or
/// storage: the five buffers, `stats` (binding 6, `stats_out`) for an entry that has it, and
/// with the input's norm (`pre`, binding 5) the entry's `..nr_` twin instead (`folds_norm`
/// has checked there is one).
#[allow(clippy::too_many_arguments)]
fn dispatch_unrolled(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    entry: &'static Entry,
    uniform: bool,
    b: &[wgpu::Buffer; 5],
    pre: Option<&wgpu::Buffer>,
    stats: Option<&wgpu::Buffer>,
    groups: u32,
) {
    let mut bindings: Vec<(u32, &wgpu::Buffer)> = refs(b)
        .into_iter()
        .enumerate()
        .map(|(i, b)| (i as u32, b))
        .collect();
    bindings.extend(stats.map(|s| (6, s)));
    let entry = match pre {
        None => entry,
        Some(pre) => {
            bindings.push((5, pre));
            entry
                .normed()
                .unwrap_or_else(|| unreachable!("folds_norm admitted {}", entry.name))
        }
    };
    dispatch_numbered(gpu, encoder, entry.kernel(uniform), entry.name, &bindings, groups);
}

/// `dispatch_groups` with each buffer bound to the @binding number paired with it.
fn dispatch_numbered(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    kernel: &Kernel,
    entry: &'static str,
    bindings: &[(u32, &wgpu::Buffer)],
    groups: u32,
) {
    gpu.dispatch_numbered(
        encoder,
        kernel,
        entry,
        bindings,
        groups.saturating_mul(kernel.workgroup_size),
    );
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
