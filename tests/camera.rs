//! Camera transform kernels against their CPU reference.

mod common;

use glam::Mat4;
use stylenet::reference;
use stylenet::render::camera::{self, CameraRig};

#[test]
fn transform_forward_backward_matches_reference() {
    let gpu = common::gpu();
    let rig = CameraRig::default();
    let mats = rig.view_projections(Mat4::IDENTITY);
    let positions: Vec<[f32; 3]> = (0..1000)
        .map(|i| {
            let t = i as f32 * 0.37;
            [t.sin() * 0.5, (t * 1.3).cos() * 0.5, (t * 0.7).sin() * 0.4]
        })
        .collect();
    let (v, n) = (mats.len() as u32, positions.len() as u32);
    let mbuf = gpu.storage("m", &camera::matrices_f32(&mats)).unwrap();
    let pbuf = gpu.storage("p", &positions).unwrap();
    let cbuf = gpu.storage_zeroed("c", (v * n * 16) as u64).unwrap();
    let dbuf = gpu.storage_zeroed("d", (n * 12) as u64).unwrap();
    let mut enc = gpu.encoder();
    camera::transform_forward(&gpu, &mut enc, &mbuf, &pbuf, &cbuf, v, n).unwrap();
    camera::transform_backward(&gpu, &mut enc, &mbuf, &cbuf, &dbuf, v, n).unwrap();
    gpu.submit(enc);
    let clip: Vec<[f32; 4]> = gpu.read_blocking(&cbuf).unwrap();
    let want = reference::camera::transform_forward(&mats, &positions);
    let err = clip
        .iter()
        .flatten()
        .zip(want.iter().flatten())
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(err < 1e-5, "forward max diff {err}");
    let d: Vec<[f32; 3]> = gpu.read_blocking(&dbuf).unwrap();
    let want = reference::camera::transform_backward(&mats, &clip);
    let err = d
        .iter()
        .flatten()
        .zip(want.iter().flatten())
        .map(|(a, b)| (a - b).abs() / (1.0 + b.abs()))
        .fold(0.0f32, f32::max);
    assert!(err < 1e-5, "backward max diff {err}");
    gpu.take_errors().unwrap();
}
