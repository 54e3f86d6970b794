// renderer.js: every GL resource of the page and the three passes that draw a frame.
//
// Owns: the buffers and textures built from the payloads (mesh, transfers, light, probe), the
// radiance pass (pass 1: the rotated light, B = T . L' by transform feedback), the hit buffer
// (pass 2), the full-screen resolve (pass 3), the forward path with its half-resolution target
// and the coarse proxy of lod.js, and the frame statistics.  Its own bookkeeping (the rotated
// light, which hit buffer is current, the last path, the frame times) lives in `rs` and is read
// only through the returned object; what the user or the hook sets comes in through the view
// state `st` (viewer.js), read at each draw, plus the two flags the renderer clears: st.lightDirty
// (rotate the light again) and st.dirty (a frame is due).
//
// Texture units: 0 the transfer (texture path), 1 the light (texture path), 2 the probe, 3 and 4
// the hit buffer (faces, barycentrics), 5 the per-vertex radiance, 6 and 7 vismap.js's (the
// visibility maps and the compact lights' cell weights), 8 and 9 glossy.js's (L_in, the vertex table),
// 10 to 15 texture.js's (a texture bake's per-vertex st and multiplier, its images).

import { cullBackFaces, viewProj } from "./camera.js";
import { createCpcaMode } from "./cpca.js";
import { capturePoints, floatTexture, program } from "./gl.js";
import { createGlossy } from "./glossy.js";
import { createTexturing } from "./texture.js";
import { buildProxy } from "./lod.js";
import { createVismapPass } from "./vismap.js";
import { FULL_VS, HIT_FS, HIT_VS, MAX_ATTRIB_TEXELS, MESH_FS, MESH_VS, PRT_FS, PRT_VS, prtAttribParts, prtAttribSource,
         RESOLVE_FS,
         TONEMAP_IDS } from "./shaders.js";

// Meshes above this many vertices relight only the vertices a still camera sees (compactFor); the
// page's ?subset_min=N changes it (the tests use 0 on small meshes)
export const SUBSET_MIN_VERTICES = 50000;

// The renderer of one scene.  gl, canvas: the context (gl.js createContext) and its canvas; scene,
// light: scene.json and light.json; meshBuf, probeBuf, transferBufs: the binary payloads
// (ArrayBuffers, one transfer per mode); sh: shrot.js's exports; st: the view state; forceTexture:
// the float-texture transfer path even where the vertex attributes would do (?transfer=texture);
// vismapBuf: /api/vismap.bin when the scene has visibility maps and compact lights (else null);
// glossyBufs: per mode, its /api/glossy payload (a glossy mode) or null; texturingBufs: a texture
// bake's {table, images} (/api/texturing.bin and /api/texture/K.bin) or null; subsetMinVertices:
// above it, the subset pass (compactFor).
export function createRenderer({ gl, canvas, scene, light, meshBuf, probeBuf, transferBufs, sh, st, forceTexture,
                                 vismapBuf = null, glossyBufs = [], texturingBufs = null,
                                 subsetMinVertices = SUBSET_MIN_VERTICES }) {
  const rs = { Rotated: null, R: null, lightUniform: null, radianceDirty: false, layout: null, camKey: null,
               lastPath: null, frames: 0, times: [], drawMs: [], prof: null };
  // the per-stage profile (setProfile): when on, every stage ends with syncGPU() so that its
  // wall time is the GPU work it queued (SwiftShader runs it on the CPU); off, nothing is waited for
  // gl.finish() returns before Chromium's GPU process has run the work; reading one pixel back
  // waits for every command queued before it
  const syncPixel = new Uint8Array(4);
  function syncGPU() {
    const fb = gl.getParameter(gl.FRAMEBUFFER_BINDING);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, syncPixel);
    gl.bindFramebuffer(gl.FRAMEBUFFER, fb);
  }
  function stage(name, fn) {
    if (rs.prof === null) return fn();
    const t0 = performance.now();
    const out = fn();
    syncGPU();
    rs.prof[name] = (rs.prof[name] || 0) + performance.now() - t0;
    return out;
  }
  const maxTex = gl.getParameter(gl.MAX_TEXTURE_SIZE);

  // -- geometry --------------------------------------------------------------------------------
  const nv = scene.n_vertices, nf = scene.n_faces;
  if (meshBuf.byteLength !== nv * 12 + nf * 12) throw new Error(`mesh.bin has ${meshBuf.byteLength} bytes, expected ${nv * 12 + nf * 12}`);
  const positions = new Float32Array(meshBuf, 0, nv * 3);
  const indices = new Uint32Array(meshBuf, nv * 12, nf * 3);
  // unindexed corners for pass 2: positions and, on each corner, the triangle's vertex indices
  const corners = new Float32Array(nf * 9);
  for (let k = 0; k < nf * 3; ++k) {
    const v = indices[k];
    corners[3 * k] = positions[3 * v]; corners[3 * k + 1] = positions[3 * v + 1]; corners[3 * k + 2] = positions[3 * v + 2];
  }
  const cornerFaces = new Uint32Array(nf * 9);
  for (let k = 0; k < nf; ++k) {
    for (let c = 0; c < 3; ++c) cornerFaces.set(indices.subarray(3 * k, 3 * k + 3), 9 * k + 3 * c);
  }
  const hitProg = program(gl, HIT_VS, HIT_FS, null, ["aPos", "aFace"]);
  const vao = gl.createVertexArray();
  gl.bindVertexArray(vao);
  const vbo = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, vbo);
  gl.bufferData(gl.ARRAY_BUFFER, corners, gl.STATIC_DRAW);
  gl.enableVertexAttribArray(0);
  gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 0, 0);
  const fbuf = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, fbuf);
  gl.bufferData(gl.ARRAY_BUFFER, cornerFaces, gl.STATIC_DRAW);
  gl.enableVertexAttribArray(1);
  gl.vertexAttribIPointer(1, 3, gl.UNSIGNED_INT, 0, 0);
  gl.bindVertexArray(null);
  gl.bindBuffer(gl.ARRAY_BUFFER, null);
  // the radiance table: vertex i at (i mod 2^k, i >> k), a power-of-two width (shifts, no division)
  const radShift = Math.min(Math.log2(maxTex) | 0, Math.max(0, Math.ceil(Math.log2(Math.max(1, nv)))));
  const radTex = { width: 1 << radShift };
  radTex.height = Math.ceil(nv / radTex.width);
  if (radTex.height > maxTex) throw new Error(`${nv} vertices do not fit a ${maxTex}² texture`);
  radTex.tex = floatTexture(gl, 5, gl.RGBA32F, gl.RGBA, radTex.width, radTex.height,
                            new Float32Array(radTex.width * radTex.height * 4));
  // pass 1 writes (v, 4) float32 here by transform feedback; it is then copied into radTex
  const radianceBuf = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, radianceBuf);
  gl.bufferData(gl.ARRAY_BUFFER, radTex.width * radTex.height * 16, gl.DYNAMIC_COPY);
  gl.bindBuffer(gl.ARRAY_BUFFER, null);
  // the indexed mesh for the forward path: positions and pass 1's radiance as vertex attributes
  const meshProg = program(gl, MESH_VS, MESH_FS, null, ["aPos", "aRadiance", "aTexST", "aTexBase"]);
  const texturing = texturingBufs
    ? createTexturing(gl, scene, texturingBufs.table, texturingBufs.images, radTex) : null;
  const posBuf = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, posBuf);
  gl.bufferData(gl.ARRAY_BUFFER, positions, gl.STATIC_DRAW);
  // positions and the radiance (radianceBuf, or a glossy mode's diffuse + lobe) as attributes, indexed by faces
  function meshVertexArray(faces, radiance = radianceBuf) {
    const a = gl.createVertexArray();
    gl.bindVertexArray(a);
    gl.bindBuffer(gl.ARRAY_BUFFER, posBuf);
    gl.enableVertexAttribArray(0);
    gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 0, 0);
    gl.bindBuffer(gl.ARRAY_BUFFER, radiance);
    gl.enableVertexAttribArray(1);
    gl.vertexAttribPointer(1, 3, gl.FLOAT, false, 16, 0);
    if (texturing) texturing.bindAttributes();
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, gl.createBuffer());
    gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, faces, gl.STATIC_DRAW);
    gl.bindVertexArray(null);
    gl.bindBuffer(gl.ARRAY_BUFFER, null);
    return a;
  }
  const meshVao = meshVertexArray(indices);
  // the coarse proxy drawn while the camera moves (large meshes only): the same vertex buffers, its
  // own index buffer
  const proxy = buildProxy(positions, indices);
  const proxyVao = proxy ? meshVertexArray(proxy.faces) : null;
  // the half-resolution target of moving-camera frames
  const lodFbo = gl.createFramebuffer();
  const lodColor = gl.createRenderbuffer(), lodDepth = gl.createRenderbuffer();
  let lodSize = [0, 0];
  function ensureLodTarget(w, h) {
    if (lodSize[0] === w && lodSize[1] === h) return;
    gl.bindRenderbuffer(gl.RENDERBUFFER, lodColor);
    gl.renderbufferStorage(gl.RENDERBUFFER, gl.RGBA8, w, h);
    gl.bindRenderbuffer(gl.RENDERBUFFER, lodDepth);
    gl.renderbufferStorage(gl.RENDERBUFFER, gl.DEPTH_COMPONENT24, w, h);
    gl.bindFramebuffer(gl.FRAMEBUFFER, lodFbo);
    gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.RENDERBUFFER, lodColor);
    gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.DEPTH_ATTACHMENT, gl.RENDERBUFFER, lodDepth);
    const status = gl.checkFramebufferStatus(gl.FRAMEBUFFER);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    if (status !== gl.FRAMEBUFFER_COMPLETE) throw new Error(`the half-resolution buffer is incomplete (status ${status})`);
    lodSize = [w, h];
  }
  // pass 2's targets: the hit textures and a depth buffer, one at the canvas's size and one at half
  // of it (the frames drawn while the light is dragged, and a glossy mode's while the camera moves);
  // each keeps the camera it was drawn for (key), so switching between them redraws neither
  const hitFull = { fbo: gl.createFramebuffer(), depth: gl.createRenderbuffer(), face: null, uv: null, size: [0, 0], key: null };
  const hitHalf = { fbo: gl.createFramebuffer(), depth: gl.createRenderbuffer(), face: null, uv: null, size: [0, 0], key: null };
  function ensureHitTarget(ht, w, h) {
    if (ht.size[0] === w && ht.size[1] === h) return;
    if (ht.face) { gl.deleteTexture(ht.face); gl.deleteTexture(ht.uv); }
    ht.face = floatTexture(gl, 3, gl.RGBA32UI, gl.RGBA_INTEGER, w, h, null, gl.UNSIGNED_INT);
    ht.uv = floatTexture(gl, 4, gl.RG32UI, gl.RG_INTEGER, w, h, null, gl.UNSIGNED_INT);
    gl.bindRenderbuffer(gl.RENDERBUFFER, ht.depth);
    gl.renderbufferStorage(gl.RENDERBUFFER, gl.DEPTH_COMPONENT24, w, h);
    gl.bindFramebuffer(gl.FRAMEBUFFER, ht.fbo);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, ht.face, 0);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT1, gl.TEXTURE_2D, ht.uv, 0);
    gl.drawBuffers([gl.COLOR_ATTACHMENT0, gl.COLOR_ATTACHMENT1]);
    gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.DEPTH_ATTACHMENT, gl.RENDERBUFFER, ht.depth);
    const status = gl.checkFramebufferStatus(gl.FRAMEBUFFER);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    if (status !== gl.FRAMEBUFFER_COMPLETE) throw new Error(`the hit buffer is incomplete (status ${status})`);
    ht.size = [w, h];
    ht.key = null;
  }
  const prtProg = program(gl, PRT_VS, PRT_FS, ["vRadiance"]);
  const prtVao = gl.createVertexArray();  // no attributes: the vertex is gl_VertexID
  const feedback = gl.createTransformFeedback();
  const fullVao = gl.createVertexArray();
  const resolveProg = program(gl, FULL_VS, RESOLVE_FS);
  // compact lights through the visibility maps: pass 1 then writes the SH radiance to shBuf, and
  // vismap.js's pass adds the lights into radianceBuf
  const vismap = vismapBuf ? createVismapPass(gl, scene, vismapBuf, feedback) : null;
  let shBuf = null;
  if (vismap) {
    shBuf = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, shBuf);
    gl.bufferData(gl.ARRAY_BUFFER, radTex.width * radTex.height * 16, gl.DYNAMIC_COPY);
    gl.bindBuffer(gl.ARRAY_BUFFER, null);
  }

  // -- transfers (one texture per mode) ---------------------------------------------------------
  const modes = scene.modes.map((m, i) => {
    if (m.compressed) return createCpcaMode(gl, m, transferBufs[i], nv, maxTex);  // clusters, weights, bases
    const K = m.texels_per_channel;
    const per = (m.coloured ? 3 : 1) * K;
    const texels = nv * per;
    const data = new Float32Array(transferBufs[i]);
    if (data.length !== texels * 4) throw new Error(`transfer ${m.name}: ${data.length} floats, expected ${texels * 4}`);
    const width = Math.min(maxTex, Math.max(1, texels));
    const height = Math.ceil(texels / width);
    if (height > maxTex) throw new Error(`transfer ${m.name}: ${texels} texels do not fit a ${maxTex}² texture`);
    const mode = { ...m, K, per, width };
    if (!forceTexture && per <= Math.min(MAX_ATTRIB_TEXELS, gl.getParameter(gl.MAX_VERTEX_ATTRIBS))) {
      // vertex attributes: one buffer, per texels (vec4) a vertex, interleaved
      const names = Array.from({ length: per }, (_, j) => `aT${j}`);
      mode.prog = program(gl, prtAttribSource(K, m.coloured), PRT_FS, ["vRadiance"], names);
      // buffer buf (per vec4s a vertex, interleaved) as attributes 0 .. per - 1 of vertex array va, after
      // uploading rows into it (unless null)
      const fill = (va, buf, rows, usage) => {
        gl.bindVertexArray(va);
        gl.bindBuffer(gl.ARRAY_BUFFER, buf);
        if (rows !== null) gl.bufferData(gl.ARRAY_BUFFER, rows, usage);
        for (let j = 0; j < per; ++j) {
          gl.enableVertexAttribArray(j);
          gl.vertexAttribPointer(j, 4, gl.FLOAT, false, per * 16, j * 16);
        }
        gl.bindVertexArray(null);
        gl.bindBuffer(gl.ARRAY_BUFFER, null);
        return va;
      };
      const tbuf = gl.createBuffer();
      mode.vao = fill(gl.createVertexArray(), tbuf, data, gl.STATIC_DRAW);
      mode.path = "attributes";
      // with compact lights: the PRT sum and the lights in one pass where vismap.js can (else two),
      // through a vertex array of its own (the same transfer buffer, plus the normal and albedo)
      mode.fused = vismap ? vismap.fuse(prtAttribParts(K, m.coloured), fill(gl.createVertexArray(), tbuf, null)) : null;
      // the pass over a subset (compactFor): those vertices' rows gathered into a buffer of its own
      mode.setSubset = (list) => {
        const row = per * 4, out = new Float32Array(Math.max(1, list.length) * row);
        for (let j = 0; j < list.length; ++j) out.set(data.subarray(list[j] * row, list[j] * row + row), j * row);
        const buf = gl.createBuffer();
        return { vao: fill(gl.createVertexArray(), buf, out, gl.STATIC_DRAW), buf };
      };
    } else {
      const padded = new Float32Array(width * height * 4);
      padded.set(data);
      mode.tex = floatTexture(gl, 0, gl.RGBA32F, gl.RGBA, width, height, padded);
      mode.prog = prtProg;
      mode.vao = prtVao;
      mode.path = "texture";
    }
    return mode;
  });

  // a glossy mode's specular pass (glossy.js); null for the others
  const glossy = modes.map((m, i) => (m.glossy ? createGlossy({ gl, nv, mode: m, buf: glossyBufs[i], maxTex }) : null));
  // while the camera moves a glossy mode is drawn forward from the per-vertex lobe (glossy.js
  // vertexPass) written here, through these vertex arrays (the mesh and the coarse proxy)
  let glossyBuf = null, glossyMeshVao = null, glossyProxyVao = null;
  if (glossy.some((g) => g !== null)) {
    glossyBuf = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, glossyBuf);
    gl.bufferData(gl.ARRAY_BUFFER, nv * 16, gl.DYNAMIC_COPY);
    gl.bindBuffer(gl.ARRAY_BUFFER, null);
    glossyMeshVao = meshVertexArray(indices, glossyBuf);
    glossyProxyVao = proxy ? meshVertexArray(proxy.faces, glossyBuf) : null;
  }

  // -- lighting ---------------------------------------------------------------------------------
  const nl = light.n_bands;
  const L = Float64Array.from(light.coeffs);  // (nl^2, 3) row-major, SH frame
  const P = scene.P;                           // (3, 3) row-major, d_sh = P d_world
  const Kmax = Math.max(...modes.map((m) => m.K));
  const lightTex = floatTexture(gl, 1, gl.RGBA32F, gl.RGBA, Kmax, 3, new Float32Array(Kmax * 12));

  // -- probe ------------------------------------------------------------------------------------
  const pw = scene.probe.width, ph = scene.probe.height;
  const probeData = new Float32Array(probeBuf);
  if (probeData.length !== pw * ph * 3) throw new Error(`probe.bin has ${probeData.length} floats, expected ${pw * ph * 3}`);
  const probeTex = floatTexture(gl, 2, gl.RGB32F, gl.RGB, pw, ph, probeData);

  function updateLight() {
    const R = sh.rotationMatrix(st.rot[0], st.rot[1], st.rot[2]);
    const D = sh.shRotation(R, nl);
    const Lr = sh.rotateCoeffs(D, L, nl);
    rs.Rotated = Lr;
    rs.R = Array.from(R);
    if (glossy[st.mode]) glossy[st.mode].setLight(Lr, nl);
    const m = modes[st.mode];
    const cUse = Math.min(m.n_bands, nl) ** 2;  // the double product's common bands
    const stride = m.path === "attributes" ? m.K : Kmax;
    const data = new Float32Array(stride * 12);
    for (let ch = 0; ch < 3; ++ch) {
      for (let i = 0; i < cUse; ++i) data[(ch * stride) * 4 + i] = Lr[i * 3 + ch];
    }
    if (m.path === "cpca") {
      m.project(Lr, cUse);
    } else if (m.path === "attributes") {
      rs.lightUniform = data;
    } else {
      gl.activeTexture(gl.TEXTURE1);
      gl.bindTexture(gl.TEXTURE_2D, lightTex);
      gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, Kmax, 3, gl.RGBA, gl.FLOAT, data);
    }
    st.lightDirty = false;
    rs.radianceDirty = true;
  }

  // sub: null (every vertex, radianceBuf and radTex indexed by vertex) or a hit target's subset
  // (compactFor): only the vertices its hit buffer names, at their subset indices
  function radiancePass(sub = null) {
    const m = modes[st.mode];
    const withLights = vismap !== null && vismap.isOn();
    if (withLights && m.fused && sub === null) {
      stage("PRT + sun pass", () => m.fused.run(rs.R, (pr) => gl.uniform4fv(pr.u.uL, rs.lightUniform), radianceBuf));
      copyRadiance(nv);
      rs.radianceDirty = false;
      rs.layout = null;
      return;
    }
    gl.useProgram(m.prog.p);
    if (m.path === "cpca") {
      m.bind();
    } else if (m.path === "attributes") {
      gl.uniform4fv(m.prog.u.uL, rs.lightUniform);
    } else {
      gl.activeTexture(gl.TEXTURE0);
      gl.bindTexture(gl.TEXTURE_2D, m.tex);
      gl.uniform1i(m.prog.u.uTransfer, 0);
      gl.uniform1i(m.prog.u.uLight, 1);
      gl.uniform1i(m.prog.u.uTexWidth, m.width);
      gl.uniform1i(m.prog.u.uK, m.K);
      gl.uniform1i(m.prog.u.uColoured, m.coloured ? 1 : 0);
    }
    gl.bindVertexArray(sub ? sub.vao : m.vao);
    const count = sub ? sub.n : nv;
    stage("PRT pass", () => capturePoints(gl, feedback, withLights ? shBuf : radianceBuf, count));
    if (withLights) stage("sun pass", () => vismap.run(rs.R, shBuf, radianceBuf));
    copyRadiance(count);
    rs.radianceDirty = false;
    rs.layout = sub;
  }

  // radianceBuf's first count vertices into the radiance table (whole rows)
  function copyRadiance(count) {
    stage("radiance copy", () => {
      gl.bindBuffer(gl.PIXEL_UNPACK_BUFFER, radianceBuf);
      gl.activeTexture(gl.TEXTURE5);
      gl.bindTexture(gl.TEXTURE_2D, radTex.tex);
      const rows = Math.min(radTex.height, Math.max(1, Math.ceil(count / radTex.width)));
      gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, radTex.width, rows, gl.RGBA, gl.FLOAT, 0);
      gl.bindBuffer(gl.PIXEL_UNPACK_BUFFER, null);
    });
  }

  // A large mesh relit while the camera is still: the per-vertex pass costs the same for every
  // vertex whether seen or not (software WebGL spends most of it per vertex, not on the sum), and a
  // large mesh has many times more vertices than the canvas shows.  So the hit buffer is read back
  // once per camera (and target), the vertices its pixels name are listed (list[j] = vertex), the
  // pass runs over those only, writing vertex list[j] at j, and the resolve reads a copy of the hit
  // buffer's faces renumbered to j — the same sum for each pixel, at the subset's cost.  For the
  // attribute and compressed paths (their per-vertex data is gathered into a second buffer); the
  // texture path, glossy modes, texture bakes and the visibility maps index by vertex and keep the
  // whole pass, as does a mesh below SUBSET_MIN_VERTICES (the read-back costs more than it saves).
  const subsetScratch = new Int32Array(nv).fill(-1);
  function compactFor(ht, w, h) {
    if (ht.compact && ht.compact.key === ht.key && ht.compact.mode === st.mode) return ht.compact;
    const px = new Uint32Array(w * h * 4);
    gl.bindFramebuffer(gl.FRAMEBUFFER, ht.fbo);
    gl.readBuffer(gl.COLOR_ATTACHMENT0);
    gl.readPixels(0, 0, w, h, gl.RGBA_INTEGER, gl.UNSIGNED_INT, px);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    const list = [];
    for (let i = 0; i < px.length; i += 4) {
      if (px[i + 3] !== 1) continue;
      for (let k = 0; k < 3; ++k) {
        const v = px[i + k];
        let j = subsetScratch[v];
        if (j < 0) { j = list.length; subsetScratch[v] = j; list.push(v); }
        px[i + k] = j;
      }
    }
    for (const v of list) subsetScratch[v] = -1;
    const ids = Uint32Array.from(list);
    if (ht.compact) {  // each target keeps its own subset (both may be current: a dragged light's and the exact)
      gl.deleteTexture(ht.compact.face);
      gl.deleteVertexArray(ht.compact.vao);
      gl.deleteBuffer(ht.compact.buf);
    }
    const face = floatTexture(gl, 3, gl.RGBA32UI, gl.RGBA_INTEGER, w, h, px, gl.UNSIGNED_INT);
    ht.compact = { key: ht.key, mode: st.mode, n: ids.length, face, ...modes[st.mode].setSubset(ids) };
    return ht.compact;
  }

  function resize() {
    let w, h;
    if (st.fixedSize) {
      [w, h] = st.fixedSize;
      canvas.style.width = `${w}px`;
      canvas.style.height = `${h}px`;
    } else {
      canvas.style.width = "";
      canvas.style.height = "";
      const dpr = window.devicePixelRatio || 1;
      w = Math.max(1, Math.round(canvas.clientWidth * dpr));
      h = Math.max(1, Math.round(canvas.clientHeight * dpr));
    }
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  }

  function draw() {
    const t0 = performance.now();
    resize();
    if (st.lightDirty) stage("light (JS)", updateLight);
    const w = canvas.width, h = canvas.height;
    const { vp, f, r, u, t } = viewProj(st.cam, scene.bounds, w, h);
    const scaleExp = Math.pow(2, st.exposure);
    const tm = TONEMAP_IDS[st.tonemap];
    // While the camera moves, frames are drawn forward (at half resolution and with the coarse
    // proxy, st.lod and st.lodMesh); while the light is dragged (camera still), from a half-resolution
    // hit buffer (st.lodLight), the per-pixel resolve being most of such a frame.  A glossy mode,
    // while either moves, is drawn forward with the per-vertex lobe (st.lodMesh) or else from the
    // half-resolution hit buffer (st.lod alone): the lobe per pixel at a quarter of the pixels.  The
    // exact frame follows 150 ms after the last move.
    const now = performance.now();
    const camMoving = st.forcePath === null && now < st.movingUntil;
    const lightMoving = st.forcePath === null && st.lodLight && now < st.lightMovingUntil;
    const gpass = glossy[st.mode];
    const textured = texturing !== null && modes[st.mode].textured === true;
    const gMoving = gpass !== null && (camMoving || lightMoving);
    const gVertex = gMoving && st.lodMesh;
    const gHalf = gMoving && st.lod && !gVertex;
    const dHalf = gpass === null && lightMoving && !camMoving;
    const ht = gHalf || dHalf ? hitHalf : hitFull;
    const hw = ht === hitHalf ? Math.ceil(w / 2) : w, hh = ht === hitHalf ? Math.ceil(h / 2) : h;
    ensureHitTarget(ht, hw, hh);
    const cull = cullNow();
    const camKey = `${Array.from(vp).join(",")}|${w}x${h}|${cull}`;
    const moved = camKey !== rs.camKey;
    rs.camKey = camKey;
    // deferred (passes 2 + 3) once the camera is still; forward while it moves
    // a glossy mode is deferred unless it moves: its lobe is evaluated per pixel from the hit buffer
    const path = gpass ? (gVertex ? "forward" : "deferred") : (st.forcePath === "coarse" ? "forward" : st.forcePath) ||
      (ht.key === camKey || !moved ? "deferred" : "forward");
    if (path === "deferred" && ht.key !== camKey) stage("hit buffer", () => {
      gl.bindFramebuffer(gl.FRAMEBUFFER, ht.fbo);
      gl.viewport(0, 0, hw, hh);
      gl.clearBufferuiv(gl.COLOR, 0, new Uint32Array(4));
      gl.clearBufferuiv(gl.COLOR, 1, new Uint32Array(4));
      gl.clearBufferfv(gl.DEPTH, 0, new Float32Array([1]));
      gl.enable(gl.DEPTH_TEST);
      gl.depthFunc(gl.LESS);
      gl.depthMask(true);
      if (cull) gl.enable(gl.CULL_FACE);
      gl.useProgram(hitProg.p);
      gl.uniformMatrix4fv(hitProg.u.uViewProj, false, vp);
      gl.bindVertexArray(vao);
      gl.drawArrays(gl.TRIANGLES, 0, nf * 3);
      gl.disable(gl.CULL_FACE);
      gl.disable(gl.DEPTH_TEST);
      gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      ht.key = camKey;
    });
    const m = modes[st.mode];
    const sub = path === "deferred" && m.setSubset && nv > subsetMinVertices && !gpass && !textured &&
      !(vismap !== null && vismap.isOn()) ? stage("subset", () => compactFor(ht, hw, hh)) : null;
    if (rs.radianceDirty || rs.layout !== sub) radiancePass(sub);
    if (path === "deferred") {  // the resolve and the glossy pass read the target drawn for this frame
      gl.activeTexture(gl.TEXTURE3);
      gl.bindTexture(gl.TEXTURE_2D, sub ? sub.face : ht.face);
      gl.activeTexture(gl.TEXTURE4);
      gl.bindTexture(gl.TEXTURE_2D, ht.uv);
    }
    // while the camera moves (mouse, wheel, spin): half resolution (st.lod) and/or the coarse proxy
    const moving = path === "forward" && (camMoving || (gVertex && lightMoving));
    const lod = path === "deferred" ? gHalf || dHalf : moving && st.lod;
    const coarse = (!gpass || gVertex) && proxy !== null && ((moving && st.lodMesh) || st.forcePath === "coarse");
    const rw = lod ? Math.ceil(w / 2) : w, rh = lod ? Math.ceil(h / 2) : h;
    rs.lastPath = path === "forward" ? `forward${coarse ? "-coarse" : ""}${lod ? "-half" : ""}` : `${path}${lod ? "-half" : ""}`;
    // M = R^T P (column-major for GL) for the background
    const R = rs.R;
    const M = new Float32Array(9);
    for (let i = 0; i < 3; ++i) {
      for (let j = 0; j < 3; ++j) {
        let s = 0;
        for (let k = 0; k < 3; ++k) s += R[k * 3 + i] * P[k * 3 + j];
        M[j * 3 + i] = s;
      }
    }
    if (lod) {
      ensureLodTarget(rw, rh);
      gl.bindFramebuffer(gl.FRAMEBUFFER, lodFbo);
    }
    gl.viewport(0, 0, rw, rh);
    function fullScreen(mode) {
      gl.useProgram(resolveProg.p);
      const U = resolveProg.u;
      gl.uniform1i(U.uMode, mode);
      gl.uniform1i(U.uHitFace, 3);
      gl.uniform1i(U.uHitUV, 4);
      gl.uniform1i(U.uRadiance, 5);
      gl.uniform1i(U.uRadShift, radShift);
      gl.uniform1i(U.uProbe, 2);
      gl.uniform1i(U.uBackground, st.background ? 1 : 0);
      gl.uniform3fv(U.uForward, f);
      gl.uniform3fv(U.uRight, r);
      gl.uniform3fv(U.uUp, u);
      gl.uniform1f(U.uTanHalf, t);
      gl.uniform2f(U.uSize, rw, rh);
      gl.uniformMatrix3fv(U.uM, false, M);
      gl.uniform1f(U.uScale, scaleExp);
      gl.uniform1i(U.uTonemap, tm);
      if (texturing) texturing.setUniforms(resolveProg, textured, true);
      gl.bindVertexArray(fullVao);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
    }
    if (path === "deferred" && gpass) {
      gl.disable(gl.DEPTH_TEST);
      stage("background", () => fullScreen(1));  // the background everywhere, then the mesh pixels over it
      stage("glossy lobe", () => gpass.draw({ f, r, u, t, size: [rw, rh], P, scale: scaleExp, tonemap: tm, radShift }));
      if (lod) {
        gl.bindFramebuffer(gl.READ_FRAMEBUFFER, lodFbo);
        gl.bindFramebuffer(gl.DRAW_FRAMEBUFFER, null);
        gl.blitFramebuffer(0, 0, rw, rh, 0, 0, w, h, gl.COLOR_BUFFER_BIT, gl.LINEAR);
        gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      }
    } else if (path === "deferred") {
      gl.disable(gl.DEPTH_TEST);
      stage("resolve", () => fullScreen(0));
      if (lod) {
        gl.bindFramebuffer(gl.READ_FRAMEBUFFER, lodFbo);
        gl.bindFramebuffer(gl.DRAW_FRAMEBUFFER, null);
        gl.blitFramebuffer(0, 0, rw, rh, 0, 0, w, h, gl.COLOR_BUFFER_BIT, gl.LINEAR);
        gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      }
    } else stage("forward", () => {
      if (gVertex) {
        stage("glossy vertex lobe", () => gpass.vertexPass({ eye: st.cam.eye, P, posBuf, diffuseBuf: radianceBuf,
                                                             outBuf: glossyBuf, feedback }));
        gl.viewport(0, 0, rw, rh);
      }
      gl.clearColor(0, 0, 0, 1);
      gl.clearDepth(1);
      gl.depthMask(true);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      gl.enable(gl.DEPTH_TEST);
      gl.depthFunc(gl.LESS);
      if (cull) gl.enable(gl.CULL_FACE);
      gl.useProgram(meshProg.p);
      gl.uniformMatrix4fv(meshProg.u.uViewProj, false, vp);
      gl.uniform1f(meshProg.u.uScale, scaleExp);
      gl.uniform1i(meshProg.u.uTonemap, tm);
      if (texturing) texturing.setUniforms(meshProg, textured, false);
      gl.bindVertexArray(gVertex ? (coarse ? glossyProxyVao : glossyMeshVao) : coarse ? proxyVao : meshVao);
      gl.drawElements(gl.TRIANGLES, coarse ? proxy.faces.length : nf * 3, gl.UNSIGNED_INT, 0);
      gl.disable(gl.CULL_FACE);
      if (st.background) {
        gl.depthFunc(gl.LEQUAL);
        gl.depthMask(false);
        fullScreen(1);
        gl.depthMask(true);
      }
      gl.disable(gl.DEPTH_TEST);
      if (lod) {
        gl.bindFramebuffer(gl.READ_FRAMEBUFFER, lodFbo);
        gl.bindFramebuffer(gl.DRAW_FRAMEBUFFER, null);
        gl.blitFramebuffer(0, 0, rw, rh, 0, 0, w, h, gl.COLOR_BUFFER_BIT, gl.LINEAR);
        gl.bindFramebuffer(gl.FRAMEBUFFER, null);
      }
    });
    gl.bindVertexArray(null);
    if (rs.prof !== null) syncGPU();
    const t1 = performance.now();
    if (rs.prof !== null) { rs.prof.frames += 1; rs.prof["draw total"] = (rs.prof["draw total"] || 0) + t1 - t0; }
    rs.frames += 1;
    rs.times.push(t1);
    rs.drawMs.push(t1 - t0);
    while (rs.times.length > 2 && t1 - rs.times[0] > 2000) { rs.times.shift(); rs.drawMs.shift(); }
    st.dirty = false;
    return cull;
  }

  const cullNow = () => cullBackFaces(st.cullSetting, st.cam, scene);

  function frameStats() {
    const n = rs.times.length;
    const span = n > 1 ? rs.times[n - 1] - rs.times[0] : 0;
    const fps = span > 0 ? (n - 1) / (span / 1000) : 0;
    const drawMs = n ? rs.drawMs.reduce((a, b) => a + b, 0) / n : 0;
    return { fps, ms: fps > 0 ? 1000 / fps : 0, frames: rs.frames, drawMs, window: n, now: performance.now() };
  }

  // pass 1's output, (v, 3) flat, brought up to date first
  function vertexRadiance() {
    if (st.lightDirty) updateLight();
    if (rs.radianceDirty || rs.layout !== null) radiancePass();
    const out = new Float32Array(nv * 4);
    gl.bindBuffer(gl.ARRAY_BUFFER, radianceBuf);
    gl.getBufferSubData(gl.ARRAY_BUFFER, 0, out);
    gl.bindBuffer(gl.ARRAY_BUFFER, null);
    return Array.from(out.filter((_, i) => i % 4 !== 3));
  }

  // a glossy mode's per-vertex diffuse + lobe as seen from the current eye (the radiance its
  // moving-camera frames interpolate), (v, 3) flat; null for another mode
  function glossyVertexRadiance() {
    const g = glossy[st.mode];
    if (!g) return null;
    if (st.lightDirty) updateLight();
    if (rs.radianceDirty || rs.layout !== null) radiancePass();
    g.vertexPass({ eye: st.cam.eye, P, posBuf, diffuseBuf: radianceBuf, outBuf: glossyBuf, feedback });
    const out = new Float32Array(nv * 4);
    gl.bindBuffer(gl.ARRAY_BUFFER, glossyBuf);
    gl.getBufferSubData(gl.ARRAY_BUFFER, 0, out);
    gl.bindBuffer(gl.ARRAY_BUFFER, null);
    return Array.from(out.filter((_, i) => i % 4 !== 3));
  }

  // the rotated SH-frame light D(R) L, (nl^2, 3) flat, brought up to date first
  function lightCoefficients() { if (st.lightDirty) updateLight(); return Array.from(rs.Rotated); }

  function glInfo() {
    const ext = gl.getExtension("WEBGL_debug_renderer_info");
    return { version: gl.getParameter(gl.VERSION), renderer: gl.getParameter(ext ? ext.UNMASKED_RENDERER_WEBGL : gl.RENDERER),
             maxTextureSize: maxTex };
  }

  // setProfile(true) starts a per-stage profile (each stage then waits for the GPU: slower frames),
  // false stops it; profile() is the mean ms a frame of each stage since it started
  function setProfile(on) { rs.prof = on ? { frames: 0 } : null; }
  function profile() {
    if (rs.prof === null) return null;
    const n = Math.max(rs.prof.frames, 1), out = { frames: rs.prof.frames };
    for (const [k, v] of Object.entries(rs.prof)) if (k !== "frames") out[k] = v / n;
    return out;
  }

  return {
    nv, nf, nl, modes, proxy, maxTex, vismap, setProfile, profile,
    draw,                           // one frame now; returns whether back faces were culled
    finish: () => gl.finish(),
    snapshot: () => canvas.toDataURL("image/png"),  // the last frame drawn (in the same task)
    cull: cullNow,
    lastPath: () => rs.lastPath,
    frameStats, vertexRadiance, glossyVertexRadiance, lightCoefficients, glInfo,
    radianceSubset: () => (rs.layout ? rs.layout.n : null),  // vertices the last pass relit, null: all
  };
}
