//! Antialias forward and backward against the CPU reference, the position gradient against
//! finite differences of the reference, reproducibility, and the welded edge adjacency.

mod common;
mod raster_common;

use raster_common::{load, random_mesh, scene, Rng, Scene};
use stylenet::gpu::Gpu;
use stylenet::reference;
use stylenet::render::antialias::{self, AntialiasInputs, ANTIALIAS_GRAD_SCALE, NO_NEIGHBOR};
use stylenet::render::camera::CameraRig;
use stylenet::render::rasterize;
use stylenet::Mesh;

const C: u32 = 3;

struct Run {
    out: Vec<f32>,
    dcolor: Vec<f32>,
    dclip: Vec<[f32; 4]>,
}

fn gpu_run(gpu: &Gpu, s: &Scene, neighbors: &[[u32; 3]], color: &[f32], dout: &[f32]) -> Run {
    let color_gpu = gpu.storage("color", color).unwrap();
    let dout_gpu = gpu.storage("dout", dout).unwrap();
    let neighbors_gpu = gpu.storage("neighbors", neighbors).unwrap();
    let mut enc = gpu.encoder();
    let r = rasterize::rasterize_forward(gpu, &mut enc, &s.clip_gpu, &s.triangles_gpu, s.shape).unwrap();
    let inputs = AntialiasInputs {
        color: &color_gpu,
        rast: &r.rast,
        clip: &s.clip_gpu,
        triangles: &s.triangles_gpu,
        neighbors: &neighbors_gpu,
    };
    let out = antialias::antialias_forward(gpu, &mut enc, &inputs, s.shape, C).unwrap();
    let g = antialias::antialias_backward(
        gpu,
        &mut enc,
        &inputs,
        &dout_gpu,
        s.shape,
        C,
        ANTIALIAS_GRAD_SCALE,
    )
    .unwrap();
    gpu.submit(enc);
    Run {
        out: gpu.read_blocking(&out).unwrap(),
        dcolor: gpu.read_blocking(&g.dcolor).unwrap(),
        dclip: gpu.read_blocking(&g.dclip).unwrap(),
    }
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn welded_identity(mesh: &Mesh) -> Vec<u32> {
    (0..mesh.positions.len() as u32).collect()
}

fn random_pixels(rng: &mut Rng, s: &Scene) -> (Vec<f32>, Vec<f32>) {
    let n = s.shape.pixels() as usize * C as usize;
    let color = (0..n).map(|_| rng.range(0.0, 1.0)).collect();
    let dout = (0..n).map(|_| rng.range(-1.0, 1.0)).collect();
    (color, dout)
}

/// Forward (`backward` false) or gradients against the reference; returns blended pixels.
fn check(name: &str, gpu: &Gpu, s: &Scene, neighbors: &[[u32; 3]], rng: &mut Rng, backward: bool) {
    let (color, dout) = random_pixels(rng, s);
    let got = gpu_run(gpu, s, neighbors, &color, &dout);
    let rast = reference::rasterize::rasterize_forward(&s.clip, &s.triangles, s.shape).unwrap();
    let out =
        reference::antialias::antialias_forward(&color, &rast, &s.clip, &s.triangles, neighbors, s.shape, C);
    let blended = out.iter().zip(&color).filter(|(a, b)| a != b).count();
    let e_out = max_diff(&got.out, &out);
    let (dcolor, dclip) = reference::antialias::antialias_backward(
        &color,
        &rast,
        &s.clip,
        &s.triangles,
        neighbors,
        &dout,
        s.shape,
        C,
    );
    let e_dcolor = max_diff(&got.dcolor, &dcolor);
    let scale = dclip.iter().flatten().fold(0.0f32, |m, x| m.max(x.abs()));
    let e_dclip = max_diff(got.dclip.as_flattened(), dclip.as_flattened());
    eprintln!(
        "{name}: {blended} blended values, forward {e_out:e}, dcolor {e_dcolor:e}, dclip {e_dclip:e} (max {scale:e})"
    );
    if backward {
        assert!(e_dcolor < 1e-4, "{name}: dcolor {e_dcolor}");
        assert!(
            scale > 0.0 && e_dclip <= 1e-3 * scale + 1e-2,
            "{name}: dclip {e_dclip}"
        );
    } else {
        assert!(blended > 0, "{name}: no silhouette found");
        assert!(e_out < 1e-4, "{name}: forward {e_out}");
    }
}

fn run_checks(backward: bool) {
    let gpu = common::gpu();
    let mut rng = Rng(31);
    let rig = CameraRig::default();
    let mesh = random_mesh(&mut rng, 800);
    let s = scene(&gpu, &mesh, &rig, 96, 80);
    let nb = antialias::antialias_neighbors(&mesh.triangles, &welded_identity(&mesh));
    check("random", &gpu, &s, &nb, &mut rng, backward);
    for name in ["Fox.glb", "Duck/Duck.gltf"] {
        if let Some(mesh) = load(name) {
            let s = scene(&gpu, &mesh, &rig, 128, 128);
            let nb = antialias::antialias_neighbors(&mesh.triangles, &mesh.welded);
            check(name, &gpu, &s, &nb, &mut rng, backward);
        }
    }
    gpu.take_errors().unwrap();
}

#[test]
fn antialias_forward_matches_reference() {
    run_checks(false);
}

#[test]
fn antialias_backward_matches_reference() {
    run_checks(true);
}

#[test]
fn antialias_backward_two_runs_identical() {
    let gpu = common::gpu();
    let mut rng = Rng(5);
    let mesh = random_mesh(&mut rng, 2000);
    let s = scene(&gpu, &mesh, &CameraRig::default(), 128, 128);
    let nb = antialias::antialias_neighbors(&mesh.triangles, &welded_identity(&mesh));
    let (color, dout) = random_pixels(&mut rng, &s);
    let a = gpu_run(&gpu, &s, &nb, &color, &dout);
    let b = gpu_run(&gpu, &s, &nb, &color, &dout);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.out), bits(&b.out));
    assert_eq!(bits(&a.dcolor), bits(&b.dcolor));
    assert_eq!(bits(a.dclip.as_flattened()), bits(b.dclip.as_flattened()));
    gpu.take_errors().unwrap();
}

#[test]
fn antialias_backward_matches_finite_differences() {
    let gpu = common::gpu();
    let mut rng = Rng(17);
    let mesh = random_mesh(&mut rng, 40);
    let s = scene(&gpu, &mesh, &CameraRig::orbit(2, 1.6, 45.0), 64, 64);
    let nb = antialias::antialias_neighbors(&mesh.triangles, &welded_identity(&mesh));
    let (color, dout) = random_pixels(&mut rng, &s);
    let got = gpu_run(&gpu, &s, &nb, &color, &dout);
    // The colour is held fixed: only the silhouette positions move the output.
    // The loss, and what must not change for it to be smooth: ids and silhouette crossings.
    let loss = |clip: &[[f32; 4]]| -> (f64, (Vec<f32>, Vec<[usize; 5]>)) {
        let rast = reference::rasterize::rasterize_forward(clip, &s.triangles, s.shape).unwrap();
        let out = reference::antialias::antialias_forward(&color, &rast, clip, &s.triangles, &nb, s.shape, C);
        let l = out.iter().zip(&dout).map(|(o, g)| *o as f64 * *g as f64).sum();
        let crossings = reference::antialias::antialias_crossings(&rast, clip, &s.triangles, &nb, s.shape);
        (l, (rast.iter().map(|r| r[3]).collect(), crossings))
    };
    let (_, ids) = loss(&s.clip);
    let mut candidates: Vec<(usize, usize)> = (0..s.clip.len())
        .flat_map(|i| (0..4).map(move |j| (i, j)))
        .filter(|&(i, j)| got.dclip[i][j].abs() > 0.5)
        .collect();
    candidates.sort_by_key(|&(i, j)| (i * 7919 + j * 104729) % 10007);
    let (mut worst, mut checked) = (0.0f64, 0);
    for &(i, j) in candidates.iter().take(200) {
        let eps = 1e-3f32;
        let (mut p, mut m) = (s.clip.clone(), s.clip.clone());
        p[i][j] += eps;
        m[i][j] -= eps;
        let (lp, ip) = loss(&p);
        let (lm, im) = loss(&m);
        if ip != ids || im != ids {
            continue;
        }
        let fd = (lp - lm) / (2.0 * eps as f64);
        let g = got.dclip[i][j] as f64;
        let rel = (g - fd).abs() / fd.abs().max(1e-9);
        if rel > 1e-2 {
            eprintln!("probe {i}.{j}: gpu {g} fd {fd}");
        }
        worst = worst.max(rel);
        checked += 1;
        if checked == 30 {
            break;
        }
    }
    eprintln!(
        "antialias dclip: {checked} probes of {} candidates, worst relative error {worst:e}",
        candidates.len()
    );
    assert!(checked >= 10 && worst < 1e-2, "worst {worst} over {checked}");
    gpu.take_errors().unwrap();
}

#[test]
fn antialias_neighbors_follow_welded_ids() {
    // A quad split along its diagonal with the second triangle's corners duplicated (a seam):
    // the welded ids still join the diagonal, and every outer edge is a boundary.
    let triangles = [[0, 1, 2], [3, 4, 5]];
    let welded = [0, 1, 2, 0, 2, 6];
    let nb = antialias::antialias_neighbors(&triangles, &welded);
    assert_eq!(
        nb,
        vec![[NO_NEIGHBOR, NO_NEIGHBOR, 1], [0, NO_NEIGHBOR, NO_NEIGHBOR]]
    );
    // Without welding, the seam is a boundary.
    let nb = antialias::antialias_neighbors(&triangles, &[0, 1, 2, 3, 4, 5]);
    assert!(nb.iter().flatten().all(|&n| n == NO_NEIGHBOR));
}
