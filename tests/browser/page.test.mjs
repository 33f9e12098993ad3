// Browser test of the page in headless Chromium (WebGPU on SwiftShader, no GPU needed).
// Serves the repo root, waits for the demo pair, stylizes it (progress, loss plot, result
// preview, result download), cancels a second run (and a load during it is refused), then
// runs the embedding API's test page (embed.checks.mjs), loads Fox.glb and the three Duck files through
// the file inputs, checks both previews show real images, downloads the re-exported GLB and
// validates it, then feeds a corrupt file and checks the error names it and nothing is lost.
//
// Usage: tools/build-web.sh && npm run test:browser
// Env: STYLENET_ASSETS (default ../shared/assets/gltf beside the repo), CI=true makes missing
// assets a failure, CHROMIUM (default /usr/bin/chromium).
import { mkdtemp, readFile, rm, writeFile, stat } from 'node:fs/promises';
import { existsSync } from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { randomBytes } from 'node:crypto';
import pngjs from 'pngjs';
import validator from 'gltf-validator';
import { testEmbed } from './embed.checks.mjs';
import { launchChromium, serve } from './harness.mjs';

const { PNG } = pngjs;

const ROOT = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
const ASSETS = process.env.STYLENET_ASSETS ?? path.resolve(ROOT, '../shared/assets/gltf');
const CI = process.env.CI === 'true';
// Matches render::preview::BACKGROUND_SRGB8.
const BACKGROUND = [28, 31, 38];

// The page is served by the CLI's own `stylenet serve` (harness.mjs), so the test covers it too.

// Playwright's screenshots, decoded to RGBA.
function decodePng(buf) {
  const png = PNG.sync.read(buf);
  return { width: png.width, height: png.height, rgba: png.data };
}

// What a canvas shows on screen, and whether it is a real render: the right size, background
// at the corners, a plausible share of model pixels, and many distinct colours (texture and
// lighting). A blank, uniform or unpainted canvas fails every one of these but the size.
async function inspectCanvas(page, slot) {
  const canvas = page.locator(`#${slot}-canvas`);
  const dims = await canvas.evaluate((c) => ({
    width: c.width,
    height: c.height,
    expectWidth: Math.max(1, Math.round(c.clientWidth * devicePixelRatio)),
    expectHeight: Math.max(1, Math.round(c.clientHeight * devicePixelRatio)),
  }));
  const png = decodePng(await canvas.screenshot());
  let covered = 0;
  const colours = new Set();
  let hash = 0;
  for (let i = 0; i < png.rgba.length; i += 4) {
    const px = [png.rgba[i], png.rgba[i + 1], png.rgba[i + 2]];
    if (px.some((v, k) => Math.abs(v - BACKGROUND[k]) > 3)) {
      covered++;
      colours.add((px[0] >> 4) * 256 + (px[1] >> 4) * 16 + (px[2] >> 4));
    }
    hash = (hash * 31 + px[0] + px[1] * 7 + px[2] * 13) >>> 0;
  }
  const corner = [png.rgba[0], png.rgba[1], png.rgba[2]];
  return {
    ...dims,
    shotWidth: png.width,
    shotHeight: png.height,
    coverage: covered / (png.width * png.height),
    colours: colours.size,
    corner,
    hash,
  };
}

function assertRendered(stats, what) {
  const problems = [];
  if (stats.width !== stats.expectWidth || stats.height !== stats.expectHeight) {
    problems.push(`canvas is ${stats.width}x${stats.height}, layout wants ${stats.expectWidth}x${stats.expectHeight}`);
  }
  if (Math.abs(stats.shotWidth - stats.width) > 1 || Math.abs(stats.shotHeight - stats.height) > 1) {
    problems.push(`on screen ${stats.shotWidth}x${stats.shotHeight}, canvas ${stats.width}x${stats.height}`);
  }
  if (stats.corner.some((v, k) => Math.abs(v - BACKGROUND[k]) > 3)) {
    problems.push(`corner ${stats.corner} is not the preview background ${BACKGROUND} (nothing drawn?)`);
  }
  if (!(stats.coverage > 0.02 && stats.coverage < 0.9)) problems.push(`coverage ${stats.coverage.toFixed(3)}`);
  if (stats.colours < 20) problems.push(`only ${stats.colours} distinct colours`);
  if (problems.length) throw new Error(`${what}: ${problems.join('; ')}`);
  console.log(
    `  ok ${what}: ${stats.width}x${stats.height}, coverage ${stats.coverage.toFixed(3)}, ${stats.colours} colours`,
  );
}

const bodyData = (page, key) => page.evaluate((k) => document.body.dataset[k] ?? null, key);

async function main() {
  if (!existsSync(path.join(ROOT, 'web/pkg/stylenet.js'))) {
    throw new Error('web/pkg is missing: build the page first with tools/build-web.sh');
  }
  const haveAssets = existsSync(path.join(ASSETS, 'Fox.glb')) && existsSync(path.join(ASSETS, 'Duck/Duck.gltf'));
  if (!haveAssets) {
    if (CI) throw new Error(`sample models not found at ${ASSETS} (set STYLENET_ASSETS)`);
    console.log(`\n*** SKIPPING the Fox/Duck steps: sample models not found at ${ASSETS} (set STYLENET_ASSETS) ***\n`);
  }

  const server = await serve(ROOT);
  const url = `http://127.0.0.1:${server.port}/index.html`;
  const tmp = await mkdtemp(path.join(os.tmpdir(), 'stylenet-page-'));
  const context = await launchChromium(path.join(tmp, 'profile'), {
    viewport: { width: 1100, height: 800 },
    acceptDownloads: true,
  });
  const logs = [];
  const timings = {};
  try {
    const page = context.pages()[0] ?? (await context.newPage());
    page.on('console', (m) => logs.push(`console.${m.type()}: ${m.text()}`));
    page.on('pageerror', (e) => logs.push(`pageerror: ${e.message}`));

    console.log(`page: ${url}`);
    const t0 = Date.now();
    await page.goto(url);
    await page.waitForFunction(() => document.body.dataset.ready, null, { timeout: 120_000 });
    const ready = await bodyData(page, 'ready');
    if (ready !== '1') throw new Error(`page not ready (${ready}): ${await page.textContent('#status')}`);
    timings.demo = Date.now() - t0;
    timings.demoInPage = Number(await bodyData(page, 'demoMs'));
    console.log(`  ok demo drawn: ${timings.demo} ms from goto (${timings.demoInPage} ms after navigation start, in page)`);
    const ids = await page.$$eval('input[type=file]', (els) => els.map((e) => e.id));
    if (ids.join() !== 'source-input,target-input') throw new Error(`file inputs in DOM order: ${ids}`);
    const demoSource = await inspectCanvas(page, 'source');
    assertRendered(demoSource, 'demo source preview');
    assertRendered(await inspectCanvas(page, 'target'), 'demo target preview');

    timings.stylize = await testStylize(page, tmp, demoSource);
    await testCancel(page, tmp);
    timings.embed = await testEmbed({ context, origin: `http://127.0.0.1:${server.port}`, root: ROOT, validateGlb, logs });

    let expectSource = await bodyData(page, 'loadedSource');
    if (haveAssets) {
      // The heaviest shared model (14K triangles, 4 textures), timed first: import + preview.
      let t = Date.now();
      await page.setInputFiles('#source-input', path.join(ASSETS, 'GlassVaseFlowers.glb'));
      await waitLoaded(page, 'loadedSource', 'GlassVaseFlowers.glb');
      timings.vase = Date.now() - t;
      timings.vaseInPage = Number(await bodyData(page, 'loadMsSource'));
      assertRendered(await inspectCanvas(page, 'source'), 'GlassVaseFlowers preview');
      console.log(`  ok GlassVaseFlowers.glb loaded and drawn: ${timings.vase} ms (${timings.vaseInPage} ms in page)`);
      t = Date.now();
      await page.setInputFiles('#source-input', path.join(ASSETS, 'Fox.glb'));
      await waitLoaded(page, 'loadedSource', 'Fox.glb');
      timings.fox = Date.now() - t;
      timings.foxInPage = Number(await bodyData(page, 'loadMsSource'));
      console.log(`  ok Fox.glb loaded and drawn: ${timings.fox} ms (${timings.foxInPage} ms in page)`);
      t = Date.now();
      await page.setInputFiles(
        '#target-input',
        ['Duck.gltf', 'Duck0.bin', 'DuckCM.png'].map((f) => path.join(ASSETS, 'Duck', f)),
      );
      await waitLoaded(page, 'loadedTarget', 'Duck.gltf');
      timings.duck = Date.now() - t;
      console.log(`  ok Duck (3 files) loaded and drawn: ${timings.duck} ms`);
      const fox = await inspectCanvas(page, 'source');
      assertRendered(fox, 'Fox preview');
      if (fox.hash === demoSource.hash) throw new Error('source preview did not change after loading Fox.glb');
      assertRendered(await inspectCanvas(page, 'target'), 'Duck preview');
      const status = await page.textContent('#status');
      if (!/Duck\.gltf: \d+ triangles, \d+ vertices/.test(status)) throw new Error(`status: ${status}`);

      // The same three files dropped on the target zone (a synthetic drop: Chromium gives such
      // drops no file-system entries, so this exercises the flat-files path of the handler).
      const duckFiles = await Promise.all(
        ['Duck.gltf', 'Duck0.bin', 'DuckCM.png'].map(async (name) => ({
          name,
          base64: (await readFile(path.join(ASSETS, 'Duck', name))).toString('base64'),
        })),
      );
      await page.evaluate((files) => {
        delete document.body.dataset.loadedTarget;
        const dt = new DataTransfer();
        for (const { name, base64 } of files) {
          const bytes = Uint8Array.from(atob(base64), (c) => c.charCodeAt(0));
          dt.items.add(new File([bytes], name));
        }
        const zone = document.getElementById('target-drop');
        zone.dispatchEvent(new DragEvent('drop', { dataTransfer: dt, bubbles: true, cancelable: true }));
      }, duckFiles);
      await waitLoaded(page, 'loadedTarget', 'Duck.gltf');
      console.log('  ok Duck dropped on the target zone loads');
      expectSource = 'Fox.glb';
    }

    // Orbit (drag) and zoom (wheel) redraw the source preview from elsewhere.
    {
      const still = await inspectCanvas(page, 'source');
      const box = await page.locator('#source-canvas').boundingBox();
      const [cx, cy] = [box.x + box.width / 2, box.y + box.height / 2];
      await page.mouse.move(cx, cy);
      await page.mouse.down();
      await page.mouse.move(cx + 80, cy + 20, { steps: 4 });
      await page.mouse.up();
      await page.mouse.wheel(0, -300);
      // Redraws happen on the next animation frame.
      await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
      const moved = await inspectCanvas(page, 'source');
      assertRendered(moved, 'source preview after orbit and zoom');
      if (moved.hash === still.hash) throw new Error('dragging and scrolling did not change the source preview');
      // Double-click resets the view, so later comparisons see the framed model again.
      await page.mouse.dblclick(cx, cy);
      await page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));
    }

    // Download the re-exported source and validate it (loading Fox dropped the demo's result;
    // without the sample models the result is still there and is what Download gives).
    if (haveAssets && (await bodyData(page, 'resultShown'))) throw new Error('loading Fox.glb kept the stale result');
    const wantName = (await bodyData(page, 'resultShown')) ? 'stylenet-result.glb' : 'stylenet-source.glb';
    const [download] = await Promise.all([page.waitForEvent('download', { timeout: 60_000 }), page.click('#download')]);
    if (download.suggestedFilename() !== wantName) {
      throw new Error(`download named ${download.suggestedFilename()}`);
    }
    const saved = path.join(tmp, 'stylenet-source.glb');
    await download.saveAs(saved);
    const glb = new Uint8Array(await readFile(saved));
    const report = await validator.validateBytes(glb, {
      maxIssues: 20,
      externalResourceFunction: () => Promise.reject(new Error('a downloaded GLB must be self-contained')),
    });
    const { numErrors, numWarnings } = report.issues;
    if (numErrors !== 0) {
      const errors = report.issues.messages.filter((m) => m.severity === 0);
      throw new Error(`downloaded GLB has ${numErrors} validator errors: ${JSON.stringify(errors.slice(0, 5))}`);
    }
    console.log(`  ok download: ${(await stat(saved)).size} bytes, 0 validator errors, ${numWarnings} warnings`);

    // A corrupt file: the error names it and the previous models stay.
    const bad = path.join(tmp, 'bad.glb');
    await writeFile(bad, randomBytes(4096));
    const before = await inspectCanvas(page, 'source');
    await page.setInputFiles('#source-input', bad);
    await page.waitForFunction(
      () => {
        const s = document.getElementById('status');
        return s.classList.contains('error') && s.textContent.includes('bad.glb');
      },
      null,
      { timeout: 30_000 },
    );
    const errorText = await page.textContent('#status');
    if (!errorText.startsWith('error: bad.glb: ')) throw new Error(`error message: ${errorText}`);
    console.log(`  ok corrupt file reported: "${errorText}"`);
    const loaded = await bodyData(page, 'loadedSource');
    if (loaded !== expectSource) throw new Error(`data-loaded-source is ${loaded} after a failed load, want ${expectSource}`);
    const after = await inspectCanvas(page, 'source');
    assertRendered(after, 'source preview after the failed load');
    if (after.hash !== before.hash) console.log('  note: source preview changed slightly after the failed load');
    assertRendered(await inspectCanvas(page, 'target'), 'target preview after the failed load');

    // Every case of the native bad-input corpus (written by `cargo test --test bad_input`):
    // a specific message naming the file, and the page keeps what it had.
    const corpusDir = path.join(ROOT, 'target/tmp/bad-input-cli');
    if (!existsSync(path.join(corpusDir, 'manifest.json'))) {
      if (CI) throw new Error(`${corpusDir}/manifest.json missing: run cargo test --release --test bad_input first`);
      console.log('\n*** SKIPPING the bad-input corpus: run cargo test --release --test bad_input first ***\n');
    } else {
      const corpus = JSON.parse(await readFile(path.join(corpusDir, 'manifest.json'), 'utf8'));
      for (const c of corpus) {
        await page.setInputFiles('#source-input', c.files.map((f) => path.join(corpusDir, c.dir, f)));
        const want = `error: ${c.main}: `;
        try {
          await page.waitForFunction((w) => document.getElementById('status').textContent.startsWith(w), want, {
            timeout: 30_000,
          });
        } catch (e) {
          throw new Error(`${c.main}: no error shown; status: ${await page.textContent('#status')}`);
        }
        const text = await page.textContent('#status');
        if (!text.includes(c.expected)) throw new Error(`${c.main}: status "${text}" lacks "${c.expected}"`);
        const still = await bodyData(page, 'loadedSource');
        if (still !== expectSource) throw new Error(`${c.main}: data-loaded-source became ${still}`);
      }
      assertRendered(await inspectCanvas(page, 'source'), `source preview after ${corpus.length} bad inputs`);
      assertRendered(await inspectCanvas(page, 'target'), `target preview after ${corpus.length} bad inputs`);
      console.log(`  ok ${corpus.length} bad inputs each reported with its file and problem; models kept`);
    }

    const errors = logs.filter((l) => l.startsWith('pageerror') || l.startsWith('console.error'));
    if (errors.length) throw new Error(`page reported errors:\n${errors.join('\n')}`);

    // A panic inside the module: the page re-instantiates it and reloads the user's models.
    const expectTarget = await bodyData(page, 'loadedTarget');
    await page.evaluate(() => window.stylenetTestHooks.panic());
    await page.waitForFunction(() => document.body.dataset.recoveries === '1', null, { timeout: 60_000 });
    const recovered = [await bodyData(page, 'loadedSource'), await bodyData(page, 'loadedTarget')];
    if (recovered[0] !== expectSource || recovered[1] !== expectTarget) {
      throw new Error(`after the panic the page shows ${recovered}, want ${[expectSource, expectTarget]}`);
    }
    const recoveredStatus = await page.textContent('#status');
    if (!recoveredStatus.includes('crashed') || !recoveredStatus.includes('reloaded your models')) {
      throw new Error(`after the panic the status says: ${recoveredStatus}`);
    }
    assertRendered(await inspectCanvas(page, 'source'), 'source preview after the panic');
    assertRendered(await inspectCanvas(page, 'target'), 'target preview after the panic');
    if (haveAssets) {
      await page.setInputFiles('#source-input', path.join(ASSETS, 'KenneyAlien.glb'));
      await waitLoaded(page, 'loadedSource', 'KenneyAlien.glb');
    }
    console.log('  ok a panic in the module: restarted, models reloaded, loading works again');

    // A panic inside a running stylize: the run ends, the module restarts with the models, and
    // Stylize works again.
    const loadedNow = [await bodyData(page, 'loadedSource'), await bodyData(page, 'loadedTarget')];
    await setOptions(page, { ...QUICK, steps: 3, texture: false });
    await page.evaluate(() => window.stylenetTestHooks.panicInNextStep());
    await page.click('#stylize');
    await page.waitForFunction(() => document.body.dataset.recoveries === '2', null, { timeout: 60_000 });
    if ((await bodyData(page, 'stylize')) !== 'failed') throw new Error(`run state after its panic: ${await bodyData(page, 'stylize')}`);
    if ((await page.textContent('#stylize')).trim() !== 'Stylize') throw new Error('the button stayed Cancel after the panic');
    const reloaded = [await bodyData(page, 'loadedSource'), await bodyData(page, 'loadedTarget')];
    if (reloaded.join() !== loadedNow.join()) throw new Error(`after the in-run panic the page shows ${reloaded}`);
    await page.click('#stylize');
    await page.waitForFunction(() => ['done', 'failed', 'cancelled'].includes(document.body.dataset.stylize), null, {
      timeout: 60_000,
    });
    if ((await bodyData(page, 'stylize')) !== 'done') throw new Error(`run after the panic: ${await page.textContent('#status')}`);
    assertRendered(await inspectCanvas(page, 'result'), 'result preview after the in-run panic');
    console.log('  ok a panic inside a running stylize: run ended, module restarted, models kept, Stylize works again');

    // Without WebGPU the page must say so in the status area.
    const bare = await context.newPage();
    await bare.addInitScript(() => Object.defineProperty(Navigator.prototype, 'gpu', { get: () => undefined }));
    await bare.goto(url);
    await bare.waitForFunction(() => document.body.dataset.ready, null, { timeout: 30_000 });
    const noGpu = await bare.textContent('#status');
    const noGpuIsError = await bare.$eval('#status', (s) => s.classList.contains('error'));
    if (!noGpuIsError || !noGpu.includes('WebGPU is not available')) throw new Error(`without WebGPU: ${noGpu}`);
    await bare.close();
    console.log('  ok without WebGPU the status says so');

    timings.bench = await testBenchPage(context, `http://127.0.0.1:${server.port}`);

    if (process.env.STYLENET_PAGE_SHOT) await page.screenshot({ path: process.env.STYLENET_PAGE_SHOT, fullPage: true });

    console.log('\ntimings (headless Chromium, WebGPU on SwiftShader):');
    console.log(`  page load to demo drawn: ${timings.demo} ms`);
    const st = timings.stylize;
    console.log(
      `  stylize of the demo pair (${st.steps} steps, ${st.points} points, ${st.parts} parts): ` +
        `${st.ms} ms in page, ${st.stepsPerSecond} steps/s after preparation`,
    );
    console.log(
      `  embedding API: first stylize() (engine start + 10 steps, 256 points) ${timings.embed.firstMs} ms, ` +
        `second ${timings.embed.blobMs} ms`,
    );
    console.log(`  web/bench.html at 16^2, 1 run: transformer forward ${timings.bench.toFixed(1)} ms`);
    if (haveAssets) {
      console.log(`  Fox.glb load + draw: ${timings.fox} ms; Duck: ${timings.duck} ms; GlassVaseFlowers: ${timings.vase} ms`);
    }
    console.log(haveAssets ? '\nPASS' : '\nPASS (Fox/Duck steps SKIPPED)');
  } catch (e) {
    console.error(`\nFAIL: ${e.message}`);
    if (logs.length) console.error(`page log:\n  ${logs.slice(-40).join('\n  ')}`);
    process.exitCode = 1;
  } finally {
    await context.close().catch(() => {});
    server.close();
    await rm(tmp, { recursive: true, force: true }).catch(() => {});
  }
}

// web/bench.html (benchStyle() from the embedding API): a tiny run gives positive figures for
// the predictor and the transformer in its table, and a bad size is refused with a message in
// the status, leaving the page usable. Returns the transformer's forward ms.
async function testBenchPage(context, origin) {
  const page = await context.newPage();
  try {
    await page.goto(`${origin}/web/bench.html?run=1&sizes=16&runs=1`);
    await page.waitForFunction(() => document.body.dataset.done || document.body.dataset.error, null, {
      timeout: 180_000,
    });
    const error = await page.evaluate(() => document.body.dataset.error);
    if (error) throw new Error(`bench page: ${error}`);
    const rows = await page.$$eval('#figures tbody tr', (trs) => trs.map((tr) => [...tr.cells].map((c) => c.textContent)));
    const ms = (name) => Number(rows.find(([n]) => n.startsWith(name))?.[1]);
    const [predictor, transformer] = [ms('predictor 256^2 forward'), ms('transformer 16^2 forward')];
    if (!(predictor > 0 && transformer > 0) || rows.length !== 4) {
      throw new Error(`bench page figures: ${JSON.stringify(rows)}`);
    }
    await page.fill('#sizes', '15');
    await page.click('#run');
    await page.waitForFunction(() => document.body.dataset.error, null, { timeout: 30_000 });
    const status = await page.textContent('#status');
    if (!status.includes('bench size 15') || (await page.isDisabled('#run'))) {
      throw new Error(`bench page with size 15: "${status}"`);
    }
    console.log(`  ok web/bench.html: predictor ${predictor} ms, transformer at 16^2 ${transformer} ms; size 15 refused`);
    return transformer;
  } finally {
    await page.close();
  }
}

// Options for the browser runs: SwiftShader is slow, so few steps and points.
const QUICK = { steps: 15, points: 512, parts: 8, seed: 3, geometry: true, texture: true, size: 256, finetune: 1 };

async function setOptions(page, options) {
  for (const [key, value] of Object.entries(options)) {
    if (typeof value === 'boolean') await page.setChecked(`#opt-${key}`, value);
    else if (key === 'size') await page.selectOption(`#opt-${key}`, String(value));
    else await page.fill(`#opt-${key}`, String(value));
  }
}

async function validateGlb(bytes, what) {
  const report = await validator.validateBytes(bytes, {
    maxIssues: 20,
    externalResourceFunction: () => Promise.reject(new Error('a downloaded GLB must be self-contained')),
  });
  const { numErrors, numWarnings } = report.issues;
  if (numErrors !== 0) {
    const errors = report.issues.messages.filter((m) => m.severity === 0);
    throw new Error(`${what} has ${numErrors} validator errors: ${JSON.stringify(errors.slice(0, 5))}`);
  }
  return numWarnings;
}

// Stylize on what the page shows: the progress reaches its max, the loss plot drew, the
// result preview is a real render that differs from the source's, Download gives the result.
async function testStylize(page, tmp, sourceStats) {
  await setOptions(page, QUICK);
  const t = Date.now();
  await page.click('#stylize');
  if ((await page.textContent('#stylize')).trim() !== 'Cancel') throw new Error('Stylize did not become Cancel');
  try {
    await page.waitForFunction(() => ['done', 'failed', 'cancelled'].includes(document.body.dataset.stylize), null, {
      timeout: 120_000,
    });
  } catch (e) {
    throw new Error(`stylize did not finish: ${await page.textContent('#status')}`);
  }
  const state = await bodyData(page, 'stylize');
  if (state !== 'done') throw new Error(`stylize ended ${state}: ${await page.textContent('#status')}`);
  const wall = Date.now() - t;
  const progress = await page.$eval('#progress', (p) => ({ value: p.value, max: p.max }));
  if (progress.max !== QUICK.steps || progress.value !== QUICK.steps) {
    throw new Error(`progress ${progress.value}/${progress.max}, want ${QUICK.steps}/${QUICK.steps}`);
  }
  // The texture stage ran after the geometric one: its progress text, and the result says what
  // it restyled.
  const progressText = await page.textContent('#progress-text');
  if (!progressText.startsWith('fine-tuning: step 1 / 1, loss ')) throw new Error(`progress text: ${progressText}`);
  if ((await bodyData(page, 'finetuneStep')) !== '1/1') throw new Error(`fine-tuning progress ${await bodyData(page, 'finetuneStep')}`);
  if ((await bodyData(page, 'textureImages')) !== '1/1') throw new Error(`texture progress ${await bodyData(page, 'textureImages')}`);
  const resultInfo = await page.textContent('#result-info');
  if (
    !resultInfo.includes('texture: 1 image(s) restyled at 256 px') ||
    !resultInfo.includes('geometry: fit mode') ||
    !resultInfo.includes('fine-tuning: 1 steps over 4 views of 128 px')
  ) {
    throw new Error(`result info: ${resultInfo}`);
  }
  if ((await page.textContent('#stylize')).trim() !== 'Stylize') throw new Error('Cancel did not turn back into Stylize');
  // The plot's stroke is the accent colour (#6aa7ff); count its pixels and the columns they span.
  const plot = await page.$eval('#loss-plot', (c) => {
    const { data, width } = c.getContext('2d').getImageData(0, 0, c.width, c.height);
    const columns = new Set();
    let stroke = 0;
    for (let i = 0; i < data.length; i += 4) {
      if (data[i + 2] > 180 && data[i] < 160 && data[i + 1] > 120) {
        stroke++;
        columns.add((i / 4) % width);
      }
    }
    return { stroke, columns: columns.size, width };
  });
  if (Number(await bodyData(page, 'lossPoints')) !== QUICK.steps) {
    throw new Error(`loss plot has ${await bodyData(page, 'lossPoints')} points, want ${QUICK.steps}`);
  }
  if (plot.columns < plot.width / 2) throw new Error(`loss plot line spans ${plot.columns} of ${plot.width} columns`);
  const result = await inspectCanvas(page, 'result');
  assertRendered(result, 'result preview');
  if (result.hash === sourceStats.hash) throw new Error('the result preview is identical to the source preview');
  const status = await page.textContent('#status');
  if (!status.startsWith('Stylized in')) throw new Error(`status after stylize: ${status}`);
  const ms = Number(await bodyData(page, 'stylizeMs'));
  const stepsPerSecond = Number(await bodyData(page, 'stepsPerSecond'));
  console.log(
    `  ok stylize ${QUICK.steps} steps: progress ${progress.value}/${progress.max}, loss plot over ` +
      `${plot.columns} columns, result differs from source (${wall} ms wall, ${stepsPerSecond} steps/s)`,
  );

  const [download] = await Promise.all([page.waitForEvent('download', { timeout: 60_000 }), page.click('#download')]);
  if (download.suggestedFilename() !== 'stylenet-result.glb') {
    throw new Error(`result download named ${download.suggestedFilename()}`);
  }
  const saved = path.join(tmp, 'stylenet-result.glb');
  await download.saveAs(saved);
  const warnings = await validateGlb(new Uint8Array(await readFile(saved)), 'the result GLB');
  console.log(`  ok result download: ${(await stat(saved)).size} bytes, 0 validator errors, ${warnings} warnings`);
  return { ms, stepsPerSecond, ...QUICK };
}

// A second, long run: a load during it is refused, Cancel stops it, and the page keeps its
// models and the previous result and can stylize again.
async function testCancel(page, tmp) {
  await setOptions(page, { ...QUICK, steps: 2000, texture: false });
  const before = await inspectCanvas(page, 'result');
  await page.click('#stylize');
  await page.waitForFunction(() => Number(document.body.dataset.stylizeStep) >= 2, null, { timeout: 60_000 });
  const loadedBefore = await bodyData(page, 'loadedSource');
  const early = path.join(tmp, 'during-run.glb');
  await writeFile(early, randomBytes(64));
  await page.setInputFiles('#source-input', early);
  await page.waitForFunction(() => document.getElementById('status').textContent.includes('a stylize is running'), null, {
    timeout: 10_000,
  });
  if ((await bodyData(page, 'loadedSource')) !== loadedBefore) throw new Error('a load during a stylize changed the source');
  await page.click('#stylize');
  await page.waitForFunction(() => document.body.dataset.stylize !== 'running', null, { timeout: 30_000 });
  const state = await bodyData(page, 'stylize');
  if (state !== 'cancelled') throw new Error(`after Cancel the run is ${state}: ${await page.textContent('#status')}`);
  const status = await page.textContent('#status');
  if (!status.includes('cancelled')) throw new Error(`status after Cancel: ${status}`);
  if (Number(await bodyData(page, 'stylizeStep')) >= 2000) throw new Error('Cancel did not stop the run early');
  if ((await page.textContent('#stylize')).trim() !== 'Stylize') throw new Error('Cancel did not turn back into Stylize');
  if ((await bodyData(page, 'resultShown')) !== '1') throw new Error('the previous result was dropped by Cancel');
  const after = await inspectCanvas(page, 'result');
  assertRendered(after, 'result preview after Cancel');
  if (after.hash !== before.hash) console.log('  note: result preview changed slightly after Cancel');
  console.log(`  ok Cancel at step ${await bodyData(page, 'stylizeStep')}: load during the run refused, models and result kept`);

  // A run that fails (bad options) shows the error and keeps everything; the next run works.
  await setOptions(page, { ...QUICK, parts: 0 });
  await page.click('#stylize');
  await page.waitForFunction(() => document.body.dataset.stylize === 'failed', null, { timeout: 10_000 });
  const failed = await page.textContent('#status');
  if (!failed.startsWith('error: stylize options: parts is 0')) throw new Error(`status after bad options: ${failed}`);
  if ((await bodyData(page, 'resultShown')) !== '1') throw new Error('the previous result was dropped by a failed run');
  await setOptions(page, { ...QUICK, steps: 3, texture: false });
  await page.click('#stylize');
  await page.waitForFunction(() => ['done', 'failed', 'cancelled'].includes(document.body.dataset.stylize), null, {
    timeout: 60_000,
  });
  if ((await bodyData(page, 'stylize')) !== 'done') throw new Error(`run after Cancel: ${await page.textContent('#status')}`);
  assertRendered(await inspectCanvas(page, 'result'), 'result preview of the run after Cancel');
  console.log(`  ok bad options reported ("${failed}"), result kept; a 3-step run after them works`);
  await setOptions(page, QUICK);
}

async function waitLoaded(page, key, name) {
  try {
    await page.waitForFunction(([k, n]) => document.body.dataset[k] === n, [key, name], { timeout: 120_000 });
  } catch (e) {
    throw new Error(`${name} did not load: ${await page.textContent('#status')}`);
  }
}

main().catch((e) => {
  console.error(`FAIL: ${e.stack ?? e}`);
  process.exitCode = 1;
});
