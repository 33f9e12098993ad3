//! Compressed inputs: a Draco and a meshopt version of every shared model, made here with
//! gltf-transform (npm, pinned in package.json) into a temporary folder, load like the original
//! (same triangle count and surface area, every vertex within quantization of the original's)
//! and one of them stylizes through the CLI. The bad-input corpus (tests/bad_input.rs) holds the
//! corrupt streams.

mod common;

use rstar::primitives::GeomWithData;
use rstar::RTree;
use std::path::{Path, PathBuf};
use std::process::Command;
use stylenet::Mesh;

/// The gltf-transform CLI from node_modules. Without node or the package it fails in CI and
/// skips loudly elsewhere (None).
fn gltf_transform() -> Option<PathBuf> {
    let bin = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("node_modules/.bin/gltf-transform");
    let node = Command::new("node")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if node && bin.exists() {
        return Some(bin);
    }
    let what = if node {
        "node_modules/@gltf-transform/cli missing: run npm ci"
    } else {
        "node not found: install Node.js 20+ and run npm ci"
    };
    assert!(!common::in_ci(), "{what} (required in CI)");
    eprintln!("SKIPPED: {what}");
    None
}

/// Writes `method` (draco or meshopt) compressed versions of `models` into `dir`, two
/// gltf-transform processes at a time; returns (original, compressed) pairs.
fn compress_all(bin: &Path, models: &[PathBuf], method: &str, dir: &Path) -> Vec<(PathBuf, PathBuf)> {
    let mut pairs = Vec::new();
    for chunk in models.chunks(2) {
        let mut running = Vec::new();
        for model in chunk {
            let stem = model.file_stem().unwrap().to_string_lossy();
            let out = dir.join(format!("{stem}-{method}.glb"));
            let child = Command::new(bin)
                .arg(method)
                .arg(model)
                .arg(&out)
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .expect("gltf-transform starts");
            running.push((model.clone(), out, child));
        }
        for (model, out, child) in running {
            let result = child.wait_with_output().unwrap();
            assert!(
                result.status.success() && out.exists(),
                "gltf-transform {method} {}: {}",
                model.display(),
                String::from_utf8_lossy(&result.stderr)
            );
            pairs.push((model, out));
        }
    }
    pairs
}

fn surface_area(m: &Mesh) -> f64 {
    (0..m.triangle_count()).map(|t| m.triangle_area(t) as f64).sum()
}

/// The largest distance from a vertex of `a` to the nearest vertex of `b`.
fn max_nearest_distance(a: &Mesh, b: &Mesh) -> f32 {
    let tree = RTree::bulk_load(
        b.positions
            .iter()
            .map(|p| GeomWithData::<[f32; 3], ()>::new(*p, ()))
            .collect(),
    );
    a.positions
        .iter()
        .map(|p| {
            tree.nearest_neighbor(*p)
                .map_or(f32::INFINITY, |q| dist(p, q.geom()))
        })
        .fold(0.0, f32::max)
}

/// [min, max] of the texture coordinates.
fn uv_bounds(m: &Mesh) -> [[f32; 2]; 2] {
    let mut b = [[f32::INFINITY; 2], [f32::NEG_INFINITY; 2]];
    for uv in &m.uvs {
        for k in 0..2 {
            b[0][k] = b[0][k].min(uv[k]);
            b[1][k] = b[1][k].max(uv[k]);
        }
    }
    b
}

fn dist(p: &[f32; 3], q: &[f32; 3]) -> f32 {
    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
}

fn assert_loads_like(original: &Path, compressed: &Path) {
    let name = compressed.file_name().unwrap().to_string_lossy().into_owned();
    let t0 = std::time::Instant::now();
    let a = stylenet::io::load_path(original).unwrap().mesh;
    let t1 = std::time::Instant::now();
    let b = stylenet::io::load_path(compressed)
        .unwrap_or_else(|e| panic!("{name} does not load: {e}"))
        .mesh;
    let t2 = std::time::Instant::now();
    eprintln!(
        "{name}: {} triangles, {} vertices; import {:.1} ms (original {:.1} ms)",
        b.triangle_count(),
        b.positions.len(),
        (t2 - t1).as_secs_f64() * 1e3,
        (t1 - t0).as_secs_f64() * 1e3
    );
    assert_eq!(a.triangle_count(), b.triangle_count(), "{name}: triangle count");
    assert_eq!(a.has_uvs, b.has_uvs, "{name}: UVs");
    assert_eq!(a.images.len(), b.images.len(), "{name}: textures");
    // Both tools quantize positions to 14 bits per axis of a mesh's bounds by default: an error
    // of at most about 1e-4 of the diagonal. Allow 4x that.
    let tol = 4.0 * a.diagonal() / (1 << 14) as f32;
    let (ab, bb) = (max_nearest_distance(&b, &a), max_nearest_distance(&a, &b));
    assert!(
        ab <= tol && bb <= tol,
        "{name}: vertices {ab} / {bb} from the original's, over {tol}"
    );
    // Texture coordinates: meshopt quantizes them to 12 bits of their range by default.
    if a.has_uvs {
        let (ua, ub) = (uv_bounds(&a), uv_bounds(&b));
        let tol = 4.0 * (ua[1][0] - ua[0][0]).max(ua[1][1] - ua[0][1]) / (1 << 12) as f32;
        for (x, y) in ua.as_flattened().iter().zip(ub.as_flattened()) {
            assert!((x - y).abs() <= tol, "{name}: UV bounds {ub:?}, original {ua:?}");
        }
    }
    // The same connectivity: wrong indices would change the area far more than quantization.
    let (sa, sb) = (surface_area(&a), surface_area(&b));
    assert!(
        ((sa - sb) / sa).abs() < 1e-3,
        "{name}: surface area {sb}, original {sa}"
    );
}

#[test]
fn draco_and_meshopt_versions_of_every_shared_model_load_like_the_originals() {
    let (Some(assets), Some(bin)) = (common::assets(), gltf_transform()) else {
        return;
    };
    let models = common::shared_models(&assets);
    assert!(
        models.len() >= 8,
        "expected the shared models in {}",
        assets.display()
    );
    let dir = common::out_dir("compressed-inputs");
    for method in ["draco", "meshopt"] {
        for (original, compressed) in compress_all(&bin, &models, method, &dir) {
            assert_loads_like(&original, &compressed);
        }
    }
}

#[test]
fn a_compressed_source_and_target_stylize_through_the_cli() {
    let (Some(assets), Some(bin)) = (common::assets(), gltf_transform()) else {
        return;
    };
    let dir = common::out_dir("compressed-stylize");
    let source = compress_all(&bin, &[assets.join("Fox.glb")], "draco", &dir)
        .remove(0)
        .1;
    let target = compress_all(&bin, &[assets.join("Duck/Duck.gltf")], "meshopt", &dir)
        .remove(0)
        .1;
    let out_path = dir.join("out.glb");
    let out = Command::new(env!("CARGO_BIN_EXE_stylenet"))
        .args(["--json", "stylize"])
        .args([&source, &target])
        .arg("-o")
        .arg(&out_path)
        .args(["--no-texture", "--steps", "5"])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["geometry"]["losses"].as_array().map(Vec::len), Some(6));
    assert_eq!(
        report["source"]["extensions_required"][0],
        "KHR_draco_mesh_compression"
    );
    // The output is a plain GLB with the source's triangles.
    let result = stylenet::io::load_path(&out_path).unwrap();
    assert!(
        result.info.extensions_used.is_empty(),
        "{:?}",
        result.info.extensions_used
    );
    assert_eq!(result.mesh.triangle_count(), 576);
    common::validate_with_khronos(&[out_path]).unwrap();
}

/// Byte ranges (in the GLB file) of the compressed streams: Draco primitives' bufferViews and
/// meshopt views' sources.
fn compressed_ranges(glb: &[u8]) -> Vec<std::ops::Range<usize>> {
    let json_len = u32::from_le_bytes(glb[12..16].try_into().unwrap()) as usize;
    let doc: serde_json::Value = serde_json::from_slice(&glb[20..20 + json_len]).unwrap();
    let bin = 20 + json_len + 8;
    let range = |offset: &serde_json::Value, length: &serde_json::Value| {
        let start = bin + offset.as_u64().unwrap_or(0) as usize;
        start..start + length.as_u64().unwrap() as usize
    };
    let mut out = Vec::new();
    for view in doc["bufferViews"].as_array().unwrap() {
        let e = &view["extensions"]["EXT_meshopt_compression"];
        if e.is_object() {
            out.push(range(&e["byteOffset"], &e["byteLength"]));
        }
    }
    for mesh in doc["meshes"].as_array().unwrap() {
        for prim in mesh["primitives"].as_array().unwrap() {
            let e = &prim["extensions"]["KHR_draco_mesh_compression"];
            if e.is_object() {
                let view = &doc["bufferViews"][e["bufferView"].as_u64().unwrap() as usize];
                out.push(range(&view["byteOffset"], &view["byteLength"]));
            }
        }
    }
    out
}

/// Random byte changes inside the compressed streams load or fail with an error naming the
/// file; the decoders never panic (a panic in the page would take the tab's model with it).
#[test]
fn corrupted_compressed_streams_give_errors_never_panics() {
    let (Some(assets), Some(bin)) = (common::assets(), gltf_transform()) else {
        return;
    };
    let dir = common::out_dir("compressed-corrupt");
    let model = [assets.join("KenneyAlien.glb")];
    let mut rng = common::Rng(7);
    for method in ["draco", "meshopt"] {
        let path = compress_all(&bin, &model, method, &dir).remove(0).1;
        let glb = std::fs::read(&path).unwrap();
        let ranges = compressed_ranges(&glb);
        assert!(!ranges.is_empty(), "{method}: no compressed streams found");
        let (mut loaded, mut refused) = (0, 0);
        for trial in 0..400 {
            let mut bytes = glb.clone();
            let r = &ranges[rng.below(ranges.len() as u32) as usize];
            for _ in 0..1 + rng.below(4) {
                let at = r.start + rng.below(r.len() as u32) as usize;
                bytes[at] = match trial % 3 {
                    0 => bytes[at] ^ (1 << rng.below(8)),
                    1 => rng.below(256) as u8,
                    _ => 0xff,
                };
            }
            let mut files = stylenet::io::FileSet::new();
            files.insert("x.glb", bytes);
            match std::panic::catch_unwind(|| {
                stylenet::io::load(&files, "x.glb").map(|m| m.mesh.triangle_count())
            }) {
                Err(_) => panic!("{method} trial {trial}: the loader panicked"),
                Ok(Ok(_)) => loaded += 1,
                Ok(Err(e)) => {
                    assert_eq!(e.file, "x.glb");
                    refused += 1;
                }
            }
        }
        eprintln!("{method}: {loaded} corrupted files loaded (values changed), {refused} refused");
        assert!(refused > 0, "{method}: no corruption was detected");
    }
}
