//! CPU reference of the style network's forward (`texture`): the style predictor (MobileNetV2)
//! and the transformer with conditional instance norm, one plain function per op, so each WGSL
//! kernel has a counterpart to be tested against. Written for clarity, single-threaded; all
//! maps are `FeatureMap`s, `[H, W, C]` f32. Accumulates in f32 like the GPU will, except the
//! instance-norm statistics (f64: they are sums over a whole image and set the error floor).
//!
//! Matches onnxruntime on the f32 reference graphs (tests/style_reference.rs).

use crate::texture::weights::{Activation, Conv2d, Layer, Pad, PadMode, StyleNetwork, StyleProjection};
use crate::texture::FeatureMap;

/// Output size of a conv along one axis: `(n + pad_before + pad_after - kernel) / stride + 1`.
/// None when the padded input is smaller than the kernel.
pub fn conv_output_len(
    n: usize,
    pad_before: usize,
    pad_after: usize,
    kernel: usize,
    stride: usize,
) -> Option<usize> {
    (n + pad_before + pad_after)
        .checked_sub(kernel)
        .map(|d| d / stride + 1)
}

/// Mirror padding without repeating the edge pixel (index -1 reads 1, n reads n-2).
/// Needs every pad < the side it mirrors.
pub fn pad_reflect_forward(x: &FeatureMap, pad: Pad) -> FeatureMap {
    let (h, w, c) = (x.height, x.width, x.channels);
    let (oh, ow) = (h + pad.top + pad.bottom, w + pad.left + pad.right);
    let mut y = FeatureMap::zeros(oh, ow, c);
    let reflect = |i: isize, n: usize| -> usize {
        let n = n as isize;
        let r = if i < 0 {
            -i
        } else if i >= n {
            2 * (n - 1) - i
        } else {
            i
        };
        r as usize
    };
    for oy in 0..oh {
        let iy = reflect(oy as isize - pad.top as isize, h);
        for ox in 0..ow {
            let ix = reflect(ox as isize - pad.left as isize, w);
            let dst = (oy * ow + ox) * c;
            y.data[dst..dst + c].copy_from_slice(x.pixel(iy, ix));
        }
    }
    y
}

/// Dense conv with zero padding `pad` (use `pad_reflect_forward` first and a zero `pad` for
/// reflect). weight [k, k, in, out], bias [out].
pub fn conv2d_forward(
    x: &FeatureMap,
    weight: &[f32],
    bias: &[f32],
    kernel: usize,
    stride: usize,
    pad: Pad,
) -> FeatureMap {
    let (cin, cout) = (x.channels, bias.len());
    debug_assert_eq!(weight.len(), kernel * kernel * cin * cout);
    let oh = conv_output_len(x.height, pad.top, pad.bottom, kernel, stride).unwrap_or(0);
    let ow = conv_output_len(x.width, pad.left, pad.right, kernel, stride).unwrap_or(0);
    let mut y = FeatureMap::zeros(oh, ow, cout);
    for oy in 0..oh {
        for ox in 0..ow {
            let acc = &mut y.data[(oy * ow + ox) * cout..][..cout];
            acc.copy_from_slice(bias);
            for ky in 0..kernel {
                // Input row of this tap; outside the image is the zero padding.
                let Some(iy) = (oy * stride + ky).checked_sub(pad.top).filter(|&i| i < x.height) else {
                    continue;
                };
                for kx in 0..kernel {
                    let Some(ix) = (ox * stride + kx).checked_sub(pad.left).filter(|&i| i < x.width) else {
                        continue;
                    };
                    let xs = x.pixel(iy, ix);
                    let taps = &weight[(ky * kernel + kx) * cin * cout..][..cin * cout];
                    // Output channels innermost: the weight row for one input channel is
                    // contiguous, which the compiler vectorizes.
                    for (xv, w_row) in xs.iter().zip(taps.chunks_exact(cout)) {
                        for (a, w) in acc.iter_mut().zip(w_row) {
                            *a += xv * w;
                        }
                    }
                }
            }
        }
    }
    y
}

/// Depthwise conv (one k x k filter per channel) with zero padding. weight [k, k, C], bias [C].
pub fn depthwise_conv2d_forward(
    x: &FeatureMap,
    weight: &[f32],
    bias: &[f32],
    kernel: usize,
    stride: usize,
    pad: Pad,
) -> FeatureMap {
    let c = x.channels;
    debug_assert_eq!(weight.len(), kernel * kernel * c);
    let oh = conv_output_len(x.height, pad.top, pad.bottom, kernel, stride).unwrap_or(0);
    let ow = conv_output_len(x.width, pad.left, pad.right, kernel, stride).unwrap_or(0);
    let mut y = FeatureMap::zeros(oh, ow, c);
    for oy in 0..oh {
        for ox in 0..ow {
            let acc = &mut y.data[(oy * ow + ox) * c..][..c];
            acc.copy_from_slice(bias);
            for ky in 0..kernel {
                let Some(iy) = (oy * stride + ky).checked_sub(pad.top).filter(|&i| i < x.height) else {
                    continue;
                };
                for kx in 0..kernel {
                    let Some(ix) = (ox * stride + kx).checked_sub(pad.left).filter(|&i| i < x.width) else {
                        continue;
                    };
                    let w = &weight[(ky * kernel + kx) * c..][..c];
                    for ((a, xv), wv) in acc.iter_mut().zip(x.pixel(iy, ix)).zip(w) {
                        *a += xv * wv;
                    }
                }
            }
        }
    }
    y
}

/// Nearest x2 (asymmetric, floor): every pixel becomes a 2x2 block.
pub fn upsample_nearest2x_forward(x: &FeatureMap) -> FeatureMap {
    let (h, w, c) = (x.height, x.width, x.channels);
    let mut y = FeatureMap::zeros(2 * h, 2 * w, c);
    for oy in 0..2 * h {
        for ox in 0..2 * w {
            let dst = (oy * 2 * w + ox) * c;
            y.data[dst..dst + c].copy_from_slice(x.pixel(oy / 2, ox / 2));
        }
    }
    y
}

/// Mean over H, W: [H, W, C] -> [1, 1, C].
pub fn global_average_pool_forward(x: &FeatureMap) -> FeatureMap {
    let (mean, _) = channel_moments(x);
    FeatureMap {
        height: 1,
        width: 1,
        channels: x.channels,
        data: mean.iter().map(|&m| m as f32).collect(),
    }
}

/// Per-channel mean and (biased) variance over H, W, in f64.
pub fn channel_moments(x: &FeatureMap) -> (Vec<f64>, Vec<f64>) {
    let c = x.channels;
    let n = (x.height * x.width).max(1) as f64;
    let mut mean = vec![0f64; c];
    for px in x.data.chunks_exact(c) {
        for (m, &v) in mean.iter_mut().zip(px) {
            *m += v as f64;
        }
    }
    mean.iter_mut().for_each(|m| *m /= n);
    // Two passes, as the graph does (mean, then mean of squared differences): no cancellation.
    let mut var = vec![0f64; c];
    for px in x.data.chunks_exact(c) {
        for ((s, &v), m) in var.iter_mut().zip(px).zip(&mean) {
            let d = v as f64 - m;
            *s += d * d;
        }
    }
    var.iter_mut().for_each(|s| *s /= n);
    (mean, var)
}

/// A 1x1 conv of the style code: `bias[c] + sum_k code[k] * weight[k, c]`. weight [D, C].
pub fn style_projection_forward(code: &[f32], projection: &StyleProjection) -> Vec<f32> {
    let c = projection.bias.len();
    let mut out = projection.bias.clone();
    for (&s, row) in code.iter().zip(projection.weight.chunks_exact(c)) {
        for (o, w) in out.iter_mut().zip(row) {
            *o += s * w;
        }
    }
    out
}

/// Conditional instance norm with gamma and beta already projected from the style code:
/// `y = (x - mean) * gamma / sqrt(var + epsilon) + beta`, statistics of this map over H, W.
pub fn conditional_instance_norm_forward(
    x: &FeatureMap,
    gamma: &[f32],
    beta: &[f32],
    epsilon: f32,
) -> FeatureMap {
    let (mean, var) = channel_moments(x);
    // Folded into one multiply-add per value, as the ONNX graph computes it.
    let scale: Vec<f32> = (0..x.channels)
        .map(|k| gamma[k] / (var[k] as f32 + epsilon).sqrt())
        .collect();
    let shift: Vec<f32> = (0..x.channels)
        .map(|k| beta[k] - mean[k] as f32 * scale[k])
        .collect();
    let mut y = x.clone();
    for px in y.data.chunks_exact_mut(x.channels) {
        for ((v, s), b) in px.iter_mut().zip(&scale).zip(&shift) {
            *v = *v * s + b;
        }
    }
    y
}

pub fn activation_forward(x: &mut FeatureMap, activation: Activation) {
    let f: fn(f32) -> f32 = match activation {
        Activation::None => return,
        Activation::Relu => |v| v.max(0.0),
        Activation::Relu6 => |v| v.clamp(0.0, 6.0),
        Activation::Sigmoid => |v| 1.0 / (1.0 + (-v).exp()),
    };
    x.data.iter_mut().for_each(|v| *v = f(*v));
}

/// `y += skip` (same shape).
pub fn residual_add_forward(y: &mut FeatureMap, skip: &FeatureMap) {
    debug_assert_eq!(
        (y.height, y.width, y.channels),
        (skip.height, skip.width, skip.channels)
    );
    y.data.iter_mut().zip(&skip.data).for_each(|(a, b)| *a += b);
}

/// One layer: [upsample] -> pad -> conv + bias -> [CIN] -> activation -> [+ skip].
pub fn conv_layer_forward(
    layer: &Conv2d,
    x: &FeatureMap,
    code: Option<&[f32]>,
    skip: Option<&FeatureMap>,
) -> FeatureMap {
    let upsampled;
    let x = if layer.upsample_before {
        upsampled = upsample_nearest2x_forward(x);
        &upsampled
    } else {
        x
    };
    let padded;
    let (x, pad) = match layer.pad_mode {
        PadMode::Zero => (x, layer.pad),
        PadMode::Reflect => {
            padded = pad_reflect_forward(x, layer.pad);
            (
                &padded,
                Pad {
                    top: 0,
                    left: 0,
                    bottom: 0,
                    right: 0,
                },
            )
        }
    };
    let conv = if layer.depthwise {
        depthwise_conv2d_forward
    } else {
        conv2d_forward
    };
    let mut y = conv(x, &layer.weight, &layer.bias, layer.kernel, layer.stride, pad);
    if let (Some(norm), Some(code)) = (&layer.norm, code) {
        let gamma = style_projection_forward(code, &norm.gamma);
        let beta = style_projection_forward(code, &norm.beta);
        y = conditional_instance_norm_forward(&y, &gamma, &beta, norm.epsilon);
    }
    activation_forward(&mut y, layer.activation);
    if let Some(skip) = skip {
        residual_add_forward(&mut y, skip);
    }
    y
}

/// Why a forward cannot run on this input.
#[derive(Debug, Clone, PartialEq)]
pub struct ForwardError(pub String);

impl std::fmt::Display for ForwardError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ForwardError {}

/// Runs every layer of `net` on `x`; `tap(name, output)` sees each conv layer's output (for
/// localizing a mismatch against the fixtures' intermediate activations).
pub fn network_forward(
    net: &StyleNetwork,
    x: &FeatureMap,
    code: Option<&[f32]>,
    tap: &mut dyn FnMut(&str, &FeatureMap),
) -> Result<FeatureMap, ForwardError> {
    if x.channels != net.input_channels || x.data.len() != x.height * x.width * x.channels {
        return Err(ForwardError(format!(
            "{}: input is {}x{}x{} with {} values, the network takes {} channels",
            net.name,
            x.height,
            x.width,
            x.channels,
            x.data.len(),
            net.input_channels
        )));
    }
    let needs_code = net.convs().any(|c| c.norm.is_some());
    match code {
        Some(c) if needs_code && c.len() != net.style_dim => {
            return Err(ForwardError(format!(
                "{}: style code has {} values, expected {}",
                net.name,
                c.len(),
                net.style_dim
            )))
        }
        None if needs_code => return Err(ForwardError(format!("{}: needs a style code", net.name))),
        _ => {}
    }
    // Inputs kept only for the layers a later residual adds back.
    let kept: std::collections::HashSet<usize> = net.convs().filter_map(|c| c.residual_from).collect();
    let mut saved: std::collections::HashMap<usize, FeatureMap> = Default::default();
    let mut cur = x.clone();
    for (i, layer) in net.layers.iter().enumerate() {
        if kept.contains(&i) {
            saved.insert(i, cur.clone());
        }
        cur = match layer {
            Layer::GlobalAveragePool => global_average_pool_forward(&cur),
            Layer::Conv(c) => {
                let reflect_ok = c.pad_mode != PadMode::Reflect || {
                    let (h, w) = if c.upsample_before {
                        (2 * cur.height, 2 * cur.width)
                    } else {
                        (cur.height, cur.width)
                    };
                    c.pad.top < h && c.pad.left < w
                };
                let fits = conv_output_len(cur.height, c.pad.top, c.pad.bottom, c.kernel, c.stride).is_some()
                    && conv_output_len(cur.width, c.pad.left, c.pad.right, c.kernel, c.stride).is_some();
                if !reflect_ok || !fits {
                    return Err(ForwardError(format!(
                        "{}: layer '{}' cannot run on a {}x{} map: the input is too small",
                        net.name, c.name, cur.height, cur.width
                    )));
                }
                let skip = c.residual_from.and_then(|j| saved.get(&j));
                let y = conv_layer_forward(c, &cur, code, skip);
                tap(&c.name, &y);
                y
            }
        };
    }
    Ok(cur)
}

/// Style code of a style image: [H, W, 3] RGB in [0, 1] (256^2 as trained) -> [style_dim].
pub fn style_predict_forward(net: &StyleNetwork, image: &FeatureMap) -> Result<Vec<f32>, ForwardError> {
    Ok(network_forward(net, image, None, &mut |_, _| {})?.data)
}

/// Stylized image: content [H, W, 3] RGB in [0, 1], H and W divisible by 4 (the two stride-2
/// convs and two x2 upsamples then give back the same size), and a style code.
pub fn style_transform_forward(
    net: &StyleNetwork,
    content: &FeatureMap,
    code: &[f32],
) -> Result<FeatureMap, ForwardError> {
    if !content.height.is_multiple_of(4)
        || !content.width.is_multiple_of(4)
        || content.height < 8
        || content.width < 8
    {
        return Err(ForwardError(format!(
            "{}: content is {}x{}; sides must be divisible by 4 and at least 8",
            net.name, content.height, content.width
        )));
    }
    network_forward(net, content, Some(code), &mut |_, _| {})
}
