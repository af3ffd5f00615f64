// mrhmm viewer: sliders for every factor -> POST /api/generate -> a body of spheres and cylinders in three.js.
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const state = { model: null, motion: null, frame: 0, playing: true, requests: 0, responses: 0, aborted: 0, pending: 0 };
window.mrhmm = state;  // for the browser tests
const $ = (id) => document.getElementById(id);

const view = $('view');
const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio);
view.appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xeef0f4);
const camera = new THREE.PerspectiveCamera(40, 1, 1, 100000);
const controls = new OrbitControls(camera, renderer.domElement);
scene.add(new THREE.HemisphereLight(0xffffff, 0x8899aa, 1.6));
const sun = new THREE.DirectionalLight(0xffffff, 1.6);
sun.position.set(300, 800, 400);
scene.add(sun);

const colourOf = (name) => /^(left|l[A-Z])/i.test(name) && !/^(lower)/i.test(name) ? 0x3366cc : /^(right|r[A-Z])/i.test(name) ? 0xcc5533 : 0x8a8f9c;
const sphereGeo = new THREE.SphereGeometry(1, 20, 14);
const cylGeo = new THREE.CylinderGeometry(1, 1, 1, 14);
const up = new THREE.Vector3(0, 1, 0);

function makeFigure(names, bones, radius, material) {
  const group = new THREE.Group();
  const joints = names.map((n, k) => {
    const m = new THREE.Mesh(sphereGeo, material ?? new THREE.MeshStandardMaterial({ color: colourOf(n), roughness: 0.6 }));
    m.scale.setScalar(radius * (n.endsWith(' end') ? 0.7 : 1));
    group.add(m);
    return m;
  });
  const sticks = bones.map(([a, b]) => {
    const m = new THREE.Mesh(cylGeo, material ?? new THREE.MeshStandardMaterial({ color: colourOf(names[b]), roughness: 0.6 }));
    group.add(m);
    return m;
  });
  scene.add(group);
  return { group, joints, sticks, bones, radius };
}

const a = new THREE.Vector3(), b = new THREE.Vector3(), d = new THREE.Vector3();
function pose(fig, flat) {
  fig.joints.forEach((m, k) => m.position.set(flat[3 * k], flat[3 * k + 1], flat[3 * k + 2]));
  fig.sticks.forEach((m, k) => {
    const [i, j] = fig.bones[k];
    a.set(flat[3 * i], flat[3 * i + 1], flat[3 * i + 2]);
    b.set(flat[3 * j], flat[3 * j + 1], flat[3 * j + 2]);
    d.subVectors(b, a);
    const len = d.length();
    m.position.addVectors(a, b).multiplyScalar(0.5);
    m.quaternion.setFromUnitVectors(up, len > 1e-9 ? d.normalize() : up);
    m.scale.set(0.55 * fig.radius, Math.max(len, 1e-6), 0.55 * fig.radius);
  });
}

let body = null, ghost = null, ball = null, floor = null, marker = null;

function frameCamera(flat) {
  const box = new THREE.Box3();
  for (let k = 0; k < flat.length; k += 3) box.expandByPoint(new THREE.Vector3(flat[k], flat[k + 1], flat[k + 2]));
  const centre = box.getCenter(new THREE.Vector3()), size = box.getSize(new THREE.Vector3());
  const dist = 0.75 * Math.max(size.x, size.y, size.z) / Math.tan(THREE.MathUtils.degToRad(20));
  camera.position.set(centre.x + 0.55 * dist, centre.y + 0.2 * dist, centre.z + 0.85 * dist);
  controls.target.copy(centre);
  controls.update();
  const grid = new THREE.GridHelper(8 * size.y, 16, 0x99a0aa, 0xc4c8d0);
  grid.position.y = box.min.y;
  scene.add(grid);
  floor = grid;
}

// motion units in one unit of a factor (the scene is in motion units; the factors in their declared units)
function toMotion(name) {
  const f = state.model.factors.find((g) => g.name === name);
  return f ? f.to_motion : 1;
}

function buildFactors(model) {
  const box = $('factors');
  for (const f of model.factors) {
    const w = Math.max(f.max - f.min, 1e-6), lo = f.min - 0.25 * w, hi = f.max + 0.25 * w;
    const div = document.createElement('div');
    div.className = 'factor';
    div.innerHTML = `<label><span>${f.name}${f.unit ? ` (${f.unit})` : ''}</span><span id="v_${f.name}"></span></label>
      <input type="range" id="f_${f.name}" min="${lo}" max="${hi}" step="${w / 200}" value="${f.mean}">
      <div class="track"><div class="inside" style="left:${100 * (f.min - lo) / (hi - lo)}%;width:${100 * w / (hi - lo)}%"></div></div>`;
    box.appendChild(div);
    const input = div.querySelector('input');
    const show = () => {
      const v = Number(input.value);
      const label = $(`v_${f.name}`);
      label.textContent = v.toFixed(w < 30 ? 2 : 1);  // m/s needs the second decimal
      label.className = v < f.min || v > f.max ? 'out' : '';
    };
    input.addEventListener('input', () => { show(); schedule(); });
    show();
  }
}

function request() {
  const factors = {};
  for (const f of state.model.factors) factors[f.name] = Number($(`f_${f.name}`).value);
  const frames = $('frames').value ? Number($('frames').value) : null;
  return { factors, frames, baseline: $('baseline').checked, constraints: $('constraints').checked, allow_extrapolation: true };
}

let timer = null;
function schedule() {  // inputs changed: sent 10 ms later (a burst of events is one request)
  clearTimeout(timer);
  state.pending = busy ? 2 : Math.max(state.pending, 1);
  timer = setTimeout(() => { timer = null; regenerate(); }, 10);
}

// One request at a time, the newest inputs sent when it returns: a drag sends one every ~40 ms, and a catch out of
// the arms' reach takes seconds to generate, so without this the answers for positions long left queue up on the
// server (a drag into the sliders' far corner and back: 13 s after the last move before the page caught up). A
// request superseded by newer inputs is aborted (the server then stops its solve) once it has been out
// SUPERSEDE_MS or three times the quickest of the last five answers, whichever is longer: a slow answer (out of reach)
// is not waited for, while answers that are all slow (thousands of frames) still show as the body follows a drag.
// pending: 0 once the page shows the answer for the inputs as they are (1: a request out or about to go, 2: and
// another to follow).
const SUPERSEDE_MS = 250;
let busy = false, again = false, controller = null, sentAt = 0;
const recent = [];  // the last answers' times (ms)
async function regenerate() {
  if (busy) {
    again = true;
    state.pending = 2;
    const mine = controller;
    const typical = recent.length ? Math.min(...recent) : 0;
    const wait = Math.max(SUPERSEDE_MS, 3 * typical) - (performance.now() - sentAt);
    setTimeout(() => { if (controller === mine && again) mine.abort(); }, Math.max(0, wait));
    return;
  }
  busy = true;
  try {
    do {
      again = false;
      state.pending = 1;
      try {
        await generateOnce();  // its answer is shown even if the inputs moved on: the body follows a drag as fast as it can
      } catch (err) {  // the network, or an answer that is not the API's JSON (a server error): said, and the newest inputs still go
        $('status').textContent = `the viewer's server did not answer: ${err.message}`;
      }
    } while (again);
  } finally {
    busy = false;
    state.pending = timer !== null ? 1 : 0;  // inputs that changed meanwhile are about to go
  }
}

// The JSON of an answer, or an Error naming its status and its first words (a server error's plain-text 500).
async function answerOf(res) {
  const text = await res.text();
  try { return JSON.parse(text); } catch { throw new Error(`HTTP ${res.status}: ${text.slice(0, 120)}`); }
}

async function generateOnce() {
  state.requests++;
  const t0 = performance.now();
  const slow = setTimeout(() => { $('status').textContent = 'generating… (a catch out of reach takes a few seconds)'; }, 400);
  controller = new AbortController();
  sentAt = t0;
  let res, data;
  try {
    res = await fetch('/api/generate', { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(request()),
                                         signal: controller.signal });
    data = await answerOf(res);
  } catch (err) {
    if (err.name === 'AbortError') { state.aborted++; return; }  // superseded: the next request follows
    throw err;
  } finally {
    clearTimeout(slow);
    state.responses++;
  }
  const ms = performance.now() - t0;
  recent.push(ms);
  if (recent.length > 5) recent.shift();
  if (!res.ok) { $('status').textContent = data.error ?? `HTTP ${res.status}`; return; }
  show(data, ms);
}

function show(data, ms) {
  const first = state.motion === null;
  state.motion = data;
  const m = state.model;
  if (!body) body = makeFigure(m.points, m.bones, bodyRadius(data.positions[0]));
  if (first) frameCamera(data.positions.flat());
  if (data.baseline && !ghost) {
    ghost = makeFigure(m.points, m.bones, body.radius, new THREE.MeshStandardMaterial({ color: 0x44bb66, transparent: true, opacity: 0.35 }));
  }
  if (ghost) ghost.group.visible = !!data.baseline;
  if (!ball && data.ball) {
    ball = new THREE.Mesh(sphereGeo, new THREE.MeshStandardMaterial({ color: 0xf2c01a, roughness: 0.4 }));
    ball.scale.setScalar(m.ball_radius);
    scene.add(ball);
    // the catch point: drag it to move the ball (it sets catch_x, catch_y, catch_z)
    marker = new THREE.Mesh(sphereGeo, new THREE.MeshBasicMaterial({ color: 0xf2c01a, transparent: true, opacity: 0.3, depthTest: false }));
    marker.scale.setScalar(1.15 * m.ball_radius);
    marker.renderOrder = 1;
    scene.add(marker);
  }
  if (marker) marker.position.set(...['catch_x', 'catch_y', 'catch_z'].map((n) => data.factors[n] * toMotion(n)));
  state.frame = Math.min(state.frame, data.frames - 1);
  $('scrub').max = data.frames - 1;
  const w = $('warning');
  w.hidden = data.warnings.length === 0;
  w.textContent = data.warnings.join(' · ');
  $('status').textContent = `${data.frames} frames, contact at frame ${data.contact_frame}` +
    (data.contact_cm == null ? '' : `, hands ${data.contact_cm.toFixed(1)} cm from the ball`
      + (data.contact_unconstrained == null ? ' (unconstrained)' : ` (unconstrained: ${data.contact_unconstrained.toFixed(1)} cm)`)) + `; generated in ${ms.toFixed(0)} ms`;
  draw();
}

function bodyRadius(flat) {
  let lo = Infinity, hi = -Infinity;
  for (let k = 1; k < flat.length; k += 3) { lo = Math.min(lo, flat[k]); hi = Math.max(hi, flat[k]); }
  return 0.028 * (hi - lo);
}

function draw() {
  const data = state.motion;
  if (!data) return;
  const f = Math.floor(state.frame);
  pose(body, data.positions[f]);
  if (ghost && data.baseline) pose(ghost, data.baseline.positions[f]);
  if (ball && data.ball) {
    const p = data.ball[f];
    ball.visible = p !== null;
    if (p) ball.position.set(p[0], p[1], p[2]);
  }
  $('scrub').value = f;
  state.poseKey = data.positions[f].slice(0, 12).join(',');
}

let last = performance.now();
function loop(now) {
  const dt = (now - last) / 1000;
  last = now;
  if (state.playing && state.motion) {
    state.frame += dt * state.motion.fps * Number($('speed').value);
    if (state.frame >= state.motion.frames) state.frame = $('loop').checked ? 0 : state.motion.frames - 1;
    draw();
  }
  const w = view.clientWidth, h = view.clientHeight;
  if (renderer.domElement.width !== w * renderer.getPixelRatio() || renderer.domElement.height !== h * renderer.getPixelRatio()) {
    renderer.setSize(w, h, false);
    camera.aspect = w / h;
    camera.updateProjectionMatrix();
  }
  renderer.render(scene, camera);
  requestAnimationFrame(loop);
}

// dragging the catch point: on a plane through it that faces the camera
const pointer = new THREE.Vector2(), caster = new THREE.Raycaster(), dragPlane = new THREE.Plane(), hit = new THREE.Vector3();
let dragging = false;
function toPointer(ev) {
  const r = renderer.domElement.getBoundingClientRect();
  pointer.set(((ev.clientX - r.left) / r.width) * 2 - 1, -((ev.clientY - r.top) / r.height) * 2 + 1);
  caster.setFromCamera(pointer, camera);
}
renderer.domElement.addEventListener('pointerdown', (ev) => {
  if (!marker) return;
  toPointer(ev);
  if (caster.intersectObject(marker).length === 0) return;
  dragging = true;
  controls.enabled = false;
  dragPlane.setFromNormalAndCoplanarPoint(camera.getWorldDirection(new THREE.Vector3()).negate(), marker.position);
  renderer.domElement.setPointerCapture(ev.pointerId);
});
renderer.domElement.addEventListener('pointermove', (ev) => {
  if (!dragging) return;
  toPointer(ev);
  if (!caster.ray.intersectPlane(dragPlane, hit)) return;
  for (const [name, value] of [['catch_x', hit.x], ['catch_y', hit.y], ['catch_z', hit.z]]) {
    const s = $(`f_${name}`);
    if (!s) continue;
    s.value = Math.min(Math.max(value / toMotion(name), Number(s.min)), Number(s.max));
    s.dispatchEvent(new Event('input'));
  }
  marker.position.copy(hit);
});
renderer.domElement.addEventListener('pointerup', () => { dragging = false; controls.enabled = true; });
state.markerScreen = () => {  // for the browser tests: the catch point in page pixels
  const v = marker.position.clone().project(camera), r = renderer.domElement.getBoundingClientRect();
  return [r.left + (v.x + 1) / 2 * r.width, r.top + (1 - v.y) / 2 * r.height];
};

$('play').addEventListener('click', () => { state.playing = !state.playing; $('play').textContent = state.playing ? 'pause' : 'play'; });
$('scrub').addEventListener('input', () => { state.playing = false; $('play').textContent = 'play'; state.frame = Number($('scrub').value); draw(); });
$('frames').addEventListener('change', schedule);
$('baseline').addEventListener('change', schedule);
$('constraints').addEventListener('change', schedule);
$('download').addEventListener('click', async () => {
  let res;
  try {
    res = await fetch('/api/bvh', { method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(request()) });
  } catch (err) { $('status').textContent = `the viewer's server did not answer: ${err.message}`; return; }
  if (!res.ok) {  // a refusal: its message, not a file holding it
    let message;
    try { message = (await answerOf(res)).error ?? `HTTP ${res.status}`; } catch { message = `HTTP ${res.status}`; }
    $('status').textContent = `download: ${message}`;
    return;
  }
  const url = URL.createObjectURL(await res.blob());
  const link = Object.assign(document.createElement('a'), { href: url, download: 'mrhmm_catch.bvh' });
  link.click();
  URL.revokeObjectURL(url);
});

state.model = await (await fetch('/api/model')).json();
buildFactors(state.model);
$('baseline').disabled = !state.model.has_baseline;
await regenerate();
requestAnimationFrame(loop);
