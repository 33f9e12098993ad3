//! The preview renderer on a real device (lavapipe in CI). No adapter is a failure, not a skip:
//! a GPU test that silently passes without a GPU tests nothing.

use stylenet::gpu::Gpu;
use stylenet::mesh::{Image, Material, Mesh, Primitive};
use stylenet::render::preview::{
    render_layers_to_rgba, render_to_rgba, OrbitCamera, PreviewRenderer, BACKGROUND_SRGB8,
};

const WIDTH: u32 = 128;
const HEIGHT: u32 = 96;

fn gpu() -> Gpu {
    match Gpu::new_blocking() {
        Ok(gpu) => gpu,
        Err(e) => panic!("{e}\n(the preview tests need a GPU adapter; Mesa lavapipe is enough)"),
    }
}

fn is_background(px: &[u8]) -> bool {
    // 4x MSAA blends silhouette pixels, so only pixels near the clear colour count as empty.
    px[..3]
        .iter()
        .zip(BACKGROUND_SRGB8)
        .all(|(&a, b)| a.abs_diff(b) <= 2)
}

/// Fraction of pixels that are not background.
fn coverage(image: &Image) -> f64 {
    let covered = image.rgba.chunks_exact(4).filter(|px| !is_background(px)).count();
    covered as f64 / (image.width * image.height) as f64
}

/// Number of distinct colours (quantized to 4 bits per channel) among covered pixels: a flat
/// shade or a missing texture gives a handful, a textured and lit surface many.
fn distinct_colours(image: &Image) -> usize {
    let mut seen = std::collections::HashSet::new();
    for px in image.rgba.chunks_exact(4).filter(|px| !is_background(px)) {
        seen.insert([px[0] >> 4, px[1] >> 4, px[2] >> 4]);
    }
    seen.len()
}

#[test]
fn preview_draws_the_demo_pair_textured() {
    let gpu = gpu();
    let (source, target) = stylenet::demo::demo_pair();
    for (name, mesh) in [("source", &source), ("target", &target)] {
        let image = render_to_rgba(&gpu, mesh, &OrbitCamera::default(), WIDTH, HEIGHT)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!((image.width, image.height), (WIDTH, HEIGHT), "{name}");
        // STYLENET_PREVIEW_DUMP=dir writes the snapshots as PNG, for a person to look at.
        if let Some(dir) = std::env::var_os("STYLENET_PREVIEW_DUMP") {
            let path = std::path::Path::new(&dir).join(format!("preview-{name}.png"));
            image::save_buffer(&path, &image.rgba, WIDTH, HEIGHT, image::ColorType::Rgba8)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        }
        assert_eq!(image.rgba.len(), (WIDTH * HEIGHT * 4) as usize, "{name}");
        // Corners are background: the camera frames the bounds with a margin.
        assert!(
            is_background(&image.rgba[..4]),
            "{name}: top-left corner is not background"
        );
        let cover = coverage(&image);
        assert!(
            (0.08..0.8).contains(&cover),
            "{name}: coverage {cover:.3} outside 0.08..0.8 (framing or depth broken)"
        );
        let colours = distinct_colours(&image);
        assert!(
            colours >= 20,
            "{name}: only {colours} distinct colours; texture or lighting missing"
        );
        assert!(
            image.rgba.chunks_exact(4).all(|px| px[3] == 255),
            "{name}: alpha not opaque"
        );
    }
    gpu.take_errors().unwrap_or_else(|e| panic!("wgpu reported: {e}"));
}

#[test]
fn preview_shows_the_texture_not_just_the_factor() {
    // The same mesh drawn without its texture must look different and flatter.
    let gpu = gpu();
    let (source, _) = stylenet::demo::demo_pair();
    let mut untextured = source.clone();
    for m in &mut untextured.materials {
        m.base_color_texture = None;
    }
    let camera = OrbitCamera::default();
    let textured = render_to_rgba(&gpu, &source, &camera, WIDTH, HEIGHT).unwrap_or_else(|e| panic!("{e}"));
    let flat = render_to_rgba(&gpu, &untextured, &camera, WIDTH, HEIGHT).unwrap_or_else(|e| panic!("{e}"));
    let differing = textured
        .rgba
        .chunks_exact(4)
        .zip(flat.rgba.chunks_exact(4))
        .filter(|(a, b)| a.iter().zip(b.iter()).any(|(x, y)| x.abs_diff(*y) > 8))
        .count();
    assert!(
        differing > 200,
        "only {differing} pixels change when the texture is removed"
    );
    assert!(distinct_colours(&textured) > distinct_colours(&flat));
    gpu.take_errors().unwrap_or_else(|e| panic!("wgpu reported: {e}"));
}

#[test]
fn preview_orbit_changes_the_view_and_inverted_normals_stay_lit() {
    let gpu = gpu();
    let (source, _) = stylenet::demo::demo_pair();
    let front = render_to_rgba(&gpu, &source, &OrbitCamera::default(), WIDTH, HEIGHT)
        .unwrap_or_else(|e| panic!("{e}"));
    let side = OrbitCamera {
        yaw: 1.8,
        ..Default::default()
    };
    let turned = render_to_rgba(&gpu, &source, &side, WIDTH, HEIGHT).unwrap_or_else(|e| panic!("{e}"));
    assert_ne!(front.rgba, turned.rgba, "orbiting did not change the image");

    let mut inverted = source.clone();
    for n in &mut inverted.normals {
        *n = n.map(|c| -c);
    }
    let flipped = render_to_rgba(&gpu, &inverted, &OrbitCamera::default(), WIDTH, HEIGHT)
        .unwrap_or_else(|e| panic!("{e}"));
    let mean = |img: &Image| {
        let px: Vec<&[u8]> = img.rgba.chunks_exact(4).filter(|p| !is_background(p)).collect();
        px.iter()
            .map(|p| p[0] as f64 + p[1] as f64 + p[2] as f64)
            .sum::<f64>()
            / px.len().max(1) as f64
    };
    let (m_front, m_flipped) = (mean(&front), mean(&flipped));
    assert!(
        (m_flipped - m_front).abs() < 0.05 * m_front,
        "inverted normals change brightness: {m_front:.1} vs {m_flipped:.1}"
    );
    gpu.take_errors().unwrap_or_else(|e| panic!("wgpu reported: {e}"));
}

/// The pixels of columns `columns` of `image`, row by row.
fn columns(image: &Image, columns: std::ops::Range<u32>) -> Vec<u8> {
    let mut out = Vec::new();
    for y in 0..image.height {
        let row = (y * image.width) as usize * 4;
        out.extend_from_slice(&image.rgba[row + columns.start as usize * 4..row + columns.end as usize * 4]);
    }
    out
}

#[test]
fn preview_split_shows_each_layer_in_its_columns_framed_together() {
    // The compare view: source left of the split, target right. Each side must be exactly what
    // a frame of that one mesh shows there, when both frames are framed by the same two meshes
    // (a layer with no columns still counts for the framing, so moving the split never reframes).
    let gpu = gpu();
    let (source, target) = stylenet::demo::demo_pair();
    let camera = OrbitCamera::default();
    let split = WIDTH / 2;
    let render = |layers: &[(&Mesh, std::ops::Range<u32>)]| {
        render_layers_to_rgba(&gpu, layers, &camera, false, WIDTH, HEIGHT).unwrap_or_else(|e| panic!("{e}"))
    };
    let both = render(&[(&source, 0..split), (&target, split..WIDTH)]);
    let all_source = render(&[(&source, 0..WIDTH), (&target, WIDTH..WIDTH)]);
    let all_target = render(&[(&source, 0..0), (&target, 0..WIDTH)]);
    assert!(
        columns(&both, 0..split) == columns(&all_source, 0..split),
        "the left of the split is not the source"
    );
    assert!(
        columns(&both, split..WIDTH) == columns(&all_target, split..WIDTH),
        "the right of the split is not the target"
    );
    assert_ne!(
        all_source.rgba, all_target.rgba,
        "source and target frames look alike"
    );
    // Framed together, the source alone is drawn smaller than in its own frame (the target's
    // bounds are larger), so its coverage drops.
    let solo = render_to_rgba(&gpu, &source, &camera, WIDTH, HEIGHT).unwrap_or_else(|e| panic!("{e}"));
    assert!(
        coverage(&all_source) < coverage(&solo),
        "union framing did not reframe: {:.3} vs {:.3}",
        coverage(&all_source),
        coverage(&solo)
    );
    gpu.take_errors().unwrap_or_else(|e| panic!("wgpu reported: {e}"));
}

#[test]
fn preview_wireframe_overlays_edges_in_the_accent_colour() {
    let gpu = gpu();
    let (source, _) = stylenet::demo::demo_pair();
    let camera = OrbitCamera::default();
    let layers = [(&source, 0..WIDTH)];
    let plain =
        render_layers_to_rgba(&gpu, &layers, &camera, false, WIDTH, HEIGHT).unwrap_or_else(|e| panic!("{e}"));
    let wired =
        render_layers_to_rgba(&gpu, &layers, &camera, true, WIDTH, HEIGHT).unwrap_or_else(|e| panic!("{e}"));
    // The accent #6aa7ff, give or take the MSAA blend with what is under a line.
    let accent = |img: &Image| {
        img.rgba
            .chunks_exact(4)
            .filter(|p| p[0].abs_diff(106) < 40 && p[1].abs_diff(167) < 40 && p[2] > 215)
            .count()
    };
    let (before, after) = (accent(&plain), accent(&wired));
    assert!(
        after > before + 300,
        "wireframe added {} accent pixels",
        after - before
    );
    // Edges lie on the model: the background around it stays as it was.
    assert!(
        is_background(&wired.rgba[..4]),
        "corner not background with the wireframe"
    );
    gpu.take_errors().unwrap_or_else(|e| panic!("wgpu reported: {e}"));
}

#[test]
fn preview_refuses_bad_sizes_and_bad_meshes_with_messages() {
    let gpu = gpu();
    let (source, _) = stylenet::demo::demo_pair();
    let camera = OrbitCamera::default();
    let too_big = gpu.device.limits().max_texture_dimension_2d + 1;
    for (w, h) in [(0, 10), (10, too_big)] {
        match render_to_rgba(&gpu, &source, &camera, w, h) {
            Err(e) => assert!(e.to_string().contains("px"), "unclear message: {e}"),
            Ok(_) => panic!("a {w}x{h} snapshot should be refused"),
        }
    }
    let mut broken = source.clone();
    broken.triangles.push([0, 1, broken.positions.len() as u32]);
    let renderer = PreviewRenderer::new(&gpu, 4).unwrap_or_else(|e| panic!("{e}"));
    match renderer.upload(&gpu, &broken) {
        Err(e) => assert!(e.to_string().contains("past the"), "unclear message: {e}"),
        Ok(_) => panic!("an out-of-range index should be refused"),
    }

    // Empty meshes, primitives past the end and materials that do not exist draw what is there.
    let empty = render_to_rgba(&gpu, &Mesh::default(), &camera, 16, 16).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(coverage(&empty), 0.0);
    let mut odd = source.clone();
    odd.primitives.push(Primitive {
        name: "ghost".into(),
        first_vertex: 0,
        vertex_count: 0,
        first_triangle: odd.triangles.len() as u32 - 4,
        triangle_count: 100,
        material: 99,
    });
    odd.materials.push(Material {
        base_color_texture: Some((42, Default::default())),
        ..Default::default()
    });
    let uploaded = renderer.upload(&gpu, &odd).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(uploaded.warnings.len(), 2, "warnings: {:?}", uploaded.warnings);
    gpu.take_errors().unwrap_or_else(|e| panic!("wgpu reported: {e}"));
}

#[test]
fn preview_downscales_textures_over_the_device_limit() {
    let gpu = gpu();
    let (mut source, _) = stylenet::demo::demo_pair();
    let max = gpu.device.limits().max_texture_dimension_2d;
    // One row taller than the limit; 4 px wide keeps the test's memory small.
    source.images[0] = Image {
        name: "tall".into(),
        width: 4,
        height: max + 1,
        rgba: vec![200; 4 * (max as usize + 1) * 4],
    };
    let renderer = PreviewRenderer::new(&gpu, 1).unwrap_or_else(|e| panic!("{e}"));
    let uploaded = renderer.upload(&gpu, &source).unwrap_or_else(|e| panic!("{e}"));
    assert!(
        uploaded.warnings.iter().any(|w| w.contains("texture limit")),
        "warnings: {:?}",
        uploaded.warnings
    );
    gpu.take_errors().unwrap_or_else(|e| panic!("wgpu reported: {e}"));
}

/// The shared sample models (`STYLENET_ASSETS`, or `../shared/assets/gltf` beside the repo).
fn assets() -> Option<std::path::PathBuf> {
    let dir = std::env::var_os("STYLENET_ASSETS")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/assets/gltf"));
    if dir.is_dir() {
        return Some(dir);
    }
    if std::env::var("CI").as_deref() == Ok("true") {
        panic!(
            "sample models not found at {} (set STYLENET_ASSETS)",
            dir.display()
        );
    }
    eprintln!(
        "\n*** SKIPPED: sample models not found at {} (set STYLENET_ASSETS) ***\n",
        dir.display()
    );
    None
}

#[test]
fn preview_draws_sample_models() {
    let Some(dir) = assets() else { return };
    let gpu = gpu();
    for name in ["Fox.glb", "Duck/Duck.gltf"] {
        let path = dir.join(name);
        let main = path.file_name().and_then(|f| f.to_str()).unwrap_or(name);
        let model = stylenet::io::load_path(&path).unwrap_or_else(|e| panic!("{e}"));
        let image = render_to_rgba(&gpu, &model.mesh, &OrbitCamera::default(), WIDTH, HEIGHT)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        if let Some(out) = std::env::var_os("STYLENET_PREVIEW_DUMP") {
            let png = std::path::Path::new(&out).join(format!("preview-{}.png", main.replace('.', "-")));
            image::save_buffer(&png, &image.rgba, WIDTH, HEIGHT, image::ColorType::Rgba8)
                .unwrap_or_else(|e| panic!("{}: {e}", png.display()));
        }
        let cover = coverage(&image);
        assert!((0.05..0.8).contains(&cover), "{name}: coverage {cover:.3}");
        let colours = distinct_colours(&image);
        assert!(colours >= 20, "{name}: only {colours} distinct colours");
    }
    gpu.take_errors().unwrap_or_else(|e| panic!("wgpu reported: {e}"));
}
