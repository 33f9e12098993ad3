//! Import and export times on shared models (a program that prints figures, not a test).
//!
//! `cargo run --release --example io_timing [MODEL ...]` (default: GlassVaseFlowers and
//! CesiumMan from ../shared/assets/gltf). Prints the median of 5 runs of each.

use std::time::Instant;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() -> Result<(), String> {
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/assets/gltf");
    let mut models: Vec<std::path::PathBuf> = std::env::args().skip(1).map(Into::into).collect();
    if models.is_empty() {
        models = vec![dir.join("GlassVaseFlowers.glb"), dir.join("CesiumMan.glb")];
    }
    for path in &models {
        let (mut load_ms, mut export_ms) = (Vec::new(), Vec::new());
        let mut size = 0;
        for _ in 0..5 {
            let t = Instant::now();
            let m = stylenet::io::load_path(path).map_err(|e| e.to_string())?;
            load_ms.push(t.elapsed().as_secs_f64() * 1e3);
            let t = Instant::now();
            let glb = stylenet::io::export_model(&m, &m.mesh, None)?.0;
            export_ms.push(t.elapsed().as_secs_f64() * 1e3);
            size = glb.len();
        }
        println!(
            "{}: import {:.1} ms, export {:.1} ms ({} bytes written)",
            path.file_name().unwrap_or_default().to_string_lossy(),
            median(load_ms),
            median(export_ms),
            size
        );
    }
    Ok(())
}
