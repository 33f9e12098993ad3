//! The perceptual losses of the joint fine-tuning stage (DESIGN 2.3, the paper's 3.3): per
//! view v, `L = beta * L_content[F(rendered), F(content render)] + gamma * L_style[F(rendered),
//! F(style render)]`, beta 0.01, gamma 0.001, with F the multi-level features of a pretrained
//! CNN, masked by the renderer's coverage, and the gradient of L with respect to the rendered
//! image (which the differentiable renderer carries on to texture and vertices).
//!
//! Owns the feature extractor, the masked losses and their targets; takes renders and
//! coverage as GPU maps and returns their gradient on the GPU. May not touch the renderer or
//! the optimizer. CPU reference: `reference::loss`.
//!
//! The CNN is the one pretrained network we ship weights for, the style predictor (MobileNetV2,
//! ../shared/MODELS.md), cut after its tenth block. Its input is the predictor's own: RGB in
//! [0, 1], no other preprocessing. Taps (`PERCEPTUAL_TAPS`), each the output of an inverted
//! residual block, where the block's residual add has merged the block's input back in
//! (MODELS.md's own suggestion for style features, taken one level earlier for an edge-scale
//! tap): block0.project at 1/2 (16 channels; one conv plus one depthwise conv: colour and
//! edges), block2.project at 1/4 (24), block5.project at 1/8 (32), block9.project at 1/16
//! (64). Deeper blocks (1/32, 96-320 channels) see most of a 256^2 view in one pixel and
//! would cost most of the network for a few feature pixels. These are linear bottleneck
//! outputs, not ReLU outputs as VGG's relu_x_y: signed features, which a Gram handles alike.
//!
//! Coverage: the extractor sees `rendered * mask` (the renderer's black background), so
//! background pixels are constants and their gradient is exactly zero. Each tap weights its
//! feature pixels by the fraction of covered pixels in their footprint (the s x s block of
//! a tap at stride s), so a feature pixel that straddles the silhouette counts in proportion;
//! the content loss multiplies that by the content render's fraction (a pixel counts where
//! both renders cover it). Content: the mean over covered feature pixels of the squared
//! difference, per channel. Style: the squared Frobenius distance of masked Gram matrices
//! `G = sum_p m_p F_p F_p^T / (C sum_p m_p)`. Both summed over taps and views.
//!
//! Every reduction is a fixed-order sum (no atomics), so results repeat bit for bit.

#[cfg(not(target_arch = "wasm32"))]
pub mod bench;
pub mod content;
pub mod features;
pub mod mask;
pub mod style;
pub mod view;

use crate::gpu::{Gpu, GpuError};
use crate::texture::gpu_map::GpuMap;
use crate::texture::weights::StyleWeights;
use features::{perceptual_features_backward, perceptual_features_forward_train, GpuFeatureExtractor};

/// The predictor layers tapped, at 1/2, 1/4, 1/8 and 1/16 resolution (see the module doc).
pub const PERCEPTUAL_TAPS: [&str; 4] = [
    "block0.project",
    "block2.project",
    "block5.project",
    "block9.project",
];
/// The largest tap stride: image sides must be multiples of it.
pub const SIDE_MULTIPLE: u32 = 16;
/// beta and gamma of DESIGN 2.3.
pub const CONTENT_WEIGHT: f32 = 0.01;
pub const STYLE_WEIGHT: f32 = 0.001;

/// The targets cached by `PerceptualLoss::targets`, per view.
struct Targets {
    /// [view][tap]
    content: Vec<Vec<GpuMap>>,
    /// [view], [H, W, 1]
    content_masks: Vec<GpuMap>,
    /// [view][tap], [C, C]
    style_grams: Vec<Vec<wgpu::Buffer>>,
}

/// One evaluation: the unweighted loss terms and the gradient of the weighted total.
pub struct LossAndGrad {
    /// Sums over views and taps (multiply by `content_weight` / `style_weight` for L).
    pub content: f32,
    pub style: f32,
    /// [view][tap] (content, style), as summed above.
    pub per_tap: Vec<Vec<(f32, f32)>>,
    /// d(content_weight * content + style_weight * style) / d(rendered), [H, W, 3] per view,
    /// zero wherever the mask is 0. Empty from `loss`.
    pub d_rendered: Vec<GpuMap>,
}

/// The joint stage's perceptual loss on the GPU.
pub struct PerceptualLoss {
    pub extractor: GpuFeatureExtractor,
    pub content_weight: f32,
    pub style_weight: f32,
    targets: Option<Targets>,
}

impl PerceptualLoss {
    /// Uploads the extractor (the predictor's layers up to `PERCEPTUAL_TAPS`), with beta and
    /// gamma of DESIGN 2.3.
    pub fn new(gpu: &Gpu, weights: &StyleWeights) -> Result<PerceptualLoss, GpuError> {
        Ok(PerceptualLoss {
            extractor: GpuFeatureExtractor::upload(gpu, &weights.predictor, &PERCEPTUAL_TAPS)?,
            content_weight: CONTENT_WEIGHT,
            style_weight: STYLE_WEIGHT,
            targets: None,
        })
    }

    fn check_view(&self, image: &GpuMap, mask: &GpuMap) -> Result<(), GpuError> {
        let m = SIDE_MULTIPLE;
        if image.channels != 3
            || (mask.height, mask.width, mask.channels) != (image.height, image.width, 1)
            || !image.height.is_multiple_of(m)
            || !image.width.is_multiple_of(m)
            || image.height == 0
            || image.width == 0
        {
            return Err(GpuError::Limit(format!(
                "perceptual loss: a {}x{}x{} view with a {}x{}x{} mask (RGB, one-channel mask of \
                 the same size, sides multiples of {m})",
                image.height, image.width, image.channels, mask.height, mask.width, mask.channels
            )));
        }
        Ok(())
    }

    /// Computes and keeps the targets: the content renders' features and masks, and the style
    /// renders' masked Grams, one view each (images [H, W, 3], masks [H, W, 1]). Replaces
    /// earlier targets.
    pub fn targets(
        &mut self,
        gpu: &Gpu,
        content_images: &[GpuMap],
        content_masks: &[GpuMap],
        style_images: &[GpuMap],
        style_masks: &[GpuMap],
    ) -> Result<(), GpuError> {
        let v = content_images.len();
        if content_masks.len() != v || style_images.len() != v || style_masks.len() != v || v == 0 {
            return Err(GpuError::Limit(format!(
                "perceptual targets: {} content images, {} masks, {} style images, {} masks",
                v,
                content_masks.len(),
                style_images.len(),
                style_masks.len()
            )));
        }
        let mut targets = Targets {
            content: Vec::with_capacity(v),
            content_masks: content_masks.to_vec(),
            style_grams: Vec::with_capacity(v),
        };
        for i in 0..v {
            self.check_view(&content_images[i], &content_masks[i])?;
            self.check_view(&style_images[i], &style_masks[i])?;
            let mut enc = gpu.encoder();
            let x = mask::composite_forward(gpu, &mut enc, &content_images[i], &content_masks[i])?;
            let (feats, _) = perceptual_features_forward_train(gpu, &mut enc, &self.extractor, &x)?;
            targets.content.push(feats);
            let mask = &style_masks[i];
            let x = mask::composite_forward(gpu, &mut enc, &style_images[i], mask)?;
            let (feats, _) = perceptual_features_forward_train(gpu, &mut enc, &self.extractor, &x)?;
            let mut grams = Vec::with_capacity(feats.len());
            for f in &feats {
                let w = mask::mask_weights_forward(
                    gpu,
                    &mut enc,
                    mask,
                    None,
                    mask.height / f.height,
                    f.channels,
                )?;
                grams.push(style::gram_forward(gpu, &mut enc, f, &w)?);
            }
            targets.style_grams.push(grams);
            gpu.submit(enc);
        }
        self.targets = Some(targets);
        Ok(())
    }

    /// The loss of `rendered` ([H, W, 3] per view, as the targets) with coverage `masks`
    /// ([H, W, 1]) and its gradient with respect to `rendered`. Reads back only the loss terms.
    pub async fn loss_and_grad(
        &self,
        gpu: &Gpu,
        rendered: &[GpuMap],
        masks: &[GpuMap],
    ) -> Result<LossAndGrad, GpuError> {
        self.evaluate(gpu, rendered, masks, true).await
    }

    /// `loss_and_grad` without the backward (no tape kept past each view).
    pub async fn loss(
        &self,
        gpu: &Gpu,
        rendered: &[GpuMap],
        masks: &[GpuMap],
    ) -> Result<LossAndGrad, GpuError> {
        self.evaluate(gpu, rendered, masks, false).await
    }

    #[cfg(not(target_arch = "wasm32"))]
    pub fn loss_and_grad_blocking(
        &self,
        gpu: &Gpu,
        rendered: &[GpuMap],
        masks: &[GpuMap],
    ) -> Result<LossAndGrad, GpuError> {
        pollster::block_on(self.loss_and_grad(gpu, rendered, masks))
    }

    #[cfg(not(target_arch = "wasm32"))]
    pub fn loss_blocking(
        &self,
        gpu: &Gpu,
        rendered: &[GpuMap],
        masks: &[GpuMap],
    ) -> Result<LossAndGrad, GpuError> {
        pollster::block_on(self.loss(gpu, rendered, masks))
    }

    async fn evaluate(
        &self,
        gpu: &Gpu,
        rendered: &[GpuMap],
        masks: &[GpuMap],
        backward: bool,
    ) -> Result<LossAndGrad, GpuError> {
        let targets = self
            .targets
            .as_ref()
            .ok_or_else(|| GpuError::Limit("perceptual loss: targets() was not called".into()))?;
        let v = rendered.len();
        if masks.len() != v || targets.content.len() != v {
            return Err(GpuError::Limit(format!(
                "perceptual loss: {v} renders, {} masks, targets for {} views",
                masks.len(),
                targets.content.len()
            )));
        }
        let taps = self.extractor.tap_layers.len();
        let losses = gpu.storage_zeroed("perceptual losses", (v * taps * 2) as u64 * 4)?;
        let mut d_rendered = Vec::with_capacity(if backward { v } else { 0 });
        for i in 0..v {
            let (image, mask) = (&rendered[i], &masks[i]);
            self.check_view(image, mask)?;
            let target_mask = &targets.content_masks[i];
            if (target_mask.height, target_mask.width) != (mask.height, mask.width) {
                return Err(GpuError::Limit(format!(
                    "perceptual loss: view {i} is {}x{}, its target {}x{}",
                    mask.height, mask.width, target_mask.height, target_mask.width
                )));
            }
            // One submission per view: its tape is released before the next view's.
            let mut enc = gpu.encoder();
            let x = mask::composite_forward(gpu, &mut enc, image, mask)?;
            let (feats, tape) = perceptual_features_forward_train(gpu, &mut enc, &self.extractor, &x)?;
            let mut d_taps = Vec::with_capacity(taps);
            for (t, f) in feats.iter().enumerate() {
                let factor = mask.height / f.height;
                let slot = ((i * taps + t) * 2) as u32;
                let target = &targets.content[i][t];
                let cw =
                    mask::mask_weights_forward(gpu, &mut enc, mask, Some(target_mask), factor, f.channels)?;
                let sw = mask::mask_weights_forward(gpu, &mut enc, mask, None, factor, f.channels)?;
                let tg = &targets.style_grams[i][t];
                content::content_loss_forward(gpu, &mut enc, f, target, &cw, &losses, slot)?;
                let gram = style::gram_forward(gpu, &mut enc, f, &sw)?;
                style::style_loss_forward(gpu, &mut enc, &gram, tg, f.channels, &losses, slot + 1)?;
                if backward {
                    let d = GpuMap::zeroed(gpu, "d tap", f.height, f.width, f.channels)?;
                    content::content_loss_backward(gpu, &mut enc, f, target, &cw, self.content_weight, &d)?;
                    style::style_loss_backward(gpu, &mut enc, f, &sw, &gram, tg, self.style_weight, &d)?;
                    d_taps.push(d);
                }
            }
            if backward {
                let dx = perceptual_features_backward(gpu, &mut enc, &self.extractor, &tape, &d_taps)?;
                d_rendered.push(mask::composite_backward(gpu, &mut enc, &dx, mask)?);
            }
            gpu.submit(enc);
        }
        let values: Vec<f32> = gpu.read(&losses).await?;
        let per_tap: Vec<Vec<(f32, f32)>> = (0..v)
            .map(|i| {
                (0..taps)
                    .map(|t| (values[(i * taps + t) * 2], values[(i * taps + t) * 2 + 1]))
                    .collect()
            })
            .collect();
        let sum = |k: usize| -> f32 { values.chunks_exact(2).map(|p| p[k] as f64).sum::<f64>() as f32 };
        Ok(LossAndGrad {
            content: sum(0),
            style: sum(1),
            per_tap,
            d_rendered,
        })
    }
}
