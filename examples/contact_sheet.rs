//! Renders models side by side into one PNG with the preview renderer, two views each (side
//! and three-quarter), for the quality report (docs/geometry-quality.md):
//!     cargo run --release --example contact_sheet -- OUT.png SIZE A.glb B.glb ...
//! Each model is framed on its own bounds (the renderer's automatic framing).

use std::path::Path;
use stylenet::io;
use stylenet::render::preview::{render_to_rgba, OrbitCamera};

fn load(path: &Path) -> Result<stylenet::Mesh, String> {
    io::load_path(path).map(|m| m.mesh).map_err(|e| e.to_string())
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 3 {
        return Err("usage: contact_sheet OUT.png SIZE MODEL...".into());
    }
    let size: u32 = args[1].parse().map_err(|e| format!("SIZE: {e}"))?;
    let gpu = stylenet::gpu::Gpu::new_blocking().map_err(|e| e.to_string())?;
    // Side view (yaw 90 degrees, +X towards the camera) and a three-quarter view.
    let views = [
        OrbitCamera {
            yaw: std::f32::consts::FRAC_PI_2,
            pitch: 0.1,
            ..Default::default()
        },
        OrbitCamera::default(),
    ];
    // STYLENET_SHEET_VIEWS=1: the three-quarter view only (the docs' small sheets).
    let views = if std::env::var("STYLENET_SHEET_VIEWS").as_deref() == Ok("1") {
        &views[1..]
    } else {
        &views[..]
    };
    let models = &args[2..];
    let mut sheet = image::RgbaImage::new(size * models.len() as u32, size * views.len() as u32);
    for (i, m) in models.iter().enumerate() {
        let mesh = load(Path::new(m))?;
        for (j, cam) in views.iter().enumerate() {
            let img = render_to_rgba(&gpu, &mesh, cam, size, size).map_err(|e| e.to_string())?;
            let tile = image::RgbaImage::from_raw(img.width, img.height, img.rgba)
                .ok_or("snapshot of the wrong size")?;
            image::imageops::overlay(
                &mut sheet,
                &tile,
                (i as u32 * size) as i64,
                (j as u32 * size) as i64,
            );
        }
    }
    sheet.save(&args[0]).map_err(|e| e.to_string())
}
