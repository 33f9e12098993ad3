// StyleNet's embedding API: one ES module, no globals; canvases only if you ask for previews.
//
//   import { stylize, createPreview } from './web/stylenet.js';
//   const glb = await stylize({ source, target, options: { steps: 100 }, onProgress, signal });
//   const preview = createPreview(canvas);   // optional: draws a model into a canvas
//   await preview.show(glb); preview.draw({ yaw: 0.6, pitch: 0.35, zoom: 1, panX: 0, panY: 0 });
//
// Runs two stages one after the other: geometry (fit mode: the source is reshaped towards the
// target's parts) and texture (the source's texture restyled after the target's by the style
// network, whose weights, about 10 MB, are fetched once from `weights`, by default the
// weights/ folder beside web/). Needs WebGPU and, under a Content Security Policy,
// `script-src 'self' 'wasm-unsafe-eval'` (compiling the module) and `connect-src 'self'`
// (fetching stylenet_bg.wasm and the weights). Everything it loads is found relative to this
// file (import.meta.url), so it works from any static host and any page path.

const PKG = new URL('./pkg/stylenet.js', import.meta.url).href;
const DEFAULT_WEIGHTS = new URL('../weights/', import.meta.url).href;

// One wasm instance and one GPU device for every call, made on first use. A crash (a trap
// leaves the instance unusable) or a lost device drops them, and the next call makes new ones.
let engine = null;
// The Stylizer `engine` resolved to (null until it has), so a preview can tell whether the
// instance that failed it is still the current one.
let engineStylizer = null;
let generation = 0;
// Calls run one at a time: they share the device and the Stylizer's loaded models.
let chain = Promise.resolve();

function getEngine() {
  if (!engine) {
    const started = generation;
    engine = (async () => {
      if (!globalThis.navigator?.gpu) {
        throw new Error(
          'WebGPU is not available in this browser: use a recent Chrome, Edge or Safari, or Firefox with ' +
            'WebGPU enabled (and a secure context: https or localhost)',
        );
      }
      // A fresh URL is a fresh module instance (the old one may have trapped).
      const mod = await import(generation === 0 ? PKG : `${PKG}?instance=${generation}`);
      await mod.default();
      const stylizer = await mod.Stylizer.create();
      if (generation === started) engineStylizer = stylizer;
      return stylizer;
    })();
    // A failed start is not cached: the next call tries again.
    engine.catch(() => {
      engine = null;
    });
  }
  return engine;
}

function dropEngine() {
  engine = null;
  engineStylizer = null;
  generation += 1;
}

const abortError = (signal) => signal.reason ?? new DOMException('stylize aborted', 'AbortError');

// One model's files as [{ name, bytes }]: a Uint8Array or ArrayBuffer (a .glb), a File or Blob
// (a .glb or a self-contained .gltf), or an array (or FileList) of Files making up one .gltf
// with its buffers and images, named by their relative paths.
async function modelFiles(input, what) {
  const bytesOf = async (blob) => new Uint8Array(await blob.arrayBuffer());
  if (input instanceof Uint8Array) return [{ name: `${what}.glb`, bytes: input }];
  if (input instanceof ArrayBuffer) return [{ name: `${what}.glb`, bytes: new Uint8Array(input) }];
  if (input instanceof Blob) {
    // A Blob has no name; a File's name says whether it is .glb or .gltf.
    return [{ name: input.name || `${what}.glb`, bytes: await bytesOf(input) }];
  }
  const list = typeof FileList !== 'undefined' && input instanceof FileList ? [...input] : input;
  if (Array.isArray(list) && list.length > 0 && list.every((f) => f instanceof Blob)) {
    return Promise.all(
      list.map(async (f, i) => ({ name: f.webkitRelativePath || f.name || `${what}-${i}`, bytes: await bytesOf(f) })),
    );
  }
  throw new TypeError(`${what}: expected a File, Blob, Uint8Array or ArrayBuffer, or an array of Files`);
}

/**
 * Reshapes `source` towards `target` and resolves to the result as GLB bytes.
 * @param {object} args
 * @param {File|Blob|Uint8Array|ArrayBuffer|File[]|FileList} args.source the model to restyle
 * @param {File|Blob|Uint8Array|ArrayBuffer|File[]|FileList} args.target the model whose style to take
 * @param {{parts?: number, steps?: number, points?: number, seed?: number, geometry?: boolean,
 *   texture?: boolean, size?: number, finetune_steps?: number, geometry_strength?: number,
 *   texture_strength?: number}}
 *   [args.options] geometry_strength: 0 keeps the source's shape, 1 (default) the fit, up to 1.5
 *   exaggerates it; texture_strength: 0 keeps (about) the source's own texture, 1 (default) the
 *   full restyle (the style code blended from the source's own to the target's); parts 1..16
 *   (default 8), steps (40: the direct solve's iterations, the rest refining on the GPU loss), points (2048), seed (1), geometry (true), texture (true), size:
 *   the texture stage's working size (512), finetune_steps: joint fine-tuning of the texture
 *   through renders of the result (10, over 4 views of 128^2; 0 turns it off)
 * @param {(p: {step: number, steps: number, loss: number, phase: string, stage?: string,
 *   detail?: string, terms?: Object<string, number>, elapsed: number, phaseElapsed: number,
 *   remaining: number|null}) => void} [args.onProgress]
 *   after each unit of work: each part of the work before a stage's steps (phase "preparation",
 *   `stage` the stage it prepares: "geometry", "texture" or "finetune", `detail` what it does,
 *   step of steps parts, loss NaN), each geometry step (phase "geometry"), each restyled image
 *   (phase "texture", loss NaN) and each fine-tuning step judged (phase "finetune", from step 0
 *   = the feed-forward texture; `terms` the objective's named terms, e.g. content, style,
 *   colour, fit). Every call also has `elapsed` (ms since this call's turn came, engine start
 *   and the weights' fetch included), `phaseElapsed` (ms since its phase began) and `remaining`
 *   (an estimate of the ms left in this phase from its pace so far; null before a first unit is
 *   done). Phases may gain kinds later: treat an unknown `phase` as progress without steps.
 * @param {string|URL} [args.weights] the folder serving style_predict.safetensors and
 *   style_transform.safetensors (default: weights/ beside web/)
 * @param {AbortSignal} [args.signal] aborting stops the run after its current step and rejects
 *   with the signal's reason (an AbortError DOMException unless given another)
 * @returns {Promise<Uint8Array>} a self-contained GLB; a failed stylize rejects with an Error
 *   whose `kind` says whose fault it is: "input" (a model no stage can use), "usage" (options
 *   out of range) or "gpu" (the device failed or was lost); so do loads ("input" for the files)
 */
export async function stylize({ source, target, textureTarget, options = {}, onProgress, signal, weights } = {}) {
  if (textureTarget !== undefined) {
    throw new TypeError("textureTarget is not supported yet: the texture style comes from the target's texture");
  }
  if (source === undefined || target === undefined) throw new TypeError('stylize needs both source and target');
  signal?.throwIfAborted();
  const [sourceFiles, targetFiles] = await Promise.all([modelFiles(source, 'source'), modelFiles(target, 'target')]);
  const optionsJson = JSON.stringify(options ?? {});
  const weightsUrl = options?.texture === false ? null : new URL(weights ?? DEFAULT_WEIGHTS, location.href).href;
  const job = chain.then(() => run(sourceFiles, targetFiles, optionsJson, weightsUrl, onProgress, signal));
  chain = job.catch(() => {});
  return signal ? abortable(job, signal) : job;
}

// Rejects as soon as `signal` aborts, also while the job still waits for an earlier call (it
// then sees the aborted signal when its turn comes and does no work).
function abortable(job, signal) {
  return new Promise((resolve, reject) => {
    const onAbort = () => reject(abortError(signal));
    signal.addEventListener('abort', onAbort, { once: true });
    job.then(resolve, reject).finally(() => signal.removeEventListener('abort', onAbort));
  });
}

// The style network's two files from `base` (a folder URL), handed to the engine once.
async function loadWeights(stylizer, base) {
  if (stylizer.has_style_weights()) return;
  const fetchFile = async (name) => {
    const url = new URL(name, base.endsWith('/') ? base : `${base}/`);
    const response = await fetch(url).catch((e) => {
      throw new Error(`${url}: cannot fetch the style network (${e.message})`);
    });
    if (!response.ok) {
      throw new Error(
        `${url}: HTTP ${response.status}: the style network's weights are not served there (tools/weights.sh makes ` +
          'them; pass `weights` with their folder, or options.texture = false)',
      );
    }
    return new Uint8Array(await response.arrayBuffer());
  };
  const [predict, transform] = await Promise.all([
    fetchFile('style_predict.safetensors'),
    fetchFile('style_transform.safetensors'),
  ]);
  stylizer.set_style_weights(predict, transform);
}

// The timing fields of onProgress (see stylize): `report` as the engine gives it, with
// elapsed, phaseElapsed and remaining added. A phase begins where the report before its first
// one ended (a preparation phase per stage it prepares). Exported for the page (web/app.js).
export function progressClock(now = () => performance.now()) {
  const start = now();
  let last = start;
  let key = null;
  let phaseStart = start;
  return (report) => {
    const t = now();
    const k = report.phase === 'preparation' ? `preparation:${report.stage}` : report.phase;
    if (k !== key) {
      key = k;
      phaseStart = last;
    }
    last = t;
    // Fine-tuning judges steps 0..steps: steps + 1 units.
    const [done, total] = report.phase === 'finetune' ? [report.step + 1, report.steps + 1] : [report.step, report.steps];
    const phaseElapsed = t - phaseStart;
    let remaining = null;
    if (done >= total && total > 0) remaining = 0;
    else if (done > 0) remaining = (phaseElapsed / done) * (total - done);
    return { ...report, elapsed: t - start, phaseElapsed, remaining };
  };
}

async function run(sourceFiles, targetFiles, optionsJson, weightsUrl, onProgress, signal) {
  const clock = progressClock();
  signal?.throwIfAborted();
  const stylizer = await getEngine();
  signal?.throwIfAborted();
  if (weightsUrl) await loadWeights(stylizer, weightsUrl);
  signal?.throwIfAborted();
  const onAbort = () => stylizer.cancel();
  let onCrash = null;
  try {
    for (const [slot, files] of [
      ['source', sourceFiles],
      ['target', targetFiles],
    ]) {
      stylizer.load(
        slot,
        files.map((f) => f.name),
        files.map((f) => f.bytes),
      );
    }
    signal?.addEventListener('abort', onAbort, { once: true });
    // A panic traps inside a promise callback of the module, not in this await, so the run's
    // promise would never settle: listen for the trap while the run lasts and reject with it.
    const crashed = new Promise((_, reject) => {
      onCrash = (event) => {
        const error = event.error ?? event.reason;
        if (error instanceof WebAssembly.RuntimeError) reject(error);
      };
    });
    globalThis.addEventListener('error', onCrash);
    globalThis.addEventListener('unhandledrejection', onCrash);
    const progress = onProgress
      ? (step, steps, loss, phase, extra) => onProgress(clock({ step, steps, loss, phase, ...extra }))
      : () => {};
    return await Promise.race([stylizer.stylize(optionsJson, progress), crashed]);
  } catch (e) {
    if (e instanceof WebAssembly.RuntimeError || stylizer.device_lost?.()) dropEngine();
    if (signal?.aborted) throw abortError(signal);
    throw e;
  } finally {
    signal?.removeEventListener('abort', onAbort);
    if (onCrash) {
      globalThis.removeEventListener('error', onCrash);
      globalThis.removeEventListener('unhandledrejection', onCrash);
    }
  }
}

/**
 * A preview of one model in `canvas`, drawn on the engine's GPU device (the one stylize() uses;
 * previews work while a stylize runs). Show a model, then draw it from an orbit camera
 * (web/orbit.js describes the view). After an engine restart (a crash or a lost device) the
 * preview attaches to the new engine and shows its model again on the next call.
 * @param {HTMLCanvasElement} canvas
 * @returns {{
 *   show(model: File|Blob|Uint8Array|ArrayBuffer|File[]): Promise<{file: string, triangles: number,
 *     vertices: number, warnings: string[]}>,
 *   clear(): void,
 *   resize(width: number, height: number): void,
 *   draw(view: {yaw: number, pitch: number, zoom: number, panX: number, panY: number},
 *     options?: {wireframe?: boolean}): void,
 *   dispose(): void,
 * }} show loads a model into this preview only (not stylize's inputs) and resolves to its
 *   summary; resize sets the canvas's size in device pixels; draw does nothing until a model is
 *   shown (or once disposed)
 */
export function createPreview(canvas) {
  // { stylizer, id } on the engine it is attached to; files: what show() last loaded; size:
  // the last resize; attaching: a re-attach in flight (after an engine restart).
  let attached = null;
  let files = null;
  let size = null;
  let attaching = null;
  let disposed = false;
  const attach = async () => {
    const stylizer = await getEngine();
    if (disposed) throw new Error('this preview was disposed');
    if (attached?.stylizer !== stylizer) {
      attached = { stylizer, id: stylizer.preview_attach(canvas) };
      if (size) stylizer.preview_resize(attached.id, size[0], size[1]);
      if (files) stylizer.preview_show(attached.id, files.map((f) => f.name), files.map((f) => f.bytes));
    }
    return attached;
  };
  // A trap or a lost device: this engine is done. Drop it (unless a restart already did) and
  // detach, so the next call attaches to a new one.
  const guard = (f) => {
    const was = attached?.stylizer;
    try {
      return f();
    } catch (e) {
      if (e instanceof WebAssembly.RuntimeError || was?.device_lost?.()) {
        if (was && was === engineStylizer) dropEngine();
        attached = null;
      }
      throw e;
    }
  };
  const preview = {
    async show(model) {
      if (disposed) throw new Error('this preview was disposed');
      const shown = await modelFiles(model, 'model');
      const { stylizer, id } = await attach();
      const info = guard(() => stylizer.preview_show(id, shown.map((f) => f.name), shown.map((f) => f.bytes)));
      files = shown;
      return info;
    },
    clear() {
      files = null;
      if (attached) guard(() => attached.stylizer.preview_clear(attached.id));
    },
    resize(width, height) {
      size = [width, height];
      if (attached) guard(() => attached.stylizer.preview_resize(attached.id, width, height));
    },
    draw(view, options = {}) {
      if (disposed || !files) return;
      if (!attached) {
        // Detached by an engine restart: attach to the new engine, then draw.
        attaching ??= attach()
          .then(() => preview.draw(view, options))
          .catch(() => {})
          .finally(() => (attaching = null));
        return;
      }
      const { stylizer, id } = attached;
      const { yaw, pitch, zoom, panX, panY } = view;
      guard(() => stylizer.preview_draw(id, yaw, pitch, zoom, panX, panY, !!options.wireframe));
    },
    dispose() {
      disposed = true;
      files = null;
      try {
        attached?.stylizer.preview_detach(attached.id);
      } catch (_) {
        // A trapped instance has nothing left to free.
      }
      attached = null;
    },
  };
  return preview;
}

/**
 * Times the style network alone on this browser's GPU: the predictor at 256^2, the transformer
 * forward at each size, and with `train` the fine-tuning step's forward + backward (median of
 * `runs` after a first, compile-including run). Runs after any stylize in progress.
 * @param {{sizes?: number[], train?: boolean, runs?: number, weights?: string|URL}} [args] sizes
 *   (default [384]) divisible by 4, from 8 to 2048; runs 1 to 20 (default 3)
 * @returns {Promise<{device: string, figures: [string, number][]}>} milliseconds per figure
 */
export async function benchStyle({ sizes = [384], train = false, runs = 3, weights } = {}) {
  const weightsUrl = new URL(weights ?? DEFAULT_WEIGHTS, location.href).href;
  const job = chain.then(async () => {
    const stylizer = await getEngine();
    await loadWeights(stylizer, weightsUrl);
    return stylizer.bench_style(Uint32Array.from(sizes), train, runs);
  });
  chain = job.catch(() => {});
  return job;
}
