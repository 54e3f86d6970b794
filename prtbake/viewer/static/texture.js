// texture.js: a texture bake's base colour per fragment (docs/texture.md, prtbake/texture.py).
//
// A texture bake's transfer leaves the receiver's albedo out, so exit radiance = rho(x) . (T . L):
// the page interpolates T . L from the vertices as for every bake, and the fragment shaders
// multiply it by rho(x) = clamp(base(x) * texture_k(st(x)), 0, 1), st and base interpolated like
// the radiance and k the texture of the face's first corner (prtbake.texture.Texturing.albedo_at).
// The images are SRGB8_ALPHA8 textures, so the GPU decodes each texel to linear before it filters
// (bilinear between texel centres, no mip-maps, as prtbake.texture.Texture.sample), with the
// sampler's wrap modes (the glTF numbers are GL's enums).
//
// Owns: the per-vertex table (two RGBA32F textures laid out as the radiance table, units 10 and
// 11), the images (units 12 .. 12 + MAX_TEXTURES - 1), the forward path's vertex attributes (st, k
// at location 2; base at 3) and the GLSL both fragment shaders include (ALBEDO_GLSL).

import { floatTexture } from "./gl.js";

// prtbake.viewer.server.MAX_TEXTURES: one unit each, within the 16 a WebGL2 fragment shader has
export const MAX_TEXTURES = 4;
const UNIT_ST = 10, UNIT_BASE = 11, UNIT_IMAGE0 = 12;
export const ATTRIB_ST = 2, ATTRIB_BASE = 3;

// GLSL shared by the resolve pass and the forward path.  uTextured is 0 for every mode but a
// texture bake's, so the other modes draw as before.
export const ALBEDO_GLSL = `
uniform int uTextured;
uniform sampler2D uTex0, uTex1, uTex2, uTex3;
vec3 textureAt(int k, vec2 st) {
  // level 0 explicitly: no mip-maps, and the branch on k is not uniform across the quad
  if (k == 0) return textureLod(uTex0, st, 0.0).rgb;
  if (k == 1) return textureLod(uTex1, st, 0.0).rgb;
  if (k == 2) return textureLod(uTex2, st, 0.0).rgb;
  if (k == 3) return textureLod(uTex3, st, 0.0).rgb;
  return vec3(1.0);
}
vec3 albedoOf(vec2 st, vec3 base, int k) { return clamp(base * textureAt(k, st), 0.0, 1.0); }`;

// The resolve pass's lookup of the per-vertex table (the radiance table's layout: vertex i at
// (i mod 2^k, i >> k)); after ALBEDO_GLSL.
export const ALBEDO_HIT_GLSL = `
uniform sampler2D uTexST;      // RGBA32F per vertex: s, t, texture index (-1: none), 0
uniform sampler2D uTexBase;    // RGBA32F per vertex: the multiplier rgb, 0
vec4 texRow(sampler2D s, uint v, int shift) {
  int i = int(v);
  return texelFetch(s, ivec2(i & ((1 << shift) - 1), i >> shift), 0);
}
vec3 albedoAtHit(uvec3 f, float u, float v, int shift) {
  float w = 1.0 - u - v;
  vec4 a0 = texRow(uTexST, f.x, shift), a1 = texRow(uTexST, f.y, shift), a2 = texRow(uTexST, f.z, shift);
  vec3 base = w * texRow(uTexBase, f.x, shift).rgb + u * texRow(uTexBase, f.y, shift).rgb
            + v * texRow(uTexBase, f.z, shift).rgb;
  return albedoOf(w * a0.xy + u * a1.xy + v * a2.xy, base, int(floor(a0.z + 0.5)));
}`;

// The texturing of one scene: scene.texturing, buf its /api/texturing.bin, imageBufs its images
// (ArrayBuffers), radTex the radiance table's {width, height} (the vertex table takes its layout).
export function createTexturing(gl, scene, buf, imageBufs, radTex) {
  const nv = scene.n_vertices;
  const data = new Float32Array(buf);
  if (data.length !== nv * 8) throw new Error(`texturing.bin has ${data.length} floats, expected ${nv * 8}`);
  const recs = scene.texturing.textures;
  if (recs.length > MAX_TEXTURES) throw new Error(`${recs.length} textures, the page binds at most ${MAX_TEXTURES}`);
  const n = radTex.width * radTex.height * 4;
  const st = new Float32Array(n), base = new Float32Array(n);
  for (let i = 0; i < nv; ++i) {
    for (let j = 0; j < 4; ++j) { st[4 * i + j] = data[8 * i + j]; base[4 * i + j] = data[8 * i + 4 + j]; }
  }
  const stTex = floatTexture(gl, UNIT_ST, gl.RGBA32F, gl.RGBA, radTex.width, radTex.height, st);
  const baseTex = floatTexture(gl, UNIT_BASE, gl.RGBA32F, gl.RGBA, radTex.width, radTex.height, base);
  const wraps = new Set([gl.REPEAT, gl.CLAMP_TO_EDGE, gl.MIRRORED_REPEAT]);
  const images = recs.map((r, k) => {
    const bytes = new Uint8Array(imageBufs[k]);
    if (bytes.length !== r.width * r.height * 4) throw new Error(`texture ${k}: ${bytes.length} bytes, expected ${r.width * r.height * 4}`);
    if (!wraps.has(r.wrap_s) || !wraps.has(r.wrap_t)) throw new Error(`texture ${k}: unknown wrap mode ${r.wrap_s}, ${r.wrap_t}`);
    const t = gl.createTexture();
    gl.activeTexture(gl.TEXTURE0 + UNIT_IMAGE0 + k);
    gl.bindTexture(gl.TEXTURE_2D, t);
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.SRGB8_ALPHA8, r.width, r.height, 0, gl.RGBA, gl.UNSIGNED_BYTE, bytes);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.LINEAR);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.LINEAR);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_S, r.wrap_s);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_WRAP_T, r.wrap_t);
    return t;
  });
  // the forward path's attributes, straight from the table: (s, t, k, 0) then (base, 0) per vertex
  const attribBuf = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, attribBuf);
  gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
  gl.bindBuffer(gl.ARRAY_BUFFER, null);
  gl.activeTexture(gl.TEXTURE0);

  return {
    // into the vertex array being built (its VAO bound)
    bindAttributes() {
      gl.bindBuffer(gl.ARRAY_BUFFER, attribBuf);
      gl.enableVertexAttribArray(ATTRIB_ST);
      gl.vertexAttribPointer(ATTRIB_ST, 4, gl.FLOAT, false, 32, 0);
      gl.enableVertexAttribArray(ATTRIB_BASE);
      gl.vertexAttribPointer(ATTRIB_BASE, 4, gl.FLOAT, false, 32, 16);
    },
    // the uniforms of a program that includes ALBEDO_GLSL (and ALBEDO_HIT_GLSL when hit is true);
    // on: the mode drawn is a texture bake
    setUniforms(prog, on, hit) {
      const U = prog.u;
      gl.uniform1i(U.uTextured, on ? 1 : 0);
      for (let k = 0; k < MAX_TEXTURES; ++k) {
        // an unused sampler still needs a unit: the first image's (a float sampler, never read)
        if (U[`uTex${k}`]) gl.uniform1i(U[`uTex${k}`], UNIT_IMAGE0 + Math.max(0, Math.min(k, images.length - 1)));
      }
      if (hit) { gl.uniform1i(U.uTexST, UNIT_ST); gl.uniform1i(U.uTexBase, UNIT_BASE); }
    },
    stTex, baseTex, images,
  };
}
