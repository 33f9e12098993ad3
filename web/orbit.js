// Orbit cameras for preview canvases, shared by the page (app.js) and <stylenet-stylizer>.
// A view is { yaw, pitch, zoom, panX, panY }: yaw and pitch in radians, zoom a distance factor
// (1 frames the model), pan in bounding radii (the wasm draw calls take these as they are).
//
// attachOrbit(canvas, getView, setView) wires a canvas: drag orbits, shift- or right-drag pans,
// the wheel zooms, a double-click resets; on the focused canvas (make it focusable with
// tabindex="0") the arrow keys orbit, shift + arrows pan, + and - zoom, 0 or Home resets.
// Each change calls setView(newView); the caller stores it (one slot or all, when synced) and
// redraws.

export const DEFAULT_VIEW = Object.freeze({ yaw: 0.6, pitch: 0.35, zoom: 1, panX: 0, panY: 0 });

// Per key press: 10 degrees of orbit, 15% of zoom, a tenth of the bounding radius of pan.
const KEY_ORBIT = Math.PI / 18;
const KEY_ZOOM = 1.15;
const KEY_PAN = 0.1;

const clampZoom = (z) => Math.max(0.05, Math.min(50, z));
const clampPitch = (p) => Math.max(-1.55, Math.min(1.55, p));

export function attachOrbit(canvas, getView, setView) {
  let last = null;
  const change = (f) => setView(f({ ...getView() }));
  canvas.addEventListener('contextmenu', (e) => e.preventDefault());
  canvas.addEventListener('pointerdown', (e) => {
    canvas.setPointerCapture(e.pointerId);
    last = { x: e.clientX, y: e.clientY };
  });
  canvas.addEventListener('pointerup', () => (last = null));
  canvas.addEventListener('pointercancel', () => (last = null));
  canvas.addEventListener('pointermove', (e) => {
    if (!last || e.buttons === 0) return;
    const dx = e.clientX - last.x;
    const dy = e.clientY - last.y;
    last = { x: e.clientX, y: e.clientY };
    change((v) => {
      if (e.shiftKey || e.buttons & 2 || e.buttons & 4) {
        // One canvas height of drag moves the view by about the framed height.
        const scale = (2.2 * v.zoom) / Math.max(1, canvas.clientHeight);
        v.panX += dx * scale;
        v.panY -= dy * scale;
      } else {
        v.yaw -= dx * 0.01;
        v.pitch = clampPitch(v.pitch + dy * 0.01);
      }
      return v;
    });
  });
  canvas.addEventListener(
    'wheel',
    (e) => {
      e.preventDefault();
      change((v) => ({ ...v, zoom: clampZoom(v.zoom * Math.exp(e.deltaY * 0.001)) }));
    },
    { passive: false },
  );
  canvas.addEventListener('dblclick', () => setView({ ...DEFAULT_VIEW }));
  canvas.addEventListener('keydown', (e) => {
    if (e.altKey || e.ctrlKey || e.metaKey) return;
    const pan = e.shiftKey;
    const step = {
      ArrowLeft: (v) => (pan ? { ...v, panX: v.panX - KEY_PAN } : { ...v, yaw: v.yaw + KEY_ORBIT }),
      ArrowRight: (v) => (pan ? { ...v, panX: v.panX + KEY_PAN } : { ...v, yaw: v.yaw - KEY_ORBIT }),
      ArrowUp: (v) => (pan ? { ...v, panY: v.panY + KEY_PAN } : { ...v, pitch: clampPitch(v.pitch + KEY_ORBIT) }),
      ArrowDown: (v) => (pan ? { ...v, panY: v.panY - KEY_PAN } : { ...v, pitch: clampPitch(v.pitch - KEY_ORBIT) }),
      // '=' is '+' without shift on most layouts; '_' is '-' with it.
      '+': (v) => ({ ...v, zoom: clampZoom(v.zoom / KEY_ZOOM) }),
      '=': (v) => ({ ...v, zoom: clampZoom(v.zoom / KEY_ZOOM) }),
      '-': (v) => ({ ...v, zoom: clampZoom(v.zoom * KEY_ZOOM) }),
      _: (v) => ({ ...v, zoom: clampZoom(v.zoom * KEY_ZOOM) }),
      0: () => ({ ...DEFAULT_VIEW }),
      Home: () => ({ ...DEFAULT_VIEW }),
    }[e.key];
    if (!step) return;
    // The keys are ours while the canvas has focus: the page must not scroll.
    e.preventDefault();
    change(step);
  });
}
