//! The CPU reference of the style network against onnxruntime on the f32 reference graphs
//! (fixtures from tools/make_fixtures.py), and the weight loader's checks.
//!
//! Needs weights/ (or $STYLENET_WEIGHTS) from `tools/weights.sh` and target/fixtures from
//! `tools/weights.sh fixtures`; without them these tests fail under CI=true and skip loudly
//! elsewhere. The loader's error tests need neither.

mod common;
mod style_common;

use std::time::Instant;
use style_common::{cosine, fixture, max_abs_diff, psnr, weights, Fixture};
use stylenet::reference::style::{network_forward, style_predict_forward, style_transform_forward};
use stylenet::texture::weights::{StyleNetwork, StyleWeights, MANIFEST_KEY, PREDICT_FILE};
use stylenet::texture::FeatureMap;

/// Compares the CPU forward's taps with the fixture's "<prefix>after.<layer>" activations;
/// returns the worst error relative to each activation's largest magnitude.
fn check_taps(
    net: &StyleNetwork,
    fx: &Fixture,
    prefix: &str,
    input: &FeatureMap,
    code: Option<&[f32]>,
) -> f32 {
    let mut worst = 0f32;
    let mut seen = 0;
    network_forward(net, input, code, &mut |name, y| {
        let key = format!("{prefix}after.{name}");
        if let Some((shape, want)) = fx.tensors.get(&key) {
            assert_eq!(shape, &vec![y.height, y.width, y.channels], "{key}: shape");
            let scale = want.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
            let rel = max_abs_diff(&y.data, want) / scale;
            eprintln!(
                "  {key}: max abs {:.3e} (relative to max |x| {scale:.3}: {rel:.2e})",
                max_abs_diff(&y.data, want)
            );
            worst = worst.max(rel);
            seen += 1;
        }
    })
    .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        seen >= 3,
        "expected at least 3 taps in the fixture with prefix '{prefix}', found {seen}"
    );
    worst
}

#[test]
fn style_weights_load_and_match_the_manifest() {
    let Some(w) = weights() else { return };
    // MODELS.md: 2.33M and 178K parameters (70K of them the CIN projections).
    assert_eq!(w.predictor.parameter_count(), 2_334_916);
    assert_eq!(w.transformer.parameter_count(), 178_065);
    assert_eq!(w.predictor.convs().count(), 1 + 2 + 16 * 3 + 1 + 1);
    assert_eq!(
        w.predictor.convs().filter(|c| c.residual_from.is_some()).count(),
        10
    );
    assert_eq!(w.transformer.convs().filter(|c| c.norm.is_some()).count(), 13);
    let eps = w
        .transformer
        .convs()
        .filter_map(|c| c.norm.as_ref())
        .map(|n| n.epsilon)
        .next();
    assert!(
        eps.is_some_and(|e| (e - 1e-5).abs() < 1e-9),
        "norm epsilon {eps:?}"
    );
}

#[test]
fn style_predict_forward_matches_onnxruntime() {
    let (Some(w), Some(fx)) = (weights(), fixture("style_predict.safetensors")) else {
        return;
    };
    let meta = &fx.meta;
    let styles: Vec<String> = serde_json::from_value(meta["styles"].clone()).expect("styles list");
    assert!(styles.len() >= 3);
    let worst_tap = check_taps(
        &w.predictor,
        &fx,
        &format!("{}.", styles[0]),
        &fx.map(&format!("{}.image", styles[0])),
        None,
    );
    assert!(
        worst_tap < 1e-4,
        "predictor activations differ by {worst_tap:.2e} of their range"
    );
    for s in &styles {
        let image = fx.map(&format!("{s}.image"));
        let t = Instant::now();
        let code = style_predict_forward(&w.predictor, &image).unwrap_or_else(|e| panic!("{e}"));
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let want = fx.vec(&format!("{s}.code"));
        let (cos, max) = (cosine(&code, want), max_abs_diff(&code, want));
        eprintln!("style code {s}: cosine {cos:.7}, max abs {max:.2e} (CPU reference {ms:.0} ms at 256^2)");
        assert!(cos >= 0.9999, "{s}: cosine {cos}");
        assert!(max <= 1e-3, "{s}: max abs diff {max}");
    }
}

#[test]
fn style_transform_forward_matches_onnxruntime_at_64_with_taps() {
    let (Some(w), Some(fx)) = (weights(), fixture("style_transform_64.safetensors")) else {
        return;
    };
    let content = fx.map("content");
    let code = fx.vec("code");
    let worst_tap = check_taps(&w.transformer, &fx, "", &content, Some(code));
    assert!(
        worst_tap < 1e-4,
        "transformer activations differ by {worst_tap:.2e} of their range"
    );
    let out = style_transform_forward(&w.transformer, &content, code).unwrap_or_else(|e| panic!("{e}"));
    let p = psnr(&out.data, fx.vec("output"));
    eprintln!(
        "transformer 64^2: PSNR {p:.1} dB, max abs {:.2e}",
        max_abs_diff(&out.data, fx.vec("output"))
    );
    assert!(p >= 45.0, "PSNR {p}");
}

#[test]
fn style_transform_forward_matches_onnxruntime_at_384() {
    let (Some(w), Some(fx)) = (weights(), fixture("style_transform_384.safetensors")) else {
        return;
    };
    let meta = &fx.meta;
    let pairs = meta["pairs"].as_array().expect("pairs list");
    assert!(pairs.len() >= 3);
    for pair in pairs {
        let name = pair["name"].as_str().expect("pair name");
        let content = fx.map(&format!("{name}.content"));
        let t = Instant::now();
        let out = style_transform_forward(&w.transformer, &content, fx.vec(&format!("{name}.code")))
            .unwrap_or_else(|e| panic!("{e}"));
        let secs = t.elapsed().as_secs_f64();
        let want = fx.vec(&format!("{name}.output"));
        let p = psnr(&out.data, want);
        eprintln!(
            "transformer 384^2 {name}: PSNR {p:.1} dB, max abs {:.2e} (CPU reference {secs:.2} s)",
            max_abs_diff(&out.data, want)
        );
        assert!(p >= 45.0, "{name}: PSNR {p}");
    }
}

#[test]
fn missing_weights_name_the_command_that_makes_them() {
    let dir = std::env::temp_dir().join(format!("stylenet-no-weights-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let e = StyleWeights::load_dir(&dir).expect_err("empty folder");
    assert!(e.file.ends_with(PREDICT_FILE), "{e}");
    assert!(e.problem.contains("tools/weights.sh"), "{e}");
    let _ = std::fs::remove_dir(&dir);
}

/// A one-layer file in the converter's format, with `weight_shape` for its conv.
fn tiny_file(weight_shape: Vec<usize>, extra_tensor: bool) -> Vec<u8> {
    let manifest = serde_json::json!({
        "format": "stylenet-style-v1", "network": "style_predict", "style_dim": 2,
        "input": {"channels": 3}, "output": {"channels": 2},
        "layers": [{"op": "conv", "name": "stem", "kernel": 3, "stride": 2, "in_channels": 3,
            "out_channels": 2, "padding": "tf_same", "pad": [0, 0, 1, 1], "upsample_before": false,
            "norm": "none", "activation": "relu6", "residual_from": null}],
    });
    let n: usize = weight_shape.iter().product();
    let weight: Vec<u8> = vec![0u8; n * 4];
    let bias: Vec<u8> = vec![0u8; 2 * 4];
    let mut views = vec![
        (
            "stem.weight".to_string(),
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, weight_shape, &weight).unwrap(),
        ),
        (
            "stem.bias".to_string(),
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![2], &bias).unwrap(),
        ),
    ];
    if extra_tensor {
        views.push((
            "stray.bias".to_string(),
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![2], &bias).unwrap(),
        ));
    }
    // collect(): the map type is safetensors' own (hashbrown without its "std" feature).
    let meta = [(MANIFEST_KEY.to_string(), manifest.to_string())]
        .into_iter()
        .collect();
    safetensors::serialize(views, Some(meta)).unwrap()
}

#[test]
fn weight_files_are_checked_against_their_manifest() {
    let ok = StyleNetwork::from_bytes(
        "tiny.safetensors",
        &tiny_file(vec![3, 3, 3, 2], false),
        "style_predict",
    );
    let net = ok.unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(net.parameter_count(), 3 * 3 * 3 * 2 + 2);
    // A transposed weight (the ONNX [out, in, kh, kw] order) is named with both shapes.
    let e = StyleNetwork::from_bytes(
        "tiny.safetensors",
        &tiny_file(vec![2, 3, 3, 3], false),
        "style_predict",
    )
    .unwrap_err();
    assert!(
        e.file == "tiny.safetensors"
            && e.problem.contains("stem.weight")
            && e.problem.contains("[3, 3, 3, 2]"),
        "{e}"
    );
    let e = StyleNetwork::from_bytes(
        "tiny.safetensors",
        &tiny_file(vec![3, 3, 3, 2], true),
        "style_predict",
    )
    .unwrap_err();
    assert!(e.problem.contains("stray.bias"), "{e}");
    let e = StyleNetwork::from_bytes(
        "tiny.safetensors",
        &tiny_file(vec![3, 3, 3, 2], false),
        "style_transform",
    )
    .unwrap_err();
    assert!(e.problem.contains("style_predict"), "{e}");
    let e = StyleNetwork::from_bytes("tiny.safetensors", b"not a weight file", "style_predict").unwrap_err();
    assert!(e.problem.contains("tools/weights.sh"), "{e}");
}
