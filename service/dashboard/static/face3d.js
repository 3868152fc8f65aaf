// A three.js scene for one face mesh: renderer, camera framed on the mesh, orbit controls, lights,
// wireframe toggle. Shared by viewer.js (GLB playback) and live.js (streamed frames).
import * as THREE from '/dashboard-static/three/three.module.js';
import { OrbitControls } from '/dashboard-static/three/addons/controls/OrbitControls.js';

export { THREE };

export function createScene(container) {
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  const size = () => [container.clientWidth || 640, container.clientHeight || 480];
  renderer.setSize(...size());
  container.appendChild(renderer.domElement);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x20242a);
  const camera = new THREE.PerspectiveCamera(30, size()[0] / size()[1], 0.001, 1000);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x404040, 1.6));
  const key = new THREE.DirectionalLight(0xffffff, 1.8);
  key.position.set(1, 1, 2);
  scene.add(key);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.enableDamping = true;
  const materials = [];
  const view = {
    renderer, scene, camera, controls,
    frame(object) {  // look at the object from the front (+Z)
      const box = new THREE.Box3().setFromObject(object);
      const centre = box.getCenter(new THREE.Vector3());
      const radius = box.getSize(new THREE.Vector3()).length() / 2 || 1;
      camera.near = radius / 100; camera.far = radius * 100; camera.updateProjectionMatrix();
      camera.position.copy(centre).add(new THREE.Vector3(0, 0, radius * 3.2));
      controls.target.copy(centre);
      controls.update();
    },
    track(material) { materials.push(material); },
    wireframe(on) { for (const m of materials) { m.wireframe = on; m.needsUpdate = true; } },
    loop(tick) {
      renderer.setAnimationLoop(() => { tick(); controls.update(); renderer.render(scene, camera); });
    },
  };
  new ResizeObserver(() => {
    const [w, h] = size();
    renderer.setSize(w, h); camera.aspect = w / h; camera.updateProjectionMatrix();
  }).observe(container);
  return view;
}

export function skinMaterial() {
  return new THREE.MeshStandardMaterial({ color: 0xd9a78a, roughness: 0.7, metalness: 0.0, side: THREE.DoubleSide });
}
