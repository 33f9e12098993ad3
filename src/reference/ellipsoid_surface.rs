//! CPU reference of `geometry::ellipsoid_surface`, in the GPU's summation order.

use crate::geometry::fixed_point::check_len;
use crate::geometry::skinning::ELLIPSOID_STRIDE;
use crate::gpu::GpuError;
use crate::reference::skinning::{frame, quat_rotation_backward};
use glam::{Mat3, Vec3};

/// Reference of `geometry::ellipsoid_surface::ellipsoid_surface_forward`: (points [K M, 3],
/// labels [K M]).
pub fn ellipsoid_surface_forward(ellipsoids: &[f32], sphere: &[[f32; 3]]) -> (Vec<[f32; 3]>, Vec<u32>) {
    let mut points = Vec::new();
    let mut labels = Vec::new();
    for (k, e) in ellipsoids.chunks_exact(ELLIPSOID_STRIDE).enumerate() {
        let f = frame(e);
        let s = f.log_scale.exp();
        for u in sphere {
            points.push((f.centre + f.rotation * (s * Vec3::from(*u))).into());
            labels.push(k as u32);
        }
    }
    (points, labels)
}

/// Reference of `geometry::ellipsoid_surface::ellipsoid_surface_backward`: adds to
/// `d_ellipsoids` [K, 10].
pub fn ellipsoid_surface_backward(
    ellipsoids: &[f32],
    sphere: &[[f32; 3]],
    d_points: &[[f32; 3]],
    d_ellipsoids: &mut [f32],
) -> Result<(), GpuError> {
    let k = ellipsoids.len() / ELLIPSOID_STRIDE;
    check_len("d_points [K M, 3]", d_points.len(), k * sphere.len())?;
    check_len("d_ellipsoids [K, 10]", d_ellipsoids.len(), ellipsoids.len())?;
    for (i, e) in ellipsoids.chunks_exact(ELLIPSOID_STRIDE).enumerate() {
        let f = frame(e);
        let s = f.log_scale.exp();
        let mut d_centre = Vec3::ZERO;
        let mut cols = [Vec3::ZERO; 3];
        let mut d_log_scale = Vec3::ZERO;
        for (m, u) in sphere.iter().enumerate() {
            let g = Vec3::from(d_points[i * sphere.len() + m]);
            let v = s * Vec3::from(*u);
            d_centre += g;
            for a in 0..3 {
                cols[a] += v[a] * g;
            }
            d_log_scale += v * (f.rotation.transpose() * g);
        }
        let dq = quat_rotation_backward(
            [e[3], e[4], e[5], e[6]],
            Mat3::from_cols(cols[0], cols[1], cols[2]),
        );
        let out = &mut d_ellipsoids[i * ELLIPSOID_STRIDE..(i + 1) * ELLIPSOID_STRIDE];
        for c in 0..3 {
            out[c] += d_centre[c];
            out[7 + c] += d_log_scale[c];
        }
        for c in 0..4 {
            out[3 + c] += dq[c];
        }
    }
    Ok(())
}
