//! Joint fine-tuning, texture path (src/finetune.rs): renders of the stylized source judged by a
//! loss, sent back through the differentiable renderer and the style transformer to the style
//! code and the projections. Here the loss is a masked squared error to renders of the same
//! mesh textured with a known, different style code, so the answer is known.

mod common;
mod style_common;

use stylenet::finetune::{finetune_texture, FinetuneOptions, ViewLoss};
use stylenet::gpu::{Gpu, GpuError};
use stylenet::render::camera::CameraRig;
use stylenet::render::differentiable::{DiffRenderer, Texture};
use stylenet::texture::network::{GpuLayer, GpuStyleNet};
use stylenet::texture::stylize::{content_input, style_code, style_input};
use stylenet::texture::train::GpuTransformTrainer;

struct MatchRenders {
    target: Vec<[f32; 4]>,
}

impl ViewLoss for MatchRenders {
    async fn loss_and_grad(
        &mut self,
        _gpu: &Gpu,
        rgba: &[[f32; 4]],
        coverage: &[f32],
    ) -> Result<(f32, Vec<(&'static str, f32)>, Vec<[f32; 4]>), GpuError> {
        let n = coverage.iter().sum::<f32>().max(1.0);
        let mut loss = 0.0;
        let d = rgba
            .iter()
            .zip(&self.target)
            .zip(coverage)
            .map(|((o, t), &m)| {
                let e = [0, 1, 2].map(|k| (o[k] - t[k]) * m);
                loss += e.iter().map(|v| v * v).sum::<f32>() / n;
                [2.0 * e[0] / n, 2.0 * e[1] / n, 2.0 * e[2] / n, 0.0]
            })
            .collect();
        Ok((loss, vec![("match", loss)], d))
    }
}

fn projections(gpu: &Gpu, net: &GpuStyleNet) -> Vec<Vec<f32>> {
    net.transformer
        .layers
        .iter()
        .filter_map(|l| match l {
            GpuLayer::Conv { norm: Some(n), .. } => Some(gpu.read_blocking::<f32>(n.projection()).unwrap()),
            _ => None,
        })
        .collect()
}

#[test]
fn finetuning_through_the_renderer_moves_the_texture_toward_the_target_renders() {
    let Some(w) = style_common::weights() else { return };
    let gpu = common::gpu();
    let net = GpuStyleNet::upload(&gpu, &w).unwrap();
    let trainer = GpuTransformTrainer::upload(&gpu, &w.transformer).unwrap();
    let (source, target) = stylenet::demo::demo_pair();
    let rig = CameraRig {
        azimuths_deg: vec![30.0, 210.0],
        elevations_deg: vec![20.0, 10.0],
        ..CameraRig::orbit(1, 1.6, 45.0)
    };
    let options = FinetuneOptions {
        steps: 12,
        rig: rig.clone(),
        view_size: 64,
        lr_code: 0.1,
        // All 12 steps (the counts below), no early stop.
        patience: 0,
        ..Default::default()
    };
    let content = content_input(&source.images[0], None, 64).unwrap();
    // The target renders: the source textured with the target coat's style.
    let goal_code = pollster::block_on(style_code(
        &gpu,
        &net,
        &style_input(&target.images[0], None, 1).unwrap(),
    ))
    .unwrap();
    let goal = stylenet::texture::stylize::transform_image_blocking(
        &gpu,
        &net,
        &source.images[0],
        &content,
        &goal_code,
    )
    .unwrap();
    let r = DiffRenderer::new(&gpu, &source, &rig, 64, 64).unwrap();
    let (goal_renders, _) =
        pollster::block_on(r.forward(&gpu, &source.positions, &[Texture::from_image(&goal)])).unwrap();
    // Start from the source coat's own style.
    let start = pollster::block_on(style_code(
        &gpu,
        &net,
        &style_input(&source.images[0], None, 1).unwrap(),
    ))
    .unwrap();
    let before = projections(&gpu, &net);
    let mut loss = MatchRenders {
        target: goal_renders.rgba,
    };
    // One fine-tuning of the source's texture, reporting to `on_step`.
    let mut run = |on_step: &mut stylenet::finetune::OnStep<'_>| {
        pollster::block_on(finetune_texture(
            &gpu, &net, &trainer, &source, 0, &content, &start, &mut loss, &options, on_step,
        ))
    };
    let mut seen = Vec::new();
    let (texture, report) = run(&mut |step, steps, l| {
        seen.push((step, steps, l));
        true
    })
    .unwrap();
    eprintln!("fine-tuning losses: {:?}", report.losses);
    assert_eq!(report.losses.len(), 13);
    assert_eq!(seen.len(), 13);
    let (first, best) = (report.losses[0], report.losses[report.best_step as usize]);
    assert!(best < first / 3.0, "loss {first} -> best {best}");
    assert_eq!((texture.height, texture.width, texture.channels), (64, 64, 3));
    // The shared net's projections are restored.
    assert_eq!(projections(&gpu, &net), before);
    // Cancel: the callback's false stops the run with Cancelled, projections restored too.
    let cancelled = run(&mut |step, _, _| step < 2);
    assert!(matches!(cancelled, Err(GpuError::Cancelled)));
    assert_eq!(projections(&gpu, &net), before);
    // A cancel asked of the device (the page's Cancel) stops it within the first step, before
    // any step is reported; projections restored too.
    gpu.request_cancel();
    let mut reported = 0;
    let cancelled = run(&mut |_, _, _| {
        reported += 1;
        true
    });
    gpu.clear_cancel();
    assert!(matches!(cancelled, Err(GpuError::Cancelled)));
    assert_eq!(reported, 0);
    assert_eq!(projections(&gpu, &net), before);
    gpu.take_errors().unwrap();
}
