//! Texture forward and backward against the CPU reference for every wrap mode, against finite
//! differences of the reference (texels and UVs), reproducibility, and the Duck's own texture
//! sampled at its rasterized UVs.

mod common;
mod raster_common;

use raster_common::{load, scene, Rng};
use stylenet::gpu::Gpu;
use stylenet::mesh::Wrap;
use stylenet::reference;
use stylenet::render::camera::CameraRig;
use stylenet::render::texture::{self, TextureShape, TEXTURE_GRAD_SCALE};
use stylenet::render::{interpolate, rasterize};

const MODES: [Wrap; 3] = [Wrap::Repeat, Wrap::MirroredRepeat, Wrap::ClampToEdge];

fn shape(pixels: usize, wrap_s: Wrap, wrap_t: Wrap) -> TextureShape {
    TextureShape {
        pixels: pixels as u32,
        width: 13,
        height: 9,
        channels: 3,
        wrap_s,
        wrap_t,
    }
}

/// (out [P, C], dtexture, duv) from the GPU.
fn gpu_run(
    gpu: &Gpu,
    tex: &[f32],
    uv: &[[f32; 2]],
    dout: &[f32],
    s: TextureShape,
) -> (Vec<f32>, Vec<f32>, Vec<[f32; 2]>) {
    let tex_gpu = gpu.storage("texture", tex).unwrap();
    let uv_gpu = gpu.storage("uv", uv).unwrap();
    let dout_gpu = gpu.storage("dout", dout).unwrap();
    let mut enc = gpu.encoder();
    let out = texture::texture_forward(gpu, &mut enc, &tex_gpu, &uv_gpu, s).unwrap();
    let g = texture::texture_backward(gpu, &mut enc, &tex_gpu, &uv_gpu, &dout_gpu, s, TEXTURE_GRAD_SCALE)
        .unwrap();
    gpu.submit(enc);
    (
        gpu.read_blocking(&out).unwrap(),
        gpu.read_blocking(&g.dtexture).unwrap(),
        gpu.read_blocking(&g.duv).unwrap(),
    )
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn inputs(rng: &mut Rng, pixels: usize) -> (Vec<f32>, Vec<[f32; 2]>, Vec<f32>) {
    let tex = (0..13 * 9 * 3).map(|_| rng.range(0.0, 1.0)).collect();
    let uv = (0..pixels)
        .map(|_| [rng.range(-1.5, 2.5), rng.range(-1.5, 2.5)])
        .collect();
    let dout = (0..pixels * 3).map(|_| rng.range(-1.0, 1.0)).collect();
    (tex, uv, dout)
}

#[test]
fn texture_forward_matches_reference() {
    texture_checks(false);
}

#[test]
fn texture_backward_matches_reference() {
    texture_checks(true);
}

/// Every wrap-mode pair; the forward output (`backward` false) or the gradients.
fn texture_checks(backward: bool) {
    let gpu = common::gpu();
    let mut rng = Rng(77);
    for ws in MODES {
        for wt in MODES {
            let (tex, uv, dout) = inputs(&mut rng, 4000);
            let s = shape(uv.len(), ws, wt);
            let (out, dtex, duv) = gpu_run(&gpu, &tex, &uv, &dout, s);
            let want = reference::texture::texture_forward(&tex, &uv, s);
            let (want_dtex, want_duv) = reference::texture::texture_backward(&tex, &uv, &dout, s);
            let e = [
                max_diff(&out, &want),
                max_diff(&dtex, &want_dtex),
                max_diff(duv.as_flattened(), want_duv.as_flattened()),
            ];
            eprintln!(
                "{ws:?}/{wt:?}: forward {:e}, dtexture {:e}, duv {:e}",
                e[0], e[1], e[2]
            );
            if backward {
                assert!(e[1] < 1e-3 && e[2] < 1e-3, "{ws:?}/{wt:?}: {e:?}");
            } else {
                assert!(e[0] < 1e-5, "{ws:?}/{wt:?}: {e:?}");
            }
        }
    }
    gpu.take_errors().unwrap();
}

#[test]
fn texture_forward_variants_match_reference() {
    use stylenet::render::texture::TextureVariant;
    let gpu = common::gpu();
    let mut rng = Rng(8);
    let (w, h) = (17u32, 6u32);
    let tex: Vec<f32> = (0..w * h * 4).map(|_| rng.range(0.0, 1.0)).collect();
    // Near the unit square and far from it (the wrap arithmetic must stay exact).
    let uv: Vec<[f32; 2]> = (0..5000)
        .map(|i| {
            let r = if i % 2 == 0 { 2.0 } else { 4000.0 };
            [rng.range(-r, r), rng.range(-r, r)]
        })
        .collect();
    let tex_gpu = gpu.storage("texture", &tex).unwrap();
    let uv_gpu = gpu.storage("uv", &uv).unwrap();
    for ws in MODES {
        let s = TextureShape {
            pixels: uv.len() as u32,
            width: w,
            height: h,
            channels: 4,
            wrap_s: ws,
            wrap_t: Wrap::ClampToEdge,
        };
        let want = reference::texture::texture_forward(&tex, &uv, s);
        for variant in [TextureVariant::Scalar, TextureVariant::Rgba] {
            let mut enc = gpu.encoder();
            let out =
                texture::texture_forward_variant(&gpu, &mut enc, &tex_gpu, &uv_gpu, s, variant).unwrap();
            gpu.submit(enc);
            let got: Vec<f32> = gpu.read_blocking(&out).unwrap();
            let e = max_diff(&got, &want);
            assert!(e < 1e-5, "{variant:?} {ws:?}: {e}");
        }
    }
    let s3 = TextureShape {
        channels: 3,
        ..shape(10, Wrap::Repeat, Wrap::Repeat)
    };
    let mut enc = gpu.encoder();
    assert!(
        texture::texture_forward_variant(&gpu, &mut enc, &tex_gpu, &uv_gpu, s3, TextureVariant::Rgba)
            .is_err()
    );
    gpu.take_errors().unwrap();
}

#[test]
fn texture_backward_two_runs_identical() {
    let gpu = common::gpu();
    let (tex, uv, dout) = inputs(&mut Rng(3), 20000);
    let s = shape(uv.len(), Wrap::Repeat, Wrap::MirroredRepeat);
    let a = gpu_run(&gpu, &tex, &uv, &dout, s);
    let b = gpu_run(&gpu, &tex, &uv, &dout, s);
    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&a.1), bits(&b.1));
    assert_eq!(bits(a.2.as_flattened()), bits(b.2.as_flattened()));
    gpu.take_errors().unwrap();
}

#[test]
fn texture_backward_matches_finite_differences() {
    let gpu = common::gpu();
    let mut rng = Rng(11);
    for ws in MODES {
        let (tex, uv, dout) = inputs(&mut rng, 300);
        let s = shape(uv.len(), ws, Wrap::MirroredRepeat);
        let (_, dtex, duv) = gpu_run(&gpu, &tex, &uv, &dout, s);
        let loss = |tex: &[f32], uv: &[[f32; 2]]| -> f64 {
            let out = reference::texture::texture_forward(tex, uv, s);
            out.iter().zip(&dout).map(|(o, g)| *o as f64 * *g as f64).sum()
        };
        // Texels: the loss is linear in them.
        let mut worst = 0.0f64;
        let mut checked = 0;
        for _ in 0..40 {
            let k = (rng.next_f32() * tex.len() as f32) as usize % tex.len();
            let (mut p, mut m) = (tex.clone(), tex.clone());
            p[k] += 0.01;
            m[k] -= 0.01;
            let fd = (loss(&p, &uv) - loss(&m, &uv)) / 0.02;
            if fd.abs() < 1e-2 {
                continue;
            }
            worst = worst.max((dtex[k] as f64 - fd).abs() / fd.abs());
            checked += 1;
        }
        eprintln!("{ws:?} dtexture: {checked} probes, worst relative error {worst:e}");
        assert!(checked >= 10 && worst < 1e-2, "{ws:?} dtexture worst {worst}");
        // UVs: probes whose sample point stays inside one texel cell (away from the kinks at
        // texel centres and the clamp edges).
        let (mut worst, mut checked) = (0.0f64, 0);
        for p in 0..uv.len() {
            let x = [uv[p][0] * 13.0 - 0.5, uv[p][1] * 9.0 - 0.5];
            if x.iter().any(|v| (v - v.floor() - 0.5).abs() > 0.4) {
                continue;
            }
            for j in 0..2 {
                let eps = 1e-3f32;
                let (mut a, mut b) = (uv.clone(), uv.clone());
                a[p][j] += eps;
                b[p][j] -= eps;
                let fd = (loss(&tex, &a) - loss(&tex, &b)) / (2.0 * eps as f64);
                if fd.abs() < 0.05 {
                    continue;
                }
                worst = worst.max((duv[p][j] as f64 - fd).abs() / fd.abs());
                checked += 1;
            }
        }
        eprintln!("{ws:?} duv: {checked} probes, worst relative error {worst:e}");
        assert!(checked >= 20 && worst < 1e-2, "{ws:?} duv worst {worst}");
    }
    gpu.take_errors().unwrap();
}

/// rasterize -> interpolate UVs -> texture on the Duck with its own texture, against the
/// reference chain.
#[test]
fn texture_forward_on_duck_matches_reference() {
    let gpu = common::gpu();
    let Some(mesh) = load("Duck/Duck.gltf") else {
        return;
    };
    let image = &mesh.images[0];
    let tex: Vec<f32> = image.rgba.iter().map(|&b| b as f32 / 255.0).collect();
    let s = scene(&gpu, &mesh, &CameraRig::default(), 128, 128);
    let uvs: Vec<f32> = mesh.uvs.iter().flatten().copied().collect();
    let ts = TextureShape {
        pixels: s.shape.pixels() as u32,
        width: image.width,
        height: image.height,
        channels: 4,
        wrap_s: Wrap::Repeat,
        wrap_t: Wrap::Repeat,
    };
    let uv_attr = gpu.storage("uv attributes", &uvs).unwrap();
    let tex_gpu = gpu.storage("texture", &tex).unwrap();
    let mut enc = gpu.encoder();
    let r = rasterize::rasterize_forward(&gpu, &mut enc, &s.clip_gpu, &s.triangles_gpu, s.shape).unwrap();
    let uv =
        interpolate::interpolate_forward(&gpu, &mut enc, &uv_attr, &s.triangles_gpu, &r.rast, s.shape, 2)
            .unwrap();
    let out = texture::texture_forward(&gpu, &mut enc, &tex_gpu, &uv, ts).unwrap();
    gpu.submit(enc);
    let got: Vec<f32> = gpu.read_blocking(&out).unwrap();
    let rast = reference::rasterize::rasterize_forward(&s.clip, &s.triangles, s.shape).unwrap();
    let uv = reference::interpolate::interpolate_forward(&uvs, &s.triangles, &rast, s.shape, 2);
    let uv: Vec<[f32; 2]> = uv.chunks(2).map(|c| [c[0], c[1]]).collect();
    let want = reference::texture::texture_forward(&tex, &uv, ts);
    let e = max_diff(&got, &want);
    let lit = rast.iter().filter(|r| r[3] > 0.0).count();
    eprintln!("Duck textured: {lit} covered pixels, max diff {e:e}");
    // UVs agree to ~1e-6, so a sample can move by ~1e-6 * 1024 texels times the texel contrast.
    assert!(e < 1e-2, "max diff {e}");
    gpu.take_errors().unwrap();
}
