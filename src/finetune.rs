//! Joint fine-tuning at test time (DESIGN 2.3), the texture path: the stylized source (its
//! warped shape, its texture made by the style transformer) is rendered from V views with the
//! differentiable renderer, a loss on those renders (a `ViewLoss`: the perceptual content and
//! style terms, masked by coverage) is sent back through the renderer to the texture, through
//! the transformer to its "transform module" (the style code and the conditional-norm
//! projections), and those are optimized by Adam for a few steps (the paper: about 20).
//!
//! The transformer's conv weights stay frozen. The projections live on the GPU inside the
//! `GpuStyleNet`; `finetune_texture` restores them when it returns, so a net can be reused
//! (batch mode).
//!
//! The geometry path (`finetune_joint` with a `JointGeometry`, fit mode): the same renders'
//! gradient with respect to the vertex positions goes on through the warp to the field's part
//! affines, which Adam updates by it plus the fit loss's own gradient; the step kept is the one
//! with the lowest total (perceptual + fit loss).

use crate::geometry::joint::JointGeometry;
use crate::gpu::{Gpu, GpuError};
use crate::mesh::Mesh;
use crate::optim::Adam;
use crate::render::camera::CameraRig;
use crate::render::differentiable::{DiffRenderer, Texture};
use crate::texture::gpu_map::GpuMap;
use crate::texture::network::{GpuLayer, GpuStyleNet};
use crate::texture::train::GpuTransformTrainer;
use crate::texture::FeatureMap;

/// A loss on the rendered views, and its gradient with respect to them.
#[allow(async_fn_in_trait)] // used through generics only, on one thread (wasm or pollster)
pub trait ViewLoss {
    /// `rgba` [V, H, W, 4] (antialiased albedo, premultiplied by coverage) and `coverage`
    /// [V, H, W]. Returns the total, its named terms (for reports) and d(total)/d(rgba).
    async fn loss_and_grad(
        &mut self,
        gpu: &Gpu,
        rgba: &[[f32; 4]],
        coverage: &[f32],
    ) -> Result<(f32, Vec<(&'static str, f32)>, Vec<[f32; 4]>), GpuError>;
}

/// The fine-tuning's settings.
#[derive(Clone, Debug)]
pub struct FinetuneOptions {
    pub steps: u32,
    pub rig: CameraRig,
    /// Side of each rendered view.
    pub view_size: u32,
    pub lr_code: f32,
    pub lr_projections: f32,
    /// Stop early once the best objective has fallen by less than `min_gain` (a share of the
    /// first step's) over the last `patience` steps; 0 runs all `steps`.
    pub patience: u32,
    pub min_gain: f32,
    /// Keep only steps whose "colour" term (when the loss has one) is no higher than the
    /// feed-forward texture's: fine-tuning may not take the result's colours further from
    /// the target's.
    pub keep_colour: bool,
    /// How far above the feed-forward texture's a kept step's colour term may be, as a share
    /// of it (with `keep_colour`).
    pub colour_tolerance: f32,
}

impl Default for FinetuneOptions {
    fn default() -> Self {
        FinetuneOptions {
            // The paper: about 20 steps converge.
            steps: 20,
            rig: CameraRig::orbit(8, 1.6, 45.0),
            view_size: 256,
            // 0.05 and 1e-3 made the first step's objective jump (Adam moves every one of
            // the 100 code values by about lr at once); 0.02 and 4e-4 fall from the first
            // step on the tuning pairs and end lower.
            lr_code: 0.02,
            lr_projections: 4e-4,
            patience: PATIENCE,
            min_gain: MIN_GAIN,
            keep_colour: false,
            colour_tolerance: 0.0,
        }
    }
}

/// Early stop: the best objective fell by less than `MIN_GAIN` of the first step's over the
/// last `PATIENCE` steps. On the tuning pairs the objective still fell by 0.2-1% a step at
/// step 20, so this ends only runs that have stopped improving.
pub const PATIENCE: u32 = 3;
pub const MIN_GAIN: f32 = 0.002;

/// Progress: after step `step` of `steps`, the loss of the renders that step saw.
pub type OnStep<'a> = dyn FnMut(u32, u32, f32) -> bool + 'a;

/// What `finetune_joint_observed` shows its observer after each step judged: the step, its
/// loss and named terms, and what that step rendered (for a preview of the result as it is
/// being fine-tuned).
pub struct StepView<'a> {
    /// `step` of `steps` (0 = the feed-forward texture judged).
    pub step: u32,
    pub steps: u32,
    /// The objective of the renders this step saw (perceptual terms plus the fit loss).
    pub loss: f32,
    /// Its named terms (`ViewLoss` terms, then "fit" with the geometry path).
    pub terms: &'a [(&'static str, f32)],
    /// The texture this step rendered, [H, W, 3] at the working size.
    pub texture: &'a FeatureMap,
    /// The positions this step rendered (the source warped by the current affines, in the
    /// mesh's space); None without the geometry path (the mesh's own positions).
    pub positions: Option<&'a [[f32; 3]]>,
}

/// Progress with what each step rendered; returning false cancels.
pub type OnStepView<'a> = dyn FnMut(&StepView<'_>) -> bool + 'a;

/// What the fine-tuning did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct FinetuneReport {
    pub steps: u32,
    pub views: usize,
    pub view_size: u32,
    /// The loss at each step, before its update (so `losses[0]` is the feed-forward result's).
    pub losses: Vec<f32>,
    /// The named terms at the first and the best step.
    pub first_terms: Vec<(String, f32)>,
    pub best_terms: Vec<(String, f32)>,
    /// The step whose texture is returned (the lowest loss; 0 = the feed-forward texture).
    pub best_step: u32,
    /// The last step judged: `steps`, or less when the objective stopped falling.
    pub last_step: u32,
    /// With the geometry path: the fit loss at each step (included in `losses`), and the norm
    /// of the renders' gradient with respect to the affines at each update; empty without.
    pub geometry_losses: Vec<f32>,
    pub geometry_render_grads: Vec<f32>,
    /// Wall time of each step (ms; the last only evaluates) and the totals per phase, each
    /// phase ending where its results are read back: `transformer` (its training forward),
    /// `fit` (the warp and the fit loss), `render`, `loss`, `render_backward`, `geometry_step`,
    /// `transformer_backward` (with the Adam updates).
    pub step_ms: Vec<f64>,
    pub phase_ms: Vec<(&'static str, f64)>,
    /// The named terms at every step judged.
    pub step_terms: Vec<Vec<(String, f32)>>,
}

/// Whether the lowest of `losses` fell by less than `min_gain * losses[0]` over the last
/// `patience` steps (never with `patience` 0, nor within the first `2 * patience` steps:
/// the first updates trade a jump in the content term for style, and the objective can take
/// a few steps to come back below the first step's; on the tuning pairs it took 3).
pub fn stalled(losses: &[f32], patience: u32, min_gain: f32) -> bool {
    let p = patience as usize;
    if p == 0 || losses.len() <= 2 * p {
        return false;
    }
    let best = |l: &[f32]| l.iter().copied().fold(f32::INFINITY, f32::min);
    let before = best(&losses[..losses.len() - p]);
    before - best(losses) < min_gain * losses[0].abs()
}

/// Adds the time since `*t` to `phase` in `totals` and restarts `*t`.
fn lap(totals: &mut Vec<(&'static str, f64)>, phase: &'static str, t: &mut f64) {
    let now = crate::gpu::now_ms();
    match totals.iter_mut().find(|(p, _)| *p == phase) {
        Some((_, v)) => *v += now - *t,
        None => totals.push((phase, now - *t)),
    }
    *t = now;
}

/// The norms' projections, in layer order, read from the GPU.
async fn read_projections(gpu: &Gpu, net: &GpuStyleNet) -> Result<Vec<Vec<f32>>, GpuError> {
    let mut out = Vec::new();
    for layer in &net.transformer.layers {
        if let GpuLayer::Conv { norm: Some(n), .. } = layer {
            out.push(gpu.read::<f32>(n.projection()).await?);
        }
    }
    Ok(out)
}

fn write_projections(gpu: &Gpu, net: &GpuStyleNet, packed: &[Vec<f32>]) -> Result<(), GpuError> {
    let norms = net.transformer.layers.iter().filter_map(|l| match l {
        GpuLayer::Conv { norm: Some(n), .. } => Some(n),
        _ => None,
    });
    for (n, p) in norms.zip(packed) {
        n.write_projection(gpu, p)?;
    }
    Ok(())
}

/// [H, W, 3] in (0, 1) -> an RGBA texture (alpha 1).
fn to_texture(map: &FeatureMap) -> Texture {
    Texture {
        width: map.width as u32,
        height: map.height as u32,
        rgba: map
            .data
            .chunks_exact(3)
            .flat_map(|p| [p[0], p[1], p[2], 1.0])
            .collect(),
    }
}

/// Fine-tunes the texture of `mesh` (the stylized source: its positions already warped) at
/// image `index`, whose transformer input is `content` (see `texture::stylize::content_input`)
/// and whose starting style code is `code`. `loss` judges the renders. Returns the best texture
/// at the working size, [H, W, 3], and the report. Other images of `mesh` are rendered as
/// they are.
#[allow(clippy::too_many_arguments)]
pub async fn finetune_texture<L: ViewLoss>(
    gpu: &Gpu,
    net: &GpuStyleNet,
    trainer: &GpuTransformTrainer,
    mesh: &Mesh,
    index: usize,
    content: &FeatureMap,
    code: &[f32],
    loss: &mut L,
    options: &FinetuneOptions,
    on_step: &mut OnStep<'_>,
) -> Result<(FeatureMap, FinetuneReport), GpuError> {
    let (texture, report, _) = finetune_joint(
        gpu, net, trainer, mesh, index, content, code, loss, None, options, on_step,
    )
    .await?;
    Ok((texture, report))
}

/// `finetune_joint_observed` reporting only step, steps and loss.
#[allow(clippy::too_many_arguments)]
pub async fn finetune_joint<L: ViewLoss>(
    gpu: &Gpu,
    net: &GpuStyleNet,
    trainer: &GpuTransformTrainer,
    mesh: &Mesh,
    index: usize,
    content: &FeatureMap,
    code: &[f32],
    loss: &mut L,
    geometry: Option<&mut JointGeometry<'_>>,
    options: &FinetuneOptions,
    on_step: &mut OnStep<'_>,
) -> Result<(FeatureMap, FinetuneReport, Option<Vec<f32>>), GpuError> {
    finetune_joint_observed(
        gpu,
        net,
        trainer,
        mesh,
        index,
        content,
        code,
        loss,
        geometry,
        options,
        &mut |v: &StepView<'_>| on_step(v.step, v.steps, v.loss),
    )
    .await
}

/// `finetune_texture`, and with `geometry` (the fit of `mesh`'s source) the geometry path too:
/// the renders then show the source warped by the current affines (`mesh`'s own positions are
/// not used), and the best step's affines come back as well. `on_step` sees each step judged
/// (`StepView`).
#[allow(clippy::too_many_arguments)]
pub async fn finetune_joint_observed<L: ViewLoss>(
    gpu: &Gpu,
    net: &GpuStyleNet,
    trainer: &GpuTransformTrainer,
    mesh: &Mesh,
    index: usize,
    content: &FeatureMap,
    code: &[f32],
    loss: &mut L,
    mut geometry: Option<&mut JointGeometry<'_>>,
    options: &FinetuneOptions,
    on_step: &mut OnStepView<'_>,
) -> Result<(FeatureMap, FinetuneReport, Option<Vec<f32>>), GpuError> {
    if index >= mesh.images.len() {
        return Err(GpuError::Limit(format!(
            "fine-tuning image {index} of {}",
            mesh.images.len()
        )));
    }
    let renderer = DiffRenderer::new(gpu, mesh, &options.rig, options.view_size, options.view_size)?;
    let mut textures: Vec<Texture> = mesh.images.iter().map(Texture::from_image).collect();
    let content_map = GpuMap::upload(gpu, "finetune content", content)?;
    let original = read_projections(gpu, net).await?;
    let mut projections = original.clone();
    let mut code = code.to_vec();
    let mut adam_code = Adam::new(code.len(), options.lr_code);
    let mut adam_proj: Vec<Adam> = projections
        .iter()
        .map(|p| Adam::new(p.len(), options.lr_projections))
        .collect();
    let mut report = FinetuneReport {
        steps: options.steps,
        views: options.rig.views(),
        view_size: options.view_size,
        losses: Vec::new(),
        first_terms: Vec::new(),
        best_terms: Vec::new(),
        best_step: 0,
        last_step: 0,
        geometry_losses: Vec::new(),
        geometry_render_grads: Vec::new(),
        step_ms: Vec::new(),
        phase_ms: Vec::new(),
        step_terms: Vec::new(),
    };
    let mut best: Option<(f32, FeatureMap, Option<Vec<f32>>)> = None;
    let mut first_colour = None;
    let result = async {
        // Step k renders the texture made with the parameters after k updates; the last
        // iteration only evaluates (so `steps` updates are each judged).
        for step in 0..=options.steps {
            let step_start = crate::gpu::now_ms();
            let mut t = step_start;
            // A cancel (`Gpu::request_cancel`) is taken between the step's GPU round trips, not
            // only at the end of a step (a step of the page's light rig takes seconds on a CPU
            // adapter).
            let code_gpu = gpu.storage("finetune code", &code)?;
            let mut enc = gpu.encoder();
            let (out, tape) = trainer.transform_train(gpu, &mut enc, net, &content_map, &code_gpu)?;
            gpu.submit(enc);
            let texture = out.download(gpu).await?;
            textures[index] = to_texture(&texture);
            lap(&mut report.phase_ms, "transformer", &mut t);
            gpu.check_cancel()?;
            let (positions, fit_loss) = match geometry.as_deref_mut() {
                Some(g) => {
                    let (p, l) = g.evaluate().await?;
                    report.geometry_losses.push(l);
                    (Some(p), l)
                }
                None => (None, 0.0),
            };
            let positions = positions.as_deref().unwrap_or(&mesh.positions);
            lap(&mut report.phase_ms, "fit", &mut t);
            gpu.check_cancel()?;
            let (rendered, render_tape) = renderer.forward(gpu, positions, &textures).await?;
            lap(&mut report.phase_ms, "render", &mut t);
            gpu.check_cancel()?;
            let (perceptual, terms, d_rgba) = loss
                .loss_and_grad(gpu, &rendered.rgba, &rendered.coverage)
                .await?;
            lap(&mut report.phase_ms, "loss", &mut t);
            gpu.check_cancel()?;
            let total = perceptual + fit_loss;
            if !total.is_finite() {
                return Err(GpuError::Failed(format!(
                    "fine-tuning: the loss is {total} at step {step}"
                )));
            }
            report.losses.push(total);
            let named = || terms.iter().map(|(n, v)| (n.to_string(), *v)).collect::<Vec<_>>();
            report.step_terms.push(named());
            let colour = terms.iter().find(|(n, _)| *n == "colour").map(|t| t.1);
            if step == 0 {
                report.first_terms = named();
                first_colour = colour;
            }
            let colour_kept = match (colour, first_colour) {
                (Some(c), Some(c0)) if options.keep_colour => c <= c0 + options.colour_tolerance * c0.abs(),
                _ => true,
            };
            let accepted = best.as_ref().is_none_or(|(b, _, _)| total < *b) && colour_kept;
            let mut shown = terms.clone();
            if geometry.is_some() {
                shown.push(("fit", fit_loss));
            }
            let view = StepView {
                step,
                steps: options.steps,
                loss: total,
                terms: &shown,
                texture: &texture,
                positions: geometry.is_some().then_some(positions),
            };
            if !on_step(&view) {
                return Err(GpuError::Cancelled);
            }
            if accepted {
                best = Some((total, texture, geometry.as_deref().map(|g| g.affines().to_vec())));
                report.best_step = step;
                report.best_terms = named();
            }
            report.last_step = step;
            if step == options.steps || stalled(&report.losses, options.patience, options.min_gain) {
                report.step_ms.push(crate::gpu::now_ms() - step_start);
                break;
            }
            // Back through the renderer to the texture, then through the transformer.
            let grads = renderer.backward(gpu, &render_tape, &d_rgba).await?;
            lap(&mut report.phase_ms, "render_backward", &mut t);
            gpu.check_cancel()?;
            if let Some(g) = geometry.as_deref_mut() {
                report
                    .geometry_render_grads
                    .push(g.step(&grads.dpositions).await?);
                lap(&mut report.phase_ms, "geometry_step", &mut t);
                gpu.check_cancel()?;
            }
            let dtex = &grads.dtextures[index];
            let d_output: Vec<f32> = dtex.chunks_exact(4).flat_map(|p| [p[0], p[1], p[2]]).collect();
            let d_map = GpuMap::upload(
                gpu,
                "finetune d texture",
                &FeatureMap::from_vec(out.height as usize, out.width as usize, 3, d_output)
                    .ok_or_else(|| GpuError::Failed("fine-tuning: texture gradient size".into()))?,
            )?;
            let mut enc = gpu.encoder();
            let g = trainer.transform_backward(gpu, &mut enc, net, &tape, &d_map)?;
            gpu.submit(enc);
            let mut dcode: Vec<f32> = gpu.read(&g.dstyle_code).await?;
            dcode.truncate(code.len());
            adam_code
                .step(&mut code, &dcode)
                .map_err(|e| GpuError::Failed(e.to_string()))?;
            for ((p, (_, gbuf)), adam) in projections
                .iter_mut()
                .zip(&g.dprojections)
                .zip(adam_proj.iter_mut())
            {
                let gp: Vec<f32> = gpu.read(gbuf).await?;
                let len = p.len();
                adam.step(p, &gp[..len])
                    .map_err(|e| GpuError::Failed(e.to_string()))?;
            }
            write_projections(gpu, net, &projections)?;
            lap(&mut report.phase_ms, "transformer_backward", &mut t);
            gpu.check_cancel()?;
            report.step_ms.push(crate::gpu::now_ms() - step_start);
            crate::gpu::yield_now().await;
        }
        Ok(())
    }
    .await;
    // The net is shared: put its projections back whatever happened.
    write_projections(gpu, net, &original)?;
    result?;
    let (_, texture, affines) = best.ok_or_else(|| GpuError::Failed("fine-tuning ran no step".into()))?;
    Ok((texture, report, affines))
}

/// What the joint stage needs besides the style network: the weights (the perceptual loss is
/// made from the predictor's) and the transformer's training mode. Made once per process.
pub struct Finetuner {
    pub weights: crate::texture::StyleWeights,
    pub trainer: GpuTransformTrainer,
}

impl Finetuner {
    pub fn new(gpu: &Gpu, weights: crate::texture::StyleWeights) -> Result<Finetuner, GpuError> {
        let trainer = GpuTransformTrainer::upload(gpu, &weights.transformer)?;
        Ok(Finetuner { weights, trainer })
    }
}

/// Renders `mesh` as it is (its own textures) from `options`' rig: the perceptual loss's
/// content (the source) and style (the target) targets. Returns RGBA and coverage.
pub async fn render_as_is(
    gpu: &Gpu,
    mesh: &Mesh,
    options: &FinetuneOptions,
) -> Result<(Vec<[f32; 4]>, Vec<f32>), GpuError> {
    let side = options.view_size;
    let r = DiffRenderer::new(gpu, mesh, &options.rig, side, side)?;
    let textures: Vec<Texture> = mesh.images.iter().map(Texture::from_image).collect();
    let (out, _) = r.forward(gpu, &mesh.positions, &textures).await?;
    Ok((out.rgba, out.coverage))
}

#[cfg(test)]
mod tests {
    use super::stalled;

    #[test]
    fn stops_only_when_the_best_stops_falling() {
        // Falling by 1% of the first a step: never stalled at a 0.2% floor.
        let falling: Vec<f32> = (0..12).map(|i| 10.0 - 0.1 * i as f32).collect();
        assert!((0..=falling.len()).all(|n| !stalled(&falling[..n], 3, 0.002)));
        // Flat after step 4 (noise below the floor): stalled once 3 steps have shown no gain.
        let flat = [10.0, 9.0, 8.5, 8.2, 8.0, 8.01, 7.995, 8.02];
        assert!(!stalled(&flat[..7], 3, 0.002));
        assert!(stalled(&flat[..8], 3, 0.002));
        // A rise for as long as the patience, early on, is not a stall.
        let rising = [10.0, 11.0, 10.5, 10.2];
        assert!(!stalled(&rising, 3, 0.002));
        // A rise then a new best within the window is a gain.
        let recovering = [10.0, 11.0, 10.5, 10.2, 9.0];
        assert!(!stalled(&recovering, 3, 0.002));
        // Patience 0 never stops.
        assert!(!stalled(&flat, 0, 0.002));
    }
}
