//! Fit mode of the geometric style transfer (`--geometry-init fit`): no network weights.
//!
//! 1. Both shapes are normalized and the target turned to its best yaw (`align`: the model as
//!    given unless a turn scores 10% better); the symmetry plane of each is detected there.
//! 2. The best single global affine A_g (source to target, Chamfer-L1 by IRLS, `eval`) is the
//!    start of every part's affine.
//! 3. The source gets K ellipsoids by EM on its samples; the target's EM starts from those
//!    ellipsoids carried by A_g, so the target's parts come out in corresponding order; then
//!    the optimal assignment (centre distance plus log-volume difference, after A_g) matches
//!    them. The skinning weights are Gaussians of `weight_width` times each EM component's
//!    spread (1.5 by default; the EM ellipsoids under the paper's lambda = 4 are 3.5 times as
//!    wide, which blends every part into every other: a global affine in effect).
//! 4. The direct solver (`solve`): all part affines at once by IRLS on Ch(phi(P), Q), each
//!    iteration a closed-form weighted least squares on two-way nearest neighbours, a weak pull
//!    of the linear parts towards A_g, monotone, until it stops falling (`steps` at most).
//! 5. Optionally (`adam_steps`, 0 by default) Adam on the loss of DESIGN.md 2.1,
//!    `D_part(phi(P), Q) + D_part(xi(P), P) + 0.1 (D_sym(phi(P)) + D_sym(xi(P)))`, on the GPU,
//!    plus beta sum_i |L_i - L_s|^2 towards the solved field (`regularize`), keeping the
//!    iterate with the lowest Ch(phi(P), Q). The joint stage goes on from the same loss.
//!
//! Why these choices (measured in docs/geometry-quality.md, on known answers): 100 Adam steps
//! at a learning rate that does not fold the surface recovered about 0% of a known part-aware
//! stretch; the solve recovers about half of it. D_part's per-part terms are off in the solve
//! (`part_weight` 0): two shapes' EM parts correspond only roughly, and pulling part i onto
//! target part i folded the surface on the tuning cases. The result is returned in the
//! source's own frame and scale.

use crate::error::Error;
use crate::geometry::chamfer::{self, Plane, DEFAULT_EPS};
use crate::geometry::ellipsoid_surface::{self, unit_sphere_samples};
use crate::geometry::sample::sample_mesh;
use crate::geometry::skinning::{self, ellipsoid, ELLIPSOID_STRIDE, LAMBDA, MAX_PARTS};
use crate::geometry::warp::{self, AFFINE_STRIDE};
use crate::geometry::{align, eval, solve, strength};
use crate::gpu::{Gpu, GpuError};
use crate::mesh::Mesh;
use crate::optim::Adam;
use glam::{DMat3, DVec3, Mat3, Quat, Vec3};

/// Re-solves with a stronger smoothness when the solved field folds the source, at most. 0
/// since `unfold` (session 10): on the tuning set's 16 in-family known-answer cases the
/// results are the same to 3 digits with 0 and 4, the two out-of-family twists recover more
/// with 0 (0.215 / 0.132 against 0.172 / 0.121), and the re-solves were most of the time on a
/// 20K-face source (docs/geometry-quality.md).
const FOLD_RETRIES: u32 = 0;
/// The smoothness of the first re-solve (then x3 each time).
const FOLD_SMOOTHNESS: f32 = 10.0;

/// Samples per shape of the global-affine fit (CPU).
pub const GLOBAL_AFFINE_POINTS: u32 = 4096;

/// Settings of `fit_warp`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitParams {
    /// K, the number of parts (1..=16)
    pub parts: u32,
    /// surface samples per shape, and ellipsoid samples in all
    pub points: u32,
    /// fit mode: iterations of the direct solver (`solve`) at most; those it does not need
    /// (it stops when its objective stops falling) become Adam steps on the GPU loss, so the
    /// progress counts to `total_steps` exactly; network mode: Adam steps on the head
    pub steps: u32,
    /// fit mode: Adam steps on the GPU loss after those (0: none)
    pub adam_steps: u32,
    pub lr: f32,
    pub em_iterations: u32,
    /// sampling seed
    pub seed: u32,
    /// alpha, the weight of the symmetry terms
    pub symmetry_weight: f32,
    /// the target's yaw about +Y in radians; None: found by `align::align_target`
    pub target_yaw: Option<f32>,
    /// Adam's learning rate for the ellipsoids (0: keep the EM fit)
    pub ellipsoid_lr: f32,
    /// beta of `regularize`
    pub affine_regularization: f32,
    pub init: FitInit,
    /// start the target's EM from the source's ellipsoids carried by the global affine
    pub carried_em: bool,
    /// return the iterate of lowest Ch(phi(P), Q) rather than the last
    pub keep_best: bool,
    /// width of the skinning weights: Sigma_i = width^2 x the covariance of part i's EM
    /// component (1: the mixture's own responsibilities, up to the mixing proportions;
    /// sqrt(12) ~ 3.46: the EM ellipsoids used as they are with the paper's lambda = 4)
    pub weight_width: f32,
    /// the direct solver's weight of the per-part Chamfer terms
    pub part_weight: f32,
    /// the direct solver's pull of each part's linear map towards the global affine's
    pub stiffness: f32,
    /// the direct solver's weight of the blend's disagreement (`solve::SolveParams`)
    pub smoothness: f32,
    /// how much of the fitted style to apply (`strength`): 0 the source, 1 the fit, up to
    /// `strength::MAX_STRENGTH` exaggerated
    pub strength: f32,
    /// re-solves with a stronger smoothness when the solved field folds the source or loses
    /// detail, before `unfold` draws the folding parts towards the global affine
    pub fold_retries: u32,
}

/// How the part affines start.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FitInit {
    /// every part at the best global affine
    Global,
    /// the matched-ellipsoid affines when their loss is lower than the global affine's
    Best,
}

impl Default for FitParams {
    fn default() -> Self {
        FitParams {
            parts: 8,
            points: 2048,
            steps: FitParams::DEFAULT_STEPS,
            adam_steps: 0,
            // Measured on docs/geometry-quality.md's pairs: 5e-3 folds limbs within 100 steps
            // on the demo pair (detail change 0.29 rad against the bar's 0.14).
            lr: 2e-3,
            em_iterations: 40,
            seed: 1,
            symmetry_weight: 0.1,
            target_yaw: None,
            // The EM fit already covers P (it minimizes what D_part(xi(P), P) measures, up to
            // the surface/volume difference); moving the ellipsoids as well sharpened the
            // weights and raised the detail change (demo pair 0.24 -> 0.19 rad without).
            ellipsoid_lr: 0.0,
            affine_regularization: 0.3,
            init: FitInit::Global,
            carried_em: true,
            keep_best: true,
            weight_width: 1.5,
            part_weight: 0.0,
            stiffness: 0.003,
            smoothness: 0.0,
            strength: 1.0,
            fold_retries: FOLD_RETRIES,
        }
    }
}

impl FitParams {
    /// `steps` by default: room for the direct solve and its re-solves against folds (the
    /// rest refines by Adam steps).
    pub const DEFAULT_STEPS: u32 = 40;

    /// What fit mode's `on_step` counts to: the direct solver's iterations, then the Adam
    /// steps.
    pub fn total_steps(&self) -> u32 {
        self.steps + self.adam_steps
    }
}

/// The ellipsoids whose Gaussian skinning weights (lambda = `LAMBDA`) have covariance
/// width^2 x each EM component's: the log-scales shifted by ln(width / sqrt(3 LAMBDA)) (an EM
/// ellipsoid's semi-axes are sqrt(3) standard deviations).
pub fn skinning_ellipsoids(em: &[f32], width: f32) -> Vec<f32> {
    let shift = (width / (3.0 * LAMBDA).sqrt()).ln();
    let mut out = em.to_vec();
    for e in out.chunks_exact_mut(ELLIPSOID_STRIDE) {
        e[7..10].iter_mut().for_each(|v| *v += shift);
    }
    out
}

/// Bounding-box centre and 1 / diagonal: x_normalized = (x - centre) * scale.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Normalization {
    pub centre: [f32; 3],
    pub scale: f32,
}

impl Normalization {
    pub fn of(mesh: &Mesh) -> Result<Normalization, GpuError> {
        let (lo, hi) = mesh.bounds();
        let d = mesh.diagonal();
        if !(d > 0.0 && d.is_finite()) {
            return Err(GpuError::Limit(format!(
                "a mesh with bounding-box diagonal {d} cannot be normalized"
            )));
        }
        Ok(Normalization {
            centre: [
                0.5 * (lo[0] + hi[0]),
                0.5 * (lo[1] + hi[1]),
                0.5 * (lo[2] + hi[2]),
            ],
            scale: 1.0 / d,
        })
    }
    /// The normalization of a point set's bounding box (a turned mesh's vertices).
    pub fn of_points(points: &[[f32; 3]]) -> Result<Normalization, GpuError> {
        let mut lo = Vec3::splat(f32::INFINITY);
        let mut hi = Vec3::splat(f32::NEG_INFINITY);
        for p in points {
            lo = lo.min(Vec3::from(*p));
            hi = hi.max(Vec3::from(*p));
        }
        let d = (hi - lo).length();
        if !(d > 0.0 && d.is_finite()) {
            return Err(GpuError::Limit(format!(
                "a shape with bounding-box diagonal {d} cannot be normalized"
            )));
        }
        Ok(Normalization {
            centre: (0.5 * (lo + hi)).into(),
            scale: 1.0 / d,
        })
    }
    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        ((Vec3::from(p) - Vec3::from(self.centre)) * self.scale).into()
    }
    pub fn invert(&self, p: [f32; 3]) -> [f32; 3] {
        (Vec3::from(p) / self.scale + Vec3::from(self.centre)).into()
    }
}

/// Eigen-decomposition of a symmetric 3x3 matrix by cyclic Jacobi rotations: (eigenvalues,
/// eigenvectors as columns), sorted by decreasing eigenvalue, right-handed.
#[allow(clippy::needless_range_loop)] // the rotation reads as the textbook writes it
pub fn symmetric_eigen(m: DMat3) -> ([f64; 3], DMat3) {
    let mut a = m.to_cols_array_2d();
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _ in 0..50 {
        let off = a[0][1].powi(2) + a[0][2].powi(2) + a[1][2].powi(2);
        if off < 1e-30 {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-300 {
                continue;
            }
            let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            for k in 0..3 {
                let (akp, akq) = (a[k][p], a[k][q]);
                a[k][p] = c * akp - s * akq;
                a[k][q] = s * akp + c * akq;
            }
            for k in 0..3 {
                let (apk, aqk) = (a[p][k], a[q][k]);
                a[p][k] = c * apk - s * aqk;
                a[q][k] = s * apk + c * aqk;
            }
            for row in v.iter_mut() {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| a[j][j].total_cmp(&a[i][i]));
    let col = |i: usize| DVec3::new(v[0][i], v[1][i], v[2][i]);
    let (c0, c1) = (col(order[0]), col(order[1]));
    let values = [
        a[order[0]][order[0]],
        a[order[1]][order[1]],
        a[order[2]][order[2]],
    ];
    (values, DMat3::from_cols(c0, c1, c0.cross(c1)))
}

/// Quaternion (w, x, y, z) of a rotation matrix.
fn quaternion_of(r: Mat3) -> [f32; 4] {
    let q = Quat::from_mat3(&r).normalize();
    [q.w, q.x, q.y, q.z]
}

/// EM fit of a K-component Gaussian mixture (full covariances) to `points`, returned as
/// ellipsoids [K, 10]: centre = mean, axes along the covariance's eigenvectors with semi-axes
/// sqrt(3 eigenvalue) (a surface sample of an ellipsoid of semi-axis a has variance a^2 / 3
/// along it), largest first. Initial means by farthest-point sampling, so the fit is
/// deterministic.
pub fn fit_gaussian_mixture(points: &[[f32; 3]], parts: u32, iterations: u32) -> Result<Vec<f32>, GpuError> {
    fit_gaussian_mixture_from(points, parts, None, iterations)
}

/// `fit_gaussian_mixture` started from `start` ellipsoids [K, 10] (means at their centres,
/// covariances M M^T / 3, the inverse of the output mapping) instead of farthest points, so
/// component i of the result is the one that grew from ellipsoid i: started from the source's
/// ellipsoids carried onto the target, the target's parts come out in the source's order.
pub fn fit_gaussian_mixture_from(
    points: &[[f32; 3]],
    parts: u32,
    start: Option<&[f32]>,
    iterations: u32,
) -> Result<Vec<f32>, GpuError> {
    let k = parts as usize;
    if k == 0 || k > MAX_PARTS as usize || points.len() < k {
        return Err(GpuError::Limit(format!(
            "cannot fit {k} parts to {} points",
            points.len()
        )));
    }
    let x: Vec<DVec3> = points.iter().map(|p| Vec3::from(*p).as_dvec3()).collect();
    let n = x.len();
    let centroid = x.iter().sum::<DVec3>() / n as f64;
    let mut means = Vec::with_capacity(k);
    let mut nearest = vec![f64::INFINITY; n];
    let mut next = (0..n)
        .min_by(|&i, &j| (x[i] - centroid).length().total_cmp(&(x[j] - centroid).length()))
        .unwrap_or(0);
    for _ in 0..k {
        means.push(x[next]);
        for (d, p) in nearest.iter_mut().zip(&x) {
            *d = d.min((*p - x[next]).length_squared());
        }
        next = (0..n)
            .max_by(|&i, &j| nearest[i].total_cmp(&nearest[j]))
            .unwrap_or(0);
    }
    // Regularizes near-flat parts (a cube's face) so the covariance stays invertible.
    let reg = DMat3::from_diagonal(DVec3::splat(1e-5));
    let spread = (0.25 / (k as f64).cbrt()).powi(2);
    let mut covs = vec![DMat3::from_diagonal(DVec3::splat(spread)); k];
    if let Some(start) = start {
        if start.len() != k * ELLIPSOID_STRIDE {
            return Err(GpuError::Limit(format!(
                "{} start floats for {k} parts",
                start.len()
            )));
        }
        for (j, e) in start.chunks_exact(ELLIPSOID_STRIDE).enumerate() {
            let f = crate::reference::skinning::frame(e);
            let m = (f.rotation * Mat3::from_diagonal(f.log_scale.exp())).as_dmat3();
            means[j] = Vec3::from_slice(&e[0..3]).as_dvec3();
            covs[j] = m * m.transpose() * (1.0 / 3.0) + reg;
        }
    }
    let mut mix = vec![1.0 / k as f64; k];
    let mut resp = vec![0.0f64; n * k];
    for _ in 0..iterations.max(1) {
        let inv: Vec<(DMat3, f64)> = covs
            .iter()
            .map(|c| (c.inverse(), c.determinant().max(1e-300).ln()))
            .collect();
        for i in 0..n {
            let row = &mut resp[i * k..(i + 1) * k];
            for j in 0..k {
                let d = x[i] - means[j];
                row[j] = mix[j].max(1e-300).ln() - 0.5 * (d.dot(inv[j].0 * d) + inv[j].1);
            }
            let best = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let total: f64 = row.iter().map(|l| (l - best).exp()).sum();
            for l in row.iter_mut() {
                *l = (*l - best).exp() / total;
            }
        }
        for j in 0..k {
            let w: f64 = (0..n).map(|i| resp[i * k + j]).sum();
            if w < 1e-9 {
                continue;
            }
            let mean = (0..n).map(|i| resp[i * k + j] * x[i]).sum::<DVec3>() / w;
            let mut c = DMat3::ZERO;
            for i in 0..n {
                let d = x[i] - mean;
                c += DMat3::from_cols(d * d.x, d * d.y, d * d.z) * resp[i * k + j];
            }
            means[j] = mean;
            covs[j] = c * (1.0 / w) + reg;
            mix[j] = w / n as f64;
        }
    }
    let mut out = Vec::with_capacity(k * ELLIPSOID_STRIDE);
    for j in 0..k {
        let (values, vectors) = symmetric_eigen(covs[j]);
        let log_scale = values.map(|v| (0.5 * (3.0 * v.max(1e-8)).ln()) as f32);
        out.extend(ellipsoid(
            means[j].as_vec3().into(),
            quaternion_of(vectors.as_mat3()),
            log_scale,
        ));
    }
    Ok(out)
}

/// Minimum-cost perfect assignment (Hungarian algorithm, O(K^3)): `result[i]` is the column
/// given to row i of the square `cost`.
pub fn optimal_assignment(cost: &[Vec<f64>]) -> Vec<usize> {
    let n = cost.len();
    let inf = f64::INFINITY;
    let (mut u, mut v) = (vec![0.0; n + 1], vec![0.0; n + 1]);
    let (mut p, mut way) = (vec![0usize; n + 1], vec![0usize; n + 1]);
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![inf; n + 1];
        let mut used = vec![false; n + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let mut delta = inf;
            let mut j1 = 0;
            for j in 1..=n {
                if !used[j] {
                    let cur = cost[i0 - 1][j - 1] - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=n {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut result = vec![0; n];
    for j in 1..=n {
        if p[j] > 0 {
            result[p[j] - 1] = j - 1;
        }
    }
    result
}

/// Matches source part i to target part `result[i]`: optimal assignment on centre distance
/// plus |log-volume difference| (log-volume = sum of log-scales, up to a constant), both in
/// the normalized frame.
pub fn match_parts(source: &[f32], target: &[f32]) -> Vec<usize> {
    let cost: Vec<Vec<f64>> = source
        .chunks_exact(ELLIPSOID_STRIDE)
        .map(|s| {
            target
                .chunks_exact(ELLIPSOID_STRIDE)
                .map(|t| {
                    let d = (Vec3::from_slice(&s[0..3]) - Vec3::from_slice(&t[0..3])).length() as f64;
                    let v = (s[7..10].iter().sum::<f32>() - t[7..10].iter().sum::<f32>()).abs() as f64;
                    d + v
                })
                .collect()
        })
        .collect();
    optimal_assignment(&cost)
}

/// Per matched pair the affine taking source ellipsoid i onto target ellipsoid i, [K, 12]:
/// L = R_Q diag(a_Q / a_P) R_P^T (axis j to axis j, sorted by size, signs of R_Q's axes chosen
/// to agree with R_P's so the map turns as little as possible), ratios clamped to [1/4, 4] so
/// a badly matched part cannot blow up the blend; t = T_Q - L T_P.
pub fn affines_between(source: &[f32], target: &[f32]) -> Vec<f32> {
    let mut out = Vec::new();
    for (s, t) in source
        .chunks_exact(ELLIPSOID_STRIDE)
        .zip(target.chunks_exact(ELLIPSOID_STRIDE))
    {
        let rp = crate::reference::skinning::quat_rotation([s[3], s[4], s[5], s[6]]);
        let rq = crate::reference::skinning::quat_rotation([t[3], t[4], t[5], t[6]]);
        let mut cols = [rq.x_axis, rq.y_axis, rq.z_axis];
        let p_cols = [rp.x_axis, rp.y_axis, rp.z_axis];
        for j in 0..3 {
            if cols[j].dot(p_cols[j]) < 0.0 {
                cols[j] = -cols[j];
            }
        }
        if cols[0].cross(cols[1]).dot(cols[2]) < 0.0 {
            // Undo the flip that agrees least, so L keeps orientation.
            let j = (0..3)
                .min_by(|&a, &b| {
                    cols[a]
                        .dot(p_cols[a])
                        .abs()
                        .total_cmp(&cols[b].dot(p_cols[b]).abs())
                })
                .unwrap_or(2);
            cols[j] = -cols[j];
        }
        let ratio = Vec3::new(
            (t[7] - s[7]).exp().clamp(0.25, 4.0),
            (t[8] - s[8]).exp().clamp(0.25, 4.0),
            (t[9] - s[9]).exp().clamp(0.25, 4.0),
        );
        let l = Mat3::from_cols(cols[0], cols[1], cols[2]) * Mat3::from_diagonal(ratio) * rp.transpose();
        let tr = Vec3::from_slice(&t[0..3]) - l * Vec3::from_slice(&s[0..3]);
        for r in 0..3 {
            let row = l.row(r);
            out.extend([row.x, row.y, row.z, tr[r]]);
        }
    }
    out
}

pub(crate) async fn samples(
    gpu: &Gpu,
    mesh: &Mesh,
    count: u32,
    seed: u32,
    norm: &Normalization,
) -> Result<Vec<[f32; 3]>, GpuError> {
    Ok(sample_mesh(gpu, mesh, count, seed)
        .await?
        .points
        .iter()
        .map(|p| norm.apply(*p))
        .collect())
}

/// One evaluation of the fit loss and its gradient on the GPU: (loss terms, d_ellipsoids,
/// d_affines). Terms: [D_part(phi(P), Q), D_part(xi(P), P), D_sym(phi(P)), D_sym(xi(P)),
/// Ch(phi(P), Q)]. Also the geometry network's training loss (`train`), where the source's
/// part labels are given (`source_labels`) instead of taken from the skinning weights' argmax.
pub(crate) struct Problem<'a> {
    pub(crate) gpu: &'a Gpu,
    pub(crate) parts: u32,
    pub(crate) count: u32,
    pub(crate) source: wgpu::Buffer,
    pub(crate) source_labels: Option<wgpu::Buffer>,
    pub(crate) normals: wgpu::Buffer,
    pub(crate) target: wgpu::Buffer,
    pub(crate) target_labels: wgpu::Buffer,
    pub(crate) target_count: u32,
    pub(crate) sphere: wgpu::Buffer,
    pub(crate) per_part: u32,
    /// the target's symmetry plane, for D_sym(phi(P)) (the warped cloud lives in the target's
    /// frame) and the source's, for D_sym(xi(P)) (the ellipsoids live in the source's)
    pub(crate) target_plane: Plane,
    pub(crate) source_plane: Plane,
    pub(crate) alpha: f32,
}

impl<'a> Problem<'a> {
    /// The problem for source samples `p` (labels `p_labels`, or None for the skinning
    /// argmax) and target samples `q` with labels `q_labels`, all in one frame.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn new(
        gpu: &'a Gpu,
        parts: u32,
        p: &[[f32; 3]],
        p_labels: Option<&[u32]>,
        q: &[[f32; 3]],
        q_labels: &[u32],
        planes: (Plane, Plane),
        alpha: f32,
    ) -> Result<Problem<'a>, GpuError> {
        let count = crate::geometry::fixed_point::count_u32("source samples", p.len())?;
        let per_part = (count / parts).max(1);
        Ok(Problem {
            gpu,
            parts,
            count,
            source: gpu.storage("fit source samples", p)?,
            source_labels: p_labels
                .map(|l| gpu.storage("fit source labels", l))
                .transpose()?,
            normals: gpu.storage("fit source normals", &vec![[0.0f32, 1.0, 0.0]; p.len()])?,
            target: gpu.storage("fit target samples", q)?,
            target_labels: gpu.storage("fit target labels", q_labels)?,
            target_count: crate::geometry::fixed_point::count_u32("target samples", q.len())?,
            sphere: gpu.storage("fit unit sphere", &unit_sphere_samples(per_part))?,
            per_part,
            source_plane: planes.0,
            target_plane: planes.1,
            alpha,
        })
    }

    pub(crate) async fn evaluate(
        &self,
        e: &[f32],
        a: &[f32],
        gradients: bool,
    ) -> Result<([f32; 5], Vec<f32>, Vec<f32>), GpuError> {
        let gpu = self.gpu;
        let (k, n) = (self.parts, self.count);
        let eb = gpu.storage("fit ellipsoids", e)?;
        let ab = gpu.storage("fit affines", a)?;
        let mut enc = gpu.encoder();
        let skin = skinning::skinning_forward(gpu, &mut enc, &self.source, n, &eb, k, LAMBDA)?;
        let source_labels = self.source_labels.as_ref().unwrap_or(&skin.labels);
        let warped = warp::warp_forward(
            gpu,
            &mut enc,
            &self.source,
            &self.normals,
            &skin.weights,
            &ab,
            n,
            k,
        )?;
        let fit = chamfer::chamfer_forward(
            gpu,
            &mut enc,
            &warped.points,
            Some(source_labels),
            n,
            &self.target,
            Some(&self.target_labels),
            self.target_count,
            k,
            DEFAULT_EPS,
        )?;
        let xi =
            ellipsoid_surface::ellipsoid_surface_forward(gpu, &mut enc, &eb, k, &self.sphere, self.per_part)?;
        let cover = chamfer::chamfer_forward(
            gpu,
            &mut enc,
            &xi.points,
            Some(&xi.labels),
            xi.count,
            &self.source,
            Some(source_labels),
            n,
            k,
            DEFAULT_EPS,
        )?;
        let sym_warped =
            chamfer::symmetry_forward(gpu, &mut enc, &warped.points, n, self.target_plane, DEFAULT_EPS)?;
        let sym_xi = chamfer::symmetry_forward(
            gpu,
            &mut enc,
            &xi.points,
            xi.count,
            self.source_plane,
            DEFAULT_EPS,
        )?;
        let d_e = gpu.storage_zeroed("fit d_ellipsoids", k as u64 * 40)?;
        let d_a = gpu.storage_zeroed("fit d_affines", k as u64 * 48)?;
        if gradients {
            let d_warped = gpu.storage_zeroed("fit d_warped", n as u64 * 12)?;
            let d_xi = gpu.storage_zeroed("fit d_xi", xi.count as u64 * 12)?;
            let unused = gpu.storage_zeroed("fit unused gradient", n.max(self.target_count) as u64 * 12)?;
            let d_weights = gpu.storage_zeroed("fit d_weights", (n * k) as u64 * 4)?;
            chamfer::chamfer_backward(
                gpu,
                &mut enc,
                &warped.points,
                &self.target,
                &fit,
                1.0,
                &d_warped,
                &unused,
            )?;
            chamfer::symmetry_backward(gpu, &mut enc, &warped.points, &sym_warped, self.alpha, &d_warped)?;
            chamfer::chamfer_backward(
                gpu,
                &mut enc,
                &xi.points,
                &self.source,
                &cover,
                1.0,
                &d_xi,
                &unused,
            )?;
            chamfer::symmetry_backward(gpu, &mut enc, &xi.points, &sym_xi, self.alpha, &d_xi)?;
            ellipsoid_surface::ellipsoid_surface_backward(
                gpu,
                &mut enc,
                &eb,
                k,
                &self.sphere,
                self.per_part,
                &d_xi,
                &d_e,
            )?;
            warp::warp_backward(
                gpu,
                &mut enc,
                &self.source,
                &skin.weights,
                &ab,
                &d_warped,
                n,
                k,
                &d_weights,
                &d_a,
            )?;
            skinning::skinning_backward(gpu, &mut enc, &self.source, &eb, &skin, &d_weights, &d_e)?;
        }
        gpu.submit(enc);
        let mut terms = [0.0f32; 5];
        for (t, b) in terms.iter_mut().zip([
            &fit.loss,
            &cover.loss,
            &sym_warped.matches.loss,
            &sym_xi.matches.loss,
        ]) {
            *t = gpu.read::<f32>(b).await?.first().copied().unwrap_or(f32::NAN);
        }
        // D_part's global term, Ch(phi(P), Q): what picks the iterate that is returned.
        terms[4] = gpu
            .read::<f32>(&fit.loss)
            .await?
            .get(1)
            .copied()
            .unwrap_or(f32::NAN);
        let mut de: Vec<f32> = gpu.read(&d_e).await?;
        let mut da: Vec<f32> = gpu.read(&d_a).await?;
        de.truncate(e.len());
        da.truncate(a.len());
        Ok((terms, de, da))
    }

    pub(crate) fn total(&self, terms: [f32; 5]) -> f32 {
        terms[0] + terms[1] + self.alpha * (terms[2] + terms[3])
    }
}

/// What `fit_warp_traced` reports besides the mesh.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FitTrace {
    /// Ch(phi(P), Q) before the first step, then after each (`total_steps` + 1 entries; the
    /// solve's on the dense CPU clouds, the Adam steps' on the GPU's)
    pub losses: Vec<f32>,
    /// the target's symmetry plane, in the common frame
    pub plane: Option<Plane>,
    /// the source's symmetry plane, in its normalized frame
    pub source_plane: Option<Plane>,
    /// true when the matched-ellipsoid affines started lower than the global affine
    pub matched_init: bool,
    /// the yaw (radians) the target was turned by
    pub target_yaw: f32,
    /// the best global affine, normalized source to aligned target (rows of [L | t])
    pub global_affine: [f32; 12],
    /// [K, 10] the skinning ellipsoids, in the source's normalized frame (`part_colored`)
    pub ellipsoids: Vec<f32>,
}

/// Fit mode: warps `source` towards `target` and returns the warped source, in the source's
/// own frame and scale, with its topology, UVs and materials unchanged. Native: blocks on
/// `fit_warp_async`.
#[cfg(not(target_arch = "wasm32"))]
pub fn fit_warp(gpu: &Gpu, source: &Mesh, target: &Mesh, params: FitParams) -> Result<Mesh, Error> {
    fit_warp_traced(gpu, source, target, params).map(|(m, _)| m)
}

/// Native: blocks on `fit_warp_async`, also returning the loss curve.
#[cfg(not(target_arch = "wasm32"))]
pub fn fit_warp_traced(
    gpu: &Gpu,
    source: &Mesh,
    target: &Mesh,
    params: FitParams,
) -> Result<(Mesh, FitTrace), Error> {
    pollster::block_on(fit_warp_async(gpu, source, target, params, &mut |_, _| true))
}

/// `fit_warp` for the browser (await it; it reads back a few scalars per step), with the
/// loss curve. `on_step(step, loss)` is called after each of the `params.steps` steps (for
/// progress bars and live loss plots); returning false cancels the fit
/// (`GpuError::Cancelled`). In the browser each step ends by yielding to the event loop, so
/// the page paints and handles a Cancel click between steps.
pub async fn fit_warp_async(
    gpu: &Gpu,
    source: &Mesh,
    target: &Mesh,
    params: FitParams,
    on_step: &mut dyn FnMut(u32, f32) -> bool,
) -> Result<(Mesh, FitTrace), Error> {
    let (state, trace) = fit_async(gpu, source, target, params, on_step).await?;
    Ok((state.warp(source).await?, trace))
}

/// A finished fit: the field's parameters and the loss that judged them, kept for the joint
/// stage (`geometry::joint`), which goes on optimizing the affines through renders.
pub struct FitState<'a> {
    pub(crate) problem: Problem<'a>,
    /// the source's normalization (the field acts in its frame)
    pub norm: Normalization,
    /// [K, 10], fixed in fit mode
    pub ellipsoids: Vec<f32>,
    /// [K, 12], the fitted affines
    pub affines: Vec<f32>,
    /// [K, 12], what `regularize` pulls towards: the solved field at the chosen strength
    /// (every part at the global affine when the direct solver is off)
    pub globals: Vec<f32>,
    pub params: FitParams,
}

impl FitState<'_> {
    /// The fitted field applied to every vertex of `source`, in the source's frame.
    pub async fn warp(&self, source: &Mesh) -> Result<Mesh, GpuError> {
        warp_mesh(
            self.problem.gpu,
            source,
            &self.norm,
            &self.ellipsoids,
            &self.affines,
        )
        .await
    }

    /// The fit loss (with the regularizer) at `affines`, and its gradient with respect to them.
    pub async fn loss_and_grad(&self, affines: &[f32]) -> Result<(f32, Vec<f32>), GpuError> {
        let (terms, _, mut da) = self.problem.evaluate(&self.ellipsoids, affines, true).await?;
        let reg = regularize(affines, &self.globals, self.params.affine_regularization, &mut da);
        Ok((self.problem.total(terms) + reg, da))
    }
}

/// Fit mode up to the mesh: `fit_warp_async`'s work, returning the field rather than the
/// warped mesh.
pub async fn fit_async<'a>(
    gpu: &'a Gpu,
    source: &Mesh,
    target: &Mesh,
    params: FitParams,
    on_step: &mut dyn FnMut(u32, f32) -> bool,
) -> Result<(FitState<'a>, FitTrace), Error> {
    fit_async_observed(gpu, source, target, params, on_step, &mut |_, _| true).await
}

/// How many parts `fit_async_observed` reports its preparation in (sampling, the global
/// affine, the two mixtures, the symmetry planes and detail probe, the starting field judged).
pub const PREPARE_PARTS: u32 = 6;

/// `fit_async`, also calling `on_prepare(done, PREPARE_PARTS)` after each part of the work
/// before the first step, and yielding to the event loop there (so the page paints and takes a
/// Cancel during it); returning false cancels.
pub async fn fit_async_observed<'a>(
    gpu: &'a Gpu,
    source: &Mesh,
    target: &Mesh,
    params: FitParams,
    on_step: &mut dyn FnMut(u32, f32) -> bool,
    on_prepare: &mut dyn FnMut(u32, u32) -> bool,
) -> Result<(FitState<'a>, FitTrace), Error> {
    let mut prepared = 0;
    macro_rules! prepared {
        () => {
            prepared += 1;
            if !on_prepare(prepared, PREPARE_PARTS) {
                return Err(GpuError::Cancelled.into());
            }
            crate::gpu::yield_now().await;
        };
    }
    let k = params.parts;
    skinning::validate_parts(k, LAMBDA)?;
    if params.points < 16 * k {
        return Err(Error::usage(format!(
            "{} points are too few for {k} parts",
            params.points
        )));
    }
    let ns = Normalization::of(source)?;
    let p = samples(gpu, source, params.points, params.seed, &ns).await?;
    let q_raw = samples(
        gpu,
        target,
        params.points,
        params.seed.wrapping_add(1),
        &Normalization {
            centre: [0.0; 3],
            scale: 1.0,
        },
    )
    .await?;
    prepared!();
    let frame = align::align_target(&p, &target.positions, &q_raw, params.target_yaw)?;
    let q: Vec<[f32; 3]> = q_raw.iter().map(|x| frame.apply(*x)).collect();
    // The global affine, the start of every part's, from a denser cloud than the GPU's (the
    // IRLS fit settles to within the sampling noise of the cloud it sees, and with 2,048
    // points that noise is as large as what the parts then gain).
    let dense = |mesh: &Mesh, salt: u32| -> Result<Vec<[f32; 3]>, GpuError> {
        let n = params.points.max(GLOBAL_AFFINE_POINTS);
        Ok(crate::reference::sample::sample_surface(mesh, n, params.seed.wrapping_add(salt))?.points)
    };
    let p_dense: Vec<[f32; 3]> = dense(source, 2)?.iter().map(|x| ns.apply(*x)).collect();
    let q_dense: Vec<[f32; 3]> = dense(target, 3)?.iter().map(|x| frame.apply(*x)).collect();
    let (global, _) = eval::fit_affine(&p_dense, &q_dense, 50);
    prepared!();
    let e_source = fit_gaussian_mixture(&p, k, params.em_iterations)?;
    prepared!();
    let carried = map_ellipsoids(&e_source, &global);
    // EM on the target started from the source's parts carried over by the global affine:
    // farthest-point starts on two different shapes give two unrelated decompositions (a
    // head against half a neck), and the per-part Chamfer then pulls parts across the body.
    let e_target = if params.carried_em {
        fit_gaussian_mixture_from(&q, k, Some(&carried), params.em_iterations)?
    } else {
        fit_gaussian_mixture(&q, k, params.em_iterations)?
    };
    // Parts are matched after the global affine has taken the source's proportions to the
    // target's, so centre distances compare like with like (a stocky body's legs against a
    // tall one's), not the raw normalized frames.
    let assignment = match_parts(&carried, &e_target);
    // Target part i is the one matched to source part i.
    let e_matched_em: Vec<f32> = assignment
        .iter()
        .flat_map(|&j| e_target[j * ELLIPSOID_STRIDE..(j + 1) * ELLIPSOID_STRIDE].to_vec())
        .collect();
    let e_matched = e_matched_em.clone();
    // The weights' width: EM ellipsoids under the paper's lambda blend every part into every
    // other (each Gaussian 3.5 standard deviations wide), which makes the field a global
    // affine in effect; `weight_width` 1 gives the mixture's own responsibilities.
    let e_skin = skinning_ellipsoids(&e_source, params.weight_width);
    let e_matched = skinning_ellipsoids(&e_matched, params.weight_width);
    let (_, target_labels) = crate::reference::skinning::skinning_forward(&q, &e_matched, LAMBDA)?;
    prepared!();
    let (source_plane, _) = align::detect_symmetry_plane(&p)?;
    let (target_plane, _) = align::detect_symmetry_plane(&q)?;
    let per_part = (params.points / k).max(1);
    let problem = Problem {
        gpu,
        parts: k,
        count: params.points,
        source: gpu.storage("fit source samples", &p)?,
        source_labels: None,
        normals: gpu.storage("fit source normals", &vec![[0.0f32, 1.0, 0.0]; p.len()])?,
        target: gpu.storage("fit target samples", &q)?,
        target_labels: gpu.storage("fit target labels", &target_labels)?,
        target_count: q.len() as u32,
        sphere: gpu.storage("fit unit sphere", &unit_sphere_samples(per_part))?,
        per_part,
        target_plane,
        source_plane,
        alpha: params.symmetry_weight,
    };
    let mut e = e_skin;
    let mut globals: Vec<f32> = (0..k).flat_map(|_| global).collect();
    let global_field = globals.clone();
    // The source's own vertices (normalized), to check the field for folds and lost detail.
    let vertices: Vec<[f32; 3]> = source.positions.iter().map(|x| ns.apply(*x)).collect();
    let detail = eval::DetailProbe::new(source);
    let affine_detail = {
        let moved: Vec<[f32; 3]> = vertices.iter().map(|x| eval::apply_affine(&global, *x)).collect();
        detail.change(source, &moved)
    };
    let detail_allowance = (1.5 * affine_detail).max(affine_detail + 0.05);
    prepared!();
    let matched = affines_between(&e_source, &e_matched_em);
    let (t_global, _, _) = problem.evaluate(&e, &globals, false).await?;
    let (t_matched, _, _) = problem.evaluate(&e, &matched, false).await?;
    let matched_init = params.init == FitInit::Best && problem.total(t_matched) < problem.total(t_global);
    prepared!();
    debug_assert_eq!(prepared, PREPARE_PARTS);
    let mut a = if matched_init { matched } else { globals.clone() };
    let mut losses = Vec::with_capacity(params.total_steps() as usize + 1);
    let mut solved = 0;
    if params.steps > 0 {
        // The direct solver on the dense clouds (less sampling noise than the GPU's).
        let (p_weights, p_labels) = crate::reference::skinning::skinning_forward(&p_dense, &e, LAMBDA)?;
        let (_, q_labels) = crate::reference::skinning::skinning_forward(&q_dense, &e_matched, LAMBDA)?;
        let mut solve_params = solve::SolveParams {
            iterations: params.steps,
            part_weight: params.part_weight,
            stiffness: params.stiffness,
            smoothness: params.smoothness,
        };
        let (v_weights, _) = crate::reference::skinning::skinning_forward(&vertices, &e, LAMBDA)?;
        let mut attempt = 0;
        // Iterations of the first solve: one progress step each (re-solves against folds run
        // their own budget, between progress steps).
        let mut used = 0u32;
        let best = loop {
            let solver = solve::PartSolver::new(
                &p_dense,
                &p_weights,
                &p_labels,
                &q_dense,
                &q_labels,
                &globals,
                solve_params,
            );
            let mut it = solver.judge(a.clone());
            if attempt == 0 {
                losses.push(it.objective.chamfer as f32);
            }
            // The solve's loop (`PartSolver::solve`) unrolled here, so the page can paint and
            // take a Cancel between iterations.
            for _ in 0..params.steps {
                let converged;
                (it, converged) = solver.advance(it);
                if converged {
                    break;
                }
                if attempt == 0 {
                    used += 1;
                    losses.push(it.objective.chamfer as f32);
                    if !on_step(used, it.objective.chamfer as f32) {
                        return Err(GpuError::Cancelled.into());
                    }
                }
                crate::gpu::yield_now().await;
            }
            // Never fold: where the field turns a triangle of the source over (or bends its
            // surface much more than the global affine does), the parts disagree too sharply
            // where their weights overlap; solve again from the start with a stronger pull
            // towards agreement.
            // Out of re-solves: `unfold` below checks (and mends) this field anyway.
            if attempt == params.fold_retries {
                break it;
            }
            let (warped, _) =
                crate::reference::warp::warp_forward(&vertices, &source.normals, &v_weights, &it.affines)?;
            let flips = crate::geometry::known::flipped_between(&source.triangles, &vertices, &warped);
            // Keep detail too: the surface's dihedral angles may change by at most
            // max(1.5x, + 0.05 rad) of what the global affine changes them by.
            let detail = detail.change(source, &warped);
            if flips == 0 && detail <= detail_allowance {
                break it;
            }
            attempt += 1;
            solve_params.smoothness = (solve_params.smoothness * 3.0).max(FOLD_SMOOTHNESS);
            log::info!(
                "fit: {flips} flipped triangles, detail change {detail:.3} rad (allowed {detail_allowance:.3}); \
                 solving again with smoothness {}",
                solve_params.smoothness
            );
        };
        // Converged before the budget: the rest of it goes to Adam steps (below).
        solved = used;
        a = best.affines;
        // The joint stage and the Adam steps below keep the parts near the solved field.
        globals = a.clone();
        crate::gpu::yield_now().await;
    }
    // Every step of the budget does work, so progress counts to `total_steps` exactly: what
    // the solve did not need refines the solved field on the GPU loss.
    let done = solved;
    let adam_steps = params.total_steps() - solved;

    let mut adam_e = Adam::new(e.len(), params.ellipsoid_lr);
    let mut adam_a = Adam::new(a.len(), params.lr);
    // The iterate with the lowest Ch(phi(P), Q) is the one returned (the start included). With
    // parts that do not correspond one to one (a stocky animal's 8 parts against a
    // giraffe's), D_part can keep falling while the shape as a whole drifts from the target;
    // the global term is the one a user sees.
    let mut best: Option<(f32, Vec<f32>, Vec<f32>)> = None;
    for step in 0..adam_steps {
        let (terms, de, mut da) = problem.evaluate(&e, &a, true).await?;
        if params.keep_best && best.as_ref().is_none_or(|b| terms[4] < b.0) {
            best = Some((terms[4], e.clone(), a.clone()));
        }
        regularize(&a, &globals, params.affine_regularization, &mut da);
        // One entry per step, after it: this evaluation is the previous step's result (or,
        // with no solve, the start).
        if step > 0 || losses.is_empty() {
            losses.push(terms[4]);
        }
        if !on_step(done + step + 1, terms[4]) {
            return Err(GpuError::Cancelled.into());
        }
        crate::gpu::yield_now().await;
        if params.ellipsoid_lr > 0.0 {
            adam_e
                .step(&mut e, &de)
                .map_err(|err| GpuError::Failed(err.to_string()))?;
        }
        adam_a
            .step(&mut a, &da)
            .map_err(|err| GpuError::Failed(err.to_string()))?;
        for part in e.chunks_exact_mut(ELLIPSOID_STRIDE) {
            // Keep the quaternion near unit length (its gradient is tangent, so the norm only
            // drifts) and the scales within the shape.
            let n = (part[3..7].iter().map(|v| v * v).sum::<f32>()).sqrt().max(1e-6);
            part[3..7].iter_mut().for_each(|v| *v /= n);
            part[7..10].iter_mut().for_each(|v| *v = v.clamp(-7.0, 0.5));
        }
    }
    let (terms, _, _) = problem.evaluate(&e, &a, false).await?;
    if adam_steps > 0 {
        losses.push(terms[4]);
    }
    if let Some((c, be, ba)) = best {
        if c < terms[4] {
            (e, a) = (be, ba);
        }
    }
    // Whatever the re-solves and the Adam steps left, the field returned never folds.
    let (unfolded, share) = unfold(
        source,
        &vertices,
        &e,
        &a,
        &global_field,
        &detail,
        detail_allowance,
    )?;
    if share < 1.0 {
        log::info!("fit: the solved field folds or loses detail; kept {share:.3} of the folding parts' departure from the global affine");
        a = unfolded;
        globals = a.clone();
    }
    if params.strength != 1.0 {
        a = strength::at_strength(&a, &e, params.strength);
        globals = a.clone();
    }

    Ok((
        FitState {
            problem,
            norm: ns,
            ellipsoids: e.clone(),
            affines: a,
            globals,
            params,
        },
        FitTrace {
            losses,
            plane: Some(target_plane),
            source_plane: Some(source_plane),
            matched_init,
            target_yaw: frame.yaw,
            global_affine: global,
            ellipsoids: e,
        },
    ))
}

/// Halvings per part in `unfold` before every part falls back to the global affine.
const UNFOLD_HALVINGS: u32 = 8;
/// Bisection steps per part by which `unfold` gives each part back what it can of its
/// departure after the halvings (0: none).
const UNFOLD_REGROW_STEPS: u32 = 4;
/// The share of the detail allowance the give-back may use: it stops short of the limit, which
/// the fit measures against its own global affine and an evaluation against another (one
/// evaluation case came out 0.059 against a 0.058 limit when it went to the edge).
const UNFOLD_REGROW_DETAIL: f32 = 0.95;
/// A part takes part in a fold where its weight at one of the folded triangle's corners is at
/// least this.
const UNFOLD_WEIGHT: f32 = 0.1;

/// `affines` with the parts that fold the source drawn towards `global_field` (every part's
/// affine the global one): part k becomes A_g + t_k (A_k - A_g). Every t_k starts at 1; while
/// the field turns triangles of `source` over, the t of each part weighing at least
/// `UNFOLD_WEIGHT` at a corner of a turned triangle is halved (the parts far from the fold keep
/// their whole departure); while it changes the dihedral angles by more than `allowance`,
/// every t is. After `UNFOLD_HALVINGS` rounds every part is the global affine, which folds
/// nothing. Then each part in turn takes back what it can (`UNFOLD_REGROW_STEPS`), so a part
/// that was halved only for sharing a fold with another keeps its departure. `vertices` are
/// the source's, normalized; returns the affines and the smallest t (1: `affines` as they
/// were).
pub fn unfold(
    source: &Mesh,
    vertices: &[[f32; 3]],
    ellipsoids: &[f32],
    affines: &[f32],
    global_field: &[f32],
    detail: &eval::DetailProbe,
    allowance: f32,
) -> Result<(Vec<f32>, f32), Error> {
    let k = ellipsoids.len() / ELLIPSOID_STRIDE;
    let (weights, _) = crate::reference::skinning::skinning_forward(vertices, ellipsoids, LAMBDA)?;
    let at = |t: &[f32]| -> Vec<f32> {
        affines
            .iter()
            .zip(global_field)
            .enumerate()
            .map(|(i, (a, g))| g + t[i / AFFINE_STRIDE] * (a - g))
            .collect()
    };
    // The folded triangles of the field at `t`, and whether it is kept (none, detail kept).
    let judge = |t: &[f32], allowance: f32| -> Result<(Vec<usize>, bool), Error> {
        let (warped, _) = crate::reference::warp::warp_forward(vertices, &source.normals, &weights, &at(t))?;
        let folded = crate::geometry::known::flipped_list(&source.triangles, vertices, &warped);
        let kept = folded.is_empty() && detail.change(source, &warped) <= allowance;
        Ok((folded, kept))
    };
    let mut t = vec![1.0f32; k];
    for _ in 0..=UNFOLD_HALVINGS {
        let (folded, kept) = judge(&t, allowance)?;
        if kept {
            // Halving every part at a fold also halves the parts that only shared it with
            // the one that folds: each part in turn (the others as they are) gets back what it
            // can of its departure, its whole one if that keeps the field, else by bisection
            // between its t and 1.
            for part in 0..k {
                let (mut lo, mut hi) = (t[part], 1.0f32);
                let mut trial = t.clone();
                for step in 0..UNFOLD_REGROW_STEPS {
                    if hi <= lo {
                        break;
                    }
                    trial[part] = if step == 0 { hi } else { 0.5 * (lo + hi) };
                    if judge(&trial, UNFOLD_REGROW_DETAIL * allowance)?.1 {
                        lo = trial[part];
                    } else {
                        hi = trial[part];
                    }
                }
                t[part] = lo;
            }
            return Ok((at(&t), t.iter().copied().fold(1.0, f32::min)));
        }
        let mut halve = vec![folded.is_empty(); k];
        for &f in &folded {
            for &v in &source.triangles[f] {
                let w = &weights[v as usize * k..(v as usize + 1) * k];
                for (h, &wk) in halve.iter_mut().zip(w) {
                    *h |= wk >= UNFOLD_WEIGHT;
                }
            }
        }
        for (tk, h) in t.iter_mut().zip(halve) {
            if h {
                *tk *= 0.5;
            }
        }
    }
    Ok((global_field.to_vec(), 0.0))
}

/// The regularizer beta * sum_i |L_i - L_g|_F^2 on the affines' linear parts (L_g the global
/// affine's): returns its value and adds its gradient to `grad`. It keeps each part's affine
/// near the shape-wide one, so parts stretch and shift but do not turn or shear against their
/// neighbours, which is what folds the surface where two parts' weights cross.
pub(crate) fn regularize(a: &[f32], globals: &[f32], beta: f32, grad: &mut [f32]) -> f32 {
    let mut total = 0.0;
    for (i, ((x, g), d)) in a.iter().zip(globals).zip(grad.iter_mut()).enumerate() {
        if i % AFFINE_STRIDE % 4 == 3 {
            continue; // translations are free
        }
        total += beta * (x - g) * (x - g);
        *d += 2.0 * beta * (x - g);
    }
    total
}

/// Ellipsoids [K, 10] mapped by an affine (rows of [L | t]): centre A c, and the ellipsoid
/// L M (M = R S) re-expressed as rotation and axis scales (eigen-decomposition of L M M^T L^T).
pub fn map_ellipsoids(ellipsoids: &[f32], affine: &[f32; 12]) -> Vec<f32> {
    let l = Mat3::from_cols_array(&[
        affine[0], affine[4], affine[8], affine[1], affine[5], affine[9], affine[2], affine[6], affine[10],
    ])
    .as_dmat3();
    let mut out = Vec::with_capacity(ellipsoids.len());
    for e in ellipsoids.chunks_exact(ELLIPSOID_STRIDE) {
        let f = crate::reference::skinning::frame(e);
        let m = l * (f.rotation * Mat3::from_diagonal(f.log_scale.exp())).as_dmat3();
        let (values, vectors) = symmetric_eigen(m * m.transpose());
        let log_scale = values.map(|v| (0.5 * v.max(1e-16).ln()) as f32);
        out.extend(ellipsoid(
            eval::apply_affine(affine, [e[0], e[1], e[2]]),
            quaternion_of(vectors.as_mat3()),
            log_scale,
        ));
    }
    out
}

/// Applies the fitted field to every vertex of `source` (normalized by `norm`), returning the
/// mesh in the source's frame.
pub async fn warp_mesh(
    gpu: &Gpu,
    source: &Mesh,
    norm: &Normalization,
    ellipsoids: &[f32],
    affines: &[f32],
) -> Result<Mesh, GpuError> {
    let k = (ellipsoids.len() / ELLIPSOID_STRIDE) as u32;
    if affines.len() != k as usize * AFFINE_STRIDE {
        return Err(GpuError::Limit(format!(
            "{} affine floats for {k} parts",
            affines.len()
        )));
    }
    let n = crate::geometry::fixed_point::count_u32("source vertices", source.vertex_count())?;
    let mut out = source.clone();
    if n == 0 {
        return Ok(out);
    }
    let positions: Vec<[f32; 3]> = source.positions.iter().map(|p| norm.apply(*p)).collect();
    let pb = gpu.storage("warp vertices", &positions)?;
    let nb = gpu.storage("warp vertex normals", &source.normals)?;
    let eb = gpu.storage("warp ellipsoids", ellipsoids)?;
    let ab = gpu.storage("warp affines", affines)?;
    let mut enc = gpu.encoder();
    let skin = skinning::skinning_forward(gpu, &mut enc, &pb, n, &eb, k, LAMBDA)?;
    let warped = warp::warp_forward(gpu, &mut enc, &pb, &nb, &skin.weights, &ab, n, k)?;
    gpu.submit(enc);
    let p: Vec<[f32; 3]> = gpu.read(&warped.points).await?;
    let nrm: Vec<[f32; 3]> = gpu.read(&warped.normals).await?;
    out.positions = p.iter().take(n as usize).map(|x| norm.invert(*x)).collect();
    out.normals = nrm.into_iter().take(n as usize).collect();
    gpu.take_errors()?;
    Ok(out)
}

/// A copy of `mesh` coloured by part for contact sheets: each vertex takes the colour of its
/// largest skinning weight under `ellipsoids` (in the frame `norm` maps the mesh to), through
/// one palette texture that replaces every material.
pub fn part_colored(mesh: &Mesh, norm: &Normalization, ellipsoids: &[f32]) -> Result<Mesh, GpuError> {
    const PALETTE: [[u8; 3]; 8] = [
        [228, 26, 28],
        [55, 126, 184],
        [77, 175, 74],
        [152, 78, 163],
        [255, 127, 0],
        [230, 220, 50],
        [166, 86, 40],
        [247, 129, 191],
    ];
    let x: Vec<[f32; 3]> = mesh.positions.iter().map(|p| norm.apply(*p)).collect();
    let (_, labels) = crate::reference::skinning::skinning_forward(&x, ellipsoids, LAMBDA)?;
    let k = (ellipsoids.len() / ELLIPSOID_STRIDE).max(1);
    let mut rgba = Vec::with_capacity(k * 4 * 4);
    for i in 0..k {
        let c = PALETTE[i % PALETTE.len()];
        for _ in 0..4 {
            rgba.extend([c[0], c[1], c[2], 255]);
        }
    }
    let mut out = mesh.clone();
    out.uvs = labels
        .iter()
        .map(|&l| [(l as f32 * 4.0 + 2.0) / (4 * k) as f32, 0.5])
        .collect();
    out.has_uvs = true;
    out.images = vec![crate::mesh::Image {
        name: "parts".into(),
        width: 4 * k as u32,
        height: 1,
        rgba,
    }];
    let nearest = crate::mesh::Sampler {
        wrap_s: crate::mesh::Wrap::ClampToEdge,
        wrap_t: crate::mesh::Wrap::ClampToEdge,
        mag_filter: Some(9728),
        min_filter: Some(9728),
    };
    out.materials = vec![crate::mesh::Material {
        name: "parts".into(),
        base_color_texture: Some((0, nearest)),
        double_sided: true,
        ..Default::default()
    }];
    out.primitives.iter_mut().for_each(|p| p.material = 0);
    Ok(out)
}
