//! The preview renderer: draws a `Mesh` textured and lit with an ordinary raster pipeline, for
//! the page's orbit views and for native snapshots (`render_to_rgba`).
//!
//! It is not the method's differentiable rasterizer (that is compute-only, so it runs the same
//! everywhere and carries gradients); this is what a user looks at. A mesh is uploaded once
//! (`PreviewRenderer::upload` -> `GpuMesh`) and drawn each frame into any `TextureView`: a canvas
//! surface in the browser, an offscreen texture natively. It receives a `&Gpu` and never
//! acquires devices itself.
//!
//! A frame is drawn from layers (`draw_layers`): each a mesh and the pixel columns it covers,
//! all framed by one camera around the union of their bounds, so a split view shows two meshes
//! at one scale. A mesh's unique edges can be uploaded too (`upload_wireframe`); a frame drawn
//! with `wireframe` then overlays them as lines.

use std::collections::HashMap;
use std::num::NonZeroU64;

use glam::{Mat4, Vec3};
use wgpu::util::DeviceExt;

use crate::gpu::{Gpu, GpuError};
use crate::mesh::{AlphaMode, Image, Mesh, Sampler, Wrap};

pub const SHADER: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/shaders/render/preview.wgsl"
));

/// The background, as sRGB bytes (what a snapshot or a canvas shows where nothing is drawn).
pub const BACKGROUND_SRGB8: [u8; 3] = [28, 31, 38];

/// Multisampling the previews use by default: 4x is the one count WebGPU guarantees for every
/// renderable format, and it takes the stair-steps off silhouettes at canvas sizes.
pub const DEFAULT_SAMPLES: u32 = 4;

const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;
/// Vertical field of view. 35 degrees keeps perspective mild, so proportions read true.
const FOV_Y: f32 = 35.0 * std::f32::consts::PI / 180.0;

/// An orbit camera around the mesh's bounding-box centre. Framing is automatic: `zoom` 1 fits
/// the bounding sphere in the view whatever the mesh's scale, so the page's controls need not
/// know units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OrbitCamera {
    /// Radians about +Y; 0 looks at the model's front (+Z, the glTF forward).
    pub yaw: f32,
    /// Radians above the horizon; clamped to just short of the poles, where `up` degenerates.
    pub pitch: f32,
    /// Distance factor: 1 frames the bounds, < 1 is closer.
    pub zoom: f32,
    /// Offset of the look-at point along the camera's right and up axes, in bounding radii.
    pub pan: [f32; 2],
}

impl Default for OrbitCamera {
    fn default() -> Self {
        OrbitCamera {
            yaw: 0.6,
            pitch: 0.35,
            zoom: 1.0,
            pan: [0.0, 0.0],
        }
    }
}

impl OrbitCamera {
    /// The view-projection matrix (wgpu clip space, depth 0..1) and the eye position, for a mesh
    /// with `bounds` (min, max) seen at `aspect` (width / height).
    pub fn view_proj(&self, bounds: ([f32; 3], [f32; 3]), aspect: f32) -> (Mat4, Vec3) {
        let (lo, hi) = (Vec3::from(bounds.0), Vec3::from(bounds.1));
        // Non-finite bounds (a NaN or Inf slipped past the loader) must not poison the camera.
        let (centre, radius) = if lo.is_finite() && hi.is_finite() {
            ((lo + hi) * 0.5, ((hi - lo).length() * 0.5).max(1e-6))
        } else {
            (Vec3::ZERO, 1.0)
        };
        let aspect = if aspect.is_finite() && aspect > 0.0 {
            aspect
        } else {
            1.0
        };
        let fov_x = 2.0 * ((FOV_Y * 0.5).tan() * aspect).atan();
        // The sphere fits when its radius subtends half the narrower field of view; 1.05 leaves
        // a margin so silhouettes do not touch the canvas edge.
        let fit = radius * 1.05 / (FOV_Y.min(fov_x) * 0.5).sin();
        let zoom = if self.zoom.is_finite() {
            self.zoom.clamp(0.05, 50.0)
        } else {
            1.0
        };
        let distance = fit * zoom;
        let limit = 89.0_f32.to_radians();
        let pitch = if self.pitch.is_finite() {
            self.pitch.clamp(-limit, limit)
        } else {
            0.0
        };
        let yaw = if self.yaw.is_finite() { self.yaw } else { 0.0 };
        let forward = Vec3::new(pitch.cos() * yaw.sin(), pitch.sin(), pitch.cos() * yaw.cos());
        let right = Vec3::Y.cross(forward).normalize_or(Vec3::X);
        let up = forward.cross(right);
        let pan = [self.pan[0], self.pan[1]].map(|p| if p.is_finite() { p } else { 0.0 });
        let target = centre - right * pan[0] * radius - up * pan[1] * radius;
        let eye = target + forward * distance;
        // Depth range tight around the bounds keeps depth precision where the surface is.
        let far = distance + radius * 2.0 + pan[0].abs().max(pan[1].abs()) * radius;
        let near = (distance - radius * 1.5).max(far * 1e-4);
        let view = Mat4::look_at_rh(eye, target, Vec3::Y);
        let proj = Mat4::perspective_rh(FOV_Y, aspect, near, far);
        (proj * view, eye)
    }
}

crate::gpu_struct! {
    /// One vertex as the pipeline reads it: 32 bytes, matching the WGSL vertex inputs.
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    pub(crate) struct Vertex {
        position: [f32; 3],
        normal: [f32; 3],
        uv: [f32; 2],
    }
}

crate::gpu_struct! {
    /// Mirrors WGSL `FrameUniforms` (96 bytes); `min_binding_size` makes wgpu check the sizes agree.
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    pub(crate) struct FrameUniforms {
        view_proj: [[f32; 4]; 4],
        eye: [f32; 4],
        flags: [f32; 4],
    }
}

crate::gpu_struct! {
    /// Mirrors WGSL `MaterialUniforms` (32 bytes).
    #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
    pub(crate) struct MaterialUniforms {
        base_color_factor: [f32; 4],
        alpha: [f32; 4],
    }
}

/// One primitive's draw: a range of the index buffer and the material bind group it uses.
struct Draw {
    indices: std::ops::Range<u32>,
    material: usize,
}

/// A mesh uploaded for previewing: vertex and index buffers, one texture and bind group per
/// material, and its own frame uniforms (so two previews never share a camera).
pub struct GpuMesh {
    /// [N] Vertex (position, normal, uv), 32 bytes each.
    vertices: wgpu::Buffer,
    /// [F * 3] u32 triangle indices, global (base vertex 0).
    indices: wgpu::Buffer,
    draws: Vec<Draw>,
    materials: Vec<wgpu::BindGroup>,
    /// FrameUniforms, rewritten before each draw.
    frame_uniforms: wgpu::Buffer,
    frame_bind_group: wgpu::BindGroup,
    bounds: ([f32; 3], [f32; 3]),
    /// [E * 2] u32 vertex indices of the mesh's unique edges and E * 2, once
    /// `PreviewRenderer::upload_wireframe` made them (None until then, and for a mesh without
    /// triangles).
    edges: Option<(wgpu::Buffer, u32)>,
    /// What the upload changed and the user should know (downscaled textures, bad ranges).
    pub warnings: Vec<String>,
}

impl GpuMesh {
    pub fn triangle_count(&self) -> u32 {
        self.draws
            .iter()
            .map(|d| (d.indices.end - d.indices.start) / 3)
            .sum()
    }

    /// The mesh's bounding box (min, max), which the camera frames.
    pub fn bounds(&self) -> ([f32; 3], [f32; 3]) {
        self.bounds
    }

    /// True once `PreviewRenderer::upload_wireframe` uploaded the edges.
    pub fn has_wireframe(&self) -> bool {
        self.edges.is_some()
    }
}

/// One mesh of a frame and the pixel columns of the target it is drawn in (clamped to the
/// target; an empty range draws nothing but still counts for the framing).
pub struct Layer<'a> {
    pub mesh: &'a GpuMesh,
    pub columns: std::ops::Range<u32>,
}

/// The unique edges of `triangles`, each as (lower index, higher index), sorted. Degenerate
/// edges (a triangle repeating a vertex) are dropped.
pub fn unique_edges(triangles: &[[u32; 3]]) -> Vec<[u32; 2]> {
    let mut keys: Vec<u64> = triangles
        .iter()
        .flat_map(|&[a, b, c]| [(a, b), (b, c), (c, a)])
        .filter(|(i, j)| i != j)
        .map(|(i, j)| ((i.min(j) as u64) << 32) | i.max(j) as u64)
        .collect();
    keys.sort_unstable();
    keys.dedup();
    keys.into_iter().map(|k| [(k >> 32) as u32, k as u32]).collect()
}

/// The union of two bounding boxes.
fn union_bounds(a: ([f32; 3], [f32; 3]), b: ([f32; 3], [f32; 3])) -> ([f32; 3], [f32; 3]) {
    (
        std::array::from_fn(|k| a.0[k].min(b.0[k])),
        std::array::from_fn(|k| a.1[k].max(b.1[k])),
    )
}

/// Depth (and, multisampled, colour) attachments for one target size and format.
struct Attachments {
    depth: wgpu::TextureView,
    msaa: Option<wgpu::TextureView>,
}

/// Pipelines (surface and wireframe, one per target format), bind group layouts and per-size
/// attachments.
pub struct PreviewRenderer {
    shader: wgpu::ShaderModule,
    frame_layout: wgpu::BindGroupLayout,
    material_layout: wgpu::BindGroupLayout,
    pipeline_layout: wgpu::PipelineLayout,
    /// The wireframe's: the frame group only.
    wire_layout: wgpu::PipelineLayout,
    pipelines: HashMap<wgpu::TextureFormat, wgpu::RenderPipeline>,
    wire_pipelines: HashMap<wgpu::TextureFormat, wgpu::RenderPipeline>,
    attachments: HashMap<(u32, u32, wgpu::TextureFormat), Attachments>,
    /// 1x1 white, bound for materials without a base colour texture (factor only).
    white: wgpu::TextureView,
    sample_count: u32,
}

impl PreviewRenderer {
    /// `sample_count` is 1 (no MSAA) or 4.
    pub fn new(gpu: &Gpu, sample_count: u32) -> Result<PreviewRenderer, GpuError> {
        if sample_count != 1 && sample_count != 4 {
            return Err(GpuError::Limit(format!(
                "preview sample count {sample_count}: WebGPU offers 1 or 4"
            )));
        }
        let device = &gpu.device;
        let shader = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render/preview"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let uniform = |binding, visibility, size: usize| wgpu::BindGroupLayoutEntry {
            binding,
            visibility,
            ty: wgpu::BindingType::Buffer {
                ty: wgpu::BufferBindingType::Uniform,
                has_dynamic_offset: false,
                min_binding_size: NonZeroU64::new(size as u64),
            },
            count: None,
        };
        let frame_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("preview frame"),
            entries: &[uniform(
                0,
                wgpu::ShaderStages::VERTEX_FRAGMENT,
                std::mem::size_of::<FrameUniforms>(),
            )],
        });
        let material_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("preview material"),
            entries: &[
                uniform(
                    0,
                    wgpu::ShaderStages::FRAGMENT,
                    std::mem::size_of::<MaterialUniforms>(),
                ),
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: true },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 2,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Sampler(wgpu::SamplerBindingType::Filtering),
                    count: None,
                },
            ],
        });
        let pipeline_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("preview"),
            bind_group_layouts: &[Some(&frame_layout), Some(&material_layout)],
            immediate_size: 0,
        });
        let wire_layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("preview wireframe"),
            bind_group_layouts: &[Some(&frame_layout)],
            immediate_size: 0,
        });
        let white = create_texture(gpu, "white", 1, 1, &[255, 255, 255, 255]);
        Ok(PreviewRenderer {
            shader,
            frame_layout,
            material_layout,
            pipeline_layout,
            wire_layout,
            pipelines: HashMap::new(),
            wire_pipelines: HashMap::new(),
            attachments: HashMap::new(),
            white,
            sample_count,
        })
    }

    /// Uploads `mesh` once: buffers checked against the device limits first (an oversized mesh is
    /// a message, not a validation error), textures over `max_texture_dimension_2d` downscaled
    /// with a warning.
    pub fn upload(&self, gpu: &Gpu, mesh: &Mesh) -> Result<GpuMesh, GpuError> {
        let limits = gpu.device.limits();
        let n = mesh.positions.len();
        if mesh.normals.len() != n || mesh.uvs.len() != n {
            return Err(GpuError::Failed(format!(
                "mesh arrays disagree: {n} positions, {} normals, {} uvs",
                mesh.normals.len(),
                mesh.uvs.len()
            )));
        }
        let vertex_bytes = (n * std::mem::size_of::<Vertex>()) as u64;
        let index_bytes = (mesh.triangles.len() * 12) as u64;
        for (what, bytes) in [("vertex buffer", vertex_bytes), ("index buffer", index_bytes)] {
            if bytes > limits.max_buffer_size {
                return Err(GpuError::Limit(format!(
                    "the preview's {what} needs {:.1} MiB, over this device's {:.0} MiB buffer limit",
                    bytes as f64 / 1048576.0,
                    limits.max_buffer_size as f64 / 1048576.0
                )));
            }
        }
        if let Some(bad) = mesh.triangles.iter().flatten().find(|&&i| i as usize >= n) {
            return Err(GpuError::Failed(format!(
                "triangle index {bad} is past the {n} vertices"
            )));
        }
        let mut warnings = Vec::new();
        let vertices: Vec<Vertex> = (0..n)
            .map(|i| Vertex {
                position: mesh.positions[i],
                normal: mesh.normals[i],
                uv: mesh.uvs[i],
            })
            .collect();
        // Zero-sized vertex or index buffers cannot be bound; an empty mesh gets 4 dummy bytes
        // and no draws.
        let vertex_contents: &[u8] = if vertices.is_empty() {
            &[0; 4]
        } else {
            bytemuck::cast_slice(&vertices)
        };
        let index_contents: &[u8] = if mesh.triangles.is_empty() {
            &[0; 4]
        } else {
            bytemuck::cast_slice(&mesh.triangles)
        };
        let vertex_buffer = gpu.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("preview vertices"),
            contents: vertex_contents,
            usage: wgpu::BufferUsages::VERTEX,
        });
        let index_buffer = gpu.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("preview indices"),
            contents: index_contents,
            usage: wgpu::BufferUsages::INDEX,
        });

        // Materials: one bind group each, plus a default one for primitives naming none.
        let mut textures: HashMap<usize, wgpu::TextureView> = HashMap::new();
        let mut materials = Vec::with_capacity(mesh.materials.len() + 1);
        for material in &mesh.materials {
            let (view, sampler) = match material.base_color_texture {
                Some((image, sampler)) if image < mesh.images.len() => {
                    let view = match textures.get(&image) {
                        Some(v) => Some(v.clone()),
                        None => {
                            let made = self.upload_image(gpu, &mesh.images[image], &mut warnings);
                            if let Some(v) = &made {
                                textures.insert(image, v.clone());
                            }
                            made
                        }
                    };
                    (view, sampler)
                }
                Some((image, sampler)) => {
                    warnings.push(format!(
                        "material '{}' names image {image} of {}; drawn without texture",
                        material.name,
                        mesh.images.len()
                    ));
                    (None, sampler)
                }
                None => (None, Sampler::default()),
            };
            let cutoff = if material.alpha_mode == AlphaMode::Mask {
                material.alpha_cutoff
            } else {
                -1.0
            };
            materials.push(self.material_bind_group(
                gpu,
                &material.name,
                material.base_color_factor,
                cutoff,
                view.as_ref().unwrap_or(&self.white),
                &sampler,
            ));
        }
        let default_material = materials.len();
        materials.push(self.material_bind_group(
            gpu,
            "default",
            [0.8, 0.8, 0.8, 1.0],
            -1.0,
            &self.white,
            &Sampler::default(),
        ));

        let triangle_count = mesh.triangles.len() as u32;
        let mut draws = Vec::new();
        if mesh.primitives.is_empty() && triangle_count > 0 {
            draws.push(Draw {
                indices: 0..triangle_count * 3,
                material: default_material,
            });
        }
        for p in &mesh.primitives {
            let start = p.first_triangle.min(triangle_count);
            let end = p
                .first_triangle
                .saturating_add(p.triangle_count)
                .min(triangle_count);
            if end - start != p.triangle_count {
                warnings.push(format!(
                    "primitive '{}' claims triangles {}..{} of {triangle_count}; drawing what exists",
                    p.name,
                    p.first_triangle,
                    p.first_triangle as u64 + p.triangle_count as u64
                ));
            }
            if end > start {
                let material = if p.material < mesh.materials.len() {
                    p.material
                } else {
                    default_material
                };
                draws.push(Draw {
                    indices: start * 3..end * 3,
                    material,
                });
            }
        }

        let frame_uniforms = gpu.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("preview frame"),
            size: std::mem::size_of::<FrameUniforms>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let frame_bind_group = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("preview frame"),
            layout: &self.frame_layout,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: frame_uniforms.as_entire_binding(),
            }],
        });
        Ok(GpuMesh {
            vertices: vertex_buffer,
            indices: index_buffer,
            draws,
            materials,
            frame_uniforms,
            frame_bind_group,
            bounds: mesh.bounds(),
            edges: None,
            warnings,
        })
    }

    /// Uploads the unique edges of `mesh` (the mesh `gpu_mesh` was uploaded from) for the
    /// wireframe overlay. Done on first use rather than in `upload`: most previews never show
    /// it. An edge buffer over the device's limit is an error, and the mesh keeps none.
    pub fn upload_wireframe(&self, gpu: &Gpu, gpu_mesh: &mut GpuMesh, mesh: &Mesh) -> Result<(), GpuError> {
        let edges = unique_edges(&mesh.triangles);
        if edges.is_empty() {
            return Ok(());
        }
        let bytes = (edges.len() * 8) as u64;
        let limit = gpu.device.limits().max_buffer_size;
        if bytes > limit {
            return Err(GpuError::Limit(format!(
                "the wireframe's {} edges need {:.1} MiB, over this device's {:.0} MiB buffer limit",
                edges.len(),
                bytes as f64 / 1048576.0,
                limit as f64 / 1048576.0
            )));
        }
        let buffer = gpu.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("preview edges"),
            contents: bytemuck::cast_slice(&edges),
            usage: wgpu::BufferUsages::INDEX,
        });
        gpu_mesh.edges = Some((buffer, edges.len() as u32 * 2));
        Ok(())
    }

    /// An sRGB texture of `image`, downscaled to the device's maximum dimension if needed; None
    /// (drawn with the factor only) when the image's bytes do not match its size.
    fn upload_image(
        &self,
        gpu: &Gpu,
        image: &Image,
        warnings: &mut Vec<String>,
    ) -> Option<wgpu::TextureView> {
        let expected = image.width as usize * image.height as usize * 4;
        if image.width == 0 || image.height == 0 || image.rgba.len() != expected {
            warnings.push(format!(
                "image '{}' is {}x{} but holds {} bytes; drawn without texture",
                image.name,
                image.width,
                image.height,
                image.rgba.len()
            ));
            return None;
        }
        let max = gpu.device.limits().max_texture_dimension_2d;
        if image.width <= max && image.height <= max {
            return Some(create_texture(
                gpu,
                &image.name,
                image.width,
                image.height,
                &image.rgba,
            ));
        }
        let small = downscale_to_fit(image, max);
        warnings.push(format!(
            "image '{}' ({}x{}) is over this device's {max} px texture limit; previewed at {}x{}",
            image.name, image.width, image.height, small.width, small.height
        ));
        Some(create_texture(
            gpu,
            &image.name,
            small.width,
            small.height,
            &small.rgba,
        ))
    }

    fn material_bind_group(
        &self,
        gpu: &Gpu,
        name: &str,
        factor: [f32; 4],
        alpha_cutoff: f32,
        view: &wgpu::TextureView,
        sampler: &Sampler,
    ) -> wgpu::BindGroup {
        let uniforms = MaterialUniforms {
            base_color_factor: factor.map(|f| if f.is_finite() { f } else { 1.0 }),
            alpha: [alpha_cutoff, 0.0, 0.0, 0.0],
        };
        let buffer = gpu.uniform("preview material", &uniforms);
        let sampler = gpu.device.create_sampler(&wgpu::SamplerDescriptor {
            label: Some(name),
            address_mode_u: address_mode(sampler.wrap_s),
            address_mode_v: address_mode(sampler.wrap_t),
            mag_filter: match sampler.mag_filter {
                Some(9728) => wgpu::FilterMode::Nearest,
                _ => wgpu::FilterMode::Linear,
            },
            min_filter: match sampler.min_filter {
                Some(9728 | 9984 | 9986) => wgpu::FilterMode::Nearest,
                _ => wgpu::FilterMode::Linear,
            },
            ..Default::default()
        });
        gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(name),
            layout: &self.material_layout,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: buffer.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(view),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: wgpu::BindingResource::Sampler(&sampler),
                },
            ],
        })
    }

    fn pipeline(&mut self, gpu: &Gpu, format: wgpu::TextureFormat) -> &wgpu::RenderPipeline {
        let (shader, layout, samples) = (&self.shader, &self.pipeline_layout, self.sample_count);
        self.pipelines.entry(format).or_insert_with(|| {
            gpu.device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some("preview"),
                layout: Some(layout),
                vertex: wgpu::VertexState {
                    module: shader,
                    entry_point: Some("preview_vertex"),
                    compilation_options: Default::default(),
                    buffers: &[Some(wgpu::VertexBufferLayout {
                        array_stride: std::mem::size_of::<Vertex>() as u64,
                        step_mode: wgpu::VertexStepMode::Vertex,
                        attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3, 2 => Float32x2],
                    })],
                },
                primitive: wgpu::PrimitiveState {
                    topology: wgpu::PrimitiveTopology::TriangleList,
                    // No culling: glTF winding is not reliable across exporters, and a preview
                    // should show a mesh's inside rather than holes.
                    cull_mode: None,
                    ..Default::default()
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH_FORMAT,
                    depth_write_enabled: Some(true),
                    depth_compare: Some(wgpu::CompareFunction::Less),
                    stencil: Default::default(),
                    bias: Default::default(),
                }),
                multisample: wgpu::MultisampleState {
                    count: samples,
                    mask: !0,
                    alpha_to_coverage_enabled: false,
                },
                fragment: Some(wgpu::FragmentState {
                    module: shader,
                    entry_point: Some("preview_fragment"),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        })
    }

    /// The wireframe's pipeline for `format`: a line list over the edges, depth-tested against
    /// the surface drawn before it in the same pass (lines pulled slightly towards the camera in
    /// the shader), not writing depth.
    fn wire_pipeline(&mut self, gpu: &Gpu, format: wgpu::TextureFormat) -> &wgpu::RenderPipeline {
        let (shader, layout, samples) = (&self.shader, &self.wire_layout, self.sample_count);
        self.wire_pipelines.entry(format).or_insert_with(|| {
            gpu.device
                .create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                    label: Some("preview wireframe"),
                    layout: Some(layout),
                    vertex: wgpu::VertexState {
                        module: shader,
                        entry_point: Some("preview_wire_vertex"),
                        compilation_options: Default::default(),
                        buffers: &[Some(wgpu::VertexBufferLayout {
                            array_stride: std::mem::size_of::<Vertex>() as u64,
                            step_mode: wgpu::VertexStepMode::Vertex,
                            attributes: &wgpu::vertex_attr_array![0 => Float32x3],
                        })],
                    },
                    primitive: wgpu::PrimitiveState {
                        topology: wgpu::PrimitiveTopology::LineList,
                        ..Default::default()
                    },
                    depth_stencil: Some(wgpu::DepthStencilState {
                        format: DEPTH_FORMAT,
                        depth_write_enabled: Some(false),
                        depth_compare: Some(wgpu::CompareFunction::LessEqual),
                        stencil: Default::default(),
                        bias: Default::default(),
                    }),
                    multisample: wgpu::MultisampleState {
                        count: samples,
                        mask: !0,
                        alpha_to_coverage_enabled: false,
                    },
                    fragment: Some(wgpu::FragmentState {
                        module: shader,
                        entry_point: Some("preview_wire_fragment"),
                        compilation_options: Default::default(),
                        targets: &[Some(wgpu::ColorTargetState {
                            format,
                            blend: None,
                            write_mask: wgpu::ColorWrites::ALL,
                        })],
                    }),
                    multiview_mask: None,
                    cache: None,
                })
        })
    }

    fn attachments(
        &mut self,
        gpu: &Gpu,
        width: u32,
        height: u32,
        format: wgpu::TextureFormat,
    ) -> &Attachments {
        // Resizing leaves stale sizes behind; a handful covers two canvases and a snapshot.
        if self.attachments.len() > 4 && !self.attachments.contains_key(&(width, height, format)) {
            self.attachments.clear();
        }
        let samples = self.sample_count;
        self.attachments
            .entry((width, height, format))
            .or_insert_with(|| {
                let make = |label, format, samples| {
                    gpu.device
                        .create_texture(&wgpu::TextureDescriptor {
                            label: Some(label),
                            size: wgpu::Extent3d {
                                width,
                                height,
                                depth_or_array_layers: 1,
                            },
                            mip_level_count: 1,
                            sample_count: samples,
                            dimension: wgpu::TextureDimension::D2,
                            format,
                            usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
                            view_formats: &[],
                        })
                        .create_view(&Default::default())
                };
                Attachments {
                    depth: make("preview depth", DEPTH_FORMAT, samples),
                    msaa: (samples > 1).then(|| make("preview msaa", format, samples)),
                }
            })
    }

    /// Draws `mesh` seen by `camera` into `target` (a `width` x `height` view of `format`),
    /// clearing it to the background first. Cheap: one uniform write and one render pass.
    #[allow(clippy::too_many_arguments)]
    pub fn draw(
        &mut self,
        gpu: &Gpu,
        mesh: &GpuMesh,
        camera: &OrbitCamera,
        target: &wgpu::TextureView,
        format: wgpu::TextureFormat,
        width: u32,
        height: u32,
    ) -> Result<(), GpuError> {
        let layer = Layer {
            mesh,
            columns: 0..width,
        };
        self.draw_layers(gpu, &[layer], camera, false, target, format, width, height)
    }

    /// Draws `layers` into `target` (a `width` x `height` view of `format`) in one pass, cleared
    /// to the background first: each layer's mesh in its columns only, every one seen by `camera`
    /// framing the union of all the layers' bounds (so a split compares two meshes at one
    /// scale, and moving the split does not reframe). With `wireframe`, each mesh's edges
    /// (`upload_wireframe`; a mesh without them is drawn without) are overlaid as lines.
    #[allow(clippy::too_many_arguments)]
    pub fn draw_layers(
        &mut self,
        gpu: &Gpu,
        layers: &[Layer],
        camera: &OrbitCamera,
        wireframe: bool,
        target: &wgpu::TextureView,
        format: wgpu::TextureFormat,
        width: u32,
        height: u32,
    ) -> Result<(), GpuError> {
        check_target_size(gpu, width, height)?;
        let Some(bounds) = layers.iter().map(|l| l.mesh.bounds).reduce(union_bounds) else {
            return Err(GpuError::Failed("a preview frame needs at least one mesh".into()));
        };
        let (view_proj, eye) = camera.view_proj(bounds, width as f32 / height as f32);
        let srgb_target = format.is_srgb();
        let uniforms = FrameUniforms {
            view_proj: view_proj.to_cols_array_2d(),
            eye: [eye.x, eye.y, eye.z, 1.0],
            flags: [if srgb_target { 0.0 } else { 1.0 }, 0.0, 0.0, 0.0],
        };
        for layer in layers {
            gpu.queue
                .write_buffer(&layer.mesh.frame_uniforms, 0, bytemuck::bytes_of(&uniforms));
        }
        // The clear colour is written as is into a non-sRGB target and encoded into an sRGB
        // one, so give each what makes the same bytes.
        let clear = BACKGROUND_SRGB8.map(|c| {
            let c = c as f64 / 255.0;
            if srgb_target {
                srgb_to_linear(c)
            } else {
                c
            }
        });
        self.pipeline(gpu, format);
        if wireframe {
            self.wire_pipeline(gpu, format);
        }
        self.attachments(gpu, width, height, format);
        let pipeline = &self.pipelines[&format];
        let wire_pipeline = self.wire_pipelines.get(&format).filter(|_| wireframe);
        let attachments = &self.attachments[&(width, height, format)];
        let (view, resolve_target) = match &attachments.msaa {
            Some(msaa) => (msaa, Some(target)),
            None => (target, None),
        };
        let mut encoder = gpu.encoder();
        {
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("preview"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view,
                    depth_slice: None,
                    resolve_target,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color {
                            r: clear[0],
                            g: clear[1],
                            b: clear[2],
                            a: 1.0,
                        }),
                        // The multisampled buffer is only needed until it is resolved.
                        store: if resolve_target.is_some() {
                            wgpu::StoreOp::Discard
                        } else {
                            wgpu::StoreOp::Store
                        },
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &attachments.depth,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Discard,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            for layer in layers {
                let (start, end) = (layer.columns.start.min(width), layer.columns.end.min(width));
                if end <= start {
                    continue;
                }
                pass.set_scissor_rect(start, 0, end - start, height);
                let mesh = layer.mesh;
                pass.set_pipeline(pipeline);
                pass.set_bind_group(0, &mesh.frame_bind_group, &[]);
                pass.set_vertex_buffer(0, mesh.vertices.slice(..));
                pass.set_index_buffer(mesh.indices.slice(..), wgpu::IndexFormat::Uint32);
                for draw in &mesh.draws {
                    pass.set_bind_group(1, &mesh.materials[draw.material], &[]);
                    pass.draw_indexed(draw.indices.clone(), 0, 0..1);
                }
                if let (Some(wire), Some((edges, count))) = (wire_pipeline, &mesh.edges) {
                    pass.set_pipeline(wire);
                    pass.set_bind_group(0, &mesh.frame_bind_group, &[]);
                    pass.set_index_buffer(edges.slice(..), wgpu::IndexFormat::Uint32);
                    pass.draw_indexed(0..*count, 0, 0..1);
                }
            }
        }
        gpu.submit(encoder);
        Ok(())
    }
}

/// Renders `mesh` offscreen at `width` x `height` (4x MSAA) and reads it back as sRGB RGBA8,
/// top row first. For tests, benchmarks and `stylenet` snapshots.
#[cfg(not(target_arch = "wasm32"))]
pub fn render_to_rgba(
    gpu: &Gpu,
    mesh: &Mesh,
    camera: &OrbitCamera,
    width: u32,
    height: u32,
) -> Result<Image, GpuError> {
    render_layers_to_rgba(gpu, &[(mesh, 0..width)], camera, false, width, height)
}

/// As `render_to_rgba` for a frame of layers (`PreviewRenderer::draw_layers`): each mesh drawn in
/// its pixel columns, all framed together, with the wireframe overlaid when `wireframe`.
#[cfg(not(target_arch = "wasm32"))]
pub fn render_layers_to_rgba(
    gpu: &Gpu,
    layers: &[(&Mesh, std::ops::Range<u32>)],
    camera: &OrbitCamera,
    wireframe: bool,
    width: u32,
    height: u32,
) -> Result<Image, GpuError> {
    check_target_size(gpu, width, height)?;
    // Texture-to-buffer copies need rows padded to 256 bytes.
    let row = width as u64 * 4;
    let padded_row = row.next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT as u64);
    let readback_bytes = padded_row * height as u64;
    if readback_bytes > gpu.device.limits().max_buffer_size {
        return Err(GpuError::Limit(format!(
            "a {width}x{height} snapshot needs a {:.0} MiB readback buffer, over the device's limit",
            readback_bytes as f64 / 1048576.0
        )));
    }
    let mut renderer = PreviewRenderer::new(gpu, DEFAULT_SAMPLES)?;
    let mut gpu_meshes = Vec::with_capacity(layers.len());
    for (mesh, _) in layers {
        let mut gpu_mesh = renderer.upload(gpu, mesh)?;
        if wireframe {
            renderer.upload_wireframe(gpu, &mut gpu_mesh, mesh)?;
        }
        gpu_meshes.push(gpu_mesh);
    }
    let format = wgpu::TextureFormat::Rgba8UnormSrgb;
    let texture = gpu.device.create_texture(&wgpu::TextureDescriptor {
        label: Some("snapshot"),
        size: wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format,
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
        view_formats: &[],
    });
    let view = texture.create_view(&Default::default());
    let frame: Vec<Layer> = gpu_meshes
        .iter()
        .zip(layers)
        .map(|(mesh, (_, columns))| Layer {
            mesh,
            columns: columns.clone(),
        })
        .collect();
    renderer.draw_layers(gpu, &frame, camera, wireframe, &view, format, width, height)?;
    // [H, padded_row] bytes; `Gpu::read` wants a COPY_SRC buffer it can stage from.
    let readback = gpu.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("snapshot readback"),
        size: readback_bytes,
        usage: wgpu::BufferUsages::COPY_DST | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    });
    let mut encoder = gpu.encoder();
    encoder.copy_texture_to_buffer(
        wgpu::TexelCopyTextureInfo {
            texture: &texture,
            mip_level: 0,
            origin: wgpu::Origin3d::ZERO,
            aspect: wgpu::TextureAspect::All,
        },
        wgpu::TexelCopyBufferInfo {
            buffer: &readback,
            layout: wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(padded_row as u32),
                rows_per_image: Some(height),
            },
        },
        wgpu::Extent3d {
            width,
            height,
            depth_or_array_layers: 1,
        },
    );
    gpu.submit(encoder);
    let padded: Vec<u8> = gpu.read_blocking(&readback)?;
    let mut rgba = Vec::with_capacity((row * height as u64) as usize);
    for y in 0..height as usize {
        let start = y * padded_row as usize;
        rgba.extend_from_slice(&padded[start..start + row as usize]);
    }
    Ok(Image {
        name: "preview".into(),
        width,
        height,
        rgba,
    })
}

fn check_target_size(gpu: &Gpu, width: u32, height: u32) -> Result<(), GpuError> {
    let max = gpu.device.limits().max_texture_dimension_2d;
    if width == 0 || height == 0 || width > max || height > max {
        return Err(GpuError::Limit(format!(
            "a {width}x{height} preview: each side must be 1..={max} px on this device"
        )));
    }
    Ok(())
}

/// A sampleable sRGB texture holding `rgba` ([height, width, 4]).
fn create_texture(gpu: &Gpu, label: &str, width: u32, height: u32, rgba: &[u8]) -> wgpu::TextureView {
    let size = wgpu::Extent3d {
        width,
        height,
        depth_or_array_layers: 1,
    };
    let texture = gpu.device.create_texture(&wgpu::TextureDescriptor {
        label: Some(label),
        size,
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        // glTF base colour textures are sRGB encoded; sampling an sRGB format gives linear.
        format: wgpu::TextureFormat::Rgba8UnormSrgb,
        usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
        view_formats: &[],
    });
    gpu.queue.write_texture(
        wgpu::TexelCopyTextureInfo {
            texture: &texture,
            mip_level: 0,
            origin: wgpu::Origin3d::ZERO,
            aspect: wgpu::TextureAspect::All,
        },
        rgba,
        wgpu::TexelCopyBufferLayout {
            offset: 0,
            bytes_per_row: Some(width * 4),
            rows_per_image: Some(height),
        },
        size,
    );
    texture.create_view(&Default::default())
}

/// Box-filters `image` by the smallest integer factor that brings both sides within `max`.
/// (Averaging in sRGB space is slightly off, which a preview can afford.)
fn downscale_to_fit(image: &Image, max: u32) -> Image {
    let factor = image.width.max(image.height).div_ceil(max.max(1)).max(1);
    let (w, h) = ((image.width / factor).max(1), (image.height / factor).max(1));
    let mut rgba = vec![0u8; w as usize * h as usize * 4];
    for y in 0..h {
        for x in 0..w {
            let mut sum = [0u32; 4];
            let mut count = 0;
            for sy in y * factor..((y + 1) * factor).min(image.height) {
                for sx in x * factor..((x + 1) * factor).min(image.width) {
                    let i = (sy as usize * image.width as usize + sx as usize) * 4;
                    for c in 0..4 {
                        sum[c] += image.rgba[i + c] as u32;
                    }
                    count += 1;
                }
            }
            let o = (y as usize * w as usize + x as usize) * 4;
            for c in 0..4 {
                rgba[o + c] = (sum[c] / count.max(1)) as u8;
            }
        }
    }
    Image {
        name: image.name.clone(),
        width: w,
        height: h,
        rgba,
    }
}

fn address_mode(wrap: Wrap) -> wgpu::AddressMode {
    match wrap {
        Wrap::Repeat => wgpu::AddressMode::Repeat,
        Wrap::MirroredRepeat => wgpu::AddressMode::MirrorRepeat,
        Wrap::ClampToEdge => wgpu::AddressMode::ClampToEdge,
    }
}

fn srgb_to_linear(c: f64) -> f64 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_frames_bounds_of_any_scale() {
        // The bounding box's corners must land inside clip space for tiny and huge meshes alike.
        for scale in [1e-3_f32, 1.0, 1e4] {
            let bounds = ([-scale, 0.0, -2.0 * scale], [scale, 3.0 * scale, scale]);
            for aspect in [0.5, 1.0, 2.0] {
                let (vp, _) = OrbitCamera::default().view_proj(bounds, aspect);
                for i in 0..8 {
                    let p = Vec3::new(
                        if i & 1 == 0 { bounds.0[0] } else { bounds.1[0] },
                        if i & 2 == 0 { bounds.0[1] } else { bounds.1[1] },
                        if i & 4 == 0 { bounds.0[2] } else { bounds.1[2] },
                    );
                    let clip = vp * p.extend(1.0);
                    let ndc = clip.truncate() / clip.w;
                    assert!(clip.w > 0.0, "corner behind the camera at scale {scale}");
                    assert!(
                        ndc.x.abs() <= 1.0 && ndc.y.abs() <= 1.0,
                        "corner outside: {ndc:?}"
                    );
                    assert!(
                        (0.0..=1.0).contains(&ndc.z),
                        "corner outside depth range: {ndc:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn preview_wgsl_validates_and_its_uniforms_match_rust() {
        let module = naga::front::wgsl::parse_str(SHADER).unwrap_or_else(|e| panic!("preview.wgsl: {e}"));
        naga::valid::Validator::new(
            naga::valid::ValidationFlags::all(),
            naga::valid::Capabilities::empty(),
        )
        .validate(&module)
        .unwrap_or_else(|e| panic!("preview.wgsl: {e:?}"));
        let size = |name: &str| {
            module
                .types
                .iter()
                .find(|(_, t)| t.name.as_deref() == Some(name))
                .map(|(_, t)| t.inner.size(module.to_ctx()) as usize)
                .unwrap_or_else(|| panic!("{name} missing from preview.wgsl"))
        };
        assert_eq!(size("FrameUniforms"), std::mem::size_of::<FrameUniforms>());
        assert_eq!(size("MaterialUniforms"), std::mem::size_of::<MaterialUniforms>());
        assert_eq!(std::mem::size_of::<Vertex>(), 32);
        let entries: Vec<&str> = module.entry_points.iter().map(|e| e.name.as_str()).collect();
        assert_eq!(
            entries,
            [
                "preview_vertex",
                "preview_fragment",
                "preview_wire_vertex",
                "preview_wire_fragment"
            ]
        );
    }

    #[test]
    fn unique_edges_of_a_quad_and_a_degenerate_triangle() {
        // Two triangles sharing the diagonal 0-2: five edges, the shared one once; a triangle
        // repeating a vertex adds only its one real edge (already there).
        let edges = unique_edges(&[[0, 1, 2], [2, 3, 0], [1, 1, 2]]);
        assert_eq!(edges, [[0, 1], [0, 2], [0, 3], [1, 2], [2, 3]]);
        assert!(unique_edges(&[]).is_empty());
    }

    #[test]
    fn union_bounds_covers_both() {
        let u = union_bounds(
            ([0.0, -1.0, 2.0], [1.0, 1.0, 3.0]),
            ([-2.0, 0.0, 0.0], [0.5, 4.0, 2.5]),
        );
        assert_eq!(u, ([-2.0, -1.0, 0.0], [1.0, 4.0, 3.0]));
    }

    #[test]
    fn downscale_fits_and_averages() {
        let image = Image {
            name: "t".into(),
            width: 5,
            height: 2,
            rgba: (0..40).map(|i| if i % 8 < 4 { 0 } else { 200 }).collect(),
        };
        let small = downscale_to_fit(&image, 2);
        assert_eq!((small.width, small.height), (1, 1));
        assert_eq!(small.rgba.len(), 4);
        // The 3x2 block holds pixels 0,1,2 and 5,6,7; the odd ones are bright: 3 * 200 / 6.
        assert_eq!(small.rgba[0], 100);
    }
}
