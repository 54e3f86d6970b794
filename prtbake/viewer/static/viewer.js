// prtbake viewer: per-vertex PRT relighting on the GPU (WebGL2), the probe as background.
//
// What the page computes is what `prtbake render` computes (prtbake/render.py, prtbake/image.py):
//  * exit radiance per vertex B = T . L' (pass 1, transform feedback, once per light change): T from
//    vertex attributes (or a float texture by gl_VertexID above 16 texels a vertex), grey (v, c) or
//    coloured (v, 3, c); L' = D(R) L the rotated SH-frame light, D from shrot.js (the port of
//    prtbake.rotation);
//  * B interpolated across each triangle as (1 - u - v) B0 + u B1 + v B2 with the perspective-correct
//    barycentrics the rasteriser finds (= the ray hit's): from a hit buffer (pass 2, once per camera
//    change) in one full-screen pass (pass 3) while the camera is still, forward while it moves;
//  * while the camera moves, frames may be drawn at half resolution and with a coarse proxy of a
//    large mesh (vertex clustering, an index buffer into the same vertices and radiance); the exact
//    frame follows 150 ms after the camera stops;
//  * a texture bake (unit-albedo T) multiplies that by the base colour sampled at each fragment's
//    interpolated st (prtbake.render.render(..., texturing=));
//  * rays that miss show the probe: L'(w) = L(R^T P w), bilinear in the lat-long image with the azimuth
//    wrapped and the rows clamped (prtbake.render.latlong_lookup), texel by texel with texelFetch;
//  * exposure 2^stops, the tone map (aces | reinhard | clip) and the sRGB curve of prtbake.image;
//  * a pinhole camera with a vertical field of view through pixel centres (prtbake.render.Camera).
// A documented hook, window.prtbakeView, drives it from tests (docs/viewer.md).
//
// viewer.js is the entry point (index.html loads it as a module); it owns loading the payloads, the
// view state and wiring the modules together.  The modules, each owning one concept:
//   shaders.js   the GLSL of the passes and the display transform
//   gl.js        the context, program and texture helpers
//   lod.js       the coarse proxy of a large mesh (vertex clustering)
//   camera.js    the pinhole camera: view-projection, orbit, dolly, the culling rule
//   renderer.js  every GL resource and the passes that draw a frame
//   glossy.js    a glossy transfer's specular lobe per fragment
//   texture.js   a texture bake's base colour per fragment (SRGB8_ALPHA8 textures, the sampler's wraps)
//   controls.js  the panel, the mouse and the frame loop
//   vismap.js    compact lights through the baked visibility maps (sharp shadows)
//   api.js       the hook window.prtbakeView
// They are imported here dynamically, after the hook exists, so that one that fails to load (as
// shrot.js, the SH rotation) rejects `ready` and shows the error on the page instead of leaving
// a blank one.

const view = {};
window.prtbakeView = view;

function showError(err) {
  const box = document.getElementById("error");
  box.textContent = `prtbake view: ${err && err.message ? err.message : err}`;
  box.hidden = false;
}

async function fetchOk(url) {
  const r = await fetch(url, { cache: "no-store" });
  if (!r.ok) throw new Error(`GET ${url}: HTTP ${r.status}`);
  return r;
}
const fetchJSON = async (url) => (await fetchOk(url)).json();
const fetchBytes = async (url) => (await fetchOk(url)).arrayBuffer();

async function main() {
  if (new Uint8Array(new Uint16Array([1]).buffer)[0] !== 1) throw new Error("this page needs a little-endian machine");
  const [sh, { createApi }, { copyCamera }, { bindControls, createLoop, createPanel }, { createContext },
         { createRenderer }] = await Promise.all([
    import("./shrot.js"), import("./api.js"), import("./camera.js"), import("./controls.js"), import("./gl.js"),
    import("./renderer.js")]);
  const [scene, light, meshBuf, probeBuf] = await Promise.all([
    fetchJSON("api/scene.json"), fetchJSON("api/light.json"), fetchBytes("api/mesh.bin"), fetchBytes("api/probe.bin")]);
  const transferBufs = await Promise.all(scene.modes.map((m) => fetchBytes(m.url.replace(/^\//, ""))));
  const vismapBuf = scene.visibility && scene.lights && scene.lights.length
    ? await fetchBytes(scene.visibility.url.replace(/^\//, "")) : null;
  const glossyBufs = await Promise.all(scene.modes.map((m) => (m.glossy ? fetchBytes(m.glossy.url.replace(/^\//, "")) : null)));
  const texturingBufs = scene.texturing ? {
    table: await fetchBytes(scene.texturing.url.replace(/^\//, "")),
    images: await Promise.all(scene.texturing.textures.map((t) => fetchBytes(t.url.replace(/^\//, "")))),
  } : null;

  const canvas = document.getElementById("view");
  const gl = createContext(canvas, showError);
  const url = new URL(window.location.href);

  // The view state, shared by the modules that are handed it: what the hook and the controls set
  // (the light rotation in degrees, exposure, tone map, mode index, background, camera, fixed
  // canvas size, continuous redraw, culling null | bool, forced render path, the two levels of
  // detail, and half resolution while the light is dragged, spin and its last time stamp), until when
  // the camera and the light count as moving, and the flags
  // of a frame due (dirty) and of a light to rotate again (lightDirty), both cleared by the
  // renderer.
  const cam0 = copyCamera(scene.camera);
  const st = {
    rot: scene.rotation.slice(), exposure: scene.exposure, tonemap: scene.tonemap, mode: 0, background: true,
    cam: copyCamera(cam0), fixedSize: null, continuous: false, cullSetting: null, forcePath: null,
    lod: true, lodMesh: true, lodLight: true, movingUntil: 0, lightMovingUntil: 0, spin: false, lastSpin: null,
    lightDirty: true, dirty: true,
  };
  const sizeParam = url.searchParams.get("size");
  if (sizeParam && /^\d+x\d+$/.test(sizeParam)) st.fixedSize = sizeParam.split("x").map(Number);

  const renderer = createRenderer({ gl, canvas, scene, light, meshBuf, probeBuf, transferBufs, sh, st,
                                    forceTexture: url.searchParams.get("transfer") === "texture", vismapBuf,
                                    glossyBufs, texturingBufs,
                                    ...(url.searchParams.has("subset_min")
                                      ? { subsetMinVertices: Number(url.searchParams.get("subset_min")) } : {}) });
  const panel = createPanel({ doc: document, st, renderer });
  const loop = createLoop({ st, renderer, panel });
  const api = createApi({ st, scene, renderer, loop, panel, sh });
  bindControls({ doc: document, win: window, canvas, st, scene, cam0, loop, panel, api });
  Object.assign(view, api);
  panel.syncUI();
  loop.draw();
  renderer.finish();
  panel.updateStats();
  return renderer.frameStats();
}

view.ready = main().catch((err) => { showError(err); throw err; });
