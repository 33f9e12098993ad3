//! Bad input, natively: every case gives `<file>: <specific problem>` from the library and
//! `error: <file>: <problem>` with exit status 1 from the CLI, never a panic.

mod common;

use common::{tiny_gltf, QUAD, QUAD_INDICES};
use serde_json::json;
use std::path::PathBuf;
use stylenet::io::{self, FileSet};

/// (file name, bytes, companion files, expected fragment of the problem).
type Case = (&'static str, Vec<u8>, Vec<(&'static str, Vec<u8>)>, &'static str);

fn glb_of(json: &[u8], bin: &[u8]) -> Vec<u8> {
    let mut j = json.to_vec();
    while j.len() % 4 != 0 {
        j.push(b' ');
    }
    let mut b = bin.to_vec();
    while b.len() % 4 != 0 {
        b.push(0);
    }
    let total = 12 + 8 + j.len() + if b.is_empty() { 0 } else { 8 + b.len() };
    let mut out = b"glTF".to_vec();
    out.extend(2u32.to_le_bytes());
    out.extend((total as u32).to_le_bytes());
    out.extend((j.len() as u32).to_le_bytes());
    out.extend(b"JSON");
    out.extend(&j);
    if !b.is_empty() {
        out.extend((b.len() as u32).to_le_bytes());
        out.extend(b"BIN\0");
        out.extend(&b);
    }
    out
}

/// The quad file with one edit applied to its JSON.
fn tweak(edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
    let mut doc: serde_json::Value =
        serde_json::from_slice(&tiny_gltf(&QUAD, Some(&QUAD_INDICES), 4, json!({}))).unwrap();
    edit(&mut doc);
    serde_json::to_vec(&doc).unwrap()
}

/// The quad with UVs and a base-colour texture whose image is `png`, inline.
fn with_image(png: &[u8]) -> Vec<u8> {
    use base64::Engine;
    let uri = format!(
        "data:image/png;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(png)
    );
    tweak(|d| {
        d["meshes"][0]["primitives"][0]["material"] = json!(0);
        d["materials"] = json!([{ "pbrMetallicRoughness": { "baseColorTexture": { "index": 0 } } }]);
        d["textures"] = json!([{ "source": 0 }]);
        d["images"] = json!([{ "uri": uri }]);
    })
}

/// A real 1x1 PNG whose IHDR (CRC fixed up) declares `w` x `h`: what a decompression bomb
/// looks like to a decoder that trusts the header.
fn png_header_only(w: u32, h: u32) -> Vec<u8> {
    let tiny = stylenet::mesh::Image {
        name: "1px".into(),
        width: 1,
        height: 1,
        rgba: vec![255; 4],
    };
    let mut png = io::encode_png(&tiny).unwrap();
    // Signature (8), IHDR length (4), then "IHDR" + 13 bytes of data, then the CRC.
    png[16..20].copy_from_slice(&w.to_be_bytes());
    png[20..24].copy_from_slice(&h.to_be_bytes());
    let crc = crc32fast::hash(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    png
}

fn required(ext: &str) -> Vec<u8> {
    tiny_gltf(
        &QUAD,
        Some(&QUAD_INDICES),
        4,
        json!({ "extensionsUsed": [ext], "extensionsRequired": [ext] }),
    )
}

fn cases() -> Vec<Case> {
    let (demo, _) = stylenet::demo::demo_pair();
    let good_glb = io::export_glb(&demo).unwrap();
    let mut random = Vec::new();
    let mut x = 0x9e3779b9u32;
    for _ in 0..4096 {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        random.push(x as u8);
    }
    let duck_json = br#"{"asset":{"version":"2.0"},"scene":0,"scenes":[{"nodes":[0]}],"nodes":[{"mesh":0}],
        "meshes":[{"primitives":[{"attributes":{"POSITION":0,"TEXCOORD_0":1},"indices":2,"material":0}]}],
        "materials":[{"pbrMetallicRoughness":{"baseColorTexture":{"index":0}}}],
        "textures":[{"source":0}],"images":[{"uri":"tex.png"}],
        "accessors":[{"bufferView":0,"componentType":5126,"count":4,"type":"VEC3"},
                     {"bufferView":1,"componentType":5126,"count":4,"type":"VEC2"},
                     {"bufferView":2,"componentType":5125,"count":6,"type":"SCALAR"}],
        "bufferViews":[{"buffer":0,"byteOffset":0,"byteLength":48},{"buffer":0,"byteOffset":48,"byteLength":32},
                       {"buffer":0,"byteOffset":80,"byteLength":24}],
        "buffers":[{"byteLength":104,"uri":"quad.bin"}]}"#
        .to_vec();
    let mut quad_bin: Vec<u8> = bytemuck::cast_slice(&QUAD).to_vec();
    quad_bin.extend(bytemuck::cast_slice(&[
        [0.0f32, 0.0],
        [1.0, 0.0],
        [1.0, 1.0],
        [0.0, 1.0],
    ]));
    quad_bin.extend(bytemuck::cast_slice(&QUAD_INDICES));
    let nan = [
        [0.0, 0.0, 0.0],
        [f32::NAN, 0.0, 0.0],
        [1.0, 1.0, 0.0],
        [0.0, 1.0, 0.0],
    ];
    let inf = [
        [0.0, 0.0, 0.0],
        [f32::INFINITY, 0.0, 0.0],
        [1.0, 1.0, 0.0],
        [0.0, 1.0, 0.0],
    ];
    let degenerate = [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0], [3.0, 3.0, 3.0]];
    let mut bad_view = String::from_utf8(tiny_gltf(&QUAD, Some(&QUAD_INDICES), 4, json!({}))).unwrap();
    bad_view = bad_view.replace("\"byteLength\":24", "\"byteLength\":2400");
    let short_buffer = String::from_utf8(tiny_gltf(&QUAD, Some(&QUAD_INDICES), 4, json!({})))
        .unwrap()
        .replace("{\"byteLength\":72,", "{\"byteLength\":7200,");
    let mut v = vec![
        ("empty.glb", vec![], vec![], "the file is empty"),
        ("random.glb", random.clone(), vec![], "not a glTF or GLB file"),
        (
            "random-with-magic.glb",
            [b"glTF".as_slice(), &random].concat(),
            vec![],
            "corrupt or truncated GLB",
        ),
        (
            "truncated-12.glb",
            good_glb[..12].to_vec(),
            vec![],
            "corrupt or truncated GLB",
        ),
        (
            "truncated-100.glb",
            good_glb[..100].to_vec(),
            vec![],
            "corrupt or truncated GLB",
        ),
        (
            "truncated-half.glb",
            good_glb[..good_glb.len() / 2].to_vec(),
            vec![],
            "corrupt or truncated GLB",
        ),
        (
            "truncated-end.glb",
            good_glb[..good_glb.len() - 4].to_vec(),
            vec![],
            "corrupt or truncated GLB",
        ),
        (
            "not-gltf.gltf",
            br#"{"hello": "world"}"#.to_vec(),
            vec![],
            "not valid glTF JSON",
        ),
        (
            "broken-json.gltf",
            b"{\"asset\": {\"version\": ".to_vec(),
            vec![],
            "not valid glTF JSON",
        ),
        (
            "missing-bin.gltf",
            duck_json.clone(),
            vec![],
            "buffer 'quad.bin' is missing",
        ),
        (
            "missing-image.gltf",
            duck_json.clone(),
            vec![("quad.bin", quad_bin.clone())],
            "image 'tex.png' is missing",
        ),
        (
            "bad-image.gltf",
            duck_json,
            vec![
                ("quad.bin", quad_bin),
                ("tex.png", b"\x89PNG\r\n\x1a\nnope".to_vec()),
            ],
            "tex.png: corrupt",
        ),
        (
            "basisu.gltf",
            required("KHR_texture_basisu"),
            vec![],
            "requires the extension KHR_texture_basisu",
        ),
        (
            "points.gltf",
            tiny_gltf(&QUAD, None, 0, json!({})),
            vec![],
            "no triangles",
        ),
        (
            "lines.gltf",
            tiny_gltf(&QUAD, Some(&QUAD_INDICES), 1, json!({})),
            vec![],
            "no triangles",
        ),
        (
            "degenerate.gltf",
            tiny_gltf(&degenerate, Some(&QUAD_INDICES), 4, json!({})),
            vec![],
            "all 2 triangles are degenerate",
        ),
        (
            "nan.gltf",
            tiny_gltf(&nan, Some(&QUAD_INDICES), 4, json!({})),
            vec![],
            "1 of 4 positions that are NaN or infinite",
        ),
        (
            "inf.gltf",
            tiny_gltf(&inf, Some(&QUAD_INDICES), 4, json!({})),
            vec![],
            "NaN or infinite",
        ),
        (
            "index-range.gltf",
            tiny_gltf(&QUAD, Some(&[0, 1, 2, 0, 2, 7]), 4, json!({})),
            vec![],
            "index 7 is out of range (4 vertices)",
        ),
        (
            "view-oob.gltf",
            bad_view.into_bytes(),
            vec![],
            "bufferView 1 lies outside its buffer",
        ),
        (
            "buffer-short.gltf",
            short_buffer.into_bytes(),
            vec![],
            "buffer 0 is truncated: 7200 bytes declared, 72 present",
        ),
        (
            "cycle.gltf",
            tiny_gltf(
                &QUAD,
                Some(&QUAD_INDICES),
                4,
                json!({"nodes": [{"mesh": 0, "children": [1]}, {"children": [0]}]}),
            ),
            vec![],
            "cycle",
        ),
    ];
    // Hostile sizes and structures, each made by editing a valid file.
    let huge_count = tweak(|d| d["accessors"][0]["count"] = json!(1_000_000_000u64));
    let huge_buffer = tweak(|d| d["buffers"][0]["byteLength"] = json!(4_000_000_000u64));
    let negative = tweak(|d| d["bufferViews"][0]["byteOffset"] = json!(-16));
    let accessor_oob = tweak(|d| d["accessors"][0]["byteOffset"] = json!(40));
    let small_stride = tweak(|d| d["bufferViews"][0]["byteStride"] = json!(4));
    let float_indices = tweak(|d| d["accessors"][1]["componentType"] = json!(5126));
    let sparse = tweak(|d| {
        d["accessors"][0]["sparse"] = json!({"count": 1, "indices": {"bufferView": 1, "componentType": 5125},
                                              "values": {"bufferView": 0}})
    });
    let deep = tweak(|d| {
        let n = 1000;
        let mut nodes: Vec<serde_json::Value> = (0..n).map(|i| json!({ "children": [i + 1] })).collect();
        nodes.push(json!({ "mesh": 0 }));
        d["nodes"] = json!(nodes);
    });
    // 100,000 levels of nesting in extras (kept as raw JSON, never recursed into): no stack overflow,
    // and the file is judged on what it lacks.
    let deep_json = format!(
        r#"{{"asset":{{"version":"2.0"}},"extras":{}{}}}"#,
        "[".repeat(100_000),
        "]".repeat(100_000)
    )
    .into_bytes();
    let huge_png = with_image(&png_header_only(30_000, 30_000));
    let same = [[0.5f32, 0.5, 0.5]; 4];
    v.extend([
        (
            "huge-count.gltf",
            huge_count,
            vec![],
            "declares 1000000000 elements, over the limit",
        ),
        (
            "huge-buffer.gltf",
            huge_buffer,
            vec![],
            "4000000000 bytes declared, 72 present",
        ),
        ("negative-offset.gltf", negative, vec![], "not valid glTF JSON"),
        (
            "accessor-oob.gltf",
            accessor_oob,
            vec![],
            "reads past the end of bufferView 0",
        ),
        ("small-stride.gltf", small_stride, vec![], "byteStride"),
        ("float-indices.gltf", float_indices, vec![], "indices"),
        ("sparse.gltf", sparse, vec![], "is sparse, which is not supported"),
        ("deep-nodes.gltf", deep, vec![], "deeper than 256 levels"),
        ("deep-json.gltf", deep_json, vec![], "no triangles"),
        (
            "huge-image.gltf",
            huge_png,
            vec![],
            "image of 30000x30000 pixels is over the limit of 64 Mpx",
        ),
        (
            "same-vertex.gltf",
            tiny_gltf(&same, Some(&QUAD_INDICES), 4, json!({})),
            vec![],
            "all 2 triangles are degenerate",
        ),
        (
            "line-strip.gltf",
            tiny_gltf(&QUAD, Some(&QUAD_INDICES), 3, json!({})),
            vec![],
            "no triangles",
        ),
    ]);
    v.extend(compressed_cases());
    v.extend(old_version_cases());
    // A GLB whose JSON says there is a BIN chunk that is not there.
    let json_only = tiny_gltf(&QUAD, Some(&QUAD_INDICES), 4, json!({}));
    let as_glb = String::from_utf8(json_only).unwrap();
    let start = as_glb.find("\"uri\":").unwrap();
    let end = as_glb[start..].find('}').unwrap() + start;
    let no_uri = format!("{}\"_\":0{}", &as_glb[..start], &as_glb[end..]);
    v.push((
        "no-bin-chunk.glb",
        glb_of(no_uri.as_bytes(), &[]),
        vec![],
        "GLB binary chunk, which is missing",
    ));
    v
}

/// The quad with `bytes` as a second buffer (inline), for compressed streams to point at.
fn with_second_buffer(bytes: &[u8], edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
    use base64::Engine;
    let uri = format!(
        "data:application/octet-stream;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(bytes)
    );
    tweak(|d| {
        d["buffers"]
            .as_array_mut()
            .unwrap()
            .push(json!({ "byteLength": bytes.len(), "uri": uri }));
        edit(d)
    })
}

/// A corrupt Draco stream, corrupt and malformed meshopt streams.
fn compressed_cases() -> Vec<Case> {
    // A Draco header (magic, version 2.2, mesh, edgebreaker) followed by noise.
    let mut draco = b"DRACO\x02\x02\x01\x01\x00\x00".to_vec();
    let mut x = 0x2545f491u32;
    for _ in 0..64 {
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        draco.push(x as u8);
    }
    let draco_len = draco.len();
    let corrupt_draco = with_second_buffer(&draco, |d| {
        d["bufferViews"]
            .as_array_mut()
            .unwrap()
            .push(json!({ "buffer": 1, "byteLength": draco_len }));
        d["meshes"][0]["primitives"][0]["extensions"] = json!({ "KHR_draco_mesh_compression": {
            "bufferView": 2, "attributes": { "POSITION": 0 } } });
        d["extensionsUsed"] = json!(["KHR_draco_mesh_compression"]);
        d["extensionsRequired"] = json!(["KHR_draco_mesh_compression"]);
    });
    // The positions' view as a meshopt stream of 4 vertices of 12 bytes: a valid header byte,
    // then too few bytes for the blocks it announces.
    let meshopt = |stream: &[u8], stride: usize, mode: &str| {
        let len = stream.len();
        let (stride, mode) = (stride, mode.to_string());
        with_second_buffer(stream, move |d| {
            d["bufferViews"][0]["extensions"] = json!({ "EXT_meshopt_compression": {
                "buffer": 1, "byteLength": len, "byteStride": stride, "count": 4, "mode": mode } });
            d["extensionsUsed"] = json!(["EXT_meshopt_compression"]);
            d["extensionsRequired"] = json!(["EXT_meshopt_compression"]);
        })
    };
    let mut truncated = vec![0xa0u8];
    truncated.extend([0x55; 20]);
    // A fallback buffer that claims 4 GB: refused before anything is allocated.
    let huge_fallback = tweak(|d| {
        d["buffers"]
            .as_array_mut()
            .unwrap()
            .push(json!({ "byteLength": 4_000_000_000u64,
            "extensions": { "EXT_meshopt_compression": { "fallback": true } } }));
        d["bufferViews"].as_array_mut().unwrap().push(json!({ "buffer": 1, "byteLength": 3_999_999_000u64,
            "extensions": { "EXT_meshopt_compression": {
                "buffer": 0, "byteLength": 72, "byteStride": 4, "count": 999_999_750, "mode": "ATTRIBUTES" } } }));
        d["extensionsUsed"] = json!(["EXT_meshopt_compression"]);
    });
    vec![
        (
            "draco-corrupt.gltf",
            corrupt_draco,
            vec![],
            "(KHR_draco_mesh_compression): corrupt Draco stream in bufferView 2",
        ),
        (
            "meshopt-corrupt.gltf",
            meshopt(&truncated, 12, "ATTRIBUTES"),
            vec![],
            "bufferView 0 (EXT_meshopt_compression): corrupt ATTRIBUTES stream (truncated)",
        ),
        (
            "meshopt-bad-header.gltf",
            meshopt(&[0x13; 64], 12, "ATTRIBUTES"),
            vec![],
            "corrupt ATTRIBUTES stream (bad header)",
        ),
        (
            "meshopt-stride.gltf",
            meshopt(&truncated, 6, "ATTRIBUTES"),
            vec![],
            "byteStride 6 is not allowed for ATTRIBUTES",
        ),
        (
            "meshopt-triangles.gltf",
            meshopt(&truncated, 4, "TRIANGLES"),
            vec![],
            "TRIANGLES count 4 is not a multiple of 3",
        ),
        (
            "meshopt-outside.gltf",
            tweak(|d| {
                d["bufferViews"][0]["extensions"] = json!({ "EXT_meshopt_compression": {
                    "buffer": 0, "byteOffset": 60, "byteLength": 40, "byteStride": 12, "count": 4,
                    "mode": "ATTRIBUTES" } });
            }),
            vec![],
            "lies outside that buffer",
        ),
        (
            "meshopt-fallback-huge.gltf",
            huge_fallback,
            vec![],
            "over the limit of 512 MiB",
        ),
    ]
}

/// glTF 1.0 (JSON, and shaped like 2.0, and binary) and a future major version.
fn old_version_cases() -> Vec<Case> {
    let gltf1_json = br#"{"asset":{"version":"1.0"},"scene":"s","scenes":{"s":{"nodes":["n"]}},
        "nodes":{"n":{"meshes":["m"]}},"meshes":{"m":{"primitives":[{"attributes":{"POSITION":"p"},
        "indices":"i","mode":4}]}}}"#
        .to_vec();
    let gltf1_shaped_as_2 = tweak(|d| d["asset"]["version"] = json!("1.0"));
    let mut gltf1_glb = b"glTF".to_vec();
    gltf1_glb.extend(1u32.to_le_bytes());
    gltf1_glb.extend(((20 + gltf1_json.len()) as u32).to_le_bytes());
    gltf1_glb.extend((gltf1_json.len() as u32).to_le_bytes());
    gltf1_glb.extend(0u32.to_le_bytes());
    gltf1_glb.extend(&gltf1_json);
    vec![
        (
            "gltf1.gltf",
            gltf1_json,
            vec![],
            "glTF 1.0 is not supported (asset.version is \"1.0\")",
        ),
        (
            "gltf1-shaped-as-2.gltf",
            gltf1_shaped_as_2,
            vec![],
            "glTF 1.0 is not supported",
        ),
        (
            "gltf1-binary.glb",
            gltf1_glb,
            vec![],
            "glTF 1.0 binary (GLB version 1) is not supported",
        ),
        (
            "gltf3.gltf",
            tweak(|d| d["asset"]["version"] = json!("3.0")),
            vec![],
            "glTF 3.0 is not supported",
        ),
    ]
}

#[test]
fn every_bad_input_gets_a_specific_error_and_no_panic() {
    let cases = cases();
    assert!(cases.len() >= 36);
    for (name, bytes, companions, expected) in cases {
        let mut files = FileSet::new();
        files.insert(name, bytes);
        for (n, b) in companions {
            files.insert(n, b);
        }
        let result = std::panic::catch_unwind(|| io::load(&files, name).map(|m| m.mesh.triangle_count()));
        match result {
            Err(_) => panic!("{name}: the loader panicked"),
            Ok(Ok(t)) => panic!("{name}: loaded ({t} triangles) but should fail with '{expected}'"),
            Ok(Err(e)) => {
                eprintln!("{name}: {}", e.problem);
                assert_eq!(e.file, name);
                assert!(
                    e.problem.contains(expected),
                    "{name}: got '{}', expected '{expected}'",
                    e.problem
                );
            }
        }
    }
}

#[test]
fn no_uvs_and_no_texture_load_with_warnings() {
    let mut files = FileSet::new();
    files.insert("plain.gltf", tiny_gltf(&QUAD, Some(&QUAD_INDICES), 4, json!({})));
    let m = io::load(&files, "plain.gltf").unwrap();
    assert_eq!(m.mesh.triangle_count(), 2);
    assert!(!m.mesh.has_uvs);
    assert!(
        m.warnings.iter().any(|w| w.contains("no texture coordinates")),
        "{:?}",
        m.warnings
    );
    // Normals were computed (the quad faces +Z).
    assert!(m.mesh.normals.iter().all(|n| (n[2] - 1.0).abs() < 1e-6));
}

#[test]
fn strips_fans_and_non_indexed_primitives_load() {
    for (mode, tris) in [(5u32, 2usize), (6, 2)] {
        let mut files = FileSet::new();
        files.insert("s.gltf", tiny_gltf(&QUAD, Some(&[0, 1, 3, 2]), mode, json!({})));
        assert_eq!(io::load(&files, "s.gltf").unwrap().mesh.triangle_count(), tris);
    }
    let soup = [QUAD[0], QUAD[1], QUAD[2], QUAD[0], QUAD[2], QUAD[3]];
    let mut files = FileSet::new();
    files.insert("soup.gltf", tiny_gltf(&soup, None, 4, json!({})));
    let m = io::load(&files, "soup.gltf").unwrap().mesh;
    assert_eq!(m.triangle_count(), 2);
    // Six vertices, four distinct positions: welding finds the shared diagonal.
    assert_eq!(m.welded_count(), 4);
}

/// The CLI prints `error: <file>: <problem>` and exits 1 for each case; no panic message.
#[test]
fn cli_reports_bad_input_with_exit_status_1() {
    let dir = common::out_dir("bad-input-cli");
    // The same corpus on disk, with a manifest the browser test reads to drop every case on the
    // page (tests/browser/page.test.mjs).
    let mut manifest = Vec::new();
    for (name, bytes, companions, expected) in cases() {
        let mut files = vec![name.to_string()];
        files.extend(companions.iter().map(|(n, _)| n.to_string()));
        manifest.push(serde_json::json!({
            "dir": name.replace('.', "_"), "main": name, "files": files, "expected": expected,
        }));
        let sub = dir.join(name.replace('.', "_"));
        std::fs::create_dir_all(&sub).unwrap();
        let path: PathBuf = sub.join(name);
        std::fs::write(&path, bytes).unwrap();
        for (n, b) in companions {
            std::fs::write(sub.join(n), b).unwrap();
        }
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_stylenet"))
            .arg("inspect")
            .arg(&path)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{name}: {stderr}");
        let want = format!("error: {}: ", path.display());
        assert!(
            stderr.contains(&want) && stderr.contains(expected),
            "{name}: stderr was {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{name}: {stderr}");
    }
    std::fs::write(
        dir.join("manifest.json"),
        serde_json::to_vec_pretty(&manifest).unwrap(),
    )
    .unwrap();
    // Usage errors exit 2; a missing file is bad input (1).
    let usage = std::process::Command::new(env!("CARGO_BIN_EXE_stylenet"))
        .arg("inspect")
        .output()
        .unwrap();
    assert_eq!(usage.status.code(), Some(2));
    let missing = std::process::Command::new(env!("CARGO_BIN_EXE_stylenet"))
        .args(["convert", "/nonexistent/x.glb", "/tmp/y.glb"])
        .output()
        .unwrap();
    assert_eq!(missing.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("error: /nonexistent/x.glb: cannot read"));
}
