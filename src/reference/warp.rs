//! CPU reference of `geometry::warp`: the same formulas in f32; the affine gradients summed in
//! the GPU's 64-bit fixed point.

use crate::geometry::fixed_point::{check_len, fixed_to_f32, max_contribution, to_fixed};
use crate::geometry::warp::AFFINE_STRIDE;
use crate::gpu::GpuError;
use glam::{Vec3, Vec4};

/// Warped points and normals, [P, 3] each.
pub type WarpedPoints = (Vec<[f32; 3]>, Vec<[f32; 3]>);

fn parts(affines: &[f32], points: usize, weights: usize) -> Result<usize, GpuError> {
    let k = affines.len() / AFFINE_STRIDE;
    if k == 0 || !affines.len().is_multiple_of(AFFINE_STRIDE) {
        return Err(GpuError::Limit(format!(
            "affines hold {} floats: need a positive multiple of {AFFINE_STRIDE}",
            affines.len()
        )));
    }
    check_len("weights [P, K]", weights, points * k)?;
    Ok(k)
}

fn row(affines: &[f32], k: usize, r: usize) -> Vec4 {
    Vec4::from_slice(&affines[AFFINE_STRIDE * k + 4 * r..AFFINE_STRIDE * k + 4 * r + 4])
}

/// Reference of `geometry::warp::warp_forward`: (warped points [P, 3], warped normals [P, 3]).
pub fn warp_forward(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    weights: &[f32],
    affines: &[f32],
) -> Result<WarpedPoints, GpuError> {
    let k = parts(affines, points.len(), weights.len())?;
    check_len("normals [P, 3]", normals.len(), points.len())?;
    let mut out_p = Vec::with_capacity(points.len());
    let mut out_n = Vec::with_capacity(points.len());
    for (p, (x, n)) in points.iter().zip(normals).enumerate() {
        let h = Vec3::from(*x).extend(1.0);
        let mut rows = [Vec4::ZERO; 3];
        for i in 0..k {
            let w = weights[p * k + i];
            for (r, row_sum) in rows.iter_mut().enumerate() {
                *row_sum += w * row(affines, i, r);
            }
        }
        let (l0, l1, l2) = (rows[0].truncate(), rows[1].truncate(), rows[2].truncate());
        let (c0, c1, c2) = (l1.cross(l2), l2.cross(l0), l0.cross(l1));
        let det = l0.dot(c0);
        let n = Vec3::from(*n);
        let mut m = n.x * c0 + n.y * c1 + n.z * c2;
        if det < 0.0 {
            m = -m;
        }
        let len2 = m.dot(m);
        let unit = if len2 > 0.0 { m / len2.sqrt() } else { Vec3::ZERO };
        out_p.push([rows[0].dot(h), rows[1].dot(h), rows[2].dot(h)]);
        out_n.push(unit.into());
    }
    Ok((out_p, out_n))
}

/// Reference of `geometry::warp::warp_backward`: adds to `d_weights` [P, K] and `d_affines`
/// [K, 12].
pub fn warp_backward(
    points: &[[f32; 3]],
    weights: &[f32],
    affines: &[f32],
    d_warped: &[[f32; 3]],
    d_weights: &mut [f32],
    d_affines: &mut [f32],
) -> Result<(), GpuError> {
    let k = parts(affines, points.len(), weights.len())?;
    check_len("d_warped [P, 3]", d_warped.len(), points.len())?;
    check_len("d_weights [P, K]", d_weights.len(), weights.len())?;
    check_len("d_affines [K, 12]", d_affines.len(), affines.len())?;
    let limit = max_contribution(points.len() as u32);
    let mut acc = vec![0i64; affines.len()];
    let mut overflow = false;
    for (p, (x, g)) in points.iter().zip(d_warped).enumerate() {
        let h = Vec3::from(*x).extend(1.0);
        let g = Vec3::from(*g);
        for i in 0..k {
            let moved = Vec3::new(
                row(affines, i, 0).dot(h),
                row(affines, i, 1).dot(h),
                row(affines, i, 2).dot(h),
            );
            d_weights[p * k + i] += g.dot(moved);
            let w = weights[p * k + i];
            if w == 0.0 {
                continue;
            }
            for r in 0..3 {
                for c in 0..4 {
                    let v = w * g[r] * h[c];
                    // Negated so NaN counts as overflow, as the GPU's integer compare of the bits does.
                    #[allow(clippy::neg_cmp_op_on_partial_ord)]
                    if !(v.abs() < limit) {
                        overflow = true;
                    } else {
                        let slot = &mut acc[AFFINE_STRIDE * i + 4 * r + c];
                        *slot = slot.wrapping_add(to_fixed(v));
                    }
                }
            }
        }
    }
    for (d, a) in d_affines.iter_mut().zip(&acc) {
        *d = if overflow { f32::NAN } else { *d + fixed_to_f32(*a) };
    }
    Ok(())
}
