//! Conditional instance norm on the GPU (`shaders/texture/instance_norm.wgsl`):
//! `y = act((x - mean) * gamma / sqrt(var + eps) + beta) [+ skip]`, in place, statistics per
//! channel over H, W (per block of pixels, blocks combined by Chan's formula; every sum in a
//! fixed order: deterministic), gamma and beta projected from the
//! style code on the GPU (so a code made by the predictor never leaves it). The CPU reference
//! is `reference::style::conditional_instance_norm_forward` (+ `style_projection_forward`).
//!
//! Statistics run per block of up to 64 blocks of at least 2048 pixels (`stat_blocks`, by shape
//! only), so a 3- or 8-channel map at 384^2 fills every core (before: one workgroup per channel
//! or quad, one core idle at 3 channels); one shifted read per block instead of two; C = 3
//! (RGB) and quads read vec4s, and the quad apply loads each scale / shift once per 4 pixels.
//! On lavapipe (2 cores, quiet, load 1.7, `stylenet bench --preset style`, main and this
//! interleaved twice in one session; per-layer figures include a submit and wait each):
//! expand1's norm (192^2 x 16) 2.7-2.8 -> 1.8 ms, expand2's (384^2 x 8) 5.1-5.5 -> 3.3 ms,
//! expand3's (384^2 x 3) 4.0-4.1 -> 1.3 ms, each residual norm (96^2 x 32) 1.6 -> 1.1-1.3 ms;
//! the transformer's 384^2 forward 149-151 -> 137-139 ms, 1024^2 1028-1051 -> 955-964 ms.

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::texture::conv2d::TileStats;
use crate::texture::gpu_map::GpuMap;
use crate::texture::weights::{Activation, ConditionalInstanceNorm};

pub static INSTANCE_NORM_KERNEL: Kernel =
    crate::prefixed_kernel!("texture/instance_norm", 64, ["texture/instance_norm_stats"]);

pub fn kernels() -> [&'static Kernel; 1] {
    [&INSTANCE_NORM_KERNEL]
}

crate::gpu_struct! {
    /// Mirrors `NormParams` in instance_norm.wgsl (tests/kernel_registry.rs checks it field by field).
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct NormParams {
        /// input: H * W
        pub pixels: u32,
        /// input: C
        pub channels: u32,
        /// input: D, the style code's length
        pub style_dim: u32,
        /// input: 0 none, 1 relu, 2 relu6, 3 sigmoid
        pub activation: u32,
        /// input: 1 adds the skip map after the activation
        pub has_skip: u32,
        pub epsilon: f32,
        /// input: pixels per statistics block (forward only; the last block may be shorter)
        pub block_pixels: u32,
        /// input: statistics blocks per channel (forward only)
        pub blocks: u32,
    }
}

/// Pixels per statistics block at least: enough work per workgroup to hide its set-up and the
/// tree reduction.
const MIN_BLOCK_PIXELS: u32 = 2048;
/// `APPLY_PIXELS` in instance_norm.wgsl: pixels per invocation of the quad apply entry.
const APPLY_PIXELS: u32 = 4;
/// Statistics blocks per channel at most (a map of 384^2 and more gets this many).
const MAX_BLOCKS: u32 = 64;

/// (pixels per block, blocks) for a map of `pixels` pixels: a multiple of 4 pixels, every block
/// non-empty, at most
/// `MAX_BLOCKS`, at least `MIN_BLOCK_PIXELS` pixels each unless the map is smaller. Depends on
/// the shape only, so every device sums in the same blocks.
pub fn stat_blocks(pixels: u32) -> (u32, u32) {
    let pixels = pixels.max(1);
    let want = pixels.div_ceil(MIN_BLOCK_PIXELS).clamp(1, MAX_BLOCKS);
    // A multiple of 4, so the C = 3 entry's blocks start on whole vec4s.
    let per = pixels.div_ceil(want).next_multiple_of(4);
    (per, pixels.div_ceil(per))
}

/// One norm layer's style projections on the GPU.
pub struct GpuNorm {
    pub channels: u32,
    pub style_dim: u32,
    pub epsilon: f32,
    /// [2 (gamma, beta), D + 1 (weights, then bias), C]
    projection: wgpu::Buffer,
}

impl GpuNorm {
    pub fn upload(gpu: &Gpu, label: &str, norm: &ConditionalInstanceNorm) -> Result<GpuNorm, GpuError> {
        let c = norm.gamma.bias.len();
        let d = norm.gamma.weight.len() / c.max(1);
        let shapes_ok = c > 0
            && norm.gamma.weight.len() == d * c
            && norm.beta.weight.len() == d * c
            && norm.beta.bias.len() == c;
        // Written so a NaN epsilon is refused too.
        if !shapes_ok || norm.epsilon.is_nan() || norm.epsilon <= 0.0 {
            return Err(GpuError::Limit(format!(
                "norm '{label}': projection shapes or epsilon invalid"
            )));
        }
        Ok(GpuNorm {
            channels: c as u32,
            style_dim: d as u32,
            epsilon: norm.epsilon,
            projection: gpu.storage(&format!("{label}.projection"), &pack_projection(norm))?,
        })
    }

    /// The projections, [2 (gamma, beta), D + 1 (weights, then bias), C].
    pub fn projection(&self) -> &wgpu::Buffer {
        &self.projection
    }

    /// Replaces the projections (fine-tuning updates them): `packed` as `pack_projection`.
    pub fn write_projection(&self, gpu: &Gpu, packed: &[f32]) -> Result<(), GpuError> {
        let want = 2 * (self.style_dim as usize + 1) * self.channels as usize;
        if packed.len() != want {
            return Err(GpuError::Limit(format!(
                "projection of {} values, the norm has {want}",
                packed.len()
            )));
        }
        gpu.queue
            .write_buffer(&self.projection, 0, bytemuck::cast_slice(packed));
        Ok(())
    }
}

/// A norm's projections in the GPU layout: [2 (gamma, beta), D + 1 (weights [D, C], then bias
/// [C]), C].
pub fn pack_projection(norm: &ConditionalInstanceNorm) -> Vec<f32> {
    let mut packed = Vec::with_capacity(2 * (norm.gamma.weight.len() + norm.gamma.bias.len()));
    for p in [&norm.gamma, &norm.beta] {
        packed.extend_from_slice(&p.weight);
        packed.extend_from_slice(&p.bias);
    }
    packed
}

/// Records the norm of `x` in place, then `activation`, then `+ skip` when given. `code` is
/// the style code buffer, [D] f32.
pub fn instance_norm_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    norm: &GpuNorm,
    x: &GpuMap,
    code: &wgpu::Buffer,
    activation: Activation,
    skip: Option<&GpuMap>,
) -> Result<(), GpuError> {
    record_norm(gpu, encoder, norm, x, code, None, activation, skip, false).map(|_| ())
}

/// `instance_norm_forward` with the statistics the producing conv wrote per tile, if it did
/// (`conv2d::conv2d_forward_stats`): then no statistics pass over `x`.
#[allow(clippy::too_many_arguments)]
pub fn instance_norm_forward_tiles(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    norm: &GpuNorm,
    x: &GpuMap,
    code: &wgpu::Buffer,
    stats: Option<&TileStats>,
    activation: Activation,
    skip: Option<&GpuMap>,
) -> Result<(), GpuError> {
    record_norm(gpu, encoder, norm, x, code, stats, activation, skip, false).map(|_| ())
}

/// The statistics and projection of the norm of `x` without its apply pass: the [C]
/// (scale, shift) pairs, `y = x * scale + shift` before the activation, for a consumer that
/// applies them as it loads `x` (`conv2d::conv2d_forward_normed`). `x` is left as it is.
/// `stats`: the producing conv's per-tile statistics, if it wrote them.
pub fn instance_norm_scale_shift(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    norm: &GpuNorm,
    x: &GpuMap,
    code: &wgpu::Buffer,
    stats: Option<&TileStats>,
) -> Result<wgpu::Buffer, GpuError> {
    record_norm(gpu, encoder, norm, x, code, stats, Activation::None, None, true)?
        .ok_or_else(|| GpuError::Failed("norm statistics not recorded".into()))
}

#[allow(clippy::too_many_arguments)]
fn record_norm(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    norm: &GpuNorm,
    x: &GpuMap,
    code: &wgpu::Buffer,
    tiles: Option<&TileStats>,
    activation: Activation,
    skip: Option<&GpuMap>,
    skip_apply: bool,
) -> Result<Option<wgpu::Buffer>, GpuError> {
    if let Some(t) = tiles {
        if t.buffer.size() < t.tiles as u64 * x.channels as u64 * 16 {
            return Err(GpuError::Limit(format!(
                "tile statistics of {} bytes for {} tiles of {} channels",
                t.buffer.size(),
                t.tiles,
                x.channels
            )));
        }
    }
    if x.channels != norm.channels {
        return Err(GpuError::Limit(format!(
            "norm over {} channels on a {}-channel map",
            norm.channels, x.channels
        )));
    }
    if code.size() < norm.style_dim as u64 * 4 {
        return Err(GpuError::Limit(format!(
            "style code of {} bytes, the norm needs {} values",
            code.size(),
            norm.style_dim
        )));
    }
    if let Some(s) = skip {
        if (s.height, s.width, s.channels) != (x.height, x.width, x.channels) {
            return Err(GpuError::Limit(format!(
                "residual {}x{}x{} onto a {}x{}x{} map",
                s.height, s.width, s.channels, x.height, x.width, x.channels
            )));
        }
    }
    let pixels = x.height * x.width;
    let (block_pixels, blocks) = stat_blocks(pixels);
    let values =
        u32::try_from(x.len()).map_err(|_| GpuError::Limit(format!("norm over {} values", x.len())))?;
    let params = gpu.uniform(
        "norm params",
        &NormParams {
            pixels,
            channels: x.channels,
            style_dim: norm.style_dim,
            activation: match activation {
                Activation::None => 0,
                Activation::Relu => 1,
                Activation::Relu6 => 2,
                Activation::Sigmoid => 3,
            },
            has_skip: skip.is_some() as u32,
            epsilon: norm.epsilon,
            block_pixels,
            blocks: tiles.map_or(blocks, |t| t.tiles),
        },
    );
    let scale_shift = gpu.storage_zeroed("norm scale_shift", x.channels as u64 * 8)?;
    match tiles {
        Some(t) => gpu.dispatch(
            encoder,
            &INSTANCE_NORM_KERNEL,
            "instance_norm_forward_finish_tiles",
            &[&params, &t.buffer, code, &norm.projection, &scale_shift],
            x.channels,
        ),
        None => {
            let partials = stat_partials_buffer(gpu, x)?;
            record_stat_partials(gpu, encoder, x, &params, &partials);
            gpu.dispatch(
                encoder,
                &INSTANCE_NORM_KERNEL,
                "instance_norm_forward_finish",
                &[&params, &partials, code, &norm.projection, &scale_shift],
                x.channels,
            );
        }
    }
    if skip_apply {
        return Ok(Some(scale_shift));
    }
    // Channel quads take the vec4 entries (a quarter of the loads, the same results).
    let quads = x.channels.is_multiple_of(4);
    // The apply entries: quads take APPLY_PIXELS pixels per invocation, C = 3 (RGB) 4 pixels
    // as 3 vec4s when H * W allows, every other shape one value per invocation.
    let (apply, apply_invocations) = if quads {
        (
            "instance_norm_forward_apply4",
            pixels.div_ceil(APPLY_PIXELS) * (x.channels / 4),
        )
    } else if x.channels == 3 && pixels.is_multiple_of(4) {
        ("instance_norm_forward_apply3", pixels / 4)
    } else {
        ("instance_norm_forward_apply", values)
    };
    // Without a skip the binding still needs a buffer (never read; one vec4 for the quad
    // entry); not the map itself, which is bound writable in the same dispatch.
    let none;
    let skip = match skip {
        Some(s) => &s.buffer,
        None => {
            none = gpu.storage_zeroed("no skip", 16)?;
            &none
        }
    };
    gpu.dispatch(
        encoder,
        &INSTANCE_NORM_KERNEL,
        apply,
        &[&params, &x.buffer, &scale_shift, skip],
        apply_invocations,
    );
    Ok(None)
}

/// A buffer for `record_stat_partials`: [blocks, C] vec2.
pub(crate) fn stat_partials_buffer(gpu: &Gpu, x: &GpuMap) -> Result<wgpu::Buffer, GpuError> {
    let (_, blocks) = stat_blocks(x.height * x.width);
    gpu.storage_zeroed("norm partials", blocks as u64 * x.channels as u64 * 8)
}

/// Records the per-block statistics of `x` into `partials` ([blocks, C] of (mean_b, M2_b)),
/// `params` a `NormParams` with `stat_blocks`' blocks. The backward runs the same to get the
/// forward's statistics bit for bit.
pub(crate) fn record_stat_partials(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    x: &GpuMap,
    params: &wgpu::Buffer,
    partials: &wgpu::Buffer,
) {
    let pixels = x.height * x.width;
    let (_, blocks) = stat_blocks(pixels);
    // (C = 3 takes one workgroup per block for its three channels.)
    let quads = x.channels.is_multiple_of(4);
    let (stats, stat_groups) = if quads {
        ("instance_norm_forward_partials4", x.channels / 4)
    } else if x.channels == 3 && pixels.is_multiple_of(4) {
        ("instance_norm_forward_partials3", 1)
    } else {
        ("instance_norm_forward_partials", x.channels)
    };
    // One workgroup per channel (or quad) and block: the partials entries index them by
    // workgroup. (More than one block needs over 2048
    // pixels, so a map that fits a binding then has under 2^14 channels: no overflow.)
    gpu.dispatch(
        encoder,
        &INSTANCE_NORM_KERNEL,
        stats,
        &[params, &x.buffer, partials],
        blocks * stat_groups * INSTANCE_NORM_KERNEL.workgroup_size,
    );
}
