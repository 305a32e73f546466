// opticap viewer: one take's markers, segments and cameras in 3D, from the
// JSON in <script id="opticap-data"> (written by opticap.viewer.write_viewer).
// Needs the global OPTICAP_THREE = {THREE, OrbitControls} (three-bundle.min.js).
// Draws on demand: after a frame change, an orbit move or a resize, never in a
// loop except while playing. Test hook: window.opticapViewer (see the end).
(function () {
  "use strict";
  const { THREE, OrbitControls } = window.OPTICAP_THREE;
  const D = JSON.parse(document.getElementById("opticap-data").textContent);

  // ---------------------------------------------------------------- data
  function bytes(b64) {
    const s = atob(b64);
    const out = new Uint8Array(s.length);
    for (let i = 0; i < s.length; i++) out[i] = s.charCodeAt(i);
    return out;
  }
  const F = D.n_frames;
  const M = D.marker_ids.length;
  const pos = new Float32Array(bytes(D.positions_f32).buffer); // (F, M, 3) metres, NaN missing
  const status = bytes(D.status_u8); // (F, M) Status values
  const MISSING = D.status_names.indexOf("MISSING");
  const up = new THREE.Vector3().fromArray(D.up).normalize();
  THREE.Object3D.DEFAULT_UP.copy(up);

  const srgb = (rgb) => new THREE.Color().setRGB(rgb[0] / 255, rgb[1] / 255, rgb[2] / 255,
    THREE.SRGBColorSpace);
  const statusRGB = D.status_names.map((n) => D.status_colours[n] || null);
  const statusColour = statusRGB.map((c) => (c ? srgb(c) : null));
  const bg = srgb(D.colours.background);

  // ---------------------------------------------------------------- scene
  const view = document.getElementById("view");
  const labelsDiv = document.getElementById("labels");
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  view.insertBefore(renderer.domElement, labelsDiv);
  const scene = new THREE.Scene();
  scene.background = bg;

  // Robust extent of the data: present samples of (at most) 500 frames.
  const box = new THREE.Box3();
  const v = new THREE.Vector3();
  const stepBox = Math.max(1, Math.floor(F / 500));
  for (let f = 0; f < F; f += stepBox) {
    for (let j = 0; j < M; j++) {
      const k = 3 * (f * M + j);
      if (!Number.isNaN(pos[k])) box.expandByPoint(v.set(pos[k], pos[k + 1], pos[k + 2]));
    }
  }
  const haveData = !box.isEmpty();
  const camBox = new THREE.Box3();
  for (const c of D.cameras) camBox.expandByPoint(v.fromArray(c.centre));
  if (!haveData) {
    if (!camBox.isEmpty()) box.copy(camBox); else box.set(v.set(-1, -1, -1), v.clone().set(1, 1, 1));
  }
  const centre = box.getCenter(new THREE.Vector3());
  const radius = Math.max(box.getSize(new THREE.Vector3()).length() / 2, 0.05);
  const sceneBox = box.clone().union(camBox);
  sceneBox.expandByPoint(new THREE.Vector3());
  const sceneRadius = Math.max(sceneBox.getSize(new THREE.Vector3()).length() / 2, radius);

  // Floor grid through the origin, perpendicular to "up".
  {
    let half = 0;
    for (const x of [sceneBox.min, sceneBox.max]) {
      const horiz = x.clone().sub(up.clone().multiplyScalar(x.dot(up)));
      half = Math.max(half, Math.abs(horiz.x), Math.abs(horiz.y), Math.abs(horiz.z));
    }
    half = Math.max(1, Math.ceil(half * 1.1));
    const size = 2 * half;
    const spacing = size <= 12 ? 0.5 : size <= 40 ? 1 : Math.ceil(size / 40);
    const grid = new THREE.GridHelper(size, Math.round(size / spacing),
      srgb(D.colours.grid_centre), srgb(D.colours.grid));
    grid.quaternion.setFromUnitVectors(new THREE.Vector3(0, 1, 0), up);
    scene.add(grid);
    const axes = new THREE.AxesHelper(Math.min(0.3, half / 4));
    scene.add(axes);
  }

  // Markers: unlit spheres, one material per status, so that each drawn pixel
  // at a marker's centre is exactly its status colour.
  const baseRadius = Math.min(Math.max(0.004 * radius * 2, 0.015), 0.03); // metres
  const sphere = new THREE.SphereGeometry(1, 20, 14);
  const materials = statusColour.map((c) => (c ? new THREE.MeshBasicMaterial({ color: c }) : null));
  const markers = [];
  for (let j = 0; j < M; j++) {
    const m = new THREE.Mesh(sphere, materials[1] || materials[0]);
    m.scale.setScalar(baseRadius);
    m.visible = false;
    m.renderOrder = 2;
    scene.add(m);
    markers.push(m);
  }

  // Segment lines (pairs of marker indices).
  const pairs = D.segments;
  const segGeom = new THREE.BufferGeometry();
  segGeom.setAttribute("position", new THREE.BufferAttribute(new Float32Array(Math.max(1, pairs.length) * 6), 3));
  const segLines = new THREE.LineSegments(segGeom,
    new THREE.LineBasicMaterial({ color: srgb(D.colours.segment) }));
  segLines.frustumCulled = false;
  scene.add(segLines);

  // Trails: the last trail_frames samples of each marker, fading into the background.
  const T = Math.max(0, D.trail_frames);
  const trailGeom = new THREE.BufferGeometry();
  trailGeom.setAttribute("position", new THREE.BufferAttribute(new Float32Array(Math.max(1, M * T) * 6), 3));
  trailGeom.setAttribute("color", new THREE.BufferAttribute(new Float32Array(Math.max(1, M * T) * 6), 3));
  const trailLines = new THREE.LineSegments(trailGeom, new THREE.LineBasicMaterial({ vertexColors: true }));
  trailLines.frustumCulled = false;
  scene.add(trailLines);

  // Camera frusta: centre, image corners at some depth, a tick above the image's top edge.
  const camDepth = Math.min(Math.max(0.15 * radius, 0.1), 1.0);
  const cameraGroup = new THREE.Group();
  scene.add(cameraGroup);
  const camLabelAt = [];
  {
    const pts = [];
    for (const c of D.cameras) {
      const o = new THREE.Vector3().fromArray(c.centre);
      const k = c.corner_dirs.map((d) => new THREE.Vector3().fromArray(d).multiplyScalar(camDepth).add(o));
      for (let i = 0; i < 4; i++) pts.push(o, k[i], k[i], k[(i + 1) % 4]);
      const topMid = k[0].clone().add(k[1]).multiplyScalar(0.5);
      const tip = topMid.clone().add(topMid.clone().sub(k[3].clone().add(k[2]).multiplyScalar(0.5)).multiplyScalar(0.25));
      pts.push(k[0].clone().lerp(k[1], 0.3), tip, tip, k[0].clone().lerp(k[1], 0.7));
      camLabelAt.push(o);
    }
    if (pts.length) {
      const g = new THREE.BufferGeometry().setFromPoints(pts);
      cameraGroup.add(new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color: srgb(D.colours.camera) })));
    }
  }

  // Camera and orbit controls; world "up" as the data has it (opticap: z up).
  const camera = new THREE.PerspectiveCamera(40, 1, Math.max(sceneRadius, radius) / 2000,
    Math.max(sceneRadius, radius) * 200);
  camera.up.copy(up);
  let viewDir;
  {
    let front = new THREE.Vector3(0, 1, 0);
    if (Math.abs(front.dot(up)) > 0.9) front.set(0, 0, 1);
    front.sub(up.clone().multiplyScalar(front.dot(up))).normalize();
    const side = new THREE.Vector3().crossVectors(front, up).normalize();
    viewDir = front.clone().multiplyScalar(-0.8).addScaledVector(side, 0.6).addScaledVector(up, 0.5).normalize();
  }
  function fit(c, r) {
    // look at c from viewDir, far enough for a sphere of radius r to fill the view
    const fov = THREE.MathUtils.degToRad(camera.fov / 2);
    const dist = (r * 1.1) / Math.sin(Math.min(fov, Math.atan(Math.tan(fov) * camera.aspect)));
    camera.position.copy(c).addScaledVector(viewDir, dist);
    camera.lookAt(c);
    if (controls) { controls.target.copy(c); controls.update(); }
  }
  let controls = null;
  controls = new OrbitControls(camera, renderer.domElement);
  controls.enableDamping = false;
  const sceneCentre = sceneBox.getCenter(new THREE.Vector3());

  // ---------------------------------------------------------------- labels
  const markerLabels = [];
  for (let j = 0; j < M; j++) {
    const el = document.createElement("div");
    el.className = "label";
    el.textContent = D.marker_ids[j];
    labelsDiv.appendChild(el);
    markerLabels.push(el);
  }
  const cameraLabels = D.cameras.map((c) => {
    const el = document.createElement("div");
    el.className = "label camera";
    el.textContent = c.name;
    labelsDiv.appendChild(el);
    return el;
  });

  // ---------------------------------------------------------------- UI
  const $ = (id) => document.getElementById(id);
  const slider = $("slider");
  const readout = $("readout");
  const playButton = $("play");
  const show = { labels: $("show-labels"), trails: $("show-trails"), segments: $("show-segments"), cameras: $("show-cameras") };
  $("title").textContent = D.title;
  $("note").textContent = D.note || "";
  slider.max = String(Math.max(0, F - 1));
  document.title = D.title;

  const legend = $("legend");
  const legendCounts = [];
  D.legend.forEach((name) => {
    const s = D.status_names.indexOf(name);
    const row = document.createElement("div");
    const sw = document.createElement("span");
    sw.className = "swatch";
    sw.style.background = "rgb(" + statusRGB[s].join(",") + ")";
    const txt = document.createElement("span");
    txt.textContent = name.toLowerCase().replace("_", " ");
    const cnt = document.createElement("span");
    cnt.className = "count";
    row.append(sw, txt, cnt);
    legend.appendChild(row);
    legendCounts.push([s, cnt]);
  });

  let current = 0;
  let width = 1;
  let height = 1;
  let ready = false;

  function present(f, j) { return status[f * M + j] !== MISSING; }

  function updateFrame() {
    const f = current;
    const counts = new Array(D.status_names.length).fill(0);
    for (let j = 0; j < M; j++) {
      const s = status[f * M + j];
      counts[s]++;
      const m = markers[j];
      if (s === MISSING || !materials[s]) { m.visible = false; continue; }
      const k = 3 * (f * M + j);
      m.position.set(pos[k], pos[k + 1], pos[k + 2]);
      m.material = materials[s];
      m.visible = true;
    }
    for (const [s, el] of legendCounts) el.textContent = String(counts[s]);
    // segments
    const sp = segGeom.attributes.position.array;
    let n = 0;
    if (show.segments.checked) {
      for (const [a, b] of pairs) {
        if (!present(f, a) || !present(f, b)) continue;
        const ka = 3 * (f * M + a);
        const kb = 3 * (f * M + b);
        sp.set(pos.subarray(ka, ka + 3), 6 * n);
        sp.set(pos.subarray(kb, kb + 3), 6 * n + 3);
        n++;
      }
    }
    segGeom.setDrawRange(0, 2 * n);
    segGeom.attributes.position.needsUpdate = true;
    // trails: segment (g-1, g) for g in (f - T, f], both samples present
    const tp = trailGeom.attributes.position.array;
    const tc = trailGeom.attributes.color.array;
    n = 0;
    if (show.trails.checked && T > 0) {
      const c0 = new THREE.Color();
      for (let j = 0; j < M; j++) {
        for (let g = Math.max(1, f - T + 1); g <= f; g++) {
          if (!present(g - 1, j) || !present(g, j)) continue;
          for (const [h, off] of [[g - 1, 0], [g, 3]]) {
            const k = 3 * (h * M + j);
            tp.set(pos.subarray(k, k + 3), 6 * n + off);
            // newest 55 % of the status colour, oldest 10 %: never a marker's colour
            const w = 0.1 + 0.45 * (1 - (f - h) / T);
            c0.copy(bg).lerp(statusColour[status[h * M + j]] || bg, w);
            tc[6 * n + off] = c0.r; tc[6 * n + off + 1] = c0.g; tc[6 * n + off + 2] = c0.b;
          }
          n++;
        }
      }
    }
    trailGeom.setDrawRange(0, 2 * n);
    trailGeom.attributes.position.needsUpdate = true;
    trailGeom.attributes.color.needsUpdate = true;
    const frame = D.first_frame + f * D.frame_step;
    readout.textContent = "frame " + frame + "  \u00b7  " + (frame / D.frame_rate).toFixed(3) + " s  \u00b7  " +
      (f + 1) + "/" + F;
  }

  function projectVector(p) {
    v.copy(p).project(camera);
    if (!(v.z > -1 && v.z < 1)) return null;
    return [(v.x + 1) / 2 * width, (1 - v.y) / 2 * height];
  }

  function placeLabels() {
    const on = show.labels.checked;
    const r = markerPixelRadius();
    for (let j = 0; j < M; j++) {
      const el = markerLabels[j];
      const xy = on && markers[j].visible ? projectVector(markers[j].position) : null;
      if (!xy) { el.style.display = "none"; continue; }
      el.style.display = "";
      el.style.transform = "translate(" + (xy[0] + r + 3).toFixed(1) + "px," + (xy[1] - 14).toFixed(1) + "px)";
    }
    const cams = show.cameras.checked;
    cameraLabels.forEach((el, i) => {
      const xy = cams ? projectVector(camLabelAt[i]) : null;
      if (!xy) { el.style.display = "none"; return; }
      el.style.display = "";
      el.style.transform = "translate(" + (xy[0] + 4).toFixed(1) + "px," + (xy[1] + 2).toFixed(1) + "px)";
    });
  }

  function markerPixelRadius() {
    // apparent radius at the orbit target's distance, CSS px
    const d = camera.position.distanceTo(controls.target);
    return markers.length ? (markers[0].scale.x / d) * (height / 2) / Math.tan(THREE.MathUtils.degToRad(camera.fov / 2)) : 0;
  }

  function render() {
    cameraGroup.visible = show.cameras.checked;
    renderer.render(scene, camera);
    placeLabels();
  }

  function resize() {
    width = Math.max(1, view.clientWidth);
    height = Math.max(1, view.clientHeight);
    renderer.setSize(width, height);
    camera.aspect = width / height;
    camera.updateProjectionMatrix();
    render();
  }

  function setFrame(i) {
    const f = Math.min(Math.max(0, Math.round(Number(i)) || 0), Math.max(0, F - 1));
    current = f;
    if (slider.value !== String(f)) slider.value = String(f);
    updateFrame();
    render();
    return f;
  }

  // playback
  let playing = false;
  let playStart = 0;
  let playFrom = 0;
  function tick(now) {
    if (!playing) return;
    const speed = Number($("speed").value);
    const elapsed = (now - playStart) / 1000 * speed;
    const f = Math.floor(playFrom + elapsed * D.frame_rate / D.frame_step) % Math.max(1, F);
    if (f !== current) setFrame(f);
    requestAnimationFrame(tick);
  }
  function setPlaying(on) {
    playing = on && F > 1;
    playButton.textContent = playing ? "Pause" : "Play";
    if (playing) {
      playStart = performance.now();
      playFrom = current;
      requestAnimationFrame(tick);
    }
  }
  playButton.addEventListener("click", () => setPlaying(!playing));
  $("speed").addEventListener("change", () => { if (playing) setPlaying(true); });
  slider.addEventListener("input", () => {
    setFrame(slider.value);
    if (playing) setPlaying(true);
  });
  for (const el of Object.values(show)) el.addEventListener("change", () => { updateFrame(); render(); });
  $("size").addEventListener("input", (e) => {
    const s = baseRadius * Math.pow(2, Number(e.target.value));
    for (const m of markers) m.scale.setScalar(s);
    render();
  });
  window.addEventListener("keydown", (e) => {
    if (e.target instanceof HTMLInputElement && e.target.type !== "checkbox" && e.target !== slider) return;
    if (e.key === " ") { setPlaying(!playing); e.preventDefault(); }
    else if (e.key === "ArrowRight" && e.target !== slider) setFrame(current + 1);
    else if (e.key === "ArrowLeft" && e.target !== slider) setFrame(current - 1);
  });
  controls.addEventListener("change", render);
  window.addEventListener("resize", resize);

  $("fit-take").addEventListener("click", () => { fit(centre, radius); render(); });
  $("fit-all").addEventListener("click", () => { fit(sceneCentre, sceneRadius); render(); });

  resize();
  fit(centre, radius);
  setFrame(0);
  ready = true;

  // ---------------------------------------------------------------- test hook
  window.opticapViewer = {
    nFrames: F,
    nMarkers: M,
    markerIds: D.marker_ids.slice(),
    get ready() { return ready; },
    /** Show displayed frame i (0 .. nFrames-1), drawn before it returns; returns the frame shown. */
    setFrame,
    /** The displayed frame index. */
    frame: () => current,
    /** Take frame number of the displayed frame. */
    takeFrame: () => D.first_frame + current * D.frame_step,
    /** Marker i's centre in CSS px of the canvas at the current frame, or null if missing or behind. */
    project(i) {
      if (!(i >= 0 && i < M) || !markers[i].visible) return null;
      return projectVector(markers[i].position);
    },
    /** A world point (metres) in CSS px of the canvas, or null if behind the camera. */
    projectWorld: (p) => projectVector(new THREE.Vector3().fromArray(p)),
    /** sRGB 0-255 colour marker i is drawn in at the current frame, or null if it is missing. */
    markerColour(i) {
      if (!(i >= 0 && i < M)) return null;
      const s = status[current * M + i];
      return s === MISSING ? null : statusRGB[s].slice();
    },
    render,
  };
})();
