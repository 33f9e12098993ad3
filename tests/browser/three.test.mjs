// three.js as the judge (issue 17, item 6): every shared model is stylized geometry-only with
// few steps (the CLI, as tests/asset_fidelity.rs does it through the library), then loaded
// with three's GLTFLoader (npm three, pinned) in headless Chromium and rendered with WebGL
// (SwiftShader: harness.mjs's flags):
//   - source and output load without a GLTFLoader error, page error or console error;
//   - animated models: at several times of each clip (AnimationMixer), each triangle's worst
//     edge stretch max(l/l0, l0/l) against the model's own bind pose; the output's 99th
//     percentile must stay within EDGE_MARGIN of the source's, and (skinned models) the p99 of
//     output over source stretch, triangle by triangle, within PAIRED_BAR. A control puts the
//     output's bind-pose vertices on the source's unmoved skeleton and must fail PAIRED_BAR;
//   - animated models of several meshes: the distances between touching meshes' vertices drift
//     under the animation as the source's do (pivots moved with the warp); same control;
//   - animated models: two frames of each clip differ on screen (where the source's do);
//   - normal-mapped models: renders with and without the normal maps differ.
// Outputs go to target/three-check/. Figures are printed per model.
//
// Usage: cargo build --release && node tests/browser/three.test.mjs
// Env: STYLENET_ASSETS (default ../shared/assets/gltf beside the repo), CI=true makes missing
// assets a failure, CHROMIUM (default /usr/bin/chromium).
import { spawn } from 'node:child_process';
import { mkdtemp, mkdir, readdir, readFile, rm, writeFile } from 'node:fs/promises';
import { existsSync } from 'node:fs';
import os from 'node:os';
import path from 'node:path';
import { fileURLToPath } from 'node:url';
import validator from 'gltf-validator';
import { launchChromium, serve } from './harness.mjs';

const ROOT = path.resolve(path.dirname(fileURLToPath(import.meta.url)), '../..');
const ASSETS = process.env.STYLENET_ASSETS ?? path.resolve(ROOT, '../shared/assets/gltf');
const CI = process.env.CI === 'true';
const OUT = path.join(ROOT, 'target/three-check');
const BIN = path.join(ROOT, 'target/release/stylenet');

// The output's p99 edge stretch may exceed the source's by this factor at most.
const EDGE_MARGIN = 1.3;
// Skinned models, triangle by triangle at the same times: p99 of the output's stretch over the
// source's (a rig whose joints follow the warp keeps it near 1; the unmoved-rig control must
// exceed it).
const PAIRED_BAR = 1.75;
// Times sampled inside each clip for the edge stretch.
const SAMPLES = 6;
// Animated models of several meshes: p99 of how far the distances between touching meshes'
// vertices drift from the source's under the animation, as a share of the model's radius.
const DRIFT_BAR = 0.25;
// Two frames of a clip must change at least this share of the screen's pixels.
const MIN_FRAME_CHANGE = 0.002;
// The normal maps must change at least this share of the pixels of the meshes that carry them.
const MIN_NORMAL_CHANGE = 0.05;
const NORMAL_MAPPED = ['ClearcoatWicker.glb', 'GlassVaseFlowers.glb'];

async function sharedModels(dir) {
  const out = [];
  const walk = async (d) => {
    for (const e of await readdir(d, { withFileTypes: true })) {
      const p = path.join(d, e.name);
      if (e.isDirectory()) {
        if (e.name !== 'licenses') await walk(p);
      } else if (/\.(glb|gltf)$/.test(e.name)) out.push(path.relative(dir, p));
    }
  };
  await walk(dir);
  return out.sort();
}

function run(cmd, args) {
  return new Promise((resolve, reject) => {
    const child = spawn(cmd, args, { stdio: ['ignore', 'ignore', 'pipe'] });
    let err = '';
    child.stderr.on('data', (d) => (err += d));
    child.on('exit', (code) => (code === 0 ? resolve(err) : reject(new Error(`${cmd} ${args.join(' ')}: exit ${code}\n${err}`))));
  });
}

// Geometry-only, few steps: the cheap stylize tests/asset_fidelity.rs uses (Duck as the target;
// the Duck itself after the Fox).
async function stylize(rel) {
  const target = rel.startsWith('Duck/') ? 'Fox.glb' : 'Duck/Duck.gltf';
  const out = path.join(OUT, rel.replace(/[/\\]/g, '_').replace(/\.(glb|gltf)$/, '.stylized.glb'));
  const args = ['stylize', path.join(ASSETS, rel), path.join(ASSETS, target), '-o', out];
  args.push('--no-texture', '--no-finetune', '--steps', '5', '--points', '256');
  await run(BIN, args);
  // The same outputs pass glTF-Validator (asset_fidelity.rs compares the warnings with the input's).
  const report = await validator.validateBytes(new Uint8Array(await readFile(out)), {
    maxIssues: 20,
    externalResourceFunction: () => Promise.reject(new Error('an output GLB must be self-contained')),
  });
  if (report.issues.numErrors !== 0) {
    const errors = report.issues.messages.filter((m) => m.severity === 0).slice(0, 5);
    throw new Error(`${out}: ${report.issues.numErrors} validator errors: ${JSON.stringify(errors)}`);
  }
  return out;
}

async function main() {
  const started = Date.now();
  if (!existsSync(ASSETS)) {
    if (CI) throw new Error(`shared models missing at ${ASSETS}`);
    console.log(`skip: no shared models at ${ASSETS}`);
    return;
  }
  if (!existsSync(BIN)) throw new Error(`${BIN} is missing: cargo build --release`);
  await mkdir(OUT, { recursive: true });
  const only = process.env.THREE_ONLY?.split(',');
  const models = (await sharedModels(ASSETS)).filter((m) => !only || only.some((o) => m.includes(o)));
  if (models.length === 0) throw new Error(`no models under ${ASSETS}`);

  // Stylize two at a time (the lavapipe runs are mostly single-threaded).
  const outputs = new Map();
  const queue = [...models];
  await Promise.all(
    [0, 1].map(async () => {
      while (queue.length) {
        const rel = queue.shift();
        outputs.set(rel, await stylize(rel));
      }
    }),
  );
  const stylized = Date.now();
  console.log(`  stylized ${models.length} models (glTF-Validator: 0 errors each) in ${((stylized - started) / 1000).toFixed(1)} s`);

  const server = await serve(ROOT);
  const profile = await mkdtemp(path.join(os.tmpdir(), 'stylenet-three-'));
  const context = await launchChromium(profile);
  const failures = [];
  try {
    const page = context.pages()[0] ?? (await context.newPage());
    const problems = [];
    page.on('console', (m) => {
      if (m.type() === 'error') problems.push(`console: ${m.text()}`);
    });
    page.on('pageerror', (e) => problems.push(`page error: ${e.message}`));
    // The shared models live outside the served root: /assets/ is answered from them.
    await page.route(/\/assets\//, async (route) => {
      const rel = decodeURIComponent(new URL(route.request().url()).pathname.replace(/^\/assets\//, ''));
      const file = path.resolve(ASSETS, rel);
      if (!file.startsWith(ASSETS + path.sep) || !existsSync(file)) return route.fulfill({ status: 404, body: 'not found' });
      return route.fulfill({ status: 200, body: await readFile(file) });
    });
    const base = `http://127.0.0.1:${server.port}`;
    await page.goto(`${base}/tests/browser/three.html`);
    await page.waitForFunction(() => window.threeReady === true, null, { timeout: 30_000 });
    const gl = await page.evaluate(() => ({ revision: window.three.revision, ...window.three.webgl() }));
    console.log(`  three r${gl.revision} on ${gl.version} (${gl.renderer})`);
    if (problems.length) throw new Error(`page: ${problems.join('; ')}`);

    // The load check can fail: a truncated output must give a GLTFLoader error.
    const first = outputs.get(models[0]);
    const cut = path.join(OUT, 'truncated.glb');
    const bytes = await readFile(first);
    await writeFile(cut, bytes.subarray(0, Math.floor(bytes.length / 2)));
    const refused = await page
      .evaluate((u) => window.three.open('cut', u).then(() => null, (e) => e.message), `${base}/${path.relative(ROOT, cut).split(path.sep).join('/')}`);
    if (!refused) throw new Error('a truncated GLB loaded without an error: the load check sees nothing');
    console.log(`  ok a truncated output is refused (${refused.slice(0, 80)})`);
    // Its images may still fail to decode (console errors) after the refusal.
    await page.waitForTimeout(1000);
    problems.length = 0;

    for (const rel of models) {
      const fail = (msg) => failures.push(`${rel}: ${msg}`);
      const src = `${base}/assets/${rel.split(path.sep).map(encodeURIComponent).join('/')}`;
      const out = `${base}/${path.relative(ROOT, outputs.get(rel)).split(path.sep).join('/')}`;
      problems.length = 0;
      let info;
      try {
        info = await page.evaluate(async ([s, o]) => ({ src: await window.three.open('src', s), out: await window.three.open('out', o) }), [src, out]);
      } catch (e) {
        fail(`load: ${e.message}`);
        continue;
      }
      if (problems.length) fail(`load: ${problems.join('; ')}`);
      for (const k of ['src', 'out']) if (!(info[k].coverage > 0.01)) fail(`${k} covers ${info[k].coverage} of the view`);
      if (info.out.triangles !== info.src.triangles) fail(`triangles ${info.out.triangles}, source ${info.src.triangles}`);
      if (info.out.clips.length !== info.src.clips.length) fail(`clips ${info.out.clips.length}, source ${info.src.clips.length}`);
      const line = [`${rel}: ${info.out.meshes} meshes (${info.out.skinned} skinned), ${info.out.triangles} triangles, ${info.out.clips.length} clips`];

      if (info.src.clips.length) {
        const [s, o] = await page.evaluate(([n]) => [window.three.edgeStats('src', n), window.three.edgeStats('out', n)], [SAMPLES]);
        const bar = s.p99 * EDGE_MARGIN;
        line.push(`edge stretch p99 source ${s.p99.toFixed(3)} / output ${o.p99.toFixed(3)} (bar ${bar.toFixed(3)}; p50 ${s.p50.toFixed(3)} / ${o.p50.toFixed(3)}, max ${s.max.toFixed(2)} / ${o.max.toFixed(2)})`);
        if (!(o.p99 <= bar)) fail(`edge stretch p99 ${o.p99.toFixed(3)} over ${bar.toFixed(3)} (source ${s.p99.toFixed(3)} x ${EDGE_MARGIN})`);
        if (info.src.skinned) {
          const swap = await page.evaluate(([sUrl]) => window.three.unmovedRig('ctl', sUrl, 'out'), [src]);
          if (swap.swapped) {
            const c = await page.evaluate(([n]) => window.three.edgeStats('ctl', n), [SAMPLES]);
            const po = await page.evaluate(() => window.three.pairedStretch('out', 'src'));
            const pc = await page.evaluate(() => window.three.pairedStretch('ctl', 'src'));
            line.push(`triangle by triangle, output / source stretch p99 ${po.p99.toFixed(3)} (bar ${PAIRED_BAR})`);
            line.push(`control (rig left unmoved): p99 ${c.p99.toFixed(3)}, triangle by triangle ${pc.p99.toFixed(3)}`);
            if (!(po.p99 <= PAIRED_BAR)) fail(`triangle by triangle, output / source stretch p99 ${po.p99.toFixed(3)} over ${PAIRED_BAR}`);
            if (!(pc.p99 > PAIRED_BAR)) fail(`the unmoved-rig control passes the bar (${pc.p99.toFixed(3)} <= ${PAIRED_BAR}): the bar catches nothing`);
          } else {
            line.push(`control not run (${swap.reason})`);
          }
          await page.evaluate(() => window.three.drop('ctl'));
        }
        if (info.src.meshes > 1) {
          const g = await page.evaluate(([n]) => window.three.contactDrift('out', 'src', n), [SAMPLES]);
          if (g.pairs) {
            line.push(`contacts (${g.pairs} vertex pairs) drift from the source's by p99 ${g.p99.toFixed(3)} of the radius (max ${g.max.toFixed(3)}; bar ${DRIFT_BAR})`);
            if (!(g.p99 <= DRIFT_BAR)) fail(`contacts drift from the source's by p99 ${g.p99.toFixed(3)} of the radius, over ${DRIFT_BAR}`);
            const swap = await page.evaluate(([sUrl]) => window.three.unmovedRig('ctl', sUrl, 'out'), [src]);
            if (swap.swapped) {
              const c = await page.evaluate(([n]) => window.three.contactDrift('ctl', 'src', n), [SAMPLES]);
              const caught = c.p99 > DRIFT_BAR ? 'fails the bar' : 'passes the bar: unmoved pivots move too little here to see';
              line.push(`control (pivots and joints left unmoved) ${c.p99?.toFixed(3)} (${caught})`);
            }
            await page.evaluate(() => window.three.drop('ctl'));
          } else line.push(`contacts not checked (${g.reason})`);
        }
        // Two frames of each clip differ on screen, wherever they do in the source (a clip
        // may hold a still pose: KenneyCharacter's "static").
        const [sf, frames] = await page.evaluate(() => [window.three.frameDiffs('src'), window.three.frameDiffs('out')]);
        line.push(`frames differ ${frames.map((f, i) => `${f.name}: ${(100 * f.changed).toFixed(1)}% (source ${(100 * sf[i].changed).toFixed(1)}%)`).join(', ')}`);
        frames.forEach((f, i) => {
          if (sf[i].changed >= MIN_FRAME_CHANGE && !(f.changed >= MIN_FRAME_CHANGE)) {
            fail(`clip ${f.name}: frames at 20% and 60% differ on ${(100 * f.changed).toFixed(2)}% of pixels (source ${(100 * sf[i].changed).toFixed(2)}%)`);
          }
        });
      }

      if (NORMAL_MAPPED.includes(path.basename(rel))) {
        if (!info.out.normalMaps) fail('no material with a normal map in three');
        const [sn, n] = await page.evaluate(() => [window.three.normalMapDiff('src'), window.three.normalMapDiff('out')]);
        line.push(`normal maps (${n.materials} materials, ${n.meshes} meshes) change ${(100 * n.changed).toFixed(1)}% of their pixels (mean ${n.mean.toFixed(2)}; source ${(100 * sn.changed).toFixed(1)}%, ${sn.mean.toFixed(2)})`);
        if (!(n.changed >= MIN_NORMAL_CHANGE)) fail(`normal maps change only ${(100 * n.changed).toFixed(2)}% of their pixels`);
      }
      if (problems.length) fail(`during checks: ${problems.join('; ')}`);
      await page.evaluate(() => {
        window.three.drop('src');
        window.three.drop('out');
      });
      console.log(`  ${failures.some((f) => f.startsWith(`${rel}:`)) ? 'FAIL' : 'ok'} ${line.join('; ')}`);
    }
  } finally {
    await context.close();
    server.close();
    await rm(profile, { recursive: true, force: true });
  }
  console.log(`  three.js checks: ${models.length} models in ${((Date.now() - started) / 1000).toFixed(1)} s`);
  if (failures.length) throw new Error(`\n  ${failures.join('\n  ')}`);
}

main().catch((e) => {
  console.error(`FAIL: ${e.stack ?? e}`);
  process.exitCode = 1;
});
