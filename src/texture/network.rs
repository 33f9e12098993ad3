//! The style predictor and transformer forward on the GPU: the weights uploaded once
//! (`GpuStyleNet::upload`), then each network recorded into the caller's encoder from the op
//! kernels (conv2d, instance_norm, pool). The CPU reference is
//! `reference::style::network_forward`; tests/style_gpu.rs checks both against onnxruntime.

use crate::gpu::{Gpu, GpuError};
use crate::texture::conv2d::{conv2d_forward_stats, folds_norm, ConvVariant, GpuConv};
use crate::texture::gpu_map::GpuMap;
use crate::texture::instance_norm::{instance_norm_forward_tiles, instance_norm_scale_shift, GpuNorm};
use crate::texture::pool::{global_average_pool_forward, residual_add_forward};
use crate::texture::weights::{Activation, Layer, StyleNetwork, StyleWeights};

/// One layer on the GPU, in execution order. Unboxed for the reason `weights::Layer` is.
#[allow(clippy::large_enum_variant)]
pub enum GpuLayer {
    Conv {
        conv: GpuConv,
        norm: Option<GpuNorm>,
        activation: Activation,
        /// The layer whose input is added to this layer's output.
        residual_from: Option<usize>,
    },
    GlobalAveragePool,
}

pub struct GpuNetwork {
    pub name: String,
    pub style_dim: u32,
    pub input_channels: u32,
    pub layers: Vec<GpuLayer>,
    /// Each layer's output map of the last forward without taps, but the last layer's (which
    /// the caller keeps), written again by the next forward of the same shapes: a new buffer
    /// costs a zero fill before its first use (wgpu's), about 4 ms of a 384^2 transformer
    /// forward on lavapipe. At most `SCRATCH_BYTES` in all.
    scratch: std::sync::Mutex<Vec<Option<GpuMap>>>,
}

/// The most intermediate maps a network keeps for its next forward (`GpuNetwork::scratch`):
/// a 384^2 transformer forward holds about 29 MB, 1024^2 about 200 MB.
const SCRATCH_BYTES: u64 = 256 << 20;

impl GpuNetwork {
    pub fn upload(gpu: &Gpu, net: &StyleNetwork) -> Result<GpuNetwork, GpuError> {
        let mut layers = Vec::with_capacity(net.layers.len());
        for layer in &net.layers {
            layers.push(match layer {
                Layer::GlobalAveragePool => GpuLayer::GlobalAveragePool,
                Layer::Conv(c) => GpuLayer::Conv {
                    conv: GpuConv::upload(gpu, c)?,
                    norm: c
                        .norm
                        .as_ref()
                        .map(|n| GpuNorm::upload(gpu, &c.name, n))
                        .transpose()?,
                    activation: c.activation,
                    residual_from: c.residual_from,
                },
            });
        }
        Ok(GpuNetwork {
            name: net.name.clone(),
            style_dim: net.style_dim as u32,
            input_channels: net.input_channels as u32,
            scratch: std::sync::Mutex::new(Vec::new()),
            layers,
        })
    }

    pub fn convs(&self) -> impl Iterator<Item = &GpuConv> {
        self.layers.iter().filter_map(|l| match l {
            GpuLayer::Conv { conv, .. } => Some(conv),
            GpuLayer::GlobalAveragePool => None,
        })
    }

    /// Records every layer on `x`; `taps`, when given, receives each conv layer's output
    /// (after its norm, activation and residual), named as in the weight file.
    pub fn forward(
        &self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        x: &GpuMap,
        code: Option<&wgpu::Buffer>,
        variant: ConvVariant,
        mut taps: Option<&mut Vec<(String, GpuMap)>>,
    ) -> Result<GpuMap, GpuError> {
        if x.channels != self.input_channels {
            return Err(GpuError::Limit(format!(
                "{}: input has {} channels, the network takes {}",
                self.name, x.channels, self.input_channels
            )));
        }
        let kept: std::collections::HashSet<usize> = self
            .layers
            .iter()
            .filter_map(|l| match l {
                GpuLayer::Conv { residual_from, .. } => *residual_from,
                GpuLayer::GlobalAveragePool => None,
            })
            .collect();
        let mut saved = std::collections::HashMap::new();
        let mut cur = x.clone();
        // The (scale, shift) of a norm + ReLU left for the next conv to apply as it loads
        // `cur` (see `folds_here`).
        let mut pending: Option<wgpu::Buffer> = None;
        let mut scratch = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        scratch.resize(self.layers.len(), None);
        for (i, layer) in self.layers.iter().enumerate() {
            if kept.contains(&i) {
                saved.insert(i, cur.clone());
            }
            cur = match layer {
                GpuLayer::GlobalAveragePool => global_average_pool_forward(gpu, encoder, &cur)?,
                GpuLayer::Conv {
                    conv,
                    norm,
                    activation,
                    residual_from,
                } => {
                    let skip = residual_from.and_then(|j| saved.get(&j));
                    // An intermediate output goes into last forward's map of this layer.
                    let out = if taps.is_none() && i + 1 < self.layers.len() {
                        let (oh, ow) = conv.output_size(cur.height, cur.width)?;
                        scratch_map(gpu, &mut scratch, i, &conv.name, [oh, ow, conv.out_channels])?
                    } else {
                        None
                    };
                    let pre = pending.take();
                    let y = match norm {
                        Some(norm) => {
                            let code = code.ok_or_else(|| {
                                GpuError::Limit(format!("{}: needs a style code", self.name))
                            })?;
                            // The conv writes its output's statistics per tile where its entry
                            // can, so the norm skips its statistics pass.
                            let (y, stats) = conv2d_forward_stats(
                                gpu,
                                encoder,
                                conv,
                                &cur,
                                pre.as_ref(),
                                Activation::None,
                                variant,
                                true,
                                out,
                            )?;
                            if taps.is_none() && self.folds_here(gpu, i, &kept, variant) {
                                pending = Some(instance_norm_scale_shift(
                                    gpu,
                                    encoder,
                                    norm,
                                    &y,
                                    code,
                                    stats.as_ref(),
                                )?);
                            } else {
                                instance_norm_forward_tiles(
                                    gpu,
                                    encoder,
                                    norm,
                                    &y,
                                    code,
                                    stats.as_ref(),
                                    *activation,
                                    skip,
                                )?;
                            }
                            y
                        }
                        None => {
                            let (y, _) = conv2d_forward_stats(
                                gpu,
                                encoder,
                                conv,
                                &cur,
                                pre.as_ref(),
                                *activation,
                                variant,
                                false,
                                out,
                            )?;
                            if let Some(skip) = skip {
                                residual_add_forward(gpu, encoder, &y, skip)?;
                            }
                            y
                        }
                    };
                    if let Some(t) = taps.as_deref_mut() {
                        t.push((conv.name.clone(), y.clone()));
                    }
                    y
                }
            };
        }
        Ok(cur)
    }
}

/// Layer `i`'s kept output map of shape `[h, w, c]`: last forward's when it has that shape,
/// else a new one, kept while the network's maps stay under `SCRATCH_BYTES` (`None` past it:
/// the conv allocates its own).
fn scratch_map(
    gpu: &Gpu,
    scratch: &mut [Option<GpuMap>],
    i: usize,
    name: &str,
    [h, w, c]: [u32; 3],
) -> Result<Option<GpuMap>, GpuError> {
    if let Some(m) = &scratch[i] {
        if (m.height, m.width, m.channels) == (h, w, c) {
            return Ok(Some(m.clone()));
        }
    }
    scratch[i] = None;
    let held: u64 = scratch.iter().flatten().map(|m| m.len() * 4).sum();
    if held + h as u64 * w as u64 * c as u64 * 4 > SCRATCH_BYTES {
        return Ok(None);
    }
    let m = GpuMap::zeroed(gpu, name, h, w, c)?;
    scratch[i] = Some(m.clone());
    Ok(Some(m))
}

impl GpuNetwork {
    /// Whether layer `i`'s norm + ReLU can be left to layer `i + 1`'s conv loads: its output
    /// feeds that conv only (no residual here, not kept as a later residual's source) and
    /// that conv has an entry that applies it (`conv2d::folds_norm`).
    fn folds_here(
        &self,
        gpu: &Gpu,
        i: usize,
        kept: &std::collections::HashSet<usize>,
        variant: ConvVariant,
    ) -> bool {
        let GpuLayer::Conv {
            activation,
            residual_from,
            norm: Some(_),
            ..
        } = &self.layers[i]
        else {
            return false;
        };
        let Some(GpuLayer::Conv { conv: next, .. }) = self.layers.get(i + 1) else {
            return false;
        };
        *activation == Activation::Relu
            && residual_from.is_none()
            && !kept.contains(&(i + 1))
            && folds_norm(gpu, next, variant)
    }
}

/// Both networks on the GPU, and the conv variant they run with.
pub struct GpuStyleNet {
    pub predictor: GpuNetwork,
    pub transformer: GpuNetwork,
    pub variant: ConvVariant,
}

impl GpuStyleNet {
    /// Uploads both networks' weights (once), with the conv variant chosen for `gpu`.
    pub fn upload(gpu: &Gpu, weights: &StyleWeights) -> Result<GpuStyleNet, GpuError> {
        Ok(GpuStyleNet {
            predictor: GpuNetwork::upload(gpu, &weights.predictor)?,
            transformer: GpuNetwork::upload(gpu, &weights.transformer)?,
            variant: ConvVariant::best(gpu),
        })
    }

    /// Style code of a style image: `image` [H, W, 3] RGB in [0, 1], resized to 256^2 by the
    /// caller (the size the predictor was trained at). Returns the code, [style_dim] f32.
    pub fn predict_style(
        &self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        image: &GpuMap,
    ) -> Result<wgpu::Buffer, GpuError> {
        let code = self
            .predictor
            .forward(gpu, encoder, image, None, self.variant, None)?;
        if code.len() != self.transformer.style_dim as u64 {
            return Err(GpuError::Failed(format!(
                "the predictor made {} values on a {}x{} image, the style code has {}",
                code.len(),
                image.height,
                image.width,
                self.transformer.style_dim
            )));
        }
        Ok(code.buffer)
    }

    /// Stylized image: `content` [H, W, 3] RGB in [0, 1] with H and W divisible by 4 (and at
    /// least 8), `code` [style_dim] f32 (from `predict_style`). Returns [H, W, 3] in (0, 1).
    pub fn transform(
        &self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        content: &GpuMap,
        code: &wgpu::Buffer,
    ) -> Result<GpuMap, GpuError> {
        self.transform_with_taps(gpu, encoder, content, code, None)
    }

    /// `transform`, with each conv layer's output pushed to `taps` (for tests).
    pub fn transform_with_taps(
        &self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        content: &GpuMap,
        code: &wgpu::Buffer,
        taps: Option<&mut Vec<(String, GpuMap)>>,
    ) -> Result<GpuMap, GpuError> {
        let (h, w) = (content.height, content.width);
        if h % 4 != 0 || w % 4 != 0 || h < 8 || w < 8 {
            return Err(GpuError::Limit(format!(
                "transformer input is {h}x{w}; sides must be divisible by 4 and at least 8"
            )));
        }
        self.transformer
            .forward(gpu, encoder, content, Some(code), self.variant, taps)
    }
}
