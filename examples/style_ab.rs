//! Scratch: whole-network forwards per conv variant, interleaved in one process (the machine
//! is shared and noisy). `cargo run --release --example style_ab -- [SIZE...]`.
use std::time::Instant;
use stylenet::gpu::Gpu;
use stylenet::texture::conv2d::ConvVariant;
use stylenet::texture::gpu_map::GpuMap;
use stylenet::texture::network::GpuStyleNet;
use stylenet::texture::weights::StyleWeights;
use stylenet::texture::FeatureMap;

fn wait(gpu: &Gpu) {
    gpu.device
        .poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: None,
        })
        .unwrap();
    gpu.take_errors().unwrap();
}

fn main() {
    let gpu = Gpu::new_blocking().unwrap();
    let weights = StyleWeights::load_dir(&StyleWeights::default_dir()).unwrap();
    let mut net = GpuStyleNet::upload(&gpu, &weights).unwrap();
    let sizes: Vec<usize> = std::env::args().skip(1).map(|a| a.parse().unwrap()).collect();
    let img = |n: usize| {
        let mut m = FeatureMap::zeros(n, n, 3);
        m.data
            .iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v = (i % 97) as f32 / 97.0);
        GpuMap::upload(&gpu, "img", &m).unwrap()
    };
    let style = img(256);
    let vs = [ConvVariant::CoLanes, ConvVariant::CoLanesUnrolled];
    let code = {
        let mut enc = gpu.encoder();
        let c = net.predict_style(&gpu, &mut enc, &style).unwrap();
        gpu.submit(enc);
        wait(&gpu);
        c
    };
    let mut jobs: Vec<(String, Option<GpuMap>)> = vec![("predictor 256^2".into(), None)];
    for &s in &sizes {
        jobs.push((format!("transformer {s}^2"), Some(img(s))));
    }
    for (name, content) in &jobs {
        let mut t = vec![Vec::new(); vs.len()];
        let rounds = if name.contains("1024") { 4 } else { 6 };
        for round in 0..rounds {
            for (i, &v) in vs.iter().enumerate() {
                net.variant = v;
                let start = Instant::now();
                let mut enc = gpu.encoder();
                match content {
                    None => drop(net.predict_style(&gpu, &mut enc, &style).unwrap()),
                    Some(c) => drop(net.transform(&gpu, &mut enc, c, &code).unwrap()),
                }
                gpu.submit(enc);
                wait(&gpu);
                if round > 0 {
                    t[i].push(start.elapsed().as_secs_f64() * 1e3);
                }
            }
        }
        let med: Vec<String> = t
            .iter_mut()
            .zip(vs)
            .map(|(t, v)| {
                t.sort_by(f64::total_cmp);
                format!("{} {:.1} ms", v.name(), t[t.len() / 2])
            })
            .collect();
        println!("{name} forward: {}", med.join(", "));
    }
}
