//! CPU reference of `geometry::sample`: the same RNG, CDF and search as the WGSL, so triangle
//! ids match the GPU exactly, and the same 64-bit fixed-point accumulation in the backward, so
//! gradients match bit for bit given the same barycentrics.

use crate::geometry::sample::{area_cdf, max_contribution, validate_count, validate_mesh, SurfaceSampleData};
use crate::gpu::GpuError;
use crate::mesh::Mesh;
use glam::{Vec2, Vec3};

/// PCG hash (Jarzynski and Olano 2020), as `pcg_hash` in the WGSL.
pub fn pcg_hash(v: u32) -> u32 {
    let state = v.wrapping_mul(747796405).wrapping_add(2891336453);
    let word = ((state >> ((state >> 28) + 4)) ^ state).wrapping_mul(277803737);
    (word >> 22) ^ word
}

/// Uniform in [0, 1) with 24 bits, as `rand` in the WGSL.
pub fn rand(seed: u32, s: u32, k: u32) -> f32 {
    let h = pcg_hash(pcg_hash(pcg_hash(seed) ^ s).wrapping_add(k));
    (h >> 8) as f32 * (1.0 / 16777216.0)
}

/// First t with `cdf[t] > target` or `cdf[t] >= total`, as `pick_triangle` in the WGSL.
pub fn pick_triangle(cdf: &[f32], target: f32, total: f32) -> u32 {
    cdf.partition_point(|&c| !(c > target || c >= total))
        .min(cdf.len().saturating_sub(1)) as u32
}

/// Points at fixed triangle ids and barycentrics: [S, 3]. The forward's position formula.
pub fn surface_points(
    positions: &[[f32; 3]],
    triangles: &[[u32; 3]],
    triangle_ids: &[u32],
    barycentrics: &[[f32; 3]],
) -> Vec<[f32; 3]> {
    triangle_ids
        .iter()
        .zip(barycentrics)
        .map(|(&t, b)| {
            let [p0, p1, p2] = triangles[t as usize].map(|i| Vec3::from(positions[i as usize]));
            (b[0] * p0 + b[1] * p1 + b[2] * p2).into()
        })
        .collect()
}

/// Reference of `geometry::sample::sample_surface`: `count` area-weighted samples with `seed`.
pub fn sample_surface(mesh: &Mesh, count: u32, seed: u32) -> Result<SurfaceSampleData, GpuError> {
    validate_mesh(mesh)?;
    let cdf = area_cdf(&mesh.positions, &mesh.triangles);
    let total = cdf.last().copied().unwrap_or(0.0);
    validate_count(mesh.triangles.len(), total, count)?;
    let mut out = SurfaceSampleData::default();
    for s in 0..count {
        let t = pick_triangle(&cdf, rand(seed, s, 0) * total, total);
        let r = rand(seed, s, 1).sqrt();
        let u2 = rand(seed, s, 2);
        out.triangle_ids.push(t);
        out.barycentrics.push([1.0 - r, r * (1.0 - u2), r * u2]);
    }
    out.points = surface_points(
        &mesh.positions,
        &mesh.triangles,
        &out.triangle_ids,
        &out.barycentrics,
    );
    for (&t, b) in out.triangle_ids.iter().zip(&out.barycentrics) {
        let tri = mesh.triangles[t as usize];
        let [n0, n1, n2] = tri.map(|i| Vec3::from(mesh.normals[i as usize]));
        let mut n = b[0] * n0 + b[1] * n1 + b[2] * n2;
        // Same threshold as DEGENERATE_NORMAL_SQ in the WGSL.
        if !(n.dot(n) > 1e-12) {
            let [p0, p1, p2] = tri.map(|i| Vec3::from(mesh.positions[i as usize]));
            n = (p1 - p0).cross(p2 - p0);
        }
        out.normals.push(n.normalize().into());
        let [u0, u1, u2] = tri.map(|i| Vec2::from(mesh.uvs[i as usize]));
        out.uvs.push((b[0] * u0 + b[1] * u1 + b[2] * u2).into());
    }
    Ok(out)
}

/// `x` in 2^-40 units, truncated toward zero, as `to_fixed` in the WGSL (which works on the
/// bits; for |x| < 2^23 the two agree exactly, since the f64 product is exact).
pub fn to_fixed(x: f32) -> i64 {
    (x as f64 * (1u64 << crate::geometry::sample::FIXED_POINT_BITS) as f64).trunc() as i64
}

/// Reference of `geometry::sample::sample_surface_backward`: adds to `d_positions` [N, 3] the
/// gradient given `d_points` [S, 3], through the same 64-bit fixed point as the GPU.
pub fn sample_surface_backward(
    mesh: &Mesh,
    samples: &SurfaceSampleData,
    d_points: &[[f32; 3]],
    d_positions: &mut [[f32; 3]],
) -> Result<(), GpuError> {
    let s = samples.triangle_ids.len();
    if d_points.len() != s || samples.barycentrics.len() != s || d_positions.len() != mesh.positions.len() {
        return Err(GpuError::Limit(format!(
            "backward shapes disagree: {s} samples, {} d_points, {} barycentrics, {} d_positions for {} vertices",
            d_points.len(),
            samples.barycentrics.len(),
            d_positions.len(),
            mesh.positions.len()
        )));
    }
    let limit = max_contribution(s as u32);
    let mut accumulator = vec![[0i64; 3]; mesh.positions.len()];
    let mut overflow = false;
    for ((&t, b), g) in samples
        .triangle_ids
        .iter()
        .zip(&samples.barycentrics)
        .zip(d_points)
    {
        let tri = mesh
            .triangles
            .get(t as usize)
            .ok_or_else(|| GpuError::Limit(format!("sample triangle id {t} out of range")))?;
        for k in 0..3 {
            for c in 0..3 {
                let x = b[k] * g[c];
                if !(x.abs() < limit) {
                    overflow = true;
                    continue;
                }
                let slot = &mut accumulator[tri[k] as usize][c];
                *slot = slot.wrapping_add(to_fixed(x));
            }
        }
    }
    for (d, acc) in d_positions.iter_mut().zip(&accumulator) {
        for c in 0..3 {
            // Nearest f32 (ties to even), then an exact power-of-two scale: the GPU's
            // fixed_to_f32.
            let value = acc[c] as f32 * (1.0 / (1u64 << crate::geometry::sample::FIXED_POINT_BITS) as f32);
            d[c] = if overflow { f32::NAN } else { d[c] + value };
        }
    }
    Ok(())
}
