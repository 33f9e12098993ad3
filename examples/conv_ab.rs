//! Scratch A/B timing of conv variants (MODES: indices into ConvVariant::ALL, default 1,2) on the transformer's real layers
//! (interleaved, same process). `cargo run --release --example conv_ab -- [LAYER...]`.
use std::time::Instant;
use stylenet::gpu::Gpu;
use stylenet::texture::conv2d::{conv2d_forward, ConvVariant};
use stylenet::texture::gpu_map::GpuMap;
use stylenet::texture::network::{GpuLayer, GpuStyleNet};
use stylenet::texture::weights::{Activation, StyleWeights};

fn main() {
    let gpu = Gpu::new_blocking().unwrap();
    let weights = StyleWeights::load_dir(&StyleWeights::default_dir()).unwrap();
    let net = GpuStyleNet::upload(&gpu, &weights).unwrap();
    let want: Vec<usize> = std::env::args().skip(1).map(|a| a.parse().unwrap()).collect();
    let modes: Vec<u32> = std::env::var("MODES")
        .unwrap_or("1,2".into())
        .split(',')
        .map(|m| m.parse().unwrap())
        .collect();
    let (mut h, mut w, mut c) = (384u32, 384u32, 3u32);
    for (i, layer) in net.transformer.layers.iter().enumerate() {
        let GpuLayer::Conv { conv, .. } = layer else {
            continue;
        };
        let (oh, ow) = conv.output_size(h, w).unwrap();
        if want.is_empty() || want.contains(&i) {
            let x = GpuMap::zeroed(&gpu, "x", h, w, c).unwrap();
            let mut times = vec![Vec::new(); modes.len()];
            for round in 0..6 {
                for (m, &mode) in modes.iter().enumerate() {
                    let t = Instant::now();
                    let mut enc = gpu.encoder();
                    conv2d_forward(
                        &gpu,
                        &mut enc,
                        conv,
                        &x,
                        Activation::None,
                        ConvVariant::ALL[(mode % 10) as usize],
                    )
                    .unwrap();
                    gpu.submit(enc);
                    gpu.device
                        .poll(wgpu::PollType::Wait {
                            submission_index: None,
                            timeout: None,
                        })
                        .unwrap();
                    if round > 0 {
                        times[m].push(t.elapsed().as_secs_f64() * 1e3);
                    }
                }
            }
            let med: Vec<String> = times
                .iter_mut()
                .zip(&modes)
                .map(|(t, m)| {
                    t.sort_by(f64::total_cmp);
                    format!("mode {m} {:.1}", t[t.len() / 2])
                })
                .collect();
            if let Err(e) = gpu.take_errors() {
                println!("ERROR {e}");
            }
            println!(
                "{i:02} {} {h}x{w} {}->{} k{}: {}",
                conv.name,
                conv.in_channels,
                conv.out_channels,
                conv.kernel,
                med.join("  ")
            );
        }
        (h, w, c) = (oh, ow, conv.out_channels);
    }
}
