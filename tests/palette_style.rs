//! A palette target's style comes from renders of it (issue 15): KenneyTruckRed's texture is a
//! swatch of flat colours; the predictor's input is then a mosaic of the model's own views.

mod common;

use stylenet::finetune::{render_as_is, FinetuneOptions};
use stylenet::pipeline;
use stylenet::render::camera::CameraRig;

/// Coverage-weighted mean colour of premultiplied renders (pixels at least half covered).
fn mean_colour(rgba: &[[f32; 4]], coverage: &[f32]) -> [f32; 3] {
    let (mut s, mut w) = ([0.0f64; 3], 0.0f64);
    for (p, &m) in rgba.iter().zip(coverage) {
        if m >= 0.5 {
            for c in 0..3 {
                s[c] += (p[c] / m) as f64;
            }
            w += 1.0;
        }
    }
    s.map(|v| (v / w) as f32)
}

#[test]
fn palette_target_style_comes_from_its_renders() {
    let Some(dir) = common::assets() else { return };
    let path = dir.join("KenneyTruckRed/vehicle-truck-red.glb");
    let model = stylenet::io::load_path(&path).expect("loads").mesh;
    let style = pipeline::style_of(&model, "truck").expect("a style");
    assert!(style.report.palette, "KenneyTruckRed's texture is a palette");
    let palette_model = style.palette_model.as_deref().expect("kept for the renders");
    let gpu = common::gpu();
    let mosaic = pollster::block_on(pipeline::style_from_renders(&gpu, palette_model)).expect("renders");
    assert_eq!((mosaic.height, mosaic.width, mosaic.channels), (256, 256, 3));
    // Not the swatch: the texture image resized is a grid of flat colours, the mosaic the truck.
    let diff: f32 = mosaic
        .data
        .iter()
        .zip(&style.input.data)
        .map(|(a, b)| (a - b).abs())
        .sum::<f32>()
        / mosaic.data.len() as f32;
    assert!(diff > 0.05, "mosaic and swatch input differ by only {diff}");
    // Its colours are the renders' (no background leaks in: the fill copies covered pixels).
    let opts = FinetuneOptions {
        rig: CameraRig::orbit(4, 1.6, 45.0),
        view_size: 256,
        ..Default::default()
    };
    let (rgba, coverage) = pollster::block_on(render_as_is(&gpu, palette_model, &opts)).expect("renders");
    let want = mean_colour(&rgba, &coverage);
    let mut got = [0.0f32; 3];
    for p in mosaic.data.chunks_exact(3) {
        for c in 0..3 {
            got[c] += p[c] / (256.0 * 256.0);
        }
    }
    for c in 0..3 {
        assert!(
            (got[c] - want[c]).abs() < 0.08,
            "channel {c}: mosaic mean {got:?}, renders' {want:?}"
        );
    }
    // The truck is red: the mosaic's red channel dominates.
    assert!(got[0] > got[1] + 0.1 && got[0] > got[2] + 0.1, "{got:?}");
}
