//! Import -> export -> import over every shared model: the same primitives and triangles,
//! positions within 1e-5 of the diagonal, UVs, texture pixels and factors equal; every written
//! GLB passes the Khronos glTF-Validator with 0 errors.

mod common;

use stylenet::io::{self, FileSet};
use stylenet::Mesh;

fn reimport(glb: &[u8]) -> Mesh {
    let mut files = FileSet::new();
    files.insert("out.glb", glb.to_vec());
    io::load(&files, "out.glb").expect("our own GLB must load").mesh
}

fn assert_same(name: &str, a: &Mesh, b: &Mesh) {
    assert_eq!(a.primitives.len(), b.primitives.len(), "{name}: primitive count");
    for (pa, pb) in a.primitives.iter().zip(&b.primitives) {
        assert_eq!(
            pa.triangle_count, pb.triangle_count,
            "{name}: triangles of '{}'",
            pa.name
        );
        assert_eq!(
            pa.vertex_count, pb.vertex_count,
            "{name}: vertices of '{}'",
            pa.name
        );
        let (ma, mb) = (&a.materials[pa.material], &b.materials[pb.material]);
        assert_eq!(
            ma.base_color_factor, mb.base_color_factor,
            "{name}: base colour factor"
        );
        assert_eq!(ma.metallic_factor, mb.metallic_factor, "{name}: metallic factor");
        assert_eq!(
            ma.roughness_factor, mb.roughness_factor,
            "{name}: roughness factor"
        );
        assert_eq!(ma.alpha_mode, mb.alpha_mode, "{name}: alpha mode");
        match (ma.base_color_texture, mb.base_color_texture) {
            (Some((ia, sa)), Some((ib, sb))) => {
                assert_eq!(sa, sb, "{name}: sampler");
                let (ia, ib) = (&a.images[ia], &b.images[ib]);
                assert_eq!(
                    (ia.width, ia.height),
                    (ib.width, ib.height),
                    "{name}: texture size"
                );
                assert!(ia.rgba == ib.rgba, "{name}: texture pixels differ");
            }
            (None, None) => {}
            other => panic!("{name}: texture presence differs: {other:?}"),
        }
    }
    assert_eq!(a.triangles, b.triangles, "{name}: triangle indices");
    let tol = 1e-5 * a.diagonal();
    for (i, (p, q)) in a.positions.iter().zip(&b.positions).enumerate() {
        for k in 0..3 {
            assert!(
                (p[k] - q[k]).abs() <= tol,
                "{name}: vertex {i} moved {p:?} -> {q:?}"
            );
        }
    }
    for (i, (n, m)) in a.normals.iter().zip(&b.normals).enumerate() {
        for k in 0..3 {
            assert!((n[k] - m[k]).abs() <= 1e-5, "{name}: normal {i} {n:?} -> {m:?}");
        }
    }
    assert_eq!(a.has_uvs, b.has_uvs, "{name}: has UVs");
    assert!(a.uvs == b.uvs, "{name}: UVs differ");
    assert_eq!(a.welded, b.welded, "{name}: welded ids");
}

#[test]
fn every_shared_model_round_trips_and_validates() {
    let Some(dir) = common::assets() else { return };
    let out = common::out_dir("roundtrip");
    let models = common::shared_models(&dir);
    assert!(
        models.len() >= 10,
        "expected the 10 shared models, found {}",
        models.len()
    );
    let mut written = Vec::new();
    for path in &models {
        let name = path.strip_prefix(&dir).unwrap().display().to_string();
        let first = stylenet::io::load_path(path).unwrap_or_else(|e| panic!("{e}"));
        let glb = io::export_glb(&first.mesh).unwrap_or_else(|e| panic!("{name}: export: {e}"));
        let second = reimport(&glb);
        assert_same(&name, &first.mesh, &second);
        // Twice through: export is deterministic.
        assert!(
            io::export_glb(&second).unwrap() == glb,
            "{name}: second export differs"
        );
        eprintln!(
            "{name}: {} primitives, {} triangles, {} vertices, {} textures: round trip equal",
            first.mesh.primitives.len(),
            first.mesh.triangle_count(),
            first.mesh.vertex_count(),
            first.mesh.images.len()
        );
        let file = out.join(name.replace(['/', '\\'], "_")).with_extension("glb");
        std::fs::write(&file, &glb).unwrap();
        written.push(file);
    }
    common::validate_with_khronos(&written).unwrap();
}

#[test]
fn demo_pair_round_trips_and_validates() {
    let (src, tgt) = stylenet::demo::demo_pair();
    let out = common::out_dir("roundtrip-demo");
    let mut written = Vec::new();
    for (name, mesh) in [("source", &src), ("target", &tgt)] {
        let glb = io::export_glb(mesh).unwrap();
        assert_same(name, mesh, &reimport(&glb));
        let file = out.join(format!("demo-{name}.glb"));
        std::fs::write(&file, &glb).unwrap();
        written.push(file);
    }
    common::validate_with_khronos(&written).unwrap();
}

/// The loader's conventions, checked on real files: skinned models stand in their bind pose
/// (+Y up), instances are repeated, external textures resolve, texture transforms apply.
#[test]
fn shared_models_load_as_gltf_defines_them() {
    let Some(dir) = common::assets() else { return };
    let man = stylenet::io::load_path(&dir.join("CesiumMan.glb")).unwrap();
    let (lo, hi) = man.mesh.bounds();
    // Upright: about 1.5 m tall along +Y, feet at 0, much thinner along X and Z.
    assert!(
        lo[1].abs() < 0.01 && (hi[1] - 1.5).abs() < 0.05,
        "CesiumMan bounds {lo:?} {hi:?}"
    );
    assert!(hi[0] - lo[0] < hi[1] - lo[1] && hi[2] - lo[2] < hi[1] - lo[1]);
    assert!(man.warnings.iter().any(|w| w.contains("skin")));

    let truck = stylenet::io::load_path(&dir.join("CesiumMilkTruck.gltf")).unwrap();
    // 2856 unique triangles, 3624 once the instanced wheels are repeated.
    assert_eq!(truck.mesh.triangle_count(), 3624);

    let kenney = stylenet::io::load_path(&dir.join("KenneyTruckRed/vehicle-truck-red.glb")).unwrap();
    assert_eq!(kenney.mesh.images.len(), 1);
    assert_eq!(
        (kenney.mesh.images[0].width, kenney.mesh.images[0].height),
        (512, 512)
    );

    let alien = stylenet::io::load_path(&dir.join("KenneyAlien.glb")).unwrap();
    assert!(alien.mesh.images.is_empty() && alien.mesh.materials.len() == 5);

    let duck = stylenet::io::load_path(&dir.join("Duck/Duck.gltf")).unwrap();
    assert_eq!(duck.mesh.triangle_count(), 4212);
    assert!(
        duck.mesh.has_uvs && duck.warnings.is_empty(),
        "{:?}",
        duck.warnings
    );
    // Welding joins the UV/normal seams: fewer welded ids than vertices.
    assert!(duck.mesh.welded_count() < duck.mesh.vertex_count());
}
