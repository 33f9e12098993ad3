//! CPU reference of the style transformer's backward (`texture::backward` on the GPU), for the
//! joint fine-tuning stage (DESIGN 2.3): gradients of a loss on the transformer's output with
//! respect to the style code and the conditional-instance-norm projections (the "transform
//! module"). The conv weights are frozen, so convs propagate only their input gradient.
//!
//! llm.c style: `*_forward_train` keeps what the backward needs (a `ConvLayerTape` per layer),
//! `*_backward` functions take the output gradient `dy` and return or accumulate `d<name>`,
//! and the network backward calls the layer backwards in reverse order. Every op mirrors its
//! forward in `reference::style`; tests/style_backward.rs checks each against finite
//! differences of those forwards.

use crate::reference::style::{
    activation_forward, channel_moments, conditional_instance_norm_forward, conv2d_forward,
    pad_reflect_forward, style_projection_forward, upsample_nearest2x_forward, ForwardError,
};
use crate::texture::weights::{
    Activation, ConditionalInstanceNorm, Conv2d, Layer, Pad, PadMode, StyleNetwork, StyleProjection,
};
use crate::texture::FeatureMap;

/// Mirror index of `pad_reflect_forward` (-1 reads 1, n reads n - 2).
fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    (if i < 0 {
        -i
    } else if i >= n {
        2 * (n - 1) - i
    } else {
        i
    }) as usize
}

/// Adjoint of `pad_reflect_forward`: `dy` is the gradient of the padded map, the result
/// ([height, width, C]) sums each padded pixel's gradient into the pixel it mirrored.
pub fn pad_reflect_backward(dy: &FeatureMap, pad: Pad, height: usize, width: usize) -> FeatureMap {
    let c = dy.channels;
    debug_assert_eq!(dy.height, height + pad.top + pad.bottom);
    debug_assert_eq!(dy.width, width + pad.left + pad.right);
    let mut dx = FeatureMap::zeros(height, width, c);
    for py in 0..dy.height {
        let iy = reflect(py as isize - pad.top as isize, height);
        for px in 0..dy.width {
            let ix = reflect(px as isize - pad.left as isize, width);
            let dst = (iy * width + ix) * c;
            for (d, g) in dx.data[dst..dst + c].iter_mut().zip(dy.pixel(py, px)) {
                *d += g;
            }
        }
    }
    dx
}

/// Input gradient of `conv2d_forward` (zero padding `pad`, any stride): dx [in_height,
/// in_width, in_channels] from dy [OH, OW, Cout]; weight [k, k, Cin, Cout]. The bias has no
/// part in it. Scatter form (each output pixel adds into the inputs it read): plain, slow.
#[allow(clippy::too_many_arguments)]
pub fn conv2d_backward_input(
    dy: &FeatureMap,
    weight: &[f32],
    kernel: usize,
    stride: usize,
    pad: Pad,
    in_height: usize,
    in_width: usize,
    in_channels: usize,
) -> FeatureMap {
    let (cin, cout) = (in_channels, dy.channels);
    debug_assert_eq!(weight.len(), kernel * kernel * cin * cout);
    let mut dx = FeatureMap::zeros(in_height, in_width, cin);
    for oy in 0..dy.height {
        for ox in 0..dy.width {
            let g = dy.pixel(oy, ox);
            for ky in 0..kernel {
                let Some(iy) = (oy * stride + ky).checked_sub(pad.top).filter(|&i| i < in_height) else {
                    continue;
                };
                for kx in 0..kernel {
                    let Some(ix) = (ox * stride + kx).checked_sub(pad.left).filter(|&i| i < in_width) else {
                        continue;
                    };
                    let taps = &weight[(ky * kernel + kx) * cin * cout..][..cin * cout];
                    let d = &mut dx.data[(iy * in_width + ix) * cin..][..cin];
                    for (dv, w_row) in d.iter_mut().zip(taps.chunks_exact(cout)) {
                        *dv += g.iter().zip(w_row).map(|(a, b)| a * b).sum::<f32>();
                    }
                }
            }
        }
    }
    dx
}

/// Input gradient of `depthwise_conv2d_forward` (zero padding `pad`, any stride): dx
/// [in_height, in_width, C] from dy [OH, OW, C]; weight [k, k, C]. Each channel is its own
/// conv, so this is `conv2d_backward_input` without the sum over output channels. Scatter
/// form, as that one.
pub fn depthwise_conv2d_backward_input(
    dy: &FeatureMap,
    weight: &[f32],
    kernel: usize,
    stride: usize,
    pad: Pad,
    in_height: usize,
    in_width: usize,
) -> FeatureMap {
    let c = dy.channels;
    debug_assert_eq!(weight.len(), kernel * kernel * c);
    let mut dx = FeatureMap::zeros(in_height, in_width, c);
    for oy in 0..dy.height {
        for ox in 0..dy.width {
            let g = dy.pixel(oy, ox);
            for ky in 0..kernel {
                let Some(iy) = (oy * stride + ky).checked_sub(pad.top).filter(|&i| i < in_height) else {
                    continue;
                };
                for kx in 0..kernel {
                    let Some(ix) = (ox * stride + kx).checked_sub(pad.left).filter(|&i| i < in_width) else {
                        continue;
                    };
                    let w = &weight[(ky * kernel + kx) * c..][..c];
                    let d = &mut dx.data[(iy * in_width + ix) * c..][..c];
                    for ((dv, gv), wv) in d.iter_mut().zip(g).zip(w) {
                        *dv += gv * wv;
                    }
                }
            }
        }
    }
    dx
}

/// Adjoint of `upsample_nearest2x_forward`: each pixel gets the sum of its 2x2 block.
pub fn upsample_nearest2x_backward(dy: &FeatureMap) -> FeatureMap {
    let (h, w, c) = (dy.height / 2, dy.width / 2, dy.channels);
    let mut dx = FeatureMap::zeros(h, w, c);
    for oy in 0..2 * h {
        for ox in 0..2 * w {
            let dst = ((oy / 2) * w + ox / 2) * c;
            for (d, g) in dx.data[dst..dst + c].iter_mut().zip(dy.pixel(oy, ox)) {
                *d += g;
            }
        }
    }
    dx
}

/// `dy *= activation'(x)` in place, written from the activation's *output* `y` (ReLU: y > 0;
/// ReLU6: 0 < y < 6; sigmoid: y (1 - y)), which is what the forward keeps.
pub fn activation_backward(dy: &mut FeatureMap, y: &FeatureMap, activation: Activation) {
    let f: fn(f32) -> f32 = match activation {
        Activation::None => return,
        Activation::Relu => |y| (y > 0.0) as u8 as f32,
        Activation::Relu6 => |y| (y > 0.0 && y < 6.0) as u8 as f32,
        Activation::Sigmoid => |y| y * (1.0 - y),
    };
    dy.data.iter_mut().zip(&y.data).for_each(|(d, &y)| *d *= f(y));
}

/// Backward of `residual_add_forward` (`y += skip`): the output gradient flows unchanged to
/// both the main path and the skip; returns d(skip).
pub fn residual_add_backward(dy: &FeatureMap) -> FeatureMap {
    dy.clone()
}

/// Backward of `conditional_instance_norm_forward` with respect to its input `x` (the map the
/// forward normalized) and to gamma and beta. With xhat = (x - mean) / sqrt(var + eps) and N
/// pixels: dbeta = sum dy, dgamma = sum dy * xhat, dx = gamma / sqrt(var + eps) * (dy -
/// dbeta / N - xhat * dgamma / N). Sums over H, W in f64, as the forward's statistics.
pub fn conditional_instance_norm_backward(
    dy: &FeatureMap,
    x: &FeatureMap,
    gamma: &[f32],
    epsilon: f32,
) -> (FeatureMap, Vec<f32>, Vec<f32>) {
    let c = x.channels;
    let n = (x.height * x.width).max(1) as f64;
    let (mean, var) = channel_moments(x);
    let rstd: Vec<f64> = var.iter().map(|v| 1.0 / (v + epsilon as f64).sqrt()).collect();
    let (mut dgamma, mut dbeta) = (vec![0f64; c], vec![0f64; c]);
    for (px, g) in x.data.chunks_exact(c).zip(dy.data.chunks_exact(c)) {
        for k in 0..c {
            let xhat = (px[k] as f64 - mean[k]) * rstd[k];
            dgamma[k] += g[k] as f64 * xhat;
            dbeta[k] += g[k] as f64;
        }
    }
    let mut dx = FeatureMap::zeros(x.height, x.width, c);
    for ((d, px), g) in dx
        .data
        .chunks_exact_mut(c)
        .zip(x.data.chunks_exact(c))
        .zip(dy.data.chunks_exact(c))
    {
        for k in 0..c {
            let xhat = (px[k] as f64 - mean[k]) * rstd[k];
            let v = gamma[k] as f64 * rstd[k] * (g[k] as f64 - dbeta[k] / n - xhat * dgamma[k] / n);
            d[k] = v as f32;
        }
    }
    let f32s = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect();
    (dx, f32s(dgamma), f32s(dbeta))
}

/// Backward of `style_projection_forward` (`out = bias + code . weight`): accumulates
/// `dcode += weight . dout` and `dprojection.weight += code (x) dout`, `dprojection.bias +=
/// dout`. dprojection has the projection's shapes ([D, C] and [C]).
pub fn style_projection_backward(
    dout: &[f32],
    code: &[f32],
    projection: &StyleProjection,
    dcode: &mut [f32],
    dprojection: &mut StyleProjection,
) {
    let c = projection.bias.len();
    for (k, (&s, row)) in code.iter().zip(projection.weight.chunks_exact(c)).enumerate() {
        dcode[k] += row.iter().zip(dout).map(|(w, g)| w * g).sum::<f32>();
        for (dw, g) in dprojection.weight[k * c..][..c].iter_mut().zip(dout) {
            *dw += s * g;
        }
    }
    for (db, g) in dprojection.bias.iter_mut().zip(dout) {
        *db += g;
    }
}

/// What one conv layer's backward needs from its forward (weights are frozen, so the input
/// itself is not kept).
#[derive(Debug, Clone)]
pub struct ConvLayerTape {
    /// The layer's physical input size (before the upsample).
    pub in_height: usize,
    pub in_width: usize,
    /// The conv's output before the norm (only with a norm).
    pub conv_output: Option<FeatureMap>,
    /// After the activation, before the residual add.
    pub activated: FeatureMap,
}

/// The gradients of one norm layer's style projections (shapes as in the weights).
#[derive(Debug, Clone, PartialEq)]
pub struct ProjectionGrads {
    pub layer: String,
    pub dgamma: StyleProjection,
    pub dbeta: StyleProjection,
}

impl ProjectionGrads {
    pub fn zeros(layer: &Conv2d) -> Option<ProjectionGrads> {
        let norm = layer.norm.as_ref()?;
        let zeros = |p: &StyleProjection| StyleProjection {
            weight: vec![0.0; p.weight.len()],
            bias: vec![0.0; p.bias.len()],
        };
        Some(ProjectionGrads {
            layer: layer.name.clone(),
            dgamma: zeros(&norm.gamma),
            dbeta: zeros(&norm.beta),
        })
    }
}

/// `conv_layer_forward` that also returns its tape.
pub fn conv_layer_forward_train(
    layer: &Conv2d,
    x: &FeatureMap,
    code: Option<&[f32]>,
    skip: Option<&FeatureMap>,
) -> (FeatureMap, ConvLayerTape) {
    let up = if layer.upsample_before {
        upsample_nearest2x_forward(x)
    } else {
        x.clone()
    };
    let (padded, pad) = match layer.pad_mode {
        PadMode::Zero => (up, layer.pad),
        PadMode::Reflect => (pad_reflect_forward(&up, layer.pad), ZERO_PAD),
    };
    let z = conv2d_forward(
        &padded,
        &layer.weight,
        &layer.bias,
        layer.kernel,
        layer.stride,
        pad,
    );
    let (mut y, conv_output) = match (&layer.norm, code) {
        (Some(norm), Some(code)) => {
            let gamma = style_projection_forward(code, &norm.gamma);
            let beta = style_projection_forward(code, &norm.beta);
            let n =
                crate::reference::style::conditional_instance_norm_forward(&z, &gamma, &beta, norm.epsilon);
            (n, Some(z))
        }
        _ => (z, None),
    };
    activation_forward(&mut y, layer.activation);
    let activated = y.clone();
    if let Some(skip) = skip {
        crate::reference::style::residual_add_forward(&mut y, skip);
    }
    let tape = ConvLayerTape {
        in_height: x.height,
        in_width: x.width,
        conv_output,
        activated,
    };
    (y, tape)
}

const ZERO_PAD: Pad = Pad {
    top: 0,
    left: 0,
    bottom: 0,
    right: 0,
};

/// Backward of `y = activation(conditional_instance_norm(z))` with gamma and beta projected
/// from `code`: returns dz, accumulates into `dprojection` and `dcode`. (The GPU's
/// `instance_norm_backward` overwrites dprojection: the same when it starts at zero.)
pub fn instance_norm_backward(
    norm: &ConditionalInstanceNorm,
    z: &FeatureMap,
    code: &[f32],
    activation: Activation,
    dy: &FeatureMap,
    dprojection: &mut ProjectionGrads,
    dcode: &mut [f32],
) -> FeatureMap {
    let gamma = style_projection_forward(code, &norm.gamma);
    let beta = style_projection_forward(code, &norm.beta);
    let mut y = conditional_instance_norm_forward(z, &gamma, &beta, norm.epsilon);
    activation_forward(&mut y, activation);
    let mut dn = dy.clone();
    activation_backward(&mut dn, &y, activation);
    let (dz, dgamma, dbeta) = conditional_instance_norm_backward(&dn, z, &gamma, norm.epsilon);
    style_projection_backward(&dgamma, code, &norm.gamma, dcode, &mut dprojection.dgamma);
    style_projection_backward(&dbeta, code, &norm.beta, dcode, &mut dprojection.dbeta);
    dz
}

/// Input gradient of a conv layer's linear part ([upsample] -> pad -> conv, dense or
/// depthwise), weights frozen:
/// dx [in_height, in_width, Cin] (physical, before the upsample) from dy [OH, OW, Cout].
pub fn conv_layer_backward_input(
    layer: &Conv2d,
    dy: &FeatureMap,
    in_height: usize,
    in_width: usize,
) -> FeatureMap {
    let up = if layer.upsample_before { 2 } else { 1 };
    let (lh, lw) = (in_height * up, in_width * up);
    let p = layer.pad;
    let (k, s, cin) = (layer.kernel, layer.stride, layer.in_channels);
    let input_grad = |pad: Pad, h: usize, w: usize| {
        if layer.depthwise {
            depthwise_conv2d_backward_input(dy, &layer.weight, k, s, pad, h, w)
        } else {
            conv2d_backward_input(dy, &layer.weight, k, s, pad, h, w, cin)
        }
    };
    let dx = match layer.pad_mode {
        PadMode::Zero => input_grad(p, lh, lw),
        PadMode::Reflect => {
            let (ph, pw) = (lh + p.top + p.bottom, lw + p.left + p.right);
            let dpad = input_grad(ZERO_PAD, ph, pw);
            pad_reflect_backward(&dpad, p, lh, lw)
        }
    };
    if layer.upsample_before {
        upsample_nearest2x_backward(&dx)
    } else {
        dx
    }
}

/// Backward of one layer from `dy` (its output's gradient): accumulates into `dcode` and
/// `dprojection` (when it has a norm) and returns the input's gradient when `need_dx`. The
/// residual's skip gradient (`dy` itself) is the caller's to route.
pub fn conv_layer_backward(
    layer: &Conv2d,
    tape: &ConvLayerTape,
    code: Option<&[f32]>,
    dy: &FeatureMap,
    need_dx: bool,
    dcode: &mut [f32],
    dprojection: Option<&mut ProjectionGrads>,
) -> Option<FeatureMap> {
    let dz = match (&layer.norm, code, &tape.conv_output, dprojection) {
        (Some(norm), Some(code), Some(z), Some(dp)) => {
            instance_norm_backward(norm, z, code, layer.activation, dy, dp, dcode)
        }
        _ => {
            let mut dn = dy.clone();
            activation_backward(&mut dn, &tape.activated, layer.activation);
            dn
        }
    };
    need_dx.then(|| conv_layer_backward_input(layer, &dz, tape.in_height, tape.in_width))
}

/// Everything the transformer's backward needs from its forward.
#[derive(Debug, Clone)]
pub struct StyleTape {
    /// One per layer, in forward order.
    pub layers: Vec<ConvLayerTape>,
    pub code: Vec<f32>,
}

/// Gradients of the transform module: the style code and every norm layer's projections (in
/// layer order).
#[derive(Debug, Clone, PartialEq)]
pub struct StyleGrads {
    pub dstyle_code: Vec<f32>,
    pub dprojections: Vec<ProjectionGrads>,
}

/// `style_transform_forward` that keeps its tape. Only conv layers (the transformer's).
pub fn style_transform_forward_train(
    net: &StyleNetwork,
    content: &FeatureMap,
    code: &[f32],
) -> Result<(FeatureMap, StyleTape), ForwardError> {
    // The forward's own checks (sizes, code length), and the output to compare against.
    crate::reference::style::style_transform_forward(net, content, code)?;
    let kept: std::collections::HashSet<usize> = net.convs().filter_map(|c| c.residual_from).collect();
    let mut saved = std::collections::HashMap::new();
    let mut tapes = Vec::with_capacity(net.layers.len());
    let mut cur = content.clone();
    for (i, layer) in net.layers.iter().enumerate() {
        let Layer::Conv(c) = layer else {
            return Err(ForwardError(format!(
                "{}: backward covers conv layers only",
                net.name
            )));
        };
        if c.depthwise {
            return Err(ForwardError(format!(
                "{}: backward has no depthwise conv",
                net.name
            )));
        }
        if kept.contains(&i) {
            saved.insert(i, cur.clone());
        }
        let skip = c.residual_from.and_then(|j| saved.get(&j));
        let (y, tape) = conv_layer_forward_train(c, &cur, Some(code), skip);
        tapes.push(tape);
        cur = y;
    }
    Ok((
        cur,
        StyleTape {
            layers: tapes,
            code: code.to_vec(),
        },
    ))
}

/// The layers the backward visits: from the first norm layer on (earlier layers hold no
/// trainable parameter, so no gradient goes below it).
pub fn first_norm_layer(net: &StyleNetwork) -> Option<usize> {
    net.layers
        .iter()
        .position(|l| matches!(l, Layer::Conv(c) if c.norm.is_some()))
}

/// Backward of the transformer from `d_output` ([H, W, 3], the loss's gradient with respect
/// to the output image): layer backwards in reverse order, residual gradients routed to the
/// input of the layer they skipped from.
pub fn style_transform_backward(net: &StyleNetwork, tape: &StyleTape, d_output: &FeatureMap) -> StyleGrads {
    let code = &tape.code;
    let mut dcode = vec![0f32; code.len()];
    let mut dprojections: Vec<ProjectionGrads> = net.convs().filter_map(ProjectionGrads::zeros).collect();
    let Some(first) = first_norm_layer(net) else {
        return StyleGrads {
            dstyle_code: dcode,
            dprojections,
        };
    };
    // d(input of layer j) contributed by a residual that skips from j.
    let mut skip_grads: std::collections::HashMap<usize, FeatureMap> = Default::default();
    let mut norm_index = dprojections.len();
    let mut dy = d_output.clone();
    for i in (first..net.layers.len()).rev() {
        let Layer::Conv(c) = &net.layers[i] else {
            unreachable!("style_transform_forward_train refuses other layers")
        };
        if let Some(j) = c.residual_from {
            let d = residual_add_backward(&dy);
            match skip_grads.get_mut(&j) {
                Some(acc) => acc.data.iter_mut().zip(&d.data).for_each(|(a, b)| *a += b),
                None => {
                    skip_grads.insert(j, d);
                }
            }
        }
        let dp = if c.norm.is_some() {
            norm_index -= 1;
            Some(&mut dprojections[norm_index])
        } else {
            None
        };
        let dx = conv_layer_backward(c, &tape.layers[i], Some(code), &dy, i > first, &mut dcode, dp);
        if let Some(mut dx) = dx {
            if let Some(s) = skip_grads.remove(&i) {
                dx.data.iter_mut().zip(&s.data).for_each(|(a, b)| *a += b);
            }
            dy = dx;
        }
    }
    StyleGrads {
        dstyle_code: dcode,
        dprojections,
    }
}
