//! KHR_mesh_quantization: integer POSITION, NORMAL and TEXCOORD accessors (what meshopt-encoded
//! and gltfpack'd files carry) turned into float accessors, so the loader reads floats only.
//! The dequantizing transform itself is in the node graph, which the loader bakes as usual.

use super::synthetic::{normalized_max, AddedAccessors};
use super::LoadError;
use gltf::json;
use gltf::json::accessor::{ComponentType as C, GenericComponentType, Type};
use gltf::json::mesh::Semantic;
use gltf::json::validation::Checked;
use std::collections::HashMap;

pub(super) const EXTENSION: &str = "KHR_mesh_quantization";

/// Rewrites the quantized attributes of every primitive when the file uses the extension.
/// Accessors this does not handle (wrong type, sparse, out of range) are left for the loader's
/// own checks to refuse with their usual errors.
pub(super) fn dequantize(
    root: &mut json::Root,
    buffers: &mut Vec<Vec<u8>>,
    max_elements: usize,
    main: &str,
) -> Result<(), LoadError> {
    if !root.extensions_used.iter().any(|e| e == EXTENSION) {
        return Ok(());
    }
    let mut added = AddedAccessors::new(buffers);
    let mut done: HashMap<usize, json::Index<json::Accessor>> = HashMap::new();
    for m in 0..root.meshes.len() {
        for p in 0..root.meshes[m].primitives.len() {
            let keys: Vec<(Checked<Semantic>, usize)> = root.meshes[m].primitives[p]
                .attributes
                .iter()
                .map(|(k, v)| (k.clone(), v.value()))
                .collect();
            for (key, acc_index) in keys {
                let (dims, allowed): (Type, &[C]) = match &key {
                    Checked::Valid(Semantic::Positions) => (Type::Vec3, &[C::I8, C::U8, C::I16, C::U16]),
                    Checked::Valid(Semantic::Normals) => (Type::Vec3, &[C::I8, C::I16]),
                    Checked::Valid(Semantic::TexCoords(_)) => (Type::Vec2, &[C::I8, C::U8, C::I16, C::U16]),
                    _ => continue,
                };
                let new = match done.get(&acc_index) {
                    Some(&i) => i,
                    None => {
                        let Some(acc) = root.accessors.get(acc_index) else {
                            continue;
                        };
                        let (Checked::Valid(t), Checked::Valid(GenericComponentType(ct))) =
                            (acc.type_, acc.component_type)
                        else {
                            continue;
                        };
                        if t != dims || !allowed.contains(&ct) || acc.sparse.is_some() {
                            continue;
                        }
                        let what = key.to_string();
                        let values = read_as_f32(root, buffers, acc_index, max_elements).map_err(|e| {
                            LoadError::new(main, format!("accessor {acc_index} ({what}): {e}"))
                        })?;
                        let bytes: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
                        let count = values.len() / dims.multiplicity();
                        let i = added.push(root, dims, C::F32, false, count, &bytes);
                        done.insert(acc_index, i);
                        i
                    }
                };
                root.meshes[m].primitives[p].attributes.insert(key, new);
            }
        }
    }
    added.finish(root, buffers);
    Ok(())
}

/// The accessor's components as floats (normalized ones scaled to [-1, 1] or [0, 1]), after
/// checking that every element lies inside its view.
fn read_as_f32(
    root: &json::Root,
    buffers: &[Vec<u8>],
    index: usize,
    max_elements: usize,
) -> Result<Vec<f32>, String> {
    let acc = &root.accessors[index];
    let (Checked::Valid(t), Checked::Valid(GenericComponentType(ct))) = (acc.type_, acc.component_type)
    else {
        return Err("invalid type".into());
    };
    let count = acc.count.0 as usize;
    if count == 0 || count > max_elements {
        return Err(format!("has {count} elements (1 to {max_elements} allowed)"));
    }
    let view_index = acc.buffer_view.ok_or("has no bufferView")?.value();
    let view = root
        .buffer_views
        .get(view_index)
        .ok_or("refers to a missing bufferView")?;
    let view_offset = view.byte_offset.map_or(0, |o| o.0 as usize);
    let data = buffers
        .get(view.buffer.value())
        .and_then(|b| b.get(view_offset..view_offset.checked_add(view.byte_length.0 as usize)?))
        .ok_or("its bufferView lies outside its buffer")?;
    let (dims, size) = (t.multiplicity(), ct.size());
    let elem = dims * size;
    let stride = view.byte_stride.map_or(elem, |s| s.0);
    let offset = acc.byte_offset.map_or(0, |o| o.0 as usize);
    let end = (count - 1)
        .checked_mul(stride)
        .and_then(|x| x.checked_add(offset)?.checked_add(elem));
    if stride < elem || end.is_none_or(|end| end > data.len()) {
        return Err(format!(
            "reads past the end of bufferView {view_index} ({count} elements of {elem} bytes, stride {stride})"
        ));
    }
    let scale = if acc.normalized {
        1.0 / normalized_max(ct)
    } else {
        1.0
    };
    let mut out = Vec::with_capacity(count * dims);
    for k in 0..count {
        let e = &data[offset + k * stride..][..elem];
        for c in e.chunks_exact(size) {
            let v = match ct {
                C::I8 => c[0] as i8 as f32,
                C::U8 => c[0] as f32,
                C::I16 => i16::from_le_bytes([c[0], c[1]]) as f32,
                C::U16 => u16::from_le_bytes([c[0], c[1]]) as f32,
                C::U32 => u32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f32,
                C::F32 => f32::from_le_bytes([c[0], c[1], c[2], c[3]]),
            };
            // glTF: normalized signed values clamp at -1 (both -128 and -127 are -1.0).
            out.push((v * scale).max(if acc.normalized { -1.0 } else { f32::MIN }));
        }
    }
    Ok(out)
}
