// The review page: the model in three.js, the crack list, and the decisions, each sent to the server as it
// is made (the server writes review.yaml). Geometry comes in ENU metres; glTF, and so this scene, is
// (x, y, z)_gltf = (x, z, -y)_enu (reports/glb.py).
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const token = new URLSearchParams(location.search).get("token") || "";
const state = { cracks: [], classes: [], selected: null, sort: { key: "class", descending: true }, splitting: false };
const $ = (id) => document.getElementById(id);

async function api(path, body) {
  const options = { headers: { "X-Towerscan-Token": token } };
  if (body !== undefined) {
    options.method = "POST";
    options.headers["Content-Type"] = "application/json";
    options.body = JSON.stringify(body);
  }
  const response = await fetch(path, options);
  const document_ = await response.json().catch(() => ({ error: response.statusText }));
  if (!response.ok) throw new Error(document_.error || response.statusText);
  return document_;
}

function status(text, error = false) {
  $("status").textContent = text;
  $("status").classList.toggle("error", error);
}

async function guarded(label, action) {
  status(`${label}…`);
  try {
    await action();
    status(`${label}: done`);
  } catch (err) {
    status(`${label}: ${err.message}`, true);
  }
}

// -- the 3-D view --------------------------------------------------------------------------------------------

const enu = (p) => new THREE.Vector3(p[0], p[2], -p[1]);
const toEnu = (v) => [v.x, -v.z, v.y];
const viewer = { scene: new THREE.Scene(), tubes: new THREE.Group(), model: null, renderer: null, camera: null,
  controls: null };

function setUpViewer() {
  const host = $("viewer");
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio);
  host.prepend(renderer.domElement);
  const camera = new THREE.PerspectiveCamera(45, 1, 0.05, 5000);
  const controls = new OrbitControls(camera, renderer.domElement);
  viewer.scene.background = new THREE.Color(0xdde3e8);
  viewer.scene.add(new THREE.HemisphereLight(0xffffff, 0x8899aa, 2.2));
  const sun = new THREE.DirectionalLight(0xffffff, 1.2);
  sun.position.set(30, 60, 40);
  viewer.scene.add(sun, viewer.tubes);
  Object.assign(viewer, { renderer, camera, controls });
  const resize = () => {
    const { clientWidth: w, clientHeight: h } = host;
    renderer.setSize(w, h, false);
    camera.aspect = w / Math.max(h, 1);
    camera.updateProjectionMatrix();
  };
  new ResizeObserver(resize).observe(host);
  resize();
  renderer.domElement.addEventListener("click", onViewerClick);
  renderer.setAnimationLoop(() => { controls.update(); renderer.render(viewer.scene, camera); });
}

function frame(box, from) {
  // Look at the box from the model's own camera where it has one, else from the south-east, above.
  const centre = box.getCenter(new THREE.Vector3());
  const size = box.getSize(new THREE.Vector3()).length() || 1;
  const position = from || centre.clone().add(new THREE.Vector3(0.6, 0.4, 1).normalize().multiplyScalar(size));
  viewer.camera.position.copy(position);
  viewer.camera.near = size / 1000;
  viewer.camera.far = size * 20;
  viewer.camera.updateProjectionMatrix();
  viewer.controls.target.copy(centre);
  viewer.controls.update();
}

async function loadModel() {
  const loader = new GLTFLoader();
  try {
    const gltf = await loader.loadAsync(`/model.glb?token=${encodeURIComponent(token)}`);
    const crackNodes = [];
    gltf.scene.traverse((node) => { if (node.userData && node.userData.id) crackNodes.push(node); });
    crackNodes.forEach((node) => { node.visible = false; });  // the list's cracks are drawn instead
    if (viewer.model) viewer.scene.remove(viewer.model);  // a new report's model replaces the old one
    viewer.model = gltf.scene;
    viewer.scene.add(gltf.scene);
    gltf.scene.updateMatrixWorld(true);
    const structure = gltf.scene.getObjectByName("structure");
    const box = new THREE.Box3().setFromObject(structure || gltf.scene);
    const modelCamera = gltf.cameras && gltf.cameras[0];
    frame(box, modelCamera ? modelCamera.getWorldPosition(new THREE.Vector3()) : null);
    $("viewer-note").textContent = structure ? "" : "model.glb has no mesh: cracks only";
  } catch (err) {
    $("viewer-note").textContent = `no model.glb (${err.message}): press "Make report"`;
    frameCracks();
  }
}

function frameCracks() {
  const box = new THREE.Box3();
  state.cracks.forEach((c) => c.polyline_m.forEach((p) => box.expandByPoint(enu(p))));
  if (!box.isEmpty()) frame(box);
}

function classColour(number) {
  const found = state.classes.find((c) => c.number === number);
  return new THREE.Color(found ? found.colour : "#ff0000");
}

function drawCracks() {
  viewer.tubes.clear();
  for (const crack of state.cracks) {
    const rejected = crack.review && crack.review.decision === "reject";
    const selected = crack.id === state.selected;
    const material = new THREE.MeshStandardMaterial({
      color: rejected ? new THREE.Color("#777777") : classColour(crack.class),
      emissive: selected ? new THREE.Color("#ffcc00") : new THREE.Color("#000000"),
      emissiveIntensity: selected ? 0.8 : 0, transparent: rejected, opacity: rejected ? 0.35 : 1,
    });
    for (const path of [crack.polyline_m, ...crack.branches]) {
      if (path.length < 2) continue;
      const curve = new THREE.CurvePath();
      for (let k = 1; k < path.length; k += 1) curve.add(new THREE.LineCurve3(enu(path[k - 1]), enu(path[k])));
      const radius = Math.max((crack.max_width_mm || 0) / 2000, selected ? 0.016 : 0.01);
      const tube = new THREE.Mesh(new THREE.TubeGeometry(curve, Math.min(4 * path.length, 400), radius, 6), material);
      tube.userData.crackId = crack.id;
      viewer.tubes.add(tube);
    }
  }
}

function onViewerClick(event) {
  const rect = viewer.renderer.domElement.getBoundingClientRect();
  const pointer = new THREE.Vector2(((event.clientX - rect.left) / rect.width) * 2 - 1,
    -((event.clientY - rect.top) / rect.height) * 2 + 1);
  const ray = new THREE.Raycaster();
  ray.setFromCamera(pointer, viewer.camera);
  const hit = ray.intersectObjects(viewer.tubes.children, false)[0];
  if (!hit) return;
  const id = hit.object.userData.crackId;
  if (state.splitting && id === state.selected) {
    state.splitting = false;
    $("split").classList.remove("active");
    guarded(`split ${id}`, async () => {
      applyList(await api("/api/split", { id, at_m: toEnu(hit.point) }));
      select(null);
    });
  } else {
    select(id);
  }
}

// -- the list ------------------------------------------------------------------------------------------------

const fmt = (value, digits = 2) => (value === undefined || value === null ? "–" : Number(value).toFixed(digits));
const decisionOf = (crack) => (crack.review && crack.review.decision) || "";

function sortValue(crack, key) {
  if (key === "images") return crack.images.length;
  if (key === "review") return decisionOf(crack);
  return crack[key];
}

function renderList() {
  const { key, descending } = state.sort;
  const rows = [...state.cracks].sort((a, b) => {
    const x = sortValue(a, key);
    const y = sortValue(b, key);
    const order = x < y ? -1 : x > y ? 1 : 0;
    return descending ? -order : order;
  });
  const body = $("cracks").querySelector("tbody");
  body.replaceChildren(...rows.map((crack) => {
    const row = document.createElement("tr");
    row.dataset.id = crack.id;
    row.className = [decisionOf(crack), crack.id === state.selected ? "selected" : ""].join(" ").trim();
    const swatch = `<span class="swatch" style="background:${classColour(crack.class).getStyle()}"></span>`;
    const width = crack.below_resolution ? `< ${fmt(crack.max_width_mm)}` :
      `${fmt(crack.max_width_mm)} ± ${fmt(crack.width_uncertainty_mm)}`;
    row.innerHTML = `<td>${crack.id}</td><td>${swatch}${crack.class}</td><td>${fmt(crack.length_mm, 0)}</td>` +
      `<td>${width}</td><td>${fmt(crack.mean_width_mm)}</td><td>${fmt(crack.confidence)}</td>` +
      `<td>${crack.images.length}</td><td>${decisionOf(crack) || (crack.review ? "note" : "")}</td>`;
    row.addEventListener("click", () => select(crack.id));
    return row;
  }));
  const reviewed = state.cracks.filter((c) => decisionOf(c)).length;
  $("progress").textContent = `${reviewed} of ${state.cracks.length} reviewed`;
}

function applyList(document_) {
  state.cracks = document_.cracks;
  state.classes = document_.classes;
  $("workspace").textContent = document_.workspace;
  $("class").replaceChildren(...state.classes.map((c) => new Option(`${c.number}: ${c.label}`, c.number)));
  if (!state.cracks.some((c) => c.id === state.selected)) state.selected = null;
  renderList();
  drawCracks();
}

// -- the selected crack --------------------------------------------------------------------------------------

function drawProfile(profile) {
  const svg = $("profile");
  const s = profile.s_mm;
  const w = profile.width_mm;
  const top = Math.max(...w, 0.01);
  const end = s[s.length - 1] || 1;
  const points = s.map((value, k) => `${(400 * value) / end},${105 - (95 * w[k]) / top}`).join(" ");
  svg.innerHTML = `<polyline fill="none" stroke="#c0392b" stroke-width="1.5" points="${points}"/>` +
    `<text x="4" y="12" font-size="10">${fmt(top)} mm</text>` +
    `<text x="330" y="104" font-size="10">${fmt(end, 0)} mm</text>`;
}

async function select(id) {
  state.selected = id;
  renderList();
  drawCracks();
  $("detail").hidden = id === null;
  if (id === null) return;
  const crack = await api(`/api/cracks/${encodeURIComponent(id)}`);
  if (state.selected !== id) return;
  const review = crack.review || {};
  $("detail-title").textContent = `${crack.id}${review.decision ? ` (${review.decision})` : ""}`;
  const where = Object.entries(crack.location || {}).map(([k, v]) => `${k} ${v}`).join(", ");
  $("detail-facts").textContent = `length ${fmt(crack.length_mm, 0)} mm, max width ${fmt(crack.max_width_mm)} ± ` +
    `${fmt(crack.width_uncertainty_mm)} mm, mean ${fmt(crack.mean_width_mm)} mm, ${crack.orientation || ""}; ${where}; ` +
    `class ${crack.class}${review.class ? ` (inspector's; computed ${crack.computed_class}: ${review.class_reason})` : ""}`;
  $("note").value = review.note || "";
  $("class").value = String(crack.class);
  $("reason").value = review.class_reason || "";
  $("merge-with").replaceChildren(...state.cracks.filter((c) => c.id !== id).map((c) => new Option(c.id, c.id)));
  drawProfile(crack.profile);
  $("crops").replaceChildren(...crack.crops.filter((c) => c.available).map((c) => {
    const figure = document.createElement("figure");
    figure.innerHTML = `<img alt="${c.image}" src="${c.url}?token=${encodeURIComponent(token)}">` +
      `<figcaption>${c.image}</figcaption>`;
    return figure;
  }));
}

function decide(decision) {
  const id = state.selected;
  if (!id) return;
  const crack = state.cracks.find((c) => c.id === id);
  const body = { decision: decision || null, note: $("note").value || null };
  const chosen = Number($("class").value);
  if (chosen !== crack.computed_class) {
    body.class = chosen;
    body.reason = $("reason").value;
  }
  guarded(`${decision || "clear"} ${id}`, async () => {
    await api(`/api/review/${encodeURIComponent(id)}`, body);
    applyList(await api("/api/cracks"));
    await select(id);
  });
}

function wire() {
  document.querySelectorAll("[data-decision]").forEach((button) => {
    button.addEventListener("click", () => decide(button.dataset.decision));
  });
  $("merge").addEventListener("click", () => {
    const ids = [state.selected, $("merge-with").value];
    guarded(`merge ${ids.join(" + ")}`, async () => { applyList(await api("/api/merge", { ids })); await select(ids[0]); });
  });
  $("split").addEventListener("click", () => {
    state.splitting = !state.splitting;
    $("split").classList.toggle("active", state.splitting);
    status(state.splitting ? "click the selected crack in the 3-D view where it is to be split" : "");
  });
  $("show-cracks").addEventListener("change", (event) => { viewer.tubes.visible = event.target.checked; });
  $("make-report").addEventListener("click", () => guarded("report", async () => {
    const made = await api("/api/report", {});
    $("report-link").href = `${made.pdf}?token=${encodeURIComponent(token)}&t=${Date.now()}`;
    $("report-link").hidden = !made.pdf;
    await loadModel();
  }));
  $("cracks").querySelectorAll("th").forEach((th) => th.addEventListener("click", () => {
    const key = th.dataset.key;
    state.sort = { key, descending: state.sort.key === key ? !state.sort.descending : true };
    renderList();
  }));
}

async function start() {
  setUpViewer();
  wire();
  await guarded("loading", async () => {
    applyList(await api("/api/cracks"));
    await loadModel();
  });
  document.body.dataset.ready = "true";  // for the browser tests
}

start();
