// The avatar viewer: a glTF binary (avatar.glb) in a three.js scene with orbit and zoom, its
// captured motion on an AnimationMixer (play/pause), and texture and wireframe switches.
// Every animation of the file plays together: a parts job's avatar also has "expressions",
// the face's morph-target weights from the head video.
// glTF is Y-up in metres; Doppel's avatars face +Z, so the camera starts on +Z.

import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";

const FOV_DEG = 35;

/**
 * Show the glTF binary `glb` (ArrayBuffer) in `container` (a block element; the canvas
 * fills its width at a 4:5 aspect). Resolves to the viewer's controls once the first frame
 * is drawn. The drawing buffer is preserved, so the canvas can be read back (toDataURL).
 */
export async function showAvatar(container, glb) {
  const gltf = await new Promise((resolve, reject) =>
    new GLTFLoader().parse(glb, "", resolve, reject));

  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
  renderer.domElement.setAttribute("aria-label", "the avatar");
  container.replaceChildren(renderer.domElement);

  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0xe9edf2);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8f99, 2.0));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6);
  sun.position.set(1.5, 3, 4);
  scene.add(sun);
  scene.add(gltf.scene);

  // every material, with its texture kept aside for the texture switch
  const materials = [];
  gltf.scene.traverse((o) => {
    if (!o.isMesh) return;
    o.frustumCulled = false; // the skinned pose moves outside the rest-pose bounds
    for (const m of Array.isArray(o.material) ? o.material : [o.material]) {
      materials.push({ material: m, map: m.map });
    }
  });

  // meshes with morph targets (a face's expressions): their names and live weights
  const morphed = [];
  gltf.scene.traverse((o) => {
    if (o.isMesh && o.morphTargetInfluences && o.morphTargetInfluences.length) morphed.push(o);
  });
  const expressionNames = morphed.length
    ? Object.entries(morphed[0].morphTargetDictionary || {})
      .sort((a, b) => a[1] - b[1]).map(([name]) => name)
    : [];

  const mixer = new THREE.AnimationMixer(gltf.scene);
  const clips = gltf.animations;
  for (const c of clips) mixer.clipAction(c).play();
  const clip = clips[0] || null;
  mixer.update(0); // the first captured pose
  gltf.scene.updateMatrixWorld(true); // the bones too, before the skinned box is measured

  // frame the body in its first pose (the captured root motion may move it later): the
  // camera on +Z, looking at the box centre
  const box = new THREE.Box3().setFromObject(gltf.scene, true);
  const size = box.getSize(new THREE.Vector3());
  const centre = box.getCenter(new THREE.Vector3());
  const camera = new THREE.PerspectiveCamera(FOV_DEG, 0.8, 0.01, 100);
  const dist = (0.56 * Math.max(size.y, size.x * 1.25)) / Math.tan((FOV_DEG * Math.PI) / 360) + size.z / 2;
  const home = centre.clone().add(new THREE.Vector3(0, 0, dist));
  camera.position.copy(home);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.copy(centre);
  controls.minDistance = 0.2;
  controls.maxDistance = dist * 5;
  controls.update();

  const resize = () => {
    const w = Math.max(1, container.clientWidth);
    const h = Math.round(w * 1.25);
    renderer.setSize(w, h, false);
    renderer.domElement.style.width = "100%";
    renderer.domElement.style.height = "auto";
    camera.aspect = w / h;
    camera.updateProjectionMatrix();
  };
  resize();
  new ResizeObserver(resize).observe(container);

  const timer = new THREE.Timer();
  let playing = false;
  renderer.setAnimationLoop((time) => {
    timer.update(time);
    if (playing) mixer.update(timer.getDelta());
    controls.update();
    renderer.render(scene, camera);
  });
  await new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r)));

  return {
    hasAnimation: clip !== null,
    duration: clips.reduce((d, c) => Math.max(d, c.duration), 0),
    vertices: countVertices(gltf.scene),
    expressions: expressionNames,
    /** The first morphed mesh's current morph weights (one per expression). */
    expressionWeights() {
      return morphed.length ? Array.from(morphed[0].morphTargetInfluences) : [];
    },
    get playing() { return playing; },
    setPlaying(on) { playing = on && clip !== null; },
    setTexture(on) {
      for (const { material, map } of materials) {
        material.map = on ? map : null;
        material.needsUpdate = true;
      }
    },
    setWireframe(on) {
      for (const { material } of materials) material.wireframe = on;
    },
    resetView() {
      camera.position.copy(home);
      controls.target.copy(centre);
      controls.update();
    },
  };
}

function countVertices(root) {
  let n = 0;
  root.traverse((o) => { if (o.isMesh) n += o.geometry.attributes.position.count; });
  return n;
}
