// Driver of embed.html: exercises web/stylenet.js the way a portal would, with only the module
// API (no page code), and leaves the outcome on window.embedResults for embed.checks.mjs.
// The models come from ?source=...&target=... (GLBs written by `stylenet demo`).
import { stylize } from '../../web/stylenet.js';
import '../../web/stylenet-element.js';

const params = new URLSearchParams(location.search);
// Geometry only for most calls (SwiftShader is slow); one call below runs the texture stage.
const QUICK = { steps: 10, points: 256, parts: 4, seed: 2, texture: false };
const violations = [];
document.addEventListener('securitypolicyviolation', (e) => violations.push(`${e.violatedDirective}: ${e.blockedURI}`));

const log = (line) => (document.getElementById('log').textContent += `${line}\n`);

async function fetchBytes(url) {
  const response = await fetch(url);
  if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
  return new Uint8Array(await response.arrayBuffer());
}

function base64(bytes) {
  let text = '';
  for (let i = 0; i < bytes.length; i += 0x8000) text += String.fromCharCode(...bytes.subarray(i, i + 0x8000));
  return btoa(text);
}

// Runs `f`, returning { name, message } of what it rejected with (or { name: 'resolved' }).
async function outcome(f) {
  try {
    await f();
    return { name: 'resolved' };
  } catch (e) {
    return { name: e?.name, message: e?.message };
  }
}

// What <stylenet-stylizer> hands its page (embed.checks.mjs drives the element itself).
const elementEvents = { done: null, progress: 0, preparation: 0, textureProgress: 0, finetuneProgress: 0, errors: [], status: [] };
window.embedElementEvents = elementEvents;
const element = document.querySelector('stylenet-stylizer');
element.addEventListener('stylenet-done', (e) => (elementEvents.done = base64(e.detail.glb)));
element.addEventListener('stylenet-progress', (e) => {
  if (e.detail.phase === 'texture') elementEvents.textureProgress += 1;
  else if (e.detail.phase === 'finetune') elementEvents.finetuneProgress += 1;
  else if (e.detail.phase === 'preparation') elementEvents.preparation += 1;
  else elementEvents.progress += 1;
  // What the element shows for it, once it has handled the report.
  queueMicrotask(() => elementEvents.status.push(element.shadowRoot.querySelector('.status').textContent));
});
element.addEventListener('stylenet-error', (e) => elementEvents.errors.push(e.detail.error?.name));

async function main() {
  const out = { violations };
  const [source, target] = await Promise.all([fetchBytes(params.get('source')), fetchBytes(params.get('target'))]);

  // Two Uint8Arrays in, GLB bytes out, with progress per step.
  const progress = [];
  let started = performance.now();
  const glb = await stylize({ source, target, options: QUICK, onProgress: (p) => progress.push(p) });
  out.first = { ms: performance.now() - started, progress, isUint8Array: glb instanceof Uint8Array, glb: base64(glb) };
  log(`stylize: ${glb.byteLength} bytes, ${progress.length} steps`);

  // A Blob and a File go through the same path.
  started = performance.now();
  const again = await stylize({
    source: new Blob([source]),
    target: new File([target], 'target.glb'),
    options: QUICK,
  });
  out.blob = { ms: performance.now() - started, bytes: again.byteLength };

  // Abort mid-run: stops after the current step and rejects with an AbortError.
  const controller = new AbortController();
  let lastStep = 0;
  out.abort = await outcome(() =>
    stylize({
      source,
      target,
      options: { ...QUICK, steps: 2000 },
      signal: controller.signal,
      onProgress: ({ step, phase }) => {
        if (phase !== 'geometry') return;
        lastStep = step;
        if (step === 3) controller.abort();
      },
    }),
  );
  out.abort.lastStep = lastStep;
  // Abort during the preparation: no geometry step runs.
  const early = new AbortController();
  const seen = [];
  out.abortPreparation = await outcome(() =>
    stylize({
      source,
      target,
      options: QUICK,
      signal: early.signal,
      onProgress: ({ phase, step }) => {
        seen.push(`${phase}:${step}`);
        if (phase === 'preparation' && step === 1) early.abort();
      },
    }),
  );
  out.abortPreparation.seen = seen;
  // An already-aborted signal rejects before any work.
  out.preAborted = await outcome(() => stylize({ source, target, signal: AbortSignal.abort() }));
  // Bad input and bad options reject with messages naming them; the engine stays usable.
  out.badInput = await outcome(() => stylize({ source: new Uint8Array([1, 2, 3, 4]), target }));
  out.badOptions = await outcome(() => stylize({ source, target, options: { parts: 40 } }));
  out.typo = await outcome(() => stylize({ source, target, options: { stpes: 5 } }));
  out.afterErrors = (await stylize({ source, target, options: { ...QUICK, steps: 2 } })).byteLength;

  // Both stages: the weights are fetched from the default folder, progress reports the
  // geometry steps then the restyled image, and the GLB differs from the geometry-only one
  // (same seed, so the same shape) only by its texture.
  const phases = [];
  const withTexture = { ...QUICK, steps: 3, texture: true, size: 64, finetune_steps: 0 };
  started = performance.now();
  const textured = await stylize({ source, target, options: withTexture, onProgress: (p) => phases.push(p) });
  const textureMs = performance.now() - started;
  const plain = await stylize({ source, target, options: { ...withTexture, texture: false } });
  out.texture = {
    ms: textureMs,
    phases: phases.map((p) => `${p.phase}:${p.step}/${p.steps}`),
    glb: base64(textured),
    differs: textured.byteLength !== plain.byteLength || textured.some((v, i) => v !== plain[i]),
  };
  // A folder without the weights: a message naming the URL and the command that makes them.
  out.noWeights = await outcome(async () => {
    const mod = await import('../../web/stylenet.js?no-weights');
    await mod.stylize({ source, target, options: { ...withTexture }, weights: '/no-such-folder/' });
  });
  log('module API done');
  window.embedResults = out;
  document.body.dataset.done = '1';
}

main().catch((e) => {
  window.embedResults = { error: `${e?.name}: ${e?.message}`, violations };
  document.body.dataset.done = 'failed';
});
