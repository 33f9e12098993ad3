//! EXT_meshopt_compression: each compressed bufferView decoded (meshopt-rs) into the bytes it
//! stands for, written where the view points, so the loader then reads it like any view.
//!
//! meshopt-rs asserts on vertex sizes and index counts, so every stream's mode, filter, stride,
//! count and byte ranges are checked here first: a corrupt file gets an error, never a panic.

use super::LoadError;

pub(super) const EXTENSION: &str = "EXT_meshopt_compression";

/// A decoded fallback buffer (one that holds no data of its own) larger than this is refused:
/// a few bytes of stream can claim any size, and 512 MiB holds more than a model at the
/// loader's vertex limit needs (4M vertices of position, normal, UV, tangent and skin data and
/// their indices come to about 350 MB).
pub(super) const MAX_FALLBACK_BYTES: usize = 512 << 20;

/// The extension's object on a bufferView.
#[derive(serde::Deserialize)]
#[serde(rename_all = "camelCase")]
struct Compressed {
    buffer: usize,
    #[serde(default)]
    byte_offset: usize,
    byte_length: usize,
    byte_stride: usize,
    count: usize,
    mode: String,
    #[serde(default)]
    filter: Option<String>,
}

/// Whether `buffer` is a fallback buffer: it stands for the decoded views and has no data of
/// its own that we need (its uri, if any, is the uncompressed copy and is not fetched).
pub(super) fn is_fallback(buffer: &gltf::Buffer) -> bool {
    buffer
        .extension_value(EXTENSION)
        .and_then(|e| e.get("fallback"))
        .and_then(serde_json::Value::as_bool)
        .unwrap_or(false)
}

/// Decodes every compressed view of `doc` into `buffers` (views already checked to lie inside
/// their buffers).
pub(super) fn decode_views(
    doc: &gltf::Document,
    buffers: &mut [Vec<u8>],
    main: &str,
) -> Result<(), LoadError> {
    // Decode everything before writing anything, so no stream is read from bytes another
    // view's output has overwritten.
    let mut decoded: Vec<(usize, usize, Vec<u8>)> = Vec::new();
    for view in doc.views() {
        let Some(ext) = view.extension_value(EXTENSION) else {
            continue;
        };
        let err = |p: String| LoadError::new(main, format!("bufferView {} ({EXTENSION}): {p}", view.index()));
        let c: Compressed = serde_json::from_value(ext.clone())
            .map_err(|e| err(format!("malformed extension object ({e})")))?;
        let src = c
            .byte_offset
            .checked_add(c.byte_length)
            .and_then(|end| buffers.get(c.buffer)?.get(c.byte_offset..end))
            .ok_or_else(|| {
                err(format!(
                    "its compressed data ({} bytes at offset {} of buffer {}) lies outside that buffer",
                    c.byte_length, c.byte_offset, c.buffer
                ))
            })?;
        check_layout(&c).map_err(err)?;
        let size = c
            .count
            .checked_mul(c.byte_stride)
            .filter(|&s| s <= view.length())
            .ok_or_else(|| {
                err(format!(
                    "{} elements of {} bytes do not fit the view's {} bytes",
                    c.count,
                    c.byte_stride,
                    view.length()
                ))
            })?;
        if view.stride().is_some_and(|s| s != c.byte_stride) {
            return Err(err(format!(
                "byteStride {} differs from the view's byteStride {}",
                c.byte_stride,
                view.stride().unwrap_or(0)
            )));
        }
        let mut bytes = match c.mode.as_str() {
            "ATTRIBUTES" => decode_attributes(c.count, c.byte_stride, src),
            "TRIANGLES" => decode_indices(c.count, c.byte_stride, src, true),
            _ => decode_indices(c.count, c.byte_stride, src, false),
        }
        .map_err(|e| err(format!("corrupt {} stream ({e})", c.mode)))?;
        debug_assert_eq!(bytes.len(), size);
        apply_filter(c.filter.as_deref(), c.byte_stride, &mut bytes);
        decoded.push((view.buffer().index(), view.offset(), bytes));
    }
    for (buffer, offset, bytes) in decoded {
        // In range: the view lies inside its buffer and the output fits the view.
        if let Some(dst) = buffers[buffer].get_mut(offset..offset + bytes.len()) {
            dst.copy_from_slice(&bytes);
        }
    }
    Ok(())
}

/// The extension's rules for mode, filter and stride (what meshopt-rs would otherwise assert).
fn check_layout(c: &Compressed) -> Result<(), String> {
    let s = c.byte_stride;
    match c.mode.as_str() {
        "ATTRIBUTES" => {
            if s == 0 || s > 256 || !s.is_multiple_of(4) {
                return Err(format!(
                    "byteStride {s} is not allowed for ATTRIBUTES (a multiple of 4, at most 256)"
                ));
            }
        }
        "TRIANGLES" | "INDICES" => {
            if s != 2 && s != 4 {
                return Err(format!("byteStride {s} is not allowed for {} (2 or 4)", c.mode));
            }
            if c.mode == "TRIANGLES" && !c.count.is_multiple_of(3) {
                return Err(format!("TRIANGLES count {} is not a multiple of 3", c.count));
            }
        }
        other => {
            return Err(format!(
                "unknown mode '{other}' (ATTRIBUTES, TRIANGLES or INDICES)"
            ))
        }
    }
    let filter = c.filter.as_deref().unwrap_or("NONE");
    let ok = match filter {
        "NONE" => true,
        "OCTAHEDRAL" => s == 4 || s == 8,
        "QUATERNION" => s == 8,
        "EXPONENTIAL" => s.is_multiple_of(4),
        other => return Err(format!("unknown filter '{other}'")),
    };
    if filter != "NONE" && c.mode != "ATTRIBUTES" {
        return Err(format!(
            "filter {filter} is only allowed with ATTRIBUTES, not {}",
            c.mode
        ));
    }
    if !ok {
        return Err(format!("byteStride {s} is not allowed with filter {filter}"));
    }
    Ok(())
}

fn describe_vertex_error(e: meshopt_rs::vertex::DecodeError) -> &'static str {
    use meshopt_rs::vertex::DecodeError as E;
    match e {
        E::InvalidHeader => "bad header",
        E::UnsupportedVersion => "unsupported encoding version",
        E::ExtraBytes => "unexpected bytes after the data",
        E::UnexpectedEof => "truncated",
    }
}

fn describe_index_error(e: meshopt_rs::index::DecodeError) -> &'static str {
    use meshopt_rs::index::DecodeError as E;
    match e {
        E::InvalidHeader => "bad header",
        E::UnsupportedVersion => "unsupported encoding version",
        E::ExtraBytes => "unexpected bytes after the data",
        E::UnexpectedEof => "truncated",
    }
}

/// A vertex of `WORDS` 4-byte words: meshopt-rs takes the vertex size from the element type.
fn decode_vertices<const WORDS: usize>(count: usize, src: &[u8]) -> Result<Vec<u8>, &'static str> {
    let mut out = vec![[[0u8; 4]; WORDS]; count];
    meshopt_rs::vertex::buffer::decode_vertex_buffer(&mut out, src).map_err(describe_vertex_error)?;
    Ok(out.into_flattened().into_flattened())
}

/// `stride` is checked: a multiple of 4 in 4..=256.
fn decode_attributes(count: usize, stride: usize, src: &[u8]) -> Result<Vec<u8>, &'static str> {
    macro_rules! by_words {
        ($($n:literal)*) => {
            match stride / 4 {
                $($n => decode_vertices::<$n>(count, src),)*
                _ => Err("byteStride out of range"),
            }
        };
    }
    by_words!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 19 20 21 22 23 24 25 26 27 28 29 30 31 32
              33 34 35 36 37 38 39 40 41 42 43 44 45 46 47 48 49 50 51 52 53 54 55 56 57 58 59 60 61
              62 63 64)
}

/// `stride` is 2 or 4; for `triangles`, `count` is a multiple of 3 (both checked).
fn decode_indices(count: usize, stride: usize, src: &[u8], triangles: bool) -> Result<Vec<u8>, &'static str> {
    let mut indices = vec![0u32; count];
    if triangles {
        meshopt_rs::index::buffer::decode_index_buffer(&mut indices, src).map_err(describe_index_error)?;
    } else {
        meshopt_rs::index::sequence::decode_index_sequence(&mut indices, src)
            .map_err(describe_index_error)?;
    }
    Ok(if stride == 2 {
        // As meshoptimizer writes 16-bit indices: the low half (a corrupt stream's larger
        // values are caught later as out-of-range indices).
        indices.iter().flat_map(|&i| (i as u16).to_le_bytes()).collect()
    } else {
        indices.iter().flat_map(|&i| i.to_le_bytes()).collect()
    })
}

/// Undoes the encoder's filter in place (`filter` and `stride` are checked).
fn apply_filter(filter: Option<&str>, stride: usize, bytes: &mut [u8]) {
    use meshopt_rs::vertex::filter;
    match (filter.unwrap_or("NONE"), stride) {
        ("OCTAHEDRAL", 4) => {
            let mut v: Vec<[u8; 4]> = bytes.as_chunks::<4>().0.to_vec();
            filter::decode_filter_oct_8(&mut v);
            bytes.copy_from_slice(v.as_flattened());
        }
        ("OCTAHEDRAL", 8) => with_u16x4(bytes, filter::decode_filter_oct_16),
        ("QUATERNION", _) => with_u16x4(bytes, filter::decode_filter_quat),
        ("EXPONENTIAL", _) => {
            let mut v: Vec<u32> = bytes
                .as_chunks::<4>()
                .0
                .iter()
                .map(|b| u32::from_le_bytes(*b))
                .collect();
            filter::decode_filter_exp(&mut v);
            for (dst, x) in bytes.as_chunks_mut::<4>().0.iter_mut().zip(v) {
                *dst = x.to_le_bytes();
            }
        }
        _ => {}
    }
}

fn with_u16x4(bytes: &mut [u8], f: fn(&mut [[u16; 4]])) {
    let mut v: Vec<[u16; 4]> = bytes
        .as_chunks::<8>()
        .0
        .iter()
        .map(|b| std::array::from_fn(|k| u16::from_le_bytes([b[2 * k], b[2 * k + 1]])))
        .collect();
    f(&mut v);
    for (dst, q) in bytes.as_chunks_mut::<8>().0.iter_mut().zip(v) {
        for k in 0..4 {
            dst[2 * k..2 * k + 2].copy_from_slice(&q[k].to_le_bytes());
        }
    }
}
