//! Writes the built-in demo pair at a grid detail as GLB files, inputs for timing the CLI on a
//! bigger source (docs/geometry-quality.md: `stylize --no-texture` on the 21,504-triangle
//! source of `demo_pair_at(16)`).
//!     cargo run --release --example demo_pair -- SUBDIV OUT_DIR
//! writes OUT_DIR/demo-SUBDIV-source.glb and OUT_DIR/demo-SUBDIV-target.glb.

use std::path::PathBuf;

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [subdiv, dir] = &args[..] else {
        return Err("usage: demo_pair SUBDIV OUT_DIR".into());
    };
    let subdiv: usize = subdiv
        .parse()
        .map_err(|_| format!("SUBDIV {subdiv:?}: expected a whole number"))?;
    let dir = PathBuf::from(dir);
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let (source, target) = stylenet::demo::demo_pair_at(subdiv);
    for (name, mesh) in [("source", &source), ("target", &target)] {
        let path = dir.join(format!("demo-{subdiv}-{name}.glb"));
        let glb = stylenet::io::export_glb(mesh)?;
        std::fs::write(&path, glb).map_err(|e| format!("{}: {e}", path.display()))?;
        println!("{} ({} triangles)", path.display(), mesh.triangle_count());
    }
    Ok(())
}
