//! Area-weighted surface point sampling on the GPU (`shaders/geometry/sample_surface.wgsl`):
//! the mesh's GPU form for sampling (`GpuSurface`), the forward that records S samples
//! (points, normals, UVs, triangle ids, barycentrics) and the backward that sends gradients of
//! the points to the vertex positions. The CPU reference is `crate::reference::sample`.
//!
//! The area CDF is computed on the CPU at upload (`area_cdf`), so the GPU and the reference
//! search the same values and pick the same triangles bit for bit. Gradients do not flow
//! through the CDF: triangle choice and barycentrics are piecewise constant in the positions.

use crate::gpu::{Gpu, GpuError, Kernel};
use crate::mesh::Mesh;

/// The sampling kernels; `workgroup_size` matches every entry point's `@workgroup_size`.
pub static SAMPLE_SURFACE_KERNEL: Kernel =
    crate::prefixed_kernel!("geometry/sample_surface", 64, ["geometry/fixed_point"]);

/// Every kernel this module dispatches (a test checks them against their WGSL).
pub fn kernels() -> [&'static Kernel; 1] {
    [&SAMPLE_SURFACE_KERNEL]
}

crate::gpu_struct! {
    /// Mirrors `SampleParams` in the WGSL (tests/kernel_registry.rs checks it field by field). One struct for the
    /// forward and backward passes.
    #[derive(Clone, Copy, Debug, Default, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
    pub struct SampleParams {
        /// input: N
        pub vertex_count: u32,
        /// input: F
        pub triangle_count: u32,
        /// input: S
        pub sample_count: u32,
        /// input: RNG seed
        pub seed: u32,
        /// input: `area_cdf[F - 1]`
        pub total_area: f32,
        /// input: bits of the f32 `2^23 / S`, the largest contribution the backward's 64-bit fixed
        /// point can add S times without overflow.
        pub max_contribution_bits: u32,
        pub _pad0: u32,
        pub _pad1: u32,
    }
}

impl SampleParams {
    pub fn new(
        vertex_count: u32,
        triangle_count: u32,
        sample_count: u32,
        seed: u32,
        total_area: f32,
    ) -> Self {
        SampleParams {
            vertex_count,
            triangle_count,
            sample_count,
            seed,
            total_area,
            max_contribution_bits: max_contribution(sample_count).to_bits(),
            _pad0: 0,
            _pad1: 0,
        }
    }
}

/// Fixed-point unit of the backward's accumulator: 2^-40.
pub const FIXED_POINT_BITS: u32 = 40;
/// |sum| per vertex coordinate must stay below 2^23 with 64-bit accumulators of 2^-40 units.
pub const FIXED_POINT_RANGE_LOG2: u32 = 63 - FIXED_POINT_BITS;

/// The largest |contribution| (barycentric times d_point component) the backward accepts:
/// 2^23 / S, since one vertex coordinate gets at most S contributions.
pub fn max_contribution(sample_count: u32) -> f32 {
    (1u64 << FIXED_POINT_RANGE_LOG2) as f32 / sample_count.max(1) as f32
}

/// Inclusive prefix sum of triangle areas, [F] f32, summed left to right in f32. Degenerate or
/// non-finite triangles get zero area, so the search never picks them. Shared by the upload
/// and the CPU reference so both search identical values.
pub fn area_cdf(positions: &[[f32; 3]], triangles: &[[u32; 3]]) -> Vec<f32> {
    let mut total = 0.0f32;
    triangles
        .iter()
        .map(|tri| {
            let p = tri.map(|i| {
                positions
                    .get(i as usize)
                    .map(|&p| glam::Vec3::from(p))
                    .unwrap_or(glam::Vec3::NAN)
            });
            let area = 0.5 * (p[1] - p[0]).cross(p[2] - p[0]).length();
            if area.is_finite() && area > 0.0 {
                total += area;
            }
            total
        })
        .collect()
}

/// Checks what both the GPU path and the reference require of a mesh before sampling.
pub fn validate_mesh(mesh: &Mesh) -> Result<(), GpuError> {
    let n = mesh.positions.len();
    if mesh.normals.len() != n || mesh.uvs.len() != n {
        return Err(GpuError::Limit(format!(
            "mesh arrays disagree: {n} positions, {} normals, {} uvs",
            mesh.normals.len(),
            mesh.uvs.len()
        )));
    }
    if let Some((t, tri)) = mesh
        .triangles
        .iter()
        .enumerate()
        .find(|(_, tri)| tri.iter().any(|&i| i as usize >= n))
    {
        return Err(GpuError::Limit(format!(
            "triangle {t} indexes vertex {} but the mesh has {n} vertices",
            tri.iter().copied().max().unwrap_or(0)
        )));
    }
    u32::try_from(n).map_err(|_| GpuError::Limit(format!("{n} vertices do not fit a u32 index")))?;
    u32::try_from(mesh.triangles.len()).map_err(|_| {
        GpuError::Limit(format!(
            "{} triangles do not fit a u32 index",
            mesh.triangles.len()
        ))
    })?;
    Ok(())
}

/// Checks that `count` samples can be drawn from a surface with this CDF.
pub fn validate_count(triangle_count: usize, total_area: f32, count: u32) -> Result<(), GpuError> {
    if count > 0 && triangle_count == 0 {
        return Err(GpuError::Limit(format!(
            "cannot sample {count} points from a mesh without triangles"
        )));
    }
    if count > 0 && !(total_area > 0.0 && total_area.is_finite()) {
        return Err(GpuError::Limit(format!(
            "cannot sample {count} points: the mesh's surface area is {total_area} (every triangle degenerate)"
        )));
    }
    Ok(())
}

/// A mesh on the GPU in the form the sampling kernels read.
pub struct GpuSurface {
    pub vertex_count: u32,
    pub triangle_count: u32,
    /// [N, 3] f32
    pub positions: wgpu::Buffer,
    /// [N, 3] f32
    pub normals: wgpu::Buffer,
    /// [N, 2] f32
    pub uvs: wgpu::Buffer,
    /// [F, 3] u32
    pub triangles: wgpu::Buffer,
    /// [F] f32, inclusive prefix sum of triangle areas of `positions` at upload (see `area_cdf`).
    pub area_cdf: wgpu::Buffer,
    /// `area_cdf[F - 1]`, 0 without triangles.
    pub total_area: f32,
}

impl GpuSurface {
    /// Uploads `mesh`, checking every buffer against the device limits before allocating any.
    pub fn upload(gpu: &Gpu, mesh: &Mesh) -> Result<GpuSurface, GpuError> {
        validate_mesh(mesh)?;
        let n = mesh.positions.len() as u64;
        let f = mesh.triangles.len() as u64;
        gpu.check_storage_size("mesh positions [N, 3] f32", n * 12)?;
        gpu.check_storage_size("mesh normals [N, 3] f32", n * 12)?;
        gpu.check_storage_size("mesh uvs [N, 2] f32", n * 8)?;
        gpu.check_storage_size("mesh triangles [F, 3] u32", f * 12)?;
        gpu.check_storage_size("area CDF [F] f32", f * 4)?;
        // Room for the backward's accumulator, so a mesh that uploads can also be trained.
        gpu.check_storage_size("gradient accumulator [N, 3, 2] u32", n * 24 + 4)?;
        let cdf = area_cdf(&mesh.positions, &mesh.triangles);
        Ok(GpuSurface {
            vertex_count: n as u32,
            triangle_count: f as u32,
            positions: gpu.storage("mesh positions", &mesh.positions)?,
            normals: gpu.storage("mesh normals", &mesh.normals)?,
            uvs: gpu.storage("mesh uvs", &mesh.uvs)?,
            triangles: gpu.storage("mesh triangles", &mesh.triangles)?,
            area_cdf: gpu.storage("area CDF", &cdf)?,
            total_area: cdf.last().copied().unwrap_or(0.0),
        })
    }
}

/// The forward's outputs on the GPU. Buffers hold at least one element even for S = 0.
pub struct SurfaceSamples {
    pub count: u32,
    /// [S, 3] f32
    pub points: wgpu::Buffer,
    /// [S, 3] f32, unit length
    pub normals: wgpu::Buffer,
    /// [S, 2] f32
    pub uvs: wgpu::Buffer,
    /// [S] u32
    pub triangle_ids: wgpu::Buffer,
    /// [S, 3] f32, weights of the triangle's vertices 0, 1, 2
    pub barycentrics: wgpu::Buffer,
}

/// The forward's outputs on the CPU (read back, or from the reference).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SurfaceSampleData {
    /// [S, 3]
    pub points: Vec<[f32; 3]>,
    /// [S, 3]
    pub normals: Vec<[f32; 3]>,
    /// [S, 2]
    pub uvs: Vec<[f32; 2]>,
    /// [S]
    pub triangle_ids: Vec<u32>,
    /// [S, 3]
    pub barycentrics: Vec<[f32; 3]>,
}

/// Records the forward: `count` area-weighted samples of `surface` drawn with `seed`.
pub fn sample_surface(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    surface: &GpuSurface,
    count: u32,
    seed: u32,
) -> Result<SurfaceSamples, GpuError> {
    validate_count(surface.triangle_count as usize, surface.total_area, count)?;
    let s = count as u64;
    gpu.check_storage_size("sample points [S, 3] f32", s * 12)?;
    gpu.check_storage_size("sample normals [S, 3] f32", s * 12)?;
    gpu.check_storage_size("sample uvs [S, 2] f32", s * 8)?;
    gpu.check_storage_size("sample triangle ids [S] u32", s * 4)?;
    gpu.check_storage_size("sample barycentrics [S, 3] f32", s * 12)?;
    let samples = SurfaceSamples {
        count,
        points: gpu.storage_zeroed("sample points", s * 12)?,
        normals: gpu.storage_zeroed("sample normals", s * 12)?,
        uvs: gpu.storage_zeroed("sample uvs", s * 8)?,
        triangle_ids: gpu.storage_zeroed("sample triangle ids", s * 4)?,
        barycentrics: gpu.storage_zeroed("sample barycentrics", s * 12)?,
    };
    let params = gpu.uniform(
        "sample params",
        &SampleParams::new(
            surface.vertex_count,
            surface.triangle_count,
            count,
            seed,
            surface.total_area,
        ),
    );
    gpu.dispatch(
        encoder,
        &SAMPLE_SURFACE_KERNEL,
        "sample_surface_forward",
        &[
            &params,
            &surface.positions,
            &surface.triangles,
            &surface.area_cdf,
            &samples.points,
            &samples.triangle_ids,
            &samples.barycentrics,
        ],
        count,
    );
    gpu.dispatch(
        encoder,
        &SAMPLE_SURFACE_KERNEL,
        "sample_surface_forward_attributes",
        &[
            &params,
            &surface.positions,
            &surface.triangles,
            &surface.normals,
            &surface.uvs,
            &samples.triangle_ids,
            &samples.barycentrics,
            &samples.normals,
            &samples.uvs,
        ],
        count,
    );
    Ok(samples)
}

/// Records the backward: adds to `d_positions` ([N, 3] f32) the gradient of the loss with
/// respect to the vertex positions, given `d_points` ([S, 3] f32) for the points of `samples`.
/// Exact and order-independent (64-bit fixed point, see the WGSL); if any |b * d_point|
/// reaches `max_contribution(S)` or is NaN / Inf, every d_positions element becomes NaN.
pub fn sample_surface_backward(
    gpu: &Gpu,
    encoder: &mut wgpu::CommandEncoder,
    surface: &GpuSurface,
    samples: &SurfaceSamples,
    d_points: &wgpu::Buffer,
    d_positions: &wgpu::Buffer,
) -> Result<(), GpuError> {
    let n = surface.vertex_count as u64;
    let s = samples.count as u64;
    if d_points.size() < s * 12 {
        return Err(GpuError::Limit(format!(
            "d_points holds {} bytes, [S, 3] f32 for S = {s} needs {}",
            d_points.size(),
            s * 12
        )));
    }
    if d_positions.size() < n * 12 {
        return Err(GpuError::Limit(format!(
            "d_positions holds {} bytes, [N, 3] f32 for N = {n} needs {}",
            d_positions.size(),
            n * 12
        )));
    }
    let accumulator_bytes = n * 24 + 4;
    gpu.check_storage_size("gradient accumulator [N, 3, 2] u32", accumulator_bytes)?;
    let accumulator = gpu.storage_zeroed("gradient accumulator", accumulator_bytes)?;
    let params = gpu.uniform(
        "sample params",
        &SampleParams::new(
            surface.vertex_count,
            surface.triangle_count,
            samples.count,
            0,
            surface.total_area,
        ),
    );
    gpu.dispatch(
        encoder,
        &SAMPLE_SURFACE_KERNEL,
        "sample_surface_backward",
        &[
            &params,
            &surface.triangles,
            &samples.triangle_ids,
            &samples.barycentrics,
            d_points,
            &accumulator,
        ],
        samples.count,
    );
    let elements = u32::try_from(n * 3)
        .map_err(|_| GpuError::Limit(format!("{n} vertices are too many for one dispatch")))?;
    gpu.dispatch(
        encoder,
        &SAMPLE_SURFACE_KERNEL,
        "sample_surface_backward_finalize",
        &[&params, &accumulator, d_positions],
        elements,
    );
    Ok(())
}

/// Reads the forward's outputs back, trimmed to S (buffers of S = 0 hold one padding element).
pub async fn read_samples(gpu: &Gpu, samples: &SurfaceSamples) -> Result<SurfaceSampleData, GpuError> {
    let s = samples.count as usize;
    let mut points: Vec<[f32; 3]> = gpu.read(&samples.points).await?;
    let mut normals: Vec<[f32; 3]> = gpu.read(&samples.normals).await?;
    let mut uvs: Vec<[f32; 2]> = gpu.read(&samples.uvs).await?;
    let mut triangle_ids: Vec<u32> = gpu.read(&samples.triangle_ids).await?;
    let mut barycentrics: Vec<[f32; 3]> = gpu.read(&samples.barycentrics).await?;
    points.truncate(s);
    normals.truncate(s);
    uvs.truncate(s);
    triangle_ids.truncate(s);
    barycentrics.truncate(s);
    Ok(SurfaceSampleData {
        points,
        normals,
        uvs,
        triangle_ids,
        barycentrics,
    })
}

/// Uploads `mesh`, samples `count` points with `seed` and reads them back.
pub async fn sample_mesh(
    gpu: &Gpu,
    mesh: &Mesh,
    count: u32,
    seed: u32,
) -> Result<SurfaceSampleData, GpuError> {
    let surface = GpuSurface::upload(gpu, mesh)?;
    let mut encoder = gpu.encoder();
    let samples = sample_surface(gpu, &mut encoder, &surface, count, seed)?;
    gpu.submit(encoder);
    let data = read_samples(gpu, &samples).await?;
    gpu.take_errors()?;
    Ok(data)
}

/// Native convenience: blocks on `sample_mesh`.
#[cfg(not(target_arch = "wasm32"))]
pub fn sample_mesh_blocking(
    gpu: &Gpu,
    mesh: &Mesh,
    count: u32,
    seed: u32,
) -> Result<SurfaceSampleData, GpuError> {
    pollster::block_on(sample_mesh(gpu, mesh, count, seed))
}

/// A flat `cols x rows` grid of quads split into triangles (2 per quad), normals +z, UVs over
/// [0, 1]^2: a predictable mesh for benchmarks and tests.
pub fn grid_mesh(cols: u32, rows: u32) -> Mesh {
    let mut mesh = Mesh::default();
    for y in 0..=rows {
        for x in 0..=cols {
            let u = x as f32 / cols.max(1) as f32;
            let v = y as f32 / rows.max(1) as f32;
            mesh.positions.push([u, v, 0.0]);
            mesh.normals.push([0.0, 0.0, 1.0]);
            mesh.uvs.push([u, v]);
        }
    }
    let stride = cols + 1;
    for y in 0..rows {
        for x in 0..cols {
            let i = y * stride + x;
            mesh.triangles.push([i, i + 1, i + stride]);
            mesh.triangles.push([i + 1, i + stride + 1, i + stride]);
        }
    }
    mesh.has_uvs = true;
    mesh.weld();
    mesh
}

/// Times the forward and backward on a 100,000-triangle grid for 16,384 and 1,048,576 samples
/// (and the reference forward for comparison). Compile and first-run time is excluded and
/// reported as its own figure; each figure is the median of 5 runs, in milliseconds, from
/// recording to the queue going idle, so the forward includes allocating its output buffers
/// and the backward its accumulator, as every caller pays them.
#[cfg(not(target_arch = "wasm32"))]
pub fn bench_sample_surface(gpu: &Gpu) -> Result<Vec<(String, f64)>, GpuError> {
    use std::time::Instant;

    fn wait(gpu: &Gpu) -> Result<(), GpuError> {
        gpu.device
            .poll(wgpu::PollType::Wait {
                submission_index: None,
                timeout: None,
            })
            .map_err(|e| GpuError::Failed(e.to_string()))?;
        Ok(())
    }

    fn median(mut v: Vec<f64>) -> f64 {
        v.sort_by(|a, b| a.total_cmp(b));
        v[v.len() / 2]
    }

    const RUNS: usize = 5;
    let mesh = grid_mesh(250, 200);
    let surface = GpuSurface::upload(gpu, &mesh)?;
    let mut figures = Vec::new();

    let start = Instant::now();
    let mut encoder = gpu.encoder();
    let warm = sample_surface(gpu, &mut encoder, &surface, 64, 1)?;
    let d_warm = gpu.storage_zeroed("bench d_points", 64 * 12)?;
    let d_positions = gpu.storage_zeroed("bench d_positions", surface.vertex_count as u64 * 12)?;
    sample_surface_backward(gpu, &mut encoder, &surface, &warm, &d_warm, &d_positions)?;
    gpu.submit(encoder);
    wait(gpu)?;
    figures.push((
        "sample_surface warm-up (compile + first run) ms".to_string(),
        start.elapsed().as_secs_f64() * 1e3,
    ));

    for count in [16_384u32, 1 << 20] {
        let label = format!("{}k tris x {} samples", mesh.triangle_count() / 1000, count);
        let mut forward = Vec::new();
        let mut samples = None;
        for run in 0..RUNS {
            let start = Instant::now();
            let mut encoder = gpu.encoder();
            let s = sample_surface(gpu, &mut encoder, &surface, count, run as u32)?;
            gpu.submit(encoder);
            wait(gpu)?;
            forward.push(start.elapsed().as_secs_f64() * 1e3);
            samples = Some(s);
        }
        let Some(samples) = samples else {
            continue;
        };
        figures.push((format!("sample_surface_forward {label} ms"), median(forward)));

        let d: Vec<[f32; 3]> = (0..count).map(|i| [1e-3, -2e-3, (i % 7) as f32 * 1e-4]).collect();
        let d_points = gpu.storage("bench d_points", &d)?;
        let mut backward = Vec::new();
        for _ in 0..RUNS {
            let start = Instant::now();
            let mut encoder = gpu.encoder();
            sample_surface_backward(gpu, &mut encoder, &surface, &samples, &d_points, &d_positions)?;
            gpu.submit(encoder);
            wait(gpu)?;
            backward.push(start.elapsed().as_secs_f64() * 1e3);
        }
        figures.push((format!("sample_surface_backward {label} ms"), median(backward)));

        let mut reference = Vec::new();
        for run in 0..3 {
            let start = Instant::now();
            let data = crate::reference::sample::sample_surface(&mesh, count, run)?;
            std::hint::black_box(&data);
            reference.push(start.elapsed().as_secs_f64() * 1e3);
        }
        figures.push((
            format!("reference sample_surface (1 CPU thread) {label} ms"),
            median(reference),
        ));
    }
    gpu.take_errors()?;
    Ok(figures)
}
