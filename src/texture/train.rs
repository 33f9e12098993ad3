//! The transformer in training mode on the GPU, for the joint fine-tuning stage (DESIGN 2.3):
//! a forward that keeps what the backward needs (`GpuTransformTape`), and
//! `transform_backward(d_output) -> (dstyle_code, dprojections)`, the gradients of the
//! "transform module" (style code and conditional-norm projections; conv weights frozen).
//! The CPU reference is `reference::style_backward::{style_transform_forward_train,
//! style_transform_backward}`; tests/style_backward_gpu.rs compares the two.
//!
//! Kept per norm layer: its conv's output before the in-place norm (the forward's own kernels
//! run unchanged; the copy is one buffer copy). At 512^2 that is 35 MiB in all, the largest
//! 8 MiB (expand2); at 1024^2, 140 MiB and 32 MiB (`GpuTransformTape::kept_bytes`), so every
//! binding stays under WebGPU's 128 MiB. The largest transient buffer is expand2's padded input
//! gradient, (H + 2)(W + 2) x 16 f32: under 128 MiB up to 1444^2; 2048^2 would need the
//! backward tiled by rows (not done). The backward visits layers from the first norm layer
//! on: earlier layers hold nothing trainable. Measured on lavapipe (2 shared cores, load
//! average 5-7): at 384^2 forward 2.0 s, training forward + backward 4.0 s.

use crate::gpu::{Gpu, GpuError};
use crate::reference::style_backward::ProjectionGrads;
#[cfg(not(target_arch = "wasm32"))]
use crate::reference::style_backward::StyleGrads;
use crate::texture::conv2d::conv2d_forward;
use crate::texture::conv2d_backward::{conv_layer_backward_input, GpuConvBackward};
use crate::texture::gpu_map::GpuMap;
use crate::texture::instance_norm::instance_norm_forward;
use crate::texture::instance_norm_backward::instance_norm_backward;
use crate::texture::network::{GpuLayer, GpuStyleNet};
use crate::texture::pool::residual_add_forward;
use crate::texture::weights::{Activation, Layer, StyleNetwork, StyleProjection};

/// What one layer's backward needs.
pub struct GpuLayerTape {
    /// The layer's physical input size (before any upsample).
    pub in_height: u32,
    pub in_width: u32,
    /// The conv's output before the norm (norm layers only).
    pub conv_output: Option<GpuMap>,
}

/// Everything `transform_backward` needs from `transform_train`.
pub struct GpuTransformTape {
    pub layers: Vec<GpuLayerTape>,
    /// The style code the forward ran with, [D] (shared, not copied: keep it unchanged until
    /// the backward is recorded).
    pub code: wgpu::Buffer,
}

impl GpuTransformTape {
    /// Bytes of GPU memory the kept activations hold.
    pub fn kept_bytes(&self) -> u64 {
        self.layers
            .iter()
            .filter_map(|l| l.conv_output.as_ref())
            .map(|m| m.len() * 4)
            .sum()
    }

    /// The largest single kept buffer, in bytes (what the storage binding limit applies to).
    pub fn largest_kept_bytes(&self) -> u64 {
        self.layers
            .iter()
            .filter_map(|l| l.conv_output.as_ref())
            .map(|m| m.len() * 4)
            .max()
            .unwrap_or(0)
    }
}

/// The transform module's gradients on the GPU.
pub struct GpuStyleGrads {
    /// [D]
    pub dstyle_code: wgpu::Buffer,
    /// Per norm layer in layer order: (layer name, [2 (gamma, beta), D + 1 (weights, bias), C]),
    /// the layout of `GpuNorm::projection`.
    pub dprojections: Vec<(String, wgpu::Buffer)>,
}

impl GpuStyleGrads {
    /// Reads the gradients back in the CPU reference's shapes.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn download_blocking(&self, gpu: &Gpu, style_dim: usize) -> Result<StyleGrads, GpuError> {
        let mut dcode: Vec<f32> = gpu.read_blocking(&self.dstyle_code)?;
        dcode.truncate(style_dim);
        let mut dprojections = Vec::with_capacity(self.dprojections.len());
        for (name, buffer) in &self.dprojections {
            let packed: Vec<f32> = gpu.read_blocking(buffer)?;
            dprojections.push(unpack_projection_grads(name, &packed, style_dim)?);
        }
        Ok(StyleGrads {
            dstyle_code: dcode,
            dprojections,
        })
    }
}

/// [2, D + 1, C] -> the reference's `ProjectionGrads`.
pub fn unpack_projection_grads(
    name: &str,
    packed: &[f32],
    style_dim: usize,
) -> Result<ProjectionGrads, GpuError> {
    let c = packed.len() / (2 * (style_dim + 1));
    if c == 0 || packed.len() < 2 * (style_dim + 1) * c {
        return Err(GpuError::Failed(format!(
            "{name}: {} projection gradient values",
            packed.len()
        )));
    }
    let part = |role: usize| {
        let base = role * (style_dim + 1) * c;
        StyleProjection {
            weight: packed[base..base + style_dim * c].to_vec(),
            bias: packed[base + style_dim * c..base + (style_dim + 1) * c].to_vec(),
        }
    };
    Ok(ProjectionGrads {
        layer: name.to_string(),
        dgamma: part(0),
        dbeta: part(1),
    })
}

/// The transformer's backward weights (flipped, transposed convs), uploaded once beside a
/// `GpuStyleNet`.
pub struct GpuTransformTrainer {
    /// Per layer; None below the first norm layer (never visited).
    backward: Vec<Option<GpuConvBackward>>,
    first_norm: usize,
    style_dim: u32,
}

impl GpuTransformTrainer {
    /// `transformer` is the network `GpuStyleNet::transformer` was uploaded from.
    pub fn upload(gpu: &Gpu, transformer: &StyleNetwork) -> Result<GpuTransformTrainer, GpuError> {
        let first_norm = crate::reference::style_backward::first_norm_layer(transformer)
            .ok_or_else(|| GpuError::Limit(format!("{}: no norm layer to train", transformer.name)))?;
        let mut backward = Vec::with_capacity(transformer.layers.len());
        for (i, layer) in transformer.layers.iter().enumerate() {
            backward.push(match layer {
                Layer::Conv(c) if i > first_norm => Some(GpuConvBackward::upload(gpu, c)?),
                Layer::Conv(_) => None,
                Layer::GlobalAveragePool => {
                    return Err(GpuError::Limit(format!(
                        "{}: training covers conv layers only",
                        transformer.name
                    )))
                }
            });
        }
        Ok(GpuTransformTrainer {
            backward,
            first_norm,
            style_dim: transformer.style_dim as u32,
        })
    }

    /// `GpuStyleNet::transform` (the same kernels, so the same output bits) that also returns
    /// the tape for `transform_backward`.
    pub fn transform_train(
        &self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        net: &GpuStyleNet,
        content: &GpuMap,
        code: &wgpu::Buffer,
    ) -> Result<(GpuMap, GpuTransformTape), GpuError> {
        let (h, w) = (content.height, content.width);
        if h % 4 != 0 || w % 4 != 0 || h < 8 || w < 8 {
            return Err(GpuError::Limit(format!(
                "transformer input is {h}x{w}; sides must be divisible by 4 and at least 8"
            )));
        }
        let layers = &net.transformer.layers;
        if layers.len() != self.backward.len() || content.channels != net.transformer.input_channels {
            return Err(GpuError::Limit("trainer and network do not match".into()));
        }
        let kept: std::collections::HashSet<usize> = layers
            .iter()
            .filter_map(|l| match l {
                GpuLayer::Conv { residual_from, .. } => *residual_from,
                GpuLayer::GlobalAveragePool => None,
            })
            .collect();
        let mut saved = std::collections::HashMap::new();
        let mut tapes = Vec::with_capacity(layers.len());
        let mut cur = content.clone();
        for (i, layer) in layers.iter().enumerate() {
            let GpuLayer::Conv {
                conv,
                norm,
                activation,
                residual_from,
            } = layer
            else {
                return Err(GpuError::Limit("training covers conv layers only".into()));
            };
            if kept.contains(&i) {
                saved.insert(i, cur.clone());
            }
            let skip = residual_from.and_then(|j| saved.get(&j));
            let mut tape = GpuLayerTape {
                in_height: cur.height,
                in_width: cur.width,
                conv_output: None,
            };
            let y = match norm {
                Some(norm) => {
                    let y = conv2d_forward(gpu, encoder, conv, &cur, Activation::None, net.variant)?;
                    let z =
                        GpuMap::zeroed(gpu, &format!("{}.kept", conv.name), y.height, y.width, y.channels)?;
                    encoder.copy_buffer_to_buffer(&y.buffer, 0, &z.buffer, 0, y.len() * 4);
                    instance_norm_forward(gpu, encoder, norm, &y, code, *activation, skip)?;
                    tape.conv_output = Some(z);
                    y
                }
                None => {
                    let y = conv2d_forward(gpu, encoder, conv, &cur, *activation, net.variant)?;
                    if let Some(skip) = skip {
                        residual_add_forward(gpu, encoder, &y, skip)?;
                    }
                    y
                }
            };
            tapes.push(tape);
            cur = y;
        }
        Ok((
            cur,
            GpuTransformTape {
                layers: tapes,
                code: code.clone(),
            },
        ))
    }

    /// Records the backward from `d_output` ([H, W, 3], the loss's gradient with respect to
    /// the output of `transform_train`): layer backwards in reverse order, each residual's
    /// gradient added to the input gradient of the layer it skipped from. Returns fresh
    /// gradient buffers.
    pub fn transform_backward(
        &self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        net: &GpuStyleNet,
        tape: &GpuTransformTape,
        d_output: &GpuMap,
    ) -> Result<GpuStyleGrads, GpuError> {
        let layers = &net.transformer.layers;
        if tape.layers.len() != layers.len() || layers.len() != self.backward.len() {
            return Err(GpuError::Limit("tape, trainer and network do not match".into()));
        }
        let d = self.style_dim as u64;
        let dcode = gpu.storage_zeroed("dstyle_code", d * 4)?;
        let mut dprojections = Vec::new();
        for layer in layers {
            if let GpuLayer::Conv {
                conv, norm: Some(n), ..
            } = layer
            {
                let bytes = 2 * (d + 1) * n.channels as u64 * 4;
                dprojections.push((
                    conv.name.clone(),
                    gpu.storage_zeroed(&format!("{}.dprojection", conv.name), bytes)?,
                ));
            }
        }
        let mut norm_index = dprojections.len();
        let mut skip_grads: std::collections::HashMap<usize, GpuMap> = Default::default();
        let mut dy = d_output.clone();
        for i in (self.first_norm..layers.len()).rev() {
            let GpuLayer::Conv {
                conv,
                norm,
                activation,
                residual_from,
            } = &layers[i]
            else {
                return Err(GpuError::Limit("training covers conv layers only".into()));
            };
            let (Some(norm), Some(z)) = (norm, &tape.layers[i].conv_output) else {
                return Err(GpuError::Limit(format!(
                    "layer '{}' after the first norm layer has no norm: not supported",
                    conv.name
                )));
            };
            if (dy.height, dy.width, dy.channels) != (z.height, z.width, z.channels) {
                return Err(GpuError::Limit(format!(
                    "layer '{}': output gradient {}x{}x{} for a {}x{}x{} output",
                    conv.name, dy.height, dy.width, dy.channels, z.height, z.width, z.channels
                )));
            }
            if let Some(j) = residual_from {
                if skip_grads.insert(*j, dy.clone()).is_some() {
                    return Err(GpuError::Limit(format!(
                        "two residuals skip from layer {j}: not supported"
                    )));
                }
            }
            norm_index -= 1;
            let dz = instance_norm_backward(
                gpu,
                encoder,
                norm,
                z,
                &tape.code,
                *activation,
                &dy,
                &dprojections[norm_index].1,
                &dcode,
            )?;
            if i == self.first_norm {
                break;
            }
            let bw = self.backward[i]
                .as_ref()
                .ok_or_else(|| GpuError::Failed(format!("layer '{}' has no backward weights", conv.name)))?;
            let t = &tape.layers[i];
            let dx = conv_layer_backward_input(gpu, encoder, bw, &dz, t.in_height, t.in_width, net.variant)?;
            if let Some(s) = skip_grads.remove(&i) {
                residual_add_forward(gpu, encoder, &dx, &s)?;
            }
            dy = dx;
        }
        Ok(GpuStyleGrads {
            dstyle_code: dcode,
            dprojections,
        })
    }
}
