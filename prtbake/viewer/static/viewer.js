// prtbake viewer: per-vertex PRT relighting on the GPU (WebGL2), the probe as background.
//
// What the page computes is what `prtbake render` computes (prtbake/render.py, prtbake/image.py):
//  * exit radiance per vertex B = T . L' in the vertex shader (T fetched from a float texture by
//    gl_VertexID, grey (v, c) or coloured (v, 3, c); L' = D(R) L the rotated SH-frame light, D from
//    shrot.js, the port of prtbake.rotation), interpolated across each triangle by the (perspective-
//    correct) varyings = the ray hit's barycentrics;
//  * rays that miss show the probe: L'(w) = L(R^T P w), bilinear in the lat-long image with the azimuth
//    wrapped and the rows clamped (prtbake.render.latlong_lookup), texel by texel with texelFetch;
//  * exposure 2^stops, the tone map (aces | reinhard | clip) and the sRGB curve of prtbake.image;
//  * a pinhole camera with a vertical field of view through pixel centres (prtbake.render.Camera).
// A documented hook, window.prtbakeView, drives it from tests (docs/viewer.md).

const TONEMAP_IDS = { aces: 0, reinhard: 1, clip: 2 };

// The end of both PRT vertex shaders: the radiance is the captured varying, nothing is rasterised.
const PRT_END = `  vRadiance = b;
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
out vec3 vRadiance;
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
${decl}out vec3 vRadiance;
void main() {
  vec3 b = vec3(0.0);
${body}${PRT_END}`;
}

// Pass 2 (every frame): the mesh with the per-vertex radiance as an attribute, interpolated.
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

const BG_VS = `#version 300 es
void main() {
  vec2 p = vec2(gl_VertexID == 1 ? 3.0 : -1.0, gl_VertexID == 2 ? 3.0 : -1.0);
  gl_Position = vec4(p, 1.0, 1.0);  // at the far plane: drawn (LEQUAL) only where no mesh is
}`;

const BG_FS = `#version 300 es
precision highp float;
precision highp int;
precision highp sampler2D;
uniform vec3 uForward, uRight, uUp;
uniform float uTanHalf;
uniform vec2 uSize;            // canvas pixels (W, H)
uniform mat3 uM;               // R^T P: world direction -> SH-frame direction before the rotation
uniform sampler2D uProbe;      // RGB32F lat-long, texel row 0 = image row 0 (the top)
out vec4 outColor;
${DISPLAY_GLSL}
const float PI = 3.14159265358979323846;
vec3 px(int r, int c) { return texelFetch(uProbe, ivec2(c, r), 0).rgb; }
void main() {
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
  outColor = vec4(display(top * (1.0 - fr) + bot * fr), 1.0);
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

function floatTexture(gl, unitIndex, internal, format, width, height, data) {
  const t = gl.createTexture();
  gl.activeTexture(gl.TEXTURE0 + unitIndex);
  gl.bindTexture(gl.TEXTURE_2D, t);
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
  gl.texImage2D(gl.TEXTURE_2D, 0, internal, width, height, 0, format, gl.FLOAT, data);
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
  const maxTex = gl.getParameter(gl.MAX_TEXTURE_SIZE);

  // -- geometry --------------------------------------------------------------------------------
  const nv = scene.n_vertices, nf = scene.n_faces;
  if (meshBuf.byteLength !== nv * 12 + nf * 12) throw new Error(`mesh.bin has ${meshBuf.byteLength} bytes, expected ${nv * 12 + nf * 12}`);
  const positions = new Float32Array(meshBuf, 0, nv * 3);
  const indices = new Uint32Array(meshBuf, nv * 12, nf * 3);
  const vao = gl.createVertexArray();
  gl.bindVertexArray(vao);
  const vbo = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, vbo);
  gl.bufferData(gl.ARRAY_BUFFER, positions, gl.STATIC_DRAW);
  const ibo = gl.createBuffer();
  gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, ibo);
  gl.bufferData(gl.ELEMENT_ARRAY_BUFFER, indices, gl.STATIC_DRAW);
  const meshProg = program(gl, MESH_VS, MESH_FS);
  const aPos = gl.getAttribLocation(meshProg.p, "aPos");
  gl.enableVertexAttribArray(aPos);
  gl.vertexAttribPointer(aPos, 3, gl.FLOAT, false, 0, 0);
  const radianceBuf = gl.createBuffer();  // (v, 3) float32, written by the PRT pass
  gl.bindBuffer(gl.ARRAY_BUFFER, radianceBuf);
  gl.bufferData(gl.ARRAY_BUFFER, nv * 12, gl.DYNAMIC_COPY);
  const aRad = gl.getAttribLocation(meshProg.p, "aRadiance");
  gl.enableVertexAttribArray(aRad);
  gl.vertexAttribPointer(aRad, 3, gl.FLOAT, false, 0, 0);
  gl.bindVertexArray(null);
  gl.bindBuffer(gl.ARRAY_BUFFER, null);
  const prtProg = program(gl, PRT_VS, PRT_FS, ["vRadiance"]);
  const prtVao = gl.createVertexArray();  // no attributes: the vertex is gl_VertexID
  const feedback = gl.createTransformFeedback();
  const bgVao = gl.createVertexArray();
  const bgProg = program(gl, BG_VS, BG_FS);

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
    fixedSize: null, continuous: false, cullSetting: null, spin: false, lightDirty: true, dirty: true,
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
    gl.viewport(0, 0, w, h);
    gl.clearColor(0, 0, 0, 1);
    gl.clearDepth(1);
    gl.disable(gl.CULL_FACE);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    const scaleExp = Math.pow(2, st.exposure);
    const tm = TONEMAP_IDS[st.tonemap];
    // background: M = R^T P (column-major for GL)
    const R = st.R;
    const M = new Float32Array(9);
    for (let i = 0; i < 3; ++i) {
      for (let j = 0; j < 3; ++j) {
        let s = 0;
        for (let k = 0; k < 3; ++k) s += R[k * 3 + i] * P[k * 3 + j];
        M[j * 3 + i] = s;
      }
    }
    // the mesh: depth-tested, radiance from the PRT pass
    gl.enable(gl.DEPTH_TEST);
    gl.depthFunc(gl.LESS);
    gl.depthMask(true);
    gl.useProgram(meshProg.p);
    gl.uniformMatrix4fv(meshProg.u.uViewProj, false, vp);
    gl.uniform1f(meshProg.u.uScale, scaleExp);
    gl.uniform1i(meshProg.u.uTonemap, tm);
    gl.bindVertexArray(vao);
    const cull = cullNow();
    if (cull) gl.enable(gl.CULL_FACE);
    if (cullBox.checked !== cull) cullBox.checked = cull;
    gl.drawElements(gl.TRIANGLES, nf * 3, gl.UNSIGNED_INT, 0);
    gl.disable(gl.CULL_FACE);
    // the background where the mesh left the depth at the far plane (else the clear's black)
    if (st.background) {
      gl.depthFunc(gl.LEQUAL);
      gl.depthMask(false);
      gl.useProgram(bgProg.p);
      gl.uniform3fv(bgProg.u.uForward, f);
      gl.uniform3fv(bgProg.u.uRight, r);
      gl.uniform3fv(bgProg.u.uUp, u);
      gl.uniform1f(bgProg.u.uTanHalf, t);
      gl.uniform2f(bgProg.u.uSize, w, h);
      gl.uniformMatrix3fv(bgProg.u.uM, false, M);
      gl.uniform1i(bgProg.u.uProbe, 2);
      gl.uniform1f(bgProg.u.uScale, scaleExp);
      gl.uniform1i(bgProg.u.uTonemap, tm);
      gl.bindVertexArray(bgVao);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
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
    $("spin").checked = st.spin;
    rotOut.textContent = `light yaw ${st.rot[0].toFixed(1)}°  pitch ${st.rot[1].toFixed(1)}°  roll ${st.rot[2].toFixed(1)}°`;
  }
  function updateStats() {
    const s = frameStats();
    const m = modes[st.mode];
    statsOut.textContent = `${m.name}: ${m.n_bands} bands (light ${nl})` +
      `${m.coloured ? ", coloured" : ""}\n${nv} vertices, ${nf} triangles\n` +
      `${s.ms.toFixed(1)} ms/frame  ${s.fps.toFixed(1)} fps`;
  }
  const invalidate = (lightToo = false) => { st.dirty = true; if (lightToo) st.lightDirty = true; schedule(); };

  expo.addEventListener("input", () => { api.setExposure(Number(expo.value)); });
  tmSel.addEventListener("change", () => { api.setTonemap(tmSel.value); });
  modeSel.addEventListener("change", () => { st.mode = Number(modeSel.value); invalidate(true); syncUI(); });
  $("background").addEventListener("change", (e) => { api.setBackground(e.target.checked); });
  cullBox.addEventListener("change", (e) => { api.setCull(e.target.checked); });
  $("spin").addEventListener("change", (e) => { st.spin = e.target.checked; st.lastSpin = null; schedule(); });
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
    invalidate();
  }

  // -- frame loop -------------------------------------------------------------------------------
  let scheduled = false;
  function schedule() { if (!scheduled) { scheduled = true; requestAnimationFrame(frame); } }
  function frame(now) {
    scheduled = false;
    if (st.spin) {
      if (st.lastSpin != null) { st.rot[0] = (st.rot[0] + ((now - st.lastSpin) / 1000) * 30) % 360; st.lightDirty = true; }
      st.lastSpin = now;
      syncUI();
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
    setSpin(on) { st.spin = Boolean(on); st.lastSpin = null; syncUI(); schedule(); },
    vertexRadiance() {
      if (st.lightDirty) updateLight();
      if (st.radianceDirty) radiancePass();
      const out = new Float32Array(nv * 3);
      gl.bindBuffer(gl.ARRAY_BUFFER, radianceBuf);
      gl.getBufferSubData(gl.ARRAY_BUFFER, 0, out);
      gl.bindBuffer(gl.ARRAY_BUFFER, null);
      return Array.from(out);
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
