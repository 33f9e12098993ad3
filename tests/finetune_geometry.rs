//! Joint fine-tuning, geometry path (src/geometry/joint.rs, `finetune_joint`): the renders'
//! gradient with respect to the vertex positions taken through the warp to the fit's part
//! affines, checked against finite differences of the CPU reference warp, and an end-to-end
//! run in which renders of the fitted shape moved by a known translation pull the affines
//! that way.

mod common;
mod style_common;

use stylenet::finetune::{finetune_joint, FinetuneOptions, ViewLoss};
use stylenet::geometry::fit::{fit_async, warp_mesh, FitParams};
use stylenet::geometry::joint::JointGeometry;
use stylenet::geometry::skinning::LAMBDA;
use stylenet::gpu::{Gpu, GpuError};
use stylenet::render::camera::CameraRig;
use stylenet::render::differentiable::{DiffRenderer, Texture};
use stylenet::texture::network::GpuStyleNet;
use stylenet::texture::stylize::{content_input, style_code, style_input, transform_image_blocking};
use stylenet::texture::train::GpuTransformTrainer;

fn small_fit() -> FitParams {
    FitParams {
        parts: 4,
        points: 512,
        steps: 8,
        ..Default::default()
    }
}

/// A fixed pseudo-random vector per vertex in [-1, 1].
fn probe(n: usize) -> Vec<[f32; 3]> {
    let mut s = 0x2545_f491u32;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 17;
        s ^= s << 5;
        (s as f32 / u32::MAX as f32) * 2.0 - 1.0
    };
    (0..n).map(|_| [next(), next(), next()]).collect()
}

#[test]
fn the_position_gradient_reaches_the_affines_as_finite_differences_of_the_reference_say() {
    let gpu = common::gpu();
    let (source, target) = stylenet::demo::demo_pair();
    let (state, _) =
        pollster::block_on(fit_async(&gpu, &source, &target, small_fit(), &mut |_, _| true)).unwrap();
    let (norm, ellipsoids, affines) = (state.norm, state.ellipsoids.clone(), state.affines.clone());
    let joint = JointGeometry::new(state, &source, 1e-3).unwrap();
    // L(a) = sum_i c_i . p_i(a), p_i the warped vertex in the source's frame: dL/dp_i = c_i.
    let c = probe(source.vertex_count());
    let analytic = pollster::block_on(joint.render_gradient(&c)).unwrap();

    let x: Vec<[f32; 3]> = source.positions.iter().map(|p| norm.apply(*p)).collect();
    let (weights, _) = stylenet::reference::skinning::skinning_forward(&x, &ellipsoids, LAMBDA).unwrap();
    let loss = |a: &[f32]| -> f64 {
        let (p, _) = stylenet::reference::warp::warp_forward(&x, &source.normals, &weights, a).unwrap();
        p.iter()
            .zip(&c)
            .map(|(p, c)| {
                let p = norm.invert(*p);
                (0..3).map(|k| p[k] as f64 * c[k] as f64).sum::<f64>()
            })
            .sum()
    };
    let eps = 1e-2f32;
    let mut worst = 0.0f64;
    let scale = analytic.iter().fold(0.0f32, |m, v| m.max(v.abs())) as f64;
    for i in 0..affines.len() {
        let (mut up, mut down) = (affines.clone(), affines.clone());
        up[i] += eps;
        down[i] -= eps;
        let fd = (loss(&up) - loss(&down)) / (2.0 * eps as f64);
        let err = (analytic[i] as f64 - fd).abs() / scale;
        worst = worst.max(err);
        assert!(
            err < 1e-3,
            "affine float {i}: analytic {} vs finite difference {fd}",
            analytic[i]
        );
    }
    eprintln!("worst error relative to the largest gradient: {worst:.2e} (scale {scale:.3e})");
    assert!(scale > 0.0);
    gpu.take_errors().unwrap();
}

/// Squared error of the renders' antialiased coverage (alpha) to fixed goal renders': the
/// silhouettes' say alone, which only the geometry path can answer.
struct MatchRenders {
    target: Vec<[f32; 4]>,
}

impl ViewLoss for MatchRenders {
    async fn loss_and_grad(
        &mut self,
        _gpu: &Gpu,
        rgba: &[[f32; 4]],
        _coverage: &[f32],
    ) -> Result<(f32, Vec<(&'static str, f32)>, Vec<[f32; 4]>), GpuError> {
        let n = rgba.len() as f32;
        let mut loss = 0.0;
        let d = rgba
            .iter()
            .zip(&self.target)
            .map(|(o, t)| {
                let e = o[3] - t[3];
                loss += e * e / n;
                [0.0, 0.0, 0.0, 2.0 * e / n]
            })
            .collect();
        Ok((100.0 * loss, vec![("match", 100.0 * loss)], d))
    }
}

#[test]
fn renders_of_the_shape_moved_sideways_pull_the_affines_sideways() {
    let Some(w) = style_common::weights() else { return };
    let gpu = common::gpu();
    let net = GpuStyleNet::upload(&gpu, &w).unwrap();
    let trainer = GpuTransformTrainer::upload(&gpu, &w.transformer).unwrap();
    let (source, target) = stylenet::demo::demo_pair();
    let (state, _) =
        pollster::block_on(fit_async(&gpu, &source, &target, small_fit(), &mut |_, _| true)).unwrap();
    let fitted = pollster::block_on(state.warp(&source)).unwrap();
    let (norm, ellipsoids, start) = (state.norm, state.ellipsoids.clone(), state.affines.clone());
    // The goal: every part's translation moved by +0.08 in x (normalized units).
    const SHIFT: f32 = 0.08;
    let mut goal_affines = start.clone();
    for a in goal_affines.chunks_exact_mut(12) {
        a[3] += SHIFT;
    }
    let goal_mesh = pollster::block_on(warp_mesh(&gpu, &source, &norm, &ellipsoids, &goal_affines)).unwrap();
    let rig = CameraRig {
        azimuths_deg: vec![0.0],
        elevations_deg: vec![0.0],
        ..CameraRig::orbit(1, 1.6, 45.0)
    };
    let content = content_input(&source.images[0], None, 64).unwrap();
    let code = pollster::block_on(style_code(
        &gpu,
        &net,
        &style_input(&source.images[0], None, 1).unwrap(),
    ))
    .unwrap();
    let texture = transform_image_blocking(&gpu, &net, &source.images[0], &content, &code).unwrap();
    let renderer = DiffRenderer::new(&gpu, &fitted, &rig, 64, 64).unwrap();
    let (goal, _) =
        pollster::block_on(renderer.forward(&gpu, &goal_mesh.positions, &[Texture::from_image(&texture)]))
            .unwrap();
    let mut loss = MatchRenders { target: goal.rgba };
    // The renders alone steer the affines here (the fit loss, weight 1 in the product, would
    // pull them back to the fit).
    let mut joint = JointGeometry::new(state, &source, 4e-3)
        .unwrap()
        .with_fit_weight(0.0);
    // The first gradient, through renderer and warp: it must push the parts towards +x, more
    // than along y or z (the goal moved along x only).
    let textures = [Texture::from_image(&texture)];
    let (rendered, tape) = pollster::block_on(renderer.forward(&gpu, &fitted.positions, &textures)).unwrap();
    let (_, _, d_rgba) =
        pollster::block_on(loss.loss_and_grad(&gpu, &rendered.rgba, &rendered.coverage)).unwrap();
    let grads = pollster::block_on(renderer.backward(&gpu, &tape, &d_rgba)).unwrap();
    let da = pollster::block_on(joint.render_gradient(&grads.dpositions)).unwrap();
    let sum = |col: usize| da.chunks_exact(12).map(|a| a[col]).sum::<f32>();
    let (tx, ty, tz) = (sum(3), sum(7), sum(11));
    let dp = grads
        .dpositions
        .iter()
        .fold([0.0f32; 3], |a, d| [a[0] + d[0], a[1] + d[1], a[2] + d[2]]);
    eprintln!("position gradient summed over vertices: {dp:?}");
    eprintln!("first render gradient, translations summed over parts: x {tx}, y {ty}, z {tz}");
    assert!(tx < 0.0, "the gradient would move the parts towards -x: {tx}");
    assert!(tx.abs() > ty.abs().max(tz.abs()), "x {tx}, y {ty}, z {tz}");
    let options = FinetuneOptions {
        steps: 12,
        rig,
        view_size: 64,
        // The texture path off in effect: this is the geometry path's test.
        lr_code: 0.0,
        lr_projections: 0.0,
        // All 12 steps: the test follows the affines over a fixed run.
        patience: 0,
        ..Default::default()
    };
    let (_, report, best) = pollster::block_on(finetune_joint(
        &gpu,
        &net,
        &trainer,
        &fitted,
        0,
        &content,
        &code,
        &mut loss,
        Some(&mut joint),
        &options,
        &mut |_, _, _| true,
    ))
    .unwrap();
    let best = best.expect("the geometry path returns the best step's affines");
    let moved: f32 = best
        .chunks_exact(12)
        .zip(start.chunks_exact(12))
        .map(|(b, s)| b[3] - s[3])
        .sum::<f32>()
        / (best.len() / 12) as f32;
    eprintln!(
        "losses {:?}\nfit losses {:?}\nrender gradient norms {:?}\nmean x translation moved {moved} (goal {SHIFT}), best step {}",
        report.losses, report.geometry_losses, report.geometry_render_grads, report.best_step
    );
    assert_eq!(report.geometry_losses, vec![0.0; 13]);
    assert_eq!(report.geometry_render_grads.len(), 12);
    assert!(report
        .geometry_render_grads
        .iter()
        .all(|g| *g > 0.0 && g.is_finite()));
    let render_loss = |i: usize| report.losses[i] - report.geometry_losses[i];
    let (first, kept) = (render_loss(0), render_loss(report.best_step as usize));
    assert!(
        report.best_step > 0 && kept < first / 1.15,
        "render loss {first} -> {kept}"
    );
    assert!(
        moved > 0.1 * SHIFT,
        "the parts moved {moved} in x, the goal {SHIFT}"
    );
    gpu.take_errors().unwrap();
}
