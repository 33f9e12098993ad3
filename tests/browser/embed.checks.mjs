// The embedding API's checks, run by page.test.mjs in its browser: tests/browser/embed.html
// (under a strict CSP) calls stylize() from web/stylenet.js on two Uint8Arrays, a Blob and a
// File, aborts a run, feeds bad input and options; then this drives <stylenet-stylizer>
// through its own file inputs, Stylize and Cancel, and checks its three previews (and that
// previews="false" removes them). Every GLB that comes back must validate.
import { execFile } from 'node:child_process';
import { mkdir, stat } from 'node:fs/promises';
import path from 'node:path';
import { promisify } from 'node:util';
import pngjs from 'pngjs';

const run = promisify(execFile);
// Matches render::preview::BACKGROUND_SRGB8.
const BACKGROUND = [28, 31, 38];

// Share of a screenshot's pixels that are not the preview background.
function coverage(png) {
  const { data, width, height } = pngjs.PNG.sync.read(png);
  let covered = 0;
  for (let i = 0; i < data.length; i += 4) {
    if ([0, 1, 2].some((k) => Math.abs(data[i + k] - BACKGROUND[k]) > 3)) covered++;
  }
  return covered / (width * height);
}

// The element's previews: [slot, coverage of its canvas, caption] each.
async function elementPreviews(element) {
  const out = [];
  for (const canvas of await element.locator('canvas').all()) {
    const slot = await canvas.getAttribute('data-slot');
    const caption = await canvas.evaluate((c) => c.parentElement.querySelector('figcaption').textContent);
    out.push([slot, coverage(await canvas.screenshot()), caption]);
  }
  return out;
}

export async function testEmbed({ context, origin, root, validateGlb, logs }) {
  // The demo pair as GLBs, served from target/ beside the page.
  const dir = path.join(root, 'target/tmp/embed');
  await mkdir(dir, { recursive: true });
  const [sourcePath, targetPath] = [path.join(dir, 'source.glb'), path.join(dir, 'target.glb')];
  await run(path.join(root, 'target/release/stylenet'), ['demo', '--unstyled', '-o', sourcePath, '--target-output', targetPath]);
  const rel = (p) => `/${path.relative(root, p)}`;
  const url = `${origin}/tests/browser/embed.html?source=${rel(sourcePath)}&target=${rel(targetPath)}`;

  const page = await context.newPage();
  const pageLogs = [];
  page.on('console', (m) => pageLogs.push(`console.${m.type()}: ${m.text()}`));
  page.on('pageerror', (e) => pageLogs.push(`pageerror: ${e.message}`));
  try {
    console.log(`embed page: ${url}`);
    await page.goto(url);
    await page.waitForFunction(() => document.body.dataset.done, null, { timeout: 120_000 });
    const r = await page.evaluate(() => window.embedResults);
    if (r.error) throw new Error(`embed page: ${r.error}`);
    if (r.violations.length) throw new Error(`CSP violations: ${r.violations.join('; ')}`);

    if (!r.first.isUint8Array) throw new Error('stylize() did not resolve to a Uint8Array');
    const geometry = r.first.progress.filter((p) => p.phase === 'geometry');
    const steps = geometry.map((p) => p.step);
    if (steps.length !== 10 || steps[9] !== 10 || geometry.some((p) => p.steps !== 10 || !Number.isFinite(p.loss))) {
      throw new Error(`onProgress calls: ${JSON.stringify(r.first.progress)}`);
    }
    // The preparation before them, in parts, then the steps; every report timed, in order.
    const preparation = r.first.progress.filter((p) => p.phase === 'preparation');
    const order = r.first.progress.map((p) => p.phase).join();
    if (
      preparation.length < 2 || preparation.some((p) => p.stage !== 'geometry' || !p.detail || p.steps !== preparation[0].steps) ||
      preparation.map((p) => p.step).join() !== [...preparation.keys()].join() || order !== `${'preparation,'.repeat(preparation.length)}${Array(10).fill('geometry').join()}`
    ) {
      throw new Error(`preparation reports: ${JSON.stringify(r.first.progress)}`);
    }
    let before = 0;
    for (const p of r.first.progress) {
      if (!(p.elapsed >= before && p.phaseElapsed >= 0 && p.phaseElapsed <= p.elapsed && (p.remaining === null || p.remaining >= 0))) {
        throw new Error(`progress timing: ${JSON.stringify(p)} after ${before}`);
      }
      before = p.elapsed;
    }
    if (geometry.at(-1).remaining !== 0 || preparation.at(-1).remaining !== 0 || !(geometry[4].remaining > 0)) {
      throw new Error(`estimates: geometry ${geometry.map((p) => p.remaining)}, preparation ${preparation.map((p) => p.remaining)}`);
    }
    const glb = new Uint8Array(Buffer.from(r.first.glb, 'base64'));
    const warnings = await validateGlb(glb, 'the GLB from stylize()');
    console.log(
      `  ok stylize() on two Uint8Arrays: ${glb.byteLength} bytes, 0 validator errors, ${warnings} warnings; ` +
        `onProgress 1..10 (${Math.round(r.first.ms)} ms, engine start included)`,
    );
    if (!(r.blob.bytes > 0)) throw new Error(`Blob/File input gave ${r.blob.bytes} bytes`);
    console.log(`  ok stylize() on a Blob and a File (${Math.round(r.blob.ms)} ms)`);

    if (r.abort.name !== 'AbortError') throw new Error(`abort gave ${JSON.stringify(r.abort)}`);
    if (r.abort.lastStep > 5) throw new Error(`abort at step 3 stopped only at step ${r.abort.lastStep}`);
    if (r.preAborted.name !== 'AbortError') throw new Error(`pre-aborted signal gave ${JSON.stringify(r.preAborted)}`);
    const seen = r.abortPreparation.seen;
    if (r.abortPreparation.name !== 'AbortError' || seen.some((s) => s.startsWith('geometry')) || seen.at(-1) !== 'preparation:1') {
      throw new Error(`abort during the preparation: ${JSON.stringify(r.abortPreparation)}`);
    }
    console.log(
      `  ok abort rejects with an AbortError (stopped at step ${r.abort.lastStep}; during the preparation, after ` +
        `${seen.join(' ')}); a pre-aborted signal too`,
    );
    const expectations = [
      ['badInput', 'source.glb: '],
      ['badOptions', 'parts is 40'],
      ['typo', 'unknown field `stpes`'],
    ];
    for (const [key, text] of expectations) {
      if (r[key].name === 'resolved' || !r[key].message?.includes(text)) {
        throw new Error(`${key}: ${JSON.stringify(r[key])}, want a message with "${text}"`);
      }
    }
    if (!(r.afterErrors > 0)) throw new Error('stylize() failed after the rejected calls');
    console.log(`  ok bad input and options reject with their message ("${r.badInput.message}"); stylize() works after`);

    // Both stages through the module API.
    const phases = r.texture.phases;
    const geometrySteps = phases.filter((p) => p.startsWith('geometry:'));
    const textureParts = phases.slice(phases.lastIndexOf('geometry:3/3') + 1);
    if (
      geometrySteps.join() !== 'geometry:1/3,geometry:2/3,geometry:3/3' || phases.at(-1) !== 'texture:1/1' ||
      textureParts.slice(0, 2).join() !== 'preparation:0/1,preparation:1/1'
    ) {
      throw new Error(`phases of a stylize with texture: ${phases.join(', ')}`);
    }
    if (!r.texture.differs) throw new Error('the texture stage left the GLB as the geometry-only run made it');
    const texturedGlb = new Uint8Array(Buffer.from(r.texture.glb, 'base64'));
    await validateGlb(texturedGlb, 'the GLB from stylize() with the texture stage');
    console.log(
      `  ok stylize() with the texture stage: weights fetched, progress ${phases.length} calls ending texture:1/1, ` +
        `texture differs from the geometry-only run, valid GLB (${Math.round(r.texture.ms)} ms incl. weights)`,
    );
    if (r.noWeights.name === 'resolved' || !r.noWeights.message?.includes('/no-such-folder/style_') ||
        !r.noWeights.message?.includes('tools/weights.sh')) {
      throw new Error(`a weights folder that is not there: ${JSON.stringify(r.noWeights)}`);
    }
    console.log(`  ok a missing weights folder: "${r.noWeights.message.slice(0, 90)}…"`);

    // The custom element, through its own inputs and button.
    const element = page.locator('stylenet-stylizer');
    await element.locator('input[name=source]').setInputFiles(sourcePath);
    await element.locator('input[name=target]').setInputFiles(targetPath);
    await element.locator('button').click();
    await page.waitForFunction(() => document.querySelector('stylenet-stylizer').state !== 'running', null, {
      timeout: 120_000,
    });
    const state = await element.getAttribute('state');
    if (state !== 'done') throw new Error(`<stylenet-stylizer> ended ${state}: ${await element.locator('.status').textContent()}`);
    // The bytes as the element's `stylenet-done` event gave them (the page's CSP forbids
    // fetching the link's blob: URL, as a portal's might).
    const fromLink = await element.locator('a').evaluate((a) => ({ href: a.href, hidden: a.hidden, download: a.download }));
    if (fromLink.hidden || !fromLink.href.startsWith('blob:') || fromLink.download !== 'stylenet-result.glb') {
      throw new Error(`download link: ${JSON.stringify(fromLink)}`);
    }
    const events = await page.evaluate(() => window.embedElementEvents);
    if (!events.done || events.progress !== 8 || events.preparation < 3 || events.textureProgress < 1 || events.finetuneProgress !== 2) {
      throw new Error(
        `element events: ${events.preparation} preparation, ${events.progress} geometry, ${events.textureProgress} texture and ` +
          `${events.finetuneProgress} fine-tuning progress, done ${!!events.done}`,
      );
    }
    // Its status line names each phase with its time and, mid-phase, what is left.
    const lines = events.status;
    for (const want of ['preparing geometry: ', 'geometry: step 4 / 8', 'texture: ', 'preparing fine-tuning: ', 'fine-tuning: step 1 / 1']) {
      const line = lines.find((l) => l.startsWith(want));
      if (!line || !/\d s in this phase/.test(line)) throw new Error(`element status for "${want}": ${line} (of ${lines.length} lines)`);
    }
    if (!lines.find((l) => l.startsWith('geometry: step 4 / 8')).includes(' left')) throw new Error('no estimate mid-geometry in the element status');
    const elementGlb = new Uint8Array(Buffer.from(events.done, 'base64'));
    await validateGlb(elementGlb, 'the GLB from <stylenet-stylizer>');
    const progress = await element.locator('progress').evaluate((p) => [p.value, p.max]);
    if (progress[0] !== 1 || progress[1] !== 1) throw new Error(`element progress ${progress} (want 1/1: the one fine-tuning step)`);
    console.log(
      `  ok <stylenet-stylizer>: inputs, Stylize, 8 geometry steps, the texture stage, 1 fine-tuning step, download link with a valid GLB ` +
        `(${elementGlb.byteLength} bytes)`,
    );

    // Its three previews show the two inputs and the result, captioned with triangles and size.
    await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
    const shown = await elementPreviews(element);
    const sizes = { source: (await stat(sourcePath)).size, target: (await stat(targetPath)).size, result: elementGlb.byteLength };
    const kb = (n) => `${(n / 1e3).toFixed(n < 1e4 ? 1 : 0)} kB`;
    if (
      shown.map(([slot]) => slot).join() !== 'source,target,result' ||
      shown.some(([slot, cover, caption]) => !(cover > 0.02 && cover < 0.9) || !new RegExp(`^${slot}: \\d+ triangles, ${kb(sizes[slot]).replace('.', '\\.')}$`).test(caption))
    ) {
      throw new Error(`<stylenet-stylizer> previews: ${JSON.stringify(shown)} (sizes ${JSON.stringify(sizes)})`);
    }
    // They orbit together: a drag on the source preview redraws the result one.
    const resultCanvas = element.locator('canvas[data-slot=result]');
    const beforeDrag = await resultCanvas.screenshot();
    const box = await element.locator('canvas[data-slot=source]').boundingBox();
    await page.mouse.move(box.x + box.width / 2, box.y + box.height / 2);
    await page.mouse.down();
    await page.mouse.move(box.x + box.width / 2 + 60, box.y + box.height / 2, { steps: 3 });
    await page.mouse.up();
    await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
    if (Buffer.compare(beforeDrag, await resultCanvas.screenshot()) === 0) throw new Error('dragging the element\'s source preview left its result preview as it was');
    console.log(`  ok <stylenet-stylizer> previews: ${shown.map(([s, c, t]) => `${t} (${(100 * c).toFixed(0)}% covered)`).join('; ')}; orbit together`);

    // Cancel through the element's button.
    await element.evaluate((e) => e.setAttribute('steps', '2000'));
    await element.locator('button').click();
    await page.waitForFunction(() => document.querySelector('stylenet-stylizer').shadowRoot.querySelector('progress').value >= 2, null, {
      timeout: 60_000,
    });
    if ((await element.locator('button').textContent()) !== 'Cancel') throw new Error('the element button did not become Cancel');
    await element.locator('button').click();
    await page.waitForFunction(() => document.querySelector('stylenet-stylizer').state !== 'running', null, { timeout: 30_000 });
    const cancelled = await element.getAttribute('state');
    if (cancelled !== 'cancelled') throw new Error(`<stylenet-stylizer> after Cancel: ${cancelled}`);
    const afterCancel = await page.evaluate(() => window.embedElementEvents.errors);
    if (afterCancel.join() !== 'AbortError') throw new Error(`stylenet-error events: ${afterCancel}`);
    if ((await element.locator('button').textContent()) !== 'Stylize') throw new Error('the element button stayed Cancel');
    console.log('  ok <stylenet-stylizer> Cancel: state "cancelled", button back to Stylize');

    // previews="false" removes the canvases; removing the attribute brings them back, drawn.
    await element.evaluate((e) => e.setAttribute('previews', 'false'));
    const off = await element.evaluate((e) => ({
      canvases: e.shadowRoot.querySelectorAll('canvas').length,
      hidden: e.shadowRoot.querySelector('.previews').hidden,
    }));
    if (off.canvases !== 0 || !off.hidden) throw new Error(`previews="false": ${JSON.stringify(off)}`);
    await element.evaluate((e) => e.removeAttribute('previews'));
    await page.waitForFunction(
      () => [...document.querySelector('stylenet-stylizer').shadowRoot.querySelectorAll('figcaption')].every((c) => c.textContent.includes('triangles')),
      null,
      { timeout: 30_000 },
    );
    await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
    const again = await elementPreviews(element);
    if (again.length !== 3 || again.some(([, cover]) => !(cover > 0.02))) throw new Error(`previews back on: ${JSON.stringify(again)}`);
    console.log('  ok previews="false" removes the element\'s previews; without it they come back drawn');

    // The two 404s of the missing-weights check are expected; nothing else may show.
    const expected404 = (l) => l.includes('status of 404');
    if (pageLogs.filter(expected404).length !== 2) throw new Error(`want the 2 weights 404s:\n${pageLogs.join('\n')}`);
    const errors = pageLogs.filter((l) => (l.startsWith('pageerror') || l.startsWith('console.error')) && !expected404(l));
    if (errors.length) throw new Error(`embed page reported errors:\n${errors.join('\n')}`);
    return { firstMs: Math.round(r.first.ms), blobMs: Math.round(r.blob.ms) };
  } finally {
    logs.push(...pageLogs.map((l) => `[embed] ${l}`));
    await page.close();
  }
}
