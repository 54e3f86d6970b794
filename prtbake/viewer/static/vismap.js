// vismap.js: compact lights through the baked visibility maps, on the GPU (prtbake/visibility.py).
//
// Owns: the port of prtbake.visibility's disk filter (cellWeights: the light's disk as sunflower
// points, each interpolated bilinearly between the four nearest cells of the equal-area octahedral
// map, folded across the seams; the same weights Python computes), the GLSL of the pass that adds
// each compact light's direct radiance to pass 1's SH radiance, and the GL resources it needs (the
// maps as an RGBA32UI texture, the per-vertex normal and albedo, the lights' weights).
//
// For light k at SH-frame direction s_k (turned by the page's rotation: R s_k), radius a_k and
// irradiance E_k, a vertex with SH-frame normal n and albedo rho gains
//   rho/pi E_k C(n.s, a) min(1, V(R s_k, a) / A(n.s, a)),
// C the disk's clamped cosine (Snyder 1996) and A the part of the disk above the tangent plane,
// whose cells the map stores as occluded: prtbake.sunlight.light_radiance, term for term.
//
// Texture units: 6 the maps, 7 the lights' cell weights.

import { capturePoints, floatTexture, program } from "./gl.js";

export const MAX_LIGHTS = 4;
// the most disk points per light (prtbake.visibility.MAX_DISK_POINTS), so at most 4x that many cells
export const MAX_DISK_POINTS = 64;
const MAX_CELLS = 4 * MAX_DISK_POINTS;

// -- the map (prtbake.visibility) ------------------------------------------------------------
export function octaEncode(d) {
  const x = Math.abs(d[0]), y = Math.abs(d[1]), z = Math.abs(d[2]);
  const r = Math.sqrt(Math.max(1 - z, 0));
  const a = Math.max(x, y);
  const b = a > 0 ? Math.min(x, y) / a : 0;
  let phi = Math.atan(b) * (2 / Math.PI);
  if (x < y) phi = 1 - phi;
  let v = phi * r, u = r - v;
  if (d[2] < 0) { const t = u; u = 1 - v; v = 1 - t; }
  u = d[0] < 0 ? -u : u;
  v = d[1] < 0 ? -v : v;
  return [(u + 1) * 0.5, (v + 1) * 0.5];
}

function wrapCell(iu, iv, res) {
  if (iu < 0) { iu = -1 - iu; iv = res - 1 - iv; } else if (iu >= res) { iu = 2 * res - 1 - iu; iv = res - 1 - iv; }
  if (iv < 0) { iv = -1 - iv; iu = res - 1 - iu; } else if (iv >= res) { iv = 2 * res - 1 - iv; iu = res - 1 - iu; }
  return [iu, iv];
}

// how many sunflower points cover a disk of that radius (prtbake.visibility: one per cell's area,
// 1 for a disk smaller than a cell, at most MAX_DISK_POINTS); the direction does not change it
export function diskPointCount(radius, res) {
  const spacing = Math.sqrt(4 * Math.PI) / res;
  return Math.min(MAX_DISK_POINTS, Math.max(1, Math.ceil(Math.PI * (2 * radius / spacing) ** 2)));
}

function diskPoints(s, radius, res) {
  const k = diskPointCount(radius, res);
  if (k === 1) return [s];
  const a = Math.abs(s[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0];
  const cross = (p, q) => [p[1] * q[2] - p[2] * q[1], p[2] * q[0] - p[0] * q[2], p[0] * q[1] - p[1] * q[0]];
  let t = cross(s, a);
  const tn = Math.hypot(t[0], t[1], t[2]);
  t = t.map((x) => x / tn);
  const b = cross(s, t);
  const golden = Math.PI * (3 - Math.sqrt(5));
  const out = [];
  for (let i = 0; i < k; ++i) {
    const rho = radius * Math.sqrt((i + 0.5) / k), th = i * golden;
    const c = Math.cos(rho), sn = Math.sin(rho), ct = Math.cos(th), st = Math.sin(th);
    out.push([0, 1, 2].map((j) => c * s[j] + sn * (ct * t[j] + st * b[j])));
  }
  return out;
}

// [cells, weights] of the disk of half-angle radius about the unit SH-frame direction s
// (prtbake.visibility.cell_weights): each cell once, weights summing to 1
export function cellWeights(res, s, radius) {
  const acc = new Map();
  const pts = diskPoints(s, radius, res);
  for (const p of pts) {
    const [eu, ev] = octaEncode(p);
    const xu = eu * res - 0.5, xv = ev * res - 0.5;
    const i0 = Math.floor(xu), j0 = Math.floor(xv);
    const fu = xu - i0, fv = xv - j0;
    for (const du of [0, 1]) {
      for (const dv of [0, 1]) {
        const [iu, iv] = wrapCell(i0 + du, j0 + dv, res);
        const w = (du ? fu : 1 - fu) * (dv ? fv : 1 - fv) / pts.length;
        const j = iv * res + iu;
        acc.set(j, (acc.get(j) || 0) + w);
      }
    }
  }
  const cells = [], weights = [];
  for (const [j, w] of [...acc.entries()].sort((x, y) => x[0] - y[0])) {
    if (w > 0) { cells.push(j); weights.push(w); }
  }
  return [cells, weights];
}

// -- the pass --------------------------------------------------------------------------------
// Transform feedback, one run per vertex: pass 1's radiance in (aSH), the lights added, out again.
// Two forms of one sum: where every light's cells fit in UNIFORM_SLOTS (a sun smaller than a cell
// has at most 4, the bilinear footprint of its one point), the cells and weights are uniforms and
// the loops are unrolled with constant bounds (vismapUniformSource); larger disks read them from
// the cell texture in loops (VISMAP_VS).  Software WebGL runs the first several times faster: no
// texture fetch per cell for the weights, no dynamically indexed uniform arrays.
export const UNIFORM_SLOTS = 64;
// input: the declarations of what the radiance starts from (pass 1's output, or the PRT pass's own)
const vismapHead = (input) => `#version 300 es
precision highp float;
precision highp int;
precision highp sampler2D;
precision highp usampler2D;
${input}
in vec4 aNormal;               // SH-frame unit normal, 0
in vec4 aRho;                  // albedo / pi (rgb), 0
uniform usampler2D uVis;       // RGBA32UI: vertex i's map in texels i*uTexels .. i*uTexels + uTexels - 1
uniform int uVisWidth;
uniform int uTexels;
uniform vec3 uDir[${MAX_LIGHTS}];     // R s_k, SH frame
uniform float uRadius[${MAX_LIGHTS}];
uniform vec3 uE[${MAX_LIGHTS}];
out vec4 vRadiance;
const float PI = 3.14159265358979323846;
float bitOf(int base, int j) {
  int byteIndex = j >> 3;
  int word = byteIndex >> 2;
  int t = base + (word >> 2);
  uvec4 texel = texelFetch(uVis, ivec2(t % uVisWidth, t / uVisWidth), 0);
  uint w = texel[word & 3];
  return float((w >> uint((byteIndex & 3) * 8 + 7 - (j & 7))) & 1u);
}
// prtbake.sunlight.disk_cosine: the disk's irradiance over E
float diskCosine(float c, float a) {
  c = clamp(c, -1.0, 1.0);
  if (a <= 0.0) return max(c, 0.0);
  float s2 = sin(a) * sin(a);
  if (c * c > s2) return max(c, 0.0);
  float sn = sqrt(max(1.0 - c * c, 1e-30));
  float x = sqrt(1.0 / s2 - 1.0);
  float y = clamp(-x * c / sn, -1.0, 1.0);
  float sy = sn * sqrt(1.0 - y * y);
  float ill = (c * acos(y) - x * sy) * s2 + atan(sy / x);
  return max(ill, 0.0) / (PI * s2);
}
// prtbake.sunlight.disk_above_horizon: the part of the disk above the tangent plane
float diskAbove(float c, float a) {
  c = clamp(c, -1.0, 1.0);
  if (a <= 0.0) return c > 0.0 ? 1.0 : 0.0;
  float x = clamp((PI / 2.0 - acos(c)) / a, -1.0, 1.0);
  return 1.0 - (acos(x) - x * sqrt(1.0 - x * x)) / PI;
}
`;

const VISMAP_HEAD = vismapHead("in vec4 aSH;                   // pass 1's radiance (rgb, 0)");

const VISMAP_TAIL = `  vRadiance = vec4(b, 0.0);
  gl_Position = vec4(0.0, 0.0, 0.0, 1.0);
  gl_PointSize = 1.0;
}`;

export const VISMAP_VS = `${VISMAP_HEAD}
uniform sampler2D uCells;      // RGBA32F, row k: light k's (cell, weight) pairs
uniform int uLights;
uniform int uCount[${MAX_LIGHTS}];
void main() {
  vec3 b = aSH.rgb;
  int base = gl_VertexID * uTexels;
  for (int k = 0; k < uLights; ++k) {
    float c = dot(aNormal.xyz, uDir[k]);
    float shade = diskCosine(c, uRadius[k]);
    if (shade <= 0.0) continue;
    float v = 0.0;
    for (int m = 0; m < uCount[k]; ++m) {
      vec2 cw = texelFetch(uCells, ivec2(m, k), 0).xy;
      v += cw.y * bitOf(base, int(cw.x));
    }
    v = min(1.0, v / max(diskAbove(c, uRadius[k]), 1e-12));
    b += aRho.rgb * uE[k] * (shade * v);
  }
${VISMAP_TAIL}`;

// The unrolled form for lights whose slot counts (4 x their disk points) are `slots`, in all at
// most UNIFORM_SLOTS: slot j holds cell uCellU[j >> 2][j & 3] with weight uWeightU[j >> 2][j & 3]
// (unused slots weight 0, so they add nothing); the same terms in the same order as VISMAP_VS.
// prt: null (the radiance in from pass 1, aSH) or shaders.js prtAttribParts' {decl, body}: the
// PRT sum and the lights in one shader run (one transform-feedback pass instead of two)
export function vismapUniformSource(slots, prt = null) {
  const total = slots.reduce((a, b) => a + b, 0);
  const nvec = Math.max(1, Math.ceil(total / 4));
  let body = "", j = 0;
  slots.forEach((n, k) => {
    body += `  {\n    float c = dot(aNormal.xyz, uDir[${k}]);\n    float shade = diskCosine(c, uRadius[${k}]);\n` +
            "    if (shade > 0.0) {\n      float v = 0.0;\n";
    for (let m = 0; m < n; ++m, ++j) {
      const comp = "xyzw"[j & 3];
      body += `      v += uWeightU[${j >> 2}].${comp} * bitOf(base, int(uCellU[${j >> 2}].${comp}));\n`;
    }
    body += `      v = min(1.0, v / max(diskAbove(c, uRadius[${k}]), 1e-12));\n` +
            `      b += aRho.rgb * uE[${k}] * (shade * v);\n    }\n  }\n`;
  });
  return `${prt ? vismapHead(prt.decl) : VISMAP_HEAD}
uniform vec4 uCellU[${nvec}];
uniform vec4 uWeightU[${nvec}];
void main() {
${prt ? `  vec3 b = vec3(0.0);\n${prt.body}` : "  vec3 b = aSH.rgb;\n"}  int base = gl_VertexID * uTexels;
${body}${VISMAP_TAIL}`;
}

const VISMAP_FS = `#version 300 es
precision highp float;
out vec4 outColor;
void main() { outColor = vec4(0.0); }`;

// The pass for a scene whose scene.json has "visibility" and "lights": buf is /api/vismap.bin
// (float32 (v, 8): SH-frame normal, 0, albedo/pi, 0; then uint32 (v, 4 texels_per_vertex) the maps).
// run(R, inBuf, outBuf, nv): outBuf = inBuf + the lights turned by R (row-major 3x3), by feedback.
export function createVismapPass(gl, scene, buf, feedback) {
  const vis = scene.visibility;
  const lights = scene.lights.slice(0, MAX_LIGHTS);
  const nv = scene.n_vertices, T = vis.texels_per_vertex, res = vis.res;
  if (buf.byteLength !== nv * 32 + nv * T * 16) throw new Error(`vismap.bin has ${buf.byteLength} bytes, expected ${nv * 32 + nv * T * 16}`);
  const maxTex = gl.getParameter(gl.MAX_TEXTURE_SIZE);
  const texels = nv * T;
  const width = Math.min(maxTex, Math.max(1, texels));
  const height = Math.ceil(texels / width);
  if (height > maxTex) throw new Error(`${texels} visibility texels do not fit a ${maxTex}² texture`);
  const words = new Uint32Array(width * height * 4);
  words.set(new Uint32Array(buf, nv * 32, texels * 4));
  const visTex = floatTexture(gl, 6, gl.RGBA32UI, gl.RGBA_INTEGER, width, height, words, gl.UNSIGNED_INT);
  const cellData = new Float32Array(MAX_CELLS * MAX_LIGHTS * 4);
  const cellTex = floatTexture(gl, 7, gl.RGBA32F, gl.RGBA, MAX_CELLS, MAX_LIGHTS, cellData);
  const slots = lights.map((li) => 4 * diskPointCount(li.radius, res));
  const unrolled = slots.reduce((a, b) => a + b, 0) <= UNIFORM_SLOTS;
  const prog = program(gl, unrolled ? vismapUniformSource(slots) : VISMAP_VS, VISMAP_FS, ["vRadiance"],
                       ["aSH", "aNormal", "aRho"]);
  const slotStart = slots.map((_, k) => slots.slice(0, k).reduce((a, b) => a + b, 0));
  const nvec = Math.max(1, Math.ceil(slots.reduce((a, b) => a + b, 0) / 4));
  const cellU = new Float32Array(4 * nvec), weightU = new Float32Array(4 * nvec);
  const attrBuf = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, attrBuf);
  gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(buf, 0, nv * 8), gl.STATIC_DRAW);
  const vaos = new Map();  // one vertex array per input buffer
  function vaoFor(inBuf) {
    if (vaos.has(inBuf)) return vaos.get(inBuf);
    const a = gl.createVertexArray();
    gl.bindVertexArray(a);
    gl.bindBuffer(gl.ARRAY_BUFFER, inBuf);
    gl.enableVertexAttribArray(0);
    gl.vertexAttribPointer(0, 4, gl.FLOAT, false, 16, 0);
    gl.bindBuffer(gl.ARRAY_BUFFER, attrBuf);
    gl.enableVertexAttribArray(1);
    gl.vertexAttribPointer(1, 4, gl.FLOAT, false, 32, 0);
    gl.enableVertexAttribArray(2);
    gl.vertexAttribPointer(2, 4, gl.FLOAT, false, 32, 16);
    gl.bindVertexArray(null);
    gl.bindBuffer(gl.ARRAY_BUFFER, null);
    vaos.set(inBuf, a);
    return a;
  }
  const state = { on: true, last: null };

  // each light's direction now, R s_k, and its cells' weights (uploaded to row k of cellTex)
  function turned(R) {
    const out = lights.map((li) => {
      const s = li.direction;
      const d = [0, 1, 2].map((i) => R[i * 3] * s[0] + R[i * 3 + 1] * s[1] + R[i * 3 + 2] * s[2]);
      const n = Math.hypot(d[0], d[1], d[2]);
      return d.map((x) => x / n);
    });
    cellData.fill(0);
    cellU.fill(0);
    weightU.fill(0);
    const counts = out.map((d, k) => {
      const [cells, weights] = cellWeights(res, d, lights[k].radius);
      cells.forEach((c, m) => { cellData[(k * MAX_CELLS + m) * 4] = c; cellData[(k * MAX_CELLS + m) * 4 + 1] = weights[m]; });
      if (unrolled) cells.forEach((c, m) => { cellU[slotStart[k] + m] = c; weightU[slotStart[k] + m] = weights[m]; });
      return cells.length;
    });
    if (!unrolled) {
      gl.activeTexture(gl.TEXTURE7);
      gl.bindTexture(gl.TEXTURE_2D, cellTex);
      gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, MAX_CELLS, MAX_LIGHTS, gl.RGBA, gl.FLOAT, cellData);
    }
    state.last = { directions: out, counts };
    return state.last;
  }

  // the uniforms of program pr (this pass's, or a fused one's) for the lights turned by R
  function setUniforms(pr, R) {
    const { directions, counts } = turned(R);
    gl.useProgram(pr.p);
    const U = pr.u;
    gl.activeTexture(gl.TEXTURE6);
    gl.bindTexture(gl.TEXTURE_2D, visTex);
    gl.uniform1i(U.uVis, 6);
    gl.uniform1i(U.uCells, 7);
    gl.uniform1i(U.uVisWidth, width);
    gl.uniform1i(U.uTexels, T);
    const pad = (a, n, w) => { const o = new Float32Array(n * w); a.forEach((x, i) => o.set(x, i * w)); return o; };
    if (unrolled) {
      gl.uniform4fv(U.uCellU, cellU);
      gl.uniform4fv(U.uWeightU, weightU);
    } else {
      gl.uniform1i(U.uLights, state.on ? lights.length : 0);
      gl.uniform1iv(U.uCount, Int32Array.from({ length: MAX_LIGHTS }, (_, k) => counts[k] || 0));
    }
    gl.uniform3fv(U.uDir, pad(directions, MAX_LIGHTS, 3));
    gl.uniform1fv(U.uRadius, Float32Array.from({ length: MAX_LIGHTS }, (_, k) => (lights[k] ? lights[k].radius : 0)));
    gl.uniform3fv(U.uE, pad(lights.map((li) => li.irradiance), MAX_LIGHTS, 3));
  }

  function run(R, inBuf, outBuf) {
    setUniforms(prog, R);
    gl.bindVertexArray(vaoFor(inBuf));
    capturePoints(gl, feedback, outBuf, nv);
  }

  // The PRT pass and the lights in one shader run, for a vertex-attribute transfer (prt: shaders.js
  // prtAttribParts of the mode) whose vertex array vao (this pass's own) holds its prt.names.length
  // attributes, to which the normal and albedo are added: null
  // where the lights need the loop form or the two extra attributes do not fit.  Returns
  // { run(R, setPrt, outBuf) }, setPrt(program) setting the PRT's own uniform.
  function fuse(prt, vao) {
    const loc = prt.names.length;
    if (!unrolled || loc + 2 > gl.getParameter(gl.MAX_VERTEX_ATTRIBS)) return null;
    const fp = program(gl, vismapUniformSource(slots, prt), VISMAP_FS, ["vRadiance"], [...prt.names, "aNormal", "aRho"]);
    gl.bindVertexArray(vao);  // the normal and albedo beside the transfer's attributes
    gl.bindBuffer(gl.ARRAY_BUFFER, attrBuf);
    gl.enableVertexAttribArray(loc);
    gl.vertexAttribPointer(loc, 4, gl.FLOAT, false, 32, 0);
    gl.enableVertexAttribArray(loc + 1);
    gl.vertexAttribPointer(loc + 1, 4, gl.FLOAT, false, 32, 16);
    gl.bindVertexArray(null);
    gl.bindBuffer(gl.ARRAY_BUFFER, null);
    return {
      run(R, setPrt, outBuf) {
        setUniforms(fp, R);
        setPrt(fp);
        gl.bindVertexArray(vao);
        capturePoints(gl, feedback, outBuf, nv);
      },
    };
  }

  return {
    lights, res, run, fuse, unrolled,
    setOn(on) { state.on = Boolean(on); },
    isOn: () => state.on,
    lastLights: () => state.last,
  };
}
