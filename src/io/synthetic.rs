//! Plain accessors that the decoders add to a document (Draco's decoded attributes, dequantized
//! positions): their bytes go to one buffer of the loader's own, appended after the file's
//! buffers, so the reader past the decoders sees only ordinary, tightly packed accessors.

use gltf::json;
use gltf::json::accessor::{ComponentType, GenericComponentType, Type};
use gltf::json::validation::{Checked, USize64};

pub(super) struct AddedAccessors {
    /// The index the buffer gets in the document (after the file's own).
    buffer: usize,
    data: Vec<u8>,
}

impl AddedAccessors {
    pub(super) fn new(buffers: &[Vec<u8>]) -> Self {
        AddedAccessors {
            buffer: buffers.len(),
            data: Vec::new(),
        }
    }

    /// Adds `count` elements of `type_` x `component_type`, packed in `bytes`, as a new view and
    /// accessor of `root`; returns the accessor's index.
    pub(super) fn push(
        &mut self,
        root: &mut json::Root,
        type_: Type,
        component_type: ComponentType,
        normalized: bool,
        count: usize,
        bytes: &[u8],
    ) -> json::Index<json::Accessor> {
        // Views start 4-aligned, as glTF asks of vertex attributes.
        while !self.data.len().is_multiple_of(4) {
            self.data.push(0);
        }
        let offset = self.data.len();
        self.data.extend_from_slice(bytes);
        root.buffer_views.push(json::buffer::View {
            buffer: json::Index::new(self.buffer as u32),
            byte_length: USize64(bytes.len() as u64),
            byte_offset: Some(USize64(offset as u64)),
            byte_stride: None,
            name: None,
            target: None,
            extensions: None,
            extras: Default::default(),
        });
        root.accessors.push(json::Accessor {
            buffer_view: Some(json::Index::new(root.buffer_views.len() as u32 - 1)),
            byte_offset: None,
            count: USize64(count as u64),
            component_type: Checked::Valid(GenericComponentType(component_type)),
            extensions: None,
            extras: Default::default(),
            type_: Checked::Valid(type_),
            min: None,
            max: None,
            name: None,
            normalized,
            sparse: None,
        });
        json::Index::new(root.accessors.len() as u32 - 1)
    }

    /// Appends the buffer to the document and its bytes to `buffers` (nothing when unused).
    pub(super) fn finish(self, root: &mut json::Root, buffers: &mut Vec<Vec<u8>>) {
        if self.data.is_empty() {
            return;
        }
        debug_assert_eq!(buffers.len(), self.buffer);
        root.buffers.push(json::Buffer {
            byte_length: USize64(self.data.len() as u64),
            name: None,
            uri: None,
            extensions: None,
            extras: Default::default(),
        });
        buffers.push(self.data);
    }
}

/// Little-endian bytes of `values * scale` as `component_type` (integer targets round and
/// saturate).
pub(super) fn encode_components(values: &[f32], component_type: ComponentType, scale: f32) -> Vec<u8> {
    let mut out = Vec::with_capacity(values.len() * component_type.size());
    for &v in values {
        let r = (v * scale).round();
        match component_type {
            ComponentType::F32 => out.extend((v * scale).to_le_bytes()),
            ComponentType::I8 => out.extend((r as i8).to_le_bytes()),
            ComponentType::U8 => out.extend((r as u8).to_le_bytes()),
            ComponentType::I16 => out.extend((r as i16).to_le_bytes()),
            ComponentType::U16 => out.extend((r as u16).to_le_bytes()),
            ComponentType::U32 => out.extend((r as u32).to_le_bytes()),
        }
    }
    out
}

/// The largest value of a normalized integer component (1 for floats).
pub(super) fn normalized_max(component_type: ComponentType) -> f32 {
    match component_type {
        ComponentType::I8 => 127.0,
        ComponentType::U8 => 255.0,
        ComponentType::I16 => 32767.0,
        ComponentType::U16 => 65535.0,
        ComponentType::U32 => u32::MAX as f32,
        ComponentType::F32 => 1.0,
    }
}
