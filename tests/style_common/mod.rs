//! Helpers shared by the style-network tests: the converted weights and the onnxruntime
//! fixtures (both made by tools/weights.sh; missing is a failure in CI and a loud skip
//! elsewhere), and the comparison metrics.
#![allow(dead_code)]

use crate::common::in_ci;
use std::path::PathBuf;
use stylenet::texture::weights::{StyleWeights, PREDICT_FILE};
use stylenet::texture::FeatureMap;

pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The converted weights, or None (a loud skip) outside CI when they are missing.
pub fn weights() -> Option<StyleWeights> {
    let dir = std::env::var_os("STYLENET_WEIGHTS")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("weights"));
    if !dir.join(PREDICT_FILE).is_file() {
        assert!(
            !in_ci(),
            "style weights missing in {}: run tools/weights.sh (required in CI)",
            dir.display()
        );
        eprintln!(
            "SKIPPED: style weights missing in {}: run tools/weights.sh",
            dir.display()
        );
        return None;
    }
    match StyleWeights::load_dir(&dir) {
        Ok(w) => Some(w),
        Err(e) => panic!("{e}"),
    }
}

/// A fixture file's tensors by name, with its metadata, or None (a loud skip) outside CI.
pub struct Fixture {
    pub tensors: std::collections::HashMap<String, (Vec<usize>, Vec<f32>)>,
    /// Null when the file has none.
    pub meta: serde_json::Value,
}

pub fn fixture(name: &str) -> Option<Fixture> {
    let path = root().join("target/fixtures").join(name);
    let Ok(bytes) = std::fs::read(&path) else {
        assert!(
            !in_ci(),
            "fixture {} missing: run tools/weights.sh fixtures (required in CI)",
            path.display()
        );
        eprintln!(
            "SKIPPED: fixture {} missing: run tools/weights.sh fixtures",
            path.display()
        );
        return None;
    };
    let st =
        safetensors::SafeTensors::deserialize(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let (_, header) =
        safetensors::SafeTensors::read_metadata(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let meta = header
        .metadata()
        .as_ref()
        .and_then(|m| m.get("stylenet.fixtures"))
        .map(|s| serde_json::from_str(s).expect("fixture metadata is JSON"))
        .unwrap_or(serde_json::Value::Null);
    let tensors = st
        .tensors()
        .into_iter()
        .map(|(k, v)| {
            let data = v
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            (k, (v.shape().to_vec(), data))
        })
        .collect();
    Some(Fixture { tensors, meta })
}

impl Fixture {
    pub fn vec(&self, name: &str) -> &[f32] {
        &self
            .tensors
            .get(name)
            .unwrap_or_else(|| panic!("fixture tensor {name} missing"))
            .1
    }

    pub fn map(&self, name: &str) -> FeatureMap {
        let (shape, data) = self
            .tensors
            .get(name)
            .unwrap_or_else(|| panic!("fixture tensor {name} missing"));
        assert_eq!(shape.len(), 3, "{name}: expected [H, W, C]");
        FeatureMap::from_vec(shape[0], shape[1], shape[2], data.clone()).expect("shape matches data")
    }
}

pub fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

pub fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let dot: f64 = a.iter().zip(b).map(|(x, y)| *x as f64 * *y as f64).sum();
    let na: f64 = a.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    let nb: f64 = b.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
    dot / (na * nb)
}

/// PSNR for images in [0, 1].
pub fn psnr(a: &[f32], b: &[f32]) -> f64 {
    assert_eq!(a.len(), b.len());
    let mse = a
        .iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - *y as f64).powi(2))
        .sum::<f64>()
        / a.len() as f64;
    if mse == 0.0 {
        f64::INFINITY
    } else {
        10.0 * (1.0 / mse).log10()
    }
}
