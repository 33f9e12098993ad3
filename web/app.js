// The page: two drop zones and orbit previews over the wasm Viewer (src/web.rs).
// Test hooks are data attributes on <body>: data-ready="1" once the demo pair drew,
// data-loaded-source / data-loaded-target naming the model each preview shows,
// data-demo-ms and data-load-ms-<slot> with timings.
// The module is imported dynamically so that a fresh instance can replace one that crashed.
const MODULE = './pkg/stylenet.js';

const SLOTS = ['source', 'target'];
const statusEl = document.getElementById('status');
const downloadEl = document.getElementById('download');

// A macrotask, not a microtask: only a macrotask lets the browser paint between heavy steps.
const yieldToBrowser = () => new Promise((resolve) => setTimeout(resolve, 0));

function showStatus(message, isError = false) {
  statusEl.textContent = message;
  statusEl.classList.toggle('error', isError);
}

function describe(info) {
  const lines = [`${info.file}: ${info.triangles} triangles, ${info.vertices} vertices`];
  for (const w of info.warnings ?? []) lines.push(`warning: ${w}`);
  return lines.join('\n');
}

function message(e) {
  return e instanceof Error ? e.message : String(e);
}

// Per-slot camera: yaw/pitch in radians, zoom a distance factor, pan in bounding radii.
const DEFAULT_VIEW = { yaw: 0.6, pitch: 0.35, zoom: 1, panX: 0, panY: 0 };
const views = { source: { ...DEFAULT_VIEW }, target: { ...DEFAULT_VIEW } };
let viewer = null;
// The files each slot last loaded successfully, kept in JS: a panic leaves the wasm instance
// unusable, and a lost device loses every GPU buffer, so recovery reloads from these.
const kept = { source: null, target: null };
let generation = 0;

// A trap (a Rust panic ends in `unreachable`) leaves the instance unusable.
const isCrash = (e) => e instanceof WebAssembly.RuntimeError;

function draw(slot) {
  const v = views[slot];
  viewer.draw(slot, v.yaw, v.pitch, v.zoom, v.panX, v.panY);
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

function attachOrbit(slot) {
  const canvas = document.getElementById(`${slot}-canvas`);
  let last = null;
  canvas.addEventListener('contextmenu', (e) => e.preventDefault());
  canvas.addEventListener('pointerdown', (e) => {
    canvas.setPointerCapture(e.pointerId);
    last = { x: e.clientX, y: e.clientY };
  });
  canvas.addEventListener('pointerup', () => (last = null));
  canvas.addEventListener('pointercancel', () => (last = null));
  canvas.addEventListener('pointermove', (e) => {
    if (!last || e.buttons === 0) return;
    const dx = e.clientX - last.x;
    const dy = e.clientY - last.y;
    last = { x: e.clientX, y: e.clientY };
    const v = views[slot];
    if (e.shiftKey || e.buttons & 2 || e.buttons & 4) {
      // One canvas height of drag moves the view by about the framed height.
      const scale = (2.2 * v.zoom) / Math.max(1, canvas.clientHeight);
      v.panX += dx * scale;
      v.panY -= dy * scale;
    } else {
      v.yaw -= dx * 0.01;
      v.pitch = Math.max(-1.55, Math.min(1.55, v.pitch + dy * 0.01));
    }
    requestDraw(slot);
  });
  canvas.addEventListener(
    'wheel',
    (e) => {
      e.preventDefault();
      const v = views[slot];
      v.zoom = Math.max(0.05, Math.min(50, v.zoom * Math.exp(e.deltaY * 0.001)));
      requestDraw(slot);
    },
    { passive: false },
  );
  canvas.addEventListener('dblclick', () => {
    views[slot] = { ...DEFAULT_VIEW };
    requestDraw(slot);
  });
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

async function loadNow(slot, files) {
  if (!viewer || files.length === 0) return;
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
    await yieldToBrowser();
    views[slot] = { ...DEFAULT_VIEW };
    draw(slot);
    const ms = Math.round(performance.now() - started);
    document.getElementById(`${slot}-info`).textContent = describe(info);
    showStatus(`${slot}: ${describe(info)}\n(loaded and drawn in ${ms} ms)`);
    document.body.dataset[`loadMs${slot === 'source' ? 'Source' : 'Target'}`] = String(ms);
    document.body.dataset[`loaded${slot === 'source' ? 'Source' : 'Target'}`] = info.file;
  } catch (e) {
    if (isCrash(e) || viewer.device_lost()) {
      await recover(isCrash(e) ? `the stylizer crashed (${message(e)})` : viewer.device_lost());
      return;
    }
    // The viewer kept the previous model; redraw it so the preview is never left blank.
    showStatus(`error: ${message(e)}`, true);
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
      showStatus(`error: reading the dropped files: ${message(err)}`, true);
    }
  });
}

function download() {
  try {
    const bytes = viewer.export_source_glb();
    const url = URL.createObjectURL(new Blob([bytes], { type: 'model/gltf-binary' }));
    const a = document.createElement('a');
    a.href = url;
    a.download = 'stylenet-source.glb';
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 10_000);
  } catch (e) {
    if (isCrash(e)) loadFiles(null, [], `the stylizer crashed (${message(e)})`);
    else showStatus(`error: ${message(e)}`, true);
  }
}

// A new module instance and viewer on the same canvases, showing the demo pair.
async function startViewer() {
  const mod = await import(generation === 0 ? MODULE : `${MODULE}?instance=${generation}`);
  await mod.default();
  await yieldToBrowser();
  viewer = await mod.Viewer.create(document.getElementById('source-canvas'), document.getElementById('target-canvas'));
  for (const slot of SLOTS) sizeCanvas(slot);
  await yieldToBrowser();
  const infos = viewer.load_demo();
  for (const [i, slot] of SLOTS.entries()) {
    views[slot] = { ...DEFAULT_VIEW };
    draw(slot);
    document.getElementById(`${slot}-info`).textContent = describe(infos[i]);
    document.body.dataset[`loaded${slot === 'source' ? 'Source' : 'Target'}`] = infos[i].file;
  }
}

// After a crash or a lost device: restart the module and reload what the user had loaded.
async function recover(reason) {
  generation += 1;
  showStatus(`error: ${reason}. Restarting and reloading your models…`, true);
  try {
    await startViewer();
    for (const slot of SLOTS) {
      const files = kept[slot];
      if (!files) continue;
      const bytes = await Promise.all(files.map(({ file }) => file.arrayBuffer().then((b) => new Uint8Array(b))));
      const info = viewer.load(slot, files.map((f) => f.path), bytes);
      draw(slot);
      document.getElementById(`${slot}-info`).textContent = describe(info);
      document.body.dataset[`loaded${slot === 'source' ? 'Source' : 'Target'}`] = info.file;
    }
    showStatus(`error: ${reason}. The page restarted its WebAssembly module and reloaded your models.`, true);
  } catch (e) {
    showStatus(`error: ${reason}; restarting failed too (${message(e)}). Reload the page.`, true);
  }
  document.body.dataset.recoveries = String(generation);
}

// Test hook for the browser test: forces a panic inside the module.
window.stylenetTestHooks = {
  panic: () => {
    try {
      viewer.panic_for_tests();
    } catch (e) {
      if (!isCrash(e)) throw e;
      return loadFiles(null, [], `the stylizer crashed (${message(e)})`);
    }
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
  for (const slot of SLOTS) {
    attachOrbit(slot);
    attachInputs(slot);
    new ResizeObserver(() => {
      try {
        sizeCanvas(slot);
        requestDraw(slot);
      } catch (e) {
        showStatus(`error: ${slot} preview: ${message(e)}`, true);
      }
    }).observe(document.getElementById(`${slot}-canvas`));
  }
  downloadEl.disabled = false;
  downloadEl.addEventListener('click', download);
}

main();
