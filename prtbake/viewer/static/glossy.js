// glossy.js: a glossy transfer's specular lobe per fragment, over the deferred hit buffer.
//
// What the page computes is what prtbake.glossyrender computes (docs/glossy.md):
//  * per light change, in JavaScript, the incident radiance of every vertex L_in = M L' (M the
//    (c, c) transfer matrix of the vertex, L' = D(R) L the rotated SH-frame light), into a float
//    texture, channel-major, K = ceil(c / 4) texels a channel;
//  * per fragment, from the hit buffer's triangle and barycentrics (pass 2): the interpolated L_in
//    and the diffuse radiance (pass 1's table), the interpolated normal n and F0, the direction to
//    the eye v (minus the pixel's ray), r = 2 (n.v) n - v, and F0 sum_lm g_l y_lm(P r) L_in,lm with
//    the lobe's zonal gains g_l (scene.json), so the highlight moves as the camera orbits;
//  * y_lm: real SH without the Condon-Shortley phase (docs/conventions.md), by the associated
//    Legendre recurrence on P_l^m / sin^m theta and Re/Im (x + i y)^m, the constants from here.
// The background is drawn first by the resolve pass (background only); this pass draws the mesh
// pixels over it and discards the misses.  Texture units: 8 L_in, 9 the vertex table.

import { capturePoints, floatTexture, program } from "./gl.js";
import { DISPLAY_GLSL, FULL_VS, PRT_FS } from "./shaders.js";

// the most bands the fragment shader evaluates (36 coefficients)
export const GLOSSY_MAX_BANDS = 6;

// The SH of the reflected direction d as straight-line GLSL for n bands: Y<i> = uCoef[i] Q_l^m
// times Re/Im (x + i y)^m, the associated Legendre recurrence on Q_l^m = P_l^m / sin^m theta
// (Q_m^m = (2m-1)!!, Q_{m+1}^m = (2m+1) z Q_m^m, then the three-term step) unrolled here in
// JavaScript, so the shader has no arrays and no loops: software WebGL keeps each value in a register
// (a dynamically indexed array goes through memory, the slowest thing SwiftShader does per pixel).
function shSource(n) {
  const lines = [];
  let dfact = 1;  // (2m - 1)!!
  for (let m = 0; m < n; ++m) {
    if (m === 1) lines.push("  float re1 = d.x, im1 = d.y;");
    if (m > 1) {
      lines.push(`  float re${m} = re${m - 1} * d.x - im${m - 1} * d.y, im${m} = re${m - 1} * d.y + im${m - 1} * d.x;`);
    }
    if (m > 0) dfact *= 2 * m - 1;
    for (let l = m; l < n; ++l) {
      let q;
      if (l === m) q = `${dfact.toFixed(1)}`;
      else if (l === m + 1) q = `${(2 * m + 1) * dfact}.0 * d.z`;
      else q = `(${2 * l - 1}.0 * d.z * q${l - 1}_${m} - ${l + m - 1}.0 * q${l - 2}_${m}) / ${l - m}.0`;
      lines.push(`  float q${l}_${m} = ${q};`);
      const c = l * (l + 1);
      if (m === 0) lines.push(`  float y${c} = uCoef[${c}] * q${l}_0;`);
      else lines.push(`  float y${c + m} = uCoef[${c + m}] * q${l}_${m} * re${m}, y${c - m} = uCoef[${c - m}] * q${l}_${m} * im${m};`);
    }
  }
  return lines.join("\n");
}

// The fragment shader of a mode of n bands, generated unrolled (every SH index a constant).  The
// lobe is linear in L_in, so the three corners' L_in are interpolated texel by texel first and the
// lobe's SH dotted with that once per channel (prtbake.glossyrender interpolates L_in the same way).
// GLSL of spec.rgb = sum_t dot(Y_t, L_t) for n bands: the SH (shSource's y<i>) packed four to a
// vec4 Y<t>, then per channel ch the K terms, lin(o) the GLSL of the vec4 L_in texel at offset o = ch K + t
function lobeSum(n, lin, sep = " + ") {
  const C = n * n, K = Math.ceil(C / 4);
  const yv = (i) => (i < C ? `y${i}` : "0.0");
  let sum = "";
  for (let t = 0; t < K; ++t) sum += `  vec4 Y${t} = vec4(${yv(4 * t)}, ${yv(4 * t + 1)}, ${yv(4 * t + 2)}, ${yv(4 * t + 3)});\n`;
  for (let ch = 0; ch < 3; ++ch) {
    const terms = Array.from({ length: K }, (_, t) => `dot(Y${t}, ${lin(ch * K + t)})`);
    sum += `  spec.${"rgb"[ch]} = ${terms.join(sep)};\n`;
  }
  return sum;
}

const glossyFS = (n) => {
  const C = n * n, K = Math.ceil(C / 4);
  const sum = lobeSum(n, (o) => `w.x * at(uLin, uLinShift, b0 + ${o}) + w.y * at(uLin, uLinShift, b1 + ${o}) + ` +
                              `w.z * at(uLin, uLinShift, b2 + ${o})`, "\n    + ");
  return `#version 300 es
precision highp float;
precision highp int;
precision highp sampler2D;
precision highp usampler2D;
uniform usampler2D uHitFace;
uniform usampler2D uHitUV;
uniform sampler2D uRadiance;
uniform int uRadShift;
uniform sampler2D uLin;        // L_in: vertex v, channel ch, texel t at index (v * 3 + ch) * ${K} + t
uniform int uLinShift;         // the texture's width is 2^uLinShift (shifts and masks, no division)
uniform sampler2D uVert;       // vertex v: texel 2v the normal (xyz), 2v + 1 the specular colour F0
uniform int uVertShift;
uniform float uCoef[${C}];     // per coefficient: the lobe gain g_l times the SH constant (sqrt 2) K_l^|m|
uniform vec3 uForward, uRight, uUp;
uniform float uTanHalf;
uniform vec2 uSize;
uniform mat3 uP;               // world -> SH frame
out vec4 outColor;
${DISPLAY_GLSL}
vec4 at(sampler2D s, int sh, int i) { return texelFetch(s, ivec2(i & ((1 << sh) - 1), i >> sh), 0); }
vec3 radianceOf(uint v) {
  int i = int(v);
  return texelFetch(uRadiance, ivec2(i & ((1 << uRadShift) - 1), i >> uRadShift), 0).rgb;
}
void main() {
  ivec2 p = ivec2(gl_FragCoord.xy);
  uvec4 f = texelFetch(uHitFace, p, 0);
  if (f.w != 1u) discard;
  uvec2 uvb = texelFetch(uHitUV, p, 0).xy;
  float u = uintBitsToFloat(uvb.x), v = uintBitsToFloat(uvb.y);
  vec3 w = vec3(1.0 - u - v, u, v);
  int i0 = int(f.x), i1 = int(f.y), i2 = int(f.z);
  vec3 n = normalize(w.x * at(uVert, uVertShift, 2 * i0).xyz + w.y * at(uVert, uVertShift, 2 * i1).xyz +
                     w.z * at(uVert, uVertShift, 2 * i2).xyz);
  vec3 f0 = w.x * at(uVert, uVertShift, 2 * i0 + 1).rgb + w.y * at(uVert, uVertShift, 2 * i1 + 1).rgb +
            w.z * at(uVert, uVertShift, 2 * i2 + 1).rgb;
  float x = (2.0 * gl_FragCoord.x / uSize.x - 1.0) * uTanHalf * (uSize.x / uSize.y);
  float y = (2.0 * gl_FragCoord.y / uSize.y - 1.0) * uTanHalf;
  vec3 toEye = -normalize(uForward + x * uRight + y * uUp);
  vec3 r = normalize(2.0 * dot(n, toEye) * n - toEye);
  vec3 d = normalize(uP * r);
${shSource(n)}
  int b0 = i0 * ${3 * K}, b1 = i1 * ${3 * K}, b2 = i2 * ${3 * K};
  vec3 spec;
${sum}  vec3 diffuse = w.x * radianceOf(f.x) + w.y * radianceOf(f.y) + w.z * radianceOf(f.z);
  outColor = vec4(display(diffuse + f0 * spec), 1.0);
}`;
};

// The per-vertex lobe, for the frames drawn while the camera moves: the same sum at each vertex,
// its own normal and F0, the view direction from the eye to the vertex, added to pass 1's diffuse
// radiance and captured by transform feedback, so that the forward path (and the coarse proxy of a
// large mesh) interpolates the whole radiance across each triangle instead of evaluating the lobe
// per pixel.  Highlights narrower than a triangle blur there; the exact per-pixel frame follows when
// the camera stops.
const glossyVS = (n) => {
  const C = n * n, K = Math.ceil(C / 4);
  const sum = lobeSum(n, (o) => `at(uLin, uLinShift, b + ${o})`);
  return `#version 300 es
precision highp float;
precision highp int;
precision highp sampler2D;
in vec3 aPos;
in vec4 aDiffuse;              // pass 1's radiance
uniform sampler2D uLin;
uniform int uLinShift;
uniform sampler2D uVert;
uniform int uVertShift;
uniform float uCoef[${C}];
uniform vec3 uEye;
uniform mat3 uP;
out vec4 vRadiance;
vec4 at(sampler2D s, int sh, int i) { return texelFetch(s, ivec2(i & ((1 << sh) - 1), i >> sh), 0); }
void main() {
  int i = gl_VertexID;
  vec3 n = normalize(at(uVert, uVertShift, 2 * i).xyz);
  vec3 f0 = at(uVert, uVertShift, 2 * i + 1).rgb;
  vec3 toEye = normalize(uEye - aPos);
  vec3 r = normalize(2.0 * dot(n, toEye) * n - toEye);
  vec3 d = normalize(uP * r);
${shSource(n)}
  int b = i * ${3 * K};
  vec3 spec;
${sum}  vRadiance = vec4(aDiffuse.rgb + f0 * spec, 0.0);
  gl_Position = vec4(0.0, 0.0, 0.0, 1.0);
  gl_PointSize = 1.0;
}`;
};

// (l - m)! / (l + m)! without forming either factorial
function factorialRatio(l, m) {
  let r = 1;
  for (let k = l - m + 1; k <= l + m; ++k) r /= k;
  return r;
}

// The glossy pass of one mode.  gl: the context; nv: vertices; mode: the scene.json mode (its
// `glossy` record: n_bands, gains, compressed); buf: the /api/glossy payload (float32 matrices
// (v, c, c), or a compressed file's sections (viewer/cpca.py), then (v, 4) normals, then (v, 4) F0);
// maxTex: the largest texture side.
export function createGlossy({ gl, nv, mode, buf, maxTex }) {
  const g = mode.glossy;
  const n = g.n_bands, c = n * n, K = Math.ceil(c / 4);
  if (n > GLOSSY_MAX_BANDS) throw new Error(`glossy mode ${mode.name}: ${n} bands, the page draws at most ${GLOSSY_MAX_BANDS}`);
  // the matrices: whole (v, c, c), or a compressed file's sections (viewer/cpca.py, m = c²) read in place
  const z = g.compressed || null;
  let M = null, cz = null, vertData;
  if (z) {
    const ARR = { u8: Uint8Array, u16: Uint16Array, u32: Uint32Array, i8: Int8Array, i16: Int16Array, f32: Float32Array };
    const Kc = z.clusters, Pc = z.pca, o = z.offsets;
    const end = o.rows + Kc * (Pc + 1) * c * c * 4;
    if (z.values !== c * c || z.channels !== 1 || !(ARR[z.id_type] && ARR[z.weight_type]) ||
        buf.byteLength !== end + nv * 32) {
      throw new Error(`glossy ${mode.name}: a compressed payload of ${buf.byteLength} bytes does not match its record`);
    }
    cz = { K: Kc, P: Pc, ids: new ARR[z.id_type](buf, o.ids, nv), codes: new ARR[z.weight_type](buf, o.weights, nv * Pc),
           steps: new Float32Array(buf, o.steps, Kc * Pc), rows: new Float32Array(buf, o.rows, Kc * (Pc + 1) * c * c),
           G: new Float64Array(Kc * (Pc + 1) * c * 3) };
    vertData = new Float32Array(buf, end, nv * 8);
  } else {
    const all = new Float32Array(buf);
    if (all.length !== nv * (c * c + 8)) throw new Error(`glossy ${mode.name}: ${all.length} floats, expected ${nv * (c * c + 8)}`);
    M = all.subarray(0, nv * c * c);
    vertData = all.subarray(nv * c * c);
  }
  const texSize = (texels) => {  // [width (a power of two), height, log2 width]
    const shift = Math.min(Math.log2(maxTex) | 0, Math.max(0, Math.ceil(Math.log2(Math.max(1, texels)))));
    const w = 1 << shift;
    const h = Math.ceil(texels / w);
    if (h > maxTex) throw new Error(`glossy ${mode.name}: ${texels} texels do not fit a ${maxTex}² texture`);
    return [w, h, shift];
  };
  const [vw, vh, vshift] = texSize(2 * nv);
  const vpad = new Float32Array(vw * vh * 4);
  vpad.set(vertData);
  const vertTex = floatTexture(gl, 9, gl.RGBA32F, gl.RGBA, vw, vh, vpad);
  const [lw, lh, lshift] = texSize(3 * K * nv);
  const lin = new Float32Array(lw * lh * 4);
  const linTex = floatTexture(gl, 8, gl.RGBA32F, gl.RGBA, lw, lh, lin);
  const coef = new Float32Array(c);
  for (let l = 0; l < n; ++l) {
    for (let m = 0; m <= l; ++m) {
      const k = Math.sqrt((2 * l + 1) / (4 * Math.PI) * factorialRatio(l, m)) * (m ? Math.SQRT2 : 1) * g.gains[l];
      coef[l * (l + 1) + m] = k;
      coef[l * (l + 1) - m] = k;
    }
  }
  const prog = program(gl, FULL_VS, glossyFS(n));
  const vprog = program(gl, glossyVS(n), PRT_FS, ["vRadiance"], ["aPos", "aDiffuse"]);
  const vaos = new Map();  // the per-vertex pass's vertex array, one per (positions, diffuse) pair
  let Pcol = null;  // P column-major, for GL (set by useWith from the row-major scene.P)

  // L_in = M L' per vertex, from the rotated light Lr ((nl^2, 3) row-major) of nl bands
  function setLight(Lr, nl) {
    const cj = Math.min(c, nl * nl);
    const row = 3 * K * 4;
    if (cz) {
      compressedLight(Lr, cj, row);
    } else {
      wholeLight(Lr, cj, row);
    }
    gl.activeTexture(gl.TEXTURE8);
    gl.bindTexture(gl.TEXTURE_2D, linTex);
    gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, lw, lh, gl.RGBA, gl.FLOAT, lin);
  }

  // A compressed file (prtbake.compress, matrix=True): G_kp = step_kp B_kp L' (c x 3) for every cluster's
  // mean (p = 0, step 1) and basis matrix, K (P + 1) c² products once per light change; then per vertex
  // L_in = G_k0 + sum_p code_p G_kp — CompressedTransfer.relight's sum, with no matrix decompressed.
  function compressedLight(Lr, cj, row) {
    const { K: Kc, P: Pc, ids, codes, steps, rows, G } = cz;
    for (let k = 0; k < Kc; ++k) {
      for (let p = 0; p <= Pc; ++p) {
        const s = p === 0 ? 1 : steps[k * Pc + p - 1];
        const ro = (k * (Pc + 1) + p) * c * c, go = (k * (Pc + 1) + p) * c * 3;
        for (let i = 0; i < c; ++i) {
          let s0 = 0, s1 = 0, s2 = 0;
          for (let j = 0; j < cj; ++j) {
            const a = rows[ro + i * c + j];
            s0 += a * Lr[3 * j]; s1 += a * Lr[3 * j + 1]; s2 += a * Lr[3 * j + 2];
          }
          G[go + 3 * i] = s0 * s; G[go + 3 * i + 1] = s1 * s; G[go + 3 * i + 2] = s2 * s;
        }
      }
    }
    for (let v = 0; v < nv; ++v) {
      const k = ids[v], lo = v * row, g0 = k * (Pc + 1) * c * 3;
      for (let i = 0; i < c; ++i) {
        let s0 = G[g0 + 3 * i], s1 = G[g0 + 3 * i + 1], s2 = G[g0 + 3 * i + 2];
        for (let p = 1; p <= Pc; ++p) {
          const w = codes[v * Pc + p - 1], go = g0 + p * c * 3 + 3 * i;
          s0 += w * G[go]; s1 += w * G[go + 1]; s2 += w * G[go + 2];
        }
        lin[lo + i] = s0; lin[lo + 4 * K + i] = s1; lin[lo + 8 * K + i] = s2;
      }
    }
  }

  function wholeLight(Lr, cj, row) {
    for (let v = 0; v < nv; ++v) {
      const mo = v * c * c, lo = v * row;
      for (let i = 0; i < c; ++i) {
        let s0 = 0, s1 = 0, s2 = 0;
        const mi = mo + i * c;
        for (let j = 0; j < cj; ++j) {
          const a = M[mi + j];
          s0 += a * Lr[3 * j]; s1 += a * Lr[3 * j + 1]; s2 += a * Lr[3 * j + 2];
        }
        lin[lo + i] = s0; lin[lo + 4 * K + i] = s1; lin[lo + 8 * K + i] = s2;
      }
    }
  }

  // use program pr with what both of its passes read: L_in, the vertex table, the lobe's
  // coefficients and P (row-major; column-major for GL); returns its uniform locations
  function useWith(pr, P) {
    if (Pcol === null) Pcol = new Float32Array([P[0], P[3], P[6], P[1], P[4], P[7], P[2], P[5], P[8]]);
    gl.useProgram(pr.p);
    const U = pr.u;
    gl.activeTexture(gl.TEXTURE8);
    gl.bindTexture(gl.TEXTURE_2D, linTex);
    gl.uniform1i(U.uLin, 8);
    gl.uniform1i(U.uLinShift, lshift);
    gl.activeTexture(gl.TEXTURE9);
    gl.bindTexture(gl.TEXTURE_2D, vertTex);
    gl.uniform1i(U.uVert, 9);
    gl.uniform1i(U.uVertShift, vshift);
    gl.uniform1fv(U.uCoef, coef);
    gl.uniformMatrix3fv(U.uP, false, Pcol);
    return U;
  }

  // the mesh pixels of one frame: v = { f, r, u, t } of camera.js viewProj, size [w, h], P (row-major),
  // scale 2^exposure, tonemap id, radShift of the radiance table
  function draw({ f, r, u, t, size, P, scale, tonemap, radShift }) {
    const U = useWith(prog, P);
    gl.uniform1i(U.uHitFace, 3);
    gl.uniform1i(U.uHitUV, 4);
    gl.uniform1i(U.uRadiance, 5);
    gl.uniform1i(U.uRadShift, radShift);
    gl.uniform3fv(U.uForward, f);
    gl.uniform3fv(U.uRight, r);
    gl.uniform3fv(U.uUp, u);
    gl.uniform1f(U.uTanHalf, t);
    gl.uniform2f(U.uSize, size[0], size[1]);
    gl.uniform1f(U.uScale, scale);
    gl.uniform1i(U.uTonemap, tonemap);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
  }

  // the per-vertex lobe of the frames drawn while the camera moves: outBuf (v, 4) = diffuse (v, 4)
  // + F0 x the lobe seen from eye (world), by transform feedback; posBuf the (v, 3) positions
  function vertexPass({ eye, P, posBuf, diffuseBuf, outBuf, feedback }) {
    const U = useWith(vprog, P);
    gl.uniform3fv(U.uEye, eye);
    const key = diffuseBuf;
    if (!vaos.has(key)) {
      const a = gl.createVertexArray();
      gl.bindVertexArray(a);
      gl.bindBuffer(gl.ARRAY_BUFFER, posBuf);
      gl.enableVertexAttribArray(0);
      gl.vertexAttribPointer(0, 3, gl.FLOAT, false, 0, 0);
      gl.bindBuffer(gl.ARRAY_BUFFER, diffuseBuf);
      gl.enableVertexAttribArray(1);
      gl.vertexAttribPointer(1, 4, gl.FLOAT, false, 16, 0);
      gl.bindVertexArray(null);
      gl.bindBuffer(gl.ARRAY_BUFFER, null);
      vaos.set(key, a);
    }
    gl.bindVertexArray(vaos.get(key));
    capturePoints(gl, feedback, outBuf, nv);
  }

  return { setLight, draw, vertexPass, n_bands: n };
}
