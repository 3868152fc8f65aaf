// The 3D viewer: plays an animation job's GLB (morph-target weights animation) with its audio, the
// audio element being the clock; orbit controls and a wireframe toggle.
import { THREE, createScene } from '/dashboard-static/js/face3d.js';
import { GLTFLoader } from '/dashboard-static/three/addons/loaders/GLTFLoader.js';

const root = document.getElementById('viewer');
const status = document.getElementById('viewer-status');
const play = document.getElementById('viewer-play');
const audio = document.getElementById('viewer-audio');
const view = createScene(document.getElementById('viewer-canvas'));

function say(text) { status.textContent = text; }

async function main() {
  const resp = await fetch(root.dataset.glb, { credentials: 'same-origin' });
  if (!resp.ok) throw new Error(`the GLB could not be downloaded (${resp.status})`);
  const gltf = await new GLTFLoader().parseAsync(await resp.arrayBuffer(), '');
  view.scene.add(gltf.scene);
  const meshes = [];
  gltf.scene.traverse((o) => { if (o.isMesh) { meshes.push(o); view.track(o.material); } });
  view.frame(gltf.scene);
  const mixer = new THREE.AnimationMixer(gltf.scene);
  const clip = gltf.animations[0];
  const action = clip ? mixer.clipAction(clip) : null;
  if (action) { action.play(); }
  const duration = clip ? clip.duration : 0;
  let playing = false;
  let started = 0;
  const clock = () => {
    if (audio && !Number.isNaN(audio.duration)) return audio.currentTime;
    return playing ? (performance.now() - started) / 1000 : 0;
  };
  view.loop(() => {
    const t = Math.min(clock(), duration);
    mixer.setTime(t);
    let motion = 0;
    for (const m of meshes) for (const w of (m.morphTargetInfluences || [])) motion += Math.abs(w);
    root.dataset.time = t.toFixed(3);
    root.dataset.motion = motion.toFixed(4);
    if (playing && t >= duration && (!audio || audio.ended || audio.paused)) {
      playing = false; play.textContent = 'Play'; root.dataset.state = 'ended'; say('Finished.');
    }
  });
  play.disabled = false;
  root.dataset.state = 'ready';
  say(`Ready: ${duration.toFixed(2)} s, ${meshes.length} mesh.`);
  play.addEventListener('click', async () => {
    if (playing) {
      playing = false; if (audio) audio.pause(); play.textContent = 'Play'; root.dataset.state = 'paused'; return;
    }
    if (audio) { if (audio.ended) audio.currentTime = 0; await audio.play(); }
    started = performance.now();
    playing = true; play.textContent = 'Pause'; root.dataset.state = 'playing'; say('Playing.');
  });
  document.getElementById('viewer-wireframe').addEventListener('change', (e) => view.wireframe(e.target.checked));
}

main().catch((err) => { root.dataset.state = 'failed'; say(`Cannot show the animation: ${err.message}`); });
