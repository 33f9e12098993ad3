// The Khronos glTF-Validator's issues per file as one JSON line each, external resources read
// from the file's folder (inputs may be .gltf with .bin and images beside them):
// {"file": ..., "errors": [codes], "warnings": [codes]}. Usage: node tools/validate_report.mjs FILE...
import { readFile } from 'node:fs/promises';
import path from 'node:path';
import validator from 'gltf-validator';

for (const file of process.argv.slice(2)) {
  const dir = path.dirname(file);
  const report = await validator.validateBytes(new Uint8Array(await readFile(file)), {
    maxIssues: 1000,
    uri: path.basename(file),
    externalResourceFunction: async (uri) =>
      new Uint8Array(await readFile(path.join(dir, decodeURIComponent(uri)))),
  });
  const codes = (severity) =>
    report.issues.messages.filter((m) => m.severity === severity).map((m) => `${m.code} ${m.pointer ?? ''}`.trim());
  console.log(JSON.stringify({ file, errors: codes(0), warnings: codes(1) }));
}
