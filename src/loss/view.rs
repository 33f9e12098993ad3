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

/// Coverage-weighted mean and standard deviation per channel of the colour the views show,
/// in CIELAB (D65) divided by 100, pooled over all views. The stored colour is sRGB-encoded;
/// the ablation's judge (tools/judge.py) measures colour in the same space, and the sRGB
/// statistics disagreed with it (docs/finetune-ablation.md, session 10).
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
/// The distances' floor in their gradients (at the target the term has none).
const COLOUR_NORM_EPS: f32 = 1e-6;

/// CIELAB / 100 of an sRGB-encoded colour, and its Jacobian `j[lab channel][rgb channel]`.
/// Values outside [0, 1] follow the curves' own formulas (the decode's linear piece below
/// 0.04045; cube roots of the XYZ a colour outside the gamut gives).
pub fn srgb_to_lab(rgb: [f32; 3]) -> ([f32; 3], [[f32; 3]; 3]) {
    // sRGB decode and its derivative.
    let mut lin = [0.0f64; 3];
    let mut dlin = [0.0f64; 3];
    for c in 0..3 {
        let v = rgb[c] as f64;
        if v <= 0.04045 {
            lin[c] = v / 12.92;
            dlin[c] = 1.0 / 12.92;
        } else {
            let b = (v + 0.055) / 1.055;
            lin[c] = b.powf(2.4);
            dlin[c] = 2.4 * b.powf(1.4) / 1.055;
        }
    }
    // Linear RGB to XYZ, normalised by the D65 white.
    const M: [[f64; 3]; 3] = [
        [0.4124, 0.3576, 0.1805],
        [0.2126, 0.7152, 0.0722],
        [0.0193, 0.1192, 0.9505],
    ];
    const WHITE: [f64; 3] = [0.95047, 1.0, 1.08883];
    let mut f = [0.0f64; 3];
    let mut df = [0.0f64; 3];
    let mut dxyz = [[0.0f64; 3]; 3];
    for i in 0..3 {
        let t: f64 = (0..3).map(|c| M[i][c] * lin[c]).sum::<f64>() / WHITE[i];
        for c in 0..3 {
            dxyz[i][c] = M[i][c] * dlin[c] / WHITE[i];
        }
        const EPS: f64 = 216.0 / 24389.0;
        const KAPPA: f64 = 24389.0 / 27.0;
        if t > EPS {
            f[i] = t.cbrt();
            df[i] = f[i] / (3.0 * t);
        } else {
            f[i] = (KAPPA * t + 16.0) / 116.0;
            df[i] = KAPPA / 116.0;
        }
    }
    // L = 116 fy - 16, a = 500 (fx - fy), b = 200 (fy - fz); all / 100.
    const ROWS: [[f64; 3]; 3] = [[0.0, 1.16, 0.0], [5.0, -5.0, 0.0], [0.0, 2.0, -2.0]];
    let mut lab = [0.0f32; 3];
    let mut j = [[0.0f32; 3]; 3];
    for k in 0..3 {
        let offset = if k == 0 { -0.16 } else { 0.0 };
        lab[k] = ((0..3).map(|i| ROWS[k][i] * f[i]).sum::<f64>() + offset) as f32;
        for c in 0..3 {
            j[k][c] = (0..3).map(|i| ROWS[k][i] * df[i] * dxyz[i][c]).sum::<f64>() as f32;
        }
    }
    (lab, j)
}

impl ColourStats {
    /// Of `rgba` (premultiplied by `coverage`) and `coverage`, as the renderer gives them.
    pub fn of(rgba: &[[f32; 4]], coverage: &[f32]) -> ColourStats {
        let (mut w, mut s, mut s2) = (0.0f64, [0.0f64; 3], [0.0f64; 3]);
        for (p, &m) in rgba.iter().zip(coverage) {
            if m < COLOUR_MIN_COVERAGE {
                continue;
            }
            w += m as f64;
            let (lab, _) = srgb_to_lab([p[0] / m, p[1] / m, p[2] / m]);
            for c in 0..3 {
                let u = lab[c] as f64;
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

/// The colour term: `|mean - T.mean| + |std - T.std|` (Euclidean norms over the three channels,
/// as the ablation's judge measures colour) of the views' `ColourStats` (CIELAB / 100) against
/// `target`, and its gradient with respect to `rgba`
/// (premultiplied; alpha's 0). Coverage is taken as given (the renderer's gradient to it is
/// not followed).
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
    let dm: [f32; 3] = std::array::from_fn(|c| stats.mean[c] - target.mean[c]);
    let ds: [f32; 3] = std::array::from_fn(|c| stats.std[c] - target.std[c]);
    let norm = |v: [f32; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    let (nm, ns) = (norm(dm), norm(ds));
    let loss = nm + ns;
    let dmean: [f32; 3] = std::array::from_fn(|c| dm[c] / nm.max(COLOUR_NORM_EPS));
    let dstd: [f32; 3] =
        std::array::from_fn(|c| ds[c] / ns.max(COLOUR_NORM_EPS) / stats.std[c].max(COLOUR_STD_EPS));
    // With l = lab(u), u = p / m and weights m: d mean / d l_i = m_i / W, d std / d l_i =
    // m_i (l_i - mean) / (W std); d l_i / d u_i is the conversion's Jacobian and d u_i / d p_i
    // = 1 / m_i.
    let inv_w = 1.0 / stats.weight;
    for ((g, p), &m) in grad.iter_mut().zip(rgba).zip(coverage) {
        if m < COLOUR_MIN_COVERAGE {
            continue;
        }
        let (lab, j) = srgb_to_lab([p[0] / m, p[1] / m, p[2] / m]);
        let dl: [f32; 3] = std::array::from_fn(|k| inv_w * (dmean[k] + dstd[k] * (lab[k] - stats.mean[k])));
        for c in 0..3 {
            g[c] = (0..3).map(|k| dl[k] * j[k][c]).sum();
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
    fn lab_matches_known_values_and_its_jacobian() {
        // White, black, mid grey and sRGB red (CIELAB D65; red by the same matrix as the
        // judge's: L 53.24, a 80.09, b 67.20).
        let cases = [
            ([1.0, 1.0, 1.0], [1.0, 0.0, 0.0]),
            ([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]),
            ([0.5, 0.5, 0.5], [0.5339, 0.0, 0.0]),
            ([1.0, 0.0, 0.0], [0.5324, 0.8009, 0.6720]),
        ];
        for (rgb, want) in cases {
            let (lab, _) = srgb_to_lab(rgb);
            for k in 0..3 {
                assert!(
                    (lab[k] - want[k]).abs() < 2e-3,
                    "{rgb:?}: {lab:?} against {want:?}"
                );
            }
        }
        let h = 1e-3f32;
        for rgb in [[0.3, 0.6, 0.2], [0.02, 0.9, 0.5], [0.8, 0.01, 0.03]] {
            let (_, j) = srgb_to_lab(rgb);
            for c in 0..3 {
                let (mut up, mut down) = (rgb, rgb);
                up[c] += h;
                down[c] -= h;
                let (lu, ld) = (srgb_to_lab(up).0, srgb_to_lab(down).0);
                for k in 0..3 {
                    let fd = (lu[k] - ld[k]) / (2.0 * h);
                    assert!(
                        (fd - j[k][c]).abs() < 2e-3 * (1.0 + fd.abs()),
                        "{rgb:?} {k} {c}: {fd} {}",
                        j[k][c]
                    );
                }
            }
        }
    }

    #[test]
    fn colour_stats_weigh_covered_pixels_only() {
        // White at coverage 1, a pixel below the floor, black at coverage 0.5.
        let rgba = vec![[1.0, 1.0, 1.0, 1.0], [0.1, 0.1, 0.1, 0.2], [0.0, 0.0, 0.0, 0.5]];
        let coverage = vec![1.0, 0.2, 0.5];
        let s = ColourStats::of(&rgba, &coverage);
        assert!((s.weight - 1.5).abs() < 1e-6);
        // L / 100 is 1 and 0, weighted 2:1.
        assert!((s.mean[0] - 2.0 / 3.0).abs() < 1e-4, "{:?}", s.mean);
        assert!(s.mean[1].abs() < 1e-3 && s.mean[2].abs() < 1e-3, "{:?}", s.mean);
        assert!((s.std[0] - 2f32.sqrt() / 3.0).abs() < 1e-4, "{:?}", s.std);
        assert!(s.std[1] < 1e-3, "{:?}", s.std);
    }

    #[test]
    fn colour_gradient_matches_finite_differences() {
        let (rgba, coverage) = views();
        let target = ColourStats {
            mean: [0.5, 0.1, -0.1],
            std: [0.05, 0.2, 0.15],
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
