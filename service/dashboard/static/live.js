// The live page: streams a chosen audio file or the microphone through WS /v1/stream (PCM16 mono
// 16 kHz, the session cookie authenticates) and moves the face with every frame that arrives.
import { THREE, createScene, skinMaterial } from '/dashboard-static/js/face3d.js';

const root = document.getElementById('live');
const status = document.getElementById('live-status');
const buttons = { file: document.getElementById('live-play-file'), mic: document.getElementById('live-mic'),
                  stop: document.getElementById('live-stop') };
const view = createScene(document.getElementById('live-canvas'));
let mesh = null;
let identity = null;
let current = null;  // {ws, ctx, stop()}
view.loop(() => {});

function say(text) { status.textContent = text; }

function buildMesh(m) {
  identity = new Float32Array(m.vertices);
  const geom = new THREE.BufferGeometry();
  geom.setAttribute('position', new THREE.BufferAttribute(new Float32Array(identity), 3));
  geom.setIndex(m.triangles);
  geom.computeVertexNormals();
  if (mesh) { view.scene.remove(mesh); mesh.geometry.dispose(); }
  const mat = skinMaterial();
  mat.wireframe = document.getElementById('live-wireframe').checked;
  view.track(mat);
  mesh = new THREE.Mesh(geom, mat);
  view.scene.add(mesh);
  view.frame(mesh);
}

function applyFrame(buffer, hello) {
  const dv = new DataView(buffer);
  const index = dv.getUint32(0, true);
  const code = dv.getUint16(8, true);
  if (code !== 2) throw new Error('the live page asks for float32 frames');
  const disp = new Float32Array(buffer, hello.header_bytes);
  const pos = mesh.geometry.attributes.position.array;
  let motion = 0;
  for (let i = 0; i < pos.length; i++) { pos[i] = identity[i] + disp[i]; motion = Math.max(motion, Math.abs(disp[i])); }
  mesh.geometry.attributes.position.needsUpdate = true;
  mesh.geometry.computeVertexNormals();
  root.dataset.frames = String(index + 1);
  root.dataset.motion = String(Math.max(Number(root.dataset.motion), motion).toFixed(3));
}

function setBusy(busy) {
  buttons.file.disabled = busy; buttons.mic.disabled = busy; buttons.stop.disabled = !busy;
}

async function start(source) {
  const subject = document.getElementById('live-subject').value;
  if (!subject) { say('Choose a subject first.'); return; }
  setBusy(true);
  root.dataset.state = 'connecting'; root.dataset.frames = '0'; root.dataset.motion = '0';
  const ctx = new AudioContext({ sampleRate: 16000 });
  await ctx.resume();
  const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
  const ws = new WebSocket(`${proto}//${location.host}/v1/stream`);
  ws.binaryType = 'arraybuffer';
  let hello = null;
  let node = null;
  let input = null;
  let ended = false;
  const finish = () => {
    if (ended) return;
    ended = true;
    if (node) node.disconnect();
    if (input && input.stop) try { input.stop(); } catch (e) { /* already stopped */ }
    if (input && input.mediaStream) input.mediaStream.getTracks().forEach((t) => t.stop());  // a microphone
    if (ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify({ type: 'end' }));
  };
  current = { stop: finish };
  ws.onmessage = (ev) => {
    if (typeof ev.data !== 'string') { applyFrame(ev.data, hello); return; }
    const msg = JSON.parse(ev.data);
    if (msg.type === 'start') {
      hello = msg;
      buildMesh(msg.mesh);
      root.dataset.state = 'streaming';
      say(`Streaming (${msg.lookahead_ms} ms look-ahead)…`);
      node = ctx.createScriptProcessor(2048, 1, 1);
      node.onaudioprocess = (e) => {
        if (ended || ws.readyState !== WebSocket.OPEN) return;
        const x = e.inputBuffer.getChannelData(0);
        const pcm = new Int16Array(x.length);
        for (let i = 0; i < x.length; i++) pcm[i] = Math.max(-32768, Math.min(32767, Math.round(x[i] * 32767)));
        ws.send(pcm.buffer);
      };
      input = source(ctx, finish);
      input.connect(node);
      node.connect(ctx.destination);
    } else if (msg.type === 'end') {
      const s = msg.summary;
      root.dataset.state = 'ended';
      say(`Done: ${s.frames} frames, latency p50 ${s.latency_ms.p50} ms, p99 ${s.latency_ms.p99} ms.`);
    } else if (msg.type === 'error') {
      root.dataset.state = 'failed';
      say(`The stream was refused: ${msg.detail}`);
    }
  };
  ws.onopen = () => ws.send(JSON.stringify({ type: 'start', subject_id: subject, dtype: 'float32', mesh: true }));
  ws.onclose = () => { finish(); setBusy(false); ctx.close(); if (root.dataset.state === 'streaming') root.dataset.state = 'ended'; };
}

buttons.file.addEventListener('click', async () => {
  const file = document.getElementById('live-file').files[0];
  if (!file) { say('Choose an audio file first.'); return; }
  const bytes = await file.arrayBuffer();
  start((ctx, finish) => {
    const src = ctx.createBufferSource();
    ctx.decodeAudioData(bytes).then((buf) => { src.buffer = buf; src.start(); }).catch((e) => {
      say(`The file cannot be decoded: ${e.message}`); finish();
    });
    src.onended = finish;
    return src;
  });
});

buttons.mic.addEventListener('click', async () => {
  let stream;
  try {
    stream = await navigator.mediaDevices.getUserMedia({ audio: { channelCount: 1 } });
  } catch (e) { say(`No microphone: ${e.message}`); return; }
  start((ctx) => ctx.createMediaStreamSource(stream));  // its .mediaStream is the microphone's stream
});

buttons.stop.addEventListener('click', () => { if (current) current.stop(); });
document.getElementById('live-wireframe').addEventListener('change', (e) => view.wireframe(e.target.checked));
