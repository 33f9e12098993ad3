//! How much of the target's geometric style to take (`--geometry-strength S`): each part's
//! affine interpolated from the identity (S = 0, the source) to the fit (S = 1) and beyond
//! (exaggerated, up to `MAX_STRENGTH`), in polar form so rotations stay rotations:
//! L = R P (R a rotation, P symmetric positive definite), L_S = R^S P^S (R^S by its axis-angle,
//! P^S by its eigenvalues), and the part's centre c moved by S times its displacement:
//! A_S c = c + S (A c - c). A reflection (det L <= 0, which fit mode does not produce) is
//! blended linearly instead.

use crate::geometry::fit::symmetric_eigen;
use crate::geometry::skinning::ELLIPSOID_STRIDE;
use glam::{DMat3, DQuat, DVec3};

/// The largest strength the CLI, the page and the embedding API accept.
pub const MAX_STRENGTH: f32 = 1.5;

/// The affines [K, 12] (rows of [L | t]) at strength `s`, each part about its ellipsoid's
/// centre (`ellipsoids` [K, 10]).
pub fn at_strength(affines: &[f32], ellipsoids: &[f32], s: f32) -> Vec<f32> {
    let s = s as f64;
    let mut out = Vec::with_capacity(affines.len());
    for (a, e) in affines
        .chunks_exact(12)
        .zip(ellipsoids.chunks_exact(ELLIPSOID_STRIDE))
    {
        let l = DMat3::from_cols(
            DVec3::new(a[0] as f64, a[4] as f64, a[8] as f64),
            DVec3::new(a[1] as f64, a[5] as f64, a[9] as f64),
            DVec3::new(a[2] as f64, a[6] as f64, a[10] as f64),
        );
        let t = DVec3::new(a[3] as f64, a[7] as f64, a[11] as f64);
        let c = DVec3::new(e[0] as f64, e[1] as f64, e[2] as f64);
        let ls = power(l, s);
        let moved = c + (l * c + t - c) * s;
        let ts = moved - ls * c;
        for r in 0..3 {
            let row = ls.row(r);
            out.extend([row.x as f32, row.y as f32, row.z as f32, ts[r] as f32]);
        }
    }
    out
}

/// L^s in polar form (see the module comment).
fn power(l: DMat3, s: f64) -> DMat3 {
    if l.determinant() <= 1e-12 {
        return DMat3::IDENTITY + (l - DMat3::IDENTITY) * s;
    }
    let (values, v) = symmetric_eigen(l.transpose() * l);
    let root = |p: f64| DMat3::from_diagonal(DVec3::from(values.map(|x| x.max(1e-24).powf(0.5 * p))));
    let r = l * (v * root(-1.0) * v.transpose());
    let (axis, angle) = DQuat::from_mat3(&r).normalize().to_axis_angle();
    let rs = DMat3::from_axis_angle(axis, angle * s);
    rs * (v * root(s) * v.transpose())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn affine(l: DMat3, t: DVec3) -> Vec<f32> {
        (0..3)
            .flat_map(|r| {
                let row = l.row(r);
                [row.x as f32, row.y as f32, row.z as f32, t[r] as f32]
            })
            .collect()
    }

    #[test]
    fn strength_zero_is_the_identity_one_the_fit_and_rotations_stay_rotations() {
        let e = crate::geometry::skinning::ellipsoid([0.1, 0.2, -0.1], [1.0, 0.0, 0.0, 0.0], [0.0; 3]);
        let l = DMat3::from_axis_angle(DVec3::new(1.0, 2.0, 0.5).normalize(), 0.6)
            * DMat3::from_diagonal(DVec3::new(1.5, 0.8, 1.1));
        let a = affine(l, DVec3::new(0.3, -0.1, 0.2));
        let id = at_strength(&a, &e, 0.0);
        let one = at_strength(&a, &e, 1.0);
        for (i, v) in id.iter().enumerate() {
            let want = if i % 4 != 3 && i / 4 == i % 4 { 1.0 } else { 0.0 };
            assert!((v - want).abs() < 1e-5, "{id:?}");
        }
        for (x, y) in one.iter().zip(&a) {
            assert!((x - y).abs() < 1e-5, "{one:?} vs {a:?}");
        }
        // A pure rotation at strength 0.5 is the half rotation (still orthonormal).
        let r = DMat3::from_axis_angle(DVec3::Y, 1.0);
        let half = at_strength(&affine(r, DVec3::ZERO), &e, 0.5);
        let want = DMat3::from_axis_angle(DVec3::Y, 0.5);
        for rr in 0..3 {
            for cc in 0..3 {
                assert!(
                    (half[4 * rr + cc] as f64 - want.row(rr)[cc]).abs() < 1e-5,
                    "{half:?}"
                );
            }
        }
        // A stretch of 2 at strength 1.5 is 2^1.5 along its axis.
        let st = at_strength(
            &affine(DMat3::from_diagonal(DVec3::new(2.0, 1.0, 1.0)), DVec3::ZERO),
            &e,
            1.5,
        );
        assert!((st[0] - 2f32.powf(1.5)).abs() < 1e-4, "{st:?}");
    }
}
