//! `Mesh` -> a self-contained GLB: one node, one mesh, a primitive per `Primitive`, base-colour
//! materials with their textures embedded as PNG. Output passes the Khronos glTF-Validator.

use super::images::encode_png;
use crate::mesh::{AlphaMode, Mesh, Sampler, Wrap};
use serde_json::{json, Value};

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;

/// The binary chunk under construction and the views/accessors that describe it.
#[derive(Default)]
struct Builder {
    bin: Vec<u8>,
    views: Vec<Value>,
    accessors: Vec<Value>,
}

impl Builder {
    /// Appends `bytes` as a bufferView (4-byte aligned, as every accessor type here needs).
    fn view(&mut self, bytes: &[u8], target: Option<u32>) -> usize {
        while self.bin.len() % 4 != 0 {
            self.bin.push(0);
        }
        let mut v = json!({ "buffer": 0, "byteOffset": self.bin.len(), "byteLength": bytes.len() });
        if let Some(t) = target {
            v["target"] = json!(t);
        }
        self.bin.extend_from_slice(bytes);
        self.views.push(v);
        self.views.len() - 1
    }

    fn accessor(
        &mut self,
        view: usize,
        component: u32,
        count: usize,
        ty: &str,
        minmax: Option<(Value, Value)>,
    ) -> usize {
        let mut a = json!({ "bufferView": view, "componentType": component, "count": count, "type": ty });
        if let Some((lo, hi)) = minmax {
            a["min"] = lo;
            a["max"] = hi;
        }
        self.accessors.push(a);
        self.accessors.len() - 1
    }
}

fn wrap_code(w: Wrap) -> u32 {
    match w {
        Wrap::Repeat => 10497,
        Wrap::MirroredRepeat => 33648,
        Wrap::ClampToEdge => 33071,
    }
}

/// Writes `mesh` as GLB bytes.
pub fn export_glb(mesh: &Mesh) -> Result<Vec<u8>, String> {
    let mut b = Builder::default();

    // Images (PNG), then one texture per distinct (image, sampler) pair.
    let mut images = Vec::new();
    for img in &mesh.images {
        let png = encode_png(img)?;
        let view = b.view(&png, None);
        let mut v = json!({ "bufferView": view, "mimeType": "image/png" });
        if !img.name.is_empty() {
            v["name"] = json!(img.name);
        }
        images.push(v);
    }
    let mut samplers: Vec<Sampler> = Vec::new();
    let mut textures: Vec<(usize, usize)> = Vec::new();
    let mut materials = Vec::new();
    for m in &mesh.materials {
        let mut pbr = json!({
            "baseColorFactor": m.base_color_factor,
            "metallicFactor": m.metallic_factor,
            "roughnessFactor": m.roughness_factor,
        });
        if let Some((image, sampler)) = m.base_color_texture {
            if image >= mesh.images.len() {
                return Err(format!(
                    "material '{}' refers to image {image}, which does not exist",
                    m.name
                ));
            }
            let s = samplers.iter().position(|x| *x == sampler).unwrap_or_else(|| {
                samplers.push(sampler);
                samplers.len() - 1
            });
            let t = textures.iter().position(|x| *x == (image, s)).unwrap_or_else(|| {
                textures.push((image, s));
                textures.len() - 1
            });
            pbr["baseColorTexture"] = json!({ "index": t });
        }
        let mut v = json!({ "pbrMetallicRoughness": pbr });
        if !m.name.is_empty() {
            v["name"] = json!(m.name);
        }
        match m.alpha_mode {
            AlphaMode::Opaque => {}
            AlphaMode::Mask => {
                v["alphaMode"] = json!("MASK");
                v["alphaCutoff"] = json!(m.alpha_cutoff);
            }
            AlphaMode::Blend => v["alphaMode"] = json!("BLEND"),
        }
        if m.double_sided {
            v["doubleSided"] = json!(true);
        }
        materials.push(v);
    }

    let mut primitives = Vec::new();
    for p in &mesh.primitives {
        if p.triangle_count == 0 || p.vertex_count == 0 {
            continue;
        }
        let vr = p.first_vertex as usize..(p.first_vertex + p.vertex_count) as usize;
        let tr = p.first_triangle as usize..(p.first_triangle + p.triangle_count) as usize;
        if vr.end > mesh.positions.len() || tr.end > mesh.triangles.len() {
            return Err(format!("primitive '{}' ranges lie outside the mesh", p.name));
        }
        let positions = &mesh.positions[vr.clone()];
        let (mut lo, mut hi) = ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]);
        for q in positions {
            for k in 0..3 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
        let view = b.view(bytemuck::cast_slice(positions), Some(ARRAY_BUFFER));
        let pos = b.accessor(view, FLOAT, positions.len(), "VEC3", Some((json!(lo), json!(hi))));
        // The validator requires unit normals; computed ones already are, file ones may drift.
        let normals: Vec<[f32; 3]> = mesh.normals[vr.clone()]
            .iter()
            .map(|&n| crate::mesh::unit_normal(n.into()).to_array())
            .collect();
        let view = b.view(bytemuck::cast_slice(&normals), Some(ARRAY_BUFFER));
        let nrm = b.accessor(view, FLOAT, normals.len(), "VEC3", None);
        let mut attributes = json!({ "POSITION": pos, "NORMAL": nrm });
        if mesh.has_uvs {
            let view = b.view(bytemuck::cast_slice(&mesh.uvs[vr.clone()]), Some(ARRAY_BUFFER));
            attributes["TEXCOORD_0"] = json!(b.accessor(view, FLOAT, vr.len(), "VEC2", None));
        }
        let mut local = Vec::with_capacity(tr.len() * 3);
        for t in &mesh.triangles[tr.clone()] {
            for &i in t {
                if !(vr.start as u32..vr.end as u32).contains(&i) {
                    return Err(format!(
                        "primitive '{}' has a triangle using a vertex of another primitive",
                        p.name
                    ));
                }
                local.push(i - p.first_vertex);
            }
        }
        let indices = if p.vertex_count <= u16::MAX as u32 {
            let short: Vec<u16> = local.iter().map(|&i| i as u16).collect();
            let view = b.view(bytemuck::cast_slice(&short), Some(ELEMENT_ARRAY_BUFFER));
            b.accessor(view, UNSIGNED_SHORT, short.len(), "SCALAR", None)
        } else {
            let view = b.view(bytemuck::cast_slice(&local), Some(ELEMENT_ARRAY_BUFFER));
            b.accessor(view, UNSIGNED_INT, local.len(), "SCALAR", None)
        };
        let mut prim = json!({ "attributes": attributes, "indices": indices, "mode": 4 });
        if p.material < materials.len() {
            prim["material"] = json!(p.material);
        }
        primitives.push(prim);
    }
    if primitives.is_empty() {
        return Err("nothing to export: the mesh has no triangles".into());
    }

    let mut doc = json!({
        "asset": { "version": "2.0", "generator": concat!("stylenet ", env!("CARGO_PKG_VERSION")) },
        "scene": 0,
        "scenes": [{ "nodes": [0] }],
        "nodes": [{ "mesh": 0, "name": "stylenet" }],
        "meshes": [{ "primitives": primitives }],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{ "byteLength": b.bin.len() }],
    });
    if !materials.is_empty() {
        doc["materials"] = json!(materials);
    }
    if !images.is_empty() {
        doc["images"] = json!(images);
        doc["samplers"] = json!(samplers
            .iter()
            .map(|s| {
                let mut v = json!({ "wrapS": wrap_code(s.wrap_s), "wrapT": wrap_code(s.wrap_t) });
                if let Some(f) = s.mag_filter {
                    v["magFilter"] = json!(f);
                }
                if let Some(f) = s.min_filter {
                    v["minFilter"] = json!(f);
                }
                v
            })
            .collect::<Vec<_>>());
        doc["textures"] = json!(textures
            .iter()
            .map(|(i, s)| json!({ "source": i, "sampler": s }))
            .collect::<Vec<_>>());
    }
    Ok(glb(&serde_json::to_vec(&doc).map_err(|e| e.to_string())?, b.bin))
}

/// GLB container: 12-byte header, JSON chunk padded with spaces, BIN chunk padded with zeros.
pub(super) fn glb(json: &[u8], mut bin: Vec<u8>) -> Vec<u8> {
    let mut json = json.to_vec();
    while !json.len().is_multiple_of(4) {
        json.push(b' ');
    }
    while !bin.len().is_multiple_of(4) {
        bin.push(0);
    }
    let total = 12 + 8 + json.len() + 8 + bin.len();
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&json);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}
