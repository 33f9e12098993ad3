//! Known-answer cases for the geometry stage (issue 14): a model deformed by a known part-aware
//! style, so a fit of the model onto its deformed self can be scored against the answer, per
//! vertex, and against the best any single affine can do (the *oracle*: least squares on the
//! known correspondences).
//!
//! The deformation: K parts by k-means on the vertices (seeded k-means++), each part's
//! transform about its centre (a stretch or squash of 1.35-2x along one of its principal axes;
//! optionally a shift and a small turn), blended per vertex by normalized Gaussian weights of
//! bandwidth 1.5x the part's RMS radius. `Style::Bend` and `Style::Twist` lie outside the
//! method's family (no blend of affines makes them exactly); they are reported, not gated.
//!
//! Scores (`score`), all in units of the truth's bounding-box diagonal: the mean per-vertex
//! distance to the truth after the best uniform scale + translation (least squares on the
//! correspondences), for the source (no change), the oracle affine and a result;
//! "recovered" = 1 - err(result) / err(source).

use crate::geometry::fit::symmetric_eigen;
use crate::geometry::shapes::ShapeRng;
use crate::gpu::GpuError;
use crate::mesh::Mesh;
use glam::{DMat3, DMat4, DVec3, DVec4, Vec3};

/// What a case does to the parts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Style {
    /// each part stretched or squashed 1.35-2x along one of its principal axes
    Stretch,
    /// the stretch, plus each part shifted by up to 6% of the diagonal and turned by up to 12
    /// degrees about a random axis through its centre
    StretchShiftTurn,
    /// the whole shape bent about its shortest axis (out of the family)
    Bend,
    /// the whole shape twisted about its longest axis (out of the family)
    Twist,
}

impl Style {
    pub fn name(self) -> &'static str {
        match self {
            Style::Stretch => "stretch",
            Style::StretchShiftTurn => "stretch+shift+turn",
            Style::Bend => "bend",
            Style::Twist => "twist",
        }
    }
}

/// Parts of the known deformation (issue 14: 5).
pub const KNOWN_PARTS: u32 = 5;

/// The per-part transforms, as 3x4 rows [L | t], in the mesh's own frame.
pub type Affine = [f64; 12];

fn apply(a: &Affine, p: DVec3) -> DVec3 {
    DVec3::new(
        a[0] * p.x + a[1] * p.y + a[2] * p.z + a[3],
        a[4] * p.x + a[5] * p.y + a[6] * p.z + a[7],
        a[8] * p.x + a[9] * p.y + a[10] * p.z + a[11],
    )
}

fn affine_about(l: DMat3, centre: DVec3, shift: DVec3) -> Affine {
    let t = centre + shift - l * centre;
    let r = |i: usize| l.row(i);
    [
        r(0).x,
        r(0).y,
        r(0).z,
        t.x,
        r(1).x,
        r(1).y,
        r(1).z,
        t.y,
        r(2).x,
        r(2).y,
        r(2).z,
        t.z,
    ]
}

/// Seeded k-means (k-means++ starts, 25 Lloyd iterations) on `points`: (labels, centres).
pub fn kmeans(points: &[DVec3], k: usize, rng: &mut ShapeRng) -> (Vec<usize>, Vec<DVec3>) {
    let n = points.len();
    let mut centres = vec![points[rng.below(n as u32) as usize]];
    let mut d2: Vec<f64> = points.iter().map(|p| p.distance_squared(centres[0])).collect();
    while centres.len() < k {
        let total: f64 = d2.iter().sum();
        let mut pick = rng.f32() as f64 * total;
        let mut next = n - 1;
        for (i, d) in d2.iter().enumerate() {
            if pick < *d {
                next = i;
                break;
            }
            pick -= d;
        }
        centres.push(points[next]);
        for (d, p) in d2.iter_mut().zip(points) {
            *d = d.min(p.distance_squared(points[next]));
        }
    }
    let mut labels = vec![0usize; n];
    for _ in 0..25 {
        for (l, p) in labels.iter_mut().zip(points) {
            *l = (0..k)
                .min_by(|&a, &b| {
                    p.distance_squared(centres[a])
                        .total_cmp(&p.distance_squared(centres[b]))
                })
                .unwrap_or(0);
        }
        let mut sums = vec![(DVec3::ZERO, 0usize); k];
        for (l, p) in labels.iter().zip(points) {
            sums[*l].0 += *p;
            sums[*l].1 += 1;
        }
        for (c, (s, m)) in centres.iter_mut().zip(sums) {
            if m > 0 {
                *c = s / m as f64;
            }
        }
    }
    (labels, centres)
}

/// A known-answer case: the deformed positions (same vertices and triangles as the source).
pub struct Case {
    pub style: Style,
    pub seed: u64,
    /// [N, 3] the truth: the source's vertices deformed
    pub positions: Vec<[f32; 3]>,
}

impl Case {
    /// The deformed model: `source` with its positions replaced and normals recomputed.
    pub fn mesh(&self, source: &Mesh) -> Mesh {
        let mut out = source.clone();
        out.positions = self.positions.clone();
        let (v, t) = (out.positions.len(), out.triangles.len());
        out.compute_normals(0..v, 0..t);
        out
    }
}

/// Deforms `mesh` by a random style of kind `style` (seeded).
pub fn deform(mesh: &Mesh, style: Style, seed: u64) -> Result<Case, GpuError> {
    let points: Vec<DVec3> = welded_points(mesh);
    if points.len() < 4 * KNOWN_PARTS as usize {
        return Err(GpuError::Limit(format!(
            "a known-answer case needs at least {} distinct vertices, the model has {}",
            4 * KNOWN_PARTS,
            points.len()
        )));
    }
    let mut rng = ShapeRng::new(seed);
    let diag = mesh.diagonal() as f64;
    let positions: Vec<DVec3> = mesh.positions.iter().map(|p| Vec3::from(*p).as_dvec3()).collect();
    let out: Vec<DVec3> = match style {
        Style::Stretch | Style::StretchShiftTurn => {
            let k = KNOWN_PARTS as usize;
            let (labels, centres) = kmeans(&points, k, &mut rng);
            let mut affines = Vec::with_capacity(k);
            let mut bandwidth = Vec::with_capacity(k);
            for (j, c) in centres.iter().enumerate() {
                let mine: Vec<DVec3> = points
                    .iter()
                    .zip(&labels)
                    .filter(|(_, l)| **l == j)
                    .map(|(p, _)| *p - *c)
                    .collect();
                let m = mine.len().max(1) as f64;
                let cov = mine.iter().fold(DMat3::ZERO, |a, d| {
                    a + DMat3::from_cols(*d * d.x, *d * d.y, *d * d.z)
                }) * (1.0 / m);
                let radius = (cov.x_axis.x + cov.y_axis.y + cov.z_axis.z)
                    .sqrt()
                    .max(1e-6 * diag);
                bandwidth.push(1.5 * radius);
                let (_, axes) = symmetric_eigen(cov);
                let axis = [axes.x_axis, axes.y_axis, axes.z_axis][rng.below(3) as usize];
                let mut s = rng.range(1.35, 2.0) as f64;
                if rng.f32() < 0.5 {
                    s = 1.0 / s;
                }
                let stretch = DMat3::IDENTITY
                    + DMat3::from_cols(axis * axis.x, axis * axis.y, axis * axis.z) * (s - 1.0);
                let (l, shift) = if style == Style::StretchShiftTurn {
                    let turn_axis = DVec3::new(
                        rng.range(-1.0, 1.0) as f64,
                        rng.range(-1.0, 1.0) as f64,
                        rng.range(-1.0, 1.0) as f64,
                    )
                    .try_normalize()
                    .unwrap_or(DVec3::Y);
                    let angle = (rng.range(-12.0, 12.0) as f64).to_radians();
                    let shift = DVec3::new(
                        rng.range(-1.0, 1.0) as f64,
                        rng.range(-1.0, 1.0) as f64,
                        rng.range(-1.0, 1.0) as f64,
                    ) * (0.06 * diag / 3f64.sqrt());
                    (DMat3::from_axis_angle(turn_axis, angle) * stretch, shift)
                } else {
                    (stretch, DVec3::ZERO)
                };
                affines.push(affine_about(l, *c, shift));
            }
            positions
                .iter()
                .map(|p| {
                    let logits: Vec<f64> = centres
                        .iter()
                        .zip(&bandwidth)
                        .map(|(c, h)| -p.distance_squared(*c) / (2.0 * h * h))
                        .collect();
                    let top = logits.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    let w: Vec<f64> = logits.iter().map(|l| (l - top).exp()).collect();
                    let total: f64 = w.iter().sum();
                    w.iter()
                        .zip(&affines)
                        .map(|(w, a)| apply(a, *p) * (w / total))
                        .sum()
                })
                .collect()
        }
        Style::Bend | Style::Twist => {
            let c = points.iter().sum::<DVec3>() / points.len() as f64;
            let cov = points.iter().map(|p| *p - c).fold(DMat3::ZERO, |a, d| {
                a + DMat3::from_cols(d * d.x, d * d.y, d * d.z)
            }) * (1.0 / points.len() as f64);
            let (_, axes) = symmetric_eigen(cov);
            let (long, short) = (axes.x_axis, axes.z_axis);
            let third = long.cross(short);
            let extent = points
                .iter()
                .map(|p| (*p - c).dot(long).abs())
                .fold(0.0f64, f64::max)
                .max(1e-9);
            let amount = rng.range(0.6, 1.0) as f64 * if rng.f32() < 0.5 { -1.0 } else { 1.0 };
            positions
                .iter()
                .map(|p| {
                    let d = *p - c;
                    let (u, v, w) = (d.dot(long), d.dot(short), d.dot(third));
                    if style == Style::Bend {
                        // Bend the long axis into an arc of angle `amount` (radians) in the
                        // (long, short) plane; v is the distance from the arc's centre line.
                        let radius = extent / amount.abs() * amount.signum();
                        let theta = u / radius;
                        let r = radius - v;
                        c + long * (r * theta.sin()) + short * (radius - r * theta.cos()) + third * w
                    } else {
                        // Twist by up to `amount` * 90 degrees at the ends.
                        let angle = amount * std::f64::consts::FRAC_PI_2 * u / extent;
                        let (s, co) = angle.sin_cos();
                        c + long * u + short * (co * v - s * w) + third * (s * v + co * w)
                    }
                })
                .collect()
        }
    };
    Ok(Case {
        style,
        seed,
        positions: out.iter().map(|p| p.as_vec3().into()).collect(),
    })
}

/// One position per welded vertex (UV seams split a vertex; k-means should see it once).
fn welded_points(mesh: &Mesh) -> Vec<DVec3> {
    let mut seen = vec![false; mesh.welded_count()];
    let mut out = Vec::new();
    for (i, p) in mesh.positions.iter().enumerate() {
        let w = mesh.welded.get(i).copied().unwrap_or(i as u32) as usize;
        if w >= seen.len() || !seen[w] {
            if w < seen.len() {
                seen[w] = true;
            }
            out.push(Vec3::from(*p).as_dvec3());
        }
    }
    out
}

/// The least-squares affine of `x` onto `y` (known correspondences), rows [L | t].
pub fn oracle_affine(x: &[[f32; 3]], y: &[[f32; 3]]) -> Affine {
    let mut m = DMat4::ZERO;
    let mut b = [DVec4::ZERO; 3];
    for (p, q) in x.iter().zip(y) {
        let h = Vec3::from(*p).as_dvec3().extend(1.0);
        m += DMat4::from_cols(h * h.x, h * h.y, h * h.z, h * h.w);
        for (r, br) in b.iter_mut().enumerate() {
            *br += h * q[r] as f64;
        }
    }
    let inv = (m + DMat4::from_diagonal(DVec4::splat(1e-12))).inverse();
    let mut out = [0.0; 12];
    for r in 0..3 {
        let row = inv * b[r];
        out[4 * r..4 * r + 4].copy_from_slice(&[row.x, row.y, row.z, row.w]);
    }
    out
}

/// Mean per-vertex distance of `x` to `truth` after the best uniform scale + translation of
/// `x` (least squares on the correspondences), in units of the truth's bounding-box diagonal.
pub fn vertex_error(x: &[[f32; 3]], truth: &[[f32; 3]]) -> f64 {
    let n = x.len().min(truth.len());
    if n == 0 {
        return f64::INFINITY;
    }
    let xs: Vec<DVec3> = x[..n].iter().map(|p| Vec3::from(*p).as_dvec3()).collect();
    let ys: Vec<DVec3> = truth[..n].iter().map(|p| Vec3::from(*p).as_dvec3()).collect();
    let mx = xs.iter().sum::<DVec3>() / n as f64;
    let my = ys.iter().sum::<DVec3>() / n as f64;
    let num: f64 = xs.iter().zip(&ys).map(|(a, b)| (*a - mx).dot(*b - my)).sum();
    let den: f64 = xs.iter().map(|a| (*a - mx).length_squared()).sum();
    let s = if den > 0.0 { (num / den).max(1e-6) } else { 1.0 };
    let (lo, hi) = ys
        .iter()
        .fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(*p), hi.max(*p))
        });
    let diag = (hi - lo).length().max(1e-12);
    xs.iter()
        .zip(&ys)
        .map(|(a, b)| ((*a - mx) * s + my - *b).length())
        .sum::<f64>()
        / n as f64
        / diag
}

/// The per-vertex scores of one result on one case.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Score {
    /// error of the untouched source
    pub source: f64,
    /// error of the oracle affine
    pub oracle: f64,
    /// error of the result
    pub result: f64,
}

impl Score {
    /// 1 - err / err_source of the result
    pub fn recovered(&self) -> f64 {
        1.0 - self.result / self.source
    }
    /// 1 - err / err_source of the oracle affine
    pub fn oracle_recovered(&self) -> f64 {
        1.0 - self.oracle / self.source
    }
}

/// Scores `result` (same vertices as `source`) against the case's truth.
pub fn score(source: &Mesh, case: &Case, result: &[[f32; 3]]) -> Score {
    let a = oracle_affine(&source.positions, &case.positions);
    let oracle: Vec<[f32; 3]> = source
        .positions
        .iter()
        .map(|p| apply(&a, Vec3::from(*p).as_dvec3()).as_vec3().into())
        .collect();
    Score {
        source: vertex_error(&source.positions, &case.positions),
        oracle: vertex_error(&oracle, &case.positions),
        result: vertex_error(result, &case.positions),
    }
}

/// Triangles of `result` that turned over against `source` mapped by its own best affine
/// (the sign of the face normal against the affine's cofactor of the source's), ignoring
/// degenerate ones: a fold of the warp shows as a flipped triangle.
pub fn flipped_triangles(source: &Mesh, result: &[[f32; 3]]) -> usize {
    flipped_between(&source.triangles, &source.positions, result)
}

/// `flipped_triangles` on bare arrays: `triangles` over vertices `before` and `after`.
pub fn flipped_between(triangles: &[[u32; 3]], before: &[[f32; 3]], after: &[[f32; 3]]) -> usize {
    flipped_list(triangles, before, after).len()
}

/// The indices of the triangles `flipped_between` counts.
pub fn flipped_list(triangles: &[[u32; 3]], before: &[[f32; 3]], after: &[[f32; 3]]) -> Vec<usize> {
    let a = oracle_affine(before, after);
    let l = DMat3::from_cols(
        DVec3::new(a[0], a[4], a[8]),
        DVec3::new(a[1], a[5], a[9]),
        DVec3::new(a[2], a[6], a[10]),
    );
    let cof = l.inverse().transpose() * l.determinant();
    let v = |p: &[[f32; 3]], i: u32| Vec3::from(p[i as usize]).as_dvec3();
    triangles
        .iter()
        .enumerate()
        .filter(|(_, t)| {
            let n0 = (v(before, t[1]) - v(before, t[0])).cross(v(before, t[2]) - v(before, t[0]));
            let n1 = (v(after, t[1]) - v(after, t[0])).cross(v(after, t[2]) - v(after, t[0]));
            let m = cof * n0;
            let scale = m.length() * n1.length();
            scale > 1e-30 && m.dot(n1) < -1e-3 * scale
        })
        .map(|(i, _)| i)
        .collect()
}
