//! The differentiable multi-view render of the joint stage (DESIGN 2.3): vertex positions and
//! base-colour textures in, antialiased albedo per view out, and the gradient of a loss on
//! those pixels back to the positions and to every texel. Composes the render ops (camera,
//! rasterize, interpolate, texture, antialias), each with its own CPU reference and
//! finite-difference tests; owns no kernel.
//!
//! Contract:
//! - `DiffRenderer::new` fixes the triangles, UVs, materials and the cameras: the rig looks at
//!   the mesh normalized (bounding-box centre, unit diagonal) as it is when the renderer is
//!   made, and that normalization stays fixed while the positions change, so it takes no part
//!   in the gradient.
//! - `forward(positions [N, 3], textures)` returns per view [V, H, W, 4] RGBA (albedo =
//!   texture sample times the material's base-colour factor, alpha 1 on the surface, then
//!   antialiased: premultiplied by the antialiased coverage) and the coverage mask [V, H, W]
//!   (1 where the rasterizer found a triangle), plus the tape `backward` needs.
//! - `backward(tape, d_rgba [V, H, W, 4])` returns d(loss)/d(positions) [N, 3] and
//!   d(loss)/d(texture) [Ht, Wt, 4] per texture given to `forward`.
//! - The ops accumulate gradients in fixed point (exact, order-independent, so reruns are
//!   bit-identical). Whatever the loss's magnitude, each path first scales its incoming
//!   gradient as large as the busiest accumulator allows (counted from this render: pixels per
//!   texel, pixels per vertex) without leaving i32, and scales the result back: small
//!   per-pixel terms then still count instead of rounding to zero.

use glam::Mat4;

use crate::gpu::{Gpu, GpuError};
use crate::mesh::{Mesh, Wrap};
use crate::render::antialias::{self, AntialiasInputs, ANTIALIAS_GRAD_SCALE};
use crate::render::camera::{self, CameraRig};
use crate::render::interpolate::{self, ATTR_GRAD_SCALE};
use crate::render::rasterize::{self, RasterShape, CLIP_GRAD_SCALE};
use crate::render::texture::{self, TextureShape, TEXTURE_GRAD_SCALE};

/// A texture as the renderer takes it: [height, width, 4] f32 RGBA, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<f32>,
}

impl Texture {
    /// From an RGBA8 image (values / 255).
    pub fn from_image(image: &crate::mesh::Image) -> Texture {
        Texture {
            width: image.width,
            height: image.height,
            rgba: image.rgba.iter().map(|&b| b as f32 / 255.0).collect(),
        }
    }
}

/// One material as the renderer draws it.
#[derive(Clone, Copy, Debug)]
struct MaterialSlot {
    factor: [f32; 4],
    /// (texture index, wrap s, wrap t)
    texture: Option<(usize, Wrap, Wrap)>,
}

/// The fixed part of a differentiable render: mesh topology, UVs, materials, cameras.
pub struct DiffRenderer {
    pub shape: RasterShape,
    matrices: wgpu::Buffer,
    triangles: wgpu::Buffer,
    uvs: wgpu::Buffer,
    neighbors: wgpu::Buffer,
    /// [F] material of each triangle
    material_of: Vec<usize>,
    /// [F, 3] the triangles (CPU copy, for the fixed-point bounds)
    triangle_list: Vec<[u32; 3]>,
    materials: Vec<MaterialSlot>,
    textures: usize,
}

/// What `forward` renders.
pub struct Rendered {
    /// [V, H, W, 4]
    pub rgba: Vec<[f32; 4]>,
    /// [V, H, W]
    pub coverage: Vec<f32>,
}

/// What `backward` needs from its forward.
pub struct RenderTape {
    clip: wgpu::Buffer,
    rast: wgpu::Buffer,
    uv: wgpu::Buffer,
    color: wgpu::Buffer,
    /// [P] material of each covered pixel (usize::MAX where nothing is seen)
    pixel_material: Vec<usize>,
    /// [P] triangle id + 1 of each pixel (0 where nothing is seen)
    pixel_triangle: Vec<u32>,
    textures: Vec<(wgpu::Buffer, TextureShape)>,
}

/// Gradients of the loss.
pub struct RenderGrads {
    /// [N, 3]
    pub dpositions: Vec<[f32; 3]>,
    /// Per texture given to `forward`, [Ht, Wt, 4].
    pub dtextures: Vec<Vec<f32>>,
}

fn max_abs(values: impl Iterator<Item = f32>) -> f32 {
    values.fold(0.0f32, |m, v| m.max(v.abs()))
}

/// The largest value the normalized input of a fixed-point accumulation may take so that no
/// slot, summing at most `adds` terms each at most `gain` times its input, leaves i32 (with a
/// factor 4 to spare). Scaling the input up to it keeps the most precision.
fn fixed_point_headroom(scale: f32, adds: f64, gain: f64) -> f32 {
    ((i32::MAX as f64) / (4.0 * scale as f64 * adds.max(1.0) * gain.max(1.0))) as f32
}

impl DiffRenderer {
    /// `mesh` gives the topology, UVs, materials and the normalization the cameras look at;
    /// its images are the textures' default sizes only (textures come with each `forward`).
    pub fn new(
        gpu: &Gpu,
        mesh: &Mesh,
        rig: &CameraRig,
        width: u32,
        height: u32,
    ) -> Result<DiffRenderer, GpuError> {
        if mesh.triangles.is_empty() {
            return Err(GpuError::Limit(
                "nothing to render: the mesh has no triangles".into(),
            ));
        }
        let mut rig = rig.clone();
        rig.aspect = width as f32 / height as f32;
        let mats: Vec<Mat4> = rig.view_projections(camera::normalize_transform(mesh));
        let shape = RasterShape {
            views: mats.len() as u32,
            vertices: mesh.positions.len() as u32,
            triangles: mesh.triangles.len() as u32,
            width,
            height,
        };
        shape.validate()?;
        let mut material_of = vec![0usize; mesh.triangles.len()];
        for p in &mesh.primitives {
            let end = ((p.first_triangle + p.triangle_count) as usize).min(material_of.len());
            for m in &mut material_of[(p.first_triangle as usize).min(end)..end] {
                *m = p.material;
            }
        }
        let materials: Vec<MaterialSlot> = mesh
            .materials
            .iter()
            .map(|m| MaterialSlot {
                factor: m.base_color_factor,
                texture: m
                    .base_color_texture
                    .filter(|(i, _)| mesh.has_uvs && *i < mesh.images.len())
                    .map(|(i, s)| (i, s.wrap_s, s.wrap_t)),
            })
            .collect();
        Ok(DiffRenderer {
            shape,
            matrices: gpu.storage("diff render matrices", &camera::matrices_f32(&mats))?,
            triangles: gpu.storage("diff render triangles", &mesh.triangles)?,
            uvs: gpu.storage("diff render uvs", &mesh.uvs)?,
            neighbors: gpu.storage(
                "diff render neighbors",
                &antialias::antialias_neighbors(&mesh.triangles, &mesh.welded),
            )?,
            material_of,
            triangle_list: mesh.triangles.clone(),
            materials,
            textures: mesh.images.len(),
        })
    }

    /// Renders `positions` with `textures` (one per mesh image, in the mesh's order).
    pub async fn forward(
        &self,
        gpu: &Gpu,
        positions: &[[f32; 3]],
        textures: &[Texture],
    ) -> Result<(Rendered, RenderTape), GpuError> {
        let shape = self.shape;
        if positions.len() != shape.vertices as usize || textures.len() != self.textures {
            return Err(GpuError::Limit(format!(
                "diff render: {} positions and {} textures for a mesh of {} vertices and {} images",
                positions.len(),
                textures.len(),
                shape.vertices,
                self.textures
            )));
        }
        let positions_gpu = gpu.storage("diff render positions", positions)?;
        let clip = gpu.storage_zeroed(
            "diff render clip",
            shape.views as u64 * shape.vertices as u64 * 16,
        )?;
        let mut enc = gpu.encoder();
        camera::transform_forward(
            gpu,
            &mut enc,
            &self.matrices,
            &positions_gpu,
            &clip,
            shape.views,
            shape.vertices,
        )?;
        let raster = rasterize::rasterize_forward(gpu, &mut enc, &clip, &self.triangles, shape)?;
        let uv = interpolate::interpolate_forward(
            gpu,
            &mut enc,
            &self.uvs,
            &self.triangles,
            &raster.rast,
            shape,
            2,
        )?;
        gpu.submit(enc);

        let mut tex_gpu = Vec::with_capacity(textures.len());
        for t in textures {
            if t.rgba.len() != (t.width * t.height * 4) as usize {
                return Err(GpuError::Limit(format!(
                    "diff render: a {}x{} texture with {} values",
                    t.width,
                    t.height,
                    t.rgba.len()
                )));
            }
            tex_gpu.push(gpu.storage("diff render texture", &t.rgba)?);
        }
        // Each textured material samples its texture over every pixel; a pixel keeps its own
        // triangle's material's sample (a few materials per model).
        let mut sampled: Vec<Option<Vec<[f32; 4]>>> = Vec::with_capacity(self.materials.len());
        let mut shapes = vec![None; textures.len()];
        for m in &self.materials {
            let Some((ti, wrap_s, wrap_t)) = m.texture else {
                sampled.push(None);
                continue;
            };
            let ts = TextureShape {
                pixels: shape.pixels() as u32,
                width: textures[ti].width,
                height: textures[ti].height,
                channels: 4,
                wrap_s,
                wrap_t,
            };
            shapes[ti] = Some(ts);
            let mut enc = gpu.encoder();
            let out = texture::texture_forward(gpu, &mut enc, &tex_gpu[ti], &uv, ts)?;
            gpu.submit(enc);
            sampled.push(Some(gpu.read::<[f32; 4]>(&out).await?));
        }
        let rast: Vec<[f32; 4]> = gpu.read(&raster.rast).await?;
        let mut color = vec![[0.0f32; 4]; rast.len()];
        let mut coverage = vec![0.0f32; rast.len()];
        let mut pixel_material = vec![usize::MAX; rast.len()];
        for (i, px) in rast.iter().enumerate() {
            if px[3] <= 0.0 {
                continue;
            }
            let mi = self.material_of.get(px[3] as usize - 1).copied().unwrap_or(0);
            let slot = self.materials.get(mi).copied().unwrap_or(MaterialSlot {
                factor: [1.0; 4],
                texture: None,
            });
            let base = sampled
                .get(mi)
                .and_then(|s| s.as_ref())
                .map_or([1.0; 4], |s| s[i]);
            color[i] = [
                base[0] * slot.factor[0],
                base[1] * slot.factor[1],
                base[2] * slot.factor[2],
                1.0,
            ];
            coverage[i] = 1.0;
            pixel_material[i] = mi;
        }
        let color_gpu = gpu.storage("diff render albedo", &color)?;
        let inputs = AntialiasInputs {
            color: &color_gpu,
            rast: &raster.rast,
            clip: &clip,
            triangles: &self.triangles,
            neighbors: &self.neighbors,
        };
        let mut enc = gpu.encoder();
        let aa = antialias::antialias_forward(gpu, &mut enc, &inputs, shape, 4)?;
        gpu.submit(enc);
        let rgba: Vec<[f32; 4]> = gpu.read(&aa).await?;
        let textures = tex_gpu
            .into_iter()
            .zip(shapes)
            .zip(textures)
            .map(|((b, s), t)| {
                // A texture no material reads keeps a shape for its (zero) gradient.
                let s = s.unwrap_or(TextureShape {
                    pixels: shape.pixels() as u32,
                    width: t.width,
                    height: t.height,
                    channels: 4,
                    wrap_s: Wrap::Repeat,
                    wrap_t: Wrap::Repeat,
                });
                (b, s)
            })
            .collect();
        let tape = RenderTape {
            clip,
            rast: raster.rast,
            uv,
            color: color_gpu,
            pixel_material,
            pixel_triangle: rast.iter().map(|p| p[3].max(0.0) as u32).collect(),
            textures,
        };
        Ok((Rendered { rgba, coverage }, tape))
    }

    /// Gradients of a loss whose gradient with respect to `forward`'s RGBA is `d_rgba`.
    pub async fn backward(
        &self,
        gpu: &Gpu,
        tape: &RenderTape,
        d_rgba: &[[f32; 4]],
    ) -> Result<RenderGrads, GpuError> {
        let shape = self.shape;
        let pixels = shape.pixels() as usize;
        if d_rgba.len() != pixels {
            return Err(GpuError::Limit(format!(
                "diff render backward: {} gradients for {pixels} pixels",
                d_rgba.len()
            )));
        }
        let mut dpositions = vec![[0.0f32; 3]; shape.vertices as usize];
        let mut dtextures: Vec<Vec<f32>> = tape
            .textures
            .iter()
            .map(|(_, s)| vec![0.0; (s.width * s.height * 4) as usize])
            .collect();
        if d_rgba.iter().flatten().any(|v| !v.is_finite()) {
            return Err(GpuError::Failed(
                "diff render backward: a gradient is NaN or infinite".into(),
            ));
        }
        let top = max_abs(d_rgba.iter().flatten().copied());
        if top == 0.0 {
            return Ok(RenderGrads {
                dpositions,
                dtextures,
            });
        }
        // Pixels adding into the busiest (view, vertex) slot of the clip-space gradients (each
        // pixel adds into its triangle's 3 corners, and antialiasing into a silhouette edge's
        // 2), with a gain of at most about the view's width (barycentrics or coverage per clip
        // unit).
        let n = shape.vertices as usize;
        let per_view = (shape.width * shape.height) as usize;
        let mut adds = vec![0u32; shape.views as usize * n];
        for (i, &t) in tape.pixel_triangle.iter().enumerate() {
            if let Some(tri) = t.checked_sub(1).and_then(|t| self.triangle_list.get(t as usize)) {
                for &v in tri {
                    adds[(i / per_view) * n + v as usize] += 1;
                }
            }
        }
        let busiest_vertex = adds.iter().copied().max().unwrap_or(0) as f64;
        let gain = shape.width.max(shape.height) as f64;

        // 1. Antialias: to the albedo and (silhouettes) to clip space.
        let top = top / fixed_point_headroom(ANTIALIAS_GRAD_SCALE, busiest_vertex, gain);
        let dout: Vec<[f32; 4]> = d_rgba.iter().map(|d| d.map(|v| v / top)).collect();
        let dout_gpu = gpu.storage("diff render d_rgba", &dout)?;
        let inputs = AntialiasInputs {
            color: &tape.color,
            rast: &tape.rast,
            clip: &tape.clip,
            triangles: &self.triangles,
            neighbors: &self.neighbors,
        };
        let mut enc = gpu.encoder();
        let aa =
            antialias::antialias_backward(gpu, &mut enc, &inputs, &dout_gpu, shape, 4, ANTIALIAS_GRAD_SCALE)?;
        gpu.submit(enc);
        let dcolor: Vec<[f32; 4]> = gpu.read(&aa.dcolor).await?;
        let mut dclip: Vec<f32> = gpu
            .read::<f32>(&aa.dclip)
            .await?
            .into_iter()
            .map(|v| v * top)
            .collect();

        // 2. Texture sampling, per material: to the texels and to the interpolated UVs.
        let color_max = max_abs(dcolor.iter().flat_map(|d| d[..3].iter().copied()));
        let mut duv = vec![0.0f32; pixels * 2];
        let uv: Vec<[f32; 2]> = if color_max > 0.0 {
            gpu.read(&tape.uv).await?
        } else {
            Vec::new()
        };
        if color_max > 0.0 {
            for (mi, slot) in self.materials.iter().enumerate() {
                let Some((ti, _, _)) = slot.texture else { continue };
                let (tex, ts) = &tape.textures[ti];
                // Each pixel adds bilinear weights (at most 1) into 4 texels: the busiest texel
                // bounds the sums.
                let mut hits = vec![0u32; (ts.width * ts.height) as usize];
                for i in (0..pixels).filter(|&i| tape.pixel_material[i] == mi) {
                    let x = (uv[i][0] * ts.width as f32).floor().rem_euclid(ts.width as f32) as usize;
                    let y = (uv[i][1] * ts.height as f32)
                        .floor()
                        .clamp(0.0, ts.height as f32 - 1.0) as usize;
                    let slot = (y * ts.width as usize + x).min(hits.len() - 1);
                    hits[slot] += 1;
                }
                // A texel's bilinear footprint spans its 3x3 neighbourhood of nearest texels.
                let busiest = 9 * hits.iter().copied().max().unwrap_or(0) as u64;
                let color_top = color_max / fixed_point_headroom(TEXTURE_GRAD_SCALE, busiest as f64, 1.0);
                let dsample: Vec<[f32; 4]> = (0..pixels)
                    .map(|i| {
                        if tape.pixel_material[i] != mi {
                            return [0.0; 4];
                        }
                        let (d, f) = (dcolor[i], slot.factor);
                        [
                            d[0] * f[0] / color_top,
                            d[1] * f[1] / color_top,
                            d[2] * f[2] / color_top,
                            0.0,
                        ]
                    })
                    .collect();
                let dsample_gpu = gpu.storage("diff render d sample", &dsample)?;
                let mut enc = gpu.encoder();
                let g = texture::texture_backward(
                    gpu,
                    &mut enc,
                    tex,
                    &tape.uv,
                    &dsample_gpu,
                    *ts,
                    TEXTURE_GRAD_SCALE,
                )?;
                gpu.submit(enc);
                let scale = top * color_top;
                for (acc, v) in dtextures[ti].iter_mut().zip(gpu.read::<f32>(&g.dtexture).await?) {
                    *acc += v * scale;
                }
                for (acc, v) in duv.iter_mut().zip(gpu.read::<f32>(&g.duv).await?) {
                    *acc += v * scale;
                }
            }
        }

        // 3. UVs through the barycentrics to clip space. Every pixel adds into its triangle's 3
        //    corners, with a gain of at most about the view's width (barycentrics per clip unit):
        //    the busiest (view, vertex) bounds the sums.
        let uv_top = max_abs(duv.iter().copied());
        if uv_top > 0.0 && uv_top.is_finite() {
            let norm = uv_top / fixed_point_headroom(CLIP_GRAD_SCALE, busiest_vertex, gain);
            let duv_gpu = gpu.storage(
                "diff render duv",
                &duv.iter().map(|v| v / norm).collect::<Vec<f32>>(),
            )?;
            let mut enc = gpu.encoder();
            let g = interpolate::interpolate_backward(
                gpu,
                &mut enc,
                &self.uvs,
                &self.triangles,
                &tape.rast,
                &duv_gpu,
                shape,
                2,
                ATTR_GRAD_SCALE,
            )?;
            let dclip_r = rasterize::rasterize_backward(
                gpu,
                &mut enc,
                &tape.clip,
                &self.triangles,
                &tape.rast,
                &g.drast,
                shape,
                CLIP_GRAD_SCALE,
            )?;
            gpu.submit(enc);
            for (acc, v) in dclip.iter_mut().zip(gpu.read::<f32>(&dclip_r).await?) {
                *acc += v * norm;
            }
        }

        // 4. Clip space to object-space positions.
        let dclip_gpu = gpu.storage("diff render dclip", &dclip)?;
        let dpos_gpu = gpu.storage_zeroed("diff render dpositions", shape.vertices as u64 * 12)?;
        let mut enc = gpu.encoder();
        camera::transform_backward(
            gpu,
            &mut enc,
            &self.matrices,
            &dclip_gpu,
            &dpos_gpu,
            shape.views,
            shape.vertices,
        )?;
        gpu.submit(enc);
        dpositions = gpu.read(&dpos_gpu).await?;
        Ok(RenderGrads {
            dpositions,
            dtextures,
        })
    }
}
