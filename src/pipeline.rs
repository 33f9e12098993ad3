//! The stages of `stylize` on loaded meshes, one after the other: geometry (fit or network mode: the
//! source's shape warped toward the target's parts) then texture (each source atlas restyled
//! with the style code of the target's texture). The CLI (`stylize`, `demo`, `batch`) and the
//! page (`web.rs`) all run this; they differ only in how they show progress.
//!
//! Then, unless turned off, joint fine-tuning (DESIGN 2.3, `finetune.rs`): the texture's
//! transform module and, in fit mode, the field's part affines (`geometry::joint`) optimized
//! through renders of the result. In network mode the network's MLP is not fine-tuned
//! through the renders (`Outcome::notes` says so).

use crate::error::Error;
use crate::finetune::{finetune_joint, render_as_is, FinetuneOptions, Finetuner};
use crate::geometry::fit::{fit_async, FitParams, FitState, FitTrace};
use crate::geometry::joint::{JointGeometry, JOINT_GEOMETRY_LR};
use crate::gpu::{Gpu, GpuError};
use crate::loss::view::PerceptualViewLoss;
use crate::mesh::Mesh;
use crate::render::camera::CameraRig;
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
    /// Joint fine-tuning through the renderer (needs the texture stage).
    pub finetune: bool,
    /// Its geometry path (fit mode): the part affines optimized by the renders too.
    pub finetune_geometry: bool,
    /// Its Adam steps, views and view side (a multiple of 16).
    pub finetune_steps: u32,
    pub views: usize,
    pub view_size: u32,
    pub fit: FitParams,
    /// Where the geometric stage's part field starts.
    pub geometry_init: GeometryInit,
    /// The texture stage's working size (long side, a multiple of 4, up to
    /// `texture::stylize::MAX_SIZE`).
    pub size: u32,
    /// The weights of the fine-tuning objective's terms.
    pub weights: LossWeights,
    /// How much of the target's texture style to take (`--texture-strength T`, 0 to 1): the
    /// style code is `(1 - T) * code(the source's own main image) + T * code(the target)`,
    /// blended in the style network's code space as Magenta's arbitrary style transfer
    /// interpolates styles; fine-tuning starts from that code, with its style and colour
    /// terms' weights scaled by T. At 1 (the default) the source's code is not computed and the
    /// result is the full restyle.
    pub texture_strength: f32,
}

/// The largest `Options::texture_strength` (the target's style in full).
pub const MAX_TEXTURE_STRENGTH: f32 = 1.0;

/// The joint objective: `content * L_content + style * L_style + colour * L_colour + fit *
/// L_fit` (DESIGN 2.3: beta, gamma, and the fit loss unweighted; the colour term is ours:
/// `loss::view::colour_loss_and_grad`, weight 20 from the tuning pairs of
/// docs/finetune-ablation.md).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossWeights {
    pub content: f32,
    pub style: f32,
    pub colour: f32,
    pub fit: f32,
}

/// The colour term's weight: on the tuning pairs it brings the result's colour statistics
/// closer to the target's than the feed-forward texture's without holding back the style term.
pub const COLOUR_WEIGHT: f32 = 20.0;

impl Default for LossWeights {
    fn default() -> Self {
        LossWeights {
            content: crate::loss::CONTENT_WEIGHT,
            style: crate::loss::STYLE_WEIGHT,
            colour: COLOUR_WEIGHT,
            fit: 1.0,
        }
    }
}

impl Default for Options {
    fn default() -> Self {
        Options {
            geometry: true,
            texture: true,
            finetune: true,
            finetune_geometry: true,
            finetune_steps: 20,
            views: 8,
            view_size: 256,
            fit: FitParams::default(),
            geometry_init: GeometryInit::Fit,
            size: DEFAULT_SIZE,
            weights: LossWeights::default(),
            texture_strength: MAX_TEXTURE_STRENGTH,
        }
    }
}

impl Options {
    /// The options no stage can honour, as a usage error (the CLI's flags and the page's
    /// options are checked against the same ranges the kernels take).
    pub fn check(&self) -> Result<(), Error> {
        let fit = &self.fit;
        let max_parts = crate::geometry::skinning::MAX_PARTS;
        if self.geometry {
            if !(1..=max_parts).contains(&fit.parts) {
                return Err(Error::usage(format!(
                    "--parts {}: expected 1 to {max_parts}",
                    fit.parts
                )));
            }
            if fit.points < 16 * fit.parts {
                return Err(Error::usage(format!(
                    "--points {}: expected at least {} (16 per part)",
                    fit.points,
                    16 * fit.parts
                )));
            }
            if let Some(yaw) = fit.target_yaw {
                if !yaw.is_finite() {
                    return Err(Error::usage(format!(
                        "--target-yaw {}: expected a number of degrees",
                        yaw.to_degrees()
                    )));
                }
            }
        }
        Ok(())
    }
}

/// Largest triangle count the rasterizer takes: triangle ids are stored in an f32 channel,
/// exact below 2^24.
pub const MAX_TRIANGLES: usize = (1 << 24) - 1;

/// What every stage needs of a model, checked before any GPU work so that a model no stage
/// can use is bad input naming `name` (not a failure deep in a kernel): triangles, finite
/// positions, a bounding box with some extent and, for the geometric stage, some surface
/// area to sample.
pub fn check_mesh(mesh: &Mesh, name: &str, geometry: bool) -> Result<(), Error> {
    let bad = |problem: String| Err(Error::file(name, problem));
    if mesh.triangles.is_empty() {
        return bad("no triangles to stylize".into());
    }
    if mesh.triangle_count() > MAX_TRIANGLES {
        return bad(format!(
            "{} triangles: the rasterizer takes at most {MAX_TRIANGLES} (decimate the model)",
            mesh.triangle_count()
        ));
    }
    if mesh.positions.iter().flatten().any(|v| !v.is_finite()) {
        return bad("a vertex position is NaN or infinite".into());
    }
    let d = mesh.diagonal();
    if !(d > 0.0 && d.is_finite()) {
        return bad(format!(
            "its bounding box has diagonal {d}, so it cannot be normalized"
        ));
    }
    let area = mesh.surface_area();
    if geometry && (area.is_nan() || area <= 0.0) {
        return bad("every triangle is degenerate (zero surface area), so there is nothing to sample".into());
    }
    Ok(())
}

/// `Options::check`, then `check_mesh` on the models the stages asked for will read: what
/// `run` checks first, for callers that want bad input reported before they make a device.
/// A source that cannot take a texture (no UVs, no base-colour texture) is only a warning
/// while the geometric stage runs, but bad input when the texture stage is all there is.
pub fn check_pair(source: &Mesh, target: &Mesh, names: [&str; 2], options: &Options) -> Result<(), Error> {
    options.check()?;
    check_mesh(source, names[0], options.geometry)?;
    if options.texture && !options.geometry && source_problem(source, names[0]).is_some() {
        let lacks = if source.has_uvs {
            "no base-colour texture"
        } else {
            "no UVs"
        };
        return Err(Error::file(
            names[0],
            format!("{lacks}, so the texture stage cannot restyle it, and the geometric stage is off"),
        ));
    }
    if options.geometry || options.finetune {
        check_mesh(target, names[1], options.geometry)?;
    }
    Ok(())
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
    /// After fine-tuning step `step` of `steps` (0 = the feed-forward texture judged), with
    /// the perceptual loss of the renders that step saw.
    Finetune { step: u32, steps: u32, loss: f32 },
}

/// The texture stage's style: the predictor's input (an image already prepared: resized to
/// 256^2, atlas background filled), what it was made from, and warnings about it.
#[derive(Clone, Debug)]
pub struct Style {
    pub input: FeatureMap,
    pub report: ImageReport,
    pub warnings: Vec<String>,
    /// The model the style comes from when its texture is a palette: `run` then makes the
    /// input from renders of it (`style_from_renders`).
    pub palette_model: Option<Box<Mesh>>,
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
            palette_model: report.palette.then(|| Box::new(model.clone())),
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
    /// `Options::texture_strength`: the share of the target's style code in the code used (the
    /// rest is the source's own).
    pub strength: f32,
}

/// A finished run: the result and what each stage did (None: it did not run).
#[derive(Clone, Debug)]
pub struct Outcome {
    pub mesh: Mesh,
    pub geometry: Option<GeometryReport>,
    pub texture: Option<TextureReport>,
    pub finetune: Option<crate::finetune::FinetuneReport>,
    /// What the texture stage could not do and why, palette warnings, and the like.
    pub warnings: Vec<String>,
    /// Notes on what was asked for and is not built (fine-tuning).
    pub notes: Vec<String>,
    /// The geometric stage's warp as a field (None: the geometry was not warped), for what
    /// export moves besides the vertices (joints, pivots, morph targets).
    pub field: Option<crate::geometry::field::WarpField>,
}

/// Notes on what fine-tuning does not do yet.
pub const GEOMETRY_PATH_NOTE: &str = "fine-tuning optimized the texture's transform module through the \
                                      renderer; its geometry path runs in fit mode only (with \
                                      --geometry-init network the network's MLP is not fine-tuned by the \
                                      renders)";
pub const NO_TEXTURE_NOTE: &str =
    "joint fine-tuning needs the texture stage (it optimizes the style network's \
                                   transform module); without it only the geometric stage ran";

/// The joint stage on the texture the texture stage made: the source's main image (the one
/// read by the largest share of its surface) fine-tuned through renders of the warped result
/// against renders of the source (content) and the target (style).
#[allow(clippy::too_many_arguments)]
async fn finetune_stage(
    gpu: &Gpu,
    net: &GpuStyleNet,
    finetuner: &Finetuner,
    source: &Mesh,
    target: &Mesh,
    outcome: &mut Outcome,
    code: &[f32],
    fit: Option<FitState<'_>>,
    options: &Options,
    source_name: &str,
    on_progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<crate::finetune::FinetuneReport, Error> {
    let index = crate::texture::atlas::main_image(source).ok_or_else(|| {
        Error::file(
            source_name,
            "no texture covers any of its surface, so fine-tuning has no texture to optimize",
        )
    })?;
    let image = &source.images[index];
    let (ww, wh) = crate::texture::stylize::working_size(image.width, image.height, options.size);
    let grid = crate::texture::atlas::uv_coverage(
        source,
        index,
        ww as usize,
        wh as usize,
        (image.width, image.height),
    );
    let content = crate::texture::stylize::content_input(image, Some(&grid), options.size)?;
    let fopts = FinetuneOptions {
        steps: options.finetune_steps,
        rig: CameraRig::orbit(options.views, 1.6, 45.0),
        view_size: options.view_size,
        keep_colour: true,
        colour_tolerance: COLOUR_TOLERANCE,
        ..Default::default()
    };
    // Content: the result as the two stages made it (its restyled texture on its warped
    // shape), not the source. Renders of the source's own texture pull the colours back to
    // the source's (docs/finetune-ablation.md: content to the source made the style and
    // colour distances worse than the feed-forward result's on the tuning pairs), and renders
    // of the unwarped source do not even line up with the warped shape's.
    let content_mesh = &outcome.mesh;
    let (content_rgba, content_coverage) = render_as_is(gpu, content_mesh, &fopts).await?;
    let (style_rgba, style_coverage) = render_as_is(gpu, target, &fopts).await?;
    let mut loss = PerceptualViewLoss::new(
        gpu,
        &finetuner.weights,
        fopts.view_size,
        fopts.view_size,
        &content_rgba,
        &content_coverage,
        &style_rgba,
        &style_coverage,
    )?;
    let w = options.weights;
    // The terms that pull toward the target (style, colour) scaled by the texture strength,
    // so fine-tuning does not undo the dial: at 0 only the content term (the blended
    // result itself) remains; at 1 the weights are as given.
    let t = options.texture_strength;
    loss.loss.content_weight = w.content;
    loss.loss.style_weight = w.style * t;
    loss.colour_weight = w.colour * t;
    let mut geometry = fit
        .map(|f| JointGeometry::new(f, source, JOINT_GEOMETRY_LR).map(|g| g.with_fit_weight(w.fit)))
        .transpose()?;
    let (texture, report, affines) = finetune_joint(
        gpu,
        net,
        &finetuner.trainer,
        &outcome.mesh,
        index,
        &content,
        code,
        &mut loss,
        geometry.as_mut(),
        &fopts,
        &mut |step, steps, loss| on_progress(Progress::Finetune { step, steps, loss }),
    )
    .await?;
    outcome.mesh.images[index] = crate::texture::stylize::resized_into(&texture, image);
    if let (Some(g), Some(a)) = (&geometry, affines) {
        let warped = g.mesh(source, &a).await?;
        outcome.mesh.positions = warped.positions;
        outcome.mesh.normals = warped.normals;
        if let Some(crate::geometry::field::WarpField::Parts { affines, .. }) = outcome.field.as_mut() {
            *affines = a;
        }
    }
    Ok(report)
}

/// How far above the feed-forward texture's a kept fine-tuning step's colour term may go, as a
/// share of it. At 0 the tuning pair ClearcoatWicker -> GlassHurricaneCandleHolder kept its
/// first step although later ones were closer to the target in the judge's CIELAB colour
/// (the sRGB term and the judge's Lab distance disagree at this scale).
pub const COLOUR_TOLERANCE: f32 = 0.25;

/// Views and tile side of `style_from_renders`' mosaic (2 x 2 tiles make the predictor's
/// 256^2 input).
const STYLE_RENDER_VIEWS: usize = 4;
const STYLE_RENDER_TILE: usize = 128;

/// The predictor's input made from renders of `model` as it looks (its textures on its
/// shape): four views, each cropped to the square around its silhouette, tiled 2 x 2, the
/// background filled with patches of the covered pixels (`atlas::fill_by_patches`). For
/// palette targets, whose texture image is a swatch of flat colours in no arrangement a style
/// network could read, this is what the target looks like.
pub async fn style_from_renders(gpu: &Gpu, model: &Mesh) -> Result<FeatureMap, Error> {
    let side = 2 * STYLE_RENDER_TILE as u32;
    let fopts = FinetuneOptions {
        rig: CameraRig::orbit(STYLE_RENDER_VIEWS, 1.6, 45.0),
        view_size: side,
        ..Default::default()
    };
    let (rgba, coverage) = render_as_is(gpu, model, &fopts).await?;
    let (n, t) = (side as usize, STYLE_RENDER_TILE);
    let mut mosaic = FeatureMap::zeros(2 * t, 2 * t, 3);
    let mut covered = vec![false; 4 * t * t];
    for v in 0..STYLE_RENDER_VIEWS {
        let (px, cov) = (
            &rgba[v * n * n..(v + 1) * n * n],
            &coverage[v * n * n..(v + 1) * n * n],
        );
        // The square around the silhouette (pixels at least half covered).
        let (mut x0, mut y0, mut x1, mut y1) = (n, n, 0, 0);
        for (i, &m) in cov.iter().enumerate() {
            if m >= 0.5 {
                let (x, y) = (i % n, i / n);
                (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x + 1), y1.max(y + 1));
            }
        }
        if x0 >= x1 {
            continue;
        }
        let s = (x1 - x0).max(y1 - y0);
        let (cx, cy) = ((x0 + x1) / 2, (y0 + y1) / 2);
        let (ox, oy) = (v % 2 * t, v / 2 * t);
        // Nearest sampling of the crop into the tile; outside the view counts as uncovered.
        for ty in 0..t {
            for tx in 0..t {
                let sx = (cx + (tx * s) / t) as isize - (s / 2) as isize;
                let sy = (cy + (ty * s) / t) as isize - (s / 2) as isize;
                if sx < 0 || sy < 0 || sx >= n as isize || sy >= n as isize {
                    continue;
                }
                let i = sy as usize * n + sx as usize;
                let m = cov[i];
                if m < 0.5 {
                    continue;
                }
                let o = (oy + ty) * 2 * t + ox + tx;
                covered[o] = true;
                for (out, &p) in mosaic.data[o * 3..o * 3 + 3].iter_mut().zip(&px[i][..3]) {
                    *out = (p / m).clamp(0.0, 1.0);
                }
            }
        }
    }
    if !covered.iter().any(|&c| c) {
        return Err(Error::input(
            "the model covers no pixel of its renders, so they show no style",
        ));
    }
    Ok(crate::texture::atlas::fill_by_patches(&mosaic, &covered, 1))
}

/// The style code of `source`'s own main image (named `name` in errors), as the target's is
/// made: its atlas through the predictor, or renders of it when its texture is a palette.
async fn source_style_code(
    gpu: &Gpu,
    net: &GpuStyleNet,
    source: &Mesh,
    name: &str,
) -> Result<Vec<f32>, Error> {
    let (input, report, _) = target_style_input(source, name).map_err(|why| Error::file(name, why))?;
    let input = if report.palette {
        style_from_renders(gpu, source)
            .await
            .map_err(|e| e.in_file(name))?
    } else {
        input
    };
    Ok(style_code(gpu, net, &input).await?)
}

/// `target` becomes `(1 - t) * own + t * target`, element by element.
pub fn blend_codes(target: &mut [f32], own: &[f32], t: f32) {
    for (c, &o) in target.iter_mut().zip(own) {
        *c = (1.0 - t) * o + t * *c;
    }
}

/// What a run says when the target's texture is a palette and the style comes from renders.
pub const PALETTE_TARGET_NOTE: &str = "the target's texture is a colour palette (flat colours, no \
     pattern), so the style was taken from renders of the target as it looks instead";

/// Runs the stages. `style` is the texture stage's style (from `plan_style`, or an image the
/// caller prepared); `Err(why)` or no `net` skips the texture stage, `why` becoming a warning.
/// `net` must be given when `options.texture` is set and `style` is Ok. `names` are
/// [source, target] as errors name them (file paths in the CLI): the inputs are checked
/// (`Options::check`, `check_mesh`) before any GPU work.
#[allow(clippy::too_many_arguments)]
pub async fn run(
    gpu: &Gpu,
    net: Option<&GpuStyleNet>,
    finetuner: Option<&Finetuner>,
    source: &Mesh,
    target: &Mesh,
    names: [&str; 2],
    style: Result<Style, String>,
    options: &Options,
    on_progress: &mut dyn FnMut(Progress) -> bool,
) -> Result<Outcome, Error> {
    check_pair(source, target, names, options)?;
    let [source_name, _] = names;
    let mut outcome = Outcome {
        mesh: source.clone(),
        geometry: None,
        texture: None,
        finetune: None,
        warnings: Vec::new(),
        notes: Vec::new(),
        field: None,
    };
    let mut style_code_used = None;
    // Fit mode's field, kept for the joint stage's geometry path.
    let mut fit_state = None;
    if options.geometry {
        let steps = match options.geometry_init {
            GeometryInit::Fit => options.fit.total_steps(),
            GeometryInit::Network { .. } => options.fit.steps,
        };
        let mut on_step = |step, loss| on_progress(Progress::Geometry { step, steps, loss });
        let (warped, trace, mode) = match options.geometry_init {
            GeometryInit::Fit => {
                let (state, t) = fit_async(gpu, source, target, options.fit, &mut on_step).await?;
                let m = state.warp(source).await?;
                outcome.field = Some(crate::geometry::field::WarpField::Parts {
                    norm: state.norm,
                    ellipsoids: state.ellipsoids.clone(),
                    affines: state.affines.clone(),
                });
                if options.finetune && options.finetune_geometry {
                    fit_state = Some(state);
                }
                (m, t, "fit")
            }
            GeometryInit::Network { lr } => {
                let net = crate::geometry::network::trained()
                    .map_err(|e| Error::file(crate::geometry::network::TRAINED_WEIGHTS_FILE, e))?;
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
        if outcome.field.is_none() {
            outcome.field = crate::geometry::field::WarpField::from_meshes(source, &warped);
        }
        outcome.mesh = warped;
        let mut report = GeometryReport::new(&options.fit, &trace);
        report.mode = mode;
        outcome.geometry = Some(report);
    }
    if options.texture {
        match style {
            Err(why) => outcome.warnings.push(why),
            Ok(mut style) => {
                let net = net.ok_or_else(|| {
                    Error::usage("the texture stage needs the style network: load its weights first")
                })?;
                if let Some(model) = style.palette_model.take() {
                    style.input = style_from_renders(gpu, &model)
                        .await
                        .map_err(|e| e.in_file(&style.report.name))?;
                    style.warnings.retain(|w| !w.starts_with("the target's texture"));
                    outcome.notes.push(PALETTE_TARGET_NOTE.into());
                }
                outcome.warnings.extend(style.warnings);
                if !on_progress(Progress::Texture { done: 0, of: 1 }) {
                    return Err(GpuError::Cancelled.into());
                }
                crate::gpu::yield_now().await;
                let mut code = style_code(gpu, net, &style.input).await?;
                let strength = options.texture_strength;
                if strength != MAX_TEXTURE_STRENGTH {
                    let own = source_style_code(gpu, net, source, source_name).await?;
                    blend_codes(&mut code, &own, strength);
                }
                let mut cancelled = false;
                let (images, reports, warnings) =
                    stylize_mesh_images(gpu, net, &outcome.mesh, &code, options.size, &mut |done, of| {
                        cancelled |= !on_progress(Progress::Texture { done, of });
                    })
                    .await?;
                if cancelled {
                    return Err(GpuError::Cancelled.into());
                }
                outcome.mesh.images = images;
                outcome.warnings.extend(warnings);
                style_code_used = Some(code.clone());
                outcome.texture = Some(TextureReport {
                    style: style.report,
                    images: reports,
                    size: options.size,
                    style_code_norm: code.iter().map(|v| v * v).sum::<f32>().sqrt(),
                    strength,
                });
            }
        }
    }
    if options.finetune {
        match (finetuner, net, style_code_used) {
            (Some(ft), Some(net), Some(code)) if options.finetune_steps > 0 => {
                let report = finetune_stage(
                    gpu,
                    net,
                    ft,
                    source,
                    target,
                    &mut outcome,
                    &code,
                    fit_state,
                    options,
                    source_name,
                    on_progress,
                )
                .await?;
                outcome.finetune = Some(report);
                if options.geometry && matches!(options.geometry_init, GeometryInit::Network { .. }) {
                    outcome.notes.push(GEOMETRY_PATH_NOTE.into());
                }
            }
            (_, _, None) => outcome.notes.push(NO_TEXTURE_NOTE.into()),
            _ => {}
        }
    }
    Ok(outcome)
}
