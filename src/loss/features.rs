//! The perceptual feature extractor on the GPU: the style predictor's early MobileNetV2 layers
//! (weights/style_predict.safetensors) up to the last tap, forward with taps and a tape, and
//! the backward from the taps' gradients to the input image. Built from the predictor's own
//! kernels (`texture::conv2d`, `pool::residual_add_forward`) and the conv input gradient of
//! `texture::conv2d_backward` (dense and depthwise), `texture::activation_backward` for the
//! ReLU6s. CPU reference: `reference::loss::{perceptual_features_forward_train,
//! perceptual_features_backward}`; tests/loss_gpu.rs compares the two.
//!
//! Kept per view for the backward: every ReLU6 layer's output (the mask of its derivative);
//! the linear projections keep nothing. At 256^2 up to block9 that is 6.5M floats, 25 MiB per
//! view (the largest, block1.expand, 6 MiB); `PerceptualLoss` records one view at a time.

use crate::gpu::{Gpu, GpuError};
use crate::texture::activation_backward::activation_backward;
use crate::texture::conv2d::{conv2d_forward, ConvVariant};
use crate::texture::conv2d_backward::{conv_layer_backward_input, GpuConvBackward};
use crate::texture::gpu_map::GpuMap;
use crate::texture::network::{GpuLayer, GpuNetwork};
use crate::texture::pool::residual_add_forward;
use crate::texture::weights::{Activation, Layer, StyleNetwork};

/// The predictor's layers up to the last tap, with their backward weights.
pub struct GpuFeatureExtractor {
    pub network: GpuNetwork,
    backward: Vec<GpuConvBackward>,
    /// Layer index of each tap, in tap order.
    pub tap_layers: Vec<usize>,
    pub taps: Vec<String>,
    pub variant: ConvVariant,
}

impl GpuFeatureExtractor {
    /// Uploads the layers of `predictor` up to the last of `taps` (forward and backward
    /// weights, about 0.3 MB for block9).
    pub fn upload(
        gpu: &Gpu,
        predictor: &StyleNetwork,
        taps: &[&str],
    ) -> Result<GpuFeatureExtractor, GpuError> {
        let tap_layers = crate::reference::loss::tap_layers(predictor, taps)
            .map_err(|e| GpuError::Limit(e.to_string()))?;
        let last = tap_layers.iter().copied().max().unwrap_or(0);
        let mut net = predictor.clone();
        net.layers.truncate(last + 1);
        let mut backward = Vec::with_capacity(last + 1);
        for layer in &net.layers {
            let Layer::Conv(c) = layer else {
                unreachable!("tap_layers refuses pools before the last tap")
            };
            // The tape keeps each layer's output as the activation's output; a residual added
            // after an activation would overwrite it (MobileNetV2's residuals follow the
            // linear projections).
            if c.residual_from.is_some() && c.activation != Activation::None || c.norm.is_some() {
                return Err(GpuError::Limit(format!(
                    "layer '{}': the feature extractor takes convs without norms, residuals only \
                     after linear layers",
                    c.name
                )));
            }
            backward.push(GpuConvBackward::upload(gpu, c)?);
        }
        Ok(GpuFeatureExtractor {
            network: GpuNetwork::upload(gpu, &net)?,
            backward,
            tap_layers,
            taps: taps.iter().map(|s| s.to_string()).collect(),
            variant: ConvVariant::best(gpu),
        })
    }
}

/// What `perceptual_features_backward` needs from the forward, per layer.
pub struct GpuFeatureTape {
    /// The layer's input size.
    pub in_sizes: Vec<(u32, u32)>,
    /// The layer's output after its activation (layers with one), else None.
    pub activated: Vec<Option<GpuMap>>,
}

/// Records the extractor on `image` ([H, W, 3] RGB in [0, 1], the predictor's input) and
/// returns the taps, each the tap layer's output after its activation and residual add,
/// [H / s, W / s, C] for the tap's total stride s.
pub fn perceptual_features_forward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    extractor: &GpuFeatureExtractor,
    image: &GpuMap,
) -> Result<Vec<GpuMap>, GpuError> {
    Ok(perceptual_features_forward_train(gpu, encoder, extractor, image)?.0)
}

/// `perceptual_features_forward` that also returns its tape.
pub fn perceptual_features_forward_train(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    extractor: &GpuFeatureExtractor,
    image: &GpuMap,
) -> Result<(Vec<GpuMap>, GpuFeatureTape), GpuError> {
    let net = &extractor.network;
    if image.channels != net.input_channels {
        return Err(GpuError::Limit(format!(
            "feature extractor: the image has {} channels, the network takes {}",
            image.channels, net.input_channels
        )));
    }
    let kept: std::collections::HashSet<usize> = net
        .layers
        .iter()
        .filter_map(|l| match l {
            GpuLayer::Conv { residual_from, .. } => *residual_from,
            GpuLayer::GlobalAveragePool => None,
        })
        .collect();
    let mut saved = std::collections::HashMap::new();
    let mut taps: Vec<Option<GpuMap>> = vec![None; extractor.tap_layers.len()];
    let mut tape = GpuFeatureTape {
        in_sizes: Vec::with_capacity(net.layers.len()),
        activated: Vec::with_capacity(net.layers.len()),
    };
    let mut cur = image.clone();
    for (i, layer) in net.layers.iter().enumerate() {
        let GpuLayer::Conv {
            conv,
            activation,
            residual_from,
            ..
        } = layer
        else {
            unreachable!("upload refuses pools")
        };
        if kept.contains(&i) {
            saved.insert(i, cur.clone());
        }
        let y = conv2d_forward(gpu, encoder, conv, &cur, *activation, extractor.variant)?;
        tape.in_sizes.push((cur.height, cur.width));
        tape.activated
            .push((*activation != Activation::None).then(|| y.clone()));
        if let Some(skip) = residual_from.and_then(|j| saved.get(&j)) {
            residual_add_forward(gpu, encoder, &y, skip)?;
        }
        for (t, &at) in extractor.tap_layers.iter().enumerate() {
            if at == i {
                taps[t] = Some(y.clone());
            }
        }
        cur = y;
    }
    let taps = taps.into_iter().map(|t| t.expect("every tap visited")).collect();
    Ok((taps, tape))
}

fn copy_map(gpu: &Gpu, encoder: &mut wgpu::CommandEncoder, x: &GpuMap) -> Result<GpuMap, GpuError> {
    let y = GpuMap::zeroed(gpu, "d tap", x.height, x.width, x.channels)?;
    encoder.copy_buffer_to_buffer(&x.buffer, 0, &y.buffer, 0, x.len() * 4);
    Ok(y)
}

/// Records the backward of the extractor: d(image) [H, W, 3] from `d_taps` (one per tap, each
/// its tap's shape; not modified). Layer backwards in reverse order; a tap's gradient joins
/// the running one at its layer's output, residual gradients go to the input of the layer
/// they skipped from.
pub fn perceptual_features_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    extractor: &GpuFeatureExtractor,
    tape: &GpuFeatureTape,
    d_taps: &[GpuMap],
) -> Result<GpuMap, GpuError> {
    let net = &extractor.network;
    if d_taps.len() != extractor.tap_layers.len() || tape.in_sizes.len() != net.layers.len() {
        return Err(GpuError::Limit(format!(
            "feature backward: {} tap gradients for {} taps",
            d_taps.len(),
            extractor.tap_layers.len()
        )));
    }
    let mut skip_grads: std::collections::HashMap<usize, GpuMap> = Default::default();
    let mut dy: Option<GpuMap> = None;
    for i in (0..net.layers.len()).rev() {
        let GpuLayer::Conv {
            activation,
            residual_from,
            ..
        } = &net.layers[i]
        else {
            unreachable!("upload refuses pools")
        };
        for (t, &at) in extractor.tap_layers.iter().enumerate() {
            if at == i {
                dy = Some(match dy.take() {
                    Some(d) => {
                        residual_add_forward(gpu, encoder, &d, &d_taps[t])?;
                        d
                    }
                    // A copy: the running gradient is modified in place below.
                    None => copy_map(gpu, encoder, &d_taps[t])?,
                });
            }
        }
        let d = dy.take().expect("the last layer is a tap");
        if let Some(j) = residual_from {
            // Residual layers are linear (upload checks), so `d` is not modified in place
            // below and can be shared with the skip.
            match skip_grads.get(j) {
                Some(acc) => residual_add_forward(gpu, encoder, acc, &d)?,
                None => {
                    skip_grads.insert(*j, d.clone());
                }
            }
        }
        if let Some(y) = &tape.activated[i] {
            activation_backward(gpu, encoder, &d, y, *activation)?;
        }
        let (h, w) = tape.in_sizes[i];
        let dx =
            conv_layer_backward_input(gpu, encoder, &extractor.backward[i], &d, h, w, extractor.variant)?;
        if let Some(s) = skip_grads.remove(&i) {
            residual_add_forward(gpu, encoder, &dx, &s)?;
        }
        dy = Some(dx);
    }
    dy.ok_or_else(|| GpuError::Limit("feature backward: no layers".into()))
}
