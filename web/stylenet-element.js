// <stylenet-stylizer>: a drop-in stylizer for other pages, built on stylize() from stylenet.js.
//
//   <script type="module" src="/path/to/web/stylenet-element.js"></script>
//   <stylenet-stylizer steps="40" parts="8" points="2048" seed="1"></stylenet-stylizer>
//
// Two file inputs (source, target; several files at once are one multi-file .gltf), a Stylize
// button that becomes Cancel while running, a progress bar and a download link for the result.
// Attributes: parts, steps, points, seed, size, finetune-steps (numbers), geometry and texture ("false" turns a
// stage off), weights (the folder of the style network's files): the options of stylize;
// absent ones take its defaults. Events (bubbling): `stylenet-progress` {step, steps, loss,
// phase}, `stylenet-done`
// {glb: Uint8Array, url}, `stylenet-error` {error} (also after a cancel, with an AbortError).
// State for scripts and tests: the `state` property and attribute ("idle", "running", "done",
// "cancelled", "failed"). Styles come from a constructed stylesheet, not a <style> element, so
// a CSP without 'unsafe-inline' styles is fine; see stylenet.js for the CSP the module needs.
import { stylize } from './stylenet.js';

const NUMBER_ATTRIBUTES = ['parts', 'steps', 'points', 'seed', 'size', 'finetune-steps'];
const STAGE_ATTRIBUTES = ['geometry', 'texture'];
const OPTION_ATTRIBUTES = [...NUMBER_ATTRIBUTES, ...STAGE_ATTRIBUTES, 'weights'];

const SHEET_TEXT = `
  :host { display: block; font: inherit; }
  .row { display: flex; flex-wrap: wrap; gap: 0.5rem 1rem; align-items: center; margin: 0.25rem 0; }
  progress { flex: 1; min-width: 8rem; }
  .status { margin: 0.25rem 0; min-height: 1.4em; white-space: pre-line; }
  .status.error { color: #e5484d; }
  a[hidden] { display: none; }
  .note { opacity: 0.75; font-size: 0.9em; margin: 0.25rem 0; }
`;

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
  static observedAttributes = OPTION_ATTRIBUTES;

  #controller = null;
  #url = null;
  #ui = null;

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
    root.append(
      el('div', { className: 'row' }, el('label', {}, 'Source ', source), el('label', {}, 'Target ', target)),
      el('div', { className: 'row' }, button, progress, link),
      status,
      el('p', { className: 'note' }, "Geometry (fit mode), then texture (restyled after the target's)."),
    );
    this.#ui = { source, target, button, progress, status, link };
    button.addEventListener('click', () => (this.#controller ? this.cancel() : this.run()));
  }

  connectedCallback() {
    // Not in the constructor: an element made by createElement must not gain attributes there.
    if (!this.hasAttribute('state')) this.#setState('idle');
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

  attributeChangedCallback() {
    // Options are read when a run starts; nothing to redraw.
  }

  disconnectedCallback() {
    this.cancel();
  }

  cancel() {
    this.#controller?.abort();
  }

  /** Stylizes the chosen files; resolves to the GLB bytes, or null when it failed or was cancelled. */
  async run() {
    const { source, target, button, progress, status, link } = this.#ui;
    if (this.#controller) return null;
    if (source.files.length === 0 || target.files.length === 0) {
      this.#show('error: choose a source and a target model first', true);
      return null;
    }
    const one = (input) => (input.files.length === 1 ? input.files[0] : [...input.files]);
    const controller = new AbortController();
    this.#controller = controller;
    button.textContent = 'Cancel';
    progress.removeAttribute('value'); // indeterminate while preparing
    this.#show('Stylizing…');
    this.#setState('running');
    try {
      const glb = await stylize({
        source: one(source),
        target: one(target),
        options: this.options,
        weights: this.getAttribute('weights') ?? undefined,
        signal: controller.signal,
        onProgress: ({ step, steps, loss, phase }) => {
          progress.max = steps;
          progress.value = step;
          this.#show(
            phase === 'texture'
              ? `texture: ${step} of ${steps} image(s) restyled`
              : `${phase === 'finetune' ? 'fine-tuning ' : ''}step ${step} / ${steps}, loss ${loss.toFixed(4)}`,
          );
          this.dispatchEvent(new CustomEvent('stylenet-progress', { detail: { step, steps, loss, phase }, bubbles: true }));
        },
      });
      if (this.#url) URL.revokeObjectURL(this.#url);
      this.#url = URL.createObjectURL(new Blob([glb], { type: 'model/gltf-binary' }));
      link.href = this.#url;
      link.hidden = false;
      this.#show(`Done: ${glb.byteLength} bytes.`);
      this.#setState('done');
      this.dispatchEvent(new CustomEvent('stylenet-done', { detail: { glb, url: this.#url }, bubbles: true }));
      return glb;
    } catch (error) {
      const cancelled = error?.name === 'AbortError';
      this.#show(cancelled ? 'Cancelled.' : `error: ${error?.message ?? error}`, !cancelled);
      this.#setState(cancelled ? 'cancelled' : 'failed');
      this.dispatchEvent(new CustomEvent('stylenet-error', { detail: { error }, bubbles: true }));
      return null;
    } finally {
      this.#controller = null;
      button.textContent = 'Stylize';
      if (!progress.hasAttribute('value')) progress.value = 0;
    }
  }

  #show(text, isError = false) {
    this.#ui.status.textContent = text;
    this.#ui.status.classList.toggle('error', isError);
  }

  #setState(state) {
    this.setAttribute('state', state);
  }
}

if (!customElements.get('stylenet-stylizer')) customElements.define('stylenet-stylizer', StylenetStylizer);
