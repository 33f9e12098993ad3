//! Rasterize forward and backward against the CPU reference (identical triangle ids,
//! barycentrics within 1e-4), reproducibility, and coverage against wgpu's raster pipeline.

mod common;
mod raster_common;

use raster_common::{load, random_mesh, scene, scene_with_model, Rng, Scene};
use stylenet::gpu::Gpu;
use stylenet::reference;
use stylenet::render::bench::{read_ids_blocking, RasterPipeline};
use stylenet::render::camera::CameraRig;
use stylenet::render::rasterize;

fn gpu_forward(gpu: &Gpu, s: &Scene) -> Vec<[f32; 4]> {
    let mut enc = gpu.encoder();
    let r = rasterize::rasterize_forward(gpu, &mut enc, &s.clip_gpu, &s.triangles_gpu, s.shape).unwrap();
    gpu.submit(enc);
    gpu.read_blocking(&r.rast).unwrap()
}

/// Ids identical everywhere; u, v, z/w within 1e-4. Returns the covered pixel count.
fn check_forward(name: &str, gpu: &Gpu, s: &Scene) -> usize {
    let got = gpu_forward(gpu, s);
    let want = reference::rasterize::rasterize_forward(&s.clip, &s.triangles, s.shape).unwrap();
    assert_eq!(got.len(), want.len());
    let mut id_mismatch = 0;
    let mut max_diff = 0.0f32;
    let mut covered = 0;
    for (g, w) in got.iter().zip(&want) {
        if g[3] != w[3] {
            id_mismatch += 1;
            continue;
        }
        covered += (w[3] > 0.0) as usize;
        for k in 0..3 {
            max_diff = max_diff.max((g[k] - w[k]).abs());
        }
    }
    eprintln!(
        "{name}: {covered} covered pixels, {id_mismatch} id mismatches, max bary/depth diff {max_diff:e}"
    );
    assert_eq!(id_mismatch, 0, "{name}: triangle ids differ");
    assert!(max_diff < 1e-4, "{name}: barycentric diff {max_diff}");
    assert!(covered > 0, "{name}: nothing drawn");
    covered
}

#[test]
fn rasterize_forward_matches_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(0x9E3779B97F4A7C15);
    let rig = CameraRig::default();
    for (i, (count, w, h)) in [
        (300, 96, 80),
        (2000, 128, 128),
        (40, 33, 47),
        (4000, 160, 120),
        (4000, 128, 128),
    ]
    .into_iter()
    .enumerate()
    {
        let mesh = random_mesh(&mut rng, count);
        check_forward(&format!("random {i}"), &gpu, &scene(&gpu, &mesh, &rig, w, h));
    }
    for name in ["Fox.glb", "Duck/Duck.gltf"] {
        if let Some(mesh) = load(name) {
            check_forward(name, &gpu, &scene(&gpu, &mesh, &rig, 192, 160));
        }
    }
    gpu.take_errors().unwrap();
}

/// Triangles reaching behind the camera, past the near plane and out of the guard band are
/// culled the same way on both sides.
#[test]
fn rasterize_forward_culling_matches_reference() {
    let gpu = common::gpu();
    let mesh = random_mesh(&mut Rng(5), 3000);
    let s = scene_with_model(
        &gpu,
        &mesh,
        &CameraRig::default(),
        128,
        96,
        glam::Mat4::from_scale(glam::Vec3::splat(5.0)),
    );
    let culled = (0..s.shape.views as usize)
        .flat_map(|v| s.triangles.iter().map(move |t| (v, t)))
        .filter(|(v, t)| {
            t.iter().any(|&i| {
                let [x, y, z, w] = s.clip[v * s.shape.vertices as usize + i as usize];
                !(w > 0.0 && z >= 0.0 && z <= w && x.abs() <= 2.0 * w && y.abs() <= 2.0 * w)
            })
        })
        .count();
    eprintln!(
        "{culled} of {} view-triangles culled",
        s.shape.views * s.shape.triangles
    );
    assert!(culled > 1000, "the scene must exercise culling");
    check_forward("culling", &gpu, &s);
    gpu.take_errors().unwrap();
}

/// Every variant against the reference: identical ids, barycentrics within 1e-4, and
/// identical bits between the variants. The scenes cover sides that are not multiples of the
/// tile, big triangles over many tiles (the large lists), many small ones (the tile lists),
/// culling, and an empty image.
#[test]
fn rasterize_forward_variants_match_reference() {
    use rasterize::{RasterVariant, TILE};
    // A box over more tiles than this counts as big (it puts one entry in each).
    const BIG: f32 = 16.0;
    let gpu = common::gpu();
    let mut rng = Rng(0xB1A5);
    let rig = CameraRig::default();
    let mut scenes = vec![
        (
            "random 300 at 61x45",
            scene(&gpu, &random_mesh(&mut rng, 300), &rig, 61, 45),
        ),
        (
            "random 4000 at 200x136",
            scene(&gpu, &random_mesh(&mut rng, 4000), &rig, 200, 136),
        ),
        (
            "random 20 at 1x9",
            scene(&gpu, &random_mesh(&mut rng, 20), &rig, 1, 9),
        ),
        (
            "random 3000 scaled x5 (culling, big triangles)",
            scene_with_model(
                &gpu,
                &random_mesh(&mut rng, 3000),
                &rig,
                128,
                96,
                glam::Mat4::from_scale(glam::Vec3::splat(5.0)),
            ),
        ),
    ];
    if let Some(mesh) = load("Fox.glb") {
        scenes.push(("Fox at 256x256", scene(&gpu, &mesh, &rig, 256, 256)));
    }
    // Every 7th triangle with an index past the vertices: culled by every variant, as by the
    // reference (the binned bin pass gives such triangles zero corners).
    let mut bad = scene(&gpu, &random_mesh(&mut rng, 300), &rig, 61, 45);
    let n = bad.shape.vertices;
    for (i, t) in bad.triangles.iter_mut().enumerate().filter(|(i, _)| i % 7 == 0) {
        t[i % 3] = n + i as u32;
    }
    bad.triangles_gpu = gpu.storage("triangles", &bad.triangles).unwrap();
    scenes.push(("random 300 with out-of-range indices at 61x45", bad));
    let mut large_per_scene = Vec::new();
    for (name, s) in &scenes {
        // How many view-triangles take the large-list path, so the scenes are seen to use both.
        let large = (0..s.shape.views as usize)
            .flat_map(|v| s.triangles.iter().map(move |t| (v, t)))
            .filter(|(_, t)| t.iter().all(|&i| i < s.shape.vertices))
            .filter(|(v, t)| {
                let c = t.map(|i| s.clip[v * s.shape.vertices as usize + i as usize]);
                let px: Vec<[f32; 2]> = c
                    .iter()
                    .map(|c| {
                        [
                            (c[0] / c[3] + 1.0) * 0.5 * s.shape.width as f32,
                            (1.0 - c[1] / c[3]) * 0.5 * s.shape.height as f32,
                        ]
                    })
                    .collect();
                let span = |k: usize| {
                    let lo = px.iter().map(|p| p[k]).fold(f32::MAX, f32::min).max(0.0);
                    let hi = px.iter().map(|p| p[k]).fold(f32::MIN, f32::max);
                    ((hi - lo) / TILE as f32).max(0.0) + 1.0
                };
                c.iter().all(|c| c[3] > 0.0) && span(0) * span(1) > BIG
            })
            .count();
        eprintln!("{name}: about {large} view-triangles over {BIG} tiles");
        large_per_scene.push(large);
        let want = reference::rasterize::rasterize_forward(&s.clip, &s.triangles, s.shape).unwrap();
        let mut outputs = Vec::new();
        for variant in RasterVariant::ALL {
            let mut enc = gpu.encoder();
            let r = rasterize::rasterize_forward_variant(
                &gpu,
                &mut enc,
                &s.clip_gpu,
                &s.triangles_gpu,
                s.shape,
                variant,
            )
            .unwrap();
            gpu.submit(enc);
            let got: Vec<[f32; 4]> = gpu.read_blocking(&r.rast).unwrap();
            let ids = got.iter().zip(&want).filter(|(g, w)| g[3] != w[3]).count();
            let diff = got
                .iter()
                .zip(&want)
                .filter(|(g, w)| g[3] == w[3])
                .flat_map(|(g, w)| (0..3).map(move |k| (g[k] - w[k]).abs()))
                .fold(0.0f32, f32::max);
            let covered = want.iter().filter(|w| w[3] > 0.0).count();
            eprintln!("{name} {variant:?}: {covered} covered, {ids} id mismatches, max diff {diff:e}");
            assert_eq!(ids, 0, "{name} {variant:?}: triangle ids differ");
            assert!(diff < 1e-4, "{name} {variant:?}: barycentric diff {diff}");
            outputs.push(got);
        }
        assert!(
            outputs[0]
                .iter()
                .flatten()
                .zip(outputs[1].iter().flatten())
                .all(|(a, b)| a.to_bits() == b.to_bits()),
            "{name}: variants differ"
        );
    }
    // Scenes of small triangles only and of many big ones.
    assert!(large_per_scene.contains(&0));
    assert!(large_per_scene.iter().any(|&n| n > 1000));
    gpu.take_errors().unwrap();
}

/// Tile lists far too small for the scene: the triangles that do not fit spill to the per-view
/// lists every tile walks, and the output is still the reference's, bit for bit the same as
/// with the default capacity.
#[test]
fn rasterize_forward_binned_spill_matches_reference() {
    use rasterize::RasterVariant;
    let gpu = common::gpu();
    let s = scene(
        &gpu,
        &random_mesh(&mut Rng(21), 3000),
        &CameraRig::default(),
        120,
        88,
    );
    let want = reference::rasterize::rasterize_forward(&s.clip, &s.triangles, s.shape).unwrap();
    for variant in [RasterVariant::BinnedPixels, RasterVariant::BinnedColumns] {
        let mut outputs = Vec::new();
        for capacity in [None, Some(1000), Some(1)] {
            let raster = rasterize::Raster::with_entry_capacity(&gpu, s.shape, variant, capacity).unwrap();
            let mut enc = gpu.encoder();
            rasterize::rasterize_forward_into(&gpu, &mut enc, &s.clip_gpu, &s.triangles_gpu, &raster)
                .unwrap();
            gpu.submit(enc);
            let got: Vec<[f32; 4]> = gpu.read_blocking(&raster.rast).unwrap();
            let ids = got.iter().zip(&want).filter(|(g, w)| g[3] != w[3]).count();
            eprintln!("{variant:?} capacity {capacity:?}: {ids} id mismatches");
            assert_eq!(ids, 0, "{variant:?} capacity {capacity:?}");
            outputs.push(got);
        }
        for o in &outputs[1..] {
            assert!(o
                .iter()
                .flatten()
                .zip(outputs[0].iter().flatten())
                .all(|(a, b)| a.to_bits() == b.to_bits()));
        }
    }
    assert!(want.iter().filter(|w| w[3] > 0.0).count() > 1000);
    gpu.take_errors().unwrap();
}

/// Later calls into the same buffers (the bins are cleared and rebuilt) give the same output,
/// also after a call that drew a different scene of the same shape.
#[test]
fn rasterize_forward_into_reuses_bins() {
    let gpu = common::gpu();
    let rig = CameraRig::default();
    let a = scene(&gpu, &random_mesh(&mut Rng(11), 2000), &rig, 96, 72);
    let b = scene(&gpu, &random_mesh(&mut Rng(12), 2000), &rig, 96, 72);
    assert_eq!(a.shape, b.shape);
    let raster =
        rasterize::Raster::with_variant(&gpu, a.shape, rasterize::RasterVariant::BinnedPixels).unwrap();
    let mut runs = Vec::new();
    for s in [&a, &b, &a] {
        let mut enc = gpu.encoder();
        rasterize::rasterize_forward_into(&gpu, &mut enc, &s.clip_gpu, &s.triangles_gpu, &raster).unwrap();
        gpu.submit(enc);
        runs.push(gpu.read_blocking::<[f32; 4]>(&raster.rast).unwrap());
    }
    let want = reference::rasterize::rasterize_forward(&a.clip, &a.triangles, a.shape).unwrap();
    assert!(runs[0].iter().zip(&want).all(|(g, w)| g[3] == w[3]));
    assert!(
        runs[1].iter().zip(&runs[0]).any(|(g, w)| g[3] != w[3]),
        "the scenes must differ"
    );
    assert!(runs[2]
        .iter()
        .flatten()
        .zip(runs[0].iter().flatten())
        .all(|(x, y)| x.to_bits() == y.to_bits()));
    gpu.take_errors().unwrap();
}

/// naga validates both raster kernels (no subgroup operations) and their workgroup sizes.
#[test]
fn rasterize_kernels_validate() {
    for k in [&rasterize::RASTERIZE, &rasterize::RASTERIZE_BINNED] {
        let module = common::checked_module(k, false);
        assert!(module.entry_points.len() >= 4, "{}", k.name);
    }
}

#[test]
fn kernels_declare_their_workgroup_size() {
    use stylenet::render::{camera, fixed_point, interpolate};
    for k in [
        &rasterize::RASTERIZE,
        &rasterize::RASTERIZE_BINNED,
        &interpolate::INTERPOLATE,
        &camera::CAMERA,
        &fixed_point::FIXED_POINT,
    ] {
        let sizes: Vec<&str> = k
            .source
            .split("@workgroup_size(")
            .skip(1)
            .map(|r| &r[..r.find(')').unwrap()])
            .collect();
        assert!(!sizes.is_empty(), "{}", k.name);
        for size in sizes {
            assert_eq!(
                size.trim().parse::<u32>().ok(),
                Some(k.workgroup_size),
                "{}",
                k.name
            );
        }
    }
}

#[test]
fn rasterize_forward_two_runs_identical() {
    let gpu = common::gpu();
    let mesh = random_mesh(&mut Rng(7), 3000);
    let s = scene(&gpu, &mesh, &CameraRig::default(), 128, 128);
    let a = gpu_forward(&gpu, &s);
    let b = gpu_forward(&gpu, &s);
    assert!(a
        .iter()
        .flatten()
        .zip(b.iter().flatten())
        .all(|(x, y)| x.to_bits() == y.to_bits()));
    gpu.take_errors().unwrap();
}

#[test]
fn rasterize_backward_matches_reference() {
    let gpu = common::gpu();
    let mut rng = Rng(42);
    let mesh = random_mesh(&mut rng, 500);
    let s = scene(&gpu, &mesh, &CameraRig::orbit(3, 1.6, 45.0), 64, 64);
    let rast = reference::rasterize::rasterize_forward(&s.clip, &s.triangles, s.shape).unwrap();
    let drast: Vec<[f32; 4]> = (0..rast.len())
        .map(|_| {
            [
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                rng.range(-1.0, 1.0),
                0.0,
            ]
        })
        .collect();
    let want = reference::rasterize::rasterize_backward(&s.clip, &s.triangles, &rast, &drast, s.shape);
    let run = || -> Vec<[f32; 4]> {
        let rast_gpu = gpu.storage("rast", &rast).unwrap();
        let drast_gpu = gpu.storage("drast", &drast).unwrap();
        let mut enc = gpu.encoder();
        let d = rasterize::rasterize_backward(
            &gpu,
            &mut enc,
            &s.clip_gpu,
            &s.triangles_gpu,
            &rast_gpu,
            &drast_gpu,
            s.shape,
            rasterize::CLIP_GRAD_SCALE,
        )
        .unwrap();
        gpu.submit(enc);
        gpu.read_blocking(&d).unwrap()
    };
    let got = run();
    let scale = want.iter().flatten().fold(0.0f32, |m, x| m.max(x.abs()));
    let err = got
        .iter()
        .flatten()
        .zip(want.iter().flatten())
        .map(|(g, w)| (g - w).abs())
        .fold(0.0f32, f32::max);
    eprintln!("rasterize backward: max |d| {scale:e}, max diff {err:e}");
    assert!(scale > 0.0);
    assert!(err <= 1e-3 * scale + 1e-2, "max diff {err} (scale {scale})");
    let again = run();
    assert!(got
        .iter()
        .flatten()
        .zip(again.iter().flatten())
        .all(|(a, b)| a.to_bits() == b.to_bits()));
    gpu.take_errors().unwrap();
}

#[test]
fn rasterize_coverage_matches_raster_pipeline() {
    let gpu = common::gpu();
    let pipeline = RasterPipeline::new(&gpu);
    for name in ["Fox.glb", "Duck/Duck.gltf"] {
        let Some(mesh) = load(name) else { continue };
        let s = scene(&gpu, &mesh, &CameraRig::default(), 256, 256);
        let ours = gpu_forward(&gpu, &s);
        let targets = pipeline.targets(&gpu, s.shape).unwrap();
        let mut enc = gpu.encoder();
        pipeline.draw(&gpu, &mut enc, &s.clip_gpu, &s.triangles_gpu, &targets);
        gpu.submit(enc);
        let theirs = read_ids_blocking(&gpu, &targets).unwrap();
        let (mut inter, mut union, mut same_id) = (0usize, 0usize, 0usize);
        for (o, &t) in ours.iter().zip(&theirs) {
            let (a, b) = (o[3] > 0.0, t > 0);
            inter += (a && b) as usize;
            union += (a || b) as usize;
            same_id += (a && b && o[3] as u32 == t) as usize;
        }
        let iou = inter as f64 / union.max(1) as f64;
        eprintln!(
            "{name}: coverage IoU {iou:.5} ({inter}/{union}), same id on {:.4} of the overlap",
            same_id as f64 / inter.max(1) as f64
        );
        assert!(iou >= 0.995, "{name}: IoU {iou}");
    }
    gpu.take_errors().unwrap();
}

/// Not a correctness test: prints the benchmark figures (`cargo test --release --test
/// rasterize print_bench -- --ignored --nocapture`) until `stylenet bench` prints them.
#[test]
#[ignore]
fn print_bench() {
    let gpu = common::gpu();
    for (name, value) in stylenet::render::bench::bench_raster(&gpu) {
        println!("{name}: {value:.2}");
    }
    gpu.take_errors().unwrap();
}
