// The page: two drop zones, three orbit previews and the Stylize controls over the wasm Viewer
// (src/web.rs). Test hooks are data attributes on <body>: data-ready="1" once the demo pair
// drew, data-loaded-source / data-loaded-target naming the model each preview shows,
// data-demo-ms and data-load-ms-<slot> with timings; data-stylize ("running", "done",
// "cancelled", "failed"), data-stylize-step, data-loss-points, data-stylize-ms and
// data-steps-per-second for the last run; data-draws-<slot> counts each preview's draws;
// data-phases lists the phases the last run reported, data-loss-series the loss plot's series
// and their points, data-previews the live result previews (by the phase they came from);
// data-geometry-strength the strength the result shows, data-strength-applied how many re-warps
// finished. window.stylenetProgress holds the last run's progress reports.
// The module is imported dynamically so that a fresh instance can replace one that crashed.
import { DEFAULT_VIEW, attachOrbit } from './orbit.js';
import { progressClock } from './stylenet.js';

const MODULE = './pkg/stylenet.js';

// Slots the user loads, and every preview.
const SLOTS = ['source', 'target'];
const PREVIEWS = [...SLOTS, 'result'];
const statusEl = document.getElementById('status');
const downloadEl = document.getElementById('download');
const stylizeEl = document.getElementById('stylize');
const progressEl = document.getElementById('progress');
const progressTextEl = document.getElementById('progress-text');
const lossPlotEl = document.getElementById('loss-plot');
const syncEl = document.getElementById('view-sync');
const wireframeEl = document.getElementById('view-wireframe');
const compareEl = document.getElementById('view-compare');
const splitEl = document.getElementById('compare-split');
const strengthEl = document.getElementById('geometry-strength');
const strengthValueEl = document.getElementById('geometry-strength-value');
// The settings form's inputs: locked while a run uses them.
const optionEls = [...document.querySelectorAll('#controls .options input, #controls .options select')];

// A macrotask, not a microtask: only a macrotask lets the browser paint between heavy steps.
const yieldToBrowser = () => new Promise((resolve) => setTimeout(resolve, 0));

function showStatus(message, isError = false) {
  statusEl.textContent = message;
  statusEl.classList.toggle('error', isError);
}

// Bytes as the page shows them: decimal units, 3 significant digits at most.
function formatBytes(n) {
  if (n < 1000) return `${n} B`;
  if (n < 1e6) return `${(n / 1e3).toFixed(n < 1e4 ? 1 : 0)} kB`;
  return `${(n / 1e6).toFixed(n < 1e7 ? 1 : 0)} MB`;
}

// A model's summary line; `bytes` is the size of the files it came from (null: built in).
function describe(info, bytes) {
  const size = bytes === null ? 'built in' : formatBytes(bytes);
  const lines = [`${info.file}: ${info.triangles} triangles, ${info.vertices} vertices, ${size}`];
  for (const w of info.warnings ?? []) lines.push(`warning: ${w}`);
  return lines.join('\n');
}

const filesBytes = (files) => files.reduce((sum, { file }) => sum + file.size, 0);

function message(e) {
  return e instanceof Error ? e.message : String(e);
}

// Per-slot camera (web/orbit.js). With Sync cameras on, every change goes to all three.
const views = { source: { ...DEFAULT_VIEW }, target: { ...DEFAULT_VIEW }, result: { ...DEFAULT_VIEW } };
// The preview last orbited: the one the others align to when Sync is turned on.
let lastOrbited = 'source';
let viewer = null;
// The result as the Download button saves it (GLB bytes, exported when the run ends), or null.
let resultGlb = null;
// The files each slot last loaded successfully, kept in JS: a panic leaves the wasm instance
// unusable, and a lost device loses every GPU buffer, so recovery reloads from these.
const kept = { source: null, target: null };
let generation = 0;
// The stylize in progress: { id, cancelled } or null. A crash ends it from outside (see
// endRunOnCrash), so its own promise may never settle; the id tells a stale ending apart.
let run = null;
let runCount = 0;

// A trap (a Rust panic ends in `unreachable`) leaves the instance unusable.
const isCrash = (e) => e instanceof WebAssembly.RuntimeError;

// The result canvas shows the compare view (source | result at the split) when it is on.
function draw(slot) {
  const v = views[slot];
  const wireframe = wireframeEl.checked;
  if (slot === 'result' && comparing()) {
    viewer.draw_compare(v.yaw, v.pitch, v.zoom, v.panX, v.panY, wireframe, Number(splitEl.value) / 100);
  } else {
    viewer.draw(slot, v.yaw, v.pitch, v.zoom, v.panX, v.panY, wireframe);
  }
  const key = `draws${slot[0].toUpperCase()}${slot.slice(1)}`;
  document.body.dataset[key] = String(Number(document.body.dataset[key] ?? 0) + 1);
}

const comparing = () => compareEl.checked && !compareEl.disabled;

// A camera change from `slot`'s canvas: that slot only, or all of them when synced.
function setView(slot, view) {
  lastOrbited = slot;
  const slots = syncEl.checked ? PREVIEWS : [slot];
  for (const s of slots) {
    views[s] = { ...view };
    requestDraw(s);
  }
}

// Resets the camera of a slot whose model changed (every slot's when synced, so they stay one).
function resetView(slot) {
  for (const s of syncEl.checked ? PREVIEWS : [slot]) views[s] = { ...DEFAULT_VIEW };
}

// Interaction redraws at most once per frame per slot.
const pending = new Set();
function requestDraw(slot) {
  if (pending.size === 0) {
    requestAnimationFrame(() => {
      const slots = [...pending];
      pending.clear();
      for (const s of slots) {
        try {
          draw(s);
          const lost = viewer.device_lost();
          if (lost) loadFiles(null, [], lost);
        } catch (e) {
          if (isCrash(e)) loadFiles(null, [], `the stylizer crashed (${message(e)})`);
          else showStatus(`error: ${s} preview: ${message(e)}`, true);
        }
      }
    });
  }
  pending.add(slot);
}

function sizeCanvas(slot) {
  const canvas = document.getElementById(`${slot}-canvas`);
  const dpr = window.devicePixelRatio || 1;
  const width = Math.max(1, Math.round(canvas.clientWidth * dpr));
  const height = Math.max(1, Math.round(canvas.clientHeight * dpr));
  if (canvas.width !== width || canvas.height !== height) viewer.resize(slot, width, height);
}

// Files of one drop or pick: [{ path, file }], paths relative to the dropped folder's parent.
async function filesFromDrop(dataTransfer) {
  const entries = [...dataTransfer.items]
    .filter((item) => item.kind === 'file')
    .map((item) => (item.webkitGetAsEntry ? item.webkitGetAsEntry() : null));
  if (entries.some((e) => !e)) {
    return [...dataTransfer.files].map((file) => ({ path: file.name, file }));
  }
  const out = [];
  const walk = async (entry) => {
    if (entry.isFile) {
      const file = await new Promise((resolve, reject) => entry.file(resolve, reject));
      out.push({ path: entry.fullPath.replace(/^\//, ''), file });
    } else if (entry.isDirectory) {
      const reader = entry.createReader();
      // readEntries returns the folder in batches (about 100 at a time) until it returns none.
      for (;;) {
        const batch = await new Promise((resolve, reject) => reader.readEntries(resolve, reject));
        if (batch.length === 0) break;
        for (const child of batch) await walk(child);
      }
    }
  };
  for (const entry of entries) await walk(entry);
  return out;
}

function filesFromInput(input) {
  return [...input.files].map((file) => ({ path: file.webkitRelativePath || file.name, file }));
}

// Loads run one at a time, in the order the user gave them.
let queue = Promise.resolve();
function loadFiles(slot, files, recoverReason = null) {
  queue = queue.then(() => (recoverReason ? recover(recoverReason) : loadNow(slot, files)));
  return queue;
}

// An error that belongs to a drop zone: shown under it and in the status (the aria-live
// region); null clears the zone's message.
function showZoneError(slot, text) {
  const el = document.getElementById(`${slot}-error`);
  el.textContent = text ?? '';
  el.hidden = !text;
  document.getElementById(`${slot}-drop`).classList.toggle('error', !!text);
  if (text) showStatus(`error: ${text}`, true);
}

async function loadNow(slot, files) {
  if (!viewer || files.length === 0) return;
  if (run) {
    // The run fits copies of the inputs, but its result would not match the new previews.
    showZoneError(slot, 'a stylize is running: Cancel it or wait for it to finish, then load again.');
    return;
  }
  const started = performance.now();
  const label = files.length === 1 ? files[0].path : `${files.length} files`;
  showStatus(`${slot}: reading ${label}…`);
  await yieldToBrowser();
  try {
    const bytes = await Promise.all(files.map(({ file }) => file.arrayBuffer().then((b) => new Uint8Array(b))));
    showStatus(`${slot}: loading ${label}…`);
    await yieldToBrowser();
    const info = viewer.load(slot, files.map((f) => f.path), bytes);
    kept[slot] = files;
    showZoneError(slot, null);
    // The viewer dropped the result: it was made from the previous inputs.
    showResult(null);
    await yieldToBrowser();
    resetView(slot);
    for (const s of syncEl.checked ? PREVIEWS : [slot]) draw(s);
    const ms = Math.round(performance.now() - started);
    const summary = describe(info, filesBytes(files));
    document.getElementById(`${slot}-info`).textContent = summary;
    showStatus(`${slot}: ${summary}\n(loaded and drawn in ${ms} ms)`);
    document.body.dataset[`loadMs${slot === 'source' ? 'Source' : 'Target'}`] = String(ms);
    document.body.dataset[`loaded${slot === 'source' ? 'Source' : 'Target'}`] = info.file;
  } catch (e) {
    if (isCrash(e) || viewer.device_lost()) {
      await recover(isCrash(e) ? `the stylizer crashed (${message(e)})` : viewer.device_lost());
      return;
    }
    // The viewer kept the previous model; redraw it so the preview is never left blank.
    showZoneError(slot, message(e));
    try {
      draw(slot);
    } catch (_) {
      // The error above is the one to show.
    }
  }
}

function attachInputs(slot) {
  const input = document.getElementById(`${slot}-input`);
  const drop = document.getElementById(`${slot}-drop`);
  drop.addEventListener('click', () => input.click());
  input.addEventListener('change', () => {
    const files = filesFromInput(input);
    // Clearing lets the same file be chosen again after it failed or was replaced.
    input.value = '';
    loadFiles(slot, files);
  });
  drop.addEventListener('dragover', (e) => {
    e.preventDefault();
    drop.classList.add('over');
  });
  drop.addEventListener('dragleave', () => drop.classList.remove('over'));
  drop.addEventListener('drop', async (e) => {
    e.preventDefault();
    drop.classList.remove('over');
    try {
      loadFiles(slot, await filesFromDrop(e.dataTransfer));
    } catch (err) {
      showZoneError(slot, `reading the dropped files: ${message(err)}`);
    }
  });
}

// Saves the result (the button is enabled only while one exists and no run is in progress).
function download() {
  if (!resultGlb) return;
  const url = URL.createObjectURL(new Blob([resultGlb], { type: 'model/gltf-binary' }));
  const a = document.createElement('a');
  a.href = url;
  a.download = 'stylenet-result.glb';
  document.body.append(a);
  a.click();
  a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 10_000);
}

// The Download button says what it saves, and is usable only when that exists.
function updateDownload() {
  downloadEl.textContent = resultGlb ? `Download result (GLB, ${formatBytes(resultGlb.byteLength)})` : 'Download result (none yet)';
  // While a re-warp is in flight the GLB is the previous strength's: wait for the new one.
  downloadEl.disabled = !resultGlb || !!run || !!strengthJob;
}

// A new module instance and viewer on the same canvases, showing the demo pair.
async function startViewer() {
  const mod = await import(generation === 0 ? MODULE : `${MODULE}?instance=${generation}`);
  await mod.default();
  await yieldToBrowser();
  viewer = await mod.Viewer.create(
    document.getElementById('source-canvas'),
    document.getElementById('target-canvas'),
    document.getElementById('result-canvas'),
  );
  for (const slot of PREVIEWS) sizeCanvas(slot);
  // A new instance has no result.
  showResult(null);
  await yieldToBrowser();
  const infos = viewer.load_demo();
  for (const [i, slot] of SLOTS.entries()) {
    views[slot] = { ...DEFAULT_VIEW };
    draw(slot);
    document.getElementById(`${slot}-info`).textContent = describe(infos[i], null);
    document.body.dataset[`loaded${slot === 'source' ? 'Source' : 'Target'}`] = infos[i].file;
  }
}

// After a crash or a lost device: restart the module and reload what the user had loaded.
async function recover(reason) {
  generation += 1;
  if (run) endRun(run.id, 'failed');
  showStatus(`error: ${reason}. Restarting and reloading your models…`, true);
  try {
    await startViewer();
    for (const slot of SLOTS) {
      const files = kept[slot];
      if (!files) continue;
      const bytes = await Promise.all(files.map(({ file }) => file.arrayBuffer().then((b) => new Uint8Array(b))));
      const info = viewer.load(slot, files.map((f) => f.path), bytes);
      draw(slot);
      document.getElementById(`${slot}-info`).textContent = describe(info, filesBytes(files));
      document.body.dataset[`loaded${slot === 'source' ? 'Source' : 'Target'}`] = info.file;
    }
    showStatus(`error: ${reason}. The page restarted its WebAssembly module and reloaded your models.`, true);
  } catch (e) {
    showStatus(`error: ${reason}; restarting failed too (${message(e)}). Reload the page.`, true);
  }
  document.body.dataset.recoveries = String(generation);
}

// The result preview, its summary and the Download button; null hides them (no result, or a
// stale one). `glb` is the result exported, as Download saves it.
function showResult(info, glb = null) {
  resultGlb = info ? glb : null;
  document.querySelector('#result-slot .preview').classList.toggle('has-result', !!info);
  document.getElementById('result-info').textContent = info ? describeResult(info, glb.byteLength) : '';
  if (info) document.body.dataset.resultShown = '1';
  else delete document.body.dataset.resultShown;
  compareEl.disabled = !info;
  updateCompare();
  updateDownload();
  updateStrength();
}

// The geometry-strength slider works on a fit-mode result, outside a run.
function updateStrength() {
  strengthEl.disabled = !resultGlb || !!run || !viewer?.result_has_strength();
  strengthValueEl.textContent = Number(strengthEl.value).toFixed(2);
}

// Re-warps the result at the slider's strength from the fit its run kept (no refit), one at a
// time: a drag that moves on while one is in flight applies only its latest value. Once none
// is pending, the result is exported again so Download saves what the preview shows.
let strengthJob = null;
let strengthWanted = null;
function applyStrength() {
  strengthWanted = Number(strengthEl.value);
  strengthValueEl.textContent = strengthWanted.toFixed(2);
  strengthJob ??= (async () => {
    try {
      let info = null;
      while (strengthWanted !== null) {
        const s = strengthWanted;
        strengthWanted = null;
        info = (await viewer.set_result_strength(s)) ?? null;
        if (!info) return; // replaced meanwhile (a new input or run)
        document.body.dataset.geometryStrength = String(s);
        requestDraw('result');
      }
      showResult(info, viewer.export_result_glb());
      document.body.dataset.strengthApplied = String(Number(document.body.dataset.strengthApplied ?? 0) + 1);
    } catch (e) {
      if (isCrash(e)) loadFiles(null, [], `the stylizer crashed (${message(e)})`);
      else showStatus(`error: geometry strength: ${message(e)}`, true);
    } finally {
      strengthJob = null;
      updateDownload();
    }
  })();
  updateDownload();
  return strengthJob;
}

// The compare controls and overlay follow the checkbox and the split.
function updateCompare() {
  const on = comparing();
  splitEl.disabled = !on;
  const preview = document.querySelector('#result-slot .preview');
  preview.classList.toggle('comparing', on);
  preview.querySelector('.compare-line').style.left = `${splitEl.value}%`;
}

function describeResult(info, bytes) {
  const lines = [`${info.triangles} triangles, ${info.vertices} vertices, ${formatBytes(bytes)} as GLB`];
  const g = info.details?.geometry;
  if (g && typeof g === 'object') {
    const loss = Number.isFinite(g.loss_first) && Number.isFinite(g.loss_last)
      ? `, loss ${g.loss_first.toFixed(4)} → ${g.loss_last.toFixed(4)}` : '';
    lines.push(`geometry: fit mode, ${g.parts} parts, ${g.steps} steps, ${g.points} points${loss}`);
  } else {
    lines.push('geometry: kept');
  }
  const t = info.details?.texture;
  if (t && typeof t === 'object') {
    const pct = (v) => `${Math.round(100 * v)}%`;
    lines.push(
      `texture: ${t.images.length} image(s) restyled at ${t.size} px after '${t.style.name}' ` +
        `(${pct(t.style.covered)} of it covered by UV islands)`,
    );
  } else {
    lines.push(`texture: ${t ?? 'kept'}`);
  }
  const s = info.details?.geometry_strength;
  if (Number.isFinite(s) && s !== 1) lines.push(`geometry strength ${s.toFixed(2)} (re-warped from the fit)`);
  const f = info.details?.finetune;
  if (f && typeof f === 'object' && f.losses?.length) {
    const best = f.losses[f.best_step];
    lines.push(
      `fine-tuning: ${f.steps} steps over ${f.views} views of ${f.view_size} px, ` +
        `perceptual loss ${f.losses[0].toFixed(3)} → ${best.toFixed(3)}`,
    );
  }
  for (const w of info.warnings ?? []) lines.push(`warning: ${w}`);
  return lines.join('\n');
}

function readOptions() {
  const int = (id) => Number.parseInt(document.getElementById(id).value, 10);
  const checked = (id) => document.getElementById(id).checked;
  return {
    parts: int('opt-parts'),
    steps: int('opt-steps'),
    points: int('opt-points'),
    seed: int('opt-seed'),
    geometry: checked('opt-geometry'),
    texture: checked('opt-texture'),
    size: int('opt-size'),
    finetune_steps: int('opt-finetune'),
  };
}

// The style network's weights, fetched once from the served weights folder (build output of
// tools/weights.sh, about 10 MB) when a stylize first needs the texture stage.
const WEIGHTS = new URL('../weights/', import.meta.url);
async function ensureStyleWeights() {
  if (viewer.has_style_weights()) return;
  showStatus('Fetching the style network (about 10 MB, once)…');
  const fetchFile = async (name) => {
    const url = new URL(name, WEIGHTS);
    let response;
    try {
      response = await fetch(url);
    } catch (e) {
      throw new Error(`${url}: cannot fetch (${message(e)})`);
    }
    if (!response.ok) {
      throw new Error(
        `${url}: HTTP ${response.status}: the style network's weights are not served here (tools/weights.sh makes ` +
          'them); untick Texture to run the geometric stage alone',
      );
    }
    return new Uint8Array(await response.arrayBuffer());
  };
  const [predict, transform] = await Promise.all([
    fetchFile('style_predict.safetensors'),
    fetchFile('style_transform.safetensors'),
  ]);
  viewer.set_style_weights(predict, transform);
}

// The loss plot's series: the geometric fit's loss, then fine-tuning's objective and each of
// its named terms, each in its own colour. Geometry keeps the accent colour.
const SERIES_COLOURS = {
  geometry: '#6aa7ff',
  'fine-tuning': '#e6e6e6',
  content: '#f0a04b',
  style: '#e5689a',
  colour: '#7bc96f',
  fit: '#b48cf0',
};
const seriesColour = (name) => SERIES_COLOURS[name] ?? '#e5d36b';

// Every phase's losses per step: the geometry segment (its `steps`) then the fine-tuning one
// (`finetuneSteps` + 1 judged), side by side; each series scaled to its own range (their
// magnitudes differ by orders), with a legend giving first -> last.
function drawLossPlot(plot) {
  const ctx = lossPlotEl.getContext('2d');
  const dpr = window.devicePixelRatio || 1;
  const w = Math.round(lossPlotEl.clientWidth * dpr) || lossPlotEl.width;
  const h = Math.round(lossPlotEl.clientHeight * dpr) || lossPlotEl.height;
  if (lossPlotEl.width !== w || lossPlotEl.height !== h) {
    lossPlotEl.width = w;
    lossPlotEl.height = h;
  }
  ctx.fillStyle = '#1c1f26';
  ctx.fillRect(0, 0, w, h);
  ctx.font = `${10 * dpr}px system-ui, sans-serif`;
  ctx.fillStyle = '#9aa3b2';
  const entries = Object.entries(plot.series).filter(([, values]) => values.some(Number.isFinite));
  document.body.dataset.lossSeries = entries.map(([name, values]) => `${name}:${values.length}`).join(',');
  if (entries.length === 0) {
    ctx.fillText('loss per step', 6 * dpr, 14 * dpr);
    return;
  }
  const pad = 6 * dpr;
  const legendRows = Math.ceil(entries.length / 2);
  const top = pad + legendRows * 12 * dpr;
  const g = plot.steps ?? 0;
  const f = plot.finetuneSteps === null ? 0 : plot.finetuneSteps + 1;
  const units = Math.max(1, g + f);
  const geometryWidth = ((w - 2 * pad) * g) / units;
  // Where step i of a series falls: its phase's segment, split into its steps.
  const x = (name, i) =>
    name === 'geometry'
      ? pad + (geometryWidth * i) / Math.max(1, g - 1)
      : pad + geometryWidth + ((w - 2 * pad - geometryWidth) * i) / Math.max(1, f - 1);
  if (g > 0 && f > 0) {
    ctx.fillStyle = '#3a404d';
    ctx.fillRect(Math.round(pad + geometryWidth), top, dpr, h - top - pad);
  }
  entries.forEach(([name, values], n) => {
    const finite = values.filter(Number.isFinite);
    const lo = Math.min(...finite);
    const hi = Math.max(...finite);
    const y = (v) => h - pad - ((h - pad - top) * (v - lo)) / Math.max(1e-12, hi - lo);
    ctx.strokeStyle = seriesColour(name);
    ctx.lineWidth = (name === 'geometry' ? 1.5 : 1.25) * dpr;
    ctx.beginPath();
    values.forEach((v, i) => (i === 0 ? ctx.moveTo(x(name, i), y(v)) : ctx.lineTo(x(name, i), y(v))));
    if (values.length === 1) ctx.lineTo(x(name, 0) + 3 * dpr, y(values[0]));
    ctx.stroke();
    const digits = Math.abs(finite[0]) >= 100 ? 1 : 4;
    ctx.fillStyle = seriesColour(name);
    ctx.fillText(
      `${name} ${finite[0].toFixed(digits)} → ${finite[finite.length - 1].toFixed(digits)}`,
      pad + (n % 2) * ((w - 2 * pad) / 2),
      pad + 9 * dpr + Math.floor(n / 2) * 12 * dpr,
    );
  });
}

const PHASE_NAMES = { preparation: 'preparation', geometry: 'geometry', texture: 'texture', finetune: 'fine-tuning' };
const seconds = (ms) => `${(ms / 1000).toFixed(ms < 10_000 ? 1 : 0)} s`;

// The progress line: the phase and its count, then its time and the estimate of what is left
// of it, and the run's time so far (ticking between reports, see onStylizeClick).
function progressLine(r, now = performance.now()) {
  const count = {
    preparation: () => `preparing ${PHASE_NAMES[r.stage] ?? r.stage}: ${r.detail} (${r.step}/${r.steps})`,
    geometry: () => `geometry: step ${r.step} / ${r.steps}, loss ${r.loss.toFixed(4)}`,
    texture: () => (r.step < r.steps ? `texture: restyling image ${r.step + 1} of ${r.steps}` : `texture: ${r.steps} image(s) restyled`),
    finetune: () => `fine-tuning: step ${r.step} / ${r.steps}, loss ${r.loss.toFixed(3)}`,
  }[r.phase]?.() ?? `${r.phase}: ${r.step} / ${r.steps}`;
  const since = Math.max(0, now - r.at);
  const left = r.remaining === null ? '' : r.remaining > 0 ? `, about ${seconds(Math.max(0, r.remaining - since))} left` : '';
  return `${count} · ${seconds(r.phaseElapsed + since)} in this phase${left} · ${seconds(r.elapsed + since)} in all`;
}

// The settings form is locked while a run uses it (the run read it when it started).
function lockOptions(locked) {
  for (const el of optionEls) el.disabled = locked;
}

function setProgress(step, steps, text, isError = false) {
  progressTextEl.classList.toggle('error', isError);
  progressEl.max = steps;
  progressEl.value = step;
  progressEl.setAttribute('aria-valuenow', String(step));
  progressEl.setAttribute('aria-valuemax', String(steps));
  progressTextEl.textContent = text;
}

// Stylize toggles to Cancel while a run is in progress.
async function onStylizeClick() {
  if (run) {
    run.cancelled = true;
    viewer.cancel();
    stylizeEl.disabled = true;
    showStatus('Cancelling after the current step…');
    return;
  }
  // Loads already asked for go first, so the run fits what the previews show; so does a
  // re-warp in flight (it would otherwise land on the new run's result).
  await queue;
  await strengthJob;
  const options = readOptions();
  runCount += 1;
  const id = runCount;
  run = { id, cancelled: false };
  lockOptions(true);
  updateDownload();
  updateStrength();
  stylizeEl.textContent = 'Cancel';
  stylizeEl.classList.add('running');
  document.body.dataset.stylize = 'running';
  document.body.dataset.stylizeStep = '0';
  document.body.dataset.lossPoints = '0';
  document.body.dataset.phases = '';
  document.body.dataset.previews = '';
  const losses = [];
  const plot = {
    steps: options.geometry ? options.steps : 0,
    finetuneSteps: options.texture && options.finetune_steps > 0 ? options.finetune_steps : null,
    series: { geometry: losses },
  };
  drawLossPlot(plot);
  const reports = [];
  window.stylenetProgress = reports;
  const started = performance.now();
  const clock = progressClock();
  let firstStepAt = null;
  let lastStepAt = null;
  let lastReport = null;
  let lastPhase = null;
  const previews = [];
  // The time in the progress line goes on between reports (when the main thread is free).
  run.ticker = setInterval(() => {
    if (run?.id === id && lastReport) progressTextEl.textContent = progressLine(lastReport);
  }, 500);
  try {
    if (options.texture) await ensureStyleWeights();
    const stages = [
      options.geometry && 'geometry (fit mode)',
      options.texture && 'texture',
      options.texture && options.finetune_steps > 0 && 'fine-tuning',
    ].filter(Boolean);
    setProgress(0, 1, 'preparing…');
    showStatus(`Stylizing: ${stages.join(', then ') || 'nothing'}…`);
    await yieldToBrowser();
    const info = await viewer.stylize(JSON.stringify(options), (step, steps, loss, phase, extra) => {
      if (run?.id !== id) return;
      if (phase === 'preview') {
        // The result preview shows the run's result so far (the viewer draws it while the run lasts).
        previews.push(lastPhase);
        document.body.dataset.previews = previews.join(',');
        document.querySelector('#result-slot .preview').classList.add('live');
        document.getElementById('result-live').hidden = false;
        requestDraw('result');
        return;
      }
      const r = { ...clock({ step, steps, loss, phase, ...extra }), at: performance.now() };
      reports.push(r);
      lastReport = r;
      const name = phase === 'preparation' ? `preparation:${extra.stage}` : phase;
      if (name !== lastPhase) {
        lastPhase = name;
        document.body.dataset.phases = [document.body.dataset.phases, name].filter(Boolean).join(',');
      }
      // The bar shows the current phase (fine-tuning judges steps 0..steps).
      if (phase === 'finetune') setProgress(step + 1, steps + 1, progressLine(r));
      else setProgress(step, Math.max(1, steps), progressLine(r));
      if (phase === 'finetune') {
        document.body.dataset.finetuneStep = `${step}/${steps}`;
        plot.finetuneSteps = steps;
        const series = plot.series;
        (series['fine-tuning'] ??= []).push(loss);
        for (const [term, value] of Object.entries(extra.terms ?? {})) (series[term] ??= []).push(value);
        drawLossPlot(plot);
      } else if (phase === 'texture') {
        document.body.dataset.textureImages = `${step}/${steps}`;
      } else if (phase === 'geometry') {
        firstStepAt ??= performance.now();
        lastStepAt = performance.now();
        losses.push(loss);
        plot.steps = steps;
        drawLossPlot(plot);
        document.body.dataset.stylizeStep = String(step);
        document.body.dataset.lossPoints = String(losses.length);
      }
    });
    if (run?.id !== id) return;
    const ms = performance.now() - started;
    // Steps per second over the steps only (the first callback ends step 1, hence steps - 1).
    const stepMs = (lastStepAt ?? started) - (firstStepAt ?? started);
    const perSecond = losses.length > 1 ? ((losses.length - 1) * 1000) / stepMs : 0;
    const preparation = firstStepAt === null ? '' : ` (geometry ${perSecond.toFixed(1)} steps/s after ${((firstStepAt - started) / 1000).toFixed(1)} s of preparation)`;
    // Exported now, so Download can say its size and saves exactly what is shown.
    const glb = viewer.export_result_glb();
    views.result = syncEl.checked ? { ...views[lastOrbited] } : { ...DEFAULT_VIEW };
    showResult(info, glb);
    sizeCanvas('result');
    draw('result');
    setProgress(1, 1, lastReport ? `done: ${progressLine(lastReport, lastReport.at)}`.replace(/, about [^·]* left/, '') : 'done');
    document.body.dataset.stylizeMs = String(Math.round(ms));
    document.body.dataset.stepsPerSecond = perSecond.toFixed(2);
    showStatus(
      `Stylized in ${(ms / 1000).toFixed(1)} s${preparation}. Download result saves it.`,
    );
    endRun(id, 'done');
    // The slider's strength applies to the new result too (the run fits at strength 1).
    if (Number(strengthEl.value) !== 1 && viewer.result_has_strength()) applyStrength();
  } catch (e) {
    if (run?.id !== id) return;
    endLive();
    if (e?.name === 'AbortError') {
      endRun(id, 'cancelled');
      showStatus('Stylize cancelled; your models and the previous result are kept.');
      setProgress(0, progressEl.max, 'cancelled');
    } else if (isCrash(e) || viewer.device_lost()) {
      endRun(id, 'failed');
      loadFiles(null, [], isCrash(e) ? `the stylizer crashed (${message(e)})` : viewer.device_lost());
    } else {
      endRun(id, 'failed');
      showStatus(`error: ${message(e)}`, true);
      // Also beside the Stylize button, where the user is looking (the status may be below the fold).
      setProgress(0, progressEl.max, `failed: ${message(e)}`, true);
    }
  }
}

// The result preview stops showing a run's result so far.
function endLive() {
  document.querySelector('#result-slot .preview').classList.remove('live');
  document.getElementById('result-live').hidden = true;
  requestDraw('result');
}

function endRun(id, state) {
  if (run?.id !== id) return;
  clearInterval(run.ticker);
  run = null;
  endLive();
  updateStrength();
  lockOptions(false);
  updateDownload();
  stylizeEl.textContent = 'Stylize';
  stylizeEl.classList.remove('running');
  stylizeEl.disabled = false;
  document.body.dataset.stylize = state;
}

// A panic inside a running stylize traps in a promise callback of wasm-bindgen-futures, not
// in our await, so the run's promise never settles: end the run here and restart the module.
function endRunOnCrash(error) {
  if (run && isCrash(error)) loadFiles(null, [], `the stylizer crashed (${message(error)})`);
}
window.addEventListener('error', (e) => endRunOnCrash(e.error));
window.addEventListener('unhandledrejection', (e) => endRunOnCrash(e.reason));

// Test hook for the browser test: forces a panic inside the module.
window.stylenetTestHooks = {
  // The next stylize step panics: the run's promise never settles, so endRunOnCrash recovers.
  panicInNextStep: () => viewer.panic_in_next_step_for_tests(),
  panic: () => {
    try {
      viewer.panic_for_tests();
    } catch (e) {
      if (!isCrash(e)) throw e;
      return loadFiles(null, [], `the stylizer crashed (${message(e)})`);
    }
  },
  // The source as the module re-exports it (Download saves only results), for the validator.
  exportSource: () => {
    const bytes = viewer.export_source_glb();
    let text = '';
    for (let i = 0; i < bytes.length; i += 0x8000) text += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
    return btoa(text);
  },
};

async function main() {
  if (!navigator.gpu) {
    showStatus(
      'error: WebGPU is not available in this browser, so the previews cannot draw. ' +
        'Use a recent Chrome, Edge or Safari, or Firefox with WebGPU enabled (and a secure context: https or localhost).',
      true,
    );
    document.body.dataset.ready = 'no-webgpu';
    return;
  }
  try {
    showStatus('Loading the WebAssembly module…');
    await startViewer();
    showStatus(`Showing the built-in demo pair on ${viewer.describe() || 'WebGPU'}. Drop models to replace it.`);
    document.body.dataset.demoMs = String(Math.round(performance.now()));
    document.body.dataset.ready = '1';
  } catch (e) {
    showStatus(`error: ${message(e)}`, true);
    document.body.dataset.ready = 'failed';
    return;
  }
  for (const slot of SLOTS) attachInputs(slot);
  for (const slot of PREVIEWS) {
    attachOrbit(document.getElementById(`${slot}-canvas`), () => views[slot], (v) => setView(slot, v));
    new ResizeObserver(() => {
      try {
        sizeCanvas(slot);
        requestDraw(slot);
      } catch (e) {
        showStatus(`error: ${slot} preview: ${message(e)}`, true);
      }
    }).observe(document.getElementById(`${slot}-canvas`));
  }
  syncEl.addEventListener('change', () => {
    // Turning Sync on aligns every preview to the one last orbited.
    if (syncEl.checked) setView(lastOrbited, views[lastOrbited]);
  });
  wireframeEl.addEventListener('change', () => PREVIEWS.forEach(requestDraw));
  compareEl.addEventListener('change', () => {
    updateCompare();
    requestDraw('result');
  });
  splitEl.addEventListener('input', () => {
    updateCompare();
    requestDraw('result');
  });
  updateDownload();
  downloadEl.addEventListener('click', download);
  stylizeEl.disabled = false;
  stylizeEl.addEventListener('click', onStylizeClick);
  strengthEl.addEventListener('input', applyStrength);
  drawLossPlot({ steps: 0, finetuneSteps: null, series: {} });
}

main();
