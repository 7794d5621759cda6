// The avatar viewer: a glTF binary (avatar.glb) in a three.js scene with orbit and zoom, its
// captured motion on an AnimationMixer (play/pause), and texture and wireframe switches.
// Every animation of the file plays together: a parts job's avatar also has "expressions",
// the face's morph-target weights from the head video.
// glTF is Y-up in metres; Doppel's avatars face +Z, so the camera starts on +Z.
//
// Exact skin: avatar.glb keeps every one of anny's skin influences (up to 9 a vertex, in
// JOINTS_0/WEIGHTS_0, JOINTS_1/WEIGHTS_1, ...), but three.js skins with the first set of
// four only (up to 17.6 mm off at the worst vertex). So each skinned material's vertex
// shader is extended to sum the other sets too (`exactSkin`), for positions and normals.

import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";

const FOV_DEG = 35;

/**
 * Show the glTF binary `glb` (ArrayBuffer) in `container` (a block element; the canvas
 * fills its width at a 4:5 aspect). Resolves to the viewer's controls once the first frame
 * is drawn. The drawing buffer is preserved, so the canvas can be read back (toDataURL).
 */
export async function showAvatar(container, glb, { exactSkin = true } = {}) {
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
  // the exact skin once the box is measured (three.js measures with set 0 alone, which the
  // exact skin no longer scales to 1)
  let skinSets = 1;
  if (exactSkin) {
    gltf.scene.traverse((o) => {
      if (o.isSkinnedMesh) skinSets = Math.max(skinSets, useEverySkinSet(o));
    });
  }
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
    skinSets, // sets of four influences the shader sums (1: three.js's own skinning)
    root: gltf.scene, // for the browser test: the avatar, its scene, camera and renderer
    scene,
    camera,
    renderer,
    setTime(t) { mixer.setTime(t); }, // show the captured pose at t seconds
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
    /** Stop drawing and free the GPU's memory (another model takes the container). */
    dispose() {
      renderer.setAnimationLoop(null);
      controls.dispose();
      renderer.dispose();
    },
  };
}

function countVertices(root) {
  let n = 0;
  root.traverse((o) => { if (o.isMesh) n += o.geometry.attributes.position.count; });
  return n;
}

// The extra influence sets of a skinned mesh: the GLTFLoader names JOINTS_n / WEIGHTS_n
// (n >= 1) "joints_n" / "weights_n".
function extraSets(geometry) {
  const sets = [];
  for (let n = 1; geometry.attributes[`joints_${n}`] && geometry.attributes[`weights_${n}`]; n++) {
    sets.push(n);
  }
  return sets;
}

/**
 * A material's `onBeforeCompile` that skins with `sets` sets of four influences: the
 * vertex shader adds, for each set n >= 1, sum_k weights_n[k] * boneMatrix(joints_n[k]) to
 * the skinned position and to the skin matrix of the normals, as three.js does for set 0.
 * Exported for the browser test's own materials.
 */
export function exactSkinShader(sets) {
  const extra = Array.from({ length: sets - 1 }, (_, i) => i + 1);
  const comps = ["x", "y", "z", "w"];
  const decl = extra.map((n) => `attribute vec4 joints_${n};\nattribute vec4 weights_${n};`)
    .join("\n");
  const pos = extra.flatMap((n) => comps.map((c) =>
    `\tskinned += getBoneMatrix( joints_${n}.${c} ) * skinVertex * weights_${n}.${c};`)).join("\n");
  const nrm = extra.flatMap((n) => comps.map((c) =>
    `\tskinMatrix += weights_${n}.${c} * getBoneMatrix( joints_${n}.${c} );`)).join("\n");
  const vertexChunk = THREE.ShaderChunk.skinning_vertex.replace(
    "\ttransformed = ( bindMatrixInverse", `${pos}\n\ttransformed = ( bindMatrixInverse`);
  const normalChunk = THREE.ShaderChunk.skinnormal_vertex.replace(
    "\tskinMatrix = bindMatrixInverse", `${nrm}\n\tskinMatrix = bindMatrixInverse`);
  if (vertexChunk === THREE.ShaderChunk.skinning_vertex ||
      normalChunk === THREE.ShaderChunk.skinnormal_vertex) {
    throw new Error("this three.js skins differently: the exact skin cannot be added");
  }
  return (shader) => {
    shader.vertexShader = shader.vertexShader
      .replace("#include <skinning_pars_vertex>", `#include <skinning_pars_vertex>\n${decl}`)
      .replace("#include <skinning_vertex>", vertexChunk)
      .replace("#include <skinnormal_vertex>", normalChunk);
  };
}

/**
 * Make `mesh` (a SkinnedMesh) skin with all its influence sets (`exactSkinShader`), set 0's
 * weights given back the share the loader's normalisation gave the other sets. Returns
 * the number of sets now used.
 */
function useEverySkinSet(mesh) {
  const sets = extraSets(mesh.geometry);
  if (!sets.length) return 1;
  const patch = exactSkinShader(sets.length + 1);
  // the GLTFLoader scaled set 0 to sum 1 (normalizeSkinWeights): give it back its share,
  // 1 less the other sets' weights
  const w0 = mesh.geometry.attributes.skinWeight;
  for (let i = 0; i < w0.count; i++) {
    let rest = 0;
    for (const n of sets) {
      const w = mesh.geometry.attributes[`weights_${n}`];
      rest += w.getX(i) + w.getY(i) + w.getZ(i) + w.getW(i);
    }
    const k = Math.max(0, 1 - rest);
    w0.setXYZW(i, w0.getX(i) * k, w0.getY(i) * k, w0.getZ(i) * k, w0.getW(i) * k);
  }
  w0.needsUpdate = true;
  const materials = Array.isArray(mesh.material) ? mesh.material : [mesh.material];
  for (const m of materials) {
    m.onBeforeCompile = patch;
    m.customProgramCacheKey = () => `doppel-skin-${sets.length + 1}`;
    m.needsUpdate = true;
  }
  return sets.length + 1;
}
