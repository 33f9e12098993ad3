//! Area-weighted surface sampling on lavapipe against the CPU reference (`reference::sample`).
//! No adapter is a failure, never a skip.

mod common;

use common::{gpu, Rng};
use stylenet::geometry::sample::{
    self, max_contribution, read_samples, sample_surface, sample_surface_backward, GpuSurface,
    SurfaceSampleData,
};
use stylenet::gpu::Gpu;
use stylenet::reference::sample as reference;
use stylenet::Mesh;

/// A triangle soup in [-1, 1]^3 with about one triangle in 8 degenerate: repeated indices, or
/// vertices that are exact copies of one position. Normals lie in the +z hemisphere (so
/// interpolating them never cancels), except one vertex in 16 with a zero normal, which sends
/// triangles made only of those to the face-normal fallback. Returns the mesh and which
/// triangles have zero area.
fn random_mesh(rng: &mut Rng, vertices: u32, triangles: u32) -> (Mesh, Vec<bool>) {
    let mut mesh = Mesh::default();
    for _ in 0..vertices {
        mesh.positions
            .push([rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)]);
        let n = if rng.below(16) == 0 {
            [0.0; 3]
        } else {
            let v = glam::Vec3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(0.5, 1.0));
            v.normalize().into()
        };
        mesh.normals.push(n);
        mesh.uvs.push([rng.f32(), rng.f32()]);
    }
    let mut degenerate = Vec::new();
    for _ in 0..triangles {
        let a = rng.below(vertices);
        let kind = rng.below(16);
        let tri = match kind {
            0 => [a, a, rng.below(vertices)],
            1 => {
                // Three fresh vertices at one position: zero area without repeated indices.
                let p = mesh.positions[a as usize];
                let first = mesh.positions.len() as u32;
                for _ in 0..3 {
                    mesh.positions.push(p);
                    mesh.normals.push([0.0, 0.0, 1.0]);
                    mesh.uvs.push([rng.f32(), rng.f32()]);
                }
                [first, first + 1, first + 2]
            }
            _ => [a, rng.below(vertices), rng.below(vertices)],
        };
        mesh.triangles.push(tri);
    }
    for t in 0..mesh.triangles.len() {
        degenerate.push(!(mesh.triangle_area(t) > 0.0));
    }
    mesh.has_uvs = true;
    mesh.weld();
    (mesh, degenerate)
}

/// Largest |a - b| / max(|b|, 1): positions of the test meshes, unit normals and UVs are all
/// of unit scale, where "1e-5 relative" means 1e-5 of that scale.
fn max_rel_diff<const K: usize>(a: &[[f32; K]], b: &[[f32; K]]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .flat_map(|(x, y)| (0..K).map(move |k| (x[k] - y[k]).abs() / y[k].abs().max(1.0)))
        .fold(0.0, f32::max)
}

fn run_forward(gpu: &Gpu, mesh: &Mesh, count: u32, seed: u32) -> SurfaceSampleData {
    match sample::sample_mesh_blocking(gpu, mesh, count, seed) {
        Ok(d) => d,
        Err(e) => panic!("GPU sampling failed: {e}"),
    }
}

fn check_forward(name: &str, gpu: &Gpu, mesh: &Mesh, degenerate: Option<&[bool]>, count: u32, seed: u32) {
    let got = run_forward(gpu, mesh, count, seed);
    let want = reference::sample_surface(mesh, count, seed).expect("reference sampling");
    assert_eq!(got.triangle_ids.len(), count as usize);
    let mismatched = got
        .triangle_ids
        .iter()
        .zip(&want.triangle_ids)
        .filter(|(a, b)| a != b)
        .count();
    let d_bary = max_rel_diff(&got.barycentrics, &want.barycentrics);
    let d_points = max_rel_diff(&got.points, &want.points);
    let d_normals = max_rel_diff(&got.normals, &want.normals);
    let d_uvs = max_rel_diff(&got.uvs, &want.uvs);
    println!(
        "{name}: F={} S={count} triangle id mismatches {mismatched}, max rel diff bary {d_bary:e} \
         points {d_points:e} normals {d_normals:e} uvs {d_uvs:e}",
        mesh.triangle_count()
    );
    assert_eq!(mismatched, 0, "{name}: triangle ids differ");
    assert!(
        d_bary <= 1e-5 && d_points <= 1e-5 && d_normals <= 1e-5 && d_uvs <= 1e-5,
        "{name}"
    );
    if let Some(degenerate) = degenerate {
        let picked = got
            .triangle_ids
            .iter()
            .filter(|&&t| degenerate[t as usize])
            .count();
        assert_eq!(picked, 0, "{name}: degenerate triangles were sampled");
    }
    for n in &got.normals {
        let len = glam::Vec3::from(*n).length();
        assert!((len - 1.0).abs() < 1e-5, "{name}: normal {n:?} not unit");
    }
}

#[test]
fn sample_surface_forward_matches_reference() {
    let gpu = gpu();
    let mut rng = Rng(7);
    for (vertices, triangles, count) in [
        (3u32, 1u32, 1u32),
        (3, 1, 0),
        (4, 2, 257),
        (12, 7, 1000),
        (600, 1000, 10_000),
        (60_000, 100_000, 20_000),
    ] {
        let (mut mesh, _) = random_mesh(&mut rng, vertices, triangles);
        // One triangle with area is needed, or there is nothing to sample.
        mesh.triangles[0] = [0, 1, 2];
        let degenerate: Vec<bool> = (0..mesh.triangle_count())
            .map(|t| !(mesh.triangle_area(t) > 0.0))
            .collect();
        check_forward("random mesh", &gpu, &mesh, Some(&degenerate), count, vertices);
    }
    let (source, target) = stylenet::demo::demo_pair();
    check_forward("demo source", &gpu, &source, None, 16_384, 1);
    check_forward("demo target", &gpu, &target, None, 16_384, 2);
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn sample_surface_forward_2d_dispatch_matches_reference() {
    // Over 65,535 workgroups of 64: Gpu::dispatch splits the grid in 2D.
    let gpu = gpu();
    let (mesh, degenerate) = random_mesh(&mut Rng(11), 40, 60);
    check_forward(
        "2d dispatch",
        &gpu,
        &mesh,
        Some(&degenerate),
        65_535 * 64 + 1000,
        5,
    );
    gpu.take_errors().expect("wgpu errors");
}

/// Runs the GPU forward and backward; returns the GPU's samples and d_positions.
fn gpu_forward_backward(
    gpu: &Gpu,
    mesh: &Mesh,
    count: u32,
    seed: u32,
    d_points: &[[f32; 3]],
    d_positions_init: &[[f32; 3]],
) -> (SurfaceSampleData, Vec<[f32; 3]>) {
    let surface = GpuSurface::upload(gpu, mesh).expect("upload");
    let mut encoder = gpu.encoder();
    let samples = sample_surface(gpu, &mut encoder, &surface, count, seed).expect("forward");
    let d_points_buffer = gpu.storage("d_points", d_points).expect("d_points");
    let d_positions = gpu.storage("d_positions", d_positions_init).expect("d_positions");
    sample_surface_backward(
        gpu,
        &mut encoder,
        &surface,
        &samples,
        &d_points_buffer,
        &d_positions,
    )
    .expect("backward");
    gpu.submit(encoder);
    let data = pollster::block_on(read_samples(gpu, &samples)).expect("read samples");
    let mut d: Vec<[f32; 3]> = gpu.read_blocking(&d_positions).expect("read d_positions");
    d.truncate(mesh.vertex_count());
    (data, d)
}

fn bits(v: &[[f32; 3]]) -> Vec<u32> {
    v.iter().flatten().map(|x| x.to_bits()).collect()
}

#[test]
fn sample_surface_backward_matches_reference() {
    let gpu = gpu();
    let mut rng = Rng(3);
    for (vertices, triangles, count) in [
        (3u32, 1u32, 1u32),
        (3, 1, 0),
        (50, 80, 5000),
        (30_000, 50_000, 100_000),
    ] {
        let (mut mesh, _) = random_mesh(&mut rng, vertices, triangles);
        mesh.triangles[0] = [0, 1, 2];
        let d_points: Vec<[f32; 3]> = (0..count)
            .map(|_| [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1e-3, 1e-3)])
            .collect();
        let init: Vec<[f32; 3]> = (0..mesh.vertex_count())
            .map(|_| [rng.range(-1.0, 1.0), 0.0, 0.5])
            .collect();
        let (samples, got) = gpu_forward_backward(&gpu, &mesh, count, 9, &d_points, &init);
        // The reference gets the GPU's barycentrics (GPU sqrt is not correctly rounded), so
        // with exact fixed-point accumulation the two must agree bit for bit.
        let mut want = init.clone();
        reference::sample_surface_backward(&mesh, &samples, &d_points, &mut want)
            .expect("reference backward");
        let differing = bits(&got)
            .iter()
            .zip(bits(&want))
            .filter(|(a, b)| **a != *b)
            .count();
        println!(
            "backward F={triangles} S={count}: {differing} of {} values differ",
            3 * got.len()
        );
        for (g, w) in got.iter().flatten().zip(want.iter().flatten()) {
            if g.to_bits() != w.to_bits() {
                println!(
                    "  gpu {g:e} ref {w:e} ulps {}",
                    g.to_bits() as i64 - w.to_bits() as i64
                );
            }
        }
        assert_eq!(differing, 0);
        assert!(got.iter().flatten().all(|x| x.is_finite()));
    }
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn sample_surface_backward_overflow_gives_nan() {
    let gpu = gpu();
    let (mesh, _) = random_mesh(&mut Rng(5), 20, 30);
    let count = 100;
    let mut d_points = vec![[0.01f32, 0.0, 0.0]; count as usize];
    d_points[17] = [f32::NAN, 0.0, 0.0];
    d_points[40] = [0.0, 2.0 * max_contribution(count), 0.0];
    let init = vec![[0.0f32; 3]; mesh.vertex_count()];
    let (samples, got) = gpu_forward_backward(&gpu, &mesh, count, 1, &d_points, &init);
    let mut want = init.clone();
    reference::sample_surface_backward(&mesh, &samples, &d_points, &mut want).expect("reference backward");
    assert!(
        got.iter().flatten().all(|x| x.is_nan()),
        "GPU must flag the overflow with NaN"
    );
    assert_eq!(bits(&got), bits(&want));
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn sample_surface_reference_backward_matches_finite_differences() {
    // L = sum_s w_s . points_s with triangle ids and barycentrics held fixed (they are
    // piecewise constant in the positions: the gradient the backward defines).
    let mut rng = Rng(21);
    let (mesh, _) = random_mesh(&mut rng, 30, 40);
    let count = 300;
    let samples = reference::sample_surface(&mesh, count, 4).expect("reference forward");
    let w: Vec<[f32; 3]> = (0..count)
        .map(|_| [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)])
        .collect();
    let loss = |positions: &[[f32; 3]]| -> f64 {
        let points = reference::surface_points(
            positions,
            &mesh.triangles,
            &samples.triangle_ids,
            &samples.barycentrics,
        );
        points
            .iter()
            .zip(&w)
            .map(|(p, w)| (0..3).map(|c| p[c] as f64 * w[c] as f64).sum::<f64>())
            .sum()
    };
    let mut analytic = vec![[0.0f32; 3]; mesh.vertex_count()];
    reference::sample_surface_backward(&mesh, &samples, &w, &mut analytic).expect("reference backward");
    let eps = 1e-2f32;
    let mut worst = 0.0f64;
    for v in 0..mesh.vertex_count() {
        for c in 0..3 {
            let mut plus = mesh.positions.clone();
            plus[v][c] += eps;
            let mut minus = mesh.positions.clone();
            minus[v][c] -= eps;
            let fd = (loss(&plus) - loss(&minus)) / (plus[v][c] as f64 - minus[v][c] as f64);
            let an = analytic[v][c] as f64;
            let err = (fd - an).abs() / fd.abs().max(an.abs()).max(1e-2);
            worst = worst.max(err);
        }
    }
    println!("finite differences: worst relative error {worst:e}");
    assert!(worst < 1e-2);
}

#[test]
fn sample_surface_is_area_weighted() {
    // Ten triangles with areas 1, 2, 4, ..., 512 (times 0.5) and zero-area ones between them.
    let gpu = gpu();
    let mut mesh = Mesh::default();
    let mut areas = Vec::new();
    for i in 0..20u32 {
        let size = if i % 2 == 1 { 0.0 } else { (1u32 << (i / 2)) as f32 };
        let base = mesh.positions.len() as u32;
        let x = i as f32 * 100.0;
        mesh.positions
            .extend([[x, 0.0, 0.0], [x + size, 0.0, 0.0], [x, 1.0, 0.0]]);
        mesh.normals.extend([[0.0, 0.0, 1.0]; 3]);
        mesh.uvs.extend([[0.0; 2]; 3]);
        mesh.triangles.push([base, base + 1, base + 2]);
        areas.push(0.5 * size as f64);
    }
    let count = 200_000u32;
    let got = run_forward(&gpu, &mesh, count, 1234);
    let mut counts = vec![0u64; areas.len()];
    for &t in &got.triangle_ids {
        counts[t as usize] += 1;
    }
    let total: f64 = areas.iter().sum();
    let mut chi2 = 0.0;
    for (t, (&n, &a)) in counts.iter().zip(&areas).enumerate() {
        if a == 0.0 {
            assert_eq!(n, 0, "zero-area triangle {t} sampled");
            continue;
        }
        let expected = count as f64 * a / total;
        chi2 += (n as f64 - expected).powi(2) / expected;
    }
    // 9 degrees of freedom: P(chi2 > 40) is about 7e-6.
    println!("area weighting: counts {counts:?}, chi-square {chi2:.2} (9 dof)");
    assert!(chi2 < 40.0);
    // Uniform within each triangle: the mean barycentrics are 1/3 each.
    for k in 0..3 {
        let mean = got.barycentrics.iter().map(|b| b[k] as f64).sum::<f64>() / count as f64;
        assert!((mean - 1.0 / 3.0).abs() < 3e-3, "mean barycentric {k} = {mean}");
    }
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn sample_surface_runs_are_bit_identical() {
    let gpu = gpu();
    let mut rng = Rng(99);
    let (mesh, _) = random_mesh(&mut rng, 2000, 4000);
    let count = 50_000;
    let d_points: Vec<[f32; 3]> = (0..count)
        .map(|_| [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)])
        .collect();
    let init = vec![[0.0f32; 3]; mesh.vertex_count()];
    let (a, da) = gpu_forward_backward(&gpu, &mesh, count, 77, &d_points, &init);
    let (b, db) = gpu_forward_backward(&gpu, &mesh, count, 77, &d_points, &init);
    assert_eq!(a.triangle_ids, b.triangle_ids);
    assert_eq!(bits(&a.points), bits(&b.points));
    assert_eq!(bits(&a.normals), bits(&b.normals));
    assert_eq!(bits(&a.barycentrics), bits(&b.barycentrics));
    assert_eq!(bits(&da), bits(&db));
    let (c, _) = gpu_forward_backward(&gpu, &mesh, count, 78, &d_points, &init);
    assert_ne!(
        a.triangle_ids, c.triangle_ids,
        "another seed must give other samples"
    );
    gpu.take_errors().expect("wgpu errors");
}

#[test]
fn sample_surface_rejects_bad_input() {
    let gpu = gpu();
    let empty = Mesh::default();
    // Zero samples of an empty mesh are fine; any sample of it is an error that says why.
    assert!(run_forward(&gpu, &empty, 0, 0).points.is_empty());
    let err = sample::sample_mesh_blocking(&gpu, &empty, 1, 0).expect_err("no triangles");
    assert!(err.to_string().contains("without triangles"), "{err}");
    let mut flat = Mesh::default();
    flat.positions = vec![[0.0; 3]; 3];
    flat.normals = vec![[0.0; 3]; 3];
    flat.uvs = vec![[0.0; 2]; 3];
    flat.triangles = vec![[0, 1, 2]];
    let err = sample::sample_mesh_blocking(&gpu, &flat, 10, 0).expect_err("zero area");
    assert!(err.to_string().contains("surface area"), "{err}");
    flat.triangles = vec![[0, 1, 3]];
    let err = sample::sample_mesh_blocking(&gpu, &flat, 10, 0).expect_err("bad index");
    assert!(err.to_string().contains("indexes vertex 3"), "{err}");
    // 20M samples need 229 MiB of points: refused before anything is allocated.
    let (mesh, _) = random_mesh(&mut Rng(1), 10, 10);
    let err = sample::sample_mesh_blocking(&gpu, &mesh, 20_000_000, 0).expect_err("over the limit");
    assert!(err.to_string().contains("storage binding limit"), "{err}");
    gpu.take_errors().expect("wgpu errors");
}
