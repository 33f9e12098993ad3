//! The thin wasm-bindgen layer: the page's entry points. Every export returns a Result that
//! becomes a JS Error; nothing panics across the boundary.
//!
//! Owns the browser-side objects (canvases, surfaces) and the one `Gpu`; all work is delegated
//! to `io` (loading, export), `geometry::fit` and `texture::stylize` (the two stages of
//! stylize) and `render::preview` (drawing). A
//! failed load or stylize leaves the slots' previous models in place, so the page loses nothing
//! it had.
//!
//! Two classes: `Viewer` (the page: three canvases, previews, a split compare view) and
//! `Stylizer` (the embedding API: load, fit, export, and optional preview canvases that show
//! models it is handed, for `<stylenet-stylizer>`). Both run a stylize as a Promise whose future owns clones
//! of what it needs (`Rc<Gpu>`, the meshes) rather than a borrow of the object: JS keeps
//! calling `draw` and `cancel` while it runs, and wasm-bindgen refuses a call into an object
//! that an unfinished async method still borrows.

use std::cell::{Cell, RefCell};
use std::rc::Rc;

use js_sys::{Array, Uint8Array};
use wasm_bindgen::prelude::*;
use web_sys::HtmlCanvasElement;

use crate::finetune::Finetuner;
use crate::geometry::fit::FitParams;
use crate::gpu::{Gpu, GpuError};
use crate::io::{self, FileSet};
use crate::mesh::Mesh;
use crate::pipeline::{self, Progress};
use crate::render::preview::{GpuMesh, Layer, OrbitCamera, PreviewRenderer, DEFAULT_SAMPLES};
use crate::texture::network::GpuStyleNet;
use crate::texture::StyleWeights;

fn js_error(message: impl std::fmt::Display) -> JsError {
    JsError::new(&message.to_string())
}

/// `e` as a JS Error whose `kind` property says whose fault it is (`Error::kind`: "input",
/// "usage", "gpu"), so the page can tell a bad model from a lost device.
fn with_kind(e: JsError, kind: &str) -> JsValue {
    let error = JsValue::from(e);
    // Setting a property on a fresh Error cannot fail; if it did, the message still goes.
    let _ = js_sys::Reflect::set(&error, &JsValue::from_str("kind"), &JsValue::from_str(kind));
    error
}

fn kinded_error(context: &str, e: &crate::Error) -> JsValue {
    with_kind(js_error(format!("{context}: {e}")), e.kind())
}

/// A loaded model as a slot holds it: the CPU mesh (for export and, later, stylization), its
/// upload for drawing, and the summary the page shows.
struct Model {
    mesh: Mesh,
    gpu_mesh: GpuMesh,
    info: serde_json::Value,
    /// The input document an export edits (the source's, for a result); None: rebuilt.
    document: Option<Rc<io::Source>>,
    /// A result's warp, which export applies to joints, pivots and morph targets.
    field: Option<crate::geometry::field::WarpField>,
    /// A fit-mode result's kept fit, from which `set_result_strength` re-warps it.
    rewarp: Option<Rc<Rewarp>>,
}

/// What re-warping a result at another geometry strength needs: the source (unwarped), and
/// the part field the run ended with (strength 1), in the source's normalized frame.
struct Rewarp {
    source: Mesh,
    norm: crate::geometry::fit::Normalization,
    ellipsoids: Vec<f32>,
    affines: Vec<f32>,
}

impl Model {
    /// Uploads the model's edges for the wireframe overlay the first time it is asked for.
    fn ensure_wireframe(&mut self, gpu: &Gpu, renderer: &PreviewRenderer) -> Result<(), JsError> {
        if self.gpu_mesh.has_wireframe() || self.mesh.triangles.is_empty() {
            return Ok(());
        }
        renderer
            .upload_wireframe(gpu, &mut self.gpu_mesh, &self.mesh)
            .map_err(js_error)
    }
}

/// A canvas and its configured surface.
struct Canvas {
    canvas: HtmlCanvasElement,
    surface: wgpu::Surface<'static>,
    config: wgpu::SurfaceConfiguration,
}

/// One preview: a canvas and the model it shows.
struct Slot {
    canvas: Canvas,
    model: Option<Model>,
}

#[wasm_bindgen]
pub struct Viewer {
    gpu: Rc<Gpu>,
    /// Shared with a running stylize, which uploads its result (draw needs it mutably).
    renderer: Rc<RefCell<PreviewRenderer>>,
    /// [source, target, result]
    slots: [Slot; 3],
    run: Rc<RunFlags>,
    /// The model a finished stylize made, moved into the result slot by the next call that
    /// looks at it (the run's future cannot reach the Viewer itself; see the module comment).
    finished: Rc<RefCell<Option<Model>>>,
    /// The result as a running stylize has it so far (after the geometric stage, during
    /// fine-tuning), which the result preview shows while the run lasts; dropped when it ends.
    live: Rc<RefCell<Option<Model>>>,
    /// Bumped whenever the result slot's model stops being current (a new input, a new run),
    /// so a re-warp that finishes later does not bring back a stale result.
    result_generation: Rc<Cell<u32>>,
    /// The texture style network, once the page has handed over its weights.
    style_net: Option<Rc<GpuStyleNet>>,
    /// The joint stage's training mode and loss weights, made with the style network.
    finetuner: Option<Rc<Finetuner>>,
}

const RESULT: usize = 2;

fn slot_index(slot: &str) -> Result<usize, JsError> {
    match slot {
        "source" => Ok(0),
        "target" => Ok(1),
        "result" => Ok(RESULT),
        other => Err(js_error(format!(
            "unknown slot '{other}': use \"source\", \"target\" or \"result\""
        ))),
    }
}

/// Source and target only: the result slot is written by `stylize`.
fn input_slot_index(slot: &str) -> Result<usize, JsError> {
    match slot_index(slot)? {
        RESULT => Err(js_error("the result slot is written by stylize, not loaded")),
        i => Ok(i),
    }
}

#[wasm_bindgen]
impl Viewer {
    /// Creates the GPU device and one surface per canvas. (A static async factory, since
    /// wasm-bindgen constructors cannot be async: `await Viewer.create(src, tgt)`.)
    pub async fn create(
        source: HtmlCanvasElement,
        target: HtmlCanvasElement,
        result: HtmlCanvasElement,
    ) -> Result<Viewer, JsError> {
        static HOOK: std::sync::Once = std::sync::Once::new();
        HOOK.call_once(console_error_panic_hook::set_once);

        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
        let make_surface = |canvas: &HtmlCanvasElement| {
            instance
                .create_surface(wgpu::SurfaceTarget::Canvas(canvas.clone()))
                .map_err(|e| js_error(format!("cannot draw into the canvas: {e}")))
        };
        let source_surface = make_surface(&source)?;
        let target_surface = make_surface(&target)?;
        let result_surface = make_surface(&result)?;
        let adapter = instance
            .request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                force_fallback_adapter: false,
                compatible_surface: Some(&source_surface),
                apply_limit_buckets: false,
            })
            .await
            .map_err(|e| {
                js_error(GpuError::NoAdapter(format!(
                    "{e}. This browser has no usable WebGPU: use a recent Chrome, Edge or Firefox with \
                     WebGPU enabled"
                )))
            })?;
        let gpu = Gpu::from_adapter(&adapter).await.map_err(js_error)?;
        let renderer = PreviewRenderer::new(&gpu, DEFAULT_SAMPLES).map_err(js_error)?;
        let make_slot = |canvas: HtmlCanvasElement, surface: wgpu::Surface<'static>| {
            Ok::<Slot, JsError>(Slot {
                canvas: make_canvas(&gpu, &adapter, canvas, surface)?,
                model: None,
            })
        };
        let slots = [
            make_slot(source, source_surface)?,
            make_slot(target, target_surface)?,
            make_slot(result, result_surface)?,
        ];
        gpu.take_errors().map_err(js_error)?;
        Ok(Viewer {
            gpu: Rc::new(gpu),
            renderer: Rc::new(RefCell::new(renderer)),
            slots,
            run: Rc::new(RunFlags::default()),
            finished: Rc::new(RefCell::new(None)),
            live: Rc::new(RefCell::new(None)),
            result_generation: Rc::new(Cell::new(0)),
            style_net: None,
            finetuner: None,
        })
    }

    /// Hands over the style network's two weight files (fetched by the page from the served
    /// weights folder) and uploads them. Needed once before a stylize with the texture stage.
    pub fn set_style_weights(&mut self, predict: &[u8], transform: &[u8]) -> Result<(), JsError> {
        let (net, finetuner) = upload_style_net(&self.gpu, predict, transform)?;
        self.style_net = Some(net);
        self.finetuner = Some(finetuner);
        Ok(())
    }

    /// True once `set_style_weights` succeeded.
    pub fn has_style_weights(&self) -> bool {
        self.style_net.is_some()
    }

    /// One line naming the adapter, for the status area.
    pub fn describe(&self) -> String {
        self.gpu.describe()
    }

    /// The reason, once the GPU device is lost (driver reset, tab in the background too long,
    /// GPU process crash). The page then recreates the viewer and reloads its models.
    pub fn device_lost(&self) -> Option<String> {
        self.gpu.lost()
    }

    /// Test hook: panics inside the module, so the browser test can check that the page
    /// recovers (re-instantiates the module and reloads its models).
    pub fn panic_for_tests(&self) {
        panic!("panic requested by the page's test hook");
    }

    /// Test hook: makes the next stylize step panic (see `RunFlags::panic_for_tests`).
    pub fn panic_in_next_step_for_tests(&self) {
        self.run.panic_for_tests.set(true);
    }

    /// Shows the built-in demo pair in both previews. Returns [source info, target info].
    pub fn load_demo(&mut self) -> Result<JsValue, JsError> {
        self.run.refuse_while_running()?;
        let (source, target) = crate::demo::demo_pair();
        let infos = Array::new();
        for (i, (mesh, name)) in [(source, "demo source"), (target, "demo target")]
            .into_iter()
            .enumerate()
        {
            let model = self.model(mesh, name, serde_json::json!({}), Vec::new())?;
            infos.push(&to_js(&model.info)?);
            self.slots[i].model = Some(model);
        }
        self.clear_result();
        Ok(infos.into())
    }

    /// Loads a model into `slot` from the files of one drop or pick: `names` are their relative
    /// paths, `bytes` their contents (Uint8Array), in the same order. The main .glb/.gltf is
    /// picked among them; the rest resolve its external URIs. Returns the model's summary
    /// (file, triangles, vertices, warnings). On failure the slot keeps its previous model.
    /// A new input makes the old result stale, so a successful load clears the result. Refused
    /// while a stylize runs (the run works on copies, but the result would then not match
    /// what the previews show).
    pub fn load(&mut self, slot: &str, names: Array, bytes: Array) -> Result<JsValue, JsValue> {
        let index = input_slot_index(slot)?;
        self.run.refuse_while_running()?;
        let (main, loaded, warnings) = load_files(&names, &bytes)?;
        let info = serde_json::to_value(&loaded.info).unwrap_or(serde_json::Value::Null);
        let document = loaded.source.map(Rc::new);
        let mut model = self.model(loaded.mesh, &main, info, warnings)?;
        model.document = document;
        let summary = to_js(&model.info)?;
        self.slots[index].model = Some(model);
        self.clear_result();
        Ok(summary)
    }

    /// Restyles the source after the target: its shape fitted to the target's parts (the
    /// geometric stage, fit mode), then its texture restyled after the target's (the texture
    /// stage; needs `set_style_weights`), and resolves to the result's summary once the result
    /// slot holds it. `options` is a JSON object (each key optional): {"parts": 1..16,
    /// "steps", "points", "seed", "geometry": bool, "texture": bool, "size": texture working
    /// size}. `on_progress(step, steps, loss, phase, extra)` is called as `run_stages` says,
    /// and with phase "preview" (step and steps those of the phase it comes from) once the
    /// result preview (`draw("result")` while the run lasts) shows a newer state of the
    /// result: after the geometric stage and every `PAGE_PREVIEW_EVERY` fine-tuning steps.
    /// Rejects with an Error named "AbortError" after `cancel()`, with the error otherwise;
    /// the inputs and the previous result are kept either way (the live preview is dropped).
    pub fn stylize(
        &mut self,
        options: &str,
        on_progress: js_sys::Function,
    ) -> Result<js_sys::Promise, JsValue> {
        self.run.refuse_while_running()?;
        let params = parse_options(options).map_err(|e| with_kind(e, "usage"))?;
        let mesh_of = |i: usize, what: &str| {
            self.slots[i]
                .model
                .as_ref()
                .map(|m| m.mesh.clone())
                .ok_or_else(|| js_error(format!("no {what} model loaded")))
        };
        let (source, target) = (mesh_of(0, "source")?, mesh_of(1, "target")?);
        let document = self.slots[0].model.as_ref().and_then(|m| m.document.clone());
        let net = params.style_net(&self.style_net)?;
        let finetuner = if params.texture && params.finetune_steps > 0 {
            self.finetuner.clone()
        } else {
            None
        };
        let (gpu, renderer, run, finished, live) = (
            self.gpu.clone(),
            self.renderer.clone(),
            self.run.clone(),
            self.finished.clone(),
            self.live.clone(),
        );
        self.result_generation
            .set(self.result_generation.get().wrapping_add(1));
        gpu.clear_cancel();
        run.start();
        Ok(wasm_bindgen_futures::future_to_promise(async move {
            let show = |mesh: &Mesh| -> Result<(), JsError> {
                let model = make_model(
                    &gpu,
                    &renderer.borrow(),
                    mesh.clone(),
                    "result",
                    serde_json::Value::Null,
                    Vec::new(),
                )?;
                *live.borrow_mut() = Some(model);
                Ok(())
            };
            let outcome = run_stages(
                &gpu,
                net.as_deref(),
                finetuner.as_deref(),
                &source,
                &target,
                &params,
                &run,
                &on_progress,
                Some(&show),
            )
            .await;
            run.finish();
            live.borrow_mut().take();
            let (mesh, mut details, warnings, field) = outcome?;
            let rewarp = match &field {
                Some(crate::geometry::field::WarpField::Parts {
                    norm,
                    ellipsoids,
                    affines,
                }) => {
                    details["geometry_strength"] = serde_json::json!(1.0);
                    Some(Rc::new(Rewarp {
                        source,
                        norm: *norm,
                        ellipsoids: ellipsoids.clone(),
                        affines: affines.clone(),
                    }))
                }
                _ => None,
            };
            let mut model = make_model(&gpu, &renderer.borrow(), mesh, "result", details, warnings)?;
            model.document = document;
            model.field = field;
            model.rewarp = rewarp;
            let summary = to_js(&model.info)?;
            *finished.borrow_mut() = Some(model);
            Ok(summary)
        }))
    }

    /// True when the result can be re-warped at another geometry strength without refitting
    /// (`set_result_strength`): a fit-mode result of the geometric stage.
    pub fn result_has_strength(&mut self) -> bool {
        self.adopt_finished();
        self.slots[RESULT]
            .model
            .as_ref()
            .is_some_and(|m| m.rewarp.is_some())
    }

    /// Re-warps the result from the fit its run kept, at geometry `strength` (0 = the
    /// source's shape, 1 = the fit, up to `geometry::strength::MAX_STRENGTH` exaggerated; each
    /// part's affine interpolated in polar form, `geometry::strength`): the result preview,
    /// its summary (`details.geometry_strength`) and `export_result_glb` then give that shape,
    /// with the run's texture. Resolves to the new summary (no refit: one warp of the source's
    /// vertices on the GPU). Refused while a stylize runs; a result replaced meanwhile (a new
    /// input or run) is left as it is, resolving to null.
    pub fn set_result_strength(&mut self, strength: f32) -> Result<js_sys::Promise, JsValue> {
        self.run.refuse_while_running()?;
        let max = crate::geometry::strength::MAX_STRENGTH;
        if !(0.0..=max).contains(&strength) {
            return Err(with_kind(
                js_error(format!(
                    "geometry strength {strength}: use 0 (the source's shape) to {max}"
                )),
                "usage",
            ));
        }
        self.adopt_finished();
        let model = self.slots[RESULT]
            .model
            .as_ref()
            .ok_or_else(|| js_error("no result yet: run Stylize first"))?;
        let rewarp = model.rewarp.clone().ok_or_else(|| {
            js_error("this result has no kept fit to re-warp (its geometric stage did not run in fit mode)")
        })?;
        let (mut mesh, mut info, document) = (model.mesh.clone(), model.info.clone(), model.document.clone());
        let (gpu, renderer, finished) = (self.gpu.clone(), self.renderer.clone(), self.finished.clone());
        let (generation, current) = (self.result_generation.get(), self.result_generation.clone());
        Ok(wasm_bindgen_futures::future_to_promise(async move {
            let affines =
                crate::geometry::strength::at_strength(&rewarp.affines, &rewarp.ellipsoids, strength);
            let warped = crate::geometry::fit::warp_mesh(
                &gpu,
                &rewarp.source,
                &rewarp.norm,
                &rewarp.ellipsoids,
                &affines,
            )
            .await
            .map_err(|e| with_kind(js_error(format!("re-warping the result: {e}")), "gpu"))?;
            if current.get() != generation {
                return Ok(JsValue::NULL);
            }
            mesh.positions = warped.positions;
            mesh.normals = warped.normals;
            info["details"]["geometry_strength"] = serde_json::json!(strength);
            let details = info["details"].clone();
            let warnings = info["warnings"]
                .as_array()
                .map(|w| w.iter().filter_map(|v| v.as_str().map(String::from)).collect())
                .unwrap_or_default();
            let mut model = make_model(&gpu, &renderer.borrow(), mesh, "result", details, warnings)?;
            model.document = document;
            model.field = Some(crate::geometry::field::WarpField::Parts {
                norm: rewarp.norm,
                ellipsoids: rewarp.ellipsoids.clone(),
                affines,
            });
            model.rewarp = Some(rewarp);
            let summary = to_js(&model.info)?;
            *finished.borrow_mut() = Some(model);
            Ok(summary)
        }))
    }

    /// Asks a running stylize to stop after its current step (within a fine-tuning step, at
    /// its next GPU round trip). No effect when none runs.
    pub fn cancel(&self) {
        if self.run.running.get() {
            self.run.cancel.set(true);
            self.gpu.request_cancel();
        }
    }

    /// True while a stylize runs.
    pub fn running(&self) -> bool {
        self.run.running.get()
    }

    /// True once a stylize finished and its result is still current.
    pub fn has_result(&mut self) -> bool {
        self.adopt_finished();
        self.slots[RESULT].model.is_some()
    }

    /// Draws `slot`'s model. `yaw`, `pitch` in radians; `zoom` a distance factor (1 frames the
    /// model); `pan_x`, `pan_y` in bounding radii; `wireframe` overlays the mesh's edges.
    #[allow(clippy::too_many_arguments)]
    pub fn draw(
        &mut self,
        slot: &str,
        yaw: f32,
        pitch: f32,
        zoom: f32,
        pan_x: f32,
        pan_y: f32,
        wireframe: bool,
    ) -> Result<(), JsError> {
        let index = slot_index(slot)?;
        self.adopt_finished();
        let camera = orbit_camera(yaw, pitch, zoom, pan_x, pan_y);
        let mut renderer = self.renderer.borrow_mut();
        let mut live = self.live.borrow_mut();
        let slot = &mut self.slots[index];
        let shown = match (index, live.as_mut()) {
            (RESULT, Some(preview)) => Some(preview),
            _ => slot.model.as_mut(),
        };
        let Some(model) = shown else {
            return Ok(());
        };
        if wireframe {
            model.ensure_wireframe(&self.gpu, &renderer)?;
        }
        let layer = Layer {
            mesh: &model.gpu_mesh,
            columns: 0..u32::MAX,
        };
        draw_into(
            &self.gpu,
            &mut renderer,
            &mut slot.canvas,
            &[layer],
            &camera,
            wireframe,
        )
    }

    /// Draws the compare view into the result canvas: the source left of `split` (0..1 of the
    /// canvas width) and the result right of it, seen by one camera framing both (so their
    /// sizes compare). Without a result it draws nothing, as `draw("result", ..)` would.
    #[allow(clippy::too_many_arguments)]
    pub fn draw_compare(
        &mut self,
        yaw: f32,
        pitch: f32,
        zoom: f32,
        pan_x: f32,
        pan_y: f32,
        wireframe: bool,
        split: f32,
    ) -> Result<(), JsError> {
        self.adopt_finished();
        let camera = orbit_camera(yaw, pitch, zoom, pan_x, pan_y);
        let mut renderer = self.renderer.borrow_mut();
        let mut live = self.live.borrow_mut();
        let [source, _, result] = &mut self.slots;
        let right = live.as_mut().or(result.model.as_mut());
        let (Some(left), Some(right)) = (source.model.as_mut(), right) else {
            return Ok(());
        };
        if wireframe {
            left.ensure_wireframe(&self.gpu, &renderer)?;
            right.ensure_wireframe(&self.gpu, &renderer)?;
        }
        let width = result.canvas.config.width;
        let split = if split.is_finite() {
            split.clamp(0.0, 1.0)
        } else {
            0.5
        };
        let at = (split * width as f32).round() as u32;
        let layers = [
            Layer {
                mesh: &left.gpu_mesh,
                columns: 0..at,
            },
            Layer {
                mesh: &right.gpu_mesh,
                columns: at..width,
            },
        ];
        draw_into(
            &self.gpu,
            &mut renderer,
            &mut result.canvas,
            &layers,
            &camera,
            wireframe,
        )
    }

    /// Sets `slot`'s canvas to `width` x `height` device pixels (clamped to what the device can
    /// draw) and reconfigures its surface.
    pub fn resize(&mut self, slot: &str, width: u32, height: u32) -> Result<(), JsError> {
        let index = slot_index(slot)?;
        configure(&self.gpu, &mut self.slots[index].canvas, Some((width, height)));
        self.gpu.take_errors().map_err(js_error)
    }

    /// The source model re-exported as a self-contained GLB.
    pub fn export_source_glb(&self) -> Result<Uint8Array, JsError> {
        let model = self.slots[0]
            .model
            .as_ref()
            .ok_or_else(|| js_error("no source model loaded"))?;
        let (bytes, _) = io::export_source(model.document.as_deref(), &model.mesh, None)
            .map_err(|e| js_error(format!("export failed: {e}")))?;
        Ok(Uint8Array::from(&bytes[..]))
    }

    /// The stylized model as a self-contained GLB: the source's document with the warped
    /// geometry and restyled images (its hierarchy, materials, skins and animations kept).
    pub fn export_result_glb(&mut self) -> Result<Uint8Array, JsError> {
        self.adopt_finished();
        let model = self.slots[RESULT]
            .model
            .as_ref()
            .ok_or_else(|| js_error("no result yet: run Stylize first"))?;
        let (bytes, _) = io::export_source(model.document.as_deref(), &model.mesh, model.field.as_ref())
            .map_err(|e| js_error(format!("export failed: {e}")))?;
        Ok(Uint8Array::from(&bytes[..]))
    }

    /// The summary of `slot`'s model (null when none).
    pub fn info(&mut self, slot: &str) -> Result<JsValue, JsError> {
        let index = slot_index(slot)?;
        self.adopt_finished();
        match &self.slots[index].model {
            Some(model) => to_js(&model.info),
            None => Ok(JsValue::NULL),
        }
    }
}

impl Viewer {
    fn model(
        &self,
        mesh: Mesh,
        file: &str,
        details: serde_json::Value,
        warnings: Vec<String>,
    ) -> Result<Model, JsError> {
        make_model(&self.gpu, &self.renderer.borrow(), mesh, file, details, warnings)
    }

    /// Moves a finished run's model into the result slot.
    fn adopt_finished(&mut self) {
        if let Some(model) = self.finished.borrow_mut().take() {
            self.slots[RESULT].model = Some(model);
        }
    }

    fn clear_result(&mut self) {
        self.result_generation
            .set(self.result_generation.get().wrapping_add(1));
        self.finished.borrow_mut().take();
        self.slots[RESULT].model = None;
    }
}

/// Uploads `mesh` and builds its summary; a GPU limit it exceeds is an error naming the file.
fn make_model(
    gpu: &Gpu,
    renderer: &PreviewRenderer,
    mesh: Mesh,
    file: &str,
    details: serde_json::Value,
    mut warnings: Vec<String>,
) -> Result<Model, JsError> {
    let gpu_mesh = renderer
        .upload(gpu, &mesh)
        .map_err(|e| js_error(format!("{file}: {e}")))?;
    gpu.take_errors().map_err(|e| js_error(format!("{file}: {e}")))?;
    warnings.extend(gpu_mesh.warnings.iter().cloned());
    let info = serde_json::json!({
        "file": file,
        "triangles": mesh.triangle_count(),
        "vertices": mesh.vertex_count(),
        "has_uvs": mesh.has_uvs,
        "textures": mesh.images.len(),
        "warnings": warnings,
        "details": details,
    });
    Ok(Model {
        mesh,
        gpu_mesh,
        info,
        document: None,
        field: None,
        rewarp: None,
    })
}

/// Whether a stylize runs and whether it was asked to stop; shared by the object and the run's
/// future.
#[derive(Default)]
struct RunFlags {
    running: Cell<bool>,
    cancel: Cell<bool>,
    /// Test hook: the next step panics, so the page's recovery from a trap inside a running
    /// stylize (whose promise then never settles) can be tested.
    panic_for_tests: Cell<bool>,
}

impl RunFlags {
    fn refuse_while_running(&self) -> Result<(), JsError> {
        if self.running.get() {
            Err(js_error(
                "a stylize is running: cancel it or wait for it to finish, then load again",
            ))
        } else {
            Ok(())
        }
    }

    fn start(&self) {
        self.running.set(true);
        self.cancel.set(false);
    }

    fn finish(&self) {
        self.running.set(false);
        self.cancel.set(false);
    }
}

/// The options of `stylize` as the page and the embedding API pass them (JSON). Unknown keys
/// are errors, so a misspelt option is not silently ignored.
#[derive(serde::Deserialize, Default)]
#[serde(deny_unknown_fields)]
struct StylizeOptions {
    parts: Option<u32>,
    steps: Option<u32>,
    points: Option<u32>,
    seed: Option<u32>,
    geometry: Option<bool>,
    texture: Option<bool>,
    size: Option<u32>,
    finetune_steps: Option<u32>,
    geometry_strength: Option<f32>,
    texture_strength: Option<f32>,
}

/// Caps that keep a typo from hanging the tab. A step's cost grows about with points squared:
/// measured on SwiftShader (headless Chromium, 2 cores), 512 points run 14.5 steps/s and 2048
/// points 1.1 steps/s, so 16,384 would take about a minute per step there; a real GPU is the
/// only place where the top of this range is worth asking for.
const MAX_STEPS: u32 = 10_000;
const MAX_POINTS: u32 = 16_384;
/// The texture stage's working size: 2048 is what WebGPU's binding limits allow untiled.
const MAX_TEXTURE_SIZE: u32 = crate::texture::stylize::MAX_SIZE;

/// What a stylize runs: the stages and their parameters.
struct RunParams {
    fit: FitParams,
    geometry: bool,
    texture: bool,
    size: u32,
    /// Joint fine-tuning steps (0: none), over the page's light rig (`PAGE_VIEWS` views of
    /// `PAGE_VIEW_SIZE`^2).
    finetune_steps: u32,
    /// `pipeline::Options::texture_strength`.
    texture_strength: f32,
}

/// The page's fine-tuning: `stylenet demo`'s light preset (10 steps over 4 views of 128^2);
/// `stylize` in the CLI defaults to the paper's 20 steps over 8 views of 256^2.
const PAGE_FINETUNE_STEPS: u32 = 10;
const PAGE_VIEWS: usize = 4;
const PAGE_VIEW_SIZE: u32 = 128;
const MAX_FINETUNE_STEPS: u32 = 200;

impl RunParams {
    /// The style network when the texture stage runs; an error when it should but the weights
    /// were never handed over.
    fn style_net(&self, net: &Option<Rc<GpuStyleNet>>) -> Result<Option<Rc<GpuStyleNet>>, JsError> {
        match (self.texture, net) {
            (false, _) => Ok(None),
            (true, Some(n)) => Ok(Some(n.clone())),
            (true, None) => Err(js_error(
                "the texture stage needs the style network's weights (weights/style_predict.safetensors and \
                 weights/style_transform.safetensors, made by tools/weights.sh), which were not loaded; \
                 pass texture: false for the geometric stage alone",
            )),
        }
    }
}

fn parse_options(json: &str) -> Result<RunParams, JsError> {
    let json = if json.trim().is_empty() { "{}" } else { json };
    let options: StylizeOptions =
        serde_json::from_str(json).map_err(|e| js_error(format!("stylize options: {e}")))?;
    let mut params = FitParams::default();
    params.parts = options.parts.unwrap_or(params.parts);
    params.steps = options.steps.unwrap_or(params.steps);
    params.points = options.points.unwrap_or(params.points);
    params.seed = options.seed.unwrap_or(params.seed);
    params.strength = options.geometry_strength.unwrap_or(params.strength);
    let run = RunParams {
        fit: params,
        geometry: options.geometry.unwrap_or(true),
        texture: options.texture.unwrap_or(true),
        size: options.size.unwrap_or(crate::texture::stylize::DEFAULT_SIZE),
        finetune_steps: options.finetune_steps.unwrap_or(PAGE_FINETUNE_STEPS),
        texture_strength: options.texture_strength.unwrap_or(pipeline::MAX_TEXTURE_STRENGTH),
    };
    let problem = if !(1..=16).contains(&params.parts) {
        Some(format!("parts is {}: use 1 to 16", params.parts))
    } else if params.steps > MAX_STEPS {
        Some(format!("steps is {}: use 0 to {MAX_STEPS}", params.steps))
    } else if !(0.0..=crate::geometry::strength::MAX_STRENGTH).contains(&params.strength) {
        Some(format!(
            "geometry_strength is {}: use 0 (the source's shape) to {}",
            params.strength,
            crate::geometry::strength::MAX_STRENGTH
        ))
    } else if !(0.0..=pipeline::MAX_TEXTURE_STRENGTH).contains(&run.texture_strength) {
        Some(format!(
            "texture_strength is {}: use 0 (the source's own texture) to {}",
            run.texture_strength,
            pipeline::MAX_TEXTURE_STRENGTH
        ))
    } else if params.points < 16 * params.parts || params.points > MAX_POINTS {
        Some(format!(
            "points is {}: use {} (16 per part) to {MAX_POINTS}",
            params.points,
            16 * params.parts
        ))
    } else if !(8..=MAX_TEXTURE_SIZE).contains(&run.size) || run.size % 4 != 0 {
        Some(format!(
            "size is {}: use a multiple of 4 from 8 to {MAX_TEXTURE_SIZE}",
            run.size
        ))
    } else if run.finetune_steps > MAX_FINETUNE_STEPS {
        Some(format!(
            "finetune_steps is {}: use 0 (none) to {MAX_FINETUNE_STEPS}",
            run.finetune_steps
        ))
    } else if !run.geometry && !run.texture {
        Some("geometry and texture are both false: there is nothing to do".into())
    } else {
        None
    };
    match problem {
        Some(p) => Err(js_error(format!("stylize options: {p}"))),
        None => Ok(run),
    }
}

fn upload_style_net(
    gpu: &Gpu,
    predict: &[u8],
    transform: &[u8],
) -> Result<(Rc<GpuStyleNet>, Rc<Finetuner>), JsError> {
    let weights = StyleWeights::from_bytes(predict, transform).map_err(js_error)?;
    let net = GpuStyleNet::upload(gpu, &weights).map_err(|e| js_error(format!("style network: {e}")))?;
    let finetuner = Finetuner::new(gpu, weights).map_err(|e| js_error(format!("style network: {e}")))?;
    gpu.take_errors()
        .map_err(|e| js_error(format!("style network: {e}")))?;
    Ok((Rc::new(net), Rc::new(finetuner)))
}

/// The DOM's name for a cancelled operation, so callers can tell it from a failure.
fn abort_error() -> JsValue {
    let e = js_sys::Error::new("stylize cancelled");
    e.set_name("AbortError");
    e.into()
}

/// The fine-tuning steps between two previews of the result during a page run (each costs a
/// copy of the mesh, a resize of the texture and an upload; on SwiftShader a fine-tuning step
/// of the page's light rig takes seconds, so every other step keeps the preview current).
const PAGE_PREVIEW_EVERY: u32 = 2;

/// Where a page run's result so far goes (`Progress::Preview`): the Viewer's live preview.
type ShowPreview<'a> = &'a dyn Fn(&Mesh) -> Result<(), JsError>;

/// The stages of a stylize (`pipeline::run`), calling `on_progress(step, steps, loss, phase,
/// extra)` after every unit of work: phase "preparation" (`step` of `steps` parts of the work
/// before a stage's steps, loss NaN, extra `{ stage, detail }`: the stage it prepares and
/// what it does), "geometry" (each step), "texture" (each restyled image, loss NaN) and
/// "finetune" (each step judged, from 0 = the feed-forward texture; extra `{ terms }`: the
/// objective's named terms, e.g. content, style, colour, fit). With `preview`, the result as
/// it stands (`Progress::Preview`) goes to it, then `on_progress` is called with phase
/// "preview" and the step of the phase it came from. Stops at the next report once
/// `run.cancel` is set; a throwing `on_progress` stops the run with its error. Returns the
/// result, the details its summary shows, and warnings.
#[allow(clippy::too_many_arguments)]
async fn run_stages(
    gpu: &Gpu,
    net: Option<&GpuStyleNet>,
    finetuner: Option<&Finetuner>,
    source: &Mesh,
    target: &Mesh,
    params: &RunParams,
    run: &RunFlags,
    on_progress: &js_sys::Function,
    preview: Option<ShowPreview<'_>>,
) -> Result<
    (
        Mesh,
        serde_json::Value,
        Vec<String>,
        Option<crate::geometry::field::WarpField>,
    ),
    JsValue,
> {
    let style = if net.is_some() {
        pipeline::plan_style(source, "the source", target, "the target")
    } else {
        Err(String::new())
    };
    let mut callback_error = None;
    // The step and steps of the last report, which a preview's report repeats.
    let mut last = (0u32, 0u32);
    let mut on_step = |p: Progress<'_>| {
        let extra = js_sys::Object::new();
        let set = |key: &str, value: &JsValue| {
            // Setting a property on a fresh plain object cannot fail.
            let _ = js_sys::Reflect::set(&extra, &JsValue::from_str(key), value);
        };
        let (step, steps, loss, phase) = match p {
            Progress::Prepare {
                stage,
                what,
                done,
                of,
            } => {
                set("stage", &JsValue::from_str(stage));
                set("detail", &JsValue::from_str(what));
                (done, of, f32::NAN, "preparation")
            }
            Progress::Geometry { step, steps, loss } => (step, steps, loss, "geometry"),
            Progress::Texture { done, of } => (done as u32, of as u32, f32::NAN, "texture"),
            Progress::Finetune {
                step,
                steps,
                loss,
                terms,
            } => {
                let named = js_sys::Object::new();
                for (name, value) in terms {
                    let _ = js_sys::Reflect::set(
                        &named,
                        &JsValue::from_str(name),
                        &JsValue::from_f64(*value as f64),
                    );
                }
                set("terms", &named);
                (step, steps, loss, "finetune")
            }
            Progress::Preview { mesh } => {
                let Some(show) = preview else {
                    return !run.cancel.get();
                };
                if let Err(e) = show(mesh) {
                    callback_error = Some(JsValue::from(e));
                    return false;
                }
                (last.0, last.1, f32::NAN, "preview")
            }
        };
        last = (step, steps);
        let args = Array::of5(
            &step.into(),
            &steps.into(),
            &loss.into(),
            &JsValue::from_str(phase),
            &extra,
        );
        if let Err(e) = on_progress.apply(&JsValue::NULL, &args) {
            callback_error = Some(e);
            return false;
        }
        if run.panic_for_tests.replace(false) {
            panic!("panic requested by the page's test hook, at {phase} {step}/{steps}");
        }
        !run.cancel.get()
    };
    let options = pipeline::Options {
        geometry: params.geometry,
        texture: params.texture,
        finetune: params.finetune_steps > 0,
        finetune_geometry: true,
        finetune_steps: params.finetune_steps,
        views: PAGE_VIEWS,
        view_size: PAGE_VIEW_SIZE,
        fit: params.fit,
        geometry_init: pipeline::GeometryInit::Fit,
        size: params.size,
        weights: pipeline::LossWeights::default(),
        texture_strength: params.texture_strength,
        preview_every: if preview.is_some() { PAGE_PREVIEW_EVERY } else { 0 },
    };
    let names = ["the source", "the target"];
    let outcome = pipeline::run(
        gpu,
        net,
        finetuner,
        source,
        target,
        names,
        style,
        &options,
        &mut on_step,
    )
    .await;
    let outcome = match (outcome, callback_error) {
        (Ok(done), _) => done,
        (Err(e), Some(callback)) if e.is_cancelled() => return Err(callback),
        (Err(e), None) if e.is_cancelled() => return Err(abort_error()),
        (Err(e), _) => return Err(kinded_error("stylize failed", &e)),
    };
    let kept = |on: bool| serde_json::json!(if on { "kept (see warnings)" } else { "skipped" });
    let details = serde_json::json!({
        "geometry": outcome.geometry.as_ref().map_or_else(|| kept(params.geometry), |g| serde_json::json!({
            "mode": g.mode,
            "parts": g.parts,
            "steps": g.steps,
            "points": g.points,
            "seed": g.seed,
            "loss_first": g.losses.first(),
            "loss_last": g.losses.last(),
            "matched_init": g.matched_init,
        })),
        "texture": outcome.texture.as_ref().map_or_else(|| kept(params.texture), |t| serde_json::json!(t)),
        "finetune": outcome.finetune.as_ref().map_or_else(|| serde_json::json!("skipped"), |f| serde_json::json!(f)),
    });
    Ok((outcome.mesh, details, outcome.warnings, outcome.field))
}

/// Reads the files of one drop or pick (`names[i]` the relative path of `bytes[i]`) and loads
/// the model among them: (its path, the model, warnings). Errors carry a `kind`: "input" for
/// the files, "usage" for arguments of the wrong type.
fn load_files(names: &Array, bytes: &Array) -> Result<(String, io::LoadedModel, Vec<String>), JsValue> {
    let usage = |m: String| with_kind(js_error(m), "usage");
    let input = |e: JsError| with_kind(e, "input");
    if names.length() != bytes.length() {
        return Err(usage(format!(
            "{} names for {} files",
            names.length(),
            bytes.length()
        )));
    }
    let mut files = FileSet::new();
    let mut paths = Vec::with_capacity(names.length() as usize);
    for (name, data) in names.iter().zip(bytes.iter()) {
        let name = name
            .as_string()
            .ok_or_else(|| usage("a file name is not a string".into()))?;
        let data = data
            .dyn_into::<Uint8Array>()
            .map_err(|_| usage(format!("{name}: contents are not a Uint8Array")))?;
        files.insert(&name, data.to_vec());
        paths.push(name);
    }
    let (main, mut warnings) = pick_main(&paths).map_err(input)?;
    let mut loaded = io::load(&files, &main).map_err(|e| input(js_error(e)))?;
    warnings.append(&mut loaded.warnings);
    Ok((main, loaded, warnings))
}

/// The embedding API's engine: load, stylize and export, plus optional preview canvases
/// (`preview_attach`) that show whatever models they are handed, on the same device. Used by
/// web/stylenet.js; the page uses `Viewer`.
#[wasm_bindgen]
pub struct Stylizer {
    gpu: Rc<Gpu>,
    /// Kept to make preview surfaces for canvases attached later.
    instance: wgpu::Instance,
    adapter: wgpu::Adapter,
    /// [source, target]
    meshes: [Option<Mesh>; 2],
    /// The source's input document, which `stylize` edits into its result.
    source_document: Option<Rc<io::Source>>,
    run: Rc<RunFlags>,
    style_net: Option<Rc<GpuStyleNet>>,
    /// The joint stage's training mode and loss weights, made with the style network.
    finetuner: Option<Rc<Finetuner>>,
    /// Preview canvases by id (None once detached), and their renderer, made with the first.
    previews: Vec<Option<Slot>>,
    renderer: Option<PreviewRenderer>,
}

#[wasm_bindgen]
impl Stylizer {
    /// Creates a GPU device with no surface (`await Stylizer.create()`); works where an
    /// OffscreenCanvas would, and needs none (preview canvases are optional, attached later).
    pub async fn create() -> Result<Stylizer, JsError> {
        static HOOK: std::sync::Once = std::sync::Once::new();
        HOOK.call_once(console_error_panic_hook::set_once);
        let no_webgpu = |e: &dyn std::fmt::Display| {
            js_error(format!(
                "{e}. This browser has no usable WebGPU: use a recent Chrome, Edge or Firefox with \
                 WebGPU enabled"
            ))
        };
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
        let adapter = instance
            .request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                force_fallback_adapter: false,
                compatible_surface: None,
                apply_limit_buckets: false,
            })
            .await
            .map_err(|e| no_webgpu(&GpuError::NoAdapter(e.to_string())))?;
        let gpu = Gpu::from_adapter(&adapter).await.map_err(|e| no_webgpu(&e))?;
        Ok(Stylizer {
            gpu: Rc::new(gpu),
            instance,
            adapter,
            meshes: [None, None],
            source_document: None,
            run: Rc::new(RunFlags::default()),
            style_net: None,
            finetuner: None,
            previews: Vec::new(),
            renderer: None,
        })
    }

    /// Attaches `canvas` as a preview and returns its id. It shows nothing until
    /// `preview_show`; attaching, showing and drawing work while a stylize runs.
    pub fn preview_attach(&mut self, canvas: HtmlCanvasElement) -> Result<u32, JsError> {
        if self.renderer.is_none() {
            self.renderer = Some(PreviewRenderer::new(&self.gpu, DEFAULT_SAMPLES).map_err(js_error)?);
        }
        let surface = self
            .instance
            .create_surface(wgpu::SurfaceTarget::Canvas(canvas.clone()))
            .map_err(|e| js_error(format!("cannot draw into the canvas: {e}")))?;
        let canvas = make_canvas(&self.gpu, &self.adapter, canvas, surface)?;
        self.gpu.take_errors().map_err(js_error)?;
        self.previews.push(Some(Slot { canvas, model: None }));
        Ok(self.previews.len() as u32 - 1)
    }

    /// Drops preview `id`'s surface and model (an unknown id is ignored).
    pub fn preview_detach(&mut self, id: u32) {
        if let Some(slot) = self.previews.get_mut(id as usize) {
            *slot = None;
        }
    }

    /// Loads a model from the files of one model (as `load`) into preview `id` only (the
    /// stylize inputs are not touched) and returns its summary (file, triangles, vertices,
    /// warnings). On failure the preview keeps its previous model.
    pub fn preview_show(&mut self, id: u32, names: Array, bytes: Array) -> Result<JsValue, JsValue> {
        let (main, loaded, warnings) = load_files(&names, &bytes)?;
        let info = serde_json::to_value(&loaded.info).unwrap_or(serde_json::Value::Null);
        let gpu = self.gpu.clone();
        let (slot, renderer) = self.preview(id)?;
        let model = make_model(&gpu, renderer, loaded.mesh, &main, info, warnings)?;
        let summary = to_js(&model.info)?;
        slot.model = Some(model);
        Ok(summary)
    }

    /// Empties preview `id` (its canvas keeps its last frame until drawn again).
    pub fn preview_clear(&mut self, id: u32) -> Result<(), JsError> {
        self.preview(id)?.0.model = None;
        Ok(())
    }

    /// Sets preview `id`'s canvas to `width` x `height` device pixels (as `Viewer::resize`).
    pub fn preview_resize(&mut self, id: u32, width: u32, height: u32) -> Result<(), JsError> {
        let gpu = self.gpu.clone();
        let (slot, _) = self.preview(id)?;
        configure(&gpu, &mut slot.canvas, Some((width, height)));
        gpu.take_errors().map_err(js_error)
    }

    /// Draws preview `id`'s model (as `Viewer::draw`); an empty preview draws nothing.
    #[allow(clippy::too_many_arguments)]
    pub fn preview_draw(
        &mut self,
        id: u32,
        yaw: f32,
        pitch: f32,
        zoom: f32,
        pan_x: f32,
        pan_y: f32,
        wireframe: bool,
    ) -> Result<(), JsError> {
        let camera = orbit_camera(yaw, pitch, zoom, pan_x, pan_y);
        let gpu = self.gpu.clone();
        let (slot, renderer) = self.preview(id)?;
        let Some(model) = &mut slot.model else {
            return Ok(());
        };
        if wireframe {
            model.ensure_wireframe(&gpu, renderer)?;
        }
        let layer = Layer {
            mesh: &model.gpu_mesh,
            columns: 0..u32::MAX,
        };
        draw_into(&gpu, renderer, &mut slot.canvas, &[layer], &camera, wireframe)
    }

    /// As `Viewer::set_style_weights`.
    pub fn set_style_weights(&mut self, predict: &[u8], transform: &[u8]) -> Result<(), JsError> {
        let (net, finetuner) = upload_style_net(&self.gpu, predict, transform)?;
        self.style_net = Some(net);
        self.finetuner = Some(finetuner);
        Ok(())
    }

    pub fn has_style_weights(&self) -> bool {
        self.style_net.is_some()
    }

    pub fn describe(&self) -> String {
        self.gpu.describe()
    }

    /// The reason, once the GPU device is lost; the caller then makes a new Stylizer.
    pub fn device_lost(&self) -> Option<String> {
        self.gpu.lost()
    }

    /// Loads "source" or "target" from the files of one model (as `Viewer::load`). Returns its
    /// summary (file, triangles, vertices, warnings).
    pub fn load(&mut self, slot: &str, names: Array, bytes: Array) -> Result<JsValue, JsValue> {
        let index = input_slot_index(slot)?;
        self.run.refuse_while_running()?;
        let (main, loaded, warnings) = load_files(&names, &bytes)?;
        let summary = serde_json::json!({
            "file": main,
            "triangles": loaded.mesh.triangle_count(),
            "vertices": loaded.mesh.vertex_count(),
            "warnings": warnings,
        });
        if index == 0 {
            self.source_document = loaded.source.map(Rc::new);
        }
        self.meshes[index] = Some(loaded.mesh);
        Ok(to_js(&summary)?)
    }

    /// As `Viewer::stylize`, but resolves to the result as GLB bytes (Uint8Array).
    pub fn stylize(
        &mut self,
        options: &str,
        on_progress: js_sys::Function,
    ) -> Result<js_sys::Promise, JsValue> {
        self.run.refuse_while_running()?;
        let params = parse_options(options).map_err(|e| with_kind(e, "usage"))?;
        let mesh_of = |i: usize, what: &str| {
            self.meshes[i]
                .clone()
                .ok_or_else(|| js_error(format!("no {what} model loaded")))
        };
        let (source, target) = (mesh_of(0, "source")?, mesh_of(1, "target")?);
        let net = params.style_net(&self.style_net)?;
        let finetuner = if params.texture && params.finetune_steps > 0 {
            self.finetuner.clone()
        } else {
            None
        };
        let (gpu, run) = (self.gpu.clone(), self.run.clone());
        let document = self.source_document.clone();
        gpu.clear_cancel();
        run.start();
        Ok(wasm_bindgen_futures::future_to_promise(async move {
            let outcome = run_stages(
                &gpu,
                net.as_deref(),
                finetuner.as_deref(),
                &source,
                &target,
                &params,
                &run,
                &on_progress,
                None,
            )
            .await;
            run.finish();
            let (mesh, _, _, field) = outcome?;
            let (bytes, _) = io::export_source(document.as_deref(), &mesh, field.as_ref())
                .map_err(|e| js_error(format!("export failed: {e}")))?;
            Ok(Uint8Array::from(&bytes[..]).into())
        }))
    }

    /// Asks a running stylize to stop after its current step (as `Viewer::cancel`).
    pub fn cancel(&self) {
        if self.run.running.get() {
            self.run.cancel.set(true);
            self.gpu.request_cancel();
        }
    }

    /// Times the style network alone on this browser's GPU (`texture::bench::bench_networks`):
    /// the predictor at 256^2, the transformer forward at each of `sizes` (each divisible by 4,
    /// 8 to 2048), and with `train` its fine-tuning forward + backward, each the median of
    /// `runs` (1 to 20) after a first run. Resolves to `{ device, figures: [[name, ms], ...] }`.
    /// Needs the style weights; refused while a stylize runs (they share the device).
    pub fn bench_style(&self, sizes: Vec<u32>, train: bool, runs: u32) -> Result<js_sys::Promise, JsError> {
        self.run.refuse_while_running()?;
        let (Some(net), Some(finetuner)) = (self.style_net.clone(), self.finetuner.clone()) else {
            return Err(js_error("no style weights: call set_style_weights first"));
        };
        if let Some(bad) = sizes.iter().find(|&&s| s % 4 != 0 || !(8..=2048).contains(&s)) {
            return Err(js_error(format!(
                "bench size {bad}: sizes must be divisible by 4, from 8 to 2048"
            )));
        }
        if !(1..=20).contains(&runs) {
            return Err(js_error(format!("bench runs {runs}: expected 1 to 20")));
        }
        let (gpu, run) = (self.gpu.clone(), self.run.clone());
        gpu.clear_cancel();
        run.start();
        Ok(wasm_bindgen_futures::future_to_promise(async move {
            let runs = runs as usize;
            let sizes: Vec<(usize, usize)> = sizes.iter().map(|&s| (s as usize, runs)).collect();
            let trainer = train.then_some(&finetuner.trainer);
            let figures = crate::texture::bench::bench_networks(&gpu, &net, trainer, runs, &sizes).await;
            run.finish();
            let figures = figures.map_err(|e| js_error(format!("style bench failed: {e}")))?;
            let report = serde_json::json!({ "device": gpu.describe(), "figures": figures });
            Ok(to_js(&report)?)
        }))
    }
}

/// A canvas's surface, configured for `gpu` in the first format it offers (opaque where it can).
fn make_canvas(
    gpu: &Gpu,
    adapter: &wgpu::Adapter,
    canvas: HtmlCanvasElement,
    surface: wgpu::Surface<'static>,
) -> Result<Canvas, JsError> {
    let caps = surface.get_capabilities(adapter);
    let format = *caps
        .formats
        .first()
        .ok_or_else(|| js_error("the canvas offers no texture format to draw in"))?;
    let alpha_mode = if caps.alpha_modes.contains(&wgpu::CompositeAlphaMode::Opaque) {
        wgpu::CompositeAlphaMode::Opaque
    } else {
        wgpu::CompositeAlphaMode::Auto
    };
    let config = wgpu::SurfaceConfiguration {
        usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
        format,
        color_space: wgpu::SurfaceColorSpace::Auto,
        width: 1,
        height: 1,
        present_mode: wgpu::PresentMode::Fifo,
        desired_maximum_frame_latency: 2,
        alpha_mode,
        view_formats: vec![],
    };
    let mut canvas = Canvas {
        canvas,
        surface,
        config,
    };
    configure(gpu, &mut canvas, None);
    Ok(canvas)
}

fn orbit_camera(yaw: f32, pitch: f32, zoom: f32, pan_x: f32, pan_y: f32) -> OrbitCamera {
    OrbitCamera {
        yaw,
        pitch,
        zoom,
        pan: [pan_x, pan_y],
    }
}

/// Draws `layers` (columns clamped to the canvas) into `canvas`'s next frame and presents it. A
/// frame the surface cannot give now (hidden, outdated) is skipped: the next draw tries again.
fn draw_into(
    gpu: &Gpu,
    renderer: &mut PreviewRenderer,
    canvas: &mut Canvas,
    layers: &[Layer],
    camera: &OrbitCamera,
    wireframe: bool,
) -> Result<(), JsError> {
    let frame = match canvas.surface.get_current_texture() {
        wgpu::CurrentSurfaceTexture::Success(frame) | wgpu::CurrentSurfaceTexture::Suboptimal(frame) => frame,
        wgpu::CurrentSurfaceTexture::Timeout | wgpu::CurrentSurfaceTexture::Occluded => return Ok(()),
        wgpu::CurrentSurfaceTexture::Outdated | wgpu::CurrentSurfaceTexture::Lost => {
            configure(gpu, canvas, None);
            return Ok(());
        }
        wgpu::CurrentSurfaceTexture::Validation => {
            return Err(js_error(
                gpu.take_errors()
                    .err()
                    .map(|e| e.to_string())
                    .unwrap_or_else(|| "the canvas refused a frame".into()),
            ))
        }
    };
    let view = frame.texture.create_view(&Default::default());
    let (format, width, height) = (canvas.config.format, canvas.config.width, canvas.config.height);
    renderer
        .draw_layers(gpu, layers, camera, wireframe, &view, format, width, height)
        .map_err(js_error)?;
    gpu.queue.present(frame);
    gpu.take_errors().map_err(js_error)
}

impl Stylizer {
    /// Preview `id` and the renderer (there is one once any preview was attached).
    fn preview(&mut self, id: u32) -> Result<(&mut Slot, &mut PreviewRenderer), JsError> {
        match (self.previews.get_mut(id as usize), &mut self.renderer) {
            (Some(Some(slot)), Some(renderer)) => Ok((slot, renderer)),
            _ => Err(js_error(format!("no preview canvas {id} (attach one first)"))),
        }
    }
}

/// (Re)configures `canvas`'s surface at `size` (or the canvas's current size). Zero sizes (a
/// hidden canvas) and sizes over the device limit are clamped: configuring them would panic.
fn configure(gpu: &Gpu, slot: &mut Canvas, size: Option<(u32, u32)>) {
    let max = gpu.device.limits().max_texture_dimension_2d;
    let (w, h) = size.unwrap_or((slot.canvas.width(), slot.canvas.height()));
    let (w, h) = (w.clamp(1, max), h.clamp(1, max));
    slot.canvas.set_width(w);
    slot.canvas.set_height(h);
    slot.config.width = w;
    slot.config.height = h;
    slot.surface.configure(&gpu.device, &slot.config);
}

/// Picks the model among dropped files: the only .glb/.gltf, or the shallowest (then first by
/// name) of several, with a warning naming the choice.
fn pick_main(paths: &[String]) -> Result<(String, Vec<String>), JsError> {
    let mut models: Vec<&String> = paths
        .iter()
        .filter(|p| {
            let lower = p.to_ascii_lowercase();
            lower.ends_with(".glb") || lower.ends_with(".gltf")
        })
        .collect();
    models.sort_by_key(|p| (p.matches('/').count(), p.to_ascii_lowercase()));
    match models.as_slice() {
        [] => {
            let listed = paths.iter().take(5).cloned().collect::<Vec<_>>().join(", ");
            let file = paths.first().cloned().unwrap_or_else(|| "(no files)".into());
            Err(js_error(format!(
                "{file}: no .glb or .gltf among the {} file(s) given ({listed})",
                paths.len()
            )))
        }
        [only] => Ok(((*only).clone(), Vec::new())),
        [first, rest @ ..] => Ok((
            (*first).clone(),
            vec![format!(
                "{} models among the files; loaded {first} (drop one model at a time)",
                rest.len() + 1
            )],
        )),
    }
}

fn to_js(value: &serde_json::Value) -> Result<JsValue, JsError> {
    js_sys::JSON::parse(&value.to_string()).map_err(|_| js_error("could not pass the model summary to JS"))
}
