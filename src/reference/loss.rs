//! CPU reference of the perceptual losses of the joint fine-tuning stage (`loss` on the GPU,
//! DESIGN 2.3): the feature extractor (the style predictor's early MobileNetV2 layers, with
//! taps) forward and backward, the coverage mask at each tap's resolution, and the masked
//! content and style (Gram) losses with their backwards. Plain, single-threaded; sums in f64.
//!
//! llm.c style: `*_forward_train` keeps what the backward needs, `*_backward` takes the output
//! gradient and returns `d<name>`. tests/loss_reference.rs checks every backward against
//! finite differences of these forwards; tests/loss_gpu.rs checks the GPU against them.

use crate::reference::style::{conv_layer_forward, residual_add_forward, ForwardError};
use crate::reference::style_backward::{conv_layer_backward, ConvLayerTape};
use crate::texture::weights::{Layer, StyleNetwork};
use crate::texture::FeatureMap;

/// Where each tap sits in `net`: the indices of the tap layers, in tap order, or why not.
/// Every layer up to the last tap must be a conv (the extractor stops before the pool).
pub fn tap_layers(net: &StyleNetwork, taps: &[&str]) -> Result<Vec<usize>, ForwardError> {
    let mut out = Vec::with_capacity(taps.len());
    for &name in taps {
        let i = net
            .layers
            .iter()
            .position(|l| matches!(l, Layer::Conv(c) if c.name == name))
            .ok_or_else(|| ForwardError(format!("{}: no layer '{name}' to tap", net.name)))?;
        out.push(i);
    }
    let last = out.iter().copied().max().unwrap_or(0);
    if out.is_empty()
        || net.layers[..=last]
            .iter()
            .any(|l| matches!(l, Layer::GlobalAveragePool))
    {
        return Err(ForwardError(format!(
            "{}: taps {taps:?} must be conv layers before the pool",
            net.name
        )));
    }
    Ok(out)
}

/// What `perceptual_features_backward` needs from the forward: one tape per layer up to the
/// last tap (the conv outputs after the activation, before any residual add), and the taps.
#[derive(Debug, Clone)]
pub struct FeatureTape {
    pub layers: Vec<ConvLayerTape>,
    /// Layer index of each tap, in tap order.
    pub tap_layers: Vec<usize>,
}

/// The features of `image` ([H, W, 3] RGB in [0, 1], the predictor's own input, no other
/// preprocessing) at the layers named `taps`: each the layer's output after its activation and
/// residual add, [H / s, W / s, C] for the tap's total stride s (sides divisible by s).
pub fn perceptual_features_forward(
    net: &StyleNetwork,
    image: &FeatureMap,
    taps: &[&str],
) -> Result<Vec<FeatureMap>, ForwardError> {
    Ok(perceptual_features_forward_train(net, image, taps)?.0)
}

/// `perceptual_features_forward` that also returns its tape.
pub fn perceptual_features_forward_train(
    net: &StyleNetwork,
    image: &FeatureMap,
    taps: &[&str],
) -> Result<(Vec<FeatureMap>, FeatureTape), ForwardError> {
    let tap_at = tap_layers(net, taps)?;
    if image.channels != net.input_channels || image.data.len() != image.height * image.width * image.channels
    {
        return Err(ForwardError(format!(
            "{}: image is {}x{}x{}, the network takes {} channels",
            net.name, image.height, image.width, image.channels, net.input_channels
        )));
    }
    let last = tap_at.iter().copied().max().unwrap_or(0);
    let kept: std::collections::HashSet<usize> = net.convs().filter_map(|c| c.residual_from).collect();
    let mut saved = std::collections::HashMap::new();
    let mut tapes = Vec::with_capacity(last + 1);
    let mut outputs: Vec<Option<FeatureMap>> = vec![None; taps.len()];
    let mut cur = image.clone();
    for i in 0..=last {
        let Layer::Conv(c) = &net.layers[i] else {
            unreachable!("tap_layers refuses pools before the last tap")
        };
        if kept.contains(&i) {
            saved.insert(i, cur.clone());
        }
        let mut y = conv_layer_forward(c, &cur, None, None);
        tapes.push(ConvLayerTape {
            in_height: cur.height,
            in_width: cur.width,
            conv_output: None,
            activated: y.clone(),
        });
        if let Some(skip) = c.residual_from.and_then(|j| saved.get(&j)) {
            residual_add_forward(&mut y, skip);
        }
        for (t, &at) in tap_at.iter().enumerate() {
            if at == i {
                outputs[t] = Some(y.clone());
            }
        }
        cur = y;
    }
    let outputs = outputs
        .into_iter()
        .map(|o| o.expect("every tap visited"))
        .collect();
    Ok((
        outputs,
        FeatureTape {
            layers: tapes,
            tap_layers: tap_at,
        },
    ))
}

/// Backward of the extractor: d(image) [H, W, 3] from `d_taps` (one per tap, each the tap's
/// shape). Layer backwards in reverse order; each tap's gradient joins the running gradient at
/// its layer's output, residual gradients go to the input of the layer they skipped from.
pub fn perceptual_features_backward(
    net: &StyleNetwork,
    tape: &FeatureTape,
    d_taps: &[FeatureMap],
) -> FeatureMap {
    debug_assert_eq!(d_taps.len(), tape.tap_layers.len());
    let last = tape.layers.len() - 1;
    let mut skip_grads: std::collections::HashMap<usize, FeatureMap> = Default::default();
    let mut dy: Option<FeatureMap> = None;
    for i in (0..=last).rev() {
        let Layer::Conv(c) = &net.layers[i] else {
            unreachable!("the forward refuses pools")
        };
        for (t, &at) in tape.tap_layers.iter().enumerate() {
            if at == i {
                dy = Some(match dy.take() {
                    Some(mut d) => {
                        add_into(&mut d, &d_taps[t]);
                        d
                    }
                    None => d_taps[t].clone(),
                });
            }
        }
        let d = dy.take().expect("the last layer is a tap");
        if let Some(j) = c.residual_from {
            match skip_grads.get_mut(&j) {
                Some(acc) => add_into(acc, &d),
                None => {
                    skip_grads.insert(j, d.clone());
                }
            }
        }
        let mut dx =
            conv_layer_backward(c, &tape.layers[i], None, &d, true, &mut [], None).expect("need_dx is set");
        if let Some(s) = skip_grads.remove(&i) {
            add_into(&mut dx, &s);
        }
        dy = Some(dx);
    }
    dy.expect("at least one layer")
}

fn add_into(acc: &mut FeatureMap, x: &FeatureMap) {
    debug_assert_eq!(acc.data.len(), x.data.len());
    acc.data.iter_mut().zip(&x.data).for_each(|(a, b)| *a += b);
}

/// What the extractor sees: `image` [H, W, 3] times `mask` [H, W, 1] (coverage in [0, 1]),
/// i.e. the render over a black background, so background pixels are constants to the loss.
pub fn composite_forward(image: &FeatureMap, mask: &FeatureMap) -> FeatureMap {
    let mut x = image.clone();
    for (px, &m) in x.data.chunks_exact_mut(image.channels).zip(&mask.data) {
        px.iter_mut().for_each(|v| *v *= m);
    }
    x
}

/// Backward of `composite_forward` with respect to the image: `mask * dx` (exactly zero where
/// the mask is 0).
pub fn composite_backward(dx: &FeatureMap, mask: &FeatureMap) -> FeatureMap {
    composite_forward(dx, mask)
}

/// Per-pixel weights of one tap's loss, [H / factor, W / factor, 1]: the coverage mask
/// `mask` [H, W, 1] at the tap's resolution, as the fraction of covered pixels in each
/// feature pixel's factor x factor footprint (sides divisible by `factor`: the predictor's
/// stride-2 convs then halve sides exactly), times `target_mask` downsampled the same way when
/// given (content: a pixel counts where both renders cover it), normalized to sum to
/// 1 / channels (the losses' `1 / (C sum_p m_p)`); all zeros when nothing is covered.
pub fn mask_weights_forward(
    mask: &FeatureMap,
    target_mask: Option<&FeatureMap>,
    factor: usize,
    channels: usize,
) -> FeatureMap {
    let (h, w) = (mask.height / factor, mask.width / factor);
    let boxed = |m: &FeatureMap, y: usize, x: usize| {
        let mut s = 0f64;
        for dy in 0..factor {
            for dx in 0..factor {
                s += m.data[(y * factor + dy) * m.width + x * factor + dx] as f64;
            }
        }
        s / (factor * factor) as f64
    };
    let mut raw = vec![0f64; h * w];
    for y in 0..h {
        for x in 0..w {
            raw[y * w + x] = boxed(mask, y, x) * target_mask.map_or(1.0, |t| boxed(t, y, x));
        }
    }
    let total: f64 = raw.iter().sum();
    let scale = if total > 0.0 {
        1.0 / (channels as f64 * total)
    } else {
        0.0
    };
    let data = raw.iter().map(|v| (v * scale) as f32).collect();
    FeatureMap::from_vec(h, w, 1, data).expect("sizes match")
}

/// Masked content loss of one tap: the mean over covered feature pixels of the squared
/// difference, `sum_p w_p sum_c (F - T)^2` with `weights` from `mask_weights_forward` (the
/// render's and the content render's masks, so this is `sum_p m_p |F_p - T_p|^2 / (C sum_p
/// m_p)`).
pub fn content_loss_forward(features: &FeatureMap, target: &FeatureMap, weights: &FeatureMap) -> f32 {
    let c = features.channels;
    let mut s = 0f64;
    for ((f, t), &wp) in features
        .data
        .chunks_exact(c)
        .zip(target.data.chunks_exact(c))
        .zip(&weights.data)
    {
        let d2: f64 = f
            .iter()
            .zip(t)
            .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
            .sum();
        s += wp as f64 * d2;
    }
    s as f32
}

/// Backward of `content_loss_forward` (weights are constants): d(features) = dloss * 2 w_p
/// (F - T).
pub fn content_loss_backward(
    features: &FeatureMap,
    target: &FeatureMap,
    weights: &FeatureMap,
    dloss: f32,
) -> FeatureMap {
    let c = features.channels;
    let mut d = FeatureMap::zeros(features.height, features.width, c);
    for (((dp, f), t), &wp) in d
        .data
        .chunks_exact_mut(c)
        .zip(features.data.chunks_exact(c))
        .zip(target.data.chunks_exact(c))
        .zip(&weights.data)
    {
        let k = dloss * 2.0 * wp;
        for ((dv, a), b) in dp.iter_mut().zip(f).zip(t) {
            *dv = k * (a - b);
        }
    }
    d
}

/// Masked Gram matrix of one tap, [C, C] row-major: `G_ab = sum_p w_p F_pa F_pb` with
/// `weights` from `mask_weights_forward` (no target mask), i.e. `sum_p m_p F_pa F_pb / (C
/// sum_p m_p)`.
pub fn gram_forward(features: &FeatureMap, weights: &FeatureMap) -> Vec<f32> {
    let c = features.channels;
    let mut g = vec![0f64; c * c];
    for (f, &m) in features.data.chunks_exact(c).zip(&weights.data) {
        for a in 0..c {
            let fa = m as f64 * f[a] as f64;
            for b in 0..c {
                g[a * c + b] += fa * f[b] as f64;
            }
        }
    }
    g.iter().map(|&v| v as f32).collect()
}

/// Style loss of one tap: the squared Frobenius distance `sum_ab (G - G_target)^2` between a
/// masked Gram (`gram_forward`) and the style render's.
pub fn style_loss_forward(gram: &[f32], target_gram: &[f32]) -> f32 {
    gram.iter()
        .zip(target_gram)
        .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
        .sum::<f64>() as f32
}

/// Backward of `style_loss_forward(gram_forward(features, weights), target_gram)` with respect
/// to the features: with D = G - G_target (symmetric), d(features)_pk = dloss * 4 w_p sum_j
/// D_kj F_pj.
pub fn style_loss_backward(
    features: &FeatureMap,
    weights: &FeatureMap,
    gram: &[f32],
    target_gram: &[f32],
    dloss: f32,
) -> FeatureMap {
    let c = features.channels;
    let mut d = FeatureMap::zeros(features.height, features.width, c);
    let diff: Vec<f64> = gram
        .iter()
        .zip(target_gram)
        .map(|(a, b)| *a as f64 - *b as f64)
        .collect();
    for ((dp, f), &m) in d
        .data
        .chunks_exact_mut(c)
        .zip(features.data.chunks_exact(c))
        .zip(&weights.data)
    {
        let k = dloss as f64 * 4.0 * m as f64;
        for (a, dv) in dp.iter_mut().enumerate() {
            let s: f64 = (0..c).map(|b| diff[a * c + b] * f[b] as f64).sum();
            *dv = (k * s) as f32;
        }
    }
    d
}

/// The cached targets of the joint stage's losses, per view: the content render's features
/// at every tap and its coverage mask [H, W, 1], and the style render's masked Grams.
#[derive(Debug, Clone)]
pub struct PerceptualTargets {
    /// [view][tap]
    pub content: Vec<Vec<FeatureMap>>,
    /// [view]
    pub content_masks: Vec<FeatureMap>,
    /// [view][tap], each [C, C]
    pub style_grams: Vec<Vec<Vec<f32>>>,
}

/// Features of the composite (`composite_forward`) of each view, and each tap's factor.
fn view_features(
    net: &StyleNetwork,
    taps: &[&str],
    image: &FeatureMap,
    mask: &FeatureMap,
) -> Result<(Vec<FeatureMap>, FeatureTape), ForwardError> {
    if (mask.height, mask.width, mask.channels) != (image.height, image.width, 1) {
        return Err(ForwardError(format!(
            "mask is {}x{}x{}, the image {}x{}",
            mask.height, mask.width, mask.channels, image.height, image.width
        )));
    }
    perceptual_features_forward_train(net, &composite_forward(image, mask), taps)
}

/// The targets from the content renders (the unstylized object, with its coverage masks) and
/// the style renders (the style object), one of each per view, [H, W, 3] and [H, W, 1].
pub fn perceptual_targets(
    net: &StyleNetwork,
    taps: &[&str],
    content_images: &[FeatureMap],
    content_masks: &[FeatureMap],
    style_images: &[FeatureMap],
    style_masks: &[FeatureMap],
) -> Result<PerceptualTargets, ForwardError> {
    let mut content = Vec::new();
    let mut style_grams = Vec::new();
    for (image, mask) in content_images.iter().zip(content_masks) {
        content.push(view_features(net, taps, image, mask)?.0);
    }
    for (image, mask) in style_images.iter().zip(style_masks) {
        let feats = view_features(net, taps, image, mask)?.0;
        let grams = feats
            .iter()
            .map(|f| {
                gram_forward(
                    f,
                    &mask_weights_forward(mask, None, mask.height / f.height, f.channels),
                )
            })
            .collect();
        style_grams.push(grams);
    }
    Ok(PerceptualTargets {
        content,
        content_masks: content_masks.to_vec(),
        style_grams,
    })
}

/// The joint stage's perceptual loss of the renders `rendered` ([H, W, 3] per view) with
/// coverage `masks` ([H, W, 1]): returns (content, style, d_rendered), where content and style
/// are the unweighted sums over views and taps, and d_rendered is the gradient of
/// `content_weight * content + style_weight * style` (zero wherever the mask is 0).
pub fn perceptual_loss_and_grad(
    net: &StyleNetwork,
    taps: &[&str],
    targets: &PerceptualTargets,
    rendered: &[FeatureMap],
    masks: &[FeatureMap],
    content_weight: f32,
    style_weight: f32,
) -> Result<(f32, f32, Vec<FeatureMap>), ForwardError> {
    if rendered.len() != masks.len() || rendered.len() != targets.content.len() {
        return Err(ForwardError(format!(
            "{} renders, {} masks, targets for {} views",
            rendered.len(),
            masks.len(),
            targets.content.len()
        )));
    }
    let (mut content, mut style) = (0f64, 0f64);
    let mut grads = Vec::with_capacity(rendered.len());
    for (v, (image, mask)) in rendered.iter().zip(masks).enumerate() {
        let (feats, tape) = view_features(net, taps, image, mask)?;
        let mut d_taps = Vec::with_capacity(feats.len());
        for (t, f) in feats.iter().enumerate() {
            let factor = mask.height / f.height;
            let cw = mask_weights_forward(mask, Some(&targets.content_masks[v]), factor, f.channels);
            let sw = mask_weights_forward(mask, None, factor, f.channels);
            let target = &targets.content[v][t];
            content += content_loss_forward(f, target, &cw) as f64;
            let gram = gram_forward(f, &sw);
            let tg = &targets.style_grams[v][t];
            style += style_loss_forward(&gram, tg) as f64;
            let mut d = content_loss_backward(f, target, &cw, content_weight);
            add_into(&mut d, &style_loss_backward(f, &sw, &gram, tg, style_weight));
            d_taps.push(d);
        }
        let dx = perceptual_features_backward(net, &tape, &d_taps);
        grads.push(composite_backward(&dx, mask));
    }
    Ok((content as f32, style as f32, grads))
}
