//! GPU and size limits: big inputs work within WebGPU's default limits or are refused with a
//! message naming the limit, before any GPU allocation; never a wgpu validation error.

mod common;

use stylenet::io::{self, FileSet};
use stylenet::mesh::{Material, Primitive};
use stylenet::render::preview::{render_to_rgba, OrbitCamera};

#[test]
fn a_1_3m_triangle_mesh_round_trips_previews_and_samples() {
    let gpu = common::gpu();
    let mut mesh = stylenet::geometry::sample::grid_mesh(806, 807);
    let (n, f) = (mesh.vertex_count() as u32, mesh.triangle_count() as u32);
    assert!(f > 1_300_000, "{f} triangles");
    mesh.materials.push(Material {
        base_color_factor: [0.8, 0.3, 0.2, 1.0],
        ..Default::default()
    });
    mesh.primitives.push(Primitive {
        name: "grid".into(),
        first_vertex: 0,
        vertex_count: n,
        first_triangle: 0,
        triangle_count: f,
        material: 0,
    });
    let glb = io::export_glb(&mesh).expect("export");
    let mut files = FileSet::new();
    files.insert("big.glb", glb);
    let loaded = io::load(&files, "big.glb").expect("load").mesh;
    assert_eq!(loaded.triangle_count(), f as usize);

    let img = render_to_rgba(
        &gpu,
        &loaded,
        &OrbitCamera {
            yaw: 0.0,
            pitch: 0.0,
            ..Default::default()
        },
        96,
        64,
    )
    .expect("preview of 1.3M triangles");
    let centre = ((32 * 96 + 48) * 4) as usize;
    // The grid faces the camera and fills the middle of the frame with its factor colour.
    assert!(
        img.rgba[centre] > img.rgba[centre + 2],
        "centre pixel {:?}",
        &img.rgba[centre..centre + 4]
    );

    let samples =
        stylenet::geometry::sample::sample_mesh_blocking(&gpu, &loaded, 65_536, 7).expect("sampling");
    assert!(samples.triangle_ids.iter().all(|&t| t < f));
    gpu.take_errors().expect("no wgpu errors");
}

#[test]
fn an_8192_texture_is_resized_to_4096_with_a_notice() {
    // A mostly flat 8192^2 image (fast to encode) with a marker in one corner.
    let (w, h) = (8192u32, 8192u32);
    let mut rgba = vec![255u8; (w * h * 4) as usize];
    for y in 0..64 {
        for x in 0..64 {
            let i = ((y * w + x) * 4) as usize;
            rgba[i..i + 3].copy_from_slice(&[255, 0, 0]);
        }
    }
    let png = io::encode_png(&stylenet::mesh::Image {
        name: "big".into(),
        width: w,
        height: h,
        rgba,
    })
    .unwrap();
    let (img, notice) = io::decode_image(&png, "big.png").expect("decodes");
    assert_eq!((img.width, img.height), (4096, 4096));
    let notice = notice.expect("a resize notice");
    assert!(
        notice.contains("8192x8192") && notice.contains("4096x4096"),
        "{notice}"
    );
    // The marker survives the downscale: the corner stays red.
    assert!(img.rgba[0] > 200 && img.rgba[1] < 60, "{:?}", &img.rgba[..4]);
}

#[test]
fn over_limit_buffers_are_refused_before_allocation() {
    let gpu = common::gpu();
    let err = gpu
        .check_storage_size("positions of a huge mesh", 200 << 20)
        .unwrap_err()
        .to_string();
    assert!(err.contains("200.0 MiB") && err.contains("128 MiB"), "{err}");
    let big = vec![0f32; (130 << 20) / 4];
    let err = gpu.storage("a 130 MiB buffer", &big).unwrap_err().to_string();
    assert!(
        err.contains("130.0 MiB") && err.contains("storage binding limit"),
        "{err}"
    );
    gpu.take_errors().expect("refused before any wgpu call");
}
