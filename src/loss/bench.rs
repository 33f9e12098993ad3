//! Timings of the perceptual loss on the GPU (native): forward and forward + backward for 8
//! views at 256^2, warm-up apart, median of runs. Printed by the CLI's bench.

use std::time::Instant;

use crate::gpu::{Gpu, GpuError};
use crate::loss::PerceptualLoss;
use crate::texture::gpu_map::GpuMap;
use crate::texture::weights::StyleWeights;
use crate::texture::FeatureMap;

const RUNS: usize = 3;
const VIEWS: usize = 8;
const SIZE: usize = 256;

/// A view: a smooth colour pattern (phase `k`) inside a disc of coverage, 0 outside.
fn view(k: usize) -> (FeatureMap, FeatureMap) {
    let mut image = FeatureMap::zeros(SIZE, SIZE, 3);
    let mut mask = FeatureMap::zeros(SIZE, SIZE, 1);
    let r = SIZE as f32 * 0.4;
    for y in 0..SIZE {
        for x in 0..SIZE {
            let (fx, fy) = (x as f32 - SIZE as f32 / 2.0, y as f32 - SIZE as f32 / 2.0);
            mask.data[y * SIZE + x] = ((r - (fx * fx + fy * fy).sqrt()) + 0.5).clamp(0.0, 1.0);
            for c in 0..3 {
                let t = (x as f32 * 0.05 + y as f32 * 0.03 * (c + 1) as f32 + k as f32).sin();
                image.data[(y * SIZE + x) * 3 + c] = 0.5 + 0.4 * t;
            }
        }
    }
    (image, mask)
}

/// [(name, ms)]: shader warm-up (first forward + backward), then medians. Weights from
/// `StyleWeights::load_default()`.
pub fn bench_loss(gpu: &Gpu) -> Result<Vec<(String, f64)>, GpuError> {
    let weights = StyleWeights::load_default().map_err(|e| GpuError::Failed(e.to_string()))?;
    let mut loss = PerceptualLoss::new(gpu, &weights)?;
    let mut images = Vec::new();
    let mut masks = Vec::new();
    for k in 0..VIEWS {
        let (i, m) = view(k);
        images.push(GpuMap::upload(gpu, "bench view", &i)?);
        masks.push(GpuMap::upload(gpu, "bench mask", &m)?);
    }
    let t = Instant::now();
    // Targets: content = the views themselves shifted in phase, style = another phase.
    let shifted: Vec<GpuMap> = (0..VIEWS)
        .map(|k| GpuMap::upload(gpu, "bench target", &view(k + 3).0))
        .collect::<Result<_, _>>()?;
    loss.targets(gpu, &shifted, &masks, &images, &masks)?;
    loss.loss_and_grad_blocking(gpu, &images, &masks)?;
    let warm = t.elapsed().as_secs_f64() * 1e3;
    let median = |f: &mut dyn FnMut() -> Result<(), GpuError>| -> Result<f64, GpuError> {
        let mut t: Vec<f64> = Vec::new();
        for _ in 0..RUNS {
            let s = Instant::now();
            f()?;
            t.push(s.elapsed().as_secs_f64() * 1e3);
        }
        t.sort_by(f64::total_cmp);
        Ok(t[t.len() / 2])
    };
    let forward = median(&mut || loss.loss_blocking(gpu, &images, &masks).map(|_| ()))?;
    let both = median(&mut || {
        let r = loss.loss_and_grad_blocking(gpu, &images, &masks)?;
        // The readback waited for the losses; the gradients come after them in the queue.
        gpu.read_blocking::<f32>(&r.d_rendered[VIEWS - 1].buffer)
            .map(|_| ())
    })?;
    let tag = format!("perceptual loss {VIEWS}x{SIZE}^2");
    Ok(vec![
        (
            format!("{tag} targets + first forward+backward (warm-up) ms"),
            warm,
        ),
        (format!("{tag} forward ms"), forward),
        (format!("{tag} forward+backward ms"), both),
    ])
}
