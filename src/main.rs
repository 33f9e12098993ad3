//! The native command line: `stylenet <subcommand>`. A contract (DESIGN.md section 6): exit 0
//! success, 1 bad input (`error: <file>: <problem>`), 2 usage, 3 no usable GPU or a GPU failure.
//! With `--json` one JSON object goes to stdout at the end; progress goes to stderr.

use clap::{Parser, Subcommand};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;
use stylenet::gpu::GpuError;
use stylenet::io::{self, LoadError};
use stylenet::Error;

mod cli {
    pub mod batch;
    pub mod runtime_dir;
    pub mod stylize;
}

#[derive(Parser)]
#[command(
    name = "stylenet",
    version,
    about = "3DStyleNet for glTF models: inspect, convert, preview, stylize"
)]
struct Cli {
    /// Print one JSON object with figures, timings (ms) and warnings to stdout at the end.
    #[arg(long, global = true)]
    json: bool,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// The built-in procedural pair, stylized (geometry in fit mode, then texture).
    Demo {
        #[arg(short, long, value_name = "OUT.glb")]
        output: PathBuf,
        /// Also write the demo target here.
        #[arg(long, value_name = "TARGET.glb")]
        target_output: Option<PathBuf>,
        /// Write the demo source as it is, without stylizing it (inputs for other commands).
        #[arg(long)]
        unstyled: bool,
        /// Skip joint fine-tuning (the demo's is light: 10 steps over 4 views of 128^2, about
        /// a minute on a 2-core CPU without a GPU).
        #[arg(long)]
        no_finetune: bool,
    },
    /// Restyle SOURCE after TARGET: its shape warped toward the target's part proportions
    /// (geometric stage, fit mode), its texture restyled after the target's texture (the
    /// pretrained style network on each UV atlas), then the texture fine-tuned jointly through
    /// renders of the result (perceptual content and style losses, the paper's 3.3).
    Stylize {
        source: PathBuf,
        target: PathBuf,
        #[arg(short, long, value_name = "OUT.glb")]
        output: PathBuf,
        #[command(flatten)]
        stages: StageArgs,
    },
    /// `stylize` over many pairs (3D data augmentation): one OUT/<source>__<target>.glb per pair,
    /// written atomically, skipped when already there (resumable), shard I of N (a Kubernetes
    /// Indexed Job or Slurm array: see docs/batch.md). Exit 1 when some pair failed.
    Batch {
        /// CSV of source,target[,output] rows (paths relative to the CSV's folder).
        #[arg(long, value_name = "PAIRS.csv", conflicts_with = "models")]
        pairs: Option<PathBuf>,
        /// Every ordered pair of the models in DIR (and one folder down) instead of a CSV.
        #[arg(long, value_name = "DIR")]
        models: Option<PathBuf>,
        /// Output folder (also holds manifest-I-of-N.jsonl, one JSON line per finished pair).
        #[arg(long, value_name = "DIR")]
        out: PathBuf,
        /// This process's shard: pairs k with k mod N = I.
        #[arg(long, value_name = "I/N", default_value = "0/1")]
        shard: String,
        #[command(flatten)]
        stages: StageArgs,
    },
    /// Quality of a geometric stylization: Chamfer-L1 ratios of RESULT and of the best global
    /// affine of SOURCE to TARGET, and their detail change (mean |dihedral change|, radians).
    Eval {
        source: PathBuf,
        target: PathBuf,
        result: PathBuf,
        /// Surface samples per shape.
        #[arg(long, default_value_t = 4096)]
        points: u32,
        /// Turn the target by DEG about +Y instead of searching for the best yaw.
        #[arg(long, value_name = "DEG", allow_hyphen_values = true)]
        target_yaw: Option<f32>,
    },
    /// The 2D style network alone: CONTENT restyled after STYLE (Magenta's arbitrary image
    /// stylization, on the GPU). Weights from tools/weights.sh.
    StylizeTexture {
        content: PathBuf,
        style: PathBuf,
        #[arg(short, long, value_name = "OUT.png")]
        output: PathBuf,
        /// Working resolution of the long side (a multiple of 4; the result is resized back).
        #[arg(long, default_value_t = 512)]
        size: u32,
    },
    /// A contact sheet of V albedo views from the differentiable rasterizer.
    Render {
        input: PathBuf,
        #[arg(value_name = "OUT.png")]
        output: PathBuf,
        #[arg(long, default_value_t = 8)]
        views: usize,
        /// Side of each view in pixels (up to 1024).
        #[arg(long, default_value_t = 256)]
        size: u32,
    },
    /// Meshes, triangles, vertices, textures and extensions of glTF/GLB files.
    Inspect {
        #[arg(required = true, value_name = "FILE")]
        files: Vec<PathBuf>,
    },
    /// Import and export again as a self-contained GLB.
    Convert {
        input: PathBuf,
        #[arg(value_name = "OUT.glb")]
        output: PathBuf,
    },
    /// Serve the built page on 127.0.0.1.
    Serve {
        #[arg(long, default_value_t = 8080)]
        port: u16,
        /// Folder holding index.html (default: the current folder if it has one, else the
        /// source tree this binary was built from).
        #[arg(long)]
        root: Option<PathBuf>,
    },
    /// Train the geometry network on procedural labelled shape pairs (self-supervised, the
    /// paper's section 3.1); resumable from --checkpoint with --resume.
    TrainGeometry {
        #[arg(long, default_value_t = 2000)]
        iterations: u32,
        /// Shape pairs per iteration.
        #[arg(long, default_value_t = 8)]
        batch: u32,
        /// Surface samples per shape (for the loss).
        #[arg(long, default_value_t = 512)]
        points: u32,
        /// Of which the encoder sees this many.
        #[arg(long, default_value_t = 256)]
        encoder_points: u32,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Initial learning rate (halved every 20% of the iterations).
        #[arg(long, default_value_t = 1e-3)]
        lr: f32,
        /// Checkpoint file (parameters, Adam state, iteration, data RNG), written atomically.
        #[arg(long, value_name = "PATH")]
        checkpoint: Option<PathBuf>,
        /// Continue from --checkpoint if it exists.
        #[arg(long)]
        resume: bool,
        /// Weights file (safetensors) written with every checkpoint.
        #[arg(short, long, value_name = "PATH")]
        output: Option<PathBuf>,
        /// Minutes between checkpoints.
        #[arg(long, default_value_t = 3.0)]
        checkpoint_minutes: f64,
        /// Stop after this many minutes (writing a checkpoint first); 0: no limit.
        #[arg(long, default_value_t = 0.0)]
        max_minutes: f64,
        /// A progress line every this many iterations.
        #[arg(long, default_value_t = 10)]
        log_every: u32,
        /// The point encoder: pointnet (the shipped one) or pvcnn (PointNet plus a PVConv
        /// voxel branch; docs/geometry-network.md). --resume refuses a checkpoint of another
        /// encoder or resolution.
        #[arg(long, default_value = "pointnet", value_parser = ["pointnet", "pvcnn"])]
        encoder: String,
        /// The pvcnn encoder's voxel grid resolution (a multiple of 4, 4..=32).
        #[arg(long, default_value_t = stylenet::geometry::network::PVCNN_RESOLUTION)]
        voxel_resolution: u32,
    },
    /// Print performance figures (import, preview, kernels; --preset geometry-network: the
    /// geometry network's alone; --preset raster: the rasterizer's alone; --preset style: the
    /// style network's forward, per layer, and onnxruntime's beside it; --preset loss: the
    /// perceptual loss's alone).
    Bench {
        #[arg(long, default_value = "small")]
        preset: String,
        /// Folder of the shared test models (default: $STYLENET_ASSETS or ../shared/assets/gltf).
        #[arg(long)]
        assets: Option<PathBuf>,
    },
}

/// The options of `stylize` and `batch`: which stages run and their parameters.
#[derive(clap::Args)]
struct StageArgs {
    /// Take the texture style from this image or model instead of TARGET.
    #[arg(long, value_name = "T")]
    texture_target: Option<PathBuf>,
    /// Keep the source's texture.
    #[arg(long)]
    no_texture: bool,
    /// Skip joint fine-tuning through the renderer (then the two stages run one after the
    /// other and that is the result).
    #[arg(long)]
    no_finetune: bool,
    /// Fine-tune the texture only, leaving the fitted shape as the geometric stage made it (by
    /// default the fit's part affines are fine-tuned through the renders too; fit mode only).
    #[arg(long)]
    no_finetune_geometry: bool,
    /// Fine-tuning steps (Adam on the style code, the norm projections and, in fit mode, the
    /// part affines; the paper: about 20).
    #[arg(long, default_value_t = 20)]
    finetune_steps: u32,
    /// Views the fine-tuning renders.
    #[arg(long, default_value_t = 8)]
    views: usize,
    /// Fine-tuning objective: weight of the content term (features of the renders against
    /// renders of the source's own texture on the result's shape).
    #[arg(long, value_name = "W", default_value_t = stylenet::pipeline::LossWeights::default().content)]
    content_weight: f32,
    /// Weight of the style term (Gram matrices against renders of the target).
    #[arg(long, value_name = "W", default_value_t = stylenet::pipeline::LossWeights::default().style)]
    style_weight: f32,
    /// Weight of the colour term (CIELAB mean and spread of the renders against the target's).
    #[arg(long, value_name = "W", default_value_t = stylenet::pipeline::LossWeights::default().colour)]
    colour_weight: f32,
    /// Weight of the geometric fit loss in the joint objective (fit mode).
    #[arg(long, value_name = "W", default_value_t = stylenet::pipeline::LossWeights::default().fit)]
    fit_weight: f32,
    /// Side of each fine-tuning view (a multiple of 16).
    #[arg(long, default_value_t = 256)]
    view_size: u32,
    /// Working resolution of the texture stage's long side (a multiple of 4, up to 2048).
    #[arg(long, default_value_t = 512)]
    size: u32,
    /// Keep the source's shape.
    #[arg(long)]
    no_geometry: bool,
    /// Parts (ellipsoids) per shape.
    #[arg(long, default_value_t = 8)]
    parts: u32,
    /// Geometry iterations: fit mode's direct solver at most (it stops once converged);
    /// network mode's steps on the network's head.
    #[arg(long, default_value_t = stylenet::geometry::fit::FitParams::DEFAULT_STEPS)]
    steps: u32,
    /// How much of the target's geometric style to take: 0 keeps the source's shape, 1 the
    /// fit, up to 1.5 exaggerates it (each part's affine interpolated in polar form).
    #[arg(long, default_value_t = 1.0, value_name = "S")]
    geometry_strength: f32,
    /// How much of the target's texture style to take: 0 keeps (about) the source's own
    /// texture, 1 the full restyle; in between, the style network's code blended from the
    /// source's own image's code to the target's.
    #[arg(long, default_value_t = 1.0, value_name = "T")]
    texture_strength: f32,
    /// Surface samples per shape.
    #[arg(long, default_value_t = 2048)]
    points: u32,
    #[arg(long, default_value_t = 1)]
    seed: u32,
    /// Turn the target by DEG about +Y instead of searching for the best yaw.
    #[arg(long, value_name = "DEG", allow_hyphen_values = true)]
    target_yaw: Option<f32>,
    /// Where the geometric stage starts: "fit" (ellipsoids fitted to each shape, then the
    /// affines optimized directly) or "network" (the built-in geometry network's prediction,
    /// models/geometry-v1.safetensors, then its MLP head optimized; docs/geometry-network.md).
    #[arg(long, default_value = "fit", value_parser = ["fit", "network"])]
    geometry_init: String,
    /// Adam's learning rate for the network's head (--geometry-init network).
    #[arg(long, default_value_t = stylenet::geometry::network_init::HEAD_LR)]
    network_lr: f32,
}

impl StageArgs {
    fn options(&self) -> stylenet::pipeline::Options {
        stylenet::pipeline::Options {
            geometry: !self.no_geometry,
            texture: !self.no_texture,
            finetune: !self.no_finetune,
            finetune_geometry: !self.no_finetune_geometry,
            finetune_steps: self.finetune_steps,
            views: self.views,
            view_size: self.view_size,
            size: self.size,
            fit: stylenet::geometry::fit::FitParams {
                parts: self.parts,
                steps: self.steps,
                points: self.points,
                seed: self.seed,
                target_yaw: self.target_yaw.map(f32::to_radians),
                strength: self.geometry_strength,
                ..Default::default()
            },
            geometry_init: match self.geometry_init.as_str() {
                "network" => stylenet::pipeline::GeometryInit::Network { lr: self.network_lr },
                _ => stylenet::pipeline::GeometryInit::Fit,
            },
            weights: stylenet::pipeline::LossWeights {
                content: self.content_weight,
                style: self.style_weight,
                colour: self.colour_weight,
                fit: self.fit_weight,
            },
            texture_strength: self.texture_strength,
            // The CLI shows no previews.
            preview_every: 0,
        }
    }
}

/// A failure on its way to the exit status: the crate's error, whose kind gives the status
/// (`Error::exit_code`), and whether it is still to be printed (`inspect` and `batch` print
/// one line per failed file or pair as they go).
pub(crate) enum Failure {
    Fresh(Error),
    Reported(Error),
}

impl Failure {
    /// Options that cannot be honoured (exit 2).
    pub(crate) fn usage(message: impl Into<String>) -> Self {
        Failure::Fresh(Error::usage(message))
    }

    /// Bad input (exit 1) in `file`, which may be an output the command cannot write.
    pub(crate) fn file(file: impl Into<String>, problem: impl Into<String>) -> Self {
        Failure::Fresh(Error::file(file, problem))
    }

    pub(crate) fn error(&self) -> &Error {
        match self {
            Failure::Fresh(e) | Failure::Reported(e) => e,
        }
    }
}

impl From<Error> for Failure {
    fn from(e: Error) -> Self {
        Failure::Fresh(e)
    }
}
impl From<LoadError> for Failure {
    fn from(e: LoadError) -> Self {
        Failure::Fresh(e.into())
    }
}
impl From<GpuError> for Failure {
    fn from(e: GpuError) -> Self {
        Failure::Fresh(e.into())
    }
}

fn main() -> ExitCode {
    // Before any thread starts and before wgpu loads the Vulkan layers (which read it).
    cli::runtime_dir::ensure_runtime_dir();
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return ExitCode::from(if e.use_stderr() { 2 } else { 0 });
        }
    };
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    let mut report = json!({});
    let result = match &cli.command {
        Command::Demo {
            output,
            target_output,
            unstyled,
            no_finetune,
        } => cli::stylize::demo(
            output,
            target_output.as_deref(),
            *unstyled,
            *no_finetune,
            &mut report,
        ),
        Command::Stylize {
            source,
            target,
            output,
            stages,
        } => cli::stylize::stylize(
            source,
            target,
            output,
            stages.texture_target.as_deref(),
            &stages.options(),
            &mut report,
        ),
        Command::Batch {
            pairs,
            models,
            out,
            shard,
            stages,
        } => cli::batch::batch(
            &cli::batch::BatchArgs {
                pairs: pairs.as_deref(),
                models: models.as_deref(),
                out,
                shard,
                texture_target: stages.texture_target.as_deref(),
                options: stages.options(),
            },
            &mut report,
        ),
        Command::StylizeTexture {
            content,
            style,
            output,
            size,
        } => stylize_texture(content, style, output, *size, &mut report),
        Command::Render {
            input,
            output,
            views,
            size,
        } => render(input, output, *views, *size, &mut report),
        Command::Eval {
            source,
            target,
            result,
            points,
            target_yaw,
        } => eval(source, target, result, *points, *target_yaw, &mut report),
        Command::Inspect { files } => inspect(files, cli.json, &mut report),
        Command::Convert { input, output } => convert(input, output, &mut report),
        Command::Serve { port, root } => serve(*port, root.as_deref()),
        Command::Bench { preset, assets } => bench(preset, assets.as_deref(), &mut report),
        Command::TrainGeometry {
            iterations,
            batch,
            points,
            encoder_points,
            seed,
            lr,
            checkpoint,
            resume,
            output,
            checkpoint_minutes,
            max_minutes,
            log_every,
            encoder,
            voxel_resolution,
        } => {
            let params = stylenet::geometry::train::TrainParams {
                iterations: *iterations,
                batch: *batch,
                points: *points,
                encoder_points: *encoder_points,
                seed: *seed,
                lr: *lr,
                checkpoint: checkpoint.clone(),
                resume: *resume,
                output: output.clone(),
                checkpoint_seconds: checkpoint_minutes * 60.0,
                max_seconds: max_minutes * 60.0,
                log_every: *log_every,
                config: stylenet::geometry::network::NetworkConfig {
                    voxel: if encoder == "pvcnn" { *voxel_resolution } else { 0 },
                    ..Default::default()
                },
            };
            train_geometry(&params, &mut report)
        }
    };
    let code = match result {
        Ok(()) => 0,
        Err(f) => {
            let msg = f.error().to_string();
            if let Failure::Fresh(_) = f {
                eprintln!("error: {msg}");
            }
            report["error"] = json!(msg);
            report["error_kind"] = json!(f.error().kind());
            f.error().exit_code()
        }
    };
    if cli.json {
        report["exit_code"] = json!(code);
        println!("{}", serde_json::to_string_pretty(&report).unwrap_or_default());
    }
    ExitCode::from(code)
}

pub(crate) fn ms(t: Instant) -> f64 {
    (t.elapsed().as_secs_f64() * 1e5).round() / 100.0
}

/// Writes through a temporary file and a rename, so a crash never leaves half a GLB.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), Failure> {
    let shown = path.display().to_string();
    let tmp = path.with_extension("glb.partial");
    std::fs::write(&tmp, bytes)
        .and_then(|_| std::fs::rename(&tmp, path))
        .map_err(|e| Failure::file(&shown, format!("cannot write ({e})")))
}

pub(crate) fn warn_all(file: &str, warnings: &[String]) {
    for w in warnings {
        eprintln!("warning: {file}: {w}");
    }
}

/// `stylenet eval`: CPU only, so it also runs where no GPU is.
fn eval(
    source: &Path,
    target: &Path,
    result: &Path,
    points: u32,
    target_yaw: Option<f32>,
    report: &mut Value,
) -> Result<(), Failure> {
    if let Some(yaw) = target_yaw.filter(|y| !y.is_finite()) {
        return Err(Failure::usage(format!(
            "--target-yaw {yaw}: expected a number of degrees"
        )));
    }
    let t = Instant::now();
    let models = [source, target, result].map(io::load_path);
    let mut meshes = Vec::new();
    for (path, m) in [source, target, result].iter().zip(models) {
        let m = m?;
        let shown = path.display().to_string();
        warn_all(&shown, &m.warnings);
        stylenet::pipeline::check_mesh(&m.mesh, &shown, true)?;
        meshes.push(m.mesh);
    }
    let params = stylenet::geometry::eval::EvalParams {
        points,
        target_yaw: target_yaw.map(f32::to_radians),
        ..Default::default()
    };
    let q = stylenet::geometry::eval::evaluate(&meshes[0], &meshes[1], &meshes[2], params)
        .map_err(|e| e.in_file(&result.display().to_string()))?;
    eprintln!("target yaw {:.1} deg", q.target_yaw_degrees);
    eprintln!(
        "chamfer-L1: source {:.5}  result {:.5} (ratio {:.3})  global affine {:.5} (ratio {:.3})",
        q.chamfer_source, q.chamfer_result, q.ratio_result, q.chamfer_affine, q.ratio_affine
    );
    eprintln!(
        "detail change: result {:.4} rad  global affine {:.4} rad (allowance {:.4})",
        q.detail_change_result,
        q.detail_change_affine,
        stylenet::geometry::eval::detail_allowance(q.detail_change_affine)
    );
    eprintln!("bar: {}", if q.passes_bar { "passes" } else { "fails" });
    *report =
        serde_json::to_value(&q).map_err(|e| Failure::file(result.display().to_string(), e.to_string()))?;
    report["ms"] = json!(ms(t));
    Ok(())
}

pub(crate) fn read_image(path: &Path) -> Result<stylenet::mesh::Image, Failure> {
    let shown = path.display().to_string();
    let bytes = std::fs::read(path).map_err(|e| LoadError::new(&shown, format!("cannot read ({e})")))?;
    let (img, notice) = io::decode_image(&bytes, &shown).map_err(|p| LoadError::new(&shown, p))?;
    if let Some(n) = notice {
        eprintln!("warning: {shown}: {n}");
    }
    Ok(img)
}

fn write_png(path: &Path, img: &stylenet::mesh::Image) -> Result<(), Failure> {
    let shown = path.display().to_string();
    let png = io::encode_png(img).map_err(|e| Failure::file(&shown, e))?;
    let tmp = path.with_extension("png.partial");
    std::fs::write(&tmp, &png)
        .and_then(|_| std::fs::rename(&tmp, path))
        .map_err(|e| Failure::file(&shown, format!("cannot write ({e})")))
}

fn stylize_texture(
    content: &Path,
    style: &Path,
    output: &Path,
    size: u32,
    report: &mut Value,
) -> Result<(), Failure> {
    cli::stylize::check_size(size)?;
    let content_img = read_image(content)?;
    let style_img = read_image(style)?;
    let weights = cli::stylize::load_style_weights()?;
    let gpu = stylenet::gpu::Gpu::new_blocking()?;
    eprintln!("adapter: {}", gpu.describe());
    let t = Instant::now();
    let mut net = stylenet::texture::network::GpuStyleNet::upload(&gpu, &weights)?;
    // One pass of each network: kernels that compile fast beat kernels that run fast.
    net.variant = stylenet::texture::conv2d::ConvVariant::best_for_few_passes(&gpu);
    let upload_ms = ms(t);
    let t = Instant::now();
    let out =
        stylenet::texture::stylize::stylize_texture_blocking(&gpu, &net, &content_img, &style_img, size)?;
    let stylize_ms = ms(t);
    write_png(output, &out)?;
    gpu.take_errors()?;
    eprintln!(
        "wrote {} ({}x{}, {stylize_ms:.0} ms on the GPU)",
        output.display(),
        out.width,
        out.height
    );
    *report = json!({
        "output": output,
        "width": out.width,
        "height": out.height,
        "size": size,
        "variant": net.variant.name(),
        "upload_ms": upload_ms,
        "stylize_ms": stylize_ms,
    });
    Ok(())
}

fn render(input: &Path, output: &Path, views: usize, size: u32, report: &mut Value) -> Result<(), Failure> {
    if views == 0 || views > 64 {
        return Err(Failure::usage(format!("--views {views}: expected 1 to 64")));
    }
    if size == 0 || size > 1024 {
        return Err(Failure::usage(format!(
            "--size {size}: expected 1 to 1024 (the rasterizer's limit)"
        )));
    }
    let t = Instant::now();
    let m = io::load_path(input)?;
    let shown = input.display().to_string();
    warn_all(&shown, &m.warnings);
    stylenet::pipeline::check_mesh(&m.mesh, &shown, false)?;
    let load_ms = ms(t);
    let gpu = stylenet::gpu::Gpu::new_blocking()?;
    let rig = stylenet::render::camera::CameraRig::orbit(views, 1.6, 45.0);
    // The first render compiles the kernels; time a second one for the steady-state figure.
    let t = Instant::now();
    let rendered = stylenet::render::albedo::render_albedo_blocking(&gpu, &m.mesh, &rig, size, size)?;
    let first_ms = ms(t);
    let t = Instant::now();
    stylenet::render::albedo::render_albedo_blocking(&gpu, &m.mesh, &rig, size, size)?;
    let again_ms = ms(t);
    let sheet = stylenet::render::albedo::contact_sheet(&rendered, [245, 245, 245]);
    write_png(output, &sheet)?;
    let shown = output.display().to_string();
    let covered = rendered.coverage.iter().filter(|&&c| c > 0.0).count();
    eprintln!(
        "wrote {shown} ({views} views of {size}x{size}; first render {first_ms:.0} ms incl. compile, again {again_ms:.0} ms)"
    );
    *report = json!({
        "input": model_summary(&m),
        "output": output,
        "views": views,
        "size": size,
        "coverage": covered as f64 / rendered.coverage.len().max(1) as f64,
        "load_ms": load_ms,
        "render_first_ms": first_ms,
        "render_ms": again_ms,
    });
    Ok(())
}

pub(crate) fn model_summary(m: &io::LoadedModel) -> Value {
    let mesh = &m.mesh;
    json!({
        "file": m.info.file,
        "format": m.info.format,
        "generator": m.info.generator,
        "meshes": m.info.meshes,
        "nodes": m.info.nodes,
        "primitives": mesh.primitives.len(),
        "triangles": mesh.triangle_count(),
        "vertices": mesh.vertex_count(),
        "welded_vertices": mesh.welded_count(),
        "has_uvs": mesh.has_uvs,
        "materials": mesh.materials.len(),
        "textures": mesh.images.iter().map(|i| json!({"name": i.name, "width": i.width, "height": i.height})).collect::<Vec<_>>(),
        "extensions_used": m.info.extensions_used,
        "extensions_required": m.info.extensions_required,
        "skins": m.info.skins,
        "animations": m.info.animations,
        "bounds": mesh.bounds(),
        "warnings": m.warnings,
    })
}

fn inspect(files: &[PathBuf], json_out: bool, report: &mut Value) -> Result<(), Failure> {
    let mut models = Vec::new();
    let mut first_error = None;
    for path in files {
        let t = Instant::now();
        match io::load_path(path) {
            Ok(m) => {
                let shown = path.display().to_string();
                warn_all(&shown, &m.warnings);
                let mut s = model_summary(&m);
                s["load_ms"] = json!(ms(t));
                if !json_out {
                    let mesh = &m.mesh;
                    println!("{shown}");
                    println!(
                        "  {} {} meshes, {} primitives, {} triangles, {} vertices ({} welded)",
                        m.info.format,
                        m.info.meshes,
                        mesh.primitives.len(),
                        mesh.triangle_count(),
                        mesh.vertex_count(),
                        mesh.welded_count()
                    );
                    for i in &mesh.images {
                        println!("  texture {} {}x{}", i.name, i.width, i.height);
                    }
                    if !m.info.extensions_used.is_empty() {
                        println!("  extensions {}", m.info.extensions_used.join(", "));
                    }
                    let (lo, hi) = mesh.bounds();
                    println!("  bounds {lo:?} .. {hi:?}");
                }
                models.push(s);
            }
            Err(e) => {
                eprintln!("error: {e}");
                models.push(json!({ "file": path, "error": e.problem }));
                first_error.get_or_insert(e);
            }
        }
    }
    *report = json!({ "models": models });
    match first_error {
        Some(e) => Err(Failure::Reported(e.into())),
        None => Ok(()),
    }
}

fn convert(input: &Path, output: &Path, report: &mut Value) -> Result<(), Failure> {
    let t = Instant::now();
    let m = io::load_path(input)?;
    let shown = input.display().to_string();
    warn_all(&shown, &m.warnings);
    let load_ms = ms(t);
    let t = Instant::now();
    let (glb, export_warnings) =
        io::export_model(&m, &m.mesh, None).map_err(|e| Failure::file(output.display().to_string(), e))?;
    warn_all(&shown, &export_warnings);
    write_atomic(output, &glb)?;
    eprintln!(
        "wrote {} ({} triangles, {} bytes)",
        output.display(),
        m.mesh.triangle_count(),
        glb.len()
    );
    *report = json!({
        "input": model_summary(&m),
        "output": output,
        "bytes": glb.len(),
        "load_ms": load_ms,
        "export_ms": ms(t),
        "warnings": ([m.warnings.clone(), export_warnings].concat()),
    });
    Ok(())
}

/// The folder holding index.html that `serve` and tests use.
fn page_root(root: Option<&Path>) -> Result<PathBuf, Failure> {
    let candidates: Vec<PathBuf> = match root {
        Some(r) => vec![r.to_path_buf()],
        None => vec![PathBuf::from("."), PathBuf::from(env!("CARGO_MANIFEST_DIR"))],
    };
    for c in &candidates {
        if c.join("index.html").is_file() {
            if !c.join("web/pkg").is_dir() {
                eprintln!(
                    "warning: {}: web/pkg is missing; build the page first with tools/build-web.sh",
                    c.display()
                );
            }
            return Ok(c.clone());
        }
    }
    Err(Failure::file(
        candidates[0].display().to_string(),
        "no index.html there (pass --root)",
    ))
}

fn mime(path: &Path) -> &'static str {
    match path.extension().and_then(|e| e.to_str()).unwrap_or("") {
        "html" => "text/html; charset=utf-8",
        "js" | "mjs" => "text/javascript; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "wasm" => "application/wasm",
        "json" => "application/json",
        "png" => "image/png",
        "jpg" | "jpeg" => "image/jpeg",
        "glb" => "model/gltf-binary",
        "gltf" => "model/gltf+json",
        "bin" => "application/octet-stream",
        "svg" => "image/svg+xml",
        _ => "application/octet-stream",
    }
}

fn serve(port: u16, root: Option<&Path>) -> Result<(), Failure> {
    let root = page_root(root)?;
    let root = root
        .canonicalize()
        .map_err(|e| Failure::file(root.display().to_string(), e.to_string()))?;
    let server = tiny_http::Server::http(("127.0.0.1", port))
        .map_err(|e| Failure::file(format!("127.0.0.1:{port}"), format!("cannot listen ({e})")))?;
    // The URL line is what scripts wait for; keep its format.
    eprintln!("serving {} at http://127.0.0.1:{port}/", root.display());
    for request in server.incoming_requests() {
        let url = request.url().split(['?', '#']).next().unwrap_or("/").to_string();
        let rel = percent_encoding::percent_decode_str(url.trim_start_matches('/'))
            .decode_utf8_lossy()
            .into_owned();
        let mut path = root.join(if rel.is_empty() {
            "index.html"
        } else {
            rel.as_str()
        });
        if path.is_dir() {
            path = path.join("index.html");
        }
        // Never serve outside the root (.. in the URL).
        let inside = path.canonicalize().map(|p| p.starts_with(&root)).unwrap_or(false);
        let response = match (inside, std::fs::read(&path)) {
            (true, Ok(bytes)) => {
                let ct = tiny_http::Header::from_bytes("Content-Type", mime(&path)).ok();
                let nc = tiny_http::Header::from_bytes("Cache-Control", "no-cache").ok();
                let mut r = tiny_http::Response::from_data(bytes);
                for h in [ct, nc].into_iter().flatten() {
                    r.add_header(h);
                }
                r
            }
            _ => tiny_http::Response::from_string("not found").with_status_code(404),
        };
        let _ = request.respond(response);
    }
    Ok(())
}

fn assets_dir(arg: Option<&Path>) -> Option<PathBuf> {
    let dir = arg
        .map(Path::to_path_buf)
        .or_else(|| std::env::var_os("STYLENET_ASSETS").map(PathBuf::from))
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/assets/gltf"));
    dir.is_dir().then_some(dir)
}

fn train_geometry(
    params: &stylenet::geometry::train::TrainParams,
    report: &mut Value,
) -> Result<(), Failure> {
    let t = Instant::now();
    let gpu = stylenet::gpu::Gpu::new_blocking()?;
    eprintln!("adapter: {}", gpu.describe());
    let (state, reports) =
        stylenet::geometry::train::train(&gpu, params).map_err(|e| Failure::Fresh(Error::input(e)))?;
    *report = json!({
        "iteration": state.iteration,
        "iterations_run": reports.len(),
        "first_loss": reports.first().map(|r| r.loss),
        "last_loss": reports.last().map(|r| r.loss),
        "ms": ms(t),
    });
    Ok(())
}

/// onnxruntime's figures from tools/ort_bench.py in the weights venv (2 threads, the f32
/// reference graphs), as (name, ms); empty, with a warning, when the venv or graphs are missing.
fn ort_peer() -> Vec<(String, f64)> {
    let python = Path::new("target/venv-weights/bin/python");
    let script = Path::new("tools/ort_bench.py");
    if !python.exists() || !script.exists() {
        eprintln!("warning: no onnxruntime peer (run tools/weights.sh from the repo root first)");
        return Vec::new();
    }
    let out = match std::process::Command::new(python).arg(script).output() {
        Ok(o) if o.status.success() => o.stdout,
        Ok(o) => {
            eprintln!(
                "warning: tools/ort_bench.py failed: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            return Vec::new();
        }
        Err(e) => {
            eprintln!("warning: tools/ort_bench.py did not start: {e}");
            return Vec::new();
        }
    };
    // "onnxruntime V f32 2 threads: NAME ms: MEDIAN (best B)"
    String::from_utf8_lossy(&out)
        .lines()
        .filter_map(|l| {
            let (name, rest) = l.split_once(" ms: ")?;
            let value = rest.split_whitespace().next()?.parse().ok()?;
            Some((format!("{name} ms"), value))
        })
        .collect()
}

/// Ours over onnxruntime's for each figure both measured: "transformer 384^2 forward
/// (colanes-unrolled) ms" against "onnxruntime ... threads: transformer 384^2 forward ms".
fn peer_ratios(ours: &serde_json::Map<String, Value>, peer: &[(String, f64)]) -> Vec<(String, f64)> {
    peer.iter()
        .filter_map(|(name, theirs)| {
            let what = name.split_once(": ")?.1.strip_suffix(" ms")?;
            let mine = ours.get(&format!("{what} (colanes-unrolled) ms"))?.as_f64()?;
            Some((format!("ratio ours / onnxruntime: {what}"), mine / theirs))
        })
        .collect()
}

fn bench(preset: &str, assets: Option<&Path>, report: &mut Value) -> Result<(), Failure> {
    if !matches!(
        preset,
        "small" | "paper" | "geometry-network" | "raster" | "style" | "loss"
    ) {
        return Err(Failure::usage(format!(
            "--preset {preset}: expected small, paper, geometry-network, raster, style or loss"
        )));
    }
    let mut figures = serde_json::Map::new();
    let t = Instant::now();
    let gpu = stylenet::gpu::Gpu::new_blocking()?;
    eprintln!("adapter: {} (device in {:.0} ms)", gpu.describe(), ms(t));
    figures.insert("adapter".into(), json!(gpu.describe()));
    if preset == "geometry-network" || preset == "raster" || preset == "loss" {
        // The geometry network's, the rasterizer's or the perceptual loss's figures alone (they
        // are also part of the small and paper presets).
        let alone = match preset {
            "raster" => stylenet::render::bench::bench_raster(&gpu),
            "loss" => stylenet::loss::bench::bench_loss(&gpu)?,
            _ => stylenet::geometry::bench::bench_network(&gpu)?,
        };
        for (name, value) in alone {
            eprintln!("{name}: {value:.2}");
            figures.insert(name, json!(value));
        }
        *report = json!({ "preset": preset, "figures": figures });
        return Ok(());
    }
    if preset == "style" {
        // The style network's forward figures alone, then onnxruntime's beside them when the
        // weights venv (tools/weights.sh) is there.
        for (name, value) in stylenet::texture::bench::bench_style_forward(&gpu)? {
            eprintln!("{name}: {value:.2}");
            figures.insert(name, json!(value));
        }
        let peer = ort_peer();
        for (name, value) in &peer {
            eprintln!("{name}: {value:.2}");
            figures.insert(name.clone(), json!(value));
        }
        for (name, ratio) in peer_ratios(&figures, &peer) {
            eprintln!("{name}: {ratio:.2}");
            figures.insert(name, json!(ratio));
        }
        *report = json!({ "preset": preset, "figures": figures });
        return Ok(());
    }
    match assets_dir(assets) {
        Some(dir) => {
            for name in ["Fox.glb", "GlassVaseFlowers.glb"] {
                let path = dir.join(name);
                let t = Instant::now();
                let m = io::load_path(&path)?;
                let import_ms = ms(t);
                // The first preview includes pipeline creation and texture upload; the second
                // is what a later frame (plus its readback) costs.
                let camera = stylenet::render::preview::OrbitCamera::default();
                let t = Instant::now();
                stylenet::render::preview::render_to_rgba(&gpu, &m.mesh, &camera, 512, 384)?;
                let first_ms = ms(t);
                let t = Instant::now();
                stylenet::render::preview::render_to_rgba(&gpu, &m.mesh, &camera, 512, 384)?;
                let again_ms = ms(t);
                eprintln!(
                    "{name}: import {import_ms:.1} ms ({} triangles), first preview 512x384 {first_ms:.1} ms, \
                     again {again_ms:.1} ms",
                    m.mesh.triangle_count()
                );
                figures.insert(format!("{name} import ms"), json!(import_ms));
                figures.insert(
                    format!("{name} import + first preview 512x384 ms"),
                    json!(import_ms + first_ms),
                );
                figures.insert(format!("{name} preview again 512x384 ms"), json!(again_ms));
            }
        }
        None => eprintln!("warning: shared models not found (set STYLENET_ASSETS); model figures skipped"),
    }
    let mut geometry = stylenet::geometry::bench::bench_geometry(&gpu)?;
    geometry.extend(stylenet::geometry::bench::bench_network(&gpu)?);
    let raster = stylenet::render::bench::bench_raster(&gpu);
    let style = match stylenet::texture::bench::bench_style(&gpu, preset == "paper") {
        Ok(f) => f,
        Err(e) => {
            eprintln!("warning: style network figures skipped: {e}");
            Vec::new()
        }
    };
    let perceptual = match stylenet::loss::bench::bench_loss(&gpu) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("warning: perceptual loss figures skipped: {e}");
            Vec::new()
        }
    };
    for (name, value) in stylenet::geometry::sample::bench_sample_surface(&gpu)?
        .into_iter()
        .chain(geometry)
        .chain(raster)
        .chain(style)
        .chain(perceptual)
    {
        eprintln!("{name}: {value:.2}");
        figures.insert(name, json!(value));
    }
    gpu.take_errors()?;
    *report = json!({ "preset": preset, "figures": figures });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn peer_ratios_pair_figures_by_name() {
        let mut ours = serde_json::Map::new();
        ours.insert(
            "transformer 384^2 forward (colanes-unrolled) ms".into(),
            json!(60.0),
        );
        ours.insert("transformer 384^2 forward (colanes) ms".into(), json!(600.0));
        ours.insert(
            "predictor 256^2 forward (colanes-unrolled) ms".into(),
            json!(80.0),
        );
        let peer = vec![
            (
                "onnxruntime 1.32.0 f32 2 threads: transformer 384^2 forward ms".to_string(),
                40.0,
            ),
            (
                "onnxruntime 1.32.0 f32 2 threads: transformer 1024^2 forward ms".to_string(),
                300.0,
            ),
            (
                "onnxruntime 1.32.0 f32 2 threads: predictor 256^2 forward ms".to_string(),
                4.0,
            ),
        ];
        let ratios = peer_ratios(&ours, &peer);
        assert_eq!(
            ratios,
            vec![
                (
                    "ratio ours / onnxruntime: transformer 384^2 forward".to_string(),
                    1.5
                ),
                (
                    "ratio ours / onnxruntime: predictor 256^2 forward".to_string(),
                    20.0
                ),
            ]
        );
    }
}
