//! `stylize-texture`'s work as a library function: a content texture restyled after a style
//! image, at a working resolution, and resized back. Resizing is bilinear on the CPU (two
//! small images per call; the networks are the cost).

use crate::gpu::{Gpu, GpuError};
use crate::mesh::Image;
use crate::texture::gpu_map::GpuMap;
use crate::texture::network::GpuStyleNet;
use crate::texture::FeatureMap;

/// The working size's default long side (DESIGN: `--size`, default 512).
pub const DEFAULT_SIZE: u32 = 512;
/// The predictor's training size.
pub const STYLE_SIZE: usize = 256;

/// RGBA8 -> RGB in [0, 1].
pub fn image_to_rgb(image: &Image) -> Result<FeatureMap, GpuError> {
    let (w, h) = (image.width as usize, image.height as usize);
    if w == 0 || h == 0 || image.rgba.len() != w * h * 4 {
        return Err(GpuError::Limit(format!(
            "image '{}' is {w}x{h} with {} bytes",
            image.name,
            image.rgba.len()
        )));
    }
    let data = image
        .rgba
        .chunks_exact(4)
        .flat_map(|p| [p[0], p[1], p[2]].map(|v| v as f32 / 255.0))
        .collect();
    FeatureMap::from_vec(h, w, 3, data).ok_or_else(|| GpuError::Limit("image size".into()))
}

/// Bilinear resize with half-pixel centres (edges clamped).
pub fn resize_bilinear(x: &FeatureMap, height: usize, width: usize) -> FeatureMap {
    let c = x.channels;
    let mut y = FeatureMap::zeros(height, width, c);
    let axis = |o: usize, n_out: usize, n_in: usize| {
        let f = ((o as f32 + 0.5) * n_in as f32 / n_out as f32 - 0.5).clamp(0.0, (n_in - 1) as f32);
        let i = f.floor() as usize;
        (i, (i + 1).min(n_in - 1), f - i as f32)
    };
    for oy in 0..height {
        let (y0, y1, fy) = axis(oy, height, x.height);
        for ox in 0..width {
            let (x0, x1, fx) = axis(ox, width, x.width);
            let dst = &mut y.data[(oy * width + ox) * c..][..c];
            for (k, d) in dst.iter_mut().enumerate() {
                let top = x.pixel(y0, x0)[k] * (1.0 - fx) + x.pixel(y0, x1)[k] * fx;
                let bottom = x.pixel(y1, x0)[k] * (1.0 - fx) + x.pixel(y1, x1)[k] * fx;
                *d = top * (1.0 - fy) + bottom * fy;
            }
        }
    }
    y
}

/// The working size for a `w` x `h` content image: long side `size`, both sides rounded to
/// a multiple of 4 (the transformer's two stride-2 stages) and at least 8.
pub fn working_size(w: u32, h: u32, size: u32) -> (u32, u32) {
    let round4 = |v: f64| ((v / 4.0).round() as u32 * 4).max(8);
    let long = w.max(h).max(1) as f64;
    let scale = size as f64 / long;
    (round4(w as f64 * scale), round4(h as f64 * scale))
}

/// `content` restyled after `style`: content resized so its long side is `size` (see
/// `working_size`), style resized to 256^2, the transformer run, the result resized back to
/// the content's size. The content's alpha is kept.
pub async fn stylize_texture(
    gpu: &Gpu,
    net: &GpuStyleNet,
    content: &Image,
    style: &Image,
    size: u32,
) -> Result<Image, GpuError> {
    let content_rgb = image_to_rgb(content)?;
    let style_rgb = resize_bilinear(&image_to_rgb(style)?, STYLE_SIZE, STYLE_SIZE);
    let (ww, wh) = working_size(content.width, content.height, size);
    let work = resize_bilinear(&content_rgb, wh as usize, ww as usize);
    let style_map = GpuMap::upload(gpu, "style", &style_rgb)?;
    let content_map = GpuMap::upload(gpu, "content", &work)?;
    let mut encoder = gpu.encoder();
    let code = net.predict_style(gpu, &mut encoder, &style_map)?;
    let out = net.transform(gpu, &mut encoder, &content_map, &code)?;
    gpu.submit(encoder);
    let out = out.download(gpu).await?;
    let back = resize_bilinear(&out, content.height as usize, content.width as usize);
    let mut rgba = content.rgba.clone();
    for (px, v) in rgba.chunks_exact_mut(4).zip(back.data.chunks_exact(3)) {
        for k in 0..3 {
            px[k] = (v[k].clamp(0.0, 1.0) * 255.0).round() as u8;
        }
    }
    Ok(Image {
        name: format!("{} (stylized)", content.name),
        width: content.width,
        height: content.height,
        rgba,
    })
}

#[cfg(not(target_arch = "wasm32"))]
pub fn stylize_texture_blocking(
    gpu: &Gpu,
    net: &GpuStyleNet,
    content: &Image,
    style: &Image,
    size: u32,
) -> Result<Image, GpuError> {
    pollster::block_on(stylize_texture(gpu, net, content, style, size))
}
