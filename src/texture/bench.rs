//! Timings of the style network on the GPU: whole-network forwards and every real conv layer
//! alone, per conv variant (natively, `stylenet bench`); the whole networks also in the
//! browser (`bench_networks`, through `Stylizer::bench_style` and tools/bench-browser.mjs). Warm-up (shader compile at the first dispatch) is timed
//! apart and never mixed into the medians. Printed by whoever calls it (the CLI's bench).

use crate::gpu::{now_ms, Gpu, GpuError};
#[cfg(not(target_arch = "wasm32"))]
use crate::texture::conv2d::{conv2d_forward, ConvVariant};
use crate::texture::gpu_map::GpuMap;
#[cfg(not(target_arch = "wasm32"))]
use crate::texture::instance_norm::instance_norm_forward;
use crate::texture::network::GpuStyleNet;
#[cfg(not(target_arch = "wasm32"))]
use crate::texture::network::{GpuLayer, GpuNetwork};
use crate::texture::train::GpuTransformTrainer;
#[cfg(not(target_arch = "wasm32"))]
use crate::texture::weights::{Activation, StyleWeights};
use crate::texture::FeatureMap;

/// Runs per median: the machines are shared and noisy, so a few runs and their median.
#[cfg(not(target_arch = "wasm32"))]
const RUNS: usize = 5;

type Job<'a> = dyn FnMut(&mut wgpu::CommandEncoder) -> Result<(), GpuError> + 'a;

/// Milliseconds of one recorded-and-submitted job, waited for.
async fn time_once(gpu: &Gpu, job: &mut Job<'_>) -> Result<f64, GpuError> {
    let t = now_ms();
    let mut enc = gpu.encoder();
    job(&mut enc)?;
    gpu.submit(enc);
    gpu.finish().await?;
    Ok(now_ms() - t)
}

/// (first run, median of `runs` after it) in ms.
async fn time_median_async(gpu: &Gpu, runs: usize, job: &mut Job<'_>) -> Result<(f64, f64), GpuError> {
    let first = time_once(gpu, job).await?;
    let mut t = Vec::with_capacity(runs);
    for _ in 0..runs {
        t.push(time_once(gpu, job).await?);
    }
    t.sort_by(f64::total_cmp);
    Ok((first, t[t.len() / 2]))
}

#[cfg(not(target_arch = "wasm32"))]
fn time_median(gpu: &Gpu, runs: usize, job: &mut Job<'_>) -> Result<(f64, f64), GpuError> {
    pollster::block_on(time_median_async(gpu, runs, job))
}

/// A smooth test image in [0, 1] (the network's cost does not depend on content).
fn test_image(h: usize, w: usize) -> FeatureMap {
    let mut m = FeatureMap::zeros(h, w, 3);
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) * 3;
            m.data[i] = x as f32 / w as f32;
            m.data[i + 1] = y as f32 / h as f32;
            m.data[i + 2] = ((x * 7 + y * 13) % 64) as f32 / 64.0;
        }
    }
    m
}

/// Every conv of `net` alone on an input of the shape it sees at `h` x `w`, per variant.
#[cfg(not(target_arch = "wasm32"))]
fn bench_layers(
    gpu: &Gpu,
    net: &GpuNetwork,
    h: u32,
    w: u32,
    variants: &[ConvVariant],
    out: &mut Vec<(String, f64)>,
) -> Result<(), GpuError> {
    let (mut h, mut w, mut c) = (h, w, net.input_channels);
    for layer in &net.layers {
        let GpuLayer::Conv { conv, .. } = layer else {
            (h, w) = (1, 1);
            continue;
        };
        let x = GpuMap::zeroed(gpu, "bench input", h, w, c)?;
        let (oh, ow) = conv.output_size(h, w)?;
        for &v in variants {
            let (_, ms) = time_median(gpu, 3, &mut |enc| {
                conv2d_forward(gpu, enc, conv, &x, Activation::None, v).map(|_| ())
            })?;
            let kind = if conv.depthwise {
                format!("depthwise, {}", v.name())
            } else {
                v.name().to_string()
            };
            out.push((
                format!(
                    "conv {}/{} {h}x{w}{} {}->{} k{} s{} ({kind}) ms",
                    net.name,
                    conv.name,
                    if conv.upsample_before { " up2" } else { "" },
                    conv.in_channels,
                    conv.out_channels,
                    conv.kernel,
                    conv.stride
                ),
                ms,
            ));
        }
        (h, w, c) = (oh, ow, conv.out_channels);
    }
    Ok(())
}

/// Predictor at 256^2, transformer at 384^2 (and with `full`, 1024^2, every available conv
/// variant and then every real conv layer alone; the portable variant at 1024^2 takes minutes
/// on lavapipe); the transformer's training forward + backward (`train`) at 256^2 and 384^2
/// (and 1024^2 with `full`) beside its forward alone, and the memory its tape keeps at 512^2.
/// Warm-up apart, median of runs. Weights from `StyleWeights::load_default()`; missing weights
/// are a `GpuError::Failed` naming the command.
#[cfg(not(target_arch = "wasm32"))]
pub fn bench_style(gpu: &Gpu, full: bool) -> Result<Vec<(String, f64)>, GpuError> {
    let weights = StyleWeights::load_default().map_err(|e| GpuError::Failed(e.to_string()))?;
    let mut net = GpuStyleNet::upload(gpu, &weights)?;
    let variants: Vec<ConvVariant> = ConvVariant::ALL
        .into_iter()
        .filter(|v| v.available(gpu) && (full || *v == ConvVariant::best(gpu)))
        .collect();
    let sizes: &[(usize, usize)] = if full {
        &[(384, RUNS), (1024, 3)]
    } else {
        &[(384, RUNS)]
    };
    let mut out = vec![(
        format!(
            "style conv variant chosen: {:?} (0 tiled, 1 co-lanes, 2 co-lanes unrolled)",
            ConvVariant::best(gpu)
        ),
        ConvVariant::ALL
            .iter()
            .position(|v| *v == ConvVariant::best(gpu))
            .unwrap_or(0) as f64,
    )];
    for &v in &variants {
        net.variant = v;
        out.extend(pollster::block_on(bench_networks(gpu, &net, None, RUNS, sizes))?);
    }
    bench_training(gpu, &weights, &mut net, &variants, full, &mut out)?;
    if full {
        bench_layers(gpu, &net.predictor, 256, 256, &variants, &mut out)?;
        bench_layers(gpu, &net.transformer, 384, 384, &variants, &mut out)?;
    }
    Ok(out)
}

/// Forward alone, and training forward + `transform_backward` (the fine-tuning step's GPU
/// work), per variant and size; the tape's memory at 512^2.
#[cfg(not(target_arch = "wasm32"))]
fn bench_training(
    gpu: &Gpu,
    weights: &StyleWeights,
    net: &mut GpuStyleNet,
    variants: &[ConvVariant],
    full: bool,
    out: &mut Vec<(String, f64)>,
) -> Result<(), GpuError> {
    let trainer = GpuTransformTrainer::upload(gpu, &weights.transformer)?;
    let code = gpu.storage("code", &vec![0.1f32; weights.transformer.style_dim])?;
    let sizes: &[(usize, usize)] = if full {
        &[(256, RUNS), (384, RUNS), (1024, 3)]
    } else {
        &[(256, RUNS), (384, RUNS)]
    };
    for &v in variants {
        net.variant = v;
        for &(size, runs) in sizes {
            // 1024^2 with the chosen variant only: the portable one takes minutes there.
            if size > 384 && v != ConvVariant::best(gpu) {
                continue;
            }
            let content = GpuMap::upload(gpu, "content", &test_image(size, size))?;
            let d_output = GpuMap::upload(gpu, "d_output", &test_image(size, size))?;
            let (_, forward) = time_median(gpu, runs, &mut |enc| {
                net.transform(gpu, enc, &content, &code).map(|_| ())
            })?;
            let (first, both) = time_median(gpu, runs, &mut |enc| {
                let (_, tape) = trainer.transform_train(gpu, enc, net, &content, &code)?;
                trainer
                    .transform_backward(gpu, enc, net, &tape, &d_output)
                    .map(|_| ())
            })?;
            let name = v.name();
            out.push((
                format!("transformer {size}^2 forward, beside training ({name}) ms"),
                forward,
            ));
            out.push((
                format!("transformer {size}^2 training forward+backward ({name}) ms"),
                both,
            ));
            out.push((
                format!("transformer {size}^2 training first run incl. compile ({name}) ms"),
                first,
            ));
        }
    }
    let content = GpuMap::upload(gpu, "content", &test_image(512, 512))?;
    let mut enc = gpu.encoder();
    let (_, tape) = trainer.transform_train(gpu, &mut enc, net, &content, &code)?;
    drop(enc);
    let mib = |b: u64| b as f64 / 1048576.0;
    out.push((
        "transformer 512^2 training tape, all kept activations MiB".into(),
        mib(tape.kept_bytes()),
    ));
    out.push((
        "transformer 512^2 training tape, largest kept buffer MiB".into(),
        mib(tape.largest_kept_bytes()),
    ));
    Ok(())
}

/// Where the transformer's forward goes: each layer's conv and its norm (statistics + apply,
/// with the activation and residual add it fuses) timed alone at `size`^2 with the chosen conv
/// variant, on inputs of the shapes the layer sees. Names "transformer {size}^2 layer ...".
#[cfg(not(target_arch = "wasm32"))]
pub fn bench_transformer_layers(
    gpu: &Gpu,
    net: &GpuStyleNet,
    size: u32,
) -> Result<Vec<(String, f64)>, GpuError> {
    let t = &net.transformer;
    let code = gpu.storage("code", &vec![0.1f32; t.style_dim as usize])?;
    let (mut h, mut w, mut c) = (size, size, t.input_channels);
    let mut out = Vec::new();
    for (i, layer) in t.layers.iter().enumerate() {
        let GpuLayer::Conv {
            conv,
            norm,
            activation,
            residual_from,
        } = layer
        else {
            continue;
        };
        let x = GpuMap::zeroed(gpu, "bench input", h, w, c)?;
        let (oh, ow) = conv.output_size(h, w)?;
        let act = if norm.is_some() {
            Activation::None
        } else {
            *activation
        };
        let (_, conv_ms) = time_median(gpu, RUNS, &mut |enc| {
            conv2d_forward(gpu, enc, conv, &x, act, net.variant).map(|_| ())
        })?;
        let shape = format!(
            "{i:02} {} {h}x{w}{} {}->{} k{} s{}",
            conv.name,
            if conv.upsample_before { " up2" } else { "" },
            conv.in_channels,
            conv.out_channels,
            conv.kernel,
            conv.stride
        );
        out.push((format!("transformer {size}^2 layer {shape} conv ms"), conv_ms));
        if let Some(norm) = norm {
            let y = GpuMap::zeroed(gpu, "bench conv output", oh, ow, conv.out_channels)?;
            let skip = match residual_from {
                Some(_) => Some(GpuMap::zeroed(gpu, "bench skip", oh, ow, conv.out_channels)?),
                None => None,
            };
            let (_, norm_ms) = time_median(gpu, RUNS, &mut |enc| {
                instance_norm_forward(gpu, enc, norm, &y, &code, *activation, skip.as_ref())
            })?;
            out.push((format!("transformer {size}^2 layer {shape} norm ms"), norm_ms));
        }
        (h, w, c) = (oh, ow, conv.out_channels);
    }
    Ok(out)
}

/// The style network's forward figures alone (`stylenet bench --preset style`): predictor
/// 256^2 and transformer 384^2 with the chosen conv variant and, interleaved run by run in the
/// same process (the machines are shared and noisy), the generic co-lanes kernel when it is
/// available and not the chosen one; transformer 1024^2 with the chosen variant; then each
/// pass of one 384^2 forward from GPU timestamps (`profile_forward`) and the per-layer
/// breakdown at 384^2.
#[cfg(not(target_arch = "wasm32"))]
pub fn bench_style_forward(gpu: &Gpu) -> Result<Vec<(String, f64)>, GpuError> {
    let weights = StyleWeights::load_default().map_err(|e| GpuError::Failed(e.to_string()))?;
    let mut net = GpuStyleNet::upload(gpu, &weights)?;
    let best = net.variant;
    let mut variants = vec![best];
    if best != ConvVariant::CoLanes && ConvVariant::CoLanes.available(gpu) {
        variants.push(ConvVariant::CoLanes);
    }
    let mut out = Vec::new();
    let style = GpuMap::upload(gpu, "style", &test_image(256, 256))?;
    let code = {
        let mut enc = gpu.encoder();
        let code = net.predict_style(gpu, &mut enc, &style)?;
        gpu.submit(enc);
        pollster::block_on(gpu.finish())?;
        code
    };
    let content = GpuMap::upload(gpu, "content", &test_image(384, 384))?;
    let mut times = vec![(Vec::new(), Vec::new()); variants.len()];
    for run in 0..=RUNS {
        for (i, &v) in variants.iter().enumerate() {
            net.variant = v;
            // The first run of each compiles its shaders: not timed.
            let p = pollster::block_on(time_once(gpu, &mut |enc| {
                net.predict_style(gpu, enc, &style).map(|_| ())
            }))?;
            let t = pollster::block_on(time_once(gpu, &mut |enc| {
                net.transform(gpu, enc, &content, &code).map(|_| ())
            }))?;
            if run > 0 {
                times[i].0.push(p);
                times[i].1.push(t);
            }
        }
    }
    let median = |t: &mut Vec<f64>| {
        t.sort_by(f64::total_cmp);
        t[t.len() / 2]
    };
    for (v, (p, t)) in variants.iter().zip(&mut times) {
        out.push((format!("predictor 256^2 forward ({}) ms", v.name()), median(p)));
        out.push((format!("transformer 384^2 forward ({}) ms", v.name()), median(t)));
    }
    net.variant = best;
    let content = GpuMap::upload(gpu, "content", &test_image(1024, 1024))?;
    let (_, ms) = time_median(gpu, 3, &mut |enc| {
        net.transform(gpu, enc, &content, &code).map(|_| ())
    })?;
    out.push((format!("transformer 1024^2 forward ({}) ms", best.name()), ms));
    let content = GpuMap::upload(gpu, "content", &test_image(384, 384))?;
    out.extend(profile_forward(gpu, "transformer 384^2", &mut |enc| {
        net.transform(gpu, enc, &content, &code).map(|_| ())
    })?);
    out.extend(profile_forward(gpu, "predictor 256^2", &mut |enc| {
        net.predict_style(gpu, enc, &style).map(|_| ())
    })?);
    out.extend(bench_transformer_layers(gpu, &net, 384)?);
    Ok(out)
}

/// Each pass of one warm run of `job` (a whole forward), in dispatch order, timed by GPU
/// timestamps (nothing when the device has none): where the forward's time goes, with the
/// layers reading the maps the forward leaves them, unlike `bench_transformer_layers`. The
/// sum of the passes is printed too; the forward's wall time less that sum is the cost of
/// recording and submitting. `label` names the figures ("transformer 384^2").
#[cfg(not(target_arch = "wasm32"))]
fn profile_forward(gpu: &Gpu, label: &str, job: &mut Job<'_>) -> Result<Vec<(String, f64)>, GpuError> {
    pollster::block_on(time_once(gpu, job))?;
    if !gpu.profile_start() {
        return Ok(Vec::new());
    }
    let wall = pollster::block_on(time_once(gpu, job))?;
    let passes = pollster::block_on(gpu.profile_finish())?;
    let mut out: Vec<(String, f64)> = passes
        .iter()
        .enumerate()
        .map(|(i, (entry, ms))| (format!("{label} pass {i:02} {entry} ms"), *ms))
        .collect();
    out.push((
        format!("{label} profiled forward: {} passes, sum ms", passes.len()),
        passes.iter().map(|p| p.1).sum(),
    ));
    out.push((format!("{label} profiled forward: wall ms"), wall));
    Ok(out)
}

/// The style network alone, as `stylenet bench` and the page's benchmark report it, with
/// `net`'s conv variant: the predictor at 256^2 (median of `runs`) and the transformer forward
/// at each (size, runs), first run (shader compile included) apart from the median; with `trainer`,
/// the fine-tuning step's training forward + backward at the same sizes. Runs natively and in
/// the browser (`Stylizer::bench_style`).
pub async fn bench_networks(
    gpu: &Gpu,
    net: &GpuStyleNet,
    trainer: Option<&GpuTransformTrainer>,
    runs: usize,
    sizes: &[(usize, usize)],
) -> Result<Vec<(String, f64)>, GpuError> {
    let name = net.variant.name();
    let mut out = Vec::new();
    let style = GpuMap::upload(gpu, "style", &test_image(256, 256))?;
    let code = {
        let mut enc = gpu.encoder();
        let code = net.predict_style(gpu, &mut enc, &style)?;
        gpu.submit(enc);
        gpu.finish().await?;
        code
    };
    let (first, ms) = time_median_async(gpu, runs, &mut |enc| {
        net.predict_style(gpu, enc, &style).map(|_| ())
    })
    .await?;
    out.push((format!("predictor 256^2 forward ({name}) ms"), ms));
    out.push((
        format!("predictor 256^2 first run incl. compile ({name}) ms"),
        first,
    ));
    for &(size, runs) in sizes {
        let content = GpuMap::upload(gpu, "content", &test_image(size, size))?;
        let (first, ms) = time_median_async(gpu, runs, &mut |enc| {
            net.transform(gpu, enc, &content, &code).map(|_| ())
        })
        .await?;
        out.push((format!("transformer {size}^2 forward ({name}) ms"), ms));
        out.push((
            format!("transformer {size}^2 first run incl. compile ({name}) ms"),
            first,
        ));
        if let Some(trainer) = trainer {
            let d_output = GpuMap::upload(gpu, "d_output", &test_image(size, size))?;
            let (first, ms) = time_median_async(gpu, runs, &mut |enc| {
                let (_, tape) = trainer.transform_train(gpu, enc, net, &content, &code)?;
                trainer
                    .transform_backward(gpu, enc, net, &tape, &d_output)
                    .map(|_| ())
            })
            .await?;
            out.push((
                format!("transformer {size}^2 training forward+backward ({name}) ms"),
                ms,
            ));
            out.push((
                format!("transformer {size}^2 training first run incl. compile ({name}) ms"),
                first,
            ));
        }
    }
    Ok(out)
}
