//! Network mode of the geometric style transfer (`--geometry-init network`): the trained
//! geometry network predicts the source's part ellipsoids and affines from the pair (P, Q), then
//! test-time optimization fine-tunes the network's MLP head (the encoders stay fixed) for K
//! steps on the loss of DESIGN.md 2.1, every term and gradient on the GPU.
//!
//! Parts without labels (DESIGN.md 2.1): a source point's part is its largest skinning weight
//! under the predicted ellipsoids; the target's parts come from the network run on (Q, Q),
//! whose ellipsoid i is the target's part i (the network was trained so that slot i means the
//! same part in every shape of a category). Normalization, yaw alignment and symmetry planes
//! are fit mode's (`fit`); the iterate with the lowest Ch(phi(P), Q) is kept, as there.

use crate::error::Error;
use crate::geometry::align;
use crate::geometry::fit::{
    regularize, samples, warp_mesh, FitParams, FitTrace, Normalization, Problem, GLOBAL_AFFINE_POINTS,
};
use crate::geometry::network::{self, GeometryNetwork, GpuWeights, ENCODER_POINTS};
use crate::geometry::skinning::LAMBDA;
use crate::gpu::{Gpu, GpuError};
use crate::mesh::Mesh;
use crate::optim::Adam;

/// What the stiffness regularizer pulls each part's linear part towards.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Anchor {
    /// the parts' mean (`stiffness`)
    Mean,
    /// the best global affine of P to Q, as fit mode (`fit::regularize`)
    GlobalAffine,
}

/// Adam's learning rate for the head during test-time optimization (measured on
/// docs/geometry-quality.md's pairs, see docs/geometry-network.md).
pub const HEAD_LR: f32 = 1e-4;

/// beta sum_i |L_i - mean_j L_j|_F^2 over the affines' linear parts: returns its value and adds
/// its gradient to `grad`. Fit mode's regularizer (`fit::regularize`) with the parts' mean in
/// place of the global affine: parts may stretch and move, but turning or shearing against
/// each other is what folds the surface where their weights cross (measured in
/// docs/geometry-network.md).
pub fn stiffness(a: &[f32], beta: f32, grad: &mut [f32]) -> f32 {
    use crate::geometry::warp::AFFINE_STRIDE;
    let k = a.len() / AFFINE_STRIDE;
    if k == 0 || beta == 0.0 {
        return 0.0;
    }
    let mut mean = [0.0f32; AFFINE_STRIDE];
    for part in a.chunks_exact(AFFINE_STRIDE) {
        for (m, v) in mean.iter_mut().zip(part) {
            *m += v / k as f32;
        }
    }
    let mut total = 0.0;
    for (part, g) in a
        .chunks_exact(AFFINE_STRIDE)
        .zip(grad.chunks_exact_mut(AFFINE_STRIDE))
    {
        for c in 0..AFFINE_STRIDE {
            if c % 4 == 3 {
                continue; // translations are free
            }
            let d = part[c] - mean[c];
            total += beta * d * d;
            // The mean's own dependence on part[c] contributes sum_j -2 beta d_j / k = 0.
            g[c] += 2.0 * beta * d;
        }
    }
    total
}

/// The network's prediction for one pair (clouds in the common frame): (ellipsoids, affines).
pub async fn predict(
    gpu: &Gpu,
    net: &GeometryNetwork,
    p: &[[f32; 3]],
    q: &[[f32; 3]],
) -> Result<(Vec<f32>, Vec<f32>), GpuError> {
    let (ps, qs) = (
        network::subsample(p, ENCODER_POINTS),
        network::subsample(q, ENCODER_POINTS),
    );
    if ps.len() != qs.len() {
        return Err(GpuError::Limit(
            "the two clouds need the same sample count".into(),
        ));
    }
    let weights = GpuWeights::upload(gpu, net)?;
    let clouds = network::upload_clouds(
        gpu,
        &net.config,
        "network clouds",
        &network::pack_pairs(&[(&ps, &qs)])?,
        ps.len(),
    )?;
    let mut enc = gpu.encoder();
    let (_, head) = network::network_forward(gpu, &mut enc, &weights, &clouds, 1, ps.len())?;
    gpu.submit(enc);
    let out: Vec<f32> = gpu.read(&head.out).await?;
    Ok(network::split_output(&net.config, &out))
}

/// Network mode: warps `source` towards `target` and returns it in the source's own frame,
/// with the loss curve. `params.parts` is ignored (the network's N rules); `params.steps`
/// head-optimization steps at `lr`, stiffness `params.affine_regularization` towards `anchor`.
/// `on_step` as in `fit::fit_warp_async`.
#[allow(clippy::too_many_arguments)]
pub async fn network_warp_async(
    gpu: &Gpu,
    source: &Mesh,
    target: &Mesh,
    net: &GeometryNetwork,
    params: FitParams,
    lr: f32,
    anchor: Anchor,
    on_step: &mut dyn FnMut(u32, f32) -> bool,
) -> Result<(Mesh, FitTrace), Error> {
    let k = net.config.parts;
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
    let frame = align::align_target(&p, &target.positions, &q_raw, params.target_yaw)?;
    let q: Vec<[f32; 3]> = q_raw.iter().map(|x| frame.apply(*x)).collect();
    let global = match anchor {
        Anchor::Mean => None,
        Anchor::GlobalAffine => {
            // As fit mode: from denser clouds than the GPU's.
            let dense = |mesh: &Mesh, salt: u32| -> Result<Vec<[f32; 3]>, GpuError> {
                let n = params.points.max(GLOBAL_AFFINE_POINTS);
                Ok(crate::reference::sample::sample_surface(mesh, n, params.seed.wrapping_add(salt))?.points)
            };
            let p_dense: Vec<[f32; 3]> = dense(source, 2)?.iter().map(|x| ns.apply(*x)).collect();
            let q_dense: Vec<[f32; 3]> = dense(target, 3)?.iter().map(|x| frame.apply(*x)).collect();
            let (g, _) = crate::geometry::eval::fit_affine(&p_dense, &q_dense, 50);
            Some((0..k).flat_map(|_| g).collect::<Vec<f32>>())
        }
    };
    let (source_plane, _) = align::detect_symmetry_plane(&p)?;
    let (target_plane, _) = align::detect_symmetry_plane(&q)?;
    // The target's parts: its own ellipsoids, from the pair (Q, Q).
    let (e_target, _) = predict(gpu, net, &q, &q).await?;
    let (_, target_labels) = crate::reference::skinning::skinning_forward(&q, &e_target, LAMBDA)?;
    let problem = Problem::new(
        gpu,
        k,
        &p,
        None,
        &q,
        &target_labels,
        (source_plane, target_plane),
        params.symmetry_weight,
    )?;

    let (ps, qs) = (
        network::subsample(&p, ENCODER_POINTS),
        network::subsample(&q, ENCODER_POINTS),
    );
    let clouds = network::upload_clouds(
        gpu,
        &net.config,
        "network clouds",
        &network::pack_pairs(&[(&ps, &qs)])?,
        ps.len(),
    )?;
    let mut net = net.clone();
    let mut adam = Adam::new(net.params.len(), lr);
    let mut losses = Vec::with_capacity(params.steps as usize + 1);
    let mut best: Option<(f32, Vec<f32>, Vec<f32>)> = None;
    let mut step = 0;
    let (e, a) = loop {
        let weights = GpuWeights::upload(gpu, &net)?;
        let mut enc = gpu.encoder();
        let (enc_acts, head) = network::network_forward(gpu, &mut enc, &weights, &clouds, 1, ps.len())?;
        gpu.submit(enc);
        let out: Vec<f32> = gpu.read(&head.out).await?;
        let (e, a) = network::split_output(&net.config, &out);
        let last = step == params.steps;
        let (terms, de, mut da) = problem.evaluate(&e, &a, !last).await?;
        let reg = match &global {
            None => stiffness(&a, params.affine_regularization, &mut da),
            Some(g) => regularize(&a, g, params.affine_regularization, &mut da),
        };
        losses.push(problem.total(terms) + reg);
        if params.keep_best && best.as_ref().is_none_or(|b| terms[4] < b.0) {
            best = Some((terms[4], e.clone(), a.clone()));
        }
        if last {
            break (e, a);
        }
        step += 1;
        if !on_step(step, problem.total(terms) + reg) {
            return Err(GpuError::Cancelled.into());
        }
        crate::gpu::yield_now().await;
        // Only the head moves: its backward alone, the encoders' gradients stay zero (and
        // Adam leaves a parameter of zero gradient where it is).
        let d_out: Vec<f32> = de.iter().chain(&da).copied().collect();
        let d_out = gpu.storage("network d_out", &d_out)?;
        let grads = GpuWeights::zeroed_like(gpu, net.config)?;
        let mut enc = gpu.encoder();
        network::network_backward(
            gpu, &mut enc, &weights, &clouds, &enc_acts, &head, &d_out, &grads, true,
        )?;
        gpu.submit(enc);
        let g = grads.read_flat(gpu).await?;
        adam.step(&mut net.params, &g)
            .map_err(|err| GpuError::Failed(err.to_string()))?;
    };
    let (e, a) = match best {
        Some((_, be, ba)) => (be, ba),
        None => (e, a),
    };
    let a = crate::geometry::strength::at_strength(&a, &e, params.strength);
    let mesh = warp_mesh(gpu, source, &ns, &e, &a).await?;
    Ok((
        mesh,
        FitTrace {
            losses,
            plane: Some(target_plane),
            source_plane: Some(source_plane),
            matched_init: false,
            target_yaw: frame.yaw,
            global_affine: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
            ellipsoids: e,
        },
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stiffness_gradient_matches_finite_differences() {
        let mut s = crate::geometry::shapes::ShapeRng::new(3);
        let a: Vec<f32> = (0..36).map(|_| s.range(-1.0, 1.0)).collect();
        let mut grad = vec![0.0; 36];
        let value = stiffness(&a, 0.7, &mut grad);
        assert!(value > 0.0);
        let h = 1e-3;
        for i in 0..36 {
            let (mut p, mut m) = (a.clone(), a.clone());
            p[i] += h;
            m[i] -= h;
            let mut unused = vec![0.0; 36];
            let fd = (stiffness(&p, 0.7, &mut unused) - stiffness(&m, 0.7, &mut unused)) / (2.0 * h);
            assert!(
                (fd - grad[i]).abs() <= 1e-2 * fd.abs().max(1e-2),
                "{i}: {fd} vs {}",
                grad[i]
            );
            if i % 4 == 3 {
                assert_eq!(grad[i], 0.0);
            }
        }
        // Equal linear parts cost nothing, whatever the translations.
        let mut same = crate::geometry::warp::identity_affines(3);
        same[3] = 5.0;
        assert_eq!(stiffness(&same, 0.7, &mut [0.0; 36]), 0.0);
    }
}
