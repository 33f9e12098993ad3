//! What the user's asset had, the outputs keep (issue 17 items 1-3, 7): over every shared model
//! and a synthesized fixture (morph targets, KHR_lights_punctual, a camera, an unknown
//! extension, extras, a 3-level hierarchy), a round trip (`export_model` without a warp) and a
//! geometry-only stylize (fit mode, few steps) are compared with the input field by field:
//! nodes and hierarchy, every material and texture slot, skins, animations (channels and key
//! times), morph targets, extensions (or a warning naming each one dropped). The output's
//! flattened geometry is the warped mesh; joints sit where the warp field puts them; keys that
//! held a joint at rest still do. glTF-Validator: 0 errors and no warning code the input's
//! own report lacks.

mod common;

use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use stylenet::io::{self, FileSet, LoadedModel};
use stylenet::pipeline::{self, Options};

/// The JSON chunk of a GLB, or a .gltf's text.
fn json_of(bytes: &[u8]) -> Value {
    if bytes.starts_with(b"glTF") {
        let len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
        serde_json::from_slice(&bytes[20..20 + len]).unwrap()
    } else {
        serde_json::from_slice(bytes).unwrap()
    }
}

fn list<'a>(v: &'a Value, key: &str) -> &'a [Value] {
    v[key].as_array().map_or(&[], Vec::as_slice)
}

fn reimport(glb: &[u8]) -> LoadedModel {
    let mut files = FileSet::new();
    files.insert("out.glb", glb.to_vec());
    io::load(&files, "out.glb").unwrap_or_else(|e| panic!("our own GLB must load: {e}"))
}

/// Values of a float accessor of a GLB (tightly packed or strided).
fn floats(doc: &Value, bin: &[u8], accessor: usize) -> Vec<f32> {
    let a = &doc["accessors"][accessor];
    let width = match a["type"].as_str().unwrap() {
        "SCALAR" => 1,
        "VEC2" => 2,
        "VEC3" => 3,
        "VEC4" => 4,
        "MAT4" => 16,
        t => panic!("type {t}"),
    };
    assert_eq!(a["componentType"], 5126, "accessor {accessor} is not float");
    let v = &doc["bufferViews"][a["bufferView"].as_u64().unwrap() as usize];
    let start =
        v["byteOffset"].as_u64().unwrap_or(0) as usize + a["byteOffset"].as_u64().unwrap_or(0) as usize;
    let stride = v["byteStride"].as_u64().map_or(4 * width, |s| s as usize);
    let count = a["count"].as_u64().unwrap() as usize;
    let mut out = Vec::with_capacity(count * width);
    for e in 0..count {
        for c in 0..width {
            let o = start + e * stride + 4 * c;
            out.push(f32::from_le_bytes(bin[o..o + 4].try_into().unwrap()));
        }
    }
    out
}

fn glb_bin(bytes: &[u8]) -> &[u8] {
    let len = u32::from_le_bytes(bytes[12..16].try_into().unwrap()) as usize;
    let at = 20 + len;
    let bin_len = u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
    &bytes[at + 8..at + 8 + bin_len]
}

/// Field-by-field: what the output must have kept of the input. `moved` allows node
/// translations (and matrix translation columns) and mesh indices of split meshes to differ.
/// How many accessors and buffer views of `doc` nothing refers to (by the core spec's
/// references).
fn unreferenced(doc: &Value) -> (usize, usize) {
    let mut acc = vec![false; list(doc, "accessors").len()];
    let mut mark = |v: &Value| {
        if let Some(i) = v.as_u64() {
            acc[i as usize] = true;
        }
    };
    for m in list(doc, "meshes") {
        for p in list(m, "primitives") {
            p["attributes"]
                .as_object()
                .into_iter()
                .flatten()
                .for_each(|(_, v)| mark(v));
            mark(&p["indices"]);
            for t in list(p, "targets") {
                t.as_object().into_iter().flatten().for_each(|(_, v)| mark(v));
            }
        }
    }
    list(doc, "skins")
        .iter()
        .for_each(|s| mark(&s["inverseBindMatrices"]));
    for a in list(doc, "animations") {
        for s in list(a, "samplers") {
            mark(&s["input"]);
            mark(&s["output"]);
        }
    }
    let mut views = vec![false; list(doc, "bufferViews").len()];
    for v in list(doc, "accessors")
        .iter()
        .map(|a| &a["bufferView"])
        .chain(list(doc, "images").iter().map(|i| &i["bufferView"]))
    {
        if let Some(i) = v.as_u64() {
            views[i as usize] = true;
        }
    }
    (
        acc.iter().filter(|u| !**u).count(),
        views.iter().filter(|u| !**u).count(),
    )
}

fn assert_kept(name: &str, input: &Value, output: &Value, warnings: &[String], moved: bool) {
    let (ni, no) = (list(input, "nodes"), list(output, "nodes"));
    assert_eq!(ni.len(), no.len(), "{name}: node count");
    for (i, (a, b)) in ni.iter().zip(no).enumerate() {
        for key in [
            "children",
            "name",
            "skin",
            "camera",
            "rotation",
            "scale",
            "weights",
            "extensions",
            "extras",
        ] {
            assert_eq!(a.get(key), b.get(key), "{name}: nodes[{i}].{key}");
        }
        assert_eq!(
            a.get("mesh").is_some(),
            b.get("mesh").is_some(),
            "{name}: nodes[{i}].mesh"
        );
        if !moved {
            assert_eq!(a.get("mesh"), b.get("mesh"), "{name}: nodes[{i}].mesh");
            assert_eq!(
                a.get("translation"),
                b.get("translation"),
                "{name}: nodes[{i}].translation"
            );
            assert_eq!(a.get("matrix"), b.get("matrix"), "{name}: nodes[{i}].matrix");
        } else if let (Some(ma), Some(mb)) = (a["matrix"].as_array(), b["matrix"].as_array()) {
            assert_eq!(ma[..12], mb[..12], "{name}: nodes[{i}].matrix linear part");
        }
    }
    for key in [
        "scene",
        "scenes",
        "materials",
        "textures",
        "samplers",
        "cameras",
        "extensions",
        "extras",
        "asset",
    ] {
        assert_eq!(input.get(key), output.get(key), "{name}: {key}");
    }
    // Images: the same ones (stored in the GLB now, so uri may become bufferView).
    let (ii, io_) = (list(input, "images"), list(output, "images"));
    assert_eq!(ii.len(), io_.len(), "{name}: image count");
    for (a, b) in ii.iter().zip(io_) {
        assert_eq!(a.get("name"), b.get("name"), "{name}: image name");
    }
    // Meshes: every input mesh still there with its primitives' materials, modes, attribute
    // sets, morph targets and names; split copies only add meshes.
    let (mi, mo) = (list(input, "meshes"), list(output, "meshes"));
    assert!(
        mo.len() >= mi.len(),
        "{name}: mesh count {} -> {}",
        mi.len(),
        mo.len()
    );
    for (m, (a, b)) in mi.iter().zip(mo).enumerate() {
        for key in ["name", "weights", "extras", "extensions"] {
            assert_eq!(a.get(key), b.get(key), "{name}: meshes[{m}].{key}");
        }
        let (pa, pb) = (list(a, "primitives"), list(b, "primitives"));
        assert_eq!(pa.len(), pb.len(), "{name}: meshes[{m}] primitive count");
        for (p, (x, y)) in pa.iter().zip(pb).enumerate() {
            for key in ["material", "mode", "extras"] {
                assert_eq!(
                    x.get(key),
                    y.get(key),
                    "{name}: meshes[{m}].primitives[{p}].{key}"
                );
            }
            let semantics = |v: &Value| -> Vec<String> {
                let mut k: Vec<String> = v["attributes"].as_object().unwrap().keys().cloned().collect();
                k.retain(|s| s != "TANGENT");
                k.sort();
                k
            };
            assert_eq!(
                semantics(x),
                semantics(y),
                "{name}: meshes[{m}].primitives[{p}] attributes"
            );
            assert_eq!(
                list(x, "targets").len(),
                list(y, "targets").len(),
                "{name}: meshes[{m}].primitives[{p}] morph targets"
            );
        }
    }
    // Skins: joints, skeleton, names.
    let (si, so) = (list(input, "skins"), list(output, "skins"));
    assert_eq!(si.len(), so.len(), "{name}: skin count");
    for (a, b) in si.iter().zip(so) {
        for key in ["joints", "skeleton", "name", "extras"] {
            assert_eq!(a.get(key), b.get(key), "{name}: skin {key}");
        }
        assert_eq!(
            a.get("inverseBindMatrices").is_some(),
            b.get("inverseBindMatrices").is_some() || moved,
            "{name}: inverse bind matrices"
        );
    }
    // Animations: channel count and targets, and each sampler's key times (accessor count and
    // bounds: the input accessor itself is kept).
    let (ai, ao) = (list(input, "animations"), list(output, "animations"));
    assert_eq!(ai.len(), ao.len(), "{name}: animation count");
    for (k, (a, b)) in ai.iter().zip(ao).enumerate() {
        assert_eq!(a.get("name"), b.get("name"), "{name}: animation {k} name");
        let (ca, cb) = (list(a, "channels"), list(b, "channels"));
        assert_eq!(ca.len(), cb.len(), "{name}: animation {k} channel count");
        for (x, y) in ca.iter().zip(cb) {
            assert_eq!(x["target"], y["target"], "{name}: animation {k} channel target");
            let (sx, sy) = (
                &a["samplers"][x["sampler"].as_u64().unwrap() as usize],
                &b["samplers"][y["sampler"].as_u64().unwrap() as usize],
            );
            assert_eq!(
                sx.get("interpolation"),
                sy.get("interpolation"),
                "{name}: animation {k} interpolation"
            );
            let (ti, to) = (
                sx["input"].as_u64().unwrap() as usize,
                sy["input"].as_u64().unwrap() as usize,
            );
            for key in ["count", "min", "max", "componentType", "type"] {
                assert_eq!(
                    input["accessors"][ti][key], output["accessors"][to][key],
                    "{name}: key times {key}"
                );
            }
        }
    }
    // Extensions: kept, or dropped with a warning naming each.
    for key in ["extensionsUsed", "extensionsRequired"] {
        let kept: Vec<&Value> = list(output, key).iter().collect();
        for e in list(input, key) {
            if !kept.contains(&e) {
                let e = e.as_str().unwrap();
                assert!(
                    warnings.iter().any(|w| w.contains(e)),
                    "{name}: {e} dropped without a warning ({warnings:?})"
                );
            }
        }
        for e in &kept {
            assert!(list(input, key).contains(e), "{name}: {key} gained {e}");
        }
    }
}

/// The validator's error and warning codes per file (tools/validate_report.mjs), or None
/// where node or the validator is missing (a failure in CI).
fn validator_codes(files: &[PathBuf]) -> Option<Vec<(Vec<String>, Vec<String>)>> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    if !root.join("node_modules/gltf-validator").is_dir() {
        assert!(
            !common::in_ci(),
            "node_modules/gltf-validator missing: run npm ci (required in CI)"
        );
        eprintln!("SKIPPED validator: node_modules/gltf-validator missing (run npm ci)");
        return None;
    }
    let out = std::process::Command::new("node")
        .arg(root.join("tools/validate_report.mjs"))
        .args(files)
        .output()
        .expect("node runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8_lossy(&out.stdout);
    let codes = |v: &Value| -> Vec<String> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|s| s.as_str().unwrap().split(' ').next().unwrap().to_string())
            .collect()
    };
    Some(
        text.lines()
            .map(|l| {
                let r: Value = serde_json::from_str(l).unwrap();
                (codes(&r["errors"]), codes(&r["warnings"]))
            })
            .collect(),
    )
}

/// Each output: 0 errors and no warning code its input's report lacks.
fn assert_validates_like(pairs: &[(PathBuf, PathBuf)]) {
    let files: Vec<PathBuf> = pairs.iter().flat_map(|(a, b)| [a.clone(), b.clone()]).collect();
    let Some(codes) = validator_codes(&files) else {
        return;
    };
    for (k, (input, output)) in pairs.iter().enumerate() {
        let ((_, wi), (eo, wo)) = (&codes[2 * k], &codes[2 * k + 1]);
        assert!(eo.is_empty(), "{}: validator errors {eo:?}", output.display());
        let new: Vec<&String> = wo.iter().filter(|w| !wi.contains(w)).collect();
        assert!(
            new.is_empty(),
            "{}: new validator warnings {new:?}",
            output.display()
        );
        eprintln!(
            "{}: 0 errors, warnings {wo:?} (input {}: {wi:?})",
            output.display(),
            input.display()
        );
    }
}

fn options() -> Options {
    let mut o = Options {
        texture: false,
        finetune: false,
        ..Default::default()
    };
    o.fit.steps = 5;
    o.fit.points = 256;
    o
}

/// A geometry-only stylize of `model` towards `target`, exported by editing its document.
fn stylize(
    gpu: &stylenet::gpu::Gpu,
    model: &LoadedModel,
    target: &LoadedModel,
) -> (pipeline::Outcome, Vec<u8>, Vec<String>) {
    let outcome = pollster::block_on(pipeline::run(
        gpu,
        None,
        None,
        &model.mesh,
        &target.mesh,
        ["source", "target"],
        Err(String::new()),
        &options(),
        &mut |_| true,
    ))
    .unwrap_or_else(|e| panic!("{}: stylize: {e}", model.info.file));
    assert!(outcome.field.is_some(), "fit mode gives its field");
    let (glb, warnings) = io::export_model(model, &outcome.mesh, outcome.field.as_ref())
        .unwrap_or_else(|e| panic!("{}: export: {e}", model.info.file));
    (outcome, glb, warnings)
}

/// The output's flattened geometry is the mesh that was exported (to 1e-4 of the diagonal):
/// node transforms, moved pivots, split instances and skins all undone correctly.
fn assert_geometry(name: &str, expected: &stylenet::Mesh, glb: &[u8]) {
    let back = reimport(glb).mesh;
    assert_eq!(back.vertex_count(), expected.vertex_count(), "{name}: vertices");
    assert_eq!(back.triangles, expected.triangles, "{name}: triangles");
    let tol = 1e-4 * expected.diagonal();
    let worst = back
        .positions
        .iter()
        .zip(&expected.positions)
        .map(|(p, q)| (glam::Vec3::from(*p) - glam::Vec3::from(*q)).length())
        .fold(0.0f32, f32::max);
    assert!(
        worst <= tol,
        "{name}: re-imported vertices differ by up to {worst} (tolerance {tol})"
    );
}

/// Rigs: each joint and animated node of the output sits at the warp field's image of where
/// it was.
fn assert_rig_follows(
    name: &str,
    model: &LoadedModel,
    input: &Value,
    output: &Value,
    outcome: &pipeline::Outcome,
) {
    let field = outcome.field.as_ref().unwrap();
    let world = |doc: &Value| world_matrices(doc);
    let (wi, wo) = (world(input), world(output));
    let diag = model.mesh.diagonal();
    let mut checked = 0;
    let mut animated: Vec<usize> = list(input, "animations")
        .iter()
        .flat_map(|a| {
            list(a, "channels")
                .iter()
                .map(|c| c["target"]["node"].as_u64().unwrap() as usize)
        })
        .collect();
    animated.extend(
        list(input, "skins")
            .iter()
            .flat_map(|s| list(s, "joints").iter().map(|j| j.as_u64().unwrap() as usize)),
    );
    animated.sort();
    animated.dedup();
    for &j in &animated {
        let o = wi[j].w_axis.truncate();
        let expect = field.eval(o).0;
        let got = wo[j].w_axis.truncate();
        assert!(
            got.distance(expect) <= 1e-4 * diag,
            "{name}: node {j} at {got}, the warp puts it at {expect}"
        );
        checked += 1;
    }
    eprintln!("{name}: {checked} joints and pivots where the warp field puts them");
}

fn translation(node: &Value) -> glam::Vec3 {
    match node["matrix"].as_array() {
        Some(m) => glam::Vec3::new(
            m[12].as_f64().unwrap() as f32,
            m[13].as_f64().unwrap() as f32,
            m[14].as_f64().unwrap() as f32,
        ),
        None => node["translation"].as_array().map_or(glam::Vec3::ZERO, |t| {
            glam::Vec3::from([0, 1, 2].map(|k| t[k].as_f64().unwrap() as f32))
        }),
    }
}

fn local_matrix(node: &Value) -> glam::Mat4 {
    if let Some(m) = node["matrix"].as_array() {
        let a: Vec<f32> = m.iter().map(|v| v.as_f64().unwrap() as f32).collect();
        return glam::Mat4::from_cols_slice(&a);
    }
    let v = |key: &str, d: &[f32]| -> Vec<f32> {
        node[key].as_array().map_or(d.to_vec(), |a| {
            a.iter().map(|x| x.as_f64().unwrap() as f32).collect()
        })
    };
    let (t, r, s) = (
        v("translation", &[0.0; 3]),
        v("rotation", &[0.0, 0.0, 0.0, 1.0]),
        v("scale", &[1.0; 3]),
    );
    glam::Mat4::from_scale_rotation_translation(
        glam::Vec3::from_slice(&s),
        glam::Quat::from_slice(&r),
        glam::Vec3::from_slice(&t),
    )
}

fn world_matrices(doc: &Value) -> Vec<glam::Mat4> {
    let nodes = list(doc, "nodes");
    let mut parent = vec![None; nodes.len()];
    for (i, n) in nodes.iter().enumerate() {
        for c in list(n, "children") {
            parent[c.as_u64().unwrap() as usize] = Some(i);
        }
    }
    (0..nodes.len())
        .map(|mut i| {
            let mut m = local_matrix(&nodes[i]);
            while let Some(p) = parent[i] {
                m = local_matrix(&nodes[p]) * m;
                i = p;
            }
            m
        })
        .collect()
}

/// Where joints were held at their rest translation by their keys, they still are.
fn assert_keys_follow(name: &str, input: &Value, input_bin: &[u8], output: &Value, output_bin: &[u8]) {
    let mut held = 0;
    for (ai, ao) in list(input, "animations").iter().zip(list(output, "animations")) {
        for (ci, co) in list(ai, "channels").iter().zip(list(ao, "channels")) {
            if ci["target"]["path"] != "translation" {
                continue;
            }
            let node = ci["target"]["node"].as_u64().unwrap() as usize;
            let si = &ai["samplers"][ci["sampler"].as_u64().unwrap() as usize];
            let so = &ao["samplers"][co["sampler"].as_u64().unwrap() as usize];
            if si.get("interpolation").and_then(Value::as_str) == Some("CUBICSPLINE") {
                continue;
            }
            let (vi, vo) = (
                floats(input, input_bin, si["output"].as_u64().unwrap() as usize),
                floats(output, output_bin, so["output"].as_u64().unwrap() as usize),
            );
            let (ri, ro) = (
                translation(&input["nodes"][node]),
                translation(&output["nodes"][node]),
            );
            let scale = ri.length().max(1e-3);
            for (ki, ko) in vi.chunks_exact(3).zip(vo.chunks_exact(3)) {
                if glam::Vec3::from_slice(ki).distance(ri) <= 1e-5 * scale {
                    let d = glam::Vec3::from_slice(ko).distance(ro);
                    assert!(
                        d <= 1e-4 * scale.max(ro.length()),
                        "{name}: node {node} key snaps back ({d})"
                    );
                    held += 1;
                }
            }
        }
    }
    eprintln!("{name}: {held} translation keys at rest follow the moved joints");
}

fn glb_of(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap()
}

#[test]
fn every_shared_model_keeps_its_document_through_convert_and_stylize() {
    let Some(dir) = common::assets() else { return };
    let out = common::out_dir("asset-fidelity");
    let gpu = common::gpu();
    let target = io::load_path(&dir.join("Duck/Duck.gltf")).unwrap();
    let mut pairs = Vec::new();
    for path in common::shared_models(&dir) {
        let name = path.strip_prefix(&dir).unwrap().display().to_string();
        let model = io::load_path(&path).unwrap_or_else(|e| panic!("{e}"));
        let input = json_of(&glb_of(&path));

        // Round trip: everything kept, the geometry unchanged.
        let (glb, warnings) = io::export_model(&model, &model.mesh, None).unwrap();
        let output = json_of(&glb);
        assert_kept(&name, &input, &output, &warnings, false);
        assert_eq!(
            input["accessors"], output["accessors"],
            "{name}: round trip changed accessors"
        );
        assert_geometry(&name, &model.mesh, &glb);
        let file = out
            .join(name.replace(['/', '\\'], "_"))
            .with_extension("convert.glb");
        std::fs::write(&file, &glb).unwrap();
        pairs.push((path.clone(), file));

        // Geometry-only stylize.
        let (outcome, glb, warnings) = stylize(&gpu, &model, &target);
        let output = json_of(&glb);
        assert_kept(&name, &input, &output, &warnings, true);
        // What the edit replaced is gone (the shared models use only extensions whose
        // references the editor knows): no more unused accessors or views than the input had.
        let (ui, uo) = (unreferenced(&input), unreferenced(&output));
        assert!(
            uo.0 <= ui.0 && uo.1 <= ui.1,
            "{name}: unused accessors, views {ui:?} -> {uo:?}"
        );
        assert_geometry(&name, &outcome.mesh, &glb);
        assert_rig_follows(&name, &model, &input, &output, &outcome);
        if path.extension().is_some_and(|e| e == "glb") {
            eprintln!("{name}: {} bytes in, {} out", glb_of(&path).len(), glb.len());
            assert_keys_follow(&name, &input, glb_bin(&glb_of(&path)), &output, glb_bin(&glb));
        }
        eprintln!(
            "{name}: kept {} nodes, {} materials, {} skins, {} animations, {} meshes (was {}); warnings {warnings:?}",
            list(&output, "nodes").len(),
            list(&output, "materials").len(),
            list(&output, "skins").len(),
            list(&output, "animations").len(),
            list(&output, "meshes").len(),
            list(&input, "meshes").len(),
        );
        let file = out
            .join(name.replace(['/', '\\'], "_"))
            .with_extension("stylized.glb");
        std::fs::write(&file, &glb).unwrap();
        pairs.push((path, file));
    }
    assert_validates_like(&pairs);
}

/// A cube with two morph targets on the third level of a hierarchy, a camera on the second,
/// a light on the root (KHR_lights_punctual), a translation animation on the middle node, an
/// unknown extension and extras: what the shared models lack (issue 17 item 7).
fn fixture() -> Vec<u8> {
    let mut positions = Vec::new();
    let mut indices: Vec<u16> = Vec::new();
    // 6 faces x 4 vertices (flat normals), so normals and UVs are per face.
    let faces: [([f32; 3], [f32; 3], [f32; 3]); 6] = [
        ([1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]),
        ([-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]),
        ([0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]),
        ([0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]),
        ([0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]),
        ([0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]),
    ];
    let (mut normals, mut uvs) = (Vec::new(), Vec::new());
    for (n, u, v) in faces {
        let base = positions.len() as u16;
        for (a, b) in [(-1.0f32, -1.0f32), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
            positions.push([0, 1, 2].map(|k| 0.5 * (n[k] + a * u[k] + b * v[k]) * [1.0, 0.6, 0.8][k]));
            normals.push(n);
            uvs.push([0.5 * (a + 1.0), 0.5 * (b + 1.0)]);
        }
        indices.extend([base, base + 1, base + 2, base, base + 2, base + 3]);
    }
    let morph_a: Vec<[f32; 3]> = positions
        .iter()
        .map(|p| [0.0, if p[1] > 0.0 { 0.2 } else { 0.0 }, 0.0])
        .collect();
    let morph_b: Vec<[f32; 3]> = positions.iter().map(|p| [p[0] * 0.1, 0.0, 0.0]).collect();
    let morph_b_normals: Vec<[f32; 3]> = normals.iter().map(|n| [0.0, 0.1 * n[0], -0.1 * n[1]]).collect();
    let times = [0.0f32, 0.5, 1.0];
    let keys = [[0.0f32, 0.5, 0.0], [0.0, 0.6, 0.0], [0.0, 0.5, 0.0]];
    let mut bin = Vec::new();
    let mut views = Vec::new();
    let mut push = |bytes: &[u8], target: Option<u32>| {
        let mut v = json!({ "buffer": 0, "byteOffset": bin.len(), "byteLength": bytes.len() });
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        bin.extend_from_slice(bytes);
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        views.push(v);
        views.len() - 1
    };
    let bounds = |v: &[[f32; 3]]| {
        let lo = [0, 1, 2].map(|k| v.iter().map(|p| p[k]).fold(f32::INFINITY, f32::min));
        let hi = [0, 1, 2].map(|k| v.iter().map(|p| p[k]).fold(f32::NEG_INFINITY, f32::max));
        (lo, hi)
    };
    let vp = push(bytemuck::cast_slice(&positions), Some(34962));
    let vn = push(bytemuck::cast_slice(&normals), Some(34962));
    let vt = push(bytemuck::cast_slice(&uvs), Some(34962));
    let vi = push(bytemuck::cast_slice(&indices), Some(34963));
    let va = push(bytemuck::cast_slice(&morph_a), Some(34962));
    let vb = push(bytemuck::cast_slice(&morph_b), Some(34962));
    let vbn = push(bytemuck::cast_slice(&morph_b_normals), Some(34962));
    let vtime = push(bytemuck::cast_slice(&times), None);
    let vkey = push(bytemuck::cast_slice(&keys), None);
    let (lo, hi) = bounds(&positions);
    let (alo, ahi) = bounds(&morph_a);
    let (blo, bhi) = bounds(&morph_b);
    let n = positions.len();
    let doc = json!({
        "asset": { "version": "2.0", "generator": "asset_fidelity fixture" },
        "extensionsUsed": ["KHR_lights_punctual", "EXT_example_unknown"],
        "extensions": { "KHR_lights_punctual": { "lights": [{ "type": "point", "color": [1.0, 0.9, 0.8], "intensity": 5.0, "name": "lamp" }] } },
        "extras": { "author": "test" },
        "scene": 0,
        "scenes": [{ "nodes": [0], "name": "scene" }],
        "nodes": [
            { "name": "root", "children": [1], "extensions": { "KHR_lights_punctual": { "light": 0 } }, "scale": [2.0, 2.0, 2.0] },
            { "name": "middle", "children": [2], "camera": 0, "translation": [0.0, 0.5, 0.0], "rotation": [0.0, 0.38268343, 0.0, 0.9238795] },
            { "name": "leaf", "mesh": 0, "translation": [0.3, 0.0, 0.0], "extras": { "tag": "leaf" }, "extensions": { "EXT_example_unknown": { "value": 7 } } }
        ],
        "cameras": [{ "type": "perspective", "perspective": { "yfov": 0.8, "znear": 0.01, "zfar": 100.0, "aspectRatio": 1.5 }, "name": "eye" }],
        "meshes": [{
            "name": "box",
            "weights": [0.25, 0.5],
            "extras": { "targetNames": ["lift", "widen"] },
            "primitives": [{
                "attributes": { "POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2 },
                "indices": 3,
                "material": 0,
                "targets": [{ "POSITION": 4 }, { "POSITION": 5, "NORMAL": 8 }]
            }]
        }],
        "materials": [{ "name": "paint", "pbrMetallicRoughness": { "baseColorFactor": [0.8, 0.3, 0.2, 1.0], "metallicFactor": 0.0 }, "extras": { "kind": "paint" } }],
        "animations": [{
            "name": "bob",
            "channels": [{ "sampler": 0, "target": { "node": 1, "path": "translation" } }],
            "samplers": [{ "input": 6, "output": 7, "interpolation": "LINEAR" }]
        }],
        "accessors": [
            { "bufferView": vp, "componentType": 5126, "count": n, "type": "VEC3", "min": lo, "max": hi },
            { "bufferView": vn, "componentType": 5126, "count": n, "type": "VEC3" },
            { "bufferView": vt, "componentType": 5126, "count": n, "type": "VEC2" },
            { "bufferView": vi, "componentType": 5123, "count": indices.len(), "type": "SCALAR" },
            { "bufferView": va, "componentType": 5126, "count": n, "type": "VEC3", "min": alo, "max": ahi },
            { "bufferView": vb, "componentType": 5126, "count": n, "type": "VEC3", "min": blo, "max": bhi },
            { "bufferView": vtime, "componentType": 5126, "count": 3, "type": "SCALAR", "min": [0.0], "max": [1.0] },
            { "bufferView": vkey, "componentType": 5126, "count": 3, "type": "VEC3" },
            { "bufferView": vbn, "componentType": 5126, "count": n, "type": "VEC3" }
        ],
        "bufferViews": views,
        "buffers": [{ "byteLength": bin.len() }],
    });
    glb(&doc, &bin)
}

fn glb(doc: &Value, bin: &[u8]) -> Vec<u8> {
    let json = serde_json::to_vec(doc).unwrap();
    let mut j = json.clone();
    while !j.len().is_multiple_of(4) {
        j.push(b' ');
    }
    let total = 12 + 8 + j.len() + 8 + bin.len();
    let mut out = Vec::new();
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(j.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&j);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(bin);
    out
}

#[test]
fn a_fixture_with_morphs_lights_a_camera_and_a_hierarchy_keeps_them() {
    let out = common::out_dir("asset-fidelity-fixture");
    let bytes = fixture();
    let input_path = out.join("fixture.glb");
    std::fs::write(&input_path, &bytes).unwrap();
    let model = io::load_path(&input_path).unwrap_or_else(|e| panic!("{e}"));
    let input = json_of(&bytes);
    let (glb, warnings) = io::export_model(&model, &model.mesh, None).unwrap();
    let output = json_of(&glb);
    assert_kept("fixture", &input, &output, &warnings, false);
    assert!(warnings.is_empty(), "{warnings:?}");
    let convert = out.join("fixture.convert.glb");
    std::fs::write(&convert, &glb).unwrap();

    // Stylized after a duck-like blob: the synthetic demo target needs no shared files.
    let gpu = common::gpu();
    let (_, target_mesh) = stylenet::demo::demo_pair();
    let target = LoadedModel {
        mesh: target_mesh,
        info: Default::default(),
        warnings: Vec::new(),
        source: None,
    };
    let (outcome, glb, warnings) = stylize(&gpu, &model, &target);
    let output = json_of(&glb);
    assert_kept("fixture", &input, &output, &warnings, true);
    assert_geometry("fixture", &outcome.mesh, &glb);
    assert_rig_follows("fixture", &model, &input, &output, &outcome);
    assert_keys_follow("fixture", &input, glb_bin(&bytes), &output, glb_bin(&glb));
    // Morph deltas mapped by the warp's Jacobian: new accessors, same count, not all equal.
    let prim = &output["meshes"][0]["primitives"][0];
    let t0 = prim["targets"][0]["POSITION"].as_u64().unwrap() as usize;
    assert_ne!(t0, 4, "the morph deltas were not mapped through the warp");
    let (before, after) = (
        floats(&input, glb_bin(&bytes), 4),
        floats(&output, glb_bin(&glb), t0),
    );
    assert_eq!(before.len(), after.len());
    assert!(before != after);
    let n1 = prim["targets"][1]["NORMAL"].as_u64().unwrap() as usize;
    assert_ne!(n1, 8, "the morph normal deltas were not mapped through the warp");
    let stylized = out.join("fixture.stylized.glb");
    std::fs::write(&stylized, &glb).unwrap();
    assert_validates_like(&[(input_path.clone(), convert), (input_path, stylized)]);
}

/// Without an input document (the synthetic demo meshes) export is what it was.
#[test]
fn meshes_without_a_document_export_as_before() {
    let (src, _) = stylenet::demo::demo_pair();
    let model = LoadedModel {
        mesh: src.clone(),
        info: Default::default(),
        warnings: Vec::new(),
        source: None,
    };
    let (glb, warnings) = io::export_model(&model, &src, None).unwrap();
    assert!(warnings.is_empty());
    assert!(glb == io::export_glb(&src).unwrap());
}

/// One clip's pose at time `t` (linear keys; rotations normalized-lerped, fine at key
/// spacing): every node's local matrix, channels overriding the rest TRS.
fn posed_locals(doc: &gltf::Document, bin: &[u8], anim: &gltf::Animation, t: f32) -> Vec<glam::Mat4> {
    let mut trs: Vec<(glam::Vec3, glam::Quat, glam::Vec3)> = doc
        .nodes()
        .map(|n| {
            let (t, r, s) = n.transform().decomposed();
            (t.into(), glam::Quat::from_array(r), s.into())
        })
        .collect();
    for c in anim.channels() {
        let reader = c.reader(|_| Some(bin));
        let times: Vec<f32> = reader.read_inputs().unwrap().collect();
        let k = times
            .partition_point(|&x| x <= t)
            .clamp(1, times.len().max(2) - 1);
        let (k0, k1) = (k - 1, k.min(times.len() - 1));
        let f = if times[k1] > times[k0] {
            ((t - times[k0]) / (times[k1] - times[k0])).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let cubic = c.sampler().interpolation() == gltf::animation::Interpolation::CubicSpline;
        let pick = |i: usize| if cubic { 3 * i + 1 } else { i };
        let node = c.target().node().index();
        use gltf::animation::util::ReadOutputs as O;
        match reader.read_outputs().unwrap() {
            O::Translations(v) => {
                let v: Vec<glam::Vec3> = v.map(glam::Vec3::from).collect();
                trs[node].0 = v[pick(k0)].lerp(v[pick(k1)], f);
            }
            O::Rotations(r) => {
                let r: Vec<glam::Quat> = r.into_f32().map(glam::Quat::from_array).collect();
                trs[node].1 = r[pick(k0)].slerp(r[pick(k1)], f).normalize();
            }
            O::Scales(v) => {
                let v: Vec<glam::Vec3> = v.map(glam::Vec3::from).collect();
                trs[node].2 = v[pick(k0)].lerp(v[pick(k1)], f);
            }
            O::MorphTargetWeights(_) => {}
        }
    }
    trs.into_iter()
        .map(|(t, r, s)| glam::Mat4::from_scale_rotation_translation(s, r, t))
        .collect()
}

/// Skinned vertices of `glb`'s first skinned primitive with the given node locals.
fn skinned(
    doc: &gltf::Document,
    bin: &[u8],
    locals: &[glam::Mat4],
) -> Option<(Vec<glam::Vec3>, Vec<[u32; 3]>)> {
    let mut parent = vec![None; locals.len()];
    for n in doc.nodes() {
        for c in n.children() {
            parent[c.index()] = Some(n.index());
        }
    }
    let world: Vec<glam::Mat4> = (0..locals.len())
        .map(|mut i| {
            let mut m = locals[i];
            while let Some(p) = parent[i] {
                m = locals[p] * m;
                i = p;
            }
            m
        })
        .collect();
    let node = doc.nodes().find(|n| n.skin().is_some() && n.mesh().is_some())?;
    let skin = node.skin()?;
    let ibms: Vec<glam::Mat4> = skin
        .reader(|_| Some(bin))
        .read_inverse_bind_matrices()?
        .map(|m| glam::Mat4::from_cols_array_2d(&m))
        .collect();
    let joints: Vec<glam::Mat4> = skin
        .joints()
        .zip(&ibms)
        .map(|(j, ibm)| world[j.index()] * *ibm)
        .collect();
    let prim = node.mesh()?.primitives().next()?;
    let r = prim.reader(|_| Some(bin));
    let positions: Vec<glam::Vec3> = r.read_positions()?.map(glam::Vec3::from).collect();
    let js: Vec<[u16; 4]> = r.read_joints(0)?.into_u16().collect();
    let ws: Vec<[f32; 4]> = r.read_weights(0)?.into_f32().collect();
    let posed: Vec<glam::Vec3> = positions
        .iter()
        .enumerate()
        .map(|(v, p)| {
            let m = (0..4).fold(glam::Mat4::ZERO, |acc, c| {
                acc + joints[js[v][c] as usize] * ws[v][c]
            });
            m.transform_point3(*p)
        })
        .collect();
    let idx: Vec<u32> = match r.read_indices() {
        Some(i) => i.into_u32().collect(),
        None => (0..positions.len() as u32).collect(),
    };
    Some((posed, idx.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()))
}

/// The 1st and 99th percentiles of the ratio of an edge's length posed to its length at rest
/// (extremes are a few sliver edges in blend regions: percentiles say whether the surface tears).
fn edge_ratios(rest: &[glam::Vec3], posed: &[glam::Vec3], tris: &[[u32; 3]]) -> (f32, f32) {
    let mut r = Vec::new();
    for t in tris {
        for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
            let (a, b) = (a as usize, b as usize);
            let r0 = rest[a].distance(rest[b]);
            if r0 > 1e-6 {
                r.push(posed[a].distance(posed[b]) / r0);
            }
        }
    }
    r.sort_by(|x, y| x.total_cmp(y));
    (r[r.len() / 100], r[r.len() * 99 / 100])
}

/// The stylized rigs play their own clips without tearing: at several times of each clip the
/// edges of the posed stylized mesh stretch and shrink (relative to its own rest pose, 1st and
/// 99th percentiles) within a margin of what the source's do under the same clip.
#[test]
fn stylized_rigs_play_their_clips_without_tearing() {
    let Some(dir) = common::assets() else { return };
    let gpu = common::gpu();
    let target = io::load_path(&dir.join("Duck/Duck.gltf")).unwrap();
    for name in ["CesiumMan.glb", "Fox.glb"] {
        let path = dir.join(name);
        let model = io::load_path(&path).unwrap();
        let (_, glb, _) = stylize(&gpu, &model, &target);
        let input = glb_of(&path);
        let (gi, go) = (
            gltf::Gltf::from_slice(&input).unwrap(),
            gltf::Gltf::from_slice(&glb).unwrap(),
        );
        let (bi, bo) = (gi.blob.as_deref().unwrap(), go.blob.as_deref().unwrap());
        let rest = |g: &gltf::Gltf, b: &[u8]| {
            let locals: Vec<glam::Mat4> = g
                .document
                .nodes()
                .map(|n| glam::Mat4::from_cols_array_2d(&n.transform().matrix()))
                .collect();
            skinned(&g.document, b, &locals).unwrap()
        };
        let ((ri, tris), (ro, _)) = (rest(&gi, bi), rest(&go, bo));
        for (ai, ao) in gi.document.animations().zip(go.document.animations()) {
            let end = ai
                .channels()
                .filter_map(|c| c.sampler().input().max())
                .filter_map(|m| m[0].as_f64())
                .fold(0.0, f64::max) as f32;
            for t in [0.0, 0.3 * end, 0.6 * end, 0.9 * end] {
                let pi = skinned(&gi.document, bi, &posed_locals(&gi.document, bi, &ai, t))
                    .unwrap()
                    .0;
                let po = skinned(&go.document, bo, &posed_locals(&go.document, bo, &ao, t))
                    .unwrap()
                    .0;
                let (lo_i, hi_i) = edge_ratios(&ri, &pi, &tris);
                let (lo_o, hi_o) = edge_ratios(&ro, &po, &tris);
                assert!(
                    hi_o <= 1.4 * hi_i.max(1.0) && lo_o >= 0.75 * lo_i.min(1.0),
                    "{name} clip {:?} t={t}: stylized edges stretch {lo_o}..{hi_o}, the source's {lo_i}..{hi_i}",
                    ai.name()
                );
                eprintln!("{name} clip {:?} t={t:.2}: edge ratios stylized {lo_o:.3}..{hi_o:.3}, source {lo_i:.3}..{hi_i:.3}", ai.name());
            }
        }
    }
}

/// A base-colour texture that another slot reuses (emissive here, as some exporters write):
/// the restyled pixels go to a new image for the base colour only; the emissive map keeps the
/// original.
#[test]
fn a_restyled_texture_shared_with_another_slot_is_split() {
    let bytes = fixture();
    let (mut doc, mut bin) = (json_of(&bytes), glb_bin(&bytes).to_vec());
    let image = stylenet::mesh::Image {
        name: "paint".into(),
        width: 4,
        height: 4,
        rgba: (0..64).map(|i| (i * 4) as u8).collect(),
    };
    let png = io::encode_png(&image).unwrap();
    let views = doc["bufferViews"].as_array_mut().unwrap();
    views.push(json!({ "buffer": 0, "byteOffset": bin.len(), "byteLength": png.len() }));
    let view = views.len() - 1;
    bin.extend_from_slice(&png);
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    doc["buffers"][0]["byteLength"] = json!(bin.len());
    doc["images"] = json!([{ "bufferView": view, "mimeType": "image/png", "name": "paint" }]);
    doc["textures"] = json!([{ "source": 0 }]);
    doc["materials"][0]["pbrMetallicRoughness"]["baseColorTexture"] = json!({ "index": 0 });
    doc["materials"][0]["emissiveTexture"] = json!({ "index": 0 });
    doc["materials"][0]["emissiveFactor"] = json!([1.0, 1.0, 1.0]);
    let input = glb(&doc, &bin);
    let out = common::out_dir("asset-fidelity-shared-texture");
    let input_path = out.join("shared-texture.glb");
    std::fs::write(&input_path, &input).unwrap();
    let model = io::load_path(&input_path).unwrap_or_else(|e| panic!("{e}"));
    let mut restyled = model.mesh.clone();
    for v in restyled.images[0].rgba.iter_mut() {
        *v = 255 - *v;
    }
    let (glb, _) = io::export_model(&model, &restyled, None).unwrap();
    let output = json_of(&glb);
    let material = &output["materials"][0];
    let source_of =
        |info: &Value| output["textures"][info["index"].as_u64().unwrap() as usize]["source"].as_u64();
    assert_eq!(
        source_of(&material["emissiveTexture"]),
        Some(0),
        "the emissive map keeps the original"
    );
    assert_eq!(
        source_of(&material["pbrMetallicRoughness"]["baseColorTexture"]),
        Some(1)
    );
    let back = reimport(&glb);
    assert!(
        back.mesh.images[0].rgba == restyled.images[0].rgba,
        "the base colour is the restyled image"
    );
    let path = out.join("shared-texture.out.glb");
    std::fs::write(&path, &glb).unwrap();
    assert_validates_like(&[(input_path, path)]);
}

/// A mesh that no longer matches its document (another stage changed its vertices) is written
/// rebuilt, with a warning; one that is inconsistent in itself gives an error, never a panic.
#[test]
fn a_mesh_that_no_longer_matches_its_document_is_exported_rebuilt() {
    let bytes = fixture();
    let out = common::out_dir("asset-fidelity-mismatch");
    let path = out.join("fixture.glb");
    std::fs::write(&path, &bytes).unwrap();
    let model = io::load_path(&path).unwrap();
    // One vertex more than the document's primitive has.
    let mut more = model.mesh.clone();
    more.positions.push([0.0; 3]);
    more.normals.push([0.0, 1.0, 0.0]);
    more.uvs.push([0.0; 2]);
    more.welded.push(0);
    more.primitives[0].vertex_count += 1;
    let (_, warnings) = io::export_model(&model, &more, None).unwrap_or_else(|e| panic!("{e}"));
    assert!(warnings.iter().any(|w| w.contains("rebuilt")), "{warnings:?}");
    // Triangles past the end of the mesh.
    let mut broken = model.mesh.clone();
    broken.primitives[0].triangle_count += 5;
    let e = io::export_model(&model, &broken, None).unwrap_err();
    assert!(e.contains("outside the mesh"), "{e}");
}
