// shaders.js: the GLSL of the viewer's passes, and nothing else (no GL calls, no state).
//
// Owns: pass 1 (the PRT transform feedback: PRT_VS for the float-texture transfer,
// prtAttribSource(K, coloured) for the vertex-attribute one, PRT_FS), pass 2 (the hit buffer:
// HIT_VS, HIT_FS), pass 3 and the forward path (FULL_VS, RESOLVE_FS, MESH_VS, MESH_FS), the display
// transform shared by both fragment shaders (DISPLAY_GLSL: exposure, tone map, sRGB) and the tone
// maps' uniform ids (TONEMAP_IDS).  renderer.js compiles and drives them.  A texture bake's base
// colour per fragment is texture.js's GLSL, included in both fragment shaders.

import { ALBEDO_GLSL, ALBEDO_HIT_GLSL } from "./texture.js";

export const TONEMAP_IDS = { aces: 0, reinhard: 1, clip: 2 };

// The end of both PRT vertex shaders: the radiance is the captured varying, nothing is rasterised.
export const PRT_END = `  vRadiance = vec4(b, 0.0);
  gl_Position = vec4(0.0, 0.0, 0.0, 1.0);
  gl_PointSize = 1.0;
}`;

// Pass 1 (only when the light or the mode changes): B = T . L' per vertex, captured by transform
// feedback into a buffer (one shader run per vertex, not one per triangle corner).
export const PRT_VS = `#version 300 es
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

export const PRT_FS = `#version 300 es
precision highp float;
out vec4 outColor;
void main() { outColor = vec4(0.0); }`;

// Pass 1 with the transfer as vertex attributes (what SwiftShader fetches fastest), for transfers
// that fit the 16 attributes WebGL2 guarantees (grey up to 8 bands, coloured up to 4): the loop is
// unrolled, attribute aT<i> holding texel i of the vertex's row, the light a uniform array.
export const MAX_ATTRIB_TEXELS = 16;
// prtAttribParts: that shader's declarations (the light uniform, the attributes) and the body that
// sums into vec3 b, apart, so that vismap.js can add the compact lights in the same shader run
export function prtAttribParts(K, coloured) {
  const per = coloured ? 3 * K : K;
  let decl = `uniform vec4 uL[${3 * K}];   // uL[ch * K + k]: channel ch's coefficients 4k .. 4k+3\n`, body = "";
  for (let i = 0; i < per; ++i) decl += `in vec4 aT${i};\n`;
  for (let k = 0; k < K; ++k) {
    body += coloured
      ? `  b += vec3(dot(aT${k}, uL[${k}]), dot(aT${K + k}, uL[${K + k}]), dot(aT${2 * K + k}, uL[${2 * K + k}]));\n`
      : `  b += vec3(dot(aT${k}, uL[${k}]), dot(aT${k}, uL[${K + k}]), dot(aT${k}, uL[${2 * K + k}]));\n`;
  }
  return { decl, body, names: Array.from({ length: per }, (_, j) => `aT${j}`) };
}
export function prtAttribSource(K, coloured) {
  const { decl, body } = prtAttribParts(K, coloured);
  return `#version 300 es
precision highp float;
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
export const HIT_VS = `#version 300 es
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

export const HIT_FS = `#version 300 es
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

export const DISPLAY_GLSL = `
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

export const MESH_FS = `#version 300 es
precision highp float;
precision highp int;
in vec3 vRadiance;
in vec2 vST;
in vec3 vBase;
flat in int vTexK;
out vec4 outColor;
${DISPLAY_GLSL}
${ALBEDO_GLSL}
void main() {
  vec3 b = uTextured == 1 ? vRadiance * albedoOf(vST, vBase, vTexK) : vRadiance;
  outColor = vec4(display(b), 1.0);
}`;

// Pass 3 (every frame the camera is still): one full-screen triangle.  A pixel that hit triangle
// f at (u, v) shows (1 - u - v) B0 + u B1 + v B2 (prtbake.render.render); a miss shows the rotated
// probe.  While the camera moves, passes 2 + 3 would rasterise the triangles every frame anyway,
// so the page draws forward instead: the indexed mesh with the radiance as a vertex attribute
// (the same interpolation, by the varyings), then the background (uMode 1) where the depth is
// still at the far plane.  Both give the same pixels (tests/test_view_browser.py).
export const FULL_VS = `#version 300 es
void main() {
  vec2 p = vec2(gl_VertexID == 1 ? 3.0 : -1.0, gl_VertexID == 2 ? 3.0 : -1.0);
  gl_Position = vec4(p, 1.0, 1.0);  // the far plane: forward, it is drawn (LEQUAL) where no mesh is
}`;

export const MESH_VS = `#version 300 es
precision highp float;
uniform mat4 uViewProj;
in vec3 aPos;
in vec3 aRadiance;
in vec4 aTexST;                // a texture bake's (s, t, texture, 0) and (multiplier, 0); else unset
in vec4 aTexBase;
out vec3 vRadiance;
out vec2 vST;
out vec3 vBase;
flat out int vTexK;            // all three corners of a face name the same texture
void main() {
  vRadiance = aRadiance;
  vST = aTexST.xy;
  vBase = aTexBase.rgb;
  vTexK = int(floor(aTexST.z + 0.5));
  gl_Position = uViewProj * vec4(aPos, 1.0);
}`;

export const RESOLVE_FS = `#version 300 es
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
${ALBEDO_GLSL}
${ALBEDO_HIT_GLSL}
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
    if (uTextured == 1) b *= albedoAtHit(f.xyz, u, v, uRadShift);
  } else if (uBackground == 1) {
    b = background();
  }
  outColor = vec4(display(b), 1.0);
}`;
