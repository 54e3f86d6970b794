// api.js: the page's documented hook, window.prtbakeView (docs/viewer.md), as one object.
//
// Owns: the hook's methods and their argument checks (a bad argument throws TypeError or
// RangeError naming it; nothing changes then).  Each setter writes the view state `st`
// (viewer.js), asks the loop for a frame (and a new light where the rotation or the mode
// changed) and shows the change in the panel; the getters read the state or the renderer.  The
// panel's inputs (controls.js) call these same methods.  `ready` is added by viewer.js.

import { checkedCamera } from "./camera.js";
import { LOD_MIN_TRIANGLES } from "./lod.js";
import { TONEMAP_IDS } from "./shaders.js";

export function createApi({ st, scene, renderer, loop, panel, sh }) {
  const { modes, proxy, nf, maxTex } = renderer;
  const { invalidate, schedule, draw } = loop;
  const { syncUI } = panel;
  return {
    scene,
    modes: modes.map((m) => m.name),
    setProbeRotation(yaw, pitch = 0, roll = 0) {
      const a = [yaw, pitch, roll].map(Number);
      if (!a.every(Number.isFinite)) throw new TypeError(`rotation angles must be finite, got ${[yaw, pitch, roll]}`);
      st.rot = a; invalidate(true); syncUI();
    },
    getProbeRotation: () => st.rot.slice(),
    setExposure(stops) {
      const s = Number(stops);
      if (!Number.isFinite(s)) throw new TypeError(`exposure must be finite, got ${stops}`);
      st.exposure = s; invalidate(); syncUI();
    },
    getExposure: () => st.exposure,
    setTonemap(name) {
      if (!(name in TONEMAP_IDS)) throw new TypeError(`tonemap must be one of ${Object.keys(TONEMAP_IDS)}, got ${name}`);
      st.tonemap = name; invalidate(); syncUI();
    },
    setCamera(spec) { st.cam = checkedCamera(st.cam, spec); invalidate(); },
    getCamera: () => ({ eye: st.cam.eye.slice(), target: st.cam.target.slice(), up: st.cam.up.slice(), fov: st.cam.fov }),
    setMode(name) {
      const i = modes.findIndex((m) => m.name === name);
      if (i < 0) throw new RangeError(`no transfer mode ${JSON.stringify(name)} (have ${modes.map((m) => m.name).join(", ")})`);
      st.mode = i; invalidate(true); syncUI();
    },
    getMode: () => modes[st.mode].name,
    transferPath: () => modes[st.mode].path,
    // "forward" | "deferred" | "coarse" (forward, the proxy, full resolution) | null (auto: deferred
    // once the camera is still, forward while it moves)
    setRenderPath(p) {
      if (![null, "forward", "deferred", "coarse"].includes(p)) {
        throw new TypeError(`render path must be "forward", "deferred", "coarse" or null, got ${p}`);
      }
      if (p === "coarse" && !proxy) throw new RangeError(`this mesh has no coarse proxy (${nf} <= ${LOD_MIN_TRIANGLES} triangles)`);
      st.forcePath = p; invalidate();
    },
    renderPath: () => renderer.lastPath(),
    // true / false: every level of detail (a moving camera's half resolution and coarse mesh, a
    // dragged light's half resolution); {half, mesh, light}: any of them
    setLod(on) {
      if (on !== null && typeof on === "object") {
        if ("half" in on) st.lod = Boolean(on.half);
        if ("mesh" in on) st.lodMesh = Boolean(on.mesh);
        if ("light" in on) st.lodLight = Boolean(on.light);
      } else {
        st.lod = st.lodMesh = st.lodLight = Boolean(on);
      }
      syncUI(); invalidate();
    },
    getLod: () => ({ half: st.lod, mesh: st.lodMesh, light: st.lodLight,
                     proxy: proxy && { triangles: proxy.triangles, clusters: proxy.clusters, grid: proxy.grid, ms: proxy.ms } }),
    proxyFaces: () => (proxy ? Array.from(proxy.faces) : null),
    setBackground(on) { st.background = Boolean(on); invalidate(); syncUI(); },
    setCull(on) { st.cullSetting = on === null || on === undefined ? null : Boolean(on); invalidate(); syncUI(); },
    getCull: () => renderer.cull(),
    setSize(w, h) {
      if (w == null) { st.fixedSize = null; } else {
        if (!(Number.isInteger(w) && Number.isInteger(h) && w > 0 && h > 0 && w <= maxTex && h <= maxTex)) {
          throw new RangeError(`size must be two positive integers, got ${w}x${h}`);
        }
        st.fixedSize = [w, h];
      }
      invalidate();
    },
    setContinuous(on) { st.continuous = Boolean(on); schedule(); },
    // true or "light": turn the light 30 °/s about the up axis; "camera": orbit the camera 30 °/s
    setSpin(on) {
      st.spin = on === "camera" ? "camera" : on ? "light" : false;
      st.lastSpin = null; syncUI(); schedule();
    },
    // the compact lights of scene.json (sharp shadows through the visibility maps): on or off
    // (off: SH alone), and where they are now (R s_k, SH frame) with their cells' count
    setCompactLights(on) {
      if (!renderer.vismap) throw new RangeError("this scene has no compact lights with visibility maps");
      renderer.vismap.setOn(on); invalidate(true);
    },
    compactLights() {
      const vm = renderer.vismap;
      if (!vm) return null;
      renderer.vertexRadiance();  // brings the lights' state up to date
      const last = vm.lastLights();
      return { on: vm.isOn(), res: vm.res, form: vm.unrolled ? "unrolled" : "loop",
               fused: Boolean(renderer.modes[st.mode].fused), lights: vm.lights.map((li, k) => ({
        ...li, now: last ? last.directions[k] : null, cells: last ? last.counts[k] : 0 })) };
    },
    vertexRadiance: () => renderer.vertexRadiance(),
    // how many vertices the last frame's PRT pass relit: a compressed mode drawn from a still
    // camera's hit buffer relights only the vertices it names; null: every vertex
    radianceSubset: () => renderer.radianceSubset(),
    // a glossy mode: per vertex the diffuse radiance plus F0 x the lobe about the reflection of the
    // direction to the eye, (v, 3) flat — what its frames interpolate while the camera moves
    glossyVertexRadiance: () => renderer.glossyVertexRadiance(),
    frameStats: () => renderer.frameStats(),
    // a per-stage profile: setProfile(true) makes each stage wait for the GPU (so frames are slower),
    // profile() the mean ms a frame per stage since then ("light (JS)", "PRT pass", "sun pass", ...)
    setProfile(on) { renderer.setProfile(on); },
    profile: () => renderer.profile(),
    render() { draw(); renderer.finish(); return renderer.frameStats(); },
    snapshot() { draw(); return renderer.snapshot(); },
    lightCoefficients: () => renderer.lightCoefficients(),
    glInfo: () => renderer.glInfo(),
    shRotation: sh.shRotation,
    rotationMatrix: sh.rotationMatrix,
    rotateCoeffs: sh.rotateCoeffs,
  };
}
