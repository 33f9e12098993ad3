//! Benchmarks of the rasterizer ops (printed by `stylenet bench`, never asserted), and the
//! baseline they are measured against: the same visibility pass drawn by wgpu's raster
//! pipeline, which the coverage test also compares with.

use crate::gpu::{Gpu, GpuError};
use crate::render::rasterize::RasterShape;

crate::gpu_struct! {
    /// Mirrors `struct RasterPipelineParams` in shaders/render/raster_pipeline.wgsl.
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
}

pub const SOURCE: &str = include_str!(concat!(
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

/// A UV sphere of radius 0.5 with about `faces` triangles: a closed, evenly tessellated
/// stand-in for a scanned model of that size.
pub fn sphere(faces: usize) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    let rings = ((faces as f32 / 2.0).sqrt().round() as usize).max(3);
    let segments = rings;
    let mut positions = Vec::new();
    for r in 0..=rings {
        let theta = std::f32::consts::PI * r as f32 / rings as f32;
        for s in 0..=segments {
            let phi = std::f32::consts::TAU * s as f32 / segments as f32;
            positions.push([
                0.5 * theta.sin() * phi.cos(),
                0.5 * theta.cos(),
                0.5 * theta.sin() * phi.sin(),
            ]);
        }
    }
    let row = segments as u32 + 1;
    let mut triangles = Vec::new();
    for r in 0..rings as u32 {
        for s in 0..segments as u32 {
            let (a, b) = (r * row + s, (r + 1) * row + s);
            triangles.push([a, b, a + 1]);
            triangles.push([a + 1, b, b + 1]);
        }
    }
    (positions, triangles)
}

#[cfg(not(target_arch = "wasm32"))]
fn wait(gpu: &Gpu) -> Result<(), GpuError> {
    gpu.device
        .poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: None,
        })
        .map(|_| ())
        .map_err(|e| GpuError::Failed(e.to_string()))
}

/// Milliseconds of `record` submitted and waited for: (first run, median of `runs` after it).
/// The first run includes shader compilation, so it is reported apart.
#[cfg(not(target_arch = "wasm32"))]
fn time_ms(
    gpu: &Gpu,
    runs: usize,
    mut record: impl FnMut(&mut wgpu::CommandEncoder) -> Result<(), GpuError>,
) -> Result<(f64, f64), GpuError> {
    let mut times = Vec::new();
    for _ in 0..=runs {
        let start = std::time::Instant::now();
        let mut encoder = gpu.encoder();
        record(&mut encoder)?;
        gpu.submit(encoder);
        wait(gpu)?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
    }
    let first = times.remove(0);
    times.sort_by(f64::total_cmp);
    Ok((first, times[times.len() / 2]))
}

/// CPU time of all this process's threads in ms (Linux: /proc/self/task/*/schedstat; NaN
/// elsewhere). On lavapipe the device's work runs on this process's threads, so this measures
/// the work itself, which a machine shared with other jobs stretches far less than wall time.
#[cfg(not(target_arch = "wasm32"))]
fn process_cpu_ms() -> f64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return f64::NAN;
    };
    let mut ns = 0u64;
    for task in tasks.flatten() {
        if let Ok(s) = std::fs::read_to_string(task.path().join("schedstat")) {
            ns += s
                .split_whitespace()
                .next()
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
        }
    }
    ns as f64 * 1e-6
}

/// As `time_ms`, the median CPU time (`process_cpu_ms`) of `runs` runs after a warm-up one.
#[cfg(not(target_arch = "wasm32"))]
fn cpu_time_ms(
    gpu: &Gpu,
    runs: usize,
    mut record: impl FnMut(&mut wgpu::CommandEncoder) -> Result<(), GpuError>,
) -> Result<f64, GpuError> {
    let mut times = Vec::new();
    for _ in 0..=runs {
        let start = process_cpu_ms();
        let mut encoder = gpu.encoder();
        record(&mut encoder)?;
        gpu.submit(encoder);
        wait(gpu)?;
        times.push(process_cpu_ms() - start);
    }
    times.remove(0);
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2])
}

/// Timings (milliseconds unless the name says otherwise) of rasterize forward and wgpu's raster
/// pipeline doing the same visibility pass, with their ratio, for ~5K, 20K and 80K-face spheres
/// in 8 views at 256^2 and 512^2 (the scaling); for 20K faces also interpolate forward and
/// backward (with rasterize backward), texture forward/backward of a 512^2 texture, antialias
/// forward/backward, each rasterize variant forced, and the render stage's sum. Medians of 5
/// runs after a warm-up run; the ratios also in process CPU time. `stylenet bench --preset
/// raster` prints these alone.
#[cfg(not(target_arch = "wasm32"))]
pub fn bench_raster(gpu: &Gpu) -> Vec<(String, f64)> {
    let mut out = Vec::new();
    for (faces, side) in [
        (20_000, 256),
        (20_000, 512),
        (5_000, 256),
        (5_000, 512),
        (80_000, 256),
        (80_000, 512),
    ] {
        let full = faces == 20_000;
        if let Err(e) = bench_case(gpu, faces, side, full, &mut out) {
            out.push((format!("error {faces} faces {side}^2: {e}"), f64::NAN));
        }
    }
    out
}

#[cfg(not(target_arch = "wasm32"))]
fn bench_case(
    gpu: &Gpu,
    faces: usize,
    side: u32,
    full: bool,
    out: &mut Vec<(String, f64)>,
) -> Result<(), GpuError> {
    use crate::render::camera::{matrices_f32, transform_forward, CameraRig};
    use crate::render::{interpolate, rasterize};
    const RUNS: usize = 5;
    const ATTRIBUTES: u32 = 3;
    let (positions, triangles) = sphere(faces);
    let rig = CameraRig::default();
    let mats = rig.view_projections(glam::Mat4::IDENTITY);
    let shape = RasterShape {
        views: mats.len() as u32,
        vertices: positions.len() as u32,
        triangles: triangles.len() as u32,
        width: side,
        height: side,
    };
    let tag = format!(
        "{}K faces, {} views at {side}^2",
        triangles.len() / 1000,
        shape.views
    );
    let positions_gpu = gpu.storage("positions", &positions)?;
    let triangles_gpu = gpu.storage("triangles", &triangles)?;
    let matrices_gpu = gpu.storage("matrices", &matrices_f32(&mats))?;
    let clip = gpu.storage_zeroed("clip", shape.views as u64 * shape.vertices as u64 * 16)?;
    let mut encoder = gpu.encoder();
    transform_forward(
        gpu,
        &mut encoder,
        &matrices_gpu,
        &positions_gpu,
        &clip,
        shape.views,
        shape.vertices,
    )?;
    gpu.submit(encoder);

    let raster = rasterize::Raster::new(gpu, shape)?;
    let (first, ms) = time_ms(gpu, RUNS, |e| {
        rasterize::rasterize_forward_into(gpu, e, &clip, &triangles_gpu, &raster)
    })?;
    out.push((format!("rasterize forward, {tag}"), ms));
    out.push((
        format!("rasterize forward variant used ({:?}), {tag}", raster.variant),
        ms,
    ));
    let pipeline = RasterPipeline::new(gpu);
    let targets = pipeline.targets(gpu, shape)?;
    let (_, hw) = time_ms(gpu, RUNS, |e| {
        pipeline.draw(gpu, e, &clip, &triangles_gpu, &targets);
        Ok(())
    })?;
    out.push((format!("wgpu raster pipeline visibility, {tag}"), hw));
    out.push((
        format!("rasterize forward / raster pipeline (ratio), {tag}"),
        ms / hw,
    ));
    // The same ratio in CPU time, steadier where other jobs share the cores (on a GPU it
    // measures only the host side, so it means something on CPU adapters only).
    let cpu = cpu_time_ms(gpu, RUNS, |e| {
        rasterize::rasterize_forward_into(gpu, e, &clip, &triangles_gpu, &raster)
    })?;
    let cpu_hw = cpu_time_ms(gpu, RUNS, |e| {
        pipeline.draw(gpu, e, &clip, &triangles_gpu, &targets);
        Ok(())
    })?;
    out.push((
        format!("rasterize forward / raster pipeline (CPU-time ratio), {tag}"),
        cpu / cpu_hw,
    ));
    if !full {
        return Ok(());
    }
    out.push((format!("rasterize forward first run (compile), {tag}"), first));
    let mut stage = ms;
    for variant in rasterize::RasterVariant::ALL {
        let r = rasterize::Raster::with_variant(gpu, shape, variant)?;
        let (_, ms) = time_ms(gpu, RUNS, |e| {
            rasterize::rasterize_forward_into(gpu, e, &clip, &triangles_gpu, &r)
        })?;
        out.push((format!("rasterize forward {variant:?}, {tag}"), ms));
    }

    let attr: Vec<f32> = (0..positions.len() * ATTRIBUTES as usize)
        .map(|i| (i % 7) as f32 * 0.1)
        .collect();
    let attr_gpu = gpu.storage("attributes", &attr)?;
    let (_, ms) = time_ms(gpu, RUNS, |e| {
        interpolate::interpolate_forward(gpu, e, &attr_gpu, &triangles_gpu, &raster.rast, shape, ATTRIBUTES)
            .map(|_| ())
    })?;
    out.push((format!("interpolate forward A=3, {tag}"), ms));
    stage += ms;
    // Gradients as a masked loss gives them: non-zero on covered pixels only.
    let rast: Vec<[f32; 4]> = gpu.read_blocking(&raster.rast)?;
    let masked = |channels: usize| -> Vec<f32> {
        rast.iter()
            .flat_map(|r| std::iter::repeat_n(if r[3] > 0.0 { 0.5 } else { 0.0 }, channels))
            .collect()
    };
    let dout = gpu.storage("dout", &masked(ATTRIBUTES as usize))?;
    let (_, ms) = time_ms(gpu, RUNS, |e| {
        let g = interpolate::interpolate_backward(
            gpu,
            e,
            &attr_gpu,
            &triangles_gpu,
            &raster.rast,
            &dout,
            shape,
            ATTRIBUTES,
            interpolate::ATTR_GRAD_SCALE,
        )?;
        let scale = rasterize::CLIP_GRAD_SCALE;
        rasterize::rasterize_backward(
            gpu,
            e,
            &clip,
            &triangles_gpu,
            &raster.rast,
            &g.drast,
            shape,
            scale,
        )
        .map(|_| ())
    })?;
    out.push((
        format!("interpolate backward + rasterize backward A=3, {tag}"),
        ms,
    ));
    stage += ms;
    // Texture: a 512^2 RGBA texture sampled at the interpolated UVs (the attributes above).
    use crate::render::texture::{texture_backward, texture_forward, TextureShape, TEXTURE_GRAD_SCALE};
    let sphere_uvs: Vec<f32> = (0..positions.len() * 2)
        .map(|i| (i % 101) as f32 / 101.0)
        .collect();
    let uv_attributes = gpu.storage("uv attributes", &sphere_uvs)?;
    let mut encoder = gpu.encoder();
    let uv = interpolate::interpolate_forward(
        gpu,
        &mut encoder,
        &uv_attributes,
        &triangles_gpu,
        &raster.rast,
        shape,
        2,
    )?;
    gpu.submit(encoder);
    let texture = gpu.storage_zeroed("texture", 512 * 512 * 4 * 4)?;
    let ts = TextureShape {
        pixels: shape.pixels() as u32,
        width: 512,
        height: 512,
        channels: 4,
        wrap_s: crate::mesh::Wrap::Repeat,
        wrap_t: crate::mesh::Wrap::Repeat,
    };
    let (_, ms) = time_ms(gpu, RUNS, |e| {
        texture_forward(gpu, e, &texture, &uv, ts).map(|_| ())
    })?;
    out.push((format!("texture forward 512^2 RGBA, {tag}"), ms));
    stage += ms;
    let dtex_out = gpu.storage("dout", &masked(4))?;
    let (_, ms) = time_ms(gpu, RUNS, |e| {
        texture_backward(gpu, e, &texture, &uv, &dtex_out, ts, TEXTURE_GRAD_SCALE).map(|_| ())
    })?;
    out.push((format!("texture backward 512^2 RGBA, {tag}"), ms));
    stage += ms;

    // Antialias of the textured colour over the sphere's welded adjacency.
    use crate::render::antialias::{self, AntialiasInputs, ANTIALIAS_GRAD_SCALE};
    let mut mesh = crate::Mesh {
        positions: positions.clone(),
        triangles: triangles.clone(),
        ..Default::default()
    };
    mesh.weld();
    let neighbors = gpu.storage(
        "neighbors",
        &antialias::antialias_neighbors(&triangles, &mesh.welded),
    )?;
    let color = gpu.storage_zeroed("color", shape.pixels() * 16)?;
    let inputs = AntialiasInputs {
        color: &color,
        rast: &raster.rast,
        clip: &clip,
        triangles: &triangles_gpu,
        neighbors: &neighbors,
    };
    let (_, ms) = time_ms(gpu, RUNS, |e| {
        antialias::antialias_forward(gpu, e, &inputs, shape, 4).map(|_| ())
    })?;
    out.push((format!("antialias forward RGBA, {tag}"), ms));
    stage += ms;
    let (_, ms) = time_ms(gpu, RUNS, |e| {
        antialias::antialias_backward(gpu, e, &inputs, &dtex_out, shape, 4, ANTIALIAS_GRAD_SCALE).map(|_| ())
    })?;
    out.push((format!("antialias backward RGBA, {tag}"), ms));
    stage += ms;
    out.push((
        format!("render stage forward+backward (sum of the figures above), {tag}"),
        stage,
    ));
    Ok(())
}
