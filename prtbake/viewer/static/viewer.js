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
//  * rays that miss show the probe: L'(w) = L(R^T P w), bilinear in the lat-long image with the azimuth
//    wrapped and the rows clamped (prtbake.render.latlong_lookup), texel by texel with texelFetch;
//  * exposure 2^stops, the tone map (aces | reinhard | clip) and the sRGB curve of prtbake.image;
//  * a pinhole camera with a vertical field of view through pixel centres (prtbake.render.Camera).
// A documented hook, window.prtbakeView, drives it from tests (docs/viewer.md).

const TONEMAP_IDS = { aces: 0, reinhard: 1, clip: 2 };

// The end of both PRT vertex shaders: the radiance is the captured varying, nothing is rasterised.
const PRT_END = `  vRadiance = vec4(b, 0.0);
  gl_Position = vec4(0.0, 0.0, 0.0, 1.0);
  gl_PointSize = 1.0;
}`;

// Pass 1 (only when the light or the mode changes): B = T . L' per vertex, captured by transform
// feedback into a buffer (one shader run per vertex, not one per triangle corner).
const PRT_VS = `#version 300 es
precision highp float;
precision highp int;
precision highp sampler2D;
uniform sampler2D uTransfer;   // RGBA32F, per vertex: K texels (grey) or 3K (coloured, channel-major)
uniform sampler2D uLight;      // RGBA32F, K x 3: row ch holds channel ch's coefficients, 4 per texel
uniform int uTexWidth;
uniform int uK;                // texels per channel (ceil(c / 4))
uniform int uColoured;
out vec4 vRadiance;
vec4 transferTexel(int t) { return texelFetch(uTransfer, ivec2(t % uTexWidth, t / uTexWidth), 0); }
void main() {
  int per = uColoured == 1 ? 3 * uK : uK;
  int base = gl_VertexID * per;
  vec3 b = vec3(0.0);
  for (int k = 0; k < uK; ++k) {
    vec4 lr = texelFetch(uLight, ivec2(k, 0), 0);
    vec4 lg = texelFetch(uLight, ivec2(k, 1), 0);
    vec4 lb = texelFetch(uLight, ivec2(k, 2), 0);
    if (uColoured == 1) {
      b += vec3(dot(transferTexel(base + k), lr), dot(transferTexel(base + uK + k), lg),
                dot(transferTexel(base + 2 * uK + k), lb));
    } else {
      vec4 t = transferTexel(base + k);
      b += vec3(dot(t, lr), dot(t, lg), dot(t, lb));
    }
  }
${PRT_END}`;

const PRT_FS = `#version 300 es
precision highp float;
out vec4 outColor;
void main() { outColor = vec4(0.0); }`;

// Pass 1 with the transfer as vertex attributes (what SwiftShader fetches fastest), for transfers
// that fit the 16 attributes WebGL2 guarantees (grey up to 8 bands, coloured up to 4): the loop is
// unrolled, attribute aT<i> holding texel i of the vertex's row, the light a uniform array.
const MAX_ATTRIB_TEXELS = 16;
function prtAttribSource(K, coloured) {
  const per = coloured ? 3 * K : K;
  let decl = "", body = "";
  for (let i = 0; i < per; ++i) decl += `in vec4 aT${i};\n`;
  for (let k = 0; k < K; ++k) {
    body += coloured
      ? `  b += vec3(dot(aT${k}, uL[${k}]), dot(aT${K + k}, uL[${K + k}]), dot(aT${2 * K + k}, uL[${2 * K + k}]));\n`
      : `  b += vec3(dot(aT${k}, uL[${k}]), dot(aT${k}, uL[${K + k}]), dot(aT${k}, uL[${2 * K + k}]));\n`;
  }
  return `#version 300 es
precision highp float;
uniform vec4 uL[${3 * K}];   // uL[ch * K + k]: channel ch's coefficients 4k .. 4k+3
${decl}out vec4 vRadiance;
void main() {
  vec3 b = vec3(0.0);
${body}${PRT_END}`;
}

// Pass 2 (when the camera, the canvas size or the culling changes): which triangle each pixel
// sees, and where in it — the rasteriser's answer to prtbake.render's primary rays.  Triangles are
// drawn unindexed, 3 corners each carrying the triangle's vertex indices (a flat integer
// attribute); the corners' (u, v) = (0, 0), (1, 0), (0, 1) interpolate (perspective-correct) to
// the hit's barycentrics of corners 1 and 2, Embree's (u, v), stored bit for bit.
const HIT_VS = `#version 300 es
precision highp float;
precision highp int;
uniform mat4 uViewProj;
in vec3 aPos;
in uvec3 aFace;
out vec2 vUV;
flat out uvec3 vFace;
void main() {
  int corner = gl_VertexID % 3;
  vUV = vec2(corner == 1 ? 1.0 : 0.0, corner == 2 ? 1.0 : 0.0);
  vFace = aFace;
  gl_Position = uViewProj * vec4(aPos, 1.0);
}`;

const HIT_FS = `#version 300 es
precision highp float;
precision highp int;
in vec2 vUV;
flat in uvec3 vFace;
layout(location = 0) out uvec4 outFace;  // (v0, v1, v2, 1); cleared to 0: a miss
layout(location = 1) out uvec2 outUV;    // bits of (u, v)
void main() {
  outFace = uvec4(vFace, 1u);
  outUV = uvec2(floatBitsToUint(vUV.x), floatBitsToUint(vUV.y));
}`;

const DISPLAY_GLSL = `
uniform float uScale;          // 2^exposure
uniform int uTonemap;          // 0 aces, 1 reinhard, 2 clip
float srgb(float x) {
  x = clamp(x, 0.0, 1.0);
  return x <= 0.0031308 ? 12.92 * x : 1.055 * pow(x, 1.0 / 2.4) - 0.055;
}
vec3 display(vec3 radiance) {
  vec3 x = clamp(radiance * uScale, 0.0, 1e30);
  vec3 y;
  if (uTonemap == 0) {
    x = min(x, vec3(1e6));
    y = clamp(x * (2.51 * x + 0.03) / (x * (2.43 * x + 0.59) + 0.14), 0.0, 1.0);
  } else if (uTonemap == 1) {
    y = x / (1.0 + x);
  } else {
    y = min(x, vec3(1.0));
  }
  return vec3(srgb(y.r), srgb(y.g), srgb(y.b));
}`;

const MESH_FS = `#version 300 es
precision highp float;
precision highp int;
in vec3 vRadiance;
out vec4 outColor;
${DISPLAY_GLSL}
void main() { outColor = vec4(display(vRadiance), 1.0); }`;

// Pass 3 (every frame the camera is still): one full-screen triangle.  A pixel that hit triangle
// f at (u, v) shows (1 - u - v) B0 + u B1 + v B2 (prtbake.render.render); a miss shows the rotated
// probe.  While the camera moves, passes 2 + 3 would rasterise the triangles every frame anyway,
// so the page draws forward instead: the indexed mesh with the radiance as a vertex attribute
// (the same interpolation, by the varyings), then the background (uMode 1) where the depth is
// still at the far plane.  Both give the same pixels (tests/test_view_browser.py).
const FULL_VS = `#version 300 es
void main() {
  vec2 p = vec2(gl_VertexID == 1 ? 3.0 : -1.0, gl_VertexID == 2 ? 3.0 : -1.0);
  gl_Position = vec4(p, 1.0, 1.0);  // the far plane: forward, it is drawn (LEQUAL) where no mesh is
}`;

const MESH_VS = `#version 300 es
precision highp float;
uniform mat4 uViewProj;
in vec3 aPos;
in vec3 aRadiance;
out vec3 vRadiance;
void main() {
  vRadiance = aRadiance;
  gl_Position = uViewProj * vec4(aPos, 1.0);
}`;

const RESOLVE_FS = `#version 300 es
precision highp float;
precision highp int;
precision highp sampler2D;
precision highp usampler2D;
uniform usampler2D uHitFace;   // pass 2: (v0, v1, v2, hit)
uniform usampler2D uHitUV;     // pass 2: bits of (u, v)
uniform sampler2D uRadiance;   // RGBA32F: vertex i at (i mod 2^k, i >> k), the width 2^k (pass 1)
uniform int uRadShift;
uniform int uBackground;
uniform int uMode;             // 0: resolve the hit buffer; 1: background only (forward)
uniform vec3 uForward, uRight, uUp;
uniform float uTanHalf;
uniform vec2 uSize;            // canvas pixels (W, H)
uniform mat3 uM;               // R^T P: world direction -> SH-frame direction before the rotation
uniform sampler2D uProbe;      // RGB32F lat-long, texel row 0 = image row 0 (the top)
out vec4 outColor;
${DISPLAY_GLSL}
const float PI = 3.14159265358979323846;
vec3 px(int r, int c) { return texelFetch(uProbe, ivec2(c, r), 0).rgb; }
vec3 radianceOf(uint v) {
  int i = int(v);
  return texelFetch(uRadiance, ivec2(i & ((1 << uRadShift) - 1), i >> uRadShift), 0).rgb;
}
vec3 background() {
  // pixel centre (col + 1/2, row + 1/2), row 0 at the top, as prtbake.render.Camera.rays
  float x = (2.0 * gl_FragCoord.x / uSize.x - 1.0) * uTanHalf * (uSize.x / uSize.y);
  float y = (2.0 * gl_FragCoord.y / uSize.y - 1.0) * uTanHalf;
  vec3 d = normalize(uM * normalize(uForward + x * uRight + y * uUp));
  ivec2 sz = textureSize(uProbe, 0);
  int W = sz.x, H = sz.y;
  float theta = acos(clamp(d.z, -1.0, 1.0));
  float phi = atan(d.y, d.x);
  if (phi < 0.0) phi += 2.0 * PI;
  float r = theta * float(H) / PI - 0.5;
  float c = phi * float(W) / (2.0 * PI) - 0.5;
  r = clamp(r, 0.0, float(H - 1));
  int r0 = min(int(floor(r)), H - 1);
  int r1 = min(r0 + 1, H - 1);
  float fr = r - float(r0);
  float c0f = floor(c);
  float fc = c - c0f;
  int c0 = int(c0f);
  c0 = ((c0 % W) + W) % W;
  int c1 = (c0 + 1) % W;
  vec3 top = px(r0, c0) * (1.0 - fc) + px(r0, c1) * fc;
  vec3 bot = px(r1, c0) * (1.0 - fc) + px(r1, c1) * fc;
  return top * (1.0 - fr) + bot * fr;
}
void main() {
  ivec2 p = ivec2(gl_FragCoord.xy);
  uvec4 f = uMode == 0 ? texelFetch(uHitFace, p, 0) : uvec4(0u);
  vec3 b = vec3(0.0);
  if (f.w == 1u) {
    uvec2 uv = texelFetch(uHitUV, p, 0).xy;
    float u = uintBitsToFloat(uv.x), v = uintBitsToFloat(uv.y);
    b = (1.0 - u - v) * radianceOf(f.x) + u * radianceOf(f.y) + v * radianceOf(f.z);
  } else if (uBackground == 1) {
    b = background();
  }
  outColor = vec4(display(b), 1.0);
}`;

// ---------------------------------------------------------------------------------------------
// small vector helpers (double precision, plain arrays)
// ---------------------------------------------------------------------------------------------
const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
const scale = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const norm = (a) => Math.hypot(a[0], a[1], a[2]);
const unit = (a) => scale(a, 1 / norm(a));

// rotate v about unit axis k by angle a (radians), Rodrigues
function rotateAbout(v, k, a) {
  const c = Math.cos(a), s = Math.sin(a);
  return add(add(scale(v, c), scale(cross(k, v), s)), scale(k, dot(k, v) * (1 - c)));
}

function cameraBasis(cam) {
  const f = unit(sub(cam.target, cam.eye));
  const r = unit(cross(f, unit(cam.up)));
  const u = cross(r, f);
  return { f, r, u };
}

function checkVec3(v, name) {
  if (!Array.isArray(v) && !(ArrayBuffer.isView(v))) throw new TypeError(`${name} must be 3 numbers`);
  const a = Array.from(v, Number);
  if (a.length !== 3 || !a.every(Number.isFinite)) throw new TypeError(`${name} must be 3 finite numbers, got ${v}`);
  return a;
}

// ---------------------------------------------------------------------------------------------
// GL helpers
// ---------------------------------------------------------------------------------------------
function compile(gl, type, src) {
  const s = gl.createShader(type);
  gl.shaderSource(s, src);
  gl.compileShader(s);
  if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(`shader: ${gl.getShaderInfoLog(s)}`);
  return s;
}

function program(gl, vs, fs, varyings = null, attribs = []) {
  const p = gl.createProgram();
  gl.attachShader(p, compile(gl, gl.VERTEX_SHADER, vs));
  gl.attachShader(p, compile(gl, gl.FRAGMENT_SHADER, fs));
  if (varyings) gl.transformFeedbackVaryings(p, varyings, gl.INTERLEAVED_ATTRIBS);
  attribs.forEach((name, i) => gl.bindAttribLocation(p, i, name));
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(`link: ${gl.getProgramInfoLog(p)}`);
  const u = {};
  const n = gl.getProgramParameter(p, gl.ACTIVE_UNIFORMS);
  for (let i = 0; i < n; ++i) {
    const info = gl.getActiveUniform(p, i);
    u[info.name.replace(/\[0\]$/, "")] = gl.getUniformLocation(p, info.name);
  }
  return { p, u };
}

function floatTexture(gl, unitIndex, internal, format, width, height, data, type = gl.FLOAT) {
  const t = gl.createTexture();
  gl.activeTexture(gl.TEXTURE0 + unitIndex);
  gl.bindTexture(gl.TEXTURE_2D, t);
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
  gl.texImage2D(gl.TEXTURE_2D, 0, internal, width, height, 0, format, type, data);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, gl.CLAMP_TO_EDGE);
  gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, gl.CLAMP_TO_EDGE);
  return t;
}

async function fetchOk(url) {
  const r = await fetch(url, { cache: "no-store" });
  if (!r.ok) throw new Error(`GET ${url}: HTTP ${r.status}`);
  return r;
}
const fetchJSON = async (url) => (await fetchOk(url)).json();
const fetchBytes = async (url) => (await fetchOk(url)).arrayBuffer();

// ---------------------------------------------------------------------------------------------
// the coarse proxy drawn while the camera moves (level of detail)
// ---------------------------------------------------------------------------------------------
// Rasterising the triangles bounds the frame rate of a moving camera in software WebGL (SwiftShader:
// ~50-60 ms for the bunny's 69 k, whatever the shader), so frames drawn while the camera moves may
// use a proxy: vertex clustering (Rossignac & Borrel) on a g x g x g grid over the bounding box.
// The vertices in one cell merge into one representative, the one nearest the cell's mean, which
// is an original vertex: the proxy is an index buffer into the same vertex buffer, so its corners
// carry the exact per-vertex radiance of pass 1 (no extra PRT work when the light turns).  Faces
// are remapped; the ones that collapse (two corners in one cell) and repeats of the same three
// corners are dropped.  g is the largest grid (bisection) with at most LOD_TARGET_TRIANGLES faces;
// meshes of at most LOD_MIN_TRIANGLES faces get no proxy.
const LOD_TARGET_TRIANGLES = 12000;
const LOD_MIN_TRIANGLES = 2 * LOD_TARGET_TRIANGLES;
const LOD_MAX_GRID = 1024;

function clusterFaces(positions, indices, g) {
  const nv = positions.length / 3, nf = indices.length / 3;
  const lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
  for (let i = 0; i < nv; ++i) {
    for (let a = 0; a < 3; ++a) {
      const x = positions[3 * i + a];
      if (x < lo[a]) lo[a] = x;
      if (x > hi[a]) hi[a] = x;
    }
  }
  const ext = Math.max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) || 1;
  const s = g / ext;
  const cellOf = (i, a) => Math.min(g - 1, Math.floor((positions[3 * i + a] - lo[a]) * s));
  const cluster = new Int32Array(nv);
  const ids = new Map();
  for (let i = 0; i < nv; ++i) {
    const key = cellOf(i, 0) + g * (cellOf(i, 1) + g * cellOf(i, 2));
    let c = ids.get(key);
    if (c === undefined) { c = ids.size; ids.set(key, c); }
    cluster[i] = c;
  }
  const nc = ids.size;
  const mean = new Float64Array(nc * 3), count = new Float64Array(nc);
  for (let i = 0; i < nv; ++i) {
    const c = cluster[i];
    count[c] += 1;
    for (let a = 0; a < 3; ++a) mean[3 * c + a] += positions[3 * i + a];
  }
  for (let c = 0; c < nc; ++c) for (let a = 0; a < 3; ++a) mean[3 * c + a] /= count[c];
  const rep = new Int32Array(nc).fill(-1), best = new Float64Array(nc).fill(Infinity);
  for (let i = 0; i < nv; ++i) {
    const c = cluster[i];
    let d = 0;
    for (let a = 0; a < 3; ++a) d += (positions[3 * i + a] - mean[3 * c + a]) ** 2;
    if (d < best[c]) { best[c] = d; rep[c] = i; }
  }
  // a face is its three corners sorted; as one number while nv^3 stays below 2^53 (exact), else a string
  const exact = nv < 2 ** 17;
  const out = [], seen = new Set();
  for (let k = 0; k < nf; ++k) {
    const a = rep[cluster[indices[3 * k]]], b = rep[cluster[indices[3 * k + 1]]], c = rep[cluster[indices[3 * k + 2]]];
    if (a === b || b === c || a === c) continue;
    const x = Math.min(a, b, c), z = Math.max(a, b, c), y = a + b + c - x - z;
    const key = exact ? (x * nv + y) * nv + z : `${x},${y},${z}`;
    if (seen.has(key)) continue;
    seen.add(key);
    out.push(a, b, c);
  }
  return { faces: Uint32Array.from(out), clusters: nc };
}

// The proxy for a mesh of more than LOD_MIN_TRIANGLES faces (null otherwise): the largest grid
// whose clustering keeps at most LOD_TARGET_TRIANGLES faces.
function buildProxy(positions, indices) {
  const nf = indices.length / 3;
  if (nf <= LOD_MIN_TRIANGLES) return null;
  const t0 = performance.now();
  let lo = 1, hi = LOD_MAX_GRID, found = clusterFaces(positions, indices, 1), grid = 1;
  while (hi - lo > 1) {
    const mid = (lo + hi) >> 1;
    const p = clusterFaces(positions, indices, mid);
    if (p.faces.length / 3 <= LOD_TARGET_TRIANGLES) { lo = mid; found = p; grid = mid; } else { hi = mid; }
  }
  if (found.faces.length === 0) return null;
  return { faces: found.faces, triangles: found.faces.length / 3, clusters: found.clusters, grid,
           ms: performance.now() - t0 };
}

// ---------------------------------------------------------------------------------------------
// the viewer
// ---------------------------------------------------------------------------------------------
let resolveReady, rejectReady;
const ready = new Promise((res, rej) => { resolveReady = res; rejectReady = rej; });
window.prtbakeView = { ready };

function showError(err) {
  const box = document.getElementById("error");
  box.textContent = `prtbake view: ${err && err.message ? err.message : err}`;
  box.hidden = false;
}

async function main() {
  if (new Uint8Array(new Uint16Array([1]).buffer)[0] !== 1) throw new Error("this page needs a little-endian machine");
  const sh = await import("./shrot.js");
  const [scene, light, meshBuf, probeBuf] = await Promise.all([
    fetchJSON("api/scene.json"), fetchJSON("api/light.json"), fetchBytes("api/mesh.bin"), fetchBytes("api/probe.bin")]);
  const transferBufs = await Promise.all(scene.modes.map((m) => fetchBytes(m.url.replace(/^\//, ""))));

  const canvas = document.getElementById("view");
  const gl = canvas.getContext("webgl2", { antialias: false, alpha: false, depth: true, premultipliedAlpha: false,
                                           preserveDrawingBuffer: false, powerPreference: "high-performance" });
  if (!gl) throw new Error("WebGL2 is not available in this browser");
  canvas.addEventListener("webglcontextlost", (e) => {
    e.preventDefault();
    showError(new Error("the WebGL context was lost (the GPU was reset or ran out of memory): reload the page"));
  });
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
  const meshProg = program(gl, MESH_VS, MESH_FS, null, ["aPos", "aRadiance"]);
  const posBuf = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, posBuf);
  gl.bufferData(gl.ARRAY_BUFFER, positions, gl.STATIC_DRAW);
  function meshVertexArray(faces) {  // positions and the radiance as attributes, indexed by faces
    const a = gl.createVertexArray();
    gl.bindVertexArray(a);
    gl.bindBuffer(gl.ARRAY_BUFFER, posBuf);
    gl.enableVertexAttribArray(0);
    gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 0, 0);
    gl.bindBuffer(gl.ARRAY_BUFFER, radianceBuf);
    gl.enableVertexAttribArray(1);
    gl.vertexAttribPointer(1, 3, gl.FLOAT, false, 16, 0);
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
  // pass 2's target: the hit texture and a depth buffer, the canvas's size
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
  const hitFbo = gl.createFramebuffer();
  const hitDepth = gl.createRenderbuffer();
  let hitFace = null, hitUV = null, hitSize = [0, 0];
  function ensureHitTarget(w, h) {
    if (hitSize[0] === w && hitSize[1] === h) return;
    if (hitFace) { gl.deleteTexture(hitFace); gl.deleteTexture(hitUV); }
    hitFace = floatTexture(gl, 3, gl.RGBA32UI, gl.RGBA_INTEGER, w, h, null, gl.UNSIGNED_INT);
    hitUV = floatTexture(gl, 4, gl.RG32UI, gl.RG_INTEGER, w, h, null, gl.UNSIGNED_INT);
    gl.bindRenderbuffer(gl.RENDERBUFFER, hitDepth);
    gl.renderbufferStorage(gl.RENDERBUFFER, gl.DEPTH_COMPONENT24, w, h);
    gl.bindFramebuffer(gl.FRAMEBUFFER, hitFbo);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, hitFace, 0);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT1, gl.TEXTURE_2D, hitUV, 0);
    gl.drawBuffers([gl.COLOR_ATTACHMENT0, gl.COLOR_ATTACHMENT1]);
    gl.framebufferRenderbuffer(gl.FRAMEBUFFER, gl.DEPTH_ATTACHMENT, gl.RENDERBUFFER, hitDepth);
    const status = gl.checkFramebufferStatus(gl.FRAMEBUFFER);
    gl.bindFramebuffer(gl.FRAMEBUFFER, null);
    if (status !== gl.FRAMEBUFFER_COMPLETE) throw new Error(`the hit buffer is incomplete (status ${status})`);
    hitSize = [w, h];
    st.hitKey = null;
  }
  const prtProg = program(gl, PRT_VS, PRT_FS, ["vRadiance"]);
  const prtVao = gl.createVertexArray();  // no attributes: the vertex is gl_VertexID
  const feedback = gl.createTransformFeedback();
  const fullVao = gl.createVertexArray();
  const resolveProg = program(gl, FULL_VS, RESOLVE_FS);

  // -- transfers (one texture per mode) ---------------------------------------------------------
  const modes = scene.modes.map((m, i) => {
    const K = m.texels_per_channel;
    const per = (m.coloured ? 3 : 1) * K;
    const texels = nv * per;
    const data = new Float32Array(transferBufs[i]);
    if (data.length !== texels * 4) throw new Error(`transfer ${m.name}: ${data.length} floats, expected ${texels * 4}`);
    const width = Math.min(maxTex, Math.max(1, texels));
    const height = Math.ceil(texels / width);
    if (height > maxTex) throw new Error(`transfer ${m.name}: ${texels} texels do not fit a ${maxTex}² texture`);
    const mode = { ...m, K, per, width };
    const forceTexture = new URL(window.location.href).searchParams.get("transfer") === "texture";
    if (!forceTexture && per <= Math.min(MAX_ATTRIB_TEXELS, gl.getParameter(gl.MAX_VERTEX_ATTRIBS))) {
      // vertex attributes: one buffer, per texels (vec4) a vertex, interleaved
      const names = Array.from({ length: per }, (_, j) => `aT${j}`);
      mode.prog = program(gl, prtAttribSource(K, m.coloured), PRT_FS, ["vRadiance"], names);
      mode.vao = gl.createVertexArray();
      gl.bindVertexArray(mode.vao);
      const buf = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, buf);
      gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
      for (let j = 0; j < per; ++j) {
        gl.enableVertexAttribArray(j);
        gl.vertexAttribPointer(j, 4, gl.FLOAT, false, per * 16, j * 16);
      }
      gl.bindVertexArray(null);
      gl.bindBuffer(gl.ARRAY_BUFFER, null);
      mode.path = "attributes";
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

  // -- state ------------------------------------------------------------------------------------
  const cam0 = { eye: scene.camera.eye.slice(), target: scene.camera.target.slice(), up: scene.camera.up.slice(),
                 fov: scene.camera.fov };
  const st = {
    rot: scene.rotation.slice(), exposure: scene.exposure, tonemap: scene.tonemap, mode: 0, background: true,
    cam: { ...cam0, eye: cam0.eye.slice(), target: cam0.target.slice(), up: cam0.up.slice() },
    fixedSize: null, continuous: false, cullSetting: null, forcePath: null, lastPath: null, lod: true, lodMesh: true,
    movingUntil: 0, spin: false, lightDirty: true, dirty: true,
    frames: 0, times: [], drawMs: [], Rotated: null,
  };
  const url = new URL(window.location.href);
  const sizeParam = url.searchParams.get("size");
  if (sizeParam && /^\d+x\d+$/.test(sizeParam)) st.fixedSize = sizeParam.split("x").map(Number);

  function updateLight() {
    const R = sh.rotationMatrix(st.rot[0], st.rot[1], st.rot[2]);
    const D = sh.shRotation(R, nl);
    const Lr = sh.rotateCoeffs(D, L, nl);
    st.Rotated = Lr;
    st.R = Array.from(R);
    const m = modes[st.mode];
    const cUse = Math.min(m.n_bands, nl) ** 2;  // the double product's common bands
    const stride = m.path === "attributes" ? m.K : Kmax;
    const data = new Float32Array(stride * 12);
    for (let ch = 0; ch < 3; ++ch) {
      for (let i = 0; i < cUse; ++i) data[(ch * stride) * 4 + i] = Lr[i * 3 + ch];
    }
    if (m.path === "attributes") {
      st.lightUniform = data;
    } else {
      gl.activeTexture(gl.TEXTURE1);
      gl.bindTexture(gl.TEXTURE_2D, lightTex);
      gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, Kmax, 3, gl.RGBA, gl.FLOAT, data);
    }
    st.lightDirty = false;
    st.radianceDirty = true;
  }

  function radiancePass() {
    const m = modes[st.mode];
    gl.useProgram(m.prog.p);
    if (m.path === "attributes") {
      gl.uniform4fv(m.prog.u.uL, st.lightUniform);
    } else {
      gl.activeTexture(gl.TEXTURE0);
      gl.bindTexture(gl.TEXTURE_2D, m.tex);
      gl.uniform1i(m.prog.u.uTransfer, 0);
      gl.uniform1i(m.prog.u.uLight, 1);
      gl.uniform1i(m.prog.u.uTexWidth, m.width);
      gl.uniform1i(m.prog.u.uK, m.K);
      gl.uniform1i(m.prog.u.uColoured, m.coloured ? 1 : 0);
    }
    gl.bindVertexArray(m.vao);
    gl.enable(gl.RASTERIZER_DISCARD);
    gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, feedback);
    gl.bindBufferBase(gl.TRANSFORM_FEEDBACK_BUFFER, 0, radianceBuf);
    gl.beginTransformFeedback(gl.POINTS);
    gl.drawArrays(gl.POINTS, 0, nv);
    gl.endTransformFeedback();
    gl.bindBufferBase(gl.TRANSFORM_FEEDBACK_BUFFER, 0, null);
    gl.bindTransformFeedback(gl.TRANSFORM_FEEDBACK, null);
    gl.disable(gl.RASTERIZER_DISCARD);
    gl.bindVertexArray(null);
    gl.bindBuffer(gl.PIXEL_UNPACK_BUFFER, radianceBuf);
    gl.activeTexture(gl.TEXTURE5);
    gl.bindTexture(gl.TEXTURE_2D, radTex.tex);
    gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, radTex.width, radTex.height, gl.RGBA, gl.FLOAT, 0);
    gl.bindBuffer(gl.PIXEL_UNPACK_BUFFER, null);
    st.radianceDirty = false;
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

  function viewProj(w, h) {
    const { f, r, u } = cameraBasis(st.cam);
    const t = Math.tan((st.cam.fov * Math.PI) / 360);
    const a = w / h;
    const e = st.cam.eye;
    const dist = norm(sub(scene.bounds.centre, e));
    const rad = scene.bounds.radius;
    const far = (dist + rad) * 1.02 + 1e-9;
    const near = Math.max((dist - rad) * 0.98, far * 1e-5);
    // view rows (r, u, -f) and a standard GL perspective with the vertical fov
    const V = [[...r, -dot(r, e)], [...u, -dot(u, e)], [...scale(f, -1), dot(f, e)], [0, 0, 0, 1]];
    const Pm = [[1 / (t * a), 0, 0, 0], [0, 1 / t, 0, 0],
                [0, 0, -(far + near) / (far - near), (-2 * far * near) / (far - near)], [0, 0, -1, 0]];
    const out = new Float32Array(16);
    for (let i = 0; i < 4; ++i) {
      for (let j = 0; j < 4; ++j) {
        let s = 0;
        for (let k = 0; k < 4; ++k) s += Pm[i][k] * V[k][j];
        out[j * 4 + i] = s;  // column-major
      }
    }
    return { vp: out, f, r, u, t };
  }

  function draw() {
    const t0 = performance.now();
    resize();
    if (st.lightDirty) updateLight();
    if (st.radianceDirty) radiancePass();
    const w = canvas.width, h = canvas.height;
    const { vp, f, r, u, t } = viewProj(w, h);
    const scaleExp = Math.pow(2, st.exposure);
    const tm = TONEMAP_IDS[st.tonemap];
    ensureHitTarget(w, h);
    const cull = cullNow();
    if (cullBox.checked !== cull) cullBox.checked = cull;
    const camKey = `${Array.from(vp).join(",")}|${w}x${h}|${cull}`;
    const moved = camKey !== st.camKey;
    st.camKey = camKey;
    // deferred (passes 2 + 3) once the camera is still; forward while it moves
    const path = (st.forcePath === "coarse" ? "forward" : st.forcePath) ||
      (st.hitKey === camKey || !moved ? "deferred" : "forward");
    if (path === "deferred" && st.hitKey !== camKey) {
      gl.bindFramebuffer(gl.FRAMEBUFFER, hitFbo);
      gl.viewport(0, 0, w, h);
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
      st.hitKey = camKey;
    }
    // while the camera moves (mouse, wheel, spin): half resolution (st.lod) and/or the coarse proxy
    const moving = path === "forward" && st.forcePath === null && performance.now() < st.movingUntil;
    const lod = moving && st.lod;
    const coarse = proxy !== null && ((moving && st.lodMesh) || st.forcePath === "coarse");
    const rw = lod ? Math.ceil(w / 2) : w, rh = lod ? Math.ceil(h / 2) : h;
    st.lastPath = path === "forward" ? `forward${coarse ? "-coarse" : ""}${lod ? "-half" : ""}` : path;
    // M = R^T P (column-major for GL) for the background
    const R = st.R;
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
      gl.bindVertexArray(fullVao);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
    }
    if (path === "deferred") {
      gl.disable(gl.DEPTH_TEST);
      fullScreen(0);
    } else {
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
      gl.bindVertexArray(coarse ? proxyVao : meshVao);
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
    }
    gl.bindVertexArray(null);
    const t1 = performance.now();
    st.frames += 1;
    st.times.push(t1);
    st.drawMs.push(t1 - t0);
    while (st.times.length > 2 && t1 - st.times[0] > 2000) { st.times.shift(); st.drawMs.shift(); }
    st.dirty = false;
  }

  // Back faces of a closed, outward-wound mesh are never visible from outside it: culling them
  // (about a fifth of the frame in SwiftShader) changes nothing there.  Auto: on for a closed mesh
  // while the eye is outside its bounding box; setCull(true|false) overrides (an open mesh then
  // shows the background through its holes instead of its inside).
  function cullNow() {
    if (st.cullSetting !== null) return st.cullSetting;
    if (!scene.closed) return false;
    const e = st.cam.eye, lo = scene.bounds.lo, hi = scene.bounds.hi;
    const pad = 1e-6 * scene.bounds.radius;
    const inside = [0, 1, 2].every((i) => e[i] >= lo[i] - pad && e[i] <= hi[i] + pad);
    return !inside;
  }

  function frameStats() {
    const n = st.times.length;
    const span = n > 1 ? st.times[n - 1] - st.times[0] : 0;
    const fps = span > 0 ? (n - 1) / (span / 1000) : 0;
    const drawMs = n ? st.drawMs.reduce((a, b) => a + b, 0) / n : 0;
    return { fps, ms: fps > 0 ? 1000 / fps : 0, frames: st.frames, drawMs, window: n, now: performance.now() };
  }

  // -- UI ---------------------------------------------------------------------------------------
  const $ = (id) => document.getElementById(id);
  const expo = $("exposure"), expoOut = $("exposure-value"), modeSel = $("mode"), tmSel = $("tonemap");
  const rotOut = $("rotation"), statsOut = $("stats"), cullBox = $("cull");
  for (const [i, m] of modes.entries()) modeSel.add(new Option(`${m.name} (${m.n_bands} bands)`, String(i)));
  $("mode-row").hidden = modes.length < 2;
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
    const s = frameStats();
    const m = modes[st.mode];
    statsOut.textContent = `${m.name}: ${m.n_bands} bands (light ${nl})` +
      `${m.coloured ? ", coloured" : ""}\n${nv} vertices, ${nf} triangles\n` +
      `${proxy ? `moving: ${proxy.triangles} triangles\n` : ""}` +
      `${s.ms.toFixed(1)} ms/frame  ${s.fps.toFixed(1)} fps`;
  }
  const invalidate = (lightToo = false) => { st.dirty = true; if (lightToo) st.lightDirty = true; schedule(); };

  expo.addEventListener("input", () => { api.setExposure(Number(expo.value)); });
  tmSel.addEventListener("change", () => { api.setTonemap(tmSel.value); });
  modeSel.addEventListener("change", () => { st.mode = Number(modeSel.value); invalidate(true); syncUI(); });
  $("background").addEventListener("change", (e) => { api.setBackground(e.target.checked); });
  cullBox.addEventListener("change", (e) => { api.setCull(e.target.checked); });
  $("lod").addEventListener("change", (e) => { api.setLod({ half: e.target.checked }); });
  $("lod-mesh").addEventListener("change", (e) => { api.setLod({ mesh: e.target.checked }); });
  $("lod-mesh-row").hidden = proxy === null;
  if (proxy) $("lod-mesh-row").title = `${proxy.triangles} of ${nf} triangles (vertex clustering, a ${proxy.grid}³ grid); the exact mesh follows as soon as the camera stops`;
  $("spin").addEventListener("change", (e) => { api.setSpin(e.target.checked); });
  $("reset").addEventListener("click", () => {
    st.cam = { eye: cam0.eye.slice(), target: cam0.target.slice(), up: cam0.up.slice(), fov: cam0.fov };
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
      orbit(-dx * 0.5, -dy * 0.5);
    } else {
      st.rot[0] += dx * 0.5;
      st.rot[1] += dy * 0.5;
      invalidate(true); syncUI();
    }
  });
  const endDrag = () => { drag = null; canvas.classList.remove("dragging"); };
  canvas.addEventListener("pointerup", endDrag);
  canvas.addEventListener("pointercancel", endDrag);
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    const off = sub(st.cam.eye, st.cam.target);
    const d = norm(off);
    const nd = Math.min(Math.max(d * Math.exp(e.deltaY * 0.0015), scene.bounds.radius * 0.05),
                        scene.bounds.radius * 200);
    st.cam.eye = add(st.cam.target, scale(off, nd / d));
    cameraMoving();
    invalidate();
  }, { passive: false });

  function orbit(yawDeg, pitchDeg) {
    const up = unit(st.cam.up);
    let off = sub(st.cam.eye, st.cam.target);
    off = rotateAbout(off, up, (yawDeg * Math.PI) / 180);
    const right = unit(cross(unit(scale(off, -1)), up));
    const next = rotateAbout(off, right, (pitchDeg * Math.PI) / 180);
    if (Math.abs(dot(unit(next), up)) < 0.995) off = next;  // stop short of the poles
    st.cam.eye = add(st.cam.target, off);
    cameraMoving();
    invalidate();
  }

  // While the camera moves (orbit, dolly, camera spin) the forward frames may be drawn at half the
  // resolution and scaled up (st.lod, the panel's box) and with the coarse proxy instead of the
  // mesh (st.lodMesh, large meshes only); 150 ms after the last move one exact frame at full
  // resolution follows.  Frames set through the hook (setCamera) are always exact.
  let settleTimer = null;
  function cameraMoving() {
    st.movingUntil = performance.now() + 150;
    clearTimeout(settleTimer);
    settleTimer = setTimeout(() => invalidate(), 160);
  }

  // -- frame loop -------------------------------------------------------------------------------
  let scheduled = false;
  function schedule() { if (!scheduled) { scheduled = true; requestAnimationFrame(frame); } }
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
        syncUI();
      }
    }
    if (st.dirty || st.lightDirty || st.continuous || st.spin) draw();
    if (st.continuous || st.spin) schedule();
  }
  setInterval(updateStats, 500);
  window.addEventListener("resize", () => invalidate());

  // -- the documented hook ----------------------------------------------------------------------
  const api = {
    ready,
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
    setCamera({ eye = st.cam.eye, target = st.cam.target, up = st.cam.up, fov = st.cam.fov } = {}) {
      const c = { eye: checkVec3(eye, "eye"), target: checkVec3(target, "target"), up: checkVec3(up, "up"), fov: Number(fov) };
      if (!(c.fov > 0 && c.fov < 179)) throw new RangeError(`fov must be in (0, 179) degrees, got ${fov}`);
      const f = sub(c.target, c.eye);
      if (norm(f) === 0) throw new RangeError("camera eye and target must differ");
      if (norm(cross(unit(f), unit(c.up))) < 1e-9) throw new RangeError("camera up must not be parallel to the view");
      st.cam = c; invalidate();
    },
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
    renderPath: () => st.lastPath,
    // true / false: both levels of detail of a moving camera; {half, mesh}: either one
    setLod(on) {
      if (on !== null && typeof on === "object") {
        if ("half" in on) st.lod = Boolean(on.half);
        if ("mesh" in on) st.lodMesh = Boolean(on.mesh);
      } else {
        st.lod = st.lodMesh = Boolean(on);
      }
      syncUI(); invalidate();
    },
    getLod: () => ({ half: st.lod, mesh: st.lodMesh,
                     proxy: proxy && { triangles: proxy.triangles, clusters: proxy.clusters, grid: proxy.grid, ms: proxy.ms } }),
    proxyFaces: () => (proxy ? Array.from(proxy.faces) : null),
    setBackground(on) { st.background = Boolean(on); invalidate(); syncUI(); },
    setCull(on) { st.cullSetting = on === null || on === undefined ? null : Boolean(on); invalidate(); syncUI(); },
    getCull: () => cullNow(),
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
    vertexRadiance() {
      if (st.lightDirty) updateLight();
      if (st.radianceDirty) radiancePass();
      const out = new Float32Array(nv * 4);
      gl.bindBuffer(gl.ARRAY_BUFFER, radianceBuf);
      gl.getBufferSubData(gl.ARRAY_BUFFER, 0, out);
      gl.bindBuffer(gl.ARRAY_BUFFER, null);
      return Array.from(out.filter((_, i) => i % 4 !== 3));
    },
    frameStats,
    render() { draw(); gl.finish(); return frameStats(); },
    snapshot() { draw(); return canvas.toDataURL("image/png"); },
    lightCoefficients() { if (st.lightDirty) updateLight(); return Array.from(st.Rotated); },
    glInfo() {
      const ext = gl.getExtension("WEBGL_debug_renderer_info");
      return { version: gl.getParameter(gl.VERSION), renderer: gl.getParameter(ext ? ext.UNMASKED_RENDERER_WEBGL : gl.RENDERER),
               maxTextureSize: maxTex };
    },
    shRotation: sh.shRotation,
    rotationMatrix: sh.rotationMatrix,
    rotateCoeffs: sh.rotateCoeffs,
  };
  Object.assign(window.prtbakeView, api);
  syncUI();
  draw();
  gl.finish();
  updateStats();
  resolveReady(frameStats());
}

main().catch((err) => { showError(err); rejectReady(err); });
