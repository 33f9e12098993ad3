//! CPU reference of `geometry::skinning`: the same formulas in f32, and the backward's
//! per-point contributions summed in the same 64-bit fixed point as the GPU.

use crate::geometry::fixed_point::{check_len, fixed_to_f32, max_contribution, to_fixed};
use crate::geometry::skinning::{validate_parts, ELLIPSOID_STRIDE};
use crate::gpu::GpuError;
use glam::{Mat3, Vec3, Vec4};

/// R(q / |q|) for q = (w, x, y, z); column a is the ellipsoid's axis a.
pub fn quat_rotation(q: [f32; 4]) -> Mat3 {
    let q = Vec4::from(q) / Vec4::from(q).length();
    let (w, x, y, z) = (q.x, q.y, q.z, q.w);
    Mat3::from_cols(
        Vec3::new(
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y + w * z),
            2.0 * (x * z - w * y),
        ),
        Vec3::new(
            2.0 * (x * y - w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z + w * x),
        ),
        Vec3::new(
            2.0 * (x * z + w * y),
            2.0 * (y * z - w * x),
            1.0 - 2.0 * (x * x + y * y),
        ),
    )
}

/// dL/dq from g = dL/dR (column a of g holds dL/dR_ia), as `quat_rotation_backward`.
pub fn quat_rotation_backward(q_raw: [f32; 4], g: Mat3) -> [f32; 4] {
    let n = Vec4::from(q_raw).length();
    let q = Vec4::from(q_raw) / n;
    let (w, x, y, z) = (q.x, q.y, q.z, q.w);
    let e = |i: usize, j: usize| g.col(j)[i];
    let (g00, g01, g02) = (e(0, 0), e(0, 1), e(0, 2));
    let (g10, g11, g12) = (e(1, 0), e(1, 1), e(1, 2));
    let (g20, g21, g22) = (e(2, 0), e(2, 1), e(2, 2));
    let dw = 2.0 * z * (g10 - g01) + 2.0 * y * (g02 - g20) + 2.0 * x * (g21 - g12);
    let dx = 2.0 * y * (g01 + g10) + 2.0 * z * (g02 + g20) - 4.0 * x * (g11 + g22) + 2.0 * w * (g21 - g12);
    let dy = -4.0 * y * (g00 + g22) + 2.0 * x * (g01 + g10) + 2.0 * w * (g02 - g20) + 2.0 * z * (g12 + g21);
    let dz = -4.0 * z * (g00 + g11) + 2.0 * w * (g10 - g01) + 2.0 * x * (g02 + g20) + 2.0 * y * (g12 + g21);
    let dq = Vec4::new(dw, dx, dy, dz);
    ((dq - q * q.dot(dq)) / n).into()
}

/// One part's frame: centre, rotation, log-scales.
pub struct Frame {
    pub centre: Vec3,
    pub rotation: Mat3,
    pub log_scale: Vec3,
}

pub fn frame(e: &[f32]) -> Frame {
    Frame {
        centre: Vec3::new(e[0], e[1], e[2]),
        rotation: quat_rotation([e[3], e[4], e[5], e[6]]),
        log_scale: Vec3::new(e[7], e[8], e[9]),
    }
}

fn local_coords(f: &Frame, p: Vec3) -> Vec3 {
    (-f.log_scale).exp() * (f.rotation.transpose() * (p - f.centre))
}

fn validate(points: usize, ellipsoids: &[f32], lambda: f32) -> Result<u32, GpuError> {
    if !ellipsoids.len().is_multiple_of(ELLIPSOID_STRIDE) {
        return Err(GpuError::Limit(format!(
            "ellipsoids hold {} floats, not a multiple of {ELLIPSOID_STRIDE}",
            ellipsoids.len()
        )));
    }
    let k = (ellipsoids.len() / ELLIPSOID_STRIDE) as u32;
    validate_parts(k, lambda)?;
    crate::geometry::fixed_point::count_u32("points", points)?;
    Ok(k)
}

/// Reference of `geometry::skinning::skinning_forward`: (weights [P, K], labels [P]).
pub fn skinning_forward(
    points: &[[f32; 3]],
    ellipsoids: &[f32],
    lambda: f32,
) -> Result<(Vec<f32>, Vec<u32>), GpuError> {
    let k = validate(points.len(), ellipsoids, lambda)? as usize;
    let frames: Vec<Frame> = ellipsoids.chunks(ELLIPSOID_STRIDE).map(frame).collect();
    let mut weights = Vec::with_capacity(points.len() * k);
    let mut labels = Vec::with_capacity(points.len());
    for p in points {
        let x = Vec3::from(*p);
        let logits: Vec<f32> = frames
            .iter()
            .map(|f| {
                let u = local_coords(f, x);
                -u.dot(u) / (2.0 * lambda) - f.log_scale.element_sum()
            })
            .collect();
        let mut best = -3.0e38f32;
        let mut label = 0;
        for (i, &l) in logits.iter().enumerate() {
            if l > best {
                best = l;
                label = i as u32;
            }
        }
        let e: Vec<f32> = logits.iter().map(|l| (l - best).exp()).collect();
        let total: f32 = e.iter().sum();
        weights.extend(e.iter().map(|v| v / total));
        labels.push(label);
    }
    Ok((weights, labels))
}

/// Reference of `geometry::skinning::skinning_backward`: adds to `d_ellipsoids` [K, 10].
pub fn skinning_backward(
    points: &[[f32; 3]],
    ellipsoids: &[f32],
    lambda: f32,
    weights: &[f32],
    d_weights: &[f32],
    d_ellipsoids: &mut [f32],
) -> Result<(), GpuError> {
    let k = validate(points.len(), ellipsoids, lambda)? as usize;
    check_len("weights [P, K]", weights.len(), points.len() * k)?;
    check_len("d_weights [P, K]", d_weights.len(), points.len() * k)?;
    check_len("d_ellipsoids [K, 10]", d_ellipsoids.len(), ellipsoids.len())?;
    let frames: Vec<Frame> = ellipsoids.chunks(ELLIPSOID_STRIDE).map(frame).collect();
    let limit = max_contribution(points.len() as u32);
    let mut acc = vec![[0i64; 15]; k];
    let mut overflow = false;
    let mut add = |slot: &mut i64, x: f32| {
        // Negated so NaN counts as overflow, as the GPU's integer compare of the bits does.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        if !(x.abs() < limit) {
            overflow = true;
        } else {
            *slot = slot.wrapping_add(to_fixed(x));
        }
    };
    let inv_lambda = 1.0 / lambda;
    for (p, x) in points.iter().enumerate() {
        let x = Vec3::from(*x);
        let w = &weights[p * k..(p + 1) * k];
        let dw = &d_weights[p * k..(p + 1) * k];
        let mean: f32 = w.iter().zip(dw).map(|(a, b)| a * b).sum();
        for (i, f) in frames.iter().enumerate() {
            let dl = w[i] * (dw[i] - mean);
            if dl == 0.0 {
                continue;
            }
            let d = x - f.centre;
            let inv_scale = (-f.log_scale).exp();
            let u = inv_scale * (f.rotation.transpose() * d);
            let d_centre = dl * inv_lambda * (f.rotation * (inv_scale * u));
            let a_coef = -dl * inv_lambda * inv_scale * u;
            let d_log_scale = dl * (u * u * inv_lambda - Vec3::ONE);
            let slots = &mut acc[i];
            for c in 0..3 {
                add(&mut slots[c], d_centre[c]);
                add(&mut slots[12 + c], d_log_scale[c]);
                for j in 0..3 {
                    add(&mut slots[3 + 3 * c + j], a_coef[c] * d[j]);
                }
            }
        }
    }
    for (i, slots) in acc.iter().enumerate() {
        let out = &mut d_ellipsoids[i * ELLIPSOID_STRIDE..(i + 1) * ELLIPSOID_STRIDE];
        if overflow {
            out.fill(f32::NAN);
            continue;
        }
        let g = Mat3::from_cols(
            Vec3::new(
                fixed_to_f32(slots[3]),
                fixed_to_f32(slots[4]),
                fixed_to_f32(slots[5]),
            ),
            Vec3::new(
                fixed_to_f32(slots[6]),
                fixed_to_f32(slots[7]),
                fixed_to_f32(slots[8]),
            ),
            Vec3::new(
                fixed_to_f32(slots[9]),
                fixed_to_f32(slots[10]),
                fixed_to_f32(slots[11]),
            ),
        );
        let e = &ellipsoids[i * ELLIPSOID_STRIDE..(i + 1) * ELLIPSOID_STRIDE];
        let dq = quat_rotation_backward([e[3], e[4], e[5], e[6]], g);
        for c in 0..3 {
            out[c] += fixed_to_f32(slots[c]);
            out[7 + c] += fixed_to_f32(slots[12 + c]);
        }
        for c in 0..4 {
            out[3 + c] += dq[c];
        }
    }
    Ok(())
}
