// scenic-usd view: plays one shot, embedded in this page as a GLB, with three.js.
//
// The GLB follows the contract of scenic_usd/export/gltf.py: metres, Y up; a "scene" node of
// meshes, a "goals" node of empty "goal_NN" nodes (their text and action in extras), a
// "planned_path" LINE_STRIP, a skinned "body" driven by a "character" joint hierarchy, one
// animation per motion sample (extras: fps, startFrame, endFrame, texts), and in asset.extras
// the shot's fps, frame range, the node to follow (the pelvis) and the sample names.
//
// Page state can be pinned from the URL hash, e.g. #frame=12&sample=1&paused=1&camera=orbit
// (also after load: the page follows hash changes). Once the first frame is on screen,
// window.viewerReady is true, window.viewerLoadMs holds the milliseconds since navigation
// start (window.viewerTimings: when the scripts, the GLB, the scene were done), and
// window.viewerState describes what is shown (frame, sample, prompt, the followed joint's
// pixel position ...). The page writes nothing to the console unless something fails.
//
// three.js comes from the page's vendored bundle (tools/vendor_web.sh). Reach it only through
// the THREE object, "THREE." and a class name in code: the bundle holds just the names used so
// (re-run the script after using another one; tests/test_viewer.py checks).

const { THREE, GLTFLoader, OrbitControls } = window.THREE_BUNDLE;

// House colours (scenic_usd/preview, sRGB): pale background, orange goals and planned path, a
// magenta root trajectory.
const srgb = (r, g, b) => new THREE.Color().setRGB(r, g, b, THREE.SRGBColorSpace);
const BACKGROUND = srgb(0xdd / 255, 0xe4 / 255, 0xec / 255);
const GOAL_COLOR = srgb(1.0, 0.45, 0.1);
const PATH_COLOR = srgb(1.0, 0.55, 0.0);
const TRAJECTORY_COLOR = srgb(0.8, 0.1, 0.45);
const SPEEDS = [0.25, 0.5, 1, 2];

const $ = (id) => document.getElementById(id);
const ui = {
  view: $("view"), play: $("play"), frame: $("frame"), speed: $("speed"), sample: $("sample"),
  camera: $("camera"), frameLabel: $("frame-label"), prompt: $("prompt"), goals: $("goal-list"),
  message: $("message"),
};

// ------------------------------------------------------------------ loading

/** The embedded GLB: the base64 text of the page's element #shot-glb (an octet-stream script). */
function embeddedGlb() {
  const text = $("shot-glb").textContent.replace(/\s+/g, "");
  if (Uint8Array.fromBase64) return Uint8Array.fromBase64(text).buffer;
  const bin = atob(text);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  return bytes.buffer;
}

/** The three.js object made from glTF node `index` (GLTFLoader records node indices). */
function objectOfNode(gltf, index) {
  let found = null;
  gltf.scene.traverse((o) => {
    if (!found && gltf.parser.associations.get(o)?.nodes === index) found = o;
  });
  return found;
}

/** URL hash parameters: frame, sample, paused, camera, speed. */
function readHash() {
  const p = new URLSearchParams(location.hash.slice(1));
  const num = (key) => {
    const v = p.get(key);
    return v !== null && v !== "" && Number.isFinite(Number(v)) ? Number(v) : null;
  };
  return {
    frame: num("frame"), sample: p.get("sample"), speed: num("speed"),
    paused: p.has("paused") ? p.get("paused") !== "0" : null, camera: p.get("camera"),
  };
}

// ------------------------------------------------------------------ scene dressing

/** A text label that keeps its size on screen (a sprite with a canvas texture). */
function makeLabel(text) {
  const font = "600 28px system-ui, sans-serif";
  const canvas = document.createElement("canvas");
  const ctx = canvas.getContext("2d");
  ctx.font = font;
  canvas.width = Math.ceil(ctx.measureText(text).width) + 20;
  canvas.height = 40;
  ctx.font = font;  // resizing resets the context
  ctx.fillStyle = "rgba(255, 255, 255, 0.85)";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  ctx.fillStyle = "#7a2e00";
  ctx.textBaseline = "middle";
  ctx.fillText(text, 10, canvas.height / 2 + 1);
  const texture = new THREE.CanvasTexture(canvas);
  texture.colorSpace = THREE.SRGBColorSpace;
  const material = new THREE.SpriteMaterial({ map: texture, sizeAttenuation: false, depthTest: false });
  const sprite = new THREE.Sprite(material);
  const h = 0.045;  // of the view's height, about
  sprite.scale.set((h * canvas.width) / canvas.height, h, 1);
  sprite.center.set(0, 0);
  sprite.renderOrder = 10;
  return sprite;
}

/** Goal markers: a ring of the goal's tolerance on the ground, an arrow along its heading
 *  (the goal node's local +X) and its text above it; and the list in the side panel. */
function addGoals(root, scene) {
  const goalsNode = root.getObjectByName("goals");
  const goals = goalsNode ? goalsNode.children.filter((o) => /^goal_\d+/.test(o.name)) : [];
  const material = new THREE.MeshBasicMaterial({ color: GOAL_COLOR, side: THREE.DoubleSide });
  for (const [i, goal] of goals.entries()) {
    const info = goal.userData || {};
    const r = Math.max(Number(info.toleranceM) || 0.3, 0.08);
    const marker = new THREE.Group();
    goal.getWorldPosition(marker.position);
    goal.getWorldQuaternion(marker.quaternion);
    const ring = new THREE.Mesh(new THREE.RingGeometry(r * 0.85, r, 40), material);
    ring.rotation.x = -Math.PI / 2;
    ring.position.y = 0.015;
    const shaft = new THREE.Mesh(new THREE.CylinderGeometry(0.025, 0.025, 0.4, 12), material);
    shaft.rotation.z = -Math.PI / 2;  // along +X
    shaft.position.set(0.2, 0.04, 0);
    const tip = new THREE.Mesh(new THREE.ConeGeometry(0.08, 0.2, 16), material);
    tip.rotation.z = -Math.PI / 2;
    tip.position.set(0.5, 0.04, 0);
    const pole = new THREE.Mesh(new THREE.CylinderGeometry(0.01, 0.01, 1.2, 8), material);
    pole.position.y = 0.6;
    marker.add(ring, shaft, tip, pole);
    scene.add(marker);

    const index = info.index ?? i;
    const text = info.text || info.name || goal.name;
    const label = makeLabel(`${index + 1}. ${text}`);
    label.position.copy(marker.position).y += 1.25;
    scene.add(label);

    const li = document.createElement("li");
    li.textContent = text + (info.action && info.action !== "walk" ? ` (${info.action})` : "");
    li.title = info.name || goal.name;
    ui.goals.append(li);
  }
  if (!goals.length) $("goals").style.display = "none";
  else if (window.innerWidth < 720) $("goals").open = false;  // small windows: the view first
}

/** The planned path(s): the GLB's line strips, recoloured, plus a tube so they read at any zoom. */
function addPlannedPaths(root, scene) {
  const lines = [];
  root.traverse((o) => {
    if (o.isLine && /^planned_path/.test(o.name || o.parent?.name || "")) lines.push(o);
  });
  for (const line of lines) {
    line.material = new THREE.LineBasicMaterial({ color: PATH_COLOR });
    const pos = line.geometry.getAttribute("position");
    const points = [];
    for (let i = 0; i < pos.count; i++) {
      points.push(new THREE.Vector3().fromBufferAttribute(pos, i).applyMatrix4(line.matrixWorld));
    }
    if (points.length < 2) continue;
    const curve = new THREE.CurvePath();
    for (let i = 1; i < points.length; i++) curve.add(new THREE.LineCurve3(points[i - 1], points[i]));
    const tube = new THREE.TubeGeometry(curve, Math.min(2000, 16 * points.length), 0.025, 6, false);
    scene.add(new THREE.Mesh(tube, new THREE.MeshBasicMaterial({ color: PATH_COLOR })));
  }
}

// ------------------------------------------------------------------ the player

class Player {
  constructor(gltf) {
    this.gltf = gltf;
    const extras = gltf.asset?.extras || {};
    this.root = gltf.scene;
    this.clips = gltf.animations;
    this.clipExtras = (gltf.parser.json.animations || []).map((a) => a.extras || {});
    this.fps = Number(extras.fps) || Number(this.clipExtras[0]?.fps) || 30;
    this.startFrame = Number.isFinite(extras.startFrame) ? extras.startFrame : 0;
    const longest = Math.max(0, ...this.clips.map((c) => c.duration));
    this.endFrame = Number.isFinite(extras.endFrame)
      ? extras.endFrame : this.startFrame + Math.round(longest * this.fps);
    this.time = 0;  // seconds from startFrame
    this.playing = true;
    this.speed = 1;
    this.cameraMode = "follow";
    this.needsRender = true;

    // Renderer, camera, lights.
    this.renderer = new THREE.WebGLRenderer({ antialias: true });
    this.renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
    ui.view.append(this.renderer.domElement);
    this.scene = new THREE.Scene();
    this.scene.background = BACKGROUND;
    this.camera = new THREE.PerspectiveCamera(45, 1, 0.05, 1000);
    this.scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8070, 2.2));
    this.sun = new THREE.DirectionalLight(0xffffff, 1.8);
    this.sun.position.set(4, 10, 6);
    this.scene.add(this.sun);
    this.scene.add(this.root);
    this.root.updateMatrixWorld(true);

    // Skinned meshes move far from their bind pose: never frustum-cull them. Point clouds (a
    // scan): 2 px points, not glTF's 1 px.
    this.root.traverse((o) => {
      if (o.isSkinnedMesh) o.frustumCulled = false;
      if (o.isPoints) o.material.size = 2;
    });
    this.follow = (Number.isInteger(extras.followNode) && objectOfNode(gltf, extras.followNode))
      || this.root.getObjectByName("pelvis") || this.root.getObjectByName("character") || this.root;

    addGoals(this.root, this.scene);
    addPlannedPaths(this.root, this.scene);
    this.mixer = new THREE.AnimationMixer(this.root);
    this.trajectory = null;

    this.controls = new OrbitControls(this.camera, this.renderer.domElement);
    this.controls.addEventListener("change", () => { this.needsRender = true; });
    this.bindUi();
    this.resize();
    window.addEventListener("resize", () => this.resize());
  }

  // -------------------------------------------------------------- state

  get frame() { return this.startFrame + Math.round(this.time * this.fps); }
  get duration() { return (this.endFrame - this.startFrame) / this.fps; }

  setSample(index) {
    if (!this.clips.length) return;
    this.sampleIndex = Math.min(Math.max(0, index), this.clips.length - 1);
    this.mixer.stopAllAction();
    this.action = this.mixer.clipAction(this.clips[this.sampleIndex]);
    this.action.play();
    ui.sample.value = String(this.sampleIndex);
    this.texts = this.clipExtras[this.sampleIndex].texts || [];
    this.drawTrajectory();
    this.pose();
  }

  /** Index of a sample given as "1", "sample_001" or an animation name. */
  findSample(value) {
    if (value == null || value === "") return null;
    const names = this.clips.map((c) => c.name);
    if (/^\d+$/.test(value)) {
      const byName = names.indexOf(`sample_${value.padStart(3, "0")}`);
      return byName >= 0 ? byName : Number(value);
    }
    const i = names.indexOf(value);
    return i >= 0 ? i : null;
  }

  setFrame(frame) {
    const f = Math.min(Math.max(Math.round(frame), this.startFrame), this.endFrame);
    this.time = (f - this.startFrame) / this.fps;
    this.pose();
  }

  setPlaying(playing) {
    this.playing = playing && this.clips.length > 0;
    ui.play.textContent = this.playing ? "Pause" : "Play";
    this.lastTick = null;
    this.needsRender = true;
  }

  /** follow: beside the character, moving with it; orbit: the whole shot, standing still.
   *  A change of mode starts from that mode's first view (drag to orbit, wheel to zoom). */
  setCamera(mode) {
    mode = mode === "orbit" ? "orbit" : "follow";
    ui.camera.value = mode;
    if (mode !== this.cameraMode) {
      this.cameraMode = mode;
      this.frameView();
    }
    this.needsRender = true;
  }

  /** Pose the character at this.time (clamped to the clip: a short sample holds its last pose). */
  pose() {
    if (this.action) {
      this.action.time = Math.min(this.time, this.action.getClip().duration);
      this.mixer.update(0);
    }
    this.root.updateMatrixWorld(true);
    this.needsRender = true;
  }

  /** The prompt active at frame f: the text entry with startFrame <= f <= endFrame. */
  promptAt(f) {
    const t = (this.texts || []).find((e) => e.startFrame <= f && f <= e.endFrame);
    return t ? t.text : "";
  }

  followPosition(target = new THREE.Vector3()) { return this.follow.getWorldPosition(target); }

  /** The root trajectory of the current sample on the ground, as scenic-usd preview draws it:
   *  the followed joint's ground position at the lowest joint's height (the planted foot,
   *  smoothed over a few frames), lifted 3 cm; a magenta line. */
  drawTrajectory() {
    if (this.trajectory) { this.scene.remove(this.trajectory); this.trajectory.geometry.dispose(); }
    const bones = [];
    this.root.traverse((o) => { if (o.isSkinnedMesh) bones.push(...o.skeleton.bones); });
    const keep = this.time, points = [], lows = [], p = new THREE.Vector3();
    for (let f = this.startFrame; f <= this.endFrame; f++) {
      this.time = (f - this.startFrame) / this.fps;
      this.pose();
      points.push(this.followPosition());
      lows.push(bones.length ? Math.min(...bones.map((b) => b.getWorldPosition(p).y)) : points.at(-1).y);
    }
    this.time = keep;
    this.pose();
    this.trajectoryPoints = points.map((q) => q.clone());
    const k = 2;  // moving average over 2k+1 frames
    points.forEach((q, i) => {
      const win = lows.slice(Math.max(0, i - k), i + k + 1);
      q.y = win.reduce((a, b) => a + b, 0) / win.length + 0.03;
    });
    this.trajectory = new THREE.Line(new THREE.BufferGeometry().setFromPoints(points),
      new THREE.LineBasicMaterial({ color: TRAJECTORY_COLOR }));
    this.scene.add(this.trajectory);
  }

  // -------------------------------------------------------------- camera

  /** First view: the followed joint from the side of its path (follow), or the whole shot
   *  from the same side (orbit). */
  frameView() {
    const pts = this.trajectoryPoints || [this.followPosition()];
    const a = pts[0], b = pts[pts.length - 1];
    const dir = new THREE.Vector3(b.x - a.x, 0, b.z - a.z);
    if (dir.lengthSq() < 1e-6) dir.set(1, 0, 0);
    dir.normalize();
    const side = new THREE.Vector3(-dir.z, 0, dir.x);  // on the left of the walk: it goes left to right
    if (this.cameraMode === "follow") {
      const target = this.followPosition();
      this.controls.target.copy(target);
      // From above and to the side (about 50 degrees down): high enough to look over the
      // walls of a room (2.5 m) at the character, where a camera at head height sees a wall.
      this.camera.position.copy(target).addScaledVector(side, 2.6).addScaledVector(dir, -1.0);
      this.camera.position.y += 3.4;
    } else {
      const box = new THREE.Box3().setFromObject(this.root.getObjectByName("scene") || this.root);
      for (const p of pts) box.expandByPoint(p);
      const sphere = box.getBoundingSphere(new THREE.Sphere());
      const dist = Math.min(0.85 * sphere.radius / Math.sin(THREE.MathUtils.degToRad(this.camera.fov / 2)), 200);
      this.controls.target.copy(sphere.center);
      const view = side.clone().multiplyScalar(0.85).add(new THREE.Vector3(0, 0.55, 0)).normalize();
      this.camera.position.copy(sphere.center).addScaledVector(view, Math.max(dist, 2));
    }
    this.lastFollow = this.followPosition();
    this.controls.update();
  }

  /** Follow mode: move the camera with the followed joint, keeping the user's orbit offset. */
  updateFollow() {
    const p = this.followPosition();
    if (this.cameraMode === "follow" && this.lastFollow) {
      const delta = p.clone().sub(this.lastFollow);
      if (delta.lengthSq() > 0) {
        this.camera.position.add(delta);
        this.controls.target.add(delta);
        this.controls.update();
      }
    }
    this.lastFollow = p;
  }

  resize() {
    const w = ui.view.clientWidth || window.innerWidth, h = ui.view.clientHeight || window.innerHeight;
    this.renderer.setSize(w, h);
    this.camera.aspect = w / h;
    this.camera.updateProjectionMatrix();
    this.needsRender = true;
  }

  // -------------------------------------------------------------- UI

  bindUi() {
    ui.frame.min = String(this.startFrame);
    ui.frame.max = String(this.endFrame);
    const samples = this.gltf.asset?.extras?.samples;
    for (const [i, clip] of this.clips.entries()) {
      const option = new Option(clip.name || samples?.[i] || `sample ${i}`, String(i));
      ui.sample.append(option);
    }
    if (!this.clips.length) {
      for (const el of [ui.play, ui.frame, ui.sample, ui.speed]) el.disabled = true;
      ui.prompt.textContent = "(no motion in this shot)";
    }
    ui.play.addEventListener("click", () => this.setPlaying(!this.playing));
    ui.frame.addEventListener("input", () => { this.setPlaying(false); this.setFrame(Number(ui.frame.value)); });
    ui.speed.addEventListener("change", () => { this.speed = Number(ui.speed.value); this.needsRender = true; });
    ui.sample.addEventListener("change", () => this.setSample(Number(ui.sample.value)));
    ui.camera.addEventListener("change", () => this.setCamera(ui.camera.value));
    window.addEventListener("keydown", (e) => {
      const t = e.target;
      if (t instanceof HTMLSelectElement || (t instanceof HTMLInputElement && t.type !== "range")) return;
      if (e.key === " ") { e.preventDefault(); this.setPlaying(!this.playing); }
      else if (e.key === "ArrowRight" || e.key === "ArrowLeft") {
        e.preventDefault();
        this.setPlaying(false);
        this.setFrame(this.frame + (e.key === "ArrowRight" ? 1 : -1));
      }
    });
    window.addEventListener("hashchange", () => this.applyHash(false));
  }

  /** Apply #frame=N&sample=K&paused=1&camera=orbit&speed=0.5 (missing keys keep their value). */
  applyHash(initial) {
    const h = readHash();
    const sample = this.findSample(h.sample);
    if (sample != null && sample !== this.sampleIndex) this.setSample(sample);
    if (h.speed != null && SPEEDS.includes(h.speed)) { this.speed = h.speed; ui.speed.value = String(h.speed); }
    if (h.paused != null) this.setPlaying(!h.paused);
    else if (h.frame != null && !initial) this.setPlaying(false);
    if (h.frame != null) this.setFrame(h.frame);
    if (h.camera) this.setCamera(h.camera);
    if (initial) this.frameView();  // at the pinned frame
    this.needsRender = true;
  }

  updateUi() {
    const f = this.frame;
    ui.frame.value = String(f);
    ui.frameLabel.textContent = `frame ${f} / ${this.endFrame}`;
    const prompt = this.clips.length ? this.promptAt(f) : ui.prompt.textContent;
    if (ui.prompt.textContent !== prompt) ui.prompt.textContent = prompt;
  }

  // -------------------------------------------------------------- loop

  tick(now) {
    if (this.playing) {
      if (this.lastTick != null) {
        this.time += ((now - this.lastTick) / 1000) * this.speed;
        if (this.time > this.duration) this.time = 0;  // loop
      }
      this.lastTick = now;
      this.pose();
    }
    if (this.needsRender) {
      this.updateFollow();
      this.updateUi();
      this.renderer.render(this.scene, this.camera);
      this.needsRender = false;
      this.publishState();
    }
  }

  publishState() {
    const p = this.followPosition().project(this.camera);
    const canvas = this.renderer.domElement;
    window.viewerState = {
      frame: this.frame, startFrame: this.startFrame, endFrame: this.endFrame, fps: this.fps,
      sample: this.clips[this.sampleIndex]?.name ?? null, sampleIndex: this.sampleIndex ?? null,
      playing: this.playing, speed: this.speed, camera: this.cameraMode, prompt: ui.prompt.textContent,
      followPx: [((p.x + 1) / 2) * canvas.clientWidth, ((1 - p.y) / 2) * canvas.clientHeight],
    };
  }

  start() {
    this.setSample(0);
    this.applyHash(true);
    const loop = (now) => { this.tick(now); requestAnimationFrame(loop); };
    requestAnimationFrame((now) => {
      loop(now);
      // The first frame is drawn: report it on the next one, once it has been presented.
      requestAnimationFrame(() => {
        window.viewerLoadMs = performance.now();
        if (window.viewerTimings) window.viewerTimings.firstFrameMs = window.viewerLoadMs;
        window.viewerReady = true;
      });
    });
  }
}

async function main() {
  const timings = { scriptsMs: performance.now() };  // the page and its scripts parsed
  const gltf = await new GLTFLoader().parseAsync(embeddedGlb(), "");
  timings.glbMs = performance.now();
  const player = new Player(gltf);
  timings.sceneMs = performance.now();
  window.viewerTimings = timings;  // and firstFrameMs: what window.viewerLoadMs sums up
  window.viewer = player;  // for the console, and tests
  player.start();
}

main().catch((err) => {
  ui.message.textContent = `Could not show this shot: ${err && err.message ? err.message : err}`;
  ui.message.className = "box error";
  console.error(err);
});
