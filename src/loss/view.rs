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

/// The perceptual loss on fine-tuning renders of `height` x `width`, plus a colour term.
pub struct PerceptualViewLoss {
    pub loss: PerceptualLoss,
    pub height: u32,
    pub width: u32,
    /// The colour term's weight (0: off) and the style renders' colour statistics.
    pub colour_weight: f32,
    target_colour: ColourStats,
}

/// Coverage-weighted mean and standard deviation per channel of the colour the views show
/// (un-premultiplied RGB, as stored: sRGB-encoded), pooled over all views.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColourStats {
    pub mean: [f32; 3],
    pub std: [f32; 3],
    /// the total coverage the statistics weigh
    pub weight: f32,
}

/// Below this coverage a pixel is left out of the colour statistics (silhouette pixels mix
/// in the background).
const COLOUR_MIN_COVERAGE: f32 = 0.5;
/// The standard deviation's floor in its gradient (a flat colour has none to follow).
const COLOUR_STD_EPS: f32 = 1e-4;

impl ColourStats {
    /// Of `rgba` (premultiplied by `coverage`) and `coverage`, as the renderer gives them.
    pub fn of(rgba: &[[f32; 4]], coverage: &[f32]) -> ColourStats {
        let (mut w, mut s, mut s2) = (0.0f64, [0.0f64; 3], [0.0f64; 3]);
        for (p, &m) in rgba.iter().zip(coverage) {
            if m < COLOUR_MIN_COVERAGE {
                continue;
            }
            w += m as f64;
            for c in 0..3 {
                let u = (p[c] / m) as f64;
                s[c] += m as f64 * u;
                s2[c] += m as f64 * u * u;
            }
        }
        let mut mean = [0.0; 3];
        let mut std = [0.0; 3];
        if w > 0.0 {
            for c in 0..3 {
                let mu = s[c] / w;
                mean[c] = mu as f32;
                std[c] = (s2[c] / w - mu * mu).max(0.0).sqrt() as f32;
            }
        }
        ColourStats {
            mean,
            std,
            weight: w as f32,
        }
    }
}

/// The colour term: `sum_c (mean_c - T.mean_c)^2 + (std_c - T.std_c)^2` of the views'
/// `ColourStats` against `target`, and its gradient with respect to `rgba` (premultiplied;
/// alpha's 0). Coverage is taken as given (the renderer's gradient to it is not followed).
pub fn colour_loss_and_grad(
    rgba: &[[f32; 4]],
    coverage: &[f32],
    target: &ColourStats,
) -> (f32, Vec<[f32; 4]>) {
    let stats = ColourStats::of(rgba, coverage);
    let mut grad = vec![[0.0f32; 4]; rgba.len()];
    if stats.weight <= 0.0 {
        return (0.0, grad);
    }
    let mut loss = 0.0;
    let mut dmean = [0.0f32; 3];
    let mut dstd = [0.0f32; 3];
    for c in 0..3 {
        let (dm, ds) = (stats.mean[c] - target.mean[c], stats.std[c] - target.std[c]);
        loss += dm * dm + ds * ds;
        dmean[c] = 2.0 * dm;
        dstd[c] = 2.0 * ds / stats.std[c].max(COLOUR_STD_EPS);
    }
    // With u = p / m and weights m: d mean / d u_i = m_i / W, d std / d u_i = m_i (u_i - mean)
    // / (W std); and d u_i / d p_i = 1 / m_i.
    let inv_w = 1.0 / stats.weight;
    for ((g, p), &m) in grad.iter_mut().zip(rgba).zip(coverage) {
        if m < COLOUR_MIN_COVERAGE {
            continue;
        }
        for c in 0..3 {
            let u = p[c] / m;
            g[c] = inv_w * (dmean[c] + dstd[c] * (u - stats.mean[c]));
        }
    }
    (loss, grad)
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
        Ok(PerceptualViewLoss {
            loss,
            height,
            width,
            colour_weight: 0.0,
            target_colour: ColourStats::of(style_rgba, style_coverage),
        })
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
        let mut terms = vec![("content", beta * r.content), ("style", gamma * r.style)];
        let total = if self.colour_weight > 0.0 {
            let (colour, dc) = colour_loss_and_grad(rgba, coverage, &self.target_colour);
            let w = self.colour_weight;
            terms.push(("colour", w * colour));
            for (g, c) in d.iter_mut().zip(&dc) {
                for k in 0..3 {
                    g[k] += w * c[k];
                }
            }
            total + w * colour
        } else {
            total
        };
        Ok((total, terms, d))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Premultiplied pixels with coverage, some below the statistics' floor.
    fn views() -> (Vec<[f32; 4]>, Vec<f32>) {
        let n = 64;
        let coverage: Vec<f32> = (0..n).map(|i| [1.0, 0.8, 0.3, 0.0, 0.6][i % 5]).collect();
        let rgba = (0..n)
            .map(|i| {
                let m = coverage[i];
                let u = [
                    0.2 + 0.6 * ((i * 7 % 11) as f32 / 11.0),
                    0.1 + 0.5 * ((i * 3 % 13) as f32 / 13.0),
                    0.7 - 0.4 * ((i * 5 % 7) as f32 / 7.0),
                ];
                [u[0] * m, u[1] * m, u[2] * m, m]
            })
            .collect();
        (rgba, coverage)
    }

    #[test]
    fn colour_stats_weigh_covered_pixels_only() {
        let rgba = vec![[0.5, 0.25, 0.1, 1.0], [0.1, 0.1, 0.1, 0.2], [0.25, 0.5, 0.0, 0.5]];
        let coverage = vec![1.0, 0.2, 0.5];
        let s = ColourStats::of(&rgba, &coverage);
        // Pixels 0 and 2 (u = p / m: (0.5, 0.25, 0.1) and (0.5, 1.0, 0.0)), weights 1 and 0.5.
        assert!((s.weight - 1.5).abs() < 1e-6);
        assert!((s.mean[0] - 0.5).abs() < 1e-6);
        assert!((s.mean[1] - 0.5).abs() < 1e-6, "{:?}", s.mean);
        assert!(s.std[0].abs() < 1e-4);
        // Channel 1: values 0.25 and 1.0 weighted 2:1 -> std = 0.75 * sqrt(2) / 3.
        assert!((s.std[1] - 0.75 * 2f32.sqrt() / 3.0).abs() < 1e-5, "{:?}", s.std);
    }

    #[test]
    fn colour_gradient_matches_finite_differences() {
        let (rgba, coverage) = views();
        let target = ColourStats {
            mean: [0.3, 0.6, 0.2],
            std: [0.05, 0.3, 0.1],
            weight: 1.0,
        };
        let (loss, grad) = colour_loss_and_grad(&rgba, &coverage, &target);
        assert!(loss > 0.01);
        let h = 1e-3f32;
        let mut worst = 0.0f32;
        let largest = grad
            .iter()
            .flat_map(|g| g[..3].iter())
            .fold(0.0f32, |a, &b| a.max(b.abs()));
        for i in 0..rgba.len() {
            for c in 0..4 {
                let mut p = rgba.clone();
                p[i][c] += h;
                let up = colour_loss_and_grad(&p, &coverage, &target).0 as f64;
                p[i][c] -= 2.0 * h;
                let down = colour_loss_and_grad(&p, &coverage, &target).0 as f64;
                let fd = ((up - down) / (2.0 * h as f64)) as f32;
                worst = worst.max((fd - grad[i][c]).abs());
            }
        }
        assert!(largest > 1e-3);
        assert!(worst < 2e-3 * largest, "worst {worst}, largest {largest}");
        // Uncovered pixels get no gradient.
        for (g, &m) in grad.iter().zip(&coverage) {
            if m < COLOUR_MIN_COVERAGE {
                assert_eq!(*g, [0.0; 4]);
            }
        }
    }

    #[test]
    fn colour_loss_is_zero_at_the_target() {
        let (rgba, coverage) = views();
        let own = ColourStats::of(&rgba, &coverage);
        let (loss, grad) = colour_loss_and_grad(&rgba, &coverage, &own);
        assert!(loss < 1e-10, "{loss}");
        assert!(grad.iter().all(|g| g.iter().all(|v| v.abs() < 1e-4)));
    }
}
