//! `stylize-texture`'s work as a library function: a content texture restyled after a style
//! image, at a working resolution, and resized back. Resizing is bilinear on the CPU (two
//! small images per call; the networks are the cost).

use crate::gpu::{Gpu, GpuError};
use crate::mesh::{Image, Mesh};
use crate::texture::atlas::{self, Coverage};
use crate::texture::gpu_map::GpuMap;
use crate::texture::network::GpuStyleNet;
use crate::texture::FeatureMap;

/// The working size's default long side (DESIGN: `--size`, default 512).
pub const DEFAULT_SIZE: u32 = 512;
/// The largest working size: the transformer's largest activation (8 channels at full
/// resolution) is then 2048 * 2048 * 8 * 4 bytes, exactly WebGPU's default 128 MiB storage
/// binding limit, so it runs untiled on every WebGPU device (measured: 46 s on lavapipe).
pub const MAX_SIZE: u32 = 2048;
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

/// The predictor's input: `style` resized to 256^2 RGB, with the texels no island covers
/// (`coverage`, on the same 256^2 grid) filled by patches of covered ones.
pub fn style_input(style: &Image, coverage: Option<&Coverage>, seed: u64) -> Result<FeatureMap, GpuError> {
    let rgb = resize_bilinear(&image_to_rgb(style)?, STYLE_SIZE, STYLE_SIZE);
    Ok(match coverage {
        Some(c) => atlas::fill_by_patches(&rgb, &c.covered, seed),
        None => rgb,
    })
}

/// The transformer's input: `content` resized to its working size for `size`, with uncovered
/// texels (`coverage`, on the working grid) filled by a smooth extension of the islands.
pub fn content_input(
    content: &Image,
    coverage: Option<&Coverage>,
    size: u32,
) -> Result<FeatureMap, GpuError> {
    let (ww, wh) = working_size(content.width, content.height, size);
    let work = resize_bilinear(&image_to_rgb(content)?, wh as usize, ww as usize);
    Ok(match coverage {
        Some(c) => atlas::fill_push_pull(&work, &c.covered),
        None => work,
    })
}

/// The 100-d style code of a prepared style input (see `style_input`), read back.
pub async fn style_code(gpu: &Gpu, net: &GpuStyleNet, style: &FeatureMap) -> Result<Vec<f32>, GpuError> {
    let style_map = GpuMap::upload(gpu, "style", style)?;
    let mut encoder = gpu.encoder();
    let code = net.predict_style(gpu, &mut encoder, &style_map)?;
    gpu.submit(encoder);
    gpu.read::<f32>(&code).await
}

/// A prepared content input (see `content_input`) restyled with `code`, resized back to
/// `content`'s size; the content's alpha is kept.
pub async fn transform_image(
    gpu: &Gpu,
    net: &GpuStyleNet,
    content: &Image,
    input: &FeatureMap,
    code: &[f32],
) -> Result<Image, GpuError> {
    let code_gpu = gpu.storage("style code", code)?;
    let content_map = GpuMap::upload(gpu, "content", input)?;
    let mut encoder = gpu.encoder();
    let out = net.transform(gpu, &mut encoder, &content_map, &code_gpu)?;
    gpu.submit(encoder);
    Ok(resized_into(&out.download(gpu).await?, content))
}

/// A stylized RGB map (any size, values in (0, 1)) resized back to `like`'s size as RGBA8,
/// `like`'s alpha kept.
pub fn resized_into(map: &FeatureMap, like: &Image) -> Image {
    let back = resize_bilinear(map, like.height as usize, like.width as usize);
    let mut rgba = like.rgba.clone();
    for (px, v) in rgba.chunks_exact_mut(4).zip(back.data.chunks_exact(3)) {
        for k in 0..3 {
            px[k] = (v[k].clamp(0.0, 1.0) * 255.0).round() as u8;
        }
    }
    Image {
        name: like.name.clone(),
        width: like.width,
        height: like.height,
        rgba,
    }
}

#[cfg(not(target_arch = "wasm32"))]
pub fn transform_image_blocking(
    gpu: &Gpu,
    net: &GpuStyleNet,
    content: &Image,
    input: &FeatureMap,
    code: &[f32],
) -> Result<Image, GpuError> {
    pollster::block_on(transform_image(gpu, net, content, input, code))
}

/// `content` restyled after `style`, two plain images (no atlas masks): style resized to
/// 256^2, content to its working size (see `working_size`), the transformer run, the result
/// resized back to the content's size. The content's alpha is kept.
pub async fn stylize_texture(
    gpu: &Gpu,
    net: &GpuStyleNet,
    content: &Image,
    style: &Image,
    size: u32,
) -> Result<Image, GpuError> {
    let code = style_code(gpu, net, &style_input(style, None, 0)?).await?;
    let input = content_input(content, None, size)?;
    let mut out = transform_image(gpu, net, content, &input, &code).await?;
    out.name = format!("{} (stylized)", content.name);
    Ok(out)
}

/// What the texture stage did to one image.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ImageReport {
    pub name: String,
    pub width: u32,
    pub height: u32,
    /// Fraction of texels the UV islands cover (after a 2-texel dilation).
    pub covered: f32,
    pub palette: bool,
}

/// What the texture stage did: the style image, every restyled source image, and warnings.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TextureReport {
    pub style: ImageReport,
    pub images: Vec<ImageReport>,
    pub style_code_norm: f32,
    pub warnings: Vec<String>,
}

fn palette_warning(what: &str, name: &str, c: &Coverage) -> String {
    format!(
        "{what} texture '{name}' is a colour palette ({} of {} triangles cover under one texel): its colours \
         are restyled, but no pattern can appear on these UVs",
        c.sub_texel_triangles, c.triangles
    )
}

/// The style image of a target mesh prepared for the predictor (its main base-colour image,
/// uncovered texels filled), with its report and warnings. Err says why there is none (no UVs,
/// no texture), naming the model as `name`.
pub fn target_style_input(
    target: &Mesh,
    name: &str,
) -> Result<(FeatureMap, ImageReport, Vec<String>), String> {
    if !target.has_uvs {
        return Err(format!(
            "{name} has no UVs, so it has no texture to take a style from"
        ));
    }
    let index = atlas::main_image(target)
        .ok_or_else(|| format!("{name} has no base-colour texture to take a style from"))?;
    let image = &target.images[index];
    let grid = atlas::uv_coverage(target, index, STYLE_SIZE, STYLE_SIZE, (image.width, image.height));
    let own = atlas::uv_coverage(target, index, 1, 1, (image.width, image.height));
    let input = style_input(image, Some(&grid), 1).map_err(|e| format!("{name}: {e}"))?;
    let mut warnings = Vec::new();
    if own.is_palette() {
        warnings.push(palette_warning("the target's", &image.name, &own));
    }
    let report = ImageReport {
        name: image.name.clone(),
        width: image.width,
        height: image.height,
        covered: grid.fraction(),
        palette: own.is_palette(),
    };
    Ok((input, report, warnings))
}

/// Why the texture stage cannot restyle `source` (named `name`), if it cannot: no UVs, or no
/// base-colour texture. The caller keeps the source's texture and says so.
pub fn source_problem(source: &Mesh, name: &str) -> Option<String> {
    if !source.has_uvs {
        Some(format!(
            "{name}: no UVs, so its texture cannot be restyled (kept as it is)"
        ))
    } else if atlas::used_images(source).is_empty() {
        Some(format!(
            "{name}: no base-colour texture, so there is nothing to restyle (kept as it is)"
        ))
    } else {
        None
    }
}

/// The texture stage without fine-tuning: every base-colour image of `source` restyled with
/// `code`, each on its own UV coverage (uncovered texels filled before the network sees them).
/// Returns the restyled images (same order and sizes as `source.images`; images no triangle
/// reads are kept) and a report per restyled image.
pub async fn stylize_mesh_images(
    gpu: &Gpu,
    net: &GpuStyleNet,
    source: &Mesh,
    code: &[f32],
    size: u32,
    on_image: &mut dyn FnMut(usize, usize),
) -> Result<(Vec<Image>, Vec<ImageReport>, Vec<String>), GpuError> {
    let mut images = source.images.clone();
    let mut reports = Vec::new();
    let mut warnings = Vec::new();
    let used = atlas::used_images(source);
    for (n, &index) in used.iter().enumerate() {
        on_image(n, used.len());
        let image = &source.images[index];
        let (ww, wh) = working_size(image.width, image.height, size);
        let grid = atlas::uv_coverage(
            source,
            index,
            ww as usize,
            wh as usize,
            (image.width, image.height),
        );
        let own = atlas::uv_coverage(source, index, 1, 1, (image.width, image.height));
        if own.is_palette() {
            warnings.push(palette_warning("the source's", &image.name, &own));
        }
        let input = content_input(image, Some(&grid), size)?;
        images[index] = transform_image(gpu, net, image, &input, code).await?;
        reports.push(ImageReport {
            name: image.name.clone(),
            width: image.width,
            height: image.height,
            covered: grid.fraction(),
            palette: own.is_palette(),
        });
    }
    on_image(used.len(), used.len());
    Ok((images, reports, warnings))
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
