//! The source's shells (connected components of its welded triangles) and which parts may
//! move each one. A part belongs to the shell that holds most of its skinning mass; a shell
//! that some parts belong to takes its weights from those parts only (the Gaussian weights of
//! the others dropped and the rest renormalized: a softmax over the shell's parts), and a
//! shell that no part belongs to (an eye, a wheel) takes the same weights everywhere, its
//! area-weighted mean ones, so it moves by one blended affine. A mesh of one shell is
//! unchanged.
//!
//! Why: a model whose pieces are separate shells (a truck's wheels and body) gets parts whose
//! weights reach across them, so the part that fits a wheel also pulls the body's wheel arch
//! and the two fold against each other there (docs/geometry-quality.md, session 11). Within a
//! shell the restricted weights are as smooth as the unrestricted ones.
//!
//! Off the mesh (a joint, a pivot) a point takes the shell of its nearest source vertex
//! (`Shells::shell_of`), so the field stays evaluable everywhere; it is smooth except on the
//! surfaces halfway between two shells.
//!
//! Owns only the bookkeeping: the weights themselves come from `reference::skinning`.

use crate::mesh::Mesh;

/// How the vertices of one shell take their skinning weights.
#[derive(Clone, Debug, PartialEq)]
pub enum ShellWeights {
    /// every part's Gaussian weight, as without shells
    All,
    /// only the parts marked [K] (those that belong to the shell), renormalized
    Parts(Vec<bool>),
    /// [K] the same weights everywhere on the shell (it belongs to no part): its area-weighted
    /// mean weights, so the shell moves by one blended affine and cannot fold
    Fixed(Vec<f32>),
}

/// A source mesh's shells and how each takes its weights.
#[derive(Clone, Debug, PartialEq)]
pub struct Shells {
    /// K
    pub parts: usize,
    /// [N] the shell of each source vertex
    pub vertex_shell: Vec<u32>,
    /// [N, 3] the source's vertices in the field's (normalized) frame, for `shell_of`
    pub vertices: Vec<[f32; 3]>,
    /// [C] each shell's weights
    pub weights: Vec<ShellWeights>,
}

/// [N] the connected component of each vertex (over triangle edges, vertices split by UV or
/// normal seams joined through their welded id), numbered 0.. in order of first vertex, and
/// the number of components.
pub fn vertex_components(mesh: &Mesh) -> (Vec<u32>, usize) {
    let n = mesh.welded_count().max(mesh.vertex_count());
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn root(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            let up = parent[parent[i as usize] as usize];
            parent[i as usize] = up;
            i = up;
        }
        i
    }
    let welded = |v: u32| mesh.welded.get(v as usize).copied().unwrap_or(v);
    for t in &mesh.triangles {
        let a = root(&mut parent, welded(t[0]));
        for &v in &t[1..] {
            let b = root(&mut parent, welded(v));
            if a != b {
                parent[b as usize] = a;
            }
        }
    }
    let mut number = vec![u32::MAX; n];
    let mut count = 0u32;
    let shells = (0..mesh.vertex_count() as u32)
        .map(|v| {
            let r = root(&mut parent, welded(v)) as usize;
            if number[r] == u32::MAX {
                number[r] = count;
                count += 1;
            }
            number[r]
        })
        .collect();
    (shells, count as usize)
}

impl Shells {
    /// The shells of `mesh` and their parts, from the skinning weights of its vertices
    /// (`vertex_weights` [N, K], rows summing to 1). A part's mass on a shell is the sum over
    /// the shell's vertices of the part's weight times the vertex's share of the surface area
    /// (a third of each triangle it is a corner of), so a finely tessellated wheel does not
    /// outweigh a coarse body.
    pub fn new(mesh: &Mesh, vertices: &[[f32; 3]], vertex_weights: &[f32], parts: usize) -> Shells {
        let (vertex_shell, count) = vertex_components(mesh);
        let mut area = vec![0.0f64; mesh.vertex_count()];
        for t in &mesh.triangles {
            let [a, b, c] = t.map(|i| glam::Vec3::from(mesh.positions[i as usize]).as_dvec3());
            let third = (b - a).cross(c - a).length() / 6.0;
            for &v in t {
                area[v as usize] += third;
            }
        }
        // [C, K] mass of part k on shell c
        let mut mass = vec![0.0f64; count * parts];
        for (v, row) in vertex_weights.chunks_exact(parts.max(1)).enumerate() {
            let c = vertex_shell[v] as usize;
            for (m, &w) in mass[c * parts..(c + 1) * parts].iter_mut().zip(row) {
                *m += w as f64 * area[v];
            }
        }
        let mut owned = vec![false; count * parts];
        for k in 0..parts {
            let home = (0..count).max_by(|&a, &b| mass[a * parts + k].total_cmp(&mass[b * parts + k]));
            if let Some(c) = home.filter(|&c| mass[c * parts + k] > 0.0) {
                owned[c * parts + k] = true;
            }
        }
        let weights = (0..count)
            .map(|c| {
                let row = &owned[c * parts..(c + 1) * parts];
                let m = &mass[c * parts..(c + 1) * parts];
                let total: f64 = m.iter().sum();
                if row.iter().all(|&o| o) {
                    ShellWeights::All
                } else if row.iter().any(|&o| o) {
                    ShellWeights::Parts(row.to_vec())
                } else if total > 0.0 {
                    ShellWeights::Fixed(m.iter().map(|v| (v / total) as f32).collect())
                } else {
                    // No area (a shell of degenerate triangles): nothing to keep rigid.
                    ShellWeights::All
                }
            })
            .collect();
        Shells {
            parts,
            vertex_shell,
            vertices: vertices.to_vec(),
            weights,
        }
    }

    /// Whether every shell takes every part's weight (one shell): shells change nothing.
    pub fn is_trivial(&self) -> bool {
        self.weights.iter().all(|w| *w == ShellWeights::All)
    }

    /// The shell of triangle `t`'s first corner, for surface samples of the source.
    pub fn triangle_shell(&self, mesh: &Mesh, t: u32) -> u32 {
        mesh.triangles
            .get(t as usize)
            .and_then(|tri| self.vertex_shell.get(tri[0] as usize).copied())
            .unwrap_or(0)
    }

    /// The shell of the source vertex nearest to `x` (in the normalized frame): how a point
    /// off the mesh takes its weights. Brute force: it runs for a handful of joints.
    pub fn shell_of(&self, x: [f32; 3]) -> u32 {
        let d2 = |p: &[f32; 3]| (0..3).map(|i| (p[i] - x[i]) * (p[i] - x[i])).sum::<f32>();
        let v = &self.vertices;
        let nearest = (0..v.len()).min_by(|&a, &b| d2(&v[a]).total_cmp(&d2(&v[b])));
        nearest
            .and_then(|v| self.vertex_shell.get(v).copied())
            .unwrap_or(0)
    }

    /// How shell `c` takes its weights (`All` for a shell it does not have).
    pub fn shell_weights(&self, c: u32) -> &ShellWeights {
        self.weights.get(c as usize).unwrap_or(&ShellWeights::All)
    }

    /// Applies the shells to `weights` ([P, K], every part's Gaussian weight, rows summing to
    /// 1) in place, each point on shell `point_shells[i]`, and returns the argmax labels [P]
    /// (first part of largest weight, as the skinning kernels give them). A row whose
    /// allowed parts all weigh 0 (underflow far from every one of them) keeps its weights.
    pub fn restrict(&self, weights: &mut [f32], point_shells: &[u32]) -> Vec<u32> {
        let k = self.parts.max(1);
        let mut labels = Vec::with_capacity(point_shells.len());
        for (row, &c) in weights.chunks_exact_mut(k).zip(point_shells) {
            match self.shell_weights(c) {
                ShellWeights::All => {}
                ShellWeights::Parts(allowed) => {
                    let total: f32 = row.iter().zip(allowed).filter(|(_, &a)| a).map(|(w, _)| *w).sum();
                    if total > 0.0 {
                        for (w, &a) in row.iter_mut().zip(allowed) {
                            *w = if a { *w / total } else { 0.0 };
                        }
                    }
                }
                ShellWeights::Fixed(fixed) => row.copy_from_slice(fixed),
            }
            let mut best = 0;
            for (i, w) in row.iter().enumerate() {
                if *w > row[best] {
                    best = i;
                }
            }
            labels.push(best as u32);
        }
        labels
    }

    /// The shells of surface samples of the source (`triangle_ids` [S]).
    pub fn sample_shells(&self, mesh: &Mesh, triangle_ids: &[u32]) -> Vec<u32> {
        triangle_ids
            .iter()
            .map(|&t| self.triangle_shell(mesh, t))
            .collect()
    }

    /// `reference::skinning` weights and labels of `points` (normalized, on shells
    /// `point_shells`) under `ellipsoids` with the shells applied.
    pub fn skinning(
        &self,
        points: &[[f32; 3]],
        point_shells: &[u32],
        ellipsoids: &[f32],
    ) -> Result<(Vec<f32>, Vec<u32>), crate::gpu::GpuError> {
        let (mut w, _) = crate::reference::skinning::skinning_forward(
            points,
            ellipsoids,
            crate::geometry::skinning::LAMBDA,
        )?;
        let labels = self.restrict(&mut w, point_shells);
        Ok((w, labels))
    }
}
