//! Fit mode's direct solver (issue 14): all K part affines at once by iteratively reweighted
//! least squares on the part-aware Chamfer-L1, the way `eval::fit_affine` fits one.
//!
//! The warp phi(p) = sum_i w_i(p) A_i [p; 1] is linear in the stacked affines Theta [4K, 3]:
//! phi(p) = f(p)^T Theta with f(p) = w(p) (x) [p; 1]. Each iteration
//! 1. warps the source samples with the current affines;
//! 2. matches them to the target both ways (nearest neighbours, R*-trees): the global term
//!    Ch(phi(P), Q) and, weighted by `part_weight`, the per-part terms Ch(phi(P_i), Q_i) of
//!    D_part (P_i by the skinning weights' argmax, Q_i the matched target parts);
//! 3. replaces each Euclidean distance d by its majorizer r^2 / (2 d0) + d0 / 2 (d0 the current
//!    distance, at least `MIN_DISTANCE`), adds `stiffness` sum_i |L_i - L_anchor,i|_F^2 (linear
//!    parts only: translations are free), and solves the normal equations [4K x 4K] in closed
//!    form (Cholesky, f64);
//! 4. keeps the step only while the objective falls, so the solve is monotone.
//!
//! Why: 100 Adam steps at a learning rate low enough not to fold the surface moved the parts
//! by a few percent of the way (issue 14: the fit's loss fell 5%); a closed-form step moves
//! every part to the least-squares optimum of its current matches at once.
//!
//! On the CPU: a few thousand points and a 32 x 32 system (K = 8) per iteration, tens of
//! milliseconds; the GPU's Chamfer kernels serve the gradient of the joint stage.

// Index loops read as the normal equations are written; `!(a < b)` also stops on NaN.
#![allow(clippy::needless_range_loop, clippy::neg_cmp_op_on_partial_ord)]

use crate::geometry::eval::Cloud;
use glam::{DVec3, Vec3};

/// The solve has converged when an iteration lowers the objective by less than this share.
pub const CONVERGED: f64 = 1e-4;

/// Distances below this get the IRLS weight of this (normalized frame, unit diagonal).
pub const MIN_DISTANCE: f64 = 1e-3;

/// Settings of `PartSolver`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolveParams {
    /// IRLS iterations (each one closed-form solve)
    pub iterations: u32,
    /// weight of the mean per-part Chamfer against the global Chamfer
    pub part_weight: f32,
    /// pull of each part's linear map towards the anchor's, per unit of Chamfer
    pub stiffness: f32,
    /// weight of the blend's disagreement: mean over samples of sum_i w_i |A_i p - phi(p)|^2,
    /// which is zero where overlapping parts agree (no fold between them) and does not
    /// restrain parts whose weights do not overlap
    pub smoothness: f32,
}

/// The objective's parts at one iterate.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Objective {
    pub total: f64,
    /// Ch(phi(P), Q)
    pub chamfer: f64,
    /// mean over parts of Ch(phi(P_i), Q_i)
    pub parts: f64,
    pub regularizer: f64,
}

/// One pair of clouds matched both ways (a's points against b's).
struct Matched {
    /// for each a point: (b index, distance)
    ab: Vec<(u32, f32)>,
    /// for each b point: (a index, distance)
    ba: Vec<(u32, f32)>,
}

impl Matched {
    fn chamfer(&self) -> f64 {
        let mean = |v: &[(u32, f32)]| v.iter().map(|x| x.1 as f64).sum::<f64>() / v.len().max(1) as f64;
        0.5 * (mean(&self.ab) + mean(&self.ba))
    }
}

/// A source cloud with fixed skinning weights, against a fixed target cloud.
pub struct PartSolver {
    k: usize,
    /// source samples, homogeneous
    p: Vec<[f64; 4]>,
    /// per source sample: (part, weight) for weights above 1e-6
    w: Vec<Vec<(usize, f64)>>,
    q: Vec<[f32; 3]>,
    q_tree: Cloud,
    /// source sample indices of each part
    p_parts: Vec<Vec<u32>>,
    /// target points of each part, and their trees
    q_parts: Vec<(Vec<[f32; 3]>, Cloud)>,
    anchor: Vec<f32>,
    params: SolveParams,
}

/// Iterate of the solve: affines [K, 12] (rows of [L | t] per part) and what judged them.
pub struct Iterate {
    pub affines: Vec<f32>,
    pub objective: Objective,
    global: Matched,
    parts: Vec<Option<Matched>>,
}

impl PartSolver {
    /// `p` source samples with skinning `weights` [N, K] and labels; `q` target samples with
    /// the matched parts' labels; `anchor` [K, 12] what the stiffness pulls towards.
    pub fn new(
        p: &[[f32; 3]],
        weights: &[f32],
        p_labels: &[u32],
        q: &[[f32; 3]],
        q_labels: &[u32],
        anchor: &[f32],
        params: SolveParams,
    ) -> PartSolver {
        let k = anchor.len() / 12;
        let w = weights
            .chunks_exact(k.max(1))
            .map(|row| {
                row.iter()
                    .enumerate()
                    .filter(|(_, v)| **v > 1e-6)
                    .map(|(i, v)| (i, *v as f64))
                    .collect()
            })
            .collect();
        let mut p_parts = vec![Vec::new(); k];
        for (j, l) in p_labels.iter().enumerate() {
            if let Some(part) = p_parts.get_mut(*l as usize) {
                part.push(j as u32);
            }
        }
        let q_parts = (0..k)
            .map(|i| {
                let pts: Vec<[f32; 3]> = q
                    .iter()
                    .zip(q_labels)
                    .filter(|(_, l)| **l as usize == i)
                    .map(|(x, _)| *x)
                    .collect();
                let tree = Cloud::new(&pts);
                (pts, tree)
            })
            .collect();
        PartSolver {
            k,
            p: p.iter()
                .map(|x| [x[0] as f64, x[1] as f64, x[2] as f64, 1.0])
                .collect(),
            w,
            q: q.to_vec(),
            q_tree: Cloud::new(q),
            p_parts,
            q_parts,
            anchor: anchor.to_vec(),
            params,
        }
    }

    /// The source samples warped by `affines`.
    pub fn warp(&self, affines: &[f32]) -> Vec<[f32; 3]> {
        self.p
            .iter()
            .zip(&self.w)
            .map(|(h, w)| {
                let mut x = [0.0f64; 3];
                for &(i, wi) in w {
                    let a = &affines[12 * i..12 * i + 12];
                    for (r, xr) in x.iter_mut().enumerate() {
                        *xr += wi
                            * (a[4 * r] as f64 * h[0]
                                + a[4 * r + 1] as f64 * h[1]
                                + a[4 * r + 2] as f64 * h[2]
                                + a[4 * r + 3] as f64);
                    }
                }
                x.map(|v| v as f32)
            })
            .collect()
    }

    /// Stiffness and disagreement terms at `affines`, whose warp of the samples is `x`.
    fn regularizer(&self, affines: &[f32], x: &[[f32; 3]]) -> f64 {
        let mu = self.params.smoothness as f64;
        let disagreement = if mu > 0.0 {
            self.p
                .iter()
                .zip(&self.w)
                .zip(x)
                .map(|((h, w), phi)| {
                    w.iter()
                        .map(|&(i, wi)| {
                            let a = &affines[12 * i..12 * i + 12];
                            (0..3)
                                .map(|r| {
                                    let v = a[4 * r] as f64 * h[0]
                                        + a[4 * r + 1] as f64 * h[1]
                                        + a[4 * r + 2] as f64 * h[2]
                                        + a[4 * r + 3] as f64;
                                    (v - phi[r] as f64).powi(2)
                                })
                                .sum::<f64>()
                                * wi
                        })
                        .sum::<f64>()
                })
                .sum::<f64>()
                / self.p.len().max(1) as f64
        } else {
            0.0
        };
        mu * disagreement
            + affines
                .iter()
                .zip(&self.anchor)
                .enumerate()
                .filter(|(i, _)| i % 4 != 3)
                .map(|(_, (a, b))| ((a - b) as f64).powi(2))
                .sum::<f64>()
                * self.params.stiffness as f64
    }

    /// Matches and objective at `affines`.
    pub fn judge(&self, affines: Vec<f32>) -> Iterate {
        let x = self.warp(&affines);
        let global = Matched {
            ab: self.q_tree.nearest(&x),
            ba: Cloud::new(&x).nearest(&self.q),
        };
        let parts: Vec<Option<Matched>> = if self.params.part_weight > 0.0 {
            self.p_parts
                .iter()
                .zip(&self.q_parts)
                .map(|(idx, (qi, tree))| {
                    if idx.is_empty() || qi.is_empty() {
                        return None;
                    }
                    let xi: Vec<[f32; 3]> = idx.iter().map(|&j| x[j as usize]).collect();
                    Some(Matched {
                        ab: tree.nearest(&xi),
                        ba: Cloud::new(&xi).nearest(qi),
                    })
                })
                .collect()
        } else {
            vec![]
        };
        let active = parts.iter().flatten().count();
        let part_mean = if active > 0 {
            parts.iter().flatten().map(Matched::chamfer).sum::<f64>() / active as f64
        } else {
            0.0
        };
        let chamfer = global.chamfer();
        let regularizer = self.regularizer(&affines, &x);
        Iterate {
            objective: Objective {
                total: chamfer + self.params.part_weight as f64 * part_mean + regularizer,
                chamfer,
                parts: part_mean,
                regularizer,
            },
            affines,
            global,
            parts,
        }
    }

    /// One closed-form IRLS step from `it`; None when the system is singular.
    pub fn step(&self, it: &Iterate) -> Option<Vec<f32>> {
        let (k, n) = (self.k, self.p.len());
        // Per source sample, the summed IRLS coefficient and coefficient-weighted target.
        let mut c = vec![0.0f64; n];
        let mut y = vec![DVec3::ZERO; n];
        let mut add = |j: usize, target: [f32; 3], d: f32, scale: f64| {
            let coef = scale / (d as f64).max(MIN_DISTANCE);
            c[j] += coef;
            y[j] += Vec3::from(target).as_dvec3() * coef;
        };
        // 0.5 (mean_a d + mean_b d), each d majorized by r^2 / (2 d0): coefficient of r^2 is
        // 0.25 / (d0 count); the step minimizes sum c r^2 + stiffness |L - L_a|^2.
        let (na, nb) = (it.global.ab.len().max(1) as f64, it.global.ba.len().max(1) as f64);
        for (j, &(m, d)) in it.global.ab.iter().enumerate() {
            add(j, self.q[m as usize], d, 0.25 / na);
        }
        for (m, &(j, d)) in it.global.ba.iter().enumerate() {
            add(j as usize, self.q[m], d, 0.25 / nb);
        }
        let active = it.parts.iter().flatten().count().max(1) as f64;
        for (i, matched) in it.parts.iter().enumerate() {
            let Some(matched) = matched else { continue };
            let scale = self.params.part_weight as f64 / active;
            let idx = &self.p_parts[i];
            let qi = &self.q_parts[i].0;
            let (na, nb) = (matched.ab.len().max(1) as f64, matched.ba.len().max(1) as f64);
            for (a, &(m, d)) in matched.ab.iter().enumerate() {
                add(idx[a] as usize, qi[m as usize], d, 0.25 * scale / na);
            }
            for (m, &(a, d)) in matched.ba.iter().enumerate() {
                add(idx[a as usize] as usize, qi[m], d, 0.25 * scale / nb);
            }
        }
        // Normal equations M Theta = B, M [4K, 4K], B [4K, 3].
        let dim = 4 * k;
        let mut m = vec![0.0f64; dim * dim];
        let mut b = vec![[0.0f64; 3]; dim];
        for j in 0..n {
            if c[j] == 0.0 {
                continue;
            }
            let h = &self.p[j];
            for &(i1, w1) in &self.w[j] {
                for a in 0..4 {
                    let f1 = w1 * h[a];
                    let row = 4 * i1 + a;
                    for r in 0..3 {
                        b[row][r] += f1 * y[j][r];
                    }
                    let cf = c[j] * f1;
                    for &(i2, w2) in &self.w[j] {
                        for (bb, hb) in h.iter().enumerate() {
                            m[row * dim + 4 * i2 + bb] += cf * w2 * hb;
                        }
                    }
                }
            }
        }
        // The disagreement term: sum_i w_i (e_i e_i^T (x) h h^T) - f f^T per sample.
        let mu = self.params.smoothness as f64 / n.max(1) as f64;
        if mu > 0.0 {
            for j in 0..n {
                let h = &self.p[j];
                for &(i1, w1) in &self.w[j] {
                    for a in 0..4 {
                        let row = 4 * i1 + a;
                        for (bb, hb) in h.iter().enumerate() {
                            m[row * dim + 4 * i1 + bb] += mu * w1 * h[a] * hb;
                        }
                        for &(i2, w2) in &self.w[j] {
                            for (bb, hb) in h.iter().enumerate() {
                                m[row * dim + 4 * i2 + bb] -= mu * w1 * w2 * h[a] * hb;
                            }
                        }
                    }
                }
            }
        }
        let s = self.params.stiffness as f64;
        for row in 0..dim {
            let (part, col) = (row / 4, row % 4);
            // Translations get a tiny ridge only, so a part without samples stays put.
            let ridge = if col == 3 { 1e-9 } else { s + 1e-9 };
            m[row * dim + row] += ridge;
            for r in 0..3 {
                b[row][r] += ridge * self.anchor[12 * part + 4 * r + col] as f64;
            }
        }
        let theta = cholesky_solve(&mut m, &b, dim)?;
        let mut out = vec![0.0f32; 12 * k];
        for part in 0..k {
            for r in 0..3 {
                for col in 0..4 {
                    out[12 * part + 4 * r + col] = theta[4 * part + col][r] as f32;
                }
            }
        }
        out.iter().all(|v| v.is_finite()).then_some(out)
    }

    /// One iteration from `it`: the step's iterate when it lowers the objective (else `it`
    /// unchanged), and whether the solve has converged (the fall was under `CONVERGED` of the
    /// objective, the step failed, or the objective is NaN).
    pub fn advance(&self, it: Iterate) -> (Iterate, bool) {
        let Some(next) = self.step(&it) else {
            return (it, true);
        };
        let next = self.judge(next);
        let converged = !(next.objective.total < it.objective.total * (1.0 - CONVERGED));
        if next.objective.total < it.objective.total {
            (next, converged)
        } else {
            (it, true)
        }
    }

    /// IRLS from `start` for `params.iterations` steps or until converged;
    /// `on_iteration(i, objective)` after each step that did not converge (false stops).
    /// Returns the best iterate and the objective's history (the start's first).
    pub fn solve(
        &self,
        start: Vec<f32>,
        on_iteration: &mut dyn FnMut(u32, &Objective) -> bool,
    ) -> (Iterate, Vec<Objective>) {
        let mut best = self.judge(start);
        let mut history = vec![best.objective];
        for i in 0..self.params.iterations {
            let before = best.objective.total;
            let converged;
            (best, converged) = self.advance(best);
            if best.objective.total < before {
                history.push(best.objective);
            }
            if converged || !on_iteration(i + 1, &best.objective) {
                break;
            }
        }
        (best, history)
    }
}

/// Solves M X = B for symmetric positive definite M [dim, dim] (overwritten by its Cholesky
/// factor) and B [dim, 3]. None when M is not positive definite.
fn cholesky_solve(m: &mut [f64], b: &[[f64; 3]], dim: usize) -> Option<Vec<[f64; 3]>> {
    for j in 0..dim {
        let mut d = m[j * dim + j];
        for t in 0..j {
            d -= m[j * dim + t] * m[j * dim + t];
        }
        if !(d > 0.0) {
            return None;
        }
        let d = d.sqrt();
        m[j * dim + j] = d;
        for i in j + 1..dim {
            let mut v = m[i * dim + j];
            for t in 0..j {
                v -= m[i * dim + t] * m[j * dim + t];
            }
            m[i * dim + j] = v / d;
        }
    }
    // L z = b, then L^T x = z.
    let mut z = b.to_vec();
    for i in 0..dim {
        for t in 0..i {
            for r in 0..3 {
                z[i][r] -= m[i * dim + t] * z[t][r];
            }
        }
        for r in 0..3 {
            z[i][r] /= m[i * dim + i];
        }
    }
    for i in (0..dim).rev() {
        for t in i + 1..dim {
            for r in 0..3 {
                z[i][r] -= m[t * dim + i] * z[t][r];
            }
        }
        for r in 0..3 {
            z[i][r] /= m[i * dim + i];
        }
    }
    Some(z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_a_small_system() {
        // M = [[4, 2], [2, 3]], x = [1, -2] -> b = [0, -4].
        let mut m = vec![4.0, 2.0, 2.0, 3.0];
        let x = cholesky_solve(&mut m, &[[0.0; 3], [-4.0, 0.0, 0.0]], 2).unwrap();
        assert!(
            (x[0][0] - 1.0).abs() < 1e-12 && (x[1][0] + 2.0).abs() < 1e-12,
            "{x:?}"
        );
        let mut bad = vec![1.0, 2.0, 2.0, 1.0];
        assert!(cholesky_solve(&mut bad, &[[0.0; 3]; 2], 2).is_none());
    }
}
