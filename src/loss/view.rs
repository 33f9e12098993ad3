//! `finetune::ViewLoss` for the perceptual loss: the fine-tuning loop hands its renders over
//! as CPU slices (antialiased RGBA premultiplied by coverage, [V, H, W, 4], and coverage
//! [V, H, W]); this uploads them, runs `PerceptualLoss::loss_and_grad`, and returns the
//! gradient in the same layout (alpha's gradient 0).
//!
//! Premultiplied input: `PerceptualLoss` composites `rendered * mask`, so the premultiplied
//! colour p is passed as `p / m` where m > 0 (the composite is then p itself) and the
//! gradient comes back as `d(p / m) / m`, i.e. d p = d(composite): the exact chain rule, and 0
//! where nothing is covered (there p is 0 whatever the texture).

use crate::finetune::ViewLoss;
use crate::gpu::{Gpu, GpuError};
use crate::loss::PerceptualLoss;
use crate::texture::gpu_map::GpuMap;
use crate::texture::weights::StyleWeights;
use crate::texture::FeatureMap;

/// The perceptual loss on fine-tuning renders of `height` x `width`.
pub struct PerceptualViewLoss {
    pub loss: PerceptualLoss,
    pub height: u32,
    pub width: u32,
}

/// Splits [V, H, W, 4] premultiplied RGBA and [V, H, W] coverage into per-view GPU maps:
/// un-premultiplied RGB [H, W, 3] and the mask [H, W, 1].
fn upload_views(
    gpu: &Gpu,
    rgba: &[[f32; 4]],
    coverage: &[f32],
    height: u32,
    width: u32,
) -> Result<(Vec<GpuMap>, Vec<GpuMap>), GpuError> {
    let n = (height * width) as usize;
    if n == 0 || rgba.len() != coverage.len() || !coverage.len().is_multiple_of(n) {
        return Err(GpuError::Limit(format!(
            "view loss: {} RGBA pixels and {} coverage values for {height}x{width} views",
            rgba.len(),
            coverage.len()
        )));
    }
    let (h, w) = (height as usize, width as usize);
    let mut images = Vec::new();
    let mut masks = Vec::new();
    for (px, cov) in rgba.chunks_exact(n).zip(coverage.chunks_exact(n)) {
        let rgb = px
            .iter()
            .zip(cov)
            .flat_map(|(p, &m)| {
                let inv = if m > 0.0 { 1.0 / m } else { 0.0 };
                [p[0] * inv, p[1] * inv, p[2] * inv]
            })
            .collect();
        let image = FeatureMap::from_vec(h, w, 3, rgb).expect("sizes match");
        let mask = FeatureMap::from_vec(h, w, 1, cov.to_vec()).expect("sizes match");
        images.push(GpuMap::upload(gpu, "view", &image)?);
        masks.push(GpuMap::upload(gpu, "view coverage", &mask)?);
    }
    Ok((images, masks))
}

impl PerceptualViewLoss {
    /// The loss with its targets: the content renders (the unstylized source) and the style
    /// renders (the target object), each [V, H, W, 4] premultiplied RGBA with [V, H, W]
    /// coverage, as the fine-tuning renders its views.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        gpu: &Gpu,
        weights: &StyleWeights,
        height: u32,
        width: u32,
        content_rgba: &[[f32; 4]],
        content_coverage: &[f32],
        style_rgba: &[[f32; 4]],
        style_coverage: &[f32],
    ) -> Result<PerceptualViewLoss, GpuError> {
        let mut loss = PerceptualLoss::new(gpu, weights)?;
        let (ci, cm) = upload_views(gpu, content_rgba, content_coverage, height, width)?;
        let (si, sm) = upload_views(gpu, style_rgba, style_coverage, height, width)?;
        loss.targets(gpu, &ci, &cm, &si, &sm)?;
        Ok(PerceptualViewLoss { loss, height, width })
    }
}

impl ViewLoss for PerceptualViewLoss {
    async fn loss_and_grad(
        &mut self,
        gpu: &Gpu,
        rgba: &[[f32; 4]],
        coverage: &[f32],
    ) -> Result<(f32, Vec<(&'static str, f32)>, Vec<[f32; 4]>), GpuError> {
        let (images, masks) = upload_views(gpu, rgba, coverage, self.height, self.width)?;
        let r = self.loss.loss_and_grad(gpu, &images, &masks).await?;
        let (beta, gamma) = (self.loss.content_weight, self.loss.style_weight);
        let total = beta * r.content + gamma * r.style;
        let n = (self.height * self.width) as usize;
        let mut d = Vec::with_capacity(rgba.len());
        for (v, dr) in r.d_rendered.iter().enumerate() {
            let dr = dr.download(gpu).await?;
            for (g, &m) in dr.data.chunks_exact(3).zip(&coverage[v * n..(v + 1) * n]) {
                let inv = if m > 0.0 { 1.0 / m } else { 0.0 };
                d.push([g[0] * inv, g[1] * inv, g[2] * inv, 0.0]);
            }
        }
        Ok((
            total,
            vec![("content", beta * r.content), ("style", gamma * r.style)],
            d,
        ))
    }
}
