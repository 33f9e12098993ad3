// What the browser tests and tools/bench-browser.mjs share: the CLI's own `stylenet serve` on a
// free port, and headless Debian Chromium with WebGPU on SwiftShader (flags: DEVELOPERS.md).
import net from 'node:net';
import { spawn } from 'node:child_process';
import { existsSync } from 'node:fs';
import path from 'node:path';
import { chromium } from 'playwright-core';

// Serves `root` with target/release/stylenet; resolves once it listens.
export async function serve(root) {
  const bin = path.join(root, 'target/release/stylenet');
  if (!existsSync(bin)) throw new Error(`${bin} is missing: cargo build --release`);
  // A free port: bind 0, read it, release it.
  const port = await new Promise((resolve) => {
    const probe = net.createServer().listen(0, '127.0.0.1', () => {
      const p = probe.address().port;
      probe.close(() => resolve(p));
    });
  });
  const child = spawn(bin, ['serve', '--port', String(port), '--root', root], { stdio: ['ignore', 'ignore', 'pipe'] });
  await new Promise((resolve, reject) => {
    let err = '';
    const timer = setTimeout(() => reject(new Error(`stylenet serve did not start: ${err}`)), 10_000);
    child.stderr.on('data', (d) => {
      err += d;
      if (err.includes('serving ')) {
        clearTimeout(timer);
        resolve();
      }
    });
    child.on('exit', (code) => reject(new Error(`stylenet serve exited ${code}: ${err}`)));
  });
  return { port, close: () => child.kill() };
}

// A persistent context in `profileDir` (fresh each run); never a downloaded browser.
export function launchChromium(profileDir, options = {}) {
  return chromium.launchPersistentContext(profileDir, {
    executablePath: process.env.CHROMIUM ?? '/usr/bin/chromium',
    // The flags below ask for new headless mode themselves; Playwright must not add its own.
    headless: false,
    args: [
      '--headless=new',
      '--no-sandbox',
      '--enable-unsafe-webgpu',
      '--disable-quic',
      '--no-first-run',
      '--disable-background-networking',
      '--disable-component-update',
      '--disable-sync',
      '--enable-features=Vulkan',
      '--use-vulkan=swiftshader',
      '--use-angle=swiftshader',
      '--enable-unsafe-swiftshader',
    ],
    ...options,
  });
}
