//! The style transformer's backward on the GPU (`texture::{conv2d_backward,
//! instance_norm_backward, train}`) against the CPU reference (`reference::style_backward`,
//! itself finite-difference checked in tests/style_backward.rs): each kernel on random inputs
//! with every conv variant forced, the whole transformer at 32^2 and 64^2 (bit-identical on a
//! second run), and a style-code fit by Adam.
//!
//! The whole-network tests need weights/ from tools/weights.sh (a failure in CI, a loud skip
//! elsewhere).

mod common;
mod style_common;

use common::Rng;
use stylenet::gpu::Gpu;
use stylenet::optim::Adam;
use stylenet::reference::style as fwd;
use stylenet::reference::style_backward as bwd;
use stylenet::texture::conv2d::ConvVariant;
use stylenet::texture::conv2d_backward::{self, conv_layer_backward_input, GpuConvBackward};
use stylenet::texture::gpu_map::GpuMap;
use stylenet::texture::instance_norm::{pack_projection, GpuNorm};
use stylenet::texture::instance_norm_backward::{self, instance_norm_backward};
use stylenet::texture::network::{GpuLayer, GpuStyleNet};
use stylenet::texture::train::{unpack_projection_grads, GpuTransformTrainer};
use stylenet::texture::weights::{
    Activation, ConditionalInstanceNorm, Conv2d, Layer, Pad, PadMode, StyleProjection,
};
use stylenet::texture::FeatureMap;

fn vec(rng: &mut Rng, n: usize, scale: f32) -> Vec<f32> {
    (0..n).map(|_| rng.range(-scale, scale)).collect()
}

fn map(rng: &mut Rng, h: usize, w: usize, c: usize) -> FeatureMap {
    FeatureMap::from_vec(h, w, c, vec(rng, h * w * c, 1.0)).expect("sizes match")
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Worst |a - b| relative to the reference's largest magnitude.
fn rel_diff(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(1e-12f32, |m, v| m.max(v.abs()));
    got.iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max)
        / scale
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

#[test]
fn style_backward_kernels_name_their_entries_by_op() {
    for kernel in conv2d_backward::kernels()
        .into_iter()
        .chain(instance_norm_backward::kernels())
    {
        let module = common::checked_module(kernel, false);
        let op = kernel
            .name
            .trim_start_matches("texture/")
            .trim_end_matches("_backward");
        for entry in &module.entry_points {
            assert!(
                entry.name.starts_with(&format!("{op}_backward")),
                "{}",
                entry.name
            );
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn conv_layer(
    rng: &mut Rng,
    cin: usize,
    cout: usize,
    kernel: usize,
    stride: usize,
    pad_mode: PadMode,
    pad: Pad,
    upsample_before: bool,
) -> Conv2d {
    Conv2d {
        name: format!("test_k{kernel}_s{stride}_{cin}_{cout}"),
        depthwise: false,
        kernel,
        stride,
        in_channels: cin,
        out_channels: cout,
        pad_mode,
        pad,
        upsample_before,
        weight: vec(rng, kernel * kernel * cin * cout, 1.0 / kernel as f32),
        bias: vec(rng, cout, 0.3),
        norm: None,
        activation: Activation::None,
        residual_from: None,
    }
}

#[test]
fn conv_layer_backward_input_matches_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(21);
    use PadMode::*;
    // (h, w, cin, cout, k, stride, pad mode, pad, upsample)
    let cases = [
        (7, 9, 3, 5, 3, 1, Reflect, pad(1), false),
        (9, 7, 5, 12, 3, 2, Zero, TF_SAME, false),
        (8, 8, 8, 16, 3, 2, Reflect, pad(1), false),
        (11, 10, 16, 32, 3, 2, Reflect, pad(1), false),
        (12, 13, 3, 8, 9, 1, Reflect, pad(4), false),
        (10, 12, 8, 3, 9, 1, Reflect, pad(4), false),
        (5, 6, 13, 10, 1, 1, Zero, pad(0), false),
        (6, 5, 4, 6, 1, 2, Zero, pad(0), false),
        (5, 4, 32, 16, 3, 1, Reflect, pad(1), true),
        (6, 7, 16, 8, 3, 1, Reflect, pad(1), true),
        (4, 3, 5, 3, 3, 1, Zero, pad(1), true),
        (20, 18, 32, 32, 3, 1, Reflect, pad(1), false),
        // Zero padding at stride 1 takes the direct transposed conv (no fold).
        (9, 11, 12, 8, 3, 1, Zero, pad(1), false),
        (13, 10, 4, 3, 9, 1, Zero, pad(4), false),
        (17, 19, 24, 16, 1, 1, Zero, pad(0), false),
        // 3x3 stride 2, zero padding, at most 4 inputs, outputs a multiple of 4 (the
        // predictor's stem): one direct strip pass; left pads 0, 1, 2, partial strips.
        (20, 22, 3, 8, 3, 2, Zero, TF_SAME, false),
        (13, 17, 1, 4, 3, 2, Zero, pad(1), false),
        (
            9,
            12,
            4,
            12,
            3,
            2,
            Zero,
            Pad {
                top: 2,
                left: 2,
                bottom: 0,
                right: 1,
            },
            false,
        ),
        (8, 9, 2, 16, 3, 2, Zero, TF_SAME, false),
    ];
    for variant in variants(&gpu) {
        for &(h, w, cin, cout, k, s, mode, p, up) in &cases {
            let layer = conv_layer(&mut rng, cin, cout, k, s, mode, p, up);
            let x = map(&mut rng, h, w, cin);
            let y = fwd::conv_layer_forward(&layer, &x, None, None);
            let dy = map(&mut rng, y.height, y.width, cout);
            let want = bwd::conv_layer_backward_input(&layer, &dy, h, w);
            let bw = GpuConvBackward::upload(&gpu, &layer).unwrap_or_else(|e| panic!("{e}"));
            let dyg = GpuMap::upload(&gpu, "dy", &dy).unwrap_or_else(|e| panic!("{e}"));
            let mut enc = gpu.encoder();
            let dx = conv_layer_backward_input(&gpu, &mut enc, &bw, &dyg, h as u32, w as u32, variant)
                .unwrap_or_else(|e| panic!("{e}"));
            gpu.submit(enc);
            let got = dx.download_blocking(&gpu).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!((got.height, got.width, got.channels), (h, w, cin));
            let d = rel_diff(&got.data, &want.data);
            eprintln!(
                "conv backward {variant:?} {h}x{w} {} {mode:?} up {up}: rel diff {d:.2e}",
                layer.name
            );
            assert!(d < 1e-5, "{variant:?} {} {h}x{w}: {d}", layer.name);
        }
    }
    // A dy that is not this layer's output is refused.
    let layer = conv_layer(&mut rng, 3, 4, 3, 1, Reflect, pad(1), false);
    let bw = GpuConvBackward::upload(&gpu, &layer).unwrap_or_else(|e| panic!("{e}"));
    let dyg = GpuMap::upload(&gpu, "dy", &map(&mut rng, 5, 5, 4)).unwrap_or_else(|e| panic!("{e}"));
    let mut enc = gpu.encoder();
    assert!(conv_layer_backward_input(&gpu, &mut enc, &bw, &dyg, 6, 5, ConvVariant::Tiled).is_err());
    drop(enc);
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn instance_norm_backward_matches_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(22);
    // (h, w, c, style dim, activation)
    let cases = [
        (7, 5, 6, 10, Activation::Relu),
        (9, 11, 3, 100, Activation::Sigmoid),
        (40, 33, 32, 100, Activation::None),
        (16, 16, 8, 100, Activation::Relu),
        (2, 3, 5, 4, Activation::Relu6),
        // Several of the forward's statistics blocks: RGB as vec4s, quads, scalar.
        (64, 65, 3, 8, Activation::Relu),
        (50, 60, 8, 12, Activation::Sigmoid),
        (45, 50, 5, 6, Activation::None),
    ];
    for &(h, w, c, d, act) in &cases {
        let proj = |rng: &mut Rng, centre: f32| StyleProjection {
            weight: vec(rng, d * c, 0.2),
            bias: vec(rng, c, 0.5).iter().map(|v| v + centre).collect(),
        };
        let norm = ConditionalInstanceNorm {
            gamma: proj(&mut rng, 1.0),
            beta: proj(&mut rng, 0.0),
            epsilon: 1e-5,
        };
        let mut z = map(&mut rng, h, w, c);
        z.data.iter_mut().for_each(|v| *v = *v * 2.0 + 3.0);
        if act == Activation::Relu6 {
            z.data.iter_mut().for_each(|v| *v *= 4.0);
        }
        let code = vec(&mut rng, d, 1.0);
        let dy = map(&mut rng, h, w, c);
        // dcode accumulates: start it away from zero.
        let dcode0 = vec(&mut rng, d, 1.0);
        let mut want_dcode = dcode0.clone();
        let layer_name = "norm".to_string();
        let zeros = |p: &StyleProjection| StyleProjection {
            weight: vec![0.0; p.weight.len()],
            bias: vec![0.0; p.bias.len()],
        };
        let mut want_dp = bwd::ProjectionGrads {
            layer: layer_name.clone(),
            dgamma: zeros(&norm.gamma),
            dbeta: zeros(&norm.beta),
        };
        let want = bwd::instance_norm_backward(&norm, &z, &code, act, &dy, &mut want_dp, &mut want_dcode);
        let g = GpuNorm::upload(&gpu, "norm", &norm).unwrap_or_else(|e| panic!("{e}"));
        let zg = GpuMap::upload(&gpu, "z", &z).unwrap_or_else(|e| panic!("{e}"));
        let dyg = GpuMap::upload(&gpu, "dy", &dy).unwrap_or_else(|e| panic!("{e}"));
        let cg = gpu.storage("code", &code).unwrap_or_else(|e| panic!("{e}"));
        let dcg = gpu.storage("dcode", &dcode0).unwrap_or_else(|e| panic!("{e}"));
        // Poisoned: every value must be written.
        let dpg = gpu
            .storage("dprojection", &vec![f32::NAN; pack_projection(&norm).len()])
            .unwrap_or_else(|e| panic!("{e}"));
        let mut enc = gpu.encoder();
        let dz = instance_norm_backward(&gpu, &mut enc, &g, &zg, &cg, act, &dyg, &dpg, &dcg)
            .unwrap_or_else(|e| panic!("{e}"));
        gpu.submit(enc);
        let got = dz.download_blocking(&gpu).unwrap_or_else(|e| panic!("{e}"));
        let got_dcode: Vec<f32> = gpu.read_blocking(&dcg).unwrap_or_else(|e| panic!("{e}"));
        let packed: Vec<f32> = gpu.read_blocking(&dpg).unwrap_or_else(|e| panic!("{e}"));
        let got_dp = unpack_projection_grads(&layer_name, &packed, d).unwrap_or_else(|e| panic!("{e}"));
        let diffs = [
            rel_diff(&got.data, &want.data),
            rel_diff(&got_dcode, &want_dcode),
            rel_diff(&got_dp.dgamma.weight, &want_dp.dgamma.weight),
            rel_diff(&got_dp.dgamma.bias, &want_dp.dgamma.bias),
            rel_diff(&got_dp.dbeta.weight, &want_dp.dbeta.weight),
            rel_diff(&got_dp.dbeta.bias, &want_dp.dbeta.bias),
        ];
        eprintln!("norm backward {h}x{w}x{c} {act:?}: rel diffs (dz, dcode, dgw, dgb, dbw, dbb) {diffs:?}");
        assert!(diffs.iter().all(|d| *d < 1e-4), "{h}x{w}x{c} {act:?}: {diffs:?}");
    }
    gpu.take_errors().expect("wgpu errors");
}

fn test_image(rng: &mut Rng, n: usize) -> FeatureMap {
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

struct GpuRun {
    output: Vec<f32>,
    transform_output: Vec<f32>,
    dcode: Vec<f32>,
    packed: Vec<Vec<f32>>,
}

/// One training forward + backward on the GPU (and the plain forward, to compare outputs).
fn gpu_run(
    gpu: &Gpu,
    net: &GpuStyleNet,
    trainer: &GpuTransformTrainer,
    content: &FeatureMap,
    code: &[f32],
    target: &[f32],
) -> GpuRun {
    let x = GpuMap::upload(gpu, "content", content).unwrap_or_else(|e| panic!("{e}"));
    let c = gpu.storage("code", code).unwrap_or_else(|e| panic!("{e}"));
    let mut enc = gpu.encoder();
    let (y, tape) = trainer
        .transform_train(gpu, &mut enc, net, &x, &c)
        .unwrap_or_else(|e| panic!("{e}"));
    let plain = net
        .transform(gpu, &mut enc, &x, &c)
        .unwrap_or_else(|e| panic!("{e}"));
    gpu.submit(enc);
    let out = y.download_blocking(gpu).unwrap_or_else(|e| panic!("{e}"));
    let d_out: Vec<f32> = out.data.iter().zip(target).map(|(o, t)| o - t).collect();
    let d_out = FeatureMap::from_vec(out.height, out.width, 3, d_out).unwrap();
    let dg = GpuMap::upload(gpu, "d_output", &d_out).unwrap_or_else(|e| panic!("{e}"));
    let mut enc = gpu.encoder();
    let grads = trainer
        .transform_backward(gpu, &mut enc, net, &tape, &dg)
        .unwrap_or_else(|e| panic!("{e}"));
    gpu.submit(enc);
    let dcode: Vec<f32> = gpu
        .read_blocking(&grads.dstyle_code)
        .unwrap_or_else(|e| panic!("{e}"));
    let packed = grads
        .dprojections
        .iter()
        .map(|(_, b)| gpu.read_blocking(b).unwrap_or_else(|e| panic!("{e}")))
        .collect();
    GpuRun {
        output: out.data,
        transform_output: plain
            .download_blocking(gpu)
            .unwrap_or_else(|e| panic!("{e}"))
            .data,
        dcode,
        packed,
    }
}

#[test]
fn transform_backward_matches_reference_at_32_and_64() {
    let Some(w) = style_common::weights() else { return };
    let gpu = common::gpu();
    let cpu = &w.transformer;
    let mut rng = Rng(23);
    for variant in variants(&gpu) {
        let mut net = GpuStyleNet::upload(&gpu, &w).unwrap_or_else(|e| panic!("{e}"));
        net.variant = variant;
        let trainer = GpuTransformTrainer::upload(&gpu, cpu).unwrap_or_else(|e| panic!("{e}"));
        for n in [32, 64] {
            let content = test_image(&mut rng, n);
            let code = vec(&mut rng, cpu.style_dim, 1.0);
            let other = vec(&mut rng, cpu.style_dim, 1.0);
            let target = fwd::style_transform_forward(cpu, &content, &other).unwrap().data;
            let run = gpu_run(&gpu, &net, &trainer, &content, &code, &target);
            // The inference forward takes each norm's statistics from the conv's per-tile
            // sums (another summation order than the training forward's statistics pass), so
            // the two agree to rounding, not bit for bit.
            let d_fwd = rel_diff(&run.output, &run.transform_output);
            assert!(
                d_fwd < 1e-5,
                "{variant:?} {n}^2: training forward differs from transform by {d_fwd}"
            );
            // The CPU backward from the GPU's own output gradient, so only the backward differs.
            let (out, tape) = bwd::style_transform_forward_train(cpu, &content, &code).unwrap();
            let dout = rel_diff(&run.output, &out.data);
            let d_out: Vec<f32> = run.output.iter().zip(&target).map(|(o, t)| o - t).collect();
            let want =
                bwd::style_transform_backward(cpu, &tape, &FeatureMap::from_vec(n, n, 3, d_out).unwrap());
            let dcode = rel_diff(&run.dcode, &want.dstyle_code);
            let mut worst_proj = 0f32;
            assert_eq!(run.packed.len(), want.dprojections.len());
            for (packed, wp) in run.packed.iter().zip(&want.dprojections) {
                let got = unpack_projection_grads(&wp.layer, packed, cpu.style_dim).unwrap();
                let parts = [
                    (&got.dgamma.weight, &wp.dgamma.weight),
                    (&got.dgamma.bias, &wp.dgamma.bias),
                    (&got.dbeta.weight, &wp.dbeta.weight),
                    (&got.dbeta.bias, &wp.dbeta.bias),
                ];
                // Relative to the layer's largest gradient: a residual block's second norm
                // feeds the next block's norm, which removes the mean, so its dbeta is a
                // cancellation residue (1e-7 of dgamma) with no relative accuracy of its own.
                let scale = parts
                    .iter()
                    .flat_map(|(_, r)| r.iter())
                    .fold(1e-12f32, |m, v| m.max(v.abs()));
                for (g, r) in parts {
                    let d = max_abs_diff(g, r) / scale;
                    if d > 1e-3 {
                        eprintln!("  {} ({variant:?}, {n}^2): {d:.2e}", wp.layer);
                    }
                    worst_proj = worst_proj.max(d);
                }
            }
            eprintln!(
                "transform backward {variant:?} {n}^2: output vs CPU {dout:.2e}, dstyle_code {dcode:.2e}, dprojections worst {worst_proj:.2e}"
            );
            assert!(
                dcode < 2e-3 && worst_proj < 2e-3,
                "{variant:?} {n}^2: {dcode} {worst_proj}"
            );
            // Deterministic: a second run gives the same bits.
            let again = gpu_run(&gpu, &net, &trainer, &content, &code, &target);
            assert_eq!(
                again.dcode, run.dcode,
                "{variant:?} {n}^2: dstyle_code differs between runs"
            );
            assert!(
                again.packed == run.packed,
                "{variant:?} {n}^2: dprojections differ between runs"
            );
        }
    }
    gpu.take_errors().expect("wgpu errors");
}

/// The joint stage's use: fit the style code and the projections by Adam so the output
/// matches the output for another, known style code. At 32^2, 60 steps.
#[test]
fn fitting_style_code_and_projections_by_adam_lowers_the_loss() {
    let Some(w) = style_common::weights() else { return };
    let gpu = common::gpu();
    let cpu = &w.transformer;
    let net = GpuStyleNet::upload(&gpu, &w).unwrap_or_else(|e| panic!("{e}"));
    let trainer = GpuTransformTrainer::upload(&gpu, cpu).unwrap_or_else(|e| panic!("{e}"));
    let mut rng = Rng(24);
    let n = 32;
    let content = test_image(&mut rng, n);
    let target_code = vec(&mut rng, cpu.style_dim, 1.0);
    let target = fwd::style_transform_forward(cpu, &content, &target_code)
        .unwrap()
        .data;
    let mut code = vec(&mut rng, cpu.style_dim, 1.0);
    let norms: Vec<&GpuNorm> = net
        .transformer
        .layers
        .iter()
        .filter_map(|l| match l {
            GpuLayer::Conv { norm: Some(n), .. } => Some(n),
            _ => None,
        })
        .collect();
    let mut projections: Vec<Vec<f32>> = cpu
        .layers
        .iter()
        .filter_map(|l| match l {
            Layer::Conv(c) => c.norm.as_ref().map(pack_projection),
            _ => None,
        })
        .collect();
    assert_eq!(norms.len(), projections.len());
    let mut adam_code = Adam::new(code.len(), 0.05);
    let mut adam_proj: Vec<Adam> = projections.iter().map(|p| Adam::new(p.len(), 1e-3)).collect();
    let loss_of = |out: &[f32]| -> f64 {
        out.iter()
            .zip(&target)
            .map(|(o, t)| 0.5 * (*o as f64 - *t as f64).powi(2))
            .sum()
    };
    let mut losses = Vec::new();
    for _ in 0..60 {
        let run = gpu_run(&gpu, &net, &trainer, &content, &code, &target);
        losses.push(loss_of(&run.output));
        adam_code
            .step(&mut code, &run.dcode)
            .unwrap_or_else(|e| panic!("{e}"));
        for ((p, g), (adam, norm)) in projections
            .iter_mut()
            .zip(&run.packed)
            .zip(adam_proj.iter_mut().zip(&norms))
        {
            let len = p.len();
            adam.step(p, &g[..len]).unwrap_or_else(|e| panic!("{e}"));
            norm.write_projection(&gpu, p).unwrap_or_else(|e| panic!("{e}"));
        }
    }
    let (first, last) = (losses[0], *losses.last().unwrap());
    eprintln!(
        "Adam fit at {n}^2: loss {first:.4} -> {last:.4} ({:.1}x lower); {losses:?}",
        first / last
    );
    assert!(last < first / 10.0, "loss {first} -> {last}");
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn transform_backward_refuses_a_gradient_of_the_wrong_shape() {
    let Some(w) = style_common::weights() else { return };
    let gpu = common::gpu();
    let net = GpuStyleNet::upload(&gpu, &w).unwrap_or_else(|e| panic!("{e}"));
    let trainer = GpuTransformTrainer::upload(&gpu, &w.transformer).unwrap_or_else(|e| panic!("{e}"));
    let mut rng = Rng(25);
    let x = GpuMap::upload(&gpu, "content", &test_image(&mut rng, 16)).unwrap_or_else(|e| panic!("{e}"));
    let c = gpu
        .storage("code", &vec(&mut rng, w.transformer.style_dim, 1.0))
        .unwrap_or_else(|e| panic!("{e}"));
    let mut enc = gpu.encoder();
    let (_, tape) = trainer
        .transform_train(&gpu, &mut enc, &net, &x, &c)
        .unwrap_or_else(|e| panic!("{e}"));
    let wrong = GpuMap::upload(&gpu, "d_output", &map(&mut rng, 16, 12, 3)).unwrap_or_else(|e| panic!("{e}"));
    let e = trainer
        .transform_backward(&gpu, &mut enc, &net, &tape, &wrong)
        .err();
    assert!(e.is_some_and(|e| e.to_string().contains("output gradient 16x12x3")));
    // Sizes the forward refuses are refused in training too.
    let odd = GpuMap::upload(&gpu, "content", &map(&mut rng, 18, 16, 3)).unwrap_or_else(|e| panic!("{e}"));
    assert!(trainer.transform_train(&gpu, &mut enc, &net, &odd, &c).is_err());
    drop(enc);
    gpu.take_errors().expect("wgpu errors");
}
