//! Benchmarks of the rasterizer ops (printed by `stylenet bench`, never asserted), and the
//! baseline they are measured against: the same visibility pass drawn by wgpu's raster
//! pipeline, which the coverage test also compares with.

use crate::gpu::{Gpu, GpuError};
use crate::render::rasterize::RasterShape;

/// Mirrors `struct RasterPipelineParams` in shaders/render/raster_pipeline.wgsl.
#[repr(C)]
#[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
pub struct RasterPipelineParams {
    /// input: V
    pub views: u32,
    /// input: N
    pub vertices: u32,
    /// input: F
    pub triangles: u32,
    pub _pad: u32,
}

const SOURCE: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/shaders/render/raster_pipeline.wgsl"
));

/// A depth-tested render pipeline writing triangle id + 1 to an R32Uint target (0 = none).
pub struct RasterPipeline {
    pipeline: wgpu::RenderPipeline,
}

/// The pipeline's targets: V layers of H x W.
pub struct RasterTargets {
    /// [V] layers of [H, W] R32Uint: triangle id + 1
    pub ids: wgpu::Texture,
    /// [V] layers of [H, W] Depth32Float
    pub depth: wgpu::Texture,
    pub shape: RasterShape,
}

impl RasterPipeline {
    pub fn new(gpu: &Gpu) -> RasterPipeline {
        let module = gpu.device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("render/raster_pipeline"),
            source: wgpu::ShaderSource::Wgsl(SOURCE.into()),
        });
        let pipeline = gpu
            .device
            .create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some("raster pipeline"),
                layout: None,
                vertex: wgpu::VertexState {
                    module: &module,
                    entry_point: Some("raster_vertex"),
                    compilation_options: Default::default(),
                    buffers: &[],
                },
                primitive: wgpu::PrimitiveState {
                    topology: wgpu::PrimitiveTopology::TriangleList,
                    cull_mode: None,
                    ..Default::default()
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: wgpu::TextureFormat::Depth32Float,
                    depth_write_enabled: Some(true),
                    depth_compare: Some(wgpu::CompareFunction::Less),
                    stencil: Default::default(),
                    bias: Default::default(),
                }),
                multisample: Default::default(),
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some("raster_fragment"),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format: wgpu::TextureFormat::R32Uint,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            });
        RasterPipeline { pipeline }
    }

    pub fn targets(&self, gpu: &Gpu, shape: RasterShape) -> Result<RasterTargets, GpuError> {
        shape.validate()?;
        let size = wgpu::Extent3d {
            width: shape.width,
            height: shape.height,
            depth_or_array_layers: shape.views.max(1),
        };
        let texture = |label, format, usage| {
            gpu.device.create_texture(&wgpu::TextureDescriptor {
                label: Some(label),
                size,
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format,
                usage,
                view_formats: &[],
            })
        };
        Ok(RasterTargets {
            ids: texture(
                "raster pipeline ids",
                wgpu::TextureFormat::R32Uint,
                wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            ),
            depth: texture(
                "raster pipeline depth",
                wgpu::TextureFormat::Depth32Float,
                wgpu::TextureUsages::RENDER_ATTACHMENT,
            ),
            shape,
        })
    }

    /// Records one render pass per view into `targets`.
    pub fn draw(
        &self,
        gpu: &Gpu,
        encoder: &mut wgpu::CommandEncoder,
        clip: &wgpu::Buffer,      // [V, N, 4]
        triangles: &wgpu::Buffer, // [F, 3] u32
        targets: &RasterTargets,
    ) {
        let shape = targets.shape;
        let params = gpu.uniform(
            "raster pipeline params",
            &RasterPipelineParams {
                views: shape.views,
                vertices: shape.vertices,
                triangles: shape.triangles,
                _pad: 0,
            },
        );
        let bind_group = gpu.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("raster pipeline"),
            layout: &self.pipeline.get_bind_group_layout(0),
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: params.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: clip.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 2,
                    resource: triangles.as_entire_binding(),
                },
            ],
        });
        for view in 0..shape.views {
            let layer = |t: &wgpu::Texture| {
                t.create_view(&wgpu::TextureViewDescriptor {
                    dimension: Some(wgpu::TextureViewDimension::D2),
                    base_array_layer: view,
                    array_layer_count: Some(1),
                    ..Default::default()
                })
            };
            let (ids, depth) = (layer(&targets.ids), layer(&targets.depth));
            let mut pass = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
                label: Some("raster pipeline"),
                color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                    view: &ids,
                    depth_slice: None,
                    resolve_target: None,
                    ops: wgpu::Operations {
                        load: wgpu::LoadOp::Clear(wgpu::Color::TRANSPARENT),
                        store: wgpu::StoreOp::Store,
                    },
                })],
                depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                    view: &depth,
                    depth_ops: Some(wgpu::Operations {
                        load: wgpu::LoadOp::Clear(1.0),
                        store: wgpu::StoreOp::Store,
                    }),
                    stencil_ops: None,
                }),
                timestamp_writes: None,
                occlusion_query_set: None,
                multiview_mask: None,
            });
            if shape.vertices > 0 && shape.triangles > 0 {
                pass.set_pipeline(&self.pipeline);
                pass.set_bind_group(0, &bind_group, &[]);
                pass.draw(0..shape.triangles * 3, view..view + 1);
            }
        }
    }
}

/// Reads the id targets back as [V, H, W] u32 (copies need 256-byte rows, so rows are padded
/// on the GPU and unpadded here).
#[cfg(not(target_arch = "wasm32"))]
pub fn read_ids_blocking(gpu: &Gpu, targets: &RasterTargets) -> Result<Vec<u32>, GpuError> {
    let shape = targets.shape;
    let row = (shape.width * 4).next_multiple_of(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT);
    let buffer = gpu.storage_zeroed(
        "raster pipeline readback",
        row as u64 * shape.height as u64 * shape.views as u64,
    )?;
    let mut encoder = gpu.encoder();
    encoder.copy_texture_to_buffer(
        targets.ids.as_image_copy(),
        wgpu::TexelCopyBufferInfo {
            buffer: &buffer,
            layout: wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(row),
                rows_per_image: Some(shape.height),
            },
        },
        wgpu::Extent3d {
            width: shape.width,
            height: shape.height,
            depth_or_array_layers: shape.views,
        },
    );
    gpu.submit(encoder);
    let padded: Vec<u32> = gpu.read_blocking(&buffer)?;
    let stride = (row / 4) as usize;
    Ok(padded
        .chunks(stride)
        .flat_map(|r| r[..shape.width as usize].iter().copied())
        .collect())
}
