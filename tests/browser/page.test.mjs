// Browser test of the page in headless Chromium (WebGPU on SwiftShader, no GPU needed).
// Serves the repo root, waits for the demo pair (Download disabled: no result yet), stylizes it
// (progress, loss plot, result preview, Download enabled and labelled with the result's size),
// checks the viewer (compare view, synced cameras, wireframe, keyboard orbit), cancels a second
// run (options and Download locked during it, a load during it refused at its drop zone), then
// runs the embedding API's test page (embed.checks.mjs), loads Fox.glb and the three Duck files
// through the file inputs, checks both previews show real images and their file sizes,
// validates the re-exported source, then feeds corrupt files and checks each error shows at its
// drop zone, names the file, and nothing is lost.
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
// `duringRun`: a page screenshot of the canvas's box rather than the element's, since a run keeps
// the main thread busy for seconds at a time and the element screenshot waits for two quiet
// animation frames in a row ("element stable"), which may not come within its timeout.
async function inspectCanvas(page, slot, { duringRun = false } = {}) {
  const canvas = page.locator(`#${slot}-canvas`);
  const dims = await canvas.evaluate((c) => ({
    width: c.width,
    height: c.height,
    expectWidth: Math.max(1, Math.round(c.clientWidth * devicePixelRatio)),
    expectHeight: Math.max(1, Math.round(c.clientHeight * devicePixelRatio)),
  }));
  const png = decodePng(
    duringRun ? await page.screenshot({ clip: await canvas.boundingBox(), timeout: 120_000 }) : await canvas.screenshot(),
  );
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

// As web/app.js formats sizes (decimal units, 3 significant digits at most).
function formatBytes(n) {
  if (n < 1000) return `${n} B`;
  if (n < 1e6) return `${(n / 1e3).toFixed(n < 1e4 ? 1 : 0)} kB`;
  return `${(n / 1e6).toFixed(n < 1e7 ? 1 : 0)} MB`;
}

// What a canvas shows on screen (overlays included), decoded.
async function canvasPixels(page, slot) {
  return decodePng(await page.locator(`#${slot}-canvas`).screenshot());
}

// Mean absolute difference per channel between two same-sized shots, over columns [x0, x1).
function meanDiff(a, b, x0 = 0, x1 = a.width) {
  if (a.width !== b.width || a.height !== b.height) throw new Error(`shots of ${a.width}x${a.height} and ${b.width}x${b.height}`);
  let sum = 0;
  for (let y = 0; y < a.height; y++) {
    for (let x = x0; x < x1; x++) {
      const i = (y * a.width + x) * 4;
      for (let k = 0; k < 3; k++) sum += Math.abs(a.rgba[i + k] - b.rgba[i + k]);
    }
  }
  return sum / (3 * a.height * Math.max(1, x1 - x0));
}

// Redraws happen on the next animation frame.
const nextFrames = (page) => page.evaluate(() => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))));

// The settings form's inputs that are disabled, and how many there are.
const lockedOptions = (page) =>
  page.$$eval('#controls .options input, #controls .options select', (els) => ({
    locked: els.filter((e) => e.disabled).length,
    total: els.length,
  }));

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
    if (!/^demo source: \d+ triangles, \d+ vertices, built in/.test(await page.textContent('#source-info'))) {
      throw new Error(`demo source info: ${await page.textContent('#source-info')}`);
    }
    // No result yet: Download is disabled and says there is nothing to save.
    const noResult = { disabled: await page.isDisabled('#download'), label: (await page.textContent('#download')).trim() };
    if (!noResult.disabled || noResult.label !== 'Download result (none yet)') {
      throw new Error(`Download before any result: ${JSON.stringify(noResult)}`);
    }
    console.log(`  ok before a result Download is disabled ("${noResult.label}")`);

    const t1 = Date.now();
    timings.stylize = await testStylize(page, tmp, demoSource);
    timings.stylizeWall = Date.now() - t1;
    const t2 = Date.now();
    await testViewer(page);
    timings.viewer = Date.now() - t2;
    const t3 = Date.now();
    await testStrength(page, tmp);
    timings.strength = Date.now() - t3;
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
      // Its summary gives triangles and the file's size.
      const foxInfo = await page.textContent('#source-info');
      const foxSize = formatBytes((await stat(path.join(ASSETS, 'Fox.glb'))).size);
      if (!new RegExp(`^Fox\\.glb: \\d+ triangles, \\d+ vertices, ${foxSize.replace('.', '\\.')}`).test(foxInfo)) {
        throw new Error(`Fox info "${foxInfo}", want its triangles and ${foxSize}`);
      }
      console.log(`  ok Fox.glb info: "${foxInfo.split('\n')[0]}"`);
      t = Date.now();
      await page.setInputFiles(
        '#target-input',
        ['Duck.gltf', 'Duck0.bin', 'DuckCM.png'].map((f) => path.join(ASSETS, 'Duck', f)),
      );
      await waitLoaded(page, 'loadedTarget', 'Duck.gltf');
      timings.duck = Date.now() - t;
      const duckBytes = (
        await Promise.all(['Duck.gltf', 'Duck0.bin', 'DuckCM.png'].map((f) => stat(path.join(ASSETS, 'Duck', f))))
      ).reduce((sum, st) => sum + st.size, 0);
      const duckInfo = await page.textContent('#target-info');
      if (!duckInfo.includes(`vertices, ${formatBytes(duckBytes)}`)) throw new Error(`Duck info "${duckInfo}", want ${formatBytes(duckBytes)}`);
      console.log(`  ok Duck (3 files) loaded and drawn: ${timings.duck} ms; size of its three files shown`);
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

    // Loading Fox dropped the demo's result: Download is disabled again (it saves results only);
    // the re-exported source still validates (through a test hook).
    if (haveAssets && (await bodyData(page, 'resultShown'))) throw new Error('loading Fox.glb kept the stale result');
    if (haveAssets) {
      const label = (await page.textContent('#download')).trim();
      if (!(await page.isDisabled('#download')) || label !== 'Download result (none yet)') {
        throw new Error(`Download after a new input dropped the result: "${label}"`);
      }
    }
    const sourceGlb = new Uint8Array(Buffer.from(await page.evaluate(() => window.stylenetTestHooks.exportSource()), 'base64'));
    const numWarnings = await validateGlb(sourceGlb, 'the re-exported source');
    console.log(`  ok Download disabled once the result is stale; re-exported source: ${sourceGlb.byteLength} bytes, 0 validator errors, ${numWarnings} warnings`);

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
    if ((await page.getAttribute('#status', 'aria-live')) !== 'polite') throw new Error('the status is not an aria-live region');
    // At its drop zone too, visible, and not at the other one.
    const zones = await zoneErrors(page);
    if (!zones.source.visible || !zones.source.text.startsWith('bad.glb: ') || zones.target.visible) {
      throw new Error(`drop zone errors after a bad source: ${JSON.stringify(zones)}`);
    }
    console.log(`  ok corrupt file reported at the source drop zone and in the status: "${errorText}"`);
    const loaded = await bodyData(page, 'loadedSource');
    if (loaded !== expectSource) throw new Error(`data-loaded-source is ${loaded} after a failed load, want ${expectSource}`);
    const after = await inspectCanvas(page, 'source');
    assertRendered(after, 'source preview after the failed load');
    if (after.hash !== before.hash) console.log('  note: source preview changed slightly after the failed load');
    assertRendered(await inspectCanvas(page, 'target'), 'target preview after the failed load');

    // A bad target shows at the target's zone; the target stays as it was.
    const loadedTarget = await bodyData(page, 'loadedTarget');
    const badTarget = path.join(tmp, 'bad-target.glb');
    await writeFile(badTarget, randomBytes(512));
    await page.setInputFiles('#target-input', badTarget);
    await page.waitForFunction(() => document.getElementById('target-error').textContent.includes('bad-target.glb'), null, {
      timeout: 30_000,
    });
    const both = await zoneErrors(page);
    if (!both.target.visible || !both.target.text.startsWith('bad-target.glb: ') || !both.source.text.startsWith('bad.glb: ')) {
      throw new Error(`drop zone errors after a bad target: ${JSON.stringify(both)}`);
    }
    if (!(await page.textContent('#status')).startsWith('error: bad-target.glb: ')) throw new Error('the bad target is not in the status');
    if ((await bodyData(page, 'loadedTarget')) !== loadedTarget) throw new Error('a bad target replaced the target');
    assertRendered(await inspectCanvas(page, 'target'), 'target preview after the bad target');
    console.log(`  ok corrupt target reported at the target drop zone: "${both.target.text.slice(0, 60)}…"`);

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
      // A good load clears its own zone's error only.
      const cleared = await zoneErrors(page);
      if (cleared.source.visible || !cleared.target.visible) throw new Error(`zone errors after a good source: ${JSON.stringify(cleared)}`);
    }
    console.log('  ok a panic in the module: restarted, models reloaded, loading works again (and clears its zone error)');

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
    console.log(`  viewer checks (compare, sync, wireframe, keys): ${timings.viewer} ms`);
    console.log(`  geometry strength checks (3 re-warps, 4 downloads): ${timings.strength} ms`);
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
  const locked = await lockedOptions(page);
  if (locked.locked !== locked.total || locked.total < 8) throw new Error(`options locked during the run: ${locked.locked} of ${locked.total}`);
  // The result preview shows the run's result so far: once the geometric stage is done, the
  // warped source (the result slot was empty before this run), labelled as a preview.
  await page.waitForFunction(() => (document.body.dataset.previews ?? '').includes('geometry'), null, { timeout: 120_000 });
  const live = await inspectCanvas(page, 'result', { duringRun: true });
  const liveState = { state: await bodyData(page, 'stylize'), label: await page.isVisible('#result-live') };
  if (liveState.state === 'running') {
    assertRendered(live, 'live result preview during the run');
    if (!liveState.label) throw new Error('the live result preview is not labelled as a preview');
    if (live.hash === sourceStats.hash) throw new Error('the live result preview is the source itself');
  } else {
    console.log('  note: the run ended before the live preview could be inspected');
  }
  // A guard against a hang, not a speed bar: on this 2-core machine the run takes 75-105 s
  // (SwiftShader; most of it the fine-tuning step), and 260 s was seen with other builds
  // loading it.
  try {
    await page.waitForFunction(() => ['done', 'failed', 'cancelled'].includes(document.body.dataset.stylize), null, {
      timeout: 600_000,
    });
  } catch (e) {
    throw new Error(`stylize did not finish: ${await page.textContent('#status')} (progress: ${await page.textContent('#progress-text')})`);
  }
  const state = await bodyData(page, 'stylize');
  if (state !== 'done') throw new Error(`stylize ended ${state}: ${await page.textContent('#status')}`);
  const wall = Date.now() - t;
  const progress = await page.$eval('#progress', (p) => ({ value: p.value, max: p.max }));
  if (progress.value !== progress.max) throw new Error(`progress ${progress.value}/${progress.max} after the run`);
  // Every phase reported, in order, each with its name, elapsed times and an estimate of what
  // is left of it (0 once its last unit is done).
  const phases = await bodyData(page, 'phases');
  const wantPhases = 'preparation:geometry,geometry,preparation:texture,texture,preparation:finetune,finetune';
  if (phases !== wantPhases) throw new Error(`phases reported: ${phases}, want ${wantPhases}`);
  const reports = await page.evaluate(() => window.stylenetProgress.map(({ at, ...r }) => r));
  let previous = 0;
  for (const r of reports) {
    const ok = typeof r.phase === 'string' && r.phase.length > 0 && Number.isFinite(r.elapsed) && r.elapsed >= previous &&
      Number.isFinite(r.phaseElapsed) && r.phaseElapsed >= 0 && r.phaseElapsed <= r.elapsed + 1e-6 &&
      (r.remaining === null || (Number.isFinite(r.remaining) && r.remaining >= 0)) &&
      (r.phase !== 'preparation' || (r.stage && r.detail));
    if (!ok) throw new Error(`progress report ${JSON.stringify(r)} (after elapsed ${previous})`);
    previous = r.elapsed;
  }
  const lastOf = (name) => reports.filter((r) => (r.phase === 'preparation' ? `preparation:${r.stage}` : r.phase) === name).at(-1);
  for (const name of wantPhases.split(',')) {
    if (lastOf(name)?.remaining !== 0) throw new Error(`the last ${name} report leaves ${lastOf(name)?.remaining} ms`);
  }
  const midGeometry = reports.filter((r) => r.phase === 'geometry' && r.step > 0 && r.step < r.steps);
  if (midGeometry.length === 0 || midGeometry.some((r) => !(r.remaining > 0))) {
    throw new Error(`geometry estimates mid-phase: ${midGeometry.map((r) => r.remaining)}`);
  }
  const phaseSeconds = wantPhases.split(',').map((name) => `${name} ${(lastOf(name).phaseElapsed / 1000).toFixed(1)} s`);
  console.log(
    `  ok progress: ${reports.length} reports over ${wantPhases.split(',').length} phases, each named and timed ` +
      `(${(previous / 1000).toFixed(1)} s in all: ${phaseSeconds.join(', ')}), estimates mid-phase, 0 left at each phase's end`,
  );
  // The texture stage ran after the geometric one: its progress text, and the result says what
  // it restyled.
  const progressText = await page.textContent('#progress-text');
  if (!progressText.startsWith('done: fine-tuning: step 1 / 1, loss ') || !progressText.includes(' in all')) {
    throw new Error(`progress text: ${progressText}`);
  }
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
  // Fine-tuning's objective and each of its terms are plotted too (one step: steps 0 and 1).
  const series = await bodyData(page, 'lossSeries');
  const wantSeries = `geometry:${QUICK.steps},fine-tuning:2,content:2,style:2,colour:2,fit:2`;
  if (series !== wantSeries) throw new Error(`loss plot series ${series}, want ${wantSeries}`);
  const termPixels = await page.$eval('#loss-plot', (c) => {
    const { data } = c.getContext('2d').getImageData(0, 0, c.width, c.height);
    // content #f0a04b, style #e5689a, colour #7bc96f, fit #b48cf0 (as web/app.js draws them).
    const colours = { content: [240, 160, 75], style: [229, 104, 154], colour: [123, 201, 111], fit: [180, 140, 240] };
    const counts = Object.fromEntries(Object.keys(colours).map((k) => [k, 0]));
    for (let i = 0; i < data.length; i += 4) {
      for (const [k, [r, g, b]] of Object.entries(colours)) {
        if (Math.abs(data[i] - r) < 30 && Math.abs(data[i + 1] - g) < 30 && Math.abs(data[i + 2] - b) < 30) counts[k]++;
      }
    }
    return counts;
  });
  if (Object.values(termPixels).some((n) => n < 20)) throw new Error(`fine-tuning terms drawn: ${JSON.stringify(termPixels)} pixels`);
  // The live previews: after the geometric stage and during fine-tuning (step 0 of 1); the
  // preview label is gone with the run.
  const previews = await bodyData(page, 'previews');
  if (previews !== 'geometry,finetune') throw new Error(`live previews from ${previews}, want geometry,finetune`);
  if (await page.isVisible('#result-live')) throw new Error('the live preview label stays after the run');
  console.log(`  ok loss plot series ${series} (term pixels ${JSON.stringify(termPixels)}); live previews from ${previews}`);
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

  // Options are unlocked again once the run is over.
  const options = await lockedOptions(page);
  if (options.locked !== 0) throw new Error(`${options.locked} of ${options.total} options still disabled after the run`);

  if (await page.isDisabled('#download')) throw new Error('Download is disabled with a result');
  const label = (await page.textContent('#download')).trim();
  const [download] = await Promise.all([page.waitForEvent('download', { timeout: 60_000 }), page.click('#download')]);
  if (download.suggestedFilename() !== 'stylenet-result.glb') {
    throw new Error(`result download named ${download.suggestedFilename()}`);
  }
  const saved = path.join(tmp, 'stylenet-result.glb');
  await download.saveAs(saved);
  const size = (await stat(saved)).size;
  if (label !== `Download result (GLB, ${formatBytes(size)})`) throw new Error(`Download label "${label}" for a ${size}-byte GLB`);
  const warnings = await validateGlb(new Uint8Array(await readFile(saved)), 'the result GLB');
  console.log(`  ok result download ("${label}"): ${size} bytes, 0 validator errors, ${warnings} warnings`);
  return { ms, stepsPerSecond, ...QUICK };
}

// Saves the result through the Download button; returns its bytes and the button's label.
async function downloadResult(page, tmp, name) {
  const label = (await page.textContent('#download')).trim();
  const [download] = await Promise.all([page.waitForEvent('download', { timeout: 60_000 }), page.click('#download')]);
  const saved = path.join(tmp, name);
  await download.saveAs(saved);
  return { bytes: new Uint8Array(await readFile(saved)), label };
}

// The geometry-strength slider re-warps the result from its kept fit: the preview, the summary
// and the download change with it (0: the source's shape, 1.5: exaggerated), and back at 1 the
// preview is the run's result again.
async function testStrength(page, tmp) {
  if (await page.isDisabled('#geometry-strength')) throw new Error('the geometry strength slider is disabled with a fit-mode result');
  if ((await page.inputValue('#geometry-strength')) !== '1') throw new Error('the geometry strength slider does not start at 1');
  const setStrength = async (v) => {
    const applied = Number((await bodyData(page, 'strengthApplied')) ?? 0);
    await page.$eval('#geometry-strength', (e, value) => {
      e.value = String(value);
      e.dispatchEvent(new Event('input', { bubbles: true }));
    }, v);
    await page.waitForFunction((n) => Number(document.body.dataset.strengthApplied ?? 0) > n, applied, { timeout: 30_000 });
    if (Number(await bodyData(page, 'geometryStrength')) !== v) throw new Error(`strength ${v} shows ${await bodyData(page, 'geometryStrength')}`);
    await nextFrames(page);
    const download = await downloadResult(page, tmp, `strength-${v}.glb`);
    if (download.label !== `Download result (GLB, ${formatBytes(download.bytes.byteLength)})`) {
      throw new Error(`Download label "${download.label}" for a ${download.bytes.byteLength}-byte GLB at strength ${v}`);
    }
    return { shot: await canvasPixels(page, 'result'), ...download, info: await page.textContent('#result-info') };
  };
  const base = { shot: await canvasPixels(page, 'result'), ...(await downloadResult(page, tmp, 'strength-base.glb')) };
  const zero = await setStrength(0);
  const more = await setStrength(1.5);
  const same = (a, b) => a.byteLength === b.byteLength && a.every((v, i) => v === b[i]);
  const diffs = { zero: meanDiff(base.shot, zero.shot), more: meanDiff(base.shot, more.shot), zeroMore: meanDiff(zero.shot, more.shot) };
  if (!(diffs.zero > 1 && diffs.more > 1 && diffs.zeroMore > 1)) throw new Error(`strength 0 / 1.5 previews differ by ${JSON.stringify(diffs)}`);
  if (same(zero.bytes, base.bytes) || same(more.bytes, base.bytes) || same(zero.bytes, more.bytes)) {
    throw new Error('the downloaded GLB did not change with the geometry strength');
  }
  if (!zero.info.includes('geometry strength 0.00') || !more.info.includes('geometry strength 1.50')) {
    throw new Error(`result info at strength 0 / 1.5: ${zero.info} / ${more.info}`);
  }
  await validateGlb(zero.bytes, 'the result GLB at strength 0');
  await validateGlb(more.bytes, 'the result GLB at strength 1.5');
  const back = await setStrength(1);
  const backDiff = meanDiff(base.shot, back.shot);
  if (backDiff > 1) throw new Error(`strength back at 1 differs from the run's result by ${backDiff.toFixed(2)}`);
  console.log(
    `  ok geometry strength: 0 and 1.5 change the preview (${diffs.zero.toFixed(1)}, ${diffs.more.toFixed(1)}) and the ` +
      `download (${zero.bytes.byteLength} / ${more.bytes.byteLength} bytes, valid), 1 gives the result back (diff ${backDiff.toFixed(2)})`,
  );
}

// A second, long run: a load during it is refused, Cancel stops it, and the page keeps its
// models and the previous result and can stylize again.
async function testCancel(page, tmp) {
  await setOptions(page, { ...QUICK, steps: 2000, texture: false });
  const before = await inspectCanvas(page, 'result');
  if (!/^Download result \(GLB, /.test(await page.textContent('#download')) || (await page.isDisabled('#download'))) {
    throw new Error('Download is not enabled with the first run\'s result');
  }
  await page.click('#stylize');
  await page.waitForFunction(() => Number(document.body.dataset.stylizeStep) >= 2, null, { timeout: 60_000 });
  // While it runs: every option locked (a change could not reach the run), Download disabled
  // (the result shown is the previous run's), Cancel usable.
  const during = await lockedOptions(page);
  if (during.locked !== during.total) throw new Error(`options during a run: ${during.locked} of ${during.total} disabled`);
  if (!(await page.isDisabled('#download'))) throw new Error('Download is enabled while a run is in progress');
  if (await page.isDisabled('#stylize')) throw new Error('Cancel is disabled during the run');
  const typed = await page.$eval('#opt-steps', (e) => e.disabled);
  if (!typed) throw new Error('the steps input is editable during a run');
  const loadedBefore = await bodyData(page, 'loadedSource');
  const early = path.join(tmp, 'during-run.glb');
  await writeFile(early, randomBytes(64));
  await page.setInputFiles('#source-input', early);
  await page.waitForFunction(() => document.getElementById('status').textContent.includes('a stylize is running'), null, {
    timeout: 10_000,
  });
  const refused = await zoneErrors(page);
  if (!refused.source.visible || !refused.source.text.includes('a stylize is running')) {
    throw new Error(`a load refused during a run is not shown at its zone: ${JSON.stringify(refused)}`);
  }
  if ((await bodyData(page, 'loadedSource')) !== loadedBefore) throw new Error('a load during a stylize changed the source');
  const cancelAt = Date.now();
  await page.click('#stylize');
  await page.waitForFunction(() => document.body.dataset.stylize !== 'running', null, { timeout: 30_000 });
  const cancelMs = Date.now() - cancelAt;
  const state = await bodyData(page, 'stylize');
  if (state !== 'cancelled') throw new Error(`after Cancel the run is ${state}: ${await page.textContent('#status')}`);
  const status = await page.textContent('#status');
  if (!status.includes('cancelled')) throw new Error(`status after Cancel: ${status}`);
  if (Number(await bodyData(page, 'stylizeStep')) >= 2000) throw new Error('Cancel did not stop the run early');
  if ((await page.textContent('#stylize')).trim() !== 'Stylize') throw new Error('Cancel did not turn back into Stylize');
  if ((await bodyData(page, 'resultShown')) !== '1') throw new Error('the previous result was dropped by Cancel');
  const unlocked = await lockedOptions(page);
  if (unlocked.locked !== 0) throw new Error(`after Cancel ${unlocked.locked} of ${unlocked.total} options are still disabled`);
  if (await page.isDisabled('#download')) throw new Error('Download stays disabled after Cancel, with the previous result kept');
  const after = await inspectCanvas(page, 'result');
  assertRendered(after, 'result preview after Cancel');
  if (after.hash !== before.hash) console.log('  note: result preview changed slightly after Cancel');
  console.log(
    `  ok Cancel at step ${await bodyData(page, 'stylizeStep')} (geometry; ${cancelMs} ms from the click): options and Download locked during the run, a load ` +
      'during it refused at its zone; after Cancel options unlocked, models, result and Download kept',
  );

  // A run that fails (bad options) shows the error and keeps everything; the next run works.
  await setOptions(page, { ...QUICK, parts: 0 });
  await page.click('#stylize');
  await page.waitForFunction(() => document.body.dataset.stylize === 'failed', null, { timeout: 10_000 });
  const failed = await page.textContent('#status');
  if (!failed.startsWith('error: stylize options: parts is 0')) throw new Error(`status after bad options: ${failed}`);
  const besideButton = await page.textContent('#progress-text');
  if (!besideButton.startsWith('failed: stylize options: parts is 0')) throw new Error(`progress text after bad options: ${besideButton}`);
  if ((await bodyData(page, 'resultShown')) !== '1') throw new Error('the previous result was dropped by a failed run');
  if ((await lockedOptions(page)).locked !== 0) throw new Error('options stay disabled after a failed run');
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

// The message and visibility of each drop zone's error.
const zoneErrors = (page) =>
  page.evaluate(() =>
    Object.fromEntries(
      ['source', 'target'].map((slot) => {
        const el = document.getElementById(`${slot}-error`);
        return [slot, { visible: !el.hidden && el.getBoundingClientRect().height > 0, text: el.textContent }];
      }),
    ),
  );

// Drags across `slot`'s canvas from its centre.
async function dragCanvas(page, slot, dx, dy) {
  const box = await page.locator(`#${slot}-canvas`).boundingBox();
  const [cx, cy] = [box.x + box.width / 2, box.y + box.height / 2];
  await page.mouse.move(cx, cy);
  await page.mouse.down();
  await page.mouse.move(cx + dx, cy + dy, { steps: 4 });
  await page.mouse.up();
  await nextFrames(page);
}

const draws = (page) =>
  page.evaluate(() => ({
    source: Number(document.body.dataset.drawsSource),
    target: Number(document.body.dataset.drawsTarget),
    result: Number(document.body.dataset.drawsResult),
  }));

// The viewer on the demo pair and its result: the compare view shows the source left of the
// split and the result right of it; synced cameras move all three previews, unsynced only the
// one dragged; wireframe overlays edges; a focused canvas orbits and zooms from the keyboard.
async function testViewer(page) {
  // Compare: at split 100 the canvas is all source, at 0 all result (both framed alike), and at
  // 50 each half matches the one it shows, with the divider line between them.
  const alone = await canvasPixels(page, 'result');
  await page.check('#view-compare');
  const setSplit = async (v) => {
    await page.$eval('#compare-split', (e, value) => {
      e.value = String(value);
      e.dispatchEvent(new Event('input', { bubbles: true }));
    }, v);
    await nextFrames(page);
    return canvasPixels(page, 'result');
  };
  const allSource = await setSplit(100);
  const allResult = await setSplit(0);
  const half = await setSplit(50);
  const w = half.width;
  const mid = Math.round(w / 2);
  const sides = {
    leftVsSource: meanDiff(half, allSource, 0, mid - 4),
    rightVsResult: meanDiff(half, allResult, mid + 4, w),
    sourceVsResultLeft: meanDiff(allSource, allResult, 0, mid - 4),
    sourceVsResultRight: meanDiff(allSource, allResult, mid + 4, w),
    compareVsAlone: meanDiff(allResult, alone),
  };
  let line = 0;
  for (let y = 0; y < half.height; y++) {
    const i = (y * w + mid) * 4;
    if (Math.min(half.rgba[i], half.rgba[i + 1], half.rgba[i + 2]) > 150) line++;
  }
  if (
    !(sides.leftVsSource < 1 && sides.rightVsResult < 1) ||
    !(sides.sourceVsResultLeft > 2 && sides.sourceVsResultRight > 2) ||
    line < 0.8 * half.height
  ) {
    throw new Error(`compare view: ${JSON.stringify(sides)}, divider on ${line} of ${half.height} rows`);
  }
  await page.uncheck('#view-compare');
  await nextFrames(page);
  const back = meanDiff(await canvasPixels(page, 'result'), alone);
  if (back > 1) throw new Error(`compare off does not give the result alone back (mean diff ${back.toFixed(2)})`);
  console.log(
    `  ok compare view: halves match source (diff ${sides.leftVsSource.toFixed(2)}) and result ` +
      `(${sides.rightVsResult.toFixed(2)}), which differ by ${sides.sourceVsResultLeft.toFixed(1)}/${sides.sourceVsResultRight.toFixed(1)}; divider drawn; off restores`,
  );

  // Synced (the default): dragging the source turns the target and the result too.
  if (!(await page.isChecked('#view-sync'))) throw new Error('Sync cameras is not on by default');
  const shots = async () => ({
    source: await canvasPixels(page, 'source'),
    target: await canvasPixels(page, 'target'),
    result: await canvasPixels(page, 'result'),
  });
  const s0 = await shots();
  await dragCanvas(page, 'source', 90, 25);
  const s1 = await shots();
  const synced = ['source', 'target', 'result'].map((k) => meanDiff(s0[k], s1[k]));
  if (!synced.every((d) => d > 2)) throw new Error(`synced drag on the source changed the previews by ${synced.map((d) => d.toFixed(2))}`);
  // Unsynced: only the dragged preview redraws.
  await page.uncheck('#view-sync');
  const d0 = await draws(page);
  await dragCanvas(page, 'source', -60, 0);
  const d1 = await draws(page);
  const s2 = await shots();
  const unsynced = ['source', 'target', 'result'].map((k) => meanDiff(s1[k], s2[k]));
  if (!(unsynced[0] > 2 && unsynced[1] < 0.5 && unsynced[2] < 0.5) || d1.target !== d0.target || d1.result !== d0.result || !(d1.source > d0.source)) {
    throw new Error(`unsynced drag: diffs ${unsynced.map((d) => d.toFixed(2))}, draws ${JSON.stringify(d0)} -> ${JSON.stringify(d1)}`);
  }
  // Sync back on: the others align to the source's view.
  await page.check('#view-sync');
  await nextFrames(page);
  const s3 = await shots();
  const aligned = ['target', 'result'].map((k) => meanDiff(s2[k], s3[k]));
  if (!aligned.every((d) => d > 2) || meanDiff(s2.source, s3.source) > 0.5) {
    throw new Error(`turning Sync on changed target/result by ${aligned.map((d) => d.toFixed(2))}`);
  }
  console.log(
    `  ok synced cameras: a drag moves all three (${synced.map((d) => d.toFixed(1))}); unsynced only the source ` +
      `(${unsynced.map((d) => d.toFixed(1))}); Sync on aligns the others`,
  );

  // Keyboard: the focused canvas takes the arrows and +/-, the page does not scroll.
  await page.mouse.dblclick(...(await centre(page, 'source')));
  await nextFrames(page);
  const k0 = await shots();
  const scroll = await page.evaluate(() => window.scrollY);
  await page.focus('#source-canvas');
  for (const key of ['ArrowLeft', 'ArrowLeft', 'ArrowUp', '+', '+']) await page.keyboard.press(key);
  await nextFrames(page);
  const k1 = await shots();
  const focused = await page.evaluate(() => document.activeElement?.id);
  const keyed = ['source', 'target'].map((k) => meanDiff(k0[k], k1[k]));
  if (focused !== 'source-canvas' || !keyed.every((d) => d > 2) || (await page.evaluate(() => window.scrollY)) !== scroll) {
    throw new Error(`keys on the focused source canvas: focus ${focused}, diffs ${keyed.map((d) => d.toFixed(2))}`);
  }
  await page.keyboard.press('0');
  await nextFrames(page);
  const reset = meanDiff(await canvasPixels(page, 'source'), k0.source);
  if (reset > 1) throw new Error(`0 did not reset the view (diff ${reset.toFixed(2)} from the default)`);
  console.log(`  ok keyboard: arrows and + on the focused canvas orbit and zoom (${keyed.map((d) => d.toFixed(1))}), 0 resets, no scroll`);

  // Wireframe: edges in the accent colour (#6aa7ff) over every preview; off removes them.
  const accent = (png) => {
    let n = 0;
    for (let i = 0; i < png.rgba.length; i += 4) {
      if (Math.abs(png.rgba[i] - 106) < 40 && Math.abs(png.rgba[i + 1] - 167) < 40 && png.rgba[i + 2] > 215) n++;
    }
    return n;
  };
  const plain = await shots();
  await page.check('#view-wireframe');
  await nextFrames(page);
  const wired = await shots();
  const gained = ['source', 'target', 'result'].map((k) => accent(wired[k]) - accent(plain[k]));
  await page.uncheck('#view-wireframe');
  await nextFrames(page);
  const unwired = meanDiff(await canvasPixels(page, 'source'), plain.source);
  if (!gained.every((g) => g > 300) || unwired > 1) {
    throw new Error(`wireframe added ${gained} accent pixels; off left a diff of ${unwired.toFixed(2)}`);
  }
  console.log(`  ok wireframe: ${gained.join(' / ')} edge pixels over source / target / result; off removes them`);
}

async function centre(page, slot) {
  const box = await page.locator(`#${slot}-canvas`).boundingBox();
  return [box.x + box.width / 2, box.y + box.height / 2];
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
