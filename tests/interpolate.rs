//! Interpolate forward and backward against the CPU reference, and the backward (with
//! rasterize_backward for positions) against finite differences of the CPU reference.

mod common;
mod raster_common;

use raster_common::{load, random_mesh, scene, Rng, Scene};
use stylenet::gpu::Gpu;
use stylenet::reference;
use stylenet::render::camera::CameraRig;
use stylenet::render::interpolate;
use stylenet::render::rasterize::{self, RasterShape};

const A: u32 = 3;

fn attributes(rng: &mut Rng, n: usize) -> Vec<f32> {
    (0..n * A as usize).map(|_| rng.range(-1.0, 1.0)).collect()
}

struct Run {
    out: Vec<f32>,
    dattr: Vec<f32>,
    dclip: Vec<[f32; 4]>,
}

/// GPU forward and backward; `dout` [V, H, W, A], `ddepth` [V, H, W] on the z/w channel.
fn gpu_run(gpu: &Gpu, s: &Scene, attr: &[f32], dout: &[f32], ddepth: &[f32]) -> Run {
    let attr_gpu = gpu.storage("attr", attr).unwrap();
    let dout_gpu = gpu.storage("dout", dout).unwrap();
    let mut enc = gpu.encoder();
    let r = rasterize::rasterize_forward(gpu, &mut enc, &s.clip_gpu, &s.triangles_gpu, s.shape).unwrap();
    let out =
        interpolate::interpolate_forward(gpu, &mut enc, &attr_gpu, &s.triangles_gpu, &r.rast, s.shape, A)
            .unwrap();
    let g = interpolate::interpolate_backward(
        gpu,
        &mut enc,
        &attr_gpu,
        &s.triangles_gpu,
        &r.rast,
        &dout_gpu,
        s.shape,
        A,
        interpolate::ATTR_GRAD_SCALE,
    )
    .unwrap();
    gpu.submit(enc);
    // The depth channel's gradient joins the one interpolate produced, as a caller would.
    let mut drast: Vec<[f32; 4]> = gpu.read_blocking(&g.drast).unwrap();
    for (d, &z) in drast.iter_mut().zip(ddepth) {
        d[2] += z;
    }
    let drast_gpu = gpu.storage("drast", &drast).unwrap();
    let mut enc = gpu.encoder();
    let dclip = rasterize::rasterize_backward(
        gpu,
        &mut enc,
        &s.clip_gpu,
        &s.triangles_gpu,
        &r.rast,
        &drast_gpu,
        s.shape,
        rasterize::CLIP_GRAD_SCALE,
    )
    .unwrap();
    gpu.submit(enc);
    Run {
        out: gpu.read_blocking(&out).unwrap(),
        dattr: gpu.read_blocking(&g.dattributes).unwrap(),
        dclip: gpu.read_blocking(&dclip).unwrap(),
    }
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Checks the forward output (`backward` false) or the gradients (`backward` true).
fn check(name: &str, gpu: &Gpu, s: &Scene, rng: &mut Rng, backward: bool) {
    let attr = attributes(rng, s.shape.vertices as usize);
    let px = s.shape.pixels() as usize;
    let dout: Vec<f32> = (0..px * A as usize).map(|_| rng.range(-1.0, 1.0)).collect();
    let got = gpu_run(gpu, s, &attr, &dout, &vec![0.0; px]);
    let rast = reference::rasterize::rasterize_forward(&s.clip, &s.triangles, s.shape).unwrap();
    let out = reference::interpolate::interpolate_forward(&attr, &s.triangles, &rast, s.shape, A);
    let (dattr, drast) =
        reference::interpolate::interpolate_backward(&attr, &s.triangles, &rast, &dout, s.shape, A);
    let dclip = reference::rasterize::rasterize_backward(&s.clip, &s.triangles, &rast, &drast, s.shape);
    let e_out = max_diff(&got.out, &out);
    let e_attr = max_diff(&got.dattr, &dattr);
    let scale = dclip.iter().flatten().fold(0.0f32, |m, x| m.max(x.abs()));
    let e_clip = max_diff(got.dclip.as_flattened(), dclip.as_flattened());
    eprintln!("{name}: forward {e_out:e}, dattributes {e_attr:e}, dclip {e_clip:e} (max |dclip| {scale:e})");
    if backward {
        assert!(e_attr < 1e-3, "{name}: dattributes diff {e_attr}");
        assert!(e_clip <= 1e-3 * scale + 1e-2, "{name}: dclip diff {e_clip}");
    } else {
        assert!(e_out < 1e-4, "{name}: forward diff {e_out}");
    }
}

#[test]
fn interpolate_forward_matches_reference() {
    run_checks(false);
}

#[test]
fn interpolate_backward_matches_reference() {
    run_checks(true);
}

fn run_checks(backward: bool) {
    let gpu = common::gpu();
    let mut rng = Rng(1234);
    let rig = CameraRig::default();
    let mesh = random_mesh(&mut rng, 1500);
    check(
        "random",
        &gpu,
        &scene(&gpu, &mesh, &rig, 96, 64),
        &mut rng,
        backward,
    );
    for name in ["Fox.glb", "Duck/Duck.gltf"] {
        if let Some(mesh) = load(name) {
            check(
                name,
                &gpu,
                &scene(&gpu, &mesh, &rig, 128, 128),
                &mut rng,
                backward,
            );
        }
    }
    gpu.take_errors().unwrap();
}

#[test]
fn interpolate_backward_two_runs_identical() {
    let gpu = common::gpu();
    let mut rng = Rng(99);
    let mesh = random_mesh(&mut rng, 2000);
    let s = scene(&gpu, &mesh, &CameraRig::default(), 128, 128);
    let attr = attributes(&mut rng, s.shape.vertices as usize);
    let px = s.shape.pixels() as usize;
    let dout: Vec<f32> = (0..px * A as usize).map(|_| rng.range(-1.0, 1.0)).collect();
    let ddepth: Vec<f32> = (0..px).map(|_| rng.range(-1.0, 1.0)).collect();
    let a = gpu_run(&gpu, &s, &attr, &dout, &ddepth);
    let b = gpu_run(&gpu, &s, &attr, &dout, &ddepth);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.dattr), bits(&b.dattr));
    assert_eq!(bits(a.dclip.as_flattened()), bits(b.dclip.as_flattened()));
    assert_eq!(bits(&a.out), bits(&b.out));
    gpu.take_errors().unwrap();
}

/// The scalar loss sum(dout * interpolate) + sum(ddepth * z/w) from the CPU reference, in f64.
fn loss(clip: &[[f32; 4]], s: &Scene, attr: &[f32], dout: &[f32], ddepth: &[f32]) -> (f64, Vec<f32>) {
    let rast = reference::rasterize::rasterize_forward(clip, &s.triangles, s.shape).unwrap();
    let out = reference::interpolate::interpolate_forward(attr, &s.triangles, &rast, s.shape, A);
    let l = out
        .iter()
        .zip(dout)
        .map(|(o, g)| (*o as f64) * (*g as f64))
        .sum::<f64>()
        + rast
            .iter()
            .zip(ddepth)
            .map(|(r, g)| r[2] as f64 * *g as f64)
            .sum::<f64>();
    (l, rast.iter().map(|r| r[3]).collect())
}

#[test]
fn interpolate_backward_matches_finite_differences() {
    let gpu = common::gpu();
    let mut rng = Rng(2024);
    let mesh = random_mesh(&mut rng, 60);
    let s = scene(&gpu, &mesh, &CameraRig::orbit(2, 1.6, 45.0), 64, 64);
    let RasterShape { vertices, .. } = s.shape;
    let attr = attributes(&mut rng, vertices as usize);
    let px = s.shape.pixels() as usize;
    let dout: Vec<f32> = (0..px * A as usize).map(|_| rng.range(-1.0, 1.0)).collect();
    let ddepth: Vec<f32> = (0..px).map(|_| rng.range(-1.0, 1.0)).collect();
    let got = gpu_run(&gpu, &s, &attr, &dout, &ddepth);
    let (_, ids) = loss(&s.clip, &s, &attr, &dout, &ddepth);

    // Attributes: the loss is linear in them, so any step works.
    let mut worst = 0.0f64;
    let mut checked = 0;
    for _ in 0..60 {
        let k = (rng.next_f32() * attr.len() as f32) as usize % attr.len();
        let eps = 1e-2;
        let (mut p, mut m) = (attr.clone(), attr.clone());
        p[k] += eps;
        m[k] -= eps;
        let fd = (loss(&s.clip, &s, &p, &dout, &ddepth).0 - loss(&s.clip, &s, &m, &dout, &ddepth).0)
            / (2.0 * eps as f64);
        if fd.abs() < 1e-2 {
            continue;
        }
        worst = worst.max((got.dattr[k] as f64 - fd).abs() / fd.abs());
        checked += 1;
    }
    eprintln!("dattributes: {checked} probes, worst relative error {worst:e}");
    assert!(checked >= 10 && worst < 1e-2, "dattributes: worst {worst}");

    // Clip positions: probes where the step changes no pixel's triangle (away from coverage
    // and visibility discontinuities).
    let (mut worst, mut checked, mut tried) = (0.0f64, 0, 0);
    while checked < 24 && tried < 2000 {
        tried += 1;
        let slot = (rng.next_f32() * s.clip.len() as f32) as usize % s.clip.len();
        let j = (rng.next_f32() * 4.0) as usize % 4;
        let eps = 1e-3f32;
        let (mut p, mut m) = (s.clip.clone(), s.clip.clone());
        p[slot][j] += eps;
        m[slot][j] -= eps;
        let (lp, ip) = loss(&p, &s, &attr, &dout, &ddepth);
        let (lm, im) = loss(&m, &s, &attr, &dout, &ddepth);
        if ip != ids || im != ids {
            continue;
        }
        let fd = (lp - lm) / (2.0 * eps as f64);
        if fd.abs() < 0.25 {
            continue;
        }
        let g = got.dclip[slot][j] as f64;
        let rel = (g - fd).abs() / fd.abs();
        if rel > 1e-2 {
            eprintln!("probe {slot}.{j}: gpu {g} fd {fd}");
        }
        worst = worst.max(rel);
        checked += 1;
    }
    eprintln!("dclip: {checked} probes of {tried}, worst relative error {worst:e}");
    assert!(
        checked >= 12 && worst < 1e-2,
        "dclip: worst {worst} over {checked}"
    );
    gpu.take_errors().unwrap();
}
