// Ocellus web UI: the 3-D view of the tracks, fed by the run's WebSocket (/ws).
// Every asset comes from the run itself; nothing is loaded from another host.
import * as THREE from './three.module.min.js';
import { OrbitControls } from './OrbitControls.js';
import { CSS2DRenderer, CSS2DObject } from './CSS2DRenderer.js';

// The world frame is Z up (docs/ARCHITECTURE.md).
THREE.Object3D.DEFAULT_UP.set(0, 0, 1);

const TRAIL = 30;            // trail length, updates (half a second at 60 Hz)
const MARKER_RADIUS = 0.018; // drawn radius, metres

// What the page shows, read back from the scene graph (for users' scripts and the
// browser test): the marker IDs and body names that are in the 3-D scene right now.
const state = {
  connected: false,
  rig: null,
  frame: -1,
  updates: 0,
  cameras: [],
  health: null,
  webgl: true,
  markers: [],
  bodies: [],
  // Camera panes by camera name: the newest frame shown and what was drawn over it.
  panes: {},
  renders: 0,
  // From the newest update: every output's send latency, and the sets complete, partial
  // and missed since the warm-up.
  outputs: [],
  sets: null,
  // A live wand calibration (`calibrate wand --live --ui`): its newest state as it came,
  // the states taken, and per camera the coverage cells drawn filled.
  calibration: null,
  calibrationUpdates: 0,
  coverageDrawn: {},
  // The run's takes (`--takes DIR`): their newest state, and the last answer to the
  // Record button.
  recording: null,
  recordResult: null,
};
window.ocellusState = state;

const view = document.getElementById('view');
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x15181c);
const camera = new THREE.PerspectiveCamera(50, 1, 0.01, 100);
camera.position.set(3.5, -3.5, 2.8);

let renderer = null;
try {
  renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio);
  view.appendChild(renderer.domElement);
} catch (e) {
  state.webgl = false;
  view.textContent = 'This browser has no WebGL: the 3-D view is off (the lists still update).';
}
const labels = new CSS2DRenderer();
labels.domElement.style.position = 'absolute';
labels.domElement.style.top = '0';
labels.domElement.style.pointerEvents = 'none';
view.appendChild(labels.domElement);

const controls = new OrbitControls(camera, renderer ? renderer.domElement : view);
controls.target.set(0, 0, 1);
controls.update();

// The 3-D view is drawn only when something changed (tracks, the rig, the user's
// orbiting, a resize), at most MAX_RENDER_HZ times a second: a still scene costs no GPU.
const MAX_RENDER_HZ = 30;
let dirty = true;
controls.addEventListener('change', () => { dirty = true; });

function resize() {
  dirty = true;
  const w = view.clientWidth, h = view.clientHeight;
  camera.aspect = w / Math.max(h, 1);
  camera.updateProjectionMatrix();
  if (renderer) renderer.setSize(w, h);
  labels.setSize(w, h);
}
window.addEventListener('resize', resize);
resize();

// Floor grid (1 m cells, 10 cm minor) in the XY plane, and the world axes.
const grid = new THREE.GridHelper(6, 60, 0x3a424c, 0x262c33);
grid.rotation.x = Math.PI / 2;
scene.add(grid);
scene.add(new THREE.AxesHelper(0.5));
scene.add(new THREE.AmbientLight(0xffffff, 0.6));
const sun = new THREE.DirectionalLight(0xffffff, 1.4);
sun.position.set(2, -3, 5);
scene.add(sun);

function label(text, cls) {
  const div = document.createElement('div');
  div.className = 'label ' + (cls || '');
  div.textContent = text;
  return new CSS2DObject(div);
}

function colourOf(id) {
  const c = new THREE.Color();
  c.setHSL((id * 0.618034) % 1, 0.75, 0.6);
  return c;
}

// --- the rig: cameras, volume, bodies ------------------------------------------------
const rigGroup = new THREE.Group();
scene.add(rigGroup);
const bodyInfo = new Map(); // id -> {name, markers}

function onHello(h) {
  rigGroup.clear();
  state.rig = h.rig;
  document.getElementById('rig').textContent = 'Ocellus · ' + h.rig;
  state.cameras = h.cameras.map((c) => c.name);
  for (const c of h.cameras) {
    const [o, k] = [c.centre, c.corners];
    const pts = [];
    for (let i = 0; i < 4; i++) {
      pts.push(...o, ...k[i]);
      pts.push(...k[i], ...k[(i + 1) % 4]);
    }
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.Float32BufferAttribute(pts, 3));
    const lines = new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color: 0x8fc1ff }));
    lines.name = 'camera:' + c.name;
    const l = label(c.name, 'camera');
    l.position.set(...o);
    lines.add(l);
    rigGroup.add(lines);
  }
  if (h.volume) {
    const box = new THREE.Box3(new THREE.Vector3(...h.volume.min), new THREE.Vector3(...h.volume.max));
    rigGroup.add(new THREE.Box3Helper(box, 0x46505c));
  }
  bodyInfo.clear();
  for (const b of h.bodies) bodyInfo.set(b.id, b);
  makePanes(h.cameras);
  document.getElementById('calib').hidden = !h.calibration;
  document.getElementById('rec').hidden = !h.takes;
  dirty = true;
}

// --- markers and bodies ----------------------------------------------------------------
const markerGroup = new THREE.Group();
const bodyGroup = new THREE.Group();
scene.add(markerGroup, bodyGroup);
const markers = new Map(); // id -> {mesh, trail, positions, count, last}
const bodies = new Map();  // id -> {group}
const sphere = new THREE.SphereGeometry(MARKER_RADIUS, 16, 12);

function markerObject(id) {
  const mat = new THREE.MeshStandardMaterial({ color: colourOf(id), roughness: 0.4 });
  const mesh = new THREE.Mesh(sphere, mat);
  mesh.name = 'marker:' + id;
  mesh.userData = { kind: 'marker', id };
  const l = label(String(id));
  l.position.set(0, 0, MARKER_RADIUS * 2.2);
  mesh.add(l);
  const positions = new Float32Array(TRAIL * 3);
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(positions, 3));
  g.setDrawRange(0, 0);
  const trail = new THREE.Line(g, new THREE.LineBasicMaterial({ color: colourOf(id), transparent: true, opacity: 0.6 }));
  trail.frustumCulled = false;
  markerGroup.add(mesh, trail);
  return { mesh, trail, positions, count: 0, last: null };
}

function bodyObject(id) {
  const info = bodyInfo.get(id);
  const name = info ? info.name : 'body ' + id;
  const group = new THREE.Group();
  group.name = 'body:' + name;
  group.userData = { kind: 'body', id, name };
  const axes = new THREE.AxesHelper(0.15);
  axes.userData = group.userData;
  group.add(axes);
  const l = label(name, 'body');
  l.position.set(0, 0, 0.06);
  group.add(l);
  bodyGroup.add(group);
  return { group };
}

function camerasOf(mask) {
  return state.cameras.filter((_, i) => mask & (1 << i));
}

function onTracks(m) {
  state.frame = m.frame;
  state.updates += 1;
  state.health = m.health;
  const seen = new Set();
  for (const [id, x, y, z, body, flags, err, mask] of m.points) {
    if (x === null || y === null || z === null) continue;
    seen.add(id);
    let o = markers.get(id);
    if (!o) {
      o = markerObject(id);
      markers.set(id, o);
    }
    o.mesh.position.set(x, y, z);
    const tentative = (flags & 1) !== 0;
    o.mesh.scale.setScalar(tentative ? 0.6 : 1);
    o.mesh.material.color.set(body >= 0 ? 0xffd75e : tentative ? 0x7d8691 : colourOf(id));
    o.last = { id, x, y, z, body, flags, err, cameras: camerasOf(mask) };
    // The trail: shift by one, newest last.
    o.positions.copyWithin(0, 3);
    o.positions.set([x, y, z], (TRAIL - 1) * 3);
    o.count = Math.min(o.count + 1, TRAIL);
    o.trail.geometry.setDrawRange(TRAIL - o.count, o.count);
    o.trail.geometry.attributes.position.needsUpdate = true;
  }
  for (const [id, o] of markers) {
    if (!seen.has(id)) {
      markerGroup.remove(o.mesh, o.trail);
      o.mesh.material.dispose();
      o.trail.geometry.dispose();
      o.trail.material.dispose();
      markers.delete(id);
    }
  }
  const posed = new Set();
  for (const [id, x, y, z, qw, qx, qy, qz] of m.bodies) {
    if ([x, y, z, qw, qx, qy, qz].some((v) => v === null)) continue;
    posed.add(id);
    let b = bodies.get(id);
    if (!b) {
      b = bodyObject(id);
      bodies.set(id, b);
    }
    b.group.position.set(x, y, z);
    b.group.quaternion.set(qx, qy, qz, qw);
    b.group.userData.last = { x, y, z, qw, qx, qy, qz };
  }
  for (const [id, b] of bodies) {
    if (!posed.has(id)) {
      bodyGroup.remove(b.group);
      bodies.delete(id);
    }
  }
  // What the scene holds now.
  state.markers = markerGroup.children.filter((c) => c.userData.kind === 'marker').map((c) => c.userData.id).sort((a, b) => a - b);
  state.bodies = bodyGroup.children.map((c) => c.userData.name).sort();
  state.bodyIds = bodyGroup.children.map((c) => c.userData.id).sort((a, b) => a - b);
  dirty = true;
  showPanel(m);
}

// --- camera panes ------------------------------------------------------------------------
// Each update is a JSON text ("type": "camera") and then a binary thumbnail: b"OCTH",
// camera index, width, height (u16 LE), reserved (u16), sequence (u32 LE), grey pixels.
const panes = [];          // by camera index
const pendingPane = new Map(); // camera index -> its JSON text, waiting for the pixels

function makePanes(cameras) {
  const strip = document.getElementById('cams');
  strip.replaceChildren();
  panes.length = 0;
  state.panes = {};
  cameras.forEach((c, i) => {
    const div = document.createElement('div');
    div.className = 'pane';
    const canvas = document.createElement('canvas');
    const [w, h] = c.size;
    // Drawn at about the size it is shown (the strip is 200 px high).
    canvas.height = Math.round(160 * (window.devicePixelRatio || 1));
    canvas.width = Math.round(canvas.height * w / h);
    const cap = document.createElement('div');
    cap.className = 'cap';
    cap.textContent = c.name + ' · waiting for frames';
    const tools = document.createElement('div');
    tools.className = 'tools';
    const button = (text, cls, onClick) => {
      const b = document.createElement('button');
      b.textContent = text;
      b.className = cls;
      b.addEventListener('click', onClick);
      tools.append(b);
      return b;
    };
    div.append(tools, canvas, cap);
    strip.append(div);
    const thumb = document.createElement('canvas');
    const p = { name: c.name, size: c.size, canvas, ctx: canvas.getContext('2d'), cap, thumb, tctx: thumb.getContext('2d'),
      image: null, last: null, editing: null, drag: null, tools };
    panes[i] = p;
    // The mask editor: drag rectangles on the frame, then save them into the rig.
    button('masks', 'edit', () => startEditing(p));
    button('save', 'save', () => saveMasks(p));
    button('clear', 'clear', () => { if (p.editing) { p.editing.rects = []; redraw(p); } });
    button('cancel', 'cancel', () => { p.editing = null; showTools(p); redraw(p); });
    showTools(p);
    const toFrame = (e) => {
      const r = canvas.getBoundingClientRect();
      return [Math.min(Math.max(((e.clientX - r.left) / r.width) * p.size[0], 0), p.size[0]),
        Math.min(Math.max(((e.clientY - r.top) / r.height) * p.size[1], 0), p.size[1])];
    };
    canvas.addEventListener('mousedown', (e) => {
      if (!p.editing) return;
      p.drag = { from: toFrame(e), to: toFrame(e) };
      e.preventDefault();
    });
    canvas.addEventListener('mousemove', (e) => {
      if (!p.drag) return;
      p.drag.to = toFrame(e);
      redraw(p);
    });
    window.addEventListener('mouseup', () => {
      if (!p.drag) return;
      const [a, b] = [p.drag.from, p.drag.to];
      p.drag = null;
      const r = [Math.floor(Math.min(a[0], b[0])), Math.floor(Math.min(a[1], b[1])),
        Math.ceil(Math.max(a[0], b[0])), Math.ceil(Math.max(a[1], b[1]))];
      if (r[2] - r[0] >= 2 && r[3] - r[1] >= 2) p.editing.rects.push(r);
      redraw(p);
    });
  });
}

function showTools(p) {
  for (const b of p.tools.children) {
    b.hidden = b.className === 'edit' ? !!p.editing : !p.editing;
  }
}

function startEditing(p) {
  p.editing = { rects: p.last ? p.last.masks.map((r) => r.slice()) : [] };
  showTools(p);
  redraw(p);
}

function redraw(p) {
  if (p.last) drawPane(p, p.last);
}

async function saveMasks(p) {
  if (!p.editing) return;
  const rects = p.editing.rects;
  let result;
  try {
    const r = await fetch('/masks', {
      method: 'POST',
      headers: { 'Content-Type': 'application/json' },
      body: JSON.stringify({ camera: p.name, rects }),
    });
    result = Object.assign({ status: r.status }, await r.json());
  } catch (e) {
    result = { status: 0, error: String(e) };
  }
  state.maskSave = result;
  if (result.status === 200) {
    p.editing = null;
    showTools(p);
  }
  p.notice = result.status === 200 ? 'masks saved in ' + result.saved + '; fusion uses them ' + result.fusion :
    'masks not saved: ' + result.error;
  redraw(p);
}

function onPaneText(m) {
  pendingPane.set(m.camera, m);
}

function onPanePixels(buf) {
  const v = new DataView(buf);
  if (buf.byteLength < 16 || v.getUint32(0, false) !== 0x4f435448) return; // "OCTH"
  const i = v.getUint16(4, true), w = v.getUint16(6, true), h = v.getUint16(8, true);
  const m = pendingPane.get(i);
  const p = panes[i];
  pendingPane.delete(i);
  if (!m || !p || buf.byteLength < 16 + w * h) return;
  p.last = m;
  const grey = new Uint8Array(buf, 16, w * h);
  if (w > 0 && h > 0) {
    if (!p.image || p.image.width !== w || p.image.height !== h) {
      p.image = new ImageData(w, h);
      p.thumb.width = w;
      p.thumb.height = h;
    }
    const d = p.image.data;
    let sum = 0;
    for (let k = 0; k < w * h; k++) {
      const g = grey[k];
      d[4 * k] = g; d[4 * k + 1] = g; d[4 * k + 2] = g; d[4 * k + 3] = 255;
      sum = (sum + g * (k % 251 + 1)) >>> 0;
    }
    p.tctx.putImageData(p.image, 0, 0);
    p.checksum = sum;
  }
  drawPane(p, m);
}

function drawPane(p, m) {
  const ctx = p.ctx, W = p.canvas.width, H = p.canvas.height;
  ctx.imageSmoothingEnabled = false;
  ctx.fillStyle = '#000';
  ctx.fillRect(0, 0, W, H);
  if (p.image) ctx.drawImage(p.thumb, 0, 0, W, H);
  // Full-resolution pixel centres to canvas coordinates.
  const sx = W / m.size[0], sy = H / m.size[1];
  const X = (x) => (x + 0.5) * sx, Y = (y) => (y + 0.5) * sy;
  ctx.lineWidth = 1.5;
  ctx.strokeStyle = 'rgba(224, 90, 90, 0.9)';
  ctx.fillStyle = 'rgba(224, 90, 90, 0.25)';
  for (const [x0, y0, x1, y1] of m.masks) {
    ctx.fillRect(x0 * sx, y0 * sy, (x1 - x0) * sx, (y1 - y0) * sy);
    ctx.strokeRect(x0 * sx, y0 * sy, (x1 - x0) * sx, (y1 - y0) * sy);
  }
  if (p.editing) {
    // The masks being edited, and the one being dragged.
    ctx.strokeStyle = '#ffb14a';
    ctx.fillStyle = 'rgba(255, 177, 74, 0.3)';
    const boxes = p.editing.rects.slice();
    if (p.drag) {
      const [a, b] = [p.drag.from, p.drag.to];
      boxes.push([Math.min(a[0], b[0]), Math.min(a[1], b[1]), Math.max(a[0], b[0]), Math.max(a[1], b[1])]);
    }
    for (const [x0, y0, x1, y1] of boxes) {
      ctx.fillRect(x0 * sx, y0 * sy, (x1 - x0) * sx, (y1 - y0) * sy);
      ctx.strokeRect(x0 * sx, y0 * sy, (x1 - x0) * sx, (y1 - y0) * sy);
    }
  }
  // A calibration's coverage over the frame: the cells still without a sample are tinted.
  const cov = coverageOf(p.name);
  if (cov) {
    const [cols, rows] = cov.grid;
    const cw = W / cols, ch = H / rows;
    ctx.fillStyle = 'rgba(224, 90, 90, 0.22)';
    cov.counts.forEach((n, k) => {
      if (n === 0) ctx.fillRect((k % cols) * cw, Math.floor(k / cols) * ch, cw, ch);
    });
  }
  ctx.strokeStyle = '#6fe07a';
  for (const [x, y, area] of m.detections) {
    ctx.beginPath();
    ctx.arc(X(x), Y(y), Math.max(4, Math.sqrt(area / Math.PI) * sx + 3), 0, 2 * Math.PI);
    ctx.stroke();
  }
  ctx.font = '11px system-ui, sans-serif';
  for (const [id, x, y, onBody] of m.projected) {
    const cx = X(x), cy = Y(y);
    ctx.strokeStyle = onBody ? '#ffd75e' : '#8fc1ff';
    ctx.beginPath();
    ctx.moveTo(cx - 6, cy); ctx.lineTo(cx + 6, cy);
    ctx.moveTo(cx, cy - 6); ctx.lineTo(cx, cy + 6);
    ctx.stroke();
    ctx.fillStyle = ctx.strokeStyle;
    ctx.fillText(String(id), cx + 5, cy - 5);
  }
  const ms = (us) => (us / 1000).toFixed(1) + ' ms';
  p.cap.textContent = m.name + ' · ' + m.fps.toFixed(1) + ' fps · ' + m.detections.length + ' blobs · ' +
    m.projected.length + ' tracked\nexp→pub ' + ms(m.exposure_to_publish_us) + ' · age ' + ms(m.age_us) +
    ' · restarts ' + m.restarts + ' · sets without ' + m.sets_without + (m.error ? '\n' + m.error : '') +
    (p.editing ? '\nediting masks: drag on the frame, then save' : p.notice ? '\n' + p.notice : '');
  p.cap.title = p.cap.textContent;
  p.cap.className = 'cap' + (m.error ? ' bad' : '');
  const prev = state.panes[m.name];
  state.panes[m.name] = {
    sequence: m.sequence,
    updates: (prev ? prev.updates : 0) + 1,
    checksum: p.checksum === undefined ? null : p.checksum,
    detections: m.detections.length,
    projected: m.projected.length,
    masks: m.masks.length,
    fps: m.fps,
    restarts: m.restarts,
    sets_without: m.sets_without,
    error: m.error,
  };
}

// --- the calibration view ----------------------------------------------------------------
function coverageOf(name) {
  const c = state.calibration;
  if (!c || !c.coverage) return null;
  const i = c.cameras.indexOf(name);
  return i >= 0 ? c.coverage[i] : null;
}

const el = (tag, text, cls) => {
  const e = document.createElement(tag);
  if (text !== undefined) e.textContent = text;
  if (cls) e.className = cls;
  return e;
};
const covCanvases = new Map();
function onCalibration(m) {
  state.calibration = m;
  state.calibrationUpdates += 1;
  document.getElementById('calib').hidden = false;
  const phase = document.getElementById('c-phase');
  const secs = (ms) => (ms / 1000).toFixed(1) + ' s';
  const text = {
    collecting: 'collecting: ' + (m.samples || 0) + ' samples from ' + (m.frames || 0) + ' frame sets' +
      (m.total_ms ? ' · ' + secs(m.elapsed_ms) + ' of ' + secs(m.total_ms) : '') +
      (m.dropped ? ' · ' + m.dropped + ' dropped' : ''),
    solving: 'solving: bundle adjustment of ' + (m.samples || 0) + ' samples…',
    done: 'done: calibration written',
    failed: 'failed: ' + m.error,
  }[m.phase] || m.phase;
  phase.textContent = text;
  phase.className = m.phase;
  const done = m.phase === 'collecting' && m.total_ms ? m.elapsed_ms / m.total_ms : 1;
  document.getElementById('c-bar').style.width = (100 * Math.min(1, done)).toFixed(1) + '%';
  if (!m.per_camera) return;
  const names = m.cameras;
  // Per camera: samples, coverage (the console's 4×4 cells), frames dropped as crowded.
  const cams = document.getElementById('c-cameras');
  const head = el('tr');
  head.append(el('th', 'camera'), el('td', 'samples'), el('td', 'coverage'), el('td', 'crowded'));
  cams.replaceChildren(head, ...names.map((n, i) => {
    const tr = el('tr');
    tr.append(el('th', n), el('td', String(m.per_camera[i])),
      el('td', (100 * m.coverage_fraction[i]).toFixed(0) + ' %'), el('td', String(m.crowded[i])));
    return tr;
  }));
  // The pair matrix (diagonal: the camera alone); pairs under the minimum in red, the
  // weakest shaded.
  const pairs = document.getElementById('c-pairs');
  const top = el('tr');
  top.append(el('th', ''), ...names.map((n) => el('th', n)));
  const w = m.weakest;
  pairs.replaceChildren(top, ...names.map((na, a) => {
    const tr = el('tr');
    tr.append(el('th', na));
    names.forEach((_, b) => {
      const v = a === b ? m.per_camera[a] : m.pair_common[a][b];
      const weakest = w && ((w.a === a && w.b === b) || (w.a === b && w.b === a));
      tr.append(el('td', String(v), (a !== b && v < m.min_pair_samples ? 'weak' : '') + (weakest ? ' weakest' : '')));
    });
    return tr;
  }));
  document.getElementById('c-weakest').textContent = w ?
    'weakest pair ' + names[w.a] + '–' + names[w.b] + ': ' + w.samples + ' common samples' +
      (w.samples < m.min_pair_samples ? ' (needs ' + m.min_pair_samples + ': wave where both see it)' : '') : '';
  // Each camera's coverage: detections per cell on a log scale, empty cells red.
  const box = document.getElementById('c-coverage');
  names.forEach((n, i) => {
    const g = m.coverage[i];
    let c = covCanvases.get(n);
    if (!c) {
      const div = el('div', undefined, 'cov');
      const canvas = el('canvas');
      const cap = el('span');
      div.append(canvas, cap);
      box.append(div);
      c = { canvas, cap };
      covCanvases.set(n, c);
    }
    const [cols, rows] = g.grid;
    const cell = 8;
    c.canvas.width = cols * cell;
    c.canvas.height = rows * cell;
    const ctx = c.canvas.getContext('2d');
    const most = Math.log(1 + Math.max(1, ...g.counts));
    let filled = 0;
    g.counts.forEach((k, j) => {
      if (k > 0) filled += 1;
      const a = k > 0 ? 0.25 + 0.75 * Math.log(1 + k) / most : 0;
      ctx.fillStyle = k > 0 ? 'rgba(111, 224, 122, ' + a.toFixed(3) + ')' : '#3a2226';
      ctx.fillRect((j % cols) * cell, Math.floor(j / cols) * cell, cell - 1, cell - 1);
    });
    c.cap.textContent = n + ' · ' + filled + '/' + g.counts.length + ' cells';
    state.coverageDrawn[n] = filled;
  });
  // The result: per camera reprojection error and observations, the wand's length.
  const res = document.getElementById('c-result');
  if (m.phase === 'done' && m.result) {
    const r = m.result;
    const t = el('table');
    const h = el('tr');
    h.append(el('th', 'camera'), el('td', 'RMS px'), el('td', 'observations'));
    t.append(h, ...r.cameras.map((n, i) => {
      const tr = el('tr');
      const rms = r.per_camera_rms_px[i];
      tr.append(el('th', n), el('td', rms === null ? '–' : rms.toFixed(3)), el('td', String(r.per_camera_observations[i])));
      return tr;
    }));
    const len = r.wand_length_mean === null ? 'no two-marker sample' :
      'wand length mean ' + r.wand_length_mean.toFixed(5) + ', RMS error ' + r.wand_length_rms_error.toFixed(5);
    res.replaceChildren(el('h2', 'Result'), t,
      el('p', r.samples_used + ' of ' + r.samples_total + ' samples used, ' + r.iterations + ' iterations, root ' + r.root_camera),
      el('p', len), el('p', 'written to ' + r.out + ' (' + (r.origin_camera || names[0]) + ' at the origin)', 'out'),
      el('p', 'Ctrl-C in the terminal ends the command.', 'note'));
  } else {
    res.replaceChildren();
  }
  for (const p of panes) if (p && p.last) drawPane(p, p.last);
}

// --- recording takes ---------------------------------------------------------------------
const recButton = document.getElementById('rec-button');
function onRecording(m) {
  state.recording = m;
  const a = m.active;
  recButton.textContent = a ? '■ Stop' : '● Record';
  recButton.className = a ? 'on' : '';
  const st = document.getElementById('rec-state');
  st.className = a ? 'on' : '';
  const secs = (ms) => (ms / 1000).toFixed(1) + ' s';
  st.textContent = a ? 'recording ' + a.name + ' · ' + secs(a.duration_ms) + ' · ' + a.records + ' frame sets' +
      (a.dropped ? ' · ' + a.dropped + ' dropped' : '') :
    'idle · takes go into ' + m.dir + (m.error ? '\n' + m.error : '');
  document.getElementById('rec-takes').replaceChildren(...m.takes.map((t) => el('li',
    t.name + ': ' + t.records + ' frame sets, ' + secs(t.duration_ms) + (t.dropped ? ', ' + t.dropped + ' dropped' : '') +
      (t.error ? ', incomplete: ' + t.error : ''))));
}
recButton.addEventListener('click', async () => {
  const action = state.recording && state.recording.active ? 'stop' : 'start';
  recButton.disabled = true;
  let result;
  try {
    const r = await fetch('/record', {
      method: 'POST',
      headers: { 'Content-Type': 'application/json' },
      body: JSON.stringify({ action }),
    });
    result = Object.assign({ status: r.status, action }, await r.json());
  } catch (e) {
    result = { status: 0, action, error: String(e) };
  }
  recButton.disabled = false;
  state.recordResult = result;
  if (result.status !== 200) {
    document.getElementById('rec-state').textContent = action + ' refused: ' + result.error;
  }
});

// --- the side panel --------------------------------------------------------------------
const fmtUs = (v) => (v >= 1000 ? (v / 1000).toFixed(2) + ' ms' : v + ' µs');
let lastPanel = 0;
function showPanel(m) {
  // What the page holds, from every update (the drawing below is throttled).
  state.stages = m.health.stages.map((st) => ({ key: st.key, count: st.count, p50: st.p50, p99: st.p99, max: st.max,
    bins: st.bins.reduce((a, b) => a + b, 0) }));
  state.outputs = m.health.outputs;
  state.sets = { complete: m.health.complete, partial: m.health.partial, missed: m.health.missed };
  const now = performance.now();
  if (now - lastPanel < 200) return;
  lastPanel = now;
  const h = m.health;
  document.getElementById('h-rate').textContent = h.fused_hz.toFixed(1) + ' Hz';
  document.getElementById('h-sets').textContent = h.sets;
  document.getElementById('h-missed').textContent = h.missed;
  document.getElementById('h-complete').textContent = h.complete + ' / ' + h.partial;
  // Each output's send latency, as the summary's `latency_us.tracks_to_<name>`.
  const outs = document.getElementById('outputs');
  const head = el('tr');
  head.append(el('th', 'output'), el('td', 'p50'), el('td', 'p99'), el('td', 'clients'));
  outs.replaceChildren(head, ...h.outputs.map((o) => {
    const tr = el('tr');
    tr.title = o.kind + ': ' + o.count + ' sent, max ' + fmtUs(o.max) + (o.missed ? ', ' + o.missed + ' frames missed' : '');
    tr.append(el('th', o.name), el('td', fmtUs(o.p50)), el('td', fmtUs(o.p99)), el('td', String(o.clients)));
    return tr;
  }));
  showStages(h.stages);
  document.getElementById('h-updates').textContent = state.updates;
  // Rebuilt only when what they list changed: a list that is replaced under the pointer
  // cannot be clicked.
  const list = (el, items) => {
    const key = items.map(([text, colour]) => text + colour).join('|');
    if (el.dataset.key === key) return;
    el.dataset.key = key;
    el.replaceChildren(...items.map(([text, colour, select]) => {
      const li = document.createElement('li');
      const sw = document.createElement('span');
      sw.className = 'swatch';
      sw.style.background = colour;
      li.append(sw, text);
      li.addEventListener('click', select);
      return li;
    }));
  };
  // The click finds the object by its ID then (it may have been made anew since).
  list(document.getElementById('bodies'), [...bodies.entries()].map(([id, b]) => [b.group.userData.name, '#ffd75e',
    () => { const now = bodies.get(id); if (now) select(now.group); }]));
  list(document.getElementById('markers'), [...markers.entries()].sort((a, b) => a[0] - b[0]).map(([id, o]) =>
    [String(id), '#' + o.mesh.material.color.getHexString(), () => { const now = markers.get(id); if (now) select(now.mesh); }]));
  if (selected) describe(selected);
}

// Each stage: its p50 / p99 / max, and its histogram (power-of-two bins of µs, bar
// heights on a log scale so that the tail shows).
const stageRows = new Map();
function showStages(stages) {
  const box = document.getElementById('stages');
  for (const st of stages) {
    let row = stageRows.get(st.key);
    if (!row) {
      const div = document.createElement('div');
      div.className = 'stage';
      const title = document.createElement('div');
      title.className = 'stage-title';
      const canvas = document.createElement('canvas');
      canvas.width = 268;
      canvas.height = 34;
      div.append(title, canvas);
      box.append(div);
      row = { title, canvas };
      stageRows.set(st.key, row);
    }
    row.title.textContent = st.name + '  p50 ' + fmtUs(st.p50) + ' · p99 ' + fmtUs(st.p99) + ' · max ' + fmtUs(st.max);
    const ctx = row.canvas.getContext('2d');
    const W = row.canvas.width, H = row.canvas.height, n = st.bins.length, bw = W / n;
    ctx.clearRect(0, 0, W, H);
    const top = Math.log10(1 + Math.max(1, ...st.bins));
    st.bins.forEach((c, i) => {
      const hgt = (Math.log10(1 + c) / top) * (H - 10);
      ctx.fillStyle = i === n - 1 ? '#e07b7b' : '#8fc1ff';
      ctx.fillRect(i * bw + 1, H - 10 - hgt, bw - 2, hgt);
    });
    ctx.fillStyle = '#6f7a86';
    ctx.font = '8px system-ui, sans-serif';
    ctx.fillText('<32µs', 0, H - 1);
    ctx.fillText('1ms', bw * 6 + 1, H - 1);
    ctx.fillText('≥32ms', W - 26, H - 1);
  }
}

let selected = null;
function describe(obj) {
  const el = document.getElementById('selected');
  const u = obj.userData;
  const p = (v) => (v * 1000).toFixed(1);
  if (u.kind === 'marker') {
    const o = markers.get(u.id);
    if (!o) { el.textContent = 'marker ' + u.id + ': gone'; return; }
    const l = o.last;
    el.textContent = 'marker ' + l.id + (l.body >= 0 ? ' (body ' + l.body + ')' : '') +
      '\nx ' + p(l.x) + '  y ' + p(l.y) + '  z ' + p(l.z) + ' mm' +
      '\nerror ' + (l.err === null ? '–' : l.err.toFixed(2) + ' px') +
      '\ncameras ' + (l.cameras.join(', ') || '–');
  } else if (u.kind === 'body') {
    const l = u.last;
    el.textContent = 'body ' + u.name + ' (id ' + u.id + ')' +
      (l ? '\nx ' + p(l.x) + '  y ' + p(l.y) + '  z ' + p(l.z) + ' mm' +
        '\nq ' + [l.qw, l.qx, l.qy, l.qz].map((v) => v.toFixed(3)).join(' ') : '');
  }
}
function select(obj) {
  selected = obj;
  describe(obj);
}

const ray = new THREE.Raycaster();
view.addEventListener('click', (e) => {
  const r = view.getBoundingClientRect();
  const ndc = new THREE.Vector2(((e.clientX - r.left) / r.width) * 2 - 1, -((e.clientY - r.top) / r.height) * 2 + 1);
  ray.setFromCamera(ndc, camera);
  const hit = ray.intersectObjects([...markerGroup.children.filter((c) => c.isMesh), ...bodyGroup.children], true)[0];
  if (hit) {
    let o = hit.object;
    while (o && !o.userData.kind) o = o.parent;
    if (o) select(o.userData.kind === 'body' && o.parent !== bodyGroup ? o.parent : o);
  }
});

// --- the connection ---------------------------------------------------------------------
const status = document.getElementById('status');
function connect() {
  const ws = new WebSocket('ws://' + location.host + '/ws');
  ws.binaryType = 'arraybuffer';
  ws.onopen = () => {
    state.connected = true;
    status.textContent = 'live';
    status.className = 'ok';
  };
  ws.onmessage = (e) => {
    if (e.data instanceof ArrayBuffer) {
      onPanePixels(e.data);
      return;
    }
    const m = JSON.parse(e.data);
    if (m.type === 'hello') onHello(m);
    else if (m.type === 'tracks') onTracks(m);
    else if (m.type === 'camera') onPaneText(m);
    else if (m.type === 'calibration') onCalibration(m);
    else if (m.type === 'recording') onRecording(m);
  };
  ws.onclose = () => {
    state.connected = false;
    status.textContent = 'disconnected (the run ended?) — retrying';
    status.className = 'bad';
    setTimeout(connect, 1000);
  };
}
connect();

let lastRender = -Infinity;
function frame(now) {
  if (dirty && now - lastRender >= 1000 / MAX_RENDER_HZ - 1) {
    dirty = false;
    lastRender = now;
    if (renderer) renderer.render(scene, camera);
    labels.render(scene, camera);
    state.renders += 1;
  }
  requestAnimationFrame(frame);
}
requestAnimationFrame(frame);
