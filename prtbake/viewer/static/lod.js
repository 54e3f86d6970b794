// lod.js: the coarse proxy of a large mesh, drawn while the camera moves (level of detail).
//
// Owns: the vertex clustering (clusterFaces) and the choice of its grid (buildProxy), with the
// triangle counts that decide whether a mesh gets a proxy at all.  Pure functions of the mesh
// arrays: no GL, no state; renderer.js uploads the proxy's index buffer, tests compare
// clusterFaces with a numpy reference (tests/test_view_browser.py).
//
// Rasterising the triangles bounds the frame rate of a moving camera in software WebGL (SwiftShader:
// ~50-60 ms for the bunny's 69 k, whatever the shader), so frames drawn while the camera moves may
// use a proxy: vertex clustering (Rossignac & Borrel) on a g x g x g grid over the bounding box.
// The vertices in one cell merge into one representative, the one nearest the cell's mean, which
// is an original vertex: the proxy is an index buffer into the same vertex buffer, so its corners
// carry the exact per-vertex radiance of pass 1 (no extra PRT work when the light turns).  Faces
// are remapped; the ones that collapse (two corners in one cell) and repeats of the same three
// corners are dropped.  g is the largest grid (bisection) with at most LOD_TARGET_TRIANGLES faces;
// meshes of at most LOD_MIN_TRIANGLES faces get no proxy.
export const LOD_TARGET_TRIANGLES = 12000;
export const LOD_MIN_TRIANGLES = 2 * LOD_TARGET_TRIANGLES;
const LOD_MAX_GRID = 1024;

export function clusterFaces(positions, indices, g) {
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
export function buildProxy(positions, indices) {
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
