// The benchmark page (web/bench.html): benchStyle() from the embedding API, shown as a table.
// ?run=1 starts on load, ?sizes=384,1024, ?train=1 and ?runs=N (default 3) set the options; tools/bench-browser.mjs
// drives it and reads document.body.dataset.{done,error} and the table.
import { benchStyle } from './stylenet.js';

const $ = (id) => document.getElementById(id);
const query = new URLSearchParams(location.search);
if (query.has('sizes')) $('sizes').value = query.get('sizes');
if (query.get('train') === '1') $('train').checked = true;
const runs = Number(query.get('runs') ?? 3);

async function run() {
  const sizes = $('sizes')
    .value.split(/[\s,]+/)
    .filter(Boolean)
    .map(Number);
  const body = $('figures').tBodies[0];
  body.replaceChildren();
  delete document.body.dataset.done;
  delete document.body.dataset.error;
  $('run').disabled = true;
  $('status').textContent = `Running (sizes ${sizes.join(', ')})...`;
  try {
    const report = await benchStyle({ sizes, train: $('train').checked, runs });
    for (const [name, ms] of report.figures) {
      const row = body.insertRow();
      row.insertCell().textContent = name;
      row.insertCell().textContent = ms.toFixed(1);
    }
    $('status').textContent = `Done on ${report.device}.`;
    document.body.dataset.report = JSON.stringify(report);
    document.body.dataset.done = '1';
  } catch (e) {
    $('status').textContent = `Failed: ${e.message ?? e}`;
    document.body.dataset.error = String(e.message ?? e);
  } finally {
    $('run').disabled = false;
  }
}

$('run').addEventListener('click', run);
if (query.get('run') === '1') run();
