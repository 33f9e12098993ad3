//! The multi-view albedo render the method's losses see: the mesh normalized (bounding-box
//! centre, unit diagonal), seen by a camera rig, rasterized, its UVs interpolated, each
//! material's base-colour texture sampled (times its factor), then antialiased along
//! silhouettes. Composes the render ops; owns no kernel of its own.

use crate::gpu::{Gpu, GpuError};
use crate::mesh::Mesh;
use crate::render::antialias::{self, AntialiasInputs};
use crate::render::camera::{self, CameraRig};
use crate::render::interpolate;
use crate::render::rasterize::{self, RasterShape};
use crate::render::texture::{self, TextureShape};

/// Per view: albedo RGBA (premultiplied by coverage after antialiasing) and the coverage mask.
pub struct AlbedoViews {
    pub views: u32,
    pub width: u32,
    pub height: u32,
    /// [V, H, W, 4] linear-in-file-values RGBA, 0 where nothing is seen
    pub rgba: Vec<[f32; 4]>,
    /// [V, H, W] 1 where the rasterizer found a triangle, else 0
    pub coverage: Vec<f32>,
}

/// Renders `mesh` from every view of `rig` at `width` x `height`.
pub async fn render_albedo(
    gpu: &Gpu,
    mesh: &Mesh,
    rig: &CameraRig,
    width: u32,
    height: u32,
) -> Result<AlbedoViews, GpuError> {
    if mesh.triangles.is_empty() {
        return Err(GpuError::Limit(
            "nothing to render: the mesh has no triangles".into(),
        ));
    }
    let mut rig = rig.clone();
    rig.aspect = width as f32 / height as f32;
    let mats = rig.view_projections(camera::normalize_transform(mesh));
    let shape = RasterShape {
        views: mats.len() as u32,
        vertices: mesh.positions.len() as u32,
        triangles: mesh.triangles.len() as u32,
        width,
        height,
    };
    shape.validate()?;
    let matrices = gpu.storage("render matrices", &camera::matrices_f32(&mats))?;
    let positions = gpu.storage("render positions", &mesh.positions)?;
    let clip = gpu.storage_zeroed("render clip", shape.views as u64 * shape.vertices as u64 * 16)?;
    let triangles = gpu.storage("render triangles", &mesh.triangles)?;
    let uvs = gpu.storage("render uvs", &mesh.uvs)?;

    let mut enc = gpu.encoder();
    camera::transform_forward(
        gpu,
        &mut enc,
        &matrices,
        &positions,
        &clip,
        shape.views,
        shape.vertices,
    )?;
    let raster = rasterize::rasterize_forward(gpu, &mut enc, &clip, &triangles, shape)?;
    let uv = interpolate::interpolate_forward(gpu, &mut enc, &uvs, &triangles, &raster.rast, shape, 2)?;
    gpu.submit(enc);

    // Each textured material samples its texture over every pixel; pixels then keep the sample
    // of their own triangle's material (a few materials per model, so this stays cheap).
    let mut sampled: Vec<Option<Vec<[f32; 4]>>> = Vec::with_capacity(mesh.materials.len());
    for m in &mesh.materials {
        let Some((image, sampler)) = m.base_color_texture.filter(|_| mesh.has_uvs) else {
            sampled.push(None);
            continue;
        };
        let Some(img) = mesh.images.get(image) else {
            sampled.push(None);
            continue;
        };
        let texels: Vec<f32> = img.rgba.iter().map(|&b| b as f32 / 255.0).collect();
        let tex = gpu.storage("render texture", &texels)?;
        let ts = TextureShape {
            pixels: shape.pixels() as u32,
            width: img.width,
            height: img.height,
            channels: 4,
            wrap_s: sampler.wrap_s,
            wrap_t: sampler.wrap_t,
        };
        let mut enc = gpu.encoder();
        let out = texture::texture_forward(gpu, &mut enc, &tex, &uv, ts)?;
        gpu.submit(enc);
        sampled.push(Some(gpu.read::<[f32; 4]>(&out).await?));
    }
    let rast: Vec<[f32; 4]> = gpu.read(&raster.rast).await?;
    let mut material_of = vec![0usize; mesh.triangles.len()];
    for p in &mesh.primitives {
        let end = (p.first_triangle + p.triangle_count) as usize;
        for m in material_of
            .iter_mut()
            .take(end.min(mesh.triangles.len()))
            .skip(p.first_triangle as usize)
        {
            *m = p.material;
        }
    }
    let mut color = vec![[0.0f32; 4]; rast.len()];
    let mut coverage = vec![0.0f32; rast.len()];
    for (i, px) in rast.iter().enumerate() {
        if px[3] <= 0.0 {
            continue;
        }
        let tri = px[3] as usize - 1;
        let mi = material_of.get(tri).copied().unwrap_or(0);
        let factor = mesh.materials.get(mi).map_or([1.0; 4], |m| m.base_color_factor);
        let base = sampled
            .get(mi)
            .and_then(|s| s.as_ref())
            .map_or([1.0; 4], |s| s[i]);
        color[i] = [0, 1, 2, 3].map(|k| base[k] * factor[k]);
        color[i][3] = 1.0;
        coverage[i] = 1.0;
    }

    let neighbors = gpu.storage(
        "render neighbors",
        &antialias::antialias_neighbors(&mesh.triangles, &mesh.welded),
    )?;
    let color_gpu = gpu.storage("render albedo", &color)?;
    let inputs = AntialiasInputs {
        color: &color_gpu,
        rast: &raster.rast,
        clip: &clip,
        triangles: &triangles,
        neighbors: &neighbors,
    };
    let mut enc = gpu.encoder();
    let aa = antialias::antialias_forward(gpu, &mut enc, &inputs, shape, 4)?;
    gpu.submit(enc);
    let rgba: Vec<[f32; 4]> = gpu.read(&aa).await?;
    gpu.take_errors()?;
    Ok(AlbedoViews {
        views: shape.views,
        width,
        height,
        rgba,
        coverage,
    })
}

/// Native convenience: blocks on `render_albedo`.
#[cfg(not(target_arch = "wasm32"))]
pub fn render_albedo_blocking(
    gpu: &Gpu,
    mesh: &Mesh,
    rig: &CameraRig,
    width: u32,
    height: u32,
) -> Result<AlbedoViews, GpuError> {
    pollster::block_on(render_albedo(gpu, mesh, rig, width, height))
}

/// The views side by side in a grid (as square as it gets), composited over `background`
/// (sRGB8), as RGBA8 rows.
pub fn contact_sheet(views: &AlbedoViews, background: [u8; 3]) -> crate::mesh::Image {
    let cols = (views.views as f32).sqrt().ceil().max(1.0) as u32;
    let rows = views.views.div_ceil(cols);
    let (w, h) = (views.width, views.height);
    let mut rgba = vec![0u8; (cols * w * rows * h * 4) as usize];
    for px in rgba.chunks_exact_mut(4) {
        px.copy_from_slice(&[background[0], background[1], background[2], 255]);
    }
    for v in 0..views.views {
        let (ox, oy) = ((v % cols) * w, (v / cols) * h);
        for y in 0..h {
            for x in 0..w {
                let c = views.rgba[((v * h + y) * w + x) as usize];
                let a = c[3].clamp(0.0, 1.0);
                let o = (((oy + y) * cols * w + ox + x) * 4) as usize;
                for k in 0..3 {
                    // Antialiased colour is premultiplied by coverage: add the background's share.
                    let bg = background[k] as f32 / 255.0;
                    let value = c[k].clamp(0.0, 1.0) + bg * (1.0 - a);
                    rgba[o + k] = (value.clamp(0.0, 1.0) * 255.0).round() as u8;
                }
            }
        }
    }
    crate::mesh::Image {
        name: "contact sheet".into(),
        width: cols * w,
        height: rows * h,
        rgba,
    }
}
