//! KHR_draco_mesh_compression: each compressed triangle primitive's stream decoded (draco-core)
//! into plain accessors, and the primitive pointed at them, so the loader then reads it like any
//! other primitive.

use super::synthetic::{encode_components, normalized_max, AddedAccessors};
use super::LoadError;
use draco_core::{DataType, DecodeLimits, DecoderBuffer, MeshDecoder};
use gltf::json;
use gltf::json::accessor::{ComponentType, GenericComponentType, Type};
use gltf::json::mesh::Mode;
use gltf::json::validation::Checked;
use std::collections::{BTreeMap, HashMap};

pub(super) const EXTENSION: &str = "KHR_draco_mesh_compression";

/// The extension's object on a primitive.
#[derive(serde::Deserialize)]
#[serde(rename_all = "camelCase")]
struct Compressed {
    buffer_view: usize,
    /// Attribute semantic -> the Draco attribute's unique id.
    attributes: BTreeMap<String, u32>,
}

/// What one decoded stream became: semantic -> new accessor, and the new indices.
#[derive(Clone)]
struct Decoded {
    attributes: Vec<(String, json::Index<json::Accessor>)>,
    indices: json::Index<json::Accessor>,
}

/// Decodes every compressed triangle primitive of `root`, adding its accessors to one new
/// buffer appended to `buffers` (views already checked to lie inside their buffers).
pub(super) fn decode_primitives(
    root: &mut json::Root,
    buffers: &mut Vec<Vec<u8>>,
    max_elements: usize,
    main: &str,
) -> Result<(), LoadError> {
    let mut added = AddedAccessors::new(buffers);
    // Primitives that share one stream (instanced or duplicated meshes) decode it once.
    let mut done: HashMap<(usize, Vec<(String, u32)>), Decoded> = HashMap::new();
    for m in 0..root.meshes.len() {
        for p in 0..root.meshes[m].primitives.len() {
            let prim = &root.meshes[m].primitives[p];
            let Some(ext) = prim.extensions.as_ref().and_then(|e| e.others.get(EXTENSION)) else {
                continue;
            };
            // Other modes are skipped by the loader; so is their stream.
            if !matches!(
                prim.mode,
                Checked::Valid(Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan)
            ) {
                continue;
            }
            let mesh_name = root.meshes[m].name.clone().unwrap_or_else(|| format!("mesh{m}"));
            let err = |e: String| {
                LoadError::new(
                    main,
                    format!("mesh '{mesh_name}' primitive {p} ({EXTENSION}): {e}"),
                )
            };
            let c: Compressed = serde_json::from_value(ext.clone())
                .map_err(|e| err(format!("malformed extension object ({e})")))?;
            let key = (
                c.buffer_view,
                c.attributes.clone().into_iter().collect::<Vec<_>>(),
            );
            let decoded = match done.get(&key) {
                Some(d) => d.clone(),
                None => {
                    let targets: Vec<(String, u32, json::Accessor)> = c
                        .attributes
                        .iter()
                        .filter_map(|(semantic, &id)| {
                            let (_, acc) =
                                prim.attributes.iter().find(|(k, _)| k.to_string() == *semantic)?;
                            Some((semantic.clone(), id, root.accessors.get(acc.value())?.clone()))
                        })
                        .collect();
                    let d =
                        decode_stream(root, buffers, &mut added, &c, &targets, max_elements).map_err(err)?;
                    done.insert(key, d.clone());
                    d
                }
            };
            let prim = &mut root.meshes[m].primitives[p];
            for (semantic, index) in decoded.attributes {
                if let Some((_, acc)) = prim
                    .attributes
                    .iter_mut()
                    .find(|(k, _)| k.to_string() == semantic)
                {
                    *acc = index;
                }
            }
            prim.indices = Some(decoded.indices);
            // Draco's faces are a triangle list whatever the primitive's mode was.
            prim.mode = Checked::Valid(Mode::Triangles);
            if let Some(e) = prim.extensions.as_mut() {
                e.others.remove(EXTENSION);
            }
        }
    }
    added.finish(root, buffers);
    Ok(())
}

/// Decodes one stream; `targets` are (semantic, Draco attribute id, the primitive's accessor,
/// whose type and component type the decoded values are written in).
fn decode_stream(
    root: &mut json::Root,
    buffers: &[Vec<u8>],
    added: &mut AddedAccessors,
    c: &Compressed,
    targets: &[(String, u32, json::Accessor)],
    max_elements: usize,
) -> Result<Decoded, String> {
    let view = root.buffer_views.get(c.buffer_view).ok_or_else(|| {
        format!(
            "refers to bufferView {}, of {}",
            c.buffer_view,
            root.buffer_views.len()
        )
    })?;
    let offset = view.byte_offset.map_or(0, |o| o.0 as usize);
    let stream = buffers
        .get(view.buffer.value())
        .and_then(|b| b.get(offset..offset.checked_add(view.byte_length.0 as usize)?))
        .ok_or_else(|| format!("bufferView {} lies outside its buffer", c.buffer_view))?;
    // Ceilings at the loader's own limits, so a hostile header is refused before it allocates.
    let limits = DecodeLimits::default()
        .with_max_points(max_elements as u64)
        .with_max_faces(max_elements as u64)
        .with_max_decoded_bytes(super::meshopt::MAX_FALLBACK_BYTES as u64);
    let mut mesh = draco_core::Mesh::new();
    MeshDecoder::new()
        .decode(&mut DecoderBuffer::new(stream).with_limits(limits), &mut mesh)
        .map_err(|e| {
            format!(
                "corrupt Draco stream in bufferView {} ({})",
                c.buffer_view,
                e.message()
            )
        })?;
    let n = mesh.num_points();
    if mesh.num_faces() == 0 || n == 0 {
        return Err("the Draco stream decodes no triangles".into());
    }
    if n > max_elements || mesh.num_faces() > max_elements {
        return Err(format!(
            "the Draco stream decodes {n} points and {} triangles, over the limit of {max_elements}",
            mesh.num_faces()
        ));
    }
    let mut attributes = Vec::new();
    for (semantic, id, acc) in targets {
        let attr = mesh.attribute_by_unique_id(*id).ok_or_else(|| {
            format!("{semantic} names Draco attribute {id}, which the stream does not have")
        })?;
        let (Checked::Valid(type_), Checked::Valid(GenericComponentType(component_type))) =
            (acc.type_, acc.component_type)
        else {
            return Err(format!("{semantic}'s accessor has an invalid type"));
        };
        let values = attr.read_f32s(n, type_.multiplicity());
        let source_float = matches!(attr.data_type(), DataType::Float32 | DataType::Float64);
        // Floats that the accessor declares as normalized integers are scaled up; integers
        // that it declares as floats keep Draco's normalization.
        let scale = if source_float && acc.normalized {
            normalized_max(component_type)
        } else if !source_float && attr.normalized() && component_type == ComponentType::F32 {
            1.0 / draco_max(attr.data_type())
        } else {
            1.0
        };
        let bytes = encode_components(&values, component_type, scale);
        let index = added.push(root, type_, component_type, acc.normalized, n, &bytes);
        attributes.push((semantic.clone(), index));
    }
    let mut bytes = Vec::with_capacity(mesh.num_faces() * 12);
    for face in mesh.faces() {
        for corner in face {
            bytes.extend(corner.0.to_le_bytes());
        }
    }
    let indices = added.push(
        root,
        Type::Scalar,
        ComponentType::U32,
        false,
        mesh.num_faces() * 3,
        &bytes,
    );
    Ok(Decoded { attributes, indices })
}

fn draco_max(t: DataType) -> f32 {
    match t {
        DataType::Int8 => 127.0,
        DataType::Uint8 => 255.0,
        DataType::Int16 => 32767.0,
        DataType::Uint16 => 65535.0,
        DataType::Int32 => i32::MAX as f32,
        DataType::Uint32 => u32::MAX as f32,
        _ => 1.0,
    }
}
