//! Export by editing the input document: the file's own JSON, buffers and images written back
//! with only what stylization changed replaced. Node hierarchy and transforms, names,
//! materials with every texture slot and extension, samplers, cameras, lights, extras and
//! unknown extensions are kept as the file had them.
//!
//! What changes: positions, normals and tangents (MikkTSpace) of warped primitives, as new
//! accessors in each mesh's own space (the warp acts on the flattened world-space `Mesh`); the
//! restyled base-colour images; for rigs, joint and animated nodes' origins moved by the warp
//! field, inverse bind matrices recomputed so the bind pose is the warped one, translation
//! channels remapped, and morph-target deltas mapped by the field's Jacobian. A mesh instanced
//! by several nodes whose instances warp differently is split, one copy per node. Compressed
//! geometry (Draco, meshopt) is written as the plain accessors the loader decoded it into.
//!
//! Everything is embedded in one GLB: buffers merged into its binary chunk, external images
//! stored in it. Accessors and views the edit replaced (the input used them, the output no
//! longer does) are removed with their bytes; what the input itself left unused is kept.

use super::images::encode_png;
use super::import::world_transforms;
use super::{FileSet, LoadedModel};
use crate::geometry::field::WarpField;
use crate::mesh::{Image, Mesh};
use glam::{DMat4, Mat3, Mat4, Vec3};
use serde_json::{json, Value};
use std::collections::HashMap;

const ARRAY_BUFFER: u32 = 34962;
const FLOAT: u32 = 5126;
const DRACO: &str = "KHR_draco_mesh_compression";
const MESHOPT: &str = "EXT_meshopt_compression";

/// Where one `Mesh` primitive came from: glTF mesh, primitive and node, and the matrix that
/// took its vertices to the flattened (world) space: the node's world matrix, or per vertex the
/// blended skin matrices (jointWorld * inverseBind) of a skinned mesh.
#[derive(Clone, Debug)]
pub struct Instance {
    pub node: usize,
    pub mesh: usize,
    pub primitive: usize,
    pub world: Mat4,
    pub skin: Option<Vec<Mat4>>,
}

/// The input document, as the loader read it (after decoding compressed geometry).
#[derive(Clone, Debug)]
pub struct Source {
    file: String,
    /// The file's JSON as written.
    json: Value,
    /// The typed document after decoding (its accessors are the ones `buffers` holds).
    doc: gltf::Document,
    buffers: Vec<Vec<u8>>,
    /// One per `Mesh` primitive, in order.
    instances: Vec<Instance>,
    /// Per `Mesh` image: its glTF image and a hash of its pixels as loaded (a different hash
    /// at export means it was restyled).
    images: Vec<(usize, u64)>,
    /// Bytes of the images the file stores by URI, by glTF image index.
    uri_images: Vec<Option<Vec<u8>>>,
}

fn pixels_hash(img: &Image) -> u64 {
    use std::hash::{Hash, Hasher};
    let mut h = std::collections::hash_map::DefaultHasher::new();
    (img.width, img.height).hash(&mut h);
    img.rgba.hash(&mut h);
    h.finish()
}

impl Source {
    #[allow(clippy::too_many_arguments)]
    pub(super) fn new(
        file: &str,
        json: Value,
        doc: gltf::Document,
        buffers: Vec<Vec<u8>>,
        instances: Vec<Instance>,
        images: Vec<(usize, &Image)>,
        files: &FileSet,
        warnings: &mut Vec<String>,
    ) -> Source {
        let mut uri_images = Vec::new();
        for (i, img) in json["images"].as_array().into_iter().flatten().enumerate() {
            let bytes = match img["uri"].as_str() {
                Some(uri) if img.get("bufferView").is_none() => {
                    match super::import::fetch_uri(files, file, uri, "image") {
                        Ok(b) => Some(b),
                        Err(e) => {
                            warnings.push(format!(
                                "image {i}: {} (an output would keep its reference)",
                                e.problem
                            ));
                            None
                        }
                    }
                }
                _ => None,
            };
            uri_images.push(bytes);
        }
        Source {
            file: file.to_string(),
            json,
            doc,
            buffers,
            instances,
            images: images.into_iter().map(|(g, img)| (g, pixels_hash(img))).collect(),
            uri_images,
        }
    }
}

/// Writes the stylized `mesh` (the loaded `model.mesh` after the stages: the same vertices,
/// moved, and the same images, restyled) as GLB bytes, with warnings about what could not be
/// kept. With the input document (`model.source`) the output is that document edited; without
/// one (synthetic meshes), or when `mesh` no longer matches it vertex for vertex, it is rebuilt
/// from `mesh` alone (`export_glb`). `field` is the geometric stage's warp, if it ran.
pub fn export_model(
    model: &LoadedModel,
    mesh: &Mesh,
    field: Option<&WarpField>,
) -> Result<(Vec<u8>, Vec<String>), String> {
    export_source(model.source.as_ref(), mesh, field)
}

/// `export_model` given the input document alone (None: rebuilt from `mesh`).
pub fn export_source(
    source: Option<&Source>,
    mesh: &Mesh,
    field: Option<&WarpField>,
) -> Result<(Vec<u8>, Vec<String>), String> {
    let Some(src) = source else {
        return Ok((super::export_glb(mesh)?, Vec::new()));
    };
    if let Some(why) = mismatch(src, mesh) {
        let glb = super::export_glb(mesh)?;
        return Ok((
            glb,
            vec![format!(
                "{why}: the output was rebuilt from the mesh (node hierarchy, skins, animations and \
                 material maps are not kept)"
            )],
        ));
    }
    Editor::new(src).run(mesh, field)
}

/// Why `mesh` cannot be written into `src` (None: it can).
fn mismatch(src: &Source, mesh: &Mesh) -> Option<String> {
    if src.instances.len() != mesh.primitives.len() {
        return Some(format!(
            "{} primitives, the input had {}",
            mesh.primitives.len(),
            src.instances.len()
        ));
    }
    if src.images.len() != mesh.images.len() {
        return Some(format!(
            "{} images, the input had {}",
            mesh.images.len(),
            src.images.len()
        ));
    }
    let doc_mesh = |i: &Instance| {
        src.doc
            .meshes()
            .nth(i.mesh)
            .and_then(|m| m.primitives().nth(i.primitive))
    };
    for (inst, p) in src.instances.iter().zip(&mesh.primitives) {
        let count = doc_mesh(inst)
            .and_then(|prim| prim.get(&gltf::Semantic::Positions))
            .map(|a| a.count());
        if count != Some(p.vertex_count as usize)
            || (p.first_vertex + p.vertex_count) as usize > mesh.positions.len()
            || mesh.normals.len() != mesh.positions.len()
        {
            return Some(format!("primitive '{}' has a different vertex count", p.name));
        }
        let vertices = p.first_vertex..p.first_vertex + p.vertex_count;
        let triangles = mesh
            .triangles
            .get(p.first_triangle as usize..(p.first_triangle + p.triangle_count) as usize);
        if !triangles.is_some_and(|t| t.iter().flatten().all(|i| vertices.contains(i))) {
            return Some(format!(
                "primitive '{}' has triangles outside its vertices",
                p.name
            ));
        }
    }
    None
}

/// The output document under construction.
struct Editor<'a> {
    src: &'a Source,
    root: Value,
    bin: Vec<u8>,
    warnings: Vec<String>,
}

fn arr<'v>(root: &'v mut Value, key: &str) -> &'v mut Vec<Value> {
    if !root[key].is_array() {
        root[key] = json!([]);
    }
    root[key].as_array_mut().expect("just made an array")
}

fn list_of<'v>(root: &'v Value, key: &str) -> &'v [Value] {
    root[key].as_array().map_or(&[], Vec::as_slice)
}

/// Calls `f(key, texture index)` for every textureInfo (an object with an "index") in
/// `value`, `key` being the property that holds it (baseColorTexture, normalTexture,
/// clearcoatTexture, ...).
fn visit_texture_infos(value: &Value, key: &str, f: &mut dyn FnMut(&str, usize)) {
    match value {
        Value::Object(o) => {
            if key.ends_with("Texture") {
                if let Some(i) = o.get("index").and_then(Value::as_u64) {
                    f(key, i as usize);
                }
            }
            for (k, v) in o {
                visit_texture_infos(v, k, f);
            }
        }
        Value::Array(a) => a.iter().for_each(|v| visit_texture_infos(v, key, f)),
        _ => {}
    }
}

/// A walk over the references of one kind (accessors, buffer views) in a document.
type Refs = fn(&mut Value, &mut dyn FnMut(&mut Value));

/// Per `output[key]` entry: whether `input` used it and `output` no longer does.
fn replaced(input: &mut Value, output: &mut Value, key: &str, refs: Refs) -> Vec<bool> {
    let n = len_of(output, key);
    let used = |root: &mut Value| {
        let mut u = vec![false; n];
        refs(root, &mut |r| {
            if let Some(i) = r.as_u64().filter(|&i| (i as usize) < n) {
                u[i as usize] = true;
            }
        });
        u
    };
    let (before, after) = (used(input), used(output));
    (0..n).map(|i| before[i] && !after[i]).collect()
}

/// The entries of the array `v[key]` (none when there is no such array; never inserts).
fn items<'v>(v: &'v mut Value, key: &str) -> impl Iterator<Item = &'v mut Value> {
    v.get_mut(key).and_then(Value::as_array_mut).into_iter().flatten()
}

/// Calls `f` on every value in `root` that refers to an accessor by index.
fn accessor_refs(root: &mut Value, f: &mut dyn FnMut(&mut Value)) {
    fn each_value(v: &mut Value, f: &mut dyn FnMut(&mut Value)) {
        if let Some(o) = v.as_object_mut() {
            o.values_mut().for_each(|r| f(r));
        }
    }
    for m in items(root, "meshes") {
        for p in items(m, "primitives") {
            if let Some(a) = p.get_mut("attributes") {
                each_value(a, f);
            }
            if let Some(i) = p.get_mut("indices") {
                f(i);
            }
            for t in items(p, "targets") {
                each_value(t, f);
            }
        }
    }
    for s in items(root, "skins") {
        if let Some(i) = s.get_mut("inverseBindMatrices") {
            f(i);
        }
    }
    for a in items(root, "animations") {
        for s in items(a, "samplers") {
            for key in ["input", "output"] {
                if let Some(r) = s.get_mut(key) {
                    f(r);
                }
            }
        }
    }
    for n in items(root, "nodes") {
        if let Some(i) = n.pointer_mut("/extensions/EXT_mesh_gpu_instancing/attributes") {
            each_value(i, f);
        }
    }
}

/// Calls `f` on every value in `root` that refers to a buffer view by index.
fn view_refs(root: &mut Value, f: &mut dyn FnMut(&mut Value)) {
    for a in items(root, "accessors") {
        for path in [
            "/bufferView",
            "/sparse/indices/bufferView",
            "/sparse/values/bufferView",
        ] {
            if let Some(r) = a.pointer_mut(path) {
                f(r);
            }
        }
    }
    for i in items(root, "images") {
        if let Some(r) = i.get_mut("bufferView") {
            f(r);
        }
    }
    for m in items(root, "meshes") {
        for p in items(m, "primitives") {
            if let Some(r) = p.pointer_mut("/extensions/KHR_draco_mesh_compression/bufferView") {
                f(r);
            }
        }
    }
}

/// Removes `root[key][i]` where `drop[i]`, and renumbers the references `refs` finds.
fn renumber(root: &mut Value, key: &str, drop: &[bool], refs: Refs) {
    if !drop.contains(&true) {
        return;
    }
    let mut next = 0;
    let new: Vec<usize> = drop
        .iter()
        .map(|&d| {
            next += !d as usize;
            next - 1
        })
        .collect();
    let mut i = 0;
    arr(root, key).retain(|_| {
        i += 1;
        !drop[i - 1]
    });
    refs(root, &mut |r| {
        if let Some(j) = r.as_u64().filter(|&j| (j as usize) < drop.len()) {
            *r = json!(new[j as usize]);
        }
    });
}

fn len_of(root: &Value, key: &str) -> usize {
    root[key].as_array().map_or(0, Vec::len)
}

/// The linear part of an affine matrix.
fn linear(m: Mat4) -> Mat3 {
    Mat3::from_mat4(m)
}

/// A normalized vector, or `fallback` where it has no length (the validator requires unit
/// normals and tangents).
fn unit_or(v: Vec3, fallback: Vec3) -> Vec3 {
    v.try_normalize().unwrap_or(fallback)
}

impl<'a> Editor<'a> {
    fn new(src: &'a Source) -> Self {
        Editor {
            src,
            root: src.json.clone(),
            bin: Vec::new(),
            warnings: Vec::new(),
        }
    }

    /// A new bufferView over `bytes` (4-byte aligned).
    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        let mut v = json!({ "buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len() });
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.bin.extend_from_slice(bytes);
        let views = arr(&mut self.root, "bufferViews");
        views.push(v);
        views.len() - 1
    }

    /// A new float accessor over `values` ([count, width] flattened), with min/max when asked.
    fn float_accessor(
        &mut self,
        values: &[f32],
        width: usize,
        ty: &str,
        target: Option<u32>,
        bounds: bool,
    ) -> usize {
        let view = self.view(bytemuck::cast_slice(values), target);
        let count = values.len() / width;
        let mut a = json!({ "bufferView": view, "componentType": FLOAT, "count": count, "type": ty });
        if bounds {
            let mut lo = vec![f32::INFINITY; width];
            let mut hi = vec![f32::NEG_INFINITY; width];
            for e in values.chunks_exact(width) {
                for k in 0..width {
                    lo[k] = lo[k].min(e[k]);
                    hi[k] = hi[k].max(e[k]);
                }
            }
            a["min"] = json!(lo);
            a["max"] = json!(hi);
        }
        let accessors = arr(&mut self.root, "accessors");
        accessors.push(a);
        accessors.len() - 1
    }

    fn vec3_accessor(&mut self, values: &[Vec3], bounds: bool, target: Option<u32>) -> usize {
        let flat: Vec<f32> = values.iter().flat_map(|v| v.to_array()).collect();
        self.float_accessor(&flat, 3, "VEC3", target, bounds)
    }

    fn run(mut self, mesh: &Mesh, field: Option<&WarpField>) -> Result<(Vec<u8>, Vec<String>), String> {
        let decoded = self.decompressed();
        // New data goes after the input's buffers, so merge them first.
        self.merge_buffers();
        for (m, p) in decoded {
            self.renormalize_weights(m, p);
        }
        self.embed_images(mesh)?;
        let world = world_transforms(&self.src.doc).map_err(|e| format!("{}: {e}", self.src.file))?;
        let moves = self.move_nodes(&world, field);
        self.geometry(mesh, field, &world, &moves)?;
        self.skins(&world, &moves)?;
        self.animations(&moves, field, &world)?;
        self.drop_replaced();
        while !self.bin.len().is_multiple_of(4) {
            self.bin.push(0);
        }
        self.root["buffers"] = json!([{ "byteLength": self.bin.len() }]);
        let root = std::mem::take(&mut self.root);
        let json = serde_json::to_vec(&root).map_err(|e| e.to_string())?;
        Ok((
            super::export::glb(&json, std::mem::take(&mut self.bin)),
            self.warnings,
        ))
    }

    /// Compressed primitives and views pointed at what the loader decoded them into, and the
    /// compression extensions dropped (with a warning naming each).
    fn decompressed(&mut self) -> Vec<(usize, usize)> {
        let decoded = self.src.doc.as_json();
        let (raw_accessors, raw_views) = (len_of(&self.root, "accessors"), len_of(&self.root, "bufferViews"));
        let mut draco = false;
        let mut decoded_prims = Vec::new();
        for (m, gmesh) in arr(&mut self.root, "meshes").iter_mut().enumerate() {
            for (p, prim) in gmesh["primitives"]
                .as_array_mut()
                .into_iter()
                .flatten()
                .enumerate()
            {
                let Some(ext) = prim.get_mut("extensions").and_then(Value::as_object_mut) else {
                    continue;
                };
                if ext.remove(DRACO).is_none() {
                    continue;
                }
                draco = true;
                decoded_prims.push((m, p));
                if ext.is_empty() {
                    prim.as_object_mut().map(|o| o.remove("extensions"));
                }
                if let Some(d) = decoded.meshes.get(m).and_then(|dm| dm.primitives.get(p)) {
                    prim["attributes"] = serde_json::to_value(&d.attributes).unwrap_or(Value::Null);
                    if let Some(i) = &d.indices {
                        prim["indices"] = json!(i.value());
                    }
                }
            }
        }
        let added_accessors: Vec<Value> = decoded.accessors[raw_accessors.min(decoded.accessors.len())..]
            .iter()
            .filter_map(|a| serde_json::to_value(a).ok())
            .collect();
        arr(&mut self.root, "accessors").extend(added_accessors);
        let added_views: Vec<Value> = decoded.buffer_views[raw_views.min(decoded.buffer_views.len())..]
            .iter()
            .filter_map(|v| serde_json::to_value(v).ok())
            .collect();
        arr(&mut self.root, "bufferViews").extend(added_views);
        let mut meshopt = false;
        for v in arr(&mut self.root, "bufferViews").iter_mut() {
            if let Some(ext) = v.get_mut("extensions").and_then(Value::as_object_mut) {
                meshopt |= ext.remove(MESHOPT).is_some();
                if ext.is_empty() {
                    v.as_object_mut().map(|o| o.remove("extensions"));
                }
            }
        }
        for (used, name) in [(draco, DRACO), (meshopt, MESHOPT)] {
            let declared = self.root["extensionsUsed"]
                .as_array()
                .is_some_and(|a| a.iter().any(|e| e == name));
            if used || declared {
                self.drop_extension(name);
                self.warnings.push(format!(
                    "{name} dropped: the output stores that geometry as plain accessors"
                ));
            }
        }
        decoded_prims
    }

    /// Skin weights decoded from a Draco stream, rescaled to sum to one: Draco quantizes them,
    /// and the validator (which cannot read them compressed) checks them once they are plain.
    fn renormalize_weights(&mut self, m: usize, p: usize) {
        let src = self.src;
        let Some(prim) = src.doc.meshes().nth(m).and_then(|mesh| mesh.primitives().nth(p)) else {
            return;
        };
        let reader = prim.reader(|b| src.buffers.get(b.index()).map(|v| v.as_slice()));
        let mut sets: Vec<Vec<[f32; 4]>> = Vec::new();
        while let Some(w) = reader.read_weights(sets.len() as u32) {
            sets.push(w.into_f32().collect());
        }
        let Some(n) = sets.first().map(Vec::len) else {
            return;
        };
        if sets.iter().any(|s| s.len() != n) {
            return;
        }
        for k in 0..n {
            let total: f64 = sets
                .iter()
                .map(|s| s[k].iter().map(|&w| w as f64).sum::<f64>())
                .sum();
            if total <= 0.0 {
                continue;
            }
            let mut largest = (0, 0, 0.0f32);
            for (i, s) in sets.iter_mut().enumerate() {
                for (c, w) in s[k].iter_mut().enumerate() {
                    *w = (*w as f64 / total) as f32;
                    if *w > largest.2 {
                        largest = (i, c, *w);
                    }
                }
            }
            // The largest weight takes the rounding, so the sum is one to float precision.
            let others: f64 = sets
                .iter()
                .enumerate()
                .flat_map(|(i, s)| s[k].iter().enumerate().map(move |(c, &w)| (i, c, w)))
                .filter(|&(i, c, _)| (i, c) != (largest.0, largest.1))
                .map(|(_, _, w)| w as f64)
                .sum();
            sets[largest.0][k][largest.1] = (1.0 - others) as f32;
        }
        for (i, s) in sets.iter().enumerate() {
            let flat: Vec<f32> = s.iter().flatten().copied().collect();
            let acc = self.float_accessor(&flat, 4, "VEC4", Some(ARRAY_BUFFER), false);
            self.root["meshes"][m]["primitives"][p]["attributes"][format!("WEIGHTS_{i}")] = json!(acc);
        }
    }

    fn drop_extension(&mut self, name: &str) {
        for key in ["extensionsUsed", "extensionsRequired"] {
            if let Some(a) = self.root[key].as_array_mut() {
                a.retain(|e| e != name);
                if a.is_empty() {
                    self.root.as_object_mut().map(|o| o.remove(key));
                }
            }
        }
    }

    /// Removes the accessors and buffer views the edit replaced: those the input referenced and
    /// the output no longer does (old positions, normals, inverse bind matrices, key values,
    /// the restyled images' old bytes). The rest are renumbered and the binary chunk keeps only
    /// the bytes of the views that remain. Objects the input itself left unused stay, and so
    /// does everything when the file uses an extension whose references this code does not
    /// know (it could point at an accessor by index).
    fn drop_replaced(&mut self) {
        let known = |e: &Value| {
            e.as_str().is_some_and(|e| {
                e.starts_with("KHR_materials_")
                    || e.starts_with("KHR_texture_")
                    || e.starts_with("EXT_texture_")
                    || [
                        "KHR_lights_punctual",
                        "KHR_mesh_quantization",
                        "KHR_xmp_json_ld",
                        "EXT_mesh_gpu_instancing",
                    ]
                    .contains(&e)
            })
        };
        if !list_of(&self.root, "extensionsUsed").iter().all(known) {
            return;
        }
        let mut input = self.src.json.clone();
        for (key, refs) in [("accessors", accessor_refs as Refs), ("bufferViews", view_refs)] {
            let drop = replaced(&mut input, &mut self.root, key, refs);
            renumber(&mut self.root, key, &drop, refs);
        }
        // The bytes the remaining views cover, as merged ranges, each moved by a multiple of 4
        // so every accessor keeps its alignment.
        let mut ranges: Vec<(usize, usize)> = list_of(&self.root, "bufferViews")
            .iter()
            .map(|v| {
                let o = v["byteOffset"].as_u64().unwrap_or(0) as usize;
                (o, o + v["byteLength"].as_u64().unwrap_or(0) as usize)
            })
            .collect();
        ranges.sort_unstable();
        let mut merged: Vec<(usize, usize, usize)> = Vec::new(); // (old start, old end, new start)
        let mut bin = Vec::with_capacity(self.bin.len());
        for (a, b) in ranges {
            let (a, b) = (a.min(self.bin.len()), b.min(self.bin.len()));
            match merged.last_mut() {
                Some(m) if a <= m.1 => {
                    if b > m.1 {
                        bin.extend_from_slice(&self.bin[m.1..b]);
                        m.1 = b;
                    }
                }
                _ => {
                    while bin.len() % 4 != a % 4 {
                        bin.push(0);
                    }
                    merged.push((a, b, bin.len()));
                    bin.extend_from_slice(&self.bin[a..b]);
                }
            }
        }
        for v in arr(&mut self.root, "bufferViews").iter_mut() {
            let o = v["byteOffset"].as_u64().unwrap_or(0) as usize;
            if let Some(&(a, _, new)) = merged.iter().rev().find(|m| m.0 <= o) {
                v["byteOffset"] = json!(new + o - a);
            }
        }
        self.bin = bin;
    }

    /// Every buffer of the (decoded) document into the GLB's binary chunk, views rebased.
    fn merge_buffers(&mut self) {
        let mut base = Vec::with_capacity(self.src.buffers.len());
        for b in &self.src.buffers {
            while !self.bin.len().is_multiple_of(4) {
                self.bin.push(0);
            }
            base.push(self.bin.len());
            self.bin.extend_from_slice(b);
        }
        for v in arr(&mut self.root, "bufferViews").iter_mut() {
            let b = v["buffer"].as_u64().unwrap_or(0) as usize;
            let offset = v["byteOffset"].as_u64().unwrap_or(0) as usize;
            v["buffer"] = json!(0);
            v["byteOffset"] = json!(base.get(b).copied().unwrap_or(0) + offset);
        }
    }

    /// External images stored in the GLB; restyled ones replaced by their PNG.
    fn embed_images(&mut self, mesh: &Mesh) -> Result<(), String> {
        for (i, bytes) in self.src.uri_images.iter().enumerate() {
            if let Some(bytes) = bytes {
                let mime = sniff_mime(bytes)
                    .or_else(|| self.root["images"][i]["mimeType"].as_str().map(str::to_string));
                let view = self.view(bytes, None);
                let img = &mut self.root["images"][i];
                img.as_object_mut().map(|o| o.remove("uri"));
                img["bufferView"] = json!(view);
                img["mimeType"] = json!(mime.unwrap_or_else(|| "image/png".into()));
            } else if self.root["images"][i]["uri"].is_string()
                && self.root["images"][i].get("bufferView").is_none()
            {
                self.warnings.push(format!(
                    "image {i} could not be read; the output keeps its reference"
                ));
            }
        }
        for (k, &(g, hash)) in self.src.images.iter().enumerate() {
            if pixels_hash(&mesh.images[k]) == hash {
                continue;
            }
            let png = encode_png(&mesh.images[k])?;
            let view = self.view(&png, None);
            if self.image_has_other_uses(g) {
                self.split_base_colour_image(g, view);
                continue;
            }
            let img = &mut self.root["images"][g];
            img.as_object_mut().map(|o| o.remove("uri"));
            img["bufferView"] = json!(view);
            img["mimeType"] = json!("image/png");
        }
        Ok(())
    }

    /// The textures (by index) whose source is image `g`.
    fn textures_of(&self, g: usize) -> Vec<usize> {
        list_of(&self.root, "textures")
            .iter()
            .enumerate()
            .filter(|(_, t)| t["source"].as_u64() == Some(g as u64))
            .map(|(i, _)| i)
            .collect()
    }

    /// Whether image `g` is read by any material slot other than a base colour (an emissive
    /// map that reuses the base-colour texture, say), which its restyled pixels must not reach.
    fn image_has_other_uses(&self, g: usize) -> bool {
        let textures = self.textures_of(g);
        let mut other = false;
        for m in list_of(&self.root, "materials") {
            visit_texture_infos(m, "", &mut |key, index| {
                other |= key != "baseColorTexture" && textures.contains(&index);
            });
        }
        other
    }

    /// The restyled pixels (bufferView `view`) as a new image, with new textures that the
    /// base-colour slots now read; the other slots keep the original image.
    fn split_base_colour_image(&mut self, g: usize, view: usize) {
        let mut image = json!({ "bufferView": view, "mimeType": "image/png" });
        if let Some(name) = self.root["images"][g].get("name") {
            image["name"] = name.clone();
        }
        let images = arr(&mut self.root, "images");
        images.push(image);
        let new_image = images.len() - 1;
        let mut remap = HashMap::new();
        for t in self.textures_of(g) {
            let mut copy = self.root["textures"][t].clone();
            copy["source"] = json!(new_image);
            let textures = arr(&mut self.root, "textures");
            textures.push(copy);
            remap.insert(t, textures.len() - 1);
        }
        for m in arr(&mut self.root, "materials").iter_mut() {
            if let Some(info) = m
                .get_mut("pbrMetallicRoughness")
                .and_then(|p| p.get_mut("baseColorTexture"))
            {
                if let Some(&t) = info["index"].as_u64().and_then(|i| remap.get(&(i as usize))) {
                    info["index"] = json!(t);
                }
            }
        }
    }

    /// Joints and animated nodes moved with the warp: each one's world origin o goes to
    /// phi(o), its rotation and scale kept, so it turns about its warped pivot. Returns the
    /// world displacement per node (zero for nodes that stay), after changing each node's
    /// translation by what keeps the others where they were.
    fn move_nodes(&mut self, world: &[Mat4], field: Option<&WarpField>) -> Vec<Vec3> {
        let doc = &self.src.doc;
        let n = doc.nodes().len();
        let mut moved = vec![Vec3::ZERO; n];
        let Some(field) = field else { return moved };
        let mut follow = vec![false; n];
        for skin in doc.skins() {
            for j in skin.joints() {
                follow[j.index()] = true;
            }
        }
        for anim in doc.animations() {
            for c in anim.channels() {
                follow[c.target().node().index()] = true;
            }
        }
        for i in 0..n {
            if follow[i] {
                let o = world[i].w_axis.truncate();
                let d = field.eval(o).0 - o;
                if d.is_finite() {
                    moved[i] = d;
                }
            }
        }
        let mut parent = vec![None; n];
        for node in doc.nodes() {
            for c in node.children() {
                parent[c.index()] = Some(node.index());
            }
        }
        let mut singular = 0;
        for i in 0..n {
            let (pw, pd) = parent[i].map_or((Mat4::IDENTITY, Vec3::ZERO), |p| (world[p], moved[p]));
            let shift = moved[i] - pd;
            if shift == Vec3::ZERO {
                continue;
            }
            let lin = linear(pw);
            if lin.determinant().abs() < 1e-12 {
                singular += 1;
                moved[i] = pd;
                continue;
            }
            let delta = lin.inverse() * shift;
            let node = &mut self.root["nodes"][i];
            if let Some(m) = node
                .get_mut("matrix")
                .and_then(Value::as_array_mut)
                .filter(|m| m.len() == 16)
            {
                for k in 0..3 {
                    let v = m[12 + k].as_f64().unwrap_or(0.0) + delta[k] as f64;
                    m[12 + k] = json!(v);
                }
            } else {
                let t = node["translation"].as_array().map_or([0.0; 3], |t| {
                    [0, 1, 2].map(|k| t.get(k).and_then(Value::as_f64).unwrap_or(0.0))
                });
                node["translation"] = json!([0, 1, 2].map(|k| t[k] + delta[k] as f64));
            }
        }
        if singular > 0 {
            self.warnings.push(format!(
                "{singular} nodes under a zero-scale parent were not moved with the warp"
            ));
        }
        moved
    }

    /// New positions, normals, tangents and morph targets for every warped primitive, in its
    /// mesh's space; meshes whose instances warp differently split per node.
    fn geometry(
        &mut self,
        mesh: &Mesh,
        field: Option<&WarpField>,
        world: &[Mat4],
        moves: &[Vec3],
    ) -> Result<(), String> {
        let src = self.src;
        let original_meshes: Vec<Value> = self.root["meshes"].as_array().cloned().unwrap_or_default();
        // glTF mesh -> nodes in order of appearance -> Mesh primitive indices.
        let mut groups: Vec<(usize, NodeUses)> = Vec::new();
        for (i, inst) in src.instances.iter().enumerate() {
            let g = match groups.iter().position(|(m, _)| *m == inst.mesh) {
                Some(g) => g,
                None => {
                    groups.push((inst.mesh, Vec::new()));
                    groups.len() - 1
                }
            };
            let nodes = &mut groups[g].1;
            match nodes.iter_mut().find(|(n, _)| *n == inst.node) {
                Some((_, v)) => v.push(i),
                None => nodes.push((inst.node, vec![i])),
            }
        }
        let mut split = 0;
        for (gmesh, nodes) in groups {
            let mut first: Option<Vec<Option<Vec<Vec3>>>> = None;
            for (node, prims) in nodes.iter() {
                let new_world = Mat4::from_translation(moves[*node]) * world[*node];
                let edits: Vec<Option<PrimEdit>> = prims
                    .iter()
                    .map(|&i| self.prim_edit(mesh, i, new_world, field))
                    .collect::<Result<_, _>>()?;
                let positions: Vec<Option<Vec<Vec3>>> = edits
                    .iter()
                    .map(|e| e.as_ref().map(|e| e.positions.clone()))
                    .collect();
                let target_mesh = match &first {
                    None => {
                        first = Some(positions);
                        gmesh
                    }
                    Some(f) if same_positions(f, &positions) => continue,
                    Some(_) => {
                        split += 1;
                        let copy = original_meshes.get(gmesh).cloned().unwrap_or(Value::Null);
                        let meshes = arr(&mut self.root, "meshes");
                        meshes.push(copy);
                        let index = meshes.len() - 1;
                        self.root["nodes"][*node]["mesh"] = json!(index);
                        index
                    }
                };
                for (&i, edit) in prims.iter().zip(edits) {
                    if let Some(edit) = edit {
                        self.write_prim(target_mesh, src.instances[i].primitive, edit);
                    }
                }
            }
        }
        if split > 0 {
            self.warnings.push(format!(
                "{split} mesh instances warped differently from the first use of their mesh and were \
                 given their own copy"
            ));
        }
        Ok(())
    }

    /// What primitive `i` of `mesh` becomes in its own space under the node matrix
    /// `new_world` (None: it did not move).
    fn prim_edit(
        &mut self,
        mesh: &Mesh,
        i: usize,
        new_world: Mat4,
        field: Option<&WarpField>,
    ) -> Result<Option<PrimEdit>, String> {
        let src = self.src;
        let inst = &src.instances[i];
        let p = &mesh.primitives[i];
        let range = p.first_vertex as usize..(p.first_vertex + p.vertex_count) as usize;
        let Some(prim) = src
            .doc
            .meshes()
            .nth(inst.mesh)
            .and_then(|m| m.primitives().nth(inst.primitive))
        else {
            return Ok(None);
        };
        let buffers = &src.buffers;
        let reader = prim.reader(|b| buffers.get(b.index()).map(|v| v.as_slice()));
        let Some(original) = reader
            .read_positions()
            .map(|it| it.map(Vec3::from).collect::<Vec<_>>())
        else {
            return Ok(None);
        };
        let to_local = |k: usize| -> Mat4 {
            match &inst.skin {
                Some(per_vertex) => per_vertex[k].inverse(),
                None => new_world.inverse(),
            }
        };
        let mut positions = Vec::with_capacity(range.len());
        let mut normals = Vec::with_capacity(range.len());
        let (mut lo, mut hi) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
        let mut moved = 0.0f32;
        for (k, g) in range.clone().enumerate() {
            let m = to_local(k);
            let q = m.transform_point3(Vec3::from(mesh.positions[g]));
            // n_world ~ L^-T n_local, so n_local ~ L^T n_world with L the forward linear part.
            let forward = linear(m.inverse());
            normals.push(unit_or(
                forward.transpose() * Vec3::from(mesh.normals[g]),
                Vec3::Y,
            ));
            let o = original.get(k).copied().unwrap_or(q);
            lo = lo.min(o);
            hi = hi.max(o);
            moved = moved.max(q.distance(o));
            positions.push(q);
        }
        if !positions.iter().all(|q| q.is_finite()) {
            return Err(format!(
                "{}: primitive '{}' cannot be mapped back into its mesh's space (a singular transform)",
                src.file, p.name
            ));
        }
        // Round-off of mapping world space back (and float text) stays far below this.
        if moved <= 1e-5 * (hi - lo).length().max(1e-6) {
            return Ok(None);
        }
        let material = prim.material();
        let wants_tangents =
            prim.get(&gltf::Semantic::Tangents).is_some() || material.normal_texture().is_some();
        let tangents = if wants_tangents {
            // The normal map's UVs as it samples them (KHR_texture_transform applied).
            let transform = material
                .normal_texture()
                .and_then(|t| t.extension_value("KHR_texture_transform").cloned());
            let set = transform
                .as_ref()
                .and_then(|t| t["texCoord"].as_u64())
                .map(|s| s as u32)
                .or_else(|| material.normal_texture().map(|t| t.tex_coord()))
                .unwrap_or(0);
            match reader
                .read_tex_coords(set)
                .map(|it| it.into_f32().collect::<Vec<[f32; 2]>>())
            {
                Some(mut uvs) if uvs.len() == positions.len() => {
                    if let Some(t) = &transform {
                        apply_texture_transform(&mut uvs, t);
                    }
                    // The flattened mesh's winding, restored where a mirroring node flipped it.
                    let mirrored = inst.skin.is_none() && inst.world.determinant() < 0.0;
                    let triangles: Vec<[u32; 3]> = mesh.triangles
                        [p.first_triangle as usize..(p.first_triangle + p.triangle_count) as usize]
                        .iter()
                        .map(|t| {
                            let l = t.map(|v| v - p.first_vertex);
                            if mirrored {
                                [l[0], l[2], l[1]]
                            } else {
                                l
                            }
                        })
                        .collect();
                    let t = tangents(&positions, &normals, &uvs, &triangles);
                    if t.is_none() {
                        self.warnings.push(format!(
                            "primitive '{}': tangents could not be generated; its old ones are dropped",
                            p.name
                        ));
                    }
                    t
                }
                _ => None,
            }
        } else {
            None
        };
        // Morph targets: position deltas through the field's Jacobian at the vertex, normal
        // deltas as the difference of the warped morphed and unmorphed normals, in mesh space.
        let mut targets = Vec::new();
        let jacobians = matches!(field, Some(WarpField::Parts { .. }));
        if let (Some(field), true, true) = (field, jacobians, prim.morph_targets().len() > 0) {
            let frames: Vec<(Mat3, Mat3)> = (0..positions.len())
                .map(|k| {
                    let m = match &inst.skin {
                        Some(pv) => pv.get(k).copied().unwrap_or(Mat4::IDENTITY),
                        None => inst.world,
                    };
                    let o = original.get(k).copied().unwrap_or(Vec3::ZERO);
                    (linear(m), field.eval(m.transform_point3(o)).1)
                })
                .collect();
            let original_normals: Option<Vec<Vec3>> =
                reader.read_normals().map(|it| it.map(Vec3::from).collect());
            // A local normal through the warp: to world by L^-T, the warp's J^-T, back by L^T.
            let warp_normal = |k: usize, n: Vec3| -> Vec3 {
                let (l, j) = frames[k];
                let world = l.inverse().transpose() * n;
                let warped = j.inverse().transpose() * world;
                unit_or(l.transpose() * warped, n)
            };
            let keep_finite = |r: Vec3, d: Vec3| if r.is_finite() { r } else { d };
            for (position_deltas, normal_deltas, _) in reader.read_morph_targets() {
                let position = position_deltas.map(|deltas| {
                    deltas
                        .map(Vec3::from)
                        .enumerate()
                        .map(|(k, d)| match frames.get(k) {
                            Some(&(l, j)) => keep_finite(l.inverse() * (j * (l * d)), d),
                            None => d,
                        })
                        .collect::<Vec<Vec3>>()
                });
                let normal = match (normal_deltas, &original_normals) {
                    (Some(deltas), Some(base)) => Some(
                        deltas
                            .map(Vec3::from)
                            .enumerate()
                            .map(|(k, d)| match base.get(k) {
                                Some(&n) if k < frames.len() => {
                                    keep_finite(warp_normal(k, n + d) - warp_normal(k, n), d)
                                }
                                _ => d,
                            })
                            .collect::<Vec<Vec3>>(),
                    ),
                    _ => None,
                };
                targets.push((position, normal));
            }
        }
        Ok(Some(PrimEdit {
            positions,
            normals: prim.get(&gltf::Semantic::Normals).is_some().then_some(normals),
            tangents,
            targets,
        }))
    }

    fn write_prim(&mut self, gmesh: usize, primitive: usize, edit: PrimEdit) {
        let pos = self.vec3_accessor(&edit.positions, true, Some(ARRAY_BUFFER));
        let nrm = edit
            .normals
            .as_ref()
            .map(|n| self.vec3_accessor(n, false, Some(ARRAY_BUFFER)));
        let tan = edit.tangents.as_ref().map(|t| {
            let flat: Vec<f32> = t.iter().flatten().copied().collect();
            self.float_accessor(&flat, 4, "VEC4", Some(ARRAY_BUFFER), false)
        });
        let targets: Vec<(Option<usize>, Option<usize>)> = edit
            .targets
            .iter()
            .map(|(p, n)| {
                (
                    p.as_ref()
                        .map(|d| self.vec3_accessor(d, true, Some(ARRAY_BUFFER))),
                    n.as_ref()
                        .map(|d| self.vec3_accessor(d, false, Some(ARRAY_BUFFER))),
                )
            })
            .collect();
        let prim = &mut self.root["meshes"][gmesh]["primitives"][primitive];
        prim["attributes"]["POSITION"] = json!(pos);
        if let Some(n) = nrm {
            prim["attributes"]["NORMAL"] = json!(n);
        }
        match tan {
            Some(t) => prim["attributes"]["TANGENT"] = json!(t),
            None if edit.tangents.is_none() => {
                // Tangents of the unwarped surface would shade the warped one wrongly.
                if let Some(a) = prim["attributes"].as_object_mut() {
                    a.remove("TANGENT");
                }
            }
            None => {}
        }
        for (t, (position, normal)) in targets.into_iter().enumerate() {
            if let Some(target) = prim.get_mut("targets").and_then(|v| v.get_mut(t)) {
                if let Some(acc) = position {
                    target["POSITION"] = json!(acc);
                }
                if let Some(acc) = normal {
                    target["NORMAL"] = json!(acc);
                }
            }
        }
    }

    /// Inverse bind matrices for the moved joints: jointWorld' * IBM' = jointWorld * IBM at
    /// rest, so the skin's bind pose is the warped mesh and each joint turns about its warped
    /// origin.
    fn skins(&mut self, world: &[Mat4], moves: &[Vec3]) -> Result<(), String> {
        let src = self.src;
        for skin in src.doc.skins() {
            let joints: Vec<usize> = skin.joints().map(|j| j.index()).collect();
            if joints.iter().all(|&j| moves[j] == Vec3::ZERO) {
                continue;
            }
            let reader = skin.reader(|b| src.buffers.get(b.index()).map(|v| v.as_slice()));
            let ibms: Vec<Mat4> = match reader.read_inverse_bind_matrices() {
                Some(it) => it.map(|m| Mat4::from_cols_array_2d(&m)).collect(),
                None => vec![Mat4::IDENTITY; joints.len()],
            };
            if ibms.len() < joints.len() {
                return Err(format!(
                    "{}: skin {} has {} joints but {} inverse bind matrices",
                    src.file,
                    skin.index(),
                    joints.len(),
                    ibms.len()
                ));
            }
            let mut flat = Vec::with_capacity(16 * joints.len());
            for (&j, ibm) in joints.iter().zip(&ibms) {
                let w = world[j].as_dmat4();
                let new_world = DMat4::from_translation(moves[j].as_dvec3()) * w;
                let mut m = new_world.inverse() * w * ibm.as_dmat4();
                // Exactly affine, as the validator requires of inverse bind matrices.
                m.x_axis.w = 0.0;
                m.y_axis.w = 0.0;
                m.z_axis.w = 0.0;
                m.w_axis.w = 1.0;
                flat.extend(m.to_cols_array().map(|v| v as f32));
            }
            let acc = self.float_accessor(&flat, 16, "MAT4", None, false);
            self.root["skins"][skin.index()]["inverseBindMatrices"] = json!(acc);
        }
        Ok(())
    }

    /// Translation channels of moved nodes: each key shifted as the node's rest translation
    /// was, and its motion about the rest translation mapped by the field's Jacobian there
    /// (in the parent's frame), so the joints do not snap back to their old places.
    fn animations(
        &mut self,
        moves: &[Vec3],
        field: Option<&WarpField>,
        world: &[Mat4],
    ) -> Result<(), String> {
        let Some(field) = field else { return Ok(()) };
        let src = self.src;
        let n = src.doc.nodes().len();
        let mut parent = vec![None; n];
        for node in src.doc.nodes() {
            for c in node.children() {
                parent[c.index()] = Some(node.index());
            }
        }
        for anim in src.doc.animations() {
            let mut uses: HashMap<usize, usize> = HashMap::new();
            for c in anim.channels() {
                *uses.entry(c.sampler().index()).or_default() += 1;
            }
            for c in anim.channels() {
                let node = c.target().node();
                let i = node.index();
                if c.target().property() != gltf::animation::Property::Translation {
                    continue;
                }
                let (pw, pd) = parent[i].map_or((Mat4::IDENTITY, Vec3::ZERO), |p| (world[p], moves[p]));
                let lin = linear(pw);
                if lin.determinant().abs() < 1e-12 {
                    continue;
                }
                let delta = lin.inverse() * (moves[i] - pd);
                let (_, j) = field.eval(world[i].w_axis.truncate());
                let m = lin.inverse() * j * lin;
                if delta == Vec3::ZERO && m == Mat3::IDENTITY {
                    continue;
                }
                let output = c.sampler().output();
                if output.data_type() != gltf::accessor::DataType::F32
                    || output.dimensions() != gltf::accessor::Dimensions::Vec3
                    || output.normalized()
                {
                    self.warnings.push(format!(
                        "animation {} channel on node {i}: translation output is not float VEC3; left as it was",
                        anim.index()
                    ));
                    continue;
                }
                let Some(values) = gltf::accessor::Iter::<[f32; 3]>::new(output, |b: gltf::Buffer| {
                    src.buffers.get(b.index()).map(|v| v.as_slice())
                }) else {
                    continue;
                };
                let rest = Vec3::from(node.transform().decomposed().0);
                let cubic = c.sampler().interpolation() == gltf::animation::Interpolation::CubicSpline;
                let mapped: Vec<Vec3> = values
                    .map(Vec3::from)
                    .enumerate()
                    .map(|(k, v)| {
                        if cubic && k % 3 != 1 {
                            m * v // an in- or out-tangent: a rate, not a place
                        } else {
                            rest + delta + m * (v - rest)
                        }
                    })
                    .collect();
                let acc = self.vec3_accessor(&mapped, true, None);
                let a = &mut self.root["animations"][anim.index()];
                let s = c.sampler().index();
                let shared = uses.get(&s).copied().unwrap_or(0) > 1;
                let target_sampler = if shared {
                    let mut copy = a["samplers"][s].clone();
                    copy["output"] = json!(acc);
                    let samplers = arr(a, "samplers");
                    samplers.push(copy);
                    if let Some(u) = uses.get_mut(&s) {
                        *u -= 1;
                    }
                    samplers.len() - 1
                } else {
                    a["samplers"][s]["output"] = json!(acc);
                    s
                };
                a["channels"][c.index()]["sampler"] = json!(target_sampler);
            }
        }
        Ok(())
    }
}

/// The nodes that use one glTF mesh, each with the `Mesh` primitives it contributed.
type NodeUses = Vec<(usize, Vec<usize>)>;

struct PrimEdit {
    positions: Vec<Vec3>,
    normals: Option<Vec<Vec3>>,
    tangents: Option<Vec<[f32; 4]>>,
    /// Per morph target: new position and normal deltas (None: kept).
    targets: Vec<TargetEdit>,
}

/// One morph target's new (position, normal) deltas; None keeps that attribute's accessor.
type TargetEdit = (Option<Vec<Vec3>>, Option<Vec<Vec3>>);

fn same_positions(a: &[Option<Vec<Vec3>>], b: &[Option<Vec<Vec3>>]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(x, y)| match (x, y) {
            (None, None) => true,
            (Some(x), Some(y)) => {
                let (lo, hi) = x.iter().fold((Vec3::INFINITY, Vec3::NEG_INFINITY), |(l, h), p| {
                    (l.min(*p), h.max(*p))
                });
                let tol = 1e-5 * (hi - lo).length().max(1e-6);
                x.len() == y.len() && x.iter().zip(y).all(|(p, q)| p.distance(*q) <= tol)
            }
            _ => false,
        })
}

/// MikkTSpace tangents (xyz unit, w the bitangent's sign) for an indexed triangle list.
pub(crate) fn tangents(
    positions: &[Vec3],
    normals: &[Vec3],
    uvs: &[[f32; 2]],
    triangles: &[[u32; 3]],
) -> Option<Vec<[f32; 4]>> {
    struct Geometry<'a> {
        positions: &'a [Vec3],
        normals: &'a [Vec3],
        uvs: &'a [[f32; 2]],
        triangles: &'a [[u32; 3]],
        out: Vec<[f32; 4]>,
    }
    impl mikktspace::Geometry for Geometry<'_> {
        fn num_faces(&self) -> usize {
            self.triangles.len()
        }
        fn num_vertices_of_face(&self, _face: usize) -> usize {
            3
        }
        fn position(&self, face: usize, vert: usize) -> [f32; 3] {
            self.positions[self.triangles[face][vert] as usize].to_array()
        }
        fn normal(&self, face: usize, vert: usize) -> [f32; 3] {
            self.normals[self.triangles[face][vert] as usize].to_array()
        }
        fn tex_coord(&self, face: usize, vert: usize) -> [f32; 2] {
            self.uvs[self.triangles[face][vert] as usize]
        }
        fn set_tangent_encoded(&mut self, tangent: [f32; 4], face: usize, vert: usize) {
            // Shared vertices get the last face's value: MikkTSpace splits only where they
            // differ, which an indexed mesh cannot express; the values agree on smooth UVs.
            self.out[self.triangles[face][vert] as usize] = tangent;
        }
    }
    if triangles.iter().flatten().any(|&i| i as usize >= positions.len()) {
        return None;
    }
    let mut g = Geometry {
        positions,
        normals,
        uvs,
        triangles,
        out: vec![[0.0; 4]; positions.len()],
    };
    if !mikktspace::generate_tangents(&mut g) {
        return None;
    }
    Some(
        g.out
            .iter()
            .zip(normals)
            .map(|(t, n)| {
                // Unit and orthogonal to the normal; any unit vector for vertices no face set.
                let v = Vec3::new(t[0], t[1], t[2]);
                let v = unit_or(v - *n * n.dot(v), n.any_orthonormal_vector());
                let w = if t[3] < 0.0 { -1.0 } else { 1.0 };
                [v.x, v.y, v.z, w]
            })
            .collect(),
    )
}

/// KHR_texture_transform as the loader applies it: uv' = T R S uv, R = [cos sin; -sin cos].
fn apply_texture_transform(uvs: &mut [[f32; 2]], t: &Value) {
    let pair = |key: &str, default: [f32; 2]| -> [f32; 2] {
        t[key].as_array().map_or(default, |a| {
            [0, 1].map(|k| a.get(k).and_then(Value::as_f64).map_or(default[k], |v| v as f32))
        })
    };
    let (o, s) = (pair("offset", [0.0, 0.0]), pair("scale", [1.0, 1.0]));
    let (sin, cos) = (t["rotation"].as_f64().unwrap_or(0.0) as f32).sin_cos();
    for uv in uvs.iter_mut() {
        let (x, y) = (uv[0] * s[0], uv[1] * s[1]);
        *uv = [cos * x + sin * y + o[0], -sin * x + cos * y + o[1]];
    }
}

fn sniff_mime(bytes: &[u8]) -> Option<String> {
    let m = if bytes.starts_with(b"\x89PNG") {
        "image/png"
    } else if bytes.starts_with(&[0xFF, 0xD8]) {
        "image/jpeg"
    } else if bytes.len() > 12 && &bytes[0..4] == b"RIFF" && &bytes[8..12] == b"WEBP" {
        "image/webp"
    } else if bytes.starts_with(b"\xABKTX 20") {
        "image/ktx2"
    } else {
        return None;
    };
    Some(m.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mikktspace_tangents_follow_increasing_u() {
        let positions = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]].map(Vec3::from);
        let normals = [Vec3::Z; 4];
        let triangles = [[0, 1, 2], [0, 2, 3]];
        let uvs = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
        for t in tangents(&positions, &normals, &uvs, &triangles).unwrap() {
            assert!((Vec3::new(t[0], t[1], t[2]) - Vec3::X).length() < 1e-5, "{t:?}");
            assert_eq!(t[3], 1.0);
        }
        // u running the other way: the tangent turns round; a mirrored v flips the sign.
        let flipped = uvs.map(|[u, v]| [1.0 - u, v]);
        for t in tangents(&positions, &normals, &flipped, &triangles).unwrap() {
            assert!((Vec3::new(t[0], t[1], t[2]) + Vec3::X).length() < 1e-5, "{t:?}");
            assert_eq!(t[3], -1.0);
        }
    }

    #[test]
    fn texture_transform_matches_the_loader() {
        let mut uvs = [[1.0, 0.0]];
        let t = json!({ "offset": [0.5, 0.0], "rotation": std::f64::consts::FRAC_PI_2, "scale": [2.0, 1.0] });
        apply_texture_transform(&mut uvs, &t);
        // S: (2, 0); R: (cos*2, -sin*2) = (0, -2); T: (0.5, -2).
        assert!(
            (uvs[0][0] - 0.5).abs() < 1e-6 && (uvs[0][1] + 2.0).abs() < 1e-6,
            "{uvs:?}"
        );
    }
}
