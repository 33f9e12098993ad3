//! Import and export times on shared models (a program that prints figures, not a test).
//!
//! `cargo run --release --example io_timing [MODEL ...]` (default: GlassVaseFlowers and
//! CesiumMan from ../shared/assets/gltf). Medians of 5 runs of: import (`load_path`); the old
//! export, rebuilt from the mesh (`export_glb`); the edited export of the unchanged model
//! (`export_model`, a round trip); and the edited export of a warped copy (every vertex moved
//! by a one-part affine field, so positions, normals, tangents, joints, inverse bind matrices
//! and translation keys are all rewritten).

use std::time::Instant;
use stylenet::geometry::field::WarpField;
use stylenet::geometry::fit::Normalization;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn timed<T>(runs: &mut Vec<f64>, f: impl FnOnce() -> T) -> T {
    let t = Instant::now();
    let out = f();
    runs.push(t.elapsed().as_secs_f64() * 1e3);
    out
}

fn main() -> Result<(), String> {
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/assets/gltf");
    let mut models: Vec<std::path::PathBuf> = std::env::args().skip(1).map(Into::into).collect();
    if models.is_empty() {
        models = vec![dir.join("GlassVaseFlowers.glb"), dir.join("CesiumMan.glb")];
    }
    for path in &models {
        let mut t = [(); 4].map(|_| Vec::new());
        let mut sizes = [0; 3];
        for _ in 0..5 {
            let m = timed(&mut t[0], || stylenet::io::load_path(path)).map_err(|e| e.to_string())?;
            sizes[0] = timed(&mut t[1], || stylenet::io::export_glb(&m.mesh))?.len();
            sizes[1] = timed(&mut t[2], || stylenet::io::export_model(&m, &m.mesh, None))?
                .0
                .len();
            // A stretch along x by 10% about the centre, as a one-part field.
            let norm = Normalization::of(&m.mesh).map_err(|e| e.to_string())?;
            let field = WarpField::Parts {
                norm,
                ellipsoids: stylenet::geometry::skinning::ellipsoid([0.0; 3], [1.0, 0.0, 0.0, 0.0], [0.0; 3])
                    .to_vec(),
                affines: vec![1.1, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            };
            let mut warped = m.mesh.clone();
            for p in warped.positions.iter_mut() {
                *p = field.eval((*p).into()).0.into();
            }
            sizes[2] = timed(&mut t[3], || {
                stylenet::io::export_model(&m, &warped, Some(&field))
            })?
            .0
            .len();
        }
        let [load, rebuilt, edited, warped] = t.map(median);
        println!(
            "{}: import {load:.1} ms; export rebuilt (export_glb) {rebuilt:.1} ms, {} bytes; edited round trip \
             {edited:.1} ms, {} bytes; edited warped {warped:.1} ms, {} bytes",
            path.file_name().unwrap_or_default().to_string_lossy(),
            sizes[0],
            sizes[1],
            sizes[2]
        );
    }
    Ok(())
}
