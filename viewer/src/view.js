// monocap's 3D view: the animated body (motion.glb), the skeleton, the camera's path and frustum, the ground
// and the Gaussian scene, in step with the input video's frames; a free orbiting camera or the video's own.
// The page holds everything: this bundle, and the run's data as JSON in <script class="monocap-view-data">.
// World frame: the motion's (metres, +Y up, ground at y = 0), the GLB's own.
import * as THREE from "three";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";

window.MONOCAP_THREE = THREE; // for the splat bundle (one three.js on the page)

function bytes(base64) {
  const text = atob(base64);
  const out = new Uint8Array(text.length);
  for (let i = 0; i < text.length; i++) out[i] = text.charCodeAt(i);
  return out;
}

function nearest(sorted, value) {
  let lo = 0, hi = sorted.length - 1;
  while (lo < hi) {
    const mid = (lo + hi) >> 1;
    if (sorted[mid] < value) lo = mid + 1; else hi = mid;
  }
  return lo > 0 && value - sorted[lo - 1] < sorted[lo] - value ? lo - 1 : lo;
}

// The OpenCV intrinsics K (pixels) of a W x H image as a WebGL projection (camera looking down -z, y up).
function projectionFromK(K, W, H, near, far) {
  const [fx, cx, fy, cy] = [K[0][0], K[0][2], K[1][1], K[1][2]];
  return new THREE.Matrix4().set(
    (2 * fx) / W, 0, 1 - (2 * cx) / W, 0,
    0, (2 * fy) / H, (2 * cy) / H - 1, 0,
    0, 0, -(far + near) / (far - near), (-2 * far * near) / (far - near),
    0, 0, -1, 0,
  );
}

function lines(count, color) {
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.BufferAttribute(new Float32Array(count * 3), 3));
  return new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ color }));
}

function start(root) {
  const data = JSON.parse(root.querySelector("script.monocap-view-data").textContent);
  const T = data.frames, fps = data.fps, [W, H] = data.size;
  const canvas = root.querySelector("canvas.v3-canvas");
  const image = root.querySelector("img.v3-frame");
  const scrub = root.querySelector("input.v3-scrub");
  const label = root.querySelector(".v3-time");
  const play = root.querySelector("button.v3-play");
  let renderer;
  try {
    renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  } catch (err) {
    const note = document.createElement("p");
    note.className = "v3-error";
    note.textContent = `The 3D view needs WebGL, which this browser does not give here (${err.message}).`;
    canvas.replaceWith(note);
    root.dataset.error = String(err);
    return;
  }
  renderer.setPixelRatio(1);
  const scene = new THREE.Scene();
  const backdrop = new THREE.Color(0x23272e);
  scene.background = backdrop;
  scene.add(new THREE.HemisphereLight(0xffffff, 0x3a3a3a, 2.2));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6);
  sun.position.set(2, 5, 3);
  scene.add(sun);
  const layers = {};
  const state = { frame: 0, cameraView: false, showFrame: true, playing: false };

  // the cameras: one to orbit, and the video's own (its intrinsics, its pose per frame)
  const orbit = new THREE.PerspectiveCamera(45, W / H, 0.05, 500);
  const controls = new OrbitControls(orbit, canvas);
  controls.addEventListener("change", () => render());
  const filmed = new THREE.PerspectiveCamera();
  filmed.matrixAutoUpdate = false;
  filmed.projectionMatrix.copy(projectionFromK(data.K, W, H, 0.05, 500));
  filmed.projectionMatrixInverse.copy(filmed.projectionMatrix).invert();
  const cam = data.camera; // positions (T or 1, 3), quaternions x y z w (glTF camera: -z forward, +y up)
  const pose = (t) => Math.min(t, cam.positions.length - 1);

  // ground: a grid on y = 0 around the path
  const people = data.people; // [{id, joints: (T, J, 3) flat}]
  const J = data.parents.length;
  const centre = new THREE.Vector3(), lowest = new THREE.Vector3();
  let n = 0;
  for (const p of people) for (let t = 0; t < T; t += Math.max(1, T >> 6)) {
    const o = (t * J) * 3;
    centre.add(new THREE.Vector3(p.joints[o], p.joints[o + 1], p.joints[o + 2]));
    n++;
  }
  centre.divideScalar(Math.max(n, 1));
  const grid = new THREE.GridHelper(data.ground_size, Math.round(data.ground_size * 2), 0x888888, 0x555555);
  grid.position.set(centre.x, 0, centre.z);
  scene.add(grid);
  layers.ground = [grid];

  // the skeleton of every person: one segment per joint and its parent
  const bones = data.parents.map((p, j) => [p, j]).filter(([p]) => p >= 0);
  layers.skeleton = people.map((p, k) => {
    const seg = lines(bones.length * 2, [0xff8c1a, 0x36c5f0, 0xb4e051, 0xf25f5c][k % 4]);
    seg.material.depthTest = false;
    seg.renderOrder = 2;
    scene.add(seg);
    return seg;
  });

  // the camera's path, and its frustum at the current frame
  const path = new THREE.BufferGeometry().setFromPoints(cam.positions.map((q) => new THREE.Vector3(...q)));
  const pathLine = new THREE.Line(path, new THREE.LineBasicMaterial({ color: 0xe53935 }));
  const frustum = lines(16, 0xe53935);
  {
    const d = 0.35, [fx, cx, fy, cy] = [data.K[0][0], data.K[0][2], data.K[1][1], data.K[1][2]];
    const corner = (u, v) => [((u - cx) / fx) * d, -((v - cy) / fy) * d, -d]; // in the glTF camera's axes
    const c = [corner(0, 0), corner(W, 0), corner(W, H), corner(0, H)];
    const pts = [];
    for (let i = 0; i < 4; i++) pts.push([0, 0, 0], c[i], c[i], c[(i + 1) % 4]);
    frustum.geometry.attributes.position.array.set(pts.flat());
  }
  frustum.matrixAutoUpdate = false;
  scene.add(pathLine, frustum);
  layers.camera = [pathLine, frustum];

  // the input video's frames (those kept), shown beside and behind the body in the camera's view
  const kept = data.images.frames;
  const texture = new THREE.Texture(image);
  texture.colorSpace = THREE.SRGBColorSpace;
  let shown = -1;
  image.onload = () => {
    texture.needsUpdate = true;
    render();
  };

  let mixer = null, clipEnd = 0;
  layers.body = [];
  layers.scene = [];

  function setFrame(t) {
    state.frame = Math.max(0, Math.min(T - 1, Math.round(t)));
    const f = state.frame;
    if (mixer) mixer.setTime(Math.min(f / fps, clipEnd));
    people.forEach((p, k) => {
      const out = layers.skeleton[k].geometry.attributes.position;
      bones.forEach(([a, b], i) => {
        for (const [slot, j] of [[2 * i, a], [2 * i + 1, b]]) {
          const o = (f * J + j) * 3;
          out.setXYZ(slot, p.joints[o], p.joints[o + 1], p.joints[o + 2]);
        }
      });
      out.needsUpdate = true;
    });
    const q = cam.quaternions[pose(f)], c = cam.positions[pose(f)];
    const m = new THREE.Matrix4().compose(new THREE.Vector3(...c), new THREE.Quaternion(...q), new THREE.Vector3(1, 1, 1));
    frustum.matrix.copy(m);
    frustum.matrixWorldNeedsUpdate = true;
    filmed.matrix.copy(m);
    filmed.matrixWorldNeedsUpdate = true;
    if (kept.length) {
      const k = nearest(kept, f);
      if (k !== shown) {
        shown = k;
        image.src = "data:image/jpeg;base64," + data.images.jpeg[k];
      }
    }
    scrub.value = String(f);
    label.textContent = `frame ${f + 1} / ${T}, ${(f / fps).toFixed(2)} s`;
    render();
  }

  function render() {
    const view = state.cameraView ? filmed : orbit;
    const loaded = image.complete && image.naturalWidth > 0;
    scene.background = state.cameraView && state.showFrame && loaded ? texture : backdrop;
    renderer.render(scene, view);
  }

  function resize() {
    const width = Math.max(240, Math.min(root.clientWidth * 0.6, 720));
    renderer.setSize(width, (width * H) / W, true);
    render();
  }

  function setVisible(name, on) {
    if (name === "frame") state.showFrame = on;
    for (const object of layers[name] || []) object.visible = on;
    const box = root.querySelector(`input[data-layer="${name}"]`);
    if (box) box.checked = on;
    render();
  }

  function setCameraView(on) {
    state.cameraView = on;
    controls.enabled = !on;
    root.querySelector("input.v3-camview").checked = on;
    render();
  }

  // the orbiting camera starts behind the video's camera, a little above, looking at the person
  {
    const c0 = new THREE.Vector3(...cam.positions[0]);
    const back = c0.clone().sub(centre).setY(0).normalize();
    orbit.position.copy(c0).addScaledVector(back, 1.5).add(new THREE.Vector3(0, 1.0, 0));
    controls.target.copy(centre);
    controls.update();
  }

  scrub.max = String(T - 1);
  scrub.addEventListener("input", () => {
    state.playing = false;
    play.textContent = "play";
    setFrame(Number(scrub.value));
  });
  let startedAt = 0, startFrame = 0;
  const tick = (now) => {
    if (!state.playing) return;
    setFrame((startFrame + Math.floor(((now - startedAt) / 1000) * fps)) % T);
    requestAnimationFrame(tick);
  };
  play.addEventListener("click", () => {
    state.playing = !state.playing;
    play.textContent = state.playing ? "pause" : "play";
    if (state.playing) {
      startFrame = state.frame;
      startedAt = performance.now();
      requestAnimationFrame(tick);
    }
  });
  root.querySelectorAll("input[data-layer]").forEach((box) =>
    box.addEventListener("change", () => setVisible(box.dataset.layer, box.checked)));
  root.querySelector("input.v3-camview").addEventListener("change", (e) => setCameraView(e.target.checked));
  window.addEventListener("resize", resize);

  const loads = [];
  if (data.glb) {
    loads.push(new GLTFLoader().parseAsync(bytes(data.glb).buffer, "").then((gltf) => {
      const body = gltf.scene;
      let k = 0;
      body.traverse((o) => {
        if (!o.isMesh) return;
        o.frustumCulled = false; // skinned: the rest pose's bounds say nothing
        const color = [0xd8b89c, 0x9cc3d8, 0xb8d89c, 0xd89cc6][k++ % 4];
        o.material = new THREE.MeshStandardMaterial({ color, roughness: 0.75, metalness: 0.0 });
      });
      scene.add(body);
      layers.body = [body];
      if (gltf.animations.length) {
        mixer = new THREE.AnimationMixer(body);
        const action = mixer.clipAction(gltf.animations[0]);
        action.setLoop(THREE.LoopOnce, 1);
        action.clampWhenFinished = true;
        action.play();
        clipEnd = gltf.animations[0].duration;
      }
    }));
  }
  if (data.scene && window.MONOCAP_SPLATS) {
    const { SparkRenderer, SplatMesh } = window.MONOCAP_SPLATS;
    scene.add(new SparkRenderer({ renderer }));
    const splats = new SplatMesh({ fileBytes: bytes(data.scene), fileType: "splat" });
    loads.push(splats.initialized.then(() => {
      scene.add(splats);
      layers.scene = [splats];
      renderer.setAnimationLoop(() => render()); // the splats' depth order is sorted after each new view
    }));
  }
  const ready = Promise.all(loads).then(() => {
    root.querySelectorAll("input[data-layer]").forEach((box) => setVisible(box.dataset.layer, box.checked));
    resize();
    setFrame(0);
    root.dataset.ready = "1";
  });
  ready.catch((err) => {
    root.dataset.error = String(err);
    console.error("monocap 3D view:", err);
  });
  window.monocapView = {
    ready, setFrame, setVisible, setCameraView, render,
    get frame() { return state.frame; },
    get canvas() { return canvas; },
  };
}

// after the document is parsed: the splat bundle, inlined after this one, has defined MONOCAP_SPLATS by then
const go = () => document.querySelectorAll("section.monocap-view").forEach(start);
if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", go);
else setTimeout(go);
