//! The thin wasm-bindgen layer: the page's entry points. Every export returns a Result that
//! becomes a JS Error; nothing panics across the boundary.
//!
//! Owns the browser-side objects (canvases, surfaces) and the one `Gpu`; all work is delegated
//! to `io` (loading, export) and `render::preview` (drawing). A failed load leaves the slot's
//! previous model in place, so the page loses nothing it had.

use js_sys::{Array, Uint8Array};
use wasm_bindgen::prelude::*;
use web_sys::HtmlCanvasElement;

use crate::gpu::{Gpu, GpuError};
use crate::io::{self, FileSet};
use crate::mesh::Mesh;
use crate::render::preview::{GpuMesh, OrbitCamera, PreviewRenderer, DEFAULT_SAMPLES};

fn js_error(message: impl std::fmt::Display) -> JsError {
    JsError::new(&message.to_string())
}

/// A loaded model as a slot holds it: the CPU mesh (for export and, later, stylization), its
/// upload for drawing, and the summary the page shows.
struct Model {
    mesh: Mesh,
    gpu_mesh: GpuMesh,
    info: serde_json::Value,
}

/// One preview: a canvas, its configured surface and the model it shows.
struct Slot {
    canvas: HtmlCanvasElement,
    surface: wgpu::Surface<'static>,
    config: wgpu::SurfaceConfiguration,
    model: Option<Model>,
}

#[wasm_bindgen]
pub struct Viewer {
    gpu: Gpu,
    renderer: PreviewRenderer,
    /// [source, target]
    slots: [Slot; 2],
}

fn slot_index(slot: &str) -> Result<usize, JsError> {
    match slot {
        "source" => Ok(0),
        "target" => Ok(1),
        other => Err(js_error(format!(
            "unknown slot '{other}': use \"source\" or \"target\""
        ))),
    }
}

#[wasm_bindgen]
impl Viewer {
    /// Creates the GPU device and one surface per canvas. (A static async factory, since
    /// wasm-bindgen constructors cannot be async: `await Viewer.create(src, tgt)`.)
    pub async fn create(source: HtmlCanvasElement, target: HtmlCanvasElement) -> Result<Viewer, JsError> {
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
            let caps = surface.get_capabilities(&adapter);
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
            let mut slot = Slot {
                canvas,
                surface,
                config,
                model: None,
            };
            configure(&gpu, &mut slot, None);
            Ok::<Slot, JsError>(slot)
        };
        let slots = [
            make_slot(source, source_surface)?,
            make_slot(target, target_surface)?,
        ];
        gpu.take_errors().map_err(js_error)?;
        Ok(Viewer { gpu, renderer, slots })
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

    /// Shows the built-in demo pair in both previews. Returns [source info, target info].
    pub fn load_demo(&mut self) -> Result<JsValue, JsError> {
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
        Ok(infos.into())
    }

    /// Loads a model into `slot` from the files of one drop or pick: `names` are their relative
    /// paths, `bytes` their contents (Uint8Array), in the same order. The main .glb/.gltf is
    /// picked among them; the rest resolve its external URIs. Returns the model's summary
    /// (file, triangles, vertices, warnings). On failure the slot keeps its previous model.
    pub fn load(&mut self, slot: &str, names: Array, bytes: Array) -> Result<JsValue, JsError> {
        let index = slot_index(slot)?;
        if names.length() != bytes.length() {
            return Err(js_error(format!(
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
                .ok_or_else(|| js_error("a file name is not a string"))?;
            let data = data
                .dyn_into::<Uint8Array>()
                .map_err(|_| js_error(format!("{name}: contents are not a Uint8Array")))?;
            files.insert(&name, data.to_vec());
            paths.push(name);
        }
        let (main, mut warnings) = pick_main(&paths)?;
        let loaded = io::load(&files, &main).map_err(js_error)?;
        warnings.extend(loaded.warnings);
        let info = serde_json::to_value(&loaded.info).unwrap_or(serde_json::Value::Null);
        let model = self.model(loaded.mesh, &main, info, warnings)?;
        let summary = to_js(&model.info)?;
        self.slots[index].model = Some(model);
        Ok(summary)
    }

    /// Draws `slot`'s model. `yaw`, `pitch` in radians; `zoom` a distance factor (1 frames the
    /// model); `pan_x`, `pan_y` in bounding radii.
    pub fn draw(
        &mut self,
        slot: &str,
        yaw: f32,
        pitch: f32,
        zoom: f32,
        pan_x: f32,
        pan_y: f32,
    ) -> Result<(), JsError> {
        let index = slot_index(slot)?;
        let camera = OrbitCamera {
            yaw,
            pitch,
            zoom,
            pan: [pan_x, pan_y],
        };
        let slot = &mut self.slots[index];
        let Some(model) = &slot.model else {
            return Ok(());
        };
        let frame = match slot.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(frame) | wgpu::CurrentSurfaceTexture::Suboptimal(frame) => {
                frame
            }
            // The next draw (after a resize or a visible frame) tries again.
            wgpu::CurrentSurfaceTexture::Timeout | wgpu::CurrentSurfaceTexture::Occluded => return Ok(()),
            wgpu::CurrentSurfaceTexture::Outdated | wgpu::CurrentSurfaceTexture::Lost => {
                configure(&self.gpu, slot, None);
                return Ok(());
            }
            wgpu::CurrentSurfaceTexture::Validation => {
                return Err(js_error(
                    self.gpu
                        .take_errors()
                        .err()
                        .map(|e| e.to_string())
                        .unwrap_or_else(|| "the canvas refused a frame".into()),
                ))
            }
        };
        let view = frame.texture.create_view(&Default::default());
        let (format, width, height) = (slot.config.format, slot.config.width, slot.config.height);
        self.renderer
            .draw(&self.gpu, &model.gpu_mesh, &camera, &view, format, width, height)
            .map_err(js_error)?;
        self.gpu.queue.present(frame);
        self.gpu.take_errors().map_err(js_error)
    }

    /// Sets `slot`'s canvas to `width` x `height` device pixels (clamped to what the device can
    /// draw) and reconfigures its surface.
    pub fn resize(&mut self, slot: &str, width: u32, height: u32) -> Result<(), JsError> {
        let index = slot_index(slot)?;
        configure(&self.gpu, &mut self.slots[index], Some((width, height)));
        self.gpu.take_errors().map_err(js_error)
    }

    /// The source model re-exported as a self-contained GLB.
    pub fn export_source_glb(&self) -> Result<Uint8Array, JsError> {
        let model = self.slots[0]
            .model
            .as_ref()
            .ok_or_else(|| js_error("no source model loaded"))?;
        let bytes = io::export_glb(&model.mesh).map_err(|e| js_error(format!("export failed: {e}")))?;
        Ok(Uint8Array::from(&bytes[..]))
    }

    /// The summary of `slot`'s model (null when none).
    pub fn info(&self, slot: &str) -> Result<JsValue, JsError> {
        match &self.slots[slot_index(slot)?].model {
            Some(model) => to_js(&model.info),
            None => Ok(JsValue::NULL),
        }
    }
}

impl Viewer {
    /// Uploads `mesh` and builds its summary; a GPU limit it exceeds is an error naming the file.
    fn model(
        &self,
        mesh: Mesh,
        file: &str,
        details: serde_json::Value,
        mut warnings: Vec<String>,
    ) -> Result<Model, JsError> {
        let gpu_mesh = self
            .renderer
            .upload(&self.gpu, &mesh)
            .map_err(|e| js_error(format!("{file}: {e}")))?;
        self.gpu
            .take_errors()
            .map_err(|e| js_error(format!("{file}: {e}")))?;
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
        Ok(Model { mesh, gpu_mesh, info })
    }
}

/// (Re)configures `slot`'s surface at `size` (or its canvas's current size). Zero sizes (a
/// hidden canvas) and sizes over the device limit are clamped: configuring them would panic.
fn configure(gpu: &Gpu, slot: &mut Slot, size: Option<(u32, u32)>) {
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
