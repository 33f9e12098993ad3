//! End-to-end: the render ops' gradients are good enough to optimize with. A texture is
//! recovered from renders of it, and a small translation of a mesh from its antialiased
//! silhouettes. Plain (preconditioned) gradient descent here; Adam belongs in src/optim.rs.

mod common;
mod raster_common;

use glam::{Mat4, Vec3};
use raster_common::{scene_with_model, Rng};
use stylenet::mesh::Wrap;
use stylenet::render::antialias::{self, AntialiasInputs, ANTIALIAS_GRAD_SCALE};
use stylenet::render::bench::sphere;
use stylenet::render::camera::{self, CameraRig};
use stylenet::render::interpolate;
use stylenet::render::rasterize::{self, RasterShape};
use stylenet::render::texture::{self, TextureShape, TEXTURE_GRAD_SCALE};
use stylenet::Mesh;

fn front_rig(views: &[(f32, f32)]) -> CameraRig {
    CameraRig {
        azimuths_deg: views.iter().map(|v| v.0).collect(),
        elevations_deg: views.iter().map(|v| v.1).collect(),
        ..CameraRig::orbit(1, 1.6, 45.0)
    }
}

#[test]
fn texture_is_recovered_from_renders() {
    let gpu = common::gpu();
    let mut rng = Rng(404);
    // A unit quad facing +Z with glTF UVs (origin top-left), seen head-on.
    let quad = Mesh {
        positions: vec![
            [-0.5, -0.5, 0.0],
            [0.5, -0.5, 0.0],
            [0.5, 0.5, 0.0],
            [-0.5, 0.5, 0.0],
        ],
        triangles: vec![[0, 1, 2], [0, 2, 3]],
        ..Default::default()
    };
    let uv_attr: Vec<f32> = quad
        .positions
        .iter()
        .flat_map(|p| [p[0] + 0.5, 0.5 - p[1]])
        .collect();
    let s = scene_with_model(
        &gpu,
        &quad,
        &front_rig(&[(0.0, 0.0), (30.0, 20.0)]),
        96,
        96,
        Mat4::IDENTITY,
    );
    let ts = TextureShape {
        pixels: s.shape.pixels() as u32,
        width: 16,
        height: 16,
        channels: 4,
        wrap_s: Wrap::ClampToEdge,
        wrap_t: Wrap::ClampToEdge,
    };
    let truth: Vec<f32> = (0..16 * 16 * 4).map(|_| rng.range(0.0, 1.0)).collect();
    let mut enc = gpu.encoder();
    let r = rasterize::rasterize_forward(&gpu, &mut enc, &s.clip_gpu, &s.triangles_gpu, s.shape).unwrap();
    let uv_gpu = gpu.storage("uv attributes", &uv_attr).unwrap();
    let uv = interpolate::interpolate_forward(&gpu, &mut enc, &uv_gpu, &s.triangles_gpu, &r.rast, s.shape, 2)
        .unwrap();
    gpu.submit(enc);
    let rast: Vec<[f32; 4]> = gpu.read_blocking(&r.rast).unwrap();
    let mask: Vec<f32> = rast.iter().flat_map(|p| [(p[3] > 0.0) as u8 as f32; 4]).collect();
    let render = |tex: &[f32]| -> Vec<f32> {
        let tex_gpu = gpu.storage("texture", tex).unwrap();
        let mut enc = gpu.encoder();
        let out = texture::texture_forward(&gpu, &mut enc, &tex_gpu, &uv, ts).unwrap();
        gpu.submit(enc);
        gpu.read_blocking(&out).unwrap()
    };
    let texel_grad = |tex: &[f32], dout: &[f32]| -> Vec<f32> {
        let tex_gpu = gpu.storage("texture", tex).unwrap();
        let dout_gpu = gpu.storage("dout", dout).unwrap();
        let mut enc = gpu.encoder();
        let g = texture::texture_backward(&gpu, &mut enc, &tex_gpu, &uv, &dout_gpu, ts, TEXTURE_GRAD_SCALE)
            .unwrap();
        gpu.submit(enc);
        gpu.read_blocking(&g.dtexture).unwrap()
    };
    let target = render(&truth);
    // Jacobi preconditioner: each texel's total bilinear weight (the Hessian's row sums / 2),
    // which makes the step safe for this quadratic loss.
    let weight = texel_grad(&truth, &mask);
    let mut tex = vec![0.5f32; truth.len()];
    let loss_of = |out: &[f32]| -> f64 {
        out.iter()
            .zip(&target)
            .zip(&mask)
            .map(|((o, t), m)| ((o - t) * m) as f64)
            .map(|d| d * d)
            .sum()
    };
    let first = loss_of(&render(&tex));
    let mut last = first;
    for step in 0..200 {
        let out = render(&tex);
        last = loss_of(&out);
        if last < first / 1000.0 {
            eprintln!("texture: loss {first:.4e} -> {last:.4e} after {step} steps");
            break;
        }
        let dout: Vec<f32> = out
            .iter()
            .zip(&target)
            .zip(&mask)
            .map(|((o, t), m)| 2.0 * (o - t) * m)
            .collect();
        let g = texel_grad(&tex, &dout);
        for ((t, g), w) in tex.iter_mut().zip(&g).zip(&weight) {
            if *w > 1e-3 {
                *t -= g / (2.0 * w);
            }
        }
    }
    assert!(
        last < first / 100.0,
        "texture loss only {first:.4e} -> {last:.4e}"
    );
    gpu.take_errors().unwrap();
}

#[test]
fn translation_is_recovered_from_silhouettes() {
    let gpu = common::gpu();
    let (positions, triangles) = sphere(2000);
    let mut mesh = Mesh {
        positions,
        triangles,
        ..Default::default()
    };
    mesh.weld();
    let neighbors = antialias::antialias_neighbors(&mesh.triangles, &mesh.welded);
    let rig = front_rig(&[(0.0, 0.0), (90.0, 0.0), (0.0, 60.0)]);
    let mats = rig.view_projections(Mat4::IDENTITY);
    let (w, h) = (96u32, 96u32);
    let shape = RasterShape {
        views: mats.len() as u32,
        vertices: mesh.positions.len() as u32,
        triangles: mesh.triangles.len() as u32,
        width: w,
        height: h,
    };
    let triangles_gpu = gpu.storage("triangles", &mesh.triangles).unwrap();
    let neighbors_gpu = gpu.storage("neighbors", &neighbors).unwrap();
    let matrices_gpu = gpu.storage("matrices", &camera::matrices_f32(&mats)).unwrap();
    let ones = gpu.storage("ones", &vec![1.0f32; mesh.positions.len()]).unwrap();
    let count = shape.pixels() as usize;
    // The antialiased silhouette of the sphere moved by `t`, and (when `dout` is given) the
    // gradient of sum(dout * silhouette) with respect to t.
    let render = |t: Vec3, dout: Option<&[f32]>| -> (Vec<f32>, Vec3) {
        let moved: Vec<[f32; 3]> = mesh
            .positions
            .iter()
            .map(|p| (Vec3::from(*p) + t).to_array())
            .collect();
        let positions_gpu = gpu.storage("positions", &moved).unwrap();
        let clip = gpu
            .storage_zeroed("clip", shape.views as u64 * shape.vertices as u64 * 16)
            .unwrap();
        let mut enc = gpu.encoder();
        camera::transform_forward(
            &gpu,
            &mut enc,
            &matrices_gpu,
            &positions_gpu,
            &clip,
            shape.views,
            shape.vertices,
        )
        .unwrap();
        let r = rasterize::rasterize_forward(&gpu, &mut enc, &clip, &triangles_gpu, shape).unwrap();
        // A constant attribute of 1 interpolates to the coverage mask.
        let mask = interpolate::interpolate_forward(&gpu, &mut enc, &ones, &triangles_gpu, &r.rast, shape, 1)
            .unwrap();
        let inputs = AntialiasInputs {
            color: &mask,
            rast: &r.rast,
            clip: &clip,
            triangles: &triangles_gpu,
            neighbors: &neighbors_gpu,
        };
        let out = antialias::antialias_forward(&gpu, &mut enc, &inputs, shape, 1).unwrap();
        let mut grad = Vec3::ZERO;
        if let Some(dout) = dout {
            let dout_gpu = gpu.storage("dout", dout).unwrap();
            let g = antialias::antialias_backward(
                &gpu,
                &mut enc,
                &inputs,
                &dout_gpu,
                shape,
                1,
                ANTIALIAS_GRAD_SCALE,
            )
            .unwrap();
            let dpos = gpu
                .storage_zeroed("dpositions", shape.vertices as u64 * 12)
                .unwrap();
            camera::transform_backward(
                &gpu,
                &mut enc,
                &matrices_gpu,
                &g.dclip,
                &dpos,
                shape.views,
                shape.vertices,
            )
            .unwrap();
            gpu.submit(enc);
            let d: Vec<[f32; 3]> = gpu.read_blocking(&dpos).unwrap();
            grad = d.iter().map(|v| Vec3::from(*v)).sum();
            enc = gpu.encoder();
        }
        gpu.submit(enc);
        let out: Vec<f32> = gpu.read_blocking(&out).unwrap();
        assert_eq!(out.len(), count);
        (out, grad)
    };
    let truth = Vec3::new(0.06, -0.04, 0.03);
    let (target, _) = render(truth, None);
    let mut t = Vec3::ZERO;
    let loss_of = |out: &[f32]| -> f64 {
        out.iter()
            .zip(&target)
            .map(|(o, g)| ((o - g) as f64).powi(2))
            .sum()
    };
    let mut lr = 2e-6f32;
    let (first_out, _) = render(t, None);
    let first = loss_of(&first_out);
    let mut loss = first;
    for step in 0..150 {
        let (out, _) = render(t, None);
        let dout: Vec<f32> = out.iter().zip(&target).map(|(o, g)| 2.0 * (o - g)).collect();
        let (_, grad) = render(t, Some(&dout));
        let candidate = t - lr * grad;
        let next = loss_of(&render(candidate, None).0);
        // Backtracking: accept steps that lower the loss, halve the rate otherwise.
        if next < loss {
            t = candidate;
            loss = next;
            lr *= 1.2;
        } else {
            lr *= 0.5;
        }
        if (t - truth).length() < 0.004 {
            eprintln!("translation: {step} steps");
            break;
        }
    }
    eprintln!("translation: recovered {t:?} (truth {truth:?}), loss {first:.3e} -> {loss:.3e}");
    assert!(
        (t - truth).length() < 0.1 * truth.length(),
        "recovered {t:?}, truth {truth:?}"
    );
    gpu.take_errors().unwrap();
}
