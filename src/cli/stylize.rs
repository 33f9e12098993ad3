//! `stylize` and `demo`: the pipeline (`stylenet::pipeline`) with progress bars on stderr and a
//! JSON report. `batch` (cli/batch.rs) runs the same per pair.

use crate::{ms, read_image, warn_all, write_atomic, Failure};
use serde_json::{json, Value};
use std::path::Path;
use std::time::Instant;
use stylenet::finetune::Finetuner;
use stylenet::gpu::Gpu;
use stylenet::io;
use stylenet::pipeline::{self, Options, Outcome, Progress, Style};
use stylenet::texture::network::GpuStyleNet;
use stylenet::texture::stylize::{source_problem, style_input, ImageReport, MAX_SIZE};

pub fn check_size(size: u32) -> Result<(), Failure> {
    // 2048^2 is the largest that runs untiled within WebGPU's default 128 MiB storage binding:
    // its largest activation is 8 channels at full resolution, exactly 128 MiB.
    if !(8..=MAX_SIZE).contains(&size) || size % 4 != 0 {
        return Err(Failure::usage(format!(
            "--size {size}: expected a multiple of 4 from 8 to {MAX_SIZE} (the style network's largest \
             activation must fit WebGPU's 128 MiB storage binding)"
        )));
    }
    Ok(())
}

pub fn check_options(options: &Options) -> Result<(), Failure> {
    if !options.geometry && !options.texture {
        return Err(Failure::usage(
            "--no-geometry with --no-texture leaves nothing to do",
        ));
    }
    options.check()?;
    let strength = options.fit.strength;
    if !(0.0..=stylenet::geometry::strength::MAX_STRENGTH).contains(&strength) {
        return Err(Failure::usage(format!(
            "--geometry-strength {strength}: expected 0 to {}",
            stylenet::geometry::strength::MAX_STRENGTH
        )));
    }
    let t = options.texture_strength;
    if !(0.0..=stylenet::pipeline::MAX_TEXTURE_STRENGTH).contains(&t) {
        return Err(Failure::usage(format!(
            "--texture-strength {t}: expected 0 (the source's own texture) to {}",
            stylenet::pipeline::MAX_TEXTURE_STRENGTH
        )));
    }
    if options.finetune {
        let w = options.weights;
        for (flag, v) in [
            ("--content-weight", w.content),
            ("--style-weight", w.style),
            ("--colour-weight", w.colour),
            ("--fit-weight", w.fit),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Failure::usage(format!(
                    "{flag} {v}: expected a number of 0 or more"
                )));
            }
        }
        if !(1..=64).contains(&options.views) {
            return Err(Failure::usage(format!(
                "--views {}: expected 1 to 64",
                options.views
            )));
        }
        if !(16..=1024).contains(&options.view_size) || options.view_size % 16 != 0 {
            return Err(Failure::usage(format!(
                "--view-size {}: expected a multiple of 16 from 16 to 1024 (the perceptual features go down to 1/16)",
                options.view_size
            )));
        }
    }
    check_size(options.size)
}

pub fn load_style_weights() -> Result<stylenet::texture::StyleWeights, Failure> {
    stylenet::texture::weights::StyleWeights::load_default()
        .map_err(|e| Failure::file(e.file.clone(), e.problem.clone()))
}

/// The GPU device and, when the texture stage may run, the style network (and, for
/// fine-tuning, its training mode and the perceptual loss's weights): made once per command
/// (a batch reuses them for every pair).
pub struct Engine {
    pub gpu: Gpu,
    pub net: Option<GpuStyleNet>,
    pub finetuner: Option<Finetuner>,
}

impl Engine {
    /// The weights are read first: a missing file is bad input (exit 1) that needs no GPU.
    pub fn new(texture: bool, finetune: bool) -> Result<Engine, Failure> {
        let weights = if texture {
            Some(load_style_weights()?)
        } else {
            None
        };
        let gpu = Gpu::new_blocking()?;
        eprintln!("adapter: {}", gpu.describe());
        let net = weights
            .as_ref()
            .map(|w| GpuStyleNet::upload(&gpu, w))
            .transpose()?;
        let finetuner = match weights {
            Some(w) if finetune => Some(Finetuner::new(&gpu, w)?),
            _ => None,
        };
        Ok(Engine { gpu, net, finetuner })
    }
}

/// The texture stage's style for a pair: from `texture_target` (an image, or a model whose
/// main texture is used) or else the target's main texture. Ok(Err(why)) when there is none
/// or the source cannot take one (the source's texture is then kept, with that warning).
pub fn style_for(
    source: &stylenet::Mesh,
    source_name: &str,
    target: &stylenet::Mesh,
    target_name: &str,
    texture_target: Option<&Path>,
) -> Result<Result<Style, String>, Failure> {
    if let Some(problem) = source_problem(source, source_name) {
        return Ok(Err(problem));
    }
    let Some(path) = texture_target else {
        return Ok(pipeline::style_of(target, target_name));
    };
    let shown = path.display().to_string();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if matches!(ext.as_str(), "glb" | "gltf") {
        let m = io::load_path(path)?;
        warn_all(&shown, &m.warnings);
        return Ok(pipeline::style_of(&m.mesh, &shown));
    }
    let image = read_image(path)?;
    let input = style_input(&image, None, 1).map_err(|e| Failure::file(&shown, e.to_string()))?;
    let report = ImageReport {
        name: shown,
        width: image.width,
        height: image.height,
        covered: 1.0,
        palette: false,
    };
    Ok(Ok(Style {
        input,
        report,
        warnings: Vec::new(),
        palette_model: None,
    }))
}

/// Runs the pipeline with a progress bar on stderr, then prints what each stage did, its
/// warnings and notes.
pub fn run_with_progress(
    engine: &Engine,
    source: &stylenet::Mesh,
    target: &stylenet::Mesh,
    names: [&str; 2],
    style: Result<Style, String>,
    options: &Options,
) -> Result<Outcome, Failure> {
    let bar = indicatif::ProgressBar::new(match options.geometry_init {
        stylenet::pipeline::GeometryInit::Fit => options.fit.total_steps(),
        stylenet::pipeline::GeometryInit::Network { .. } => options.fit.steps,
    } as u64);
    let style_bar = |template: &str| {
        indicatif::ProgressStyle::with_template(template)
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
    };
    bar.set_style(style_bar(
        "geometry {bar:30} {pos}/{len} steps  loss {msg}  {elapsed}",
    ));
    let mut texture_started = false;
    let mut finetune_started = false;
    let mut on_progress = |p: Progress<'_>| {
        match p {
            // The bars show steps; what comes before them and the previews are the page's.
            Progress::Prepare { .. } | Progress::Preview { .. } => {}
            Progress::Geometry { step, loss, .. } => {
                bar.set_position(step as u64);
                bar.set_message(format!("{loss:.4}"));
            }
            Progress::Texture { done, of } => {
                if !texture_started {
                    texture_started = true;
                    bar.set_style(style_bar("texture  {bar:30} {pos}/{len} images  {elapsed}"));
                }
                bar.set_length(of as u64);
                bar.set_position(done as u64);
            }
            Progress::Finetune {
                step, steps, loss, ..
            } => {
                if !finetune_started {
                    finetune_started = true;
                    bar.set_style(style_bar(
                        "finetune {bar:30} {pos}/{len} steps  loss {msg}  {elapsed}",
                    ));
                    bar.set_length(steps as u64);
                }
                bar.set_position(step as u64);
                bar.set_message(format!("{loss:.4}"));
            }
        }
        true
    };
    let run = pipeline::run(
        &engine.gpu,
        engine.net.as_ref(),
        engine.finetuner.as_ref(),
        source,
        target,
        names,
        style,
        options,
        &mut on_progress,
    );
    let outcome = pollster::block_on(run);
    bar.finish_and_clear();
    let outcome = outcome?;
    engine.gpu.take_errors()?;
    if let Some(g) = &outcome.geometry {
        if let (Some(a), Some(b)) = (g.losses.first(), g.losses.last()) {
            eprintln!("geometry: {} steps, loss {a:.4} -> {b:.4}", g.steps);
        }
    }
    if let Some(t) = &outcome.texture {
        eprintln!(
            "texture: {} image(s) restyled at {} px after '{}'",
            t.images.len(),
            t.size,
            t.style.name
        );
    }
    if let Some(f) = &outcome.finetune {
        if let (Some(a), Some(b)) = (f.losses.first(), f.losses.get(f.best_step as usize)) {
            let why = if f.last_step < f.steps {
                " (stopped early: the objective stopped falling)"
            } else {
                ""
            };
            eprintln!(
                "finetune: {} of {} steps{why}, objective {a:.4} -> {b:.4} (best step {}), {:.1} s per step",
                f.last_step,
                f.steps,
                f.best_step,
                f.step_ms.iter().sum::<f64>() / 1e3 / f.step_ms.len().max(1) as f64
            );
        }
    }
    for w in &outcome.warnings {
        eprintln!("warning: {w}");
    }
    for n in &outcome.notes {
        eprintln!("note: {n}");
    }
    Ok(outcome)
}

/// The stages' part of a JSON report.
pub fn outcome_json(outcome: &Outcome, options: &Options) -> Value {
    let skipped = |on: bool, flag: &str, not_done: &str| {
        json!(if on {
            not_done.to_string()
        } else {
            format!("skipped ({flag})")
        })
    };
    json!({
        "geometry": outcome.geometry.as_ref().map_or_else(
            || skipped(options.geometry, "--no-geometry", "not run"),
            |g| json!(g),
        ),
        "texture": outcome.texture.as_ref().map_or_else(
            || skipped(options.texture, "--no-texture", "kept (see warnings)"),
            |t| json!(t),
        ),
        "finetune": outcome.finetune.as_ref().map_or_else(
            || skipped(options.finetune && options.finetune_steps > 0, "--no-finetune", "not run (see notes)"),
            |f| json!(f),
        ),
        "warnings": outcome.warnings,
        "notes": outcome.notes,
    })
}

pub fn stylize(
    source: &Path,
    target: &Path,
    output: &Path,
    texture_target: Option<&Path>,
    options: &Options,
    report: &mut Value,
) -> Result<(), Failure> {
    check_options(options)?;
    let t = Instant::now();
    let (source_name, target_name) = (source.display().to_string(), target.display().to_string());
    let src = io::load_path(source)?;
    warn_all(&source_name, &src.warnings);
    let tgt = io::load_path(target)?;
    warn_all(&target_name, &tgt.warnings);
    let style = if options.texture {
        style_for(&src.mesh, &source_name, &tgt.mesh, &target_name, texture_target)?
    } else {
        Err(String::new())
    };
    let names = [source_name.as_str(), target_name.as_str()];
    pipeline::check_pair(&src.mesh, &tgt.mesh, names, options)?;
    let textured = options.texture && style.is_ok();
    let engine = Engine::new(
        textured,
        textured && options.finetune && options.finetune_steps > 0,
    )?;
    let outcome = run_with_progress(&engine, &src.mesh, &tgt.mesh, names, style, options)?;
    let (glb, export_warnings) = io::export_model(&src, &outcome.mesh, outcome.field.as_ref())
        .map_err(|e| Failure::file(output.display().to_string(), e))?;
    warn_all(&source_name, &export_warnings);
    write_atomic(output, &glb)?;
    eprintln!(
        "wrote {} ({} triangles, {} bytes)",
        output.display(),
        outcome.mesh.triangle_count(),
        glb.len()
    );
    *report = outcome_json(&outcome, options);
    report["source"] = crate::model_summary(&src);
    report["target"] = crate::model_summary(&tgt);
    report["output"] = json!(output);
    report["bytes"] = json!(glb.len());
    report["ms"] = json!(ms(t));
    report["export_warnings"] = json!(export_warnings);
    Ok(())
}

/// The demo's fine-tuning: lighter than `stylize`'s (20 steps over 8 views of 256^2), so the
/// built-in pair runs in about a minute on a CPU (lavapipe) and seconds on a GPU.
pub const DEMO_FINETUNE: (u32, usize, u32) = (10, 4, 128);

pub fn demo(
    output: &Path,
    target_output: Option<&Path>,
    unstyled: bool,
    no_finetune: bool,
    report: &mut Value,
) -> Result<(), Failure> {
    let t = Instant::now();
    let (source, target) = stylenet::demo::demo_pair();
    if let Some(p) = target_output {
        let glb = io::export_glb(&target).map_err(|e| Failure::file(p.display().to_string(), e))?;
        write_atomic(p, &glb)?;
    }
    let (result, stages) = if unstyled {
        (source, json!("no"))
    } else {
        let (finetune_steps, views, view_size) = DEMO_FINETUNE;
        let options = Options {
            finetune: !no_finetune,
            finetune_steps,
            views,
            view_size,
            ..Options::default()
        };
        let style = pipeline::plan_style(&source, "the demo source", &target, "the demo target");
        let engine = Engine::new(style.is_ok(), style.is_ok() && options.finetune)?;
        let names = ["the demo source", "the demo target"];
        let outcome = run_with_progress(&engine, &source, &target, names, style, &options)?;
        let stages = outcome_json(&outcome, &options);
        (outcome.mesh, stages)
    };
    let glb = io::export_glb(&result).map_err(|e| Failure::file(output.display().to_string(), e))?;
    write_atomic(output, &glb)?;
    eprintln!(
        "wrote {} ({} triangles, {} bytes)",
        output.display(),
        result.triangle_count(),
        glb.len()
    );
    *report = json!({
        "output": output,
        "stylized": stages,
        "triangles": result.triangle_count(),
        "bytes": glb.len(),
        "ms": ms(t),
    });
    Ok(())
}
