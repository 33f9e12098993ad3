//! The stages of `stylize` on loaded meshes, one after the other: geometry (fit or network mode: the
//! source's shape warped toward the target's parts) then texture (each source atlas restyled
//! with the style code of the target's texture). The CLI (`stylize`, `demo`, `batch`) and the
//! page (`web.rs`) all run this; they differ only in how they show progress.
//!
//! Joint fine-tuning through the renderer (DESIGN 2.3) is not built yet: `Outcome::notes`
//! says so whenever it was asked for.

use crate::geometry::fit::{fit_warp_async, FitParams, FitTrace};
use crate::gpu::{Gpu, GpuError};
use crate::mesh::Mesh;
use crate::texture::network::GpuStyleNet;
use crate::texture::stylize::{
    source_problem, style_code, stylize_mesh_images, target_style_input, ImageReport, DEFAULT_SIZE,
};
use crate::texture::FeatureMap;

/// Which stages run, and their parameters.
#[derive(Clone, Copy, Debug)]
pub struct Options {
    pub geometry: bool,
    pub texture: bool,
    /// Asked for joint fine-tuning (not built yet: a note says so).
    pub finetune: bool,
    pub fit: FitParams,
    /// Where the geometric stage's part field starts.
    pub geometry_init: GeometryInit,
    /// The texture stage's working size (long side, a multiple of 4, up to
    /// `texture::stylize::MAX_SIZE`).
    pub size: u32,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            geometry: true,
            texture: true,
            finetune: true,
            fit: FitParams::default(),
            geometry_init: GeometryInit::Fit,
            size: DEFAULT_SIZE,
        }
    }
}

/// Where the geometric stage starts (`--geometry-init`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GeometryInit {
    /// fit mode: ellipsoids fitted to each shape, the affines optimized directly
    Fit,
    /// network mode: the built-in geometry network's prediction, then its MLP head optimized
    /// at learning rate `lr` (`geometry::network_init`)
    Network { lr: f32 },
}

/// Progress of a run, reported after each unit of work. Returning false from the callback
/// cancels the run (it then fails with `GpuError::Cancelled`).
#[derive(Clone, Copy, Debug)]
pub enum Progress {
    /// After geometry step `step` of `steps`, with that step's loss.
    Geometry { step: u32, steps: u32, loss: f32 },
    /// `done` of `of` source images restyled (reported once before the first, with done = 0).
    Texture { done: usize, of: usize },
}

/// The texture stage's style: the predictor's input (an image already prepared: resized to
/// 256^2, atlas background filled), what it was made from, and warnings about it.
#[derive(Clone, Debug)]
pub struct Style {
    pub input: FeatureMap,
    pub report: ImageReport,
    pub warnings: Vec<String>,
}

/// The style of the target model's main texture. Err says why there is none, or why the
/// source cannot take one (no UVs, no texture): the caller keeps the source's texture and
/// warns with it.
pub fn plan_style(
    source: &Mesh,
    source_name: &str,
    target: &Mesh,
    target_name: &str,
) -> Result<Style, String> {
    if let Some(problem) = source_problem(source, source_name) {
        return Err(problem);
    }
    style_of(target, target_name)
}

/// The style of `model`'s main texture (named `name` in messages).
pub fn style_of(model: &Mesh, name: &str) -> Result<Style, String> {
    target_style_input(model, name)
        .map(|(input, report, warnings)| Style {
            input,
            report,
            warnings,
        })
        .map_err(|why| format!("{why}: the source's texture is kept"))
}

/// What the geometric stage did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct GeometryReport {
    pub mode: &'static str,
    pub parts: u32,
    pub steps: u32,
    pub points: u32,
    pub seed: u32,
    pub losses: Vec<f32>,
    pub matched_init: bool,
    pub target_yaw_degrees: f32,
}

impl GeometryReport {
    fn new(params: &FitParams, trace: &FitTrace) -> Self {
        GeometryReport {
            mode: "fit",
            parts: params.parts,
            steps: params.steps,
            points: params.points,
            seed: params.seed,
            losses: trace.losses.clone(),
            matched_init: trace.matched_init,
            target_yaw_degrees: trace.target_yaw.to_degrees(),
        }
    }
}

/// What the texture stage did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct TextureReport {
    pub style: ImageReport,
    pub images: Vec<ImageReport>,
    pub size: u32,
    pub style_code_norm: f32,
}

/// A finished run: the result and what each stage did (None: it did not run).
#[derive(Clone, Debug)]
pub struct Outcome {
    pub mesh: Mesh,
    pub geometry: Option<GeometryReport>,
    pub texture: Option<TextureReport>,
    /// What the texture stage could not do and why, palette warnings, and the like.
    pub warnings: Vec<String>,
    /// Notes on what was asked for and is not built (fine-tuning).
    pub notes: Vec<String>,
}

/// The note a run asked to fine-tune carries.
pub const FINETUNE_NOTE: &str = "joint fine-tuning through the renderer (DESIGN 2.3) is not built yet: the \
                                 result is the geometric and texture stages run one after the other";

/// Runs the stages. `style` is the texture stage's style (from `plan_style`, or an image the
/// caller prepared); `Err(why)` or no `net` skips the texture stage, `why` becoming a warning.
/// `net` must be given when `options.texture` is set and `style` is Ok.
pub async fn run(
    gpu: &Gpu,
    net: Option<&GpuStyleNet>,
    source: &Mesh,
    target: &Mesh,
    style: Result<Style, String>,
    options: &Options,
    on_progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<Outcome, GpuError> {
    let mut outcome = Outcome {
        mesh: source.clone(),
        geometry: None,
        texture: None,
        warnings: Vec::new(),
        notes: Vec::new(),
    };
    if options.geometry {
        let steps = options.fit.steps;
        let mut on_step = |step, loss| on_progress(Progress::Geometry { step, steps, loss });
        let (warped, trace, mode) = match options.geometry_init {
            GeometryInit::Fit => {
                let (m, t) = fit_warp_async(gpu, source, target, options.fit, &mut on_step).await?;
                (m, t, "fit")
            }
            GeometryInit::Network { lr } => {
                let net = crate::geometry::network::trained().map_err(GpuError::Failed)?;
                let (m, t) = crate::geometry::network_init::network_warp_async(
                    gpu,
                    source,
                    target,
                    &net,
                    options.fit,
                    lr,
                    crate::geometry::network_init::Anchor::Mean,
                    &mut on_step,
                )
                .await?;
                (m, t, "network")
            }
        };
        outcome.mesh = warped;
        let mut report = GeometryReport::new(&options.fit, &trace);
        report.mode = mode;
        outcome.geometry = Some(report);
    }
    if options.texture {
        match style {
            Err(why) => outcome.warnings.push(why),
            Ok(style) => {
                let net =
                    net.ok_or_else(|| GpuError::Failed("the texture stage needs the style network".into()))?;
                outcome.warnings.extend(style.warnings);
                if !on_progress(Progress::Texture { done: 0, of: 1 }) {
                    return Err(GpuError::Cancelled);
                }
                crate::gpu::yield_now().await;
                let code = style_code(gpu, net, &style.input).await?;
                let mut cancelled = false;
                let (images, reports, warnings) =
                    stylize_mesh_images(gpu, net, &outcome.mesh, &code, options.size, &mut |done, of| {
                        cancelled |= !on_progress(Progress::Texture { done, of });
                    })
                    .await?;
                if cancelled {
                    return Err(GpuError::Cancelled);
                }
                outcome.mesh.images = images;
                outcome.warnings.extend(warnings);
                outcome.texture = Some(TextureReport {
                    style: style.report,
                    images: reports,
                    size: options.size,
                    style_code_norm: code.iter().map(|v| v * v).sum::<f32>().sqrt(),
                });
            }
        }
    }
    if options.finetune {
        outcome.notes.push(FINETUNE_NOTE.into());
    }
    Ok(outcome)
}
