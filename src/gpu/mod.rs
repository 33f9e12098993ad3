//! GPU context, buffers, the compute pipeline cache and the dispatch helper.
//!
//! Only this module (and `web.rs`) acquires adapters and devices; every other stage receives a
//! `&Gpu` and records its work through `Gpu::dispatch`. Limits requested are WebGPU's defaults,
//! so what passes natively on lavapipe also fits a browser.

mod kernel;
pub mod layout;

pub use kernel::Kernel;

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use wgpu::util::DeviceExt;

/// Errors of the GPU layer. `NoAdapter` maps to exit status 3 in the CLI.
#[derive(Debug, Clone, PartialEq)]
pub enum GpuError {
    NoAdapter(String),
    Device(String),
    /// A limit the input would exceed (names the limit and the size asked for).
    Limit(String),
    /// Validation or out-of-memory errors reported by wgpu, or a lost device.
    Failed(String),
    /// The caller asked long work to stop (a Cancel button).
    Cancelled,
}

impl std::fmt::Display for GpuError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            GpuError::NoAdapter(m) => write!(f, "no usable GPU adapter: {m}"),
            GpuError::Device(m) => write!(f, "could not create a GPU device: {m}"),
            GpuError::Limit(m) => write!(f, "over a GPU limit: {m}"),
            GpuError::Failed(m) => write!(f, "GPU failure: {m}"),
            GpuError::Cancelled => write!(f, "cancelled"),
        }
    }
}

impl std::error::Error for GpuError {}

/// Optional capabilities the kernels may choose variants by (never by adapter name).
#[derive(Clone, Copy, Debug, Default)]
pub struct Caps {
    pub subgroups: bool,
    pub shader_f16: bool,
    pub timestamps: bool,
}

pub struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub caps: Caps,
    pipelines: Mutex<HashMap<(&'static str, &'static str), Arc<wgpu::ComputePipeline>>>,
    /// By kernel name: one module per kernel, parsed once per device.
    modules: Mutex<HashMap<&'static str, Arc<wgpu::ShaderModule>>>,
    errors: Arc<Mutex<Vec<String>>>,
    /// Set once by the device-lost callback; a lost device never comes back.
    lost: Arc<Mutex<Option<String>>>,
    /// While on (`profile_start`), every dispatch writes timestamps around its pass.
    profile: Mutex<Option<PassProfile>>,
    /// Set by `request_cancel` (the page's Cancel): long work checks it between its GPU round
    /// trips (`check_cancel`), so a cancel need not wait for a whole step.
    cancel: std::sync::atomic::AtomicBool,
}

/// Timestamps around each pass recorded while profiling: two queries per pass, in order.
struct PassProfile {
    queries: wgpu::QuerySet,
    entries: Vec<&'static str>,
}

/// Passes one profile holds; later passes run untimed.
const PROFILE_PASSES: u32 = 1024;

impl Gpu {
    /// Picks an adapter (high performance first; lavapipe is accepted) and creates a device with
    /// WebGPU's default limits and the optional features the adapter has.
    pub async fn new() -> Result<Gpu, GpuError> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = instance
            .request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::HighPerformance,
                force_fallback_adapter: false,
                compatible_surface: None,
                apply_limit_buckets: false,
            })
            .await
            .map_err(|e| GpuError::NoAdapter(no_adapter_hint(&e.to_string())))?;
        Self::from_adapter(&adapter).await
    }

    /// Native convenience: blocks on `new`.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn new_blocking() -> Result<Gpu, GpuError> {
        pollster::block_on(Self::new())
    }

    pub async fn from_adapter(adapter: &wgpu::Adapter) -> Result<Gpu, GpuError> {
        let available = adapter.features();
        let wanted = wgpu::Features::SUBGROUP | wgpu::Features::SHADER_F16 | wgpu::Features::TIMESTAMP_QUERY;
        let features = available & wanted;
        let caps = Caps {
            subgroups: features.contains(wgpu::Features::SUBGROUP),
            shader_f16: features.contains(wgpu::Features::SHADER_F16),
            timestamps: features.contains(wgpu::Features::TIMESTAMP_QUERY),
        };
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("stylenet"),
                required_features: features,
                required_limits: wgpu::Limits::default(),
                experimental_features: wgpu::ExperimentalFeatures::disabled(),
                memory_hints: wgpu::MemoryHints::Performance,
                trace: wgpu::Trace::Off,
            })
            .await
            .map_err(|e| GpuError::Device(e.to_string()))?;
        let errors = Arc::new(Mutex::new(Vec::new()));
        let sink = errors.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut v) = sink.lock() {
                v.push(e.to_string());
            }
        }));
        let lost = Arc::new(Mutex::new(None));
        let (sink, lost_sink) = (errors.clone(), lost.clone());
        device.set_device_lost_callback(move |reason, msg| {
            let text = format!("the GPU device was lost ({reason:?}): {msg}");
            if let Ok(mut v) = sink.lock() {
                v.push(text.clone());
            }
            if let Ok(mut l) = lost_sink.lock() {
                *l = Some(text);
            }
        });
        Ok(Gpu {
            device,
            queue,
            info: adapter.get_info(),
            caps,
            pipelines: Mutex::new(HashMap::new()),
            modules: Mutex::new(HashMap::new()),
            errors,
            lost,
            profile: Mutex::new(None),
            cancel: std::sync::atomic::AtomicBool::new(false),
        })
    }

    /// One line naming the adapter, for logs and `--json` output.
    pub fn describe(&self) -> String {
        // In the browser the adapter info can be empty: say what is known.
        let name = if self.info.name.is_empty() {
            "unnamed adapter"
        } else {
            &self.info.name
        };
        match self.info.backend {
            wgpu::Backend::BrowserWebGpu => format!("WebGPU ({name})"),
            b if self.info.driver_info.is_empty() => format!("{name} ({b:?})"),
            b => format!("{name} ({b:?}, {})", self.info.driver_info),
        }
    }

    /// Asks the work in progress on this device to stop at its next `check_cancel`; it stays
    /// asked until `clear_cancel` (which a caller does before starting new work).
    pub fn request_cancel(&self) {
        self.cancel.store(true, std::sync::atomic::Ordering::Relaxed);
    }

    pub fn clear_cancel(&self) {
        self.cancel.store(false, std::sync::atomic::Ordering::Relaxed);
    }

    /// `GpuError::Cancelled` once `request_cancel` was called.
    pub fn check_cancel(&self) -> Result<(), GpuError> {
        if self.cancel.load(std::sync::atomic::Ordering::Relaxed) {
            Err(GpuError::Cancelled)
        } else {
            Ok(())
        }
    }

    /// Why the device was lost, once it is.
    pub fn lost(&self) -> Option<String> {
        self.lost.lock().ok().and_then(|l| l.clone())
    }

    /// Returns and clears the errors wgpu reported outside any error scope. Tests fail on any.
    pub fn take_errors(&self) -> Result<(), GpuError> {
        let mut v = self
            .errors
            .lock()
            .map_err(|_| GpuError::Failed("error sink poisoned".into()))?;
        if v.is_empty() {
            Ok(())
        } else {
            Err(GpuError::Failed(std::mem::take(&mut *v).join("; ")))
        }
    }

    /// The compute pipeline for `entry` in `kernel`, compiled once per device.
    pub fn pipeline(&self, kernel: &Kernel, entry: &'static str) -> Arc<wgpu::ComputePipeline> {
        let mut pipelines = self.pipelines.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(p) = pipelines.get(&(kernel.name, entry)) {
            return p.clone();
        }
        let module = {
            let mut modules = self.modules.lock().unwrap_or_else(|p| p.into_inner());
            modules
                .entry(kernel.name)
                .or_insert_with(|| {
                    Arc::new(self.device.create_shader_module(wgpu::ShaderModuleDescriptor {
                        label: Some(kernel.name),
                        source: wgpu::ShaderSource::Wgsl(kernel.source.into()),
                    }))
                })
                .clone()
        };
        let pipeline = Arc::new(
            self.device
                .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                    label: Some(entry),
                    layout: None,
                    module: &module,
                    entry_point: Some(entry),
                    compilation_options: Default::default(),
                    cache: None,
                }),
        );
        pipelines.insert((kernel.name, entry), pipeline.clone());
        pipeline
    }

    /// Records one dispatch of `entry` with `bindings` bound in order to @group(0) @binding(0..).
    /// `invocations` is the number of threads wanted along x; it is split over a 2D grid when it
    /// exceeds 65,535 workgroups, so kernels index with `linear_id(gid, nwg)` (see kernels).
    pub fn dispatch(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        kernel: &Kernel,
        entry: &'static str,
        bindings: &[&wgpu::Buffer],
        invocations: u32,
    ) {
        let numbered: Vec<(u32, &wgpu::Buffer)> =
            bindings.iter().enumerate().map(|(i, &b)| (i as u32, b)).collect();
        self.dispatch_numbered(encoder, kernel, entry, &numbered, invocations);
    }

    /// As `dispatch`, for an entry that uses only some of its file's bindings: each buffer is
    /// bound to the @binding number paired with it.
    pub fn dispatch_numbered(
        &self,
        encoder: &mut wgpu::CommandEncoder,
        kernel: &Kernel,
        entry: &'static str,
        bindings: &[(u32, &wgpu::Buffer)],
        invocations: u32,
    ) {
        let pipeline = self.pipeline(kernel, entry);
        let layout = pipeline.get_bind_group_layout(0);
        let entries: Vec<wgpu::BindGroupEntry> = bindings
            .iter()
            .map(|&(i, b)| wgpu::BindGroupEntry {
                binding: i,
                resource: b.as_entire_binding(),
            })
            .collect();
        let bind_group = self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(entry),
            layout: &layout,
            entries: &entries,
        });
        let [x, y] = grid_2d(invocations.div_ceil(kernel.workgroup_size));
        let mut profile = self.profile.lock().unwrap_or_else(|p| p.into_inner());
        let timestamp_writes = profile.as_mut().and_then(|p| {
            let k = p.entries.len() as u32;
            (k < PROFILE_PASSES).then(|| {
                p.entries.push(entry);
                wgpu::ComputePassTimestampWrites {
                    query_set: &p.queries,
                    beginning_of_pass_write_index: Some(2 * k),
                    end_of_pass_write_index: Some(2 * k + 1),
                }
            })
        });
        let mut pass = encoder.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some(entry),
            timestamp_writes,
        });
        pass.set_pipeline(&pipeline);
        pass.set_bind_group(0, &bind_group, &[]);
        pass.dispatch_workgroups(x, y, 1);
    }

    pub fn encoder(&self) -> wgpu::CommandEncoder {
        self.device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None })
    }

    pub fn submit(&self, encoder: wgpu::CommandEncoder) {
        self.queue.submit(Some(encoder.finish()));
    }

    /// Checks a buffer size against the device's limits before allocating, so oversized input
    /// becomes a message instead of a validation error.
    pub fn check_storage_size(&self, what: &str, bytes: u64) -> Result<(), GpuError> {
        let limits = self.device.limits();
        let max = (limits.max_storage_buffer_binding_size as u64).min(limits.max_buffer_size);
        if bytes > max {
            return Err(GpuError::Limit(format!(
                "{what} needs {:.1} MiB, over the {:.0} MiB storage binding limit",
                bytes as f64 / 1048576.0,
                max as f64 / 1048576.0
            )));
        }
        Ok(())
    }

    /// A storage buffer holding `data` (never empty: a zero-length binding is invalid, so an
    /// empty slice gets one zeroed element's worth of bytes).
    pub fn storage<T: bytemuck::Pod>(&self, label: &str, data: &[T]) -> Result<wgpu::Buffer, GpuError> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        self.check_storage_size(label, bytes.len() as u64)?;
        let padded;
        let contents = if bytes.len() < 4 {
            padded = [0u8; 4];
            &padded[..]
        } else {
            bytes
        };
        Ok(self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
        }))
    }

    /// A zero-filled storage buffer of `bytes` bytes, readable back.
    pub fn storage_zeroed(&self, label: &str, bytes: u64) -> Result<wgpu::Buffer, GpuError> {
        self.check_storage_size(label, bytes)?;
        Ok(self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: bytes.max(4).next_multiple_of(4),
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        }))
    }

    /// A uniform buffer holding one params struct.
    pub fn uniform<T: bytemuck::Pod>(&self, label: &str, value: &T) -> wgpu::Buffer {
        self.device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: bytemuck::bytes_of(value),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        })
    }

    /// Waits until the GPU has finished everything submitted so far (natively by polling, in
    /// the browser by awaiting the queue), then reports the errors it raised.
    pub async fn finish(&self) -> Result<(), GpuError> {
        let (tx, rx) = futures_channel::oneshot::channel();
        self.queue.on_submitted_work_done(move || {
            let _ = tx.send(());
        });
        #[cfg(not(target_arch = "wasm32"))]
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: None,
                timeout: None,
            })
            .map_err(|e| GpuError::Failed(e.to_string()))?;
        rx.await
            .map_err(|_| GpuError::Failed("the GPU queue was dropped before the work finished".into()))?;
        self.take_errors()
    }

    /// Copies `buffer` back to the CPU. Await it in the browser; natively it polls until done.
    pub async fn read<T: bytemuck::Pod>(&self, buffer: &wgpu::Buffer) -> Result<Vec<T>, GpuError> {
        let size = buffer.size();
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = self.encoder();
        encoder.copy_buffer_to_buffer(buffer, 0, &staging, 0, size);
        self.submit(encoder);
        let (tx, rx) = futures_channel::oneshot::channel();
        staging.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        #[cfg(not(target_arch = "wasm32"))]
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: None,
                timeout: None,
            })
            .map_err(|e| GpuError::Failed(e.to_string()))?;
        rx.await
            .map_err(|_| GpuError::Failed("readback dropped".into()))?
            .map_err(|e| GpuError::Failed(format!("readback failed: {e}")))?;
        let data = staging
            .slice(..)
            .get_mapped_range()
            .map_err(|e| GpuError::Failed(format!("readback map failed: {e}")))?;
        let elems = data.len() / std::mem::size_of::<T>();
        let out = bytemuck::cast_slice::<u8, T>(&data[..elems * std::mem::size_of::<T>()]).to_vec();
        drop(data);
        staging.unmap();
        self.take_errors()?;
        Ok(out)
    }

    /// Starts timing every pass dispatched from now on (the first `PROFILE_PASSES`), until
    /// `profile_finish`. `false` when the device has no timestamp queries.
    pub fn profile_start(&self) -> bool {
        if !self.caps.timestamps {
            return false;
        }
        let queries = self.device.create_query_set(&wgpu::QuerySetDescriptor {
            label: Some("pass profile"),
            ty: wgpu::QueryType::Timestamp,
            count: 2 * PROFILE_PASSES,
        });
        *self.profile.lock().unwrap_or_else(|p| p.into_inner()) = Some(PassProfile {
            queries,
            entries: Vec::new(),
        });
        true
    }

    /// Stops profiling and returns each timed pass's entry and milliseconds, in dispatch
    /// order. Call after the profiled work was submitted.
    pub async fn profile_finish(&self) -> Result<Vec<(&'static str, f64)>, GpuError> {
        let Some(p) = self.profile.lock().unwrap_or_else(|p| p.into_inner()).take() else {
            return Ok(Vec::new());
        };
        if p.entries.is_empty() {
            return Ok(Vec::new());
        }
        let n = 2 * p.entries.len() as u32;
        let resolved = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("pass profile"),
            size: n as u64 * 8,
            usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let mut encoder = self.encoder();
        encoder.resolve_query_set(&p.queries, 0..n, &resolved, 0);
        self.submit(encoder);
        let ticks: Vec<u64> = self.read(&resolved).await?;
        let ms_per_tick = self.queue.get_timestamp_period() as f64 * 1e-6;
        Ok(p.entries
            .iter()
            .zip(ticks.chunks_exact(2))
            .map(|(&e, t)| (e, t[1].wrapping_sub(t[0]) as f64 * ms_per_tick))
            .collect())
    }

    /// Native convenience: blocks on `read`.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn read_blocking<T: bytemuck::Pod>(&self, buffer: &wgpu::Buffer) -> Result<Vec<T>, GpuError> {
        pollster::block_on(self.read(buffer))
    }
}

/// Lets the browser run its event loop (paint, input) between steps of long work: a
/// macrotask (setTimeout 0), since resolving a promise only queues a microtask and the page
/// would never repaint. Natively there is nothing to yield to.
pub async fn yield_now() {
    #[cfg(target_arch = "wasm32")]
    {
        let promise = js_sys::Promise::new(&mut |resolve, _reject| {
            let global = js_sys::global();
            // setTimeout exists on Window and WorkerGlobalScope alike; call it reflectively.
            if let Ok(set_timeout) = js_sys::Reflect::get(&global, &"setTimeout".into()) {
                if let Ok(f) = wasm_bindgen::JsCast::dyn_into::<js_sys::Function>(set_timeout) {
                    let _ = f.call2(&global, &resolve, &0.into());
                    return;
                }
            }
            let _ = resolve.call0(&wasm_bindgen::JsValue::UNDEFINED);
        });
        let _ = wasm_bindgen_futures::JsFuture::from(promise).await;
    }
}

/// Milliseconds on a monotonic clock from an arbitrary start, for benchmarks: `performance.now()`
/// in the browser (window or worker), `Instant` natively.
pub fn now_ms() -> f64 {
    #[cfg(target_arch = "wasm32")]
    {
        use wasm_bindgen::JsCast;
        let global = js_sys::global();
        let now = js_sys::Reflect::get(&global, &"performance".into())
            .ok()
            .and_then(|perf| {
                let f = js_sys::Reflect::get(&perf, &"now".into()).ok()?;
                f.dyn_into::<js_sys::Function>().ok()?.call0(&perf).ok()?.as_f64()
            });
        now.unwrap_or_else(js_sys::Date::now)
    }
    #[cfg(not(target_arch = "wasm32"))]
    {
        static START: std::sync::OnceLock<std::time::Instant> = std::sync::OnceLock::new();
        START.get_or_init(std::time::Instant::now).elapsed().as_secs_f64() * 1e3
    }
}

/// Splits a workgroup count over x and y so neither exceeds WebGPU's 65,535 per dimension.
pub fn grid_2d(groups: u32) -> [u32; 2] {
    const MAX: u32 = 65_535;
    if groups <= MAX {
        [groups.max(1), 1]
    } else {
        let y = groups.div_ceil(MAX);
        [groups.div_ceil(y), y]
    }
}

fn no_adapter_hint(err: &str) -> String {
    #[cfg(not(target_arch = "wasm32"))]
    {
        format!("{err}. On Debian/Ubuntu without a GPU install Mesa lavapipe: apt-get install -y mesa-vulkan-drivers libvulkan1")
    }
    #[cfg(target_arch = "wasm32")]
    {
        format!("{err}. This browser has no WebGPU: use a recent Chrome, Edge or Firefox with WebGPU enabled")
    }
}
