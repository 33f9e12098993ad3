// <stylenet-stylizer>: a drop-in stylizer for other pages, built on stylize() from stylenet.js.
//
//   <script type="module" src="/path/to/web/stylenet-element.js"></script>
//   <stylenet-stylizer steps="40" parts="8" points="2048" seed="1"></stylenet-stylizer>
//
// Two file inputs (source, target; several files at once are one multi-file .gltf), a Stylize
// button that becomes Cancel while running, a progress bar, a download link for the result, and
// three previews (source, target, result: drag or arrow keys orbit all three together, wheel or
// +/- zoom, double-click or 0 resets; each captioned with its triangles and file size).
// Attributes: parts, steps, points, seed, size, finetune-steps (numbers), geometry and texture ("false" turns a
// stage off), weights (the folder of the style network's files): the options of stylize;
// absent ones take its defaults. previews="false" leaves the previews out (no canvas, nothing
// drawn); it can be changed at any time. Events (bubbling): `stylenet-progress` (detail: the
// report stylize() gives onProgress: step, steps, loss, phase, elapsed, phaseElapsed, remaining,
// ...), `stylenet-done`
// {glb: Uint8Array, url}, `stylenet-error` {error} (also after a cancel, with an AbortError).
// State for scripts and tests: the `state` property and attribute ("idle", "running", "done",
// "cancelled", "failed"). Styles come from a constructed stylesheet, not a <style> element, so
// a CSP without 'unsafe-inline' styles is fine; see stylenet.js for the CSP the module needs.
import { createPreview, stylize } from './stylenet.js';
import { DEFAULT_VIEW, attachOrbit } from './orbit.js';

const NUMBER_ATTRIBUTES = ['parts', 'steps', 'points', 'seed', 'size', 'finetune-steps'];
const STAGE_ATTRIBUTES = ['geometry', 'texture'];
const OPTION_ATTRIBUTES = [...NUMBER_ATTRIBUTES, ...STAGE_ATTRIBUTES, 'weights'];
const SLOTS = ['source', 'target', 'result'];

const SHEET_TEXT = `
  :host { display: block; font: inherit; }
  .row { display: flex; flex-wrap: wrap; gap: 0.5rem 1rem; align-items: center; margin: 0.25rem 0; }
  progress { flex: 1; min-width: 8rem; }
  .status { margin: 0.25rem 0; min-height: 1.4em; white-space: pre-line; }
  .status.error { color: #e5484d; }
  a[hidden] { display: none; }
  .note { opacity: 0.75; font-size: 0.9em; margin: 0.25rem 0; }
  .previews { display: grid; grid-template-columns: repeat(3, minmax(0, 1fr)); gap: 0.5rem; margin: 0.25rem 0; }
  .previews[hidden] { display: none; }
  figure { margin: 0; }
  canvas { display: block; width: 100%; aspect-ratio: 4 / 3; background: #000; border-radius: 4px;
           touch-action: none; cursor: grab; }
  canvas:focus-visible { outline: 2px solid currentColor; outline-offset: 2px; }
  figcaption { font-size: 0.85em; opacity: 0.8; white-space: pre-line; overflow-wrap: anywhere; }
`;

// Bytes in decimal units, as the page shows them.
function formatBytes(n) {
  if (n < 1000) return `${n} B`;
  if (n < 1e6) return `${(n / 1e3).toFixed(n < 1e4 ? 1 : 0)} kB`;
  return `${(n / 1e6).toFixed(n < 1e7 ? 1 : 0)} MB`;
}

// One line for a progress report of stylize(): the phase, its count, the loss, the phase's
// elapsed time and the estimate of what is left of it.
const seconds = (ms) => `${(ms / 1000).toFixed(ms < 10_000 ? 1 : 0)} s`;
function describeProgress({ step, steps, loss, phase, stage, detail, phaseElapsed, remaining }) {
  const count = {
    preparation: `preparing ${stage === 'finetune' ? 'fine-tuning' : stage}: ${detail} (${step}/${steps})`,
    geometry: `geometry: step ${step} / ${steps}, loss ${loss.toFixed(4)}`,
    texture: `texture: ${step} of ${steps} image(s) restyled`,
    finetune: `fine-tuning: step ${step} / ${steps}, loss ${loss.toFixed(4)}`,
  }[phase] ?? `${phase}: ${step} / ${steps}`;
  const left = remaining === null || remaining === undefined ? '' : remaining > 0 ? `, about ${seconds(remaining)} left` : '';
  return `${count}\n${seconds(phaseElapsed ?? 0)} in this phase${left}`;
}

let sheet = null;
function styles() {
  if (!sheet && typeof CSSStyleSheet !== 'undefined' && 'replaceSync' in CSSStyleSheet.prototype) {
    sheet = new CSSStyleSheet();
    sheet.replaceSync(SHEET_TEXT);
  }
  return sheet;
}

// Builds an element without innerHTML, so no markup is ever parsed from strings.
function el(tag, props = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(props)) {
    if (key in node && !key.startsWith('data-') && key !== 'part') node[key] = value;
    else node.setAttribute(key, value);
  }
  node.append(...children);
  return node;
}

export class StylenetStylizer extends HTMLElement {
  static observedAttributes = [...OPTION_ATTRIBUTES, 'previews'];

  #controller = null;
  #url = null;
  #ui = null;
  // The previews while shown: { [slot]: { canvas, caption, preview } }, one camera for all.
  #previews = null;
  #view = { ...DEFAULT_VIEW };
  // What each preview shows, kept so turning previews back on shows it again.
  #shown = { source: null, target: null, result: null };

  constructor() {
    super();
    const root = this.attachShadow({ mode: 'open' });
    const sheetObject = styles();
    if (sheetObject) root.adoptedStyleSheets = [sheetObject];
    const source = el('input', { type: 'file', name: 'source', multiple: true, accept: '.glb,.gltf,.bin,.png,.jpg,.jpeg,.webp' });
    const target = el('input', { type: 'file', name: 'target', multiple: true, accept: '.glb,.gltf,.bin,.png,.jpg,.jpeg,.webp' });
    const button = el('button', { type: 'button', part: 'button' }, 'Stylize');
    const progress = el('progress', { max: 1, value: 0, part: 'progress' });
    const status = el('div', { className: 'status', role: 'status', part: 'status' });
    const link = el('a', { hidden: true, download: 'stylenet-result.glb', part: 'download' }, 'Download the result (GLB)');
    const previews = el('div', { className: 'previews', part: 'previews', hidden: true });
    root.append(
      el('div', { className: 'row' }, el('label', {}, 'Source ', source), el('label', {}, 'Target ', target)),
      previews,
      el('div', { className: 'row' }, button, progress, link),
      status,
      el('p', { className: 'note' }, "Geometry (fit mode), then texture (restyled after the target's)."),
    );
    this.#ui = { source, target, button, progress, status, link, previews };
    button.addEventListener('click', () => (this.#controller ? this.cancel() : this.run()));
    for (const [slot, input] of [
      ['source', source],
      ['target', target],
    ]) {
      input.addEventListener('change', () => {
        const files = [...input.files];
        const bytes = files.reduce((sum, f) => sum + f.size, 0);
        this.#show(slot, files.length === 0 ? null : { model: files.length === 1 ? files[0] : files, bytes });
      });
    }
  }

  connectedCallback() {
    // Not in the constructor: an element made by createElement must not gain attributes there.
    if (!this.hasAttribute('state')) this.#setState('idle');
    this.#updatePreviews();
  }

  /** True unless the previews="false" attribute turns the previews off. */
  get previews() {
    return this.getAttribute('previews') !== 'false';
  }

  get state() {
    return this.getAttribute('state') ?? 'idle';
  }

  /** The options the attributes give (absent or non-numeric ones are left to stylize's defaults). */
  get options() {
    const options = {};
    for (const name of NUMBER_ATTRIBUTES) {
      const value = Number.parseInt(this.getAttribute(name) ?? '', 10);
      if (Number.isFinite(value)) options[name.replace('-', '_')] = value;
    }
    for (const name of STAGE_ATTRIBUTES) {
      if (this.hasAttribute(name)) options[name] = this.getAttribute(name) !== 'false';
    }
    return options;
  }

  attributeChangedCallback(name) {
    // Options are read when a run starts; only the previews change now.
    if (name === 'previews' && this.isConnected) this.#updatePreviews();
  }

  disconnectedCallback() {
    this.cancel();
    this.#dropPreviews();
  }

  cancel() {
    this.#controller?.abort();
  }

  /** Stylizes the chosen files; resolves to the GLB bytes, or null when it failed or was cancelled. */
  async run() {
    const { source, target, button, progress, status, link } = this.#ui;
    if (this.#controller) return null;
    if (source.files.length === 0 || target.files.length === 0) {
      this.#status('error: choose a source and a target model first', true);
      return null;
    }
    const one = (input) => (input.files.length === 1 ? input.files[0] : [...input.files]);
    const controller = new AbortController();
    this.#controller = controller;
    button.textContent = 'Cancel';
    progress.removeAttribute('value'); // indeterminate while preparing
    this.#status('Stylizing…');
    this.#setState('running');
    try {
      const glb = await stylize({
        source: one(source),
        target: one(target),
        options: this.options,
        weights: this.getAttribute('weights') ?? undefined,
        signal: controller.signal,
        onProgress: (report) => {
          progress.max = Math.max(1, report.steps);
          progress.value = report.step;
          this.#status(describeProgress(report));
          this.dispatchEvent(new CustomEvent('stylenet-progress', { detail: report, bubbles: true }));
        },
      });
      if (this.#url) URL.revokeObjectURL(this.#url);
      this.#url = URL.createObjectURL(new Blob([glb], { type: 'model/gltf-binary' }));
      link.href = this.#url;
      link.hidden = false;
      this.#status(`Done: ${glb.byteLength} bytes.`);
      this.#setState('done');
      this.#show('result', { model: glb, bytes: glb.byteLength });
      this.dispatchEvent(new CustomEvent('stylenet-done', { detail: { glb, url: this.#url }, bubbles: true }));
      return glb;
    } catch (error) {
      const cancelled = error?.name === 'AbortError';
      this.#status(cancelled ? 'Cancelled.' : `error: ${error?.message ?? error}`, !cancelled);
      this.#setState(cancelled ? 'cancelled' : 'failed');
      this.dispatchEvent(new CustomEvent('stylenet-error', { detail: { error }, bubbles: true }));
      return null;
    } finally {
      this.#controller = null;
      button.textContent = 'Stylize';
      if (!progress.hasAttribute('value')) progress.value = 0;
    }
  }

  #status(text, isError = false) {
    this.#ui.status.textContent = text;
    this.#ui.status.classList.toggle('error', isError);
  }

  // Makes or drops the previews as the attribute says.
  #updatePreviews() {
    if (!this.previews) {
      this.#dropPreviews();
      return;
    }
    if (this.#previews) return;
    const { previews } = this.#ui;
    this.#previews = {};
    const resize = new ResizeObserver(() => this.#resizeAll());
    for (const slot of SLOTS) {
      const canvas = el('canvas', {
        tabIndex: 0,
        role: 'img',
        'aria-label': `${slot} preview: drag or arrow keys orbit, wheel or + and - zoom, 0 resets`,
        'data-slot': slot,
        part: `preview ${slot}-preview`,
      });
      const caption = el('figcaption', {}, slot);
      previews.append(el('figure', {}, canvas, caption));
      this.#previews[slot] = { canvas, caption, preview: createPreview(canvas) };
      attachOrbit(canvas, () => this.#view, (view) => {
        this.#view = view;
        this.#drawAll();
      });
      resize.observe(canvas);
    }
    this.#previews.resize = resize;
    previews.hidden = false;
    for (const slot of SLOTS) if (this.#shown[slot]) this.#show(slot, this.#shown[slot]);
  }

  #dropPreviews() {
    if (!this.#previews) return;
    this.#previews.resize.disconnect();
    for (const slot of SLOTS) this.#previews[slot].preview.dispose();
    this.#previews = null;
    this.#ui.previews.replaceChildren();
    this.#ui.previews.hidden = true;
  }

  // Shows { model, bytes } (or nothing, for null) in `slot`'s preview, captioned with its size.
  async #show(slot, shown) {
    this.#shown[slot] = shown;
    const entry = this.#previews?.[slot];
    if (!entry) return;
    const { preview, caption } = entry;
    if (!shown) {
      preview.clear();
      caption.textContent = slot;
      return;
    }
    try {
      const info = await preview.show(shown.model);
      if (this.#previews?.[slot] !== entry || this.#shown[slot] !== shown) return;
      caption.textContent = `${slot}: ${info.triangles} triangles, ${formatBytes(shown.bytes)}`;
      this.#resize(slot);
      preview.draw(this.#view);
    } catch (error) {
      if (this.#previews?.[slot] !== entry) return;
      caption.textContent = `${slot}: not shown`;
      this.#status(`error: ${slot} preview: ${error?.message ?? error}`, true);
    }
  }

  #resize(slot) {
    const { canvas, preview } = this.#previews[slot];
    const dpr = globalThis.devicePixelRatio || 1;
    const width = Math.max(1, Math.round(canvas.clientWidth * dpr));
    const height = Math.max(1, Math.round(canvas.clientHeight * dpr));
    if (canvas.width !== width || canvas.height !== height) preview.resize(width, height);
  }

  #resizeAll() {
    if (!this.#previews) return;
    for (const slot of SLOTS) this.#resize(slot);
    this.#drawAll();
  }

  // Redraws every preview at most once per frame.
  #drawAll() {
    if (this.#drawPending) return;
    this.#drawPending = true;
    requestAnimationFrame(() => {
      this.#drawPending = false;
      if (!this.#previews) return;
      for (const slot of SLOTS) {
        try {
          this.#previews[slot].preview.draw(this.#view);
        } catch (error) {
          this.#status(`error: ${slot} preview: ${error?.message ?? error}`, true);
        }
      }
    });
  }

  #drawPending = false;

  #setState(state) {
    this.setAttribute('state', state);
  }
}

if (!customElements.get('stylenet-stylizer')) customElements.define('stylenet-stylizer', StylenetStylizer);
