//! Quality of a geometric stylization (issue 4, Quality; `stylenet eval`), on the CPU so it
//! needs no GPU and cannot share a bug with the kernels it judges:
//! - Chamfer-L1 (DESIGN.md 2.1's: Euclidean, averaged both ways, halved) of the result and of the
//!   source to the target, all in the common frame (`align`: bounding-box normalization, the
//!   target turned to its best yaw), each shape then moved by the uniform scale + translation
//!   that fits it best to the target (no rotation), so only shape differences count;
//! - the same for a baseline: the best single global affine of the source fitted to the target;
//! - the detail change: the mean absolute change of the dihedral angles between adjacent faces
//!   (adjacency through welded ids, so UV seams do not cut it) from the source to the result,
//!   and from the source to the baseline.
//!
//! The fits minimize the Chamfer-L1 by iteratively reweighted least squares (nearest
//! neighbours both ways, weights 1 / distance, a closed-form weighted solve, kept only while
//! the Chamfer drops), so they are deterministic and monotone.

use crate::error::Error;
use crate::geometry::align::{align_target, Frame};
use crate::mesh::Mesh;
use glam::{DMat4, DVec3, DVec4, Vec3};
use std::collections::HashMap;

/// Settings of `evaluate`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvalParams {
    /// surface samples per shape
    pub points: u32,
    pub seed: u32,
    /// the target's yaw in radians; None: found as `align::align_target` does
    pub target_yaw: Option<f32>,
    /// IRLS iterations of each fit
    pub iterations: u32,
}

impl Default for EvalParams {
    fn default() -> Self {
        EvalParams {
            points: 4096,
            seed: 7,
            target_yaw: None,
            iterations: 30,
        }
    }
}

/// What `evaluate` measures. Chamfer distances are in units of the normalized frame (unit
/// bounding-box diagonal); angles in radians.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct QualityReport {
    pub target_yaw_degrees: f32,
    pub chamfer_source: f32,
    pub chamfer_result: f32,
    /// chamfer_result / chamfer_source
    pub ratio_result: f32,
    pub chamfer_affine: f32,
    pub ratio_affine: f32,
    pub detail_change_result: f32,
    pub detail_change_affine: f32,
    /// the global affine baseline, rows of [L | t], normalized source to aligned target
    pub affine: [f32; 12],
    /// ratio_result < ratio_affine and detail_change_result <= max(2 x the affine's, the
    /// affine's + 0.1 rad): issue 4's bar for one pair
    pub passes_bar: bool,
}

/// The detail-change allowance of issue 4's bar for a baseline detail change `affine`.
pub fn detail_allowance(affine: f32) -> f32 {
    (2.0 * affine).max(affine + 0.1)
}

/// An R*-tree of a cloud's points, for nearest-neighbour queries.
pub(crate) struct Cloud(rstar::RTree<rstar::primitives::GeomWithData<[f32; 3], u32>>);

impl Cloud {
    pub(crate) fn new(points: &[[f32; 3]]) -> Cloud {
        Cloud(rstar::RTree::bulk_load(
            points
                .iter()
                .enumerate()
                .map(|(j, q)| rstar::primitives::GeomWithData::new(*q, j as u32))
                .collect(),
        ))
    }

    /// For each point of `a`, the index of and distance to its nearest point of the cloud.
    /// Empty cloud: index 0, distance infinity.
    pub(crate) fn nearest(&self, a: &[[f32; 3]]) -> Vec<(u32, f32)> {
        a.iter()
            .map(|p| match self.0.nearest_neighbor(*p) {
                Some(n) => (n.data, Vec3::from(*p).distance(Vec3::from(*n.geom()))),
                None => (0, f32::INFINITY),
            })
            .collect()
    }
}

/// For each point of `a`, the index of and distance to its nearest point of `b` (an R*-tree
/// of `b`; among equally near points, any one). Empty `b`: index 0, distance infinity.
pub fn nearest(a: &[[f32; 3]], b: &[[f32; 3]]) -> Vec<(u32, f32)> {
    Cloud::new(b).nearest(a)
}

/// Chamfer-L1: 0.5 (mean over a of min_b |a - b| + mean over b of min_a |a - b|). Infinity when
/// either cloud is empty.
pub fn chamfer_l1(a: &[[f32; 3]], b: &[[f32; 3]]) -> f32 {
    if a.is_empty() || b.is_empty() {
        return f32::INFINITY;
    }
    Matches::new(a, &Cloud::new(b), b).chamfer()
}

/// Nearest neighbours both ways between a cloud and a fixed one: `ab[i]` is a[i]'s in b, `ba[k]`
/// b[k]'s in a.
struct Matches {
    ab: Vec<(u32, f32)>,
    ba: Vec<(u32, f32)>,
}

impl Matches {
    fn new(a: &[[f32; 3]], b_tree: &Cloud, b: &[[f32; 3]]) -> Matches {
        Matches {
            ab: b_tree.nearest(a),
            ba: Cloud::new(a).nearest(b),
        }
    }

    fn chamfer(&self) -> f32 {
        if self.ab.is_empty() || self.ba.is_empty() {
            return f32::INFINITY;
        }
        let mean = |v: &[(u32, f32)]| v.iter().map(|x| x.1 as f64).sum::<f64>() / v.len() as f64;
        (0.5 * (mean(&self.ab) + mean(&self.ba))) as f32
    }
}

/// A 3x4 affine [L | t] as rows, the layout of `warp`'s affines.
pub fn apply_affine(a: &[f32; 12], p: [f32; 3]) -> [f32; 3] {
    [0, 1, 2].map(|r| a[4 * r] * p[0] + a[4 * r + 1] * p[1] + a[4 * r + 2] * p[2] + a[4 * r + 3])
}

pub const IDENTITY_AFFINE: [f32; 12] = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0];

/// The uniform scale s and translation t: s x + t as an affine.
fn similarity_affine(s: f64, t: DVec3) -> [f32; 12] {
    [
        s as f32, 0.0, 0.0, t.x as f32, 0.0, s as f32, 0.0, t.y as f32, 0.0, 0.0, s as f32, t.z as f32,
    ]
}

/// Correspondence pairs (x, y, weight) of the warped `x` against `q` both ways, weighted for
/// IRLS of the Euclidean (not squared) distances; the weights of each direction sum to 1, as
/// each is a mean in the Chamfer.
/// One correspondence of an IRLS step: (x, y, weight).
type Pair = (DVec3, DVec3, f64);

fn pairs(x: &[[f32; 3]], matches: &Matches, q: &[[f32; 3]]) -> Vec<Pair> {
    let w = |d: f32, n: usize| 1.0 / (d as f64).max(1e-4) / n as f64;
    let mut out = Vec::with_capacity(x.len() + q.len());
    for (i, &(j, d)) in matches.ab.iter().enumerate() {
        out.push((
            Vec3::from(x[i]).as_dvec3(),
            Vec3::from(q[j as usize]).as_dvec3(),
            w(d, x.len()),
        ));
    }
    for (k, &(i, d)) in matches.ba.iter().enumerate() {
        out.push((
            Vec3::from(x[i as usize]).as_dvec3(),
            Vec3::from(q[k]).as_dvec3(),
            w(d, q.len()),
        ));
    }
    out
}

/// Runs IRLS steps `solve(pairs) -> affine` from `start`, keeping a step only while the Chamfer
/// drops. Returns the best affine and its Chamfer. The target's tree is built once, and each
/// candidate's matches serve both its Chamfer and, when kept, the next step's pairs.
fn irls(
    x: &[[f32; 3]],
    q: &[[f32; 3]],
    start: [f32; 12],
    iterations: u32,
    solve: &dyn Fn(&[Pair]) -> Option<[f32; 12]>,
) -> ([f32; 12], f32) {
    let warp = |a: &[f32; 12]| -> Vec<[f32; 3]> { x.iter().map(|p| apply_affine(a, *p)).collect() };
    if x.is_empty() || q.is_empty() {
        return (start, f32::INFINITY);
    }
    let q_tree = Cloud::new(q);
    let mut best = start;
    let mut matches = Matches::new(&warp(&best), &q_tree, q);
    let mut best_loss = matches.chamfer();
    for _ in 0..iterations {
        let Some(next) = solve(&pairs(x, &matches, q)) else {
            break;
        };
        let next_matches = Matches::new(&warp(&next), &q_tree, q);
        let loss = next_matches.chamfer();
        // A NaN loss compares false and ends the fit too.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        if !(loss < best_loss - 1e-7) {
            break;
        }
        (best, matches, best_loss) = (next, next_matches, loss);
    }
    (best, best_loss)
}

/// The uniform scale + translation of `x` that best fits `q` by Chamfer-L1: (affine, Chamfer).
pub fn fit_similarity(x: &[[f32; 3]], q: &[[f32; 3]], iterations: u32) -> ([f32; 12], f32) {
    let solve = |pairs: &[Pair]| -> Option<[f32; 12]> {
        let total: f64 = pairs.iter().map(|p| p.2).sum();
        let mx = pairs.iter().map(|p| p.0 * p.2).sum::<DVec3>() / total;
        let my = pairs.iter().map(|p| p.1 * p.2).sum::<DVec3>() / total;
        let num: f64 = pairs.iter().map(|p| p.2 * (p.0 - mx).dot(p.1 - my)).sum();
        let den: f64 = pairs.iter().map(|p| p.2 * (p.0 - mx).length_squared()).sum();
        // A positive scale only: a mirror is not a "uniform scale".
        let s = (num / den).max(1e-3);
        s.is_finite().then(|| similarity_affine(s, my - s * mx))
    };
    irls(x, q, IDENTITY_AFFINE, iterations, &solve)
}

/// The single affine of `x` that best fits `q` by Chamfer-L1, started from the best
/// similarity: (affine, Chamfer).
pub fn fit_affine(x: &[[f32; 3]], q: &[[f32; 3]], iterations: u32) -> ([f32; 12], f32) {
    let (start, _) = fit_similarity(x, q, iterations);
    let solve = |pairs: &[Pair]| -> Option<[f32; 12]> {
        // Normal equations of min sum w |A [x; 1] - y|^2: M A^T = B, M = sum w x~ x~^T.
        let mut m = DMat4::ZERO;
        let mut b = [DVec4::ZERO; 3];
        for (x, y, w) in pairs {
            let xh = x.extend(1.0);
            m += DMat4::from_cols(xh * xh.x, xh * xh.y, xh * xh.z, xh * xh.w) * *w;
            for r in 0..3 {
                b[r] += xh * (y[r] * w);
            }
        }
        // A tiny ridge keeps a flat source (a plane: no extent along its normal) solvable.
        m += DMat4::from_diagonal(DVec4::splat(1e-9));
        if m.determinant().abs() < 1e-300 {
            return None;
        }
        let inv = m.inverse();
        let mut out = [0.0f32; 12];
        for r in 0..3 {
            let row = inv * b[r];
            out[4 * r..4 * r + 4].copy_from_slice(&[row.x as f32, row.y as f32, row.z as f32, row.w as f32]);
        }
        out.iter().all(|v| v.is_finite()).then_some(out)
    };
    irls(x, q, start, iterations, &solve)
}

/// Unit face normals of `positions` on `mesh`'s triangles, in the unit-diagonal frame; `None`
/// for degenerate ones (area below 1e-12 there: no direction to compare).
fn face_normals(mesh: &Mesh, positions: &[[f32; 3]]) -> Vec<Option<DVec3>> {
    let (lo, hi) = positions.iter().fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(lo, hi), p| (lo.min(Vec3::from(*p)), hi.max(Vec3::from(*p))),
    );
    let scale = (hi - lo).length().max(f32::MIN_POSITIVE) as f64;
    mesh.triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| Vec3::from(positions[i as usize]).as_dvec3() / scale);
            let n = (b - a).cross(c - a);
            (n.length() > 1e-12).then(|| n.normalize())
        })
        .collect()
}

/// `detail_change` of many results of one source: the source's welded edges shared by exactly
/// two triangles, and their dihedral angles (radians, 0 = flat), found once.
pub struct DetailProbe {
    /// the two faces of each such edge
    pairs: Vec<(usize, usize)>,
    before: Vec<Option<f32>>,
}

fn dihedral(normals: &[Option<DVec3>], (f, g): (usize, usize)) -> Option<f32> {
    Some(normals[f]?.dot(normals[g]?).clamp(-1.0, 1.0).acos() as f32)
}

impl DetailProbe {
    /// `mesh`'s triangles must index its vertices (`detail_change` checks).
    pub fn new(mesh: &Mesh) -> DetailProbe {
        let weld = |i: u32| mesh.welded.get(i as usize).copied().unwrap_or(i);
        let mut edges: HashMap<(u32, u32), Vec<usize>> = HashMap::new();
        for (f, t) in mesh.triangles.iter().enumerate() {
            for (i, j) in [(0, 1), (1, 2), (2, 0)] {
                let (a, b) = (weld(t[i]), weld(t[j]));
                if a != b {
                    edges.entry((a.min(b), a.max(b))).or_default().push(f);
                }
            }
        }
        let mut pairs: Vec<(usize, usize)> = edges
            .into_values()
            .filter_map(|faces| match faces[..] {
                [f, g] => Some((f, g)),
                _ => None,
            })
            .collect();
        pairs.sort_unstable();
        let normals = face_normals(mesh, &mesh.positions);
        let before = pairs.iter().map(|&p| dihedral(&normals, p)).collect();
        DetailProbe { pairs, before }
    }

    /// The mean absolute change of the dihedral angles from the source to `positions` (its
    /// topology), over the edges measurable in both.
    pub fn change(&self, mesh: &Mesh, positions: &[[f32; 3]]) -> f32 {
        let normals = face_normals(mesh, positions);
        let (mut sum, mut n) = (0.0f64, 0usize);
        for (&p, a) in self.pairs.iter().zip(&self.before) {
            if let (Some(a), Some(b)) = (a, dihedral(&normals, p)) {
                sum += (b - a).abs() as f64;
                n += 1;
            }
        }
        if n == 0 {
            0.0
        } else {
            (sum / n as f64) as f32
        }
    }
}

/// The mean absolute change of the dihedral angles (radians) from `mesh` to the same topology
/// at `positions`, over the welded edges shared by exactly two non-degenerate triangles in
/// both.
pub fn detail_change(mesh: &Mesh, positions: &[[f32; 3]]) -> Result<f32, Error> {
    if positions.len() != mesh.positions.len() {
        return Err(Error::input(format!(
            "the result has {} vertices, the source {}: not the same topology",
            positions.len(),
            mesh.positions.len()
        )));
    }
    if mesh
        .triangles
        .iter()
        .flatten()
        .any(|&i| i as usize >= positions.len() || i as usize >= mesh.positions.len())
    {
        return Err(Error::input("a triangle indexes past the vertices"));
    }
    Ok(DetailProbe::new(mesh).change(mesh, positions))
}

fn sample(mesh: &Mesh, params: &EvalParams, salt: u32) -> Result<Vec<[f32; 3]>, Error> {
    Ok(crate::reference::sample::sample_surface(mesh, params.points, params.seed.wrapping_add(salt))?.points)
}

/// Measures `result` (a warp of `source`: same topology) against `target`; see the module
/// comment for what each figure means.
pub fn evaluate(
    source: &Mesh,
    target: &Mesh,
    result: &Mesh,
    params: EvalParams,
) -> Result<QualityReport, Error> {
    if params.points == 0 {
        return Err(Error::usage("--points 0: evaluation needs at least one point"));
    }
    let fs = Frame::of_points(&source.positions, 0.0)?;
    let fr = Frame::of_points(&result.positions, 0.0)?;
    let p: Vec<[f32; 3]> = sample(source, &params, 0)?.iter().map(|x| fs.apply(*x)).collect();
    let r: Vec<[f32; 3]> = sample(result, &params, 2)?.iter().map(|x| fr.apply(*x)).collect();
    let q_raw = sample(target, &params, 1)?;
    let ft = align_target(&p, &target.positions, &q_raw, params.target_yaw)?;
    let q: Vec<[f32; 3]> = q_raw.iter().map(|x| ft.apply(*x)).collect();

    let (_, chamfer_source) = fit_similarity(&p, &q, params.iterations);
    let (_, chamfer_result) = fit_similarity(&r, &q, params.iterations);
    let (affine, _) = fit_affine(&p, &q, params.iterations);
    // The baseline is scored as the result is: its mesh sampled afresh (the same seed as the
    // result's), normalized and similarity-aligned; scoring it on the very points it was
    // fitted to would flatter it by their sampling noise.
    let baseline = affine_baseline_mesh(source, &affine)?;
    let fa = Frame::of_points(&baseline.positions, 0.0)?;
    let a: Vec<[f32; 3]> = sample(&baseline, &params, 2)?
        .iter()
        .map(|x| fa.apply(*x))
        .collect();
    let (_, chamfer_affine) = fit_similarity(&a, &q, params.iterations);
    let detail_change_result = detail_change(source, &result.positions)?;
    let detail_change_affine = detail_change(source, &baseline.positions)?;
    let ratio = |c: f32| {
        if chamfer_source > 0.0 {
            c / chamfer_source
        } else {
            1.0
        }
    };
    let (ratio_result, ratio_affine) = (ratio(chamfer_result), ratio(chamfer_affine));
    Ok(QualityReport {
        target_yaw_degrees: ft.yaw.to_degrees().rem_euclid(360.0),
        chamfer_source,
        chamfer_result,
        ratio_result,
        chamfer_affine,
        ratio_affine,
        detail_change_result,
        detail_change_affine,
        affine,
        passes_bar: ratio_result < ratio_affine
            && detail_change_result <= detail_allowance(detail_change_affine),
    })
}

/// `evaluate`'s global-affine baseline applied to `source`, in the source's own frame: what
/// the contact sheets show beside the result.
pub fn affine_baseline_mesh(source: &Mesh, affine: &[f32; 12]) -> Result<Mesh, Error> {
    let fs = Frame::of_points(&source.positions, 0.0)?;
    let mut out = source.clone();
    out.positions = source
        .positions
        .iter()
        .map(|x| fs.invert(apply_affine(affine, fs.apply(*x))))
        .collect();
    // The linear part's inverse transpose would do; recomputing is simpler and exact for flat
    // shading of the preview.
    let (v, t) = (0..out.positions.len(), 0..out.triangles.len());
    out.compute_normals(v, t);
    Ok(out)
}
