//! The geometry network's layers (linear, residual, max pool) and the whole network on lavapipe
//! against their CPU references (`stylenet::reference::network`), the references against
//! central finite differences, run-to-run bit identity, the output's initial contract and the
//! weights file round trip. No adapter is a failure.

mod common;

use common::Rng;
use stylenet::geometry::network::{
    self, GeometryNetwork, GpuWeights, NetworkConfig, ENC1, HEAD3, OUTPUTS_PER_PART,
};
use stylenet::gpu::Gpu;
use stylenet::reference::network as cpu;

fn vec(rng: &mut Rng, n: usize, lo: f32, hi: f32) -> Vec<f32> {
    (0..n).map(|_| rng.range(lo, hi)).collect()
}

fn max_rel(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
    got.iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs() / scale)
        .fold(0.0, f32::max)
}

/// A small network for tests (the real widths make the CPU reference and the finite
/// differences slow).
fn small() -> NetworkConfig {
    NetworkConfig {
        parts: 3,
        encoder: [8, 12],
        hidden: 16,
        voxel: 0,
    }
}

/// The small network with PVCNN's voxel branch at R = 4.
fn small_pvcnn() -> NetworkConfig {
    NetworkConfig { voxel: 4, ..small() }
}

/// A network whose head3 is random too (the real init zeroes the affine rows, which would
/// hide errors in their gradient paths).
fn random_network(config: NetworkConfig, seed: u64) -> GeometryNetwork {
    let mut net = GeometryNetwork::new(config, seed).unwrap();
    let mut rng = Rng(seed ^ 0xabc);
    for v in net.params.iter_mut() {
        *v += rng.range(-0.3, 0.3);
    }
    net
}

fn gpu_linear(
    gpu: &Gpu,
    x: &[f32],
    w: &[f32],
    b: &[f32],
    dy: &[f32],
    (rows, inputs, outputs): (usize, usize, usize),
    relu: bool,
) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) {
    let xb = gpu.storage("x", x).unwrap();
    let wb = gpu.storage("w", w).unwrap();
    let bb = gpu.storage("b", b).unwrap();
    let dyb = gpu.storage("dy", dy).unwrap();
    // Gradients start non-zero: the kernels add (+=).
    let dx = gpu.storage("dx", &vec![0.5f32; rows * inputs]).unwrap();
    let dw = gpu.storage("dw", &vec![0.25f32; outputs * inputs]).unwrap();
    let db = gpu.storage("db", &vec![-1.0f32; outputs]).unwrap();
    let mut enc = gpu.encoder();
    let y = network::linear_forward(gpu, &mut enc, &xb, &wb, &bb, rows, inputs, outputs, relu).unwrap();
    network::linear_backward(
        gpu,
        &mut enc,
        &xb,
        &wb,
        &y,
        &dyb,
        rows,
        inputs,
        outputs,
        relu,
        Some(&dx),
        &dw,
        &db,
    )
    .unwrap();
    gpu.submit(enc);
    let out = (
        gpu.read_blocking::<f32>(&y).unwrap(),
        gpu.read_blocking::<f32>(&dx).unwrap(),
        gpu.read_blocking::<f32>(&dw).unwrap(),
        gpu.read_blocking::<f32>(&db).unwrap(),
    );
    gpu.take_errors().expect("wgpu errors");
    out
}

#[test]
fn linear_forward_and_backward_match_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(1);
    // Shapes for both variants (vec4 needs inputs and outputs multiples of 4).
    let shapes = [
        (37, 5, 9, true),
        (130, 24, 7, false),
        (3, 64, 70, true),
        (50, 16, 12, true),
        (7, 32, 8, false),
        (300, 64, 128, true),
    ];
    let vec4 = shapes
        .iter()
        .filter(|s| network::LinearVariant::for_shape(s.1, s.2) == network::LinearVariant::Vec4)
        .count();
    assert_eq!(vec4, 3);
    for (rows, inputs, outputs, relu) in shapes {
        let x = vec(&mut rng, rows * inputs, -1.0, 1.0);
        let w = vec(&mut rng, outputs * inputs, -0.5, 0.5);
        let b = vec(&mut rng, outputs, -0.2, 0.2);
        let dy = vec(&mut rng, rows * outputs, -1.0, 1.0);
        let (y, dx, dw, db) = gpu_linear(&gpu, &x, &w, &b, &dy, (rows, inputs, outputs), relu);
        let want_y = cpu::linear_forward(&x, &w, &b, rows, inputs, outputs, relu);
        if relu {
            // Some outputs are clipped and some pass: both paths are tested.
            assert!(want_y.contains(&0.0) && want_y.iter().any(|&v| v > 0.0));
        }
        let mut want_dx = vec![0.5f32; rows * inputs];
        let mut want_dw = vec![0.25f32; outputs * inputs];
        let mut want_db = vec![-1.0f32; outputs];
        cpu::linear_backward(
            &x,
            &w,
            &want_y,
            &dy,
            rows,
            inputs,
            outputs,
            relu,
            &mut want_dx,
            &mut want_dw,
            &mut want_db,
        );
        for (name, got, want) in [
            ("y", &y, &want_y),
            ("dx", &dx, &want_dx),
            ("dw", &dw, &want_dw),
            ("db", &db, &want_db),
        ] {
            let e = max_rel(&got[..want.len()], want);
            println!("linear {rows}x{inputs}->{outputs} relu {relu}: {name} max rel diff {e:.2e}");
            assert!(e < 1e-5, "{name}: {e}");
        }
    }
}

#[test]
fn linear_reference_backward_matches_finite_differences() {
    let mut rng = Rng(2);
    let (rows, inputs, outputs) = (6, 4, 5);
    let x = vec(&mut rng, rows * inputs, -1.0, 1.0);
    let w = vec(&mut rng, outputs * inputs, -0.8, 0.8);
    let b = vec(&mut rng, outputs, -0.3, 0.3);
    let r = vec(&mut rng, rows * outputs, -1.0, 1.0);
    for relu in [false, true] {
        let loss = |x: &[f32], w: &[f32], b: &[f32]| -> f64 {
            let y = cpu::linear_forward(x, w, b, rows, inputs, outputs, relu);
            y.iter().zip(&r).map(|(a, b)| (*a as f64) * (*b as f64)).sum()
        };
        let y = cpu::linear_forward(&x, &w, &b, rows, inputs, outputs, relu);
        let (mut dx, mut dw, mut db) = (vec![0.0; x.len()], vec![0.0; w.len()], vec![0.0; b.len()]);
        cpu::linear_backward(
            &x, &w, &y, &r, rows, inputs, outputs, relu, &mut dx, &mut dw, &mut db,
        );
        let h = 1e-3f32;
        let fd = |v: &[f32], i: usize, which: u8| -> f64 {
            let mut plus = v.to_vec();
            let mut minus = v.to_vec();
            plus[i] += h;
            minus[i] -= h;
            let (lp, lm) = match which {
                0 => (loss(&plus, &w, &b), loss(&minus, &w, &b)),
                1 => (loss(&x, &plus, &b), loss(&x, &minus, &b)),
                _ => (loss(&x, &w, &plus), loss(&x, &w, &minus)),
            };
            (lp - lm) / (2.0 * h as f64)
        };
        for (which, v, g) in [(0u8, &x, &dx), (1, &w, &dw), (2, &b, &db)] {
            let numeric: Vec<f32> = (0..v.len()).map(|i| fd(v, i, which) as f32).collect();
            let e = max_rel(g, &numeric);
            println!("linear relu {relu} input {which}: max rel error vs finite differences {e:.2e}");
            assert!(e < 1e-2, "relu {relu} input {which}: {e}");
        }
    }
}

#[test]
fn residual_and_max_pool_match_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(3);
    let len = 300;
    let a = vec(&mut rng, len, -1.0, 1.0);
    let b = vec(&mut rng, len, -1.0, 1.0);
    let (clouds, points, features) = (4, 50, 7);
    let x = vec(&mut rng, clouds * points * features, -1.0, 1.0);
    let dy = vec(&mut rng, clouds * features, -1.0, 1.0);
    let (ab, bb, xb, dyb) = (
        gpu.storage("a", &a).unwrap(),
        gpu.storage("b", &b).unwrap(),
        gpu.storage("x", &x).unwrap(),
        gpu.storage("dy", &dy).unwrap(),
    );
    let da = gpu.storage("da", &vec![1.0f32; len]).unwrap();
    let dx = gpu.storage("dx", &vec![0.5f32; x.len()]).unwrap();
    let mut enc = gpu.encoder();
    let y = network::residual_forward(&gpu, &mut enc, &ab, &bb, len).unwrap();
    network::residual_backward(&gpu, &mut enc, &bb, len, &da).unwrap();
    let (py, parg) = network::max_pool_forward(&gpu, &mut enc, &xb, clouds, points, features).unwrap();
    network::max_pool_backward(&gpu, &mut enc, &parg, &dyb, clouds, points, features, &dx).unwrap();
    gpu.submit(enc);
    let got_y: Vec<f32> = gpu.read_blocking(&y).unwrap();
    let got_da: Vec<f32> = gpu.read_blocking(&da).unwrap();
    let got_py: Vec<f32> = gpu.read_blocking(&py).unwrap();
    let got_arg: Vec<u32> = gpu.read_blocking(&parg).unwrap();
    let got_dx: Vec<f32> = gpu.read_blocking(&dx).unwrap();
    assert_eq!(&got_y[..len], &cpu::residual_forward(&a, &b)[..]);
    let mut want_da = vec![1.0f32; len];
    cpu::residual_backward(&b, &mut want_da);
    assert_eq!(&got_da[..len], &want_da[..]);
    let (want_py, want_arg) = cpu::max_pool_forward(&x, clouds, points, features);
    assert_eq!(&got_py[..want_py.len()], &want_py[..]);
    assert_eq!(&got_arg[..want_arg.len()], &want_arg[..]);
    // The max is not always the first point (the arg path is exercised).
    assert!(want_arg.iter().any(|&a| a > 0));
    let mut want_dx = vec![0.5f32; x.len()];
    cpu::max_pool_backward(&want_arg, &dy, clouds, points, features, &mut want_dx);
    assert_eq!(&got_dx[..x.len()], &want_dx[..]);
    gpu.take_errors().expect("wgpu errors");

    // The reference's max-pool backward against finite differences (ties have measure 0 on
    // random input).
    let loss = |x: &[f32]| -> f64 {
        let (y, _) = cpu::max_pool_forward(x, clouds, points, features);
        y.iter().zip(&dy).map(|(a, b)| (*a as f64) * (*b as f64)).sum()
    };
    let mut grad = vec![0.0f32; x.len()];
    cpu::max_pool_backward(&want_arg, &dy, clouds, points, features, &mut grad);
    let h = 1e-4f32;
    let numeric: Vec<f32> = (0..x.len())
        .map(|i| {
            let (mut p, mut m) = (x.clone(), x.clone());
            p[i] += h;
            m[i] -= h;
            ((loss(&p) - loss(&m)) / (2.0 * h as f64)) as f32
        })
        .collect();
    let e = max_rel(&grad, &numeric);
    println!("max pool: max rel error vs finite differences {e:.2e}");
    assert!(e < 1e-2, "{e}");
}

fn random_clouds(rng: &mut Rng, pairs: usize, points: usize) -> Vec<[f32; 3]> {
    (0..2 * pairs * points)
        .map(|_| [rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), rng.range(-0.5, 0.5)])
        .collect()
}

fn gpu_network(
    gpu: &Gpu,
    net: &GeometryNetwork,
    clouds: &[[f32; 3]],
    pairs: usize,
    points: usize,
    d_out: &[f32],
    head_only: bool,
) -> (Vec<f32>, Vec<f32>) {
    let weights = GpuWeights::upload(gpu, net).unwrap();
    let grads = GpuWeights::zeroed_like(gpu, net.config).unwrap();
    let cb = network::upload_clouds(gpu, &net.config, "clouds", clouds, points).unwrap();
    let db = gpu.storage("d_out", d_out).unwrap();
    let mut enc = gpu.encoder();
    let (e, h) = network::network_forward(gpu, &mut enc, &weights, &cb, pairs, points).unwrap();
    network::network_backward(gpu, &mut enc, &weights, &cb, &e, &h, &db, &grads, head_only).unwrap();
    gpu.submit(enc);
    let out: Vec<f32> = gpu.read_blocking(&h.out).unwrap();
    let g = pollster::block_on(grads.read_flat(gpu)).unwrap();
    gpu.take_errors().expect("wgpu errors");
    (out[..pairs * net.config.outputs()].to_vec(), g)
}

#[test]
fn network_forward_and_backward_match_reference_and_repeat_bit_for_bit() {
    let gpu = common::gpu();
    let mut rng = Rng(4);
    let (pairs, points) = (3, 40);
    for (config, head_only) in [
        (small(), false),
        (small(), true),
        (small_pvcnn(), false),
        (small_pvcnn(), true),
    ] {
        let net = random_network(config, 9);
        let clouds = random_clouds(&mut rng, pairs, points);
        let d_out = vec(&mut rng, pairs * net.config.outputs(), -1.0, 1.0);
        {
            let (out, grads) = gpu_network(&gpu, &net, &clouds, pairs, points, &d_out, head_only);
            let acts = cpu::network_forward(&net, &clouds, pairs, points);
            let want = cpu::network_backward(&net, &clouds, &acts, &d_out, head_only);
            let e_out = max_rel(&out, &acts.out);
            let e_grad = max_rel(&grads, &want);
            println!(
                "network {} head_only {head_only}: out max rel diff {e_out:.2e}, grads {e_grad:.2e}",
                config.encoder_kind()
            );
            assert!(e_out < 1e-5 && e_grad < 1e-4, "{e_out} {e_grad}");
            let (offsets, _) = net.config.offsets();
            let enc1 = &grads[offsets[ENC1].0..offsets[ENC1].1];
            if head_only {
                assert!(enc1.iter().all(|&g| g == 0.0));
            } else {
                assert!(enc1.iter().any(|&g| g != 0.0));
            }
            if config.voxel > 0 {
                let voxel1 = &grads[offsets[network::VOXEL1].0..];
                assert_eq!(voxel1.iter().any(|&g| g != 0.0), !head_only);
            }
            let again = gpu_network(&gpu, &net, &clouds, pairs, points, &d_out, head_only);
            assert_eq!(again.0, out);
            assert_eq!(again.1, grads, "gradients differ between identical runs");
        }
    }
}

#[test]
fn network_reference_backward_matches_finite_differences() {
    for config in [small(), small_pvcnn()] {
        network_finite_differences(config);
    }
}

fn network_finite_differences(config: NetworkConfig) {
    let mut rng = Rng(5);
    let (pairs, points) = (2, 12);
    let net = random_network(config, 11);
    let clouds = random_clouds(&mut rng, pairs, points);
    let r = vec(&mut rng, pairs * net.config.outputs(), -1.0, 1.0);
    let loss = |n: &GeometryNetwork| -> f64 {
        let acts = cpu::network_forward(n, &clouds, pairs, points);
        acts.out
            .iter()
            .zip(&r)
            .map(|(a, b)| (*a as f64) * (*b as f64))
            .sum()
    };
    let acts = cpu::network_forward(&net, &clouds, pairs, points);
    let grads = cpu::network_backward(&net, &clouds, &acts, &r, false);
    // Every parameter of the small network: central differences in f64 of an f32 network.
    let h = 1e-3f32;
    let numeric: Vec<f32> = (0..net.params.len())
        .map(|i| {
            let (mut p, mut m) = (net.clone(), net.clone());
            p.params[i] += h;
            m.params[i] -= h;
            ((loss(&p) - loss(&m)) / (2.0 * h as f64)) as f32
        })
        .collect();
    let num: f32 = grads
        .iter()
        .zip(&numeric)
        .map(|(a, b)| (a - b) * (a - b))
        .sum::<f32>()
        .sqrt();
    let den: f32 = numeric.iter().map(|b| b * b).sum::<f32>().sqrt();
    let e = num / den;
    println!(
        "network {}: relative error vs finite differences {e:.2e} over {} parameters",
        config.encoder_kind(),
        grads.len()
    );
    assert!(e < 1e-2, "{e}");
    // Per layer too, so a wrong small layer cannot hide behind a large one.
    let (offsets, _) = net.config.offsets();
    for (i, (l, (w, b))) in net.config.layers().iter().zip(offsets).enumerate() {
        let end = b + l.outputs;
        let e = max_rel(&grads[w..end], &numeric[w..end]);
        println!("  layer {i} ({}): max rel error {e:.2e}", l.name);
        assert!(e < 2e-2, "{}: {e}", l.name);
    }
}

#[test]
fn initial_network_predicts_identity_affines_and_weights_round_trip() {
    let config = NetworkConfig::default();
    let net = GeometryNetwork::new(config, 3).unwrap();
    let mut rng = Rng(6);
    let clouds = random_clouds(&mut rng, 2, 64);
    let acts = cpu::network_forward(&net, &clouds, 2, 64);
    let k = config.parts as usize;
    for row in acts.out.chunks_exact(config.outputs()) {
        let (e, a) = network::split_output(&config, row);
        assert_eq!(e.len(), k * 10);
        for affine in a.chunks_exact(12) {
            assert_eq!(
                affine,
                &[1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0]
            );
        }
        for part in e.chunks_exact(10) {
            assert!((part[3] - 1.0).abs() < 0.1, "quaternion w {}", part[3]);
            assert!((part[7] - network::INITIAL_SCALE.ln()).abs() < 0.1);
        }
    }
    // The ellipsoid rows do depend on the input (the head is not constant).
    assert_ne!(acts.out[..10], acts.out[config.outputs()..config.outputs() + 10]);
    assert_eq!(OUTPUTS_PER_PART, 22);
    let (offsets, _) = config.offsets();
    assert!(net.params[offsets[HEAD3].0..offsets[HEAD3].1]
        .iter()
        .any(|&w| w != 0.0));

    let extra = vec![("adam.m".to_string(), vec![1.0, 2.0, 3.0])];
    let bytes = net
        .to_safetensors(&[("iteration".into(), "17".into())], &extra)
        .unwrap();
    let (back, meta, tensors) = GeometryNetwork::from_safetensors(&bytes).unwrap();
    assert_eq!(back, net);
    assert!(meta.contains(&("iteration".to_string(), "17".to_string())));
    assert_eq!(tensors, extra);
    assert!(GeometryNetwork::from_safetensors(&bytes[..bytes.len() - 8]).is_err());
    assert!(GeometryNetwork::from_safetensors(b"not a file").is_err());
}

#[test]
fn network_kernels_name_their_entries_by_op() {
    for kernel in network::kernels() {
        let module = common::checked_module(kernel, false);
        let op = kernel.name.trim_start_matches("geometry/");
        for entry in &module.entry_points {
            assert!(
                entry.name.starts_with(&format!("{op}_forward"))
                    || entry.name.starts_with(&format!("{op}_backward")),
                "{}",
                entry.name
            );
        }
    }
}

#[test]
fn encoder_kind_is_recorded_and_both_kinds_load() {
    // The committed PointNet weights predate the "encoder" metadata: they load as PointNet.
    let (v1, meta, _) = GeometryNetwork::from_safetensors(network::TRAINED_WEIGHTS).unwrap();
    assert_eq!(v1.config.voxel, 0);
    assert_eq!(v1.config.encoder_kind(), "pointnet");
    assert_eq!(v1.config.layers().len(), 5);
    assert!(!meta.iter().any(|(k, _)| k == "encoder"));
    // A PVCNN network round-trips with its kind and its voxel layer.
    let net = random_network(NetworkConfig::pvcnn(), 8);
    assert_eq!(net.config.layers().len(), 6);
    assert_eq!(net.config.layers()[network::VOXEL1].inputs, 27 * 64);
    let bytes = net.to_safetensors(&[], &[]).unwrap();
    let (back, meta, extra) = GeometryNetwork::from_safetensors(&bytes).unwrap();
    assert_eq!(back, net);
    assert!(extra.is_empty());
    assert!(meta.contains(&("encoder".to_string(), "pvcnn".to_string())));
    // A PointNet written now records its kind too.
    let bytes = v1.to_safetensors(&[], &[]).unwrap();
    let (_, meta, _) = GeometryNetwork::from_safetensors(&bytes).unwrap();
    assert!(meta.contains(&("encoder".to_string(), "pointnet".to_string())));
    // Metadata that disagrees with the config is refused.
    let bad = net
        .to_safetensors(&[("encoder".into(), "pointnet".into())], &[])
        .unwrap();
    let err = GeometryNetwork::from_safetensors(&bad).unwrap_err();
    assert!(err.contains("disagrees"), "{err}");
    // A voxel index of another resolution is refused by the GPU encoder.
    let gpu = common::gpu();
    let small = random_network(small_pvcnn(), 2);
    let weights = GpuWeights::upload(&gpu, &small).unwrap();
    let mut rng = Rng(12);
    let clouds = random_clouds(&mut rng, 1, 16);
    let other = NetworkConfig {
        voxel: 8,
        ..small_pvcnn()
    };
    let cb = network::upload_clouds(&gpu, &other, "clouds", &clouds, 16).unwrap();
    let mut enc = gpu.encoder();
    assert!(network::network_forward(&gpu, &mut enc, &weights, &cb, 1, 16).is_err());
    let none = network::upload_clouds(&gpu, &small_pvcnn(), "clouds", &clouds, 16).unwrap();
    assert!(network::network_forward(&gpu, &mut enc, &weights, &none, 1, 16).is_ok());
}
