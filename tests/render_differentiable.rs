//! The differentiable multi-view render (src/render/differentiable.rs), the composition the
//! joint stage calls: its gradients against finite differences of its own forward, bit-identical
//! reruns, and a texture recovered through it by Adam.

mod common;

use stylenet::mesh::{Image, Material, Mesh, Primitive, Sampler, Wrap};
use stylenet::optim::Adam;
use stylenet::render::bench::sphere;
use stylenet::render::camera::CameraRig;
use stylenet::render::differentiable::{DiffRenderer, Texture};

/// A sphere with planar UVs (no seam: u, v continuous everywhere) and one smooth periodic
/// texture, so the render is smooth in the positions away from silhouettes, which
/// antialiasing makes smooth too.
fn textured_sphere(faces: usize, texture_side: u32) -> (Mesh, Texture) {
    let (positions, triangles) = sphere(faces);
    let uvs = positions
        .iter()
        .map(|p| [0.5 + 0.5 * p[0], 0.5 - 0.5 * p[1]])
        .collect();
    let n = positions.len() as u32;
    let t = triangles.len() as u32;
    let mut mesh = Mesh {
        normals: positions.clone(),
        positions,
        uvs,
        has_uvs: true,
        triangles,
        primitives: vec![Primitive {
            name: "sphere".into(),
            first_vertex: 0,
            vertex_count: n,
            first_triangle: 0,
            triangle_count: t,
            material: 0,
        }],
        materials: vec![Material {
            base_color_factor: [0.9, 1.0, 0.8, 1.0],
            base_color_texture: Some((
                0,
                Sampler {
                    wrap_s: Wrap::Repeat,
                    wrap_t: Wrap::ClampToEdge,
                    ..Default::default()
                },
            )),
            ..Default::default()
        }],
        images: vec![Image {
            name: "tex".into(),
            width: texture_side,
            height: texture_side,
            rgba: vec![0; (texture_side * texture_side * 4) as usize],
        }],
        ..Default::default()
    };
    mesh.weld();
    let side = texture_side as usize;
    let rgba = (0..side * side)
        .flat_map(|i| {
            let (x, y) = ((i % side) as f32 / side as f32, (i / side) as f32 / side as f32);
            let a = (x * std::f32::consts::TAU * 2.0).sin() * 0.5 + 0.5;
            let b = (y * std::f32::consts::PI * 3.0).cos() * 0.5 + 0.5;
            [a, b, 0.5 * (a + b), 1.0]
        })
        .collect();
    (
        mesh,
        Texture {
            width: texture_side,
            height: texture_side,
            rgba,
        },
    )
}

fn rig() -> CameraRig {
    CameraRig {
        azimuths_deg: vec![20.0, 140.0],
        elevations_deg: vec![15.0, -10.0],
        ..CameraRig::orbit(1, 1.6, 45.0)
    }
}

/// loss = sum(w * rgba) over every pixel and channel.
fn weighted(rgba: &[[f32; 4]], w: &[[f32; 4]]) -> f64 {
    rgba.iter()
        .zip(w)
        .map(|(p, q)| (0..4).map(|k| p[k] as f64 * q[k] as f64).sum::<f64>())
        .sum()
}

#[test]
fn gradients_match_finite_differences_of_the_forward() {
    let gpu = common::gpu();
    let mut rng = common::Rng(77);
    let (mesh, tex) = textured_sphere(1200, 32);
    let r = DiffRenderer::new(&gpu, &mesh, &rig(), 64, 64).unwrap();
    let pixels = r.shape.pixels() as usize;
    // Smooth weights over the image (a linear ramp per channel), so the loss is smooth.
    let w: Vec<[f32; 4]> = (0..pixels)
        .map(|i| {
            let (x, y) = ((i % 64) as f32 / 64.0, ((i / 64) % 64) as f32 / 64.0);
            [x, y, 1.0 - x, 0.5 * (x + y)]
        })
        .collect();
    let forward = |pos: &[[f32; 3]], t: &Texture| {
        let (out, _) = pollster::block_on(r.forward(&gpu, pos, std::slice::from_ref(t))).unwrap();
        weighted(&out.rgba, &w)
    };
    let (out, tape) =
        pollster::block_on(r.forward(&gpu, &mesh.positions, std::slice::from_ref(&tex))).unwrap();
    assert!(
        out.coverage.iter().sum::<f32>() > 0.1 * pixels as f32,
        "the sphere fills the views"
    );
    let grads = pollster::block_on(r.backward(&gpu, &tape, &w)).unwrap();

    // Texels: the render is linear in them, so a central difference is exact up to rounding.
    let dir: Vec<f32> = (0..tex.rgba.len())
        .map(|i| if i % 4 == 3 { 0.0 } else { rng.range(-1.0, 1.0) })
        .collect();
    let h = 1e-2;
    let moved = |s: f32| Texture {
        rgba: tex.rgba.iter().zip(&dir).map(|(v, d)| v + s * d).collect(),
        ..tex.clone()
    };
    let fd = (forward(&mesh.positions, &moved(h)) - forward(&mesh.positions, &moved(-h))) / (2.0 * h as f64);
    let analytic: f64 = grads.dtextures[0]
        .iter()
        .zip(&dir)
        .map(|(g, d)| *g as f64 * *d as f64)
        .sum();
    let rel = (analytic - fd).abs() / fd.abs().max(1e-9);
    eprintln!("texels: analytic {analytic:.5}, finite difference {fd:.5}, relative error {rel:.2e}");
    assert!(rel < 1e-2, "texel gradient {analytic} vs finite difference {fd}");

    // Positions, through texture sampling: weights only on pixels whose 5x5 neighbourhood is
    // all surface, so the silhouettes (whose antialias gradient holds the rasterization fixed,
    // an approximation tested in tests/antialias.rs) take no part; inside, colour is continuous
    // in the positions and a central difference applies.
    let covered = |v: usize, x: i64, y: i64| {
        (0..64).contains(&x)
            && (0..64).contains(&y)
            && out.coverage[v * 4096 + y as usize * 64 + x as usize] > 0.0
    };
    let inner: Vec<[f32; 4]> = (0..pixels)
        .map(|i| {
            let (v, x, y) = (i / 4096, (i % 64) as i64, ((i / 64) % 64) as i64);
            let inside = (-2..=2).all(|dy| (-2..=2).all(|dx| covered(v, x + dx, y + dy)));
            if inside {
                [w[i][0], w[i][1], w[i][2], 0.0]
            } else {
                [0.0; 4]
            }
        })
        .collect();
    assert!(inner.iter().filter(|p| p[0] != 0.0 || p[1] != 0.0).count() > 500);
    let inner_grads = pollster::block_on(r.backward(&gpu, &tape, &inner)).unwrap();
    let inner_loss = |pos: &[[f32; 3]]| {
        let (o, _) = pollster::block_on(r.forward(&gpu, pos, std::slice::from_ref(&tex))).unwrap();
        weighted(&o.rgba, &inner)
    };
    // A smooth deformation: scale about the centre plus a shear.
    let deform = |s: f32| -> Vec<[f32; 3]> {
        mesh.positions
            .iter()
            .map(|p| [p[0] * (1.0 + s), p[1] + s * 0.5 * p[0], p[2] * (1.0 - 0.5 * s)])
            .collect()
    };
    let dpos: Vec<[f32; 3]> = mesh
        .positions
        .iter()
        .map(|p| [p[0], 0.5 * p[0], -0.5 * p[2]])
        .collect();
    let along = |g: &[[f32; 3]]| -> f64 {
        g.iter()
            .zip(&dpos)
            .map(|(g, d)| (0..3).map(|k| g[k] as f64 * d[k] as f64).sum::<f64>())
            .sum()
    };
    let analytic = along(&inner_grads.dpositions);
    let h = 2e-3;
    let fd = (inner_loss(&deform(h)) - inner_loss(&deform(-h))) / (2.0 * h as f64);
    let rel = (analytic - fd).abs() / fd.abs().max(1e-9);
    eprintln!("positions (texture path): analytic {analytic:.4}, finite difference {fd:.4}, relative error {rel:.2e}");
    assert!(
        rel < 0.05,
        "position gradient {analytic} vs finite difference {fd}"
    );
    // Through the silhouettes too: growing the sphere adds coverage, so the full gradient
    // along the deformation has the finite difference's sign (its size follows the antialias
    // approximation, not re-rasterization's pixel steps).
    let full = along(&grads.dpositions);
    let fd_full = (forward(&deform(1e-2), &tex) - forward(&deform(-1e-2), &tex)) / 2e-2;
    eprintln!(
        "positions (all paths): analytic {full:.2}, finite difference over re-rasterization {fd_full:.2}"
    );
    assert!(full > 0.0 && fd_full > 0.0);

    // Bit-identical reruns (fixed-point accumulation).
    let again = pollster::block_on(r.backward(&gpu, &tape, &w)).unwrap();
    assert_eq!(again.dtextures, grads.dtextures);
    assert_eq!(again.dpositions, grads.dpositions);
    // No gradient, no change.
    let zero = pollster::block_on(r.backward(&gpu, &tape, &vec![[0.0; 4]; pixels])).unwrap();
    assert!(zero.dpositions.iter().flatten().all(|&v| v == 0.0));
    // A NaN gradient is an error, not garbage.
    let mut bad = w.clone();
    bad[5][0] = f32::NAN;
    assert!(pollster::block_on(r.backward(&gpu, &tape, &bad)).is_err());
    gpu.take_errors().unwrap();
}

#[test]
fn a_texture_is_recovered_through_the_renderer_by_adam() {
    let gpu = common::gpu();
    let (mesh, truth) = textured_sphere(1200, 16);
    let r = DiffRenderer::new(&gpu, &mesh, &rig(), 64, 64).unwrap();
    let (target, _) =
        pollster::block_on(r.forward(&gpu, &mesh.positions, std::slice::from_ref(&truth))).unwrap();
    let mut tex = Texture {
        rgba: vec![0.5; truth.rgba.len()],
        ..truth.clone()
    };
    let mut adam = Adam::new(tex.rgba.len(), 0.05);
    let loss_and_grad = |tex: &Texture| {
        let (out, tape) =
            pollster::block_on(r.forward(&gpu, &mesh.positions, std::slice::from_ref(tex))).unwrap();
        let mut loss = 0.0f64;
        let d: Vec<[f32; 4]> = out
            .rgba
            .iter()
            .zip(&target.rgba)
            .map(|(o, t)| {
                let e = [0, 1, 2, 3].map(|k| o[k] - t[k]);
                loss += e.iter().map(|v| (*v as f64).powi(2)).sum::<f64>();
                e.map(|v| 2.0 * v)
            })
            .collect();
        let g = pollster::block_on(r.backward(&gpu, &tape, &d)).unwrap();
        (loss, g.dtextures.into_iter().next().unwrap())
    };
    let (first, _) = loss_and_grad(&tex);
    let mut last = first;
    for _ in 0..80 {
        let (loss, g) = loss_and_grad(&tex);
        last = loss;
        adam.step(&mut tex.rgba, &g).unwrap();
    }
    eprintln!("texture through the renderer: loss {first:.3e} -> {last:.3e}");
    assert!(last < first / 100.0, "loss {first:.3e} -> {last:.3e}");
    gpu.take_errors().unwrap();
}
