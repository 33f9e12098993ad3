//! The CPU reference of the perceptual losses (`reference::loss`) and the depthwise conv input
//! gradient (`reference::style_backward`) against central finite differences of the CPU
//! forwards: each op on small random shapes, the feature extractor on the real predictor's
//! layers at 16^2 and 32^2, and the whole loss end to end. Mask weights against hand values.
//! The predictor tests need weights/ from tools/weights.sh (a failure in CI, a loud skip
//! elsewhere).
//!
//! Every check of a backward is on a scalar loss L = sum(R * f(x)) with a fixed random R (or
//! the loss itself), in f64 from f32 forwards.

mod common;
mod style_common;

use common::Rng;
use stylenet::loss::PERCEPTUAL_TAPS;
use stylenet::reference::loss as ls;
use stylenet::reference::style as fwd;
use stylenet::reference::style_backward as bwd;
use stylenet::texture::weights::{Activation, Layer, Pad, StyleNetwork};
use stylenet::texture::FeatureMap;

fn vec(rng: &mut Rng, n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|_| rng.range(-scale, scale)).collect()
}

fn map(rng: &mut Rng, h: usize, w: usize, c: usize) -> FeatureMap {
    FeatureMap::from_vec(h, w, c, vec(rng, h * w * c, 1.0)).expect("sizes match")
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum()
}

/// Central differences of `loss` along `directions` against `grad . v`; the worst relative
/// error, each probe's the smallest over `steps` (small steps drown in f32 rounding, large
/// ones cross kinks: a wrong gradient fails at every step), plain and Richardson-extrapolated.
/// Relative to the larger value,
/// floored at 1e-2 of the derivative's size without cancellation (as tests/style_backward.rs).
fn check_fd(
    what: &str,
    params: &[f32],
    grad: &[f32],
    directions: &[Vec<f32>],
    steps: &[f32],
    loss: &dyn Fn(&[f32]) -> f64,
) -> f64 {
    let gmax = grad.iter().fold(0f32, |m, g| m.max(g.abs())) as f64;
    assert!(gmax > 0.0, "{what}: the analytic gradient is all zero");
    let mut worst = 0f64;
    for v in directions {
        let g = dot(grad, v);
        let vmax = v.iter().fold(0f32, |m, x| m.max(x.abs())) as f64;
        let size = grad
            .iter()
            .zip(v)
            .map(|(a, b)| (*a as f64 * *b as f64).abs())
            .sum::<f64>()
            .max(gmax * vmax);
        let mut best = (f64::INFINITY, 0.0);
        let at = |t: f32| -> Vec<f32> { params.iter().zip(v).map(|(p, d)| p + t * d).collect() };
        let central = |h: f32| (loss(&at(h)) - loss(&at(-h))) / (2.0 * h as f64);
        for &h in steps {
            let fd = central(h);
            // With Richardson's extrapolation from h and h / 2 (cancels the h^2 term, so a
            // step large enough to clear f32 rounding stays accurate on curved losses).
            let rich = if steps == LINEAR {
                fd
            } else {
                (4.0 * central(h / 2.0) - fd) / 3.0
            };
            for fd in [fd, rich] {
                let err = (fd - g).abs() / fd.abs().max(g.abs()).max(1e-2 * size);
                if err < best.0 {
                    best = (err, fd);
                }
            }
        }
        if best.0 > 1e-2 {
            eprintln!(
                "  {what}: analytic {g:.6e} finite difference {:.6e} (rel err {:.2e})",
                best.1, best.0
            );
        }
        worst = worst.max(best.0);
    }
    eprintln!(
        "{what}: {} probes, worst relative error {worst:.2e}",
        directions.len()
    );
    worst
}

/// Random +-1 directions and `axes` random one-hot ones.
fn directions(rng: &mut Rng, n: usize, count: usize, axes: usize) -> Vec<Vec<f32>> {
    let mut out: Vec<Vec<f32>> = (0..count)
        .map(|_| {
            (0..n)
                .map(|_| if rng.below(2) == 0 { -1.0 } else { 1.0 })
                .collect()
        })
        .collect();
    for _ in 0..axes {
        let mut v = vec![0.0; n];
        v[rng.below(n as u32) as usize] = 1.0;
        out.push(v);
    }
    out
}

const FD_STEPS: &[f32] = &[1e-1, 3e-2, 1e-2, 3e-3, 1e-3];
const LINEAR: &[f32] = &[0.5];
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
fn depthwise_conv2d_backward_input_matches_finite_differences() {
    let mut rng = Rng(1);
    for &(h, w, c, stride, pad) in &[(7, 6, 5, 1, ONE), (8, 9, 3, 2, TF_SAME), (5, 5, 4, 2, ONE)] {
        let x = map(&mut rng, h, w, c);
        let weight = vec(&mut rng, 9 * c, 1.0);
        let bias = vec(&mut rng, c, 1.0);
        let y = fwd::depthwise_conv2d_forward(&x, &weight, &bias, 3, stride, pad);
        let r = vec(&mut rng, y.data.len(), 1.0);
        let dy = FeatureMap::from_vec(y.height, y.width, c, r.clone()).unwrap();
        let dx = bwd::depthwise_conv2d_backward_input(&dy, &weight, 3, stride, pad, h, w);
        let loss = |v: &[f32]| {
            let xm = FeatureMap::from_vec(h, w, c, v.to_vec()).unwrap();
            dot(
                &fwd::depthwise_conv2d_forward(&xm, &weight, &bias, 3, stride, pad).data,
                &r,
            )
        };
        let dirs = directions(&mut rng, x.data.len(), 3, 6);
        let e = check_fd(
            &format!("depthwise {h}x{w}x{c} s{stride}"),
            &x.data,
            &dx.data,
            &dirs,
            LINEAR,
            &loss,
        );
        assert!(e < 1e-3, "relative error {e:.2e}");
    }
}

#[test]
fn mask_weights_forward_gives_covered_fractions() {
    // 4x4 mask, left half covered, one more pixel at (0, 2): factor 2 footprints cover
    // 4/4, 1/4 (top row) and 4/4, 0 (bottom row): raw 1, 0.25, 1, 0, sum 2.25.
    let mut m = FeatureMap::zeros(4, 4, 1);
    for y in 0..4 {
        for x in 0..2 {
            m.data[y * 4 + x] = 1.0;
        }
    }
    m.data[2] = 1.0;
    let c = 8.0;
    let w = ls::mask_weights_forward(&m, None, 2, 8);
    let want = [1.0, 0.25, 1.0, 0.0].map(|v: f32| v / (c * 2.25));
    assert_eq!((w.height, w.width, w.channels), (2, 2, 1));
    for (a, b) in w.data.iter().zip(want) {
        assert!((a - b).abs() < 1e-7, "{:?} vs {want:?}", w.data);
    }
    // With a target mask covering only the top half: raw 1 * 1, 0.25 * 1, 0, 0.
    let mut t = FeatureMap::zeros(4, 4, 1);
    t.data[..8].iter_mut().for_each(|v| *v = 1.0);
    let w = ls::mask_weights_forward(&m, Some(&t), 2, 8);
    let want = [1.0, 0.25, 0.0, 0.0].map(|v: f32| v / (c * 1.25));
    for (a, b) in w.data.iter().zip(want) {
        assert!((a - b).abs() < 1e-7, "{:?} vs {want:?}", w.data);
    }
    // Nothing covered: all zeros (no division by zero).
    let w = ls::mask_weights_forward(&FeatureMap::zeros(4, 4, 1), None, 4, 3);
    assert_eq!(w.data, vec![0.0]);
}

fn fractional_mask(rng: &mut Rng, h: usize, w: usize) -> FeatureMap {
    // A third of pixels uncovered, a third partly covered.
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
fn content_loss_backward_matches_finite_differences() {
    let mut rng = Rng(2);
    let (h, w, c) = (6, 5, 7);
    let f = map(&mut rng, h, w, c);
    let t = map(&mut rng, h, w, c);
    let mask = fractional_mask(&mut rng, 2 * h, 2 * w);
    let tmask = fractional_mask(&mut rng, 2 * h, 2 * w);
    let weights = ls::mask_weights_forward(&mask, Some(&tmask), 2, c);
    // The value: a mean of squared differences over covered pixels, by hand.
    let mut want = 0f64;
    for p in 0..h * w {
        let d2: f64 = (0..c)
            .map(|k| (f.data[p * c + k] as f64 - t.data[p * c + k] as f64).powi(2))
            .sum();
        want += weights.data[p] as f64 * d2;
    }
    let got = ls::content_loss_forward(&f, &t, &weights);
    assert!((got as f64 - want).abs() < 1e-5 * want, "{got} vs {want}");
    let d = ls::content_loss_backward(&f, &t, &weights, 0.7);
    let loss = |v: &[f32]| {
        0.7 * ls::content_loss_forward(&FeatureMap::from_vec(h, w, c, v.to_vec()).unwrap(), &t, &weights)
            as f64
    };
    let dirs = directions(&mut rng, f.data.len(), 3, 6);
    let e = check_fd("content loss", &f.data, &d.data, &dirs, FD_STEPS, &loss);
    assert!(e < 1e-2, "relative error {e:.2e}");
}

#[test]
fn style_loss_backward_matches_finite_differences() {
    let mut rng = Rng(3);
    let (h, w, c) = (5, 6, 6);
    let f = map(&mut rng, h, w, c);
    let mask = fractional_mask(&mut rng, 4 * h, 4 * w);
    let weights = ls::mask_weights_forward(&mask, None, 4, c);
    let style = map(&mut rng, h, w, c);
    let target = ls::gram_forward(
        &style,
        &FeatureMap::from_vec(h, w, 1, vec![1.0 / (c * h * w) as f32; h * w]).unwrap(),
    );
    let gram = ls::gram_forward(&f, &weights);
    // Symmetric, and a weighted mean of outer products.
    for a in 0..c {
        for b in 0..c {
            assert_eq!(gram[a * c + b], gram[b * c + a]);
        }
        assert!(gram[a * c + a] >= 0.0);
    }
    let d = ls::style_loss_backward(&f, &weights, &gram, &target, 1.3);
    let loss = |v: &[f32]| {
        let fm = FeatureMap::from_vec(h, w, c, v.to_vec()).unwrap();
        1.3 * ls::style_loss_forward(&ls::gram_forward(&fm, &weights), &target) as f64
    };
    let dirs = directions(&mut rng, f.data.len(), 3, 6);
    let e = check_fd("style loss", &f.data, &d.data, &dirs, FD_STEPS, &loss);
    assert!(e < 1e-2, "relative error {e:.2e}");
}

/// The predictor with every ReLU6 replaced by a sigmoid: the same layers, strides, padding
/// and residual routing, but smooth, so finite differences resolve its gradient (the real
/// one has thousands of pixels at ReLU6's kinks at 0 and 6, and a step small enough to cross
/// none drowns in f32 rounding).
fn smooth(net: &StyleNetwork) -> StyleNetwork {
    let mut net = net.clone();
    for l in &mut net.layers {
        if let Layer::Conv(c) = l {
            if c.activation == Activation::Relu6 {
                c.activation = Activation::Sigmoid;
            }
        }
    }
    net
}

fn smooth_image(rng: &mut Rng, n: usize) -> FeatureMap {
    let (a, b) = (rng.range(0.5, 2.0), rng.range(0.5, 2.0));
    let mut m = FeatureMap::zeros(n, n, 3);
    for y in 0..n {
        for x in 0..n {
            for c in 0..3 {
                let t = (x as f32 * a + y as f32 * b + c as f32 * 2.0) / n as f32 * 6.0;
                m.data[(y * n + x) * 3 + c] = 0.5 + 0.4 * t.sin() + 0.05 * rng.range(-1.0, 1.0);
            }
        }
    }
    m
}

/// Probe errors of the extractor's backward at 16^2 and 32^2 for L = sum_t R_t . F_t.
fn feature_fd_errors(net: &StyleNetwork, rng: &mut Rng) -> Vec<f64> {
    let mut errors = Vec::new();
    for n in [16, 32] {
        let image = smooth_image(rng, n);
        let (feats, tape) = ls::perceptual_features_forward_train(net, &image, &PERCEPTUAL_TAPS).unwrap();
        let expect = [(n / 2, 16), (n / 4, 24), (n / 8, 32), (n / 16, 64)];
        for (f, (s, c)) in feats.iter().zip(expect) {
            assert_eq!((f.height, f.width, f.channels), (s, s, c));
        }
        // Each tap's values match the predictor's own forward (network_forward's taps).
        let mut seen = 0;
        let _ = fwd::network_forward(net, &image, None, &mut |name, y| {
            if let Some(t) = PERCEPTUAL_TAPS.iter().position(|&p| p == name) {
                assert_eq!(y, &feats[t], "{name}");
                seen += 1;
            }
        });
        assert_eq!(seen, 4);
        // Scale each tap's R so every tap contributes comparably.
        let rs: Vec<Vec<f32>> = feats.iter().map(|f| vec(rng, f.data.len(), 1.0)).collect();
        let d_taps: Vec<FeatureMap> = feats
            .iter()
            .zip(&rs)
            .map(|(f, r)| FeatureMap::from_vec(f.height, f.width, f.channels, r.clone()).unwrap())
            .collect();
        let dimage = ls::perceptual_features_backward(net, &tape, &d_taps);
        assert_eq!(dimage.data.len(), n * n * 3);
        let loss = |v: &[f32]| {
            let im = FeatureMap::from_vec(n, n, 3, v.to_vec()).unwrap();
            let f = ls::perceptual_features_forward(net, &im, &PERCEPTUAL_TAPS).unwrap();
            f.iter().zip(&rs).map(|(f, r)| dot(&f.data, r)).sum()
        };
        for v in directions(rng, image.data.len(), 4, 4) {
            errors.push(check_fd(
                &format!("features {n}^2"),
                &image.data,
                &dimage.data,
                &[v],
                FD_STEPS,
                &loss,
            ));
        }
    }
    errors
}

#[test]
fn perceptual_features_backward_matches_finite_differences_smooth() {
    let Some(w) = style_common::weights() else { return };
    let errors = feature_fd_errors(&smooth(&w.predictor), &mut Rng(4));
    let worst = errors.iter().fold(0f64, |m, e| m.max(*e));
    eprintln!("smooth extractor: {} probes, worst {worst:.2e}", errors.len());
    assert!(worst < 1e-2, "worst relative error {worst:.2e}");
}

/// The real extractor, ReLU6 kinks and all: the median probe within 1e-2 (see `smooth`).
#[test]
fn perceptual_features_backward_matches_finite_differences() {
    let Some(w) = style_common::weights() else { return };
    let mut errors = feature_fd_errors(&w.predictor, &mut Rng(5));
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    eprintln!(
        "extractor: {} probes, median {median:.2e}, worst {:.2e}",
        errors.len(),
        errors[errors.len() - 1]
    );
    assert!(median < 1e-2, "median relative error {median:.2e}");
}

/// A render-like view: a smooth image inside a disc with a soft edge, black outside.
pub fn disc_view(rng: &mut Rng, n: usize, radius: f32) -> (FeatureMap, FeatureMap) {
    let mut image = smooth_image(rng, n);
    let mut mask = FeatureMap::zeros(n, n, 1);
    let cx = n as f32 / 2.0 + rng.range(-1.0, 1.0);
    for y in 0..n {
        for x in 0..n {
            let d = ((x as f32 + 0.5 - cx).powi(2) + (y as f32 + 0.5 - n as f32 / 2.0).powi(2)).sqrt();
            let m = (radius - d + 0.5).clamp(0.0, 1.0);
            mask.data[y * n + x] = m;
            image.data[(y * n + x) * 3..][..3]
                .iter_mut()
                .for_each(|v| *v *= m);
        }
    }
    (image, mask)
}

#[test]
fn perceptual_loss_and_grad_matches_finite_differences() {
    let Some(w) = style_common::weights() else { return };
    let net = smooth(&w.predictor);
    let mut rng = Rng(6);
    let n = 32;
    let (c_img, c_mask) = disc_view(&mut rng, n, 12.0);
    let (s_img, s_mask) = disc_view(&mut rng, n, 14.0);
    let (r_img, r_mask) = disc_view(&mut rng, n, 11.0);
    let targets =
        ls::perceptual_targets(&net, &PERCEPTUAL_TAPS, &[c_img], &[c_mask], &[s_img], &[s_mask]).unwrap();
    // Weights that make both terms count in the probe.
    let (cw, sw) = (0.01, 0.001);
    let (content, style, grads) = ls::perceptual_loss_and_grad(
        &net,
        &PERCEPTUAL_TAPS,
        &targets,
        std::slice::from_ref(&r_img),
        std::slice::from_ref(&r_mask),
        cw,
        sw,
    )
    .unwrap();
    eprintln!("content {content:.4e} style {style:.4e}");
    assert!(content > 0.0 && style > 0.0);
    let d = &grads[0];
    for (p, &m) in r_mask.data.iter().enumerate() {
        if m == 0.0 {
            assert_eq!(&d.data[p * 3..p * 3 + 3], &[0.0; 3], "background pixel {p}");
        }
    }
    let loss = |v: &[f32]| {
        let im = FeatureMap::from_vec(n, n, 3, v.to_vec()).unwrap();
        let (c, s, _) = ls::perceptual_loss_and_grad(
            &net,
            &PERCEPTUAL_TAPS,
            &targets,
            &[im],
            std::slice::from_ref(&r_mask),
            cw,
            sw,
        )
        .unwrap();
        cw as f64 * c as f64 + sw as f64 * s as f64
    };
    let dirs = directions(&mut rng, d.data.len(), 4, 0);
    let e = check_fd(
        "perceptual loss 32^2",
        &r_img.data,
        &d.data,
        &dirs,
        FD_STEPS,
        &loss,
    );
    assert!(e < 1e-2, "relative error {e:.2e}");
}
