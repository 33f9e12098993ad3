//! The style network on the GPU (`texture::network`) against onnxruntime's f32 graphs (the
//! fixtures of tools/make_fixtures.py) and the CPU reference's intermediate activations, with
//! every conv variant forced.
//!
//! Needs weights/ (or $STYLENET_WEIGHTS) from `tools/weights.sh` and target/fixtures from
//! `tools/weights.sh fixtures`; without them these tests fail under CI=true and skip loudly
//! elsewhere (as tests/style_reference.rs).

mod common;
mod style_common;

use std::collections::HashMap;
use style_common::{cosine, fixture, max_abs_diff, psnr, weights, Fixture};
use stylenet::gpu::Gpu;
use stylenet::reference::style::network_forward;
use stylenet::texture::conv2d::ConvVariant;
use stylenet::texture::gpu_map::GpuMap;
use stylenet::texture::network::GpuStyleNet;
use stylenet::texture::weights::{StyleNetwork, StyleWeights};
use stylenet::texture::FeatureMap;

/// The variants this device can run; co-lanes must be among them on lavapipe (CI).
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

fn net(gpu: &Gpu, w: &StyleWeights, variant: ConvVariant) -> GpuStyleNet {
    let mut n = GpuStyleNet::upload(gpu, w).unwrap_or_else(|e| panic!("{e}"));
    n.variant = variant;
    n
}

/// GPU taps against the CPU reference's on the same input, and against onnxruntime's
/// "<prefix>after.<layer>" where the fixture has them; returns the worst relative error.
fn check_taps(
    gpu: &Gpu,
    cpu: &StyleNetwork,
    gpu_taps: &[(String, GpuMap)],
    fx: &Fixture,
    prefix: &str,
    input: &FeatureMap,
    code: Option<&[f32]>,
) -> f32 {
    let mut reference = HashMap::new();
    network_forward(cpu, input, code, &mut |name, y| {
        reference.insert(name.to_string(), y.clone());
    })
    .unwrap_or_else(|e| panic!("{e}"));
    let mut worst = 0f32;
    let mut onnx_seen = 0;
    for (name, map) in gpu_taps {
        let got = map.download_blocking(gpu).unwrap_or_else(|e| panic!("{e}"));
        let want = &reference[name];
        assert_eq!(
            (got.height, got.width, got.channels),
            (want.height, want.width, want.channels),
            "{name}"
        );
        let scale = want.data.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
        let rel = max_abs_diff(&got.data, &want.data) / scale;
        worst = worst.max(rel);
        if let Some((_, onnx)) = fx.tensors.get(&format!("{prefix}after.{name}")) {
            let rel_onnx = max_abs_diff(&got.data, onnx) / scale;
            eprintln!(
                "  {name}: vs CPU reference {rel:.2e}, vs onnxruntime {rel_onnx:.2e} (of max |x| {scale:.3})"
            );
            worst = worst.max(rel_onnx);
            onnx_seen += 1;
        }
    }
    assert!(
        onnx_seen >= 3,
        "expected at least 3 onnxruntime taps with prefix '{prefix}'"
    );
    worst
}

#[test]
fn style_predict_gpu_matches_onnxruntime() {
    let (Some(w), Some(fx)) = (weights(), fixture("style_predict.safetensors")) else {
        return;
    };
    let gpu = common::gpu();
    let styles: Vec<String> = serde_json::from_value(fx.meta["styles"].clone()).expect("styles list");
    assert!(styles.len() >= 3);
    for variant in variants(&gpu) {
        let n = net(&gpu, &w, variant);
        for (i, s) in styles.iter().enumerate() {
            let image = fx.map(&format!("{s}.image"));
            let x = GpuMap::upload(&gpu, "style image", &image).unwrap_or_else(|e| panic!("{e}"));
            let mut enc = gpu.encoder();
            let mut taps = Vec::new();
            let code = if i == 0 {
                let y = n
                    .predictor
                    .forward(&gpu, &mut enc, &x, None, variant, Some(&mut taps))
                    .unwrap_or_else(|e| panic!("{e}"));
                y.buffer
            } else {
                n.predict_style(&gpu, &mut enc, &x)
                    .unwrap_or_else(|e| panic!("{e}"))
            };
            gpu.submit(enc);
            if i == 0 {
                let worst = check_taps(&gpu, &w.predictor, &taps, &fx, &format!("{s}."), &image, None);
                assert!(
                    worst < 1e-4,
                    "{variant:?}: predictor activations differ by {worst:.2e}"
                );
            }
            let code: Vec<f32> = gpu.read_blocking(&code).unwrap_or_else(|e| panic!("{e}"));
            let want = fx.vec(&format!("{s}.code"));
            let (cos, max) = (
                cosine(&code[..want.len()], want),
                max_abs_diff(&code[..want.len()], want),
            );
            eprintln!("{variant:?} style code {s}: cosine {cos:.7}, max abs {max:.2e}");
            assert!(cos >= 0.9999, "{variant:?} {s}: cosine {cos}");
            assert!(max <= 1e-3, "{variant:?} {s}: max abs diff {max}");
        }
    }
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn style_transform_gpu_matches_reference_taps_at_64() {
    let (Some(w), Some(fx)) = (weights(), fixture("style_transform_64.safetensors")) else {
        return;
    };
    let gpu = common::gpu();
    let content = fx.map("content");
    let code = fx.vec("code");
    for variant in variants(&gpu) {
        let n = net(&gpu, &w, variant);
        let x = GpuMap::upload(&gpu, "content", &content).unwrap_or_else(|e| panic!("{e}"));
        let c = gpu.storage("code", code).unwrap_or_else(|e| panic!("{e}"));
        let mut enc = gpu.encoder();
        let mut taps = Vec::new();
        let y = n
            .transform_with_taps(&gpu, &mut enc, &x, &c, Some(&mut taps))
            .unwrap_or_else(|e| panic!("{e}"));
        gpu.submit(enc);
        let worst = check_taps(&gpu, &w.transformer, &taps, &fx, "", &content, Some(code));
        assert!(
            worst < 1e-4,
            "{variant:?}: transformer activations differ by {worst:.2e}"
        );
        let out = y.download_blocking(&gpu).unwrap_or_else(|e| panic!("{e}"));
        let p = psnr(&out.data, fx.vec("output"));
        eprintln!("{variant:?} transformer 64^2: PSNR {p:.1} dB");
        assert!(p >= 45.0, "{variant:?}: PSNR {p}");
    }
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn style_transform_gpu_matches_onnxruntime_at_384() {
    let (Some(w), Some(fx)) = (weights(), fixture("style_transform_384.safetensors")) else {
        return;
    };
    let gpu = common::gpu();
    let pairs = fx.meta["pairs"].as_array().expect("pairs list").clone();
    assert!(pairs.len() >= 3);
    for variant in variants(&gpu) {
        let n = net(&gpu, &w, variant);
        for pair in &pairs {
            let name = pair["name"].as_str().expect("pair name");
            let content = fx.map(&format!("{name}.content"));
            let x = GpuMap::upload(&gpu, "content", &content).unwrap_or_else(|e| panic!("{e}"));
            let c = gpu
                .storage("code", fx.vec(&format!("{name}.code")))
                .unwrap_or_else(|e| panic!("{e}"));
            let mut enc = gpu.encoder();
            let y = n
                .transform(&gpu, &mut enc, &x, &c)
                .unwrap_or_else(|e| panic!("{e}"));
            gpu.submit(enc);
            let out = y.download_blocking(&gpu).unwrap_or_else(|e| panic!("{e}"));
            let want = fx.vec(&format!("{name}.output"));
            let p = psnr(&out.data, want);
            eprintln!(
                "{variant:?} transformer 384^2 {name}: PSNR {p:.1} dB, max abs {:.2e}",
                max_abs_diff(&out.data, want)
            );
            assert!(p >= 45.0, "{variant:?} {name}: PSNR {p}");
        }
    }
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn transform_refuses_sizes_not_divisible_by_4() {
    let Some(w) = weights() else { return };
    let gpu = common::gpu();
    let n = GpuStyleNet::upload(&gpu, &w).unwrap_or_else(|e| panic!("{e}"));
    let code = gpu
        .storage("code", &[0f32; 100])
        .unwrap_or_else(|e| panic!("{e}"));
    for (h, wd) in [(30, 32), (32, 6), (4, 4)] {
        let x = GpuMap::zeroed(&gpu, "content", h, wd, 3).unwrap_or_else(|e| panic!("{e}"));
        let mut enc = gpu.encoder();
        let e = n.transform(&gpu, &mut enc, &x, &code).err();
        assert!(
            e.is_some_and(|e| e.to_string().contains("divisible by 4")),
            "{h}x{wd}"
        );
    }
    let gray = GpuMap::zeroed(&gpu, "gray", 32, 32, 1).unwrap_or_else(|e| panic!("{e}"));
    let mut enc = gpu.encoder();
    assert!(n.predict_style(&gpu, &mut enc, &gray).is_err());
    drop(enc);
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn stylize_texture_keeps_size_and_alpha_and_changes_colours() {
    use stylenet::mesh::Image;
    use stylenet::texture::stylize::{stylize_texture_blocking, working_size};
    assert_eq!(working_size(50, 30, 64), (64, 40));
    assert_eq!(working_size(1000, 10, 512), (512, 8));
    let Some(w) = weights() else { return };
    let gpu = common::gpu();
    let n = GpuStyleNet::upload(&gpu, &w).unwrap_or_else(|e| panic!("{e}"));
    let image = |name: &str, w: u32, h: u32, f: &dyn Fn(u32, u32) -> [u8; 4]| Image {
        name: name.into(),
        width: w,
        height: h,
        rgba: (0..h).flat_map(|y| (0..w).flat_map(move |x| f(x, y))).collect(),
    };
    let content = image("content", 50, 30, &|x, y| {
        [(x * 5) as u8, (y * 8) as u8, 128, (x + y) as u8]
    });
    let style = image("style", 40, 40, &|x, y| {
        if (x / 5 + y / 5) % 2 == 0 {
            [230, 40, 30, 255]
        } else {
            [20, 30, 200, 255]
        }
    });
    let out = stylize_texture_blocking(&gpu, &n, &content, &style, 64).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!((out.width, out.height, out.rgba.len()), (50, 30, 50 * 30 * 4));
    let alpha_kept = out
        .rgba
        .chunks_exact(4)
        .zip(content.rgba.chunks_exact(4))
        .all(|(a, b)| a[3] == b[3]);
    assert!(alpha_kept);
    let changed = out.rgba.iter().zip(&content.rgba).filter(|(a, b)| a != b).count();
    assert!(changed > out.rgba.len() / 2, "only {changed} bytes changed");
    let empty = Image {
        name: "empty".into(),
        width: 0,
        height: 0,
        rgba: vec![],
    };
    assert!(stylize_texture_blocking(&gpu, &n, &empty, &style, 64).is_err());
    gpu.take_errors().expect("wgpu errors");
}
