//! Figures for the atlas handling of the texture stage (docs/texture-quality.md):
//!     cargo run --release --example atlas_figures -- ASSETS_DIR OUT_DIR
//! Prints, for every model in ASSETS_DIR, its main texture's UV coverage and whether it is a
//! palette; then, for each model with a texture that is not a palette, writes
//! OUT_DIR/atlas-<model>.png: the atlas, its coverage, the style input filled by patches, and a
//! content image (the demo's spotted coat) stylized with the raw atlas and with the filled one.
//! Prints how far each result's mean colour is from the mean colour of the covered texels.

use std::path::{Path, PathBuf};
use stylenet::mesh::Image;
use stylenet::texture::atlas;
use stylenet::texture::stylize::{content_input, style_code, style_input, transform_image, STYLE_SIZE};
use stylenet::texture::FeatureMap;

fn models(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let p = entry.path();
        if p.is_dir() {
            // A model in a folder of its own (with its .bin or textures).
            out.extend(models(&p));
        } else if p.extension().is_some_and(|e| e == "glb" || e == "gltf") {
            out.push(p);
        }
    }
    out.sort();
    out
}

fn to_image(map: &FeatureMap, name: &str) -> Image {
    let rgba = map
        .data
        .chunks_exact(map.channels)
        .flat_map(|p| {
            [p[0], p[1], p[2]]
                .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
                .into_iter()
                .chain([255])
        })
        .collect();
    Image {
        name: name.into(),
        width: map.width as u32,
        height: map.height as u32,
        rgba,
    }
}

fn resized(image: &Image, side: usize) -> Image {
    let rgb = stylenet::texture::stylize::image_to_rgb(image).expect("image");
    to_image(
        &stylenet::texture::stylize::resize_bilinear(&rgb, side, side),
        &image.name,
    )
}

/// Mean RGB (0..255) of `image` where `mask` (same grid) holds, or everywhere.
fn mean_rgb(image: &Image, mask: Option<&[bool]>) -> [f32; 3] {
    let mut sum = [0.0f64; 3];
    let mut n = 0.0f64;
    for (i, px) in image.rgba.chunks_exact(4).enumerate() {
        if mask.is_none_or(|m| m[i]) {
            (0..3).for_each(|k| sum[k] += px[k] as f64);
            n += 1.0;
        }
    }
    sum.map(|s| (s / n.max(1.0)) as f32)
}

fn distance(a: [f32; 3], b: [f32; 3]) -> f32 {
    (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>().sqrt()
}

/// Images side by side, `side` x `side` each.
fn strip(images: &[Image], side: u32) -> Image {
    let mut rgba = vec![255u8; (side * side * 4) as usize * images.len()];
    let row = (side as usize) * images.len() * 4;
    for (k, im) in images.iter().enumerate() {
        for y in 0..side as usize {
            let src = &im.rgba[y * side as usize * 4..(y + 1) * side as usize * 4];
            rgba[y * row + k * side as usize * 4..][..src.len()].copy_from_slice(src);
        }
    }
    Image {
        name: "strip".into(),
        width: side * images.len() as u32,
        height: side,
        rgba,
    }
}

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() != 2 {
        return Err("usage: atlas_figures ASSETS_DIR OUT_DIR".into());
    }
    let out_dir = PathBuf::from(&args[1]);
    std::fs::create_dir_all(&out_dir).map_err(|e| e.to_string())?;
    let weights = stylenet::texture::StyleWeights::load_default().map_err(|e| e.to_string())?;
    let gpu = stylenet::gpu::Gpu::new_blocking().map_err(|e| e.to_string())?;
    let net = stylenet::texture::network::GpuStyleNet::upload(&gpu, &weights).map_err(|e| e.to_string())?;
    let (demo_source, _) = stylenet::demo::demo_pair();
    let content = demo_source.images[0].clone();
    let content_in = content_input(&content, None, 256).map_err(|e| e.to_string())?;
    let side = STYLE_SIZE as u32;
    const PANEL: u32 = 160;

    println!("| model | texture | covered | sub-texel triangles | palette | result colour error, raw atlas | filled |");
    println!("|---|---|---|---|---|---|---|");
    for path in models(Path::new(&args[0])) {
        let model = stylenet::io::load_path(&path).map_err(|e| e.to_string())?;
        let mesh = &model.mesh;
        let name = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("model")
            .to_lowercase();
        let Some(index) = atlas::main_image(mesh) else {
            println!("| {name} | none | | | | | |");
            continue;
        };
        let image = &mesh.images[index];
        let own = atlas::uv_coverage(mesh, index, 1, 1, (image.width, image.height));
        let grid = atlas::uv_coverage(mesh, index, STYLE_SIZE, STYLE_SIZE, (image.width, image.height));
        let mut row = format!(
            "| {name} | {}x{} | {:.1}% | {} of {} | {} |",
            image.width,
            image.height,
            100.0 * grid.fraction(),
            own.sub_texel_triangles,
            own.triangles,
            if own.is_palette() { "yes" } else { "no" }
        );
        if own.is_palette() || grid.fraction() > 0.98 {
            println!("{row} | |");
            continue;
        }
        let raw = style_input(image, None, 1).map_err(|e| e.to_string())?;
        let filled = style_input(image, Some(&grid), 1).map_err(|e| e.to_string())?;
        let island_colour = mean_rgb(&resized(image, STYLE_SIZE), Some(&grid.covered));
        let mut results = Vec::new();
        for input in [&raw, &filled] {
            let code = pollster::block_on(style_code(&gpu, &net, input)).map_err(|e| e.to_string())?;
            let out = pollster::block_on(transform_image(&gpu, &net, &content, &content_in, &code))
                .map_err(|e| e.to_string())?;
            let err = distance(mean_rgb(&out, None), island_colour);
            row += &format!(" {err:.1} |");
            results.push(resized(&out, STYLE_SIZE));
        }
        println!("{row}");
        let mask = Image {
            name: "coverage".into(),
            width: side,
            height: side,
            rgba: grid
                .covered
                .iter()
                .flat_map(|&c| if c { [255, 255, 255, 255] } else { [0, 0, 0, 255] })
                .collect(),
        };
        // Panels of 160 px keep the docs' images small.
        let panels = [
            resized(image, STYLE_SIZE),
            mask,
            to_image(&filled, "filled"),
            results[0].clone(),
            results[1].clone(),
        ]
        .map(|p| resized(&p, PANEL as usize));
        let sheet = strip(&panels, PANEL);
        let png = stylenet::io::encode_png(&sheet)?;
        let file = out_dir.join(format!("atlas-{name}.png"));
        std::fs::write(&file, png).map_err(|e| format!("{}: {e}", file.display()))?;
    }
    Ok(())
}
