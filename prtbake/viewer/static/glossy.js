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

import { floatTexture, program } from "./gl.js";
import { DISPLAY_GLSL, FULL_VS } from "./shaders.js";

// the most bands the fragment shader evaluates (36 coefficients)
export const GLOSSY_MAX_BANDS = 6;

// The fragment shader of a mode of n bands: its loops have constant bounds, so the compiler unrolls
// them and every SH index is a constant (software WebGL keeps Y in registers, not in memory).
const glossyFS = (n) => `#version 300 es
precision highp float;
precision highp int;
precision highp sampler2D;
precision highp usampler2D;
#define N ${n}
#define C ${n * n}
#define K ${Math.ceil((n * n) / 4)}
uniform usampler2D uHitFace;
uniform usampler2D uHitUV;
uniform sampler2D uRadiance;
uniform int uRadShift;
uniform sampler2D uLin;        // L_in: vertex v, channel ch, texel t at index (v * 3 + ch) * K + t
uniform int uLinShift;         // the texture's width is 2^uLinShift (shifts and masks, no division)
uniform sampler2D uVert;       // vertex v: texel 2v the normal (xyz), 2v + 1 the specular colour F0
uniform int uVertShift;
uniform float uCoef[C];        // per coefficient: the lobe gain g_l times the SH constant (sqrt 2) K_l^|m|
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
float Y[4 * K];
void evalSH(vec3 d) {
  // Q_l^m = P_l^m / sin^m: Q_m^m = (2m-1)!!, Q_{m+1}^m = (2m+1) z Q_m^m, then the three-term recurrence
  for (int i = C; i < 4 * K; ++i) Y[i] = 0.0;
  float re = 1.0, im = 0.0, qmm = 1.0;
  for (int m = 0; m < N; ++m) {
    if (m > 0) {
      float r2 = re * d.x - im * d.y;
      im = re * d.y + im * d.x;
      re = r2;
      qmm *= float(2 * m - 1);
    }
    float q2 = 0.0, q1 = qmm;
    for (int l = 0; l < N; ++l) {
      if (l < m) continue;
      float q;
      if (l == m) q = qmm;
      else if (l == m + 1) q = float(2 * m + 1) * d.z * qmm;
      else q = (float(2 * l - 1) * d.z * q1 - float(l + m - 1) * q2) / float(l - m);
      if (l > m) { q2 = q1; q1 = q; }
      int c = l * (l + 1);
      if (m == 0) {
        Y[c] = uCoef[c] * q;
      } else {
        Y[c + m] = uCoef[c + m] * q * re;
        Y[c - m] = uCoef[c - m] * q * im;
      }
    }
  }
}
void main() {
  ivec2 p = ivec2(gl_FragCoord.xy);
  uvec4 f = texelFetch(uHitFace, p, 0);
  if (f.w != 1u) discard;
  uvec2 uvb = texelFetch(uHitUV, p, 0).xy;
  float u = uintBitsToFloat(uvb.x), v = uintBitsToFloat(uvb.y);
  vec3 w = vec3(1.0 - u - v, u, v);
  int vi[3] = int[3](int(f.x), int(f.y), int(f.z));
  vec3 n = vec3(0.0), f0 = vec3(0.0);
  for (int k = 0; k < 3; ++k) {
    n += w[k] * at(uVert, uVertShift, 2 * vi[k]).xyz;
    f0 += w[k] * at(uVert, uVertShift, 2 * vi[k] + 1).rgb;
  }
  n = normalize(n);
  float x = (2.0 * gl_FragCoord.x / uSize.x - 1.0) * uTanHalf * (uSize.x / uSize.y);
  float y = (2.0 * gl_FragCoord.y / uSize.y - 1.0) * uTanHalf;
  vec3 toEye = -normalize(uForward + x * uRight + y * uUp);
  vec3 r = normalize(2.0 * dot(n, toEye) * n - toEye);
  evalSH(normalize(uP * r));
  vec3 spec = vec3(0.0);
  for (int k = 0; k < 3; ++k) {
    for (int ch = 0; ch < 3; ++ch) {
      float s = 0.0;
      for (int t = 0; t < K; ++t) {
        s += dot(vec4(Y[4 * t], Y[4 * t + 1], Y[4 * t + 2], Y[4 * t + 3]), at(uLin, uLinShift, (vi[k] * 3 + ch) * K + t));
      }
      spec[ch] += w[k] * s;
    }
  }
  vec3 diffuse = w.x * radianceOf(f.x) + w.y * radianceOf(f.y) + w.z * radianceOf(f.z);
  outColor = vec4(display(diffuse + f0 * spec), 1.0);
}`;

// (l - m)! / (l + m)! without forming either factorial
function factorialRatio(l, m) {
  let r = 1;
  for (let k = l - m + 1; k <= l + m; ++k) r /= k;
  return r;
}

// The glossy pass of one mode.  gl: the context; nv: vertices; mode: the scene.json mode (its
// `glossy` record: n_bands, gains); buf: the /api/glossy payload (float32 matrices (v, c, c), then
// (v, 4) normals, then (v, 4) F0); maxTex: the largest texture side.
export function createGlossy({ gl, nv, mode, buf, maxTex }) {
  const g = mode.glossy;
  const n = g.n_bands, c = n * n, K = Math.ceil(c / 4);
  if (n > GLOSSY_MAX_BANDS) throw new Error(`glossy mode ${mode.name}: ${n} bands, the page draws at most ${GLOSSY_MAX_BANDS}`);
  const all = new Float32Array(buf);
  if (all.length !== nv * (c * c + 8)) throw new Error(`glossy ${mode.name}: ${all.length} floats, expected ${nv * (c * c + 8)}`);
  const M = all.subarray(0, nv * c * c);
  const vertData = all.subarray(nv * c * c);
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
  let Pcol = null;  // P column-major, for GL (set by draw from the row-major scene.P)

  // L_in = M L' per vertex, from the rotated light Lr ((nl^2, 3) row-major) of nl bands
  function setLight(Lr, nl) {
    const cj = Math.min(c, nl * nl);
    const row = 3 * K * 4;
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
    gl.activeTexture(gl.TEXTURE8);
    gl.bindTexture(gl.TEXTURE_2D, linTex);
    gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, lw, lh, gl.RGBA, gl.FLOAT, lin);
  }

  // the mesh pixels of one frame: v = { f, r, u, t } of camera.js viewProj, size [w, h], P (row-major),
  // scale 2^exposure, tonemap id, radShift of the radiance table
  function draw({ f, r, u, t, size, P, scale, tonemap, radShift }) {
    if (Pcol === null) Pcol = new Float32Array([P[0], P[3], P[6], P[1], P[4], P[7], P[2], P[5], P[8]]);
    gl.useProgram(prog.p);
    const U = prog.u;
    gl.uniform1i(U.uHitFace, 3);
    gl.uniform1i(U.uHitUV, 4);
    gl.uniform1i(U.uRadiance, 5);
    gl.uniform1i(U.uRadShift, radShift);
    gl.activeTexture(gl.TEXTURE8);
    gl.bindTexture(gl.TEXTURE_2D, linTex);
    gl.uniform1i(U.uLin, 8);
    gl.uniform1i(U.uLinShift, lshift);
    gl.activeTexture(gl.TEXTURE9);
    gl.bindTexture(gl.TEXTURE_2D, vertTex);
    gl.uniform1i(U.uVert, 9);
    gl.uniform1i(U.uVertShift, vshift);
    gl.uniform1fv(U.uCoef, coef);
    gl.uniform3fv(U.uForward, f);
    gl.uniform3fv(U.uRight, r);
    gl.uniform3fv(U.uUp, u);
    gl.uniform1f(U.uTanHalf, t);
    gl.uniform2f(U.uSize, size[0], size[1]);
    gl.uniformMatrix3fv(U.uP, false, Pcol);
    gl.uniform1f(U.uScale, scale);
    gl.uniform1i(U.uTonemap, tonemap);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
  }

  return { setLight, draw, n_bands: n };
}
