// cpca.js: a clustered-PCA transfer mode (prtbake.compress) relit on the GPU from its compressed form.
//
// Owns: the mode's GPU resources (one vertex buffer holding the payload's per-vertex sections as
// attributes, and the per-cluster projection table), the projection of the rotated light onto
// every cluster's mean and basis vectors (JavaScript, once per light change), and the PRT pass's
// vertex shader for it.  The payload layout is prtbake/viewer/cpca.py's.
//
// Per light change: G[k][p] = rows[k][p] . L' (p = 0 the mean, p >= 1 basis vector p times its
// weight step), K (P + 1) dot products of m values (m = c grey, 3c coloured channel-major: channel
// ch's c values meet L' column ch), written to an RGBA32F texture of P + 1 columns by K rows.  Per
// vertex (pass 1, transform feedback as the uncompressed modes): B = (G[k][0] + sum_p code_p G[k][p])
// times the vertex's albedo factor — the same sum as CompressedTransfer.relight.
//
// Texture unit 8 holds the projection table (the renderer's passes and the other modules' keep to
// the units below it).

import { floatTexture, program } from "./gl.js";
import { PRT_END, PRT_FS } from "./shaders.js";

const TEX_UNIT = 8;
const ARRAYS = { u8: Uint8Array, u16: Uint16Array, u32: Uint32Array, i8: Int8Array, i16: Int16Array, f32: Float32Array };

// The vertex shader for P weights: attribute 0 the cluster id, 1.. the weights four at a time (the
// last attribute has only the components that exist), then the albedo factor.
export function cpcaSource(P) {
  const nw = Math.ceil(P / 4);
  let decl = "", body = "";
  for (let j = 0; j < nw; ++j) {
    const n = Math.min(4, P - 4 * j);
    decl += `in ${n === 1 ? "float" : `vec${n}`} aW${j};\n`;
    for (let i = 0; i < n; ++i) {
      const comp = n === 1 ? "" : `.${"xyzw"[i]}`;
      body += `  b += aW${j}${comp} * texelFetch(uG, ivec2(${4 * j + i + 1}, k), 0).rgb;\n`;
    }
  }
  return `#version 300 es
precision highp float;
precision highp int;
precision highp sampler2D;
uniform sampler2D uG;   // RGBA32F, (P + 1) x K: texel (p, k) = cluster k's projection p (0: the mean)
in uint aCluster;
${decl}in vec3 aScale;
out vec4 vRadiance;
void main() {
  int k = int(aCluster);
  vec3 b = texelFetch(uG, ivec2(0, k), 0).rgb;
${body}  b *= aScale;
${PRT_END}`;
}

// A page mode for scene.json mode m (with its `compressed` entry) and its payload buf (ArrayBuffer).
export function createCpcaMode(gl, m, buf, nv, maxTex) {
  const c = m.compressed;
  const K = c.clusters, P = c.pca, mVals = c.values, per = mVals / c.channels;
  const o = c.offsets;
  const bytes = { u8: 1, u16: 2, u32: 4, i8: 1, i16: 2, f32: 4 };
  const need = o.rows + K * (P + 1) * mVals * 4;
  if (buf.byteLength !== need) throw new Error(`transfer ${m.name}: ${buf.byteLength} bytes, expected ${need}`);
  if (P + 1 > maxTex || K > maxTex) throw new Error(`transfer ${m.name}: ${K} clusters x ${P + 1} do not fit a ${maxTex}² texture`);
  if (per !== m.n_bands ** 2) throw new Error(`transfer ${m.name}: ${mVals} values per cluster row, not ${c.channels} x ${m.n_bands}²`);
  const steps = new Float32Array(buf, o.steps, K * P);
  const rows = new Float32Array(buf, o.rows, K * (P + 1) * mVals);
  const nw = Math.ceil(P / 4);
  const names = ["aCluster", ...Array.from({ length: nw }, (_, j) => `aW${j}`), "aScale"];
  const prog = program(gl, cpcaSource(P), PRT_FS, ["vRadiance"], names);
  const vao = gl.createVertexArray();
  gl.bindVertexArray(vao);
  const vbuf = gl.createBuffer();
  gl.bindBuffer(gl.ARRAY_BUFFER, vbuf);
  gl.bufferData(gl.ARRAY_BUFFER, new Uint8Array(buf, 0, o.steps), gl.STATIC_DRAW);
  const glType = { u8: gl.UNSIGNED_BYTE, u16: gl.UNSIGNED_SHORT, u32: gl.UNSIGNED_INT, i8: gl.BYTE, i16: gl.SHORT,
                   f32: gl.FLOAT };
  gl.enableVertexAttribArray(0);
  gl.vertexAttribIPointer(0, 1, glType[c.id_type], bytes[c.id_type], o.ids);
  const wb = bytes[c.weight_type];
  for (let j = 0; j < nw; ++j) {
    gl.enableVertexAttribArray(1 + j);
    // integer codes become floats of the same value (not normalised): the step is in G
    gl.vertexAttribPointer(1 + j, Math.min(4, P - 4 * j), glType[c.weight_type], false, P * wb, o.weights + 4 * j * wb);
  }
  const scaleLoc = 1 + nw;
  if (c.scaled) {
    gl.enableVertexAttribArray(scaleLoc);
    gl.vertexAttribPointer(scaleLoc, 3, gl.HALF_FLOAT, false, 6, o.scale);
  } else {
    gl.disableVertexAttribArray(scaleLoc);
    gl.vertexAttrib3f(scaleLoc, 1, 1, 1);
  }
  gl.bindVertexArray(null);
  gl.bindBuffer(gl.ARRAY_BUFFER, null);
  // The pass over a subset of the vertices (renderer.js: those a still camera's hit buffer names),
  // list[j] = the source vertex of subset vertex j: their per-vertex sections gathered into a buffer
  // of its own with the same layout, so that the pass runs over list.length vertices instead of all;
  // returns { vao, buf } (the caller deletes them when done).
  const src = new Uint8Array(buf);
  const align4 = (x) => (x + 3) & ~3;
  function gather(from, stride, out, at, list) {
    const n = list.length;
    if (stride === 1) {
      for (let j = 0; j < n; ++j) out[at + j] = src[from + list[j]];
      return;
    }
    for (let j = 0; j < n; ++j) {
      const a = from + list[j] * stride, b = at + j * stride;
      for (let k = 0; k < stride; ++k) out[b + k] = src[a + k];
    }
  }
  function setSubset(list) {
    const n = list.length, ib = bytes[c.id_type], wrow = P * wb;
    const oW = align4(n * ib), oS = oW + align4(n * wrow), total = oS + (c.scaled ? align4(n * 6) : 0);
    const out = new Uint8Array(Math.max(4, total));
    gather(o.ids, ib, out, 0, list);
    gather(o.weights, wrow, out, oW, list);
    if (c.scaled) gather(o.scale, 6, out, oS, list);
    const subVao = gl.createVertexArray(), subBuf = gl.createBuffer();
    gl.bindVertexArray(subVao);
    gl.bindBuffer(gl.ARRAY_BUFFER, subBuf);
    gl.bufferData(gl.ARRAY_BUFFER, out, gl.STATIC_DRAW);
    gl.enableVertexAttribArray(0);
    gl.vertexAttribIPointer(0, 1, glType[c.id_type], ib, 0);
    for (let j = 0; j < nw; ++j) {
      gl.enableVertexAttribArray(1 + j);
      gl.vertexAttribPointer(1 + j, Math.min(4, P - 4 * j), glType[c.weight_type], false, wrow, oW + 4 * j * wb);
    }
    if (c.scaled) {
      gl.enableVertexAttribArray(scaleLoc);
      gl.vertexAttribPointer(scaleLoc, 3, gl.HALF_FLOAT, false, 6, oS);
    } else {
      gl.disableVertexAttribArray(scaleLoc);
      gl.vertexAttrib3f(scaleLoc, 1, 1, 1);
    }
    gl.bindVertexArray(null);
    gl.bindBuffer(gl.ARRAY_BUFFER, null);
    return { vao: subVao, buf: subBuf };
  }

  const table = new Float32Array(K * (P + 1) * 4);
  const tex = floatTexture(gl, TEX_UNIT, gl.RGBA32F, gl.RGBA, P + 1, K, table);
  if (!(ARRAYS[c.id_type] && ARRAYS[c.weight_type])) throw new Error(`transfer ${m.name}: unknown types ${c.id_type}, ${c.weight_type}`);

  // G for the rotated light Lr ((nl², 3) row-major) over the common first cUse coefficients
  function project(Lr, cUse) {
    for (let k = 0; k < K; ++k) {
      for (let p = 0; p <= P; ++p) {
        const base = (k * (P + 1) + p) * mVals;
        const s = p === 0 ? 1 : steps[k * P + p - 1];
        const t = (k * (P + 1) + p) * 4;
        for (let ch = 0; ch < 3; ++ch) {
          const off = base + (c.channels === 3 ? ch * per : 0);
          let acc = 0;
          for (let i = 0; i < cUse; ++i) acc += rows[off + i] * Lr[i * 3 + ch];
          table[t + ch] = acc * s;
        }
      }
    }
    gl.activeTexture(gl.TEXTURE0 + TEX_UNIT);
    gl.bindTexture(gl.TEXTURE_2D, tex);
    gl.texSubImage2D(gl.TEXTURE_2D, 0, 0, 0, P + 1, K, gl.RGBA, gl.FLOAT, table);
  }

  function bind() {
    gl.activeTexture(gl.TEXTURE0 + TEX_UNIT);
    gl.bindTexture(gl.TEXTURE_2D, tex);
    gl.uniform1i(prog.u.uG, TEX_UNIT);
  }

  return { ...m, K: m.texels_per_channel, per: 0, prog, vao, path: "cpca", project, bind, setSubset,
           uploadBytes: buf.byteLength };
}
