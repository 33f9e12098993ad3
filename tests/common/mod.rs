//! Helpers shared by the integration tests: where the shared models are, the GPU, and small
//! generated glTF files.
#![allow(dead_code)]

use std::path::PathBuf;

pub fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| !v.is_empty() && v != "false" && v != "0")
}

/// The shared real models: $STYLENET_ASSETS or ../shared/assets/gltf. Missing is a failure in
/// CI and a loud skip (None) elsewhere.
pub fn assets() -> Option<PathBuf> {
    let dir = std::env::var_os("STYLENET_ASSETS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/assets/gltf"));
    if dir.is_dir() {
        return Some(dir);
    }
    assert!(
        !in_ci(),
        "shared models not found at {} (set STYLENET_ASSETS); required in CI",
        dir.display()
    );
    eprintln!(
        "SKIPPED: shared models not found at {} (set STYLENET_ASSETS)",
        dir.display()
    );
    None
}

/// Every .glb/.gltf under the shared assets folder, sorted, as paths relative to it.
pub fn shared_models(dir: &std::path::Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).expect("readable assets folder").flatten() {
            let p = e.path();
            if p.is_dir() {
                if p.file_name().is_some_and(|n| n != "licenses") {
                    stack.push(p);
                }
            } else if p.extension().is_some_and(|x| x == "glb" || x == "gltf") {
                out.push(p);
            }
        }
    }
    out.sort();
    out
}

/// The GPU for tests: lavapipe in CI. No adapter is a failure, never a skip.
pub fn gpu() -> stylenet::gpu::Gpu {
    match stylenet::gpu::Gpu::new_blocking() {
        Ok(g) => g,
        Err(e) => panic!(
            "GPU tests need an adapter: {e}\n  install Mesa lavapipe: apt-get install -y mesa-vulkan-drivers libvulkan1"
        ),
    }
}

/// A minimal glTF JSON with one primitive, its buffer inline as a base64 data: URI.
/// `extra` is merged into the top-level object (extensions, materials, ...).
pub fn tiny_gltf(
    positions: &[[f32; 3]],
    indices: Option<&[u32]>,
    mode: u32,
    extra: serde_json::Value,
) -> Vec<u8> {
    use base64::Engine;
    let mut bin: Vec<u8> = bytemuck::cast_slice(positions).to_vec();
    let pos_len = bin.len();
    let mut accessors = vec![serde_json::json!({
        "bufferView": 0, "componentType": 5126, "count": positions.len(), "type": "VEC3",
    })];
    let mut views = vec![serde_json::json!({ "buffer": 0, "byteOffset": 0, "byteLength": pos_len })];
    let mut prim = serde_json::json!({ "attributes": { "POSITION": 0 }, "mode": mode });
    if let Some(idx) = indices {
        bin.extend_from_slice(bytemuck::cast_slice(idx));
        views.push(serde_json::json!({ "buffer": 0, "byteOffset": pos_len, "byteLength": idx.len() * 4 }));
        accessors.push(serde_json::json!({
            "bufferView": 1, "componentType": 5125, "count": idx.len(), "type": "SCALAR",
        }));
        prim["indices"] = serde_json::json!(1);
    }
    let uri = format!(
        "data:application/octet-stream;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(&bin)
    );
    let mut doc = serde_json::json!({
        "asset": { "version": "2.0" },
        "scene": 0,
        "scenes": [{ "nodes": [0] }],
        "nodes": [{ "mesh": 0 }],
        "meshes": [{ "primitives": [prim] }],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{ "byteLength": bin.len(), "uri": uri }],
    });
    if let (Some(d), Some(e)) = (doc.as_object_mut(), extra.as_object()) {
        for (k, v) in e {
            d.insert(k.clone(), v.clone());
        }
    }
    serde_json::to_vec(&doc).unwrap()
}

/// A unit quad (two triangles) in the XY plane.
pub const QUAD: [[f32; 3]; 4] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]];
pub const QUAD_INDICES: [u32; 6] = [0, 1, 2, 0, 2, 3];

/// Runs the Khronos glTF-Validator (npm) on `files`; Err with its report when any has errors.
/// Without node or node_modules it fails in CI and skips loudly elsewhere.
pub fn validate_with_khronos(files: &[PathBuf]) -> Result<(), String> {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR"));
    if !root.join("node_modules/gltf-validator").is_dir() {
        assert!(
            !in_ci(),
            "node_modules/gltf-validator missing: run npm ci (required in CI)"
        );
        eprintln!("SKIPPED validator: node_modules/gltf-validator missing (run npm ci)");
        return Ok(());
    }
    let out = std::process::Command::new("node")
        .arg(root.join("tools/validate.mjs"))
        .args(files)
        .output()
        .map_err(|e| format!("cannot run node: {e}"))?;
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    eprintln!("{text}");
    if out.status.success() {
        Ok(())
    } else {
        Err(text)
    }
}

/// A fresh folder under target/ for a test's output files.
pub fn out_dir(name: &str) -> PathBuf {
    let d = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A small deterministic PRNG for random test inputs (splitmix64).
pub struct Rng(pub u64);

impl Rng {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e3779b97f4a7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58476d1ce4e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d049bb133111eb);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f32()
    }
    pub fn below(&mut self, n: u32) -> u32 {
        (self.next_u64() % n as u64) as u32
    }
}

/// Parses and validates a kernel's WGSL with naga (subgroup operations allowed only when
/// `subgroups`), and checks every entry point's `@workgroup_size` against the Rust side, which
/// `Gpu::dispatch` derives its workgroup counts from. Returns the module for further checks.
pub fn checked_module(kernel: &stylenet::gpu::Kernel, subgroups: bool) -> naga::Module {
    let module =
        naga::front::wgsl::parse_str(kernel.source).unwrap_or_else(|e| panic!("{}: {e}", kernel.name));
    let caps = if subgroups {
        naga::valid::Capabilities::SUBGROUP
    } else {
        naga::valid::Capabilities::empty()
    };
    naga::valid::Validator::new(naga::valid::ValidationFlags::all(), caps)
        .subgroup_stages(naga::valid::ShaderStages::COMPUTE)
        .subgroup_operations(naga::valid::SubgroupOperationSet::all())
        .validate(&module)
        .unwrap_or_else(|e| panic!("{}: {e:?}", kernel.name));
    assert!(
        !module.entry_points.is_empty(),
        "{}: no entry points",
        kernel.name
    );
    for entry in &module.entry_points {
        assert_eq!(
            entry.workgroup_size,
            [kernel.workgroup_size, 1, 1],
            "{} {}: Rust workgroup_size differs from @workgroup_size",
            kernel.name,
            entry.name
        );
    }
    module
}
