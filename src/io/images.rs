//! Image decoding and encoding for textures (PNG, JPEG, WebP in; PNG out), with a pixel budget
//! checked from the header before any pixel is decoded.

use crate::mesh::Image;
use std::io::Cursor;

/// Images above this many pixels are refused before decoding (a 30000^2 header must not
/// allocate 3.6 GB).
pub const MAX_PIXELS: u64 = 64 * 1024 * 1024;
/// Textures larger than this per side are downscaled (WebGPU's default max texture size is
/// 8192, and the style network works far below this).
pub const MAX_SIDE: u32 = 4096;

/// Decodes `bytes` to RGBA8. Returns the image and, when it was resized, a notice.
pub fn decode_image(bytes: &[u8], name: &str) -> Result<(Image, Option<String>), String> {
    let reader = image::ImageReader::new(Cursor::new(bytes))
        .with_guessed_format()
        .map_err(|e| format!("unreadable image ({e})"))?;
    let Some(format) = reader.format() else {
        return Err("not a PNG, JPEG or WebP image".into());
    };
    if !matches!(
        format,
        image::ImageFormat::Png | image::ImageFormat::Jpeg | image::ImageFormat::WebP
    ) {
        return Err(format!(
            "{format:?} images are not supported (use PNG, JPEG or WebP)"
        ));
    }
    // The header alone, before any decoder runs: a 30000^2 header must be refused by our own
    // budget and message on every target (the png decoder's limits say "Memory limit exceeded"
    // on wasm32, where its size arithmetic is 32-bit).
    let size = imagesize::blob_size(bytes).map_err(|e| format!("corrupt {format:?} header ({e})"))?;
    let clamp = |v: usize| v.min(u32::MAX as usize) as u32;
    let (w, h) = (clamp(size.width), clamp(size.height));
    if w == 0 || h == 0 || (w as u64) * (h as u64) > MAX_PIXELS {
        return Err(format!(
            "image of {w}x{h} pixels is over the limit of {} Mpx",
            MAX_PIXELS >> 20
        ));
    }
    let mut reader = image::ImageReader::with_format(Cursor::new(bytes), format);
    let mut limits = image::Limits::default();
    limits.max_image_width = Some(w);
    limits.max_image_height = Some(h);
    limits.max_alloc = Some(MAX_PIXELS * 8);
    reader.limits(limits);
    let mut rgba = reader
        .decode()
        .map_err(|e| format!("corrupt {format:?} data ({e})"))?
        .into_rgba8();
    let mut notice = None;
    if w > MAX_SIDE || h > MAX_SIDE {
        let scale = MAX_SIDE as f32 / w.max(h) as f32;
        let (nw, nh) = (
            ((w as f32 * scale) as u32).max(1),
            ((h as f32 * scale) as u32).max(1),
        );
        rgba = image::imageops::resize(&rgba, nw, nh, image::imageops::FilterType::Triangle);
        notice = Some(format!("texture '{name}' resized from {w}x{h} to {nw}x{nh}"));
    }
    let (width, height) = rgba.dimensions();
    Ok((
        Image {
            name: name.to_string(),
            width,
            height,
            rgba: rgba.into_raw(),
        },
        notice,
    ))
}

pub(super) use decode_image as decode;

/// Encodes an RGBA8 image as PNG.
pub fn encode_png(img: &Image) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    image::write_buffer_with_format(
        &mut Cursor::new(&mut out),
        &img.rgba,
        img.width,
        img.height,
        image::ExtendedColorType::Rgba8,
        image::ImageFormat::Png,
    )
    .map_err(|e| format!("PNG encoding of '{}' failed ({e})", img.name))?;
    Ok(out)
}
