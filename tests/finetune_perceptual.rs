//! Joint fine-tuning (src/finetune.rs) with the perceptual loss (`loss::view::
//! PerceptualViewLoss`): the demo pair's source, stylized by the feed-forward network, then
//! fine-tuned through the differentiable renderer against content renders of the unstylized
//! source and style renders of the target. The loss must fall below the feed-forward result's.
//! Needs weights/ from tools/weights.sh (a failure in CI, a loud skip elsewhere).

mod common;
mod style_common;

use stylenet::finetune::{finetune_texture, FinetuneOptions};
use stylenet::loss::view::PerceptualViewLoss;
use stylenet::render::camera::CameraRig;
use stylenet::render::differentiable::{DiffRenderer, Texture};
use stylenet::texture::network::GpuStyleNet;
use stylenet::texture::stylize::{content_input, style_code, style_input};
use stylenet::texture::train::GpuTransformTrainer;

#[test]
fn finetuning_with_the_perceptual_loss_lowers_it() {
    let Some(w) = style_common::weights() else { return };
    let gpu = common::gpu();
    let net = GpuStyleNet::upload(&gpu, &w).unwrap();
    let trainer = GpuTransformTrainer::upload(&gpu, &w.transformer).unwrap();
    let (source, target) = stylenet::demo::demo_pair();
    let size = 64;
    let rig = CameraRig {
        azimuths_deg: vec![30.0, 210.0],
        elevations_deg: vec![20.0, 10.0],
        ..CameraRig::orbit(1, 1.6, 45.0)
    };
    let render = |mesh: &stylenet::mesh::Mesh| {
        let r = DiffRenderer::new(&gpu, mesh, &rig, size, size).unwrap();
        let textures: Vec<Texture> = mesh.images.iter().map(Texture::from_image).collect();
        pollster::block_on(r.forward(&gpu, &mesh.positions, &textures))
            .unwrap()
            .0
    };
    let content_renders = render(&source);
    let style_renders = render(&target);
    let mut loss = PerceptualViewLoss::new(
        &gpu,
        &w,
        size,
        size,
        &content_renders.rgba,
        &content_renders.coverage,
        &style_renders.rgba,
        &style_renders.coverage,
    )
    .unwrap();
    let content = content_input(&source.images[0], None, 64).unwrap();
    let code = pollster::block_on(style_code(
        &gpu,
        &net,
        &style_input(&target.images[0], None, 1).unwrap(),
    ))
    .unwrap();
    let options = FinetuneOptions {
        steps: 8,
        rig: rig.clone(),
        view_size: size,
        ..Default::default()
    };
    let (_, report) = pollster::block_on(finetune_texture(
        &gpu,
        &net,
        &trainer,
        &source,
        0,
        &content,
        &code,
        &mut loss,
        &options,
        &mut |_, _, _| true,
    ))
    .unwrap();
    eprintln!(
        "perceptual fine-tuning losses: {:?}; first terms {:?}, best {:?} at step {}",
        report.losses, report.first_terms, report.best_terms, report.best_step
    );
    let (first, best) = (report.losses[0], report.losses[report.best_step as usize]);
    assert!(first > 0.0 && first.is_finite());
    assert!(
        report.best_step > 0 && best < 0.9 * first,
        "loss {first} -> best {best}"
    );
    gpu.take_errors().unwrap();
}
