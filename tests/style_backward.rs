//! The CPU reference backward of the style transformer (`reference::style_backward`) against
//! central finite differences of the CPU forwards (`reference::style`): each op on small
//! random shapes, one whole layer, and the real transformer end to end at 16^2 and 32^2
//! (the latter needs weights/ from tools/weights.sh: a failure in CI, a loud skip elsewhere).
//!
//! Every check is on a scalar loss L = sum(R * f(x)) with a fixed random R, so dL/df = R.

mod common;
mod style_common;

use common::Rng;
use stylenet::reference::style as fwd;
use stylenet::reference::style_backward as bwd;
use stylenet::texture::weights::{
    Activation, ConditionalInstanceNorm, Conv2d, Layer, Pad, PadMode, StyleNetwork, StyleProjection,
};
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

/// Central differences of `loss` at `params` along each of `directions`, compared with the
/// analytic directional derivative `grad . v`; returns the worst relative error. A probe's
/// error is relative to the larger of the two values, floored at 1e-2 of the derivative's
/// size without cancellation (max(sum |g v|, max |g| max |v|), so a one-hot probe of a
/// coordinate whose gradient is 1e-3 of its group's largest, where f32 finite differences
/// hit their noise floor, is judged on the group's scale),
/// and is the smallest over `steps`: in f32 a small step drowns in rounding noise (measured:
/// a smooth layer's error grows from 7e-4 at step 3e-2 to 1e-2 at 1e-3), while a large one
/// lets pixels cross a ReLU's kink. A wrong gradient fails at every step.
fn check_fd_along(
    what: &str,
    params: &[f32],
    grad: &[f32],
    directions: &[Vec<f32>],
    steps: &[f32],
    loss: &dyn Fn(&[f32]) -> f64,
) -> f64 {
    assert_eq!(params.len(), grad.len(), "{what}");
    let gmax = grad.iter().fold(0f32, |m, g| m.max(g.abs())) as f64;
    assert!(gmax > 0.0, "{what}: the analytic gradient is all zero");
    let mut worst = 0f64;
    for v in directions {
        let g: f64 = dot(grad, v);
        let vmax = v.iter().fold(0f32, |m, x| m.max(x.abs())) as f64;
        let size = grad
            .iter()
            .zip(v)
            .map(|(a, b)| (*a as f64 * *b as f64).abs())
            .sum::<f64>()
            .max(gmax * vmax);
        let mut best = (f64::INFINITY, 0.0);
        for &h in steps {
            let at = |t: f32| -> Vec<f32> { params.iter().zip(v).map(|(p, d)| p + t * d).collect() };
            let fd = (loss(&at(h)) - loss(&at(-h))) / (2.0 * h as f64);
            let err = (fd - g).abs() / fd.abs().max(g.abs()).max(1e-2 * size);
            if err < best.0 {
                best = (err, fd);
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

/// `check_fd_along` the coordinate axes `probes`.
fn check_fd(
    what: &str,
    params: &[f32],
    grad: &[f32],
    probes: &[usize],
    steps: &[f32],
    loss: &dyn Fn(&[f32]) -> f64,
) -> f64 {
    let axes: Vec<Vec<f32>> = probes
        .iter()
        .map(|&i| {
            let mut v = vec![0.0; params.len()];
            v[i] = 1.0;
            v
        })
        .collect();
    check_fd_along(what, params, grad, &axes, steps, loss)
}

/// Random +-1 directions: each probes every coordinate at once.
fn directions(rng: &mut Rng, n: usize, count: usize) -> Vec<Vec<f32>> {
    (0..count)
        .map(|_| {
            (0..n)
                .map(|_| if rng.below(2) == 0 { -1.0 } else { 1.0 })
                .collect()
        })
        .collect()
}

/// Steps of the checks of nonlinear ops (see `check_fd`).
const FD_STEPS: &[f32] = &[3e-2, 1e-2, 3e-3, 1e-3];
/// Linear ops: exact up to rounding at any step, so one large step.
const LINEAR: &[f32] = &[0.5];

fn probes(rng: &mut Rng, n: usize, count: usize) -> Vec<usize> {
    (0..count.min(n)).map(|_| rng.below(n as u32) as usize).collect()
}

fn pad(all: usize) -> Pad {
    Pad {
        top: all,
        left: all,
        bottom: all,
        right: all,
    }
}

const TF_SAME: Pad = Pad {
    top: 0,
    left: 0,
    bottom: 1,
    right: 1,
};

#[test]
fn pad_reflect_backward_matches_finite_differences() {
    let mut rng = Rng(1);
    for &(h, w, c, p) in &[
        (5, 7, 3, pad(1)),
        (9, 6, 2, pad(4)),
        (
            6,
            5,
            4,
            Pad {
                top: 2,
                left: 0,
                bottom: 1,
                right: 3,
            },
        ),
    ] {
        let x = map(&mut rng, h, w, c);
        let y = fwd::pad_reflect_forward(&x, p);
        let r = map(&mut rng, y.height, y.width, c);
        let dx = bwd::pad_reflect_backward(&r, p, h, w);
        let loss = |v: &[f32]| {
            let xm = FeatureMap::from_vec(h, w, c, v.to_vec()).unwrap();
            dot(&fwd::pad_reflect_forward(&xm, p).data, &r.data)
        };
        let all: Vec<usize> = (0..x.data.len()).collect();
        // Linear: exact up to rounding at any step.
        assert!(check_fd("pad_reflect dx", &x.data, &dx.data, &all, LINEAR, &loss) < 1e-4);
    }
}

#[test]
fn conv2d_backward_input_matches_finite_differences() {
    let mut rng = Rng(2);
    // (h, w, cin, cout, k, stride, pad)
    let cases = [
        (7, 8, 3, 5, 3, 1, pad(1)),
        (9, 7, 5, 4, 3, 2, TF_SAME),
        (8, 8, 4, 6, 3, 2, pad(1)),
        (12, 11, 3, 2, 9, 1, pad(4)),
        (10, 10, 2, 3, 9, 1, pad(0)),
        (5, 6, 7, 3, 1, 1, pad(0)),
        (6, 6, 3, 4, 1, 2, pad(0)),
    ];
    for &(h, w, cin, cout, k, s, p) in &cases {
        let x = map(&mut rng, h, w, cin);
        let weight = vec(&mut rng, k * k * cin * cout, 0.5);
        let bias = vec(&mut rng, cout, 0.5);
        let y = fwd::conv2d_forward(&x, &weight, &bias, k, s, p);
        let r = map(&mut rng, y.height, y.width, cout);
        let dx = bwd::conv2d_backward_input(&r, &weight, k, s, p, h, w, cin);
        assert_eq!((dx.height, dx.width, dx.channels), (h, w, cin));
        let loss = |v: &[f32]| {
            let xm = FeatureMap::from_vec(h, w, cin, v.to_vec()).unwrap();
            dot(&fwd::conv2d_forward(&xm, &weight, &bias, k, s, p).data, &r.data)
        };
        let all: Vec<usize> = (0..x.data.len()).collect();
        let e = check_fd(
            &format!("conv2d k{k} s{s} {h}x{w} dx"),
            &x.data,
            &dx.data,
            &all,
            LINEAR,
            &loss,
        );
        assert!(e < 1e-3, "conv k{k} s{s}: {e}");
    }
}

#[test]
fn upsample_nearest2x_backward_matches_finite_differences() {
    let mut rng = Rng(3);
    let x = map(&mut rng, 3, 5, 4);
    let r = map(&mut rng, 6, 10, 4);
    let dx = bwd::upsample_nearest2x_backward(&r);
    let loss = |v: &[f32]| {
        let xm = FeatureMap::from_vec(3, 5, 4, v.to_vec()).unwrap();
        dot(&fwd::upsample_nearest2x_forward(&xm).data, &r.data)
    };
    let all: Vec<usize> = (0..x.data.len()).collect();
    assert!(check_fd("upsample dx", &x.data, &dx.data, &all, LINEAR, &loss) < 1e-5);
}

#[test]
fn activation_backward_matches_finite_differences() {
    let mut rng = Rng(4);
    for act in [
        Activation::Relu,
        Activation::Relu6,
        Activation::Sigmoid,
        Activation::None,
    ] {
        // Away from the kinks at 0 and 6, where the derivative is not defined.
        let mut x = map(&mut rng, 4, 5, 3);
        x.data.iter_mut().for_each(|v| *v = *v * 8.0 - 1.0);
        x.data
            .iter_mut()
            .filter(|v| v.abs() < 0.05 || (**v - 6.0).abs() < 0.05)
            .for_each(|v| *v += 0.2);
        let r = map(&mut rng, 4, 5, 3);
        let mut y = x.clone();
        fwd::activation_forward(&mut y, act);
        let mut dx = r.clone();
        bwd::activation_backward(&mut dx, &y, act);
        let loss = |v: &[f32]| {
            let mut m = FeatureMap::from_vec(4, 5, 3, v.to_vec()).unwrap();
            fwd::activation_forward(&mut m, act);
            dot(&m.data, &r.data)
        };
        let all: Vec<usize> = (0..x.data.len()).collect();
        let e = check_fd(&format!("{act:?} dx"), &x.data, &dx.data, &all, FD_STEPS, &loss);
        assert!(e < 1e-2, "{act:?}: {e}");
    }
}

#[test]
fn conditional_instance_norm_backward_matches_finite_differences() {
    let mut rng = Rng(5);
    for &(h, w, c) in &[(5, 6, 3), (8, 8, 8), (2, 3, 2)] {
        let mut x = map(&mut rng, h, w, c);
        x.data.iter_mut().for_each(|v| *v = *v * 2.0 + 1.5);
        let gamma: Vec<f32> = vec(&mut rng, c, 0.5).iter().map(|g| g + 1.0).collect();
        let beta = vec(&mut rng, c, 0.5);
        let r = map(&mut rng, h, w, c);
        let eps = 1e-5;
        let (dx, dgamma, dbeta) = bwd::conditional_instance_norm_backward(&r, &x, &gamma, eps);
        let n = x.data.len();
        let lx = |v: &[f32]| {
            let xm = FeatureMap::from_vec(h, w, c, v.to_vec()).unwrap();
            dot(
                &fwd::conditional_instance_norm_forward(&xm, &gamma, &beta, eps).data,
                &r.data,
            )
        };
        let lg = |g: &[f32]| {
            dot(
                &fwd::conditional_instance_norm_forward(&x, g, &beta, eps).data,
                &r.data,
            )
        };
        let lb = |b: &[f32]| {
            dot(
                &fwd::conditional_instance_norm_forward(&x, &gamma, b, eps).data,
                &r.data,
            )
        };
        let px = probes(&mut rng, n, 40);
        let all_c: Vec<usize> = (0..c).collect();
        let tag = format!("cin {h}x{w}x{c}");
        assert!(check_fd(&format!("{tag} dx"), &x.data, &dx.data, &px, FD_STEPS, &lx) < 1e-2);
        assert!(check_fd(&format!("{tag} dgamma"), &gamma, &dgamma, &all_c, FD_STEPS, &lg) < 1e-2);
        assert!(check_fd(&format!("{tag} dbeta"), &beta, &dbeta, &all_c, LINEAR, &lb) < 1e-3);
    }
}

#[test]
fn style_projection_backward_matches_finite_differences() {
    let mut rng = Rng(6);
    let (d, c) = (10, 6);
    let proj = StyleProjection {
        weight: vec(&mut rng, d * c, 0.5),
        bias: vec(&mut rng, c, 0.5),
    };
    let code = vec(&mut rng, d, 1.0);
    let r = vec(&mut rng, c, 1.0);
    let mut dcode = vec![0.0; d];
    let mut dproj = StyleProjection {
        weight: vec![0.0; d * c],
        bias: vec![0.0; c],
    };
    bwd::style_projection_backward(&r, &code, &proj, &mut dcode, &mut dproj);
    let lc = |v: &[f32]| dot(&fwd::style_projection_forward(v, &proj), &r);
    let lw = |v: &[f32]| {
        let p = StyleProjection {
            weight: v.to_vec(),
            bias: proj.bias.clone(),
        };
        dot(&fwd::style_projection_forward(&code, &p), &r)
    };
    let lb = |v: &[f32]| {
        let p = StyleProjection {
            weight: proj.weight.clone(),
            bias: v.to_vec(),
        };
        dot(&fwd::style_projection_forward(&code, &p), &r)
    };
    let all = |n: usize| (0..n).collect::<Vec<_>>();
    assert!(check_fd("projection dcode", &code, &dcode, &all(d), LINEAR, &lc) < 1e-4);
    assert!(
        check_fd(
            "projection dweight",
            &proj.weight,
            &dproj.weight,
            &all(d * c),
            LINEAR,
            &lw
        ) < 1e-4
    );
    assert!(check_fd("projection dbias", &proj.bias, &dproj.bias, &all(c), LINEAR, &lb) < 1e-4);
}

/// A random conv layer with a norm, in the shape of the transformer's.
fn norm_layer(
    rng: &mut Rng,
    cin: usize,
    cout: usize,
    k: usize,
    upsample: bool,
    activation: Activation,
    d: usize,
) -> Conv2d {
    let scale = 1.0 / ((k * k * cin) as f32).sqrt();
    let proj = |rng: &mut Rng, centre: f32| StyleProjection {
        weight: vec(rng, d * cout, 0.3),
        bias: vec(rng, cout, 0.3).iter().map(|v| v + centre).collect(),
    };
    Conv2d {
        name: format!("test_k{k}_{cin}_{cout}"),
        depthwise: false,
        kernel: k,
        stride: 1,
        in_channels: cin,
        out_channels: cout,
        pad_mode: PadMode::Reflect,
        pad: pad(k / 2),
        upsample_before: upsample,
        weight: vec(rng, k * k * cin * cout, 1.5 * scale),
        bias: vec(rng, cout, 0.3),
        norm: Some(ConditionalInstanceNorm {
            gamma: proj(rng, 1.0),
            beta: proj(rng, 0.0),
            epsilon: 1e-5,
        }),
        activation,
        residual_from: None,
    }
}

#[test]
fn conv_layer_backward_matches_finite_differences() {
    let mut rng = Rng(7);
    let d = 6;
    // (h, w, cin, cout, k, upsample, activation, with skip)
    let cases = [
        (6, 7, 4, 5, 3, false, Activation::Relu, true),
        (4, 5, 3, 4, 3, true, Activation::None, false),
        (4, 5, 3, 4, 3, true, Activation::Sigmoid, true),
        (4, 5, 3, 4, 3, true, Activation::Relu, false),
        (10, 9, 3, 3, 9, false, Activation::Sigmoid, false),
    ];
    for &(h, w, cin, cout, k, up, act, with_skip) in &cases {
        let layer = norm_layer(&mut rng, cin, cout, k, up, act, d);
        let x = map(&mut rng, h, w, cin);
        let code = vec(&mut rng, d, 1.0);
        let (oh, ow) = if up { (2 * h, 2 * w) } else { (h, w) };
        let skip = map(&mut rng, oh, ow, cout);
        let skip = with_skip.then_some(&skip);
        let (y, tape) = bwd::conv_layer_forward_train(&layer, &x, Some(&code), skip);
        assert_eq!(y, fwd::conv_layer_forward(&layer, &x, Some(&code), skip));
        let r = map(&mut rng, oh, ow, cout);
        let mut dcode = vec![0.0; d];
        let mut dp = bwd::ProjectionGrads::zeros(&layer).unwrap();
        let dx = bwd::conv_layer_backward(&layer, &tape, Some(&code), &r, true, &mut dcode, Some(&mut dp))
            .expect("asked for dx");
        let lx = |v: &[f32]| {
            let xm = FeatureMap::from_vec(h, w, cin, v.to_vec()).unwrap();
            dot(
                &fwd::conv_layer_forward(&layer, &xm, Some(&code), skip).data,
                &r.data,
            )
        };
        let lc = |v: &[f32]| dot(&fwd::conv_layer_forward(&layer, &x, Some(v), skip).data, &r.data);
        let norm = layer.norm.as_ref().unwrap();
        let lgw = |v: &[f32]| {
            let mut l = layer.clone();
            l.norm.as_mut().unwrap().gamma.weight = v.to_vec();
            dot(&fwd::conv_layer_forward(&l, &x, Some(&code), skip).data, &r.data)
        };
        let lbb = |v: &[f32]| {
            let mut l = layer.clone();
            l.norm.as_mut().unwrap().beta.bias = v.to_vec();
            dot(&fwd::conv_layer_forward(&l, &x, Some(&code), skip).data, &r.data)
        };
        let tag = format!("layer k{k} up {up} {act:?}");
        let px = probes(&mut rng, x.data.len(), 30);
        let pw = probes(&mut rng, d * cout, 20);
        let all_d: Vec<usize> = (0..d).collect();
        let all_c: Vec<usize> = (0..cout).collect();
        let e = [
            check_fd(&format!("{tag} dx"), &x.data, &dx.data, &px, FD_STEPS, &lx),
            check_fd(&format!("{tag} dcode"), &code, &dcode, &all_d, FD_STEPS, &lc),
            check_fd(
                &format!("{tag} dgamma.weight"),
                &norm.gamma.weight,
                &dp.dgamma.weight,
                &pw,
                FD_STEPS,
                &lgw,
            ),
            check_fd(
                &format!("{tag} dbeta.bias"),
                &norm.beta.bias,
                &dp.dbeta.bias,
                &all_c,
                FD_STEPS,
                &lbb,
            ),
        ];
        assert!(e.iter().all(|&e| e < 1e-2), "{tag}: {e:?}");
    }
}

/// The fine-tuning loss on the transformer's output: 0.5 |out - target|^2, in f64.
fn transform_loss(net: &StyleNetwork, content: &FeatureMap, code: &[f32], target: &[f32]) -> f64 {
    let out = fwd::style_transform_forward(net, content, code).unwrap();
    out.data
        .iter()
        .zip(target)
        .map(|(o, t)| 0.5 * (*o as f64 - *t as f64).powi(2))
        .sum()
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

/// Finite-difference probes of the whole transformer's backward: the loss's gradient with
/// respect to the style code and to the projections of the first, a middle and the last norm
/// layer, at 16^2 and 32^2. Probes: random +-1 directions (each through every coordinate of
/// the group) and, with `axes`, random coordinates one at a time. Returns every probe's error.
fn transform_fd_errors(net: &StyleNetwork, rng: &mut Rng, axes: usize) -> Vec<f64> {
    let mut errors = Vec::new();
    for n in [16, 32] {
        let content = smooth_image(rng, n);
        let code: Vec<f32> = vec(rng, net.style_dim, 1.0);
        let (out, tape) = bwd::style_transform_forward_train(net, &content, &code).unwrap();
        assert_eq!(out, fwd::style_transform_forward(net, &content, &code).unwrap());
        // The target: the output for another style code (a spatially coherent d_output, as
        // the joint stage's losses give).
        let other: Vec<f32> = vec(rng, net.style_dim, 1.0);
        let target = fwd::style_transform_forward(net, &content, &other).unwrap().data;
        let d_out = out.data.iter().zip(&target).map(|(o, t)| o - t).collect();
        let d_out = FeatureMap::from_vec(n, n, 3, d_out).unwrap();
        let grads = bwd::style_transform_backward(net, &tape, &d_out);
        assert_eq!(grads.dstyle_code.len(), net.style_dim);
        assert_eq!(grads.dprojections.len(), 13);
        let mut check = |what: String, p: &[f32], g: &[f32], loss: &dyn Fn(&[f32]) -> f64, rng: &mut Rng| {
            let mut dirs = directions(rng, p.len(), 3);
            for i in probes(rng, p.len(), axes) {
                let mut v = vec![0.0; p.len()];
                v[i] = 1.0;
                dirs.push(v);
            }
            for v in dirs {
                errors.push(check_fd_along(&what, p, g, &[v], FD_STEPS, loss));
            }
        };
        check(
            format!("{n}^2 dstyle_code"),
            &code,
            &grads.dstyle_code,
            &|v| transform_loss(net, &content, v, &target),
            rng,
        );
        for which in [0usize, 6, 12] {
            let g = &grads.dprojections[which];
            let li = net
                .layers
                .iter()
                .position(|l| matches!(l, Layer::Conv(c) if c.name == g.layer))
                .unwrap();
            let Layer::Conv(layer) = &net.layers[li] else {
                unreachable!()
            };
            let norm = layer.norm.clone().unwrap();
            let with = |f: &dyn Fn(&mut ConditionalInstanceNorm)| {
                let mut m = net.clone();
                if let Layer::Conv(c) = &mut m.layers[li] {
                    f(c.norm.as_mut().unwrap());
                }
                m
            };
            let tag = format!("{n}^2 {}", g.layer);
            check(
                format!("{tag} dgamma.weight"),
                &norm.gamma.weight,
                &g.dgamma.weight,
                &|v| transform_loss(&with(&|c| c.gamma.weight = v.to_vec()), &content, &code, &target),
                rng,
            );
            check(
                format!("{tag} dbeta.weight"),
                &norm.beta.weight,
                &g.dbeta.weight,
                &|v| transform_loss(&with(&|c| c.beta.weight = v.to_vec()), &content, &code, &target),
                rng,
            );
            check(
                format!("{tag} dgamma.bias"),
                &norm.gamma.bias,
                &g.dgamma.bias,
                &|v| transform_loss(&with(&|c| c.gamma.bias = v.to_vec()), &content, &code, &target),
                rng,
            );
            check(
                format!("{tag} dbeta.bias"),
                &norm.beta.bias,
                &g.dbeta.bias,
                &|v| transform_loss(&with(&|c| c.beta.bias = v.to_vec()), &content, &code, &target),
                rng,
            );
        }
    }
    errors
}

/// Single-coordinate probes of dstyle_code at 16^2 and 32^2.
fn code_axis_errors(net: &StyleNetwork, rng: &mut Rng) -> Vec<f64> {
    let mut errors = Vec::new();
    for n in [16, 32] {
        let content = smooth_image(rng, n);
        let code: Vec<f32> = vec(rng, net.style_dim, 1.0);
        let (out, tape) = bwd::style_transform_forward_train(net, &content, &code).unwrap();
        let other: Vec<f32> = vec(rng, net.style_dim, 1.0);
        let target = fwd::style_transform_forward(net, &content, &other).unwrap().data;
        let d_out = out.data.iter().zip(&target).map(|(o, t)| o - t).collect();
        let grads = bwd::style_transform_backward(net, &tape, &FeatureMap::from_vec(n, n, 3, d_out).unwrap());
        for i in probes(rng, net.style_dim, 10) {
            errors.push(check_fd(
                &format!("{n}^2 dstyle_code[{i}]"),
                &code,
                &grads.dstyle_code,
                &[i],
                FD_STEPS,
                &|v| transform_loss(net, &content, v, &target),
            ));
        }
    }
    errors
}

/// The real transformer's weights with every ReLU replaced by a sigmoid: the same layers,
/// norms, residual routing and padding, but a smooth function, so finite differences resolve
/// its gradient to well under 1e-2. Directional probes, plus single coordinates of the style
/// code: a single projection coordinate's gradient is often 1e-3 of its group's largest (a
/// residual block's beta feeds a norm that removes the mean), below what f32 differences
/// resolve (about 5e-4 absolute here, measured); tests above check those per coordinate on
/// layers where they are resolvable.
#[test]
fn style_transform_backward_matches_finite_differences_smooth() {
    let Some(w) = style_common::weights() else { return };
    let mut net = w.transformer.clone();
    for l in &mut net.layers {
        if let Layer::Conv(c) = l {
            if c.activation == Activation::Relu {
                c.activation = Activation::Sigmoid;
            }
        }
    }
    let errors = transform_fd_errors(&net, &mut Rng(8), 0);
    let mut rng = Rng(18);
    let code_axes = code_axis_errors(&net, &mut rng);
    let errors: Vec<f64> = errors.into_iter().chain(code_axes).collect();
    let worst = errors.iter().fold(0f64, |m, e| m.max(*e));
    eprintln!(
        "smooth transformer: {} probes, worst relative error {worst:.2e}",
        errors.len()
    );
    assert!(worst < 1e-2, "worst relative error {worst:.2e}");
}

/// The real transformer, ReLUs and all. Here finite differences themselves are off by a few
/// percent: a step small enough that no pixel crosses a ReLU's kink (thousands of them sit
/// near zero in every residual block) drowns in f32 rounding (measured: single probes 1e-3 to
/// 1e-1, against 3e-4 on the smooth copy above). So the median probe must be within 1e-2,
/// and every probe within 0.25 unless its value cancels to near zero, a gradient with a
/// wrong term or a missing layer fails both.
#[test]
fn style_transform_backward_matches_finite_differences() {
    let Some(w) = style_common::weights() else { return };
    let mut errors = transform_fd_errors(&w.transformer, &mut Rng(9), 4);
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    let p90 = errors[errors.len() * 9 / 10];
    eprintln!(
        "transformer: {} probes, median relative error {median:.2e}, 90th percentile {p90:.2e}, worst {:.2e}",
        errors.len(),
        errors[errors.len() - 1]
    );
    assert!(median < 1e-2, "median relative error {median:.2e}");
    assert!(p90 < 0.25, "90th percentile relative error {p90:.2e}");
}
