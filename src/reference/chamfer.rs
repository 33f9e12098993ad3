//! CPU reference of `geometry::chamfer`: the same nearest-neighbour rule (first of equal
//! squared distances), coefficients and loss in f32, the backward's fixed-point scatter; and
//! the mirror.

use crate::geometry::chamfer::{chamfer_max_contribution, Plane, NONE};
use crate::geometry::fixed_point::{check_len, fixed_to_f32, to_fixed};
use crate::gpu::GpuError;
use glam::Vec3;

/// The forward's outputs, as `geometry::chamfer::ChamferMatches` holds them on the GPU.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ChamferData {
    pub part_count: u32,
    pub eps: f32,
    /// [NA, 4]: nearest, part nearest, coef_g bits, coef_p bits
    pub matches_a: Vec<[u32; 4]>,
    /// [NA, 2]: r_g, r_p
    pub distances_a: Vec<[f32; 2]>,
    pub matches_b: Vec<[u32; 4]>,
    pub distances_b: Vec<[f32; 2]>,
    /// [2, K]
    pub counts: Vec<u32>,
    /// D_part, Ch(A, B)
    pub loss: [f32; 2],
}

fn one_way(
    me: &[[f32; 3]],
    my_labels: &[u32],
    other: &[[f32; 3]],
    other_labels: &[u32],
    part_count: u32,
    eps: f32,
) -> (Vec<[u32; 4]>, Vec<[f32; 2]>) {
    let mut matches = Vec::with_capacity(me.len());
    let mut distances = Vec::with_capacity(me.len());
    for (s, a) in me.iter().enumerate() {
        let a = Vec3::from(*a);
        let label = if part_count > 0 { my_labels[s] } else { NONE };
        let use_labels = part_count > 0 && label < part_count;
        let (mut best_g, mut best_p) = (3.0e38f32, 3.0e38f32);
        let (mut ng, mut np) = (NONE, NONE);
        for (j, b) in other.iter().enumerate() {
            let d = Vec3::from(*b) - a;
            let d2 = d.dot(d);
            if d2 < best_g {
                best_g = d2;
                ng = j as u32;
            }
            if use_labels && other_labels[j] == label && d2 < best_p {
                best_p = d2;
                np = j as u32;
            }
        }
        matches.push([ng, np, 0, 0]);
        distances.push([
            if ng != NONE { (best_g + eps).sqrt() } else { 0.0 },
            if np != NONE { (best_p + eps).sqrt() } else { 0.0 },
        ]);
    }
    (matches, distances)
}

/// Reference of `geometry::chamfer::chamfer_forward`.
pub fn chamfer_forward(
    a: &[[f32; 3]],
    labels_a: Option<&[u32]>,
    b: &[[f32; 3]],
    labels_b: Option<&[u32]>,
    part_count: u32,
    eps: f32,
) -> Result<ChamferData, GpuError> {
    if a.is_empty() || b.is_empty() {
        return Err(GpuError::Limit(format!(
            "Chamfer needs two non-empty clouds, got {} and {} points",
            a.len(),
            b.len()
        )));
    }
    let none_a = vec![NONE; a.len()];
    let none_b = vec![NONE; b.len()];
    let (la, lb) = match (labels_a, labels_b) {
        (Some(la), Some(lb)) => {
            check_len("labels A [NA]", la.len(), a.len())?;
            check_len("labels B [NB]", lb.len(), b.len())?;
            (la, lb)
        }
        _ if part_count == 0 => (&none_a[..], &none_b[..]),
        _ => {
            return Err(GpuError::Limit(
                "part-aware Chamfer needs labels for both clouds".into(),
            ))
        }
    };
    let (mut matches_a, distances_a) = one_way(a, la, b, lb, part_count, eps);
    let (mut matches_b, distances_b) = one_way(b, lb, a, la, part_count, eps);
    let k = part_count as usize;
    let mut counts = vec![0u32; 2 * k];
    if part_count > 0 {
        for &l in la {
            if (l as usize) < k {
                counts[l as usize] += 1;
            }
        }
        for &l in lb {
            if (l as usize) < k {
                counts[k + l as usize] += 1;
            }
        }
    }
    for (side, (matches, labels, n)) in [(&mut matches_a, la, a.len()), (&mut matches_b, lb, b.len())]
        .into_iter()
        .enumerate()
    {
        for (m, &l) in matches.iter_mut().zip(labels) {
            m[2] = (0.5 / n as f32).to_bits();
            if m[1] != NONE && l < part_count {
                m[3] = (0.5 / counts[side * k + l as usize] as f32).to_bits();
            }
        }
    }
    let (mut global, mut part) = (0.0f32, 0.0f32);
    for (m, r) in matches_a
        .iter()
        .zip(&distances_a)
        .chain(matches_b.iter().zip(&distances_b))
    {
        global += f32::from_bits(m[2]) * r[0];
        part += f32::from_bits(m[3]) * r[1];
    }
    Ok(ChamferData {
        part_count,
        eps,
        matches_a,
        distances_a,
        matches_b,
        distances_b,
        counts,
        loss: [global + part, global],
    })
}

/// One direction's pairs: d_loss coef (x - y) / r to x's slot, its negative to y's.
#[allow(clippy::too_many_arguments)]
fn scatter(
    me: &[[f32; 3]],
    other: &[[f32; 3]],
    my_matches: &[[u32; 4]],
    eps: f32,
    d_loss: f32,
    limit: f32,
    acc_me: &mut [[i64; 3]],
    acc_other: &mut [[i64; 3]],
    overflow: &mut bool,
) {
    for (s, (x, m)) in me.iter().zip(my_matches).enumerate() {
        for side in 0..2 {
            if m[side] == NONE {
                continue;
            }
            let j = m[side] as usize;
            let d = Vec3::from(*x) - Vec3::from(other[j]);
            let g = (d_loss * f32::from_bits(m[2 + side]) / (d.dot(d) + eps).sqrt()) * d;
            for c in 0..3 {
                // Negated so NaN counts as overflow, as the GPU's integer compare of the bits does.
                #[allow(clippy::neg_cmp_op_on_partial_ord)]
                if !(g[c].abs() < limit) {
                    *overflow = true;
                    continue;
                }
                acc_me[s][c] = acc_me[s][c].wrapping_add(to_fixed(g[c]));
                acc_other[j][c] = acc_other[j][c].wrapping_add(to_fixed(-g[c]));
            }
        }
    }
}

/// Reference of `geometry::chamfer::chamfer_backward`: adds to `d_a` [NA, 3] and `d_b` [NB, 3],
/// through the same fixed-point scatter (and overflow rule) as the GPU.
pub fn chamfer_backward(
    a: &[[f32; 3]],
    b: &[[f32; 3]],
    matches: &ChamferData,
    d_loss: f32,
    d_a: &mut [[f32; 3]],
    d_b: &mut [[f32; 3]],
) -> Result<(), GpuError> {
    check_len("matches A", matches.matches_a.len(), a.len())?;
    check_len("matches B", matches.matches_b.len(), b.len())?;
    check_len("d_a [NA, 3]", d_a.len(), a.len())?;
    check_len("d_b [NB, 3]", d_b.len(), b.len())?;
    let bad = |m: &[[u32; 4]], n: usize| {
        m.iter()
            .any(|m| (m[0] != NONE && m[0] as usize >= n) || (m[1] != NONE && m[1] as usize >= n))
    };
    if bad(&matches.matches_a, b.len()) || bad(&matches.matches_b, a.len()) {
        return Err(GpuError::Limit(
            "Chamfer matches index past the other cloud".into(),
        ));
    }
    let limit = chamfer_max_contribution(a.len() as u32, b.len() as u32);
    let mut acc_a = vec![[0i64; 3]; a.len()];
    let mut acc_b = vec![[0i64; 3]; b.len()];
    // A pair's two adds have equal magnitude, so an overflow flags both clouds at once.
    let mut overflow = false;
    scatter(
        a,
        b,
        &matches.matches_a,
        matches.eps,
        d_loss,
        limit,
        &mut acc_a,
        &mut acc_b,
        &mut overflow,
    );
    scatter(
        b,
        a,
        &matches.matches_b,
        matches.eps,
        d_loss,
        limit,
        &mut acc_b,
        &mut acc_a,
        &mut overflow,
    );
    for (d, acc) in [(d_a, &acc_a), (d_b, &acc_b)] {
        for (dv, av) in d.iter_mut().zip(acc) {
            for c in 0..3 {
                dv[c] = if overflow {
                    f32::NAN
                } else {
                    dv[c] + fixed_to_f32(av[c])
                };
            }
        }
    }
    Ok(())
}

/// Reference of `geometry::chamfer::mirror_forward`.
pub fn mirror_forward(points: &[[f32; 3]], plane: Plane) -> Result<Vec<[f32; 3]>, GpuError> {
    let p = plane.normalized()?;
    let n = Vec3::from(p.normal);
    Ok(points
        .iter()
        .map(|x| {
            let x = Vec3::from(*x);
            (x - 2.0 * (n.dot(x) - p.offset) * n).into()
        })
        .collect())
}

/// Reference of `geometry::chamfer::mirror_backward`: adds H d_mirrored to `d_points`.
pub fn mirror_backward(
    d_mirrored: &[[f32; 3]],
    plane: Plane,
    d_points: &mut [[f32; 3]],
) -> Result<(), GpuError> {
    check_len("d_points [N, 3]", d_points.len(), d_mirrored.len())?;
    let n = Vec3::from(plane.normalized()?.normal);
    for (d, g) in d_points.iter_mut().zip(d_mirrored) {
        let g = Vec3::from(*g);
        let h = g - 2.0 * n.dot(g) * n;
        for c in 0..3 {
            d[c] += h[c];
        }
    }
    Ok(())
}

/// Reference of `geometry::chamfer::symmetry_forward`: (mirrored points, Chamfer data).
pub fn symmetry_forward(
    points: &[[f32; 3]],
    plane: Plane,
    eps: f32,
) -> Result<(Vec<[f32; 3]>, ChamferData), GpuError> {
    let mirrored = mirror_forward(points, plane)?;
    let data = chamfer_forward(points, None, &mirrored, None, 0, eps)?;
    Ok((mirrored, data))
}

/// Reference of `geometry::chamfer::symmetry_backward`: adds to `d_points`.
pub fn symmetry_backward(
    points: &[[f32; 3]],
    mirrored: &[[f32; 3]],
    data: &ChamferData,
    plane: Plane,
    d_loss: f32,
    d_points: &mut [[f32; 3]],
) -> Result<(), GpuError> {
    let mut d_mirrored = vec![[0.0f32; 3]; mirrored.len()];
    chamfer_backward(points, mirrored, data, d_loss, d_points, &mut d_mirrored)?;
    mirror_backward(&d_mirrored, plane, d_points)
}
