//! The perceptual losses on the GPU (`loss`, `texture::{conv2d_backward, activation_backward}`
//! for the predictor's layers) against the CPU reference (`reference::loss`, itself
//! finite-difference checked in tests/loss_reference.rs): each kernel on random inputs, the
//! feature extractor forward and backward with every conv variant forced, the composed loss
//! (bit-identical on a second run), and an Adam fit of an image to a style image's Grams.
//!
//! The extractor tests need weights/ from tools/weights.sh (a failure in CI, a loud skip
//! elsewhere).

mod common;
mod style_common;

use common::Rng;
use stylenet::gpu::Gpu;
use stylenet::loss::features::{
    perceptual_features_backward, perceptual_features_forward_train, GpuFeatureExtractor,
};
use stylenet::loss::{self as gpu_loss, content, mask, style, PerceptualLoss, PERCEPTUAL_TAPS};
use stylenet::optim::Adam;
use stylenet::reference::loss as ls;
use stylenet::reference::style as fwd;
use stylenet::reference::style_backward as bwd;
use stylenet::texture::activation_backward::activation_backward;
use stylenet::texture::conv2d::ConvVariant;
use stylenet::texture::conv2d_backward::{conv_layer_backward_input, GpuConvBackward};
use stylenet::texture::gpu_map::GpuMap;
use stylenet::texture::weights::{Activation, Conv2d, Pad, PadMode};
use stylenet::texture::FeatureMap;

fn vec(rng: &mut Rng, n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|_| rng.range(-scale, scale)).collect()
}

fn map(rng: &mut Rng, h: usize, w: usize, c: usize) -> FeatureMap {
    FeatureMap::from_vec(h, w, c, vec(rng, h * w * c, 1.0)).expect("sizes match")
}

/// Worst |a - b| relative to the reference's largest magnitude.
fn rel_diff(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(1e-30f32, |m, v| m.max(v.abs()));
    got.iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max)
        / scale
}

fn up(gpu: &Gpu, m: &FeatureMap) -> GpuMap {
    GpuMap::upload(gpu, "test", m).unwrap()
}

fn down(gpu: &Gpu, m: &GpuMap) -> FeatureMap {
    m.download_blocking(gpu).unwrap()
}

fn variants(gpu: &Gpu) -> Vec<ConvVariant> {
    let v: Vec<ConvVariant> = ConvVariant::ALL
        .into_iter()
        .filter(|v| v.available(gpu))
        .collect();
    if v.len() < ConvVariant::ALL.len() {
        eprintln!("NOTE: only {v:?} available on {}", gpu.describe());
    }
    v
}

const TF_SAME: Pad = Pad {
    top: 0,
    left: 0,
    bottom: 1,
    right: 1,
};
const ONE: Pad = Pad {
    top: 1,
    left: 1,
    bottom: 1,
    right: 1,
};

#[test]
fn depthwise_conv_backward_input_matches_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(11);
    // Zero padding runs the direct gather, or at stride 1 with channels divisible by 4 the
    // flipped depthwise conv on the forward's strip kernel; reflect padding the transposed
    // depthwise conv + fold.
    let uneven = Pad {
        top: 2,
        left: 0,
        bottom: 0,
        right: 2,
    };
    for &(h, w, c, stride, pad, pad_mode) in &[
        (9, 7, 12, 1, ONE, PadMode::Zero),
        (5, 13, 8, 1, uneven, PadMode::Zero),
        (6, 9, 6, 1, ONE, PadMode::Zero),
        (10, 12, 20, 2, TF_SAME, PadMode::Zero),
        (7, 7, 8, 2, TF_SAME, PadMode::Zero),
        // Stride 2 on channel quads runs the strip entry (8-pixel strips, a partial last one;
        // left pads 0, 1 and 2, top pads 0-2); other channel counts the per-value entry.
        (9, 21, 4, 2, ONE, PadMode::Zero),
        (12, 17, 12, 2, uneven, PadMode::Zero),
        (
            8,
            19,
            8,
            2,
            Pad {
                top: 1,
                left: 2,
                bottom: 2,
                right: 1,
            },
            PadMode::Zero,
        ),
        (9, 11, 6, 2, TF_SAME, PadMode::Zero),
        (8, 6, 5, 1, ONE, PadMode::Reflect),
        (9, 8, 4, 2, ONE, PadMode::Reflect),
    ] {
        let layer = Conv2d {
            name: format!("dw{h}x{w}s{stride}"),
            depthwise: true,
            kernel: 3,
            stride,
            in_channels: c,
            out_channels: c,
            pad_mode,
            pad,
            upsample_before: false,
            weight: vec(&mut rng, 9 * c, 0.5),
            bias: vec(&mut rng, c, 0.3),
            norm: None,
            activation: Activation::Relu6,
            residual_from: None,
        };
        let y = fwd::conv_layer_forward(&layer, &map(&mut rng, h, w, c), None, None);
        let dy = map(&mut rng, y.height, y.width, c);
        let want = bwd::conv_layer_backward_input(&layer, &dy, h, w);
        let back = GpuConvBackward::upload(&gpu, &layer).unwrap();
        for variant in variants(&gpu) {
            let mut enc = gpu.encoder();
            let dx =
                conv_layer_backward_input(&gpu, &mut enc, &back, &up(&gpu, &dy), h as u32, w as u32, variant)
                    .unwrap();
            gpu.submit(enc);
            let got = down(&gpu, &dx);
            let e = rel_diff(&got.data, &want.data);
            eprintln!("depthwise {h}x{w}x{c} s{stride} {pad_mode:?} {variant:?}: rel diff {e:.2e}");
            assert!(e < 1e-5, "rel diff {e:.2e}");
        }
    }
}

#[test]
fn activation_backward_matches_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(12);
    // 315 values run the per-value entry, 336 the quads entry.
    let shapes = [(5, 7, 9), (6, 7, 8)];
    for (act, &(h, w, c)) in [Activation::Relu6, Activation::Relu, Activation::Sigmoid]
        .into_iter()
        .flat_map(|a| shapes.iter().map(move |s| (a, s)))
    {
        let mut y = map(&mut rng, h, w, c);
        y.data.iter_mut().for_each(|v| *v *= 8.0);
        fwd::activation_forward(&mut y, act);
        let dy = map(&mut rng, h, w, c);
        let mut want = dy.clone();
        bwd::activation_backward(&mut want, &y, act);
        let g = up(&gpu, &dy);
        let mut enc = gpu.encoder();
        activation_backward(&gpu, &mut enc, &g, &up(&gpu, &y), act).unwrap();
        gpu.submit(enc);
        assert_eq!(down(&gpu, &g).data, want.data, "{act:?} {h}x{w}x{c}");
    }
}

fn fractional_mask(rng: &mut Rng, h: usize, w: usize) -> FeatureMap {
    let data = (0..h * w)
        .map(|_| match rng.below(3) {
            0 => 0.0,
            1 => rng.f32(),
            _ => 1.0,
        })
        .collect();
    FeatureMap::from_vec(h, w, 1, data).unwrap()
}

#[test]
fn masked_losses_match_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(13);
    // A tap of 1/4 resolution: 40x24 masks, 10x6 features, 24 channels; then a 1/2 tap whose
    // feature count crosses the 64-lane reduction many times (and the Gram's 256-pixel
    // chunks: channel quads run the chunked Gram and the quad backward); then 6 channels,
    // which run the per-entry Gram and the per-value backward.
    for &(factor, h, w, c) in &[(4usize, 10usize, 6usize, 24usize), (2, 33, 20, 16), (2, 9, 7, 6)] {
        let m = fractional_mask(&mut rng, h * factor, w * factor);
        let tm = fractional_mask(&mut rng, h * factor, w * factor);
        let f = map(&mut rng, h, w, c);
        let t = map(&mut rng, h, w, c);
        let cw = ls::mask_weights_forward(&m, Some(&tm), factor, c);
        let sw = ls::mask_weights_forward(&m, None, factor, c);
        let gram = ls::gram_forward(&f, &sw);
        let tgram = ls::gram_forward(&t, &sw);
        let (gm, gtm, gf, gt) = (up(&gpu, &m), up(&gpu, &tm), up(&gpu, &f), up(&gpu, &t));
        let mut enc = gpu.encoder();
        let gcw =
            mask::mask_weights_forward(&gpu, &mut enc, &gm, Some(&gtm), factor as u32, c as u32).unwrap();
        let gsw = mask::mask_weights_forward(&gpu, &mut enc, &gm, None, factor as u32, c as u32).unwrap();
        let losses = gpu.storage_zeroed("losses", 8).unwrap();
        content::content_loss_forward(&gpu, &mut enc, &gf, &gt, &gcw, &losses, 0).unwrap();
        let ggram = style::gram_forward(&gpu, &mut enc, &gf, &gsw).unwrap();
        let gtgram = gpu.storage("target gram", &tgram).unwrap();
        style::style_loss_forward(&gpu, &mut enc, &ggram, &gtgram, c as u32, &losses, 1).unwrap();
        let d = GpuMap::zeroed(&gpu, "d", h as u32, w as u32, c as u32).unwrap();
        content::content_loss_backward(&gpu, &mut enc, &gf, &gt, &gcw, 0.3, &d).unwrap();
        style::style_loss_backward(&gpu, &mut enc, &gf, &gsw, &ggram, &gtgram, 2.0, &d).unwrap();
        gpu.submit(enc);
        let tag = format!("1/{factor} {h}x{w}x{c}");
        let e = rel_diff(&down(&gpu, &gcw).data, &cw.data);
        assert!(e < 1e-5, "{tag} content weights: {e:.2e}");
        let e = rel_diff(&down(&gpu, &gsw).data, &sw.data);
        assert!(e < 1e-5, "{tag} style weights: {e:.2e}");
        let e = rel_diff(&gpu.read_blocking::<f32>(&ggram).unwrap(), &gram);
        assert!(e < 1e-5, "{tag} gram: {e:.2e}");
        let l: Vec<f32> = gpu.read_blocking(&losses).unwrap();
        let (wc, ws) = (
            ls::content_loss_forward(&f, &t, &cw),
            ls::style_loss_forward(&gram, &tgram),
        );
        eprintln!("{tag}: content {} vs {wc}, style {} vs {ws}", l[0], l[1]);
        assert!((l[0] - wc).abs() < 1e-5 * wc && wc > 0.0, "{tag} content");
        assert!((l[1] - ws).abs() < 1e-4 * ws && ws > 0.0, "{tag} style");
        let mut want = ls::content_loss_backward(&f, &t, &cw, 0.3);
        let s = ls::style_loss_backward(&f, &sw, &gram, &tgram, 2.0);
        want.data.iter_mut().zip(&s.data).for_each(|(a, b)| *a += b);
        let e = rel_diff(&down(&gpu, &d).data, &want.data);
        eprintln!("{tag}: d features rel diff {e:.2e}");
        assert!(e < 1e-4, "{tag} d features: {e:.2e}");
    }
}

#[test]
fn composite_matches_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(14);
    let (x, m) = (map(&mut rng, 6, 5, 3), fractional_mask(&mut rng, 6, 5));
    let mut enc = gpu.encoder();
    let gm = up(&gpu, &m);
    let y = mask::composite_forward(&gpu, &mut enc, &up(&gpu, &x), &gm).unwrap();
    let d = mask::composite_backward(&gpu, &mut enc, &up(&gpu, &x), &gm).unwrap();
    gpu.submit(enc);
    assert_eq!(down(&gpu, &y).data, ls::composite_forward(&x, &m).data);
    assert_eq!(down(&gpu, &d).data, ls::composite_backward(&x, &m).data);
}

#[test]
fn perceptual_features_match_reference() {
    let Some(w) = style_common::weights() else { return };
    let gpu = common::gpu();
    let mut rng = Rng(15);
    let mut ex = GpuFeatureExtractor::upload(&gpu, &w.predictor, &PERCEPTUAL_TAPS).unwrap();
    for (h, wd) in [(64usize, 64usize), (48, 32)] {
        let mut image = map(&mut rng, h, wd, 3);
        image.data.iter_mut().for_each(|v| *v = 0.5 + 0.5 * *v);
        let (feats, tape) =
            ls::perceptual_features_forward_train(&w.predictor, &image, &PERCEPTUAL_TAPS).unwrap();
        let d_taps: Vec<FeatureMap> = feats
            .iter()
            .map(|f| map(&mut rng, f.height, f.width, f.channels))
            .collect();
        let want = ls::perceptual_features_backward(&w.predictor, &tape, &d_taps);
        let gd: Vec<GpuMap> = d_taps.iter().map(|d| up(&gpu, d)).collect();
        for variant in variants(&gpu) {
            ex.variant = variant;
            let mut enc = gpu.encoder();
            let (gf, gtape) =
                perceptual_features_forward_train(&gpu, &mut enc, &ex, &up(&gpu, &image)).unwrap();
            let dx = perceptual_features_backward(&gpu, &mut enc, &ex, &gtape, &gd).unwrap();
            gpu.submit(enc);
            for (t, (g, f)) in gf.iter().zip(&feats).enumerate() {
                let e = rel_diff(&down(&gpu, g).data, &f.data);
                eprintln!(
                    "{h}x{wd} {variant:?} tap {}: rel diff {e:.2e}",
                    PERCEPTUAL_TAPS[t]
                );
                assert!(e < 1e-4, "tap {t}: {e:.2e}");
            }
            let got = down(&gpu, &dx);
            let e = rel_diff(&got.data, &want.data);
            eprintln!("{h}x{wd} {variant:?} d image: rel diff {e:.2e}");
            assert!(e < 1e-4, "d image: {e:.2e}");
            // The tap gradients are inputs: left unchanged.
            assert_eq!(down(&gpu, &gd[3]).data, d_taps[3].data);
        }
    }
}

/// A render-like view: a smooth image inside a disc with a soft edge, black outside.
fn disc_view(rng: &mut Rng, n: usize, radius: f32, phase: f32) -> (FeatureMap, FeatureMap) {
    let mut image = FeatureMap::zeros(n, n, 3);
    let mut mask = FeatureMap::zeros(n, n, 1);
    let cx = n as f32 / 2.0 + rng.range(-1.0, 1.0);
    for y in 0..n {
        for x in 0..n {
            let d = ((x as f32 + 0.5 - cx).powi(2) + (y as f32 + 0.5 - n as f32 / 2.0).powi(2)).sqrt();
            let m = (radius - d + 0.5).clamp(0.0, 1.0);
            mask.data[y * n + x] = m;
            for c in 0..3 {
                let t = (x as f32 * 0.4 + y as f32 * 0.25 * (c + 1) as f32 + phase).sin();
                image.data[(y * n + x) * 3 + c] = m * (0.5 + 0.4 * t + 0.05 * rng.range(-1.0, 1.0));
            }
        }
    }
    (image, mask)
}

#[test]
fn perceptual_loss_and_grad_matches_reference() {
    let Some(w) = style_common::weights() else { return };
    let gpu = common::gpu();
    let mut rng = Rng(16);
    let n = 48;
    let views: Vec<_> = (0..2).map(|k| disc_view(&mut rng, n, 18.0, k as f32)).collect();
    let content: Vec<_> = (0..2)
        .map(|k| disc_view(&mut rng, n, 16.0, 2.0 + k as f32))
        .collect();
    let styles: Vec<_> = (0..2)
        .map(|k| disc_view(&mut rng, n, 20.0, 5.0 + k as f32))
        .collect();
    let cpu = |v: &[(FeatureMap, FeatureMap)]| -> (Vec<FeatureMap>, Vec<FeatureMap>) {
        (
            v.iter().map(|p| p.0.clone()).collect(),
            v.iter().map(|p| p.1.clone()).collect(),
        )
    };
    let ((ri, rm), (ci, cm), (si, sm)) = (cpu(&views), cpu(&content), cpu(&styles));
    let targets = ls::perceptual_targets(&w.predictor, &PERCEPTUAL_TAPS, &ci, &cm, &si, &sm).unwrap();
    let (wc, ws, wd) = ls::perceptual_loss_and_grad(
        &w.predictor,
        &PERCEPTUAL_TAPS,
        &targets,
        &ri,
        &rm,
        gpu_loss::CONTENT_WEIGHT,
        gpu_loss::STYLE_WEIGHT,
    )
    .unwrap();
    let g = |v: &[FeatureMap]| -> Vec<GpuMap> { v.iter().map(|m| up(&gpu, m)).collect() };
    let mut loss = PerceptualLoss::new(&gpu, &w).unwrap();
    loss.targets(&gpu, &g(&ci), &g(&cm), &g(&si), &g(&sm)).unwrap();
    let (gri, grm) = (g(&ri), g(&rm));
    let r = loss.loss_and_grad_blocking(&gpu, &gri, &grm).unwrap();
    eprintln!("content {} vs {wc}, style {} vs {ws}", r.content, r.style);
    assert!(wc > 0.0 && ws > 0.0);
    assert!(
        (r.content - wc).abs() < 1e-4 * wc,
        "content {} vs {wc}",
        r.content
    );
    assert!((r.style - ws).abs() < 1e-4 * ws, "style {} vs {ws}", r.style);
    let again = loss.loss_and_grad_blocking(&gpu, &gri, &grm).unwrap();
    assert_eq!(
        (again.content, again.style),
        (r.content, r.style),
        "not deterministic"
    );
    for (v, (d, want)) in r.d_rendered.iter().zip(&wd).enumerate() {
        let got = down(&gpu, d);
        let e = rel_diff(&got.data, &want.data);
        eprintln!("view {v}: d rendered rel diff {e:.2e}");
        assert!(e < 1e-3, "view {v}: {e:.2e}");
        assert_eq!(
            got.data,
            down(&gpu, &again.d_rendered[v]).data,
            "not deterministic"
        );
        for (p, &m) in rm[v].data.iter().enumerate() {
            if m == 0.0 {
                assert_eq!(&got.data[p * 3..p * 3 + 3], &[0.0; 3], "background pixel {p}");
            }
        }
    }
    assert!(loss
        .loss_blocking(&gpu, &gri, &grm)
        .unwrap()
        .d_rendered
        .is_empty());
}

/// An image optimized by Adam on the GPU gradient toward a style image's Grams (content
/// weight 0): the style loss falls by a large factor, and background pixels never move.
#[test]
fn adam_on_style_loss_matches_style_grams() {
    let Some(w) = style_common::weights() else { return };
    let gpu = common::gpu();
    let mut rng = Rng(17);
    let n = 64;
    let (start, m) = disc_view(&mut rng, n, 26.0, 0.0);
    // The style: stripes of saturated colours, a Gram far from the start's.
    let (mut style_img, sm) = disc_view(&mut rng, n, 28.0, 1.0);
    for y in 0..n {
        for x in 0..n {
            let stripe = ((x + 2 * y) / 5) % 3;
            let px = &mut style_img.data[(y * n + x) * 3..][..3];
            let m = sm.data[y * n + x];
            px.iter_mut()
                .enumerate()
                .for_each(|(c, v)| *v = m * if c == stripe { 0.95 } else { 0.05 });
        }
    }
    let mut loss = PerceptualLoss::new(&gpu, &w).unwrap();
    loss.content_weight = 0.0;
    loss.style_weight = 1.0;
    let gm = up(&gpu, &m);
    loss.targets(
        &gpu,
        &[up(&gpu, &start)],
        std::slice::from_ref(&gm),
        &[up(&gpu, &style_img)],
        &[up(&gpu, &sm)],
    )
    .unwrap();
    let mut x = start.data.clone();
    let mut adam = Adam::new(x.len(), 0.05);
    let mut first = None;
    let mut last = 0.0;
    for step in 0..50 {
        let image = FeatureMap::from_vec(n, n, 3, x.clone()).unwrap();
        let r = loss
            .loss_and_grad_blocking(&gpu, &[up(&gpu, &image)], std::slice::from_ref(&gm))
            .unwrap();
        let d = down(&gpu, &r.d_rendered[0]);
        for (p, &mv) in m.data.iter().enumerate() {
            if mv == 0.0 {
                assert_eq!(
                    &d.data[p * 3..p * 3 + 3],
                    &[0.0; 3],
                    "step {step}: background pixel {p}"
                );
            }
        }
        if step % 10 == 0 {
            eprintln!("step {step}: style loss {:.4e}", r.style);
        }
        first.get_or_insert(r.style);
        last = r.style;
        adam.step(&mut x, &d.data).unwrap();
        x.iter_mut().for_each(|v| *v = v.clamp(0.0, 1.0));
    }
    let first = first.unwrap();
    eprintln!("style loss {first:.4e} -> {last:.4e} ({:.1}x)", first / last);
    assert!(last < first / 10.0, "style loss {first:.4e} -> {last:.4e}");
    for (p, &mv) in m.data.iter().enumerate() {
        if mv == 0.0 {
            assert_eq!(
                &x[p * 3..p * 3 + 3],
                &start.data[p * 3..p * 3 + 3],
                "background pixel {p} moved"
            );
        }
    }
}

/// Nothing covered: the content loss and the whole gradient are exactly zero (the style loss
/// is then the target Grams' own size); sides that are not multiples of 16 are refused.
#[test]
fn empty_coverage_gives_zero_gradient_and_bad_sizes_are_refused() {
    let Some(w) = style_common::weights() else { return };
    let gpu = common::gpu();
    let mut rng = Rng(18);
    let n = 32;
    let (image, m) = disc_view(&mut rng, n, 12.0, 0.0);
    let mut loss = PerceptualLoss::new(&gpu, &w).unwrap();
    let (gi, gm) = (up(&gpu, &image), up(&gpu, &m));
    loss.targets(
        &gpu,
        std::slice::from_ref(&gi),
        std::slice::from_ref(&gm),
        std::slice::from_ref(&gi),
        std::slice::from_ref(&gm),
    )
    .unwrap();
    let empty = up(&gpu, &FeatureMap::zeros(n, n, 1));
    let r = loss
        .loss_and_grad_blocking(&gpu, std::slice::from_ref(&gi), std::slice::from_ref(&empty))
        .unwrap();
    assert_eq!(r.content, 0.0);
    assert!(r.style > 0.0, "the target's Grams are not zero");
    assert!(down(&gpu, &r.d_rendered[0]).data.iter().all(|&v| v == 0.0));
    // The same view as its own target: both losses exactly zero.
    let r = loss
        .loss_and_grad_blocking(&gpu, std::slice::from_ref(&gi), std::slice::from_ref(&gm))
        .unwrap();
    assert_eq!((r.content, r.style), (0.0, 0.0));
    let odd = up(&gpu, &FeatureMap::zeros(24, 24, 3));
    let odd_mask = up(&gpu, &FeatureMap::zeros(24, 24, 1));
    assert!(loss.loss_and_grad_blocking(&gpu, &[odd], &[odd_mask]).is_err());
    assert!(loss.loss_and_grad_blocking(&gpu, &[], &[]).is_err());
}

/// The fine-tuning seam: `PerceptualViewLoss` on premultiplied RGBA slices gives the CPU
/// reference's loss, and its gradient is the reference's d(rendered) / coverage (the chain
/// rule through un-premultiplying), zero on uncovered pixels and for alpha.
#[test]
fn view_loss_matches_reference_on_premultiplied_renders() {
    use stylenet::finetune::ViewLoss;
    use stylenet::loss::view::PerceptualViewLoss;
    let Some(w) = style_common::weights() else { return };
    let gpu = common::gpu();
    let mut rng = Rng(19);
    let n = 32;
    let premultiplied = |views: &[(FeatureMap, FeatureMap)]| -> (Vec<[f32; 4]>, Vec<f32>) {
        let mut rgba = Vec::new();
        let mut cov = Vec::new();
        for (image, mask) in views {
            for (p, &m) in image.data.chunks_exact(3).zip(&mask.data) {
                rgba.push([p[0], p[1], p[2], m]);
                cov.push(m);
            }
        }
        (rgba, cov)
    };
    // disc_view's images are already premultiplied by their coverage.
    let render: Vec<_> = (0..2).map(|k| disc_view(&mut rng, n, 12.0, k as f32)).collect();
    let content: Vec<_> = (0..2)
        .map(|k| disc_view(&mut rng, n, 11.0, 3.0 + k as f32))
        .collect();
    let styles: Vec<_> = (0..2)
        .map(|k| disc_view(&mut rng, n, 13.0, 6.0 + k as f32))
        .collect();
    let (rr, rc) = premultiplied(&render);
    let (cr, cc) = premultiplied(&content);
    let (sr, sc) = premultiplied(&styles);
    let mut view_loss = PerceptualViewLoss::new(&gpu, &w, n as u32, n as u32, &cr, &cc, &sr, &sc).unwrap();
    let (total, terms, d) = pollster::block_on(view_loss.loss_and_grad(&gpu, &rr, &rc)).unwrap();
    // The reference on un-premultiplied colour.
    let unpremultiply = |views: &[(FeatureMap, FeatureMap)]| -> (Vec<FeatureMap>, Vec<FeatureMap>) {
        let images = views
            .iter()
            .map(|(im, m)| {
                let mut u = im.clone();
                for (p, &mv) in u.data.chunks_exact_mut(3).zip(&m.data) {
                    let inv = if mv > 0.0 { 1.0 / mv } else { 0.0 };
                    p.iter_mut().for_each(|v| *v *= inv);
                }
                u
            })
            .collect();
        (images, views.iter().map(|v| v.1.clone()).collect())
    };
    let ((ri, rm), (ci, cm), (si, sm)) = (
        unpremultiply(&render),
        unpremultiply(&content),
        unpremultiply(&styles),
    );
    let targets = ls::perceptual_targets(&w.predictor, &PERCEPTUAL_TAPS, &ci, &cm, &si, &sm).unwrap();
    let (beta, gamma) = (gpu_loss::CONTENT_WEIGHT, gpu_loss::STYLE_WEIGHT);
    let (c, s, wd) =
        ls::perceptual_loss_and_grad(&w.predictor, &PERCEPTUAL_TAPS, &targets, &ri, &rm, beta, gamma)
            .unwrap();
    let want = beta * c + gamma * s;
    eprintln!("view loss {total} vs {want}, terms {terms:?}");
    assert!(
        (total - want).abs() < 1e-4 * want && want > 0.0,
        "{total} vs {want}"
    );
    assert_eq!(d.len(), rr.len());
    let mut expect = Vec::new();
    let mut got = Vec::new();
    for (v, g) in wd.iter().enumerate() {
        for (p, (gp, &m)) in g.data.chunks_exact(3).zip(&rm[v].data).enumerate() {
            let dv = d[v * n * n + p];
            assert_eq!(dv[3], 0.0);
            if m == 0.0 {
                assert_eq!(&dv[..3], &[0.0; 3], "view {v} pixel {p}");
                continue;
            }
            expect.extend(gp.iter().map(|x| x / m));
            got.extend_from_slice(&dv[..3]);
        }
    }
    let e = rel_diff(&got, &expect);
    eprintln!("view loss d rgba rel diff {e:.2e}");
    assert!(e < 1e-3, "rel diff {e:.2e}");
}
