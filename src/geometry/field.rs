//! The geometric stage's warp as a field that can be evaluated anywhere, on the CPU: where a
//! point goes and the local Jacobian there. Export uses it for what is not a vertex of the
//! mesh: joint origins and animation pivots (moved by the field), inverse bind matrices, and
//! morph-target deltas (mapped by the Jacobian).
//!
//! Fit mode keeps its part field (ellipsoids and affines, `Parts`): phi(p) = sum_k w_k(p) A_k
//! [p; 1], the same formula as `geometry::warp` and `reference::warp`. Where a stage gives only
//! the warped vertices (network mode), `Samples` interpolates their displacements instead.

use crate::geometry::fit::Normalization;
use crate::geometry::skinning::{ELLIPSOID_STRIDE, LAMBDA};
use crate::geometry::warp::AFFINE_STRIDE;
use crate::mesh::Mesh;
use glam::{DMat3, DVec3, Mat3, Vec3};

/// Neighbours `Samples` blends (inverse-distance weighted).
const SAMPLE_NEIGHBOURS: usize = 8;

#[derive(Clone, Debug, PartialEq)]
pub enum WarpField {
    /// The part field in the source's normalized frame (`norm`): [K, 10] ellipsoids (the
    /// skinning weights, lambda = `LAMBDA`) and [K, 12] affines.
    Parts {
        norm: Normalization,
        ellipsoids: Vec<f32>,
        affines: Vec<f32>,
    },
    /// Vertex positions before and after the warp: a point moves as its nearest vertices do
    /// (inverse-distance weighted), and the Jacobian is the identity plus the least-squares
    /// gradient of their displacements.
    Samples {
        before: Vec<[f32; 3]>,
        after: Vec<[f32; 3]>,
    },
}

impl WarpField {
    /// The field of a warp known only by its result: `source` and `warped` with the same
    /// vertices.
    pub fn from_meshes(source: &Mesh, warped: &Mesh) -> Option<WarpField> {
        (source.positions.len() == warped.positions.len() && !source.positions.is_empty()).then(|| {
            WarpField::Samples {
                before: source.positions.clone(),
                after: warped.positions.clone(),
            }
        })
    }

    /// phi(p) and d phi / d p at `p` (world space of the flattened mesh).
    pub fn eval(&self, p: Vec3) -> (Vec3, Mat3) {
        match self {
            WarpField::Parts {
                norm,
                ellipsoids,
                affines,
            } => {
                let x = Vec3::from(norm.apply(p.into()));
                let (y, j) = parts_eval(ellipsoids, affines, x.as_dvec3());
                // The normalization is a uniform scale and a shift: it cancels in the Jacobian.
                (Vec3::from(norm.invert(y.as_vec3().into())), j.as_mat3())
            }
            WarpField::Samples { before, after } => samples_eval(before, after, p),
        }
    }
}

/// phi(x) and its Jacobian for the part field at a normalized point `x` (f64 throughout: the
/// Jacobian includes the weights' gradient, w_k (grad l_k - sum_j w_j grad l_j)).
fn parts_eval(ellipsoids: &[f32], affines: &[f32], x: DVec3) -> (DVec3, DMat3) {
    let k = (ellipsoids.len() / ELLIPSOID_STRIDE).min(affines.len() / AFFINE_STRIDE);
    if k == 0 {
        return (x, DMat3::IDENTITY);
    }
    let lambda = LAMBDA as f64;
    let mut logits = Vec::with_capacity(k);
    let mut grads = Vec::with_capacity(k);
    for e in ellipsoids.chunks_exact(ELLIPSOID_STRIDE).take(k) {
        let f = crate::reference::skinning::frame(e);
        let r = f.rotation.as_dmat3();
        let inv_s = (-f.log_scale.as_dvec3()).exp();
        let u = inv_s * (r.transpose() * (x - f.centre.as_dvec3()));
        logits.push(-u.dot(u) / (2.0 * lambda) - f.log_scale.as_dvec3().element_sum());
        grads.push(-(r * (inv_s * u)) / lambda);
    }
    let best = logits.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let e: Vec<f64> = logits.iter().map(|l| (l - best).exp()).collect();
    let total: f64 = e.iter().sum();
    let w: Vec<f64> = e.iter().map(|v| v / total).collect();
    let mean_grad = grads
        .iter()
        .zip(&w)
        .fold(DVec3::ZERO, |acc, (g, wk)| acc + *g * *wk);
    let (mut y, mut jac) = (DVec3::ZERO, DMat3::ZERO);
    for (i, a) in affines.chunks_exact(AFFINE_STRIDE).take(k).enumerate() {
        let a: Vec<f64> = a.iter().map(|&v| v as f64).collect();
        let l = DMat3::from_cols(
            DVec3::new(a[0], a[4], a[8]),
            DVec3::new(a[1], a[5], a[9]),
            DVec3::new(a[2], a[6], a[10]),
        );
        let ax = l * x + DVec3::new(a[3], a[7], a[11]);
        y += ax * w[i];
        let dw = (grads[i] - mean_grad) * w[i];
        // w_i L_i + (A_i x) dw_i^T
        jac += l * w[i] + DMat3::from_cols(ax * dw.x, ax * dw.y, ax * dw.z);
    }
    (y, jac)
}

fn samples_eval(before: &[[f32; 3]], after: &[[f32; 3]], p: Vec3) -> (Vec3, Mat3) {
    // The nearest few by brute force: this runs for a handful of joints and pivots.
    let mut near: Vec<(f32, usize)> = Vec::with_capacity(SAMPLE_NEIGHBOURS + 1);
    for (i, q) in before.iter().enumerate() {
        let d = Vec3::from(*q).distance_squared(p);
        if near.len() < SAMPLE_NEIGHBOURS || d < near[near.len() - 1].0 {
            let at = near.partition_point(|x| x.0 <= d);
            near.insert(at, (d, i));
            near.truncate(SAMPLE_NEIGHBOURS);
        }
    }
    let (mut sum, mut weight, mut centre) = (DVec3::ZERO, 0.0f64, DVec3::ZERO);
    let weights: Vec<f64> = near
        .iter()
        .map(|&(d, _)| 1.0 / (d as f64).sqrt().max(1e-6))
        .collect();
    for (&(_, i), &w) in near.iter().zip(&weights) {
        sum += (Vec3::from(after[i]) - Vec3::from(before[i])).as_dvec3() * w;
        centre += Vec3::from(before[i]).as_dvec3() * w;
        weight += w;
    }
    if weight <= 0.0 {
        return (p, Mat3::IDENTITY);
    }
    let (mean_d, mean_p) = (sum / weight, centre / weight);
    // G = (sum w dd dp^T)(sum w dp dp^T)^-1 about the weighted means; too few or coplanar
    // neighbours (a singular second factor) give no gradient.
    let (mut cross, mut spread) = (DMat3::ZERO, DMat3::ZERO);
    for (&(_, i), &w) in near.iter().zip(&weights) {
        let dp = Vec3::from(before[i]).as_dvec3() - mean_p;
        let dd = (Vec3::from(after[i]) - Vec3::from(before[i])).as_dvec3() - mean_d;
        cross += outer(dd, dp) * w;
        spread += outer(dp, dp) * w;
    }
    let scale = spread.x_axis.x + spread.y_axis.y + spread.z_axis.z;
    let jacobian = if scale > 0.0 && spread.determinant().abs() > 1e-9 * scale.powi(3) {
        DMat3::IDENTITY + cross * spread.inverse()
    } else {
        DMat3::IDENTITY
    };
    (p + mean_d.as_vec3(), jacobian.as_mat3())
}

/// a b^T
fn outer(a: DVec3, b: DVec3) -> DMat3 {
    DMat3::from_cols(a * b.x, a * b.y, a * b.z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::skinning::ellipsoid;

    fn field() -> WarpField {
        let mut ellipsoids = ellipsoid([-0.2, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], [-1.5; 3]).to_vec();
        ellipsoids.extend(ellipsoid(
            [0.3, 0.1, 0.0],
            [0.9, 0.1, 0.3, 0.0],
            [-1.2, -1.6, -1.4],
        ));
        let affines = vec![
            1.2, 0.1, 0.0, 0.05, 0.0, 0.9, 0.0, 0.0, 0.0, 0.0, 1.0, -0.02, //
            0.8, 0.0, 0.2, 0.0, 0.1, 1.1, 0.0, 0.1, 0.0, -0.1, 1.0, 0.0,
        ];
        WarpField::Parts {
            norm: Normalization {
                centre: [0.5, 1.0, -0.3],
                scale: 0.5,
            },
            ellipsoids,
            affines,
        }
    }

    #[test]
    fn part_field_matches_the_warp_reference() {
        let WarpField::Parts {
            norm,
            ellipsoids,
            affines,
        } = field()
        else {
            unreachable!()
        };
        let points = [[0.4f32, 1.1, -0.2], [1.0, 0.7, 0.1], [0.2, 1.3, -0.5]];
        let normalized: Vec<[f32; 3]> = points.iter().map(|p| norm.apply(*p)).collect();
        let (w, _) = crate::reference::skinning::skinning_forward(&normalized, &ellipsoids, LAMBDA).unwrap();
        let (warped, _) =
            crate::reference::warp::warp_forward(&normalized, &[[0.0, 0.0, 1.0]; 3], &w, &affines).unwrap();
        let f = field();
        for (p, q) in points.iter().zip(&warped) {
            let (y, _) = f.eval(Vec3::from(*p));
            let expect = Vec3::from(norm.invert(*q));
            assert!(y.distance(expect) < 1e-5, "{y} vs {expect}");
        }
    }

    #[test]
    fn part_field_jacobian_matches_finite_differences() {
        let f = field();
        let p = Vec3::new(0.6, 0.9, -0.1);
        let (_, j) = f.eval(p);
        let h = 1e-3;
        for c in 0..3 {
            let mut d = Vec3::ZERO;
            d[c] = h;
            let fd = (f.eval(p + d).0 - f.eval(p - d).0) / (2.0 * h);
            assert!(fd.distance(j.col(c)) < 1e-3, "column {c}: {fd} vs {}", j.col(c));
        }
    }

    #[test]
    fn sample_field_of_an_affine_map_has_its_jacobian() {
        let m = Mat3::from_cols(
            Vec3::new(1.2, 0.1, 0.0),
            Vec3::new(0.0, 0.9, 0.2),
            Vec3::new(0.1, 0.0, 1.1),
        );
        let before: Vec<[f32; 3]> = (0..64)
            .map(|i| [(i % 4) as f32, ((i / 4) % 4) as f32, (i / 16) as f32].map(|v| v * 0.1))
            .collect();
        let after: Vec<[f32; 3]> = before.iter().map(|p| (m * Vec3::from(*p)).to_array()).collect();
        let f = WarpField::Samples { before, after };
        let p = Vec3::new(0.15, 0.12, 0.18);
        let (y, j) = f.eval(p);
        assert!((j - m).abs_diff_eq(Mat3::ZERO, 1e-3), "{j} vs {m}");
        assert!(y.distance(m * p) < 0.02, "{y} vs {}", m * p);
    }

    #[test]
    fn sample_field_moves_a_vertex_as_it_moved() {
        let f = WarpField::Samples {
            before: vec![[0.0; 3], [1.0, 0.0, 0.0]],
            after: vec![[0.0, 1.0, 0.0], [1.0, 1.0, 0.0]],
        };
        assert!(
            f.eval(Vec3::new(0.5, 0.0, 0.0))
                .0
                .distance(Vec3::new(0.5, 1.0, 0.0))
                < 1e-5
        );
    }
}
