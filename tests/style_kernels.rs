//! The style network's GPU ops against the CPU reference (`reference::style`) on random
//! inputs and small shapes: odd sizes, channel counts not a multiple of 4 or 8, 1x1 maps,
//! every conv variant forced.

mod common;

use stylenet::gpu::Gpu;
use stylenet::reference::style as reference;
use stylenet::texture::conv2d::{self, conv2d_forward, ConvVariant, GpuConv};
use stylenet::texture::gpu_map::GpuMap;
use stylenet::texture::instance_norm::{self, instance_norm_forward, GpuNorm};
use stylenet::texture::pool::{self, global_average_pool_forward, residual_add_forward};
use stylenet::texture::weights::{
    Activation, ConditionalInstanceNorm, Conv2d, Pad, PadMode, StyleProjection,
};
use stylenet::texture::FeatureMap;

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> f32 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
    }

    fn vec(&mut self, n: usize, scale: f32) -> Vec<f32> {
        (0..n).map(|_| self.next() * scale).collect()
    }

    fn map(&mut self, h: usize, w: usize, c: usize) -> FeatureMap {
        FeatureMap::from_vec(h, w, c, self.vec(h * w * c, 1.0)).expect("sizes match")
    }
}

/// Worst |a - b| relative to the reference's largest magnitude.
fn rel_diff(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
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

#[allow(clippy::too_many_arguments)]
fn layer(
    rng: &mut Rng,
    depthwise: bool,
    cin: usize,
    cout: usize,
    kernel: usize,
    stride: usize,
    pad_mode: PadMode,
    pad: Pad,
    upsample_before: bool,
    activation: Activation,
) -> Conv2d {
    let n = if depthwise {
        kernel * kernel * cout
    } else {
        kernel * kernel * cin * cout
    };
    // Scaled so outputs stay O(1) and the activations' kinks are exercised.
    let scale = 1.0 / ((kernel * kernel * if depthwise { 1 } else { cin }) as f32).sqrt();
    Conv2d {
        name: format!("test_k{kernel}_s{stride}_{cin}_{cout}"),
        depthwise,
        kernel,
        stride,
        in_channels: cin,
        out_channels: cout,
        pad_mode,
        pad,
        upsample_before,
        weight: rng.vec(n, 1.5 * scale),
        bias: rng.vec(cout, 0.3),
        norm: None,
        activation,
        residual_from: None,
    }
}

/// Random per-channel (scale, shift) pairs for `x`'s channels, as `pre` takes them, and
/// max(x * scale + shift, 0): what a `..nr_` entry computes from `x` as it loads it.
fn norm_pairs(rng: &mut Rng, x: &FeatureMap) -> (Vec<f32>, FeatureMap) {
    let cin = x.channels;
    let ss: Vec<f32> = (0..cin)
        .flat_map(|_| [1.0 + rng.next(), 0.5 * rng.next()])
        .collect();
    let mut normed = x.clone();
    for (i, v) in normed.data.iter_mut().enumerate() {
        let c = i % cin;
        *v = (*v * ss[2 * c] + ss[2 * c + 1]).max(0.0);
    }
    (ss, normed)
}

/// The transformer's first layer (9x9, 3 -> 8, on the RGB entry, which has neither a `..nr_`
/// twin nor `stats_out`) and a 9x9 RGB input for it.
fn rgb_9x9(gpu: &Gpu, rng: &mut Rng) -> (GpuConv, GpuMap) {
    use PadMode::Reflect;
    let l = layer(rng, false, 3, 8, 9, 1, Reflect, pad(4), false, Activation::Relu);
    let conv = GpuConv::upload(gpu, &l).unwrap_or_else(|e| panic!("{e}"));
    let x = GpuMap::upload(gpu, "x", &rng.map(9, 9, 3)).unwrap_or_else(|e| panic!("{e}"));
    (conv, x)
}

fn run_conv(gpu: &Gpu, l: &Conv2d, x: &FeatureMap, variant: ConvVariant) -> FeatureMap {
    let conv = GpuConv::upload(gpu, l).unwrap_or_else(|e| panic!("{e}"));
    let xg = GpuMap::upload(gpu, "x", x).unwrap_or_else(|e| panic!("{e}"));
    let mut enc = gpu.encoder();
    let y =
        conv2d_forward(gpu, &mut enc, &conv, &xg, l.activation, variant).unwrap_or_else(|e| panic!("{e}"));
    gpu.submit(enc);
    y.download_blocking(gpu).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn conv2d_forward_matches_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(5);
    use Activation::{Relu, Relu6, Sigmoid};
    use PadMode::*;
    let none = Activation::None;
    // (h, w, cin, cout, k, stride, pad mode, pad, upsample, activation)
    let cases = [
        (7, 9, 3, 5, 3, 1, Reflect, pad(1), false, Relu),
        (9, 7, 5, 12, 3, 2, Zero, TF_SAME, false, Relu6),
        (8, 8, 3, 16, 3, 2, Zero, TF_SAME, false, Relu6),
        (6, 5, 8, 3, 9, 1, Reflect, pad(4), false, Sigmoid),
        (13, 11, 3, 8, 9, 1, Reflect, pad(4), false, Relu),
        (5, 6, 13, 10, 1, 1, Zero, pad(0), false, none),
        (1, 1, 20, 9, 1, 1, Zero, pad(0), false, Relu6),
        (1, 1, 6, 7, 3, 1, Zero, pad(1), false, none),
        (5, 4, 16, 8, 3, 1, Reflect, pad(1), true, Relu),
        (3, 5, 8, 3, 9, 1, Reflect, pad(4), true, Sigmoid),
        (19, 21, 3, 32, 3, 2, Reflect, pad(1), false, Relu),
        (34, 20, 32, 17, 3, 1, Reflect, pad(1), false, none),
        // Several tiles with partial ones at the right and bottom, for each unrolled entry
        // (tile rows 2, 4 or 8; 16 columns), with more than one 8-channel block.
        (37, 35, 3, 8, 9, 1, Reflect, pad(4), false, Relu),
        (11, 19, 2, 11, 9, 1, Zero, pad(4), false, none),
        (14, 19, 3, 12, 9, 1, Zero, pad(4), false, Relu),
        (21, 18, 8, 3, 9, 1, Reflect, pad(4), true, Sigmoid),
        (23, 37, 12, 19, 3, 1, Reflect, pad(1), false, Relu),
        (22, 35, 3, 16, 3, 2, Zero, TF_SAME, false, Relu6),
        (26, 41, 9, 20, 3, 2, Reflect, pad(1), false, Relu),
        (19, 34, 24, 17, 1, 1, Zero, pad(0), false, Relu6),
        // Nearest x2 + 3x3 on input quads (the 4-phase 2x2 entry, outputs a multiple of 4):
        // partial tiles, zero pad, a last 8-channel block of 4; and outputs it does not take.
        (9, 19, 32, 20, 3, 1, Reflect, pad(1), true, Relu),
        (7, 18, 8, 4, 3, 1, Zero, pad(1), true, none),
        (3, 17, 12, 12, 3, 1, Reflect, pad(1), true, Relu6),
        (5, 9, 8, 9, 3, 1, Reflect, pad(1), true, none),
        // 9x9 on channel counts that are not quads (scalar loads), 8-lane and <= 4 outputs.
        (17, 20, 5, 6, 9, 1, Reflect, pad(4), false, Relu),
        (10, 37, 6, 3, 9, 1, Reflect, pad(4), false, Sigmoid),
        (12, 33, 16, 11, 9, 1, Zero, pad(4), false, none),
        // 3x3 stride 1 on quads with two 8-channel blocks per lane (outputs a multiple of 16;
        // Winograd along y in bands of 2 rows, 6-row tiles): partial bands and tiles.
        (21, 19, 12, 32, 3, 1, Reflect, pad(1), false, Relu),
        (9, 35, 8, 16, 3, 1, Zero, pad(1), false, none),
        (7, 20, 32, 32, 3, 1, Reflect, pad(1), false, none),
        (14, 17, 16, 16, 3, 1, Zero, pad(1), false, Relu),
        // The same at stride 2 (each input row loaded once, pairs for multiples of 16).
        (25, 31, 8, 16, 3, 2, Reflect, pad(1), false, Relu),
        (14, 22, 16, 32, 3, 2, Zero, TF_SAME, false, Relu6),
        (17, 23, 12, 12, 3, 2, Zero, TF_SAME, false, none),
        // Lanes = input channels (9x9, 4-8 inputs, <= 3 outputs): several tiles with partial
        // ones, zero and reflect padding, fewer outputs than 3 and lanes past the inputs.
        (37, 35, 8, 3, 9, 1, Zero, pad(4), false, Relu),
        (19, 21, 4, 2, 9, 1, Reflect, pad(4), false, none),
        (9, 17, 7, 1, 9, 1, Zero, pad(4), false, Sigmoid),
        // A predictor-like wide 1x1 whose co-lanes weights exceed 64 KiB (storage binding).
        (4, 3, 160, 120, 1, 1, Zero, pad(0), false, Relu6),
        // The flat 1x1 entries (tiles of 32 pixels of the map as one row, quad stores): two
        // blocks per lane for multiples of 16 outputs, one otherwise; partial last tiles, a
        // half-empty last chunk (inputs 4 mod 8), several tiles and blocks, uniform and
        // storage weights; and a padded 1x1 they do not take.
        (19, 34, 24, 48, 1, 1, Zero, pad(0), false, Relu6),
        (13, 11, 12, 32, 1, 1, Zero, pad(0), false, none),
        (8, 8, 64, 16, 1, 1, Zero, pad(0), false, Relu6),
        (9, 17, 20, 24, 1, 1, Zero, pad(0), false, Relu6),
        (2, 5, 128, 160, 1, 1, Zero, pad(0), false, none),
        (3, 3, 36, 100, 1, 1, Zero, pad(0), false, none),
        (6, 7, 8, 16, 1, 1, Zero, pad(1), false, Relu),
    ];
    for variant in ConvVariant::ALL {
        if !variant.available(&gpu) {
            eprintln!("SKIPPED conv2d {variant:?}: not available on {}", gpu.describe());
            continue;
        }
        for &(h, w, cin, cout, k, s, mode, p, up, act) in &cases {
            let l = layer(&mut rng, false, cin, cout, k, s, mode, p, up, act);
            let x = rng.map(h, w, cin);
            let want = reference::conv_layer_forward(&l, &x, None, None);
            let got = run_conv(&gpu, &l, &x, variant);
            assert_eq!((got.height, got.width), (want.height, want.width), "{}", l.name);
            let d = rel_diff(&got.data, &want.data);
            eprintln!("conv2d {variant:?} {h}x{w} {} up {up}: rel diff {d:.2e}", l.name);
            assert!(d < 1e-5, "{variant:?} {} on {h}x{w}: {d}", l.name);
        }
    }
    gpu.take_errors().expect("wgpu errors");
}

/// The `..nr_` entries, which apply the producer's instance norm + ReLU as they load
/// (`conv2d_forward_normed`), against the reference conv of max(x * scale + shift, 0): the
/// three layer shapes that have one, with partial tiles, both paddings and zero padding that
/// must stay zero (not max(shift, 0)).
#[test]
fn conv2d_forward_normed_matches_reference() {
    let gpu = common::gpu();
    let variant = ConvVariant::CoLanesUnrolled;
    assert!(
        variant.available(&gpu),
        "unrolled co-lanes not available on {}",
        gpu.describe()
    );
    let mut rng = Rng(11);
    use PadMode::*;
    // (h, w, cin, cout, k, pad mode, pad, upsample, activation)
    let cases = [
        (21, 19, 32, 32, 3, Reflect, pad(1), false, Activation::None),
        (9, 35, 16, 16, 3, Zero, pad(1), false, Activation::Relu),
        (9, 19, 16, 8, 3, Reflect, pad(1), true, Activation::None),
        (7, 18, 8, 4, 3, Zero, pad(1), true, Activation::Relu),
        (37, 35, 8, 3, 9, Reflect, pad(4), false, Activation::Sigmoid),
        (19, 21, 4, 2, 9, Zero, pad(4), false, Activation::None),
    ];
    for &(h, w, cin, cout, k, mode, p, up, act) in &cases {
        let l = layer(&mut rng, false, cin, cout, k, 1, mode, p, up, act);
        let x = rng.map(h, w, cin);
        let (ss, normed) = norm_pairs(&mut rng, &x);
        let want = reference::conv_layer_forward(&l, &normed, None, None);
        let conv = GpuConv::upload(&gpu, &l).unwrap_or_else(|e| panic!("{e}"));
        assert!(conv2d::folds_norm(&gpu, &conv, variant), "{}", l.name);
        let xg = GpuMap::upload(&gpu, "x", &x).unwrap_or_else(|e| panic!("{e}"));
        let pre = gpu.storage("pre", &ss).unwrap_or_else(|e| panic!("{e}"));
        let mut enc = gpu.encoder();
        let y = conv2d::conv2d_forward_normed(&gpu, &mut enc, &conv, &xg, &pre, act, variant)
            .unwrap_or_else(|e| panic!("{e}"));
        gpu.submit(enc);
        let got = y.download_blocking(&gpu).unwrap_or_else(|e| panic!("{e}"));
        let d = rel_diff(&got.data, &want.data);
        eprintln!("conv2d normed {h}x{w} {} up {up}: rel diff {d:.2e}", l.name);
        assert!(d < 1e-5, "{} on {h}x{w}: {d}", l.name);
    }
    // A layer without such an entry is refused, not run without the norm.
    let (conv, xg) = rgb_9x9(&gpu, &mut rng);
    let pre = gpu.storage("pre", &[1.0f32; 6]).unwrap_or_else(|e| panic!("{e}"));
    let mut enc = gpu.encoder();
    let err = conv2d::conv2d_forward_normed(&gpu, &mut enc, &conv, &xg, &pre, Activation::Relu, variant);
    assert!(err.is_err(), "a 3-channel 9x9 has no normed entry");
    gpu.take_errors().expect("wgpu errors");
}

/// The per-tile norm statistics the residual, x2 + 3x3 and lanes-are-input-channels entries
/// write beside their output (`conv2d_forward_stats`), with and without the input's norm
/// folded in: combined over tiles they give each channel's mean and variance of the
/// reference output, and the tile counts add up to the map. Partial tiles and bands; a conv
/// on another entry writes none.
#[test]
fn conv2d_tile_stats_match_reference() {
    let gpu = common::gpu();
    let variant = ConvVariant::CoLanesUnrolled;
    assert!(
        variant.available(&gpu),
        "unrolled co-lanes not available on {}",
        gpu.describe()
    );
    let mut rng = Rng(17);
    use PadMode::*;
    // (h, w, cin, cout, k, pad mode, upsample, activation, pre)
    let cases = [
        (21, 19, 32, 32, 3, Reflect, false, Activation::None, false),
        (23, 37, 16, 16, 3, Zero, false, Activation::Relu, true),
        (9, 19, 16, 8, 3, Reflect, true, Activation::None, false),
        (7, 18, 8, 12, 3, Zero, true, Activation::None, true),
        (37, 35, 8, 3, 9, Reflect, false, Activation::Sigmoid, false),
        (19, 21, 4, 2, 9, Zero, false, Activation::None, true),
    ];
    for &(h, w, cin, cout, k, mode, up, act, with_pre) in &cases {
        let l = layer(&mut rng, false, cin, cout, k, 1, mode, pad(k / 2), up, act);
        let x = rng.map(h, w, cin);
        let (ss, normed) = norm_pairs(&mut rng, &x);
        let want = reference::conv_layer_forward(&l, if with_pre { &normed } else { &x }, None, None);
        let conv = GpuConv::upload(&gpu, &l).unwrap_or_else(|e| panic!("{e}"));
        let xg = GpuMap::upload(&gpu, "x", &x).unwrap_or_else(|e| panic!("{e}"));
        let pre = gpu.storage("pre", &ss).unwrap_or_else(|e| panic!("{e}"));
        let mut enc = gpu.encoder();
        let (y, stats) = conv2d::conv2d_forward_stats(
            &gpu,
            &mut enc,
            &conv,
            &xg,
            with_pre.then_some(&pre),
            act,
            variant,
            true,
            None,
        )
        .unwrap_or_else(|e| panic!("{e}"));
        gpu.submit(enc);
        let got = y.download_blocking(&gpu).unwrap_or_else(|e| panic!("{e}"));
        assert!(rel_diff(&got.data, &want.data) < 1e-5, "{}", l.name);
        let stats = stats.unwrap_or_else(|| panic!("{}: no tile statistics", l.name));
        let t: Vec<[f32; 4]> = gpu.read_blocking(&stats.buffer).unwrap_or_else(|e| panic!("{e}"));
        let pixels = want.height * want.width;
        for c in 0..cout {
            let vals: Vec<f64> = want
                .data
                .iter()
                .skip(c)
                .step_by(cout)
                .map(|&v| v as f64)
                .collect();
            let mean = vals.iter().sum::<f64>() / pixels as f64;
            let var = vals.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / pixels as f64;
            let tiles = &t[..stats.tiles as usize * cout];
            let n: f64 = tiles.iter().skip(c).step_by(cout).map(|p| p[2] as f64).sum();
            assert_eq!(n, pixels as f64, "{} channel {c}: tile counts", l.name);
            let m: f64 = tiles
                .iter()
                .skip(c)
                .step_by(cout)
                .map(|p| p[2] as f64 * p[0] as f64)
                .sum::<f64>()
                / n;
            let m2: f64 = tiles
                .iter()
                .skip(c)
                .step_by(cout)
                .map(|p| p[1] as f64 + p[2] as f64 * (p[0] as f64 - m).powi(2))
                .sum();
            let scale = var.sqrt().max(1e-3);
            assert!(
                (m - mean).abs() < 1e-5 * scale.max(mean.abs()),
                "{} channel {c}: mean {m} vs {mean}",
                l.name
            );
            assert!(
                (m2 / n - var).abs() < 1e-4 * var.max(1e-6),
                "{} channel {c}: var {} vs {var}",
                l.name,
                m2 / n
            );
        }
        eprintln!(
            "conv2d tile stats {h}x{w} {} up {up} pre {with_pre}: {} tiles",
            l.name, stats.tiles
        );
    }
    // An entry without stats_out (the 9x9 RGB one) writes none.
    let (conv, xg) = rgb_9x9(&gpu, &mut rng);
    let mut enc = gpu.encoder();
    let (_, stats) = conv2d::conv2d_forward_stats(
        &gpu,
        &mut enc,
        &conv,
        &xg,
        None,
        Activation::Relu,
        variant,
        true,
        None,
    )
    .unwrap_or_else(|e| panic!("{e}"));
    gpu.submit(enc);
    assert!(stats.is_none(), "the 9x9 RGB entry has no statistics");
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn depthwise_conv2d_forward_matches_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(6);
    let cases = [
        (7, 9, 7, 1, pad(1)),
        (9, 7, 7, 2, TF_SAME),
        (8, 8, 32, 2, TF_SAME),
        (1, 1, 5, 1, pad(1)),
        (16, 16, 96, 1, pad(1)),
        // Channels divisible by 4 take the strip kernel (8 pixels per invocation): widths that
        // end mid-strip, stride 2, reflect padding, a 1x1 map, k = 1.
        (5, 19, 12, 1, pad(1)),
        (11, 21, 8, 2, TF_SAME),
        (1, 1, 4, 1, pad(1)),
        // With co-lanes unrolled, channel quads take the 8-lane entries (4 x 8 tiles, 8 quads
        // per block): partial tiles and blocks, more than one block, both strides, odd sizes
        // with TF-"SAME" and symmetric pads.
        (13, 18, 144, 1, pad(1)),
        (10, 9, 40, 2, TF_SAME),
        (17, 11, 36, 2, pad(1)),
    ];
    for variant in [ConvVariant::Tiled, ConvVariant::CoLanesUnrolled] {
        if !variant.available(&gpu) {
            eprintln!(
                "SKIPPED depthwise {variant:?}: not available on {}",
                gpu.describe()
            );
            continue;
        }
        for (i, &(h, w, c, s, p)) in cases.iter().enumerate() {
            let mode = if i == 5 { PadMode::Reflect } else { PadMode::Zero };
            let k = if i == 7 { 1 } else { 3 };
            let p = if k == 1 { pad(0) } else { p };
            let l = layer(&mut rng, true, c, c, k, s, mode, p, false, Activation::Relu6);
            let x = rng.map(h, w, c);
            let want = reference::conv_layer_forward(&l, &x, None, None);
            let got = run_conv(&gpu, &l, &x, variant);
            assert_eq!((got.height, got.width), (want.height, want.width));
            let d = rel_diff(&got.data, &want.data);
            assert!(d < 1e-5, "depthwise {variant:?} {h}x{w}x{c} s{s}: {d}");
        }
    }
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn instance_norm_forward_matches_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(7);
    // (h, w, c, style dim, activation, with skip)
    let cases = [
        (7, 5, 6, 10, Activation::Relu, true),
        (9, 11, 3, 100, Activation::Sigmoid, false),
        (1, 1, 3, 4, Activation::None, false),
        (40, 33, 32, 100, Activation::None, true),
        // Channel quads (the vec4 entries), with and without a skip.
        (13, 11, 8, 20, Activation::Relu, false),
        (6, 7, 4, 5, Activation::Sigmoid, true),
        (1, 1, 16, 3, Activation::Relu6, false),
        // Several statistics blocks, the last shorter (3 and 15 blocks), and the most blocks
        // (64, at 384^2), scalar and quads.
        (64, 65, 3, 8, Activation::None, true),
        // C = 3 with H * W divisible by 4 (the vec4 RGB entries), one block.
        (4, 5, 3, 7, Activation::Relu6, true),
        (150, 200, 8, 12, Activation::Relu, false),
        (384, 384, 3, 6, Activation::Sigmoid, false),
        (384, 384, 8, 6, Activation::None, true),
    ];
    for &(h, w, c, d, act, with_skip) in &cases {
        let (per, blocks) = instance_norm::stat_blocks((h * w) as u32);
        eprintln!("instance norm {h}x{w}x{c}: {blocks} blocks of {per} pixels");
        let proj = |rng: &mut Rng, centre: f32| StyleProjection {
            weight: rng.vec(d * c, 0.2),
            bias: rng.vec(c, 0.5).iter().map(|v| v + centre).collect(),
        };
        let norm = ConditionalInstanceNorm {
            gamma: proj(&mut rng, 1.0),
            beta: proj(&mut rng, 0.0),
            epsilon: 1e-5,
        };
        // An offset, so the mean is far from zero (the two-pass variance matters).
        let mut x = rng.map(h, w, c);
        x.data.iter_mut().for_each(|v| *v = *v * 2.0 + 3.0);
        let code = rng.vec(d, 1.0);
        let skip = rng.map(h, w, c);
        let gamma = reference::style_projection_forward(&code, &norm.gamma);
        let beta = reference::style_projection_forward(&code, &norm.beta);
        let mut want = reference::conditional_instance_norm_forward(&x, &gamma, &beta, norm.epsilon);
        reference::activation_forward(&mut want, act);
        if with_skip {
            reference::residual_add_forward(&mut want, &skip);
        }
        let g = GpuNorm::upload(&gpu, "norm", &norm).unwrap_or_else(|e| panic!("{e}"));
        let xg = GpuMap::upload(&gpu, "x", &x).unwrap_or_else(|e| panic!("{e}"));
        let sg = GpuMap::upload(&gpu, "skip", &skip).unwrap_or_else(|e| panic!("{e}"));
        let cg = gpu.storage("code", &code).unwrap_or_else(|e| panic!("{e}"));
        let mut enc = gpu.encoder();
        instance_norm_forward(&gpu, &mut enc, &g, &xg, &cg, act, with_skip.then_some(&sg))
            .unwrap_or_else(|e| panic!("{e}"));
        gpu.submit(enc);
        let got = xg.download_blocking(&gpu).unwrap_or_else(|e| panic!("{e}"));
        let diff = rel_diff(&got.data, &want.data);
        eprintln!("instance norm {h}x{w}x{c}: rel diff {diff:.2e}");
        assert!(diff < 2e-5, "instance norm {h}x{w}x{c}: {diff}");
    }
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn instance_norm_stat_blocks_cover_the_map() {
    for pixels in (1..5000u32).chain([9216, 36864, 147456, 1 << 20, 4096 * 4096]) {
        let (per, blocks) = instance_norm::stat_blocks(pixels);
        assert!((1..=64).contains(&blocks), "{pixels}: {blocks} blocks");
        assert_eq!(per % 4, 0, "{pixels}: {per} pixels per block");
        // Every block non-empty, together exactly the map.
        assert!(
            per * (blocks - 1) < pixels && pixels <= per * blocks,
            "{pixels}: {blocks} x {per}"
        );
    }
    assert_eq!(instance_norm::stat_blocks(384 * 384), (2304, 64));
    assert_eq!(instance_norm::stat_blocks(96 * 96), (1844, 5));
}

#[test]
fn global_average_pool_forward_matches_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(8);
    for &(h, w, c) in &[(8, 8, 1280), (3, 5, 7), (1, 1, 3)] {
        let x = rng.map(h, w, c);
        let want = reference::global_average_pool_forward(&x);
        let xg = GpuMap::upload(&gpu, "x", &x).unwrap_or_else(|e| panic!("{e}"));
        let mut enc = gpu.encoder();
        let y = global_average_pool_forward(&gpu, &mut enc, &xg).unwrap_or_else(|e| panic!("{e}"));
        gpu.submit(enc);
        let got = y.download_blocking(&gpu).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((got.height, got.width, got.channels), (1, 1, c));
        assert!(rel_diff(&got.data, &want.data) < 1e-5);
    }
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn residual_add_forward_matches_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(9);
    let (mut y, skip) = (rng.map(5, 7, 3), rng.map(5, 7, 3));
    let yg = GpuMap::upload(&gpu, "y", &y).unwrap_or_else(|e| panic!("{e}"));
    let sg = GpuMap::upload(&gpu, "skip", &skip).unwrap_or_else(|e| panic!("{e}"));
    let mut enc = gpu.encoder();
    residual_add_forward(&gpu, &mut enc, &yg, &sg).unwrap_or_else(|e| panic!("{e}"));
    let wrong = GpuMap::upload(&gpu, "wrong", &rng.map(5, 7, 4)).unwrap_or_else(|e| panic!("{e}"));
    assert!(residual_add_forward(&gpu, &mut enc, &yg, &wrong).is_err());
    gpu.submit(enc);
    reference::residual_add_forward(&mut y, &skip);
    let got = yg.download_blocking(&gpu).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(got.data, y.data);
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn conv2d_refuses_inputs_too_small_or_of_the_wrong_depth() {
    let gpu = common::gpu();
    let mut rng = Rng(10);
    let l = layer(
        &mut rng,
        false,
        3,
        8,
        9,
        1,
        PadMode::Reflect,
        pad(4),
        false,
        Activation::Relu,
    );
    let conv = GpuConv::upload(&gpu, &l).unwrap_or_else(|e| panic!("{e}"));
    let mut enc = gpu.encoder();
    // Reflect padding 4 needs at least 5 pixels a side.
    let small = GpuMap::upload(&gpu, "x", &rng.map(4, 9, 3)).unwrap_or_else(|e| panic!("{e}"));
    let e = conv2d_forward(
        &gpu,
        &mut enc,
        &conv,
        &small,
        Activation::Relu,
        ConvVariant::Tiled,
    )
    .err();
    assert!(e.is_some_and(|e| e.to_string().contains("too small")));
    let deep = GpuMap::upload(&gpu, "x", &rng.map(9, 9, 4)).unwrap_or_else(|e| panic!("{e}"));
    assert!(conv2d_forward(&gpu, &mut enc, &conv, &deep, Activation::Relu, ConvVariant::Tiled).is_err());
    drop(enc);
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn style_kernels_name_their_entries_by_op() {
    let mut kernels: Vec<&stylenet::gpu::Kernel> = Vec::new();
    kernels.extend(conv2d::kernels());
    kernels.extend(instance_norm::kernels());
    kernels.extend(pool::kernels());
    for kernel in kernels {
        // Only the co-lanes kernels may use subgroups; the rest must validate without.
        let module = common::checked_module(kernel, kernel.name.contains("colanes"));
        if let Some((_, generated)) = kernel.name.split_once(':') {
            let names: Vec<&str> = module.entry_points.iter().map(|e| e.name.as_str()).collect();
            assert_eq!(names.len(), 2, "{}: {names:?}", kernel.name);
            assert!(names.contains(&generated), "{}: {names:?}", kernel.name);
        }
        for entry in &module.entry_points {
            // A generated unrolled entry's kernel is named "<family>:<entry>".
            let family = kernel.name.split(':').next().unwrap_or(kernel.name);
            let op = family
                .trim_start_matches("texture/")
                .trim_end_matches("_uniform")
                .trim_end_matches("_storage");
            // An unrolled co-lanes module holds the generic entry and one generated entry: per
            // (k, stride), lanes-are-input-channels, or 8-lane depthwise (forward, and the
            // stride-2 input gradient).
            let unrolled = op.ends_with("_unrolled");
            let op = op.trim_end_matches("_unrolled");
            assert!(
                (entry.name.starts_with(&format!("{op}_"))
                    || unrolled && entry.name.starts_with("conv2d_cilanes_"))
                    && entry.name.contains("_forward")
                    || unrolled && entry.name.starts_with("depthwise_colanes_"),
                "{}",
                entry.name
            );
        }
    }
}
