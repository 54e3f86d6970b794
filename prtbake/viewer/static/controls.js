// controls.js: the panel, the mouse and the frame loop: what changes the view state over time.
//
// Owns: the panel's readouts and boxes kept in step with the view state (createPanel), the
// animation-frame loop with the light or camera spin and the moving-camera timer that brings back
// the exact frame (createLoop), and the listeners of the panel, the canvas (drag: the light;
// shift-drag or the right button: orbit; wheel: dolly) and the window (bindControls).  Every
// function works on the view state `st` (viewer.js) and the renderer it is given; the panel's
// inputs go through the hook (api.js), so that they are checked the same way.

import { copyCamera, dollyEye, orbitEye } from "./camera.js";

// The panel: the mode selector and the proxy's row filled in once; syncUI() shows the state,
// updateStats() the bands, counts and frame rate, showCull(on) the culling the last frame used.
export function createPanel({ doc, st, renderer }) {
  const { modes, proxy, nv, nf, nl } = renderer;
  const $ = (id) => doc.getElementById(id);
  const expo = $("exposure"), expoOut = $("exposure-value"), modeSel = $("mode"), tmSel = $("tonemap");
  const rotOut = $("rotation"), statsOut = $("stats"), cullBox = $("cull");
  for (const [i, m] of modes.entries()) modeSel.add(new Option(`${m.name} (${m.n_bands} bands)`, String(i)));
  $("mode-row").hidden = modes.length < 2;
  $("lod-mesh-row").hidden = proxy === null;
  if (proxy) $("lod-mesh-row").title = `${proxy.triangles} of ${nf} triangles (vertex clustering, a ${proxy.grid}³ grid); the exact mesh follows as soon as the camera stops`;
  function syncUI() {
    expo.value = String(st.exposure);
    expoOut.textContent = st.exposure.toFixed(1);
    tmSel.value = st.tonemap;
    modeSel.value = String(st.mode);
    $("background").checked = st.background;
    $("spin").checked = st.spin === "light";
    $("lod").checked = st.lod;
    $("lod-mesh").checked = st.lodMesh;
    rotOut.textContent = `light yaw ${st.rot[0].toFixed(1)}°  pitch ${st.rot[1].toFixed(1)}°  roll ${st.rot[2].toFixed(1)}°`;
  }
  function updateStats() {
    const s = renderer.frameStats();
    const m = modes[st.mode];
    statsOut.textContent = `${m.name}: ${m.n_bands} bands (light ${nl})` +
      `${m.coloured ? ", coloured" : ""}\n${nv} vertices, ${nf} triangles\n` +
      `${proxy ? `moving: ${proxy.triangles} triangles\n` : ""}` +
      `${s.ms.toFixed(1)} ms/frame  ${s.fps.toFixed(1)} fps`;
  }
  function showCull(cull) { if (cullBox.checked !== cull) cullBox.checked = cull; }
  return { syncUI, updateStats, showCull };
}

// The frame loop: invalidate(lightToo) marks a frame (and a new light) due and schedules it;
// draw() draws one now; orbit(yawDeg, pitchDeg) turns the camera as the mouse or the spin does.
export function createLoop({ st, renderer, panel }) {
  let scheduled = false;
  let settleTimer = null;
  function draw() { panel.showCull(renderer.draw()); }
  function schedule() { if (!scheduled) { scheduled = true; requestAnimationFrame(frame); } }
  const invalidate = (lightToo = false) => { st.dirty = true; if (lightToo) st.lightDirty = true; schedule(); };

  // While the camera moves (orbit, dolly, camera spin) the forward frames may be drawn at half the
  // resolution and scaled up (st.lod, the panel's box) and with the coarse proxy instead of the
  // mesh (st.lodMesh, large meshes only); 150 ms after the last move one exact frame at full
  // resolution follows.  Frames set through the hook (setCamera) are always exact.
  function cameraMoving() {
    st.movingUntil = performance.now() + 150;
    clearTimeout(settleTimer);
    settleTimer = setTimeout(() => invalidate(), 160);
  }

  // While the light is dragged (or spun), with the camera still, frames may be drawn from a
  // half-resolution hit buffer (st.lodLight); 150 ms after the last turn one exact frame follows.
  // A rotation set through the hook (setProbeRotation) is always exact.
  let lightTimer = null;
  function lightMoving() {
    st.lightMovingUntil = performance.now() + 150;
    clearTimeout(lightTimer);
    lightTimer = setTimeout(() => invalidate(), 160);
  }

  function orbit(yawDeg, pitchDeg) {
    st.cam.eye = orbitEye(st.cam, yawDeg, pitchDeg);
    cameraMoving();
    invalidate();
  }

  function frame(now) {
    scheduled = false;
    if (st.spin) {
      const deg = st.lastSpin != null ? ((now - st.lastSpin) / 1000) * 30 : 0;
      st.lastSpin = now;
      if (st.spin === "camera") {
        orbit(deg, 0);
      } else {
        st.rot[0] = (st.rot[0] + deg) % 360;
        st.lightDirty = true;
        lightMoving();
        panel.syncUI();
      }
    }
    if (st.dirty || st.lightDirty || st.continuous || st.spin) draw();
    if (st.continuous || st.spin) schedule();
  }
  return { draw, schedule, invalidate, cameraMoving, lightMoving, orbit };
}

// The listeners: the panel's inputs call the hook `api`; the canvas's drags turn the light (0.5° a
// pixel) or orbit, its wheel dollies; the readout is refreshed twice a second; a resized window
// redraws.  cam0: the camera that "reset view" restores (scene.rotation is the light's).
export function bindControls({ doc, win, canvas, st, scene, cam0, loop, panel, api }) {
  const $ = (id) => doc.getElementById(id);
  const { invalidate } = loop;
  const { syncUI } = panel;
  $("exposure").addEventListener("input", (e) => { api.setExposure(Number(e.target.value)); });
  $("tonemap").addEventListener("change", (e) => { api.setTonemap(e.target.value); });
  $("mode").addEventListener("change", (e) => { st.mode = Number(e.target.value); invalidate(true); syncUI(); });
  $("background").addEventListener("change", (e) => { api.setBackground(e.target.checked); });
  $("cull").addEventListener("change", (e) => { api.setCull(e.target.checked); });
  $("lod").addEventListener("change", (e) => { api.setLod({ half: e.target.checked, light: e.target.checked }); });
  $("lod-mesh").addEventListener("change", (e) => { api.setLod({ mesh: e.target.checked }); });
  $("spin").addEventListener("change", (e) => { api.setSpin(e.target.checked); });
  $("reset").addEventListener("click", () => {
    st.cam = copyCamera(cam0);
    st.rot = scene.rotation.slice();
    invalidate(true); syncUI();
  });

  let drag = null;
  canvas.addEventListener("pointerdown", (e) => {
    drag = { x: e.clientX, y: e.clientY, orbit: e.shiftKey || e.button === 2 };
    canvas.setPointerCapture(e.pointerId);
    canvas.classList.add("dragging");
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.x = e.clientX; drag.y = e.clientY;
    if (drag.orbit || e.shiftKey) {
      loop.orbit(-dx * 0.5, -dy * 0.5);
    } else {
      st.rot[0] += dx * 0.5;
      st.rot[1] += dy * 0.5;
      loop.lightMoving();
      invalidate(true); syncUI();
    }
  });
  const endDrag = () => { drag = null; canvas.classList.remove("dragging"); };
  canvas.addEventListener("pointerup", endDrag);
  canvas.addEventListener("pointercancel", endDrag);
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    st.cam.eye = dollyEye(st.cam, Math.exp(e.deltaY * 0.0015), scene.bounds.radius);
    loop.cameraMoving();
    invalidate();
  }, { passive: false });

  win.setInterval(panel.updateStats, 500);
  win.addEventListener("resize", () => invalidate());
}
