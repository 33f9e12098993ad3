// The style network's figures in headless Chromium (WebGPU on SwiftShader): opens
// web/bench.html through `stylenet serve` and prints what it measured, as the native
// `stylenet bench` does for lavapipe.
//
// Usage: tools/build-web.sh && node tools/bench-browser.mjs [--sizes 384,1024] [--train] [--runs N] [--json]
// Needs the converted weights (tools/weights.sh) and npm install.
import { mkdtemp, rm } from 'node:fs/promises';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import { parseArgs } from 'node:util';
import { launchChromium, serve } from '../tests/browser/harness.mjs';

const ROOT = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '..');
const { values } = parseArgs({
  options: {
    sizes: { type: 'string', default: '384' },
    train: { type: 'boolean', default: false },
    runs: { type: 'string', default: '3' },
    json: { type: 'boolean', default: false },
    timeout: { type: 'string', default: '1200' },
  },
});

const server = await serve(ROOT);
const tmp = await mkdtemp(path.join(os.tmpdir(), 'stylenet-bench-'));
const context = await launchChromium(path.join(tmp, 'profile'));
let failed = false;
try {
  const page = context.pages()[0] ?? (await context.newPage());
  page.on('pageerror', (e) => console.error(`pageerror: ${e.message}`));
  const query = new URLSearchParams({ run: '1', sizes: values.sizes, train: values.train ? '1' : '0', runs: values.runs });
  await page.goto(`http://127.0.0.1:${server.port}/web/bench.html?${query}`);
  await page.waitForFunction(() => document.body.dataset.done || document.body.dataset.error, null, {
    timeout: Number(values.timeout) * 1000,
  });
  const error = await page.evaluate(() => document.body.dataset.error);
  if (error) throw new Error(`the benchmark page failed: ${error}`);
  const report = JSON.parse(await page.evaluate(() => document.body.dataset.report));
  report.browser = context.browser()?.version() ?? 'chromium';
  if (values.json) {
    console.log(JSON.stringify(report));
  } else {
    console.log(`device: ${report.device}`);
    for (const [name, ms] of report.figures) console.log(`${name.padEnd(60)} ${ms.toFixed(1)}`);
  }
} catch (e) {
  console.error(`error: ${e.message}`);
  failed = true;
} finally {
  await context.close().catch(() => {});
  server.close();
  await rm(tmp, { recursive: true, force: true }).catch(() => {});
}
process.exit(failed ? 1 : 0);
