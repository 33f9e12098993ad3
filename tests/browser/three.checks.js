// What three.test.mjs asks of three.js in the page: load a model with GLTFLoader, measure how its
// animation stretches the triangles (against the model's own bind pose), render frames with
// WebGL and compare them. Everything is exposed on window.three for page.evaluate.
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';

const SIZE = 256;
const canvas = document.getElementById('view');
const renderer = new THREE.WebGLRenderer({ canvas, antialias: false, preserveDrawingBuffer: true });
renderer.setPixelRatio(1);
renderer.setSize(SIZE, SIZE, false);
renderer.setClearColor(0x1c1f26, 1);
const gl = renderer.getContext();

const loaded = new Map();

function load(url) {
  return new Promise((resolve, reject) => {
    new GLTFLoader().load(url, resolve, undefined, (e) => reject(new Error(`GLTFLoader: ${url}: ${e?.message ?? e}`)));
  });
}

function meshesOf(root) {
  const out = [];
  root.traverse((o) => {
    if (o.isMesh && o.geometry?.attributes?.position) out.push(o);
  });
  return out;
}

// A model in its own scene with a camera framed on its rest pose and light that shows relief.
function stage(gltf) {
  const scene = new THREE.Scene();
  scene.add(gltf.scene);
  scene.updateMatrixWorld(true);
  const box = new THREE.Box3().setFromObject(gltf.scene, true);
  const sphere = box.getBoundingSphere(new THREE.Sphere());
  const camera = new THREE.PerspectiveCamera(40, 1, sphere.radius * 0.05, sphere.radius * 20);
  const dir = new THREE.Vector3(0.5, 0.35, 1).normalize();
  const dist = (sphere.radius / Math.sin(THREE.MathUtils.degToRad(20))) * 1.05;
  camera.position.copy(sphere.center).addScaledVector(dir, dist);
  camera.lookAt(sphere.center);
  scene.add(new THREE.AmbientLight(0xffffff, 0.4));
  const sun = new THREE.DirectionalLight(0xffffff, 2.5);
  sun.position.copy(sphere.center).add(new THREE.Vector3(-1, 2, 1.5).multiplyScalar(sphere.radius * 3));
  sun.target.position.copy(sphere.center);
  scene.add(sun, sun.target);
  return { scene, camera, radius: sphere.radius };
}

function render(st) {
  renderer.render(st.scene, st.camera);
  const px = new Uint8Array(SIZE * SIZE * 4);
  gl.readPixels(0, 0, SIZE, SIZE, gl.RGBA, gl.UNSIGNED_BYTE, px);
  return px;
}

// Share of pixels whose largest channel difference exceeds 8/255, and the mean difference.
function diff(a, b) {
  let changed = 0;
  let sum = 0;
  for (let i = 0; i < a.length; i += 4) {
    const d = Math.max(Math.abs(a[i] - b[i]), Math.abs(a[i + 1] - b[i + 1]), Math.abs(a[i + 2] - b[i + 2]));
    sum += d;
    if (d > 8) changed++;
  }
  return { changed: changed / (a.length / 4), mean: sum / (a.length / 4) };
}

function coverage(px) {
  let n = 0;
  for (let i = 0; i < px.length; i += 4) {
    if (Math.abs(px[i] - 28) > 3 || Math.abs(px[i + 1] - 31) > 3 || Math.abs(px[i + 2] - 38) > 3) n++;
  }
  return n / (px.length / 4);
}

// Loads url (kept under key) and says what it holds.
async function open(key, url) {
  const gltf = await load(url);
  const st = stage(gltf);
  const meshes = meshesOf(gltf.scene);
  const entry = { gltf, st, meshes };
  loaded.set(key, entry);
  let triangles = 0;
  for (const m of meshes) triangles += (m.geometry.index ? m.geometry.index.count : m.geometry.attributes.position.count) / 3;
  return {
    meshes: meshes.length,
    skinned: meshes.filter((m) => m.isSkinnedMesh).length,
    triangles,
    clips: gltf.animations.map((c) => ({ name: c.name, duration: c.duration, tracks: c.tracks.length })),
    normalMaps: normalMapped(meshes).length,
    coverage: coverage(render(st)),
  };
}

function triangles(geometry) {
  const n = geometry.attributes.position.count;
  const idx = geometry.index ? geometry.index.array : null;
  const count = idx ? idx.length : n;
  const tri = new Uint32Array(count - (count % 3));
  for (let i = 0; i < tri.length; i++) tri[i] = idx ? idx[i] : i;
  return tri;
}

// World positions of every vertex: posed (skinning and morphs as three applies them) or in the
// bind pose (the geometry through the mesh's world matrix: what three draws with every joint at
// its bind transform).
function positions(mesh, posed, out) {
  const v = new THREE.Vector3();
  const pos = mesh.geometry.attributes.position;
  for (let i = 0; i < pos.count; i++) {
    if (posed) {
      mesh.getVertexPosition(i, v).applyMatrix4(mesh.matrixWorld);
    } else {
      v.fromBufferAttribute(pos, i).applyMatrix4(mesh.matrixWorld);
    }
    out[3 * i] = v.x;
    out[3 * i + 1] = v.y;
    out[3 * i + 2] = v.z;
  }
  return out;
}

function len(p, a, b) {
  return Math.hypot(p[3 * a] - p[3 * b], p[3 * a + 1] - p[3 * b + 1], p[3 * a + 2] - p[3 * b + 2]);
}

function percentile(sorted, q) {
  if (!sorted.length) return NaN;
  return sorted[Math.min(sorted.length - 1, Math.floor(q * sorted.length))];
}

// Per triangle, its worst edge's stretch max(l/l0, l0/l) against the bind pose, over `samples`
// times inside each clip. Edges shorter than 1e-5 of the model's radius in the bind pose are left
// out (degenerate triangles have no ratio). Returns percentiles over all triangles x times.
function edgeStats(entry, samples) {
  const { gltf, st, meshes } = entry;
  st.scene.updateMatrixWorld(true);
  const eps = st.radius * 1e-5;
  const data = meshes.map((m) => {
    const tri = triangles(m.geometry);
    const bind = positions(m, false, new Float32Array(m.geometry.attributes.position.count * 3));
    const l0 = new Float32Array(tri.length);
    for (let t = 0; t < tri.length; t += 3) {
      for (let e = 0; e < 3; e++) l0[t + e] = len(bind, tri[t + e], tri[t + ((e + 1) % 3)]);
    }
    return { m, tri, l0, posed: new Float32Array(bind.length) };
  });
  const values = [];
  const edges = [];
  const perClip = [];
  for (const clip of gltf.animations) {
    const mixer = new THREE.AnimationMixer(gltf.scene);
    mixer.clipAction(clip).play();
    let worst = 0;
    for (let k = 0; k < samples; k++) {
      mixer.setTime((clip.duration * (k + 0.5)) / samples);
      st.scene.updateMatrixWorld(true);
      for (const d of data) {
        positions(d.m, true, d.posed);
        for (let t = 0; t < d.tri.length; t += 3) {
          let w = 0;
          let any = false;
          for (let e = 0; e < 3; e++) {
            const a = d.l0[t + e];
            if (!(a > eps)) continue;
            const r = len(d.posed, d.tri[t + e], d.tri[t + ((e + 1) % 3)]) / a;
            w = Math.max(w, r, 1 / r);
            edges.push(Math.max(r, 1 / r));
            any = true;
          }
          values.push(any ? w : NaN);
          if (any) worst = Math.max(worst, w);
        }
      }
    }
    mixer.stopAllAction();
    mixer.uncacheRoot(gltf.scene);
    perClip.push({ name: clip.name, worst });
  }
  entry.stretch = Float32Array.from(values);
  const sorted = values.filter((x) => !Number.isNaN(x)).sort((a, b) => a - b);
  edges.sort((a, b) => a - b);
  return {
    edgeP99: percentile(edges, 0.99),
    edgeP95: percentile(edges, 0.95),
    p95: percentile(sorted, 0.95),
    samples: sorted.length,
    p50: percentile(sorted, 0.5),
    p99: percentile(sorted, 0.99),
    max: sorted.length ? sorted[sorted.length - 1] : NaN,
    perClip,
  };
}

// Two frames of each clip, rendered: how much of the screen changes between them.
function frameDiffs(entry) {
  const { gltf, st } = entry;
  const out = [];
  for (const clip of gltf.animations) {
    const mixer = new THREE.AnimationMixer(gltf.scene);
    mixer.clipAction(clip).play();
    mixer.setTime(clip.duration * 0.2);
    const a = render(st);
    mixer.setTime(clip.duration * 0.6);
    const b = render(st);
    mixer.stopAllAction();
    mixer.uncacheRoot(gltf.scene);
    out.push({ name: clip.name, coverage: Math.max(coverage(a), coverage(b)), ...diff(a, b) });
  }
  return out;
}

const NORMAL_SLOTS = ['normalMap', 'clearcoatNormalMap'];

function normalMapped(meshes) {
  const mats = new Set();
  for (const m of meshes) {
    for (const mat of Array.isArray(m.material) ? m.material : [m.material]) {
      if (NORMAL_SLOTS.some((s) => mat?.[s])) mats.add(mat);
    }
  }
  return [...mats];
}

// The normal-mapped meshes alone (the rest hidden, the camera framed on them) rendered with
// their normal maps and with them taken off; the change is a share of the pixels they cover.
function normalMapDiff(entry) {
  const mats = normalMapped(entry.meshes);
  const shown = entry.meshes.filter((m) => (Array.isArray(m.material) ? m.material : [m.material]).some((x) => mats.includes(x)));
  const hidden = entry.meshes.filter((m) => !shown.includes(m) && m.visible);
  for (const m of hidden) m.visible = false;
  const box = new THREE.Box3();
  for (const m of shown) box.expandByObject(m, true);
  const sphere = box.getBoundingSphere(new THREE.Sphere());
  const camera = entry.st.camera.clone();
  const dir = new THREE.Vector3(0.5, 0.35, 1).normalize();
  camera.position.copy(sphere.center).addScaledVector(dir, (sphere.radius / Math.sin(THREE.MathUtils.degToRad(20))) * 1.05);
  camera.near = sphere.radius * 0.05;
  camera.far = sphere.radius * 20;
  camera.updateProjectionMatrix();
  camera.lookAt(sphere.center);
  const st = { ...entry.st, camera };
  const withMaps = render(st);
  const saved = mats.map((mat) => NORMAL_SLOTS.map((sl) => mat[sl]));
  for (const mat of mats) {
    for (const sl of NORMAL_SLOTS) mat[sl] = null;
    mat.needsUpdate = true;
  }
  const without = render(st);
  mats.forEach((mat, i) => {
    NORMAL_SLOTS.forEach((sl, k) => (mat[sl] = saved[i][k]));
    mat.needsUpdate = true;
  });
  for (const m of hidden) m.visible = true;
  const cov = coverage(withMaps);
  const d = diff(withMaps, without);
  return { materials: mats.length, meshes: shown.length, coverage: cov, changed: d.changed / Math.max(cov, 1e-9), mean: d.mean / Math.max(cov, 1e-9) };
}

// A rig left unmoved: the source's skeleton, skins and animations with the stylized output's
// bind-pose vertices put in (mesh by mesh, where the vertex counts agree).
async function unmovedRig(key, srcUrl, outKey) {
  const entry = await open(key, srcUrl).then(() => loaded.get(key));
  const out = loaded.get(outKey);
  if (entry.meshes.length !== out.meshes.length) return { swapped: 0, reason: 'mesh counts differ' };
  let swapped = 0;
  entry.meshes.forEach((m, i) => {
    const o = out.meshes[i];
    if (o.geometry.attributes.position.count !== m.geometry.attributes.position.count) return;
    m.geometry = m.geometry.clone();
    m.geometry.setAttribute('position', o.geometry.attributes.position.clone());
    if (o.geometry.index) m.geometry.setIndex(o.geometry.index.clone());
    swapped++;
  });
  return { swapped, meshes: entry.meshes.length };
}

// Triangle by triangle (same triangles, same times): the output's stretch over the source's.
function pairedStretch(key, refKey) {
  const a = loaded.get(key).stretch;
  const b = loaded.get(refKey).stretch;
  if (!a || !b || a.length !== b.length) return null;
  const q = [];
  for (let i = 0; i < a.length; i++) if (a[i] > 0 && b[i] > 0) q.push(a[i] / b[i]);
  q.sort((x, y) => x - y);
  return { p50: percentile(q, 0.5), p95: percentile(q, 0.95), p99: percentile(q, 0.99), max: q[q.length - 1] };
}

// Where separate meshes touch in the bind pose (a vertex within 5% of the model's radius of a
// vertex of another mesh: a wheel and its axle, a head and its body), chosen on `refKey`: how
// far each such pair's distance drifts under the animation, as a share of the model's radius,
// minus the drift of the same pair in the reference (the source). Rigid parts rotating about the
// wrong pivot drift apart; parts whose pivots followed the warp drift like the source's.
function contactPairs(entry) {
  const { st, meshes } = entry;
  st.scene.updateMatrixWorld(true);
  const bind = meshes.map((m) => positions(m, false, new Float32Array(m.geometry.attributes.position.count * 3)));
  const near = st.radius * 0.05;
  const pairs = [];
  for (let i = 0; i < meshes.length; i++) {
    for (let j = 0; j < meshes.length; j++) {
      if (i === j) continue;
      const a = bind[i];
      const b = bind[j];
      for (let u = 0; u < a.length / 3; u++) {
        let best = Infinity;
        let bv = -1;
        for (let v = 0; v < b.length / 3; v++) {
          const d = (a[3 * u] - b[3 * v]) ** 2 + (a[3 * u + 1] - b[3 * v + 1]) ** 2 + (a[3 * u + 2] - b[3 * v + 2]) ** 2;
          if (d < best) {
            best = d;
            bv = v;
          }
        }
        if (Math.sqrt(best) < near) pairs.push([i, u, j, bv]);
      }
    }
  }
  return pairs;
}

function drift(entry, pairs, samples) {
  const { gltf, st, meshes } = entry;
  st.scene.updateMatrixWorld(true);
  const bind = meshes.map((m) => positions(m, false, new Float32Array(m.geometry.attributes.position.count * 3)));
  const posed = bind.map((b) => new Float32Array(b.length));
  const d = (p, q, u, v) => Math.hypot(p[3 * u] - q[3 * v], p[3 * u + 1] - q[3 * v + 1], p[3 * u + 2] - q[3 * v + 2]);
  const out = [];
  for (const clip of gltf.animations) {
    const mixer = new THREE.AnimationMixer(gltf.scene);
    mixer.clipAction(clip).play();
    for (let k = 0; k < samples; k++) {
      mixer.setTime((clip.duration * (k + 0.5)) / samples);
      st.scene.updateMatrixWorld(true);
      meshes.forEach((m, i) => positions(m, true, posed[i]));
      for (const [i, u, j, v] of pairs) out.push((d(posed[i], posed[j], u, v) - d(bind[i], bind[j], u, v)) / st.radius);
    }
    mixer.stopAllAction();
    mixer.uncacheRoot(gltf.scene);
  }
  return out;
}

function contactDrift(key, refKey, samples) {
  const ref = loaded.get(refKey);
  const entry = loaded.get(key);
  const same = ref.meshes.length === entry.meshes.length
    && ref.meshes.every((m, i) => m.geometry.attributes.position.count === entry.meshes[i].geometry.attributes.position.count);
  if (!same) return { pairs: 0, reason: 'meshes differ from the source' };
  ref.contacts ??= contactPairs(ref);
  if (!ref.contacts.length) return { pairs: 0, reason: 'no meshes touch' };
  const a = drift(entry, ref.contacts, samples);
  const b = drift(ref, ref.contacts, samples);
  const q = a.map((x, i) => Math.abs(x - b[i])).sort((x, y) => x - y);
  return { pairs: ref.contacts.length, p50: percentile(q, 0.5), p99: percentile(q, 0.99), max: q[q.length - 1] };
}

window.three = {
  contactDrift,
  pairedStretch,
  revision: THREE.REVISION,
  webgl: () => ({
    version: gl.getParameter(gl.VERSION),
    renderer: gl.getParameter(gl.RENDERER),
    isWebGL2: renderer.capabilities.isWebGL2 ?? true,
  }),
  open,
  unmovedRig,
  edgeStats: (key, samples) => edgeStats(loaded.get(key), samples),
  frameDiffs: (key) => frameDiffs(loaded.get(key)),
  normalMapDiff: (key) => normalMapDiff(loaded.get(key)),
  drop: (key) => {
    const e = loaded.get(key);
    if (e) {
      e.st.scene.traverse((o) => {
        o.geometry?.dispose?.();
      });
      loaded.delete(key);
    }
  },
};
window.threeReady = true;
